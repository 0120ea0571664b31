"""Fusion's pool of the systems' Gaussians: the evidence weights against independent
references, the precisions they give, and the product's failure they remove (a mode that
slides along an arc far from every system's mean)."""

import math

import pytest
import torch

from torchgeom import Panda, systems_2d, systems_3d
from torchgeom.rotations import approach_frame, rot_z, skew
from torchgeom.skill import Skill

F64 = torch.float64
M, T = 6, 80
RADIUS = 0.25
# These data leave some phases' selection to the regularisation, which fit warns about; the
# selection is not what these tests are about.
pytestmark = pytest.mark.filterwarnings("ignore:the selected system changes with the regularisation")


def _lid(seed: int, dtype=F64):
    """A hand holding a lid's tab as the lid turns about the z axis: an arc of radius 0.25 at a
    height of 0.1 (1 mm of scatter), the hand turning with the lid."""
    g = torch.Generator().manual_seed(seed)
    phi = torch.linspace(0.0, 1.4, T, dtype=F64)[None] + 0.04 * torch.randn(M, 1, dtype=F64, generator=g)
    rho = RADIUS + 0.001 * torch.randn(M, T, dtype=F64, generator=g)
    z = 0.1 + 0.001 * torch.randn(M, T, dtype=F64, generator=g)
    positions = torch.stack((rho * phi.cos(), rho * phi.sin(), z), -1)
    grip = approach_frame(torch.tensor([-1.0, 0.0, 0.0], dtype=F64))
    return positions.to(dtype), (rot_z(phi.cos(), phi.sin()) @ grip).to(dtype)


def _planar_arc(seed: int, scale: float = 1.0):
    g = torch.Generator().manual_seed(seed)
    phi = torch.linspace(0.0, 1.6, T, dtype=F64)[None] + 0.05 * torch.randn(M, 1, dtype=F64, generator=g)
    rho = 0.3 + 0.002 * torch.randn(M, T, dtype=F64, generator=g)
    return scale * rho[..., None] * torch.stack((phi.cos(), phi.sin()), -1), phi + math.pi / 2


class _PlanarPose:
    """A planar 'robot' whose joint state is the pose ``(x, y, angle)``."""

    dof = 3

    def fk(self, q, *, check=True):
        return q[..., :2], q[..., 2]

    def fk_jacobian(self, q, *, check=True):
        return q[..., :2], q[..., 2], torch.eye(3, dtype=q.dtype).expand(*q.shape[:-1], 3, 3)


def _reference_weights(skill: Skill, eps: float = 1e-6) -> torch.Tensor:
    """The posterior over systems from scratch: each system's per-step Gaussian as a density over
    the pose (position, rotation vector) by a finite-difference Jacobian of encode-then-Log and
    torch.distributions, summed over the demonstrations and normalised over the systems."""
    positions, rotations = skill.demonstrations
    log_likelihood = []
    for system, ref in zip(skill.systems, skill.references):

        def residual(p, R, system=system, ref=ref):
            return system.manifold.log(system.encode(p, R), ref.means)

        columns = []
        for k in range(6):
            step = torch.zeros(6, dtype=F64)
            step[k] = eps
            plus = residual(positions + step[:3], torch.matrix_exp(skew(step[3:])) @ rotations)
            minus = residual(positions - step[:3], torch.matrix_exp(skew(-step[3:])) @ rotations)
            columns.append((plus - minus) / (2 * eps))
        J = torch.stack(columns, -1)  # (M, T, 6, 6)
        gaussian = torch.distributions.MultivariateNormal(torch.zeros(6, dtype=F64), ref.covs)
        density = gaussian.log_prob(residual(positions, rotations)) + torch.linalg.slogdet(J)[1]
        log_likelihood.append(density.sum(0))
    return torch.softmax(torch.stack(log_likelihood), 0)


def _static_optimum(parts, precision, p, R, iters=80):
    """Per step, the pose minimising the fused cost ``f^T Q f`` (damped Gauss-Newton on the
    pose, the rotation updated on the left as the twist Jacobians define it)."""
    for _ in range(iters):
        fs, Js = zip(*(r.twist_jacobian(p, R) for r in parts))
        f, J = torch.cat(fs, -1), torch.cat(Js, -2)
        H = J.transpose(-1, -2) @ precision @ J
        g = (J.transpose(-1, -2) @ precision @ f[..., None])[..., 0]
        d = -torch.linalg.solve(H, g)
        d = d / (1 + d[..., :3].norm(dim=-1, keepdim=True) / 0.005)  # at most 5 mm a step
        p, R = p + d[..., :3], torch.matrix_exp(skew(d[..., 3:])) @ R
    return p, R


@pytest.fixture(scope="module")
def lid_skill():
    return Skill.fit(*_lid(0), systems_3d(), 3, references="blended")


