"""The 3-DoF planar arm experiments of the paper (sec. IV-A/B): shared set-up and trial loop.

A task supplies demonstrations (end-effector trajectories in the object frame, made by a
scripted teacher), the object pose they were shown at, object poses for the trials and a
scorer; this module gives the demonstrations their joint states (the teacher's arm following
them at that pose, :func:`teach`), fits the skill, reproduces it with the iLQR from random
initial configurations (never a demonstration's own start) for each method, scores every
trial on the arm's whole motion (:func:`motion`), logs it, and draws the figures.

Two scales (``--scale``), geometrically similar set-ups:

- ``paper`` (default): links of 2, 2 and 1 units, as in the planar-arm scripts of the paper's
  group (RCFS); every length of the task is 4 times its metre-scale value. Table II's
  magnitudes (a Cartesian determinant of 3.2e1) imply positions of the order of units.
- ``metre``: links of 0.5, 0.4 and 0.3 m, the task lengths as written in the task modules.

The joints are continuous by default (``--joint-limits none``); ``--joint-limits pi`` bounds them
to [-pi, pi] (see :data:`JOINT_LIMITS`).

Randomness: the demonstrations of seed ``s`` come from a generator seeded with ``s``; trial
``i`` of seed ``s`` (initial configuration and object pose) from a generator of its own, so a
trial's set-up does not depend on ``--trials`` and a run can be extended with more trials or seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import torch
from torch import Tensor

from experiments.common import json_options
from torchgeom import PlanarArm, Skill, ilqr, plotting, systems_2d
from torchgeom.control import residuals
from torchgeom.control.warm_start import commands_through
from torchgeom.robots.ik import cartesian_path, solve_ik
from torchgeom.rotations import yaw_rotation
from torchgeom.skill import DEFAULT_FLOOR, FUSION_FADE, FUSION_POOL
from torchgeom.trials import (
    TrialLog,
    add_executor_arguments,
    executor_options,
    fingerprint,
    print_summary,
    run_sweep,
    trial_entropy,
    versions,
)

F64 = torch.float64
METHODS = {"M1": "system:0", "M2": "system:1", "selected": "selected", "fusion": "fusion"}
#: ``--joint-limits``: ``none`` (default) leaves every joint continuous, as the planar arm has no
#: self-collision and the paper's group's planar arm no limits; ``pi`` bounds every joint to
#: [-pi, pi] (a soft cost), the seam of the angle's representation rather than a stop: reaching
#: the grasp often needs a joint past it, and the plans then stall against the bound.
JOINT_LIMITS = {"none": None, "pi": ([-math.pi] * 3, [math.pi] * 3)}

#: Options that do not change any trial's result: left out of the fingerprint, so changing
#: them never blocks a resume. Every other option (including ones added later) counts.
NEUTRAL_OPTIONS = (
    "trials",
    "seeds",
    "out",
    "methods",
    "batch",
    "no_plots",
    "threads",
    "shown",
    "workers",
    "executor",
    "ray_address",
)
#: The configuration the teacher's inverse kinematics starts from (it picks the elbow's branch).
TEACHER_HOME = (math.pi / 2, -math.pi / 2, 0.0)
#: A trial start closer than this (rad, largest joint difference modulo a turn) to a
#: demonstration's start is drawn again, as ``torchgeom.recordings.sample_starts`` does.
MIN_START_DISTANCE = 1e-3
#: The scorers see the arm's motion between steps too, sampled so that no joint turns more than
#: this (rad) between samples: at most 2.5 cm of the paper-scale hand (links 5 units long), 0.6 cm
#: of the metre-scale one, a third of the tightest tolerance (the box's 2 cm, 8 cm at paper scale).
MOTION_RESOLUTION = 0.005
#: The taught warm starts' inverse kinematics (``cartesian_path``): each waypoint from the previous.
TAUGHT_IK = dict(max_step=0.1, max_iter=100)


@dataclass(frozen=True)
class Scale:
    """A length scale of the planar set-up: ``unit`` multiplies the task modules' lengths."""

    name: str
    unit: float
    links: tuple[float, ...]

    def arm(self, joint_limits: str = "none") -> PlanarArm:
        """The arm at this scale, with the :data:`JOINT_LIMITS` named ``joint_limits``."""
        return PlanarArm(list(self.links), joint_limits=JOINT_LIMITS[joint_limits])

    def describe(self) -> str:
        links = ", ".join(f"{x:g}" for x in self.links)
        return f"scale {self.name}: arm links {links}; task lengths x{self.unit:g} of the metre set-up"


