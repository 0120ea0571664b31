"""Demonstrations as they enter a skill: validation and resampling to a common length.

A demonstration is an end-effector trajectory in the object frame: positions ``(T, 3)`` with
rotation matrices ``(T, 3, 3)``, or planar positions ``(T, 2)`` with heading angles ``(T,)``.

Resampling puts ``n`` steps at equally spaced times from a demonstration's first sample to its
last. Without time stamps, or with stamps that are uniform (within :data:`UNIFORM_RTOL`), the
samples are taken as equally spaced and the resampling runs over their indices; uneven stamps
(a real robot's log: dropped samples, a change of rate) are followed instead. Rotations are
interpolated as quaternions of continuous sign, angles after unwrapping, so neither a
quaternion's sign flip nor an angle's wrap at +-pi is taken for a motion.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.rotations import check_rotation, matrix_to_quaternion, quaternion_to_matrix

#: Time stamps whose steps all lie within this fraction of their mean step count as uniform:
#: they are resampled over indices, bit for bit as without stamps. On such stamps the two
#: resamplings differ by at most about this fraction of one step's change of the data.
UNIFORM_RTOL = 1e-9


def prepare(
    positions: Tensor | Sequence[Tensor],
    orientations: Tensor | Sequence[Tensor],
    n_steps: int | None = None,
    times: Tensor | Sequence[Tensor] | None = None,
) -> tuple[Tensor, Tensor]:
    """Validate demonstrations and resample them to ``n_steps`` steps equally spaced in time.

    Args:
        positions: ``(M, T, p)`` with ``p`` in {2, 3}, or a list of ``M`` tensors ``(T_m, p)``.
        orientations: rotations ``(M, T, 3, 3)`` (``p = 3``) or angles ``(M, T)`` (``p = 2``),
            or a list of per-demonstration tensors.
        n_steps: common length; default the longest demonstration.
        times: the samples' time stamps, ``(M, T)`` or a list of ``M`` tensors ``(T_m,)``,
            strictly increasing; default (and where uniform) equally spaced.

    Returns:
        positions ``(M, n_steps, p)`` and orientations ``(M, n_steps, 3, 3)`` or ``(M, n_steps)``.
    """
    pos_list = _as_list("positions", positions)
    ori_list = _as_list("orientations", orientations)
    if len(pos_list) != len(ori_list):
        raise ValueError(
            f"positions and orientations must hold as many demonstrations, got {len(pos_list)} and {len(ori_list)}"
        )
    if not pos_list:
        raise ValueError("positions must hold at least one demonstration, got none")
    p = pos_list[0].shape[-1] if pos_list[0].dim() == 2 else None
    if p not in (2, 3):
        raise ValueError(f"positions[0] must have shape (T, 2) or (T, 3), got {tuple(pos_list[0].shape)}")
    for m, (x, o) in enumerate(zip(pos_list, ori_list)):
        if x.dim() != 2 or x.shape[-1] != p:
            raise ValueError(f"positions[{m}] must have shape (T, {p}) like positions[0], got {tuple(x.shape)}")
        checks.check_finite(f"positions[{m}]", x)
        expected = (x.shape[0], 3, 3) if p == 3 else (x.shape[0],)
        if tuple(o.shape) != expected:
            raise ValueError(
                f"orientations[{m}] must have shape {expected} to match positions[{m}], got {tuple(o.shape)}"
            )
        if p == 3:
            check_rotation(f"orientations[{m}]", o)
        else:
            checks.check_finite(f"orientations[{m}]", o)
        if x.shape[0] < 2:
            raise ValueError(f"positions[{m}] must have at least 2 time steps, got {x.shape[0]}")
    n_steps = max(x.shape[0] for x in pos_list) if n_steps is None else n_steps
    if not checks.is_int(n_steps) or n_steps < 2:
        raise ValueError(f"n_steps must be an int >= 2, got {n_steps!r}")
    n_steps = int(n_steps)
    time_list = _check_times(times, [x.shape[0] for x in pos_list])
    positions = torch.stack([_resample(x, n_steps, t) for x, t in zip(pos_list, time_list)])
    if p == 3:
        orientations = torch.stack([_resample_rotations(o, n_steps, t) for o, t in zip(ori_list, time_list)])
    else:
        orientations = torch.stack(
            [_resample(_unwrap(o)[:, None], n_steps, t)[:, 0] for o, t in zip(ori_list, time_list)]
        )
    if len(pos_list) == 1:
        warnings.warn(
            "only 1 demonstration: covariances then come from the variation over time within each "
            "phase alone, so they say little about which variations the task allows",
            UserWarning,
            stacklevel=3,
        )
    elif bool((positions - positions[:1]).abs().amax() < 1e-12):
        warnings.warn(
            "all demonstrations are identical: their covariances are degenerate and only the "
            "regularisation keeps them invertible",
            UserWarning,
            stacklevel=3,
        )
    return positions, orientations


def _as_list(name: str, x: Tensor | Sequence[Tensor]) -> list[Tensor]:
    if isinstance(x, Tensor):
        if not torch.is_floating_point(x):
            raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
        return list(x.unbind(0)) if x.dim() >= 1 else [x]
    if not isinstance(x, Sequence):
        raise TypeError(f"{name} must be a tensor or a list of tensors, got {type(x).__name__}")
    return [checks.as_float_tensor(f"{name}[{m}]", item) for m, item in enumerate(x)]


def resample_joint_states(
    joint_states: Tensor | Sequence[Tensor],
    n: int | None = None,
    dof: int | None = None,
    times: Tensor | Sequence[Tensor] | None = None,
) -> Tensor:
    """Joint trajectories resampled to ``n`` steps equally spaced in time, stacked: ``(M, n, D)``.

    Args:
        joint_states: ``(M, T_d, D)`` or a list of ``M`` trajectories ``(T_m >= 2, D)``.
        n: steps of the result; default the longest trajectory's.
        dof: the ``D`` every trajectory must have; default that of ``joint_states[0]``.
        times: time stamps ``(M, T_d)`` or a list of ``M`` tensors ``(T_m,)``; default (and
            where uniform) equally spaced.

    Raises:
        ValueError: no trajectory, or one that is not finite or not ``(T_m >= 2, D)``, or
            time stamps that do not match it.
    """
    states = list(joint_states.unbind(0)) if isinstance(joint_states, Tensor) else list(joint_states)
    if not states:
        raise ValueError("joint_states must hold at least one demonstration, got none")
    like = " (D from q0)" if dof is not None else " like joint_states[0]"
    for m, q in enumerate(states):
        D = dof if dof is not None else states[0].shape[-1] if isinstance(states[0], Tensor) else None
        if not isinstance(q, Tensor) or q.dim() != 2 or q.shape[0] < 2 or q.shape[-1] != D:
            shape = tuple(q.shape) if isinstance(q, Tensor) else type(q).__name__
            raise ValueError(f"joint_states[{m}] must be a (T_m >= 2, {D}) tensor{like}, got {shape}")
        checks.check_finite(f"joint_states[{m}]", q)
    n = max(q.shape[0] for q in states) if n is None else n
    time_list = _check_times(times, [q.shape[0] for q in states])
    return torch.stack([_resample(q, n, t) for q, t in zip(states, time_list)])


def resample_held(values: Tensor, n: int, time: Tensor | None = None) -> Tensor:
    """A piecewise-constant signal ``(T, ...)`` (a gripper command) at ``n`` steps equally
    spaced in time, ``(n, ...)``: each step holds the last sample at or before its time (to
    rounding), never a blend of two, so the signal switches only at a sample's time.

    ``time``: the samples' stamps ``(T,)``, strictly increasing; default equally spaced.
    """
    if values.dim() == 0 or values.shape[0] < 2:
        raise ValueError(f"values must have shape (T >= 2, ...), got {tuple(values.shape)}")
    if time is not None:
        _check_time("time", time, values.shape[0])
    if _unchanged(values.shape[0], n, time):
        return values
    i, a = _interpolation(values.shape[0], n, time, values)
    return values[torch.where(a[:, 0] >= 1, i + 1, i)]


def _check_times(times: Tensor | Sequence[Tensor] | None, lengths: list[int]) -> list[Tensor | None]:
    """Per demonstration its stamps ``(T_m,)`` (checked against its length ``T_m``), or ``None``."""
    if times is None:
        return [None] * len(lengths)
    out = _as_list("times", times)
    if len(out) != len(lengths):
        raise ValueError(f"times must hold one series per demonstration ({len(lengths)}), got {len(out)}")
    for m, (t, T) in enumerate(zip(out, lengths)):
        _check_time(f"times[{m}]", t, T)
    return out


def _check_time(name: str, t: Tensor, T: int) -> None:
    """Raise ``ValueError`` unless ``t`` is ``(T,)``, finite and strictly increasing."""
    if tuple(t.shape) != (T,):
        raise ValueError(f"{name} must have shape ({T},) to match its samples, got {tuple(t.shape)}")
    checks.check_finite(name, t)
    if not bool((t.diff() > 0).all()):
        raise ValueError(f"{name} must increase strictly, got a step of {t.diff().min().item():.3g}")


def _uniform(time: Tensor) -> bool:
    """Whether stamps ``(T,)`` are equally spaced within :data:`UNIFORM_RTOL` of their mean step."""
    step = time.diff()
    mean = step.mean()
    return bool(((step - mean).abs() <= UNIFORM_RTOL * mean).all())


def _unchanged(T: int, n: int, time: Tensor | None) -> bool:
    """Whether resampling ``T`` samples to ``n`` steps keeps them as they are."""
    return T == n and (time is None or _uniform(time))


def _interpolation(T: int, n: int, time: Tensor | None, like: Tensor) -> tuple[Tensor, Tensor]:
    """Where ``n`` equally spaced times fall among ``T`` samples stamped ``time (T,)`` (default,
    and where uniform, equally spaced): indices ``i (n,)`` and weights ``a (n, 1)`` of ``like``'s
    dtype and device, step ``k`` lying at ``(1 - a_k) x[i_k] + a_k x[i_k + 1]``."""
    if time is None or _uniform(time):
        return _index_weights(T, n, like)
    return _time_weights(time, n, like)


def _index_weights(T: int, n: int, like: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`_interpolation` of equally spaced samples, over their indices."""
    s = torch.linspace(0, T - 1, n, dtype=like.dtype, device=like.device)
    i = s.floor().long().clamp(max=T - 2)
    return i, (s - i)[:, None]


