"""How strongly the plan's feedback corrects the hand, per direction: the minimal intervention
principle made a number.

A hand displaced by ``dx`` (m) with its orientation kept is, to first order, the joint deviation
``dq = J^+ [dx; 0]`` (``J (6, D)`` the hand's Jacobian at the planned state, linear rows first;
``J^+`` its Moore-Penrose inverse: the least joint motion that does it). The feedback
``du = K dq`` moves the hand at ``J_p du`` (``J_p`` the linear rows), so

    S = -J_p K J^+ [I; 0]       (3 x 3, 1/s)

is the hand's corrective velocity per metre of displacement: ``d^T S d`` along a unit direction
``d`` is the share of a displacement along ``d`` taken back per second (``dt d^T S d`` per step; 0:
left alone, ``1 / dt``: corrected within the step).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["hand_stiffness", "directional_stiffness", "cylindrical_directions"]


def hand_stiffness(gains: Tensor, jacobian: Tensor) -> Tensor:
    """``S = -J_p K J^+ [I; 0]``: gains ``K (..., D, D)`` and hand Jacobians ``J (..., 6, D)`` at the
    planned states -> ``(..., 3, 3)`` (1/s)."""
    if gains.shape[-2:] != (gains.shape[-1],) * 2 or jacobian.shape[-2:] != (6, gains.shape[-1]):
        raise ValueError(
            f"gains must be (..., D, D) and jacobian (..., 6, D), got {tuple(gains.shape)} and {tuple(jacobian.shape)}"
        )
    displacement = torch.linalg.pinv(jacobian)[..., :3]  # (..., D, 3): dq per metre, orientation kept
    return -jacobian[..., :3, :] @ gains @ displacement


def directional_stiffness(stiffness: Tensor, directions: Tensor) -> Tensor:
    """``d^T S d`` of stiffnesses ``S (..., 3, 3)`` along unit directions ``(..., k, 3)`` -> ``(..., k)``."""
    return torch.einsum("...ki,...ij,...kj->...k", directions, stiffness, directions)


def cylindrical_directions(hand: Tensor, origin: Tensor, rotation: Tensor) -> Tensor:
    """The radial, azimuthal and vertical unit directions ``(..., 3, 3)`` (rows, in the base frame) at
    hand positions ``(..., 3)`` of the cylinder whose axis is the z axis of the frame at ``origin
    (..., 3)`` with ``rotation (..., 3, 3)`` (the object's cylindrical coordinate system)."""
    local = ((hand - origin).unsqueeze(-2) @ rotation).squeeze(-2)  # R^T (p - o)
    radial = torch.nn.functional.pad(local[..., :2], (0, 1))
    radial = radial / torch.linalg.vector_norm(radial, dim=-1, keepdim=True)
    vertical = torch.zeros_like(radial)
    vertical[..., 2] = 1.0
    azimuthal = torch.linalg.cross(vertical, radial)
    local_axes = torch.stack((radial, azimuthal, vertical), -2)  # (..., 3, 3) rows in the frame
    return local_axes @ rotation.transpose(-1, -2)  # each row d -> R d
