"""Tests written against the surviving mutants of the pipeline's options and planning
(docs/testing.md, "Mutation testing"): every option field's bounds, types and the field its
error names; the JSON round trip of nested options and tuples; the strategy check; plan()'s
choice of mode, what it passes to each mode's solve and to the solver, the object poses'
broadcasting; the plan file's checks, field by field; and the trial set-ups' generators.

The per-mode solve and the solver are stood in for (``planning._solve``, ``planning.ilqr``):
these tests check what plan() does with their results, not the optimum (tests/test_multimode.py
and tests/test_table1.py plan for real). Nothing here imports experiments/ or scripts/ (mutmut's
copy of the tree holds the package and the tests only).
"""

from __future__ import annotations

import hashlib
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from torchgeom import ILQRResult
from torchgeom.imitation import (
    LID_SKILL,
    CloseAnchor,
    MultiModeSkill,
    Plan,
    SkillOptions,
    SolverOptions,
    TrialOptions,
    load_plans,
    object_defaults,
    plan,
    planning,
    save_plans,
)
from torchgeom.imitation.options import check_strategy, json_value
from torchgeom.recordings import sample_starts
from torchgeom.rotations import yaw_rotation
from torchgeom.sim import Perturbation

F64 = torch.float64


# -- options -------------------------------------------------------------------------------------
def test_check_strategy_accepts_the_named_strategies_and_system_indices_below_the_bound():
    assert check_strategy("selected") == "selected" and check_strategy("fusion", 3) == "fusion"
    assert check_strategy("system:0") == "system:0" and check_strategy("system:17") == "system:17"  # no bound given
    assert check_strategy("system:2", 3) == "system:2" and check_strategy("system:0", 1) == "system:0"
    for bad, n in [
        ("system:3", 3),
        ("system:1", 1),
        ("system:", None),
        ("system:x", None),
        ("system:-1", None),
        ("Selected", None),
        ("system 1", None),
        (0, None),
        (None, 3),
        ("", None),
    ]:
        with pytest.raises(ValueError, match="strategy must be 'selected', 'fusion' or 'system:<i>'"):
            check_strategy(bad, n)


def test_check_strategy_states_the_bound_only_where_there_is_one():
    with pytest.raises(ValueError, match=r"'system:<i>' with i < 3, got 'system:3'$"):
        check_strategy("system:3", 3)
    with pytest.raises(ValueError, match=r"'system:<i>', got 'bad'$"):
        check_strategy("bad")


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(steps=0), "CloseAnchor.steps"),
        (dict(steps=-1), "CloseAnchor.steps"),
        (dict(steps=2.0), "CloseAnchor.steps"),
        (dict(steps=True), "CloseAnchor.steps"),
        (dict(cov="phases"), "CloseAnchor.cov"),
        (dict(cov=None), "CloseAnchor.cov"),
    ],
)
def test_close_anchor_refuses_each_bad_field_by_name(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field} must be"):
        CloseAnchor(**kwargs)


def test_close_anchor_accepts_its_bounds():
    assert CloseAnchor(1).steps == 1 and CloseAnchor(1, "phase").cov == "phase" and CloseAnchor().cov == "key"
    assert CloseAnchor(np.int64(3)).steps == 3  # a count read from an array


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(systems=()), "systems"),
        (dict(systems=("cartesian", "cartesian")), "systems"),
        (dict(systems=("cartesian", "polar")), "systems"),
        (dict(systems=("polar",)), "systems"),
        (dict(phases=0), "phases"),
        (dict(phases="BIC"), "phases"),
        (dict(phases=2.0), "phases"),
        (dict(phases=True), "phases"),
        (dict(criterion="det"), "criterion"),
        (dict(references="mixed"), "references"),
        (dict(floor=(0.01,)), "floor"),
        (dict(floor=(0.01, 0.1, 0.1)), "floor"),
        (dict(floor=(0.0, 0.1)), "floor"),
        (dict(floor=(0.01, 0.0)), "floor"),
        (dict(floor=(-0.01, 0.1)), "floor"),
        (dict(floor=(math.inf, 0.1)), "floor"),
        (dict(floor=(0.01, math.inf)), "floor"),
        (dict(floor=(math.nan, 0.1)), "floor"),
        (dict(floor=("0.01", 0.1)), "floor"),
        (dict(reg=-1e-12), "reg"),
        (dict(reg=math.inf), "reg"),
        (dict(reg=math.nan), "reg"),
        (dict(reg="0"), "reg"),
        (dict(reg=None), "reg"),
        (dict(terminal_steps=-1), "terminal_steps"),
        (dict(terminal_steps=1.0), "terminal_steps"),
        (dict(mode_min_size=1), "mode_min_size"),
        (dict(mode_min_size=0), "mode_min_size"),
        (dict(mode_min_size=2.5), "mode_min_size"),
        (dict(modes=1), "modes"),
        (dict(modes=None), "modes"),
        (dict(symmetry=0), "symmetry"),
        (dict(symmetry="yes"), "symmetry"),
        (dict(close_anchor={"steps": 10}), "close_anchor"),
        (dict(close_anchor=10), "close_anchor"),
    ],
)
def test_skill_options_refuse_each_bad_field_by_name(kwargs, field):
    with pytest.raises(ValueError, match=f"^SkillOptions.{field} must be"):
        SkillOptions(**kwargs)


