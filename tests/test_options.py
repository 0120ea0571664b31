"""The pipeline's options: JSON round trips, errors that name the field, and one set of defaults
that the command line and the experiments both take."""

from __future__ import annotations

import json

import pytest

from experiments import panda
from torchgeom.cli import parser
from torchgeom.imitation import LID_SKILL, CloseAnchor, SkillOptions, SolverOptions, TrialOptions, object_defaults
from torchgeom.sim import load_object


@pytest.mark.parametrize(
    "options",
    [
        SkillOptions(),
        SkillOptions(
            systems=("cartesian", "spherical"),
            phases="bic",
            floor=None,
            reg=1e-6,
            modes=False,
            close_anchor=CloseAnchor(7, "phase"),
        ),
        SolverOptions(),
        SolverOptions(strategy="system:2", warm_starts=False, fusion_fade=0.0, gains=False),
        TrialOptions(),
        TrialOptions(object_noise=(0.03, 15.0), start_reg=1e-3),
    ],
)
def test_options_round_trip_through_json(options):
    text = json.dumps(options.to_json())
    again = type(options).from_json(json.loads(text))
    assert again == options and again.to_json() == options.to_json()


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: SkillOptions(systems=("polar",)), r"SkillOptions\.systems must be distinct names"),
        (lambda: SkillOptions(systems=("cartesian", "cartesian")), r"SkillOptions\.systems"),
        (lambda: SkillOptions(phases=0), r"SkillOptions\.phases must be an int >= 1"),
        (lambda: SkillOptions(criterion="aic"), r"SkillOptions\.criterion"),
        (lambda: SkillOptions(floor=(1e-3, 0.0)), r"SkillOptions\.floor"),
        (lambda: SkillOptions(modes=1), r"SkillOptions\.modes must be True or False"),
        (lambda: SkillOptions(close_anchor={"steps": 10}), r"SkillOptions\.close_anchor must be a CloseAnchor"),
        (lambda: CloseAnchor(0), r"CloseAnchor\.steps must be an int >= 1"),
        (lambda: SolverOptions(strategy="system:x"), r"strategy must be 'selected', 'fusion' or 'system:<i>'"),
        (lambda: SolverOptions(track_from=-1), r"SolverOptions\.track_from must be an int >= 0"),
        (lambda: SolverOptions(fusion_pool="mean"), r"SolverOptions\.fusion_pool"),
        (lambda: TrialOptions(object_noise=(-0.01, 5.0)), r"TrialOptions\.object_noise: .*>= 0"),
        (
            lambda: TrialOptions(object_noise=(0.01,)),
            r"TrialOptions\.object_noise must be None or \(radius m, yaw deg\)",
        ),
        (lambda: SolverOptions.from_json({"max_iters": 3}), r"SolverOptions: unknown option\(s\) \['max_iters'\]"),
    ],
)
def test_a_bad_option_is_refused_naming_it(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_a_lid_holds_its_closing_state_and_a_grasp_does_not():
    assert object_defaults(load_object("lid_box")) == LID_SKILL and LID_SKILL.close_anchor == CloseAnchor(10, "key")
    assert object_defaults(load_object("chips_can")) == SkillOptions() and SkillOptions().close_anchor is None


def test_the_command_line_and_the_experiments_take_the_librarys_defaults():
    sub = parser()._subparsers._group_actions[0].choices
    fit = vars(sub["fit"].parse_args(["d", "--out", "s"]))
    skill = SkillOptions()
    assert fit["systems"].split(",") == list(skill.systems) and int(fit["phases"]) == skill.phases
    assert (fit["criterion"], fit["references"], fit["reg"], fit["terminal_steps"]) == (
        skill.criterion,
        skill.references,
        skill.reg,
        skill.terminal_steps,
    )
    assert not fit["no_modes"] and not fit["no_symmetry"] and fit["close_anchor"] is None  # None: the object's default
    plan = vars(sub["plan"].parse_args(["s", "--starts", "1", "--out", "p"]))
    solver = SolverOptions()
    assert (plan["strategy"], plan["control_weight"], plan["track_from"], plan["max_iter"]) == (
        solver.strategy,
        solver.control_weight,
        solver.track_from,
        solver.max_iter,
    )
    assert not plan["no_warm_starts"] and solver.warm_starts
    assert panda.settings() == (SkillOptions(), SolverOptions())
    skill_undone, solver_undone = panda.settings(["floor", "warm-start"])
    assert (skill_undone.floor, skill_undone.reg, solver_undone.warm_starts) == (None, 1e-6, False)
    assert skill_undone.modes and solver_undone.fusion_fade == solver.fusion_fade  # only what was undone
