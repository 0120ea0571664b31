"""Skills: selection on data of known geometry, references, strategies, bad input."""

import math

import pytest
import torch

from torchgeom import PlanarArm, ilqr, systems_2d, systems_3d
from torchgeom.control.residuals import PoseResidual, StackedResidual
from torchgeom.rotations import approach_frame, minimal_rotation
from torchgeom.skill import Skill

F64 = torch.float64
M, T = 6, 40


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _ring(g):
    """Approaches from all around a vertical axis, level, pointing at it, radius shrinking."""
    phi = (2 * math.pi * torch.rand(M, 1, dtype=F64, generator=g)).expand(M, T)
    radial = torch.stack((torch.cos(phi), torch.sin(phi), torch.zeros_like(phi)), -1)
    rho = torch.linspace(0.45, 0.15, T, dtype=F64)[None, :, None]
    pos = rho * radial + torch.tensor([0, 0, 0.1], dtype=F64) + 0.002 * torch.randn(M, T, 3, dtype=F64, generator=g)
    return pos, approach_frame(-radial)


def _face(g):
    """Approaches to one face of a box along -x, with lateral and vertical scatter."""
    x = torch.linspace(0.45, 0.15, T, dtype=F64)[None, :].expand(M, T)
    yz = 0.02 * torch.randn(M, 1, 2, dtype=F64, generator=g).expand(M, T, 2)
    pos = torch.cat((x[..., None], yz + torch.tensor([0.0, 0.1], dtype=F64)), -1) + 0.002 * torch.randn(
        M, T, 3, dtype=F64, generator=g
    )
    return pos, approach_frame(torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand(M, T, 3))


def _cap(g):
    """Approaches over a wide cap of a sphere, pointing at its centre, with the gripper frame
    fixed in the frame transported from the pole (a skill invariant in spherical coordinates)."""
    polar = (math.pi / 3 * torch.rand(M, 1, dtype=F64, generator=g)).expand(M, T)
    azimuth = (2 * math.pi * torch.rand(M, 1, dtype=F64, generator=g)).expand(M, T)
    n = torch.stack((polar.sin() * azimuth.cos(), polar.sin() * azimuth.sin(), polar.cos()), -1)
    r = torch.linspace(0.4, 0.12, T, dtype=F64)[None, :, None]
    pos = r * n + 0.002 * torch.randn(M, T, 3, dtype=F64, generator=g)
    top = approach_frame(torch.tensor([0.0, 0.0, -1.0], dtype=F64))
    return pos, minimal_rotation(torch.tensor([0.0, 0.0, 1.0], dtype=F64), n) @ top


@pytest.mark.parametrize("criterion", ["logdet", "likelihood"])
def test_ring_selects_cylindrical_and_face_selects_cartesian(criterion):
    ring = Skill.fit(*_ring(_gen(0)), systems_3d(), 3, criterion=criterion)
    assert (ring.selected == 1).all(), ring.report()
    face = Skill.fit(*_face(_gen(1)), systems_3d(), 3, criterion=criterion)
    assert (face.selected == 0).all(), face.report()


def test_cap_selects_spherical_under_likelihood():
    cap = Skill.fit(*_cap(_gen(2)), systems_3d(), 3, criterion="likelihood")
    assert (cap.selected == 2).all(), cap.report()


def test_likelihood_criterion_adds_the_volume_term():
    pos, R = _ring(_gen(3))
    a = Skill.fit(pos, R, systems_3d(), 3)
    b = Skill.fit(pos, R, systems_3d(), 3, criterion="likelihood")
    assert torch.allclose(a.phase_scores[0], b.phase_scores[0])  # Cartesian: no term
    h = a.h.repeat(1, M)
    rho = pos[..., :2].norm(dim=-1).reshape(-1)
    expected = a.phase_scores[1] + 2 * (h * rho.log()).sum(-1) / h.sum(-1)
    assert torch.allclose(b.phase_scores[1], expected)


@pytest.mark.parametrize("system", systems_3d() + systems_2d(), ids=lambda s: f"{s.spatial_dim}d-{s.name}")
def test_log_volume_is_the_log_determinant_of_the_position_chart(system):
    """Against autograd: the map from intrinsic position coordinates to Cartesian positions."""
    p = torch.tensor([0.3, -0.2, 0.25], dtype=F64)[: system.spatial_dim]
    orientation = torch.eye(3, dtype=F64) if system.spatial_dim == 3 else torch.tensor(0.3, dtype=F64)
    base = system.encode(p, orientation)
    manifold = system.manifold
    k = system.position_dim

    def chart(v):
        full = torch.cat((v, torch.zeros(manifold.dim - k, dtype=F64)))
        return system.decode(manifold.exp(full, base, check=False))[0]

    J = torch.autograd.functional.jacobian(chart, torch.zeros(k, dtype=F64))
    assert system.log_volume(p).item() == pytest.approx(torch.linalg.slogdet(J).logabsdet.item(), abs=1e-10)


def test_references_stepwise_and_blended():
    pos, R = _ring(_gen(4))
    step = Skill.fit(pos, R, systems_3d(), 3)
    phase = step.h.argmax(0)
    assert torch.equal(step.references[1].means, step.gaussians[1].mean[phase])
    assert step.logdet.shape == (3, T) and step.selected.shape == (T,)
    blend = Skill.fit(pos, R, systems_3d(), 3, references="blended")
    manifold, gaussian, ref = blend.systems[1].manifold, blend.gaussians[1], blend.references[1]
    t = T // 3
    mean_t = manifold.mean(gaussian.mean, blend.h[:, t])
    assert manifold.dist(ref.means[t], mean_t) < 1e-9
    # The blend adds the spread of the phase means to the weighted covariances.
    within = torch.einsum("k,kij->ij", blend.h[:, t], gaussian.cov)
    assert torch.linalg.eigvalsh(ref.covs[t] - within).min() > -1e-12
    assert torch.linalg.eigvalsh(ref.covs).min() > 0
    # Selection is made on the covariances the cost uses.
    assert torch.equal(blend.selected, blend.logdet.argmin(0))