def test_skill_options_accept_each_fields_bounds():
    ok = [
        dict(systems=("spherical",)),
        dict(systems=("cylindrical", "cartesian")),
        dict(systems=["cartesian", "spherical"]),
        dict(phases="bic"),
        dict(phases=1),
        dict(phases=np.int64(6)),
        dict(criterion="likelihood"),
        dict(references="stepwise"),
        dict(floor=None),
        dict(floor=(1, 2)),
        dict(floor=(0.5, 0.5)),
        dict(floor=(1e-9, 1e-9)),
        dict(reg=0),
        dict(reg=0.0),
        dict(reg=0.5),
        dict(reg=3),
        dict(terminal_steps=0),
        dict(terminal_steps=1),
        dict(mode_min_size=2),
        dict(modes=False),
        dict(symmetry=False),
        dict(close_anchor=CloseAnchor(2, "phase")),
        dict(close_anchor=None),
    ]
    for kwargs in ok:
        options = SkillOptions(**kwargs)
        for name, value in kwargs.items():
            assert getattr(options, name) == value, kwargs


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(strategy="best"), "strategy"),
        (dict(strategy="system:"), "strategy"),
        (dict(control_weight=0.0), "SolverOptions.control_weight"),
        (dict(control_weight=-0.1), "SolverOptions.control_weight"),
        (dict(control_weight=math.inf), "SolverOptions.control_weight"),
        (dict(track_from=-1), "SolverOptions.track_from"),
        (dict(track_from=2.0), "SolverOptions.track_from"),
        (dict(max_iter=0), "SolverOptions.max_iter"),
        (dict(max_iter=True), "SolverOptions.max_iter"),
        (dict(fusion_fade=-0.01), "SolverOptions.fusion_fade"),
        (dict(fusion_fade=math.inf), "SolverOptions.fusion_fade"),
        (dict(fusion_fade=math.nan), "SolverOptions.fusion_fade"),
        (dict(fusion_fade="0.1"), "SolverOptions.fusion_fade"),
        (dict(fusion_pool="sum"), "SolverOptions.fusion_pool"),
        (dict(warm_starts=1), "SolverOptions.warm_starts"),
        (dict(gains=0), "SolverOptions.gains"),
        (dict(gains=None), "SolverOptions.gains"),
    ],
)
def test_solver_options_refuse_each_bad_field_by_name(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field} must"):
        SolverOptions(**kwargs)


def test_solver_options_accept_each_fields_bounds():
    ok = [
        dict(strategy="fusion"),
        dict(strategy="system:4"),
        dict(control_weight=1e-9),
        dict(control_weight=2),
        dict(track_from=0),
        dict(track_from=1),
        dict(max_iter=1),
        dict(fusion_fade=0.0),
        dict(fusion_fade=0),
        dict(fusion_fade=0.5),
        dict(fusion_fade=7.0),
        dict(fusion_pool="evidence"),
        dict(fusion_pool="product"),
        dict(warm_starts=False),
        dict(gains=False),
    ]
    for kwargs in ok:
        options = SolverOptions(**kwargs)
        for name, value in kwargs.items():
            assert getattr(options, name) == value, kwargs


def test_trial_options_noise_is_a_radius_and_degrees_of_yaw():
    noise = TrialOptions(object_noise=(0.03, 90.0)).perturbation()
    assert (
        isinstance(noise, Perturbation)
        and noise.position == 0.03
        and noise.yaw == pytest.approx(math.pi / 2, abs=1e-15)
    )
    assert TrialOptions(object_noise=(0, 0)).perturbation() == Perturbation(0, 0.0)
    assert TrialOptions().perturbation() is None and TrialOptions(start_reg=1.0).object_noise is None


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(object_noise=(0.03,)), r"^TrialOptions.object_noise must be None or \(radius m, yaw deg\)"),
        (dict(object_noise=(0.03, 15.0, 1.0)), r"^TrialOptions.object_noise must be None"),
        (dict(object_noise=(-0.01, 15.0)), r"^TrialOptions.object_noise: Perturbation.position must be"),
        (dict(object_noise=(0.01, -15.0)), r"^TrialOptions.object_noise: Perturbation.yaw must be"),
        (dict(object_noise=("a", 15.0)), r"^TrialOptions.object_noise: "),
        (dict(start_reg=0.0), r"^TrialOptions.start_reg must be"),
        (dict(start_reg=-1.0), r"^TrialOptions.start_reg must be"),
        (dict(start_min_distance=0.0), r"^TrialOptions.start_min_distance must be"),
    ],
)
def test_trial_options_refuse_each_bad_field_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrialOptions(**kwargs)


def test_options_write_plain_json_and_read_back_nested_anchors_and_tuples():
    options = SkillOptions(systems=("cartesian", "spherical"), floor=(0.01, 0.2), close_anchor=CloseAnchor(7, "phase"))
    data = options.to_json()
    assert data == {
        "systems": ["cartesian", "spherical"],
        "phases": 4,
        "criterion": "logdet",
        "references": "blended",
        "floor": [0.01, 0.2],
        "reg": 0.0,
        "terminal_steps": 0,
        "modes": True,
        "mode_min_size": 3,
        "symmetry": True,
        "close_anchor": {"steps": 7, "cov": "phase"},
    }
    again = SkillOptions.from_json(json.loads(json.dumps(data)))
    assert again == options and again.systems == ("cartesian", "spherical") and again.floor == (0.01, 0.2)
    assert type(again.close_anchor) is CloseAnchor and again.close_anchor == CloseAnchor(7, "phase")
    assert SkillOptions.from_json({"close_anchor": None}).close_anchor is None
    assert SkillOptions.from_json({"floor": None, "phases": "bic"}) == SkillOptions(floor=None, phases="bic")
    assert SkillOptions.from_json({}) == SkillOptions() and CloseAnchor.from_json({"steps": 3}) == CloseAnchor(3)
    assert (
        LID_SKILL.to_json()["close_anchor"] == {"steps": 10, "cov": "key"}
        and SkillOptions.from_json(LID_SKILL.to_json()) == LID_SKILL
    )
    solver = SolverOptions(strategy="system:1", fusion_fade=0.25, gains=False)
    assert SolverOptions.from_json(solver.to_json()) == solver and solver.to_json()["fusion_fade"] == 0.25
    trial = TrialOptions(start_reg=2e-3)
    assert TrialOptions.from_json(trial.to_json()) == trial and trial.to_json() == {
        "object_noise": None,
        "start_reg": 2e-3,
        "start_min_distance": 1e-3,
    }
    assert json_value([(1, (2, 3)), CloseAnchor(2)]) == [[1, [2, 3]], {"steps": 2, "cov": "key"}]


