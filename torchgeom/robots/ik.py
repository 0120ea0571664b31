"""Inverse kinematics by damped least squares on a robot's own ``fk_jacobian``.

Works with any robot exposing ``fk_jacobian(q, check=...)``, ``dof`` and ``joint_limits``:
spatial chains (``Panda``, ``SerialChain``: poses as position ``(..., 3)`` and rotation
``(..., 3, 3)``, Jacobian ``(..., 6, dof)``) and planar arms (``PlanarArm``: position
``(..., 2)`` and heading angle ``(...)``, Jacobian ``(..., 3, dof)``).

One step is ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with ``e`` the pose error (position,
then the rotation vector of ``R_target R^T`` in the base frame, which pairs with the
geometric Jacobian's angular rows), scaled so that no joint moves more than ``max_step``
and clamped to the joint limits. A single start from a home pose can stall centimetres off
for side grasps, so ``solve_ik`` runs several starts at once (the caller's, plus random
ones within the limits), keeps the best, and finishes it with a tight pass of small damping.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.rotations import check_rotation, matrix_to_quaternion, rotation_error

__all__ = ["IKResult", "IKFailure", "solve_ik", "cartesian_path", "rotation_vector"]


class Robot(Protocol):
    """What the solvers need of a robot."""

    @property
    def dof(self) -> int: ...

    @property
    def joint_limits(self) -> tuple[Tensor, Tensor] | None: ...

    def fk_jacobian(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor, Tensor]: ...


class IKResult(NamedTuple):
    """Joint positions ``q (B, dof)`` and the pose errors left ``(B,)`` (metres, and
    ``||R - R_target||_F / sqrt(2)`` or the absolute heading error in radians)."""

    q: Tensor
    position_error: Tensor
    rotation_error: Tensor


class IKFailure(RuntimeError):
    """A waypoint of ``cartesian_path`` was not reached within the tolerances.

    Attributes:
        waypoint: the index of the waypoint not reached.
        q: ``(..., dof)`` the configuration at the last waypoint reached (or ``q_start``).
    """

    def __init__(self, message: str, waypoint: int, q: Tensor) -> None:
        super().__init__(message)
        self.waypoint, self.q = waypoint, q


def _planar(robot: Robot) -> bool:
    """Whether the robot's poses are planar (position (..., 2), heading angle)."""
    return robot.fk_jacobian(torch.zeros(1, robot.dof, dtype=torch.float64))[0].shape[-1] == 2


def rotation_vector(R: Tensor) -> Tensor:
    """The rotation vector ``(..., 3)`` (axis times angle in [0, pi]) of rotations ``(..., 3, 3)``."""
    quat = matrix_to_quaternion(R)
    quat = torch.where(quat[..., :1] < 0, -quat, quat)
    vec = quat[..., 1:]
    sin_half = torch.linalg.vector_norm(vec, dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, quat[..., :1])
    # angle / sin(angle / 2) -> 2 as the angle -> 0.
    scale = torch.where(sin_half > 1e-12, angle / sin_half.clamp_min(1e-12), torch.full_like(angle, 2.0))
    return scale * vec


def _wrap(angle: Tensor) -> Tensor:
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def _errors(robot: Robot, planar: bool, q: Tensor, position: Tensor, rotation: Tensor):
    """Pose error vector ``(N, 6 | 3)``, Jacobian, and the scalar errors ``(N,)``."""
    p, r, jac = robot.fk_jacobian(q, check=False)
    dp = position - p
    if planar:
        dr = _wrap(rotation - r)
        return torch.cat((dp, dr[:, None]), -1), jac, torch.linalg.vector_norm(dp, dim=-1), dr.abs()
    dr = rotation_vector(rotation @ r.transpose(-1, -2))
    return torch.cat((dp, dr), -1), jac, torch.linalg.vector_norm(dp, dim=-1), rotation_error(r, rotation)


