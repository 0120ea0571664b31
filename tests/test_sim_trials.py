"""Trials scored by physics: scripted known-good grasps lift every object, the same grasps turned
or shifted fail, the lid opens under a pull along its arc and not under a push off its tab,
and a trial is the same bit for bit in two fresh processes."""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pybullet
import pytest
import torch

from torchgeom import Panda
from torchgeom.robots.ik import IKFailure, cartesian_path, solve_ik
from torchgeom.sim import Perturbation, execute, filmstrip, load_object, run_trial, run_trials
from torchgeom.sim.execute import physics_steps
from torchgeom.sim.families import GRASP_DEPTH, axis_rotations

pytestmark = pytest.mark.pybullet

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
DT = 0.05
AZ = math.radians(120)  # the can's grasp: the hand comes from the robot's left front
S2 = 1 / math.sqrt(2)
# Known-good grasps in the object frame: grasp point, approach, closing direction; then the
# closing direction turned about the approach, and the direction of a 3 cm shift.
# The ball and the cube look the same turned by 90 degrees, so they get no turned variant
# (the cube's 45-degree turn wedges its 81 mm diagonal into the 78 mm gripper: measured, not
# asserted). The bowl's wall is 6 mm in a 78 mm gripper, so a 3 cm shift across the wall
# still grasps it; its shift is 3 cm up, off the rim.
GRASPS = {
    "chips_can": ([0, 0, 0], [-math.cos(AZ), -math.sin(AZ), 0], [-math.sin(AZ), math.cos(AZ), 0], [0, 0, 1], "close"),
    "baseball": ([0, 0, 0], [0, 0, -1], [0, 1, 0], None, "close"),
    "rubiks_cube": ([0, 0, 0], [0, 0, -1], [1, 0, 0], None, "close"),
    "cracker_box": ([0, 0, 0.08], [0, 0, -1], [1, 0, 0], [0, 1, 0], "close"),
    "bowl": ([-0.072, 0, 0.041], [0, 0, -1], [1, 0, 0], [0, 1, 0], "back"),
    "pitcher": ([-0.085, 0, 0.09], [1, 0, 0], [0, 1, 0], [0, 0, 1], "close"),
}


@functools.cache
def _panda() -> Panda:
    return Panda()


def _hand_rotation(approach, close) -> np.ndarray:
    """Hand axes as columns: z along the approach, y along the closing direction."""
    z = np.asarray(approach, dtype=np.float64)
    z = z / np.linalg.norm(z)
    y = np.asarray(close, dtype=np.float64)
    y = y - (y @ z) * z
    y = y / np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], 1)


def _smooth(n: int) -> np.ndarray:
    return (1 - np.cos(np.linspace(0, np.pi, n + 1)[1:])) / 2


def _line(q_from: np.ndarray, start: np.ndarray, end: np.ndarray, R: np.ndarray, n: int) -> np.ndarray:
    points = start + _smooth(n)[:, None] * (end - start)
    q = cartesian_path(
        _panda(),
        torch.tensor(q_from),
        torch.tensor(points),
        torch.tensor(R).expand(n, 3, 3),
        position_tol=1e-3,
        rotation_tol=1e-2,
    )
    return q.numpy()


def scripted_grasp(world_point, approach, close, pregrasp: float = 0.15) -> np.ndarray:
    """A plan ``(T, 7)``: joint-space reach from HOME to a pre-grasp 15 cm back along the approach
    (2 s), a straight Cartesian approach to the grasp (1.5 s), then 0.5 s still."""
    R = _hand_rotation(approach, close)
    hand = np.asarray(world_point, dtype=np.float64) - GRASP_DEPTH * R[:, 2]
    pre = hand - pregrasp * R[:, 2]
    ik = solve_ik(
        _panda(),
        torch.tensor(pre)[None],
        torch.tensor(R)[None],
        torch.tensor(HOME)[None],
        generator=torch.Generator().manual_seed(0),
    )
    assert ik.position_error.item() < 1e-4
    q_pre = ik.q[0].numpy()
    reach = HOME + _smooth(40)[:, None] * (q_pre - HOME)
    line = _line(q_pre, pre, hand, R, 30)
    return np.concatenate([reach, line, np.repeat(line[-1:], 10, 0)])


@functools.cache
def grasp_plan(name: str, variant: str) -> np.ndarray:
    """The object-frame grasp of :data:`GRASPS` (or its variant) at the object's placement."""
    point, approach, close, turned, shift = (
        np.array(v, dtype=np.float64) if isinstance(v, list) else v for v in GRASPS[name]
    )
    if variant == "turned":
        close = turned
    elif variant == "shifted":
        direction = close if shift == "close" else -approach
        point = point + 0.03 * direction / np.linalg.norm(direction)
    spec = load_object(name)
    yaw = axis_rotations(np.array([0.0, 0.0, 1.0]), np.array([spec.yaw]))[0]
    return scripted_grasp(np.array(spec.position) + yaw @ point, yaw @ approach, yaw @ close)


