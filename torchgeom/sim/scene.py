"""The evaluation scene: a table (top face z = 0), the Franka Panda and one object.

The Panda is ``torchgeom.panda_urdf_path()``, the file the kinematics read, with its base at
the world origin. The arm is position-controlled with the URDF's joint forces; the two
finger joints are coupled by a gear constraint (PyBullet ignores ``<mimic>``) and driven
with :data:`FINGER_FORCE`. :meth:`Scene.reset` rebuilds the whole world for each trial, so
trials are independent and deterministic and no body is left behind.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from torchgeom.robots import PANDA_PYBULLET_ARM_JOINTS, PANDA_PYBULLET_LINKS, panda_urdf_path
from torchgeom.rotations import matrix_to_quaternion, quaternion_to_matrix, yaw_quaternion, yaw_rotation
from torchgeom.sim.objects import ObjectSpec, data_dir, urdf_path
from torchgeom.sim.world import Pose, World

__all__ = ["Scene", "ARM_FORCES", "FINGER_FORCE", "FINGER_OPEN", "FRICTION"]

ARM_JOINTS = PANDA_PYBULLET_ARM_JOINTS
FINGER_JOINTS = (9, 10)
HAND_LINK = PANDA_PYBULLET_LINKS["panda_hand"]
ARM_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)  # N m, the URDF's efforts
# 40 N per finger (twice the URDF's 20 N effort): with friction 1.0 it holds the 0.2 kg can
# and the 0.18 kg pitcher by its handle; 20 N let the can slide out during the lift.
FINGER_FORCE = 40.0
FINGER_OPEN = 0.04  # m per finger: 8 cm between the finger joints, 77.8 mm between the pads
FRICTION = {"fingers": 1.0, "table": 0.5}  # PyBullet multiplies the two bodies' coefficients
GEAR = {"ratio": -1.0, "erp": 0.1, "max_force": 50.0}


class Scene:
    """One PyBullet world holding the table, the Panda and the object of the current trial."""

    def __init__(self, world: World | None = None) -> None:
        self.world = world if world is not None else World()
        self.spec: ObjectSpec | None = None
        self.robot = self.object = self.table = -1

    # -- building -------------------------------------------------------------
    def reset(
        self,
        spec: ObjectSpec,
        q: Sequence[float],
        position: Sequence[float] | None = None,
        yaw: float | None = None,
        *,
        visuals: bool = True,
    ) -> None:
        """Rebuild the world: the table, the Panda at ``q (7,)`` with open fingers, the object's
        frame at ``position (3,)`` and ``yaw`` (the spec's nominal pose where ``None``).
        ``visuals=False`` leaves out the Panda's visual meshes (faster; nothing to render then)."""
        w = self.world
        w.reset()
        self.spec = spec
        origin = Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        self.table = w.load_urdf(str(data_dir() / "table.urdf"), origin, fixed=True)
        w.set_dynamics(self.table, -1, lateralFriction=FRICTION["table"])
        self.robot = w.load_urdf(panda_urdf_path(), origin, fixed=True, visuals=visuals)
        for link in FINGER_JOINTS:
            w.set_dynamics(self.robot, link, lateralFriction=FRICTION["fingers"])
        w.gear_constraint(self.robot, FINGER_JOINTS[0], FINGER_JOINTS[1], GEAR["ratio"], GEAR["erp"], GEAR["max_force"])
        self.reset_arm(q)
        w.reset_joints(self.robot, FINGER_JOINTS, (FINGER_OPEN, FINGER_OPEN))
        self.open_gripper()
        pose = self.nominal_pose(position, yaw)
        self.object = w.load_urdf(
            urdf_path(spec),
            pose,
            fixed=spec.fixed_base,
            self_collision=spec.articulated,
            parent_collision=spec.articulated,
        )
        for link in range(-1, w.joint_count(self.object)):
            w.set_dynamics(
                self.object,
                link,
                lateralFriction=spec.lateral_friction,
                spinningFriction=spec.spinning_friction,
                rollingFriction=spec.rolling_friction,
            )
        if spec.hinge is not None:
            w.passive_joint(self.object, 0, spec.hinge.friction)

    def nominal_pose(self, position: Sequence[float] | None = None, yaw: float | None = None) -> Pose:
        """The object frame's world pose: the spec's placement unless given."""
        spec = self._spec()
        p = np.asarray(spec.position if position is None else position, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"position must be 3 finite numbers, got {position!r}")
        return Pose(p, yaw_quaternion(float(spec.yaw if yaw is None else yaw)).numpy())

    def _spec(self) -> ObjectSpec:
        if self.spec is None:
            raise RuntimeError("Scene.reset(spec, q) must be called first")
        return self.spec

    # -- commands -------------------------------------------------------------
    def reset_arm(self, q: Sequence[float]) -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise ValueError(f"q must be 7 finite joint positions, got shape {q.shape}")
        self.world.reset_joints(self.robot, ARM_JOINTS, q)
        self.arm_targets(q)

    def arm_targets(self, q: Sequence[float]) -> None:
        """Position-control targets ``(7,)`` for the arm, at the URDF's forces."""
        self.world.position_control(self.robot, ARM_JOINTS, q, ARM_FORCES)

    def open_gripper(self) -> None:
        self.world.position_control(self.robot, FINGER_JOINTS, (FINGER_OPEN, FINGER_OPEN), (FINGER_FORCE, FINGER_FORCE))

    def close_gripper(self, force: float = FINGER_FORCE) -> None:
        self.world.position_control(self.robot, FINGER_JOINTS, (0.0, 0.0), (force, force))

    def step(self, n: int = 1) -> None:
        self.world.step(n)

    def move_object(self, offset: Sequence[float], turn: float) -> None:
        """Teleport the object (velocity zeroed): its frame moved by ``offset (3,)`` (m, world
        frame) and turned by ``turn`` (rad) about the vertical through its origin."""
        pose = self.object_pose()
        rotation = yaw_rotation(float(turn)) @ quaternion_to_matrix(torch.from_numpy(pose.quaternion))
        quaternion = matrix_to_quaternion(rotation).numpy()
        self.world.set_base_pose(self.object, Pose(pose.position + np.asarray(offset, dtype=np.float64), quaternion))

    def push_hand(self, force: Sequence[float]) -> None:
        """A force ``(3,)`` (N, world frame) on the hand at its link frame's origin, for the next
        physics step."""
        self.world.apply_force(self.robot, HAND_LINK, force, self.hand_pose().position)

    # -- readers --------------------------------------------------------------
    def finger_gap(self) -> float:
        """Distance between the two finger joints (m): 0.08 open, 0 closed on nothing."""
        return float(self.world.joint_positions(self.robot, FINGER_JOINTS).sum())

    def hand_pose(self) -> Pose:
        """``panda_hand``'s link frame (PyBullet link 8), what ``torchgeom.Panda().fk`` computes."""
        return self.world.link_pose(self.robot, HAND_LINK)

    def object_pose(self) -> Pose:
        """The object frame's world pose (the body's link frame)."""
        return self.world.base_pose(self.object)

    def lid_angle(self) -> float:
        """The hinge angle (rad, 0 closed); raises for objects without a hinge."""
        if self._spec().hinge is None:
            raise ValueError(f"object {self._spec().name!r} has no hinge")
        return float(self.world.joint_positions(self.object, (0,))[0])

    def finger_contacts(self, link: int | None = None) -> tuple[bool, bool]:
        """Whether each finger touches the object (or only its ``link``: -1 body, 0 lid)."""
        touching = {c.link_a for c in self.world.contacts(self.robot, self.object) if link is None or c.link_b == link}
        return FINGER_JOINTS[0] in touching, FINGER_JOINTS[1] in touching

    def max_contact_force(self) -> float:
        """The largest total normal force (N) that one robot link exerts on the object now
        (summed over that link's contact points; 0 without contact)."""
        totals: dict[int, float] = {}
        for c in self.world.contacts(self.robot, self.object):
            totals[c.link_a] = totals.get(c.link_a, 0.0) + c.normal_force
        return max(totals.values(), default=0.0)
