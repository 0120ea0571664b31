"""The Gauss-Newton step of paper eq. 8 as one dense ``(DT x DT)`` solve per problem.

The linearised problem is written in terms of the states, which is what both step
solvers share (see :func:`torchgeom.control.riccati.riccati_step`)::

    minimise over du   sum_t  1/2 dq_t^T H_t dq_t + g_t^T dq_t
                     + sum_t  1/2 (u_t + du_t)^T R (u_t + du_t),
    subject to         dq = S_u du,

with ``H_t = J_t^T Q_t J_t`` and ``g_t = J_t^T Q_t f_t`` (plus any joint-limit terms)
at the states ``q_1 .. q_T``. Its minimiser is eq. 8 of the paper,
``du = (S_u^T J^T Q J S_u + R)^{-1} (-S_u^T J^T Q f - R u)``.

For the single integrator ``q_{t+1} = q_t + dt u_t`` the matrix ``S_u`` is block
lower-triangular with ``dt I`` blocks, so ``dq_t = dt sum_{s <= t} du_s`` and

* ``(S_u^T H S_u)_{ij} = dt^2 sum_{k >= max(i, j)} H_k`` (a reverse cumulative sum),
* ``(S_u^T g)_i = dt sum_{k >= i} g_k``.

The system is assembled from these sums without forming ``S_u`` and solved with a
batched Cholesky factorisation (``cholesky_ex``: a problem whose matrix is not
positive definite is flagged, not raised; batched ``torch.linalg.solve`` on matrices of a
few hundred rows printed oneMKL errors and hung with torch 2.13 on 2 CPU threads, see
docs/conventions.md, "Numerics").
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["dense_system", "dense_step"]


def _reverse_cumsum(x: Tensor, dim: int) -> Tensor:
    """``y_i = sum_{k >= i} x_k`` along ``dim``."""
    return x.flip(dim).cumsum(dim).flip(dim)


def dense_system(
    H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float, damping: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Assemble the normal equations of eq. 8 for B problems.

    Args:
        H: state Hessians ``J_t^T Q_t J_t``, ``(B, T, D, D)``, symmetric.
        g: state gradients ``J_t^T Q_t f_t``, ``(B, T, D)``.
        R: control weight, ``(D, D)``, symmetric positive definite.
        u: current commands ``u_0 .. u_{T-1}``, ``(B, T, D)``.
        dt: time step of the integrator.
        damping: Levenberg-Marquardt factors ``lambda (B,)``: ``I_T (x) R`` in ``A`` becomes
            ``(1 + lambda) I_T (x) R``; None for the plain Gauss-Newton system.

    Returns:
        ``(A, b)``: ``A = S_u^T H S_u + I_T (x) R``, ``(B, T*D, T*D)``, and
        ``b = -S_u^T g - R u`` flattened time-major, ``(B, T*D)``.
    """
    batch, horizon, dim = g.shape
    tail = _reverse_cumsum(H, dim=1)  # (B, T, D, D): sum_{k >= i} H_k
    steps = torch.arange(horizon, device=H.device)
    latest = torch.maximum(steps[:, None], steps[None, :])  # (T, T): max(i, j)
    blocks = (dt * dt) * tail[:, latest]  # (B, T, T, D, D)
    blocks[:, steps, steps] += R if damping is None else (1.0 + damping)[:, None, None, None] * R
    A = blocks.permute(0, 1, 3, 2, 4).reshape(batch, horizon * dim, horizon * dim)
    b = -dt * _reverse_cumsum(g, dim=1) - u @ R.transpose(-1, -2)
    return A, b.reshape(batch, horizon * dim)


def dense_step(
    H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float, damping: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Gauss-Newton step of eq. 8 by a batched dense Cholesky solve.

    Args: as :func:`dense_system`.

    Returns:
        ``(du, ok)``: the step ``(B, T, D)`` and a ``(B,)`` bool flag, False where the
        system matrix is not (numerically) positive definite or the step is not
        finite. Steps of flagged problems are zero; they never affect the others.
    """
    batch, horizon, dim = g.shape
    A, b = dense_system(H, g, R, u, dt, damping)
    L, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    eye = torch.eye(horizon * dim, dtype=A.dtype, device=A.device)
    L = torch.where(ok[:, None, None], L, eye)
    b = torch.where(ok[:, None], b, torch.zeros_like(b))
    du = torch.cholesky_solve(b.unsqueeze(-1), L).squeeze(-1).reshape(batch, horizon, dim)
    ok = ok & torch.isfinite(du).flatten(1).all(dim=1)
    return torch.where(ok[:, None, None], du, torch.zeros_like(du)), ok
