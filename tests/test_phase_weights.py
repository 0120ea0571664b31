"""Phases and per-step references against direct computations: temporal weights with unequal
priors, the EM likelihood and BIC (scipy), per-phase Gaussians and their stepwise and blended
references (weighted moments by hand), the tie margin, and determinism across processes."""

import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal, norm

from torchgeom import Cartesian2D, PhaseModel, Skill, suggest_n_phases, systems_2d
from torchgeom.skill import LIKELIHOOD_TIE_MARGIN

F64 = torch.float64
M, T = 6, 30


def _unequal_segments(seed=0):
    """Dwell at two places: the first for 70% of the time, the second for 30% (unequal priors)."""
    g = torch.Generator().manual_seed(seed)
    first = torch.arange(T) < int(0.7 * T)
    centres = torch.where(first[:, None], torch.tensor([0.0, 0.0], dtype=F64), torch.tensor([0.3, 0.1], dtype=F64))
    return centres.expand(M, T, 2) + 0.01 * torch.randn(M, T, 2, dtype=F64, generator=g)


def _samples(positions):
    t = np.linspace(0, 1, positions.shape[1])
    return np.concatenate((np.broadcast_to(t, positions.shape[:2])[..., None], positions.numpy()), -1).reshape(-1, 3)


def test_temporal_weights_keep_unequal_priors():
    priors = torch.tensor([0.8, 0.2], dtype=F64)
    means = torch.tensor([[0.3, 0.0], [0.6, 1.0]], dtype=F64)
    covs = torch.stack(
        [torch.diag(torch.tensor([0.04, 1.0], dtype=F64)), torch.diag(torch.tensor([0.01, 1.0], dtype=F64))]
    )
    h = PhaseModel(priors, means, covs).temporal_weights(11).numpy()
    t = np.linspace(0, 1, 11)
    joint = np.stack([p * norm.pdf(t, m, math.sqrt(c)) for p, m, c in ((0.8, 0.3, 0.04), (0.2, 0.6, 0.01))])
    np.testing.assert_allclose(h, joint / joint.sum(0), rtol=1e-12, atol=1e-14)


def test_fitted_priors_likelihood_and_bic_against_scipy():
    x = _unequal_segments()
    model = PhaseModel.fit(x, 2)
    np.testing.assert_allclose(sorted(model.priors.tolist()), [0.3, 0.7], atol=0.02)
    samples = _samples(x)
    pi, mu, cov = model.priors.numpy(), model.means.numpy(), model.covs.numpy()
    density = sum(pi[k] * multivariate_normal(mu[k], cov[k]).pdf(samples) for k in range(2))
    ll = np.log(density).mean()
    assert model.log_likelihood[-1] == pytest.approx(ll, abs=1e-6)  # EM stops within tol 1e-7
    n_params = 1 + 2 * 3 + 2 * 6  # priors, means, symmetric covariances
    bic = -2 * model.log_likelihood[-1] * len(samples) + n_params * math.log(len(samples))
    assert model.bic() == pytest.approx(bic, rel=1e-12)
    h = model.temporal_weights(T).numpy()
    t = np.linspace(0, 1, T)
    joint = np.stack([pi[k] * norm.pdf(t, mu[k, 0], math.sqrt(cov[k, 0, 0])) for k in range(2)])
    np.testing.assert_allclose(h, joint / joint.sum(0), rtol=1e-10, atol=1e-12)
    assert suggest_n_phases(x, range(1, 4))[0] == 2


def _demos(g, spread=0.1):
    """Planar approaches to the origin from directions spread by ``spread`` rad, pointing at it."""
    phi = spread * (torch.rand(M, 1, dtype=F64, generator=g) - 0.5)
    rho = torch.linspace(0.5, 0.2, T, dtype=F64)[None, :]
    pos = rho[..., None] * torch.stack((phi.cos(), phi.sin()), -1) + 0.003 * torch.randn(
        M, T, 2, dtype=F64, generator=g
    )
    return pos, (phi + math.pi).expand(M, T) + 0.02 * torch.randn(M, T, dtype=F64, generator=g)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _coordinates(system, pos, ang):
    """Samples as (N, 3) numbers and which columns are angles, by hand."""
    x, y, a = pos[..., 0].reshape(-1), pos[..., 1].reshape(-1), ang.reshape(-1)
    if isinstance(system, Cartesian2D):
        return np.stack((x, y, a), -1), np.array([False, False, True])
    phi = np.arctan2(y, x)
    return np.stack((phi, np.hypot(x, y), a - phi), -1), np.array([True, False, True])


