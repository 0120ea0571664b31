"""The Euclidean space R^d: ``Log_mu(x) = x - mu``, ``Exp_mu(v) = mu + v`` (paper, eq. 1)."""

from __future__ import annotations

import torch
from torch import Tensor

from torchgeom.manifolds.base import Manifold


class Euclidean(Manifold):
    """``R^d``; tangent and ambient coordinates coincide (``dim == ambient_dim == d``)."""

    def __init__(self, d: int):
        if not isinstance(d, int) or d < 1:
            raise ValueError(f"d must be a positive int, got {d!r}")
        self.dim = d
        self.ambient_dim = d

    def _log(self, x: Tensor, base: Tensor) -> Tensor:
        return x - base

    def _exp(self, v: Tensor, base: Tensor) -> Tensor:
        return base + v

    def origin(self, dtype: torch.dtype = torch.float64, device: torch.device | None = None) -> Tensor:
        return torch.zeros(self.dim, dtype=dtype, device=device)
