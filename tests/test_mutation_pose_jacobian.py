"""The closed-form twist Jacobian's behaviour that tests/test_residual_closed_form.py does not pin
down (found by mutation testing of control/pose_jacobian.py): any batch shape of poses gives
the same rows as one pose at a time."""

from __future__ import annotations

import pytest
import torch

from torchgeom import Cartesian2D, Cartesian3D, Cylindrical, Polar, Spherical
from torchgeom.control.pose_jacobian import residual_and_jacobian
from torchgeom.control.residuals import PoseResidual
from torchgeom.rotations import quaternion_to_matrix, skew

F64 = torch.float64
SYSTEMS = [
    Cartesian3D(),
    Cylindrical(),
    Spherical(),
    Spherical(origin=torch.tensor([1.0, 0.0, 0.0])),
    Cartesian2D(),
    Polar(),
]
IDS = ["cartesian", "cylindrical", "spherical", "spherical-x", "cartesian2d", "polar"]


def _poses(system, shape, g):
    """Random object-frame poses of batch ``shape`` and references of the same batch."""
    n = int(torch.Size(shape).numel())
    if system.spatial_dim == 3:
        position = 0.4 * torch.randn(n, 3, dtype=F64, generator=g)
        orientation = quaternion_to_matrix(
            torch.nn.functional.normalize(torch.randn(2 * n, 4, dtype=F64, generator=g), dim=-1)
        )
        means = system.encode(position + 0.05 * torch.randn(n, 3, dtype=F64, generator=g), orientation[n:])
        return means.reshape(*shape, -1), position.reshape(*shape, 3), orientation[:n].reshape(*shape, 3, 3)
    position, angle = torch.randn(n, 2, dtype=F64, generator=g), torch.randn(2 * n, dtype=F64, generator=g)
    means = system.encode(position + 0.05 * torch.randn(n, 2, dtype=F64, generator=g), angle[n:])
    return means.reshape(*shape, -1), position.reshape(*shape, 2), angle[:n].reshape(shape)


@pytest.mark.parametrize("fade", [0.0, 0.3])
@pytest.mark.parametrize("system", SYSTEMS, ids=IDS)
def test_any_batch_shape_gives_the_rows_of_single_poses(system, fade):
    """Poses ``(2, 3, ...)``, ``(6, ...)`` and one at a time ``(...)``: the same residuals and
    Jacobians (a batch axis counted from the front, or a fixed rank assumed, breaks this), with
    one column per twist coordinate (3 in 2D)."""
    means, position, orientation = _poses(system, (2, 3), torch.Generator().manual_seed(0))
    f, J = residual_and_jacobian(system, means, fade, position, orientation)
    assert J.shape == (2, 3, f.shape[-1], 6 if system.spatial_dim == 3 else 3)  # (..., dim, twist)
    flat = residual_and_jacobian(system, means.flatten(0, 1), fade, position.flatten(0, 1), orientation.flatten(0, 1))
    torch.testing.assert_close(flat[0], f.flatten(0, 1), rtol=0, atol=1e-14)
    torch.testing.assert_close(flat[1], J.flatten(0, 1), rtol=0, atol=1e-14)
    for i in range(2):
        for t in range(3):
            one = residual_and_jacobian(system, means[i, t], fade, position[i, t], orientation[i, t])
            torch.testing.assert_close(one[0], f[i, t], rtol=0, atol=1e-14)
            torch.testing.assert_close(one[1], J[i, t], rtol=0, atol=1e-14)


def test_a_half_turn_from_the_reference_takes_the_manifolds_own_hemisphere():
    """A relative rotation of exactly pi: the quaternions are orthogonal (dot product 0), ``x``
    and ``-x`` are equally far, and the closed form must pick the one the manifold's Log picks."""
    system = Cartesian3D()
    p = torch.tensor([[0.3, 0.2, 0.1]], dtype=F64)
    half_turns = torch.diag_embed(torch.tensor([[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]], dtype=F64))
    means = system.encode((p + 0.01).expand(3, 3), torch.eye(3, dtype=F64).expand(3, 3, 3))
    x = system.encode(p.expand(3, 3), half_turns)
    assert torch.equal((x[:, 3:] * means[:, 3:]).sum(-1), torch.zeros(3, dtype=F64))  # premise: orthogonal
    f, _ = residual_and_jacobian(system, means, 0.0, p.expand(3, 3), half_turns)
    assert torch.equal(f, system.manifold.log(x, means))


class _NoRobot:
    """twist_jacobian needs no kinematics."""

    dof = 0


def _scaled_error(J, reference):
    return float((J - reference).abs().max() / reference.abs().max().clamp_min(1))


def test_near_the_reference_and_the_antipode_the_derivative_follows_the_logs_own_branches():
    """The sphere Log switches to its antipodal branch for ``c < 0`` and ``|w| <= 4 eps``: the
    derivative must switch exactly there. Directions ``(-1, s, 0)`` against the mean ``(1, 0, 0)``
    (exact: ``c = -1``, ``|w| = s``) at and just past the threshold and well past it, and an
    orientation at its reference whose quaternion is 1 - eps long (``c < 1``, ``|w|`` ~ eps)."""
    eps = torch.finfo(F64).eps
    system = Spherical()
    s = torch.tensor([4 * eps, 4.5 * eps, 1e-9], dtype=F64)
    position = torch.stack((-torch.ones_like(s), s, torch.zeros_like(s)), -1)[None]  # radius exactly 1
    rotation = torch.eye(3, dtype=F64).expand(1, 3, 3, 3)
    means = system.encode(torch.tensor([1.0, 0.0, 0.0], dtype=F64), torch.eye(3, dtype=F64)).expand(3, 8)
    residual = PoseResidual(_NoRobot(), system, means)
    f, J = residual.twist_jacobian(position, rotation)
    assert torch.equal(f, residual._autograd_twist_jacobian(position, rotation)[0])
    assert _scaled_error(J, residual._autograd_twist_jacobian(position, rotation)[1]) < 1e-12

    # At the reference: residual_and_jacobian takes the means as given (PoseResidual would
    # renormalise them); differences of its own values are the reference there (a smooth point).
    system = Cartesian3D()
    position, rotation = (
        torch.tensor([0.3, 0.2, 0.1], dtype=F64),
        quaternion_to_matrix(torch.full((4,), 0.5, dtype=F64)),
    )
    x = system.encode(position, rotation)
    means = torch.cat((x[:3] + 0.01, x[3:] * (1 - eps)))
    assert (x[3:] * means[3:]).sum() < 1  # premise: at the reference, yet c < 1
    _, J = residual_and_jacobian(system, means, 0.0, position, rotation)
    h, columns = 1e-5, []
    for j in range(6):
        e = torch.zeros(6, dtype=F64)
        e[j] = h
        turned = [torch.linalg.matrix_exp(skew(s * e[3:])) @ rotation for s in (1, -1)]
        moved = [residual_and_jacobian(system, means, 0.0, position + s * e[:3], R)[0] for s, R in zip((1, -1), turned)]
        columns.append((moved[0] - moved[1]) / (2 * h))
    assert _scaled_error(J, torch.stack(columns, -1)) < 1e-8