@functools.cache
def trial(name: str, variant: str):
    return run_trial(name, grasp_plan(name, variant), DT, q_start=HOME)


@pytest.mark.parametrize("name", list(GRASPS))
def test_known_good_grasp_lifts_the_object(name: str) -> None:
    verdict = trial(name, "good")
    assert verdict.success and verdict.reason == "success", (verdict.reason, verdict.details)
    assert (
        verdict.details["rise"] >= 0.10
        and verdict.details["lift_position_error"] <= execute.LIFT_TOLERANCES["position_tol"]
    )
    assert all(verdict.details["contacts_end"])
    assert 0.0 < verdict.details["finger_gap"] < 0.08  # held between the fingers, not closed on air


@pytest.mark.parametrize("name", [n for n, g in GRASPS.items() if g[3] is not None])
def test_grasp_turned_90_degrees_about_the_approach_fails(name: str) -> None:
    verdict = trial(name, "turned")
    failures = {"collision", "missed", "not_lifted", "slipped"}
    assert not verdict.success and verdict.reason in failures, (verdict.reason, verdict.details)


@pytest.mark.parametrize("name", list(GRASPS))
def test_grasp_3_cm_off_fails(name: str) -> None:
    verdict = trial(name, "shifted")
    assert not verdict.success, (verdict.reason, verdict.details)


# -- the lid ------------------------------------------------------------------------
@functools.cache
def lid_plan(motion: str) -> tuple[np.ndarray, int]:
    """Grip the tab from above (fingers across its width), then either pull it along the arc
    about the hinge to 1.25 rad (the hand turning by half the lid's angle: the tab pivots
    between the pads) or push the hand 8 cm straight away from the hinge, off the tab."""
    spec = load_object("lid_box")
    hinge = np.array(spec.position)
    axis = np.array(spec.hinge.axis)
    tab = hinge + np.array([0.215, 0.0, 0.0075])
    approach = scripted_grasp(tab, [0, 0, -1], [0, 1, 0])
    R = _hand_rotation([0, 0, -1], [0, 1, 0])
    hand = tab - GRASP_DEPTH * R[:, 2]
    if motion == "pull":
        angles = 1.25 * _smooth(60)
        points = hinge + (axis_rotations(axis, angles) @ (hand - hinge))
        rotations = axis_rotations(axis, angles / 2) @ R
    else:
        points = hand + _smooth(40)[:, None] * np.array([0.08, 0.0, 0.0])
        rotations = np.repeat(R[None], len(points), 0)
    q = cartesian_path(
        _panda(),
        torch.tensor(approach[-1]),
        torch.tensor(points),
        torch.tensor(rotations),
        position_tol=1e-3,
        rotation_tol=1e-2,
    ).numpy()
    return np.concatenate([approach, q, np.repeat(q[-1:], 10, 0)]), len(approach) - 1


def test_lid_opens_under_a_pull_along_the_arc() -> None:
    plan, close = lid_plan("pull")
    verdict = run_trial("lid_box", plan, DT, q_start=HOME, close_step=close)
    d = verdict.details
    assert verdict.success and verdict.reason == "success", (verdict.reason, d)
    assert d["lid_angle"] >= 1.0 and d["contact_fraction"] >= 0.9 and d["max_force"] <= 120.0
    angles = d["lid_trajectory"]
    assert angles.shape == (d["object_trajectory"].shape[0],) and abs(angles[0]) < 1e-3 and angles[-1] == d["lid_angle"]


def test_lid_stays_shut_under_a_push_off_the_tab() -> None:
    plan, close = lid_plan("push")
    verdict = run_trial("lid_box", plan, DT, q_start=HOME, close_step=close)
    assert not verdict.success and verdict.reason == "lost_contact", (verdict.reason, verdict.details)
    assert verdict.details["lid_angle"] < 0.1


# -- the execution layer ------------------------------------------------------------
def test_frames_and_filmstrip(tmp_path) -> None:
    verdict = run_trial("baseball", grasp_plan("baseball", "good"), DT, q_start=HOME, record_frames=True)
    assert list(verdict.frames) == ["start", "pre-grasp", "grasp", "lifted"]
    frames = list(verdict.frames.values())
    assert all(f.shape == (240, 320, 3) and f.dtype == np.uint8 for f in frames)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0  # the arm moved
    # Visual meshes do not take part in the physics: rendering leaves the trajectory alone.
    np.testing.assert_array_equal(
        verdict.details["object_trajectory"], trial("baseball", "good").details["object_trajectory"]
    )
    path = filmstrip(verdict.frames, tmp_path / "strip.png", "baseball")
    with open(path, "rb") as handle:
        assert handle.read(8) == b"\x89PNG\r\n\x1a\n"


