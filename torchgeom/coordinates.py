"""Coordinate systems attached to an object: end-effector poses become manifold points.

The object frame's z axis is the object's axis (up). Each system maps a pose given in the
object frame to one point of a product manifold ``M_pos x M_ori`` (paper, list after eq. 8),
the orientation expressed in the system's base frame, obtained by parallel transport of the
canonical basis (paper, Fig. 8):

=============  =====================================  ================================
system         position part                          base frame of the orientation
=============  =====================================  ================================
Cartesian3D    ``R^3``                                identity
Cylindrical    angle ``phi`` on ``S^1``, (radius, height) on ``R^2``  ``Rz(phi)``
Spherical      direction ``p / |p|`` on ``S^2``, radius on ``R^1``    transport of +z to ``p / |p|``
Cartesian2D    ``R^2``                                angle 0
Polar          angle ``phi`` on ``S^1``, radius on ``R^1``            angle ``phi``
=============  =====================================  ================================

The 3D orientation part is a unit quaternion, the 2D one an angle on ``S^1``. Thus "pointing
at the object" is one constant orientation in the cylindrical, spherical and polar systems.
``encode`` is differentiable; called with ``check=False`` (the solver's hot loop) it skips
validation, and a singular pose (zero radius) yields non-finite values for that pose only.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.manifolds import Euclidean, Product, Sphere, UnitQuaternion
from torchgeom.rotations import check_rotation, matrix_to_quaternion, minimal_rotation, quaternion_to_matrix, rot_z

#: Default smallest radius accepted by validated encodes (metres).
MIN_RADIUS = 1e-6


class CoordinateSystem(ABC):
    """A map from object-frame poses to points of :attr:`manifold`.

    Attributes:
        name: short name used in tables and file names.
        manifold: the product manifold ``M_pos x M_ori`` of the encoded points.
        spatial_dim: 2 or 3, the dimension of the positions it encodes.
        position_dim: tangent dimension of the position part (the first coordinates).
    """

    name: str
    manifold: Product
    spatial_dim: int
    position_dim: int

    @abstractmethod
    def encode(self, position: Tensor, orientation: Tensor, check: bool = True) -> Tensor:
        """Manifold points ``(..., ambient_dim)`` of object-frame poses."""

    @abstractmethod
    def decode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Object-frame poses ``(position, orientation)`` of manifold points ``(..., ambient_dim)``."""

    def log_volume(self, position: Tensor) -> Tensor:
        """``log |det d(Cartesian position) / d(position coordinates)|`` ``(...)`` at ``position (..., p)``.

        The change-of-variables term that turns a Gaussian density over this system's position
        coordinates into a density over Cartesian positions: 0 for Cartesian systems, ``log rho``
        for cylindrical and polar, ``2 log r`` for spherical coordinates.
        """
        return torch.zeros(position.shape[:-1], dtype=position.dtype, device=position.device)

    def singular_distance(self, position: Tensor) -> Tensor:
        """Distance ``(...)`` of object-frame positions ``(..., p)`` from the set where this
        system's chart is singular (its angles undefined): ``inf`` for Cartesian systems."""
        return torch.full(position.shape[:-1], float("inf"), dtype=position.dtype, device=position.device)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    # -- shared validation ----------------------------------------------------------
    def _check_pose(self, position: object, orientation: object) -> tuple[Tensor, Tensor]:
        name = "rotation" if self.spatial_dim == 3 else "angle"
        position = checks.as_float_tensor("position", position)
        checks.check_last_dim("position", position, self.spatial_dim, "an object-frame position")
        checks.check_finite("position", position)
        if not isinstance(orientation, Tensor):
            orientation = checks.as_float_tensor(name, orientation).to(position)
        if self.spatial_dim == 3:
            orientation = check_rotation(name, orientation)
            lead = orientation.shape[:-2]
        else:
            orientation = checks.as_float_tensor(name, orientation)
            checks.check_finite(name, orientation)
            lead = orientation.shape
        checks.check_same_dtype(("position", name), (position, orientation))
        checks.check_broadcast(("position", name), (position.shape[:-1], lead))
        return position, orientation

    @staticmethod
    def _check_radius(name: str, radius: Tensor, min_radius: float) -> None:
        if bool((radius < min_radius).any()):
            raise ValueError(
                f"position has {name} {radius.min().item():.3g} < {min_radius:g}, where the system is "
                "singular (its angle is undefined); move the pose off the axis or use Cartesian coordinates"
            )


