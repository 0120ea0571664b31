"""Execution of a joint plan in the scene, scored by physics: :func:`run_trial`, :func:`run_trials`.

A trial rebuilds the world, places the object (its nominal pose, or the caller's, plus an
optional seeded :class:`Perturbation`), lets it settle, tracks the plan with position control
(each plan step's target interpolated over the physics steps of ``dt``; an optional seeded
disturbance, :class:`~torchgeom.sim.perturbations.ObjectMove` or
:class:`~torchgeom.sim.perturbations.Push`, acting once during the approach), closes the
gripper at ``close_step``, and then
- grasp task: stops there if the grasp has already failed (the object knocked before closing:
  ``collision``; not between both fingers: ``missed``; the lift would change neither), else
  finishes the plan with the gripper closed, lifts the hand straight up by :data:`LIFT` over
  :data:`LIFT_TIME` along a Cartesian path (``torchgeom.robots.ik``; ``unreachable`` where no
  such path exists), holds it ``hold_time`` and scores (``torchgeom.sim.scoring.score_grasp``);
- lid task: finishes the plan with the gripper closed (the opening phase) and scores.
A trial is a pure function of its inputs: the same inputs and seed give the same verdict and
object trajectory bit for bit, in any process. PyBullet errors become the trial's failure.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import numpy as np
import pybullet
import torch

from torchgeom import checks
from torchgeom.robots import Panda
from torchgeom.robots.ik import IKFailure, cartesian_path
from torchgeom.rotations import rotation_error
from torchgeom.sim.objects import ObjectSpec, load_object
from torchgeom.sim.perturbations import Moved, ObjectMove, Perturbation, Push, Pushed
from torchgeom.sim.scene import ARM_JOINTS, Scene
from torchgeom.sim.scoring import GraspRecord, LidRecord, Verdict, score_grasp, score_lid
from torchgeom.sim.world import TIME_STEP

__all__ = [
    "run_trial",
    "run_trials",
    "physics_steps",
    "scorer_constants",
    "Perturbation",
    "SETTLE_TIME",
    "CLOSE_TIME",
    "LIFT",
    "LIFT_TIME",
]

SETTLE_TIME = 0.3  # s, the object comes to rest on the table before the plan starts
CLOSE_TIME = 0.8  # s, fingers closing at the scene's finger force, arm holding still
LIFT = 0.12  # m, straight up from the hand's pose at the plan's last target
LIFT_TIME = 1.5  # s
LIFT_WAYPOINTS = 30
# A lift is a coarse motion: each waypoint is solved to a millimetre (tighter ones cost IK
# iterations near joint limits: the pitcher's handle grasp is close to the base) ...
LIFT_TOLERANCES = {"position_tol": 1e-3, "rotation_tol": 2e-2, "max_iter": 100}
# ... but a waypoint that a joint on its limit keeps short of that is still executed (best
# effort), and physics decides whether the object comes up and stays between the fingers.
# Beyond these bounds (2 cm off the vertical line, about 11 degrees of hand tilt; or a joint
# jumping more than 0.5 rad between waypoints: a singularity) the motion is no longer a straight
# lift from the plan's last pose, and the trial fails as "unreachable".
LIFT_ACCEPT = (2e-2, 0.2)
LIFT_MAX_JOINT_JUMP = 0.5
PREGRASP_LEAD = 1.5  # s before closing: the "pre-grasp" frame


def scorer_constants(spec: ObjectSpec) -> dict:
    """What a trial's verdict depends on besides its plan (JSON-able, for a sweep's fingerprint):
    the object file (without the teacher and the notes) and the trial's timing."""
    return {
        "object": {k: v for k, v in dataclasses.asdict(spec).items() if k not in ("teacher", "notes")},
        "success": dict(spec.success.values),
        "settle": SETTLE_TIME,
        "close": CLOSE_TIME,
        "lift": LIFT,
        "lift_time": LIFT_TIME,
    }


_SCENE: Scene | None = None
_PANDA: Panda | None = None


def _scene() -> Scene:
    """The process's one scene (one PyBullet client, rebuilt per trial)."""
    global _SCENE
    if _SCENE is None:
        _SCENE = Scene()
    return _SCENE


def _panda() -> Panda:
    global _PANDA
    if _PANDA is None:
        _PANDA = Panda()
    return _PANDA


