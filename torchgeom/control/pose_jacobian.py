"""Closed-form derivative of a pose residual with respect to an end-effector twist.

:class:`~torchgeom.control.residuals.PoseResidual` maps an object-frame pose ``(p, R)`` to
``f = w(d) Log_mu(encode(p, R))``. This module gives ``df / d(twist)`` in closed form for the
library's coordinate systems and manifolds, as a chain of three push-forwards of tangent
directions (``k`` columns: ``(dp, omega)`` in 3D with ``R' = (I + [omega]x) R``, ``(dp, da)`` in 2D):

1. the chart: ``dx = D encode . twist`` (ambient coordinates of the manifold point);
2. the Log at ``mu``: ``df = D Log_mu(x) . dx``, in the transported tangent basis of
   docs/conventions.md (on ``S^d`` the derivative of ``atan2(s, c) / s (x - c mu)``);
3. the fade ``w(d)``: ``w df + f (dw/dp . dp)``.

The values are those of the residual's own functions (the same operations); only the
derivatives are new. A system or manifold not listed here returns None: the residual then
differentiates it by autograd.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom.coordinates import Cartesian2D, Cartesian3D, CoordinateSystem, Cylindrical, Polar, Spherical
from torchgeom.manifolds import Euclidean, Product, Sphere, UnitQuaternion
from torchgeom.manifolds.base import Manifold
from torchgeom.manifolds.quaternion import _hemisphere
from torchgeom.rotations import skew

__all__ = ["residual_and_jacobian"]


def _quaternion_rate(q: Tensor) -> Tensor:
    """``dq / d omega (..., 4, 3)`` of the unit quaternion ``q`` of ``R`` under ``(I + [omega]x) R``:
    ``dq = 1/2 (0, omega) * q = 1/2 (-q_v . omega, q_w omega - q_v x omega)``."""
    h = 0.5 * q
    w, x, y, z = h.unbind(-1)
    nx, ny, nz = -x, -y, -z
    return torch.stack((nx, ny, nz, w, z, ny, nz, w, x, y, nx, w), -1).unflatten(-1, (4, 3))


# A chart's derivative, factor by factor: ``(dx_i (..., ambient_i, k_i), c_i)``, the derivative
# of factor i's coordinates with respect to twist columns ``c_i .. c_i + k_i`` (the others zero).
Blocks = list[tuple[Tensor, int]]


# -- 1. charts ------------------------------------------------------------------------
def _encode(system: CoordinateSystem, p: Tensor, o: Tensor) -> tuple[Tensor, Blocks] | None:
    """``x = encode(p, o) (..., ambient)`` and its derivative blocks, or None."""
    kind = type(system)
    if kind not in _CHARTS:
        return None
    x = system.encode(p, o, check=False)
    return x, _CHARTS[kind](system, x)


def _eye(x: Tensor, n: int) -> Tensor:
    return torch.eye(n, dtype=x.dtype, device=x.device).expand(*x.shape[:-1], n, n)


def _cartesian3d(system: Cartesian3D, x: Tensor) -> Blocks:
    return [(_eye(x, 3), 0), (_quaternion_rate(x[..., 3:]), 3)]


def _angle_rows(direction: Tensor, radius: Tensor) -> tuple[Tensor, Tensor]:
    """For ``direction = (cos phi, sin phi)`` of a radius: the tangent ``t = (-sin, cos)
    (..., 2)`` and ``d phi / d p_xy = t / radius (..., 2)``."""
    t = torch.stack((-direction[..., 1], direction[..., 0]), -1)
    return t, t / radius


def _cylindrical(system: Cylindrical, x: Tensor) -> Blocks:
    d, radius, ql = x[..., :2], x[..., 2:3], x[..., 4:]
    t, dphi = _angle_rows(d, radius)
    zero = torch.zeros_like(radius)
    c, s = d[..., 0], d[..., 1]
    # local = Rz(phi)^T R turns at Rz^T omega - dphi e_z: columns (dp, omega) of that rate.
    rate = torch.stack(
        (
            zero[..., 0],
            zero[..., 0],
            zero[..., 0],
            c,
            s,
            zero[..., 0],
            zero[..., 0],
            zero[..., 0],
            zero[..., 0],
            -s,
            c,
            zero[..., 0],
            -dphi[..., 0],
            -dphi[..., 1],
            zero[..., 0],
            zero[..., 0],
            zero[..., 0],
            torch.ones_like(c),
        ),
        -1,
    ).unflatten(-1, (3, 6))
    radial = torch.stack(
        (d[..., 0], d[..., 1], zero[..., 0], zero[..., 0], zero[..., 0], torch.ones_like(c)), -1
    ).unflatten(-1, (2, 3))  # d(radius, height) / dp
    return [(t[..., :, None] * dphi[..., None, :], 0), (radial, 0), (_quaternion_rate(ql) @ rate, 0)]


def _spherical(system: Spherical, x: Tensor) -> Blocks:
    n, radius, ql = x[..., :3], x[..., 3:4], x[..., 4:]
    eye = torch.eye(3, dtype=x.dtype, device=x.device)
    dn = (eye - n[..., :, None] * n[..., None, :]) / radius[..., None]  # (..., 3, 3)
    o = system.origin.to(x)
    k = torch.linalg.cross(o.expand_as(n), n, dim=-1)
    c = (o * n).sum(-1)[..., None, None]
    # The base frame B = minimal_rotation(o, n) turns at beta = M dn (from its quaternion
    # (1 + o.n, o x n)): beta = dk + (k x dk - (o . dn) k) / (1 + o . n), dk = o x dn.
    so = skew(o)
    M = so + (skew(k) @ so - k[..., :, None] * o) / (1 + c)
    Bt = system.base_frame(n).transpose(-1, -2)
    rate = torch.cat((-(Bt @ M @ dn), Bt), -1)  # local = B^T R turns at B^T (omega - beta)
    return [(dn, 0), (n[..., None, :], 0), (_quaternion_rate(ql) @ rate, 0)]


def _cartesian2d(system: Cartesian2D, x: Tensor) -> Blocks:
    heading = torch.stack((-x[..., 3], x[..., 2]), -1)[..., :, None]  # d(cos a, sin a) / da
    return [(_eye(x, 2), 0), (heading, 2)]


def _polar(system: Polar, x: Tensor) -> Blocks:
    d, radius, rel = x[..., :2], x[..., 2:3], x[..., 3:5]
    t, dphi = _angle_rows(d, radius)
    # rel = (cos, sin)(a - phi): d rel = (-sin, cos)(a - phi) (da - dphi).
    turn = torch.stack((-rel[..., 1], rel[..., 0]), -1)[..., :, None]
    return [
        (t[..., :, None] * dphi[..., None, :], 0),
        (d[..., None, :], 0),
        (turn * torch.cat((-dphi, torch.ones_like(radius)), -1)[..., None, :], 0),
    ]


_CHARTS = {
    Cartesian3D: _cartesian3d,
    Cylindrical: _cylindrical,
    Spherical: _spherical,
    Cartesian2D: _cartesian2d,
    Polar: _polar,
}


# -- 2. Log maps ------------------------------------------------------------------------
def _log(manifold: Manifold, x: Tensor, base: Tensor, blocks: Blocks, k: int) -> tuple[Tensor, Tensor] | None:
    """``Log_base(x) (..., dim)`` of a product manifold and its derivative ``(..., dim, k)``
    from the chart's blocks, or None for a manifold without a closed form here."""
    if type(manifold) is not Product or len(blocks) != len(manifold.factors):
        return None
    fs, dfs = [], []
    for factor, xi, bi, (dx, first) in zip(
        manifold.factors, manifold.split_point(x), manifold.split_point(base), blocks
    ):
        part = _factor_log(factor, xi, bi, dx)
        if part is None:
            return None
        fs.append(part[0])
        dfs.append(torch.nn.functional.pad(part[1], (first, k - first - dx.shape[-1])))
    return torch.cat(fs, -1), torch.cat(dfs, -2)


