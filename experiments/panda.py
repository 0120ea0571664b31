"""Shared machinery of the Panda experiments (Table I and the box opening), scored by physics.

Per object: teach (or load) the demonstrations, fit the skill, draw the trials' set-ups,
plan every trial of a method in one batched iLQR solve, execute each plan in PyBullet and
log each verdict as it comes (:class:`experiments.common.TrialLog`), so a killed sweep resumes
where it stopped and a sweep of another configuration is refused.

Trial ``i`` of seed ``s`` of an object draws its start from the Gaussian of the demonstrations'
start configurations (:func:`torchgeom.recordings.sample_starts`, never a demonstration's own
start) and, with ``--object-noise``, the object's pose, from a generator of its own: the set-up
does not depend on ``--trials`` or on the method, so every method sees the same trials.

Outputs in ``--out``: ``demos/NAME/`` (the recordings and the teacher's report), ``trials.jsonl``,
``config.json``, ``summary.json``, ``plans/NAME__METHOD.npz`` (per trial: id, start, object pose,
seed, plan, close step), ``determinants.txt``, ``timing.json`` and the table and figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm

from experiments.common import TrialLog, fingerprint, versions
from torchgeom import Panda, Skill, demonstrations, ilqr, systems_3d
from torchgeom.control.ilqr import NO_PLAN
from torchgeom.skill import DEFAULT_FLOOR, FUSION_FADE, FUSION_POOL
from torchgeom.modes import find_modes
from torchgeom.rotations import HALF_TURN, yaw_rotation
from torchgeom.recordings import Recording, load_recordings, object_frame_poses, sample_starts
from torchgeom.sim import ObjectSpec, Perturbation, load_object, run_trial
from torchgeom.sim.execute import CLOSE_TIME, LIFT, LIFT_TIME, SETTLE_TIME
from torchgeom.sim.teacher import DT

#: Table I's methods: one system each (the paper's baselines), the paper's selection, fusion.
STRATEGIES = {"M1": "system:0", "M2": "system:1", "M3": "system:2", "selected": "selected", "fusion": "fusion"}
#: ``selected`` under the likelihood criterion, run where it selects otherwise than ``logdet``.
LIKELIHOOD = "selected:likelihood"
SYSTEM_LABELS = ("M1", "M2", "M3")

#: The solver and skill settings, the same for every method and object: those that worked in
#: the project's first end-to-end trial (blended references, since stepwise ones jump between
#: phase means and knock objects over; R = 0.1 I; references from step 20, the paper's; 100
#: Gauss-Newton iterations; the demonstrations' joint motions as the starts), checked, not
#: varied, on a 4-trial pilot on the cracker box before the sweeps.
SETTINGS = {
    "demonstrations": 6,
    "phases": 4,
    "references": "blended",
    "floor": "default",
    "reg": 0.0,
    "terminal_steps": 0,
    "control_weight": 0.1,
    "start_step": 20,
    "max_iter": 100,
    "warm_start": "demonstrations (fade)",
    "fusion_fade": FUSION_FADE,
    "fusion_pool": FUSION_POOL,
    "grasp_orientation": "one per system",
    "modes": "approach",
    "dt": DT,
}
#: The fixes that ``--undo`` takes back, one or more per run (an ablation), each with the
#: settings it puts in place of :data:`SETTINGS`' (recorded in ``config.json``, so runs that undo
#: different fixes never share a log). ``floor``: no physical floor, the ridge the library used
#: before it (1e-6 in each system's own coordinates); ``fade``: fused residuals keep their full
#: weight at their charts' singular sets; ``warm-start``: the solver starts from zero commands;
#: ``grasp-orientation``: the demonstrations keep the finger order they were taught in; ``modes``:
#: one skill of every demonstration, however they group (:func:`grasp_modes`).
UNDO = {
    "floor": {"floor": "none", "reg": 1e-6},
    "fade": {"fusion_fade": 0.0},
    "warm-start": {"warm_start": "zero commands"},
    "grasp-orientation": {"grasp_orientation": "as taught"},
    "modes": {"modes": "one"},
}
#: ``--object-noise``: the object's position uniform in a disc of this radius (m) about its
#: nominal place, its yaw uniform within this many degrees of its nominal yaw.
OBJECT_NOISE = (0.05, 30.0)

# -- set-up ------------------------------------------------------------------------------
def arguments(description: str, default_out: str, default_objects: Sequence[str], noise_help: str) -> argparse.ArgumentParser:
    """The shared command line of the Panda experiments."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--objects", default=",".join(default_objects), help=f"comma-separated (default {','.join(default_objects)})")
    parser.add_argument("--object-spec", type=Path, action="append", default=[], help="an object file (TOML) of your own; repeatable")
    parser.add_argument("--methods", default=",".join(STRATEGIES), help=f"comma-separated from {','.join(STRATEGIES)} (default all)")
    parser.add_argument("--trials", type=int, default=50, help="trials per object and method (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the trials (default 0)")
    parser.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default {default_out})")
    parser.add_argument("--workers", type=int, default=1, help="parallel simulator processes (default 1)")
    parser.add_argument("--object-noise", action="store_true", help=noise_help)
    parser.add_argument("--phases", type=int, default=SETTINGS["phases"], help=f"phases of the skill (default {SETTINGS['phases']}, the paper's)")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--undo", action="append", choices=list(UNDO), default=[],
                        help="take back one of the library's fixes (an ablation; repeatable): " + "; ".join(
                            f"{k}: {', '.join(f'{a} {b}' for a, b in v.items())}" for k, v in UNDO.items()))  # fmt: skip
    return parser


