"""Planar grasping (paper, sec. IV-A, Fig. 1-2, Table II): six demonstrations approach an object
from different directions while pointing at it, the radius shrinking phase by phase.

Success: the final end effector within ``RADIUS_TOL`` of the approach radius (the demonstrations'
mean final distance to the object, from any direction) and pointing at the object within
``ANGLE_TOL``.

    python -m experiments.planar_grasp --trials 50 --seed 0 --out results/planar_grasp
"""

from __future__ import annotations

import math

import torch

from experiments import planar

F64 = torch.float64
N_DEMOS, N_STEPS = 6, 60
RADII = (0.45, 0.30, 0.15)  # radius dwelt at in each phase
RADIUS_TOL = 0.02  # m
ANGLE_TOL = math.radians(10.0)


def demonstrations(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``(positions (6, T, 2), angles (6, T))`` in the object frame, from a scripted teacher.

    Directions spread over the robot's side of the object (polar angles -160 to -20 degrees),
    each with its own drift, radius staircase timing and heading jitter.
    """
    s = torch.linspace(0, 1, N_STEPS, dtype=F64)
    direction = torch.linspace(math.radians(-160), math.radians(-20), N_DEMOS, dtype=F64)
    direction = direction + 0.1 * torch.randn(N_DEMOS, dtype=F64, generator=g)
    drift = 0.05 * torch.randn(N_DEMOS, 1, dtype=F64, generator=g) * s
    phi = direction[:, None] + drift
    shift = 0.03 * torch.randn(N_DEMOS, 2, 1, dtype=F64, generator=g)  # when each step happens
    step = lambda at: torch.sigmoid(25 * (s - at))  # noqa: E731
    rho = RADII[0] - (RADII[0] - RADII[1]) * step(1 / 3 + shift[:, 0]) - (RADII[1] - RADII[2]) * step(2 / 3 + shift[:, 1])
    rho = rho + 0.003 * torch.randn(N_DEMOS, N_STEPS, dtype=F64, generator=g)
    positions = rho[..., None] * torch.stack((torch.cos(phi), torch.sin(phi)), -1)
    angles = phi + math.pi + 0.03 * torch.randn(N_DEMOS, N_STEPS, dtype=F64, generator=g)
    return positions, angles


def object_poses(g: torch.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Objects around ``(0, 0.8)`` (+-0.1 m), turned by up to +-30 degrees."""
    position = torch.tensor([0.0, 0.8], dtype=F64) + 0.1 * (2 * torch.rand(n, 2, dtype=F64, generator=g) - 1)
    return position, math.radians(30) * (2 * torch.rand(n, dtype=F64, generator=g) - 1)


def score(skill, q, obj_pos, obj_angle) -> dict:
    """Radius and pointing errors of the final pose."""
    p, a = planar.object_frame(q, obj_pos, obj_angle)
    target = skill.demonstrations[0][:, -1].norm(dim=-1).mean().item()  # demonstrated final radius
    radius_error = (p[-1].norm() - target).abs().item()
    pointing_error = planar.wrap(a[-1] - torch.atan2(p[-1, 1], p[-1, 0]) - math.pi).abs().item()
    return {
        "success": radius_error < RADIUS_TOL and pointing_error < ANGLE_TOL,
        "radius_error": radius_error,
        "pointing_error_deg": math.degrees(pointing_error),
    }


def main(argv: list[str] | None = None) -> dict:
    args = planar.arguments(__doc__.split("\n\n")[0], "results/planar_grasp").parse_args(argv)
    positions, angles = demonstrations(torch.Generator().manual_seed(args.seed))
    task = planar.Task("planar_grasp", positions, angles, 3, object_poses, score)
    return planar.run(task, args)


if __name__ == "__main__":
    main()
