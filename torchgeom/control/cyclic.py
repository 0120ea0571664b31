"""The Gauss-Newton step of paper eq. 8 by block cyclic reduction: parallel in time.

For the single integrator the linearised problem of :mod:`torchgeom.control.dense` is a
block-tridiagonal system in the state deviations ``x_t = dq_{t+1}`` (``t = 0 .. T-1``,
``dq_0 = 0``): with ``du_t = (x_t - x_{t-1}) / dt`` and the command weight ``R_d`` of the
step (``(1 + lambda) R`` when damped), the model's stationarity, times ``dt^2``, reads

    M_tt = dt^2 H_t + 2 R_d  (t < T - 1),   M_{T-1,T-1} = dt^2 H_{T-1} + R_d,
    M_{t,t-1} = M_{t-1,t} = -R_d,
    M x = -(dt^2 g_t + dt (R u_t - R u_{t+1})),   u_T = 0.

``M`` is symmetric positive definite whenever ``R`` is and every ``H_t`` is PSD. Cyclic
reduction eliminates the odd-indexed unknowns, which leaves a block-tridiagonal system of the
same form in the even ones (a Schur complement, so positive definite again), and repeats:
``ceil(log2 T)`` levels, each a handful of batched operations over all eliminated blocks of
all problems at once, instead of the ``T`` sequential steps of the Riccati recursion. The
back-substitution walks the levels in reverse. It is the Cholesky factorisation of ``M`` in
the odd-even ordering, so it is as stable as the dense Cholesky solve.

Each level's Cholesky factors and triangular solves are single batched LAPACK calls over all
of its blocks (about ``B T`` factors in all, as in the recursion, but in ``log2 T`` calls).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["cyclic_step"]


def cyclic_step(H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float,
                damping: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Gauss-Newton step of eq. 8 by block cyclic reduction of the state system.

    Args:
        H: state Hessians at ``q_1 .. q_T``, ``(B, T, D, D)``, symmetric PSD.
        g: state gradients at ``q_1 .. q_T``, ``(B, T, D)``.
        R: control weight, ``(D, D)``, symmetric positive definite.
        u: current commands ``u_0 .. u_{T-1}``, ``(B, T, D)``.
        dt: time step of the integrator.
        damping: Levenberg-Marquardt factors ``lambda (B,)`` (>= 0): the quadratic term of
            the commands becomes ``(1 + lambda) R``; None for the plain Gauss-Newton step.

    Returns:
        ``(du, ok)``: the step ``(B, T, D)`` (the same as :func:`~torchgeom.control.riccati.riccati_step`'s
        and :func:`~torchgeom.control.dense.dense_step`'s) and a ``(B,)`` bool flag, False where a
        pivot was not positive or the step is not finite; flagged problems get a zero step and
        never affect the others.
    """
    batch, horizon, dim = g.shape
    Rd = R.expand(batch, dim, dim) if damping is None else (1.0 + damping)[:, None, None] * R
    Ru = u @ R.transpose(-1, -2)
    # Diagonal blocks, couplings L[:, t] = M[t, t-1] (L[:, 0] unused: zero) and right-hand side.
    A = (dt * dt) * H + (2.0 * Rd)[:, None]
    A[:, -1] -= Rd
    L = (-Rd)[:, None].expand(batch, horizon, dim, dim).clone()
    L[:, 0] = 0.0
    r = -(dt * dt) * g - dt * (Ru - torch.nn.functional.pad(Ru[:, 1:], (0, 0, 0, 1)))
    ok = torch.ones(batch, dtype=torch.bool, device=g.device)
    levels = []
    n = horizon
    while n > 1:
        m = n // 2  # odd unknowns 1, 3, .. eliminated; n - m even ones kept
        factor, info = torch.linalg.cholesky_ex(A[:, 1::2])
        ok = ok & (info == 0).all(1)
        # Odd j couples to j - 1 through M[j, j-1] = L_j and to j + 1 through M[j, j+1] = L_{j+1}^T.
        right = L[:, 2::2].transpose(-1, -2)
        if right.shape[1] < m:  # n even: the last odd unknown has no right neighbour
            right = torch.nn.functional.pad(right, (0, 0, 0, 0, 0, 1))
        G = torch.linalg.solve_triangular(factor, torch.cat((L[:, 1::2], right, r[:, 1::2, :, None]), -1),
                                          upper=False)  # (B, m, D, 2D + 1)
        S = G.transpose(-1, -2) @ G
        kept = n - m
        left_of, right_of = S[:, :, :dim], S[:, :, dim : 2 * dim]  # rows of the left and right neighbour
        A_new = A[:, 0::2].clone()
        r_new = r[:, 0::2].clone()
        A_new[:, :m] -= left_of[..., :dim]
        r_new[:, :m] -= left_of[..., -1]
        A_new[:, 1:] -= right_of[:, : kept - 1, :, dim : 2 * dim]
        r_new[:, 1:] -= right_of[:, : kept - 1, :, -1]
        L_new = torch.zeros_like(A_new)
        L_new[:, 1:] = -right_of[:, : kept - 1, :, :dim]  # M'[2k, 2k-2] = -M[2k, 2k-1] A^-1 M[2k-1, 2k-2]
        levels.append((factor, G))
        A, L, r, n = A_new, L_new, r_new, kept
    factor, info = torch.linalg.cholesky_ex(A[:, 0])
    ok = ok & (info == 0)
    x = torch.cholesky_solve(r[:, 0, :, None], factor).transpose(-1, -2)  # (B, 1, D)
    for factor, G in reversed(levels):
        m = G.shape[1]
        right = torch.nn.functional.pad(x[:, 1:], (0, 0, 0, m - x.shape[1] + 1))  # x_{j+1}, zero past the end
        coupled = (G[..., :dim] @ x[:, :m, :, None] + G[..., dim : 2 * dim] @ right[..., None]).squeeze(-1)
        odd = torch.linalg.solve_triangular(factor.transpose(-1, -2), (G[..., -1] - coupled)[..., None],
                                            upper=True).squeeze(-1)
        both = torch.empty(batch, x.shape[1] + m, dim, dtype=x.dtype, device=x.device)
        both[:, 0::2], both[:, 1::2] = x, odd
        x = both
    du = torch.diff(x, dim=1, prepend=torch.zeros_like(x[:, :1])) / dt
    ok = ok & torch.isfinite(du.sum((1, 2)))
    return torch.where(ok[:, None, None], du, torch.zeros((), dtype=du.dtype, device=du.device)), ok
