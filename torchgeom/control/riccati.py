"""The Gauss-Newton step of paper eq. 8 by a Riccati (LQR) recursion in ``O(T D^3)``.

The linearised problem of :mod:`torchgeom.control.dense` is an LQR problem in the
state deviation ``dq_t`` (dimension D) and the command change ``du_t`` (dimension D)::

    dq_0 = 0,   dq_{t+1} = A dq_t + B du_t   with A = I, B = dt I,
    stage cost  1/2 dq_t^T H_t dq_t + g_t^T dq_t               (t = 1 .. T)
              + 1/2 du_t^T R du_t + (R u_t)^T du_t              (t = 0 .. T-1).

Its backward pass gives affine policies ``du_t = k_t + K_t dq_t``; the forward pass
from ``dq_0 = 0`` gives the same step as the dense solve of eq. 8 (the quadratic has
one minimiser), and ``K_t`` are the feedback gains of the local controller.

With A = I and B = dt I the recursion needs one Cholesky factor ``L L^T = Quu``, one
triangular solve and one multiply-add per step: with ``[W | w] = L^{-1} [dt P | Qu]``,

    P <- P - W^T W (+ H_{t-1}),   p <- p - W^T w (+ g_{t-1}),   [K | k] = -L^{-T} [W | w],

so P stays symmetric by construction, and the gains of all steps come from one batched
triangular solve after the backward pass.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["riccati_step"]


def riccati_step(
    H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float, damping: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """Gauss-Newton step of eq. 8 by a batched LQR backward/forward pass.

    Args:
        H: state Hessians at ``q_1 .. q_T``, ``(B, T, D, D)``, symmetric PSD.
        g: state gradients at ``q_1 .. q_T``, ``(B, T, D)``.
        R: control weight, ``(D, D)``, symmetric positive definite.
        u: current commands ``u_0 .. u_{T-1}``, ``(B, T, D)``.
        dt: time step of the integrator.
        damping: Levenberg-Marquardt factors ``lambda (B,)`` (>= 0): the quadratic term of
            the commands becomes ``(1 + lambda) R`` (the linear term stays ``R u``);
            None for the plain Gauss-Newton step.

    Returns:
        ``(du, K, ok)``: the step ``(B, T, D)``; the feedback gains ``(B, T, D, D)``
        with ``du_t = k_t + K_t dq_t``, ``dq_t`` the deviation of ``q_t`` (the state
        that ``u_t`` acts on); a ``(B,)`` bool flag, False where a ``Quu`` block
        was not positive definite or the result is not finite. Flagged problems get
        a zero step and zero gains and never affect the others.
    """
    batch, horizon, dim = g.shape
    like = dict(dtype=H.dtype, device=H.device)
    Rq = R.expand(batch, dim, dim) if damping is None else (1.0 + damping)[:, None, None] * R
    # The value function is carried as [P | p] (B, D, D + 1), the stage costs as [H | g] and the
    # control terms as [0 | R u_t]: then the right-hand side [dt P | R u_t + dt p] is one add and
    # the update of P and p one multiply-add per step.
    stage = torch.cat((H, g.unsqueeze(-1)), -1)  # (B, T, D, D + 1)
    control = torch.nn.functional.pad((u @ R.transpose(-1, -2)).unsqueeze(-1), (dim, 0))  # (B, T, D, D + 1)
    factors, solved, infos = [], [], []  # L, [W | w] and the Cholesky flags of steps T-1 .. 0
    Pp = stage[:, -1]  # value function of the last state q_T
    # A failed factor only spoils its own problem (every operation is per problem); the flags
    # zero it at the end.
    for t in range(horizon - 1, -1, -1):
        L, info = torch.linalg.cholesky_ex(torch.add(Rq, Pp[..., :dim], alpha=dt * dt))
        Ww = torch.linalg.solve_triangular(L, torch.add(control[:, t], Pp, alpha=dt), upper=False)
        factors.append(L)
        solved.append(Ww)
        infos.append(info)
        if t > 0:  # add the stage cost of q_t (array index t - 1)
            Pp = torch.baddbmm(Pp + stage[:, t - 1], Ww[..., :dim].transpose(-1, -2), Ww, alpha=-1.0)
    L = torch.stack(factors[::-1], 1)  # (B, T, D, D)
    Kk = -torch.linalg.solve_triangular(L.transpose(-1, -2), torch.stack(solved[::-1], 1), upper=True)
    K, k = Kk[..., :dim], Kk[..., dim]  # (B, T, D, D), (B, T, D)
    # Forward pass dq_{t+1} = (I + dt K_t) dq_t + dt k_t, one multiply-add per step; the steps
    # du_t = k_t + K_t dq_t then in one batched product.
    closed = torch.add(torch.eye(dim, **like), K, alpha=dt)
    drift = (dt * k).unsqueeze(-1)
    states = [torch.zeros_like(drift[:, 0])]
    for t in range(horizon - 1):
        states.append(torch.baddbmm(drift[:, t], closed[:, t], states[-1]))
    du = torch.baddbmm(
        k.reshape(-1, dim, 1), K.reshape(-1, dim, dim), torch.stack(states, 1).reshape(-1, dim, 1)
    ).reshape(batch, horizon, dim)
    # Sums are finite exactly when every entry is (no overflow at these sizes).
    ok = (torch.stack(infos) == 0).all(0) & torch.isfinite(du.sum((1, 2))) & torch.isfinite(Kk.sum((1, 2, 3)))
    zero = torch.zeros((), **like)
    return torch.where(ok[:, None, None], du, zero), torch.where(ok[:, None, None, None], K, zero), ok
