"""Coordinate systems: hand-computed values, invariances, round trips, gradients, bad input."""

import math

import pytest
import torch

from torchgeom import Cartesian2D, Cartesian3D, Cylindrical, Polar, Spherical, systems_2d, systems_3d
from torchgeom.rotations import approach_frame, quaternion_to_matrix, rot_z, rotation_error

F64 = torch.float64


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _rotations(n: int, g: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, dtype=F64, generator=g)
    return quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


def _pointing(direction: torch.Tensor, twist: torch.Tensor) -> torch.Tensor:
    """Gripper frames whose approach (z) axis is ``-direction``."""
    return approach_frame(-direction, twist)


def test_cylindrical_hand_computed_values():
    cyl = Cylindrical()
    x = cyl.encode(torch.tensor([0.3, 0.4, 0.2], dtype=F64), torch.eye(3, dtype=F64))
    angle, radius_height, _ = cyl.manifold.split_point(x)
    assert torch.allclose(angle, torch.tensor([0.6, 0.8], dtype=F64))
    origin = cyl.manifold.factors[0].origin()
    assert cyl.manifold.factors[0].log(angle, origin).item() == pytest.approx(math.atan2(0.4, 0.3), abs=1e-14)
    assert torch.allclose(radius_height, torch.tensor([0.5, 0.2], dtype=F64))


def test_gripper_pointing_at_the_axis_has_one_orientation_at_every_angle():
    cyl = Cylindrical()
    phi = torch.linspace(-math.pi, math.pi, 13, dtype=F64)
    radial = torch.stack((torch.cos(phi), torch.sin(phi), torch.zeros_like(phi)), -1)
    position = 0.3 * radial + torch.tensor([0.0, 0.0, 0.1], dtype=F64)
    rotation = _pointing(radial, torch.full_like(phi, 0.4))
    quat = cyl.manifold.split_point(cyl.encode(position, rotation))[2]
    q_manifold = cyl.manifold.factors[2]
    assert q_manifold.dist(quat, quat[0]).max() < 1e-12
    # ... whereas in Cartesian coordinates the same poses spread over all headings.
    cart = Cartesian3D()
    quat_cart = cart.manifold.split_point(cart.encode(position, rotation))[1]
    assert q_manifold.dist(quat_cart, quat_cart[0]).max() > 1.0


def test_spherical_hand_computed_values_and_pointing_invariance():
    sph = Spherical()
    x = sph.encode(torch.tensor([0.0, 0.0, 2.0], dtype=F64), torch.eye(3, dtype=F64))
    direction, radius, quat = sph.manifold.split_point(x)
    assert torch.allclose(direction, torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    assert radius.item() == 2.0
    assert torch.allclose(quat.abs(), torch.tensor([1.0, 0, 0, 0], dtype=F64))  # base frame is I at +z
    # Any gripper pointing at the centre has its approach axis along -z of the base frame.
    g = _gen(1)
    n = torch.nn.functional.normalize(
        torch.randn(200, 3, dtype=F64, generator=g) + torch.tensor([0, 0, 1.5], dtype=F64), dim=-1
    )
    R = _pointing(n, 2 * math.pi * torch.rand(200, dtype=F64, generator=g))
    local = quaternion_to_matrix(sph.manifold.split_point(sph.encode(0.2 * n, R))[2])
    assert torch.allclose(local[..., :, 2], torch.tensor([0.0, 0.0, -1.0], dtype=F64).expand(200, 3), atol=1e-12)


def test_polar_hand_computed_values_and_pointing_invariance():
    pol = Polar()
    x = pol.encode(torch.tensor([0.0, 2.0], dtype=F64), torch.tensor(math.pi / 2, dtype=F64))
    assert torch.allclose(x, torch.tensor([0.0, 1.0, 2.0, 1.0, 0.0], dtype=F64), atol=1e-15)
    phi = torch.linspace(-3.0, 3.0, 11, dtype=F64)
    pos = 0.5 * torch.stack((torch.cos(phi), torch.sin(phi)), -1)
    rel = pol.manifold.split_point(pol.encode(pos, phi + math.pi))[2]  # heading at the object
    assert torch.allclose(rel, torch.tensor([-1.0, 0.0], dtype=F64).expand(11, 2), atol=1e-12)
    cart = Cartesian2D().encode(torch.tensor([1.0, 2.0], dtype=F64), torch.tensor(0.25, dtype=F64))
    assert torch.allclose(cart, torch.tensor([1.0, 2.0, math.cos(0.25), math.sin(0.25)], dtype=F64))


@pytest.mark.parametrize("system", systems_3d(), ids=lambda s: s.name)
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_decode_inverts_encode_3d(system, batch):
    g = _gen(2)
    n = math.prod(batch)
    p = (torch.randn(n, 3, dtype=F64, generator=g) + torch.tensor([0, 0, 2.0], dtype=F64)).reshape(*batch, 3)
    R = _rotations(n, g).reshape(*batch, 3, 3)
    x = system.encode(p, R)
    assert x.shape == (*batch, system.manifold.ambient_dim)
    p2, R2 = system.decode(x)
    assert torch.allclose(p2, p, atol=1e-12)
    assert rotation_error(R2, R).max() < 1e-12


@pytest.mark.parametrize("system", systems_2d(), ids=lambda s: s.name)
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_decode_inverts_encode_2d(system, batch):
    g = _gen(3)
    p = torch.randn(*batch, 2, dtype=F64, generator=g)
    a = 3 * torch.rand(batch, dtype=F64, generator=g) - 1.5
    p2, a2 = system.decode(system.encode(p, a))
    assert torch.allclose(p2, p, atol=1e-12)
    assert torch.allclose(torch.remainder(a2 - a + math.pi, 2 * math.pi) - math.pi, torch.zeros_like(a), atol=1e-12)


def test_encode_broadcasts_one_rotation_over_positions():
    x = Cylindrical().encode(torch.randn(5, 3, dtype=F64, generator=_gen(4)) + 1.0, torch.eye(3, dtype=F64))
    assert x.shape == (5, 8)


@pytest.mark.parametrize("system", systems_3d(), ids=lambda s: s.name)
def test_encode_gradcheck_3d(system):
    g = _gen(5)
    p = (torch.randn(3, dtype=F64, generator=g) + torch.tensor([0.3, 0.2, 0.5], dtype=F64)).requires_grad_(True)
    R = _rotations(1, g)[0].requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: system.encode(a, b, check=False), (p, R))


