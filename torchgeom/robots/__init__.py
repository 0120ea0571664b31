"""Robot kinematics: an analytic planar arm and URDF serial chains (parsed by pytorch-kinematics,
evaluated by the fused kernel of :mod:`torchgeom.robots.kinematics`)."""

from torchgeom.robots.planar import PlanarArm
from torchgeom.robots.urdf_chain import (
    PANDA_PYBULLET_ARM_JOINTS,
    PANDA_PYBULLET_LINKS,
    Panda,
    SerialChain,
    panda_urdf_path,
)

__all__ = [
    "PlanarArm",
    "SerialChain",
    "Panda",
    "panda_urdf_path",
    "PANDA_PYBULLET_ARM_JOINTS",
    "PANDA_PYBULLET_LINKS",
]
