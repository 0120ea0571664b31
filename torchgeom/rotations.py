"""Rotation matrices and unit quaternions ``(w, x, y, z)``: conversions and constructors.

All functions are batched over leading dimensions and differentiable.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchgeom import checks

#: Matrices with ``||R^T R - I||_max`` and ``|det R - 1|`` within this are accepted as rotations.
ROTATION_TOLERANCE = 1e-4

#: :func:`quaternion_yaw` accepts a quaternion as a rotation about z when its ``|x|`` and ``|y|``
#: are at most this times its norm (the z axis tilted by at most about 2.8e-6 rad).
YAW_AXIS_TOLERANCE = 1e-6

#: Half a turn about z ``(3, 3)``: a parallel gripper's symmetry about its approach axis (the
#: fingers swap places; the grasp is the same), for :meth:`torchgeom.Skill.fit`'s ``symmetry``.
HALF_TURN = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))


def check_rotation(name: str, R: object) -> Tensor:
    """Validate rotation matrices ``(..., 3, 3)``: finite, orthonormal, ``det = +1``."""
    R = checks.as_float_tensor(name, R)
    if R.dim() < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {tuple(R.shape)}")
    checks.check_finite(name, R)
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-1, -2))
    det = torch.linalg.det(R if R.dtype in (torch.float32, torch.float64) else R.float())  # no half LU
    tol = max(ROTATION_TOLERANCE, 10 * torch.finfo(R.dtype).eps)  # float16: eps 1e-3
    if bool((ortho > tol).any()) or bool(((det - 1).abs() > tol).any()):
        raise ValueError(
            f"{name} must hold rotation matrices (orthonormal, det +1, within {tol:g}), "
            f"got max |R^T R - I| = {ortho.max().item():.3g} and det in [{det.min().item():.3g}, {det.max().item():.3g}]"
        )
    return R


def matrix_to_quaternion(R: Tensor) -> Tensor:
    """Unit quaternions ``(..., 4)`` in ``(w, x, y, z)`` order from rotations ``(..., 3, 3)``.

    Shepperd's method: of the four algebraically equivalent formulas, each element uses
    the one with the largest pivot, so precision holds at every angle. The sign of the
    result is not canonical (``q`` and ``-q`` are the same rotation).
    """
    r = R.reshape(*R.shape[:-2], 9)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r.unbind(-1)
    pivots = torch.stack((1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22), -1)
    # Clamp before sqrt so the unused candidates keep finite values and gradients.
    s = 2 * torch.sqrt(pivots.clamp_min(torch.finfo(R.dtype).eps))  # s_i = 4 |q_i|
    a, b, c = r21 - r12, r02 - r20, r10 - r01
    d, e, f = r01 + r10, r02 + r20, r12 + r21
    candidates = torch.stack(
        (
            torch.stack((s[..., 0] / 4, a / s[..., 0], b / s[..., 0], c / s[..., 0]), -1),
            torch.stack((a / s[..., 1], s[..., 1] / 4, d / s[..., 1], e / s[..., 1]), -1),
            torch.stack((b / s[..., 2], d / s[..., 2], s[..., 2] / 4, f / s[..., 2]), -1),
            torch.stack((c / s[..., 3], e / s[..., 3], f / s[..., 3], s[..., 3] / 4), -1),
        ),
        -2,
    )
    best = pivots.argmax(-1)[..., None, None].expand(*pivots.shape[:-1], 1, 4)
    q = torch.gather(candidates, -2, best).squeeze(-2)
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` ``(w, x, y, z)`` (normalised first)."""
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(row, -1) for row in rows], -2)


def skew(w: Tensor) -> Tensor:
    """The cross-product matrix ``[w]x (..., 3, 3)`` of ``w (..., 3)``: ``[w]x v = w x v``."""
    zero = torch.zeros_like(w[..., 0])
    x, y, z = w.unbind(-1)
    rows = ((zero, -z, y), (z, zero, -x), (-y, x, zero))
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def rot_z(cos: Tensor, sin: Tensor) -> Tensor:
    """Rotations about z ``(..., 3, 3)`` from ``cos``, ``sin`` of the angle ``(...)``."""
    zero, one = torch.zeros_like(cos), torch.ones_like(cos)
    rows = ((cos, -sin, zero), (sin, cos, zero), (zero, zero, one))
    return torch.stack([torch.stack(row, -1) for row in rows], -2)


def _angles(yaw: Tensor | float) -> Tensor:
    """``yaw`` as a tensor: tensors as they are, numbers and arrays as float64."""
    return yaw if isinstance(yaw, Tensor) else torch.as_tensor(yaw, dtype=torch.float64)


def yaw_rotation(yaw: Tensor | float) -> Tensor:
    """Rotations about z ``(..., 3, 3)`` by the angles ``yaw (...)`` (rad; a number or an array: float64)."""
    yaw = _angles(yaw)
    return rot_z(torch.cos(yaw), torch.sin(yaw))