def test_from_json_refuses_a_non_dict_and_unknown_fields_by_name():
    with pytest.raises(ValueError, match=r"^SkillOptions: expected a dict of options, got list"):
        SkillOptions.from_json([["systems", ["cartesian"]]])
    with pytest.raises(ValueError, match=r"^SolverOptions: unknown option\(s\) \['tol'\]; known \['control_weight', "):
        SolverOptions.from_json({"tol": 1e-6, "max_iter": 3})
    with pytest.raises(ValueError, match=r"^CloseAnchor.steps must be"):
        SkillOptions.from_json({"close_anchor": {"steps": 0}})


def test_object_defaults_hold_the_closing_state_for_articulated_objects_only():
    assert object_defaults(SimpleNamespace(articulated=True)) is LID_SKILL and LID_SKILL.close_anchor == CloseAnchor(
        10, "key"
    )
    assert object_defaults(SimpleNamespace(articulated=False)) == SkillOptions()
    assert object_defaults(SimpleNamespace(articulated=False)).close_anchor is None


# -- plan(): the choice of mode and what it passes on ----------------------------------------
def fake_result(B: int, costs, reasons, fill: float, T: int = 4, D: int = 7) -> ILQRResult:
    """A solve's result whose every number tells its mode (``fill``)."""
    return ILQRResult(
        u=torch.full((B, T, D), fill + 0.5, dtype=F64),
        q=torch.full((B, T, D), fill, dtype=F64),
        cost=torch.tensor(costs, dtype=F64),
        cost_history=torch.zeros(1, B),
        iterations=torch.full((B,), int(10 * fill)),
        converged=torch.ones(B, dtype=torch.bool),
        reason=list(reasons),
        gains=torch.full((B, T, D, D), fill + 0.25, dtype=F64),
        warm_start=torch.arange(B) % 2,
    )


def fake_skill(tags: list, demos: list[list[int]], dtypes=None, frame=None, n_steps: int = 4) -> MultiModeSkill:
    """A multi-mode skill of stand-in modes (tests/test_multimode.py's); 5 starts of 7 joints."""
    dtypes = dtypes or [F64] * len(tags)
    modes = [
        SimpleNamespace(
            tag=t,
            references=[SimpleNamespace(means=torch.zeros(n_steps, 3, dtype=d))],
            systems=[0, 1, 2],
            n_steps=n_steps,
        )
        for t, d in zip(tags, dtypes)
    ]
    frame = frame or (torch.zeros(3, dtype=F64), torch.eye(3, dtype=F64))
    return MultiModeSkill(modes, demos, 2, frame, 0.05, torch.zeros(5, 7, dtype=F64), "box", SkillOptions())


ROBOT = SimpleNamespace(joint_limits=("lower", "upper"))


def solved(monkeypatch, results: dict) -> list:
    """``planning._solve`` replaced by ``results[mode.tag]``; returns the list of its calls."""
    calls = []

    def solve(mode, robot, q0, position, rotation, dt, options):
        calls.append(
            SimpleNamespace(
                mode=mode.tag, robot=robot, q0=q0, position=position, rotation=rotation, dt=dt, options=options
            )
        )
        return results[mode.tag]

    monkeypatch.setattr(planning, "_solve", solve)
    return calls


def test_plan_keeps_per_problem_the_cheapest_planned_mode_the_first_on_a_tie(monkeypatch):
    no, ok = "singular step", "converged"
    results = {
        "a": fake_result(6, [5.0, 1.0, 3.0, 2.0, 7.0, 4.0], [ok, "max_iter", ok, no, no, ok], 0),
        "b": fake_result(6, [4.0, 2.0, 3.0, 9.0, 8.0, 6.0], ["max_iter", ok, ok, ok, no, ok], 1),
        "c": fake_result(6, [6.0, 1.0, 1.0, 9.0, 9.0, 1.0], [ok, ok, ok, ok, "non-finite cost", ok], 2),
    }
    solved(monkeypatch, results)
    skill = fake_skill(["a", "b", "c"], [[0, 2], [1, 3], [4, 5]])
    plans = plan(skill, ROBOT, np.zeros((6, 7)), np.zeros(3), options=SolverOptions(track_from=1))
    # 0: b cheapest; 1: a and c tie at 1 (a, the first); 2: c; 3: a has no plan, b and c tie (b);
    # 4: no mode has a plan (mode 0); 5: c
    assert plans.mode.tolist() == [1, 0, 2, 1, 0, 2] and plans.mode.dtype == torch.long
    assert plans.states[:, 0, 0].tolist() == [1, 0, 2, 1, 0, 2] and plans.commands[:, -1, -1].tolist() == [
        1.5,
        0.5,
        2.5,
        1.5,
        0.5,
        2.5,
    ]
    assert plans.gains[:, 1, 2, 3].tolist() == [1.25, 0.25, 2.25, 1.25, 0.25, 2.25]
    assert plans.cost.tolist() == [4.0, 1.0, 1.0, 9.0, 7.0, 1.0] and plans.iterations.tolist() == [10, 0, 20, 10, 0, 20]
    assert plans.status == ["max_iter", "max_iter", ok, ok, no, ok] and plans.planned == [True] * 4 + [False, True]
    inf = math.inf
    assert plans.mode_costs.tolist() == [
        [5.0, 4.0, 6.0],
        [1.0, 2.0, 1.0],
        [3.0, 3.0, 1.0],
        [inf, 9.0, 9.0],
        [inf, inf, inf],
        [4.0, 6.0, 1.0],
    ]
    # the kept solve's warm start (row % 2 within its mode) as an index among all the recordings
    assert plans.warm_start.tolist() == [1, 2, 4, 3, 0, 5]
    assert (plans.close_step, plans.dt, plans.object_name, plans.strategy, len(plans)) == (
        2,
        0.05,
        "box",
        "selected",
        6,
    )
    assert torch.equal(plans.start, torch.zeros(6, 7, dtype=F64))


