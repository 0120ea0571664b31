"""The command line, ``python -m torchgeom``: fit a skill to recordings, report it, plan, execute.

    python -m torchgeom fit demos/chips_can --out can.skill
    python -m torchgeom report can.skill
    python -m torchgeom plan can.skill --object chips_can --starts 4 --out can_plans.npz
    python -m torchgeom execute can_plans.npz --object chips_can

It runs the library's pipeline (:mod:`torchgeom.imitation`) with the library's defaults, the
same as Table I's: ``fit`` aligns the recordings at the gripper's closing, finds the grasp
modes, brings the demonstrations to one finger order and, for a hinged object, fits in the
hinge's frame with a dwell reference at closing; ``plan`` plans every start under every mode,
warm-started from the demonstrations, and keeps the cheapest; ``execute`` runs the plans in the
simulator. Recordings are ``.npz`` files in the schema of :mod:`torchgeom.recordings`; a skill
file is :class:`~torchgeom.imitation.MultiModeSkill`'s; a plan file is the library's
(:data:`PLAN_FIELDS`). Every error about a file names the file and the field, and exits with
status 2 without a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchgeom.executors import add_executor_arguments, executor_options
from torchgeom.imitation import (
    LID_SKILL,
    CloseAnchor,
    MultiModeSkill,
    SolverOptions,
    TrialOptions,
    load_plans,
    object_defaults,
    save_plans,
)
from torchgeom.imitation import plan as plan_skill
from torchgeom.imitation.multimode import MIN_DEMONSTRATIONS, system_names
from torchgeom.imitation.options import SkillOptions, check_strategy
from torchgeom.imitation.planning import PLAN_FIELDS
from torchgeom.recordings import Recording, load_recording
from torchgeom.robots import Panda
from torchgeom.rotations import quaternion_to_matrix
from torchgeom.skill import Skill

__all__ = ["main", "parser", "PLAN_FIELDS"]

#: Recordings whose time steps differ by more than this share are refused (one plan has one dt).
DT_TOLERANCE = 0.05
SKILL_DEFAULTS, SOLVER_DEFAULTS = SkillOptions(), SolverOptions()


class CommandError(Exception):
    """A user error: printed as ``torchgeom <command>: error: <message>``, exit status 2."""


#: The flag that sets each option field, so that an option's error names the flag.
FLAGS = {
    "SkillOptions.systems": "--systems",
    "SkillOptions.phases": "--phases",
    "SkillOptions.reg": "--reg",
    "SkillOptions.terminal_steps": "--terminal-steps",
    "CloseAnchor.steps": "--close-anchor",
    "SolverOptions.control_weight": "--control-weight",
    "SolverOptions.track_from": "--track-from",
    "options.track_from": "--track-from",
    "SolverOptions.max_iter": "--max-iter",
}


def _options(make, *args, **kwargs):
    """``make(*args, **kwargs)`` (options, or plans from them); a ``ValueError`` that names an
    option field (``SolverOptions.max_iter``) is told with the flag that sets it (``--max-iter``)."""
    try:
        return make(*args, **kwargs)
    except ValueError as err:
        message = str(err)
        for field, flag in FLAGS.items():
            message = message.replace(field, flag)
        raise CommandError(message) from None


def _object(args: argparse.Namespace, required: bool = True):
    """The object of ``--object NAME`` or ``--object-spec FILE`` (None where neither is given
    and ``required`` is False)."""
    from torchgeom.sim import load_object

    if args.object is None and args.object_spec is None:
        if required:
            raise CommandError("give --object NAME or --object-spec FILE")
        return None
    return load_object(args.object if args.object is not None else args.object_spec)


# -- fit -----------------------------------------------------------------------------------
def _recording_files(paths: Sequence[Path]) -> list[Path]:
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(path.glob("*.npz"))
            if not found:
                raise CommandError(f"{path}: no .npz recordings in this folder")
            files += found
        elif path.exists():
            files.append(path)
        else:
            raise CommandError(f"{path}: no such file or folder")
    return files


def _load_demonstrations(paths: Sequence[Path]) -> tuple[list[Path], list[Recording]]:
    files = _recording_files(paths)
    recordings = [load_recording(f) for f in files]  # each error names its file and field
    if len(recordings) < MIN_DEMONSTRATIONS:
        raise CommandError(
            f"{', '.join(map(str, files))}: {len(recordings)} demonstration(s); a skill needs at least {MIN_DEMONSTRATIONS}"
        )
    first, rec0 = files[0], recordings[0]
    for f, rec in zip(files[1:], recordings[1:]):
        if rec.object_name != rec0.object_name:
            raise CommandError(f"{f}: object_name is {rec.object_name!r}, but {first} is of {rec0.object_name!r}")
        if abs(rec.dt - rec0.dt) > DT_TOLERANCE * rec0.dt:
            raise CommandError(
                f"{f}: time has steps of {rec.dt:.4g} s, but {first} has {rec0.dt:.4g} s (resample the recordings to one rate)"
            )
    return files, recordings


def _skill_options(args: argparse.Namespace, spec) -> SkillOptions:
    """The library's skill options for the object (a lid's hold the closing state), with the
    command line's changes."""
    names = tuple(n.strip() for n in args.systems.split(",") if n.strip())
    phases = int(args.phases) if args.phases.isdigit() else args.phases  # "bic", or refused by SkillOptions
    base = object_defaults(spec) if spec is not None else SKILL_DEFAULTS
    anchor = base.close_anchor
    if args.close_anchor is not None:
        if args.close_anchor < 0:
            raise CommandError(f"--close-anchor: got {args.close_anchor}; give a number of steps >= 0 (0: none)")
        anchor = CloseAnchor(args.close_anchor, args.close_anchor_cov) if args.close_anchor else None
    elif anchor is not None:
        anchor = CloseAnchor(anchor.steps, args.close_anchor_cov)
    return _options(
        dataclasses.replace,
        base,
        systems=names,
        phases=phases,
        criterion=args.criterion,
        references=args.references,
        reg=args.reg,
        terminal_steps=args.terminal_steps,
        modes=not args.no_modes,
        symmetry=not args.no_symmetry,
        close_anchor=anchor,
    )


