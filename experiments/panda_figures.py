"""Figures of the Panda experiments (paper Fig. 7, 13, 15, 20, 21), from a sweep's outputs.

    python -m experiments.panda_figures --out results/table1

- ``demonstrations.png`` (Fig. 7 / 20a): the teacher's demonstrations per object in the object
  frame, coloured by the skill's phase at each step;
- ``determinants.png`` (Fig. 15 / 20b): ``|Sigma|`` per phase and system, log scale;
- ``timeline_NAME.png`` (Fig. 21 / 20c): the references' position coordinates in the three
  systems over time (solid, coloured by phase), one reproduction with ``selected`` (dashed),
  and the selected system per step;
- ``paths.png`` (Fig. 13): reproduced grasp-point paths of ``selected`` against ``M1`` in the
  object frame, successes solid, failures dotted;
- ``orientations.png``: each demonstration's hand rotation angle from the skill's Cartesian
  reference over time, as taught (dotted) and as fitted, brought to one finger order (solid).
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

from experiments.teach import _outline  # noqa: E402
from torchgeom import Panda, Skill  # noqa: E402
from torchgeom.alignment import align_at_close  # noqa: E402
from torchgeom.imitation import MultiModeSkill, load_plans  # noqa: E402
from torchgeom.imitation.multimode import system_labels  # noqa: E402
from torchgeom.recordings import load_recordings  # noqa: E402
from torchgeom.rotations import yaw_rotation  # noqa: E402
from torchgeom.sim import load_object  # noqa: E402
from torchgeom.sim.families import GRASP_DEPTH  # noqa: E402
from torchgeom.trials import plan_path  # noqa: E402

PHASE_COLOURS = ("tab:red", "tab:green", "tab:blue", "gold", "tab:purple", "tab:brown")
SYSTEM_COLOURS = ("tab:blue", "tab:orange", "tab:green")
COORDINATES = (
    ("x (m)", "y (m)", "z (m)"),
    ("angle (rad)", "radius (m)", "height (m)"),
    ("polar angle (rad)", "azimuth (rad)", "radius (m)"),
)
SHOWN = 10  # reproductions per method in the path figure


def coordinates(system_index: int, x: torch.Tensor) -> np.ndarray:
    """Readable position coordinates ``(..., 3)`` of manifold points ``x (..., ambient)`` of
    system M1 (x, y, z), M2 (angle, radius, height) or M3 (polar angle, azimuth, radius)."""
    x = x.detach().double()
    if system_index == 0:
        return x[..., :3].numpy()
    if system_index == 1:
        return torch.stack((torch.atan2(x[..., 1], x[..., 0]), x[..., 2], x[..., 3]), -1).numpy()
    d = x[..., :3]
    return torch.stack((torch.acos(d[..., 2].clamp(-1, 1)), torch.atan2(d[..., 1], d[..., 0]), x[..., 3]), -1).numpy()


def grasp_points(plan: np.ndarray, object_position: np.ndarray, object_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """The hand's pose ``(T, 3)``, ``(T, 3, 3)`` of a joint plan in the object frame."""
    p, R = (x.numpy() for x in Panda().fk(torch.from_numpy(plan)))
    Ro = yaw_rotation(float(object_yaw)).numpy()
    return (p - object_position) @ Ro, Ro.T @ R


def _outline_axes(ax, spec) -> None:
    for shape in spec.shapes:
        for line in _outline(shape):
            ax.plot(*line.T, color="0.6", lw=0.7)


def _equal_3d(ax, points: np.ndarray) -> None:
    centre, half = (points.max(0) + points.min(0)) / 2, (points.max(0) - points.min(0)).max() / 2 + 0.02
    ax.set(
        xlim=(centre[0] - half, centre[0] + half),
        ylim=(centre[1] - half, centre[1] + half),
        zlim=(centre[2] - half, centre[2] + half),
    )
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=-135)