SCALES = {"paper": Scale("paper", 4.0, (2.0, 2.0, 1.0)), "metre": Scale("metre", 1.0, (0.5, 0.4, 0.3))}


class Scorer(Protocol):
    """A task's success test: a frozen dataclass of the task's constants (lengths in the scale's units)."""

    def __call__(
        self, position: Tensor, angle: Tensor, object_position: Tensor, object_angle: Tensor, substeps: int
    ) -> dict:
        """Score the end effector's motion ``position (1 + T substeps, 2)``, ``angle (1 + T substeps,)``
        in the robot frame (:func:`motion`: index 0 the trial's start, index ``(t + 1) substeps``
        the state after step ``t``'s command) against the object at ``object_position (2,)``,
        ``object_angle ()``; returns at least ``"success"`` and ``"reason"`` (None on success)."""
        ...


@dataclass
class Task:
    """One planar task at one scale and seed.

    Attributes:
        name: key in ``summary.json``.
        positions, angles: demonstrations ``(M, T, 2)``, ``(M, T)`` in the object frame.
        n_phases: phases of the skill.
        object_poses: ``generator -> (position (2,), angle ())`` of the object in the robot frame.
        score: the scorer (its fields are the constants the fingerprint records).
        outline: the object in its frame for the figures: ``(points (n, 2), matplotlib line style)``.
        demo_pose: ``(position (2,), angle ())`` of the object in the robot frame when the teacher
            showed the demonstrations (the centre of ``object_poses``).
    """

    name: str
    positions: Tensor
    angles: Tensor
    n_phases: int
    object_poses: Callable[[torch.Generator], tuple[Tensor, Tensor]]
    score: Scorer
    outline: list[tuple[Tensor, str]]
    demo_pose: tuple[Tensor, Tensor]