def _broadcast_pose(position: Tensor, rotation: Tensor) -> tuple[Tensor, Tensor]:
    lead = torch.broadcast_shapes(position.shape[:-1], rotation.shape[:-2])
    return position.expand(*lead, position.shape[-1]), rotation.expand(*lead, 3, 3)


class Cartesian3D(CoordinateSystem):
    """``R^3 x S^3``: position and the orientation quaternion in the object frame."""

    name = "cartesian"
    spatial_dim = 3
    position_dim = 3

    def __init__(self) -> None:
        self.manifold = Product([Euclidean(3), UnitQuaternion()])

    def encode(self, position: Tensor, rotation: Tensor, check: bool = True) -> Tensor:
        """Args: position ``(..., 3)``, rotation: rotation matrices ``(..., 3, 3)``. Returns ``(..., 7)``."""
        if check:
            position, rotation = self._check_pose(position, rotation)
        position, rotation = _broadcast_pose(position, rotation)
        return torch.cat((position, matrix_to_quaternion(rotation)), -1)

    def decode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Returns position ``(..., 3)`` and rotation ``(..., 3, 3)``."""
        return x[..., :3], quaternion_to_matrix(x[..., 3:])


class Cylindrical(CoordinateSystem):
    """``S^1 x R^2 x S^3``: angle about the z axis, (radius, height), orientation in ``Rz(phi)``.

    Args:
        min_radius: validated encodes raise below this radius (metres).
    """

    name = "cylindrical"
    spatial_dim = 3
    position_dim = 3

    def __init__(self, min_radius: float = MIN_RADIUS) -> None:
        self.manifold = Product([Sphere(1), Euclidean(2), UnitQuaternion()])
        self.min_radius = checks.check_positive("min_radius", min_radius)

    def encode(self, position: Tensor, rotation: Tensor, check: bool = True) -> Tensor:
        """Args: position ``(..., 3)``, rotation ``(..., 3, 3)``. Returns ``(..., 8)``:
        ``(cos phi, sin phi, radius, height, q_w, q_x, q_y, q_z)``."""
        if check:
            position, rotation = self._check_pose(position, rotation)
        position, rotation = _broadcast_pose(position, rotation)
        radius = torch.linalg.vector_norm(position[..., :2], dim=-1, keepdim=True)
        if check:
            self._check_radius("radius", radius, self.min_radius)
        direction = position[..., :2] / radius
        local = rot_z(direction[..., 0], direction[..., 1]).transpose(-1, -2) @ rotation
        return torch.cat((direction, radius, position[..., 2:], matrix_to_quaternion(local)), -1)

    def log_volume(self, position: Tensor) -> Tensor:
        return torch.log(torch.linalg.vector_norm(position[..., :2], dim=-1))

    def singular_distance(self, position: Tensor) -> Tensor:
        """The radius: the distance from the z axis."""
        return torch.linalg.vector_norm(position[..., :2], dim=-1)

    def decode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        direction, radius, height = x[..., :2], x[..., 2:3], x[..., 3:4]
        position = torch.cat((radius * direction, height), -1)
        rotation = rot_z(direction[..., 0], direction[..., 1]) @ quaternion_to_matrix(x[..., 4:])
        return position, rotation


class Spherical(CoordinateSystem):
    """``S^2 x R^1 x S^3``: direction from the object's centre, radius, orientation in the
    transported frame ``B`` (the rotation carrying ``origin`` to the direction along the
    great circle).

    Args:
        origin: the direction at which the base frame is the identity, default +z (up);
            directions at its antipode are singular.
        min_radius: validated encodes raise below this radius (metres).
    """

    name = "spherical"
    spatial_dim = 3
    position_dim = 3

    def __init__(self, origin: Tensor | None = None, min_radius: float = MIN_RADIUS) -> None:
        origin = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) if origin is None else origin
        self.manifold = Product([Sphere(2, origin=origin), Euclidean(1), UnitQuaternion()])
        self.origin = self.manifold.factors[0].origin()
        self.min_radius = checks.check_positive("min_radius", min_radius)

    def base_frame(self, direction: Tensor) -> Tensor:
        """Base frames ``(..., 3, 3)`` at unit directions ``(..., 3)``."""
        return minimal_rotation(self.origin.to(direction), direction)

    def encode(self, position: Tensor, rotation: Tensor, check: bool = True) -> Tensor:
        """Args: position ``(..., 3)``, rotation ``(..., 3, 3)``. Returns ``(..., 8)``:
        ``(direction (3), radius, q_w, q_x, q_y, q_z)``."""
        if check:
            position, rotation = self._check_pose(position, rotation)
        position, rotation = _broadcast_pose(position, rotation)
        radius = torch.linalg.vector_norm(position, dim=-1, keepdim=True)
        if check:
            self._check_radius("radius", radius, self.min_radius)
        direction = position / radius
        if check:
            self.manifold.factors[0]._check_base("position direction", direction)
        local = self.base_frame(direction).transpose(-1, -2) @ rotation
        return torch.cat((direction, radius, matrix_to_quaternion(local)), -1)

    def log_volume(self, position: Tensor) -> Tensor:
        return 2 * torch.log(torch.linalg.vector_norm(position, dim=-1))

    def singular_distance(self, position: Tensor) -> Tensor:
        """The distance from the ray from the centre towards ``-origin``: the centre (no
        direction) and the directions whose base frame is undefined."""
        along = -(position * self.origin.to(position)).sum(-1)  # component towards -origin
        r2 = position.square().sum(-1)
        return torch.sqrt(torch.where(along > 0, r2 - along.square(), r2).clamp_min(0))

    def decode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        direction, radius = x[..., :3], x[..., 3:4]
        return radius * direction, self.base_frame(direction) @ quaternion_to_matrix(x[..., 4:])


class Cartesian2D(CoordinateSystem):
    """``R^2 x S^1``: planar position and heading angle."""

    name = "cartesian"
    spatial_dim = 2
    position_dim = 2

    def __init__(self) -> None:
        self.manifold = Product([Euclidean(2), Sphere(1)])

    def encode(self, position: Tensor, angle: Tensor, check: bool = True) -> Tensor:
        """Args: position ``(..., 2)``, angle: angles ``(...)``. Returns ``(..., 4)``."""
        if check:
            position, angle = self._check_pose(position, angle)
        position, angle = torch.broadcast_tensors(position, angle[..., None])
        return torch.cat((position, torch.cos(angle[..., :1]), torch.sin(angle[..., :1])), -1)

    def decode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Returns position ``(..., 2)`` and angle ``(...)`` in ``(-pi, pi]``."""
        return x[..., :2], torch.atan2(x[..., 3], x[..., 2])