def _weighted_moments(values, angles, w, reg=0.0):
    """Weighted Fréchet mean and tangent covariance on a product of lines and circles."""
    w = w / w.sum()
    mean = np.where(angles, values[w.argmax()], (w[:, None] * values).sum(0))  # circles: from the heaviest sample
    for _ in range(100):  # circles: the Gauss-Newton iteration of the mean, by coordinate
        step = (w[:, None] * _wrap(values - mean)).sum(0)
        mean = np.where(angles, mean + step, mean)
    d = np.where(angles, _wrap(values - mean), values - mean)
    return mean, np.einsum("n,ni,nj->ij", w, d, d) + reg * np.eye(values.shape[1])


def _as_numbers(system, points):
    """Manifold points (..., 4) or (..., 5) -> the (..., 3) numbers of :func:`_coordinates`."""
    p = points.numpy()
    if isinstance(system, Cartesian2D):
        return np.stack((p[..., 0], p[..., 1], np.arctan2(p[..., 3], p[..., 2])), -1)
    return np.stack((np.arctan2(p[..., 1], p[..., 0]), p[..., 2], np.arctan2(p[..., 4], p[..., 3])), -1)


def _assert_same_point(actual, expected, angles, atol):
    np.testing.assert_allclose(np.where(angles, _wrap(actual - expected), actual - expected), 0.0, atol=atol)


@pytest.fixture(scope="module")
def demos():
    return _demos(torch.Generator().manual_seed(3), spread=0.6)


@pytest.mark.parametrize("system", systems_2d(), ids=lambda s: s.name)
def test_per_phase_gaussians_and_stepwise_references_are_the_weighted_moments(system, demos):
    pos, ang = demos
    skill = Skill.fit(pos, ang, [system], 3, floor=None, reg=1e-6)  # the ridge alone: moments + reg I
    values, angles = _coordinates(system, pos.numpy(), ang.numpy())
    weights = skill.h.repeat(1, M).numpy()  # sample (m, t) at m * T + t
    gaussian = skill.gaussians[0]
    for k in range(3):
        mean, cov = _weighted_moments(values, angles, weights[k], reg=1e-6)
        _assert_same_point(_as_numbers(system, gaussian.mean[k]), mean, angles, 1e-10)
        np.testing.assert_allclose(gaussian.cov[k].numpy(), cov, rtol=1e-8, atol=1e-14)
    phase = skill.h.argmax(0)
    assert len(torch.unique(phase)) == 3
    torch.testing.assert_close(skill.references[0].covs, gaussian.cov[phase], rtol=0, atol=0)
    torch.testing.assert_close(skill.references[0].means, gaussian.mean[phase], rtol=0, atol=0)


@pytest.mark.parametrize("system", systems_2d(), ids=lambda s: s.name)
def test_blended_covariances_include_the_spread_of_the_means(system, demos):
    """On circles and lines tangent bases are aligned everywhere, so moment matching is exact."""
    pos, ang = demos
    skill = Skill.fit(pos, ang, [system], 3, references="blended")
    gaussian, ref, h = skill.gaussians[0], skill.references[0], skill.h.numpy()
    means = _as_numbers(system, gaussian.mean)  # (K, 3)
    angles = _coordinates(system, pos.numpy(), ang.numpy())[1]
    spread_matters = 0.0
    for t in range(T):
        mean, spread = _weighted_moments(means, angles, h[:, t])
        cov = np.einsum("k,kij->ij", h[:, t], gaussian.cov.numpy()) + spread
        _assert_same_point(_as_numbers(system, ref.means[t]), mean, angles, 1e-9)
        np.testing.assert_allclose(ref.covs[t].numpy(), cov, rtol=1e-8, atol=1e-13)
        spread_matters = max(spread_matters, np.abs(spread).max() / np.abs(cov).max())
    assert spread_matters > 0.1  # the test data make the term visible


