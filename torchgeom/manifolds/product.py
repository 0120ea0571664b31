"""Cartesian products of manifolds: Log and Exp act block-wise (paper, eq. 9)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torchgeom.manifolds.base import Manifold


class Product(Manifold):
    """``M_1 x ... x M_k``; points and tangent vectors are the factors' concatenated.

    Args:
        factors: the manifolds, in the order of their coordinates.
    """

    def __init__(self, factors: Sequence[Manifold]):
        factors = tuple(factors)
        if not factors or not all(isinstance(f, Manifold) for f in factors):
            raise ValueError(f"factors must be a non-empty sequence of Manifold, got {factors!r}")
        self.factors = factors
        self.dim = sum(f.dim for f in factors)
        self.ambient_dim = sum(f.ambient_dim for f in factors)
        self._ambient = _offsets([f.ambient_dim for f in factors])
        self._tangent = _offsets([f.dim for f in factors])

    def split_point(self, x: Tensor) -> list[Tensor]:
        """Factor points of ``x (..., ambient_dim)``."""
        return [x[..., a:b] for a, b in self._ambient]

    def split_tangent(self, v: Tensor) -> list[Tensor]:
        """Factor tangent vectors of ``v (..., dim)``."""
        return [v[..., a:b] for a, b in self._tangent]

    def tangent_slice(self, i: int) -> slice:
        """The slice of factor ``i`` in tangent coordinates."""
        return slice(*self._tangent[i])

    def _log(self, x: Tensor, base: Tensor) -> Tensor:
        pairs = zip(self.factors, self.split_point(x), self.split_point(base))
        return torch.cat([f._log(xi, bi) for f, xi, bi in pairs], -1)

    def _exp(self, v: Tensor, base: Tensor) -> Tensor:
        pairs = zip(self.factors, self.split_tangent(v), self.split_point(base))
        return torch.cat([f._exp(vi, bi) for f, vi, bi in pairs], -1)

    def _project(self, name: str, x: Tensor) -> Tensor:
        parts = zip(self.factors, self.split_point(x), self._ambient)
        return torch.cat([f._project(f"{name}[..., {a}:{b}]", xi) for f, xi, (a, b) in parts], -1)

    def _check_base(self, name: str, base: Tensor) -> Tensor:
        parts = zip(self.factors, self.split_point(base), self._ambient)
        return torch.cat([f._check_base(f"{name}[..., {a}:{b}]", bi) for f, bi, (a, b) in parts], -1)

    def origin(self, dtype: torch.dtype = torch.float64, device: torch.device | None = None) -> Tensor:
        return torch.cat([f.origin(dtype, device) for f in self.factors], -1)

    def __repr__(self) -> str:
        return " x ".join(repr(f) for f in self.factors).join(("Product(", ")"))


def _offsets(sizes: list[int]) -> list[tuple[int, int]]:
    ends = torch.tensor(sizes).cumsum(0).tolist()
    return [(end - size, end) for size, end in zip(sizes, ends)]
