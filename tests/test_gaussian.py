"""Manifold Gaussians: fit, log-density against independent closed forms, bad input."""

import math

import pytest
import torch

from torchgeom import Cylindrical, Euclidean, ManifoldGaussian, Product, Sphere, UnitQuaternion

F64 = torch.float64


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _samples(manifold, shape, scale, g):
    v = scale * torch.randn(*shape, manifold.dim, dtype=F64, generator=g)
    base = manifold.exp(0.3 * torch.ones(manifold.dim, dtype=F64), manifold.origin())
    return manifold.exp(v, base)


MANIFOLDS = [Euclidean(3), Sphere(1), Sphere(2), UnitQuaternion(), Cylindrical().manifold]


@pytest.mark.parametrize("manifold", MANIFOLDS, ids=repr)
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_fit_shapes_and_positive_definite(manifold, batch):
    x = _samples(manifold, (*batch, 30), 0.2, _gen(1))
    g = ManifoldGaussian.fit(manifold, x)
    assert g.mean.shape == (*batch, manifold.ambient_dim)
    assert g.cov.shape == (*batch, manifold.dim, manifold.dim)
    assert torch.linalg.eigvalsh(g.cov).min() > 0
    assert torch.allclose(g.logdet(), torch.logdet(g.cov))
    eye = torch.eye(manifold.dim, dtype=F64).expand_as(g.cov)
    assert torch.allclose(g.precision @ g.cov, eye, atol=1e-8)
    # The fitted mean is stationary: residuals average to zero in its tangent space.
    assert manifold.log(x, g.mean[..., None, :]).mean(-2).abs().max() < 1e-9


def test_euclidean_log_prob_matches_torch_multivariate_normal():
    x = torch.randn(50, 3, dtype=F64, generator=_gen(2)) @ torch.tensor(
        [[1.0, 0.3, 0], [0, 0.5, 0.2], [0, 0, 0.1]], dtype=F64
    )
    g = ManifoldGaussian.fit(Euclidean(3), x, reg=0.0)
    ref = torch.distributions.MultivariateNormal(x.mean(0), covariance_matrix=torch.cov(x.T, correction=0))
    y = torch.randn(7, 3, dtype=F64, generator=_gen(3))
    assert torch.allclose(g.log_prob(y), ref.log_prob(y), atol=1e-10)


def test_circle_log_prob_is_a_normal_on_wrapped_angles():
    angles = torch.tensor([3.0, 3.1, -3.1, 2.9, -3.05], dtype=F64)  # straddling +-pi
    x = torch.stack((torch.cos(angles), torch.sin(angles)), -1)
    g = ManifoldGaussian.fit(Sphere(1), x, reg=0.0)
    unwrapped = torch.remainder(angles, 2 * math.pi)
    mu, var = unwrapped.mean(), unwrapped.var(correction=0)
    assert math.atan2(g.mean[1], g.mean[0]) % (2 * math.pi) == pytest.approx(mu.item(), abs=1e-10)
    assert g.cov.item() == pytest.approx(var.item(), rel=1e-10)
    at = torch.tensor([2.5, math.pi, 3.7], dtype=F64)  # within pi of the mean: no wrap in the log
    y = torch.stack((torch.cos(at), torch.sin(at)), -1)
    ref = torch.distributions.Normal(mu, var.sqrt()).log_prob(at)
    assert torch.allclose(g.log_prob(y), ref, atol=1e-10)


def test_weights_equal_duplicated_samples():
    m = Product([Sphere(1), Euclidean(1), UnitQuaternion()])
    x = _samples(m, (6,), 0.3, _gen(4))
    counts = torch.tensor([1, 3, 2, 1, 4, 2], dtype=F64)
    weighted = ManifoldGaussian.fit(m, x, weights=counts)
    repeated = ManifoldGaussian.fit(m, x.repeat_interleave(counts.long(), 0))
    assert m.dist(weighted.mean, repeated.mean) < 1e-10
    assert torch.allclose(weighted.cov, repeated.cov, atol=1e-10)


def test_one_hot_weights_give_that_point_and_reg():
    x = _samples(UnitQuaternion(), (5,), 0.5, _gen(5))
    g = ManifoldGaussian.fit(UnitQuaternion(), x, weights=torch.tensor([0, 0, 1.0, 0, 0], dtype=F64), reg=1e-3)
    assert UnitQuaternion().dist(g.mean, x[2]) < 1e-12
    assert torch.allclose(g.cov, 1e-3 * torch.eye(3, dtype=F64))


def test_quaternion_fit_ignores_sign_of_samples():
    x = _samples(UnitQuaternion(), (20,), 0.3, _gen(6))
    flipped = x * torch.where(torch.rand(20, 1, generator=_gen(7)) < 0.5, -1.0, 1.0).to(F64)
    a, b = ManifoldGaussian.fit(UnitQuaternion(), x), ManifoldGaussian.fit(UnitQuaternion(), flipped)
    assert UnitQuaternion().dist(a.mean, b.mean) < 1e-10
    assert torch.allclose(a.cov, b.cov, atol=1e-10)


def test_module_buffers_move_with_to():
    g = ManifoldGaussian.fit(Sphere(2), _samples(Sphere(2), (10,), 0.2, _gen(8)))
    assert set(g.state_dict()) == {"mean", "cov"}
    g32 = g.to(torch.float32)
    assert g32.mean.dtype == torch.float32 and g32.cov.dtype == torch.float32


def test_bad_input():
    m = Sphere(2)
    x = _samples(m, (10,), 0.2, _gen(9))
    with pytest.raises(ValueError, match="cov must have shape"):
        ManifoldGaussian(m, x[0], torch.eye(3, dtype=F64))
    with pytest.raises(ValueError, match="cov must be positive definite"):
        ManifoldGaussian(m, x[0], torch.diag(torch.tensor([1.0, -1.0], dtype=F64)))
    with pytest.raises(ValueError, match="cov must be symmetric"):
        ManifoldGaussian(m, x[0], torch.tensor([[1.0, 0.5], [0.0, 1.0]], dtype=F64))
    with pytest.raises(ValueError, match="reg must be"):
        ManifoldGaussian.fit(m, x, reg=-1.0)
    with pytest.raises(ValueError, match="weights must not be all zero"):
        ManifoldGaussian.fit(m, x, weights=torch.zeros(10, dtype=F64))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., N, 3\)"):
        ManifoldGaussian.fit(m, x[0])
    with pytest.raises(ValueError, match="x must have unit norm"):
        ManifoldGaussian.fit(m, 2 * x)


def test_weights_broadcast_over_shared_samples():
    """K weightings of one sample set, as the skill's per-phase Gaussians use them."""
    m = Sphere(2)
    x = _samples(m, (20,), 0.3, _gen(10))
    w = torch.rand(3, 20, dtype=F64, generator=_gen(11))
    shared = m.mean(x, w)
    copied = m.mean(x.expand(3, 20, 3), w)
    assert shared.shape == (3, 3)
    assert torch.allclose(shared, copied, atol=1e-14)
    with pytest.raises(ValueError, match="N = 20 samples"):
        m.mean(x, torch.rand(3, 19, dtype=F64))
