"""Time-varying linear feedback about a plan from the iLQR's Riccati gains.

The gains ``K_t`` of :class:`~torchgeom.control.ilqr.ILQRResult` (and of
:class:`~torchgeom.imitation.Plan`) come from the backward pass of
:func:`~torchgeom.control.riccati.riccati_step`, whose local policy is ``du_t = k_t + K_t dq_t``
with ``dq_t`` the deviation of the state ``q_t`` that ``u_t`` acts on. About a converged plan
``(q*, u*)`` (``k_t = 0``) the policy is therefore

    u_t = u*_t + K_t (q_t - q*_t),     q*_0 = the plan's start, q*_t = plan.states[t - 1],

``K_t`` multiplying the measured state minus the planned one (not ``q* - q``): the gains are
negative semi-definite in effect, a deviation along a stiff direction is pushed back, one along a
direction the cost does not care about is left alone (the minimal intervention principle).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchgeom import checks

__all__ = ["FeedbackPolicy"]


class FeedbackPolicy:
    """``u_t = u*_t + K_t (q_t - q*_t)`` for ``B`` plans of ``T`` steps of ``D`` joints.

    Args:
        start: ``(B, D)`` the planned state ``q*_0``.
        states: ``(B, T, D)`` the planned states ``q*_1 .. q*_T``.
        commands: ``(B, T, D)`` the planned commands ``u*_0 .. u*_{T-1}``.
        gains: ``(B, T, D, D)`` the gains ``K_0 .. K_{T-1}``.
        dt: seconds per step of the single integrator ``q_{t+1} = q_t + dt u_t``.
    """

    def __init__(self, start: Tensor, states: Tensor, commands: Tensor, gains: Tensor, dt: float) -> None:
        start, states, commands, gains = (
            checks.as_float_tensor(n, x).detach()
            for n, x in (("start", start), ("states", states), ("commands", commands), ("gains", gains))
        )
        if start.dim() != 2:
            raise ValueError(f"start must have shape (B, D), got {tuple(start.shape)}")
        B, D = start.shape
        if states.dim() != 3 or states.shape[0] != B or states.shape[2] != D:
            raise ValueError(f"states must have shape (B, T, D) = ({B}, T, {D}), got {tuple(states.shape)}")
        T = states.shape[1]
        for name, x, shape in (("commands", commands, (B, T, D)), ("gains", gains, (B, T, D, D))):
            if tuple(x.shape) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {tuple(x.shape)}")
        for name, x in (("start", start), ("states", states), ("commands", commands), ("gains", gains)):
            checks.check_finite(name, x)
        self.start, self.states, self.commands, self.gains = start, states, commands, gains.to(start)
        self.dt = checks.check_positive("dt", dt)

    @classmethod
    def from_plan(cls, plan: Any) -> FeedbackPolicy:
        """The policy about a :class:`~torchgeom.imitation.Plan` (planned with gains)."""
        if plan.gains is None:
            raise ValueError("plan has no gains: plan with SolverOptions(gains=True)")
        return cls(plan.start, plan.states, plan.commands, plan.gains, plan.dt)

    def __len__(self) -> int:
        return int(self.start.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.states.shape[1])

    def _step(self, step: int) -> int:
        return checks.check_int("step", step, 0, self.horizon - 1, "T - 1")

    def planned_state(self, step: int) -> Tensor:
        """``q*_step (B, D)``, the planned state that command ``step`` acts on."""
        step = self._step(step)
        return self.start if step == 0 else self.states[:, step - 1]

    def command(self, step: int, q: Tensor) -> Tensor:
        """``u_step (B, D)`` at measured states ``q (B, D)``."""
        q = self._state("q", q)
        step = self._step(step)
        error = q - self.planned_state(step)
        return self.commands[:, step] + (self.gains[:, step] @ error.unsqueeze(-1)).squeeze(-1)

    def target(self, step: int, q: Tensor) -> Tensor:
        """The next state ``q + dt u_step (B, D)`` of the single integrator: the joint target
        of a position-controlled arm for the end of step ``step``."""
        q = self._state("q", q)
        return q + self.dt * self.command(step, q)

    def _state(self, name: str, q: Any) -> Tensor:
        q = torch.as_tensor(q, dtype=self.start.dtype, device=self.start.device)
        if q.shape != self.start.shape:
            raise ValueError(f"{name} must have shape (B, D) = {tuple(self.start.shape)}, got {tuple(q.shape)}")
        checks.check_finite(name, q)
        return q