def fit(args: argparse.Namespace) -> None:
    files, recordings = _load_demonstrations(args.demos)
    spec = _object(args, required=False)
    if spec is None:  # the recordings' object, where it is a bundled one
        from torchgeom.sim import object_names

        name = recordings[0].object_name
        spec = _object(argparse.Namespace(object=name, object_spec=None)) if name in object_names() else None
    elif spec.name != recordings[0].object_name:
        raise CommandError(
            f"{files[0]}: the recordings are of {recordings[0].object_name!r}, but the object given is {spec.name!r}"
        )
    options = _skill_options(args, spec)
    frame = None if spec is None else spec.skill_frame()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        skill = MultiModeSkill.fit(recordings, options, frame)
    metadata = {"recordings": [str(f) for f in files], "object_source": None if spec is None else spec.source}
    skill.save(args.out, metadata)
    frame_name = "the object frame" if spec is None or spec.hinge is None else "the hinge frame"
    print(
        f"{len(recordings)} demonstrations of {skill.object_name} ({', '.join(f.name for f in files)}), "
        f"{skill.n_steps} steps of {skill.dt:.3g} s, closing at step {skill.close_step}, in {frame_name}"
    )
    print(_settings_line(options))
    print(skill.report())
    print(f"{len(skill.modes)} mode(s)")
    print(skill.describe())
    for warning in caught:
        print(f"warning: {warning.message}")
    print(f"-> {args.out}")


def _settings_line(options: SkillOptions) -> str:
    anchor = (
        "none" if options.close_anchor is None else f"{options.close_anchor.steps} steps ({options.close_anchor.cov})"
    )
    return (
        f"modes {'on' if options.modes else 'off'}, gripper symmetry {'on' if options.symmetry else 'off'}, "
        f"close anchor {anchor}, {options.references} references, {options.criterion} criterion"
    )


# -- report --------------------------------------------------------------------------------
def report(args: argparse.Namespace) -> None:
    skill = MultiModeSkill.load(args.skill)
    out = args.out or args.skill.with_name(args.skill.stem + "_report")
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"{args.skill}: {len(skill.starts)} demonstrations of {skill.object_name}, {skill.n_steps} steps of "
        f"{skill.dt:.3g} s, closing at step {skill.close_step}, {len(skill.modes)} mode(s)"
    )
    print(_settings_line(skill.options))
    print(skill.report())
    print(skill.describe())
    for k, mode in enumerate(skill.modes):
        for path in _figures(mode, skill.dt, out, "" if k == 0 else f"_mode{k}"):
            print(f"-> {path}")


