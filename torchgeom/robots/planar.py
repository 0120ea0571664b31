"""Planar serial arm of revolute joints with analytic kinematics.

Joint ``i`` rotates about the z axis; the absolute angle of link ``i`` is
``theta_i = q_0 + ... + q_i``. The end effector sits at

    p = sum_i l_i (cos theta_i, sin theta_i),    angle = theta_{dof-1}.

Everything is batched over any leading dimensions of ``q``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torchgeom.checks import as_float_tensor, check_finite, check_last_dim

__all__ = ["PlanarArm"]


class PlanarArm:
    """A planar arm with ``dof`` revolute joints.

    Args:
        link_lengths: ``(dof,)`` positive lengths in metres, base to tip.
        joint_limits: optional pair ``(lower (dof,), upper (dof,))`` in radians,
            with ``lower <= upper`` element-wise.
    """

    def __init__(
        self,
        link_lengths: Sequence[float] | Tensor,
        joint_limits: tuple[Sequence[float] | Tensor, Sequence[float] | Tensor] | None = None,
    ) -> None:
        lengths = as_float_tensor("link_lengths", link_lengths).detach().to("cpu", torch.float64)
        if lengths.dim() != 1 or lengths.numel() == 0:
            raise ValueError(f"link_lengths must have shape (dof,) with dof >= 1, got {tuple(lengths.shape)}")
        check_finite("link_lengths", lengths)
        if bool((lengths <= 0).any()):
            raise ValueError(f"link_lengths must be positive, got {lengths.tolist()}")
        self._link_lengths = lengths
        self._joint_limits = None if joint_limits is None else self._parse_limits(joint_limits)

    def _parse_limits(self, joint_limits: object) -> tuple[Tensor, Tensor]:
        if not isinstance(joint_limits, (tuple, list)) or len(joint_limits) != 2:
            raise ValueError(
                f"joint_limits must be a pair (lower (dof,), upper (dof,)), got {type(joint_limits).__name__}"
            )
        lower = as_float_tensor("joint_limits[0]", joint_limits[0]).detach().to("cpu", torch.float64)
        upper = as_float_tensor("joint_limits[1]", joint_limits[1]).detach().to("cpu", torch.float64)
        for name, bound in (("joint_limits[0]", lower), ("joint_limits[1]", upper)):
            if tuple(bound.shape) != (self.dof,):
                raise ValueError(f"{name} must have shape ({self.dof},), got {tuple(bound.shape)}")
            if bool(torch.isnan(bound).any()):
                raise ValueError(f"{name} must not hold NaN, got {bound.tolist()}")
        if bool((lower > upper).any()):
            raise ValueError(
                f"joint_limits must satisfy lower <= upper, got lower {lower.tolist()}, upper {upper.tolist()}"
            )
        return lower, upper

    @property
    def dof(self) -> int:
        """Number of joints."""
        return self._link_lengths.numel()

    @property
    def link_lengths(self) -> Tensor:
        """``(dof,)`` float64 link lengths (a copy)."""
        return self._link_lengths.clone()

    @property
    def joint_limits(self) -> tuple[Tensor, Tensor] | None:
        """``(lower (dof,), upper (dof,))`` float64 in radians, or ``None`` if unlimited."""
        if self._joint_limits is None:
            return None
        return self._joint_limits[0].clone(), self._joint_limits[1].clone()

    def __repr__(self) -> str:
        return f"PlanarArm(link_lengths={self._link_lengths.tolist()})"

    def _prepare(self, q: object, check: bool) -> tuple[Tensor, Tensor]:
        """Validate ``q`` (..., dof); return it and the link lengths in its dtype/device."""
        if check:
            q = as_float_tensor("q", q)
            check_last_dim("q", q, self.dof, "joint angles")
            check_finite("q", q)
        return q, self._link_lengths.to(dtype=q.dtype, device=q.device)

    def _link_vectors(self, q: Tensor, lengths: Tensor) -> tuple[Tensor, Tensor]:
        """Absolute angles ``(..., dof)`` and link vectors ``(..., dof, 2)``."""
        theta = torch.cumsum(q, dim=-1)
        vectors = lengths.unsqueeze(-1) * torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)
        return theta, vectors

    def fk(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor]:
        """End-effector pose.

        Args:
            q: ``(..., dof)`` joint angles in radians.
            check: validate ``q`` (turn off inside batched solvers).

        Returns:
            position ``(..., 2)`` and angle ``(...,)`` (the sum of the joint angles).
        """
        q, lengths = self._prepare(q, check)
        theta, vectors = self._link_vectors(q, lengths)
        return vectors.sum(dim=-2), theta[..., -1]

    def jacobian(self, q: Tensor, *, check: bool = True) -> Tensor:
        """Analytic Jacobian of ``(x, y, angle)`` with respect to ``q``.

        Args:
            q: ``(..., dof)`` joint angles in radians.
            check: validate ``q``.

        Returns:
            ``(..., 3, dof)``; column ``j`` is ``(-sum_{i>=j} l_i sin theta_i,
            sum_{i>=j} l_i cos theta_i, 1)``.
        """
        return self.fk_jacobian(q, check=check)[2]

    def fk_jacobian(self, q: Tensor, *, check: bool = True) -> tuple[Tensor, Tensor, Tensor]:
        """``fk`` and ``jacobian`` from one pass: position ``(..., 2)``, angle ``(...)``, ``(..., 3, dof)``."""
        q, lengths = self._prepare(q, check)
        theta, vectors = self._link_vectors(q, lengths)
        # Suffix sums over links i >= j: the part of the arm moved by joint j.
        tail = torch.flip(torch.cumsum(torch.flip(vectors, dims=(-2,)), dim=-2), dims=(-2,))
        jac = torch.stack((-tail[..., 1], tail[..., 0], torch.ones_like(q)), dim=-2)
        return tail[..., 0, :], theta[..., -1], jac

    def link_positions(self, q: Tensor, *, check: bool = True) -> Tensor:
        """Base, joint and end-point positions, for plotting.

        Args:
            q: ``(..., dof)`` joint angles in radians.
            check: validate ``q``.

        Returns:
            ``(..., dof + 1, 2)``: the base at the origin, then the end of each link.
        """
        q, lengths = self._prepare(q, check)
        _, vectors = self._link_vectors(q, lengths)
        points = torch.cumsum(vectors, dim=-2)
        return torch.cat((torch.zeros_like(points[..., :1, :]), points), dim=-2)