def test_failed_plans_and_simulator_errors_become_verdicts(monkeypatch) -> None:
    plan = grasp_plan("baseball", "good")
    verdict = run_trial("baseball", plan, DT, q_start=HOME, solver_reason="max_iter")
    assert (verdict.success, verdict.reason, verdict.details["solver_reason"]) == (False, "solver", "max_iter")

    def broken(self, n: int = 1) -> None:
        raise pybullet.error("Not connected to physics server.")

    monkeypatch.setattr(execute.Scene, "step", broken)
    verdicts = run_trials(
        "baseball",
        np.stack([plan, plan]),
        DT,
        q_starts=np.stack([HOME, HOME]),
        solver_reasons=[None, "line search failed"],
    )
    assert [v.reason for v in verdicts] == ["simulator", "solver"]
    assert "Not connected" in verdicts[0].details["error"]


def test_inputs_are_validated() -> None:
    plan = np.zeros((5, 7))
    with pytest.raises(ValueError, match="plan"):
        run_trial("baseball", np.zeros((5, 6)), DT, q_start=HOME)
    with pytest.raises(ValueError, match="close_step"):
        run_trial("baseball", plan, DT, q_start=HOME, close_step=5)
    with pytest.raises(ValueError, match="q_start"):
        run_trial("baseball", plan, DT, q_start=HOME[:6])
    with pytest.raises(ValueError, match="object_yaw must be a finite"):
        run_trial("baseball", plan, DT, q_start=HOME, object_yaw=float("nan"))
    for bad in (0, 1.0, True):
        with pytest.raises(ValueError, match="workers must be an int >= 1"):
            run_trials("baseball", plan[None], DT, q_starts=HOME[None], workers=bad)


def test_perturbation_is_seeded_and_within_its_ranges() -> None:
    p = Perturbation(position=0.02, yaw=0.3)
    draws = [p.sample(seed) for seed in range(200)]
    offsets = np.stack([d[0] for d in draws])
    yaws = np.array([d[1] for d in draws])
    radii = np.linalg.norm(offsets[:, :2], axis=1)
    assert radii.max() <= 0.02 and np.all(offsets[:, 2] == 0) and np.abs(yaws).max() <= 0.3
    assert radii.max() > 0.019 and np.abs(yaws).max() > 0.25  # the ranges are used
    # Uniform over the disc's area: half the draws within radius / sqrt(2) (binomial, 200 draws).
    assert 70 <= np.count_nonzero(radii < 0.02 / math.sqrt(2)) <= 130
    np.testing.assert_array_equal(p.sample(7)[0], p.sample(7)[0])