def _angle(q1: np.ndarray, q2: np.ndarray) -> float:
    """Rotation angle (rad) between two unit quaternions ``(w, x, y, z)``."""
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def _close_step(name: str, close_step: object, T: int) -> int:
    """The plan step ``close_step`` (``None``: the last of ``T``) as an int in ``[0, T - 1]``."""
    return T - 1 if close_step is None else checks.check_int(name, close_step, 0, T - 1, "T - 1")


def _as_plan(
    plan: object, q_start: object, dt: float, close_step: int | None
) -> tuple[np.ndarray, np.ndarray, int, int]:
    if isinstance(plan, torch.Tensor):
        plan = plan.detach().cpu().double().numpy()
    if isinstance(q_start, torch.Tensor):
        q_start = q_start.detach().cpu().double().numpy()
    plan = np.asarray(plan, dtype=np.float64)
    q_start = np.asarray(q_start, dtype=np.float64)
    if plan.ndim != 2 or plan.shape[1] != 7 or plan.shape[0] < 1:
        raise ValueError(f"plan must have shape (T, 7) with T >= 1, got {plan.shape}")
    if q_start.shape != (7,):
        raise ValueError(f"q_start must have shape (7,), got {q_start.shape}")
    if not (np.isfinite(plan).all() and np.isfinite(q_start).all()):
        raise ValueError("plan and q_start must be finite")
    if checks.check_positive("dt", dt) < TIME_STEP * (1 - 1e-9):
        raise ValueError(f"dt must be at least one physics step of {TIME_STEP:.6g} s, got {dt!r}")
    T = plan.shape[0]
    return plan, q_start, _close_step("close_step", close_step, T), T