def settings(undo: Sequence[str] = ()) -> dict:
    """:data:`SETTINGS` with the fixes named in ``undo`` (keys of :data:`UNDO`) taken back."""
    unknown = [u for u in undo if u not in UNDO]
    if unknown:
        raise ValueError(f"undo: unknown {unknown}; choose from {list(UNDO)}")
    out = dict(SETTINGS)
    for u in undo:
        out.update(UNDO[u])
    return out


def parse_lists(args: argparse.Namespace) -> tuple[list[ObjectSpec], list[str]]:
    """The object specs and methods named on the command line (errors name the option)."""
    names = [n for n in args.objects.split(",") if n]
    specs = [load_object(n) for n in names] + [load_object(p) for p in args.object_spec]
    if not specs:
        raise SystemExit("--objects / --object-spec: no object given")
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in STRATEGIES]
    if unknown or not methods:
        raise SystemExit(f"--methods: unknown {unknown or 'empty list'}; choose from {','.join(STRATEGIES)}")
    if args.trials < 1 or args.workers < 1:
        raise SystemExit(f"--trials and --workers must be >= 1, got {args.trials} and {args.workers}")
    return specs, list(dict.fromkeys(methods))


def teach_or_load(spec: ObjectSpec, out: Path, seed: int) -> tuple[list[Recording], float]:
    """The object's demonstrations from ``out/demos/NAME`` (taught there first if missing) and
    the teaching time spent now (s; 0 when loaded)."""
    from experiments.teach import teach_object

    folder = out / "demos" / spec.name
    report = folder / "teacher.json"
    if report.exists() and json.loads(report.read_text()).get("seed") == seed:
        return load_recordings(folder, spec.name), 0.0
    started = time.perf_counter()
    teach_object(spec, out / "demos", SETTINGS["demonstrations"], seed)
    return load_recordings(folder, spec.name), time.perf_counter() - started


def skill_frame(spec: ObjectSpec) -> tuple[np.ndarray, np.ndarray]:
    """The frame the skill's systems are attached to, in the object frame: ``(origin (3,),
    rotation (3, 3))``. The object frame itself, except for a hinged object: the hinge's
    frame, its z axis along the hinge axis (the cylindrical system's axis, about which the
    lid turns), its x axis the object's x made orthogonal to it."""
    if spec.hinge is None:
        return np.zeros(3), np.eye(3)
    z = np.asarray(spec.hinge.axis, dtype=np.float64)
    z = z / np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:  # a hinge along the object's x: take its y instead
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x = x / np.linalg.norm(x)
    return np.asarray(spec.hinge.position, dtype=np.float64), np.stack((x, np.cross(z, x), z), -1)