def arguments(description: str, default_out: str) -> argparse.ArgumentParser:
    """The shared command line of the planar experiments."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--trials", type=int, default=50, help="trials per method and seed (default 50)")
    parser.add_argument(
        "--seeds",
        "--seed",
        type=int,
        nargs="+",
        default=[0, 1, 2, 3, 4],
        help="seeds of demonstrations and trials (default 0 1 2 3 4)",
    )
    parser.add_argument("--scale", choices=tuple(SCALES), default="paper", help="default paper (links 2, 2, 1 units)")
    parser.add_argument(
        "--joint-limits",
        choices=tuple(JOINT_LIMITS),
        default="none",
        help="none (default: continuous joints) or pi (every joint in [-pi, pi], a soft cost)",
    )
    parser.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default {default_out})")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument(
        "--track-from",
        type=int,
        default=10,
        help="first step whose references count (default 10 of the planar tasks' 60 steps; the paper's 20 is for the Panda)",
    )
    parser.add_argument("--dt", type=float, default=0.1, help="integration step (default 0.1)")
    parser.add_argument("--control-weight", type=float, default=0.1, help="R = w I (default 0.1)")
    parser.add_argument("--max-iter", type=int, default=100, help="Gauss-Newton iterations (default 100)")
    parser.add_argument(
        "--line-starts",
        type=int,
        default=0,
        help="starts besides the zero commands: joint-space lines of random direction, the same for every "
        "trial (see start_commands); each trial keeps its start of least cost (default 0)",
    )
    parser.add_argument(
        "--warm-starts",
        choices=("taught", "demos", "none"),
        default="taught",
        help="starts beside the zero commands: taught (default): each demonstration as the teacher shows it at the "
        "trial's object pose, reached from the trial's start before --track-from (taught_commands); demos: each "
        "demonstration's joint motion replayed from the trial's start (Skill.warm_start, shift fade); none",
    )
    parser.add_argument("--batch", type=int, default=25, help="trials solved at once (default 25)")
    parser.add_argument(
        "--criterion",
        choices=("logdet", "likelihood"),
        default="logdet",
        help="selection criterion of the skill (default logdet, the paper's)",
    )
    parser.add_argument(
        "--references", choices=("stepwise", "blended"), default="stepwise", help="default stepwise (the paper's)"
    )
    parser.add_argument(
        "--floor",
        type=float,
        nargs=2,
        default=list(DEFAULT_FLOOR),
        metavar=("LENGTH", "ANGLE"),
        help="covariance floor: a length relative to the demonstrations' RMS distance from the object and a "
        f"rotation in radians, the same pose spread in every system (default {DEFAULT_FLOOR[0]:g} {DEFAULT_FLOOR[1]:g})",
    )
    parser.add_argument("--no-floor", action="store_true", help="no covariance floor (then set --reg)")
    parser.add_argument("--reg", type=float, default=0.0, help="ridge in each system's own coordinates (default 0)")
    parser.add_argument(
        "--terminal-steps",
        type=int,
        default=0,
        help="last steps that take the terminal reference at the demonstrations' final states (default 0: the paper's)",
    )
    parser.add_argument(
        "--terminal-cov",
        choices=("phase", "final"),
        default="phase",
        help="covariance of the terminal steps: the phase references' (default) or the final states' own",
    )
    parser.add_argument(
        "--anchor",
        type=int,
        nargs=2,
        action="append",
        default=None,
        metavar=("STEP", "N"),
        help="a dwell reference: the N steps up to STEP hold the demonstrations' state at STEP (Skill.fit "
        "anchors; repeatable; default the task's: none for the grasp, the handle for the box)",
    )
    parser.add_argument("--no-anchor", action="store_true", help="no dwell references (not even a task's default)")
    parser.add_argument(
        "--anchor-cov",
        choices=("phase", "key"),
        default="phase",
        help="covariance of the anchored steps: the phase references' (default; the box: key) or the key states' own",
    )
    parser.add_argument(
        "--fade",
        type=float,
        default=None,
        help="fade length of residuals near singular charts, relative to the demonstrations' scale "
        f"(default {FUSION_FADE:g} for fusion, 0 otherwise)",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--shown", type=int, default=8, help="trials drawn per method in the figures (default 8)")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1: the planar problems are tiny, and extra threads "
        "slow batched small-matrix LAPACK calls by orders of magnitude on a loaded machine)",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="parallel solves and scorers (default 1; each on one thread)"
    )
    add_executor_arguments(parser)
    return parser


def initial_state(g: torch.Generator, avoid: Tensor | None = None) -> Tensor:
    """A random joint configuration ``(3,)``: shoulder in [0, pi], elbow and wrist in [-pi/2, pi/2]
    (the paper's planar trials start from random configurations), drawn again while it lies within
    :data:`MIN_START_DISTANCE` of one of the configurations ``avoid (M, 3)`` (the demonstrations' starts)."""
    low = torch.tensor([0.0, -math.pi / 2, -math.pi / 2], dtype=F64)
    high = torch.tensor([math.pi, math.pi / 2, math.pi / 2], dtype=F64)
    while True:
        q = low + (high - low) * torch.rand(3, dtype=F64, generator=g)
        if avoid is None or wrap(q - avoid).abs().amax(-1).min() >= MIN_START_DISTANCE:
            return q


def robot_frame(position: Tensor, angle: Tensor, obj_pos: Tensor, obj_angle: Tensor) -> tuple[Tensor, Tensor]:
    """Object-frame poses ``position (M, T, 2)``, ``angle (M, T)`` in the robot frame of objects at
    ``obj_pos (..., 2)``, ``obj_angle (...)``: ``(..., M, T, 2)``, ``(..., M, T)``."""
    rotation = yaw_rotation(obj_angle)[..., None, None, :2, :2]
    world = (rotation @ position[..., None])[..., 0] + obj_pos[..., None, None, :]
    return world, angle + obj_angle[..., None, None]


def teach(arm: PlanarArm, task: Task) -> Tensor:
    """The demonstrations' joint states ``(M, T, 3)``: the scripted teacher's arm following each
    demonstration with the object at ``task.demo_pose``, by inverse kinematics from
    :data:`TEACHER_HOME` at the first step, then along the path on that branch."""
    world, heading = robot_frame(task.positions, task.angles, *task.demo_pose)
    home = torch.tensor([TEACHER_HOME], dtype=F64)
    paths = []
    for p, a in zip(world, heading):
        first = solve_ik(arm, p[:1], a[:1], home, generator=torch.Generator().manual_seed(0))
        # The wrist passes near the base in some grasp approaches, where the shoulder turns fast.
        paths.append(cartesian_path(arm, first.q[0], p, a, max_joint_jump=math.pi / 2))
    return torch.stack(paths)


def taught_commands(
    arm: PlanarArm, task: Task, joints: Tensor, q0: Tensor, obj_pos: Tensor, obj_angle: Tensor, dt: float, start: int
) -> Tensor:
    """Warm starts ``(B, M, T, 3)``: each demonstration as the teacher would show it with the object
    at each trial's pose ``obj_pos (B, 2)``, ``obj_angle (B,)``, from step ``start`` (the first
    whose references count) on, reached from the trial's start ``q0 (B, 3)`` by a straight
    joint-space line over the steps before it.

    From ``start`` on, the states follow the demonstration's object-frame path carried to the
    trial's object, by inverse kinematics waypoint after waypoint from the teacher's own state
    ``joints (M, T, 3)`` at ``start`` (:func:`teach`), so on the teacher's branch and going round
    the object the way the demonstration goes. Best effort: a warm start need not be exact, so
    every waypoint is kept however far the IK ends from it (the solver refines the plan).
    Command ``u_t`` leads to the state compared with step ``t``'s reference, as in
    :func:`torchgeom.control.warm_start.demonstration_commands`.
    """
    B, (M, T) = q0.shape[0], task.angles.shape
    if not 0 <= start < T:
        raise ValueError(f"start must be in [0, {T}), got {start}")
    world, heading = robot_frame(task.positions[:, start:], task.angles[:, start:], obj_pos, obj_angle)
    # No waypoint is refused: the IK's two passes per waypoint turn a joint by at most this.
    any_jump = 2 * TAUGHT_IK["max_step"] * TAUGHT_IK["max_iter"]
    path = cartesian_path(
        arm,
        joints[:, start].expand(B, M, 3),
        world,
        heading,
        accept=(math.inf, math.inf),
        max_joint_jump=any_jump,
        **TAUGHT_IK,
    )
    s = torch.arange(1, start + 1, dtype=q0.dtype, device=q0.device) / (start + 1)
    line = q0[:, None, None] + s[:, None] * (path[:, :, :1] - q0[:, None, None])
    return commands_through(torch.cat((line, path), 2), q0, dt)  # (B, M, T, 3): the states after u_0 .. u_{T-1}


def motion(arm: PlanarArm, q0: Tensor, q: Tensor, resolution: float = MOTION_RESOLUTION) -> tuple[Tensor, Tensor, int]:
    """The end effector along a plan as the arm moves: the single integrator turns the joints at a
    constant rate through each step, so between states they move on a straight line.

    Args:
        q0: the trial's start ``(3,)``; q: the plan's states ``(T, 3)`` after each command.
        resolution: the largest joint turn (rad) between samples.

    Returns:
        ``position (1 + T K, 2)``, ``angle (1 + T K,)`` and ``K``, the samples per step (the same
        for every step, as many as the plan's largest step needs): index 0 is ``q0``, index
        ``(t + 1) K`` the state ``q[t]``.
    """
    states = torch.cat((q0[None], q))
    step = states.diff(dim=0)
    k = max(1, math.ceil(step.abs().max().item() / resolution))
    fraction = torch.arange(k, dtype=q.dtype, device=q.device) / k
    path = (states[:-1, None] + fraction[:, None] * step[:, None]).reshape(-1, q.shape[-1])
    return *arm.fk(torch.cat((path, q[-1:]))), k


def score_plan(task: Task, arm: PlanarArm, q0: Tensor, q: Tensor, obj_pos: Tensor, obj_angle: Tensor) -> dict:
    """``task.score`` of the arm's motion (:func:`motion`) from ``q0 (3,)`` through ``q (T, 3)``
    for the object at ``obj_pos (2,)``, ``obj_angle ()``."""
    return _score_job((task.score, arm, q0, q, obj_pos, obj_angle))


def trial_generator(seed: int, trial: int) -> torch.Generator:
    """The generator of trial ``trial`` of seed ``seed``, independent of every other trial's."""
    return torch.Generator().manual_seed(trial_entropy("planar trial", seed, trial) >> 1)


def trial_setups(task: Task, seed: int, n: int, avoid: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Initial configurations ``(n, 3)`` (none within :data:`MIN_START_DISTANCE` of ``avoid (M, 3)``,
    the demonstrations' starts), object positions ``(n, 2)`` and angles ``(n,)`` of trials ``0..n-1``."""
    q0, pos, ang = [], [], []
    for i in range(n):
        g = trial_generator(seed, i)
        q0.append(initial_state(g, avoid))
        p, a = task.object_poses(g)
        pos.append(p)
        ang.append(a)
    return torch.stack(q0), torch.stack(pos), torch.stack(ang)


@dataclass
class PlanarCell:
    """A batch of one method's trials of a seed, planned in one solve, each trial scored by the
    task's scorer (a :class:`torchgeom.trials.Cell` of :func:`torchgeom.trials.run_sweep`). It
    holds the task's name and scorer, not the task, whose ``object_poses`` need not pickle: the
    cell and its jobs travel to the workers."""

    name: str  #: the task's
    score: Scorer  #: the task's
    skill: Skill
    arm: PlanarArm
    method: str
    seed: int
    trials: Tensor  #: (B,) long, the trial indices
    q0: Tensor  #: (B, 3)
    obj_pos: Tensor  #: (B, 2)
    obj_angle: Tensor  #: (B,)
    u_init: Tensor | None  #: (B, S, T, 3) warm starts, or None
    args: argparse.Namespace

    @property
    def label(self) -> str:
        return f"{self.name} seed {self.seed} {self.method}"

    def __len__(self) -> int:
        return len(self.trials)

    def plan(self):
        return solve(self.skill, self.arm, self.method, self.q0, self.obj_pos, self.obj_angle, self.args, self.u_init)

    def jobs(self, result, seconds: float) -> list:
        return [
            (
                {
                    "task": self.name,
                    "method": self.method,
                    "seed": self.seed,
                    "trial": int(i),
                    "solver": result.reason[j],
                    "cost": result.cost[j].item(),
                },
                (_score_job, (self.score, self.arm, self.q0[j], result.q[j], self.obj_pos[j], self.obj_angle[j])),
            )
            for j, i in enumerate(self.trials.tolist())
        ]


def _score_job(job: tuple[Scorer, PlanarArm, Tensor, Tensor, Tensor, Tensor]) -> dict:
    """The score of one trial ``(score, arm, q0, q, obj_pos, obj_angle)`` (:func:`score_plan`)."""
    score, arm, q0, q, obj_pos, obj_angle = job
    position, angle, substeps = motion(arm, q0, q)
    return score(position, angle, obj_pos, obj_angle, substeps)


def result_config(args: argparse.Namespace) -> dict:
    """The options that determine a trial's result, JSON-able."""
    return json_options(args, NEUTRAL_OPTIONS)


def run(make_task: Callable[[Scale, int], Task], args: argparse.Namespace) -> dict:
    """Fit, reproduce, score, log and plot a task for every seed; returns the summary.

    Args:
        make_task: ``(scale, seed) -> Task``.
        args: parsed :func:`arguments`.
    """
    for name in ("trials", "batch", "shown"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    if any(s < 0 for s in args.seeds):
        raise SystemExit(f"--seeds must be >= 0, got {args.seeds}")
    executor = executor_options(args)  # before any work: a wrong --ray-address fails here
    torch.set_num_threads(args.threads)
    scale = SCALES[args.scale]
    arm = scale.arm(args.joint_limits)
    print(f"{scale.describe()}; joint limits: {args.joint_limits}")
    log = TrialLog(args.out)
    config = result_config(args)
    reports = [f"{scale.describe()}; joint limits: {args.joint_limits}"]
    for seed in dict.fromkeys(args.seeds):  # in order, without repeats
        task = make_task(scale, seed)
        joints = teach(arm, task)
        skill = fit_skill(task, args, joints)
        reports.append(f"seed {seed}\n{skill.report()}")
        print(reports[-1])
        constants = {
            "scorer": type(task.score).__name__,
            **dataclasses.asdict(task.score),
            "motion_resolution": MOTION_RESOLUTION,
            "fusion_pool": FUSION_POOL,
        }
        log.register(
            f"{task.name} seed {seed}",
            {**config, "seed": seed},
            fingerprint(config, seed, task.positions, task.angles, joints, constants, versions()),
        )
        q0, obj_pos, obj_angle = trial_setups(task, seed, args.trials, avoid=joints[:, 0])
        starts = initial_commands(skill, arm, task, q0, obj_pos, obj_angle, args)
        cells = []
        for method in args.methods:
            todo = sorted(set(range(args.trials)) - log.done(task=task.name, method=method, seed=seed))
            for k in range(0, len(todo), args.batch):
                idx = torch.tensor(todo[k : k + args.batch], dtype=torch.long)
                cells.append(
                    PlanarCell(
                        task.name,
                        task.score,
                        skill,
                        arm,
                        method,
                        seed,
                        idx,
                        q0[idx],
                        obj_pos[idx],
                        obj_angle[idx],
                        None if starts is None else starts[idx],
                        args,
                    )
                )
        run_sweep(cells, log, executor)
        if seed == args.seeds[0] and not args.no_plots:
            figures = draw(task, skill, arm, args, q0, obj_pos, obj_angle, starts)
            print("figures: " + ", ".join(str(f) for f in figures))
    (args.out / "determinants.txt").write_text("\n\n".join(reports) + "\n")
    summary = log.summary()
    print(reports[0])
    print_summary({task.name: summary[task.name]})
    return summary


def fit_skill(task: Task, args: argparse.Namespace, joints: Tensor) -> Skill:
    """The task's skill as the command line ``args`` sets it, with the teacher's joint states
    ``joints (M, T, 3)`` (:func:`teach`) for the warm starts."""
    return Skill.fit(
        task.positions,
        task.angles,
        systems_2d(),
        task.n_phases,
        criterion=args.criterion,
        references=args.references,
        floor=None if args.no_floor else tuple(args.floor),
        reg=args.reg,
        terminal_steps=args.terminal_steps,
        terminal_cov=args.terminal_cov,
        anchors=anchors(args),
        anchor_cov=args.anchor_cov,
        joint_states=joints,
    )


def anchors(args: argparse.Namespace) -> list[tuple[int, int]]:
    """The ``(step, n)`` dwell references of ``--anchor`` (none with ``--no-anchor``)."""
    return [] if args.no_anchor else [(step, n) for step, n in args.anchor or ()]


def solve(
    skill: Skill,
    arm: PlanarArm,
    method: str,
    q0: Tensor,
    obj_pos: Tensor,
    obj_angle: Tensor,
    args: argparse.Namespace,
    u_init: Tensor | None = None,
):
    """The iLQR plans of ``method`` from ``q0 (B, 3)`` for objects ``(B, 2)``, ``(B,)``, from the
    starts ``u_init (B, S, T, 3)`` (:func:`initial_commands`; None: the zero commands)."""
    residual, precision = skill.residual(arm, METHODS[method], obj_pos, obj_angle, fade=args.fade)
    return ilqr(
        residual,
        q0,
        skill.n_steps,
        args.dt,
        args.control_weight,
        precision,
        track_from=args.track_from,
        joint_limits=arm.joint_limits,
        max_iter=args.max_iter,
        compute_gains=False,
        u_init=u_init,
    )


def initial_commands(
    skill: Skill, arm: PlanarArm, task: Task, q0: Tensor, obj_pos: Tensor, obj_angle: Tensor, args: argparse.Namespace
) -> Tensor | None:
    """The starts ``(B, S, T, 3)`` of trials from ``q0 (B, 3)`` with objects at ``obj_pos (B, 2)``,
    ``obj_angle (B,)``: the zero commands, ``--line-starts`` joint-space lines (:func:`start_commands`),
    then one start per demonstration: with ``--warm-starts taught`` the demonstration shown at the
    trial's object (:func:`taught_commands`), with ``demos`` its joint motion replayed from the
    trial's start (:meth:`Skill.warm_start`). None for the zero commands alone."""
    if not args.line_starts and args.warm_starts == "none":
        return None
    commands = start_commands(q0, skill.n_steps, args.dt, args.line_starts)
    if args.warm_starts == "taught":
        warm = taught_commands(arm, task, skill.joint_states, q0, obj_pos, obj_angle, args.dt, args.track_from)
    elif args.warm_starts == "demos":
        warm = skill.warm_start(q0, args.dt)
    else:
        return commands
    return torch.cat((commands, warm), 1)


def start_commands(q0: Tensor, horizon: int, dt: float, n: int, spread: float = 1.0) -> Tensor:
    """Initial commands ``(B, 1 + n, T, D)``: the zero commands, then ``n`` straight joint-space
    lines to ``q0 + theta`` at constant velocity, ``theta ~ U(-spread, spread)^D`` drawn once from
    a fixed seed: the same starts for every trial, so that a trial's plan does not depend on the
    batch it is solved in (the solver's own ``n_warm_starts`` draws per row of the batch)."""
    B, D = q0.shape
    theta = spread * (2 * torch.rand(n, D, generator=torch.Generator().manual_seed(0), dtype=F64) - 1)
    lines = (theta.to(q0) / (horizon * dt))[:, None].expand(n, horizon, D)
    return torch.cat((q0.new_zeros(1, horizon, D), lines)).expand(B, 1 + n, horizon, D)


def draw(
    task: Task,
    skill: Skill,
    arm: PlanarArm,
    args,
    q0: Tensor,
    obj_pos: Tensor,
    obj_angle: Tensor,
    starts: Tensor | None,
) -> list[Path]:
    """Fig. 1 (Gaussians), Fig. 2 (paths of the first ``--shown`` trials per method in the object
    frame, marked by the scorer) and Fig. 3's bottom left (M1's and M2's paths coloured by
    phase) into ``--out``; ``starts`` are the trials' :func:`initial_commands`."""
    shown = torch.arange(min(args.shown, args.trials))
    paths, successes, final_arms = {}, {}, {}
    for method in args.methods:
        q = solve(
            skill,
            arm,
            method,
            q0[shown],
            obj_pos[shown],
            obj_angle[shown],
            args,
            None if starts is None else starts[shown],
        ).q
        position, angle = arm.fk(q)  # (n, T, 2), (n, T)
        paths[method] = residuals.object_frame(position, angle, obj_pos[shown], obj_angle[shown])[0]
        successes[method] = [
            bool(score_plan(task, arm, q0[j], q[j], obj_pos[j], obj_angle[j])["success"]) for j in shown.tolist()
        ]
        # The final arm of the first trial, in its object's frame: base, joints and tip.
        links = arm.link_positions(q[0, -1])
        final_arms[method] = residuals.object_frame(
            links, torch.zeros(links.shape[0], dtype=F64), obj_pos[0], obj_angle[0]
        )[0]
    out, name = args.out, task.name
    pair = {m: paths[m] for m in ("M1", "M2") if m in paths} or paths  # the paper's Fig. 3 compares M1 and M2
    demos = skill.demonstrations[0]
    return [
        plotting.planar_gaussians(skill, demos, out / f"{name}_gaussians.png"),
        plotting.planar_paths(
            paths, successes, final_arms, demos, task.outline, out / f"{name}_reproductions.png", args.track_from
        ),
        plotting.planar_phase_paths(skill, pair, successes, task.outline, out / f"{name}_phases.png", args.track_from),
    ]


def object_frame(position: Tensor, angle: Tensor, obj_pos: Tensor, obj_angle: Tensor) -> tuple[Tensor, Tensor]:
    """Robot-frame end-effector poses ``(T, 2)``, ``(T,)`` in the object frame."""
    return residuals.object_frame(position, angle, obj_pos, obj_angle)


def wrap(angle: Tensor) -> Tensor:
    """Angles wrapped to ``[-pi, pi)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def circle(radius: float, start: float = 0.0, stop: float = 2 * math.pi, n: int = 64) -> Tensor:
    """Points ``(n, 2)`` of an arc of ``radius`` about the origin from angle ``start`` to ``stop``."""
    a = torch.linspace(start, stop, n, dtype=F64)
    return radius * torch.stack((a.cos(), a.sin()), -1)
