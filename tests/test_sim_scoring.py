"""The grasp scorer's reasons: a grasp held after closing that never raised the object is
``not_lifted``; one that raised it and then lost it is ``slipped``; success is unchanged."""

from __future__ import annotations

import re

import pytest

from torchgeom.sim import REASONS, load_object, scoring
from torchgeom.sim.scoring import GraspRecord, score_grasp

SUCCESS = load_object("chips_can").success  # lift_height 0.10 m
HELD, ONE = (True, True), (True, False)


@pytest.mark.parametrize(
    "rise, rise_lifted, contacts_end, expected",
    [
        (0.12, 0.117, HELD, (True, "success")),
        (0.12, 0.09, HELD, (True, "success")),  # still catching up at the end of the lift
        (0.0, 0.0, HELD, (False, "not_lifted")),  # the fingers slid along it: it stayed down
        (0.0, 0.04, ONE, (False, "not_lifted")),  # it fell during the lift
        (0.01, 0.117, ONE, (False, "slipped")),  # lifted, then dropped during the hold
        (0.12, 0.117, ONE, (False, "slipped")),  # up, but no longer between both fingers
    ],
)
def test_a_held_grasp_is_not_lifted_or_slipped_by_when_it_lost_the_object(rise, rise_lifted, contacts_end, expected):
    record = GraspRecord(0.0, 0.0, HELD, contacts_end, rise, rise_lifted)
    assert score_grasp(SUCCESS, record) == expected


def test_closing_failures_come_first():
    assert score_grasp(SUCCESS, GraspRecord(0.0, 0.0, ONE, ONE, 0.0, 0.0)) == (False, "missed")
    assert score_grasp(SUCCESS, GraspRecord(0.05, 0.0, HELD, HELD, 0.12, 0.12)) == (False, "collision")


def test_every_failure_reason_is_documented_once():
    documented = re.findall(r"^- ``(\w+)``", scoring.__doc__, flags=re.M)
    assert sorted(documented) == sorted(r for r in REASONS if r != "success")
