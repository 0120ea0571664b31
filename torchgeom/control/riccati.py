"""The Gauss-Newton step of paper eq. 8 by a Riccati (LQR) recursion in ``O(T D^3)``.

The linearised problem of :mod:`torchgeom.control.dense` is an LQR problem in the
state deviation ``dq_t`` (dimension D) and the command change ``du_t`` (dimension D)::

    dq_0 = 0,   dq_{t+1} = A dq_t + B du_t   with A = I, B = dt I,
    stage cost  1/2 dq_t^T H_t dq_t + g_t^T dq_t               (t = 1 .. T)
              + 1/2 du_t^T R du_t + (R u_t)^T du_t              (t = 0 .. T-1).

Its backward pass gives affine policies ``du_t = k_t + K_t dq_t``; the forward pass
from ``dq_0 = 0`` gives the same step as the dense solve of eq. 8 (the quadratic has
one minimiser), and ``K_t`` are the feedback gains of the local controller.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["riccati_step"]


def riccati_step(H: Tensor, g: Tensor, R: Tensor, u: Tensor, dt: float) -> tuple[Tensor, Tensor, Tensor]:
    """Gauss-Newton step of eq. 8 by a batched LQR backward/forward pass.

    Args:
        H: state Hessians at ``q_1 .. q_T``, ``(B, T, D, D)``, symmetric PSD.
        g: state gradients at ``q_1 .. q_T``, ``(B, T, D)``.
        R: control weight, ``(D, D)``, symmetric positive definite.
        u: current commands ``u_0 .. u_{T-1}``, ``(B, T, D)``.
        dt: time step of the integrator.

    Returns:
        ``(du, K, ok)``: the step ``(B, T, D)``; the feedback gains ``(B, T, D, D)``
        with ``du_t = k_t + K_t dq_t``, ``dq_t`` the deviation of ``q_t`` (the state
        that ``u_t`` acts on); a ``(B,)`` bool flag, False where a ``Quu`` block
        was not positive definite or the result is not finite. Flagged problems get
        a zero step and zero gains and never affect the others.
    """
    batch, horizon, dim = g.shape
    eye = torch.eye(dim, dtype=H.dtype, device=H.device)
    ok = torch.ones(batch, dtype=torch.bool, device=H.device)
    Ru = u @ R.transpose(-1, -2)  # (B, T, D): linear control term R u_t
    k = torch.empty_like(u)
    K = torch.empty(batch, horizon, dim, dim, dtype=H.dtype, device=H.device)
    P = H[:, -1]  # value function of the last state q_T
    p = g[:, -1]
    for t in range(horizon - 1, -1, -1):
        Qux = dt * P  # (B, D, D); Qxx = P, Qx = p (A = I)
        Quu = R + (dt * dt) * P
        Qu = Ru[:, t] + dt * p
        L, info = torch.linalg.cholesky_ex(Quu)
        good = info == 0
        ok = ok & good
        L = torch.where(good[:, None, None], L, eye)
        K_t = -torch.cholesky_solve(Qux, L)
        k_t = -torch.cholesky_solve(Qu.unsqueeze(-1), L).squeeze(-1)
        K[:, t] = K_t
        k[:, t] = k_t
        # V_t(dq) = min_du Q_t(dq, du): P = Qxx - Qux^T Quu^-1 Qux, p = Qx - Qux^T Quu^-1 Qu.
        P = P + Qux.transpose(-1, -2) @ K_t
        P = 0.5 * (P + P.transpose(-1, -2))
        p = p + (Qux.transpose(-1, -2) @ k_t.unsqueeze(-1)).squeeze(-1)
        if t > 0:  # add the stage cost of q_t (array index t - 1)
            P = P + H[:, t - 1]
            p = p + g[:, t - 1]
    du = torch.empty_like(u)
    dq = torch.zeros_like(u[:, 0])
    for t in range(horizon):
        du[:, t] = k[:, t] + (K[:, t] @ dq.unsqueeze(-1)).squeeze(-1)
        dq = dq + dt * du[:, t]
    ok = ok & torch.isfinite(du).flatten(1).all(dim=1) & torch.isfinite(K).flatten(1).all(dim=1)
    zero = torch.zeros((), dtype=H.dtype, device=H.device)
    du = torch.where(ok[:, None, None], du, zero)
    K = torch.where(ok[:, None, None, None], K, zero)
    return du, K, ok