def yaw_quaternion(yaw: Tensor | float) -> Tensor:
    """Unit quaternions ``(..., 4)`` ``(w, x, y, z) = (cos(yaw / 2), 0, 0, sin(yaw / 2))`` of the
    rotations about z by ``yaw (...)`` (rad; a number or an array: float64); :func:`yaw_rotation`'s."""
    half = _angles(yaw) / 2
    zero = torch.zeros_like(half)
    return torch.stack((torch.cos(half), zero, zero, torch.sin(half)), -1)


def quaternion_yaw(q: object, name: str = "q") -> Tensor:
    """The angles ``(...)`` (rad) of rotations about z given as quaternions ``q (..., 4)`` ``(w, x, y, z)``.

    The angle is ``2 atan2(z, w)``, in ``(-2 pi, 2 pi]``: ``q``'s own angle, its sign kept, so
    :func:`yaw_quaternion` gives back ``q / |q|``. Raises ``ValueError`` naming ``name`` unless
    every quaternion is finite and non-zero with ``|x|, |y| <= YAW_AXIS_TOLERANCE |q|`` (the
    frame's z axis then tilts by at most ``2 sqrt(2) YAW_AXIS_TOLERANCE`` rad).
    """
    q = checks.as_float_tensor(name, q)
    checks.check_last_dim(name, q, 4, "(w, x, y, z)")
    checks.check_finite(name, q)
    norm = torch.linalg.vector_norm(q, dim=-1)
    if bool((norm == 0).any()):
        raise ValueError(f"{name} must hold non-zero quaternions, got a zero one")
    tilt = q[..., 1:3].abs().amax(-1) / norm
    if bool((tilt > YAW_AXIS_TOLERANCE).any()):
        worst = q.reshape(-1, 4)[tilt.reshape(-1).argmax()]
        raise ValueError(
            f"{name} must hold rotations about z ((w, x, y, z) with |x|, |y| <= {YAW_AXIS_TOLERANCE:g} |q|), "
            f"got {worst.tolist()}"
        )
    return 2 * torch.atan2(q[..., 3], q[..., 0])


def rotation_yaw(R: Tensor) -> Tensor:
    """The angles ``(...)`` (rad, in ``(-pi, pi]``) of rotation matrices ``R (..., 3, 3)`` that
    turn about z (their z axis within ``2 sqrt(2) YAW_AXIS_TOLERANCE`` rad of the vertical, as
    :func:`quaternion_yaw` accepts), NaN where a rotation tilts more: an object that does not
    stand upright has no yaw."""
    upright = torch.linalg.vector_norm(R[..., :2, 2], dim=-1) <= 2 * math.sqrt(2) * YAW_AXIS_TOLERANCE
    return torch.where(upright, torch.atan2(R[..., 1, 0], R[..., 0, 0]), torch.nan)


def minimal_rotation(a: Tensor, b: Tensor) -> Tensor:
    """The rotation ``(..., 3, 3)`` taking unit ``a`` to unit ``b`` about the axis ``a x b``.

    It is parallel transport along the great circle from ``a`` to ``b``:
    ``R = I + K + K^2 / (1 + a . b)`` with ``K = b a^T - a b^T``; undefined at ``b = -a``.
    """
    a, b = torch.broadcast_tensors(a, b)
    K = b[..., :, None] * a[..., None, :] - a[..., :, None] * b[..., None, :]
    c = (a * b).sum(-1)[..., None, None]
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    return eye + K + K @ K / (1 + c)


def rotation_error(R1: Tensor, R2: Tensor) -> Tensor:
    """``||R1 - R2||_F / sqrt(2)`` ``(...)``: the sine-like angle error, precise near zero."""
    return torch.linalg.matrix_norm(R1 - R2) / 2**0.5


def approach_frame(approach: Tensor, twist: Tensor | None = None) -> Tensor:
    """Gripper frames ``(..., 3, 3)`` whose z axis is the unit ``approach (..., 3)``.

    The x axis is horizontal (perpendicular to world z and the approach; world x when the
    approach is vertical), then turned by ``twist (...)`` radians about the approach.
    """
    z = approach
    world_z = torch.zeros_like(z)
    world_z[..., 2] = 1
    world_x = torch.zeros_like(z)
    world_x[..., 0] = 1
    vertical = z[..., 2:].abs() > 0.99
    x = torch.where(vertical, world_x - z[..., :1] * z, torch.cross(world_z, z, dim=-1))
    x = torch.nn.functional.normalize(x, dim=-1)
    y = torch.cross(z, x, dim=-1)
    if twist is not None:
        c, s = torch.cos(twist)[..., None], torch.sin(twist)[..., None]
        x, y = c * x + s * y, c * y - s * x
    return torch.stack((x, y, z), -1)
