"""The scripted teacher: demonstrations like kinesthetic teaching, each checked in the simulator.

For every demonstration the teacher draws a grasp from the object's family (its ``[teacher]``
table), a start configuration around :data:`HOME`, a speed, and a smooth human-like deviation
of the hand's pose (``position_noise`` m of the grasp point between the fingertips and
``angle_noise`` deg of the hand about that point, along the whole path, faded in from the
start). The hand then moves start -> pre-grasp -> grasp along Cartesian paths with
minimum-jerk timing, turned into joint space by :func:`torchgeom.robots.ik.cartesian_path`
(each waypoint warm-started from the previous, so the arm never jumps between IK branches),
and dwells at the grasp. For a lid the fingers close on the lip and the hand follows the arc
about the hinge. Each demonstration is executed by :func:`torchgeom.sim.execute.run_trial` and
kept only if it succeeds; a failed one is drawn again (at most ``max_attempts`` in all).

Everything is a pure function of ``(spec, n_demos, seed)``: the same seed gives the same files.
The teacher is a data source: a skill is fitted on its recordings' object-frame poses only.
"""

from __future__ import annotations

import dataclasses
import math
import time
import zlib

import numpy as np
import torch

from torchgeom import checks
from torchgeom.recordings import SCHEMA_VERSION, Recording
from torchgeom.robots import Panda
from torchgeom.robots.ik import IKFailure, cartesian_path, rotation_vector
from torchgeom.rotations import matrix_to_quaternion, yaw_quaternion, yaw_rotation
from torchgeom.sim.families import GRASP_DEPTH, Family, Grasp, axis_rotations
from torchgeom.sim.objects import ObjectSpec, load_object

__all__ = [
    "HOME",
    "DT",
    "Attempt",
    "TeachResult",
    "teach",
    "run_teacher",
    "demonstrate",
    "replay",
    "demonstration_plan",
    "flipped",
]

#: The home configuration the starts are drawn around: the hand 0.5 m above the table, pointing down.
HOME = np.array([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, math.pi / 4])
#: Seconds per recorded step (12 physics steps of 1/240 s).
DT = 0.05
#: Share of the start -> grasp duration spent on the reach to the pre-grasp (the rest: the approach).
REACH_SHARE = 0.65
#: Correlation time of the human-like deviation (s) and the time over which it fades in.
NOISE_TIME = 0.4
NOISE_FADE = 0.6
#: Still time at the end of a lid's opening (s).
OPEN_HOLD = 0.5


@dataclasses.dataclass(frozen=True)
class Attempt:
    """One demonstration attempt: its index, its retry, the outcome and the reason: the replay's
    verdict reason (:data:`~torchgeom.sim.scoring.REASONS`), ``"ik"`` where the teacher found no
    path to follow (nothing executed), ``"unchecked"`` when not validated."""

    demo: int
    retry: int
    success: bool
    reason: str


@dataclasses.dataclass(frozen=True)
class TeachResult:
    """The kept recordings, every attempt (in order), and the wall time (s)."""

    recordings: list[Recording]
    attempts: list[Attempt]
    seconds: float

    @property
    def success_rate(self) -> float:
        """The teacher's own success: kept demonstrations over attempts executed in the simulator."""
        executed = [a for a in self.attempts if a.reason != "ik"]
        return sum(a.success for a in executed) / max(len(executed), 1)


