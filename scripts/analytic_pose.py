"""A lean pose residual with a closed-form Jacobian, for the solver benchmark (benchmark only).

``f_t = (p_t - p_ref_t, Log(R_ref_t^T R_t))`` (position error and SO(3) rotation vector) with the
exact Jacobian ``(J_v, Jr^-1(phi) R_t^T J_w)`` from the robot's geometric Jacobian
``(J_v, J_w)``, ``Jr^-1`` the inverse right Jacobian of SO(3). It is the residual of
``scripts.rcfs_reference`` in torch: the rows ``cartesian-lean`` of the benchmark show what the
solver costs when the residual's own derivatives are cheap, on the numpy reference's problem.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom.rotations import skew


def _vee(m: Tensor) -> Tensor:
    return torch.stack((m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1)


def so3_log(M: Tensor) -> Tensor:
    """Rotation vectors ``(..., 3)`` of rotations ``(..., 3, 3)`` (angles below pi)."""
    cos = ((M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    angle = torch.arccos(cos)
    small = angle < 1e-6
    scale = torch.where(small, 0.5 + angle.square() / 12, angle / (2 * torch.sin(torch.where(small, 1.0, angle))))
    return scale[..., None] * _vee(M)


def inverse_right_jacobian(phi: Tensor) -> Tensor:
    """``Jr^-1(phi) = I + [phi]x / 2 + (1/th^2 - (1 + cos th) / (2 th sin th)) [phi]x^2``, ``(..., 3, 3)``."""
    theta = torch.linalg.vector_norm(phi, dim=-1)
    small = theta < 1e-6
    t = torch.where(small, 1.0, theta)
    c = torch.where(small, 1.0 / 12 + theta.square() / 720, 1 / t**2 - (1 + torch.cos(t)) / (2 * t * torch.sin(t)))
    K = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye + 0.5 * K + c[..., None, None] * (K @ K)


class LeanPoseResidual:
    """Position and rotation-vector errors against ``(positions (T, 3), rotations (T, 3, 3))``."""

    def __init__(self, robot, positions: Tensor, rotations: Tensor):
        self.robot, self.positions, self.rotations = robot, positions, rotations

    def take(self, index: Tensor) -> LeanPoseResidual:
        return self  # references shared by every problem

    def _errors(self, position: Tensor, rotation: Tensor) -> tuple[Tensor, Tensor]:
        phi = so3_log(self.rotations.transpose(-1, -2) @ rotation)
        return torch.cat((position - self.positions, phi), -1), phi

    def __call__(self, q: Tensor) -> Tensor:
        return self._errors(*self.robot.fk(q, check=False))[0]

    def jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        position, rotation, J = self.robot.fk_jacobian(q, check=False)
        f, phi = self._errors(position, rotation)
        angular = inverse_right_jacobian(phi) @ rotation.transpose(-1, -2) @ J[..., 3:, :]
        return f, torch.cat((J[..., :3, :], angular), -2)
