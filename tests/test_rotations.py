"""Rotation conversions against scipy (an independent implementation) and closed forms."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchgeom.rotations import (
    approach_frame,
    check_rotation,
    matrix_to_quaternion,
    minimal_rotation,
    quaternion_to_matrix,
    rot_z,
    rotation_error,
)


def _random_rotations(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_matrix()


def _near_half_turns() -> np.ndarray:
    """Rotations by pi - 1e-7, pi and tiny angles about assorted axes: every Shepperd branch."""
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]], float)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = [math.pi, math.pi - 1e-7, 1e-9, 0.0]
    return np.stack([Rotation.from_rotvec(a * ax).as_matrix() for a in angles for ax in axes])


@pytest.mark.parametrize("matrices", [_random_rotations(200), _near_half_turns()], ids=["random", "singular"])
def test_matrix_to_quaternion_matches_scipy(matrices):
    q = matrix_to_quaternion(torch.from_numpy(matrices))
    xyzw = Rotation.from_matrix(matrices).as_quat()
    ref = torch.from_numpy(np.concatenate((xyzw[:, 3:], xyzw[:, :3]), 1))
    err = torch.minimum((q - ref).abs().amax(-1), (q + ref).abs().amax(-1))
    assert err.max() < 1e-12
    assert torch.allclose(q.norm(dim=-1), torch.ones(len(q), dtype=q.dtype))


def test_quaternion_to_matrix_inverts_matrix_to_quaternion():
    R = torch.from_numpy(np.concatenate((_random_rotations(100, 1), _near_half_turns())))
    assert rotation_error(quaternion_to_matrix(matrix_to_quaternion(R)), R).max() < 1e-12


def test_quaternion_to_matrix_matches_scipy():
    q = torch.randn(50, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    q = q / q.norm(dim=-1, keepdim=True)
    ref = Rotation.from_quat(torch.cat((q[:, 1:], q[:, :1]), 1).numpy()).as_matrix()
    assert np.abs(quaternion_to_matrix(q).numpy() - ref).max() < 1e-12


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1.0, math.pi - 1e-7, math.pi])
def test_matrix_to_quaternion_gradient_is_finite_and_correct(angle):
    axis = torch.tensor([1.0, -2.0, 3.0], dtype=torch.float64)
    R = torch.from_numpy(Rotation.from_rotvec((angle * axis / axis.norm()).numpy()).as_matrix()).requires_grad_(True)
    assert torch.autograd.gradcheck(matrix_to_quaternion, (R,))


def test_rot_z_and_minimal_rotation():
    a = torch.tensor([0.3, -2.0, math.pi], dtype=torch.float64)
    Rz = rot_z(torch.cos(a), torch.sin(a))
    ref = Rotation.from_euler("z", a.numpy()[:, None]).as_matrix()
    assert np.abs(Rz.numpy() - ref).max() < 1e-14
    g = torch.Generator().manual_seed(5)
    u = torch.nn.functional.normalize(torch.randn(100, 3, dtype=torch.float64, generator=g), dim=-1)
    v = torch.nn.functional.normalize(torch.randn(100, 3, dtype=torch.float64, generator=g), dim=-1)
    M = minimal_rotation(u, v)
    assert torch.allclose(M @ u[..., None], v[..., None], atol=1e-12)
    axis = torch.cross(u, v, dim=-1)
    assert torch.allclose(M @ axis[..., None], axis[..., None], atol=1e-12)  # the axis is fixed
    check_rotation("M", M)


def test_check_rotation_rejects_non_rotations():
    with pytest.raises(ValueError, match="R must hold rotation matrices"):
        check_rotation("R", torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)))
    with pytest.raises(ValueError, match=r"R must have shape \(\.\.\., 3, 3\)"):
        check_rotation("R", torch.eye(2))
    with pytest.raises(ValueError, match="R must be finite"):
        check_rotation("R", torch.full((3, 3), float("nan")))
    with pytest.raises(TypeError, match="R must be a floating-point tensor"):
        check_rotation("R", torch.eye(3, dtype=torch.int64))


def test_approach_frame_points_along_the_approach():
    g = torch.Generator().manual_seed(6)
    a = torch.nn.functional.normalize(torch.randn(100, 3, dtype=torch.float64, generator=g), dim=-1)
    a[0] = torch.tensor([0.0, 0.0, -1.0])  # vertical: x falls back to world x
    R = approach_frame(a, torch.rand(100, dtype=torch.float64, generator=g))
    check_rotation("R", R)
    assert torch.allclose(R[..., :, 2], a, atol=1e-12)
    level = approach_frame(a[a[:, 2].abs() < 0.99])
    assert level[..., 2, 0].abs().max() < 1e-12  # untwisted x axis is horizontal
    assert torch.allclose(approach_frame(a[:1])[0, :, 0], torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))


def test_yaw_rotation_matches_scipy_and_follows_the_input_dtype():
    from torchgeom.rotations import yaw_rotation

    yaw = torch.tensor([[-3.0, 0.0], [0.7, 2.5]], dtype=torch.float64)
    expected = Rotation.from_euler("z", yaw.reshape(-1, 1).numpy()).as_matrix().reshape(2, 2, 3, 3)
    np.testing.assert_allclose(yaw_rotation(yaw).numpy(), expected, atol=1e-15)
    assert yaw_rotation(yaw.float()).dtype == torch.float32


YAWS = np.concatenate(
    ([0.0, math.pi, -math.pi, math.pi / 2, 2 * math.pi, -3.0, 1e-9], np.random.default_rng(5).uniform(-7, 7, 500))
)


def test_yaw_quaternion_matches_pybullet_scipy_and_yaw_rotation():
    import pybullet

    from torchgeom.rotations import yaw_quaternion, yaw_rotation

    q = yaw_quaternion(torch.from_numpy(YAWS))
    assert q.shape == (len(YAWS), 4) and q.dtype == torch.float64
    euler = np.array([pybullet.getQuaternionFromEuler([0.0, 0.0, y]) for y in YAWS])  # (x, y, z, w)
    np.testing.assert_allclose(q.numpy(), euler[:, [3, 0, 1, 2]], rtol=0, atol=1e-15)
    scipy = Rotation.from_euler("z", YAWS[:, None]).as_quat()  # (x, y, z, w), w >= 0
    np.testing.assert_allclose(np.abs(q.numpy()), np.abs(scipy[:, [3, 0, 1, 2]]), rtol=0, atol=1e-15)
    torch.testing.assert_close(quaternion_to_matrix(q), yaw_rotation(torch.from_numpy(YAWS)), rtol=0, atol=1e-15)
    # A number is a float64 angle, a tensor keeps its dtype, leading dims are kept.
    assert torch.equal(yaw_quaternion(0.3), yaw_quaternion(torch.tensor(0.3, dtype=torch.float64)))
    assert torch.equal(yaw_rotation(0.3), yaw_rotation(torch.tensor(0.3, dtype=torch.float64)))
    assert (
        yaw_quaternion(torch.zeros(2, 3)).shape == (2, 3, 4) and yaw_quaternion(torch.zeros(2)).dtype == torch.float32
    )


def test_quaternion_yaw_inverts_yaw_quaternion_sign_included():
    from torchgeom.rotations import quaternion_yaw, yaw_quaternion

    q = yaw_quaternion(torch.from_numpy(YAWS))
    yaw = quaternion_yaw(q)
    torch.testing.assert_close(yaw_quaternion(yaw), q, rtol=0, atol=1e-15)
    assert bool((yaw > -2 * math.pi).all() and (yaw <= 2 * math.pi).all())
    wrapped = torch.remainder(yaw - torch.from_numpy(YAWS) + math.pi, 2 * math.pi) - math.pi
    assert wrapped.abs().max() < 1e-14  # the same angle, up to whole turns
    assert quaternion_yaw(3 * q[:5]).allclose(yaw[:5], rtol=0, atol=1e-15)  # any norm
    assert quaternion_yaw([math.cos(0.2), 0.0, 0.0, math.sin(0.2)]).item() == pytest.approx(0.4, abs=1e-15)


def test_quaternion_yaw_names_a_rotation_not_about_z():
    from torchgeom.rotations import YAW_AXIS_TOLERANCE, quaternion_yaw

    tilted = torch.tensor([[1.0, 0.0, 0.0, 0.0], [math.cos(0.01), math.sin(0.01), 0.0, 0.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"object_quaternion must hold rotations about z .*1e-06.* got \[0.99"):
        quaternion_yaw(tilted, "object_quaternion")
    quaternion_yaw(torch.tensor([1.0, 0.0, 0.9 * YAW_AXIS_TOLERANCE, 0.0], dtype=torch.float64))  # within the tolerance
    with pytest.raises(ValueError, match=r"q must hold rotations about z"):
        quaternion_yaw(torch.tensor([1.0, 0.0, 2 * YAW_AXIS_TOLERANCE, 0.0], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 4\)"):
        quaternion_yaw(torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"q must hold non-zero quaternions"):
        quaternion_yaw(torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"q must be finite"):
        quaternion_yaw(torch.tensor([math.nan, 0.0, 0.0, 1.0]))


def test_skew_is_the_cross_product_matrix():
    g = torch.Generator().manual_seed(3)
    w, v = torch.randn(2, 5, 3, dtype=torch.float64, generator=g)
    from torchgeom.rotations import skew

    torch.testing.assert_close((skew(w) @ v[..., None])[..., 0], torch.linalg.cross(w, v), rtol=0, atol=1e-15)
    torch.testing.assert_close(skew(w).transpose(-1, -2), -skew(w), rtol=0, atol=0)


def test_rotation_yaw_reads_upright_rotations_and_refuses_tilted_ones():
    from torchgeom.rotations import quaternion_yaw, rotation_yaw, yaw_quaternion, yaw_rotation

    yaw = torch.linspace(-3.1, 3.1, 13, dtype=torch.float64)
    torch.testing.assert_close(rotation_yaw(yaw_rotation(yaw)), yaw, rtol=0, atol=1e-15)
    torch.testing.assert_close(rotation_yaw(yaw_rotation(yaw)), quaternion_yaw(yaw_quaternion(yaw)), rtol=0, atol=1e-15)
    tilt = torch.tensor(
        [[1.0, 0, 0], [0, math.cos(1e-4), -math.sin(1e-4)], [0, math.sin(1e-4), math.cos(1e-4)]], dtype=torch.float64
    )
    turned = yaw_rotation(yaw) @ tilt  # 0.1 mrad off the vertical: not upright
    assert torch.isnan(rotation_yaw(turned)).all()
    slight = torch.tensor(
        [[1.0, 0, 0], [0, math.cos(1e-7), -math.sin(1e-7)], [0, math.sin(1e-7), math.cos(1e-7)]], dtype=torch.float64
    )
    assert torch.isfinite(rotation_yaw(yaw_rotation(yaw) @ slight)).all()  # within the tolerance of quaternion_yaw
