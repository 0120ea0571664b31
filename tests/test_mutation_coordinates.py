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
        "Cartesian3D()",
        "Cylindrical()",
        "Spherical()",
        "Cartesian2D()",
        "Polar()",
    ]


@pytest.mark.parametrize("system", systems_3d(), ids=lambda s: s.name)
def test_one_position_broadcasts_against_a_batch_of_rotations(system):
    """``(3,)`` position with ``(4, 3, 3)`` rotations: four points, one per rotation."""
    from torchgeom.rotations import quaternion_to_matrix

    g = torch.Generator().manual_seed(0)
    quaternion = torch.randn(4, 4, dtype=torch.float64, generator=g)
    rotations = quaternion_to_matrix(quaternion / quaternion.norm(dim=-1, keepdim=True))
    position = torch.tensor([0.3, -0.2, 0.25], dtype=torch.float64)
    x = system.encode(position, rotations)
    assert x.shape == (4, system.manifold.ambient_dim)
    for i in range(4):
        torch.testing.assert_close(x[i], system.encode(position, rotations[i]), rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "system", [Cylindrical(min_radius=0.5), Spherical(min_radius=0.5), Polar(min_radius=0.5)], ids=lambda s: s.name
)
def test_min_radius_itself_is_accepted_and_below_is_refused(system):
    """Radius exactly ``min_radius`` (0.5, exact in binary) encodes; just below raises."""
    rotation = torch.eye(3, dtype=torch.float64) if system.spatial_dim == 3 else torch.tensor(0.0, dtype=torch.float64)
    at = torch.tensor([0.5, 0.0, 0.0], dtype=torch.float64)[: system.spatial_dim]
    assert torch.isfinite(system.encode(at, rotation)).all()
    with pytest.raises(ValueError, match="position has radius"):
        system.encode(at * (1 - 1e-12), rotation)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("system", ALL, ids=lambda s: f"{s.spatial_dim}d-{s.name}")
def test_an_orientation_given_as_python_numbers_takes_the_positions_dtype(system, dtype):
    """A Python float angle (2D) or nested-list rotation (3D) encodes as the same tensor would."""
    position = torch.tensor([0.3, -0.2, 0.25], dtype=dtype)[: system.spatial_dim]
    if system.spatial_dim == 3:
        plain = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        tensor = torch.tensor(plain, dtype=dtype)
    else:
        plain, tensor = 0.3, torch.tensor(0.3, dtype=dtype)
    x = system.encode(position, plain)
    assert x.dtype == dtype
    torch.testing.assert_close(x, system.encode(position, tensor), rtol=0, atol=0)


@pytest.mark.parametrize("system", systems_2d(), ids=lambda s: s.name)
def test_planar_positions_and_angles_of_batches_that_do_not_broadcast_are_refused(system):
    with pytest.raises(ValueError, match=r"position, angle must broadcast, got position \(3,\), angle \(4,\)"):
        system.encode(torch.full((3, 2), 0.5, dtype=torch.float64), torch.zeros(4, dtype=torch.float64))