def _limits(robot: Robot, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    limits = robot.joint_limits
    if limits is None:
        inf = torch.full((robot.dof,), math.inf, dtype=dtype, device=device)
        return -inf, inf
    return limits[0].to(dtype=dtype, device=device), limits[1].to(dtype=dtype, device=device)


def _step(e: Tensor, jac: Tensor, damping: float, max_step: float, centring: Tensor | None = None) -> Tensor:
    """Damped least-squares step ``(N, dof)``, scaled so that ``max |dq| <= max_step``.

    ``centring (N, dof)``, when given, is a joint motion projected onto the (approximate)
    null space of the task, ``(I - J^+ J) centring``: it uses the redundancy to keep the
    joints away from their limits without moving the end link.
    """
    eye = torch.eye(jac.shape[-2], dtype=jac.dtype, device=jac.device)
    gram = jac @ jac.transpose(-1, -2) + damping**2 * eye
    # Cholesky: the Gram matrix is SPD, and batched LU solves are unreliable here.
    chol = torch.linalg.cholesky(gram)
    jt = jac.transpose(-1, -2)
    dq = (jt @ torch.cholesky_solve(e[..., None], chol))[..., 0]
    if centring is not None:
        dq = dq + centring - (jt @ torch.cholesky_solve(jac @ centring[..., None], chol))[..., 0]
    biggest = dq.abs().amax(-1, keepdim=True)
    return dq * torch.clamp(max_step / biggest.clamp_min(1e-300), max=1.0)


def _iterate(
    robot: Robot,
    planar: bool,
    q: Tensor,
    position: Tensor,
    rotation: Tensor,
    lower: Tensor,
    upper: Tensor,
    *,
    damping: float,
    max_step: float,
    n_iter: int,
    position_tol: float,
    rotation_tol: float,
    limit_gain: float = 0.0,
) -> IKResult:
    """Run ``n_iter`` damped steps on every row (stopping rows that converged).

    ``limit_gain > 0`` adds a null-space pull of each joint towards the middle of its range,
    ``limit_gain`` rad per step at a limit (joints without finite limits are not pulled).
    """
    finite = torch.isfinite(lower) & torch.isfinite(upper)
    middle = torch.where(finite, (lower + upper) / 2, 0.0)
    half = torch.where(finite, (upper - lower) / 2, math.inf)
    q = q.clone()
    active = torch.ones(q.shape[0], dtype=torch.bool, device=q.device)
    pos_err = torch.full((q.shape[0],), math.inf, dtype=q.dtype, device=q.device)
    rot_err = pos_err.clone()
    for _ in range(n_iter + 1):
        idx = active.nonzero()[:, 0]
        if idx.numel() == 0:
            break
        e, jac, pe, re = _errors(robot, planar, q[idx], position[idx], rotation[idx])
        pos_err[idx], rot_err[idx] = pe, re
        done = (pe <= position_tol) & (re <= rotation_tol)
        active[idx[done]] = False
        if _ == n_iter:
            break
        keep = ~done
        # A diverged row (NaN) must not spread to the others: it is frozen and reported.
        keep &= torch.isfinite(e).all(-1)
        idx, e, jac = idx[keep], e[keep], jac[keep]
        centring = -limit_gain * (q[idx] - middle) / half if limit_gain > 0 else None
        q[idx] = torch.clamp(q[idx] + _step(e, jac, damping, max_step, centring), lower, upper)
    return IKResult(q, pos_err, rot_err)


def _check_targets(robot: Robot, planar: bool, position: object, rotation: object) -> tuple[Tensor, Tensor]:
    position = checks.as_float_tensor("position", position)
    size = 2 if planar else 3
    if position.dim() != 2 or position.shape[-1] != size:
        raise ValueError(f"position must have shape (B, {size}), got {tuple(position.shape)}")
    checks.check_finite("position", position)
    if planar:
        rotation = checks.as_float_tensor("rotation", rotation).to(position)
        if tuple(rotation.shape) != (position.shape[0],):
            raise ValueError(
                f"rotation must hold heading angles of shape ({position.shape[0]},), got {tuple(rotation.shape)}"
            )
        checks.check_finite("rotation", rotation)
    else:
        rotation = check_rotation("rotation", rotation)
        if tuple(rotation.shape) != (position.shape[0], 3, 3):
            raise ValueError(f"rotation must have shape ({position.shape[0]}, 3, 3), got {tuple(rotation.shape)}")
    checks.check_same_dtype(("position", "rotation"), (position, rotation))
    return position, rotation


def _check_options(
    n_starts: int, damping: float, max_step: float, max_iter: int, position_tol: float, rotation_tol: float
) -> None:
    if not isinstance(n_starts, int) or n_starts < 1:
        raise ValueError(f"n_starts must be an int >= 1, got {n_starts!r}")
    if not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"max_iter must be an int >= 1, got {max_iter!r}")
    for name, value in (
        ("damping", damping),
        ("max_step", max_step),
        ("position_tol", position_tol),
        ("rotation_tol", rotation_tol),
    ):
        checks.check_positive(name, value)