@pytest.mark.parametrize("system", systems_2d(), ids=lambda s: s.name)
def test_encode_gradcheck_2d(system):
    p = torch.tensor([0.3, -0.4], dtype=F64, requires_grad=True)
    a = torch.tensor(2.0, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, y: system.encode(x, y, check=False), (p, a))


def test_float32_follows_input():
    x = Spherical().encode(torch.tensor([0.1, 0.2, 0.3]), torch.eye(3))
    assert x.dtype == torch.float32


@pytest.mark.parametrize(
    ("system", "position", "orientation", "error", "match"),
    [
        (Cylindrical(), [0.0, 0.0, 0.3], torch.eye(3, dtype=F64), ValueError, "radius"),
        (Spherical(), [0.0, 0.0, 0.0], torch.eye(3, dtype=F64), ValueError, "radius"),
        (Spherical(), [0.0, 0.0, -0.3], torch.eye(3, dtype=F64), ValueError, "antipode"),
        (Polar(), [0.0, 0.0], torch.tensor(0.0, dtype=F64), ValueError, "radius"),
        (Cartesian3D(), [0.1, 0.2], torch.eye(3, dtype=F64), ValueError, r"position must have shape \(\.\.\., 3\)"),
        (
            Cartesian3D(),
            [0.1, 0.2, 0.3],
            2 * torch.eye(3, dtype=F64),
            ValueError,
            "rotation must hold rotation matrices",
        ),
        (Cartesian3D(), [0.1, float("nan"), 0.3], torch.eye(3, dtype=F64), ValueError, "position must be finite"),
        (Cartesian3D(), [0.1, 0.2, 0.3], torch.eye(3, dtype=torch.float32), TypeError, "rotation must have the dtype"),
        (Cartesian2D(), [0.1, 0.2], torch.tensor(float("inf"), dtype=F64), ValueError, "angle must be finite"),
        (
            Cylindrical(),
            torch.ones(4, 3, dtype=F64),
            torch.eye(3, dtype=F64).expand(5, 3, 3),
            ValueError,
            "must broadcast",
        ),
    ],
)
def test_bad_input_raises_naming_the_argument(system, position, orientation, error, match):
    position = torch.as_tensor(position, dtype=F64)
    with pytest.raises(error, match=match):
        system.encode(position, orientation)


def test_unchecked_singular_pose_stays_local():
    """Inside a batched solve a zero radius must not spread to the other poses."""
    p = torch.tensor([[0.0, 0.0, 0.2], [0.3, 0.1, 0.2]], dtype=F64)
    x = Cylindrical().encode(p, torch.eye(3, dtype=F64), check=False)
    assert not torch.isfinite(x[0]).all()
    assert torch.isfinite(x[1]).all()
    assert torch.allclose(rot_z(x[1, 0], x[1, 1]).T @ p[1], torch.tensor([x[1, 2].item(), 0.0, 0.2], dtype=F64))


def test_log_volume_values():
    p = torch.tensor([0.3, 0.4, 1.2], dtype=F64)
    assert Cartesian3D().log_volume(p).item() == 0.0
    assert Cylindrical().log_volume(p).item() == pytest.approx(math.log(0.5))
    assert Spherical().log_volume(p).item() == pytest.approx(2 * math.log(1.3))
    assert Polar().log_volume(p[:2]).item() == pytest.approx(math.log(0.5))
