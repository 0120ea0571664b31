"""Validation of user inputs at public boundaries.

Every check raises a ``TypeError`` or ``ValueError`` whose message names the
argument, what was given and what was expected. Library internals call these
once, where user data enters; hot loops (the iLQR) skip them.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from torch import Tensor


def as_float_tensor(name: str, x: object) -> Tensor:
    """Return ``x`` as a floating-point tensor, or raise ``TypeError``.

    Tensors keep their dtype and device; other array-likes become float64.
    """
    if isinstance(x, Tensor):
        if not torch.is_floating_point(x):
            raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
        return x
    try:
        return torch.as_tensor(x, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor or array-like of numbers, got {type(x).__name__}") from err


def check_linalg_dtype(name: str, x: Tensor) -> None:
    """Raise ``TypeError`` unless ``x`` is float32 or float64: torch's Cholesky and solves have
    no half-precision kernels (float16 and bfloat16 work in the manifolds and coordinates only)."""
    if x.dtype not in (torch.float32, torch.float64):
        raise TypeError(
            f"{name} must be float32 or float64 (torch.linalg has no {x.dtype} Cholesky), got {x.dtype}; use .float()"
        )


def check_finite(name: str, x: Tensor) -> None:
    """Raise ``ValueError`` if ``x`` holds NaN or inf."""
    if not bool(torch.isfinite(x).all()):
        bad = (~torch.isfinite(x)).sum().item()
        raise ValueError(f"{name} must be finite, got {bad} NaN/inf value(s) in a tensor of shape {tuple(x.shape)}")


def check_last_dim(name: str, x: Tensor, size: int, what: str = "") -> None:
    """Raise ``ValueError`` unless ``x`` has at least one dim and ``x.shape[-1] == size``."""
    if x.dim() == 0 or x.shape[-1] != size:
        suffix = f" ({what})" if what else ""
        raise ValueError(f"{name} must have shape (..., {size}){suffix}, got {tuple(x.shape)}")


def check_min_dim(name: str, x: Tensor, ndim: int, layout: str) -> None:
    """Raise ``ValueError`` unless ``x.dim() >= ndim``; ``layout`` describes the expected shape."""
    if x.dim() < ndim:
        raise ValueError(f"{name} must have shape {layout}, got {tuple(x.shape)}")


def check_same_dtype(names: Sequence[str], tensors: Sequence[Tensor]) -> None:
    """Raise ``TypeError`` unless all tensors share one dtype and device."""
    first = tensors[0]
    for name, t in zip(names[1:], tensors[1:]):
        if t.dtype != first.dtype or t.device != first.device:
            raise TypeError(
                f"{name} must have the dtype and device of {names[0]} ({first.dtype}, {first.device}), "
                f"got ({t.dtype}, {t.device})"
            )


def check_broadcast(names: Sequence[str], shapes: Sequence[torch.Size]) -> torch.Size:
    """Return the broadcast shape of ``shapes`` or raise ``ValueError`` naming the arguments."""
    try:
        return torch.broadcast_shapes(*shapes)
    except RuntimeError as err:
        given = ", ".join(f"{n} {tuple(s)}" for n, s in zip(names, shapes))
        raise ValueError(f"leading dimensions of {', '.join(names)} must broadcast, got {given}") from err


def check_weights(name: str, weights: Tensor, batch_shape: torch.Size) -> Tensor:
    """Validate sample weights of shape ``(..., N)`` against points' ``batch_shape = (..., N)``.

    Weights must be finite, non-negative and not all zero along the last axis.
    Returns them broadcast to ``batch_shape``.
    """
    weights = as_float_tensor(name, weights)
    check_finite(name, weights)
    try:
        weights = torch.broadcast_to(weights, batch_shape)
    except RuntimeError as err:
        raise ValueError(
            f"{name} must broadcast to (..., N) = {tuple(batch_shape)}, got {tuple(weights.shape)}"
        ) from err
    if bool((weights < 0).any()):
        raise ValueError(f"{name} must be non-negative, got minimum {weights.min().item():.3g}")
    if bool((weights.sum(-1) <= 0).any()):
        raise ValueError(f"{name} must not be all zero along the sample axis (-1), got a zero sum")
    return weights


def as_number(name: str, value: object) -> float:
    """``value`` as a float, or ``TypeError`` naming ``name``: a real number, not a bool or a string."""
    if isinstance(value, (bool, str, bytes)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}") from err


def _interval(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    """The words for the values :func:`check_number` accepts, after ``must``."""
    if low is not None and high is not None:
        return f"lie in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        if low == 0 and low_open:
            return "be a finite positive number"
        return f"be a finite number {'>' if low_open else '>='} {low}"
    if high is not None:
        return f"be a finite number {'<' if high_open else '<='} {high}"
    return "be a finite number"


def check_number(
    name: str,
    value: object,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a finite float within ``[low, high]`` (``None``: unbounded on that side;
    ``low_open``, ``high_open`` exclude the bound), or ``ValueError`` naming ``name`` and the
    interval (``TypeError`` if not a number, :func:`as_number`)."""
    value = as_number(name, value)
    below = low is not None and not (value > low if low_open else value >= low)
    above = high is not None and not (value < high if high_open else value <= high)
    if not math.isfinite(value) or below or above:
        raise ValueError(f"{name} must {_interval(low, high, low_open, high_open)}, got {value}")
    return value


