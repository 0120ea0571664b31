"""Planar grasping (paper, sec. IV-A, Fig. 1-2, Table II): six demonstrations approach an object
from different directions while pointing at it, the radius shrinking phase by phase.

Success is the gripper's capture: at the last step, the object's centre lies between the open
fingers. The object is a disc of diameter 5 cm; the gripper opens 8 cm wide with finger pads
4 cm long, centred at the grasp stand-off (the teacher's final radius, 15 cm from the object's
centre). So, in the gripper's frame, the object's centre must lie within 2 cm of the stand-off
along the approach axis (half the pad length) and within 1.5 cm of the axis sideways (half the
opening less the object's radius). Lengths are metres at ``--scale metre`` and 4 times these
values at ``--scale paper``.

    python -m experiments.planar_grasp --trials 50 --seeds 0 1 2 3 4 --out results/planar_grasp
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from experiments import planar

F64 = torch.float64
N_DEMOS, N_STEPS = 6, 60
RADII = (0.45, 0.30, 0.15)  # m, radius dwelt at in each phase; the last is the grasp stand-off
OBJECT_RADIUS = 0.025  # m
GRIPPER_OPENING = 0.08  # m, between the open fingers
FINGER_PAD = 0.04  # m, length of the finger pads along the approach axis

CENTRE = (0.0, 0.8)  # m, the object's mean position in the robot frame, where the teacher showed it (turned by 0)


def demonstrations(g: torch.Generator, unit: float = 1.0, n_demos: int = N_DEMOS) -> tuple[Tensor, Tensor]:
    """``(positions (M, T, 2), angles (M, T))`` of ``M = n_demos`` demonstrations in the object
    frame, from a scripted teacher; lengths in metres times ``unit``.

    Directions spread evenly over the robot's side of the object (polar angles -160 to -20
    degrees, whatever their number), each with its own drift, radius staircase timing and
    heading jitter.
    """
    s = torch.linspace(0, 1, N_STEPS, dtype=F64)
    direction = torch.linspace(math.radians(-160), math.radians(-20), n_demos, dtype=F64)
    direction = direction + 0.1 * torch.randn(n_demos, dtype=F64, generator=g)
    drift = 0.05 * torch.randn(n_demos, 1, dtype=F64, generator=g) * s
    phi = direction[:, None] + drift
    shift = 0.03 * torch.randn(n_demos, 2, 1, dtype=F64, generator=g)  # when each step happens
    step = lambda at: torch.sigmoid(25 * (s - at))  # noqa: E731
    rho = (
        RADII[0] - (RADII[0] - RADII[1]) * step(1 / 3 + shift[:, 0]) - (RADII[1] - RADII[2]) * step(2 / 3 + shift[:, 1])
    )
    rho = rho + 0.003 * torch.randn(n_demos, N_STEPS, dtype=F64, generator=g)
    positions = unit * rho[..., None] * torch.stack((torch.cos(phi), torch.sin(phi)), -1)
    angles = phi + math.pi + 0.03 * torch.randn(n_demos, N_STEPS, dtype=F64, generator=g)
    return positions, angles


def object_pose(g: torch.Generator, unit: float = 1.0) -> tuple[Tensor, Tensor]:
    """An object around ``(0, 0.8) unit`` (+-0.1 unit), turned by up to +-30 degrees."""
    position = unit * (torch.tensor(CENTRE, dtype=F64) + 0.1 * (2 * torch.rand(2, dtype=F64, generator=g) - 1))
    return position, math.radians(30) * (2 * torch.rand((), dtype=F64, generator=g) - 1)


@dataclass(frozen=True)
class GraspScorer:
    """The gripper's capture test (lengths in the scale's units).

    Attributes:
        standoff: distance from the end effector to the object's centre at the grasp.
        along_tol: half the finger pads' length: tolerance along the approach axis.
        lateral_tol: half the opening less the object's radius: tolerance across the axis.
    """

    standoff: float
    along_tol: float
    lateral_tol: float

    @classmethod
    def at(cls, unit: float) -> GraspScorer:
        return cls(unit * RADII[-1], unit * FINGER_PAD / 2, unit * (GRIPPER_OPENING / 2 - OBJECT_RADIUS))

    def __call__(
        self, position: Tensor, angle: Tensor, object_position: Tensor, object_angle: Tensor, substeps: int
    ) -> dict:
        """Where the object's centre lies in the gripper's frame at the last step (see
        :class:`planar.Scorer`; the motion before it does not count)."""
        p, a = planar.object_frame(position[-1], angle[-1], object_position, object_angle)
        to_object = -p  # from the end effector to the object's centre, object frame
        heading = torch.stack((torch.cos(a), torch.sin(a)))
        along = (to_object * heading).sum().item()
        lateral = (heading[0] * to_object[1] - heading[1] * to_object[0]).item()
        reason = (
            "along"
            if abs(along - self.standoff) > self.along_tol
            else "lateral"
            if abs(lateral) > self.lateral_tol
            else None
        )
        return {
            "success": reason is None,
            "reason": reason,
            "along_error": along - self.standoff,
            "lateral_error": lateral,
        }


def make_task(scale: planar.Scale, seed: int, n_demos: int = N_DEMOS) -> planar.Task:
    """The grasping task at ``scale`` with the ``n_demos`` demonstrations of ``seed``."""
    unit = scale.unit
    positions, angles = demonstrations(torch.Generator().manual_seed(seed), unit, n_demos)
    outline = [(planar.circle(unit * OBJECT_RADIUS), "-")]
    demo_pose = (unit * torch.tensor(CENTRE, dtype=F64), torch.tensor(0.0, dtype=F64))
    return planar.Task(
        "planar_grasp", positions, angles, 3, lambda g: object_pose(g, unit), GraspScorer.at(unit), outline, demo_pose
    )


def main(argv: list[str] | None = None) -> dict:
    parser = planar.arguments(__doc__.split("\n\n")[0], "results/planar_grasp")
    parser.add_argument(
        "--demos", type=int, default=N_DEMOS, help=f"demonstrations, spread over the same arc (default {N_DEMOS})"
    )
    args = parser.parse_args(argv)
    if args.demos < 2:
        parser.error(f"--demos must be at least 2, got {args.demos}")
    return planar.run(functools.partial(make_task, n_demos=args.demos), args)


if __name__ == "__main__":
    main()
