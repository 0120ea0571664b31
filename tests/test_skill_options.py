"""Skill.fit's options reach what they configure; scores are the documented sums; bad systems,
strategies and sizes are refused with errors naming them."""

import math
import warnings

import pytest
import torch

from torchgeom import Cartesian2D, Cartesian3D, Polar, Skill, systems_2d

F64 = torch.float64
M, T = 5, 24


def _demos(seed=0):
    """Planar approaches from spread directions, pointing at the object."""
    g = torch.Generator().manual_seed(seed)
    phi = 0.8 * (torch.rand(M, 1, dtype=F64, generator=g) - 0.5)
    rho = torch.linspace(0.5, 0.2, T, dtype=F64)[None, :, None]
    pos = rho * torch.stack((phi.cos(), phi.sin()), -1) + 0.003 * torch.randn(M, T, 2, dtype=F64, generator=g)
    return pos, (phi + math.pi).expand(M, T) + 0.02 * torch.randn(M, T, dtype=F64, generator=g)


def test_regularisations_reach_the_gaussians_and_the_phases():
    pos, ang = _demos()
    skill = Skill.fit(pos, ang, systems_2d(), 2, reg=0.1, phase_reg=0.2)
    for gaussian in skill.gaussians:
        assert torch.linalg.eigvalsh(gaussian.cov).min() >= 0.1 - 1e-12
    assert torch.linalg.eigvalsh(skill.phases.covs).min() >= 0.2 - 1e-12


def test_phase_data_selects_what_the_phases_are_fitted_to():
    pos, ang = _demos()
    assert Skill.fit(pos, ang, systems_2d(), 2).phases.n_samples == T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # phases of spread demonstrations may overlap
        assert Skill.fit(pos, ang, systems_2d(), 2, phase_data="demonstrations").phases.n_samples == M * T


def test_one_phase_and_bic_choosing_one():
    """A single dwell: one phase is the answer, and n_phases=1 is valid."""
    g = torch.Generator().manual_seed(1)
    pos = torch.tensor([0.3, 0.1], dtype=F64) + 0.003 * torch.randn(M, T, 2, dtype=F64, generator=g)
    ang = 0.02 * torch.randn(M, T, dtype=F64, generator=g)
    assert Skill.fit(pos, ang, systems_2d(), 1).h.shape == (1, T)
    assert Skill.fit(pos, ang, systems_2d(), "bic").phases.n_phases == 1


def test_as_many_phases_as_steps():
    pos, ang = _demos()
    skill = Skill.fit(pos[:, :4], ang[:, :4], systems_2d(), 4, phase_reg=1e-3)
    assert skill.h.argmax(0).tolist() == [0, 1, 2, 3]


def test_well_separated_phases_do_not_warn():
    pos, ang = _demos()
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        Skill.fit(pos, ang, systems_2d(), 3)


@pytest.mark.parametrize("references", ["stepwise", "blended"])
def test_likelihood_scores_are_logdet_plus_the_volume_term(references):
    """Per phase: ``log|Sigma_k| + 2 E_k[log rho]``; per step: the references' log-determinant plus
    the volume term of the step's phase (stepwise) or blended by the weights (blended)."""
    pos, ang = _demos()
    skill = Skill.fit(pos, ang, systems_2d(), 3, references=references, criterion="likelihood")
    w = skill.h.repeat(1, M)
    rho = pos.norm(dim=-1).reshape(-1)
    volume = {0: torch.zeros(3, dtype=F64), 1: 2 * (w * rho.log()).sum(-1) / w.sum(-1)}
    phase = skill.h.argmax(0)
    for n, (gaussian, ref) in enumerate(zip(skill.gaussians, skill.references)):
        torch.testing.assert_close(skill.phase_scores[n], gaussian.logdet() + volume[n])
        per_step = volume[n][phase] if references == "stepwise" else volume[n] @ skill.h
        torch.testing.assert_close(skill.scores[n], torch.logdet(ref.covs) + per_step)
    assert not torch.allclose(volume[1][phase], volume[1] @ skill.h)  # the two differ here
    report = skill.report()
    assert "likelihood criterion" in report and "criterion log|Sigma| + 2 E[log|det J|] per phase:" in report
    lines = report.splitlines()
    polar_scores = lines[lines.index("criterion log|Sigma| + 2 E[log|det J|] per phase:") + 2]
    assert polar_scores.startswith("M2 polar") and f"{skill.phase_scores[1, 0].item():.2f}" in polar_scores


def test_bad_systems_strategies_and_sizes():
    pos, ang = _demos()
    with pytest.raises(ValueError, match="systems must be a non-empty list of CoordinateSystem"):
        Skill.fit(pos, ang, [], 2)
    with pytest.raises(ValueError, match="systems must be a non-empty list of CoordinateSystem"):
        Skill.fit(pos, ang, [Cartesian2D(), "polar"], 2)
    with pytest.raises(ValueError, match="systems must all be 2D or all 3D"):
        Skill.fit(pos, ang, [Cartesian2D(), Cartesian3D()], 2)
    with pytest.raises(ValueError, match=r"positions must have shape \(M, T, 3\)"):
        Skill.fit(pos, ang, [Cartesian3D()], 2)
    with pytest.raises(ValueError, match="references must be 'stepwise' or 'blended'"):
        Skill.fit(pos, ang, systems_2d(), 2, references="mixed")
    with pytest.raises(ValueError, match="phase_data must be"):
        Skill.fit(pos, ang, systems_2d(), 2, phase_data="all")
    skill = Skill.fit(pos, ang, [Cartesian2D(), Polar()], 2)
    for strategy in ("system:2", "system:-1", "system:x", "best"):
        with pytest.raises(ValueError, match="strategy"):
            skill.residual(None, strategy)
