"""torchgeom: imitation of manipulation skills using multiple geometries, in PyTorch."""

from torchgeom.manifolds import Euclidean, Manifold, Product, Sphere, UnitQuaternion

__all__ = ["Manifold", "Euclidean", "Sphere", "UnitQuaternion", "Product"]
__version__ = "0.1.0"
