"""Covariance floors stated in physical units, the same for every coordinate system.

A ridge ``reg * I`` in each system's own tangent coordinates means different things in
different systems: ``1e-6`` is a millimetre in a Cartesian position but a milliradian of polar
angle, which is a tenth of a millimetre of arc at a radius of 10 cm. Where the demonstrations
barely vary, such a ridge, not the data, decides which system has the smaller covariance.

A *physical floor* is stated once, as a covariance ``F`` of the end-effector pose in Cartesian
coordinates (a length for every position coordinate, a rotation angle for every orientation
coordinate), and pulled back into each system's tangent coordinates at a mean ``mu`` by the
chart's Jacobian ``J`` (system tangent -> Cartesian pose tangent): ``J^-1 F J^-T``. Every
system then sees the same pose uncertainty, and ``log|J^-1 F J^-T| + 2 log|det J|`` is the
same for all of them.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.coordinates import Cartesian2D, Cartesian3D, CoordinateSystem


def _cartesian(spatial_dim: int) -> CoordinateSystem:
    return Cartesian3D() if spatial_dim == 3 else Cartesian2D()


def chart_jacobian(system: CoordinateSystem, mean: Tensor) -> Tensor:
    """``J (..., d, d)``: the derivative of the Cartesian pose's tangent coordinates with respect
    to ``system``'s tangent coordinates at points ``mean (..., ambient_dim)``.

    The Cartesian tangent is the one of :class:`~torchgeom.coordinates.Cartesian2D` /
    :class:`~torchgeom.coordinates.Cartesian3D` at the decoded mean: position, then heading
    angle (2D) or the unit quaternion's tangent (3D: half the rotation vector). Computed by
    autograd of ``v -> Log(encode_cartesian(decode(Exp_mu(v))))`` at ``v = 0``.
    """
    cartesian = _cartesian(system.spatial_dim)
    base = cartesian.encode(*system.decode(mean), check=False)
    d = system.manifold.dim
    with torch.enable_grad():
        v = torch.zeros(*mean.shape[:-1], d, dtype=mean.dtype, device=mean.device, requires_grad=True)
        x = system.manifold.exp(v, mean, check=False)
        w = cartesian.manifold.log(cartesian.encode(*system.decode(x), check=False), base, check=False)
        # Each sample's coordinates depend on its own v only: one batched reverse pass per row.
        onehots = torch.eye(w.shape[-1], dtype=w.dtype, device=w.device)
        onehots = onehots.reshape(w.shape[-1], *([1] * (w.dim() - 1)), w.shape[-1]).expand(w.shape[-1], *w.shape)
        rows = torch.autograd.grad(w, v, onehots, is_grads_batched=True)[0]  # (d_cart, ..., d)
    return torch.movedim(rows, 0, -2)


def cartesian_floor(spatial_dim: int, length: float, angle: float, like: Tensor) -> Tensor:
    """``F (d, d)``: the floor covariance in Cartesian pose tangent coordinates.

    ``length`` (position units) on every position coordinate; ``angle`` (radians of rotation)
    on every orientation coordinate, halved in 3D, where the quaternion tangent is half the
    rotation vector.
    """
    if spatial_dim == 3:
        diag = [length**2] * 3 + [(angle / 2) ** 2] * 3
    else:
        diag = [length**2] * 2 + [angle**2]
    return torch.diag(torch.tensor(diag, dtype=like.dtype, device=like.device))


def physical_floor(system: CoordinateSystem, mean: Tensor, length: float, angle: float) -> Tensor:
    """``J^-1 F J^-T (..., dim, dim)``: the floor :func:`cartesian_floor` in ``system``'s tangent
    coordinates at ``mean (..., ambient_dim)`` (see :func:`chart_jacobian`).

    Near a chart's singular set (a radius near 0) ``J`` is nearly singular and the floor of the
    angular coordinates grows as ``1 / radius^2``: an angle the pose no longer determines.
    """
    length = checks.check_positive("floor length", length)
    angle = checks.check_positive("floor angle", angle)
    J = chart_jacobian(system, mean)
    F = cartesian_floor(system.spatial_dim, length, angle, mean)
    J_inv = torch.linalg.inv(J)
    out = J_inv @ F @ J_inv.transpose(-1, -2)
    return 0.5 * (out + out.transpose(-1, -2))


def position_scale(positions: Tensor) -> float:
    """The RMS distance of object-frame positions ``(..., p)`` from the object's origin."""
    return float(positions.square().sum(-1).mean().sqrt())
