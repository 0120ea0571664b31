"""Figures of planar skills, after the paper's Fig. 1 (Gaussians in each system), Fig. 2
(reproductions from several initial states) and Fig. 3 (regenerated paths by phase). Headless
(Agg); every function writes a PNG file and returns its path.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from torch import Tensor  # noqa: E402

PHASE_COLOURS = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown")
MARKERS = ("o", "+", "*", "s", "x", "^")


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
    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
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
    for ax, title in ((ax_oc, "M1 orientation on $S^1$ (absolute)"), (ax_op, "M2 orientation on $S^1$ (relative to polar angle)")):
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
    plt.close(fig)
    return path


def _outline(ax, outline) -> None:
    for points, style in outline:
        ax.plot(points[:, 0], points[:, 1], c="k", ls=style, lw=1.5, zorder=4)


def planar_paths(
    paths: dict[str, Tensor],
    successes: dict[str, list[bool]],
    final_arms: dict[str, Tensor],
    demos: Tensor,
    outline: list[tuple[Tensor, str]],
    path: Path,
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
    """
    methods = list(paths)
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 4.6), squeeze=False)
    everything = torch.cat([demos.reshape(-1, 2)] + [p.reshape(-1, 2) for p in paths.values()])
    low, high = everything.amin(0), everything.amax(0)
    pad = 0.08 * (high - low).max()
    for ax, method in zip(axes[0], methods):
        for demo in demos:
            ax.plot(demo[:, 0], demo[:, 1], c="0.8", lw=2.5, zorder=1)
        arm = final_arms[method]
        ax.plot(arm[:, 0], arm[:, 1], "-o", c="0.45", lw=2, ms=4, zorder=2)
        for trial, ok in zip(paths[method], successes[method]):
            colour = "tab:green" if ok else "tab:red"
            ax.plot(trial[:, 0], trial[:, 1], c=colour, lw=1, alpha=0.85, zorder=3)
            ax.scatter(*trial[-1], c=colour, marker="o" if ok else "x", s=30, zorder=5)
        _outline(ax, outline)
        n_ok = sum(successes[method])
        ax.set(title=f"{method}: {n_ok}/{len(successes[method])} succeed", aspect="equal")
        ax.set(xlim=(low[0] - pad, high[0] + pad), ylim=(low[1] - pad, high[1] + pad), xlabel="x (object frame)")
    axes[0, 0].set_ylabel("y (object frame)")
    fig.suptitle(
        "End-effector paths in the object frame (grey: demonstrations; green dot: success, red cross: failure; "
        "dark grey: one final arm pose; black: the object)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def planar_phase_paths(skill, paths: dict[str, Tensor], outline: list[tuple[Tensor, str]], path: Path) -> Path:
    """The regenerated paths of each method in the object frame, coloured by the skill's phase
    of largest weight at each step, against the object (as the paper's Fig. 3, bottom left).

    Args:
        skill: the planar :class:`~torchgeom.skill.Skill` the paths reproduce.
        paths: per method the end-effector positions ``(n, T, 2)`` in the object frame.
        outline: the object, ``(points (k, 2), line style)`` polylines in its frame.
    """
    phase = skill.h.argmax(0)
    demos = skill.demonstrations[0]
    methods = list(paths)
    fig, axes = plt.subplots(1, len(methods), figsize=(4.6 * len(methods), 4.6), squeeze=False)
    everything = torch.cat([demos.reshape(-1, 2)] + [p.reshape(-1, 2) for p in paths.values()])
    low, high = everything.amin(0), everything.amax(0)
    pad = 0.08 * (high - low).max()
    for ax, method in zip(axes[0], methods):
        _outline(ax, outline)
        for demo in demos:
            ax.plot(demo[:, 0], demo[:, 1], c="0.85", lw=3, zorder=1)
        for trial in paths[method]:
            for k in range(skill.phases.n_phases):
                # Each phase's steps, joined to the next phase's first step so the path is unbroken.
                steps = torch.nonzero(phase == k).flatten()
                if steps.numel() == 0:
                    continue
                upto = min(int(steps.max()) + 2, trial.shape[0])
                segment = trial[int(steps.min()) : upto]
                ax.plot(segment[:, 0], segment[:, 1], c=PHASE_COLOURS[k % 6], lw=1.2, alpha=0.8, zorder=3)
        for k in range(skill.phases.n_phases):
            ax.plot([], [], c=PHASE_COLOURS[k % 6], lw=2, label=f"P{k + 1}")
        ax.set(title=f"{method}: regenerated paths", aspect="equal", xlabel="x (object frame)")
        ax.set(xlim=(low[0] - pad, high[0] + pad), ylim=(low[1] - pad, high[1] + pad))
        ax.legend(loc="best", fontsize=8)
    axes[0, 0].set_ylabel("y (object frame)")
    fig.suptitle("Paths coloured by phase (grey: demonstrations; black: the object; dashed: the arc its handle moves on)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