def _time_weights(time: Tensor, n: int, like: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`_interpolation` of samples stamped ``time (T,)``, over their times (float64)."""
    t = time.to(device=like.device, dtype=torch.float64).contiguous()  # searchsorted's boundaries
    # linspace returns both ends exactly: the first and last samples are kept as they are.
    s = torch.linspace(float(t[0]), float(t[-1]), n, dtype=torch.float64, device=like.device)
    i = (torch.searchsorted(t, s, right=True) - 1).clamp(0, t.shape[0] - 2)
    return i, ((s - t[i]) / (t[i + 1] - t[i])).to(like.dtype)[:, None]


def _resample(x: Tensor, n: int, time: Tensor | None = None) -> Tensor:
    """Linear interpolation of ``(T, d)`` to ``(n, d)`` at equally spaced times; ``time (T,)``:
    the samples' stamps, default equally spaced."""
    if _unchanged(x.shape[0], n, time):
        return x
    i, a = _interpolation(x.shape[0], n, time, x)
    return (1 - a) * x[i] + a * x[i + 1]


def _unwrap(angle: Tensor) -> Tensor:
    """Angles ``(T,)`` made continuous by removing jumps of ``2 pi``."""
    step = torch.remainder(angle.diff() + math.pi, 2 * math.pi) - math.pi
    return torch.cat((angle[:1], angle[0] + step.cumsum(0)))


def _resample_rotations(R: Tensor, n: int, time: Tensor | None = None) -> Tensor:
    """Rotations ``(T, 3, 3)`` to ``(n, 3, 3)`` by normalised linear interpolation of quaternions
    at equally spaced times; ``time (T,)``: the samples' stamps, default equally spaced."""
    if _unchanged(R.shape[0], n, time):
        return R
    q = matrix_to_quaternion(R)
    # Sign continuity along time, so that neighbours interpolate along the short arc.
    flips = torch.where((q[1:] * q[:-1]).sum(-1) < 0, -1.0, 1.0).to(q)
    q = q * torch.cat((torch.ones(1, dtype=q.dtype, device=q.device), flips.cumprod(0)))[:, None]
    return quaternion_to_matrix(_resample(q, n, time))
