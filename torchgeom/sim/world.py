"""The one layer that talks to PyBullet: a DIRECT-mode client, its physics settings, poses.

Every PyBullet call of the package goes through a :class:`World`, so no call can forget its
client id, and quaternions are converted here only: the library uses ``(w, x, y, z)``,
PyBullet ``(x, y, z, w)``. Poses are ``(position (3,), quaternion (4,))`` NumPy float64
arrays. Body poses are those of the *link frame* of the base (the frame the URDF's
geometry is written in), not PyBullet's base centre of mass.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from torchgeom import checks

__all__ = ["World", "Pose", "Contact", "to_pybullet", "from_pybullet", "TIME_STEP", "SOLVER_ITERATIONS"]

TIME_STEP = 1.0 / 240.0
# 150 iterations keep the 40 N finger contacts and the finger gear constraint stiff; the
# default 50 lets a held object creep out of the grasp.
SOLVER_ITERATIONS = 150
GRAVITY = -9.81


class Pose(NamedTuple):
    """A rigid pose: position ``(3,)`` in metres and unit quaternion ``(4,)`` as ``(w, x, y, z)``."""

    position: np.ndarray
    quaternion: np.ndarray


class Contact(NamedTuple):
    """One contact point between two bodies: the links touching, the normal force (N)."""

    link_a: int
    link_b: int
    normal_force: float


def to_pybullet(quaternion: Sequence[float]) -> tuple[float, float, float, float]:
    """``(w, x, y, z)`` -> PyBullet's ``(x, y, z, w)``."""
    w, x, y, z = (float(v) for v in quaternion)
    return (x, y, z, w)


def from_pybullet(quaternion: Sequence[float]) -> np.ndarray:
    """PyBullet's ``(x, y, z, w)`` -> ``(w, x, y, z)`` as a float64 array ``(4,)``."""
    x, y, z, w = quaternion
    return np.array([w, x, y, z], dtype=np.float64)


