"""Initial commands from demonstrations that carry joint states (warm starts of the iLQR).

Strongly weighted problems started from zero commands can stall far from the optimum; the
demonstrations' own joint motion, replayed from the trial's start, is usually close to a good
plan. The commands are aligned with the solver's time indexing: command ``u_t`` leads to state
``q_{t+1}``, whose residual is compared with the reference of step ``t``, which was learned
from the demonstrations' samples at step ``t``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.demonstrations import resample_joint_states

SHIFTS = ("fade", "offset")


def demonstration_commands(
    joint_states: Tensor | Sequence[Tensor],
    q0: Tensor,
    dt: float,
    horizon: int | None = None,
    shift: str = "fade",
) -> Tensor:
    """Joint-velocity commands ``(B, M, T, D)`` that replay each of ``M`` demonstrations from
    each of ``B`` initial states.

    Demonstration ``m``'s states ``d_0 .. d_{T-1}`` (resampled to ``T`` equally spaced steps)
    are shifted to start at ``q0``: the plan's states are ``q_{t+1} = d_t + s_t (q0 - d_0)``,
    with ``s_t = 1 - t / (T - 1)`` (``shift="fade"``, the default: the offset fades out, so the
    plan ends at the demonstration's final state, right for an object placed as in that
    demonstration) or ``s_t = 1`` (``"offset"``: the demonstration's motion translated in joint
    space, which also shifts where it ends). Hence ``u_0 = 0`` and ``u_t = (q_{t+1} - q_t) / dt``.
    ``[:, m]`` is one start ``(B, T, D)`` for :func:`~torchgeom.control.ilqr.ilqr`'s ``u_init``.

    Args:
        joint_states: ``(M, T_d, D)`` or a list of ``(T_m, D)`` joint trajectories.
        q0: the trials' initial states ``(B, D)``.
        dt: the solver's integration step (> 0).
        horizon: number of commands ``T``; default the (longest) demonstration's length.
        shift: ``"fade"`` or ``"offset"``.
    """
    q0 = checks.as_float_tensor("q0", q0)
    if q0.dim() != 2:
        raise ValueError(f"q0 must have shape (B, D), got {tuple(q0.shape)}")
    D = q0.shape[-1]
    dt = checks.check_positive("dt", dt)
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 2):
        raise ValueError(f"horizon must be an int >= 2, got {horizon!r}")
    if shift not in SHIFTS:
        raise ValueError(f"shift must be one of {SHIFTS}, got {shift!r}")
    d = resample_joint_states(joint_states, horizon, D).to(q0)  # (M, T, D)
    M, T = d.shape[:2]
    offset = q0[:, None, None, :] - d[None, :, :1]  # (B, M, 1, D)
    s = torch.ones(T, dtype=q0.dtype, device=q0.device)
    if shift == "fade":
        s = 1 - torch.arange(T, dtype=q0.dtype, device=q0.device) / (T - 1)
    return commands_through(d[None] + s[:, None] * offset, q0, dt)  # the states q_1 .. q_T


def commands_through(states: Tensor, q0: Tensor, dt: float) -> Tensor:
    """Single-integrator commands ``(B, M, T, D)`` that take each ``q0 (B, D)`` through the
    states ``(B, M, T, D)`` (``states[:, :, t]`` is the state after command ``t``):
    ``u_t = (q_{t+1} - q_t) / dt`` with ``q_0 = q0``."""
    previous = torch.cat((q0[:, None, None, :].expand(-1, states.shape[1], 1, -1), states[:, :, :-1]), -2)
    return (states - previous) / dt