def _grid(n: int, size: tuple[float, float], projection: str | None = None):
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = plt.figure(figsize=(size[0] * cols, size[1] * rows))
    return fig, [fig.add_subplot(rows, cols, i + 1, projection=projection) for i in range(n)]


def demonstrations_figure(skills: dict, specs: dict, path: Path) -> Path:
    """Fig. 7: the demonstrations' grasp points per object, coloured by phase."""
    fig, axes = _grid(len(skills), (4.6, 4.4), "3d")
    for ax, (name, entry) in zip(axes, skills.items()):
        modes = entry["skill"].modes
        origin, R = entry["skill"].frame
        _outline_axes(ax, specs[name])
        every = []
        for mode, skill in enumerate(modes):  # a mode's demonstrations dashed after the first's
            positions, rotations = skill.demonstrations[0] @ R.T + origin, R @ skill.demonstrations[1]  # object frame
            points = (positions + GRASP_DEPTH * rotations[..., :, 2]).numpy()  # (M, T, 3)
            phase = skill.h.argmax(0).numpy()
            for m in range(points.shape[0]):
                for k in range(skill.phases.n_phases):
                    steps = np.nonzero(phase == k)[0]
                    if len(steps):
                        seg = points[m, steps.min() : steps.max() + 2]
                        ax.plot(
                            *seg.T,
                            color=PHASE_COLOURS[k],
                            lw=1.3,
                            ls="-" if mode == 0 else "--",
                            label=f"P{k + 1}" if m == 0 and mode == 0 else None,
                        )
                ax.scatter(*points[m, 0], color="k", s=8)
            every.append(points.reshape(-1, 3))
        _equal_3d(ax, np.concatenate(every))
        count = sum(len(skill.demonstrations[0]) for skill in modes)
        ax.set_title(
            f"{name}: {count} demonstrations" + (f", {len(modes)} modes (dashed: mode 2+)" if len(modes) > 1 else ""),
            fontsize=10,
        )
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(
        "Demonstrations (grasp point between the fingertips) in the object frame,\ncoloured by phase; dot: start",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def determinants_figure(skills: dict, selection: dict, path: Path) -> Path:
    """Fig. 15: ``|Sigma|`` per phase and system (log scale); the selected system's bar outlined."""
    fig, axes = _grid(len(skills), (4.2, 3.2))
    for ax, (name, entry) in zip(axes, skills.items()):
        skill: Skill = entry["skill"].modes[0]
        logdets = torch.stack([g.logdet() for g in skill.gaussians]).numpy()  # (3, K)
        K = logdets.shape[1]
        chosen = skill.selected_per_phase.tolist()
        width = 0.27
        for n in range(3):
            values = np.exp(logdets[n])
            bars = ax.bar(
                np.arange(K) + (n - 1) * width, values, width, color=SYSTEM_COLOURS[n], label=system_labels(3)[n]
            )
            for k, bar in enumerate(bars):
                if chosen[k] == n:
                    bar.set_edgecolor("k")
                    bar.set_linewidth(1.5)
        ax.set_yscale("log")
        ax.set_xticks(range(K), [f"P{k + 1}" for k in range(K)])
        n_modes = len(entry["skill"].modes)
        shown = f" (bars: mode 1 of {n_modes})" if n_modes > 1 else ""
        ax.set_title(f"{name}: selected {' '.join(selection[name]['selected'])}{shown}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("|Sigma| (log scale)")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "Determinants of the phase covariances per system\n(outlined: the selected one, logdet criterion)", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def timeline_figure(name: str, skill: Skill, reproduction: tuple[np.ndarray, np.ndarray] | None, path: Path) -> Path:
    """Fig. 21: the references in every system over time (solid, coloured by phase), one
    ``selected`` reproduction (dashed), and the selected system per step."""
    T = skill.n_steps
    phase = skill.h.argmax(0).numpy()
    fig, axes = plt.subplots(10, 1, figsize=(8, 13), sharex=True, gridspec_kw={"height_ratios": [1] * 9 + [0.8]})
    encoded = None
    if reproduction is not None:
        p, R = (torch.from_numpy(x) for x in reproduction)
        encoded = [coordinates(n, s.encode(p, R, check=False)) for n, s in enumerate(skill.systems)]
    t = np.arange(T)
    for n in range(len(skill.systems)):
        ref = coordinates(n, skill.references[n].means)
        for c in range(3):
            ax = axes[3 * n + c]
            for k in range(skill.phases.n_phases):
                steps = np.nonzero(phase == k)[0]
                if len(steps):
                    seg = slice(steps.min(), min(steps.max() + 2, T))
                    ax.plot(t[seg], ref[seg, c], color=PHASE_COLOURS[k], lw=1.6)
            if encoded is not None:
                ax.plot(t, encoded[n][:, c], "k--", lw=1.0)
            ax.set_ylabel(f"M{n + 1}\n{COORDINATES[n][c]}", fontsize=8)
            ax.tick_params(labelsize=7)
    selected = skill.selected.numpy()
    axes[-1].step(t, selected + 1, where="mid", color="k")
    axes[-1].set(yticks=[1, 2, 3], yticklabels=["M1", "M2", "M3"], ylim=(0.5, 3.5), xlabel="time step")
    axes[-1].set_ylabel("selected", fontsize=8)
    fig.suptitle(
        f"{name}: references (solid, coloured by phase P1-P{skill.phases.n_phases}),\na reproduction "
        "with 'selected' (dashed), the selected system",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def paths_figure(
    out: Path, skills: dict, specs: dict, records: Sequence[dict], path: Path, methods=("M1", "selected")
) -> Path:
    """Fig. 13: grasp-point paths of the first :data:`SHOWN` trials of each of ``methods`` in the
    object frame (successes solid, failures dotted)."""
    fig, axes = _grid(len(skills), (4.6, 4.4), "3d")
    verdicts = {(r["task"], r["method"], r["trial"]): r["success"] for r in records}
    styles = {"M1": "tab:blue", "selected": "tab:red"}
    for ax, name in zip(axes, skills):
        _outline_axes(ax, specs[name])
        every = [np.zeros((1, 3))]
        counts = {}
        for method in methods:
            file = plan_path(out, name, method)
            if not file.exists():
                continue
            plans, trials, _ = load_plans(file)
            order = np.argsort(trials)[:SHOWN]
            wins = 0
            for j in order:
                p, R = grasp_points(
                    plans.states[j].numpy(), plans.object_position[j].numpy(), float(plans.object_yaw[j])
                )
                g = p + GRASP_DEPTH * R[:, :, 2]
                ok = verdicts.get((name, method, int(trials[j])), False)
                wins += ok
                ax.plot(*g.T, color=styles.get(method, "k"), lw=1.0, ls="-" if ok else ":")
                every.append(g)
            counts[method] = f"{wins}/{len(order)}"
        _equal_3d(ax, np.concatenate(every))
        ax.set_title(f"{name}: " + ", ".join(f"{m} {c}" for m, c in counts.items()), fontsize=9)
    handles = [plt.Line2D([], [], color=c, label=m) for m, c in styles.items() if m in methods]
    handles += [plt.Line2D([], [], color="k", ls=":", label="failure")]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles))
    fig.suptitle("Reproduced grasp-point paths in the object frame:\n'selected' (red) against M1 (blue)", fontsize=9)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _angle(R1: torch.Tensor, R2: torch.Tensor) -> np.ndarray:
    """Rotation angles (rad) between rotation matrices ``(..., 3, 3)``."""
    cos = ((R1.transpose(-1, -2) @ R2).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.arccos(cos.clamp(-1, 1)).numpy()


def orientations_figure(skills: dict, path: Path) -> Path:
    """Each demonstration's hand rotation from the skill's Cartesian (M1) reference per step:
    as taught (dotted) and as M1 fitted it (solid, :meth:`torchgeom.Skill.fitted_demonstrations`,
    turned by :meth:`torchgeom.Skill.fit`'s ``symmetry``); a demonstration taught in the other finger
    order sits near pi at the closing as taught."""
    fig, axes = _grid(len(skills), (4.2, 3.0))
    for ax, (name, entry) in zip(axes, skills.items()):
        skill: Skill = entry["skill"].modes[0]
        aligned = align_at_close(entry["recordings"], entry["skill"].frame, entry["skill"].mode_demos[0])
        taught, close = aligned.rotations, aligned.close_step
        _, reference = skill.systems[0].decode(skill.references[0].means)  # (T, 3, 3)
        fitted = skill.fitted_demonstrations(0)[1]
        for m in range(fitted.shape[0]):
            colour = f"C{m}"
            ax.plot(_angle(taught[m], reference), color=colour, ls=":", lw=1.0)
            ax.plot(_angle(fitted[m], reference), color=colour, lw=1.2)
        ax.axvline(close, color="k", lw=0.8)
        ax.set(ylim=(0, math.pi), xlabel="time step")
        ax.set_title(name, fontsize=9)
    axes[0].set_ylabel("angle to the M1 reference (rad)")
    fig.suptitle(
        "Hand rotation of each demonstration from the Cartesian reference: as taught (dotted), "
        "as fitted, one finger order (solid);\nvertical line: the gripper closes",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def draw_all(result: dict, out: Path) -> list[Path]:
    """Every figure of a sweep, from :func:`experiments.panda.run`'s result."""
    skills, specs = result["skills"], {s.name: s for s in result["specs"]}
    figures = [
        demonstrations_figure(skills, specs, out / "demonstrations.png"),
        determinants_figure(skills, result["selection"], out / "determinants.png"),
        paths_figure(out, skills, specs, result["records"], out / "paths.png"),
        orientations_figure(skills, out / "orientations.png"),
    ]
    for name, entry in skills.items():
        reproduction = None
        file = plan_path(out, name, "selected")
        if file.exists():
            # The earliest trial planned under the first mode, whose references the timeline draws.
            plans, trials, _ = load_plans(file)
            rows = [i for i in range(len(plans)) if int(plans.mode[i]) == 0]
            if rows:
                j = min(rows, key=lambda i: int(trials[i]))
                p, R = grasp_points(
                    plans.states[j].numpy(), plans.object_position[j].numpy(), float(plans.object_yaw[j])
                )
                origin, F = (x.numpy() for x in entry["skill"].frame)
                reproduction = ((p - origin) @ F, F.T @ R)  # in the skill's frame, as its references
        figures.append(timeline_figure(name, entry["skill"].modes[0], reproduction, out / f"timeline_{name}.png"))
    return figures


def main(argv: Sequence[str] | None = None) -> list[Path]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="a Table I or box-opening output folder")
    args = parser.parse_args(argv)
    groups = json.loads((args.out / "config.json").read_text())["groups"]
    records = [json.loads(line) for line in (args.out / "trials.jsonl").read_text().splitlines() if line.strip()]
    skills, selection, specs = {}, {}, []
    for entry in groups.values():
        spec = load_object(entry["config"]["source"])
        recordings = load_recordings(args.out / "demos" / spec.name, spec.name)
        skill = MultiModeSkill.load(args.out / "skills" / f"{spec.name}.skill")  # as the sweep fitted it
        skills[spec.name] = {"skill": skill, "recordings": recordings}
        selection[spec.name] = {"selected": skill.selection_labels()}
        specs.append(spec)
    paths = draw_all({"skills": skills, "selection": selection, "records": records, "specs": specs}, args.out)
    for p in paths:
        print(f"figure: {p}")
    return paths


if __name__ == "__main__":
    main()
