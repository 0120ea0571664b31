"""Residuals of the iLQR cost in a coordinate system (paper, eq. 7):
``f_t(q_t) = Log_{mu_t}(encode(object pose^-1 * fk(q_t)))``.

The exact Jacobian chains the robot's analytic Jacobian (the fused kernel for URDF chains,
closed form for the planar arm) with the derivative of the pose-to-residual map with respect
to an end-effector twist: closed form for the library's coordinate systems
(:mod:`~torchgeom.control.pose_jacobian`), autograd for others; autograd never runs through
the kinematics.
"""

from __future__ import annotations

import copy
from typing import Protocol

import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.control.pose_jacobian import residual_and_jacobian
from torchgeom.coordinates import CoordinateSystem
from torchgeom.rotations import check_rotation, skew


class Robot(Protocol):
    """What a residual needs of a robot: ``fk`` and a matching Jacobian.

    3D: ``fk(q) -> (position (..., 3), rotation (..., 3, 3))`` and ``fk_jacobian(q)`` adding
    the geometric Jacobian ``(..., 6, D)`` (linear then angular velocity, base frame).
    2D: ``fk(q) -> (position (..., 2), angle (...))``, Jacobian ``(..., 3, D)`` (x, y, angle).
    ``check=False`` skips input validation: inside a batched solve a diverged problem must
    not raise for the whole batch.
    """

    dof: int

    def fk(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor]: ...

    def fk_jacobian(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor, Tensor]: ...


def object_frame(
    position: Tensor, orientation: Tensor, object_position: Tensor, object_rotation: Tensor
) -> tuple[Tensor, Tensor]:
    """Base-frame end-effector poses expressed in an object's frame.

    Args:
        position: ``(..., 3)`` or ``(..., 2)``; orientation: rotations ``(..., 3, 3)`` or angles ``(...)``.
        object_position: ``(3,)``/``(2,)``, or ``(B, 3)``/``(B, 2)`` for poses ``(B, T, ...)``.
        object_rotation: ``(3, 3)``/``()``, or ``(B, 3, 3)``/``(B,)`` likewise.

    Returns:
        The object-frame position and orientation, shaped as the inputs.
    """
    p0, r0 = object_position, object_rotation
    batched = p0.dim() == 2  # one object pose per problem, against (B, T, ...) poses
    p0 = p0[:, None] if batched else p0
    if position.shape[-1] == 3:
        R0 = r0[:, None] if r0.dim() == 3 else r0
        local = ((position - p0)[..., None, :] @ R0).squeeze(-2)  # (R0^T (p - p0))^T
        return local, R0.transpose(-1, -2) @ orientation
    a0 = r0[:, None] if r0.dim() == 1 else r0
    c, s = torch.cos(a0)[..., None], torch.sin(a0)[..., None]
    dx = position - p0
    local = torch.cat((c * dx[..., :1] + s * dx[..., 1:], c * dx[..., 1:] - s * dx[..., :1]), -1)
    return local, orientation - a0