def test_default_tie_margin_of_the_likelihood_criterion():
    """Polar scores slightly better than Cartesian (by ~0.05) on near-straight approaches: within
    the default margin of 1 the simpler system (first in the list) wins; with no margin polar does."""
    pos, ang = _demos(torch.Generator().manual_seed(0))
    old_ridge = dict(floor=None, reg=1e-6)  # the data's own near-tie, not the physical floor's
    default = Skill.fit(pos, ang, systems_2d(), 3, criterion="likelihood", **old_ridge)
    assert default.tie_margin == LIKELIHOOD_TIE_MARGIN == 1.0
    gap = default.scores[0] - default.scores[1]
    assert ((gap > 0) & (gap < 1.0)).all(), gap
    assert (default.selected == 0).all()
    strict = Skill.fit(pos, ang, systems_2d(), 3, criterion="likelihood", tie_margin=0.0, **old_ridge)
    assert (strict.selected == 1).all()
    logdet = Skill.fit(pos, ang, systems_2d(), 3, **old_ridge)
    assert logdet.tie_margin == 0.0
    torch.testing.assert_close(logdet.selected, logdet.scores.argmin(0))


_DIGEST = textwrap.dedent(
    """
    import hashlib, math, sys, torch
    from torchgeom import Skill, systems_2d
    torch.manual_seed(int(sys.argv[1]))  # a different global state in each process
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 30, dtype=torch.float64)
    pos = torch.stack((0.6 - 0.3 * t, 0.3 * t), -1).expand(5, 30, 2) + 0.01 * torch.randn(5, 30, 2, dtype=torch.float64, generator=g)
    ang = (0.5 * t).expand(5, 30) + 0.02 * torch.randn(5, 30, dtype=torch.float64, generator=g)
    skill = Skill.fit(pos, ang, systems_2d(), 3, references="blended")
    digest = hashlib.sha256()
    for x in (skill.phases.means, skill.phases.covs, skill.h, *(r.covs for r in skill.references), skill.scores):
        digest.update(x.numpy().tobytes())
    print(digest.hexdigest())
    """
)


def test_fit_is_deterministic_across_processes():
    """Two fresh interpreters with different global seeds and hash seeds fit bit-identical skills."""
    root = str(Path(__file__).resolve().parents[1])
    runs = [
        subprocess.Popen(
            [sys.executable, "-c", _DIGEST, seed],
            stdout=subprocess.PIPE,
            text=True,
            cwd=root,
            env={**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": root},
        )
        for seed in ("1", "2")
    ]  # concurrently: each start imports torch
    digests = [run.communicate(timeout=120)[0].strip() for run in runs]
    assert [run.returncode for run in runs] == [0, 0]
    assert len(digests[0]) == 64 and digests[0] == digests[1]


def test_em_stops_when_converged_and_warns_when_not():
    x = _unequal_segments(seed=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        model = PhaseModel.fit(x, 2)
    assert 2 <= len(model.log_likelihood) < 100
    with pytest.warns(RuntimeWarning, match="EM did not converge in max_iter=1") as caught:
        PhaseModel.fit(x, 2, max_iter=1)
    if "MUTANT_UNDER_TEST" not in os.environ:  # mutmut's trampolines add a frame
        assert caught[0].filename == __file__  # the warning points at the caller


def test_two_time_steps_and_as_many_phases_as_steps():
    x = _unequal_segments()[:, [0, -1]]  # (M, 2, 2)
    assert PhaseModel.fit(x, 2).temporal_weights(2).argmax(0).tolist() == [0, 1]
    _, bics = suggest_n_phases(x, range(1, 4))
    assert sorted(bics) == [1, 2]  # candidates up to T


def test_time_is_sampled_in_the_data_dtype():
    """The time column is ``i / (T - 1)`` in float64, not a float32 linspace promoted."""
    x = _unequal_segments()
    model = PhaseModel.fit(x, 1)  # one component: its mean time is the mean of the times
    assert model.means[0, 0].item() == pytest.approx(np.linspace(0, 1, T).mean(), abs=1e-15)
    h = PhaseModel(model.priors, model.means, model.covs).temporal_weights(3)
    assert h.dtype == F64


def test_suggest_n_phases_passes_its_fit_options():
    x = _unequal_segments()
    _, bics = suggest_n_phases(x, range(1, 3), reg=0.05)
    for k in (1, 2):
        assert bics[k] == pytest.approx(PhaseModel.fit(x, k, reg=0.05).bic(), rel=1e-12)