def _factor_log(manifold: Manifold, x: Tensor, base: Tensor, dx: Tensor) -> tuple[Tensor, Tensor] | None:
    """``Log_base(x) (..., dim)`` of one factor and its push-forward of ``dx (..., ambient, k)``."""
    kind = type(manifold)
    if kind is Euclidean:
        return manifold._log(x, base), dx
    if kind is UnitQuaternion:
        base = _hemisphere(base, manifold._origin.to(base))
        sign = torch.where((x * base).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x)
        return _sphere_log(manifold, sign * x, base, sign[..., None] * dx)
    if kind is Sphere:
        return _sphere_log(manifold, x, base, dx)
    return None


def _sphere_log(sphere: Sphere, x: Tensor, base: Tensor, dx: Tensor) -> tuple[Tensor, Tensor]:
    """Sphere's Log and its exact derivative (that of the same formula, branches included)."""
    f = Sphere._log(sphere, x, base)
    base = base.expand_as(x)
    c = (base * x).sum(-1, keepdim=True)  # (..., 1)
    dc = (base[..., :, None] * dx).sum(-2, keepdim=True)  # (..., 1, k)
    if sphere.dim == 1:  # atan2(a, c), a = b0 x1 - b1 x0
        a = base[..., :1] * x[..., 1:] - base[..., 1:] * x[..., :1]
        da = base[..., :1, None] * dx[..., 1:, :] - base[..., 1:, None] * dx[..., :1, :]
        return f, (c[..., None] * da - a[..., None] * dc) / (a.square() + c.square())[..., None]
    w = x - c * base
    dw = dx - base[..., :, None] * dc  # (..., n, k)
    s2 = (w * w).sum(-1, keepdim=True)
    nonzero = s2 > torch.finfo(x.dtype).tiny
    s = torch.sqrt(torch.where(nonzero, s2, torch.ones_like(s2)))
    theta = torch.atan2(torch.where(nonzero, s, torch.zeros_like(s)), c)
    ratio = torch.where(nonzero, theta / s, 1 / torch.where(nonzero, torch.ones_like(c), c))
    s_, c_, ratio_ = s[..., None], c[..., None], ratio[..., None]  # (..., 1, 1)
    ds = (w[..., :, None] * dw).sum(-2, keepdim=True) / s_  # (..., 1, k)
    dtheta = (c_ * ds - s_ * dc) / (s_.square() + c_.square())
    # d(theta / s) = (dtheta - ratio ds) / s; at s = 0 the series branch 1 / c.
    dratio = torch.where(nonzero[..., None], (dtheta - ratio_ * ds) / s_, -dc / c_.square())
    dv = w[..., :, None] * dratio + ratio_ * dw  # ambient (..., n, k)
    df = sphere._coords(dv.transpose(-1, -2), base[..., None, :]).transpose(-1, -2)  # (..., dim, k)
    antipodal = ((c < 0) & (s2 <= (4 * torch.finfo(x.dtype).eps) ** 2))[..., None]
    first = torch.where(nonzero[..., None], dtheta, torch.zeros_like(dtheta))
    df_antipodal = torch.cat((first, torch.zeros_like(df[..., 1:, :])), -2)
    return f, torch.where(antipodal, df_antipodal, df)


