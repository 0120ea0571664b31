"""Phases of a skill: a Gaussian mixture over ``[t, position]`` fitted by EM (paper, sec. IV-C).

The marginal of each component over time gives the temporal weights ``h[k, t]`` (normalised
over components), which weight the per-phase manifold Gaussians of a skill.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchgeom import checks

#: Default ridge added to every component covariance (units of ``[t, position]`` squared;
#: time is normalised to ``[0, 1]``).
DEFAULT_PHASE_REG = 1e-5


@dataclass
class PhaseModel:
    """A full-covariance Gaussian mixture over ``[t, position]``, ``t`` normalised to ``[0, 1]``.

    Attributes:
        priors: mixing weights ``(K,)``.
        means: component means ``(K, 1 + p)``; column 0 is time.
        covs: component covariances ``(K, 1 + p, 1 + p)``.
        log_likelihood: mean log-likelihood per sample after each EM iteration.
        n_samples: number of samples the mixture was fitted to.
    """

    priors: Tensor
    means: Tensor
    covs: Tensor
    log_likelihood: list[float] = field(default_factory=list)
    n_samples: int = 0

    @property
    def n_phases(self) -> int:
        return self.priors.shape[0]

    @classmethod
    def fit(
        cls,
        positions: Tensor,
        n_phases: int,
        reg: float = DEFAULT_PHASE_REG,
        max_iter: int = 500,
        tol: float = 1e-7,
    ) -> PhaseModel:
        """Fit by EM from a deterministic start: equal time splits.

        Args:
            positions: demonstrations ``(M, T, p)`` sampled at ``T`` equally spaced times
                (time ``t`` of step ``i`` is ``i / (T - 1)``).
            n_phases: number of components ``K`` (``1 <= K <= T``).
            reg: ridge added to every covariance.
            max_iter: EM iteration cap.
            tol: stop when the mean log-likelihood improves by less than this.
        """
        positions = checks.as_float_tensor("positions", positions)
        if positions.dim() != 3:
            raise ValueError(f"positions must have shape (M, T, p), got {tuple(positions.shape)}")
        checks.check_finite("positions", positions)
        checks.check_linalg_dtype("positions", positions)
        M, T, _ = positions.shape
        if T < 2:
            raise ValueError(f"positions must have at least 2 time steps, got T = {T}")
        n_phases = checks.check_int("n_phases", n_phases, 1, T, "T")
        reg = checks.check_nonnegative("reg", reg)
        x = _with_time(positions).reshape(M * T, -1)  # (N, 1 + p)
        step = torch.arange(T, device=x.device).repeat(M)
        resp = torch.nn.functional.one_hot((step * n_phases) // T, n_phases).to(x)  # equal time splits
        model = cls(*_m_step(x, resp, reg), n_samples=M * T)
        for _ in range(max_iter):
            log_joint = model._log_joint(x)
            ll = torch.logsumexp(log_joint, -1).mean().item()
            converged = bool(model.log_likelihood) and ll - model.log_likelihood[-1] < tol
            model.log_likelihood.append(ll)
            if converged:
                break
            model.priors, model.means, model.covs = _m_step(x, torch.softmax(log_joint, -1), reg)
        else:
            warnings.warn(
                f"PhaseModel.fit: EM did not converge in max_iter={max_iter} iterations", RuntimeWarning, stacklevel=2
            )
        return model

    def _log_joint(self, x: Tensor) -> Tensor:
        """``log pi_k + log N(x | mu_k, Sigma_k)`` for samples ``(N, D)``, ``(N, K)``."""
        return torch.log(self.priors) + _log_normal(x[:, None, :], self.means, self.covs)

    def temporal_weights(self, n_steps: int) -> Tensor:
        """``h[k, t]``, ``(K, n_steps)``: the components' time marginals at ``t = i / (n_steps - 1)``,
        normalised over ``k``."""
        t = torch.linspace(0, 1, n_steps, dtype=self.means.dtype, device=self.means.device)
        log_h = torch.log(self.priors) + _log_normal(t[:, None, None], self.means[:, :1], self.covs[:, :1, :1])
        return torch.softmax(log_h, -1).T

    def phase_of_step(self, n_steps: int) -> Tensor:
        """The phase with the largest temporal weight at each step, ``(n_steps,)`` long."""
        return self.temporal_weights(n_steps).argmax(0)

    def bic(self) -> float:
        """Bayesian information criterion ``-2 log L + n_params log N`` (lower is better)."""
        K, D = self.means.shape
        n_params = (K - 1) + K * D + K * D * (D + 1) // 2
        return -2 * self.log_likelihood[-1] * self.n_samples + n_params * math.log(self.n_samples)


def suggest_n_phases(positions: Tensor, candidates: range = range(1, 7), **fit_kwargs) -> tuple[int, dict[int, float]]:
    """The number of phases with the lowest BIC among ``candidates``, and every BIC."""
    T = checks.as_float_tensor("positions", positions).shape[-2]
    bics = {k: PhaseModel.fit(positions, k, **fit_kwargs).bic() for k in candidates if k <= T}
    if not bics:
        raise ValueError(f"candidates must contain a number of phases <= T = {T}, got {list(candidates)}")
    return min(bics, key=bics.get), bics


def _with_time(positions: Tensor) -> Tensor:
    M, T, _ = positions.shape
    t = torch.linspace(0, 1, T, dtype=positions.dtype, device=positions.device)
    return torch.cat((t.expand(M, T)[..., None], positions), -1)


def _m_step(x: Tensor, resp: Tensor, reg: float) -> tuple[Tensor, Tensor, Tensor]:
    """Weighted priors ``(K,)``, means ``(K, D)`` and covariances ``(K, D, D)``."""
    nk = resp.sum(0).clamp_min(torch.finfo(x.dtype).tiny)
    means = resp.T @ x / nk[:, None]
    diff = x[None] - means[:, None]  # (K, N, D)
    covs = torch.einsum("nk,kni,knj->kij", resp, diff, diff) / nk[:, None, None]
    covs = covs + reg * torch.eye(x.shape[-1], dtype=x.dtype, device=x.device)
    return nk / nk.sum(), means, covs


def _log_normal(x: Tensor, mean: Tensor, cov: Tensor) -> Tensor:
    """Log density of ``N(mean, cov)`` at ``x``, broadcasting ``(..., D)`` against ``(K, D)``."""
    L = torch.linalg.cholesky(cov)
    diff = (x - mean)[..., None]
    z = torch.linalg.solve_triangular(L.expand(*diff.shape[:-2], *L.shape[-2:]), diff, upper=False).squeeze(-1)
    logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * ((z**2).sum(-1) + logdet + x.shape[-1] * math.log(2 * math.pi))