def test_plan_without_warm_starts_or_gains(monkeypatch):
    solved(
        monkeypatch,
        {"a": fake_result(2, [1.0, 2.0], ["converged"] * 2, 0), "b": fake_result(2, [2.0, 1.0], ["converged"] * 2, 1)},
    )
    plans = plan(
        fake_skill(["a", "b"], [[0, 1], [2, 3, 4]]),
        ROBOT,
        np.zeros((2, 7)),
        np.zeros(3),
        options=SolverOptions(track_from=0, warm_starts=False, gains=False, strategy="fusion"),
    )
    assert plans.warm_start.tolist() == [-1, -1] and plans.warm_start.dtype == torch.long and plans.gains is None
    assert plans.mode.tolist() == [0, 1] and plans.strategy == "fusion"


def test_plan_passes_each_mode_the_skill_frame_in_the_robot_frame(monkeypatch):
    B = 2
    calls = solved(monkeypatch, {t: fake_result(B, [1.0, 1.0], ["converged"] * B, k) for k, t in enumerate("ab")})
    origin, R = torch.tensor([0.1, -0.2, 0.3], dtype=F64), yaw_rotation(torch.tensor(0.7, dtype=F64))
    skill = fake_skill(["a", "b"], [[0, 1], [2, 3, 4]], frame=(origin, R))
    position = torch.tensor([[0.5, 0.0, 0.1], [0.6, 0.1, 0.0]], dtype=F64)
    yaw = torch.tensor([0.3, -1.2], dtype=F64)
    options = SolverOptions(track_from=3, max_iter=7)
    starts = torch.arange(14, dtype=F64).reshape(2, 7) / 10
    plans = plan(skill, ROBOT, starts, position, object_yaw=yaw, options=options)
    rotation = yaw_rotation(yaw)
    assert [c.mode for c in calls] == ["a", "b"]
    for c in calls:
        assert c.robot is ROBOT and c.dt == 0.05 and c.options is options and torch.equal(c.q0, starts)
        torch.testing.assert_close(c.position, position + (rotation @ origin), rtol=0, atol=1e-15)
        torch.testing.assert_close(c.rotation, rotation @ R, rtol=0, atol=1e-15)
    assert torch.equal(plans.object_position, position) and torch.equal(plans.object_rotation, rotation)
    torch.testing.assert_close(plans.object_yaw, yaw, rtol=0, atol=1e-15)


def test_plan_solves_on_the_skills_dtype(monkeypatch):
    solved(monkeypatch, {t: fake_result(1, [1.0], ["converged"], k) for k, t in enumerate("ab")})
    skill = fake_skill(
        ["a", "b"], [[0, 1], [2, 3, 4]], dtypes=[torch.float32, F64]
    )  # the first mode's references decide
    plans = plan(skill, ROBOT, np.zeros((1, 7)), np.zeros(3, dtype=np.float64), options=SolverOptions(track_from=1))
    assert plans.start.dtype == torch.float32 and plans.object_position.dtype == torch.float32
    assert plans.object_rotation.dtype == torch.float32 and plans.object_yaw.dtype == torch.float32


def test_float32_object_poses_are_planned_for_on_a_float64_skill(monkeypatch):
    yaw = np.array([0.25, -0.5], dtype=np.float32)
    p = poses(monkeypatch, 2, np.zeros(3, dtype=np.float32), object_yaw=yaw)
    assert p.object_yaw.dtype == F64 and p.object_rotation.dtype == F64 and p.object_position.dtype == F64
    assert p.object_yaw.tolist() == yaw.astype(np.float64).tolist()
    p = poses(monkeypatch, 2, np.zeros(3), yaw_rotation(torch.tensor(0.25)))  # a float32 rotation
    assert p.object_rotation.dtype == F64 and p.object_yaw.dtype == F64
    assert p.object_yaw.tolist() == pytest.approx([0.25, 0.25], abs=1e-7)  # the rotation's float32 rounding


@pytest.mark.parametrize(
    "starts",
    [np.zeros(7), np.zeros((0, 7)), np.zeros((2, 6)), np.zeros((2, 5)), np.zeros((1, 2, 7)), np.full((2, 7), np.nan)],
)
def test_plan_refuses_starts_of_another_shape_than_the_skills_joints(monkeypatch, starts):
    solved(monkeypatch, {"a": None})
    with pytest.raises(ValueError, match=r"^starts must be finite \(B >= 1, 7\) joint states"):
        plan(fake_skill(["a"], [[0, 1, 2, 3, 4]]), ROBOT, starts, np.zeros(3), options=SolverOptions(track_from=1))