def aligned(recordings: Sequence[Recording], frame: tuple[np.ndarray, np.ndarray] | None = None,
            demos: Sequence[int] | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:  # fmt: skip
    """The recordings' object-frame poses and joint states, aligned in time at the gripper's
    closing: each recording's steps up to its close step are resampled to a common number of
    steps, and so are its steps after it, so that every demonstration closes at the same step.

    Returns positions ``(M, T, 3)``, rotations ``(M, T, 3, 3)`` (in ``frame``, a
    :func:`skill_frame`; default the object frame), joint states ``(M, T, 7)`` and the common
    close step. (A grasp closes at its last step: the plain resampling.) ``demos``: only these
    recordings' rows, on the time base of all of them (so that every mode's skill has the same
    steps and close step); default all.
    """
    positions, rotations = object_frame_poses(recordings)
    if frame is not None:
        origin, R = (torch.from_numpy(x) for x in frame)
        positions = [(p - origin) @ R for p in positions]
        rotations = [R.T @ r for r in rotations]
    joints = [torch.from_numpy(r.joint_positions) for r in recordings]
    closes = [r.close_step for r in recordings]
    before = max(closes) + 1
    after = max(r.n_steps - c for r, c in zip(recordings, closes))  # steps from the close step on
    parts = [(slice(None, c + 1), before) for c in closes], [(slice(c, None), after) for c in closes]
    out = []
    for segments in parts[: 1 if after == 1 else 2]:
        p, R = demonstrations.prepare([x[s] for x, (s, _) in zip(positions, segments)],
                                      [x[s] for x, (s, _) in zip(rotations, segments)], segments[0][1])  # fmt: skip
        q = torch.stack([demonstrations._resample(x[s], n) for x, (s, n) in zip(joints, segments)])
        out.append((p, R, q))
    if len(out) == 2:  # the close step is shared by both parts: keep it once
        out[1] = tuple(x[:, 1:] for x in out[1])
    p, R, q = (torch.cat(xs, 1) for xs in zip(*out))
    if demos is not None:
        p, R, q = (x[list(demos)] for x in (p, R, q))
    return p, R, q, before - 1


def fit(recordings: Sequence[Recording], criterion: str = "logdet", phases: int = SETTINGS["phases"],
        frame: tuple[np.ndarray, np.ndarray] | None = None, close_anchor: dict | None = None,
        undo: Sequence[str] = (), demos: Sequence[int] | None = None) -> Skill:  # fmt: skip
    """The skill of :data:`SETTINGS` (with the fixes in ``undo`` taken back, :func:`settings`)
    fitted to the recordings' poses in ``frame`` (a :func:`skill_frame`, default the object
    frame), aligned at the gripper's closing (:func:`aligned`), every demonstration brought to
    one grasp orientation at closing in each system (``Skill.fit``'s ``symmetry``: a parallel
    gripper's grasp is the same after a half turn about its approach); ``skill.close_step`` is its close step,
    ``skill.frame`` the frame. ``close_anchor`` ``{"steps": n, "cov": "phase" | "key"}``: the
    ``n`` steps up to the close step hold the demonstrations' state at closing
    (``Skill.fit(anchors=...)``); default none. ``demos``: fit these recordings only (a mode,
    :func:`fit_modes`), on the time base of all of them; default all."""
    config = settings(undo)
    frame = (np.zeros(3), np.eye(3)) if frame is None else frame
    positions, rotations, joints, close = aligned(recordings, frame, demos)
    symmetry = {"symmetry": HALF_TURN, "symmetry_step": close} if config["grasp_orientation"] != "as taught" else {}
    anchor = {}
    if close_anchor is not None:
        anchor = {"anchors": [(close, close_anchor["steps"])], "anchor_cov": close_anchor["cov"]}
    skill = Skill.fit(
        positions, rotations, systems_3d(), phases, references=config["references"],
        floor=None if config["floor"] == "none" else DEFAULT_FLOOR, reg=config["reg"],
        terminal_steps=config["terminal_steps"], criterion=criterion, joint_states=joints, **anchor, **symmetry,
    )  # fmt: skip
    skill.close_step, skill.frame = close, frame
    return skill


#: The fewest demonstrations a mode may hold: three, half of the six taught, so that a mode's
#: spread is not a single segment between two demonstrations. (Six draws of one unimodal cloud
#: split by gaps of chance in 12-40 % of draws with two a mode, 3-13 % with three: docs/method.md.)
MODE_MIN_SIZE = 3


def grasp_modes(recordings: Sequence[Recording], frame: tuple[np.ndarray, np.ndarray] | None = None) -> torch.Tensor:
    """The mode of each recording, ``(M,)`` long (:func:`torchgeom.modes.find_modes`, at least
    :data:`MODE_MIN_SIZE` demonstrations a mode): grouped by the direction the hand approaches
    in when the gripper closes (its z axis at the close step, in ``frame``, a :func:`skill_frame`).
    Grasps that differ by a translation at one approach (offsets on a box's face) average to a
    grasp; grasps from directions apart (a can's left and right front) average to a direction
    between them, which no demonstration holds, and to a position inside the ring of their
    positions. Unit vectors: a chord is ``2 sin(angle / 2)``, so the rule is on angles alone."""
    _, rotations, _, close = aligned(recordings, frame)
    return find_modes(rotations[:, close, :, 2], min_size=MODE_MIN_SIZE)


def fit_modes(recordings: Sequence[Recording], criterion: str = "logdet", phases: int = SETTINGS["phases"],
              frame: tuple[np.ndarray, np.ndarray] | None = None, close_anchor: dict | None = None,
              undo: Sequence[str] = ()) -> list[Skill]:  # fmt: skip
    """One :func:`fit` per mode of the recordings (:func:`grasp_modes`; one of them all with
    ``--undo modes``), on one time base; ``skill.demos`` lists each mode's recordings. A single
    mode is the plain :func:`fit` of every recording."""
    one = settings(undo)["modes"] == "one"
    labels = torch.zeros(len(recordings), dtype=torch.long) if one else grasp_modes(recordings, frame)
    skills = []
    for k in range(int(labels.max()) + 1):
        demos = torch.nonzero(labels == k).flatten().tolist()
        skills.append(fit(recordings, criterion, phases, frame, close_anchor, undo, demos))
        skills[-1].demos = demos
    return skills


def _generator(name: str, seed: int, trial: int) -> np.random.Generator:
    digest = hashlib.sha256(f"panda trial {name} {seed} {trial}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def trial_setups(spec: ObjectSpec, recordings: Sequence[Recording], seed: int, trials: Sequence[int],
                 noise: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Starts ``(n, 7)``, object positions ``(n, 3)`` and yaws ``(n,)`` of the given trials;
    ``noise``: ``(radius (m), yaw (deg))`` of a :class:`~torchgeom.sim.Perturbation`, or ``None``."""
    lower, upper = (x.numpy() for x in Panda().joint_limits)
    perturbation = None if noise is None else Perturbation(noise[0], math.radians(noise[1]))
    starts, positions, yaws = [], [], []
    for i in trials:
        rng = _generator(spec.name, seed, i)
        starts.append(sample_starts(recordings, 1, rng, joint_limits=(lower, upper))[0])
        position, yaw = np.array(spec.position, dtype=np.float64), float(spec.yaw)
        if perturbation is not None:
            offset, turn = perturbation.draw(rng)
            position, yaw = position + offset, yaw + turn
        positions.append(position)
        yaws.append(yaw)
    return np.stack(starts), np.stack(positions), np.array(yaws)


# -- planning ------------------------------------------------------------------------------
def plan(skill: Skill, strategy: str, starts: np.ndarray, positions: np.ndarray, yaws: np.ndarray,
         undo: Sequence[str] = ()):  # fmt: skip
    """One batched iLQR solve of every trial (with the fixes in ``undo`` taken back,
    :func:`settings`): ``ILQRResult`` with ``q (n, T, 7)``."""
    config = settings(undo)
    panda = Panda()
    q0 = torch.from_numpy(starts)
    origin, R = (torch.from_numpy(x) for x in skill.frame)
    rotations = yaw_rotation(torch.from_numpy(yaws))
    # The library's default fade (fusion's, none for single systems) unless --undo fade.
    fade = None if config["fusion_fade"] == FUSION_FADE else config["fusion_fade"]
    residual, precision = skill.residual(panda, strategy, torch.from_numpy(positions) + rotations @ origin, rotations @ R,
                                         fade=fade, pool=config["fusion_pool"])  # fmt: skip
    warm = None if config["warm_start"] == "zero commands" else skill.warm_start(q0, config["dt"])
    return ilqr(
        residual, q0, skill.n_steps, config["dt"], config["control_weight"], precision,
        start=config["start_step"], joint_limits=panda.joint_limits, u_init=warm,
        max_iter=config["max_iter"], compute_gains=False,
    )  # fmt: skip


def plan_modes(skills: Sequence[Skill], strategy: str, starts: np.ndarray, positions: np.ndarray, yaws: np.ndarray,
               undo: Sequence[str] = ()) -> dict:  # fmt: skip
    """Every trial planned under every mode's skill (:func:`plan`, one batched solve per mode),
    each trial keeping the plan of the lowest final cost among the solves that gave a plan (the
    first mode on a tie). The costs compare: each is the same sum over the same steps of squared
    residuals in units of its own mode's spread (a Mahalanobis distance, dimensionless) plus the
    same control effort, so a plan as typical of its mode's demonstrations costs the same under
    any mode, and the lower cost is the mode the trial's start reaches more as its demonstrations
    do. (The Gaussians' normalisers are left out: they would favour the mode whose demonstrations
    agree more, whatever the trial.) Returns per trial ``q (n, T, 7)``, ``reason``, ``cost``,
    ``iterations``, ``start`` (the warm start kept, or None), ``mode (n,)`` and every mode's cost
    ``mode_costs (n, modes)`` (inf where its solve gave no plan), as arrays."""
    results = [plan(skill, strategy, starts, positions, yaws, undo) for skill in skills]
    cost = torch.stack([torch.where(torch.tensor([r not in NO_PLAN for r in res.reason]), res.cost, torch.inf)
                        for res in results])  # fmt: skip
    mode = cost.argmin(0)  # (n,): the first of equal costs (every mode without a plan: mode 0)
    rows = torch.arange(len(mode))

    def kept(field: str) -> np.ndarray:  # each trial's value from the mode it keeps
        return torch.stack([getattr(r, field) for r in results])[mode, rows].numpy()

    return {"q": kept("q"), "reason": [results[m].reason[i] for i, m in enumerate(mode.tolist())],
            "cost": kept("cost"), "iterations": kept("iterations"),
            "start": None if results[0].start is None else kept("start"), "mode": mode.numpy(),
            "mode_costs": cost.T.numpy()}  # fmt: skip


def plan_file(out: Path, name: str, method: str) -> Path:
    return out / "plans" / f"{name}__{method.replace(':', '-')}.npz"


def save_plans(path: Path, new: dict[str, np.ndarray]) -> None:
    """Add trials to a plan file (atomically: written before their trials are logged)."""
    if path.exists():
        with np.load(path) as old:
            keep = ~np.isin(old["trial"], new["trial"])
            new = {k: np.concatenate((old[k][keep], v)) for k, v in new.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **new)
    os.replace(tmp, path)


def load_plan(path: Path, trial: int) -> dict[str, np.ndarray]:
    """One trial's entry of a plan file."""
    with np.load(path) as data:
        hit = np.nonzero(data["trial"] == trial)[0]
        if not len(hit):
            raise ValueError(f"{path}: no trial {trial}")
        return {k: data[k][hit[0]] for k in data.files}


# -- execution -------------------------------------------------------------------------------
def _worker_init() -> None:
    torch.set_num_threads(1)


def execute(spec: ObjectSpec, entry: dict, solver_reason: str | None, record_frames: bool = False):
    """Run one planned trial (an entry of a plan file) in the simulator; returns the Verdict and its seconds."""
    started = time.perf_counter()
    verdict = run_trial(
        spec, entry["plan"], SETTINGS["dt"], q_start=entry["start"], close_step=int(entry["close_step"]),
        object_position=entry["object_position"], object_yaw=float(entry["object_yaw"]), seed=int(entry["seed"]),
        solver_reason=solver_reason, record_frames=record_frames,
    )  # fmt: skip
    return verdict, time.perf_counter() - started


def _execute_job(job):
    """One trial in a worker: ``(success, reason, details, wall seconds, CPU seconds)``."""
    spec, entry, solver_reason = job
    started = time.process_time()
    verdict, seconds = execute(spec, entry, solver_reason)
    details = {k: v for k, v in verdict.details.items() if isinstance(v, (int, float, str, bool, list))}
    return verdict.success, verdict.reason, details, seconds, time.process_time() - started


@dataclasses.dataclass
class Timing:
    """Wall time (s) of a run by stage (simulation summed over the workers), and the CPU time
    (s) of planning and simulation (they overlap with workers; the load shows in wall - CPU)."""

    teaching: float = 0.0
    fitting: float = 0.0
    planning: float = 0.0
    simulation: float = 0.0
    total: float = 0.0
    planning_cpu: float = 0.0
    simulation_cpu: float = 0.0


@dataclasses.dataclass
class Cell:
    """One object and method to run: its skills (one per mode), strategy and trials still to do."""

    spec: ObjectSpec
    method: str
    skills: list[Skill]
    strategy: str
    recordings: list[Recording]
    todo: list[int]


def _plan_job(job) -> tuple[dict, float, float]:
    """One cell's batched solves, one per mode (in a worker or here): the per-trial outcome of
    :func:`plan_modes`, its wall and CPU seconds."""
    skills, strategy, starts, positions, yaws, undo = job
    started, started_cpu = time.perf_counter(), time.process_time()
    solve = plan_modes(skills, strategy, starts, positions, yaws, undo)
    return solve, time.perf_counter() - started, time.process_time() - started_cpu


def sweep(cells: list[Cell], log: TrialLog, args: argparse.Namespace, noise, timing: Timing) -> None:
    """Plan each cell in one batched solve, then execute all its trials, logging each verdict as
    it finishes; a progress bar shows the running success. With ``--workers``, the cells'
    solves run in the worker processes too, one per worker at a time, each cell's trials
    submitted as soon as its plans are saved (so a sweep killed at any moment loses only trials
    not yet logged, which the resume runs); the plans and verdicts are those of one process."""
    total = sum(len(c.todo) for c in cells)
    bar = tqdm(total=total, desc="trials", unit="trial")
    wins = done = 0
    pool = ProcessPoolExecutor(args.workers, mp_context=get_context("spawn"), initializer=_worker_init) if args.workers > 1 else None
    pending: dict = {}  # future -> ("plan", cell, set-ups) or ("trial", the trial's record fields)

    def planned(cell: Cell, setups: tuple, outcome: tuple) -> None:
        """Save a cell's plans, then run (or submit) its trials."""
        solve, seconds, cpu = outcome
        timing.planning += seconds
        timing.planning_cpu += cpu
        starts, positions, yaws = setups
        name = cell.spec.name
        path = plan_file(args.out, name, cell.method)
        saved = {
            "trial": np.array(cell.todo), "start": starts, "object_position": positions, "object_yaw": yaws,
            "seed": np.array([args.seed * 1_000_003 + i for i in cell.todo]), "plan": solve["q"],
            "close_step": np.full(len(cell.todo), cell.skills[0].close_step),
        }  # fmt: skip
        save_plans(path, saved)
        for j, i in enumerate(cell.todo):
            entry = {k: v[j] for k, v in saved.items()}  # what the file now holds for trial i
            reason = solve["reason"][j]
            job = (cell.spec, entry, reason if reason in NO_PLAN else None)
            fields = {
                "task": name, "method": cell.method, "seed": args.seed, "trial": i, "id": f"{name}/{cell.method}/{i}",
                "solver": reason, "cost": float(solve["cost"][j]), "iterations": int(solve["iterations"][j]),
                "start": None if solve["start"] is None else int(solve["start"][j]), "mode": int(solve["mode"][j]),
                "mode_costs": [float(c) if math.isfinite(c) else None for c in solve["mode_costs"][j]],  # None: no plan
                "plan_file": str(path.relative_to(args.out)), "plan_seconds": seconds / len(cell.todo),
                "object_noise": noise is not None,
            }  # fmt: skip
            if pool is None:
                record(fields, _execute_job(job))
            else:
                pending[pool.submit(_execute_job, job)] = ("trial", fields)

    def record(fields: dict, outcome: tuple) -> None:
        nonlocal wins, done
        success, reason, details, sim_seconds, sim_cpu = outcome
        timing.simulation += sim_seconds
        timing.simulation_cpu += sim_cpu
        log.append({**fields, "success": success, "reason": reason, "sim_seconds": sim_seconds,
                    "sim_cpu_seconds": sim_cpu, "details": details})  # fmt: skip
        wins += success
        done += 1
        bar.set_postfix_str(f"success {wins}/{done} ({100 * wins / done:.0f}%)")
        bar.update()

    def submit_plan(queue: list[Cell]) -> None:
        """Plan the next cell of ``queue`` here, or submit its solve to the pool."""
        cell = queue.pop(0)
        setups = trial_setups(cell.spec, cell.recordings, args.seed, cell.todo, noise)
        job = (cell.skills, cell.strategy, *setups, list(args.undo))
        if pool is None:
            bar.set_description(f"{cell.spec.name} {cell.method}: planning {len(cell.todo)}")
            planned(cell, setups, _plan_job(job))
        else:
            pending[pool.submit(_plan_job, job)] = ("plan", cell, setups)

    queue = [c for c in cells if c.todo]
    try:
        if pool is None:
            while queue:
                submit_plan(queue)
            return
        # One solve per worker in flight: each finished solve queues its trials and then the
        # next solve behind them, so solves and trials interleave and verdicts come early.
        for _ in range(min(args.workers, len(queue))):
            submit_plan(queue)
        bar.set_description(f"{args.workers} workers")
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                kind, *what = pending.pop(future)
                if kind == "plan":
                    planned(*what, future.result())
                    if queue:
                        submit_plan(queue)
                else:
                    record(*what, future.result())
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)


# -- a whole experiment ---------------------------------------------------------------------
def scorer_constants(spec: ObjectSpec) -> dict:
    """What the simulator's verdict depends on besides the plan: the object file and the trial's timing."""
    return {
        "object": {k: v for k, v in dataclasses.asdict(spec).items() if k not in ("teacher", "notes")},
        "success": dict(spec.success.values), "settle": SETTLE_TIME, "close": CLOSE_TIME, "lift": LIFT, "lift_time": LIFT_TIME,
    }  # fmt: skip


def selection(skills: Skill | Sequence[Skill]) -> list[str]:
    """The system selected per phase, as ``M1``.. labels, mode after mode (``|`` between them)."""
    skills = [skills] if isinstance(skills, Skill) else list(skills)
    labels = [[SYSTEM_LABELS[int(i)] for i in skill.selected_per_phase] for skill in skills]
    return [x for k, mode in enumerate(labels) for x in (["|"] if k else []) + mode]


def run(args: argparse.Namespace, task: str, noise_levels: tuple[float, float], close_anchor: dict | None = None) -> dict:
    """Teach, fit, plan, execute and log every object and method of the command line; returns
    ``{"summary", "skills", "selection", "timing", "methods"}`` for the caller's table and figures.
    ``close_anchor``: see :func:`fit` (recorded in the configuration when given)."""
    torch.set_num_threads(1)
    specs, methods = parse_lists(args)
    noise = noise_levels if args.object_noise else None
    log = TrialLog(args.out)
    timing, wall = Timing(), time.perf_counter()
    cells, skills, selections, reports, columns = [], {}, {}, [], {}
    for spec in specs:
        recordings, seconds = teach_or_load(spec, args.out, args.seed)
        timing.teaching += seconds
        started = time.perf_counter()
        frame = skill_frame(spec)
        modes = fit_modes(recordings, phases=args.phases, frame=frame, close_anchor=close_anchor, undo=args.undo)
        # "logdet": the first mode's skill (the figures draw one skill per object)
        skills[spec.name] = {"logdet": modes[0], "modes": modes, "recordings": recordings}
        chosen = {"selected": selection(modes)}
        object_methods = [(m, modes, STRATEGIES[m]) for m in methods]
        if "selected" in methods:
            other = fit_modes(recordings, "likelihood", args.phases, frame, close_anchor, args.undo)
            skills[spec.name]["likelihood"] = other[0]
            chosen[LIKELIHOOD] = selection(other)
            if chosen[LIKELIHOOD] != chosen["selected"]:
                object_methods.append((LIKELIHOOD, other, "selected"))
        timing.fitting += time.perf_counter() - started
        selections[spec.name] = chosen
        reports.append(f"{spec.name}\n" + "\n".join(f"mode {k} (demonstrations {s.demos})\n{s.report()}" for k, s in enumerate(modes))
                       + f"\n(likelihood criterion selects {chosen.get(LIKELIHOOD)})")  # fmt: skip
        config = {"task": task, **settings(args.undo), "undo": sorted(set(args.undo)), "phases": args.phases, "seed": args.seed,
                  "object_noise": noise, "source": spec.source, "mode_demos": [s.demos for s in modes]}  # fmt: skip
        if spec.hinge is not None:
            config["skill_frame"] = "hinge"
        if close_anchor is not None:
            config["close_anchor"] = close_anchor
        demos = [torch.from_numpy(r.joint_positions) for r in recordings]
        log.register(f"{spec.name} seed {args.seed}", config, fingerprint(config, demos, scorer_constants(spec), versions()))
        for method, fitted, strategy in object_methods:
            columns.setdefault(method, None)
            todo = sorted(set(range(args.trials)) - log.done(task=spec.name, method=method, seed=args.seed))
            cells.append(Cell(spec, method, fitted, strategy, recordings, todo))
    sweep(cells, log, args, noise, timing)
    timing.total = time.perf_counter() - wall
    (args.out / "determinants.txt").write_text("\n\n".join(reports) + "\n")
    summary = {t: {m: {"successes": c["successes"], "trials": c["trials"]} for m, c in ms.items()}
               for t, ms in log.summary().items() if t in skills}  # fmt: skip
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    (args.out / "timing.json").write_text(json.dumps({
        "this_run": dataclasses.asdict(timing),
        "logged_trials": logged_timing(log.records),
    }, indent=2))  # fmt: skip
    return {"summary": summary, "skills": skills, "selection": selections, "timing": timing, "methods": list(columns),
            "records": log.records, "specs": specs}  # fmt: skip


def logged_timing(records: Sequence[dict]) -> dict:
    """Planning and simulation seconds summed over every logged trial (across resumed runs)."""
    return {"planning": sum(r.get("plan_seconds", 0.0) for r in records),
            "simulation": sum(r.get("sim_seconds", 0.0) for r in records),
            "simulation_cpu": sum(r.get("sim_cpu_seconds", 0.0) for r in records), "trials": len(records)}  # fmt: skip


# -- the table -------------------------------------------------------------------------------
def markdown_table(result: dict, title: str) -> str:
    """Table I as Markdown: objects as rows, methods as columns; ``selected`` cells carry the
    system chosen per phase in brackets; counts under 80% in bold; failure reasons per cell."""
    methods = result["methods"]
    reasons: dict[tuple[str, str], Counter] = {}
    for r in result["records"]:
        if not r["success"]:
            reasons.setdefault((r["task"], r["method"]), Counter())[r["reason"]] += 1
    lines = [f"# {title}", "", "| object | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for name, cells in result["summary"].items():
        n_modes = len(result["skills"][name]["modes"])
        row = [name + (f" (modes {n_modes})" if n_modes > 1 else "")]
        for m in methods:
            c = cells.get(m)
            if c is None:
                row.append("=" if m == LIKELIHOOD else "")
                continue
            count = f"{c['successes']}/{c['trials']}"
            if c["successes"] < 0.8 * c["trials"]:
                count = f"**{count}**"
            if m in result["selection"][name]:
                count += " [" + " ".join(result["selection"][name][m]) + "]"
            why = reasons.get((name, m))
            if why:
                count += "<br>" + ", ".join(f"{k} {v}" for k, v in why.most_common())
            row.append(count)
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", f"{LIKELIHOOD}: `selected` under the likelihood criterion, run only where it selects otherwise "
              "(`=`: the same systems as `selected`). Brackets: the system selected per phase (M1 Cartesian, "
              "M2 cylindrical, M3 spherical; `|` between the modes). Bold: under 80%. Below each count: the failure reasons. "
              "(modes N): the demonstrations grasp from N distinct directions, one skill each; every trial is "
              "planned under each and keeps the plan of lowest cost."]  # fmt: skip
    return "\n".join(lines) + "\n"


def publish(result: dict, out: Path, filename: str, title: str, figures: bool) -> None:
    """Write and print the Markdown table ``out/filename``, print the time split, draw the figures."""
    table = markdown_table(result, title)
    (out / filename).write_text(table)
    print(table)
    t = result["timing"]
    print(f"wall {t.total:.0f} s: teaching {t.teaching:.0f}, fitting {t.fitting:.0f}, planning {t.planning:.0f}, "
          f"simulation {t.simulation:.0f} (summed over workers); CPU: planning {t.planning_cpu:.0f}, "
          f"simulation {t.simulation_cpu:.0f}")  # fmt: skip
    if figures:
        from experiments import panda_figures  # matplotlib only when figures are asked for

        for path in panda_figures.draw_all(result, out):
            print(f"figure: {path}")
