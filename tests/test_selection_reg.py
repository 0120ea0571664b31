"""Selection that the data decides: a physical covariance floor, the same in every system, and
the decisions' distance from flipping (margin, flip factor, a warning inside the sane range)."""

import math
import warnings

import pytest
import torch

from torchgeom import Skill, systems_2d, systems_3d
from torchgeom.regularisation import cartesian_floor, chart_jacobian, physical_floor
from torchgeom.rotations import quaternion_to_matrix
from torchgeom.skill import DEFAULT_FLOOR, SANE_REG_RANGE

F64 = torch.float64
M, T = 6, 40


def _poses(g, n, spatial_dim):
    pos = torch.randn(n, spatial_dim, dtype=F64, generator=g)
    if spatial_dim == 2:
        return pos, torch.randn(n, dtype=F64, generator=g)
    return pos, quaternion_to_matrix(torch.nn.functional.normalize(torch.randn(n, 4, dtype=F64, generator=g), dim=-1))


def test_polar_chart_jacobian_in_closed_form(generator):
    pos, angle = _poses(generator, 5, 2)
    polar = systems_2d()[1]
    rho, phi = pos.norm(dim=-1), torch.atan2(pos[:, 1], pos[:, 0])
    zero, one = torch.zeros_like(rho), torch.ones_like(rho)
    # d(x, y, heading) / d(phi, rho, heading - phi): the S^1 coordinate is the signed angle.
    expected = torch.stack(
        (
            torch.stack((-rho * phi.sin(), phi.cos(), zero), -1),
            torch.stack((rho * phi.cos(), phi.sin(), zero), -1),
            torch.stack((one, zero, one), -1),
        ),
        -2,
    )
    torch.testing.assert_close(chart_jacobian(polar, polar.encode(pos, angle)), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("spatial_dim", [2, 3])
def test_the_floor_is_one_pose_uncertainty_in_every_system(spatial_dim, generator):
    """|det J| is the change of volume of the position coordinates (log_volume, computed apart),
    so the floor's likelihood score log|F_n| + 2 log|det J_n| is the same in every system."""
    pos, ori = _poses(generator, 5, spatial_dim)
    systems = systems_2d() if spatial_dim == 2 else systems_3d()
    F = cartesian_floor(spatial_dim, 1e-3, 2e-3, pos)
    for system in systems:
        mu = system.encode(pos, ori)
        J = chart_jacobian(system, mu)
        torch.testing.assert_close(torch.linalg.det(J).abs().log(), system.log_volume(pos), rtol=0, atol=1e-10)
        floor = physical_floor(system, mu, 1e-3, 2e-3)
        torch.testing.assert_close(
            J @ floor @ J.transpose(-1, -2), F.expand_as(floor), rtol=0, atol=1e-9 * F.max().item()
        )
        torch.testing.assert_close(
            torch.logdet(floor) + 2 * system.log_volume(pos), torch.logdet(F).expand(5), rtol=0, atol=1e-9
        )


def _arcs(g, scale=1.0, spread=1.2):
    """Approaches along arcs about the object, pointing at it, radius shrinking (3 mm noise)."""
    phi = spread * torch.rand(M, 1, dtype=F64, generator=g) + torch.linspace(0, 0.3, T, dtype=F64)
    rho = torch.linspace(0.45, 0.15, T, dtype=F64) + 0.003 * torch.randn(M, T, dtype=F64, generator=g)
    pos = rho[..., None] * torch.stack((phi.cos(), phi.sin()), -1)
    return scale * pos, phi + math.pi + 0.02 * torch.randn(M, T, dtype=F64, generator=g)


def _fit(data, n_phases=3, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        skill = Skill.fit(*data, systems_2d(), n_phases, **kw)
    return skill, [str(w.message) for w in caught if "regularisation alone" in str(w.message)]


def test_a_clear_cut_selection_does_not_warn(generator):
    skill, warned = _fit(_arcs(generator, spread=3.0), criterion="likelihood")  # from all around
    assert not warned
    stability = skill.stability()
    assert (stability.selected == 1).all() and (stability.margin > 1).all(), skill.report()
    assert (stability.flip_factor > SANE_REG_RANGE[1]).all()
    assert "margin" in skill.report() and "flips at" in skill.report()


def test_a_selection_that_the_floor_decides_warns_and_flips_where_reported(generator):
    # No spread in direction: the likelihood's decision rests on the floor.
    data = _arcs(generator, spread=0.0)
    skill, warned = _fit(data, criterion="likelihood")
    flips = skill.stability().flip_factor
    column = int(flips.log().abs().argmin())
    f = flips[column].item()
    assert 1e-3 < f < 1e3, skill.report()
    assert bool(warned) == (SANE_REG_RANGE[0] < f < SANE_REG_RANGE[1])
    # Independent refits with the floor scaled just below and above the reported factor.
    floor = torch.tensor(DEFAULT_FLOOR, dtype=F64)
    refit = lambda factor: _fit(data, criterion="likelihood", floor=tuple((factor * floor).tolist()))  # noqa: E731
    assert refit(0.95 * f)[0].stability().selected[column] != refit(1.05 * f)[0].stability().selected[column]
    # Moved so that the flip lies at x1 it warns; at x30, outside the sane range, it does not.
    assert refit(f)[1]
    assert not refit(f / 30)[1]


def test_likelihood_scores_are_scale_free_with_the_relative_floor(generator):
    # One phase: the phase GMM (whose ridge is not scale-free) plays no part.
    data = _arcs(generator)
    scaled = (10 * data[0], data[1])
    gap = lambda skill: skill.phase_scores[1] - skill.phase_scores[0]  # noqa: E731
    a, b = (_fit(x, 1, criterion="likelihood")[0] for x in (data, scaled))
    torch.testing.assert_close(gap(a), gap(b), rtol=0, atol=1e-8)
    # A ridge in each system's own units is not: it does not scale with the positions.
    c, d = (_fit(x, 1, criterion="likelihood", floor=None, reg=1e-4)[0] for x in (data, scaled))
    assert (gap(c) - gap(d)).abs().max() > 1e-2


def test_bad_floor():
    data = _arcs(torch.Generator().manual_seed(0))
    for floor in [(1e-3,), (0.0, 1e-3), (1e-3, float("inf"))]:
        with pytest.raises(ValueError, match="floor"):
            Skill.fit(*data, systems_2d(), 3, floor=floor)
    with pytest.raises(ValueError, match="reg"):
        Skill.fit(*data, systems_2d(), 3, reg=-1.0)


def test_float32_fits_with_the_floor_and_agrees(generator):
    data = _arcs(generator, spread=3.0)
    single = _fit((data[0].float(), data[1].float()), criterion="likelihood", terminal_steps=2, terminal_cov="final")[0]
    double = _fit(data, criterion="likelihood", terminal_steps=2, terminal_cov="final")[0]
    assert single.references[1].covs.dtype == torch.float32
    assert torch.equal(single.stability().selected, double.stability().selected)
    torch.testing.assert_close(single.stability().margin, double.stability().margin.float(), rtol=0, atol=1e-3)
