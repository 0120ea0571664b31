"""The closed-form twist Jacobian of pose residuals against autograd and finite differences,
in every coordinate system, with fading and per-problem object poses, at the hard rotations
(the reference itself, near-identity and near-pi relative rotations)."""

import math

import pytest
import torch

from torchgeom import Cartesian2D, Cartesian3D, Cylindrical, Polar, Spherical
from torchgeom.control.residuals import PoseResidual
from torchgeom.rotations import quaternion_to_matrix

F64, F32 = torch.float64, torch.float32
SYSTEMS_3D = [Cartesian3D(), Cylindrical(), Spherical(), Spherical(origin=torch.tensor([1.0, 0.0, 0.0]))]
SYSTEMS_2D = [Cartesian2D(), Polar()]
IDS_3D = ["cartesian", "cylindrical", "spherical", "spherical-x"]


class _NoRobot:
    """twist_jacobian needs no kinematics."""

    dof = 0


def _rotations(n, g, dtype=F64):
    q = torch.randn(n, 4, dtype=F64, generator=g)
    return quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True)).to(dtype)


def _axis_angle(axis, angle):
    """``(..., 3, 3)`` rotations about unit ``axis (..., 3)`` by ``angle (...)`` (float64 exact)."""
    K = torch.zeros(*axis.shape[:-1], 3, 3, dtype=axis.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K = K - K.transpose(-1, -2)
    return torch.linalg.matrix_exp(angle[..., None, None] * K)


def _problem_3d(system, g, B=3, T=6, fade=0.0, dtype=F64):
    p = 0.4 * torch.randn(B, T, 3, dtype=F64, generator=g)
    R = _rotations(B * T, g).reshape(B, T, 3, 3)
    means = system.encode(0.4 * torch.randn(T, 3, dtype=F64, generator=g), _rotations(T, g))
    p0 = 0.1 * torch.randn(B, 3, dtype=F64, generator=g)
    residual = PoseResidual(
        _NoRobot(), system, means.to(dtype), p0.to(dtype), _rotations(B, g, dtype), fade_length=fade
    )
    return residual, p.to(dtype), R.to(dtype)


def _problem_2d(system, g, B=3, T=6, fade=0.0, dtype=F64):
    p = torch.randn(B, T, 2, dtype=F64, generator=g)
    a = 3 * torch.randn(B, T, dtype=F64, generator=g)
    means = system.encode(torch.randn(T, 2, dtype=F64, generator=g), torch.randn(T, dtype=F64, generator=g))
    p0, a0 = 0.1 * torch.randn(B, 2, dtype=F64, generator=g), torch.randn(B, dtype=F64, generator=g)
    residual = PoseResidual(_NoRobot(), system, means.to(dtype), p0.to(dtype), a0.to(dtype), fade_length=fade)
    return residual, p.to(dtype), a.to(dtype)


def _twisted(residual, position, orientation, delta):
    """The residual at the pose moved by the base-frame twist ``delta`` (exactly: Exp on SO(3))."""
    if position.shape[-1] == 3:
        w = delta[..., 3:]
        angle = torch.linalg.vector_norm(w, dim=-1)
        axis = w / angle.clamp_min(1e-300)[..., None]
        return residual.from_pose(position + delta[..., :3], _axis_angle(axis, angle) @ orientation)
    return residual.from_pose(position + delta[..., :2], orientation + delta[..., 2])


def _finite_difference(residual, position, orientation, h=1e-4):
    """Fourth-order central differences along each twist coordinate, ``(B, T, dim, k)``."""
    k = 6 if position.shape[-1] == 3 else 3
    cols = []
    for j in range(k):
        e = torch.zeros(*position.shape[:-1], k, dtype=position.dtype)
        e[..., j] = h
        f = [_twisted(residual, position, orientation, s * e) for s in (2, 1, -1, -2)]
        cols.append((-f[0] + 8 * f[1] - 8 * f[2] + f[3]) / (12 * h))
    return torch.stack(cols, -1)


def _scaled_error(J, reference):
    return float((J - reference).abs().max() / reference.abs().max().clamp_min(1))


@pytest.mark.parametrize("fade", [0.0, 0.3])
@pytest.mark.parametrize("system", SYSTEMS_3D, ids=IDS_3D)
def test_3d_closed_form_equals_autograd_and_finite_differences(system, fade):
    residual, p, R = _problem_3d(system, torch.Generator().manual_seed(0), fade=fade)
    f, J = residual.twist_jacobian(p, R)
    f_auto, J_auto = residual._autograd_twist_jacobian(p, R)
    assert J.shape == (3, 6, residual.dim, 6)
    assert torch.equal(f, f_auto)  # the same operations give the values
    assert _scaled_error(J, J_auto) < 1e-12
    assert _scaled_error(J, _finite_difference(residual, p, R)) < 1e-8


@pytest.mark.parametrize("fade", [0.0, 0.5])
@pytest.mark.parametrize("system", SYSTEMS_2D, ids=["cartesian", "polar"])
def test_2d_closed_form_equals_autograd_and_finite_differences(system, fade):
    residual, p, a = _problem_2d(system, torch.Generator().manual_seed(1), fade=fade)
    f, J = residual.twist_jacobian(p, a)
    f_auto, J_auto = residual._autograd_twist_jacobian(p, a)
    assert J.shape == (3, 6, residual.dim, 3)
    assert torch.equal(f, f_auto)
    assert _scaled_error(J, J_auto) < 1e-12
    assert _scaled_error(J, _finite_difference(residual, p, a)) < 1e-8


@pytest.mark.parametrize("system", SYSTEMS_3D + SYSTEMS_2D, ids=IDS_3D + ["cartesian2d", "polar"])
def test_float32_closed_form_agrees_with_float64(system):
    make = _problem_3d if system.spatial_dim == 3 else _problem_2d
    r64, p64, o64 = make(system, torch.Generator().manual_seed(2), fade=0.3)
    r32, p32, o32 = make(system, torch.Generator().manual_seed(2), fade=0.3, dtype=F32)
    f32, J32 = r32.twist_jacobian(p32, o32)
    _, J64 = r64.twist_jacobian(p64, o64)
    assert J32.dtype == F32
    assert _scaled_error(J32.double(), J64) < 1e-4
    assert _scaled_error(J32, r32._autograd_twist_jacobian(p32, o32)[1]) < 1e-5


def _relative_rotation_problem(system, angles, dtype=F64):
    """Poses whose orientation differs from the reference's by ``angles`` about random axes;
    positions off the systems' singular sets."""
    g = torch.Generator().manual_seed(3)
    T = angles.numel()
    position = torch.tensor([0.3, 0.2, 0.25], dtype=F64).expand(1, T, 3)
    reference = _rotations(T, g)
    axis = torch.randn(T, 3, dtype=F64, generator=g)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    R = (_axis_angle(axis, angles) @ reference)[None]
    means = system.encode(position[0] + 0.01, reference)
    residual = PoseResidual(_NoRobot(), system, means.to(dtype), fade_length=0.2)
    return residual, position.to(dtype), R.to(dtype)


@pytest.mark.parametrize("system", SYSTEMS_3D, ids=IDS_3D)
def test_the_hard_rotations_near_identity_and_near_pi(system):
    # 0: the reference orientation itself (the Log's series branch); then near identity, and
    # near pi where the quaternion Log is about to switch hemispheres.
    angles = torch.tensor([0.0, 1e-12, 1e-8, 1e-5, 1e-2, math.pi - 1e-1, math.pi - 1e-5, math.pi - 1e-9], dtype=F64)
    residual, p, R = _relative_rotation_problem(system, angles)
    f, J = residual.twist_jacobian(p, R)
    assert torch.isfinite(J).all()
    assert _scaled_error(J, residual._autograd_twist_jacobian(p, R)[1]) < 1e-12
    # Finite differences need the Log smooth within the step: skip the last two (hemisphere switch).
    smooth = slice(0, 6)
    J_fd = _finite_difference(residual, p, R)[:, smooth]
    assert _scaled_error(J[:, smooth], J_fd) < 1e-8
    # Near pi the quaternion part is the half angle (pi/2) and its derivative still about 1:
    # d Log / d omega of the orientation block is well conditioned.
    block = J[0, 6:, residual.dim - 3 :, 3:]
    assert torch.linalg.svdvals(block).min() > 0.4


def test_float32_hard_rotations_stay_finite_and_close():
    system = Cartesian3D()
    angles = torch.tensor([0.0, 1e-7, 1e-4, math.pi - 1e-3], dtype=F64)
    r64, p64, R64 = _relative_rotation_problem(system, angles)
    r32, p32, R32 = _relative_rotation_problem(system, angles, dtype=F32)
    _, J32 = r32.twist_jacobian(p32, R32)
    assert torch.isfinite(J32).all()
    assert _scaled_error(J32.double(), r64.twist_jacobian(p64, R64)[1]) < 1e-4


class _ShiftedCartesian(Cartesian3D):
    """A user's system: not one the closed form knows, so autograd differentiates it."""

    def encode(self, position, rotation, check=True):
        return super().encode(position + torch.tensor([0.0, 0.0, 0.1], dtype=position.dtype), rotation, check)


def test_other_systems_fall_back_to_autograd():
    system = _ShiftedCartesian()
    residual, p, R = _problem_3d(system, torch.Generator().manual_seed(4))
    f, J = residual.twist_jacobian(p, R)
    assert _scaled_error(J, _finite_difference(residual, p, R)) < 1e-8


def test_spherical_direction_at_the_references_antipode_matches_autograd():
    # x = -mu on S^2: every direction is a shortest geodesic; the Log's antipodal branch.
    system = Spherical()
    g = torch.Generator().manual_seed(5)
    direction = torch.tensor([0.6, 0.0, 0.8], dtype=F64)
    means = system.encode(0.3 * direction.expand(2, 3), _rotations(2, g))
    residual = PoseResidual(_NoRobot(), system, means)
    p, R = (-0.2 * direction).expand(1, 2, 3), _rotations(2, g)[None]
    f, J = residual.twist_jacobian(p, R)
    assert torch.isfinite(J).all()
    assert torch.allclose(f[..., 0], torch.full((1, 2), math.pi, dtype=F64))
    assert _scaled_error(J, residual._autograd_twist_jacobian(p, R)[1]) < 1e-12


@pytest.mark.parametrize("fade", [0.0, 0.3])
@pytest.mark.parametrize("system", SYSTEMS_3D + SYSTEMS_2D, ids=IDS_3D + ["cartesian2d", "polar"])
def test_the_library_systems_use_the_closed_form(system, fade):
    # The comparisons above would pass vacuously if twist_jacobian fell back to autograd.
    from torchgeom.control.pose_jacobian import residual_and_jacobian

    make = _problem_3d if system.spatial_dim == 3 else _problem_2d
    residual, p, o = make(system, torch.Generator().manual_seed(6), fade=fade)
    assert residual_and_jacobian(system, residual.means, fade, p, o) is not None
    assert residual_and_jacobian(_ShiftedCartesian(), residual.means, fade, p, o) is None
