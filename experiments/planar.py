"""The 3-DoF planar arm experiments of the paper (sec. IV-A/B): shared set-up and trial loop.

A task supplies demonstrations (end-effector trajectories in the object frame, made by a
scripted teacher), object poses for the trials and a scorer; this module fits the skill,
reproduces it with the iLQR from random initial configurations (never a demonstration's:
demonstrations are task-space trajectories with no joint state) for each method, scores every
trial, logs it, and draws the figures.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from torch import Tensor
from tqdm import tqdm

from experiments.common import TrialLog, print_summary
from torchgeom import PlanarArm, Skill, ilqr, plotting, systems_2d
from torchgeom.control import residuals
from torchgeom.skill import DEFAULT_FLOOR, FUSION_FADE

F64 = torch.float64
ARM = PlanarArm([0.5, 0.4, 0.3], joint_limits=([-math.pi] * 3, [math.pi] * 3))
METHODS = {"M1": "system:0", "M2": "system:1", "selected": "selected", "fusion": "fusion"}


@dataclass
class Task:
    """One planar task.

    Attributes:
        name: key in ``summary.json``.
        positions, angles: demonstrations ``(M, T, 2)``, ``(M, T)`` in the object frame.
        n_phases: phases of the skill.
        object_poses: ``(generator, n) -> (positions (n, 2), angles (n,))`` of the object in
            the robot frame for ``n`` trials.
        score: ``(skill, q (T, 3), object position (2,), object angle ()) -> dict`` with at
            least ``"success"``, in the object frame.
    """

    name: str
    positions: Tensor
    angles: Tensor
    n_phases: int
    object_poses: Callable[[torch.Generator, int], tuple[Tensor, Tensor]]
    score: Callable[..., dict]


def arguments(description: str, default_out: str) -> argparse.ArgumentParser:
    """The shared command line of the planar experiments."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--trials", type=int, default=50, help="trials per method (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of demonstrations and trials")
    parser.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default {default_out})")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument(
        "--start", type=int, default=10,
        help="first step whose references count (default 10 of the planar tasks' 60 steps; the paper's 20 is for the Panda)",
    )  # fmt: skip
    parser.add_argument("--dt", type=float, default=0.1, help="integration step (default 0.1)")
    parser.add_argument("--control-weight", type=float, default=0.1, help="R = w I (default 0.1)")
    parser.add_argument("--max-iter", type=int, default=100, help="Gauss-Newton iterations (default 100)")
    parser.add_argument("--batch", type=int, default=25, help="trials solved at once (default 25)")
    parser.add_argument(
        "--criterion", choices=("logdet", "likelihood"), default="logdet",
        help="selection criterion of the skill (default logdet, the paper's)",
    )  # fmt: skip
    parser.add_argument("--references", choices=("stepwise", "blended"), default="stepwise", help="default stepwise (the paper's)")
    parser.add_argument(
        "--floor", type=float, nargs=2, default=list(DEFAULT_FLOOR), metavar=("LENGTH", "ANGLE"),
        help="covariance floor: a length relative to the demonstrations' RMS distance from the object and a "
        f"rotation in radians, the same pose spread in every system (default {DEFAULT_FLOOR[0]:g} {DEFAULT_FLOOR[1]:g})",
    )  # fmt: skip
    parser.add_argument("--no-floor", action="store_true", help="no covariance floor (then set --reg)")
    parser.add_argument("--reg", type=float, default=0.0, help="ridge in each system's own coordinates (default 0)")
    parser.add_argument(
        "--terminal-steps", type=int, default=0,
        help="last steps that take the terminal reference at the demonstrations' final states (default 0: the paper's)",
    )  # fmt: skip
    parser.add_argument(
        "--terminal-cov", choices=("phase", "final"), default="phase",
        help="covariance of the terminal steps: the phase references' (default) or the final states' own",
    )  # fmt: skip
    parser.add_argument(
        "--fade", type=float, default=None,
        help="fade length of residuals near singular charts, relative to the demonstrations' scale "
        f"(default {FUSION_FADE:g} for fusion, 0 otherwise)",
    )  # fmt: skip
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument(
        "--threads", type=int, default=1,
        help="torch intra-op threads (default 1: the planar problems are tiny, and extra threads "
        "slow batched small-matrix LAPACK calls by orders of magnitude on a loaded machine)",
    )  # fmt: skip
    return parser


