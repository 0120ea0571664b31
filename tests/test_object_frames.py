"""Residuals of rotated and translated objects against object-frame poses built independently
(scipy's ``Rotation``), in 3D and 2D, batched per problem and through ``take`` and the solver."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchgeom import PlanarArm, ilqr, systems_2d, systems_3d
from torchgeom.control.residuals import PoseResidual, SelectedResidual, StackedResidual, object_frame

F64 = torch.float64
B, T = 3, 4


class _FixedPoses:
    """A stand-in robot whose forward kinematics returns given poses (only ``from_pose`` matters)."""

    dof = 1

    def __init__(self, position, orientation):
        self.position, self.orientation = position, orientation

    def fk(self, q, *, check=True):
        return self.position, self.orientation


def _random_rotations(n, rng):
    return Rotation.random(n, random_state=rng)


def _object_frame_3d(p, R, p0, R0):
    """``T0^-1 T`` by scipy: position ``R0^T (p - p0)``, orientation ``R0^T R``."""
    inv = Rotation.from_matrix(R0).inv()
    return inv.apply(p - p0), (inv * Rotation.from_matrix(R)).as_matrix()


def _object_frame_2d(p, a, p0, a0):
    """The planar object frame by scipy: the pose rotated by ``-a0`` about z after translating by ``-p0``."""
    inv = Rotation.from_euler("z", a0).inv()
    local = inv.apply(np.concatenate((p - p0, np.zeros((*p.shape[:-1], 1))), -1))[..., :2]
    return local, a - a0


def test_object_frame_3d_against_scipy():
    rng = np.random.default_rng(0)
    p0, R0 = rng.normal(size=3), _random_rotations(1, rng).as_matrix()[0]
    p, R = rng.normal(size=(5, 3)), _random_rotations(5, rng).as_matrix()
    local_p, local_R = object_frame(*(torch.as_tensor(a) for a in (p, R, p0, R0)))
    expected_p, expected_R = _object_frame_3d(p, R, p0, R0)
    np.testing.assert_allclose(local_p.numpy(), expected_p, atol=1e-12)
    np.testing.assert_allclose(local_R.numpy(), expected_R, atol=1e-12)


def test_object_frame_2d_against_scipy():
    """The angle's sign and the heading offset: the object turned by +0.9 rad sees the pose turned by -0.9."""
    rng = np.random.default_rng(1)
    p0, a0 = rng.normal(size=2), 0.9
    p, a = rng.normal(size=(5, 2)), rng.uniform(-3, 3, size=5)
    local_p, local_a = object_frame(*(torch.as_tensor(x, dtype=F64) for x in (p, a, p0, a0)))
    expected_p, expected_a = _object_frame_2d(p, a, p0, a0)
    np.testing.assert_allclose(local_p.numpy(), expected_p, atol=1e-12)
    np.testing.assert_allclose(local_a.numpy(), expected_a, atol=1e-12)


def _case(system, rng):
    """Per-problem object poses, base-frame end-effector poses (B, T, ...) and references (B, T, amb)."""
    if system.spatial_dim == 3:
        p0 = rng.normal(size=(B, 3))
        R0 = _random_rotations(B, rng).as_matrix()
        # Poses around the object, off its axis and centre (every chart regular).
        p_local = np.array([0.3, 0.2, 0.1]) + 0.05 * rng.normal(size=(B, T, 3))
        R_local = _random_rotations(B * T, rng).as_matrix().reshape(B, T, 3, 3)
        p = np.einsum("bij,btj->bti", R0, p_local) + p0[:, None]
        R = np.einsum("bij,btjk->btik", R0, R_local)
        ref_p = p_local + 0.02 * rng.normal(size=p_local.shape)
        ref_R = (
            Rotation.from_rotvec(0.1 * rng.normal(size=(B * T, 3))) * Rotation.from_matrix(R_local.reshape(-1, 3, 3))
        ).as_matrix()
        ref_R = ref_R.reshape(B, T, 3, 3)
    else:
        p0, R0 = rng.normal(size=(B, 2)), rng.uniform(-3, 3, size=B)
        p_local = np.array([0.3, 0.2]) + 0.05 * rng.normal(size=(B, T, 2))
        R_local = rng.uniform(-3, 3, size=(B, T))
        c, s = np.cos(R0)[:, None, None], np.sin(R0)[:, None, None]
        rot = np.concatenate((np.concatenate((c, -s), -1), np.concatenate((s, c), -1)), -2)  # (B, 2, 2)
        p = np.einsum("bij,btj->bti", rot, p_local) + p0[:, None]
        R = R_local + R0[:, None]
        ref_p, ref_R = p_local + 0.02 * rng.normal(size=p_local.shape), R_local + 0.1 * rng.normal(size=R_local.shape)
    t = lambda a: torch.as_tensor(a, dtype=F64)  # noqa: E731
    means = system.encode(t(ref_p), t(ref_R))
    return t(p0), t(R0), t(p), t(R), means