def _figures(skill: Skill, dt: float, out: Path, suffix: str = "") -> list[Path]:
    """``determinants{suffix}.png`` (the criterion per phase and system) and
    ``timeline{suffix}.png`` (phase weights, per-step scores with the selected system, the
    selected references' positions) of one mode's skill."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    names = system_names(skill.systems)
    colours = plt.get_cmap("tab10").colors
    stability = skill.stability()
    scores = torch.stack([torch.cat([g.logdet() for g in skill._parts(n)]) for n in range(len(skill.systems))])
    scores = (scores + skill._volumes).cpu().double() / math.log(10)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    C, N = scores.shape[1], scores.shape[0]
    width = 0.8 / N
    for n in range(N):
        x = np.arange(C) + (n - (N - 1) / 2) * width
        bars = ax.bar(x, scores[n].numpy(), width, color=colours[n], label=names[n])
        for c in range(C):
            if int(stability.selected[c]) == n:
                bars[c].set_hatch("//")
                bars[c].set_edgecolor("black")
    ax.set_xticks(np.arange(C), stability.labels)
    label = "log10 |Sigma|" if skill.criterion == "logdet" else "(log|Sigma| + 2 E[log|det J|]) / ln 10"
    ax.set(ylabel=label, title=f"selection criterion per phase ({skill.criterion}; hatched: selected)")
    ax.legend(handles=[Patch(color=colours[n], label=names[n]) for n in range(N)])
    fig.tight_layout()
    paths = [out / f"determinants{suffix}.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)

    t = np.arange(skill.n_steps) * dt
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for k, h in enumerate(skill.h.cpu().double()):
        axes[0].plot(t, h.numpy(), label=f"P{k + 1}")
    axes[0].set(ylabel="phase weight h", title="phases, per-step selection and the selected references")
    axes[0].legend(loc="right", fontsize=8)
    step_scores = skill.scores.cpu().double() / math.log(10)
    selected = skill.selected.cpu()
    for n in range(N):
        axes[1].plot(t, step_scores[n].numpy(), color=colours[n], label=names[n])
        mask = (selected == n).numpy()
        axes[1].fill_between(t, 0, 1, where=mask, color=colours[n], alpha=0.15, transform=axes[1].get_xaxis_transform())
    axes[1].set(ylabel="criterion / ln 10")
    axes[1].legend(loc="right", fontsize=8)
    positions = torch.stack([s.decode(r.means.cpu().double())[0] for s, r in zip(skill.systems, skill.references)])
    chosen = positions[selected, torch.arange(skill.n_steps)]  # (T, 3) object-frame positions
    for i, axis in enumerate("xyz"):
        axes[2].plot(t, chosen[:, i].numpy(), label=axis)
    axes[2].set(xlabel="time (s)", ylabel="reference position (m, object frame)")
    axes[2].legend(loc="right", fontsize=8)
    fig.tight_layout()
    paths.append(out / f"timeline{suffix}.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


# -- plan ----------------------------------------------------------------------------------
def _object_pose(values: Sequence[float]) -> tuple[torch.Tensor, torch.Tensor]:
    if len(values) not in (3, 7) or not all(math.isfinite(v) for v in values):
        raise CommandError(f"--object-pose: got {list(values)}; give X Y Z (m) and optionally QW QX QY QZ, all finite")
    position = torch.tensor(values[:3], dtype=torch.float64)
    quaternion = torch.tensor(values[3:] if len(values) == 7 else [1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    if abs(float(quaternion.norm()) - 1) > 1e-6:
        raise CommandError(
            f"--object-pose: the quaternion {values[3:]} is not of unit norm ({float(quaternion.norm()):.6g})"
        )
    return position, quaternion / quaternion.norm()


def _start_file(path: Path, dof: int) -> np.ndarray:
    try:
        q = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise CommandError(f"{path}: not a readable .npy array ({err})") from None
    if not isinstance(q, np.ndarray):  # an .npz archive
        q.close()
        raise CommandError(f"{path}: not a .npy array (an .npz archive?); save the starts with numpy.save")
    q = q[None] if q.ndim == 1 else q
    if q.ndim != 2 or q.shape[1] != dof or q.shape[0] < 1 or q.dtype.kind not in "fiu":
        raise CommandError(
            f"{path}: the start must be a numeric ({dof},) or (B, {dof}) array of joint angles, got {q.dtype} {q.shape}"
        )
    if not np.isfinite(q).all():
        raise CommandError(f"{path}: the start holds NaN/inf")
    return q.astype(np.float64)


def plan(args: argparse.Namespace) -> None:
    from torchgeom.trials import draw_setups, trial_seed

    skill = MultiModeSkill.load(args.skill)
    if skill.systems[0].spatial_dim != 3:
        raise CommandError(f"{args.skill}: a planar skill; plan needs a skill of 3D poses (the Panda's)")
    try:
        strategy = check_strategy(args.strategy, len(skill.systems))
    except ValueError as err:
        raise CommandError(f"--strategy: {err}") from None
    spec = _object(args, required=args.object_pose is None)
    if spec is not None and spec.name != skill.object_name:
        raise CommandError(
            f"{args.skill}: the skill is of {skill.object_name!r}, but the object given is {spec.name!r}"
        )
    if args.object_pose is not None:
        position, quaternion = _object_pose(args.object_pose)
        pose = {"object_rotation": quaternion_to_matrix(quaternion)}
    else:  # the object file's place
        position, pose = torch.tensor(spec.position, dtype=torch.float64), {"object_yaw": spec.yaw}
    dtype = {"float64": torch.float64, "float32": torch.float32}[args.dtype]
    try:
        device = torch.device(args.device)
    except RuntimeError as err:
        raise CommandError(f"--device: {err}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise CommandError(f"--device {args.device}: this torch has no CUDA device")
    panda = Panda()
    if args.start is not None:
        starts = _start_file(args.start, skill.starts.shape[1])
        trials = np.arange(len(starts))
        seeds = np.array([trial_seed(args.seed, i) for i in trials])
        source = f"from {args.start}"
    else:
        if args.starts < 1:
            raise CommandError(f"--starts: got {args.starts}; give a number >= 1")
        limits = tuple(x.numpy() for x in panda.joint_limits)
        setups = draw_setups(
            skill.object_name,
            skill.starts,
            position.numpy(),
            0.0,
            args.seed,
            range(args.starts),
            TrialOptions(),
            limits,
        )
        starts, trials, seeds = setups.starts, setups.trials, setups.seeds
        source = f"drawn from the demonstrations' start Gaussian (seed {args.seed})"
    options = _options(
        dataclasses.replace,
        SOLVER_DEFAULTS,
        strategy=strategy,
        control_weight=args.control_weight,
        track_from=args.track_from,
        max_iter=args.max_iter,
        warm_starts=not args.no_warm_starts,
    )
    skill.to(device=device, dtype=dtype)
    plans = _options(plan_skill, skill, panda, starts, position, **pose, options=options)
    save_plans(args.out, plans, trials, seeds)
    warm = (
        f"warm starts from the {len(skill.starts)} demonstrations" if options.warm_starts else "zero initial commands"
    )
    print(
        f"{len(plans)} start(s) {source}; {skill.n_steps} steps of {skill.dt:.3g} s, strategy {strategy}, "
        f"{len(skill.modes)} mode(s), {warm}"
    )
    for b in range(len(plans)):
        kept = f", started from demonstration {int(plans.warm_start[b])}" if int(plans.warm_start[b]) >= 0 else ""
        print(
            f"plan {b}: {plans.status[b]} after {int(plans.iterations[b])} iterations, cost {float(plans.cost[b]):.4g}, "
            f"mode {int(plans.mode[b])}{kept}"
        )
    print(f"-> {args.out}")


# -- execute -------------------------------------------------------------------------------
def execute(args: argparse.Namespace) -> None:
    from torchgeom.trials import execute_plans

    plans, trials, seeds = load_plans(args.plan)
    spec = _object(args)
    if spec.name != plans.object_name:
        given = (
            f"--object {args.object}"
            if args.object is not None
            else f"--object-spec {args.object_spec} (name {spec.name!r})"
        )
        raise CommandError(
            f"{args.plan}: the plan is for object_name {plans.object_name!r}, but {given}; "
            "execute it with the object it was planned for"
        )
    if not bool(torch.isfinite(plans.object_yaw).all()):
        raise CommandError(
            f"{args.plan}: object_rotation is not a rotation about z in every plan; "
            "the simulator stands objects upright on the table"
        )
    if args.workers < 1:
        raise CommandError(f"--workers: got {args.workers}; give a number >= 1")
    try:
        executor = executor_options(args)
    except ImportError as error:  # --executor ray without Ray: the message says how to install it
        raise CommandError(str(error)) from None
    wins = 0
    for b, verdict in enumerate(execute_plans(spec, plans, seeds, executor)):
        wins += verdict.success
        shown = ", ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k}: {v}"
            for k, v in verdict.details.items()
            if isinstance(v, (float, str))
        )
        outcome = "success" if verdict.success else f"failed: {verdict.reason}"
        print(f"plan {b} (trial {int(trials[b])}, {plans.status[b]}): {outcome}" + (f" ({shown})" if shown else ""))
    print(f"{wins}/{len(plans)} succeeded on {spec.name}")


# -- the parser ----------------------------------------------------------------------------
def _command(sub, name: str, help: str, example: str) -> argparse.ArgumentParser:
    return sub.add_parser(
        name,
        help=help,
        description=help,
        epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def _object_arguments(p: argparse.ArgumentParser, required: bool, what: str) -> None:
    which = p.add_mutually_exclusive_group(required=required)
    which.add_argument("--object", help=f"a bundled object by name (e.g. chips_can){what}")
    which.add_argument("--object-spec", type=Path, metavar="FILE", help=f"an object file (TOML) of your own{what}")


def parser() -> argparse.ArgumentParser:
    examples = "\n".join(line for line in __doc__.splitlines() if line.startswith("    python -m torchgeom"))
    top = argparse.ArgumentParser(
        prog="python -m torchgeom",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fit a skill to demonstration recordings, report it, plan for new starts and object poses, "
        "and execute the plans in the simulator (docs/own-data.md).",
        epilog=f"examples:\n{examples}\n\neach command has --help with an example",
    )
    top.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1: the fastest for these small batched solves)",
    )
    sub = top.add_subparsers(dest="command", required=True, metavar="{fit,report,plan,execute}")

    s = SKILL_DEFAULTS
    p = _command(
        sub,
        "fit",
        "fit a skill to recordings (.npz files or folders of them) and print its modes and determinant tables",
        "python -m torchgeom fit demos/lid_box --out lid.skill",
    )
    p.add_argument(
        "demos", nargs="+", type=Path, metavar="DEMOS", help="recording files, or folders of *.npz recordings"
    )
    _object_arguments(p, False, " (default: the recordings' object where it is bundled): its frame and defaults")
    p.add_argument(
        "--systems",
        default=",".join(s.systems),
        help=f"comma-separated, simplest first (default {','.join(s.systems)})",
    )
    p.add_argument(
        "--phases", default=str(s.phases), help=f"number of phases, or 'bic' to choose 1..6 by BIC (default {s.phases})"
    )
    p.add_argument(
        "--criterion",
        choices=("logdet", "likelihood"),
        default=s.criterion,
        help=f"selection criterion (default {s.criterion})",
    )
    p.add_argument(
        "--references",
        choices=("blended", "stepwise"),
        default=s.references,
        help=f"per-step references (default {s.references}: stepwise ones jump between phase means)",
    )
    p.add_argument(
        "--reg", type=float, default=s.reg, help=f"extra ridge in each system's tangent coordinates (default {s.reg:g})"
    )
    p.add_argument(
        "--terminal-steps",
        type=int,
        default=s.terminal_steps,
        help=f"last steps that track the demonstrations' final states (default {s.terminal_steps})",
    )
    p.add_argument(
        "--no-modes", action="store_true", help="one skill of every demonstration (default: one per grasp mode)"
    )
    p.add_argument(
        "--no-symmetry",
        action="store_true",
        help="keep each demonstration's finger order as taught (default: one order, the gripper's half turn)",
    )
    p.add_argument(
        "--close-anchor",
        type=int,
        metavar="STEPS",
        help=f"steps before closing that hold the closing state (0: none; default {LID_SKILL.close_anchor.steps} "
        "for a hinged object, none otherwise)",
    )
    p.add_argument(
        "--close-anchor-cov",
        choices=("key", "phase"),
        default=LID_SKILL.close_anchor.cov,
        help=f"covariance of those steps: the closing states' own or the phase's (default {LID_SKILL.close_anchor.cov})",
    )
    p.add_argument("--out", type=Path, required=True, metavar="SKILL", help="the skill file to write")
    p.set_defaults(run=fit)

    p = _command(
        sub,
        "report",
        "print a skill's modes, tables and selection; write its figures as PNG",
        "python -m torchgeom report can.skill --out can_report",
    )
    p.add_argument("skill", type=Path, metavar="SKILL")
    p.add_argument("--out", type=Path, help="folder of the figures (default: SKILL's name + _report, beside it)")
    p.set_defaults(run=report)

    o = SOLVER_DEFAULTS
    p = _command(
        sub,
        "plan",
        "plan joint trajectories for an object pose from one or many starts, under every mode",
        "python -m torchgeom plan can.skill --object-pose 0.55 0 0.125 1 0 0 0 --starts 4 --out can_plans.npz",
    )
    p.add_argument("skill", type=Path, metavar="SKILL")
    p.add_argument(
        "--object-pose",
        nargs="+",
        type=float,
        metavar="V",
        help="X Y Z [QW QX QY QZ]: the object frame in the robot base frame (m; identity rotation if omitted)",
    )
    _object_arguments(p, False, " (without --object-pose: its place in the object file)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--start", type=Path, metavar="Q.npy", help="start configuration(s): a (7,) or (B, 7) .npy array (rad)"
    )
    which.add_argument("--starts", type=int, metavar="N", help="N starts drawn from the demonstrations' start Gaussian")
    p.add_argument("--seed", type=int, default=0, help="seed of the drawn starts and of the trials (default 0)")
    p.add_argument(
        "--strategy",
        default=o.strategy,
        help=f"selected, fusion, or system:<i> (one system only; default {o.strategy})",
    )
    p.add_argument(
        "--control-weight",
        type=float,
        default=o.control_weight,
        help=f"R = weight * I on the joint velocities (default {o.control_weight:g})",
    )
    p.add_argument(
        "--track-from",
        type=int,
        default=o.track_from,
        help=f"the references are tracked from this step on (default {o.track_from})",
    )
    p.add_argument(
        "--max-iter", type=int, default=o.max_iter, help=f"Gauss-Newton iterations at most (default {o.max_iter})"
    )
    p.add_argument(
        "--no-warm-starts",
        action="store_true",
        help="start the solver from zero commands (default: from each demonstration's motion)",
    )
    p.add_argument("--device", default="cpu", help="torch device of the solve, e.g. cuda (default cpu)")
    p.add_argument(
        "--dtype", choices=("float64", "float32"), default="float64", help="dtype of the solve (default float64)"
    )
    p.add_argument("--out", type=Path, required=True, metavar="PLAN.npz", help="the plan file to write")
    p.set_defaults(run=plan)

    p = _command(
        sub,
        "execute",
        "run each plan of a plan file in the PyBullet simulator and print the verdicts",
        "python -m torchgeom execute can_plans.npz --object chips_can --workers 2",
    )
    p.add_argument("plan", type=Path, metavar="PLAN.npz")
    _object_arguments(p, True, "")
    p.add_argument("--workers", type=int, default=1, help="parallel simulators (default 1)")
    add_executor_arguments(p)
    p.set_defaults(run=execute)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the exit status (2 after a user error, printed without a traceback)."""
    args = parser().parse_args(argv)
    if args.threads < 1:
        print(f"torchgeom: error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
        return 2
    previous = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        args.run(args)
    except (CommandError, ValueError) as err:
        print(f"torchgeom {args.command}: error: {err}", file=sys.stderr)
        return 2
    finally:
        torch.set_num_threads(previous)
    return 0