def test_plan_checks_the_strategy_against_the_skills_systems_and_track_from_against_its_steps(monkeypatch):
    solved(monkeypatch, {"a": fake_result(1, [1.0], ["converged"], 0)})
    skill = fake_skill(["a"], [[0, 1, 2, 3, 4]])
    assert plan(
        skill, ROBOT, np.zeros((1, 7)), np.zeros(3), options=SolverOptions(strategy="system:2", track_from=3)
    ).mode.tolist() == [0]
    with pytest.raises(ValueError, match=r"with i < 3, got 'system:3'"):
        plan(skill, ROBOT, np.zeros((1, 7)), np.zeros(3), options=SolverOptions(strategy="system:3", track_from=1))
    with pytest.raises(ValueError, match=r"^options.track_from must be below the skill's 4 steps, got 4"):
        plan(skill, ROBOT, np.zeros((1, 7)), np.zeros(3), options=SolverOptions(track_from=4))
    with pytest.raises(TypeError, match="skill must be a MultiModeSkill"):
        plan(skill.modes[0], ROBOT, np.zeros((1, 7)), np.zeros(3), options=SolverOptions(track_from=1))
    with pytest.raises(TypeError, match="options must be a SolverOptions"):
        plan(skill, ROBOT, np.zeros((1, 7)), np.zeros(3), options=SolverOptions(track_from=1).to_json())


# -- object poses ----------------------------------------------------------------------------
def poses(monkeypatch, B: int, *args, **kwargs) -> Plan:
    solved(monkeypatch, {"a": fake_result(B, [1.0] * B, ["converged"] * B, 0)})
    return plan(
        fake_skill(["a"], [[0, 1, 2, 3, 4]]),
        ROBOT,
        np.zeros((B, 7)),
        *args,
        options=SolverOptions(track_from=1),
        **kwargs,
    )


def test_one_object_pose_is_broadcast_over_the_problems(monkeypatch):
    p = poses(monkeypatch, 3, np.array([0.5, 0.1, 0.2]), object_yaw=np.float64(0.4))
    assert p.object_position.shape == (3, 3) and p.object_position.tolist() == [[0.5, 0.1, 0.2]] * 3
    assert p.object_rotation.shape == (3, 3, 3) and torch.equal(
        p.object_rotation, yaw_rotation(torch.tensor(0.4, dtype=F64)).expand(3, 3, 3)
    )
    torch.testing.assert_close(p.object_yaw, torch.full((3,), 0.4, dtype=F64), rtol=0, atol=1e-15)
    p = poses(monkeypatch, 2, np.zeros(3))  # no rotation, no yaw: the identity, upright
    assert torch.equal(p.object_rotation, torch.eye(3, dtype=F64).expand(2, 3, 3)) and p.object_yaw.tolist() == [
        0.0,
        0.0,
    ]
    p = poses(monkeypatch, 1, np.zeros((1, 3)), np.eye(3)[None])
    assert p.object_position.shape == (1, 3) and p.object_rotation.shape == (1, 3, 3) and p.object_yaw.tolist() == [0.0]


def test_a_rotation_gives_its_yaw_and_a_tilted_one_none(monkeypatch):
    tilted = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=F64)  # a quarter turn about x
    upright = yaw_rotation(torch.tensor(-2.0, dtype=F64))
    p = poses(monkeypatch, 2, np.zeros((2, 3)), torch.stack([upright, tilted]))
    assert torch.equal(p.object_rotation[1], tilted) and p.object_yaw[0].item() == pytest.approx(-2.0, abs=1e-15)
    assert math.isnan(p.object_yaw[1].item())
    p = poses(monkeypatch, 2, np.zeros(3), tilted)  # one rotation for both
    assert torch.equal(p.object_rotation, tilted.expand(2, 3, 3)) and p.object_yaw.isnan().all()


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        ((np.zeros(3), np.eye(3)), dict(object_yaw=0.0), "give object_rotation or object_yaw, not both"),
        ((np.zeros((1, 3)),), {}, r"object_position must be finite, \(3,\) or \(2, 3\), got shape \(1, 3\)"),
        ((np.zeros(2),), {}, r"object_position must be finite"),
        ((np.zeros((2, 3, 1)),), {}, r"object_position must be finite"),
        ((np.array([0.0, np.nan, 0.0]),), {}, r"object_position must be finite"),
        ((np.zeros(3),), dict(object_yaw=np.zeros(1)), r"object_yaw must be finite, \(\) or \(2,\), got shape \(1,\)"),
        ((np.zeros(3),), dict(object_yaw=np.zeros(3)), r"object_yaw must be finite"),
        ((np.zeros(3),), dict(object_yaw=np.array([0.0, np.inf])), r"object_yaw must be finite"),
        (
            (np.zeros(3), np.eye(3)[None]),
            {},
            r"object_rotation must be finite, \(3, 3\) or \(2, 3, 3\), got shape \(1, 3, 3\)",
        ),
        ((np.zeros(3), np.eye(2)), {}, r"object_rotation must be finite"),
        ((np.zeros(3), np.full((3, 3), np.nan)), {}, r"object_rotation must be finite"),
    ],
)
def test_object_poses_of_another_batch_or_not_finite_are_refused(monkeypatch, args, kwargs, message):
    with pytest.raises(ValueError, match="^" + message):
        poses(monkeypatch, 2, *args, **kwargs)


