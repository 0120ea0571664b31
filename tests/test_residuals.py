"""Pose residuals in coordinate systems: values and exact Jacobians against finite differences."""

import math

import pytest
import torch

from torchgeom import Panda, PlanarArm, systems_2d, systems_3d
from torchgeom.control.residuals import PoseResidual
from torchgeom.rotations import quaternion_to_matrix

F64 = torch.float64
PANDA = Panda()
ARM = PlanarArm([0.5, 0.4, 0.3])


def _object_pose_3d(g):
    q = torch.randn(4, dtype=F64, generator=g)
    return torch.tensor([0.5, 0.1, 0.2], dtype=F64), quaternion_to_matrix(q / q.norm())


def _panda_states(B, T, g):
    lower, upper = PANDA.joint_limits
    mid, half = (lower + upper) / 2, (upper - lower) / 2
    return mid + 0.5 * half * (2 * torch.rand(B, T, 7, dtype=F64, generator=g) - 1)


def _finite_difference(residual, q, h=1e-6):
    cols = []
    for j in range(q.shape[-1]):
        e = torch.zeros_like(q)
        e[..., j] = h
        cols.append((residual(q + e) - residual(q - e)) / (2 * h))
    return torch.stack(cols, -1)


@pytest.mark.parametrize("system", systems_3d(), ids=lambda s: s.name)
def test_panda_residual_jacobian_matches_finite_differences(system):
    g = torch.Generator().manual_seed(0)
    p0, R0 = _object_pose_3d(g)
    q = _panda_states(2, 4, g)
    position, rotation = PANDA.fk(q + 0.05)  # references near, not at, the states
    means = system.encode(((position - p0)[..., None, :] @ R0).squeeze(-2), R0.T @ rotation)
    residual = PoseResidual(PANDA, system, means, p0, R0)
    f, J = residual.jacobian(q)
    assert f.shape == (2, 4, 6) and J.shape == (2, 4, 6, 7)
    assert torch.allclose(f, residual(q))
    assert (J - _finite_difference(residual, q)).abs().max() < 1e-7


@pytest.mark.parametrize("system", systems_2d(), ids=lambda s: s.name)
def test_planar_residual_jacobian_matches_finite_differences(system):
    g = torch.Generator().manual_seed(1)
    q = torch.randn(3, 5, 3, dtype=F64, generator=g)
    p0, a0 = torch.tensor([0.3, -0.2], dtype=F64), torch.tensor(0.7, dtype=F64)
    position, angle = ARM.fk(q + 0.1)
    c, s = math.cos(0.7), math.sin(0.7)
    local = (position - p0) @ torch.tensor([[c, -s], [s, c]], dtype=F64)
    residual = PoseResidual(ARM, system, system.encode(local, angle - a0)[0], p0, a0)  # means (T, amb)
    f, J = residual.jacobian(q)
    assert J.shape == (3, 5, 3, 3)
    assert (J - _finite_difference(residual, q)).abs().max() < 1e-8


def test_residual_is_zero_at_the_reference_and_follows_the_object():
    q = torch.zeros(1, 1, 3, dtype=F64)
    position, angle = ARM.fk(q)
    polar = systems_2d()[1]
    moved = torch.tensor([0.2, 0.1], dtype=F64)
    # Reference: the pose relative to an object at the origin; the object moves by `moved`.
    residual = PoseResidual(ARM, polar, polar.encode(position, angle), object_position=moved)
    r = residual(q)
    shifted = PoseResidual(ARM, polar, polar.encode(position - moved, angle), object_position=moved)
    assert shifted(q).abs().max() < 1e-12
    assert r.abs().max() > 0.05


def test_per_problem_object_poses():
    g = torch.Generator().manual_seed(2)
    cart = systems_3d()[0]
    q = _panda_states(2, 3, g)
    means = cart.encode(*PANDA.fk(q[0]))  # (T, 7) references, object at the base origin
    positions = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], dtype=F64)
    r = PoseResidual(PANDA, cart, means, positions, torch.eye(3, dtype=F64).expand(2, 3, 3))(q[[0, 0]])
    assert r[0].abs().max() < 1e-12
    assert torch.allclose(r[1, :, 0], torch.full((3,), -0.1, dtype=F64))  # x residual = -shift


