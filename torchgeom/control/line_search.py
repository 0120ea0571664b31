"""Batched backtracking line search with several step sizes per round (for :mod:`~torchgeom.control.ilqr`).

Each problem still searching tries the step sizes ``factor^j`` in decreasing order and
accepts the first that satisfies the Armijo test ``c(u + a du) <= c(u) - armijo a pred``,
exactly as a one-by-one backtracking search does. The full step comes first and alone (a
Gauss-Newton step is accepted most of the time); after it, ``candidates`` consecutive step
sizes are evaluated at once, as one batch of ``candidates x searching`` problems (batched
kinematics cost little per configuration, each call costs its overhead).
A cost increase is never accepted: a problem that finds no step keeps its commands.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["backtracking"]

Evaluate = Callable[[Tensor, Tensor | None], tuple[Tensor, Tensor]]


def backtracking(
    evaluate: Evaluate,
    u: Tensor,
    q: Tensor,
    du: Tensor,
    cost: Tensor,
    pred: Tensor,
    pending: Tensor,
    *,
    factor: float,
    max_steps: int,
    armijo: float,
    candidates: int,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Search along ``du`` for each problem where ``pending``.

    Args:
        evaluate: ``(u (M, T, D), index (M,) or None) -> (q (M, T, D), cost (M,))``: states
            and true cost of problem ``index[m]`` under commands ``u[m]`` (``index`` None:
            all B problems in order). ``candidates > 1`` needs it to accept any index.
        u, q, du: current commands, their states and the step, ``(B, T, D)``.
        cost: current costs ``(B,)``.
        pred: decrease of the cost that the model predicts for the full step, ``(B,)``.
        pending: ``(B,)`` bool, the problems to search for.
        factor, max_steps, armijo: step sizes ``factor^j`` for ``j < max_steps``, and the
            sufficient-decrease constant.
        candidates: step sizes evaluated per round after the first (the full step alone).

    Returns:
        ``(u, q, cost, alpha, pending)``: the accepted commands, states and costs (the
        current ones where nothing was accepted), the accepted step sizes ``(B,)`` and
        the problems that found no step.
    """
    B = u.shape[0]
    like = dict(dtype=u.dtype, device=u.device)
    new_u, new_q, new_cost = u.clone(), q.clone(), cost.clone()
    alpha = torch.ones(B, **like)
    pending = pending.clone()
    j = 0
    while j < max_steps and bool(pending.any()):
        k = 1 if j == 0 else min(candidates, max_steps - j)
        steps = factor ** torch.arange(j, j + k, **like)  # (k,)
        j += k
        if k == 1 and bool(pending.all()):  # one full batch: no indexing
            trial_u = u + steps * du
            trial_q, trial_cost = evaluate(trial_u, None)
            good = torch.isfinite(trial_cost) & (trial_cost <= cost - armijo * steps * pred)
            new_u = torch.where(good[:, None, None], trial_u, new_u)
            new_q = torch.where(good[:, None, None], trial_q, new_q)
            new_cost = torch.where(good, trial_cost, new_cost)
            alpha = torch.where(good, steps, alpha)
            pending = pending & ~good
            continue
        index = torch.nonzero(pending).flatten()  # (P,)
        P = index.numel()
        a = steps[:, None].expand(k, P)
        trial_u = u[index] + a[..., None, None] * du[index]  # (k, P, T, D), the same sums as one by one
        trial_q, trial_cost = evaluate(trial_u.reshape(k * P, *u.shape[1:]), index.repeat(k))
        trial_cost = trial_cost.reshape(k, P)
        good = torch.isfinite(trial_cost) & (trial_cost <= cost[index] - armijo * a * pred[index])
        found = good.any(0)
        first = torch.argmax(good.to(torch.int8), 0)  # the largest accepted step size
        rows = first * P + torch.arange(P, device=u.device)
        take = index[found]
        rows = rows[found]
        new_u[take] = trial_u.reshape(k * P, *u.shape[1:])[rows]
        new_q[take] = trial_q[rows]
        new_cost[take] = trial_cost.reshape(-1)[rows]
        alpha[take] = steps[first[found]]
        pending[take] = False
    return new_u, new_q, new_cost, alpha, pending