class World:
    """A PyBullet client in DIRECT mode (no GUI) with the package's fixed physics settings.

    ``reset()`` empties the world (``resetSimulation``) and re-applies the settings; a
    trial that rebuilds its world this way is deterministic bit for bit.
    """

    def __init__(self, time_step: float = TIME_STEP, solver_iterations: int = SOLVER_ITERATIONS) -> None:
        self.time_step = checks.check_positive("time_step", time_step)
        self.solver_iterations = checks.check_int("solver_iterations", solver_iterations, 1)
        self._client: BulletClient | None = BulletClient(connection_mode=pybullet.DIRECT)
        # Per body: the base's inertial frame in its link frame and its inverse, constant while
        # the body exists (read once: a pose is read after every plan step).
        self._offsets: dict[int, tuple[tuple[float, ...], ...]] = {}
        self.reset()

    @property
    def client(self) -> BulletClient:
        if self._client is None:
            raise RuntimeError("this World has been closed")
        return self._client

    def reset(self) -> None:
        """Remove every body and constraint and restore the physics settings."""
        c = self.client
        c.resetSimulation()
        self._offsets.clear()  # body ids are reused by the next world
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.time_step,
            numSolverIterations=self.solver_iterations,
            deterministicOverlappingPairs=1,
        )
        c.setGravity(0.0, 0.0, GRAVITY)

    def close(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None

    # -- bodies ---------------------------------------------------------------
    def load_urdf(
        self,
        path: str,
        pose: Pose,
        *,
        fixed: bool = False,
        self_collision: bool = False,
        parent_collision: bool = False,
        visuals: bool = True,
    ) -> int:
        """Load a URDF with its link frame at ``pose``; inertias are read from the file.

        ``self_collision`` turns on collisions between the body's own links;
        ``parent_collision`` includes a link and its parent (a lid and its box);
        ``visuals=False`` skips the visual meshes (only images need them; the Panda then loads
        about five times faster, and the physics is the same).
        """
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        if not visuals:
            flags |= pybullet.URDF_IGNORE_VISUAL_SHAPES
        if self_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION
        if parent_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION_INCLUDE_PARENT
        body = self.client.loadURDF(path, useFixedBase=fixed, flags=flags)
        self.set_base_pose(body, pose)
        return body

    def body_count(self) -> int:
        return self.client.getNumBodies()

    def constraint_count(self) -> int:
        return self.client.getNumConstraints()

    def dynamics(self, body: int, link: int) -> tuple[float, np.ndarray, Pose]:
        """Mass (kg), principal inertia ``(3,)`` and the inertial frame in the link frame."""
        info = self.client.getDynamicsInfo(body, link)
        return (
            float(info[0]),
            np.array(info[2], dtype=np.float64),
            Pose(np.array(info[3], dtype=np.float64), from_pybullet(info[4])),
        )

    def joint_count(self, body: int) -> int:
        return self.client.getNumJoints(body)

    def set_dynamics(self, body: int, link: int, **options: float) -> None:
        """``changeDynamics`` (e.g. ``lateralFriction``, ``spinningFriction``, ``jointDamping``)."""
        self.client.changeDynamics(body, link, **options)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n >= 0`` steps of ``time_step``."""
        for _ in range(checks.check_int("n", n, 0)):
            self.client.stepSimulation()

    # -- poses ----------------------------------------------------------------
    def _inertial_offset(self, body: int) -> tuple[tuple[float, ...], ...]:
        """``(position, orientation, inverse position, inverse orientation)`` of the base's
        inertial frame in its link frame (PyBullet quaternions)."""
        offset = self._offsets.get(body)
        if offset is None:
            info = self.client.getDynamicsInfo(body, -1)
            offset = self._offsets[body] = (info[3], info[4], *self.client.invertTransform(info[3], info[4]))
        return offset

    def base_pose(self, body: int) -> Pose:
        """The world pose of the base's link frame (PyBullet reports its centre of mass)."""
        c = self.client
        com_pos, com_orn = c.getBasePositionAndOrientation(body)
        inv_pos, inv_orn = self._inertial_offset(body)[2:]
        pos, orn = c.multiplyTransforms(com_pos, com_orn, inv_pos, inv_orn)
        return Pose(np.array(pos, dtype=np.float64), from_pybullet(orn))

    def set_base_pose(self, body: int, pose: Pose) -> None:
        """Put the base's link frame at ``pose`` (zero velocity)."""
        c = self.client
        local_pos, local_orn = self._inertial_offset(body)[:2]
        pos, orn = c.multiplyTransforms(list(pose.position), to_pybullet(pose.quaternion), local_pos, local_orn)
        c.resetBasePositionAndOrientation(body, pos, orn)
        c.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def apply_force(self, body: int, link: int, force: Sequence[float], position: Sequence[float]) -> None:
        """A force ``(3,)`` (N, world frame) on a link at the world point ``position (3,)``, for the
        next physics step only (PyBullet clears external forces after each step)."""
        self.client.applyExternalForce(
            body, link, [float(f) for f in force], [float(p) for p in position], pybullet.WORLD_FRAME
        )

    def link_pose(self, body: int, link: int) -> Pose:
        """The world pose of a link's link frame (``getLinkState(...)[4:6]``, forward kinematics)."""
        state = self.client.getLinkState(body, link, computeForwardKinematics=True)
        return Pose(np.array(state[4], dtype=np.float64), from_pybullet(state[5]))

    # -- joints ---------------------------------------------------------------
    def reset_joints(self, body: int, joints: Sequence[int], values: Sequence[float]) -> None:
        """Set joint positions (zero velocity) *and* their position-motor targets to the same values.

        A motor left with its old target after ``resetJointState`` drags the joint back.
        """
        for joint, value in zip(joints, values):
            self.client.resetJointState(body, joint, float(value), 0.0)
        self.client.setJointMotorControlArray(
            body, list(joints), pybullet.POSITION_CONTROL, targetPositions=[float(v) for v in values]
        )

    def position_control(
        self, body: int, joints: Sequence[int], targets: Sequence[float], forces: Sequence[float]
    ) -> None:
        self.client.setJointMotorControlArray(
            body,
            list(joints),
            pybullet.POSITION_CONTROL,
            targetPositions=[float(v) for v in targets],
            forces=[float(f) for f in forces],
        )

    def passive_joint(self, body: int, joint: int, friction_force: float = 0.0) -> None:
        """Disable the default velocity motor that holds every joint (a small force acts as friction)."""
        self.client.setJointMotorControl2(
            body, joint, pybullet.VELOCITY_CONTROL, targetVelocity=0.0, force=friction_force
        )

    def joint_positions(self, body: int, joints: Sequence[int]) -> np.ndarray:
        return np.array([s[0] for s in self.client.getJointStates(body, list(joints))], dtype=np.float64)

    def gear_constraint(self, body: int, joint_a: int, joint_b: int, ratio: float, erp: float, max_force: float) -> int:
        """Couple two joints of one body (PyBullet ignores URDF ``<mimic>``)."""
        c = self.client
        constraint = c.createConstraint(
            body,
            joint_a,
            body,
            joint_b,
            jointType=pybullet.JOINT_GEAR,
            jointAxis=[1, 0, 0],
            parentFramePosition=[0, 0, 0],
            childFramePosition=[0, 0, 0],
        )
        c.changeConstraint(constraint, gearRatio=ratio, erp=erp, maxForce=max_force)
        return constraint

    # -- contacts and images --------------------------------------------------
    def contacts(self, body_a: int, body_b: int) -> list[Contact]:
        """Contact points between two bodies (after the last step)."""
        return [Contact(int(pt[3]), int(pt[4]), float(pt[9])) for pt in self.client.getContactPoints(body_a, body_b)]

    def camera_image(
        self, width: int, height: int, eye: Sequence[float], target: Sequence[float], fov: float = 50.0
    ) -> np.ndarray:
        """An RGB image ``(height, width, 3)`` uint8 from the CPU TinyRenderer (works in DIRECT mode)."""
        width, height = checks.check_int("width", width, 1), checks.check_int("height", height, 1)
        c = self.client
        view = c.computeViewMatrix(list(eye), list(target), [0.0, 0.0, 1.0])
        projection = c.computeProjectionMatrixFOV(fov, width / height, 0.05, 5.0)
        _, _, rgba, _, _ = c.getCameraImage(width, height, view, projection, renderer=pybullet.ER_TINY_RENDERER)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()
