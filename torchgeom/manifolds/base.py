"""The abstract manifold: Log/Exp maps in intrinsic tangent coordinates and the Fréchet mean.

Conventions (docs/conventions.md): points are stored in ambient coordinates ``(..., ambient_dim)``;
tangent vectors in intrinsic coordinates ``(..., dim)`` of the orthonormal basis obtained
by parallel transport of a canonical basis at the manifold's origin. Leading dimensions
broadcast. The base point comes last: ``log(x, base)``, ``exp(v, base)``.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod

import torch
from torch import Tensor

from torchgeom import checks

#: Points whose norm differs from 1 by at most this (relative) amount are normalised
#: silently by validated calls; larger deviations raise ``ValueError``.
NORM_TOLERANCE = 1e-3


class Manifold(ABC):
    """A Riemannian manifold with batched Log/Exp maps.

    Subclasses implement :meth:`_log`, :meth:`_exp` (no validation) and
    :meth:`_project` (validate and normalise one point tensor). Public methods
    validate their inputs unless called with ``check=False``, which hot loops use.

    Attributes:
        dim: intrinsic dimension, the length of a tangent vector.
        ambient_dim: length of a point's ambient coordinates.
    """

    dim: int
    ambient_dim: int

    # -- to implement -------------------------------------------------------------
    @abstractmethod
    def _log(self, x: Tensor, base: Tensor) -> Tensor:
        """Log map without validation: ``(..., ambient_dim) x2 -> (..., dim)``."""

    @abstractmethod
    def _exp(self, v: Tensor, base: Tensor) -> Tensor:
        """Exp map without validation: ``(..., dim), (..., ambient_dim) -> (..., ambient_dim)``."""

    def _project(self, name: str, x: Tensor) -> Tensor:
        """Validate that ``x`` lies on the manifold (normalising within tolerance)."""
        return x

    def _check_base(self, name: str, base: Tensor) -> Tensor:
        """Validate a base point of the tangent basis; default: as any point."""
        return self._project(name, base)

    def origin(self, dtype: torch.dtype = torch.float64, device: torch.device | None = None) -> Tensor:
        """The point at which the canonical tangent basis is defined, ``(ambient_dim,)``."""
        raise NotImplementedError(f"{type(self).__name__} does not define an origin")

    # -- public API ---------------------------------------------------------------
    def check_point(self, x: object, name: str = "x") -> Tensor:
        """Validate a point tensor ``(..., ambient_dim)``: dtype, shape, finiteness, on-manifold.

        Points within :data:`NORM_TOLERANCE` of the manifold are projected onto it.
        Returns the (possibly normalised) tensor.
        """
        x = checks.as_float_tensor(name, x)
        checks.check_last_dim(name, x, self.ambient_dim, f"a point of {self!r}")
        checks.check_finite(name, x)
        return self._project(name, x)

    def check_tangent(self, v: object, name: str = "v") -> Tensor:
        """Validate a tangent vector tensor ``(..., dim)``."""
        v = checks.as_float_tensor(name, v)
        checks.check_last_dim(name, v, self.dim, f"a tangent vector of {self!r} in intrinsic coordinates")
        checks.check_finite(name, v)
        return v

    def log(self, x: Tensor, base: Tensor, check: bool = True) -> Tensor:
        """Logarithmic map ``Log_base(x)`` in intrinsic coordinates.

        Args:
            x: points ``(..., ambient_dim)``.
            base: base points ``(..., ambient_dim)``, broadcast against ``x``.
            check: validate inputs (set ``False`` in hot loops on trusted data).

        Returns:
            Tangent vectors ``(..., dim)`` at ``base``.
        """
        if check:
            x = self.check_point(x, "x")
            base = self._check_base("base", self.check_point(base, "base"))
            checks.check_same_dtype(("x", "base"), (x, base))
            checks.check_broadcast(("x", "base"), (x.shape[:-1], base.shape[:-1]))
        return self._log(x, base)

    def exp(self, v: Tensor, base: Tensor, check: bool = True) -> Tensor:
        """Exponential map ``Exp_base(v)``.

        Args:
            v: tangent vectors ``(..., dim)`` in intrinsic coordinates at ``base``.
            base: base points ``(..., ambient_dim)``, broadcast against ``v``.
            check: validate inputs.

        Returns:
            Points ``(..., ambient_dim)``.
        """
        if check:
            v = self.check_tangent(v, "v")
            base = self._check_base("base", self.check_point(base, "base"))
            checks.check_same_dtype(("v", "base"), (v, base))
            checks.check_broadcast(("v", "base"), (v.shape[:-1], base.shape[:-1]))
        return self._exp(v, base)

    def dist(self, x: Tensor, y: Tensor, check: bool = True) -> Tensor:
        """Geodesic distance ``|Log_y(x)|``, shape ``(...)``."""
        return torch.linalg.vector_norm(self.log(x, y, check=check), dim=-1)

    def mean(
        self,
        x: Tensor,
        weights: Tensor | None = None,
        tol: float | None = None,
        max_iter: int = 100,
        check: bool = True,
    ) -> Tensor:
        """Weighted Fréchet mean by the Gauss-Newton iteration of the paper (eq. 5).

        Iterates ``u = sum_n w_n Log_mu(x_n) / sum_n w_n``, ``mu <- Exp_mu(u)`` from the
        sample with the largest weight until ``|u| < tol`` for every batch element (an absolute
        tolerance: raise it for float32 data with large Euclidean coordinates).

        Args:
            x: samples ``(..., N, ambient_dim)``.
            weights: non-negative weights ``(..., N)`` (not all zero), default uniform; their
                leading dimensions broadcast against those of ``x`` (e.g. ``(K, N)`` weights of
                K means over shared samples ``(N, ambient_dim)``).
            tol: stopping tolerance on the tangent step; default ``eps ** 0.75`` of the dtype
                (about 2e-12 in float64, 6e-6 in float32).
            max_iter: iteration cap; a ``RuntimeWarning`` is issued if it is reached.
            check: validate inputs.

        Returns:
            Means ``(..., ambient_dim)``.
        """
        if check:
            x = self.check_point(x, "x")
            checks.check_min_dim("x", x, 2, f"(..., N, {self.ambient_dim})")
            if x.shape[-2] == 0:
                raise ValueError("x must hold at least one sample along axis -2, got N = 0")
            if weights is not None:
                weights = checks.check_sample_weights(weights, x)
            if max_iter < 1:
                raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        if weights is None:
            weights = torch.ones(x.shape[:-1], dtype=x.dtype, device=x.device)
        else:
            lead = torch.broadcast_shapes(x.shape[:-2], weights.shape[:-1])
            x = x.expand(*lead, *x.shape[-2:])
            weights = weights.expand(*lead, x.shape[-2])
        w = weights / weights.sum(-1, keepdim=True)
        if tol is None:
            tol = torch.finfo(x.dtype).eps ** 0.75
        start = w.argmax(-1, keepdim=True)[..., None].expand(*x.shape[:-2], 1, x.shape[-1])
        mu = torch.gather(x, -2, start).squeeze(-2)
        for _ in range(max_iter):
            u = (w[..., None] * self._log(x, mu[..., None, :])).sum(-2)
            mu = self._exp(u, mu)
            if bool((torch.linalg.vector_norm(u, dim=-1) < tol).all()):
                break
        else:
            if check and not bool(torch.isfinite(mu).all()):
                raise ValueError(
                    f"the mean of x on {self!r} is undefined in tangent coordinates (NaN): it lies "
                    "where the tangent basis is undefined (the antipode of the origin); choose another origin"
                )
            warnings.warn(
                f"{self!r}.mean did not reach tol={tol:.2e} in max_iter={max_iter} iterations "
                "(samples spread beyond the injectivity radius?)",
                RuntimeWarning,
                stacklevel=2,
            )
        return mu

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dim={self.dim})"
