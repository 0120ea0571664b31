"""Planar box opening (paper, sec. IV-B, Fig. 3, Table II): one demonstration reaches the handle
at the edge of a lid hinged at the object origin, follows the edge along an arc about the hinge,
and holds the lid open (three thirds: reach, open, hold; the hold makes the last phase's
reference the open lid, since stepwise references are phase means).

Success is the handle's capture and the lid's opening, judged on the arm's whole motion, between
steps too (``planar.motion``). The handle is a 4 cm tab across the lid's edge, 25 cm from the
hinge, on the closed lid at polar angle 0 about the hinge; the closed box lies under the lid,
10 cm deep. The gripper (the grasp task's, 8 cm open) captures the handle when the end effector
is within 2 cm (half the tab) of the edge's radius and within half the opening, 4 cm, of the tab
along the arc (9.2 degrees, ``capture_tol``). It must capture it by step ``held_from`` (the end
of the reach plus ``GRASP_STEPS`` steps to close on it), without entering the closed box
before (the end effector only: the arm's links are not checked), and hold it from there to the
last step: the radius within 2 cm. While held, the lid turns with the handle, so the handle's
angle about the hinge is the lid's: it must stay between closed (the box stops the lid at 0)
and open, within ``ANGLE_TOL``, and end at the demonstrated 100 degrees within ``ANGLE_TOL``.
(A plan that keeps the radius but swings round the hinge the other way would push the lid
through the box; one that meets the arc away from the closed lid's handle opens nothing.)
Lengths are metres at ``--scale metre`` and 4 times these values at ``--scale paper``.

Defaults of this task, the same for every method: a dwell reference at the handle
(:data:`HANDLE_ANCHOR`) and the experiment's starts (the zero commands and the demonstration
shown at the trial's box, ``--warm-starts taught``).

    python -m experiments.planar_box_opening --trials 50 --seeds 0 1 2 3 4 --out results/planar_box_opening
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from experiments import planar
from experiments.planar_grasp import GRIPPER_OPENING

F64 = torch.float64
N_STEPS = 60
N_REACH = N_STEPS // 3  # steps of the reach; the opening starts at this step
LID = 0.25  # m, hinge to the handle
HANDLE = 0.04  # m, width of the handle across the lid's edge
BOX_DEPTH = 0.1  # m, the closed box under the lid
OPEN = math.radians(100.0)  # demonstrated opening angle
ANGLE_TOL = math.radians(10.0)  # the task: the lid open to 100 +- 10 degrees, never past closed by more
GRASP_STEPS = 2  # steps (0.2 s at dt 0.1) after the reach to close the gripper on the handle
#: Default ``--anchor`` and ``--anchor-cov``: the stepwise phase means never hold the hand at the
#: handle (the reach's mean lies short of it, the opening's mean halfway round the arc), so the
#: plans met the arc away from it. As in the Panda box opening, a dwell reference at the closing
#: holds the demonstration's state where it reaches the handle (the reach's last step) for the
#: steps the gripper needs to close, with that state's own covariance (the floor, one demonstration).
HANDLE_ANCHOR = (N_REACH - 1, GRASP_STEPS + 1)

CENTRE = (0.25, 0.3)  # m, the object's mean position in the robot frame, where the teacher showed it (turned by 0)


def demonstrations(g: torch.Generator, unit: float = 1.0) -> tuple[Tensor, Tensor]:
    """One demonstration ``(positions (1, T, 2), angles (1, T))`` in the object frame, lengths in
    metres times ``unit``.

    First third: from ``(0.45, 0.15)`` to the lid's edge ``(LID, 0)``, turning to point along
    the arc (perpendicular to the lid, pushing it open); second third: the lid opens to ``OPEN``
    with the end effector on the arc; last third: it holds the lid open.
    """
    s = torch.linspace(0, 1, N_REACH, dtype=F64)[:, None]
    start, edge = torch.tensor([0.45, 0.15], dtype=F64), torch.tensor([LID, 0.0], dtype=F64)
    reach = (1 - s) * start + s * edge
    reach_angle = (1 - s[:, 0]) * math.radians(30) + s[:, 0] * (math.pi / 2)
    opening = torch.linspace(0, OPEN, N_REACH + 1, dtype=F64)[1:]
    phi = torch.cat((opening, torch.full((N_STEPS - 2 * N_REACH,), OPEN, dtype=F64)))
    arc = LID * torch.stack((torch.cos(phi), torch.sin(phi)), -1)
    positions = torch.cat((reach, arc)) + 0.002 * torch.randn(N_STEPS, 2, dtype=F64, generator=g)
    angles = torch.cat((reach_angle, phi + math.pi / 2)) + 0.02 * torch.randn(N_STEPS, dtype=F64, generator=g)
    return unit * positions[None], angles[None]


def object_pose(g: torch.Generator, unit: float = 1.0) -> tuple[Tensor, Tensor]:
    """A box with its hinge around ``(0.25, 0.3) unit`` (+-0.05 unit), turned by up to +-20 degrees
    (the wrist stays within the arm's reach along the whole opening)."""
    position = unit * (torch.tensor(CENTRE, dtype=F64) + 0.05 * (2 * torch.rand(2, dtype=F64, generator=g) - 1))
    return position, math.radians(20) * (2 * torch.rand((), dtype=F64, generator=g) - 1)


@dataclass(frozen=True)
class BoxScorer:
    """The handle's capture and the lid's opening (lengths in the scale's units).

    Attributes:
        lid: hinge-to-handle radius; radius_tol: half the handle's width.
        depth: the closed box's depth under the lid (the box spans ``[0, lid] x [-depth, 0]``
            in the object frame).
        capture_tol: half the gripper's opening along the arc, as an angle about the hinge: the
            closed lid's handle (polar angle 0) lies between the open fingers within it.
        held_from: the last step at which the handle may be captured; it is held from the
            capture on.
        open_angle, angle_tol: the demonstrated opening angle and the tolerance (radians) of the
            final angle and of the lid's range ``[0, open_angle]`` while held.
    """

    lid: float
    radius_tol: float
    depth: float
    capture_tol: float
    held_from: int
    open_angle: float
    angle_tol: float

    @classmethod
    def at(cls, unit: float) -> BoxScorer:
        return cls(
            unit * LID,
            unit * HANDLE / 2,
            unit * BOX_DEPTH,
            GRIPPER_OPENING / 2 / LID,
            N_REACH + GRASP_STEPS,
            OPEN,
            ANGLE_TOL,
        )

    def __call__(
        self, position: Tensor, angle: Tensor, object_position: Tensor, object_angle: Tensor, substeps: int
    ) -> dict:
        """The capture of the closed lid's handle by step ``held_from`` without entering the
        closed box first, the radius and lid angle kept from the capture to the end, and the
        final opening angle, on the motion's samples (see :class:`planar.Scorer`).
        ``capture_step`` is the last time up to ``held_from`` (in steps, fractional between
        states) at which the end effector is within the handle's capture range (None: never; the
        window is then ``held_from`` on); ``reason`` the first test failed, in that order."""
        p, _ = planar.object_frame(position, angle, object_position, object_angle)
        radius = p.norm(dim=-1)
        polar = torch.atan2(p[:, 1], p[:, 0])
        at_handle = ((radius - self.lid).abs() <= self.radius_tol) & (polar.abs() <= self.capture_tol)
        last = (self.held_from + 1) * substeps  # the sample of step held_from's state
        samples = at_handle[: last + 1].nonzero()
        capture = None if samples.numel() == 0 else int(samples[-1])
        # Inside the closed box, except where the fingers close on the handle across its edge.
        in_box = (p[:, 0] > 0) & (p[:, 0] < self.lid) & (p[:, 1] < 0) & (p[:, 1] > -self.depth) & ~at_handle
        entered = bool(in_box[: last if capture is None else capture].any())
        held = slice(last if capture is None else capture, None)
        radius_error = (radius[held] - self.lid).abs().max().item()
        # The lid's angle, continuous from the capture on: a swing the other way round the
        # hinge reads as negative angles, not as wrapped ones near +180 degrees.
        lid = polar[held]
        lid = lid[0] + torch.cat((lid.new_zeros(1), planar.wrap(lid.diff()).cumsum(0)))
        low, high = lid.min().item(), lid.max().item()
        final_angle = lid[-1].item()
        failed = [
            (capture is None, "no capture"),
            (entered, "entered box"),
            (radius_error > self.radius_tol, "radius"),
            (low < -self.angle_tol or high > self.open_angle + self.angle_tol, "lid range"),
            (abs(final_angle - self.open_angle) > self.angle_tol, "final angle"),
        ]
        reason = next((name for bad, name in failed if bad), None)
        return {
            "success": reason is None,
            "reason": reason,
            "capture_step": None if capture is None else capture / substeps - 1,
            "entered_box": entered,
            "max_radius_error": radius_error,
            "lid_range_deg": [math.degrees(low), math.degrees(high)],
            "final_angle_deg": math.degrees(final_angle),
        }


def make_task(scale: planar.Scale, seed: int) -> planar.Task:
    """The box-opening task at ``scale`` with the demonstration of ``seed``."""
    unit = scale.unit
    positions, angles = demonstrations(torch.Generator().manual_seed(seed), unit)
    box = unit * torch.tensor([[0.0, 0.0], [LID, 0.0], [LID, -BOX_DEPTH], [0.0, -BOX_DEPTH], [0.0, 0.0]], dtype=F64)
    lid_open = unit * torch.tensor([[0.0, 0.0], [LID * math.cos(OPEN), LID * math.sin(OPEN)]], dtype=F64)
    outline = [(box, "-"), (lid_open, "-"), (planar.circle(unit * LID, 0.0, OPEN), "--")]
    demo_pose = (unit * torch.tensor(CENTRE, dtype=F64), torch.tensor(0.0, dtype=F64))
    return planar.Task(
        "planar_box_opening",
        positions,
        angles,
        3,
        lambda g: object_pose(g, unit),
        BoxScorer.at(unit),
        outline,
        demo_pose,
    )


def parse(argv: list[str] | None = None):
    """The command line with the box's default :data:`HANDLE_ANCHOR` (the key covariance)."""
    parser = planar.arguments(__doc__.split("\n\n")[0], "results/planar_box_opening")
    parser.set_defaults(anchor_cov="key")
    args = parser.parse_args(argv)
    if args.anchor is None and not args.no_anchor:
        args.anchor = [list(HANDLE_ANCHOR)]
    return args


def main(argv: list[str] | None = None) -> dict:
    return planar.run(make_task, parse(argv))


if __name__ == "__main__":
    main()