# -- _solve: one mode's solve --------------------------------------------------------------------
class RecordingMode:
    """A mode's skill that records its residual and warm-start calls."""

    n_steps = 6

    def __init__(self):
        self.calls = []

    def residual(self, robot, strategy, position, rotation, **kwargs):
        self.calls.append(("residual", robot, strategy, position, rotation, kwargs))
        return "the residual", "the precision"

    def warm_start(self, q0, dt):
        self.calls.append(("warm_start", q0, dt))
        return "the warm starts"


@pytest.mark.parametrize("strategy, fade", [("fusion", 0.3), ("selected", None), ("system:1", None)])
def test_solve_passes_the_options_on_to_the_residual_and_the_solver(monkeypatch, strategy, fade):
    solver = []
    monkeypatch.setattr(planning, "ilqr", lambda *args, **kwargs: solver.append((args, kwargs)) or "result")
    mode, q0, position, rotation = RecordingMode(), torch.ones(2, 7), torch.zeros(2, 3), torch.eye(3).expand(2, 3, 3)
    options = SolverOptions(
        strategy=strategy, control_weight=0.7, track_from=2, max_iter=9, fusion_fade=0.3, fusion_pool="product"
    )
    assert planning._solve(mode, ROBOT, q0, position, rotation, 0.05, options) == "result"
    assert mode.calls == [
        ("residual", ROBOT, strategy, position, rotation, dict(fade=fade, pool="product")),
        ("warm_start", q0, 0.05),
    ]
    assert solver == [
        (
            ("the residual", q0, 6, 0.05, 0.7, "the precision"),
            dict(
                track_from=2, joint_limits=("lower", "upper"), u_init="the warm starts", max_iter=9, compute_gains=True
            ),
        )
    ]


def test_solve_without_warm_starts_starts_from_zero_commands_and_skips_the_gains(monkeypatch):
    solver = []
    monkeypatch.setattr(planning, "ilqr", lambda *args, **kwargs: solver.append(kwargs))
    mode = RecordingMode()
    planning._solve(
        mode,
        ROBOT,
        torch.ones(1, 7),
        torch.zeros(1, 3),
        torch.eye(3)[None],
        0.1,
        SolverOptions(warm_starts=False, gains=False),
    )
    assert [c[0] for c in mode.calls] == ["residual"] and mode.calls[0][-1] == dict(fade=None, pool="evidence")
    assert solver[0]["u_init"] is None and solver[0]["compute_gains"] is False and solver[0]["max_iter"] == 100


# -- plan files ------------------------------------------------------------------------------
def made_up(B: int = 3, T: int = 5, D: int = 7, gains: bool = True) -> Plan:
    """``B`` made-up plans whose numbers tell their row (tests/test_plan_files.py's)."""
    row = torch.arange(B, dtype=F64)
    return Plan(
        start=row[:, None].expand(B, D).clone(),
        states=row[:, None, None].expand(B, T, D) + 0.5,
        commands=torch.zeros(B, T, D, dtype=F64),
        gains=row[:, None, None, None].expand(B, T, D, D).clone() if gains else None,
        close_step=T - 2,
        dt=0.05,
        status=["converged"] * B,
        cost=row + 1,
        iterations=torch.full((B,), 4),
        mode=torch.arange(B) % 2,
        mode_costs=row[:, None].expand(B, 2) + 2,
        warm_start=torch.arange(B),
        object_position=torch.zeros(B, 3, dtype=F64) + row[:, None],
        object_rotation=torch.eye(3, dtype=F64).expand(B, 3, 3),
        object_yaw=row.clone(),
        object_name="box",
        strategy="fusion",
    )


def tampered(tmp_path, plans: Plan | None = None, **changes) -> str:
    """A plan file of ``plans`` (default :func:`made_up`) with fields replaced (None: removed)."""
    path = save_plans(tmp_path / "good.npz", plans or made_up(), [4, 7, 9])
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            del data[k]
        else:
            data[k] = v
    np.savez(tmp_path / "bad.npz", **data)
    return str(tmp_path / "bad.npz")


def test_save_plans_numbers_trials_by_default_and_stores_them_as_int64(tmp_path):
    loaded, trials, seeds = load_plans(save_plans(tmp_path / "new" / "dir" / "p.npz", made_up()))  # parents made
    assert trials.tolist() == [0, 1, 2] and seeds.tolist() == [0, 1, 2] and loaded.gains is not None
    _, trials, seeds = load_plans(
        save_plans(
            tmp_path / "p.npz", made_up(), np.array([5, 6, 7], dtype=np.int32), np.array([50, 60, 70], dtype=np.uint16)
        )
    )
    assert trials.dtype == np.int64 and seeds.dtype == np.int64 and seeds.tolist() == [50, 60, 70]


@pytest.mark.parametrize(
    "trials, seeds",
    [
        ([0, 1, 2], [0, 1]),
        ([0, 1], [0, 1, 2]),
        ([0.0, 1.0, 2.0], [0, 1, 2]),
        ([0, 1, 2], [0.0, 1.0, 2.0]),
        ([0, 1, 2], ["a", "b", "c"]),
    ],
)
def test_save_plans_refuses_trials_or_seeds_of_another_length_or_kind(tmp_path, trials, seeds):
    with pytest.raises(ValueError, match=r"^trials and seeds must hold one integer per plan \(3\)"):
        save_plans(tmp_path / "p.npz", made_up(), trials, seeds)


