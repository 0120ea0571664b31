"""Unit quaternions ``(w, x, y, z)``: the sphere S^3 with ``q`` and ``-q`` identified."""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom.manifolds.sphere import Sphere


def _hemisphere(q: Tensor, ref: Tensor) -> Tensor:
    """``q`` or ``-q``, whichever has a non-negative dot product with ``ref``."""
    sign = torch.where((q * ref).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q)
    return q * sign


class UnitQuaternion(Sphere):
    """Rotations as unit quaternions ``(w, x, y, z)`` on ``S^3`` (``dim = 3``, ``ambient_dim = 4``).

    The origin is the identity ``(1, 0, 0, 0)`` and its tangent basis ``e_x, e_y, e_z``.
    ``Log_mu(x)`` first picks the sign of ``x`` with ``mu . x >= 0``, so results do not
    depend on the sign of ``x``; ``mu`` itself is taken with ``w >= 0``, so the transported
    basis is defined at every rotation (the antipode of the origin is the origin again).
    Distances are geodesic on ``S^3``: half the rotation angle, as in the paper.
    """

    def __init__(self) -> None:
        super().__init__(3)

    def _log(self, x: Tensor, base: Tensor) -> Tensor:
        base = _hemisphere(base, self._origin.to(base))
        return super()._log(_hemisphere(x, base), base)

    def _exp(self, v: Tensor, base: Tensor) -> Tensor:
        return super()._exp(v, _hemisphere(base, self._origin.to(base)))

    def basis(self, base: Tensor, check: bool = True) -> Tensor:
        if check:
            base = self.check_point(base, "base")
        return super().basis(_hemisphere(base, self._origin.to(base)), check=False)

    def _check_base(self, name: str, base: Tensor) -> Tensor:
        return base

    def __repr__(self) -> str:
        return "UnitQuaternion()"
