"""torchgeom: imitation of manipulation skills using multiple geometries, in PyTorch."""

from torchgeom import control, coordinates, manifolds, plotting, rotations
from torchgeom.control import ILQRResult, PoseResidual, SelectedResidual, StackedResidual, ilqr
from torchgeom.coordinates import (
    Cartesian2D,
    Cartesian3D,
    CoordinateSystem,
    Cylindrical,
    Polar,
    Spherical,
    systems_2d,
    systems_3d,
)
from torchgeom.gaussian import ManifoldGaussian
from torchgeom.manifolds import Euclidean, Manifold, Product, Sphere, UnitQuaternion
from torchgeom.phases import PhaseModel, suggest_n_phases
from torchgeom.robots import Panda, PlanarArm, SerialChain, panda_urdf_path
from torchgeom.skill import References, Skill

__all__ = [
    "Manifold",
    "Euclidean",
    "Sphere",
    "UnitQuaternion",
    "Product",
    "ManifoldGaussian",
    "CoordinateSystem",
    "Cartesian3D",
    "Cylindrical",
    "Spherical",
    "Cartesian2D",
    "Polar",
    "systems_3d",
    "systems_2d",
    "Skill",
    "References",
    "PhaseModel",
    "suggest_n_phases",
    "PlanarArm",
    "SerialChain",
    "Panda",
    "panda_urdf_path",
    "ilqr",
    "ILQRResult",
    "PoseResidual",
    "SelectedResidual",
    "StackedResidual",
    "control",
    "coordinates",
    "plotting",
    "manifolds",
    "rotations",
]
from torchgeom.version import __version__ as __version__  # noqa: E402