def initial_states(g: torch.Generator, n: int) -> Tensor:
    """Random joint configurations ``(n, 3)``: shoulder in [0, pi], elbow and wrist in [-pi/2, pi/2]."""
    low = torch.tensor([0.0, -math.pi / 2, -math.pi / 2], dtype=F64)
    high = torch.tensor([math.pi, math.pi / 2, math.pi / 2], dtype=F64)
    return low + (high - low) * torch.rand(n, 3, dtype=F64, generator=g)


def run(task: Task, args: argparse.Namespace) -> dict:
    """Fit, reproduce, score, log and plot ``task``; returns the summary."""
    if args.trials < 1:
        raise SystemExit(f"--trials must be >= 1, got {args.trials}")
    torch.set_num_threads(args.threads)
    out = args.out
    skill = Skill.fit(
        task.positions, task.angles, systems_2d(), task.n_phases, criterion=args.criterion, references=args.references,
        floor=None if args.no_floor else tuple(args.floor), reg=args.reg, terminal_steps=args.terminal_steps,
        terminal_cov=args.terminal_cov,
    )  # fmt: skip
    print(skill.report())
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k not in ("out", "no_plots", "methods", "threads")}
    log = TrialLog(out, config)
    (out / "determinants.txt").write_text(skill.report() + "\n")
    g = torch.Generator().manual_seed(args.seed + 1)  # trials: a stream apart from the demonstrations'
    q0 = initial_states(g, args.trials)
    obj_pos, obj_angle = task.object_poses(g, args.trials)
    T = skill.n_steps

    def solve(method: str, idx: Tensor):
        residual, precision = skill.residual(ARM, METHODS[method], obj_pos[idx], obj_angle[idx], fade=args.fade)
        return ilqr(
            residual, q0[idx], T, args.dt, args.control_weight, precision,
            start=args.start, joint_limits=ARM.joint_limits, max_iter=args.max_iter, compute_gains=False,
        )  # fmt: skip

    for method in args.methods:
        todo = sorted(set(range(args.trials)) - log.done(task.name, method))
        for chunk in tqdm([todo[i : i + args.batch] for i in range(0, len(todo), args.batch)], desc=f"{task.name} {method}"):
            result = solve(method, torch.tensor(chunk))
            for j, i in enumerate(chunk):
                record = task.score(skill, result.q[j], obj_pos[i], obj_angle[i])
                log.append({"task": task.name, "method": method, "trial": i, **record,
                            "solver": result.reason[j], "cost": result.cost[j].item()})  # fmt: skip
    summary = log.summary()
    print_summary({task.name: summary[task.name]})
    if not args.no_plots:
        shown = torch.arange(min(4, args.trials))  # Fig. 2: a few initial states per method
        plans = {m: solve(m, shown).q for m in args.methods}
        figures = plotting.planar_figures(skill, ARM, q0[shown], obj_pos[shown], obj_angle[shown], plans, out, task.name)
        print("figures: " + ", ".join(str(f) for f in figures))
    return summary


def object_frame(q: Tensor, obj_pos: Tensor, obj_angle: Tensor) -> tuple[Tensor, Tensor]:
    """End-effector poses of states ``q (T, 3)`` in the object frame: position ``(T, 2)``, angle ``(T,)``."""
    return residuals.object_frame(*ARM.fk(q), obj_pos, obj_angle)


def wrap(angle: Tensor) -> Tensor:
    """Angles wrapped to ``[-pi, pi)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
