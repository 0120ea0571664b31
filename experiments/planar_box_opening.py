"""Planar box opening (paper, sec. IV-B, Fig. 3, Table II): one demonstration reaches the edge
of a lid hinged at the object origin, follows the edge along an arc about the hinge, and holds
the lid open (three thirds: reach, open, hold; the hold makes the last phase's reference the
open lid, since stepwise references are phase means).

Success: from two steps after the reach to the end (opening and hold) the end effector stays
within ``RADIUS_TOL`` of the lid's radius, and the final opening angle is within ``ANGLE_TOL``
of the demonstrated one.

    python -m experiments.planar_box_opening --trials 50 --seed 0 --out results/planar_box_opening
"""

from __future__ import annotations

import math

import torch

from experiments import planar

F64 = torch.float64
N_STEPS = 60
LID = 0.25  # m, hinge to edge
OPEN = math.radians(100.0)  # demonstrated opening angle
RADIUS_TOL = 0.02  # m
ANGLE_TOL = math.radians(10.0)


def demonstrations(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """One demonstration ``(positions (1, T, 2), angles (1, T))`` in the object frame.

    First third: from ``(0.45, 0.15)`` to the lid's edge ``(LID, 0)``, turning to point along
    the arc (perpendicular to the lid, pushing it open); second third: the lid opens to ``OPEN``
    with the end effector on the arc; last third: it holds the lid open.
    """
    n_reach = N_STEPS // 3
    s = torch.linspace(0, 1, n_reach, dtype=F64)[:, None]
    start, edge = torch.tensor([0.45, 0.15], dtype=F64), torch.tensor([LID, 0.0], dtype=F64)
    reach = (1 - s) * start + s * edge
    reach_angle = (1 - s[:, 0]) * math.radians(30) + s[:, 0] * (math.pi / 2)
    opening = torch.linspace(0, OPEN, n_reach + 1, dtype=F64)[1:]
    phi = torch.cat((opening, torch.full((N_STEPS - 2 * n_reach,), OPEN, dtype=F64)))
    arc = LID * torch.stack((torch.cos(phi), torch.sin(phi)), -1)
    positions = torch.cat((reach, arc)) + 0.002 * torch.randn(N_STEPS, 2, dtype=F64, generator=g)
    angles = torch.cat((reach_angle, phi + math.pi / 2)) + 0.02 * torch.randn(N_STEPS, dtype=F64, generator=g)
    return positions[None], angles[None]


def object_poses(g: torch.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Boxes with their hinge around ``(0.25, 0.3)`` (+-0.05 m), turned by up to +-20 degrees
    (the wrist stays within the arm's reach along the whole opening)."""
    position = torch.tensor([0.25, 0.3], dtype=F64) + 0.05 * (2 * torch.rand(n, 2, dtype=F64, generator=g) - 1)
    return position, math.radians(20) * (2 * torch.rand(n, dtype=F64, generator=g) - 1)


def score(skill, q, obj_pos, obj_angle) -> dict:
    """Radius kept along the opening and hold (steps after the reach) and final opening angle."""
    p, _ = planar.object_frame(q, obj_pos, obj_angle)
    opening = p[N_STEPS // 3 + 2 :]
    radius_error = (opening.norm(dim=-1) - LID).abs().max().item()
    final_angle = torch.atan2(p[-1, 1], p[-1, 0]).item()
    return {
        "success": radius_error < RADIUS_TOL and abs(final_angle - OPEN) < ANGLE_TOL,
        "max_radius_error": radius_error,
        "final_angle_deg": math.degrees(final_angle),
    }


def main(argv: list[str] | None = None) -> dict:
    args = planar.arguments(__doc__.split("\n\n")[0], "results/planar_box_opening").parse_args(argv)
    positions, angles = demonstrations(torch.Generator().manual_seed(args.seed))
    task = planar.Task("planar_box_opening", positions, angles, 3, object_poses, score)
    return planar.run(task, args)


if __name__ == "__main__":
    main()
