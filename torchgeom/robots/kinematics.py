"""A fused batched forward-kinematics-plus-Jacobian kernel for serial chains.

pytorch-kinematics parses the URDF; :class:`ChainKernel` compiles its serial chain into
one constant ``3 x 11`` matrix per movable joint, so that a joint costs one GEMM and a
few element-wise operations on the whole batch. With ``(R, p)`` the pose of the frame
before joint ``i``, ``(Rc, pc)`` the fixed transform from that frame to the joint and
``a`` its axis (in the joint frame), a revolute joint turns by
``Rot(a, q) = a a^T + cos q (I - a a^T) + sin q [a]x``, so::

    R @ [Rc a a^T | Rc (I - a a^T) | Rc [a]x | pc | Rc a] = [X0 | X1 | X2 | dp | z]
    R' = X0 + cos q X1 + sin q X2,   p' = p + dp,   z = world axis of the joint,

and the geometric Jacobian of the end point ``p_e`` has the columns ``(z x (p_e - p'), z)``
(revolute) or ``(z, 0)`` (prismatic). Fixed joints fold into the next constant matrix.
All operations are plain differentiable torch operations in the dtype and device of ``q``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:
    import pytorch_kinematics as pk

__all__ = ["ChainKernel"]

_REVOLUTE, _PRISMATIC = 1, 2  # pytorch-kinematics' joint type indices


def _skew(a: Tensor) -> Tensor:
    x, y, z = a.tolist()
    return torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=a.dtype)


class ChainKernel:
    """Forward kinematics and geometric Jacobian of a pytorch-kinematics serial chain.

    Args:
        chain: a ``pytorch_kinematics.SerialChain`` (its offsets are read in float64).

    The compiled constants are cached per ``(dtype, device)``.
    """

    def __init__(self, chain: pk.SerialChain) -> None:
        offsets = chain._static_offsets.detach().to(torch.float64).cpu()  # (frames, 4, 4)
        types = chain.joint_type_indices.tolist()
        joint_of = chain.joint_indices.tolist()
        axes = chain.axes.detach().to(torch.float64).cpu()
        parents = chain._direct_parent_idx.tolist()
        if any(parent != frame - 1 for frame, parent in enumerate(parents)):
            raise ValueError("ChainKernel needs a serial chain (every frame the child of the previous one)")
        prefix = torch.eye(4, dtype=torch.float64)
        blocks, kinds = [], []
        for frame, kind in enumerate(types):
            prefix = prefix @ offsets[frame]
            if kind not in (_REVOLUTE, _PRISMATIC):
                continue
            if joint_of[frame] != len(blocks):
                raise ValueError("ChainKernel needs the joints numbered base to tip")
            a = axes[joint_of[frame]]
            a = a / torch.linalg.vector_norm(a)
            Rc, pc = prefix[:3, :3], prefix[:3, 3]
            outer = torch.outer(a, a)
            eye = torch.eye(3, dtype=torch.float64)
            blocks.append(torch.cat((Rc @ outer, Rc @ (eye - outer), Rc @ _skew(a), pc[:, None], (Rc @ a)[:, None]), 1))
            kinds.append(kind)
            prefix = torch.eye(4, dtype=torch.float64)
        self._blocks = torch.stack(blocks) if blocks else torch.zeros(0, 3, 11, dtype=torch.float64)  # (D, 3, 11)
        self._tool = prefix[:3].clone()  # (3, 4): [R_tool | p_tool] from the last joint to the end link
        self._revolute = torch.tensor([k == _REVOLUTE for k in kinds])
        self.kinds = tuple("revolute" if k == _REVOLUTE else "prismatic" for k in kinds)
        self._cache: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor, Tensor]] = {}

    @property
    def dof(self) -> int:
        return len(self.kinds)

    def _constants(self, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
        key = (dtype, device)
        if key not in self._cache:
            self._cache[key] = (
                self._blocks.to(dtype=dtype, device=device),
                self._tool.to(dtype=dtype, device=device),
                self._revolute.to(device=device),
            )
        return self._cache[key]

    def __call__(self, q: Tensor, jacobian: bool = True) -> tuple[Tensor, Tensor, Tensor | None]:
        """End-link pose and geometric Jacobian of ``q (N, D)``.

        Returns:
            position ``(N, 3)``, rotation ``(N, 3, 3)`` and, if ``jacobian``, the
            Jacobian ``(N, 6, D)`` (linear rows, then angular rows, base frame); else None.
        """
        blocks, tool, revolute = self._constants(q.dtype, q.device)
        n = q.shape[0]
        # Rotations are kept as L (3, 3N) with L[j, 3n + i] = R[n, i, j]: then R @ M for a
        # constant M is the one GEMM M^T @ L, and its column blocks are contiguous rows.
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        L = eye[:, None, :].expand(3, n, 3).reshape(3, 3 * n)
        spread = lambda x: x.T[:, :, None].expand(-1, n, 3).reshape(x.shape[1], 3 * n)  # noqa: E731  (D, 3N)
        c, s = spread(torch.cos(q)), spread(torch.sin(q))
        p = torch.zeros(n, 3, dtype=q.dtype, device=q.device)
        axes, origins = [], []
        for i, kind in enumerate(self.kinds):
            X = blocks[i].T @ L  # (11, 3N)
            z = X[10].view(n, 3)
            p = p + X[9].view(n, 3)
            if kind == "revolute":
                L = torch.addcmul(torch.addcmul(X[0:3], c[i], X[3:6]), s[i], X[6:9])
            else:
                L = X[0:3] + X[3:6]  # Rc (aa^T + I - aa^T) = Rc
                p = p + q[:, i, None] * z
            axes.append(z)
            origins.append(p)
        end = tool.T @ L  # (4, 3N)
        position = p + end[3].view(n, 3)
        rotation = end[:3].view(3, n, 3).permute(1, 2, 0)
        if not jacobian:
            return position, rotation, None
        if not axes:
            return position, rotation, torch.zeros(n, 6, 0, dtype=q.dtype, device=q.device)
        z = torch.stack(axes, -1)  # (N, 3, D)
        o = torch.stack(origins, -1)
        linear = torch.where(revolute, torch.linalg.cross(z, position[..., None] - o, dim=-2), z)
        angular = torch.where(revolute, z, torch.zeros((), dtype=q.dtype, device=q.device))
        return position, rotation, torch.cat((linear, angular), -2)