def test_one_plan_of_one_step_closing_at_step_0_reads_back_and_a_file_without_gains_too(tmp_path):
    p = made_up(B=1, T=1)
    p.close_step = 0
    loaded, trials, _ = load_plans(save_plans(tmp_path / "p.npz", p, [3]))
    assert len(loaded) == 1 and loaded.states.shape == (1, 1, 7) and loaded.close_step == 0 and trials.tolist() == [3]
    loaded, _, _ = load_plans(save_plans(tmp_path / "q.npz", made_up(gains=False)))
    assert loaded.gains is None and loaded.states.shape == (3, 5, 7)
    p = made_up(T=5)
    p.close_step = 4  # the last step
    assert load_plans(save_plans(tmp_path / "r.npz", p))[0].close_step == 4


LAYOUTS = [
    "start",
    "states",
    "commands",
    "gains",
    "seed",
    "status",
    "cost",
    "iterations",
    "mode",
    "warm_start",
    "object_position",
    "object_rotation",
    "object_yaw",
    "close_step",
    "dt",
    "object_name",
    "strategy",
]


@pytest.mark.parametrize("name", LAYOUTS)
def test_a_field_of_another_shape_is_refused_by_name(tmp_path, name):
    with np.load(save_plans(tmp_path / "x.npz", made_up(), [4, 7, 9])) as f:
        value = f[name]
    wrong = value[:2] if value.ndim else np.stack([value, value])  # one row short, or a scalar made a pair
    if name == "start":
        wrong = value[:, 0]  # (B,): no joints axis
    with pytest.raises(ValueError, match=rf"bad\.npz: {name} has shape"):
        load_plans(tampered(tmp_path, **{name: wrong}))


def test_states_of_another_rank_are_refused(tmp_path):
    for states in (np.zeros(3), np.zeros((3, 7)), np.zeros((3, 5, 7, 1))):
        with pytest.raises(ValueError, match=r"bad\.npz: states has shape"):
            load_plans(tampered(tmp_path, states=states))


@pytest.mark.parametrize("name", ["start", "states", "commands", "gains", "object_position", "object_rotation"])
def test_a_field_holding_nan_is_refused_by_name(tmp_path, name):
    with np.load(save_plans(tmp_path / "x.npz", made_up(), [4, 7, 9])) as f:
        value = f[name].copy()
    value.flat[-1] = np.nan
    with pytest.raises(ValueError, match=rf"bad\.npz: {name} holds NaN/inf"):
        load_plans(tampered(tmp_path, **{name: value}))


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(mode_costs=np.zeros(3)), r"mode_costs has shape \(3,\), expected \(3, modes\)"),
        (dict(mode_costs=np.zeros((4, 2))), r"mode_costs has shape \(4, 2\), expected \(3, modes\)"),
        (dict(close_step=np.array(5)), r"close_step is 5, expected a step in \[0, 5\)"),
        (dict(close_step=np.array(-1)), r"close_step is -1"),
        (dict(dt=np.array(0.0)), r"dt is 0.0, expected a positive number"),
        (dict(dt=np.array(np.inf)), r"dt is inf"),
        (dict(dt=np.array(-0.05)), r"dt is -0.05"),
        (dict(status=np.array([1, 2, 3])), r"status must hold strings"),
        (dict(strategy=np.array(1.0)), r"strategy must hold strings"),
        (dict(object_name=np.array(3)), r"object_name must hold strings"),
        (dict(plan_version=None), r"plan_version is None; this torchgeom reads version 2"),
        (dict(plan_version=np.array(1)), r"plan_version is 1;"),
        (dict(plan_version=np.array([2])), r"plan_version is \[2\];"),
        (dict(mode=None), r"missing field 'mode' \(\(B,\) int"),
        (dict(strategy=None), r"missing field 'strategy'"),
    ],
)
def test_a_malformed_plan_file_is_refused_naming_the_file_and_field(tmp_path, changes, message):
    with pytest.raises(ValueError, match=r"bad\.npz: " + message):
        load_plans(tampered(tmp_path, **changes))


def test_an_empty_file_and_a_pickled_field_are_refused(tmp_path):
    empty = {k: v[:0] for k, v in np.load(save_plans(tmp_path / "x.npz", made_up())).items() if k in planning._ROWS}
    with pytest.raises(ValueError, match=r"bad\.npz: holds no plan$"):
        load_plans(tampered(tmp_path, **empty))
    with pytest.raises(ValueError, match=r"bad\.npz: not a readable \.npz plan file"):
        load_plans(tampered(tmp_path, status=np.array(["converged", 1, None], dtype=object)))
    with pytest.raises(ValueError, match=r"nothing\.npz: no such plan file"):
        load_plans(tmp_path / "nothing.npz")


# -- trial set-ups -------------------------------------------------------------------------------
DEMO_STARTS = np.random.default_rng(7).normal(0.0, 0.2, (6, 7))


@pytest.fixture(scope="module")
def setups():
    """:mod:`torchgeom.trials.setups`."""
    from torchgeom.trials import setups

    return setups


def test_a_trials_generator_is_seeded_by_sha256_of_its_parts_joined_by_spaces(setups):
    digest = hashlib.sha256(b"panda trial box 3 4").digest()
    assert setups.trial_entropy("panda trial", "box", 3, 4) == int.from_bytes(digest[:8], "little") < 2**64
    assert setups.trial_entropy("a b") == setups.trial_entropy("a", "b") != setups.trial_entropy("ab")
    expected = np.random.default_rng(int.from_bytes(digest[:8], "little")).random(3)
    assert setups.trial_generator("box", 3, 4).random(3).tolist() == expected.tolist()
    assert (
        setups.trial_seed(2, 5) == 2_000_011 and setups.trial_seed(0, 7) == 7 and setups.trial_seed(1, 0) == 1_000_003
    )