class PoseResidual:
    """``Log_{mu_t}`` of the end-effector pose encoded in ``system``, in the object frame.

    Args:
        robot: the kinematics (see :class:`Robot`); its dimension must match ``system``.
        system: the coordinate system of the references.
        means: reference points ``(T, ambient_dim)`` or ``(B, T, ambient_dim)`` on
            ``system.manifold`` (e.g. per-step means of a skill's Gaussians).
        object_position: object origin in the robot base frame, ``(3,)``/``(B, 3)``
            (2D: ``(2,)``/``(B, 2)``); default the base origin.
        object_rotation: object orientation in the base frame, ``(3, 3)``/``(B, 3, 3)``
            (2D: angle ``()``/``(B,)``); default identity.
        fade_length: if ``L > 0``, the residual is scaled by ``w(d) = 1 - exp(-(d / L)^2)``,
            ``d`` the pose's distance from the system's singular set
            (:meth:`~torchgeom.coordinates.CoordinateSystem.singular_distance`): ``w`` vanishes
            as ``d^2`` there, faster than the chart's derivatives (``1 / d``) grow, so the scaled
            residual and its Jacobian stay bounded; beyond ``3 L`` it is 1 within ``1.3e-4``.
            Default 0: no fading.

    Calling it on joint states ``q (B, T, D)`` returns residuals ``(B, T, dim)``;
    :meth:`jacobian` returns them with ``J (B, T, dim, D)``.
    """

    def __init__(
        self,
        robot: Robot,
        system: CoordinateSystem,
        means: Tensor,
        object_position: Tensor | None = None,
        object_rotation: Tensor | None = None,
        fade_length: float = 0.0,
    ):
        means = system.manifold.check_point(means, "means")
        checks.check_min_dim("means", means, 2, f"(T, {system.manifold.ambient_dim}) or (B, T, ...)")
        system.manifold._check_base("means", means)
        d = system.spatial_dim
        if object_position is None:
            object_position = torch.zeros(d, dtype=means.dtype, device=means.device)
        object_position = checks.as_float_tensor("object_position", object_position).to(means)
        checks.check_last_dim("object_position", object_position, d, "the object origin in the robot base frame")
        checks.check_finite("object_position", object_position)
        if d == 3:
            eye = torch.eye(3, dtype=means.dtype, device=means.device)
            object_rotation = (
                eye if object_rotation is None else check_rotation("object_rotation", object_rotation).to(means)
            )
        else:
            zero = torch.zeros((), dtype=means.dtype, device=means.device)
            object_rotation = (
                zero
                if object_rotation is None
                else checks.as_float_tensor("object_rotation", object_rotation).to(means)
            )
            checks.check_finite("object_rotation", object_rotation)
            if object_rotation.dim() > 1:
                raise ValueError(
                    f"object_rotation must be an angle () or per-problem angles (B,), got {tuple(object_rotation.shape)}"
                )
        self.robot = robot
        self.system = system
        self.means = means
        self.object_position = object_position
        self.object_rotation = object_rotation
        self.dim = system.manifold.dim
        if not 0 <= fade_length < float("inf"):
            raise ValueError(f"fade_length must be a finite number >= 0, got {fade_length}")
        self.fade_length = float(fade_length)

    def take(self, index: Tensor) -> PoseResidual:
        """The residual of problems ``index`` (per-problem references and poses indexed)."""
        out = copy.copy(self)
        batched_rotation = 3 if self.system.spatial_dim == 3 else 1
        if self.means.dim() == 3:
            out.means = self.means[index]
        if self.object_position.dim() == 2:
            out.object_position = self.object_position[index]
        if self.object_rotation.dim() == batched_rotation:
            out.object_rotation = self.object_rotation[index]
        return out

    def problem_counts(self) -> dict[str, int]:
        """The number of problems B of each per-problem input (``means (B, T, ...)``,
        ``object_position (B, d)``, ``object_rotation``); shared inputs are not listed."""
        batched_rotation = 3 if self.system.spatial_dim == 3 else 1
        counts = {}
        if self.means.dim() == 3:
            counts["means"] = self.means.shape[0]
        if self.object_position.dim() == 2:
            counts["object_position"] = self.object_position.shape[0]
        if self.object_rotation.dim() == batched_rotation:
            counts["object_rotation"] = self.object_rotation.shape[0]
        return counts

    # -- the map from a base-frame pose to the residual -----------------------------
    def from_pose(self, position: Tensor, orientation: Tensor) -> Tensor:
        """Residuals ``(B, T, dim)`` of base-frame end-effector poses ``(B, T, ...)``."""
        local_p, local_o = object_frame(position, orientation, self.object_position, self.object_rotation)
        x = self.system.encode(local_p, local_o, check=False)
        f = self.system.manifold.log(x, self.means, check=False)
        if self.fade_length > 0:
            distance = self.system.singular_distance(local_p)
            f = -torch.expm1(-((distance / self.fade_length) ** 2))[..., None] * f
        return f

    # -- the solver's interface ------------------------------------------------------
    def __call__(self, q: Tensor) -> Tensor:
        """Residuals ``(B, T, dim)`` at joint states ``q (B, T, D)``."""
        return self.from_pose(*self.robot.fk(q, check=False))

    def jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Residuals ``(B, T, dim)`` and their exact Jacobians ``(B, T, dim, D)``.

        ``J = (d f / d twist) (d twist / d q)``: the first factor from :meth:`twist_jacobian`,
        the second is the robot's analytic Jacobian.
        """
        position, orientation, J_robot = self.robot.fk_jacobian(q, check=False)  # J (B, T, 6 or 3, D)
        f, J_task = self.twist_jacobian(position, orientation)
        return f, J_task @ J_robot

    def twist_jacobian(self, position: Tensor, orientation: Tensor) -> tuple[Tensor, Tensor]:
        """Residuals ``(B, T, dim)`` of base-frame poses and their derivative with respect to an
        end-effector twist ``(B, T, dim, 6 or 3)`` (linear then angular velocity in the base
        frame, the rotation perturbed as ``(I + [w]x) R``).

        Closed form (:mod:`~torchgeom.control.pose_jacobian`) for the library's coordinate
        systems; autograd of :meth:`from_pose` at a zero twist for any other.
        """
        local_p, local_o = object_frame(position, orientation, self.object_position, self.object_rotation)
        closed = residual_and_jacobian(self.system, self.means, self.fade_length, local_p, local_o)
        if closed is None:
            return self._autograd_twist_jacobian(position, orientation)
        f, J = closed
        # The object-frame twist is the base-frame one turned by R0^T (2D: by -a0, the angle kept).
        if self.system.spatial_dim == 3:
            R0t = self.object_rotation.transpose(-1, -2)
            if R0t.dim() == 3:  # one per problem: (B, T dim 2, 3) @ (B, 3, 3)
                return f, (J.reshape(J.shape[0], -1, 3) @ R0t).reshape(J.shape)
            return f, (J.reshape(-1, 3) @ R0t).reshape(J.shape)
        a0 = self.object_rotation[:, None] if self.object_rotation.dim() == 1 else self.object_rotation
        c, s = torch.cos(a0)[..., None], torch.sin(a0)[..., None]
        Jx, Jy = J[..., 0], J[..., 1]
        return f, torch.stack((c * Jx - s * Jy, s * Jx + c * Jy, J[..., 2]), -1)

    def _autograd_twist_jacobian(self, position: Tensor, orientation: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`twist_jacobian` by autograd of :meth:`from_pose` at a zero twist."""
        spatial = self.system.spatial_dim
        n_twist = 6 if spatial == 3 else 3

        def perturbed(delta: Tensor) -> Tensor:
            if spatial == 3:
                R = orientation + skew(delta[..., 3:]) @ orientation
                return self.from_pose(position + delta[..., :3], R)
            return self.from_pose(position + delta[..., :2], orientation + delta[..., 2])

        # Steps are independent, so one reverse pass per residual component gives that row of
        # every J_t at once; the passes are batched (vmap over the backward of plain torch ops,
        # never through the kinematics).
        like = dict(dtype=position.dtype, device=position.device)
        with torch.enable_grad():
            delta = torch.zeros(*position.shape[:-1], n_twist, **like, requires_grad=True)
            f = perturbed(delta)
            eye = torch.eye(self.dim, **like)
            onehots = eye.reshape(self.dim, *([1] * (f.dim() - 1)), self.dim).expand(self.dim, *f.shape)
            rows = torch.autograd.grad(f, delta, onehots, is_grads_batched=True)[0]  # (dim, B, T, n_twist)
        return f.detach(), torch.movedim(rows, 0, -2)


