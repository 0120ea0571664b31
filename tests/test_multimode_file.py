"""A multi-mode skill's file: every field checked on load, the error naming it; written and read
back bit for bit (fitted to made-up recordings, no simulator)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from conftest import assert_same_tree

from torchgeom.imitation import CloseAnchor, MultiModeSkill, SkillOptions
from torchgeom.recordings import Recording
from torchgeom.skill_io import encode


def _recording(shift: float, T: int = 30) -> Recording:
    """A hand sliding in and turning about z, the gripper closing at 80 % of the way."""
    t = np.arange(T) * 0.05
    s = np.linspace(0, 1, T)
    position = np.stack((0.3 - 0.2 * s, np.full(T, shift), 0.1 + 0.05 * s), -1)
    angle = 0.3 * s + shift
    quaternion = np.stack((np.cos(angle / 2), np.zeros(T), np.zeros(T), np.sin(angle / 2)), -1)
    joints = np.outer(s, np.arange(7) * 0.1) + shift
    return Recording(
        "box", t, joints, (s >= 0.8).astype(float), position, quaternion, np.zeros(3), np.array([1.0, 0, 0, 0])
    )


@pytest.fixture(scope="module")
def skill() -> MultiModeSkill:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # selection decided by the floor: beside the point
        return MultiModeSkill.fit(
            [_recording(0.01 * m) for m in range(4)], SkillOptions(phases=2, close_anchor=CloseAnchor(3))
        )


def test_the_skill_closes_where_its_recordings_do_and_round_trips(skill, tmp_path):
    assert skill.close_step == 24 and skill.n_steps == 30 and skill.dt == 0.05 and skill.mode_demos == [[0, 1, 2, 3]]
    assert skill.modes[0].anchors == [(24, 3)] and skill.object_name == "box"
    loaded = MultiModeSkill.load(skill.save(tmp_path / "s.skill"))
    assert_same_tree(skill.state(), loaded.state())
    assert loaded.options == skill.options


def _mangled(skill: MultiModeSkill) -> list[tuple[str, object, str]]:
    """(field, encoded replacement or None to drop it, what the message must say)."""
    other_mode = {"__type__": "dict", "items": {**skill.modes[0].state(), "h": encode(torch.ones(2, 7))}}
    return [
        ("modes", None, r"field 'state\.modes' is missing"),
        ("modes", [], r"state\.modes: expected a non-empty list of skill states"),
        ("modes", [skill.state()["modes"][0], other_mode], r"state\.modes\[1\]: state\.\w+"),
        ("mode_demos", [[0, 1, 2]], r"state\.mode_demos: expected per mode the indices"),
        ("mode_demos", [[0, 1, 2, 2]], r"state\.mode_demos"),
        ("close_step", 30, r"state\.close_step: expected an int in \[0, 30\)"),
        ("close_step", 2.0, r"state\.close_step"),
        ("frame", encode((torch.zeros(3), 2 * torch.eye(3, dtype=torch.float64))), r"state\.frame: frame\[1\]"),
        ("dt", -0.05, r"state\.dt: expected a float > 0"),
        ("starts", torch.zeros(3, 7, dtype=torch.float64), r"state\.starts: expected a floating tensor \(4, D\)"),
        ("object_name", 3, r"state\.object_name: expected a string"),
        ("options", encode({"phases": 0}), r"state\.options: SkillOptions\.phases must be an int >= 1"),
        ("options", encode({"phase": 2}), r"state\.options: SkillOptions: unknown option\(s\) \['phase'\]"),
    ]


@pytest.mark.parametrize("case", range(13))
def test_every_field_is_checked_on_load_and_named(skill, tmp_path, case):
    field, value, message = _mangled(skill)[case]
    path = skill.save(tmp_path / "s.skill")
    payload = torch.load(path, weights_only=True)
    if value is None:
        del payload["state"][field]
    else:
        payload["state"][field] = value
    torch.save(payload, path)
    with pytest.raises(ValueError, match=r"s\.skill: " + message):
        MultiModeSkill.load(path)
