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


def cyclic_step(
    H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float, damping: Tensor | None = None
) -> tuple[Tensor, Tensor]:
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
    # Diagonal blocks and right-hand side; every coupling M[t, t-1] of this first level is -R_d.
    A = (dt * dt) * H + (2.0 * Rd)[:, None]
    A[:, -1] -= Rd
    r = -(dt * dt) * g - dt * (Ru - torch.nn.functional.pad(Ru[:, 1:], (0, 0, 0, 1)))
    ok = torch.ones(batch, dtype=torch.bool, device=g.device)
    if horizon == 1:
        first, levels = None, []
    else:
        A, L, r, first, good = _first_level(A, Rd, r)
        ok = ok & good
        levels = []
        while A.shape[1] > 1:
            A, L, r, level, good = _level(A, L, r)
            ok = ok & good
            levels.append(level)
    factor, info = torch.linalg.cholesky_ex(A[:, 0])
    ok = ok & (info == 0)
    x = torch.cholesky_solve(r[:, 0, :, None], factor).transpose(-1, -2)  # (B, 1, D)
    for factor, G in reversed(levels):
        # x_j = A_j^{-1} (r_j - M[j, j-1] x_{j-1} - M[j, j+1] x_{j+1}), x past the end zero
        m = G.shape[1]
        neighbours = torch.cat((x[:, :m], torch.nn.functional.pad(x[:, 1:], (0, 0, 0, m - x.shape[1] + 1))), -1)
        coupled = (G[..., : 2 * dim] @ neighbours[..., None]).squeeze(-1)
        x = _interleave(
            x,
            torch.linalg.solve_triangular(
                factor.transpose(-1, -2), (G[..., -1] - coupled)[..., None], upper=True
            ).squeeze(-1),
        )
    if first is not None:
        factor, X, y = first
        m = X.shape[1]
        right = torch.nn.functional.pad(x[:, 1:], (0, 0, 0, m - x.shape[1] + 1))  # zero past the end
        coupled = (X @ (x[:, :m] + right)[..., None]).squeeze(-1)
        x = _interleave(
            x, torch.linalg.solve_triangular(factor.transpose(-1, -2), (y - coupled)[..., None], upper=True).squeeze(-1)
        )
    du = torch.diff(x, dim=1, prepend=torch.zeros_like(x[:, :1])) / dt
    ok = ok & torch.isfinite(du.sum((1, 2)))
    return torch.where(ok[:, None, None], du, torch.zeros((), dtype=du.dtype, device=du.device)), ok


def _interleave(even: Tensor, odd: Tensor) -> Tensor:
    """``(B, n - m, D)`` and ``(B, m, D)`` -> ``(B, n, D)``, even then odd positions."""
    both = torch.empty(even.shape[0], even.shape[1] + odd.shape[1], even.shape[2], dtype=even.dtype, device=even.device)
    both[:, 0::2], both[:, 1::2] = even, odd
    return both


def _first_level(A: Tensor, Rd: Tensor, r: Tensor):
    """The first elimination, where every coupling is ``-R_d (B, D, D)``: one right-hand side
    ``[-R_d | r_j]`` per odd ``j`` serves both neighbours.

    Returns the reduced ``(A, L, r)``, ``(factor, X = C^{-1} (-R_d), y = C^{-1} r_j)``
    for the back-substitution, and the ``(B,)`` pivot flags.
    """
    n, dim = A.shape[1], A.shape[-1]
    m, kept = n // 2, n - n // 2
    factor, info = torch.linalg.cholesky_ex(A[:, 1::2])
    rhs = torch.cat(((-Rd)[:, None].expand(-1, m, -1, -1), r[:, 1::2, :, None]), -1)
    Xy = torch.linalg.solve_triangular(factor, rhs, upper=False)  # (B, m, D, D + 1)
    X = Xy[..., :dim]
    S = X.transpose(-1, -2) @ Xy  # [R_d A_j^{-1} R_d | R_d A_j^{-1} r_j]
    A_new = A[:, 0::2].clone()
    r_new = r[:, 0::2].clone()
    A_new[:, :m] -= S[..., :dim]  # left neighbour j - 1
    r_new[:, :m] -= S[..., dim]
    A_new[:, 1:] -= S[:, : kept - 1, :, :dim]  # right neighbour j + 1, if any
    r_new[:, 1:] -= S[:, : kept - 1, :, dim]
    L_new = torch.zeros_like(A_new)
    L_new[:, 1:] = -S[:, : kept - 1, :, :dim]  # M'[2k, 2k-2] = -R_d A_{2k-1}^{-1} R_d
    return A_new, L_new, r_new, (factor, X, Xy[..., dim]), (info == 0).all(1)


def _level(A: Tensor, L: Tensor, r: Tensor):
    """One elimination of the odd unknowns of ``A (B, n, D, D)``, couplings ``L[:, t] = M[t, t-1]``
    (``L[:, 0]`` zero) and ``r (B, n, D)``.

    Returns the reduced ``(A, L, r)``, ``(factor, G = C^{-1} [M[j, j-1] | M[j, j+1] | r_j])`` for the
    back-substitution, and the ``(B,)`` pivot flags.
    """
    n, dim = A.shape[1], A.shape[-1]
    m, kept = n // 2, n - n // 2
    factor, info = torch.linalg.cholesky_ex(A[:, 1::2])
    right = L[:, 2::2].transpose(-1, -2)  # M[j, j+1] = L_{j+1}^T
    if right.shape[1] < m:  # n even: the last odd unknown has no right neighbour
        right = torch.nn.functional.pad(right, (0, 0, 0, 0, 0, 1))
    G = torch.linalg.solve_triangular(factor, torch.cat((L[:, 1::2], right, r[:, 1::2, :, None]), -1), upper=False)
    S = G[..., : 2 * dim].transpose(-1, -2) @ G  # (B, m, 2D, 2D + 1)
    left_of, right_of = S[:, :, :dim], S[:, :, dim:]  # rows of the left and right neighbour
    A_new = A[:, 0::2].clone()
    r_new = r[:, 0::2].clone()
    A_new[:, :m] -= left_of[..., :dim]
    r_new[:, :m] -= left_of[..., -1]
    A_new[:, 1:] -= right_of[:, : kept - 1, :, dim : 2 * dim]
    r_new[:, 1:] -= right_of[:, : kept - 1, :, -1]
    L_new = torch.zeros_like(A_new)
    L_new[:, 1:] = -right_of[:, : kept - 1, :, :dim]  # M'[2k, 2k-2] = -M[2k, 2k-1] A^-1 M[2k-1, 2k-2]
    return A_new, L_new, r_new, (factor, G), (info == 0).all(1)