# -- 3. fade ------------------------------------------------------------------------------
def _distance_gradient(system: CoordinateSystem, p: Tensor) -> Tensor | None:
    """``d singular_distance / dp (..., spatial)``; None where the distance is constant (inf)."""
    kind = type(system)
    tiny = torch.finfo(p.dtype).tiny
    if kind is Cylindrical:
        xy = p[..., :2]
        radius = torch.linalg.vector_norm(xy, dim=-1, keepdim=True).clamp_min(tiny)
        return torch.cat((xy / radius, torch.zeros_like(radius)), -1)
    if kind is Polar:
        return p / torch.linalg.vector_norm(p, dim=-1, keepdim=True).clamp_min(tiny)
    if kind is Spherical:
        o = system.origin.to(p)
        along = -(p * o).sum(-1, keepdim=True)
        off_axis = torch.where(along > 0, p + along * o, p)  # half of d(distance^2) / dp
        return off_axis / system.singular_distance(p)[..., None].clamp_min(tiny)
    return None


def residual_and_jacobian(
    system: CoordinateSystem, means: Tensor, fade_length: float, position: Tensor, orientation: Tensor
) -> tuple[Tensor, Tensor] | None:
    """Residuals ``(..., dim)`` of object-frame poses and their derivative ``(..., dim, k)``
    with respect to an object-frame twist, or None where there is no closed form here.

    Args:
        system: the coordinate system; means: references ``(..., ambient)`` (broadcast).
        fade_length: ``L`` of :class:`~torchgeom.control.residuals.PoseResidual` (0: none).
        position: ``(..., 3)`` or ``(..., 2)``; orientation: ``(..., 3, 3)`` or angles ``(...)``.
    """
    if fade_length > 0 and type(system) in (Cartesian3D, Cartesian2D):
        fade_length = 0.0  # their singular distance is inf: the weight is exactly 1
    encoded = _encode(system, position, orientation)
    if encoded is None:
        return None
    logged = _log(system.manifold, encoded[0], means, encoded[1], 6 if system.spatial_dim == 3 else 3)
    if logged is None:
        return None
    f, df = logged
    if fade_length <= 0:
        return f, df
    gradient = _distance_gradient(system, position)
    if gradient is None:
        return None
    ratio = system.singular_distance(position) / fade_length
    weight = -torch.expm1(-(ratio**2))  # as in PoseResidual.from_pose
    slope = 2 * ratio / fade_length * torch.exp(-(ratio**2))  # dw / d distance
    dweight = slope[..., None] * gradient  # (..., spatial)
    dweight = torch.nn.functional.pad(dweight, (0, df.shape[-1] - dweight.shape[-1]))
    return weight[..., None] * f, weight[..., None, None] * df + f[..., :, None] * dweight[..., None, :]
