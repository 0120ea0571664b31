"""Figures of planar skills, after the paper's Fig. 1 (Gaussians in each system), Fig. 2
(reproductions from several initial states) and Fig. 3 (regenerated paths by phase), and the
sweeps' success curves (:func:`success_curve`, :func:`success_figure`). Headless (Agg); every
figure function writes a PNG file and returns its path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor

PHASE_COLOURS = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown")
MARKERS = ("o", "+", "*", "s", "x", "^")


def _figure(rows: int, cols: int, figsize: tuple[float, float], **kwargs):
    """A figure and its axes, drawn without pyplot: matplotlib is imported only when a figure
    is drawn, and no backend is set (a notebook's stays as it is); ``savefig`` writes PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(rows, cols, **kwargs)


def _ellipse(mean: Tensor, cov: Tensor, n: int = 64) -> Tensor:
    """Points ``(n, 2)`` of the one-standard-deviation contour of ``N(mean, cov)`` in 2D."""
    a = torch.linspace(0, 2 * math.pi, n, dtype=cov.dtype)
    return mean + torch.stack((a.cos(), a.sin()), -1) @ torch.linalg.cholesky(cov).T


def _angle(unit: Tensor) -> Tensor:
    return torch.atan2(unit[..., 1], unit[..., 0])


def planar_gaussians(skill, positions: Tensor, path: Path) -> Path:
    """Fig. 1: per phase, position Gaussians in Cartesian and polar coordinates (the polar ones
    also drawn back in Cartesian space) and orientation Gaussians on ``S^1``.

    Args:
        skill: a planar :class:`~torchgeom.skill.Skill` with systems ``[Cartesian2D, Polar]``.
        positions: its demonstrated positions ``(M, T, 2)`` in the object frame.
    """
    cart, polar = skill.gaussians[0], skill.gaussians[1]
    fig, axes = _figure(2, 3, figsize=(15, 9.5))
    (ax_c, ax_p, ax_pc), (ax_oc, ax_op, ax_sel) = axes
    phase = skill.h.argmax(0)
    demo_phi = _angle(positions)
    for k in range(skill.phases.n_phases):
        colour, marker = PHASE_COLOURS[k % 6], MARKERS[k % 6]
        at = phase == k
        ax_c.scatter(positions[:, at, 0], positions[:, at, 1], s=8, c=colour, marker=marker)
        ax_c.plot(*_ellipse(cart.mean[k, :2], cart.cov[k, :2, :2]).T, c=colour)
        ax_p.scatter(demo_phi[:, at], positions[:, at].norm(dim=-1), s=8, c=colour, marker=marker)
        phi0, rho0 = _angle(polar.mean[k, :2]), polar.mean[k, 2]
        contour = _ellipse(torch.stack((phi0, rho0)), polar.cov[k, :2, :2])
        ax_p.plot(*contour.T, c=colour)
        ax_pc.scatter(positions[:, at, 0], positions[:, at, 1], s=8, c=colour, marker=marker)
        back = contour[:, 1:] * torch.stack((contour[:, 0].cos(), contour[:, 0].sin()), -1)
        ax_pc.plot(*back.T, c=colour)
        # (ambient, tangent) index of the heading: Cartesian (x, y, cos, sin), polar (cos, sin, rho, cos, sin).
        for ax, gaussian, (a, v) in ((ax_oc, cart, (2, 2)), (ax_op, polar, (3, 2))):
            mean = _angle(gaussian.mean[k, a : a + 2])
            sd = gaussian.cov[k, v, v].sqrt()
            arc = mean + torch.linspace(-1, 1, 32, dtype=sd.dtype) * sd
            radius = 1 + 0.08 * k
            ax.plot(radius * arc.cos(), radius * arc.sin(), c=colour, lw=3)
            ax.scatter(radius * mean.cos(), radius * mean.sin(), c=colour, marker=marker, s=60)
    ax_c.set(title="M1 Cartesian: position $(x_{1,1}, x_{2,1})$", xlabel="x", ylabel="y", aspect="equal")
    ax_p.set(title="M2 polar: position $(x_{1,2}, x_{2,2})$", xlabel="polar angle [rad]", ylabel="radius")
    ax_pc.set(title="M2 Gaussians drawn in Cartesian space", xlabel="x", ylabel="y", aspect="equal")
    for ax, title in (
        (ax_oc, "M1 orientation on $S^1$ (absolute)"),
        (ax_op, "M2 orientation on $S^1$ (relative to polar angle)"),
    ):
        circle = torch.linspace(0, 2 * math.pi, 128)
        ax.plot(circle.cos(), circle.sin(), c="0.8", lw=1)
        ax.set(title=title, aspect="equal", xlim=(-1.5, 1.5), ylim=(-1.5, 1.5))
    steps = torch.arange(skill.n_steps)
    for n, system in enumerate(skill.systems):
        ax_sel.plot(steps, skill.logdet[n], label=f"M{n + 1} {system.name}")
    ax_sel.step(steps, skill.logdet[skill.selected, steps], c="k", ls=":", where="mid", label="selected")
    ax_sel.set(title=f"log|Sigma| per step (selected by {skill.criterion})", xlabel="step", ylabel="log det")
    ax_sel.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _outline(ax, outline) -> None:
    for points, style in outline:
        ax.plot(points[:, 0], points[:, 1], c="k", ls=style, lw=1.5, zorder=4)


def _frame(ax, *points: Tensor, pad: float = 0.25) -> None:
    """Equal-aspect limits around ``points`` (each ``(..., 2)``), padded by ``pad`` of their extent."""
    everything = torch.cat([p.reshape(-1, 2) for p in points])
    low, high = everything.amin(0), everything.amax(0)
    margin = pad * (high - low).max()
    ax.set(aspect="equal", xlim=(low[0] - margin, high[0] + margin), ylim=(low[1] - margin, high[1] + margin))


def _before_start(ax, trial: Tensor, start: int) -> None:
    """The free part of a path, before the references count: thin and dotted."""
    ax.plot(trial[: start + 1, 0], trial[: start + 1, 1], c="0.55", ls=":", lw=0.8, zorder=2)


def planar_paths(
    paths: dict[str, Tensor],
    successes: dict[str, list[bool]],
    final_arms: dict[str, Tensor],
    demos: Tensor,
    outline: list[tuple[Tensor, str]],
    path: Path,
    start: int = 0,
) -> Path:
    """Fig. 2: per method, the end-effector paths of several trials in the object frame.

    Args:
        paths: per method the end-effector positions ``(n, T, 2)`` of ``n`` trials, object frame.
        successes: per method ``n`` flags; a success path is green and ends in a dot, a failure
            red and ends in a cross.
        final_arms: per method one trial's final arm ``(dof + 1, 2)`` (base, joints, tip) in its
            object's frame, drawn once.
        demos: demonstrated positions ``(M, T, 2)`` in the object frame (light grey).
        outline: the object, ``(points (k, 2), line style)`` polylines in its frame.
        start: first step whose references count; the steps before it are drawn dotted.
    """
    methods = list(paths)
    fig, axes = _figure(1, len(methods), figsize=(4.2 * len(methods), 4.6), squeeze=False)
    for ax, method in zip(axes[0], methods):
        for demo in demos:
            ax.plot(demo[:, 0], demo[:, 1], c="0.8", lw=3, zorder=1)
        arm = final_arms[method]
        ax.plot(arm[:, 0], arm[:, 1], "-o", c="0.4", lw=2.5, ms=4, zorder=2)
        for trial, ok in zip(paths[method], successes[method]):
            colour = "tab:green" if ok else "tab:red"
            _before_start(ax, trial, start)
            ax.plot(
                trial[start:, 0], trial[start:, 1], c=colour, lw=1.6 if ok else 0.8, alpha=0.9 if ok else 0.6, zorder=3
            )
            ax.scatter(*trial[-1], c=colour, marker="o" if ok else "x", s=36, zorder=5)
        _outline(ax, outline)
        n_ok = sum(successes[method])
        ax.set(title=f"{method}: {n_ok}/{len(successes[method])} succeed", xlabel="x (object frame)")
        _frame(ax, demos, torch.cat(list(final_arms.values())), *[p for p, _ in outline])
    axes[0, 0].set_ylabel("y (object frame)")
    fig.suptitle(
        "End-effector paths in the object frame. Grey: demonstrations; green, ending in a dot: success; red, ending in "
        "a cross: failure;\ndotted: before the references count; dark grey: one trial's final arm; black: the object",
        fontsize=8.5,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=100)
    return path


def planar_phase_paths(
    skill,
    paths: dict[str, Tensor],
    successes: dict[str, list[bool]],
    outline: list[tuple[Tensor, str]],
    path: Path,
    start: int = 0,
) -> Path:
    """The regenerated paths of each method in the object frame, coloured by the skill's phase
    of largest weight at each step, against the object (as the paper's Fig. 3, bottom left).

    Args:
        skill: the planar :class:`~torchgeom.skill.Skill` the paths reproduce.
        paths: per method the end-effector positions ``(n, T, 2)`` in the object frame.
        successes: per method ``n`` flags; failures are drawn thin and faint.
        outline: the object, ``(points (k, 2), line style)`` polylines in its frame.
        start: first step whose references count; the steps before it are drawn dotted.
    """
    phase = skill.h.argmax(0)
    demos = skill.demonstrations[0]
    methods = list(paths)
    fig, axes = _figure(1, len(methods), figsize=(4.8 * len(methods), 4.8), squeeze=False)
    for ax, method in zip(axes[0], methods):
        _outline(ax, outline)
        for demo in demos:
            ax.plot(demo[:, 0], demo[:, 1], c="0.85", lw=4, zorder=1)
        for trial, ok in zip(paths[method], successes[method]):
            _before_start(ax, trial, start)
            style = {"lw": 2.0, "alpha": 0.9} if ok else {"lw": 0.8, "alpha": 0.35}
            for k in range(skill.phases.n_phases):
                # The phase's steps from ``start`` on, joined to the next phase's first step.
                steps = torch.nonzero((phase == k) & (torch.arange(phase.numel()) >= start)).flatten()
                if steps.numel() == 0:
                    continue
                segment = trial[int(steps.min()) : min(int(steps.max()) + 2, trial.shape[0])]
                ax.plot(segment[:, 0], segment[:, 1], c=PHASE_COLOURS[k % 6], zorder=3, **style)
            ax.scatter(*trial[-1], c="k", marker="o" if ok else "x", s=20, zorder=5)
        for k in range(skill.phases.n_phases):
            at = demos[:, phase == k].reshape(-1, 2).mean(0)  # where the demonstrations spend phase k
            ax.annotate(f"P{k + 1}", at.tolist(), color=PHASE_COLOURS[k % 6], fontsize=12, fontweight="bold", zorder=6)
            ax.plot([], [], c=PHASE_COLOURS[k % 6], lw=2, label=f"P{k + 1}")
        n_ok = sum(successes[method])
        ax.set(
            title=f"{method}: regenerated paths ({n_ok}/{len(successes[method])} succeed)", xlabel="x (object frame)"
        )
        _frame(ax, demos, *[p for p, _ in outline], pad=0.35)
        ax.legend(loc="lower left", fontsize=8)
    axes[0, 0].set_ylabel("y (object frame)")
    fig.suptitle(
        "Regenerated paths coloured by phase; bold, ending in a dot: success; faint, ending in a cross: failure\n"
        "(grey: the demonstrations; dotted: before the references count; black: the object, dashed: the arc of its handle)",
        fontsize=8.5,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=100)
    return path


def success_curve(ax, xs: Sequence[float], cells: Sequence[dict], **style) -> None:
    """One line of success rate against ``xs`` on ``ax``: at each point the mean over seeds of a
    :func:`torchgeom.trials.tally` cell's per-seed rates, bars from the worst to the best seed;
    ``style``: ``errorbar``'s keywords (``label``, ...)."""
    rates = [[s["successes"] / s["trials"] for s in c["per_seed"].values()] for c in cells]
    mean = [sum(r) / len(r) for r in rates]
    low = [m - min(r) for m, r in zip(mean, rates)]
    high = [max(r) - m for m, r in zip(mean, rates)]
    ax.errorbar(list(xs), mean, yerr=[low, high], **{"marker": "o", "ms": 3, "capsize": 2, **style})


def success_figure(
    lines: dict[str, tuple[Sequence[float], Sequence[dict]]],
    path: Path,
    *,
    title: str,
    xlabel: str,
    ticks: tuple[Sequence[float], Sequence[str]] | None = None,
    styles: dict[str, dict] | None = None,
) -> Path:
    """Success rate against one variable, one :func:`success_curve` per entry of ``lines``
    (label -> ``(xs, tally cells)``), each shifted sideways by a little so that bars at one x stay
    apart; ``ticks``: the x ticks' positions and labels; ``styles``: per label ``errorbar``'s
    keywords (colour, line style, ...)."""
    fig, ax = _figure(1, 1, figsize=(6.4, 4.2))
    everything = [x for xs, _ in lines.values() for x in xs]
    width = (max(everything) - min(everything)) if everything else 0.0
    for k, (label, (xs, cells)) in enumerate(lines.items()):
        shift = (k - (len(lines) - 1) / 2) * 0.006 * (width or 1.0)
        success_curve(ax, [x + shift for x in xs], cells, label=label, **(styles or {}).get(label, {}))
    if ticks is not None:
        ax.set_xticks(list(ticks[0]), list(ticks[1]))
    ax.set(ylim=(-0.05, 1.05), xlabel=xlabel, ylabel="success rate", title=title)
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    if lines:
        ax.legend(fontsize=7, loc="best", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
