"""Riemannian manifolds with batched Log/Exp maps and Fréchet means."""

from torchgeom.manifolds.base import NORM_TOLERANCE, Manifold
from torchgeom.manifolds.euclidean import Euclidean
from torchgeom.manifolds.product import Product
from torchgeom.manifolds.quaternion import UnitQuaternion
from torchgeom.manifolds.sphere import Sphere

__all__ = ["Manifold", "Euclidean", "Sphere", "UnitQuaternion", "Product", "NORM_TOLERANCE"]
