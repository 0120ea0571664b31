"""Success by physics: what a trial measured -> a :class:`Verdict` with its reason.

Grasp: the object rose at least ``lift_height`` above its start and both fingers still touch
it after the hold. Lid: both fingers closed on the lid, the hinge reached ``opening_angle``, a
finger touched the lid during at least ``min_contact_fraction`` of the opening phase, and no
robot link pressed on the object with more than ``max_contact_force``. (During the opening one
finger counts: the hinge holds the lid sideways, so the gear-coupled fingers may press its tab
from one side.) Failure reasons, checked in this order:

- ``solver``: the caller's plan had failed (its reason in ``details["solver_reason"]``);
- ``simulator``: PyBullet raised (the message in ``details["error"]``);
- ``collision``: the object (or lid) moved more than the knock tolerances before closing;
- ``missed``: after closing, the fingers do not both touch the object (the lid);
- ``unreachable`` (grasp): held after closing, but no straight lift from the plan's last pose
  within the lift's acceptance bounds (``torchgeom.sim.execute.LIFT_ACCEPT``; the IK's message
  in ``details["lift_error"]``), so the lift is not run;
- ``excess_force`` (lid): a contact force exceeded the bound;
- ``lost_contact`` (lid): the fingers lost the lid during the opening;
- ``not_opened`` (lid): contact kept, but the lid stayed short of the opening angle;
- ``not_lifted`` (grasp): held after closing, but the object never rose ``lift_height``, neither
  by the end of the lift nor after the hold (the fingers slid along it, or it fell during the lift);
- ``slipped`` (grasp): lifted by ``lift_height``, but it fell or slid down during the hold, or
  is not between both fingers at the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from torchgeom.sim.objects import Success

__all__ = ["Verdict", "GraspRecord", "LidRecord", "REASONS", "score_grasp", "score_lid", "knocked"]

REASONS = (
    "success",
    "solver",
    "unreachable",
    "simulator",
    "collision",
    "missed",
    "excess_force",
    "lost_contact",
    "not_opened",
    "not_lifted",
    "slipped",
)


@dataclass
class Verdict:
    """A trial's outcome: ``success``, ``reason`` (one of :data:`REASONS`), measured ``details``
    (numbers; ``object_trajectory`` ``(K, 7)``: the object frame's position and ``(w, x, y, z)``
    after settling, after each plan step, after the lift and after the hold; ``lid_trajectory``
    ``(K,)``: the lid's angle at the same instants; ``max_force``: the largest force of a robot
    link on the object from closing on), and the rendered ``frames`` when asked for
    (label -> RGB ``(H, W, 3)`` uint8)."""

    success: bool
    reason: str
    details: dict[str, Any] = field(default_factory=dict)
    frames: dict[str, Any] = field(default_factory=dict)


@dataclass
class GraspRecord:
    """Measurements of a grasp trial: the object's displacement (m) and rotation (rad) from its
    settled start until closing, finger contacts after closing and after the hold, and its rise
    (m) above its settled start after the hold (``rise``) and at the end of the lift (``rise_lifted``)."""

    displacement: float
    rotation: float
    contacts_closed: tuple[bool, bool]
    contacts_end: tuple[bool, bool]
    rise: float
    rise_lifted: float


@dataclass
class LidRecord:
    """Measurements of a lid trial: the box's displacement and rotation and the lid's angle change
    before closing, finger-lid contacts after closing, the share of opening steps with a
    finger on the lid, the largest contact force (N) and the final lid angle (rad)."""

    displacement: float
    rotation: float
    lid_motion: float
    contacts_closed: tuple[bool, bool]
    contact_fraction: float
    max_force: float
    angle: float


def knocked(success: Success, displacement: float, rotation: float) -> bool:
    """Whether the object moved more than the knock tolerances (it was hit before the grasp)."""
    return displacement > success["knock_distance"] or rotation > success["knock_angle"]


def score_grasp(success: Success, record: GraspRecord) -> tuple[bool, str]:
    """``(success, reason)`` of a grasp trial (the module's reasons, in their order)."""
    if knocked(success, record.displacement, record.rotation):
        return False, "collision"
    if not all(record.contacts_closed):
        return False, "missed"
    if record.rise >= success["lift_height"] and all(record.contacts_end):
        return True, "success"
    if max(record.rise, record.rise_lifted) < success["lift_height"]:
        return False, "not_lifted"
    return False, "slipped"


def score_lid(success: Success, record: LidRecord) -> tuple[bool, str]:
    """``(success, reason)`` of a lid trial (the module's reasons, in their order)."""
    if knocked(success, record.displacement, record.rotation) or record.lid_motion > success["knock_angle"]:
        return False, "collision"
    if not all(record.contacts_closed):
        return False, "missed"
    if record.max_force > success["max_contact_force"]:
        return False, "excess_force"
    if record.contact_fraction < success["min_contact_fraction"]:
        return False, "lost_contact"
    if record.angle < success["opening_angle"]:
        return False, "not_opened"
    return True, "success"