def run_trial(
    spec: ObjectSpec | str,
    plan: object,
    dt: float,
    *,
    q_start: object,
    close_step: int | None = None,
    object_position: Sequence[float] | None = None,
    object_yaw: float | None = None,
    seed: int = 0,
    perturbation: Perturbation | None = None,
    solver_reason: str | None = None,
    record_frames: bool = False,
    controller: Callable[[int, np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    disturbance: ObjectMove | Push | None = None,
) -> Verdict:
    """Execute one plan and score it.

    Args:
        spec: an :class:`ObjectSpec`, or a name or path for :func:`load_object`.
        plan: ``(T, 7)`` arm joint targets, one per ``dt`` seconds (tensor or array).
        dt: seconds per plan step, at least one physics step of 1/240 s; a dt that is not a
            whole number of physics steps keeps its timing on average (:func:`physics_steps`).
        q_start: ``(7,)`` the arm's configuration when the trial starts.
        close_step: the plan step after which the gripper closes (default: the last).
        object_position, object_yaw: the object frame's world pose (default: the spec's).
        seed: an int >= 0, seeds the perturbation (the physics itself is deterministic).
        perturbation: a :class:`Perturbation` of the object's pose, or ``None`` (off).
        solver_reason: a failed plan's reason: the trial is a ``solver`` failure, not run.
        record_frames: keep rendered frames (start, pre-grasp, grasp, lifted / opened).
        controller: closed loop (e.g. a :class:`torchgeom.control.TrialController`): called at the
            start of each plan step ``t`` as ``controller(t, q (7,), object_position (3,),
            object_quaternion (4,) (w, x, y, z))`` with the measured arm joints and the object's
            true pose, it returns that step's joint target ``(7,)`` in place of ``plan[t]`` (the
            lift then starts from the last target). None (default): the plan open loop.
        disturbance: an :class:`~torchgeom.sim.perturbations.ObjectMove` or
            :class:`~torchgeom.sim.perturbations.Push` drawn from ``seed`` and the close step, acting
            at the start of its plan step (the verdict's ``details["disturbance"]`` describes the
            draw), or None (default: none).

    Returns:
        A :class:`~torchgeom.sim.scoring.Verdict`.
    """
    if isinstance(spec, (str, os.PathLike)):
        spec = load_object(spec)
    if not isinstance(spec, ObjectSpec):
        raise TypeError(f"spec must be an ObjectSpec or an object name/path, got {type(spec).__name__}")
    plan, q0, close, T = _as_plan(plan, q_start, dt, close_step)
    seed = checks.check_int("seed", seed, 0)
    position = np.asarray(spec.position if object_position is None else object_position, dtype=np.float64)
    yaw = float(spec.yaw if object_yaw is None else object_yaw)
    if position.shape != (3,) or not np.isfinite(position).all():
        raise ValueError(f"object_position must be 3 finite numbers, got {object_position!r}")
    if not math.isfinite(yaw):
        raise ValueError(f"object_yaw must be a finite number of radians, got {object_yaw!r}")
    if solver_reason is not None:
        return Verdict(False, "solver", {"solver_reason": str(solver_reason)})
    if perturbation is not None:
        position, yaw = perturbation.perturb(position, yaw, np.random.default_rng(seed))
    if disturbance is not None and not isinstance(disturbance, (ObjectMove, Push)):
        raise TypeError(f"disturbance must be an ObjectMove, a Push or None, got {type(disturbance).__name__}")
    event = None if disturbance is None else disturbance.draw(seed, close, physics_steps(T, dt, TIME_STEP), TIME_STEP)
    try:
        return _simulate(spec, plan, float(dt), q0, close, position, yaw, record_frames, controller, event)
    except pybullet.error as error:
        return Verdict(False, "simulator", {"error": str(error)})


class _Recorder:
    """The object trajectory (one pose per plan step) and optional frames of a trial."""

    def __init__(self, scene: Scene, record_frames: bool) -> None:
        self.scene, self.record_frames = scene, record_frames
        self.poses: list[np.ndarray] = []
        self.lid_angles: list[float] = []
        self.frames: dict[str, np.ndarray] = {}

    def pose(self) -> None:
        p = self.scene.object_pose()
        self.poses.append(np.concatenate((p.position, p.quaternion)))
        if self.scene.spec is not None and self.scene.spec.hinge is not None:
            self.lid_angles.append(self.scene.lid_angle())

    def frame(self, label: str) -> None:
        if self.record_frames:
            from torchgeom.sim.render import render

            self.frames[label] = render(self.scene)


def physics_steps(T: int, dt: float, step_time: float) -> list[int]:
    """Physics steps of each of ``T`` plan steps of ``dt`` seconds: plan step ``t`` ends at the
    physics step nearest ``(t + 1) dt``, so the plan keeps its planned timing whether or not
    ``dt`` is a whole number of physics steps (recorded rates rarely are); ``dt >= step_time``."""
    T = checks.check_int("T", T, 1)
    dt, step_time = checks.check_positive("dt", dt), checks.check_positive("step_time", step_time)
    ends = [round((t + 1) * dt / step_time) for t in range(T)]
    return [b - a for a, b in zip([0] + ends[:-1], ends)]


def _simulate(
    spec: ObjectSpec,
    plan: np.ndarray,
    dt: float,
    q0: np.ndarray,
    close: int,
    position: np.ndarray,
    yaw: float,
    record_frames: bool,
    controller: Callable[[int, np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None,
    event: Moved | Pushed | None = None,
) -> Verdict:
    scene = _scene()
    scene.reset(spec, q0, position, yaw, visuals=record_frames)
    step_time = scene.world.time_step
    substeps = physics_steps(plan.shape[0], dt, step_time)
    rec = _Recorder(scene, record_frames)
    scene.step(round(SETTLE_TIME / step_time))
    start = scene.object_pose()
    rec.pose()
    rec.frame("start")
    lid = spec.task == "lid"
    lid_start = scene.lid_angle() if lid else 0.0
    # The pre-grasp frame's physics step (counted from the plan's start): PREGRASP_LEAD before the
    # closing, or the first if it closes sooner; a lead in whole plan steps was up to dt / 2 off.
    pregrasp = max(1, sum(substeps[: close + 1]) - round(PREGRASP_LEAD / step_time))
    stepped = 0  # physics steps of the plan so far
    max_force, on_lid, opening_steps = 0.0, 0, 0
    details: dict[str, Any] = {} if event is None else {"disturbance": event.describe()}
    previous = q0
    for t in range(plan.shape[0]):
        target = plan[t] if controller is None else _controlled_target(scene, controller, t)
        for k in range(1, substeps[t] + 1):
            scene.arm_targets(previous + (target - previous) * (k / substeps[t]))
            if event is not None and event.act(scene, stepped):
                start = scene.object_pose()  # knocks are measured from where the move put it
            scene.step()
            stepped += 1
            if stepped == pregrasp:
                rec.frame("pre-grasp")
            if t > close:
                max_force = max(max_force, scene.max_contact_force())
        previous = target
        rec.pose()
        if t > close and lid:
            opening_steps += 1
            # Either finger: the hinge holds the lid sideways, so when the hand is a millimetre
            # off centre the gear-coupled fingers press the tab from one side only.
            on_lid += any(scene.finger_contacts(link=0))
        if t == close:
            now = scene.object_pose()
            details["displacement"] = float(np.linalg.norm(now.position - start.position))
            details["rotation"] = _angle(now.quaternion, start.quaternion)
            if lid:
                details["lid_motion"] = abs(scene.lid_angle() - lid_start)
            scene.close_gripper()
            for _ in range(round(CLOSE_TIME / step_time)):
                scene.step()
                max_force = max(max_force, scene.max_contact_force())
            details["contacts_closed"] = scene.finger_contacts(link=0 if lid else None)
            details["finger_gap_closed"] = scene.finger_gap()
            rec.frame("grasp")
            # Decided already if the scorer fails the grasp as it stands at closing (collision
            # or missed): the lift and the hold would change nothing but the time spent.
            decided = None if lid else _closing_verdict(spec, details)
            if decided in ("collision", "missed"):
                return _ended(details, max_force, rec, decided)
    if lid:
        details |= {
            "lid_angle": scene.lid_angle(),
            "max_force": max_force,
            "contact_fraction": on_lid / opening_steps if opening_steps else 0.0,
        }
        rec.frame("opened")
        record = LidRecord(
            details["displacement"],
            details["rotation"],
            details["lid_motion"],
            details["contacts_closed"],
            details["contact_fraction"],
            max_force,
            details["lid_angle"],
        )
        success, reason = score_lid(spec.success, record)
    else:
        try:
            lift, lift_errors = _lift_path(previous)
        except IKFailure as error:
            details["lift_error"] = f"no straight lift from the plan's last pose: {error}"
            return _ended(details, max_force, rec, "unreachable")
        details |= lift_errors
        _lift(scene, previous, lift, rec)
        details["rise_lifted"] = float(scene.object_pose().position[2] - start.position[2])
        scene.step(round(spec.success["hold_time"] / step_time))
        rec.pose()
        end = scene.object_pose()
        details |= {
            "rise": float(end.position[2] - start.position[2]),
            "finger_gap": scene.finger_gap(),
            "contacts_end": scene.finger_contacts(),
        }
        rec.frame("lifted")
        record = GraspRecord(
            details["displacement"],
            details["rotation"],
            details["contacts_closed"],
            details["contacts_end"],
            details["rise"],
            details["rise_lifted"],
        )
        success, reason = score_grasp(spec.success, record)
    details["max_force"] = max_force
    details["object_trajectory"] = np.stack(rec.poses)
    if lid:
        details["lid_trajectory"] = np.array(rec.lid_angles)
    return Verdict(success, reason, details, rec.frames)


def _controlled_target(scene: Scene, controller: Callable, t: int) -> np.ndarray:
    """The controller's joint target ``(7,)`` for plan step ``t``, from the measured arm joints and
    the object's pose; ``ValueError`` unless it gives 7 finite numbers."""
    pose = scene.object_pose()
    target = np.asarray(
        controller(t, scene.world.joint_positions(scene.robot, ARM_JOINTS), pose.position, pose.quaternion),
        dtype=np.float64,
    )
    if target.shape != (7,) or not np.isfinite(target).all():
        raise ValueError(f"controller must return 7 finite joint targets at step {t}, got {target!r}")
    return target


def _closing_verdict(spec: ObjectSpec, details: dict[str, Any]) -> str:
    """:func:`score_grasp`'s reason for the grasp as it stands at closing (nothing lifted)."""
    record = GraspRecord(
        details["displacement"], details["rotation"], details["contacts_closed"], (False, False), 0.0, 0.0
    )
    return score_grasp(spec.success, record)[1]


def _ended(details: dict[str, Any], max_force: float, rec: _Recorder, reason: str) -> Verdict:
    """The failed verdict of a grasp trial stopped before its lift, for ``reason``."""
    details |= {"max_force": max_force, "object_trajectory": np.stack(rec.poses)}
    return Verdict(False, reason, details, rec.frames)


def _lift_path(q_last: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """Joint waypoints ``(LIFT_WAYPOINTS, 7)`` raising the hand straight up by :data:`LIFT` from its
    pose at ``q_last``, orientation kept, each within :data:`LIFT_ACCEPT` (raises ``IKFailure``
    where unreachable), and the worst waypoint's errors: ``lift_position_error`` (m) and
    ``lift_rotation_error`` (``||R - R_target||_F / sqrt 2``)."""
    panda = _panda()
    q = torch.as_tensor(q_last, dtype=torch.float64)
    position, rotation = panda.fk(q)
    heights = torch.linspace(LIFT / LIFT_WAYPOINTS, LIFT, LIFT_WAYPOINTS, dtype=torch.float64)
    positions = position + heights[:, None] * torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    path = cartesian_path(
        panda,
        q,
        positions,
        rotation.expand(LIFT_WAYPOINTS, 3, 3),
        accept=LIFT_ACCEPT,
        max_joint_jump=LIFT_MAX_JOINT_JUMP,
        **LIFT_TOLERANCES,
    )
    reached_p, reached_r = panda.fk(path)
    errors = {
        "lift_position_error": float((reached_p - positions).norm(dim=-1).max()),
        "lift_rotation_error": float(rotation_error(reached_r, rotation).max()),
    }
    return path.numpy(), errors


def _lift(scene: Scene, q_last: np.ndarray, path: np.ndarray, rec: _Recorder) -> None:
    """Track the lift waypoints over :data:`LIFT_TIME`."""
    per_waypoint = max(1, round(LIFT_TIME / len(path) / scene.world.time_step))
    previous = q_last
    for target in path:
        for k in range(1, per_waypoint + 1):
            scene.arm_targets(previous + (target - previous) * (k / per_waypoint))
            scene.step()
        previous = target
    rec.pose()


def _single_thread() -> None:
    """Worker set-up: the trial's small IK solves are fastest on one torch thread."""
    torch.set_num_threads(1)


def _trial_kwargs(job: tuple[Any, dict[str, Any]]) -> Verdict:
    args, kwargs = job
    return run_trial(*args, **kwargs)


def run_trials(
    spec: ObjectSpec | str,
    plans: object,
    dt: float,
    *,
    q_starts: object,
    close_steps: Sequence[int | None] | np.ndarray | int | None = None,
    seeds: Sequence[int] | np.ndarray | None = None,
    solver_reasons: Sequence[str | None] | None = None,
    perturbation: Perturbation | None = None,
    workers: int = 1,
) -> list[Verdict]:
    """:func:`run_trial` for a batch: ``plans (B, T, 7)``, ``q_starts (B, 7)``; per-trial
    ``close_steps`` (``(B,)``, or one int or ``None`` for all), ``seeds`` (``(B,)`` ints >= 0,
    default ``0..B-1``) and ``solver_reasons`` (``None`` where a plan converged). ``workers > 1``
    runs the trials in that many processes (started with ``spawn``: a calling script needs the
    ``if __name__ == "__main__":`` guard); the verdicts are the same as with one."""
    if isinstance(spec, (str, os.PathLike)):
        spec = load_object(spec)
    plans = (
        plans.detach().cpu().double().numpy()
        if isinstance(plans, torch.Tensor)
        else np.asarray(plans, dtype=np.float64)
    )
    if isinstance(q_starts, torch.Tensor):
        q_starts = q_starts.detach().cpu().double().numpy()
    q_starts = np.asarray(q_starts, dtype=np.float64)
    if plans.ndim != 3 or q_starts.shape != (plans.shape[0], 7):
        raise ValueError(f"plans must be (B, T, 7) and q_starts (B, 7), got {plans.shape} and {q_starts.shape}")
    B, T = plans.shape[:2]
    closes = [close_steps] * B if np.ndim(close_steps) == 0 else list(close_steps)  # one for all, or one each
    seeds = list(range(B)) if seeds is None else list(seeds)
    reasons = [None] * B if solver_reasons is None else list(solver_reasons)
    for name, values in (("close_steps", closes), ("seeds", seeds), ("solver_reasons", reasons)):
        if len(values) != B:
            raise ValueError(f"{name} must hold {B} entries (one per plan), got {len(values)}")
    closes = [_close_step(f"close_steps[{b}]", c, T) for b, c in enumerate(closes)]
    seeds = [checks.check_int(f"seeds[{b}]", s, 0) for b, s in enumerate(seeds)]
    workers = checks.check_int("workers", workers, 1)
    jobs = [
        (
            (spec, plans[b], dt),
            dict(
                q_start=q_starts[b],
                close_step=closes[b],
                seed=seeds[b],
                perturbation=perturbation,
                solver_reason=reasons[b],
            ),
        )
        for b in range(B)
    ]
    if workers == 1 or B == 1:
        return [_trial_kwargs(job) for job in jobs]
    with ProcessPoolExecutor(
        max_workers=min(workers, B), mp_context=get_context("spawn"), initializer=_single_thread
    ) as pool:
        return list(pool.map(_trial_kwargs, jobs))
