"""Batched manifold Gaussians against scipy, and the fit's options reaching the mean."""

import warnings

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from torchgeom import Euclidean, ManifoldGaussian, Sphere

F64 = torch.float64


def test_batched_log_prob_broadcasts_points_against_gaussians():
    g = torch.Generator().manual_seed(0)
    K, N, d = 3, 7, 3
    x = torch.randn(K, 20, d, dtype=F64, generator=g) * torch.tensor([1.0, 0.5, 2.0], dtype=F64)
    gaussian = ManifoldGaussian.fit(Euclidean(d), x, reg=1e-3)  # batch (K,)
    points = torch.randn(N, 1, d, dtype=F64, generator=g)  # (N, 1, d) against (K,): (N, K)
    log_p = gaussian.log_prob(points)
    assert log_p.shape == (N, K)
    for k in range(K):
        expected = multivariate_normal(gaussian.mean[k].numpy(), gaussian.cov[k].numpy()).logpdf(points[:, 0].numpy())
        np.testing.assert_allclose(log_p[:, k].numpy(), expected, rtol=1e-12)
    np.testing.assert_allclose(gaussian.logdet().numpy(), np.linalg.slogdet(gaussian.cov.numpy())[1], rtol=1e-12)
    np.testing.assert_allclose(
        (gaussian.precision @ gaussian.cov).numpy(), np.broadcast_to(np.eye(d), (K, d, d)), atol=1e-10
    )


def test_batched_fit_of_a_grid_of_weightings():
    """Weights (2, 3, N) of shared samples (N, d): six Gaussians, each the weighted moments."""
    g = torch.Generator().manual_seed(1)
    x = torch.randn(15, 2, dtype=F64, generator=g)
    w = torch.rand(2, 3, 15, dtype=F64, generator=g)
    gaussian = ManifoldGaussian.fit(Euclidean(2), x, w, reg=0.0)
    assert gaussian.mean.shape == (2, 3, 2) and gaussian.cov.shape == (2, 3, 2, 2)
    for i in range(2):
        for j in range(3):
            p = w[i, j] / w[i, j].sum()
            mean = (p[:, None] * x).sum(0)
            torch.testing.assert_close(gaussian.mean[i, j], mean)
            torch.testing.assert_close(gaussian.cov[i, j], torch.einsum("n,ni,nj->ij", p, x - mean, x - mean))


@pytest.mark.parametrize("option", ["tol", "max_iter"])
def test_fit_passes_its_iteration_options_to_the_mean(option):
    """A loose tolerance or one iteration stops the Fréchet mean early: the fit's mean moves."""
    g = torch.Generator().manual_seed(2)
    sphere = Sphere(2)
    x = sphere.exp(0.8 * torch.randn(30, 2, dtype=F64, generator=g), sphere.origin().expand(30, -1))
    exact = ManifoldGaussian.fit(sphere, x).mean
    kwargs = {"tol": 10.0} if option == "tol" else {"max_iter": 1}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # one iteration warns by design
        early = ManifoldGaussian.fit(sphere, x, **kwargs).mean
        direct = sphere.mean(x, **kwargs)
    assert sphere.dist(early, exact) > 1e-6
    torch.testing.assert_close(early, direct)


def test_mean_and_cov_batches_that_do_not_broadcast_are_named():
    with pytest.raises(
        ValueError, match=r"leading dimensions of mean, cov must broadcast, got mean \(5,\), cov \(4,\)"
    ):
        ManifoldGaussian(Euclidean(3), torch.zeros(5, 3, dtype=F64), torch.eye(3, dtype=F64).expand(4, 3, 3))
