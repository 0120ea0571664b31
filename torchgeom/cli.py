"""The command line, ``python -m torchgeom``: fit a skill to recordings, report it, plan, execute.

    python -m torchgeom fit demos/chips_can --out can.skill
    python -m torchgeom report can.skill
    python -m torchgeom plan can.skill --object-pose 0.55 0 0.125 --starts 4 --out can_plans.npz
    python -m torchgeom execute can_plans.npz --object chips_can

Recordings are ``.npz`` files in the schema of :mod:`torchgeom.recordings`; a skill file is the
format of :mod:`torchgeom.skill_io` with the recordings kept in its metadata (the plan draws its
starts from them and takes their time step and gripper timing); a plan file is described in
:data:`PLAN_FIELDS`. Every error about a file names the file and the field, and exits with
status 2 without a traceback. The defaults are those of the Panda experiments: blended
references, 4 phases, control weight 0.1, references from step 20, 100 Gauss-Newton
iterations, the demonstrations' own joint motions as the solver's starts.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from torchgeom import coordinates, ilqr
from torchgeom.recordings import Recording, load_recording, object_frame_poses, sample_starts
from torchgeom.robots import Panda
from torchgeom.rotations import quaternion_to_matrix
from torchgeom.skill import Skill
from torchgeom.control.ilqr import NO_PLAN
from torchgeom.skill_io import read_skill_file

#: The coordinate systems ``--systems`` can name.
SYSTEMS = {"cartesian": coordinates.Cartesian3D, "cylindrical": coordinates.Cylindrical, "spherical": coordinates.Spherical}
#: Fewer recordings give no spread to learn from (and no covariance of the starts).
MIN_DEMONSTRATIONS = 2
#: Recordings whose time steps differ by more than this share are refused (one plan has one dt).
DT_TOLERANCE = 0.05
PLAN_VERSION = 1
#: The plan file (``.npz``): ``B`` plans of ``T`` steps, in the recordings' conventions.
PLAN_FIELDS = {
    "plan_version": "() int, 1",
    "time": "(T + 1,) s, from 0 by dt",
    "joint_positions": "(B, T + 1, 7) rad, [:, 0] the start, then the planned states",
    "gripper": "(T + 1,) 0 open / 1 closed (closes at the demonstrations' mean close time)",
    "commands": "(B, T, 7) rad/s, joint velocities: q[t + 1] = q[t] + dt u[t]",
    "gains": "(B, T, 7, 7) feedback gains K_t: du_t = K_t dq_t about the plan",
    "status": "(B,) str, the solver's reason per plan (converged, max_iter, ...)",
    "converged": "(B,) bool",
    "cost": "(B,) the plan's cost",
    "warm_start": "(B,) int, the demonstration whose joint motion started the kept solve (-1: none)",
    "object_position": "(3,) m, the object frame in the robot base frame",
    "object_quaternion": "(4,) (w, x, y, z), likewise",
    "object_name": "() str, the object of the recordings",
    "strategy": "() str, selected | fusion | system:<i>",
}
_PLAN_SHAPES = {
    "time": ("T1",), "joint_positions": ("B", "T1", 7), "gripper": ("T1",), "commands": ("B", "T", 7),
    "gains": ("B", "T", 7, 7), "status": ("B",), "converged": ("B",), "cost": ("B",), "warm_start": ("B",),
    "object_position": (3,), "object_quaternion": (4,),
}  # fmt: skip


class CommandError(Exception):
    """A user error: printed as ``torchgeom <command>: error: <message>``, exit status 2."""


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
        raise CommandError(f"{', '.join(map(str, files))}: {len(recordings)} demonstration(s); a skill needs at least {MIN_DEMONSTRATIONS}")
    first, rec0 = files[0], recordings[0]
    for f, rec in zip(files[1:], recordings[1:]):
        if rec.object_name != rec0.object_name:
            raise CommandError(f"{f}: object_name is {rec.object_name!r}, but {first} is of {rec0.object_name!r}")
        if abs(rec.dt - rec0.dt) > DT_TOLERANCE * rec0.dt:
            raise CommandError(f"{f}: time has steps of {rec.dt:.4g} s, but {first} has {rec0.dt:.4g} s (resample the recordings to one rate)")
    return files, recordings


def _systems(text: str) -> list[coordinates.CoordinateSystem]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in SYSTEMS]
    if unknown or not names or len(set(names)) != len(names):
        raise CommandError(f"--systems: got {text!r}; give distinct names from {','.join(SYSTEMS)}, simplest first")
    return [SYSTEMS[n]() for n in names]


def _phases(text: str) -> int | str:
    if text == "bic":
        return text
    if text.isdigit() and int(text) >= 1:
        return int(text)
    raise CommandError(f"--phases: got {text!r}; give a number >= 1 or 'bic'")


def _close_step(recordings: Sequence[Recording], n_steps: int) -> int:
    """The skill step at which the gripper closes: the recordings' first closed samples, each
    resampled to ``n_steps``, averaged (the last step for recordings that never close)."""
    steps = [(r.n_steps - 1 if r.close_step is None else r.close_step) * (n_steps - 1) / (r.n_steps - 1) for r in recordings]
    return min(n_steps - 1, round(float(np.mean(steps))))


def _encode_recording(rec: Recording, source: Path) -> dict:
    fields = {k: torch.from_numpy(np.asarray(getattr(rec, k), dtype=np.float64)) for k in
              ("time", "joint_positions", "gripper", "ee_position", "ee_quaternion", "object_position", "object_quaternion")}  # fmt: skip
    return {**fields, "object_name": rec.object_name, "schema_version": rec.schema_version, "source": str(source)}


def _decode_recording(data: dict) -> Recording:
    fields = {k: v.numpy() for k, v in data.items() if isinstance(v, torch.Tensor)}
    return Recording(object_name=data["object_name"], schema_version=data["schema_version"], **fields)


def fit(args: argparse.Namespace) -> None:
    files, recordings = _load_demonstrations(args.demos)
    positions, rotations = object_frame_poses(recordings)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        skill = Skill.fit(
            positions, rotations, _systems(args.systems), _phases(args.phases), references=args.references,
            criterion=args.criterion, reg=args.reg, terminal_steps=args.terminal_steps,
            joint_states=[torch.from_numpy(r.joint_positions) for r in recordings],
        )  # fmt: skip
    metadata = {
        "recordings": [_encode_recording(r, f) for f, r in zip(files, recordings)],
        "object_name": recordings[0].object_name,
        "dt": float(np.median([r.dt for r in recordings])),
        "close_step": _close_step(recordings, skill.n_steps),
        "settings": {"systems": args.systems, "phases": args.phases, "criterion": args.criterion,
                     "references": args.references, "reg": args.reg, "terminal_steps": args.terminal_steps},
    }
    skill.save(args.out, metadata)
    print(f"{len(recordings)} demonstrations of {recordings[0].object_name} ({', '.join(f.name for f in files)}), "
          f"{skill.n_steps} steps of {metadata['dt']:.3g} s")  # fmt: skip
    print(skill.report())
    print(_selection_line(skill))
    for warning in caught:
        print(f"warning: {warning.message}")
    print(f"-> {args.out}")


def _selection_line(skill: Skill) -> str:
    chosen = [f"M{int(i) + 1} {skill.systems[int(i)].name}" for i in skill.selected_per_phase]
    return "selected per phase: " + ", ".join(f"P{k + 1} {c}" for k, c in enumerate(chosen))


# -- report --------------------------------------------------------------------------------
def _read_skill(path: Path) -> tuple[Skill, dict]:
    skill, metadata = read_skill_file(path)
    if not isinstance(metadata.get("recordings"), list) or "dt" not in metadata:
        raise CommandError(f"{path}: metadata lacks the recordings (a skill file written by `python -m torchgeom fit`)")
    return skill, metadata


def report(args: argparse.Namespace) -> None:
    skill, metadata = _read_skill(args.skill)
    out = args.out or args.skill.with_name(args.skill.stem + "_report")
    out.mkdir(parents=True, exist_ok=True)
    print(f"{args.skill}: {len(metadata['recordings'])} demonstrations of {metadata['object_name']}, "
          f"{skill.n_steps} steps of {metadata['dt']:.3g} s, {skill.phases.n_phases} phases, {skill.criterion} criterion")  # fmt: skip
    print(skill.report())
    print(_selection_line(skill))
    for path in _figures(skill, metadata["dt"], out):
        print(f"-> {path}")


def _figures(skill: Skill, dt: float, out: Path) -> list[Path]:
    """``determinants.png`` (the criterion per phase and system) and ``timeline.png`` (phase
    weights, per-step scores with the selected system, the selected references' positions)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    names = [f"M{n + 1} {s.name}" for n, s in enumerate(skill.systems)]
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
    paths = [out / "determinants.png"]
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
    paths.append(out / "timeline.png")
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
        raise CommandError(f"--object-pose: the quaternion {values[3:]} is not of unit norm ({float(quaternion.norm()):.6g})")
    return position, quaternion / quaternion.norm()


def _starts(args: argparse.Namespace, recordings: list[Recording], panda: Panda) -> np.ndarray:
    if args.start is not None:
        try:
            q = np.load(args.start, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise CommandError(f"{args.start}: not a readable .npy array ({err})") from None
        q = q[None] if q.ndim == 1 else q
        if q.ndim != 2 or q.shape[1] != 7 or q.shape[0] < 1 or q.dtype.kind not in "fiu":
            raise CommandError(f"{args.start}: the start must be a numeric (7,) or (B, 7) array of joint angles, got {q.dtype} {q.shape}")
        if not np.isfinite(q).all():
            raise CommandError(f"{args.start}: the start holds NaN/inf")
        return q.astype(np.float64)
    if args.starts < 1:
        raise CommandError(f"--starts: got {args.starts}; give a number >= 1")
    limits = tuple(x.numpy() for x in panda.joint_limits)
    return sample_starts(recordings, args.starts, np.random.default_rng(args.seed), joint_limits=limits)


def plan(args: argparse.Namespace) -> None:
    skill, metadata = _read_skill(args.skill)
    if skill.systems[0].spatial_dim != 3:
        raise CommandError(f"{args.skill}: a planar skill; plan needs a skill of 3D poses (the Panda's)")
    recordings = [_decode_recording(r) for r in metadata["recordings"]]
    panda = Panda()
    position, quaternion = _object_pose(args.object_pose)
    dtype = {"float64": torch.float64, "float32": torch.float32}[args.dtype]
    try:
        device = torch.device(args.device)
    except RuntimeError as err:
        raise CommandError(f"--device: {err}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise CommandError(f"--device {args.device}: this torch has no CUDA device")
    skill.to(device=device, dtype=dtype)
    q0 = torch.from_numpy(_starts(args, recordings, panda)).to(device=device, dtype=dtype)
    position, quaternion = position.to(q0), quaternion.to(q0)
    dt, T = float(metadata["dt"]), skill.n_steps
    if not 0 <= args.start_step < T:
        raise CommandError(f"--start-step: got {args.start_step}; give a step in [0, {T}) (the skill has {T} steps)")
    residual, precision = skill.residual(panda, args.strategy, position, quaternion_to_matrix(quaternion))
    warm = skill.warm_start(q0, dt) if skill.joint_states is not None else None
    result = ilqr(
        residual, q0, T, dt, args.control_weight, precision, start=args.start_step, joint_limits=panda.joint_limits,
        u_init=warm, max_iter=args.max_iter,
    )  # fmt: skip
    gripper = np.zeros(T + 1)
    gripper[int(metadata["close_step"]) + 1 :] = 1.0  # joint_positions[t + 1] is the skill's step t
    chosen = -np.ones(len(q0), dtype=np.int64) if warm is None else result.start.cpu().numpy()
    numpy = lambda t: t.detach().cpu().double().numpy()  # noqa: E731  (plan files are float64)
    np.savez(
        args.out, plan_version=PLAN_VERSION, time=np.arange(T + 1) * dt,
        joint_positions=numpy(torch.cat((q0[:, None], result.q), 1)), gripper=gripper, commands=numpy(result.u),
        gains=numpy(result.gains), status=np.array(result.reason), converged=result.converged.cpu().numpy(),
        cost=numpy(result.cost), warm_start=chosen, object_position=numpy(position),
        object_quaternion=numpy(quaternion), object_name=np.array(metadata["object_name"]), strategy=np.array(args.strategy),
    )  # fmt: skip
    source = f"from {args.start}" if args.start is not None else f"drawn from the demonstrations' start Gaussian (seed {args.seed})"
    print(f"{len(q0)} start(s) {source}; {T} steps of {dt:.3g} s, strategy {args.strategy}, "
          f"{'warm starts from the ' + str(len(recordings)) + ' demonstrations' if warm is not None else 'zero initial commands'}")  # fmt: skip
    for b in range(len(q0)):
        kept = f", started from demonstration {chosen[b]}" if chosen[b] >= 0 else ""
        print(f"plan {b}: {result.reason[b]} after {int(result.iterations[b])} iterations, cost {float(result.cost[b]):.4g}{kept}")
    print(f"-> {args.out}")


# -- execute -------------------------------------------------------------------------------
def _load_plan(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            plan_data = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise CommandError(f"{path}: no such plan file") from None
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise CommandError(f"{path}: not a readable .npz plan file ({err})") from None
    missing = [k for k in PLAN_FIELDS if k not in plan_data]
    if missing:
        raise CommandError(f"{path}: missing field {missing[0]!r} (a plan file written by `python -m torchgeom plan`)")
    if plan_data["plan_version"].shape != () or int(plan_data["plan_version"]) != PLAN_VERSION:
        raise CommandError(f"{path}: plan_version is {plan_data['plan_version']!r}; this torchgeom reads version {PLAN_VERSION}")
    sizes: dict[str, int] = {}
    for name, layout in _PLAN_SHAPES.items():
        value = plan_data[name]
        if value.ndim != len(layout):
            raise CommandError(f"{path}: {name} must have {len(layout)} dimensions {layout}, got shape {value.shape}")
        for size, want in zip(value.shape, layout):
            if isinstance(want, str):
                want = sizes.setdefault(want, size)
            if size != want:
                raise CommandError(f"{path}: {name} has shape {value.shape}, which does not match {layout} with {sizes}")
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise CommandError(f"{path}: {name} holds NaN/inf")
    if sizes["T1"] != sizes["T"] + 1:
        raise CommandError(f"{path}: time has {sizes['T1']} entries but commands {sizes['T']} steps (expected one more)")
    if sizes["B"] < 1 or sizes["T"] < 1:
        raise CommandError(f"{path}: holds {sizes['B']} plan(s) of {sizes['T']} step(s); execute needs at least one plan of one step")
    time = plan_data["time"]
    dt = float(time[-1]) / sizes["T"]
    # Uniform to a thousandth of a step: float32 stamps (a few ulps off) pass, uneven ones do not.
    if time[0] != 0 or not dt > 0 or not np.allclose(time, dt * np.arange(sizes["T1"]), rtol=0, atol=1e-3 * dt):
        raise CommandError(f"{path}: time must run from 0 by one positive step dt, got {plan_data['time'][:4].tolist()}...")
    name = plan_data["object_name"]
    if name.shape != () or name.dtype.kind != "U":
        raise CommandError(f"{path}: object_name must be a () string, got {name.dtype} {name.shape}")
    return plan_data


def _yaw(path: Path, quaternion: np.ndarray) -> float:
    w, x, y, z = quaternion
    if abs(x) > 1e-6 or abs(y) > 1e-6:
        raise CommandError(f"{path}: object_quaternion {quaternion.tolist()} is not a rotation about z; "
                           "the simulator stands objects upright on the table")  # fmt: skip
    return 2 * math.atan2(z, w)


def execute(args: argparse.Namespace) -> None:
    from torchgeom.sim import load_object, run_trial

    data = _load_plan(args.plan)
    spec = load_object(args.object if args.object is not None else args.object_spec)
    if spec.name != str(data["object_name"]):
        given = f"--object {args.object}" if args.object is not None else f"--object-spec {args.object_spec} (name {spec.name!r})"
        raise CommandError(f"{args.plan}: the plan is for object_name {str(data['object_name'])!r}, but {given}; "
                           "execute it with the object it was planned for")  # fmt: skip
    time_stamps, q = data["time"], data["joint_positions"]
    dt = float(time_stamps[-1]) / (time_stamps.shape[0] - 1)
    closed = np.flatnonzero(data["gripper"] >= 0.5)
    close = int(closed[0]) - 1 if closed.size else None  # run_trial counts plan steps after the start
    yaw = _yaw(args.plan, data["object_quaternion"])
    wins = 0
    for b in range(q.shape[0]):
        status = str(data["status"][b])
        verdict = run_trial(
            spec, q[b, 1:], dt, q_start=q[b, 0], close_step=close, object_position=data["object_position"],
            object_yaw=yaw, seed=args.seed + b, solver_reason=status if status in NO_PLAN else None,
        )  # fmt: skip
        wins += verdict.success
        shown = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k}: {v}"
                          for k, v in verdict.details.items() if isinstance(v, (float, str)))  # fmt: skip
        outcome = "success" if verdict.success else f"failed: {verdict.reason}"
        print(f"plan {b} ({status}): {outcome}" + (f" ({shown})" if shown else ""))
    print(f"{wins}/{q.shape[0]} succeeded on {spec.name}")


# -- the parser ----------------------------------------------------------------------------
def _command(sub, name: str, help: str, example: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, description=help, epilog=f"example:\n  {example}",
                          formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip


def parser() -> argparse.ArgumentParser:
    examples = "\n".join(line for line in __doc__.splitlines() if line.startswith("    python -m torchgeom"))
    top = argparse.ArgumentParser(
        prog="python -m torchgeom", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fit a skill to demonstration recordings, report it, plan for new starts and object poses, "
                    "and execute the plans in the simulator (docs/own-data.md).",
        epilog=f"examples:\n{examples}\n\neach command has --help with an example",
    )  # fmt: skip
    top.add_argument("--threads", type=int, default=1,
                     help="torch intra-op threads (default 1: the fastest for these small batched solves)")  # fmt: skip
    sub = top.add_subparsers(dest="command", required=True, metavar="{fit,report,plan,execute}")

    p = _command(sub, "fit", "fit a skill to recordings (.npz files or folders of them) and print its determinant table",
                 "python -m torchgeom fit demos/chips_can --systems cartesian,cylindrical,spherical --phases 4 --out can.skill")  # fmt: skip
    p.add_argument("demos", nargs="+", type=Path, metavar="DEMOS", help="recording files, or folders of *.npz recordings")
    p.add_argument("--systems", default="cartesian,cylindrical,spherical", help="comma-separated, simplest first (default all three)")
    p.add_argument("--phases", default="4", help="number of phases, or 'bic' to choose 1..6 by BIC (default 4)")
    p.add_argument("--criterion", choices=("logdet", "likelihood"), default="logdet", help="selection criterion (default logdet)")
    p.add_argument("--references", choices=("blended", "stepwise"), default="blended",
                   help="per-step references (default blended: stepwise ones jump between phase means)")  # fmt: skip
    p.add_argument("--reg", type=float, default=0.0, help="extra ridge in each system's tangent coordinates (default 0)")
    p.add_argument("--terminal-steps", type=int, default=0, help="last steps that track the demonstrations' final states (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="SKILL", help="the skill file to write")
    p.set_defaults(run=fit)

    p = _command(sub, "report", "print a skill's table and selection; write its figures as PNG",
                 "python -m torchgeom report can.skill --out can_report")  # fmt: skip
    p.add_argument("skill", type=Path, metavar="SKILL")
    p.add_argument("--out", type=Path, help="folder of the figures (default: SKILL's name + _report, beside it)")
    p.set_defaults(run=report)

    p = _command(sub, "plan", "plan joint trajectories for an object pose from one or many starts",
                 "python -m torchgeom plan can.skill --object-pose 0.55 0 0.125 1 0 0 0 --starts 4 --out can_plans.npz")  # fmt: skip
    p.add_argument("skill", type=Path, metavar="SKILL")
    p.add_argument("--object-pose", nargs="+", type=float, required=True, metavar="V",
                   help="X Y Z [QW QX QY QZ]: the object frame in the robot base frame (m; identity rotation if omitted)")  # fmt: skip
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--start", type=Path, metavar="Q.npy", help="start configuration(s): a (7,) or (B, 7) .npy array (rad)")
    which.add_argument("--starts", type=int, metavar="N", help="N starts drawn from the demonstrations' start Gaussian")
    p.add_argument("--seed", type=int, default=0, help="seed of the drawn starts (default 0)")
    p.add_argument("--strategy", default="selected", help="selected (default), fusion, or system:<i> (one system only)")
    p.add_argument("--control-weight", type=float, default=0.1, help="R = weight * I on the joint velocities (default 0.1)")
    p.add_argument("--start-step", type=int, default=20, help="the references count from this step on (default 20)")
    p.add_argument("--max-iter", type=int, default=100, help="Gauss-Newton iterations at most (default 100)")
    p.add_argument("--device", default="cpu", help="torch device of the solve, e.g. cuda (default cpu)")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="dtype of the solve (default float64)")
    p.add_argument("--out", type=Path, required=True, metavar="PLAN.npz", help="the plan file to write")
    p.set_defaults(run=plan)

    p = _command(sub, "execute", "run each plan of a plan file in the PyBullet simulator and print the verdicts",
                 "python -m torchgeom execute can_plans.npz --object chips_can")  # fmt: skip
    p.add_argument("plan", type=Path, metavar="PLAN.npz")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--object", help="a bundled object by name (e.g. chips_can)")
    which.add_argument("--object-spec", type=Path, metavar="FILE", help="an object file (TOML) of your own")
    p.add_argument("--seed", type=int, default=0, help="trial seeds are seed + plan index (default 0)")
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