def solve_ik(
    robot: Robot,
    position: Tensor,
    rotation: Tensor,
    q_init: Tensor | None = None,
    *,
    n_starts: int = 8,
    damping: float = 0.02,
    max_step: float = 0.1,
    max_iter: int = 150,
    position_tol: float = 1e-5,
    rotation_tol: float = 1e-4,
    generator: torch.Generator | None = None,
) -> IKResult:
    """Joint positions that put the robot's end link at the target poses, batched.

    Each problem is started from ``q_init`` (when given) and from ``n_starts - 1``
    (all ``n_starts`` without ``q_init``) configurations drawn uniformly within the joint
    limits (``[-pi, pi]`` where unlimited). Of the starts that reach the tolerances the one
    closest to ``q_init`` wins (so warm starts keep their branch); otherwise the one with the
    smallest error. The winner gets a tight pass (damping ``damping / 100``). Joint limits
    are respected throughout. Unreachable targets are not an error: read the returned errors.

    Args:
        robot: ``Panda``, ``SerialChain``, ``PlanarArm`` or any robot with ``fk_jacobian``.
        position: ``(B, 3)`` target positions in the base frame (``(B, 2)`` for a planar arm).
        rotation: ``(B, 3, 3)`` target rotations (``(B,)`` heading angles for a planar arm).
        q_init: ``(B, dof)`` warm starts, or ``None``.
        n_starts: starts per problem, ``q_init`` included.
        damping: ``lambda`` of the damped least-squares step.
        max_step: largest change of any joint in one step (radians).
        max_iter: steps of the multi-start pass (the tight pass gets ``max_iter // 3``).
        position_tol, rotation_tol: a start has converged when both errors are within these.
        generator: ``torch.Generator`` for the random starts (reproducible with a seed).

    Returns:
        ``IKResult(q (B, dof), position_error (B,), rotation_error (B,))`` in the targets' dtype.
    """
    planar = _planar(robot)
    position, rotation = _check_targets(robot, planar, position, rotation)
    _check_options(n_starts, damping, max_step, max_iter, position_tol, rotation_tol)
    B, D, dtype, device = position.shape[0], robot.dof, position.dtype, position.device
    lower, upper = _limits(robot, dtype, device)
    if q_init is not None:
        q_init = checks.as_float_tensor("q_init", q_init)
        if tuple(q_init.shape) != (B, D):
            raise ValueError(f"q_init must have shape ({B}, {D}), got {tuple(q_init.shape)}")
        checks.check_finite("q_init", q_init)
        q_init = torch.clamp(q_init.to(position), lower, upper)
    n_random = n_starts - (q_init is not None)
    lo, hi = torch.where(torch.isfinite(lower), lower, -math.pi), torch.where(torch.isfinite(upper), upper, math.pi)
    rand = torch.rand(B, n_random, D, generator=generator, dtype=torch.float64).to(dtype=dtype, device=device)
    starts = lo + (hi - lo) * rand
    if q_init is not None:
        starts = torch.cat((q_init[:, None], starts), 1)
    S = starts.shape[1]
    options = dict(position_tol=position_tol, rotation_tol=rotation_tol, max_step=max_step)
    # Multi-start pass to within 100 times the tolerances, then a tight pass on the winner.
    loose = dict(options, position_tol=100 * position_tol, rotation_tol=100 * rotation_tol)
    first = _iterate(
        robot,
        planar,
        starts.reshape(B * S, D),
        position.repeat_interleave(S, 0),
        rotation.repeat_interleave(S, 0),
        lower,
        upper,
        damping=damping,
        n_iter=max_iter,
        **loose,
    )
    pe, re = first.position_error.reshape(B, S), first.rotation_error.reshape(B, S)
    qs = first.q.reshape(B, S, D)
    converged = (pe <= loose["position_tol"]) & (re <= loose["rotation_tol"])
    score = torch.nan_to_num(pe / position_tol + re / rotation_tol, nan=math.inf)
    if q_init is not None:
        distance = torch.linalg.vector_norm(qs - q_init[:, None], dim=-1)
        score = torch.where(converged, distance - 1e9, score)
    else:
        score = torch.where(converged, score - 1e9, score)
    best = score.argmin(1)
    q = qs[torch.arange(B, device=device), best]
    return _iterate(
        robot,
        planar,
        q,
        position,
        rotation,
        lower,
        upper,
        damping=damping / 100,
        n_iter=max(max_iter // 3, 1),
        **options,
    )


def cartesian_path(
    robot: Robot,
    q_start: Tensor,
    positions: Tensor,
    rotations: Tensor,
    *,
    damping: float = 0.02,
    max_step: float = 0.1,
    max_iter: int = 100,
    position_tol: float = 1e-4,
    rotation_tol: float = 1e-3,
    max_joint_jump: float = 0.5,
    limit_gain: float = 0.05,
    accept: tuple[float, float] | None = None,
) -> Tensor:
    """A joint path tracking a Cartesian path, each waypoint warm-started from the previous.

    Waypoints are solved in order from ``q_start`` with single-start damped least squares,
    so the path stays on ``q_start``'s branch (no jumps between IK solutions).

    Args:
        robot: as for :func:`solve_ik`.
        q_start: ``(..., dof)`` the configuration the path starts from.
        positions: ``(..., N, 3)`` waypoint positions in the base frame (``(..., N, 2)`` planar).
        rotations: ``(..., N, 3, 3)`` waypoint rotations (``(..., N)`` angles planar).
        damping, max_step, max_iter, position_tol, rotation_tol: as for :func:`solve_ik`,
            per waypoint.
        max_joint_jump: largest change of any joint between consecutive waypoints (and from
            ``q_start`` to the first); a larger one means the path crossed a singularity.
        limit_gain: the redundancy (a 7-joint arm has one spare degree of freedom) pulls each
            joint towards the middle of its range by up to this much per step (rad), so a long
            path does not run into a joint limit; 0 turns it off.
        accept: ``(position, rotation)`` bounds for a best-effort path: a waypoint is still
            solved to ``position_tol`` / ``rotation_tol``, but one that ends short of them and
            within these bounds is kept (e.g. a joint on its limit leaves a residual error) and
            the path goes on from it; ``None`` (default): the tolerances themselves.

    Returns:
        ``(..., N, dof)`` joint positions, one per waypoint.

    Raises:
        IKFailure: a waypoint was not reached within the tolerances, or a joint jumped more
            than ``max_joint_jump``; the message names the waypoint and the errors.
    """
    accept_position, accept_rotation = (position_tol, rotation_tol) if accept is None else accept
    if not (accept_position >= position_tol and accept_rotation >= rotation_tol):
        raise ValueError(
            f"accept must be (position, rotation) no tighter than the tolerances "
            f"({position_tol:g}, {rotation_tol:g}), got {accept!r}"
        )
    planar = _planar(robot)
    positions = checks.as_float_tensor("positions", positions)
    size = 2 if planar else 3
    if positions.dim() < 2 or positions.shape[-1] != size:
        raise ValueError(f"positions must have shape (..., N, {size}), got {tuple(positions.shape)}")
    lead, N = positions.shape[:-2], positions.shape[-2]
    if N < 1:
        raise ValueError("positions must hold at least one waypoint, got N = 0")
    rot_shape = (*lead, N) if planar else (*lead, N, 3, 3)
    rotations = checks.as_float_tensor("rotations", rotations)
    if tuple(rotations.shape) != rot_shape:
        raise ValueError(f"rotations must have shape {rot_shape} to match positions, got {tuple(rotations.shape)}")
    q_start = checks.as_float_tensor("q_start", q_start)
    if tuple(q_start.shape) != (*lead, robot.dof):
        raise ValueError(f"q_start must have shape {(*lead, robot.dof)}, got {tuple(q_start.shape)}")
    checks.check_finite("q_start", q_start)
    checks.check_same_dtype(("positions", "rotations", "q_start"), (positions, rotations, q_start))
    checks.check_positive("max_joint_jump", max_joint_jump)
    _check_options(1, damping, max_step, max_iter, position_tol, rotation_tol)
    flat_p = positions.reshape(-1, N, size)
    flat_r = rotations.reshape(-1, N) if planar else rotations.reshape(-1, N, 3, 3)
    for name, x in (("positions", flat_p), ("rotations", flat_r)):
        checks.check_finite(name, x)
    if not planar:
        check_rotation("rotations", flat_r)
    lower, upper = _limits(robot, positions.dtype, positions.device)
    q = q_start.reshape(-1, robot.dof)
    out = []
    if not limit_gain >= 0:
        raise ValueError(f"limit_gain must be >= 0, got {limit_gain}")
    options = dict(max_step=max_step, position_tol=position_tol, rotation_tol=rotation_tol, limit_gain=limit_gain)
    for n in range(N):
        target = (flat_p[:, n], flat_r[:, n])
        res = _iterate(robot, planar, q, *target, lower, upper, damping=damping, n_iter=max_iter, **options)
        bad = ~((res.position_error <= position_tol) & (res.rotation_error <= rotation_tol))
        if bool(bad.any()):  # a tight pass, without the pull from the limits, finishes them
            tight = _iterate(
                robot,
                planar,
                res.q[bad],
                target[0][bad],
                target[1][bad],
                lower,
                upper,
                damping=damping / 100,
                n_iter=max_iter,
                **dict(options, limit_gain=0.0),
            )
            for full, part in zip(res, tight):
                full[bad] = part
            bad = ~((res.position_error <= position_tol) & (res.rotation_error <= rotation_tol))
        jump = (res.q - q).abs().amax(-1)
        bad = ~((res.position_error <= accept_position) & (res.rotation_error <= accept_rotation))
        if bool(bad.any()) or bool((jump > max_joint_jump).any()):
            raise IKFailure(
                f"cartesian_path: waypoint {n} of {N} not reached: position error {res.position_error.max().item():.3g} m "
                f"(accepted {accept_position:g}), rotation error {res.rotation_error.max().item():.3g} (accepted {accept_rotation:g}), "
                f"largest joint change {jump.max().item():.3g} rad (max_joint_jump {max_joint_jump:g})",
                n,
                q.reshape(*lead, robot.dof),
            )
        q = res.q
        out.append(q)
    return torch.stack(out, -2).reshape(*lead, N, robot.dof)