def test_bad_references_raise():
    cyl = systems_3d()[1]
    with pytest.raises(ValueError, match=r"means must have shape \(\.\.\., 8\)"):
        PoseResidual(PANDA, cyl, torch.zeros(4, 7, dtype=F64))
    polar = systems_2d()[1]
    with pytest.raises(ValueError, match=r"object_rotation must be an angle \(\) or per-problem angles"):
        PoseResidual(
            ARM,
            polar,
            polar.encode(*ARM.fk(torch.zeros(2, 3, dtype=F64))),
            torch.zeros(2, dtype=F64),
            torch.zeros(5, 7, dtype=F64),
        )
    with pytest.raises(ValueError, match="object_position must have shape"):
        PoseResidual(PANDA, cyl, cyl.encode(*PANDA.fk(torch.zeros(2, 7, dtype=F64))), torch.zeros(2, dtype=F64))


def test_selected_and_stacked_residuals():
    from torchgeom.control.residuals import SelectedResidual, StackedResidual

    g = torch.Generator().manual_seed(3)
    q = torch.randn(2, 4, 3, dtype=F64, generator=g)
    systems = systems_2d()
    parts = [PoseResidual(ARM, s, s.encode(*ARM.fk(q[0] + 0.2))) for s in systems]
    index = torch.tensor([0, 1, 1, 0])
    sel = SelectedResidual(parts, index)
    f, J = sel.jacobian(q)
    for t, n in enumerate(index.tolist()):
        fn, Jn = parts[n].jacobian(q)
        assert torch.equal(f[:, t], fn[:, t]) and torch.equal(J[:, t], Jn[:, t])
    assert torch.allclose(sel(q), f, atol=1e-14)
    stack = StackedResidual(parts)
    fs, Js = stack.jacobian(q)
    assert fs.shape == (2, 4, 6) and Js.shape == (2, 4, 6, 3)
    assert torch.allclose(fs[..., 3:], parts[1](q), atol=1e-14) and torch.equal(Js[..., :3, :], parts[0].jacobian(q)[1])
    only_polar = SelectedResidual(parts, torch.ones(4, dtype=torch.long))
    assert torch.equal(only_polar(q), parts[1](q))
    with pytest.raises(ValueError, match="index must be a"):
        SelectedResidual(parts, torch.tensor([0, 2]))


@pytest.mark.parametrize("strategy", ["pose", "selected", "stacked"])
def test_take_gives_the_residual_of_a_subset_of_problems(strategy):
    from torchgeom.control.residuals import SelectedResidual, StackedResidual

    g = torch.Generator().manual_seed(4)
    q = torch.randn(4, 5, 3, dtype=F64, generator=g)
    positions = torch.randn(4, 2, dtype=F64, generator=g)
    angles = torch.randn(4, dtype=F64, generator=g)
    parts = [
        PoseResidual(ARM, s, s.encode(*ARM.fk(q + 0.3)), positions, angles) for s in systems_2d()
    ]  # means (B, T, .)
    residual = {
        "pose": parts[1],
        "selected": SelectedResidual(parts, torch.tensor([0, 1, 1, 0, 1])),
        "stacked": StackedResidual(parts),
    }[strategy]
    index = torch.tensor([3, 1])
    assert torch.allclose(residual.take(index)(q[index]), residual(q)[index], atol=1e-13, rtol=0)


def test_batched_solve_with_subset_line_search_equals_single_solves():
    from torchgeom import ilqr

    g = torch.Generator().manual_seed(5)
    q0 = torch.randn(3, 3, dtype=F64, generator=g)
    polar = systems_2d()[1]
    targets = torch.randn(3, 2, dtype=F64, generator=g)
    means = polar.encode(*ARM.fk(torch.zeros(6, 3, dtype=F64) + torch.tensor([0.4, 0.6, 0.5], dtype=F64)))
    residual = PoseResidual(ARM, polar, means, targets, torch.zeros(3, dtype=F64))
    precision = torch.eye(3, dtype=F64).expand(6, 3, 3) * 100
    kw = dict(horizon=6, dt=0.2, control_weight=0.1, precision=precision, max_iter=30)
    batch = ilqr(residual, q0, **kw)
    for b in range(3):
        alone = ilqr(residual.take(torch.tensor([b])), q0[b : b + 1], **kw)
        assert torch.allclose(batch.u[b], alone.u[0], atol=1e-9)
        assert batch.reason[b] == alone.reason[0]


def test_combined_residuals_need_one_robot():
    from torchgeom.control.residuals import StackedResidual

    polar = systems_2d()[1]
    means = polar.encode(*ARM.fk(torch.zeros(3, 3, dtype=F64) + 0.3))
    other = PlanarArm([0.5, 0.4, 0.3])
    with pytest.raises(ValueError, match="share one robot"):
        StackedResidual([PoseResidual(ARM, polar, means), PoseResidual(other, polar, means)])