def _part_counts(residuals: list[PoseResidual]) -> dict[str, int]:
    """:meth:`PoseResidual.problem_counts` of several residuals, named ``residuals[i].input``."""
    return {f"residuals[{i}].{name}": n for i, r in enumerate(residuals) for name, n in r.problem_counts().items()}


def _shared_robot(residuals: list[PoseResidual]) -> Robot:
    """The one robot of several residuals (their kinematics are then computed once)."""
    if not residuals:
        raise ValueError("residuals must hold at least one residual")
    robot = residuals[0].robot
    if any(r.robot is not robot for r in residuals):
        raise ValueError("residuals must share one robot object")
    return robot


def _poses(residuals: list[PoseResidual], q: Tensor) -> list[Tensor]:
    """Each residual at ``q``, from one forward-kinematics pass."""
    pose = residuals[0].robot.fk(q, check=False)
    return [r.from_pose(*pose) for r in residuals]


def _twist_jacobians(residuals: list[PoseResidual], q: Tensor) -> tuple[list[Tensor], list[Tensor], Tensor]:
    """Each residual ``(B, T, dim_n)`` and its twist Jacobian ``(B, T, dim_n, 6 or 3)`` at ``q``,
    and the robot's Jacobian ``(B, T, 6 or 3, D)``, from one kinematics-and-Jacobian pass: the
    callers combine the twist Jacobians first and multiply by the robot's once."""
    position, orientation, J_robot = residuals[0].robot.fk_jacobian(q, check=False)
    fs, Js = zip(*(r.twist_jacobian(position, orientation) for r in residuals))
    return list(fs), list(Js), J_robot