def _min_jerk(n: int) -> np.ndarray:
    """``n`` phases in (0, 1] with minimum-jerk timing (zero speed and acceleration at both ends)."""
    s = np.arange(1, n + 1) / n
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _slerp(R0: np.ndarray, R1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotations ``(N, 3, 3)`` along the geodesic from ``R0`` to ``R1`` at phases ``s (N,)``."""
    delta = _log(R1 @ R0.T)
    return np.stack([_exp(si * delta) @ R0 for si in s])


def _exp(w: np.ndarray) -> np.ndarray:
    """The rotation ``(3, 3)`` of rotation vector ``w (3,)``."""
    angle = float(np.linalg.norm(w))
    return np.eye(3) if angle < 1e-12 else axis_rotations(w, np.array([angle]))[0]


def _log(R: np.ndarray) -> np.ndarray:
    """The rotation vector ``(3,)`` of ``R (3, 3)``."""
    return rotation_vector(torch.from_numpy(R)).numpy()


def _smooth_noise(n: int, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """``(n, 3)`` a smooth zero-mean deviation with standard deviation ``sigma`` per axis,
    faded in from 0 at the first step over :data:`NOISE_FADE` seconds."""
    width = NOISE_TIME / DT
    half = int(3 * width)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / width) ** 2)
    kernel /= np.sqrt((kernel**2).sum())  # unit variance of the filtered white noise
    white = rng.standard_normal((n + 2 * half, 3))
    smooth = np.stack([np.convolve(white[:, i], kernel, mode="valid") for i in range(3)], -1)
    fade = np.clip(np.arange(n) * DT / NOISE_FADE, 0, 1)
    fade = fade * fade * (3 - 2 * fade)
    return sigma * fade[:, None] * smooth


def _object_pose(spec: ObjectSpec) -> tuple[np.ndarray, np.ndarray]:
    """The object frame's nominal position ``(3,)`` and rotation ``(3, 3)``."""
    return np.asarray(spec.position, dtype=np.float64), yaw_rotation(spec.yaw).numpy()


def demonstration_plan(
    spec: ObjectSpec, grasp: Grasp, rng: np.random.Generator, robot: Panda | None = None
) -> tuple[np.ndarray, int]:
    """The joint trajectory ``(T, 7)`` of one demonstration of ``grasp`` and its close step.

    Draws the start, the speed and the deviation from ``rng``. Raises
    :class:`~torchgeom.robots.ik.IKFailure` when the path cannot be followed.
    """
    robot = robot or Panda()
    family: Family = spec.teacher
    lower, upper = (b.numpy() for b in robot.joint_limits)
    margin = 0.05 * (upper - lower)
    q_start = np.clip(HOME + family.start_noise * rng.standard_normal(7), lower + margin, upper - margin)
    duration = rng.uniform(*family.duration)
    n_reach = max(2, round(REACH_SHARE * duration / DT))
    n_approach = max(2, round((1 - REACH_SHARE) * duration / DT))
    n_dwell = max(1, round(family.dwell / DT))

    p_obj, R_obj = _object_pose(spec)
    p_grasp = p_obj + R_obj @ grasp.position
    R_grasp = R_obj @ grasp.rotation
    approach = R_obj @ grasp.approach
    p_pre = p_grasp - family.pregrasp_distance * approach
    p0, R0 = (x.numpy() for x in robot.fk(torch.from_numpy(q_start)))

    s = _min_jerk(n_reach)
    reach_p = p0 + s[:, None] * (p_pre - p0)
    reach_R = _slerp(R0, R_grasp, s)
    s = _min_jerk(n_approach)
    approach_p = p_pre + s[:, None] * (p_grasp - p_pre)
    positions = np.concatenate((reach_p, approach_p, np.repeat(p_grasp[None], n_dwell, 0)))
    rotations = np.concatenate((reach_R, np.repeat(R_grasp[None], n_approach + n_dwell, 0)))
    # Human-like deviation along the whole path (fading in from the start pose).
    n = positions.shape[0] + 1
    dp = _smooth_noise(n, rng, family.position_noise)[1:]
    dw = _smooth_noise(n, rng, math.radians(family.angle_noise))[1:]
    # Still at the grasp: the dwell holds the deviation reached on arrival.
    arrive = n_reach + n_approach - 1
    dp[arrive:], dw[arrive:] = dp[arrive], dw[arrive]
    # The hand turns about the grasp point between the fingertips (where a person's attention
    # is), so the angle deviation does not move the grasp point: ``dp`` alone does.
    points = positions + GRASP_DEPTH * rotations[:, :, 2] + dp
    rotations = np.stack([_exp(w) @ R for w, R in zip(dw, rotations)])
    positions = points - GRASP_DEPTH * rotations[:, :, 2]
    close_step = positions.shape[0]  # index in the plan, whose step 0 is the start
    if spec.task == "lid":
        if spec.hinge is None or grasp.open_angle is None:
            raise ValueError(f"{spec.source}: a lid demonstration needs a hinge and a 'hinge' teacher family")
        n_open = max(2, round(rng.uniform(*family.open_time) / DT))
        origin = p_obj + R_obj @ np.asarray(spec.hinge.position)
        axis = R_obj @ np.asarray(spec.hinge.axis)
        # The lid opens towards positive angles about the hinge axis (its lower limit is closed).
        angles = grasp.open_angle * _min_jerk(n_open)
        arc_p, arc_R = family.opening(
            grasp._replace(position=positions[-1], rotation=rotations[-1]), origin, axis, angles
        )
        n_hold = round(OPEN_HOLD / DT)
        positions = np.concatenate((positions, arc_p, np.repeat(arc_p[-1:], n_hold, 0)))
        rotations = np.concatenate((rotations, arc_R, np.repeat(arc_R[-1:], n_hold, 0)))
    q = cartesian_path(
        robot, torch.from_numpy(q_start), torch.from_numpy(positions), torch.from_numpy(rotations)
    ).numpy()
    plan = np.concatenate((q_start[None], q))
    if spec.task == "grasp":
        close_step = plan.shape[0] - 1
    return plan, close_step


def flipped(grasp: Grasp) -> Grasp:
    """The same grasp with the hand turned by pi about its approach (a parallel gripper is symmetric)."""
    return grasp._replace(rotation=grasp.rotation * np.array([-1.0, -1.0, 1.0]))


def _plan_either_way(spec: ObjectSpec, grasp: Grasp, rng: np.random.Generator, robot: Panda):
    """:func:`demonstration_plan` of ``grasp``, or of its flipped twin where the wrist's joint
    limit stops the first (as a person turns the hand the other way); ``None`` if neither works.
    Both tries see the same draws of ``rng``."""
    state = rng.bit_generator.state
    for candidate in (grasp, flipped(grasp)):
        rng.bit_generator.state = state
        try:
            return demonstration_plan(spec, candidate, rng, robot)
        except IKFailure:
            continue
    return None


def continuous_quaternions(quat: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(N, 4)`` with signs chosen so that consecutive ones lie in the same
    hemisphere (``q`` and ``-q`` are the same rotation; a series that flips between them looks
    like a jump of 2 pi to anything that differences it), the first with ``w >= 0``."""
    q = np.array(quat, dtype=np.float64)
    if len(q):
        turns = np.where(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0, -1.0, 1.0)
        signs = np.cumprod(np.concatenate(([-1.0 if q[0, 0] < 0 else 1.0], turns)))
        q *= signs[:, None]
    return q


def _recording(spec: ObjectSpec, plan: np.ndarray, close_step: int, robot: Panda) -> Recording:
    """The recording of a joint trajectory: hand poses by forward kinematics, in the object frame."""
    p_obj, R_obj = _object_pose(spec)
    p, R = (x.numpy() for x in robot.fk(torch.from_numpy(plan)))
    ee_p = (p - p_obj) @ R_obj  # R_obj^T (p - p_obj), row by row
    ee_R = R_obj.T @ R
    quat = continuous_quaternions(matrix_to_quaternion(torch.from_numpy(ee_R)).numpy())
    gripper = (np.arange(plan.shape[0]) >= close_step).astype(np.float64)
    obj_quat = yaw_quaternion(spec.yaw).numpy()
    return Recording(
        object_name=spec.name,
        time=np.arange(plan.shape[0]) * DT,
        joint_positions=plan,
        gripper=gripper,
        ee_position=ee_p,
        ee_quaternion=quat,
        object_position=p_obj.copy(),
        object_quaternion=obj_quat,
        schema_version=SCHEMA_VERSION,
    )


def replay(spec: ObjectSpec | str, recording: Recording, **options):
    """Execute a recording's joint trajectory with ``run_trial`` and return the ``Verdict``.

    A recording's step 0 is its start and ``close_step`` indexes the recording, while
    ``run_trial``'s plan begins with the first target after the start: the plan is
    ``joint_positions[1:]`` and its close step ``close_step - 1``. ``options`` go to ``run_trial``.
    """
    from torchgeom.sim.execute import run_trial

    close = recording.close_step
    if close is None or close < 1:
        raise ValueError(f"recording must close the gripper after its first step, got close_step {close}")
    return run_trial(
        spec, recording.joint_positions[1:], recording.dt, q_start=recording.start, close_step=close - 1, **options
    )


def demonstrate(
    spec: ObjectSpec, grasp: Grasp, rng: np.random.Generator, robot: Panda, validate: bool = True
) -> tuple[Recording | None, bool, str]:
    """One demonstration of ``grasp``: ``(recording, success, reason)``.

    The path is planned by :func:`demonstration_plan` (the hand turned the other way where the
    wrist stops it); ``(None, False, "ik")`` where neither way can be followed. With
    ``validate`` the recording is executed in the simulator and ``success`` and ``reason`` are
    its verdict's; without, they are ``True`` and ``"unchecked"``.
    """
    plan = _plan_either_way(spec, grasp, rng, robot)
    if plan is None:
        return None, False, "ik"
    recording = _recording(spec, *plan, robot)
    if not validate:
        return recording, True, "unchecked"
    verdict = replay(spec, recording)
    return recording, verdict.success, verdict.reason


def run_teacher(
    spec: ObjectSpec | str, n_demos: int = 6, seed: int = 0, *, max_attempts: int | None = None, validate: bool = True
) -> TeachResult:
    """Teach ``n_demos`` demonstrations of ``spec`` and report every attempt.

    Demonstration ``i`` first tries grasp ``i`` of one stratified draw of ``n_demos`` grasps
    (so they spread over the family's bands); a failed attempt (IK or simulator) is replaced by
    grasp ``i`` of a fresh draw, seeded by ``(seed, object, i, retry)`` (``object`` a CRC-32 of
    the object's name).

    Args:
        spec: an ``ObjectSpec`` with a ``[teacher]`` family, or an object name or path.
        n_demos: demonstrations to keep (an int >= 1).
        seed: the seed everything is drawn from (an int >= 0).
        max_attempts: cap on the attempts in all (default ``4 * n_demos``).
        validate: execute each demonstration with ``run_trial`` and keep only successes
            (turn off only to inspect paths; such recordings are unchecked).

    Raises:
        RuntimeError: fewer than ``n_demos`` succeeded within ``max_attempts``; the message
            lists the failure reasons.
    """
    spec = load_object(spec) if not isinstance(spec, ObjectSpec) else spec
    if not isinstance(spec.teacher, Family):
        raise ValueError(f"{spec.source}: the object has no [teacher] table, so the teacher cannot demonstrate it")
    n_demos = checks.check_int("n_demos", n_demos, 1)
    if max_attempts is None:
        max_attempts = 4 * n_demos
    max_attempts = checks.check_int("max_attempts", max_attempts, n_demos, low_name="n_demos")
    seed = checks.check_int("seed", seed, 0)
    robot = Panda()
    salt = zlib.crc32(spec.name.encode())  # each object its own starts and speeds for a seed
    started = time.perf_counter()
    attempts: list[Attempt] = []
    recordings: list[Recording] = []
    for i in range(n_demos):
        retry = 0
        while True:
            if len(attempts) >= max_attempts:
                reasons = ", ".join(f"demo {a.demo} retry {a.retry}: {a.reason}" for a in attempts if not a.success)
                raise RuntimeError(
                    f"teacher: {spec.name}: only {len(recordings)} of {n_demos} demonstrations succeeded in "
                    f"{max_attempts} attempts ({reasons})"
                )
            rng = np.random.default_rng([seed, salt, i, retry])
            # First tries share one stratified draw; a retry draws afresh, in the same band.
            grasps = spec.teacher.sample(n_demos, np.random.default_rng([seed, salt]) if retry == 0 else rng)
            recording, success, reason = demonstrate(spec, grasps[i], rng, robot, validate)
            attempts.append(Attempt(i, retry, success, reason))
            if not success:
                retry += 1
                continue
            recordings.append(recording)
            break
    return TeachResult(recordings, attempts, time.perf_counter() - started)


def teach(spec: ObjectSpec | str, n_demos: int = 6, seed: int = 0, **options) -> list[Recording]:
    """``n_demos`` demonstrations of ``spec``, each executed successfully in the simulator.

    A shorthand for ``run_teacher(spec, n_demos, seed, **options).recordings``.
    """
    return run_teacher(spec, n_demos, seed, **options).recordings