def check_positive(name: str, value: float) -> float:
    """Raise ``ValueError`` unless ``value`` is a finite number > 0 (``TypeError`` if not a number)."""
    return check_number(name, value, 0, low_open=True)


def check_nonnegative(name: str, value: float) -> float:
    """Raise ``ValueError`` unless ``value`` is a finite number >= 0 (``TypeError`` if not a number)."""
    return check_number(name, value, 0)


def check_choice(name: str, value: object, options: Sequence[object]) -> object:
    """``value`` if it is one of ``options``, else ``ValueError`` naming ``name`` and the options."""
    # isinstance first: an array or a tensor is never compared elementwise.
    if not any(isinstance(value, type(option)) and value == option for option in options):
        raise ValueError(f"{name} must be one of {', '.join(map(repr, options))}, got {value!r}")
    return value


def is_int(value: object) -> bool:
    """True for Python and NumPy integers (a count read from an array is one); bools are not."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_int(
    name: str, value: object, low: int, high: int | None = None, high_name: str = "", low_name: str = ""
) -> int:
    """``value`` as an int in ``[low, high]`` (``high = None``: no upper bound; NumPy integers
    accepted, bools and floats refused), or ``ValueError`` naming ``name`` and the bounds (``low_name``,
    ``high_name`` name them where they come from another argument, e.g. ``"T - 1"``)."""
    if not is_int(value) or not low <= value or high is not None and not value <= high:
        lower = f"{low_name} = {low}" if low_name else f"{low}"
        upper = f"{high_name} = {high}" if high_name else f"{high}"
        expected = f"an int >= {lower}" if high is None else f"an int in [{lower}, {upper}]"
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return int(value)


def symmetry_tolerance(x: Tensor) -> Tensor:
    """Per matrix of ``x (..., d, d)``, the largest asymmetry ``|x - x^T|`` accepted: a relative
    ``1e-6`` of the largest entry, or ``100 eps`` where the dtype's rounding is coarser (float32,
    float16); shaped ``(..., 1, 1)``."""
    scale = x.abs().amax(dim=(-1, -2), keepdim=True)
    return max(1e-6, 100 * torch.finfo(x.dtype).eps) * scale


def check_sample_weights(weights: object, x: Tensor) -> Tensor:
    """Validate weights ``(..., N)`` of samples ``x (..., N, d)``; leading dims broadcast.

    Returns the weights broadcast to ``(lead, N)``, ``lead`` the broadcast leading shape.
    """
    weights = as_float_tensor("weights", weights).to(x)
    N = x.shape[-2]
    if weights.dim() == 0 or weights.shape[-1] != N:
        # A (N, 1) column would broadcast to N weightings of uniform weights: never what was meant.
        raise ValueError(
            f"weights must have shape (..., N) with N = {N} samples along the last axis, got {tuple(weights.shape)}"
        )
    lead = check_broadcast(("x", "weights"), (x.shape[:-2], weights.shape[:-1]))
    return check_weights("weights", weights, (*lead, x.shape[-2]))
