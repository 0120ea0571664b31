"""Coordinate systems: behaviours no other test pinned down (found by mutation testing)."""

from __future__ import annotations

import pytest
import torch

from torchgeom import systems_2d, systems_3d
from torchgeom.coordinates import Cartesian2D, Cartesian3D, Cylindrical, Polar, Spherical

ALL = systems_3d() + systems_2d()


@pytest.mark.parametrize("system", ALL, ids=lambda s: f"{s.spatial_dim}d-{s.name}")
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_log_volume_and_singular_distance_follow_the_positions_dtype(system, dtype):
    position = torch.tensor([[0.3, -0.2, 0.25], [0.1, 0.4, -0.3]], dtype=dtype)[:, : system.spatial_dim]
    assert system.log_volume(position).dtype == dtype
    assert system.log_volume(position).shape == (2,)
    if hasattr(system, "singular_distance"):
        assert system.singular_distance(position).dtype == dtype


def test_the_systems_repr_names_their_class():
    assert [repr(s) for s in (Cartesian3D(), Cylindrical(), Spherical(), Cartesian2D(), Polar())] == [
        "Cartesian3D()", "Cylindrical()", "Spherical()", "Cartesian2D()", "Polar()",
    ]  # fmt: skip