class SelectedResidual:
    """At each step ``t`` the residual of system ``index[t]`` (winner-takes-all, paper eq. 6).

    Args:
        residuals: one :class:`PoseResidual` per system, all of one tangent dimension.
        index: the system used at each step, ``(T,)`` long.
    """

    def __init__(self, residuals: list[PoseResidual], index: Tensor):
        dims = {r.dim for r in residuals}
        if len(dims) != 1:
            raise ValueError(f"residuals must share one tangent dimension to be selected per step, got {sorted(dims)}")
        index = torch.as_tensor(index, dtype=torch.long)
        if index.dim() != 1 or bool((index < 0).any()) or bool((index >= len(residuals)).any()):
            raise ValueError(f"index must be a (T,) tensor of values in [0, {len(residuals)}), got {index.tolist()}")
        _shared_robot(residuals)
        self.residuals = residuals
        self.index = index
        self.dim = dims.pop()
        # Only systems selected at some step are evaluated.
        used, self._local = torch.unique(index, return_inverse=True)
        self._used = [residuals[i] for i in used.tolist()]

    def _pick(self, stacked: Tensor) -> Tensor:
        """``(N_used, B, T, ...)`` -> ``(B, T, ...)``, system ``index[t]`` at step ``t``."""
        steps = torch.arange(stacked.shape[2], device=stacked.device)
        return stacked[self._local.to(stacked.device), :, steps].transpose(0, 1)

    def take(self, index: Tensor) -> SelectedResidual:
        """The residual of problems ``index``."""
        return SelectedResidual([r.take(index) for r in self.residuals], self.index)

    def problem_counts(self) -> dict[str, int]:
        return _part_counts(self.residuals)

    def __call__(self, q: Tensor) -> Tensor:
        return self._pick(torch.stack(_poses(self._used, q)))

    def jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        fs, Js, J_robot = _twist_jacobians(self._used, q)
        return self._pick(torch.stack(fs)), self._pick(torch.stack(Js)) @ J_robot  # one product: the selected rows


class StackedResidual:
    """Every system's residual at once, concatenated (fusion; :meth:`torchgeom.Skill.residual`
    pools the systems' precisions).

    With the block-diagonal precision of the systems' precisions, the cost is
    ``sum_n ||f_n||^2_{Q_n}``: each system weighted by how consistent the demonstrations
    were in it (paper, sec. V).
    """

    def __init__(self, residuals: list[PoseResidual]):
        _shared_robot(residuals)
        self.residuals = residuals
        self.dim = sum(r.dim for r in residuals)

    def take(self, index: Tensor) -> StackedResidual:
        """The residual of problems ``index``."""
        return StackedResidual([r.take(index) for r in self.residuals])

    def problem_counts(self) -> dict[str, int]:
        return _part_counts(self.residuals)

    def __call__(self, q: Tensor) -> Tensor:
        return torch.cat(_poses(self.residuals, q), -1)

    def jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        fs, Js, J_robot = _twist_jacobians(self.residuals, q)
        return torch.cat(fs, -1), torch.cat(Js, -2) @ J_robot  # the systems' rows stacked, then one product
