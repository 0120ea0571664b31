"""Gaussians on Riemannian manifolds (paper, eq. 3-5): a mean on the manifold and a
covariance in the tangent space of the mean."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from torchgeom import checks
from torchgeom.manifolds import Manifold

#: Default ridge added to fitted covariances, ``reg * I`` (units of the tangent coordinates squared).
DEFAULT_REG = 1e-6


def spd_inverse(cov: Tensor) -> Tensor:
    """Inverses ``(..., d, d)`` of symmetric positive-definite matrices, via Cholesky."""
    return torch.cholesky_inverse(torch.linalg.cholesky(cov))


class ManifoldGaussian(nn.Module):
    """``N_M(x | mu, Sigma)`` with density ``((2 pi)^d |Sigma|)^(-1/2) exp(-1/2 Log_mu(x)^T Sigma^-1 Log_mu(x))``.

    Batched: a batch of Gaussians holds ``mean (..., ambient_dim)`` and ``cov (..., dim, dim)``
    as buffers (so ``.to()`` and ``state_dict`` carry them).

    Args:
        manifold: the manifold of the points.
        mean: means ``(..., ambient_dim)``, on the manifold.
        cov: symmetric positive-definite covariances ``(..., dim, dim)`` in the tangent
            basis at ``mean`` (see docs/conventions.md, "Tangent bases").
    """

    mean: Tensor
    cov: Tensor

    def __init__(self, manifold: Manifold, mean: Tensor, cov: Tensor):
        super().__init__()
        mean = manifold.check_point(mean, "mean")
        cov = checks.as_float_tensor("cov", cov)
        checks.check_linalg_dtype("cov", cov)
        d = manifold.dim
        if cov.dim() < 2 or cov.shape[-2:] != (d, d):
            raise ValueError(f"cov must have shape (..., {d}, {d}) for {manifold!r}, got {tuple(cov.shape)}")
        checks.check_finite("cov", cov)
        checks.check_same_dtype(("mean", "cov"), (mean, cov))
        checks.check_broadcast(("mean", "cov"), (mean.shape[:-1], cov.shape[:-2]))
        asymmetry = (cov - cov.transpose(-1, -2)).abs()
        if bool((asymmetry > checks.symmetry_tolerance(cov)).any()):
            raise ValueError(f"cov must be symmetric, got max |cov - cov^T| = {asymmetry.max().item():.3g}")
        if bool((torch.linalg.cholesky_ex(cov).info != 0).any()):
            raise ValueError("cov must be positive definite (Cholesky failed); add a regularisation term")
        self.manifold = manifold
        self.register_buffer("mean", mean)
        self.register_buffer("cov", cov)

    @classmethod
    def fit(
        cls,
        manifold: Manifold,
        x: Tensor,
        weights: Tensor | None = None,
        reg: float | Tensor = DEFAULT_REG,
        tol: float | None = None,
        max_iter: int = 100,
        mean: Tensor | None = None,
    ) -> ManifoldGaussian:
        """Maximum-likelihood style fit: weighted Fréchet mean (eq. 5) and tangent covariance.

        ``Sigma = sum_n w_n Log_mu(x_n) Log_mu(x_n)^T / sum_n w_n + reg * I`` (or ``+ reg`` for a matrix).

        Args:
            manifold: the manifold of the samples.
            x: samples ``(..., N, ambient_dim)``.
            weights: non-negative sample weights ``(..., N)``, default uniform; leading
                dimensions broadcast against ``x``'s (K weightings of shared samples fit K Gaussians).
                The last axis must hold all ``N`` weights: a column ``(N, 1)`` raises ``ValueError``.
            reg: ridge ``>= 0`` added to the covariance diagonal, or symmetric positive
                semi-definite matrices ``(..., dim, dim)`` added to the covariances (broadcast
                against the batch; e.g. a floor stated per coordinate).
            tol, max_iter: passed to :meth:`Manifold.mean`.
            mean: the samples' weighted Fréchet mean ``(..., ambient_dim)`` when the caller has
                it already (e.g. to state a regularisation at it); computed otherwise.
        """
        x = manifold.check_point(x, "x")
        checks.check_linalg_dtype("x", x)
        checks.check_min_dim("x", x, 2, f"(..., N, {manifold.ambient_dim})")
        reg = _check_reg(reg, manifold.dim, x)
        if weights is not None:
            weights = checks.check_sample_weights(weights, x)
        if mean is None:
            mean = manifold.mean(x, weights, tol=tol, max_iter=max_iter)
        else:
            mean = manifold.check_point(mean, "mean")
        r = manifold.log(x, mean[..., None, :], check=False)  # (..., N, dim)
        w = torch.ones(x.shape[:-1], dtype=x.dtype, device=x.device) if weights is None else weights
        w = w / w.sum(-1, keepdim=True)
        cov = torch.einsum("...n,...ni,...nj->...ij", w, r, r)
        cov = 0.5 * (cov + cov.transpose(-1, -2))  # the einsum's rounding is not symmetric in float32
        return cls(manifold, mean, cov + reg)

    @property
    def precision(self) -> Tensor:
        """``Sigma^-1`` ``(..., dim, dim)``, via Cholesky."""
        return spd_inverse(self.cov)

    def logdet(self) -> Tensor:
        """``log |Sigma|`` ``(...)``, via Cholesky (precise where ``det`` under/overflows)."""
        L = torch.linalg.cholesky(self.cov)
        return 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)

    def log_prob(self, x: Tensor) -> Tensor:
        """Log density of eq. 3 at points ``x (..., ambient_dim)`` broadcast against the batch, ``(...)``."""
        x = self.manifold.check_point(x, "x")
        r = self.manifold.log(x, self.mean, check=False)
        L = torch.linalg.cholesky(self.cov)
        z = torch.linalg.solve_triangular(L.expand(*r.shape[:-1], *L.shape[-2:]), r[..., None], upper=False)
        maha = (z.squeeze(-1) ** 2).sum(-1)
        return -0.5 * (self.manifold.dim * math.log(2 * math.pi) + self.logdet() + maha)

    def extra_repr(self) -> str:
        return f"{self.manifold!r}, batch_shape={tuple(self.mean.shape[:-1])}"


def _check_reg(reg: float | Tensor, dim: int, x: Tensor) -> Tensor:
    """``reg`` as a ``(..., dim, dim)`` matrix in ``x``'s dtype and device (a scalar: ``reg * I``)."""
    if isinstance(reg, Tensor) and reg.dim() > 0:
        if reg.dim() < 2 or reg.shape[-2:] != (dim, dim):
            raise ValueError(f"reg must be a number or a (..., {dim}, {dim}) matrix, got shape {tuple(reg.shape)}")
        reg = reg.to(x)
        checks.check_finite("reg", reg)
        scale = reg.abs().amax().clamp_min(torch.finfo(x.dtype).tiny)
        asymmetric = (reg - reg.transpose(-1, -2)).abs().amax() > 1e-6 * scale
        if asymmetric or bool((torch.linalg.eigvalsh(reg) < -1e-9 * scale).any()):
            raise ValueError("reg must be symmetric positive semi-definite")
        return reg
    reg = checks.check_nonnegative("reg", reg)
    return reg * torch.eye(dim, dtype=x.dtype, device=x.device)