def test_evidence_weights_match_an_independent_posterior(lid_skill):
    weights = lid_skill.fusion_weights()
    assert weights.shape == (3, T)
    torch.testing.assert_close(weights.sum(0), torch.ones(T, dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(weights, _reference_weights(lid_skill), rtol=0, atol=1e-6)
    # On an arc at a fixed radius the cylindrical view explains the data best at most steps.
    assert (weights.argmax(0) == 1).double().mean() > 0.9


def test_evidence_precisions_are_the_weighted_blocks(lid_skill):
    robot = Panda()
    weights = lid_skill.fusion_weights()
    _, product = lid_skill.residual(robot, "fusion", pool="product")
    _, pooled = lid_skill.residual(robot, "fusion")  # the default
    for n in range(3):
        block = slice(6 * n, 6 * (n + 1))
        torch.testing.assert_close(
            pooled[:, block, block], weights[n][:, None, None] * product[:, block, block], rtol=1e-12, atol=0
        )
        off = pooled[:, block].clone()
        off[:, :, block] = 0
        assert (off == 0).all()
    assert not torch.allclose(pooled, product)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_product_slides_along_the_arc_and_the_evidence_pool_does_not(seed):
    """The views' means lie within 1.1 cm of each other; the product's mode lies more than 4 cm
    from every one of them (their long axes along the motion nearly align, so a small offset
    between means moves their crossing far along it); the evidence pool's stays within 1 mm of
    one."""
    skill = Skill.fit(*_lid(seed), systems_3d(), 3, references="blended")
    means = [system.decode(ref.means)[0] for system, ref in zip(skill.systems, skill.references)]
    apart = max((a - b).norm(dim=-1).max() for a in means for b in means)
    assert apart < 0.011
    start = skill.systems[1].decode(skill.references[1].means)
    nearest = {}
    for pool in ("product", "evidence"):
        residual, precision = skill.residual(Panda(), "fusion", pool=pool, fade=0.0)
        p, _ = _static_optimum(residual.residuals, precision, *(x.clone() for x in start))
        nearest[pool] = torch.stack([(p - m).norm(dim=-1) for m in means]).min(0).values.max()
    assert nearest["product"] > 0.04, nearest
    assert nearest["evidence"] < 0.001, nearest


def test_evidence_weights_do_not_depend_on_the_length_unit():
    """Every system's density over the pose changes by the same factor when lengths do (the
    phase GMM's ridge, in absolute units, is made negligible so the phases do not change)."""
    weights = [
        Skill.fit(*_planar_arc(4, scale), systems_2d(), 3, references="blended", phase_reg=1e-12).fusion_weights()
        for scale in (1.0, 100.0)
    ]
    torch.testing.assert_close(weights[0], weights[1], rtol=0, atol=1e-7)
    assert weights[0].min() < 0.01  # not uniform: the weights decide something


def test_planar_evidence_pool_sits_on_the_supported_view():
    """Planar arc: the polar view wins; the product's optimum is a compromise half-way to the
    Cartesian mean (a chord inside the arc), the pool's is the polar mean."""
    skill = Skill.fit(*_planar_arc(3), systems_2d(), 3, references="blended")
    arm = _PlanarPose()
    assert (skill.fusion_weights()[1] > 0.99).all()
    polar = skill.systems[1].decode(skill.references[1].means)
    q0 = torch.cat((polar[0], polar[1][:, None]), -1)[None]
    distance = {}
    for pool in ("product", "evidence"):
        residual, precision = skill.residual(arm, "fusion", pool=pool)
        q = q0.clone()
        for _ in range(40):
            f, J = residual.jacobian(q)
            H = J.transpose(-1, -2) @ precision @ J
            q = q - torch.linalg.solve(H, (J.transpose(-1, -2) @ precision @ f[..., None])[..., 0])
        distance[pool] = (q[0, :, :2] - polar[0]).norm(dim=-1).max()
    assert distance["product"] > 3e-3 and distance["evidence"] < 1e-4, distance


def test_float32_weights(lid_skill):
    skill = Skill.fit(*_lid(0, torch.float32), systems_3d(), 3, references="blended")
    weights = skill.fusion_weights()
    assert weights.dtype == torch.float32 and torch.isfinite(weights).all()
    assert (weights - lid_skill.fusion_weights().float()).abs().max() < 1e-3


def test_single_system_and_bad_pool():
    skill = Skill.fit(*_lid(1), systems_3d()[1:2], 3, references="blended")
    weights = skill.fusion_weights()
    assert (weights == 1).all()
    _, product = skill.residual(Panda(), "fusion", pool="product")
    _, pooled = skill.residual(Panda(), "fusion")
    assert torch.equal(product, pooled)
    with pytest.raises(ValueError, match=r"pool must be one of \('evidence', 'product'\), got 'sum'"):
        skill.residual(Panda(), "fusion", pool="sum")
