"""The precisions ``Skill.residual`` returns: the inverses of the fitted covariances, system by
system, for every strategy, lined up with the residual's components."""

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from torchgeom import Skill, systems_3d
from torchgeom.control.residuals import PoseResidual
from torchgeom.rotations import approach_frame, quaternion_to_matrix

F64 = torch.float64
M, T, B = 6, 40, 2


def _mixed(seed):
    """First half: level approaches from all around a vertical axis (cylindrical is consistent);
    second half: every demonstration dwells at one pose in front of the object, with a few
    degrees of orientation noise (Cartesian is). Selection switches system mid-way."""
    g = torch.Generator().manual_seed(seed)
    phi = (2 * math.pi * torch.rand(M, 1, dtype=F64, generator=g)).expand(M, T).clone()
    phi[:, T // 2 :] = 0.0
    rho = torch.linspace(0.45, 0.2, T, dtype=F64)[None, :, None]
    radial = torch.stack((phi.cos(), phi.sin(), torch.zeros_like(phi)), -1)
    pos = rho * radial + torch.tensor([0, 0, 0.1], dtype=F64) + 0.002 * torch.randn(M, T, 3, dtype=F64, generator=g)
    tilt = torch.cat((torch.ones(M, T, 1, dtype=F64), 0.03 * torch.randn(M, T, 3, dtype=F64, generator=g)), -1)
    return pos, approach_frame(-radial) @ quaternion_to_matrix(tilt)


class _FixedPoses:
    """A stand-in robot whose forward kinematics returns given base-frame poses ``(B, T, ...)``."""

    dof = 1

    def __init__(self, position, rotation):
        self.position, self.rotation = position, rotation

    def fk(self, q, *, check=True):
        return self.position, self.rotation


def _scene(skill, seed=0):
    """A rotated, translated object and end-effector poses near the demonstrations."""
    g = torch.Generator().manual_seed(seed)
    R0 = torch.as_tensor(Rotation.random(random_state=seed).as_matrix())
    p0 = torch.tensor([0.5, -0.2, 0.3], dtype=F64)
    local_p = skill.demonstrations[0][:B] + 0.01 * torch.randn(B, T, 3, dtype=F64, generator=g)
    local_R = skill.demonstrations[1][:B]
    return _FixedPoses(local_p @ R0.T + p0, R0 @ local_R), p0, R0


def _inverse(cov):
    return torch.linalg.inv(cov)


@pytest.fixture(scope="module", params=["stepwise", "blended"])
def skill(request):
    return Skill.fit(*_mixed(0), systems_3d(), 4, references=request.param)


def test_the_scene_switches_system(skill):
    assert len(torch.unique(skill.selected)) >= 2, skill.selected  # else system order goes untested


def test_single_system_precisions_are_the_inverse_covariances(skill):
    robot, p0, R0 = _scene(skill)
    for i, (system, ref) in enumerate(zip(skill.systems, skill.references)):
        residual, precision = skill.residual(robot, f"system:{i}", p0, R0)
        assert precision.shape == (T, 6, 6)
        torch.testing.assert_close(precision, _inverse(ref.covs), rtol=1e-9, atol=0)
        expected = PoseResidual(robot, system, ref.means, p0, R0)(torch.zeros(B, T, 1))
        torch.testing.assert_close(residual(torch.zeros(B, T, 1)), expected, rtol=0, atol=1e-12)


def test_stepwise_precisions_are_the_per_phase_gaussians_inverses():
    skill = Skill.fit(*_mixed(1), systems_3d(), 4)
    robot, p0, R0 = _scene(skill)
    phase = skill.h.argmax(0)
    for i, gaussian in enumerate(skill.gaussians):
        _, precision = skill.residual(robot, f"system:{i}", p0, R0)
        torch.testing.assert_close(precision, _inverse(gaussian.cov)[phase], rtol=1e-9, atol=0)


def test_selected_precisions_follow_the_selected_system(skill):
    robot, p0, R0 = _scene(skill)
    residual, precision = skill.residual(robot, "selected", p0, R0)
    f = residual(torch.zeros(B, T, 1))
    for t, n in enumerate(skill.selected.tolist()):
        ref = skill.references[n]
        torch.testing.assert_close(precision[t], _inverse(ref.covs[t]), rtol=1e-9, atol=0, msg=f"step {t}")
        own = PoseResidual(robot, skill.systems[n], ref.means, p0, R0)(torch.zeros(B, T, 1))[:, t]
        torch.testing.assert_close(f[:, t], own, rtol=0, atol=1e-12, msg=f"step {t}")


def test_fusion_blocks_line_up_with_the_stacked_residual(skill):
    robot, p0, R0 = _scene(skill)
    residual, precision = skill.residual(robot, "fusion", p0, R0, pool="product")
    assert precision.shape == (T, 18, 18)
    f = residual(torch.zeros(B, T, 1))
    cost = torch.einsum("bti,tij,btj->bt", f, precision, f)
    expected_cost = torch.zeros(B, T, dtype=F64)
    for i, (system, ref) in enumerate(zip(skill.systems, skill.references)):
        block = slice(6 * i, 6 * (i + 1))
        torch.testing.assert_close(precision[:, block, block], _inverse(ref.covs), rtol=1e-9, atol=0)
        off = precision[:, block].clone()
        off[:, :, block] = 0
        assert (off == 0).all()
        own = PoseResidual(robot, system, ref.means, p0, R0)(torch.zeros(B, T, 1))
        torch.testing.assert_close(f[..., block], own, rtol=0, atol=1e-12)
        expected_cost += torch.einsum("bti,tij,btj->bt", own, _inverse(ref.covs), own)
    # The product of Gaussians: the sum of every system's Mahalanobis term.
    torch.testing.assert_close(cost, expected_cost, rtol=1e-9, atol=0)
