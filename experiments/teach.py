"""Scripted demonstrations of an object, after the paper's Fig. 7 (kinesthetic teaching).

    python -m experiments.teach --object chips_can --out runs/demos [--demos 6] [--seed 0]
    python -m experiments.teach --object-spec my_object.toml --out runs/demos
    python -m experiments.teach --all --out runs/demos

Writes ``OUT/NAME/demo_XX.npz`` (the schema of ``torchgeom.recordings``), ``OUT/NAME/teacher.json``
(every attempt and the teacher's own success) and ``OUT/NAME/demonstrations.png``: the hand's
paths in the object frame with its axes at a few steps (x red, y green, z blue) and the
object's outline, in 3D and seen from above.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchgeom.recordings import Recording, save_recording  # noqa: E402
from torchgeom.sim.objects import ObjectSpec, Shape, load_object, object_names  # noqa: E402
from torchgeom.sim.teacher import run_teacher  # noqa: E402

TRIAD_LENGTH = 0.03  # m
TRIADS = 5  # per demonstration
DEMO_COLOURS = plt.get_cmap("tab10").colors


def _rpy(rpy: Sequence[float]) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _outline(shape: Shape) -> list[np.ndarray]:
    """Polylines ``(n, 3)`` tracing a primitive in the object frame."""
    a = np.linspace(0, 2 * math.pi, 49)
    circle = np.stack((np.cos(a), np.sin(a), np.zeros_like(a)), -1)
    s = shape.sizes
    lines: list[np.ndarray] = []
    if shape.kind == "box":
        half = np.asarray(s["size"]) / 2
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
        for i in range(8):
            for j in range(i + 1, 8):
                if np.count_nonzero(corners[i] != corners[j]) == 1:
                    lines.append(corners[[i, j]])
    elif shape.kind == "sphere":
        r = s["radius"]
        for turn in (np.eye(3), _rpy((math.pi / 2, 0, 0)), _rpy((0, math.pi / 2, 0))):
            lines.append(r * circle @ turn.T)
    else:  # cylinder or capsule, along z
        r, h = s["radius"], s["length"]
        for z in np.linspace(-h / 2, h / 2, 3):
            lines.append(r * circle + [0, 0, z])
        for k in range(0, 48, 12):
            lines.append(np.array([r * circle[k] + [0, 0, -h / 2], r * circle[k] + [0, 0, h / 2]]))
        if shape.kind == "capsule":
            b = np.linspace(0, math.pi / 2, 13)
            for sign in (-1, 1):
                for k in range(0, 48, 12):
                    d = circle[k]
                    arc = np.stack([r * math.cos(t) * d + [0, 0, sign * (h / 2 + r * math.sin(t))] for t in b])
                    lines.append(arc)
    R, p = _rpy(shape.rpy), np.asarray(shape.position)
    return [line @ R.T + p for line in lines]


def demonstrations_figure(spec: ObjectSpec, recordings: Sequence[Recording], path: Path, title: str = "") -> Path:
    """The demonstrations of ``spec`` in its object frame (3D and top view) as a PNG."""
    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    for shape in spec.shapes:
        for line in _outline(shape):
            ax3.plot(*line.T, color="0.55", lw=0.8)
            top.plot(line[:, 0], line[:, 1], color="0.55", lw=0.8)
    for m, rec in enumerate(recordings):
        colour = DEMO_COLOURS[m % len(DEMO_COLOURS)]
        p = rec.ee_position
        R = rec.ee_rotation().numpy()
        ax3.plot(*p.T, color=colour, lw=1.6, label=f"demo {m}")
        top.plot(p[:, 0], p[:, 1], color=colour, lw=1.6)
        ax3.scatter(*p[0], color=colour, marker="o", s=18)
        close = rec.close_step if rec.close_step is not None else rec.n_steps - 1
        ax3.scatter(*p[close], color=colour, marker="*", s=60)
        top.scatter(p[close, 0], p[close, 1], color=colour, marker="*", s=60)
        for t in np.linspace(0, rec.n_steps - 1, TRIADS).round().astype(int):
            for axis, c in zip(range(3), ("r", "g", "b")):
                tip = p[t] + TRIAD_LENGTH * R[t, :, axis]
                ax3.plot(*np.stack((p[t], tip)).T, color=c, lw=1.0)
                top.plot([p[t, 0], tip[0]], [p[t, 1], tip[1]], color=c, lw=0.8)
    every = np.concatenate([r.ee_position for r in recordings] + [line for s in spec.shapes for line in _outline(s)])
    centre, half = (every.max(0) + every.min(0)) / 2, (every.max(0) - every.min(0)).max() / 2 + 0.02
    ax3.set(
        xlim=(centre[0] - half, centre[0] + half),
        ylim=(centre[1] - half, centre[1] + half),
        zlim=(centre[2] - half, centre[2] + half),
        xlabel="x (m)",
        ylabel="y (m)",
        zlabel="z (m)",
    )
    ax3.set_box_aspect((1, 1, 1))
    ax3.view_init(elev=25, azim=-135)
    ax3.legend(loc="upper left", fontsize=8)
    top.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title="seen from above (object frame)")
    top.grid(alpha=0.3)
    fig.suptitle(
        title
        or f"{spec.name}: {len(recordings)} demonstrations of the hand (panda_hand) in the object frame; "
        "o start, * gripper closes"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def teach_object(spec: ObjectSpec, out: Path, n_demos: int, seed: int, spread: str = "narrow") -> dict:
    """Teach one object with the teacher of ``spread`` (``ObjectSpec.spread``), write its
    recordings, report and figure; return the report."""
    folder = out / spec.name
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("demo_*.npz"):
        old.unlink()  # a folder of recordings is one teaching run, never a mix of two
    result = run_teacher(spec.spread(spread), n_demos, seed)
    for m, rec in enumerate(result.recordings):
        save_recording(rec, folder / f"demo_{m:02d}.npz")
    executed = [a for a in result.attempts if a.reason != "ik"]
    report = {
        "object": spec.name,
        "source": spec.source,
        "seed": seed,
        "spread": spread,
        "demonstrations": len(result.recordings),
        "simulated_attempts": len(executed),
        "simulated_successes": sum(a.success for a in executed),
        "teacher_success_rate": result.success_rate,
        "ik_failures": sum(a.reason == "ik" for a in result.attempts),
        "attempts": [
            {"demo": a.demo, "retry": a.retry, "success": a.success, "reason": a.reason} for a in result.attempts
        ],
        "seconds": round(result.seconds, 2),
        "steps": [r.n_steps for r in result.recordings],
        "close_steps": [r.close_step for r in result.recordings],
        "dt": result.recordings[0].dt,
    }
    (folder / "teacher.json").write_text(json.dumps(report, indent=2))
    demonstrations_figure(spec, result.recordings, folder / "demonstrations.png")
    return report


def main(argv: Sequence[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--object", help=f"a bundled object: {', '.join(object_names())}")
    which.add_argument("--object-spec", type=Path, help="an object file (TOML) of your own")
    which.add_argument("--all", action="store_true", help="every bundled object")
    parser.add_argument("--out", type=Path, required=True, help="output folder (one sub-folder per object)")
    parser.add_argument("--demos", type=int, default=6, help="demonstrations per object (default 6)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--spread",
        default="narrow",
        help="the teacher's spread: narrow (the object file's [teacher]) or a variant such as wide ([teacher.wide])",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    specs = [load_object(n) for n in (object_names() if args.all else [args.object or args.object_spec])]
    if args.all:  # every object that has the spread
        skipped = [s.name for s in specs if args.spread not in s.spreads]
        specs = [s for s in specs if args.spread in s.spreads]
        if skipped:
            print(f"--spread {args.spread}: skipping {', '.join(skipped)} (no such teacher in the file)")
    elif args.spread not in specs[0].spreads:
        parser.error(f"--spread: {specs[0].name} has the spreads {list(specs[0].spreads)}, not {args.spread!r}")
    reports = []
    for spec in specs:
        report = teach_object(spec, args.out, args.demos, args.seed, args.spread)
        reports.append(report)
        print(
            f"{report['object']}: teacher success {report['simulated_successes']}/{report['simulated_attempts']} "
            f"in the simulator ({report['ik_failures']} IK rejections), {report['demonstrations']} demonstrations, "
            f"{report['seconds']:.1f} s -> {args.out / report['object']}"
        )
    return reports


if __name__ == "__main__":
    main()