def _expected(system, p, R, p0, R0, means):
    """The residual from scipy's object-frame poses, problem by problem."""
    frame = _object_frame_3d if system.spatial_dim == 3 else _object_frame_2d
    out = []
    for b in range(B):
        lp, lR = frame(p[b].numpy(), R[b].numpy(), p0[b].numpy(), R0[b].numpy())
        x = system.encode(torch.as_tensor(lp), torch.as_tensor(lR))
        out.append(system.manifold.log(x, means[b]))
    return torch.stack(out)


@pytest.mark.parametrize("system", systems_3d() + systems_2d(), ids=lambda s: f"{s.spatial_dim}d-{s.name}")
def test_pose_residual_of_rotated_objects_against_scipy(system):
    rng = np.random.default_rng(2)
    p0, R0, p, R, means = _case(system, rng)
    expected = _expected(system, p, R, p0, R0, means)
    assert expected.abs().max() > 0.01  # the references are not at the poses
    robot = _FixedPoses(p, R)
    residual = PoseResidual(robot, system, means, p0, R0)
    torch.testing.assert_close(residual.from_pose(p, R), expected, rtol=0, atol=1e-10)
    # One object pose and references (T, amb) shared by the batch: problem 1's.
    shared = PoseResidual(robot, system, means[1], p0[1], R0[1])
    torch.testing.assert_close(shared.from_pose(p[1:2], R[1:2])[0], expected[1], rtol=0, atol=1e-10)
    # At the encoded object-frame pose itself, the residual vanishes.
    exact = PoseResidual(robot, system, _case_means_at_poses(system, p, R, p0, R0), p0, R0)
    assert exact.from_pose(p, R).abs().max() < 1e-10


def _case_means_at_poses(system, p, R, p0, R0):
    frame = _object_frame_3d if system.spatial_dim == 3 else _object_frame_2d
    xs = []
    for b in range(B):
        lp, lR = frame(p[b].numpy(), R[b].numpy(), p0[b].numpy(), R0[b].numpy())
        xs.append(system.encode(torch.as_tensor(lp), torch.as_tensor(lR)))
    return torch.stack(xs)


@pytest.mark.parametrize("system", systems_3d() + systems_2d(), ids=lambda s: f"{s.spatial_dim}d-{s.name}")
def test_take_indexes_per_problem_rotations(system):
    rng = np.random.default_rng(3)
    p0, R0, p, R, means = _case(system, rng)
    residual = PoseResidual(_FixedPoses(p, R), system, means, p0, R0)
    index = torch.tensor([2, 0])
    sub = residual.take(index)
    sub.robot = _FixedPoses(p[index], R[index])
    torch.testing.assert_close(
        sub.from_pose(p[index], R[index]), _expected(system, p, R, p0, R0, means)[index], rtol=0, atol=1e-10
    )
    for wrapper in (SelectedResidual([residual, residual], torch.tensor([0, 1, 1, 0])), StackedResidual([residual])):
        taken = wrapper.take(index)
        for part in taken.residuals:
            torch.testing.assert_close(part.object_rotation, R0[index])
            torch.testing.assert_close(part.object_position, p0[index])
            torch.testing.assert_close(part.means, means[index])


def test_batched_solve_with_per_problem_objects_equals_solo_solves():
    """The solver's line search evaluates only the problems still searching (``take``): each
    problem's plan must be the one it gets alone, with its own rotated object."""
    arm = PlanarArm([0.5, 0.4, 0.3])
    system = systems_2d()[1]  # polar: the heading is relative to the polar angle
    rng = np.random.default_rng(4)
    p0 = torch.as_tensor(rng.normal(scale=0.2, size=(B, 2)))
    a0 = torch.as_tensor(rng.uniform(-2, 2, size=B))
    means = system.encode(torch.tensor([0.3, 0.2], dtype=F64), torch.tensor(-2.5, dtype=F64)).expand(B, 10, -1)
    q0 = torch.as_tensor(rng.normal(scale=0.5, size=(B, 3)))
    precision = torch.diag(torch.tensor([1.0, 100.0, 10.0], dtype=F64)).expand(10, 3, 3)
    batch = ilqr(PoseResidual(arm, system, means, p0, a0), q0, 10, 0.1, 0.05, precision, max_iter=40)
    for b in range(B):
        solo = ilqr(
            PoseResidual(arm, system, means[b], p0[b], a0[b]), q0[b : b + 1], 10, 0.1, 0.05, precision, max_iter=40
        )
        torch.testing.assert_close(batch.u[b], solo.u[0], rtol=0, atol=1e-8)
        assert batch.reason[b] == solo.reason[0]
    assert (batch.cost < 0.2 * batch.cost_history[0]).all()
    assert len({round(float(c), 6) for c in batch.cost}) == B  # three different problems
