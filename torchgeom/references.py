"""Per-step references of a coordinate system: what a skill hands the solver at each step."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor


@dataclass
class References:
    """Per-step references of one coordinate system: ``means (T, ambient_dim)``, ``covs (T, dim, dim)``."""

    means: Tensor
    covs: Tensor