def test_number_of_phases_by_bic():
    """Three dwell positions in turn, one third of the time each: BIC finds three phases."""
    g = _gen(8)
    centres = torch.tensor([[0.3, 0.0, 0.1], [0.2, 0.1, 0.1], [0.1, 0.1, 0.2]], dtype=F64)
    pos = centres[torch.arange(T) * 3 // T].expand(M, T, 3) + 0.003 * torch.randn(M, T, 3, dtype=F64, generator=g)
    R = approach_frame(torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand(M, T, 3))
    assert Skill.fit(pos, R, systems_3d(), "bic").phases.n_phases == 3


def test_demonstrations_of_different_lengths_are_resampled():
    pos, R = _face(_gen(5))
    lists = ([pos[0], pos[1, ::2], pos[2]], [R[0], R[1, ::2], R[2]])
    skill = Skill.fit(*lists, systems_3d(), 2, n_steps=30)
    assert skill.n_steps == 30
    assert skill.references[0].means.shape == (30, 7)


def _planar_skill():
    g = _gen(6)
    phi = torch.linspace(0.6, 2.2, M, dtype=F64)[:, None].expand(M, T)
    rho = torch.linspace(0.6, 0.2, T, dtype=F64)
    pos = rho[None, :, None] * torch.stack((phi.cos(), phi.sin()), -1) + 0.003 * torch.randn(
        M, T, 2, dtype=F64, generator=g
    )
    return Skill.fit(pos, phi + math.pi, systems_2d(), 3)


def test_planar_strategies_build_residuals_of_the_right_size():
    skill = _planar_skill()
    assert (skill.selected == 1).all(), skill.report()
    arm = PlanarArm([0.5, 0.4, 0.3])
    q = torch.zeros(2, T, 3, dtype=F64)
    for strategy, r in [("selected", 3), ("system:0", 3), ("system:1", 3), ("fusion", 6)]:
        residual, precision = skill.residual(arm, strategy, torch.tensor([0.0, 0.8], dtype=F64))
        assert residual(q).shape == (2, T, r) and precision.shape == (T, r, r)
    sel_res, sel_prec = skill.residual(arm, "selected")
    one_res, one_prec = skill.residual(arm, "system:1")
    assert torch.allclose(sel_res(q), one_res(q)) and torch.allclose(sel_prec, one_prec)
    with pytest.raises(ValueError, match="strategy"):
        skill.residual(arm, "system:7")
    assert "M2 polar" in skill.report()


def test_fusion_reduces_to_selection_when_one_precision_dominates():
    skill = _planar_skill()
    arm = PlanarArm([0.5, 0.4, 0.3])
    obj = torch.tensor([0.2, 0.4], dtype=F64)
    q0 = torch.tensor([[0.3, 0.5, 0.4], [1.2, -0.4, 0.3]], dtype=F64)
    parts = [PoseResidual(arm, s, r.means, obj) for s, r in zip(skill.systems, skill.references)]
    P = [torch.linalg.inv(r.covs) for r in skill.references]
    dominated = torch.zeros(T, 6, 6, dtype=F64)
    dominated[:, :3, :3] = 1e-9 * P[0]
    dominated[:, 3:, 3:] = P[1]
    kw = dict(horizon=T, dt=0.1, control_weight=1.0, track_from=10, max_iter=8)
    fused = ilqr(StackedResidual(parts), q0, precision=dominated, **kw)
    alone = ilqr(parts[1], q0, precision=P[1], **kw)
    assert (alone.cost_history[-1] < 0.1 * alone.cost_history[0]).all()  # the solves made progress
    assert (fused.q - alone.q).abs().max() < 1e-5
    balanced = dominated.clone()
    balanced[:, :3, :3] = P[0]
    assert (ilqr(StackedResidual(parts), q0, precision=balanced, **kw).q - alone.q).abs().max() > 1e-3


def test_bad_input():
    pos, R = _face(_gen(7))
    with pytest.warns(UserWarning, match="only 1 demonstration"):
        Skill.fit(pos[:1], R[:1], systems_3d(), 2)
    with pytest.warns(UserWarning, match="identical"):
        Skill.fit(pos[:1].expand(3, T, 3), R[:1].expand(3, T, 3, 3), systems_3d(), 2)
    with pytest.raises(ValueError, match="n_phases must be 'bic' or an int in"):
        Skill.fit(pos, R, systems_3d(), T + 1)
    with pytest.raises(ValueError, match=r"orientations\[0\] must hold rotation matrices"):
        Skill.fit(pos, 2 * R, systems_3d(), 2)
    with pytest.raises(ValueError, match=r"positions\[1\] must be finite"):
        bad = pos.clone()
        bad[1, 3, 0] = float("nan")
        Skill.fit(bad, R, systems_3d(), 2)
    with pytest.raises(ValueError, match=r"orientations\[0\] must have shape \(40, 3, 3\)"):
        Skill.fit(pos, R[:, :-1], systems_3d(), 2)
    with pytest.raises(ValueError, match=r"positions must have shape \(M, T, 2\)"):
        Skill.fit(pos, R, systems_2d(), 2)
    with pytest.raises(ValueError, match="criterion"):
        Skill.fit(pos, R, systems_3d(), 2, criterion="volume")
    with pytest.raises(ValueError, match="tie_margin must be a finite number"):
        Skill.fit(pos, R, systems_3d(), 2, tie_margin=float("inf"))