_CHILD = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np
    from torchgeom.sim import Perturbation, run_trial
    if sys.argv[2] == "after_other_trials":  # a process that has run other trials first
        run_trial("rubiks_cube", np.load(sys.argv[1])[:20], 0.05, q_start=np.load(sys.argv[1])[0])
    plan = np.load(sys.argv[1])
    v = run_trial("chips_can", plan, 0.05, q_start=plan[0], seed=11, perturbation=Perturbation(0.002, 0.02))
    traj = v.details["object_trajectory"]
    print(v.reason, repr(v.details["rise"]), traj.shape, hashlib.sha256(traj.tobytes()).hexdigest())
    """
)


def test_same_seed_same_verdict_and_trajectory_in_two_processes(tmp_path) -> None:
    plan = np.concatenate([HOME[None], grasp_plan("chips_can", "good")])
    path = tmp_path / "plan.npy"
    np.save(path, plan)
    children = [
        subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(path), mode],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=Path(__file__).resolve().parents[1],
        )
        for mode in ("fresh", "after_other_trials")
    ]
    outputs = []
    for child in children:
        out, err = child.communicate(timeout=120)
        assert child.returncode == 0, err
        outputs.append(out.strip())
    assert outputs[0] == outputs[1], outputs
    assert outputs[0].splitlines()[-1].startswith("success"), outputs


# The last pose of a planned can grasp (seed 0): joint 5 on its upper limit, so the straight
# lift's IK ends 3.3 mm and 0.065 (about 3.7 degrees) off at its worst waypoint.
AT_LIMIT = np.array([-0.455382, 0.425202, 0.370648, -2.573087, 2.967142, 1.839274, 0.665142])


def test_a_lift_that_misses_its_ik_tolerance_is_executed_best_effort() -> None:
    panda = _panda()
    q = torch.from_numpy(AT_LIMIT)
    p, R = panda.fk(q)
    heights = torch.linspace(
        execute.LIFT / execute.LIFT_WAYPOINTS, execute.LIFT, execute.LIFT_WAYPOINTS, dtype=torch.float64
    )
    targets = p + heights[:, None] * torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    with pytest.raises(IKFailure):  # strict: a waypoint is not met within 1 mm
        cartesian_path(panda, q, targets, R.expand(len(heights), 3, 3), **execute.LIFT_TOLERANCES)
    path, errors = execute._lift_path(AT_LIMIT)
    reached, _ = panda.fk(torch.from_numpy(path))
    worst = float((reached - targets).norm(dim=-1).max())
    assert worst == pytest.approx(errors["lift_position_error"])
    assert execute.LIFT_TOLERANCES["position_tol"] < worst <= execute.LIFT_ACCEPT[0]
    assert float(reached[-1, 2] - p[2]) > 0.1  # it still rises (most of) the 12 cm
    # The arm in PyBullet follows it: the hand rises as the waypoints say.
    scene = execute._scene()
    scene.reset(load_object("baseball"), AT_LIMIT, [0.3, -0.4, 0.0], 0.0, visuals=False)
    start = scene.hand_pose().position
    execute._lift(scene, AT_LIMIT, path, execute._Recorder(scene, False))
    scene.step(120)
    np.testing.assert_allclose(scene.hand_pose().position - start, (reached[-1] - p).numpy(), atol=2e-3)


def test_a_lift_beyond_reach_is_unreachable_and_not_run(monkeypatch) -> None:
    with pytest.raises(IKFailure) as beyond:  # the arm stretched upright: 12 cm higher is out of reach
        execute._lift_path(np.zeros(7))
    # A held grasp whose lift is that one: unreachable, and neither lifted nor held.
    monkeypatch.setattr(execute, "_lift_path", lambda q: (_ for _ in ()).throw(beyond.value))
    plan = grasp_plan("baseball", "good")
    verdict = run_trial("baseball", plan, DT, q_start=HOME)
    assert (verdict.success, verdict.reason) == (False, "unreachable") and all(verdict.details["contacts_closed"])
    assert "waypoint" in verdict.details["lift_error"] and "rise" not in verdict.details
    assert len(verdict.details["object_trajectory"]) == len(plan) + 1  # settled, then one pose per plan step


def test_a_grasp_failed_at_closing_ends_there_with_the_scorers_reason() -> None:
    for name in ("chips_can", "cracker_box"):
        verdict = trial(name, "turned")
        assert verdict.reason in ("collision", "missed") and "rise" not in verdict.details
        collided = verdict.details["displacement"] > load_object(name).success["knock_distance"] or (
            verdict.details["rotation"] > load_object(name).success["knock_angle"]
        )
        assert (verdict.reason == "collision") == collided
        assert (verdict.reason == "missed") == (not collided and not all(verdict.details["contacts_closed"]))


def test_a_grasp_that_holds_but_cannot_lift_the_object_is_not_lifted() -> None:
    # The can made 20 kg: 196 N of weight against at most 2 x 40 N x friction 1.0 of the fingers.
    spec = load_object("chips_can")
    heavy = dataclasses.replace(spec, mass=20.0)
    verdict = run_trial(heavy, grasp_plan("chips_can", "good"), DT, q_start=HOME)
    assert (verdict.success, verdict.reason) == (False, "not_lifted"), (verdict.reason, verdict.details)
    assert all(verdict.details["contacts_closed"])  # closed on the can ...
    assert verdict.details["displacement"] < spec.success["knock_distance"]  # ... without knocking it
    # The hand rose 12 cm; the can stayed on the table, after the lift and after the hold.
    assert max(verdict.details["rise_lifted"], verdict.details["rise"]) < 0.01
    assert trial("chips_can", "good").details["rise_lifted"] > spec.success["lift_height"]  # the light can rises


def test_a_plan_keeps_its_timing_at_any_dt() -> None:
    h = 1 / 240
    assert physics_steps(5, 0.05, h) == [12] * 5  # whole steps: as before, every step alike
    for dt in (0.051, 0.01, 1 / 30 + 1e-6, h):
        counts = physics_steps(100, dt, h)
        assert set(counts) <= {math.floor(dt / h), math.ceil(dt / h)}
        ends = np.cumsum(counts)
        assert np.abs(ends * h - dt * np.arange(1, 101)).max() <= h / 2 + 1e-12  # never half a step off
    plan = grasp_plan("baseball", "good")
    assert run_trial("baseball", plan, 0.051, q_start=HOME).success  # 12.24 physics steps per plan step
    with pytest.raises(ValueError, match="at least one physics step"):
        run_trial("baseball", plan, 1e-3, q_start=HOME)


def test_best_effort_bounds_no_tighter_than_the_tolerances() -> None:
    q = torch.from_numpy(HOME)
    p, R = _panda().fk(q)
    with pytest.raises(ValueError, match="accept"):
        cartesian_path(_panda(), q, p[None], R[None], position_tol=1e-3, accept=(1e-4, 1.0))