class Polar(CoordinateSystem):
    """``S^1 x R^1 x S^1``: polar angle ``phi``, radius, heading relative to ``phi``.

    Args:
        min_radius: validated encodes raise below this radius.
    """

    name = "polar"
    spatial_dim = 2
    position_dim = 2

    def __init__(self, min_radius: float = MIN_RADIUS) -> None:
        self.manifold = Product([Sphere(1), Euclidean(1), Sphere(1)])
        self.min_radius = checks.check_positive("min_radius", min_radius)

    def encode(self, position: Tensor, angle: Tensor, check: bool = True) -> Tensor:
        """Args: position ``(..., 2)``, angle: angles ``(...)``. Returns ``(..., 5)``:
        ``(cos phi, sin phi, radius, cos(a - phi), sin(a - phi))``."""
        if check:
            position, angle = self._check_pose(position, angle)
        position, angle = torch.broadcast_tensors(position, angle[..., None])
        radius = torch.linalg.vector_norm(position, dim=-1, keepdim=True)
        if check:
            self._check_radius("radius", radius, self.min_radius)
        d = position / radius
        ca, sa = torch.cos(angle[..., :1]), torch.sin(angle[..., :1])
        # (cos a, sin a) rotated by -phi, as a complex product with conj(d).
        return torch.cat((d, radius, ca * d[..., :1] + sa * d[..., 1:], sa * d[..., :1] - ca * d[..., 1:]), -1)

    def log_volume(self, position: Tensor) -> Tensor:
        return torch.log(torch.linalg.vector_norm(position, dim=-1))

    def singular_distance(self, position: Tensor) -> Tensor:
        """The radius: the distance from the origin."""
        return torch.linalg.vector_norm(position, dim=-1)

    def decode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        d, radius, rel = x[..., :2], x[..., 2:3], x[..., 3:5]
        # heading = phi + relative angle, composed as a complex product to wrap into (-pi, pi].
        cos = d[..., 0] * rel[..., 0] - d[..., 1] * rel[..., 1]
        sin = d[..., 1] * rel[..., 0] + d[..., 0] * rel[..., 1]
        return radius * d, torch.atan2(sin, cos)


def systems_3d() -> list[CoordinateSystem]:
    """The paper's 3D dictionary ``[M_1, M_2, M_3]``: Cartesian, cylindrical, spherical."""
    return [Cartesian3D(), Cylindrical(), Spherical()]


def systems_2d() -> list[CoordinateSystem]:
    """The paper's 2D dictionary ``[M_1, M_2]``: Cartesian, polar."""
    return [Cartesian2D(), Polar()]