def replayed(setups, tag, seed, trial, options=TrialOptions(), joint_limits=None):
    """Trial ``trial``'s start, drawn from its own generator as draw_setups documents it."""
    rng = setups.trial_generator(tag, seed, trial)
    start = sample_starts(
        DEMO_STARTS, 1, rng, reg=options.start_reg, min_distance=options.start_min_distance, joint_limits=joint_limits
    )[0]
    return start, rng


def test_each_trial_draws_its_start_from_its_own_generator_at_the_nominal_pose(setups):
    drawn = setups.draw_setups("box", torch.from_numpy(DEMO_STARTS), (0.5, 0.1, 0.0), 0.3, 11, [4, 0, 9])
    assert len(drawn) == 3 and drawn.trials.tolist() == [4, 0, 9] and drawn.trials.dtype == np.int64
    assert drawn.seeds.tolist() == [setups.trial_seed(11, i) for i in (4, 0, 9)] and drawn.seeds.dtype == np.int64
    for k, i in enumerate((4, 0, 9)):
        assert drawn.starts[k].tolist() == replayed(setups, "box", 11, i)[0].tolist()
    assert drawn.object_positions.tolist() == [[0.5, 0.1, 0.0]] * 3 and drawn.object_yaws.tolist() == [0.3] * 3
    alone = setups.draw_setups("box", DEMO_STARTS, (0.5, 0.1, 0.0), 0.3, 11, [9])  # independent of the other trials
    assert alone.starts.tolist() == drawn.starts[2:].tolist() and alone.seeds.tolist() == [setups.trial_seed(11, 9)]
    other = setups.draw_setups("can", DEMO_STARTS, (0.5, 0.1, 0.0), 0.3, 11, [9])
    assert other.starts.tolist() != alone.starts.tolist()
    whole = setups.draw_setups("box", DEMO_STARTS, [1, 0, 0], 0, 11, [9])  # a place and yaw given as ints
    assert whole.object_positions.dtype == np.float64 and whole.object_positions.tolist() == [[1.0, 0.0, 0.0]]
    assert whole.object_yaws.dtype == np.float64


def test_the_start_gaussians_ridge_distance_and_joint_limits_are_passed_on(setups):
    options = TrialOptions(start_reg=0.05, start_min_distance=0.3)
    lower, upper = DEMO_STARTS.min(0) - 0.05, DEMO_STARTS.max(0) + 0.05
    drawn = setups.draw_setups("box", DEMO_STARTS, (0.0, 0.0, 0.0), 0.0, 1, range(4), options, (lower, upper))
    for i in range(4):
        assert drawn.starts[i].tolist() == replayed(setups, "box", 1, i, options, (lower, upper))[0].tolist()
    assert ((drawn.starts >= lower) & (drawn.starts <= upper)).all()
    assert (np.abs(drawn.starts[:, None] - DEMO_STARTS[None]).max(-1) >= 0.3).all()


def test_object_noise_perturbs_each_trials_pose_with_its_generator_after_its_start(setups):
    options = TrialOptions(object_noise=(0.02, 180.0))
    drawn = setups.draw_setups("box", DEMO_STARTS, (0.5, 0.1, 0.0), 0.3, 2, [0, 5], options)
    for k, i in enumerate((0, 5)):
        start, rng = replayed(setups, "box", 2, i, options)
        position, yaw = Perturbation(0.02, math.pi).perturb((0.5, 0.1, 0.0), 0.3, rng)  # the same generator, next
        assert drawn.starts[k].tolist() == start.tolist()
        assert drawn.object_positions[k].tolist() == position.tolist() and drawn.object_yaws[k] == yaw
    assert not np.allclose(drawn.object_positions[0], drawn.object_positions[1])  # each trial its own offset


def test_no_trials_give_empty_set_ups_and_bad_indices_are_refused_by_position(setups):
    empty = setups.draw_setups("box", DEMO_STARTS, (0.0, 0.0, 0.0), 0.0, 1, [])
    assert len(empty) == 0 and empty.starts.shape == (0, 7) and empty.object_positions.shape == (0, 3)
    assert empty.object_yaws.shape == (0,) and empty.seeds.shape == (0,) and empty.seeds.dtype == np.int64
    assert empty.trials.shape == (0,) and empty.trials.dtype == np.int64
    assert setups.draw_setups("box", DEMO_STARTS, (0.0, 0.0, 0.0), 0.0, 1, [2**62]).trials.tolist() == [2**62]
    for bad in (-1, 2**62 + 1, 1.0, True):
        with pytest.raises(ValueError, match=r"^trials\[1\] must be an int in \[0, 4611686018427387904\]"):
            setups.draw_setups("box", DEMO_STARTS, (0.0, 0.0, 0.0), 0.0, 1, [0, bad])


def test_python_numbers_reach_a_float64_skill_unrounded(monkeypatch):
    """Lists and floats go straight to the skill's dtype: never through float32 on the way."""
    seen = []
    monkeypatch.setattr(
        planning,
        "_solve",
        lambda mode, robot, q0, position, rotation, dt, options: (
            seen.append((q0, position)) or fake_result(1, [1.0], ["converged"], 0)
        ),
    )
    plans = plan(
        fake_skill(["a"], [[0, 1, 2, 3, 4]]),
        ROBOT,
        [[0.1] * 7],
        [0.55, 0.0, 0.1],
        object_yaw=0.3,
        options=SolverOptions(track_from=1, gains=False),
    )
    assert plans.object_yaw.tolist() == [0.3] and plans.object_position.tolist() == [[0.55, 0.0, 0.1]]
    assert plans.start.tolist() == [[0.1] * 7] and seen[0][0].dtype == F64
