"""The unit sphere S^d in R^(d+1) (paper, eq. 2), tangent vectors in a transported basis.

The canonical tangent basis ``E_o`` at the origin ``o`` (default ``e_0``) is the basis
``e_1 .. e_d`` carried from ``e_0`` to ``o`` by parallel transport along the great circle;
the basis at ``mu`` is ``E_o`` carried from ``o`` to ``mu``. Transport from ``a`` to ``b``
maps a tangent vector ``v`` at ``a`` to ``v - (b . v) / (1 + a . b) (a + b)``, undefined at
``b = -a``: a base at the antipode of the origin raises ``ValueError`` for ``d >= 2``. On
``S^1`` the transported basis at ``mu`` is ``mu`` turned by +90 degrees everywhere, so the
tangent coordinate is the signed angle and no point is excluded.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.manifolds.base import NORM_TOLERANCE, Manifold


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1, keepdim=True)


def transport(v: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Parallel transport on the sphere along the great circle from ``a`` to ``b``.

    Args:
        v: ambient tangent vectors at ``a``, ``(..., n)`` (any trailing batch of vectors
            may be given as ``(..., k, n)`` with ``a``, ``b`` of shape ``(..., 1, n)``).
        a, b: unit vectors ``(..., n)``, ``b != -a``.

    Returns:
        Ambient tangent vectors at ``b``, same shape as ``v``.
    """
    return v - _dot(b, v) / (1 + _dot(a, b)) * (a + b)


class Sphere(Manifold):
    """The unit sphere ``S^d`` (``dim = d``, ``ambient_dim = d + 1``).

    Args:
        d: intrinsic dimension (``Sphere(1)`` is the circle of angles).
        origin: where the canonical tangent basis is defined, ``(d + 1,)``; default ``e_0``.
    """

    def __init__(self, d: int, origin: Tensor | None = None):
        if not isinstance(d, int) or d < 1:
            raise ValueError(f"d must be a positive int, got {d!r}")
        self.dim = d
        self.ambient_dim = d + 1
        e = torch.eye(d + 1, dtype=torch.float64)
        if origin is None:
            self._origin = e[0]
            self._basis = e[1:]  # (d, d + 1): rows are the basis vectors at the origin
        else:
            origin = checks.as_float_tensor("origin", origin).to(torch.float64)
            checks.check_finite("origin", origin)
            if origin.shape != (d + 1,):
                raise ValueError(f"origin must have shape ({d + 1},), got {tuple(origin.shape)}")
            origin = self._project("origin", origin)
            if d >= 2 and float(origin[0]) <= -1 + 1e-6:
                raise ValueError("origin must not be -e_0: the basis at the origin is transported from e_0")
            self._origin = origin
            self._basis = e[1:] if d == 1 else transport(e[1:], e[0], origin)

    def origin(self, dtype: torch.dtype = torch.float64, device: torch.device | None = None) -> Tensor:
        return self._origin.to(dtype=dtype, device=device)

    def basis(self, base: Tensor, check: bool = True) -> Tensor:
        """Orthonormal tangent basis at ``base`` ``(..., d + 1)``, as rows ``(..., d, d + 1)``.

        Raises ``ValueError`` (unless ``check=False``) for a base at the antipode of the origin.
        """
        if check:
            base = self._check_base("base", self.check_point(base, "base"))
        if self.dim == 1:
            return torch.stack((-base[..., 1], base[..., 0]), -1)[..., None, :]
        o = self._origin.to(base)
        return transport(self._basis.to(base), o, base[..., None, :])

    # -- coordinates in the transported basis ------------------------------------
    def _coords(self, w: Tensor, base: Tensor) -> Tensor:
        """Intrinsic coordinates of ambient tangent vectors ``w`` at ``base``."""
        if self.dim == 1:
            return base[..., :1] * w[..., 1:] - base[..., 1:] * w[..., :1]
        o = self._origin.to(base)
        E = self._basis.to(base)
        # B^T w = E^T (w - base (o . w + base . w) / (1 + o . base)); the base . w term
        # (0 for exact tangent vectors) keeps rounding along base from growing as 1 / (1 + o . base).
        return (w - base * ((_dot(o, w) + _dot(base, w)) / (1 + _dot(o, base)))) @ E.T

    def _vectors(self, v: Tensor, base: Tensor) -> Tensor:
        """Ambient tangent vectors at ``base`` from intrinsic coordinates ``v``."""
        if self.dim == 1:
            return v * torch.stack((-base[..., 1], base[..., 0]), -1)
        o = self._origin.to(base)
        return transport(v @ self._basis.to(v), o, base)

    # -- maps ---------------------------------------------------------------------
    def _log(self, x: Tensor, base: Tensor) -> Tensor:
        c = _dot(base, x)
        if self.dim == 1:  # the signed angle, in (-pi, pi], also at the antipode
            return torch.atan2(base[..., :1] * x[..., 1:] - base[..., 1:] * x[..., :1], c)
        w = x - c * base
        s2 = _dot(w, w)
        tiny = torch.finfo(x.dtype).tiny
        nonzero = s2 > tiny
        s = torch.sqrt(torch.where(nonzero, s2, torch.ones_like(s2)))
        # theta / s with theta = atan2(s, c); its limit at s = 0 is 1 / c (c = 1 on the sphere).
        # Both branches are evaluated: keep the unused one finite so that gradients stay finite.
        theta = torch.atan2(torch.where(nonzero, s, torch.zeros_like(s)), c)
        ratio = torch.where(nonzero, theta / s, 1 / torch.where(nonzero, torch.ones_like(c), c))
        v = self._coords(ratio * w, base)
        # At the antipode (x = -base up to rounding) every direction is a shortest geodesic and w is
        # rounding noise: return length theta (about pi) along the first basis vector, not noise.
        antipodal = (c < 0) & (s2 <= (4 * torch.finfo(x.dtype).eps) ** 2)
        return torch.where(antipodal, torch.nn.functional.pad(theta, (0, self.dim - 1)), v)

    def _exp(self, v: Tensor, base: Tensor) -> Tensor:
        u = self._vectors(v, base)
        n2 = _dot(u, u)
        small = n2 < torch.finfo(v.dtype).eps
        n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
        cos_n = torch.where(small, 1 - n2 / 2, torch.cos(n))
        sinc_n = torch.where(small, 1 - n2 / 6, torch.sin(n) / n)
        x = cos_n * base + sinc_n * u
        return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)  # no drift off the sphere

    # -- validation -----------------------------------------------------------------
    def _project(self, name: str, x: Tensor) -> Tensor:
        norm = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
        off = (norm - 1).abs()
        if bool((off > NORM_TOLERANCE).any()):
            raise ValueError(
                f"{name} must have unit norm (within {NORM_TOLERANCE:g}) to lie on {self!r}, "
                f"got norms differing from 1 by up to {off.max().item():.3g}"
            )
        return x / norm

    def _check_base(self, name: str, base: Tensor) -> Tensor:
        if self.dim >= 2:
            gap = 1 + _dot(self._origin.to(base), base)
            if bool((gap < torch.finfo(base.dtype).eps ** 0.5).any()):
                raise ValueError(
                    f"{name} is at the antipode of the origin {self._origin.tolist()} of {self!r}, "
                    "where the transported tangent basis is undefined; choose another origin"
                )
        return base
