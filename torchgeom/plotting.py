"""Figures of planar skills, after the paper's Fig. 1 (Gaussians in each system) and Fig. 2
(reproductions from several initial states). Headless (Agg); every function writes PNG files.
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
    ax_c.set(title="M1 Cartesian: position $(x_{1,1}, x_{2,1})$", xlabel="x [m]", ylabel="y [m]", aspect="equal")
    ax_p.set(title="M2 polar: position $(x_{1,2}, x_{2,2})$", xlabel="polar angle [rad]", ylabel="radius [m]")
    ax_pc.set(title="M2 Gaussians drawn in Cartesian space", xlabel="x [m]", ylabel="y [m]", aspect="equal")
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


def planar_reproductions(arm, q0: Tensor, obj_pos: Tensor, obj_angle: Tensor, plans: dict[str, Tensor], demos: Tensor, path: Path) -> Path:
    """Fig. 2: the arm along each method's plans from a few initial states, lightest first.

    Args:
        arm: a :class:`~torchgeom.robots.PlanarArm`.
        q0: initial states ``(n, D)``; obj_pos ``(n, 2)``, obj_angle ``(n,)``: object poses.
        plans: per method the planned states ``(n, T, D)``.
        demos: demonstrated positions ``(M, T, 2)`` in the object frame (drawn per object).
    """
    n = q0.shape[0]
    fig, axes = plt.subplots(len(plans), n, figsize=(3.6 * n, 3.6 * len(plans)), squeeze=False)
    for row, (method, q) in enumerate(plans.items()):
        for col in range(n):
            ax = axes[row, col]
            states = torch.cat((q0[col : col + 1], q[col]))
            shown = torch.linspace(0, states.shape[0] - 1, 8).round().long()
            for i, t in enumerate(shown):
                links = arm.link_positions(states[t])
                shade = 0.85 - 0.85 * i / (len(shown) - 1)
                ax.plot(links[:, 0], links[:, 1], "-o", c=str(shade), ms=2.5, lw=1.5)
            tip, _ = arm.fk(states)
            ax.plot(tip[:, 0], tip[:, 1], c="tab:blue", lw=1)
            c, s = torch.cos(obj_angle[col]), torch.sin(obj_angle[col])
            rot = torch.stack((torch.stack((c, -s)), torch.stack((s, c))))
            world = demos @ rot.T + obj_pos[col]
            for demo in world:
                ax.plot(demo[:, 0], demo[:, 1], c="tab:red", lw=0.6, alpha=0.5)
            ax.scatter(*obj_pos[col], c="k", marker="x", s=50, zorder=5)
            ax.set(aspect="equal", xlim=(-1.3, 1.3), ylim=(-0.6, 1.4))
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(method)
    fig.suptitle("Reproductions from new initial states (light: start, dark: end; red: demonstrations)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def planar_figures(skill, arm, q0, obj_pos, obj_angle, plans, out: Path, name: str) -> list[Path]:
    """Both planar figures into ``out``: ``{name}_gaussians.png``, ``{name}_reproductions.png``."""
    demos = skill.demonstrations
    return [
        planar_gaussians(skill, demos[0], Path(out) / f"{name}_gaussians.png"),
        planar_reproductions(arm, q0, obj_pos, obj_angle, plans, demos[0], Path(out) / f"{name}_reproductions.png"),
    ]
