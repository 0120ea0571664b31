"""Every public entry point in float64 and float32 (and float16 where torch has the kernels):
the dtype follows the inputs and float32 agrees with float64 to float32's precision."""

import math

import pytest
import torch
from conftest import MANIFOLDS, _label

from torchgeom import (
    Cylindrical,
    Euclidean,
    ManifoldGaussian,
    PhaseModel,
    PlanarArm,
    Skill,
    ilqr,
    systems_2d,
    systems_3d,
)
from torchgeom.rotations import approach_frame, quaternion_to_matrix

F64 = torch.float64
ARM = PlanarArm([0.5, 0.4, 0.3])
# float32 results of well-conditioned computations agree with float64 to a few 1e-6; the
# tolerance allows the conditioning of a Fréchet-mean iteration or an EM fit (1e-4 relative).
F32_TOL = dict(rtol=1e-4, atol=1e-4)


def _points(manifold, n, g):
    v = 0.4 * torch.randn(n, manifold.dim, dtype=F64, generator=g)
    return manifold.exp(v, manifold.origin().expand(n, -1))


@pytest.mark.parametrize("manifold", MANIFOLDS, ids=_label)
@pytest.mark.parametrize("low", [torch.float32, torch.float16], ids=["f32", "f16"])
def test_manifold_maps_and_mean_follow_the_dtype(manifold, low, generator):
    x = _points(manifold, 12, generator)
    mu = manifold.mean(x)
    v = manifold.log(x, mu)
    tol = F32_TOL if low == torch.float32 else dict(rtol=0.0, atol=5e-3)  # float16: eps 1e-3
    mu_low = manifold.mean(x.to(low))
    v_low = manifold.log(x.to(low), mu_low)
    back = manifold.exp(v_low, mu_low)
    for t in (mu_low, v_low, back, manifold.dist(x.to(low), mu_low)):
        assert t.dtype == low
    torch.testing.assert_close(mu_low.double(), mu, **tol)
    torch.testing.assert_close(v_low.double(), v, **tol)
    torch.testing.assert_close(back.double(), x, **tol)


@pytest.mark.parametrize("system", systems_3d() + systems_2d(), ids=lambda s: f"{s.spatial_dim}d-{s.name}")
@pytest.mark.parametrize("low", [torch.float32, torch.float16], ids=["f32", "f16"])
def test_encode_decode_follow_the_dtype(system, low, generator):
    p = 0.2 + 0.3 * torch.rand(8, system.spatial_dim, dtype=F64, generator=generator)
    if system.spatial_dim == 3:
        o = approach_frame(-p / p.norm(dim=-1, keepdim=True))
    else:
        o = torch.rand(8, dtype=F64, generator=generator) * 2 - 1
    x = system.encode(p, o)
    x_low = system.encode(p.to(low), o.to(low))
    p_low, o_low = system.decode(x_low)
    assert x_low.dtype == p_low.dtype == o_low.dtype == low
    tol = F32_TOL if low == torch.float32 else dict(rtol=0.0, atol=1e-2)
    # Quaternions are compared as rotations (q and -q are one).
    assert system.manifold.dist(x_low.double(), x).max() < tol["atol"] * 10
    torch.testing.assert_close(p_low.double(), p, **tol)
    torch.testing.assert_close(o_low.double(), o, **tol)


@pytest.mark.parametrize("kind", ["euclidean", "cylindrical"])
def test_float32_gaussian_fits_are_accepted(kind, generator):
    """The review's reproduction: 6/50 Euclidean(3) and 21/50 cylindrical float32 fits raised
    "cov must be symmetric" (the einsum's float32 rounding is not symmetric)."""
    system = Cylindrical()
    for _ in range(50):
        p = torch.randn(40, 3, generator=generator)
        if kind == "euclidean":
            manifold, x = Euclidean(3), p
        else:  # random orientations, so that the covariance is well conditioned (not just reg)
            manifold = system.manifold
            x = system.encode(
                p + torch.tensor([3.0, 0.0, 0.0]),
                quaternion_to_matrix(torch.tensor([1.0, 0, 0, 0]) + 0.3 * torch.randn(40, 4, generator=generator)),
            )
        g = ManifoldGaussian.fit(manifold, x)
        assert torch.equal(g.cov, g.cov.transpose(-1, -2))  # symmetrised, not merely within tolerance
        assert g.cov.dtype == g.precision.dtype == g.logdet().dtype == g.log_prob(x).dtype == torch.float32
        ref = ManifoldGaussian.fit(manifold, x.double())
        torch.testing.assert_close(g.cov.double(), ref.cov, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(g.log_prob(x).double(), ref.log_prob(x.double()), rtol=1e-3, atol=1e-3)


def test_user_covariances_asymmetric_beyond_rounding_are_refused():
    for dtype in (torch.float32, F64):
        cov = torch.eye(3, dtype=dtype)
        cov[0, 1] = 1e-3
        with pytest.raises(ValueError, match="cov must be symmetric"):
            ManifoldGaussian(Euclidean(3), torch.zeros(3, dtype=dtype), cov)
        cov[1, 0] = 0.5
        cov[0, 1] = 0.5 * (1 + 4 * torch.finfo(dtype).eps)  # rounding-level asymmetry is accepted
        ManifoldGaussian(Euclidean(3), torch.zeros(3, dtype=dtype), cov)


def test_half_precision_gaussians_and_phases_name_the_dtype():
    x = torch.randn(10, 3, dtype=torch.float16)
    with pytest.raises(TypeError, match=r"x must be float32 or float64 .* got torch.float16"):
        ManifoldGaussian.fit(Euclidean(3), x)
    with pytest.raises(TypeError, match=r"cov must be float32 or float64"):
        ManifoldGaussian(Euclidean(3), torch.zeros(3, dtype=torch.bfloat16), torch.eye(3, dtype=torch.bfloat16))
    with pytest.raises(TypeError, match=r"positions must be float32 or float64"):
        PhaseModel.fit(x[None], 2)


def _planar_demos(g):
    M, T = 5, 30
    t = torch.linspace(0, 1, T, dtype=F64)
    pos = torch.stack((0.6 - 0.3 * t, 0.3 * t), -1).expand(M, T, 2) + 0.01 * torch.randn(
        M, T, 2, dtype=F64, generator=g
    )
    ang = (0.5 * t).expand(M, T) + 0.02 * torch.randn(M, T, dtype=F64, generator=g)
    return pos, ang


def _ring_demos(g):
    M, T = 6, 30
    phi = (2 * math.pi * torch.rand(M, 1, dtype=F64, generator=g)).expand(M, T)
    radial = torch.stack((phi.cos(), phi.sin(), torch.zeros_like(phi)), -1)
    rho = torch.linspace(0.45, 0.15, T, dtype=F64)[None, :, None]
    pos = rho * radial + torch.tensor([0, 0, 0.1], dtype=F64) + 0.003 * torch.randn(M, T, 3, dtype=F64, generator=g)
    return pos, approach_frame(-radial)


def test_phase_model_in_float32(generator):
    pos, _ = _planar_demos(generator)
    ref = PhaseModel.fit(pos, 3)
    low = PhaseModel.fit(pos.float(), 3)
    h = low.temporal_weights(30)
    assert low.means.dtype == low.covs.dtype == h.dtype == torch.float32
    # EM stops where float32 no longer resolves the log-likelihood's improvement, so the
    # parameters differ along the likelihood's flat directions; the fit is as good in float64.
    as_f64 = PhaseModel(low.priors.double(), low.means.double(), low.covs.double())
    t = torch.linspace(0, 1, 30, dtype=F64)
    x = torch.cat((t.expand(5, 30)[..., None], pos), -1).reshape(150, 3)
    ll = torch.logsumexp(as_f64._log_joint(x), -1).mean().item()
    assert abs(ll - ref.log_likelihood[-1]) < 1e-4 * abs(ref.log_likelihood[-1]), (ll, ref.log_likelihood[-1])
    assert (low.phase_of_step(30) == ref.phase_of_step(30)).double().mean() > 0.9


@pytest.mark.parametrize("references", ["stepwise", "blended"])
@pytest.mark.parametrize("demos", ["planar", "ring"])
def test_skill_fit_and_residual_in_float32(demos, references, generator, monkeypatch):
    """The review's reproduction: Skill.fit on float32 planar data raised "cov must be symmetric".

    The scores' float32 error has two sources. (1) The phase model's EM, which stops where
    float32 no longer resolves its improvement (test_phase_model_in_float32): its weights ``h``
    move by up to 0.2 on ring demonstrations (seeds 1-3), and a step crossing a phase boundary
    takes the other phase's score, nats away; only the selection is compared end to end.
    (2) The covariances themselves, with ``h`` held fixed: the float64 reference is fitted with
    the float32 fit's phases. To first order ``|d log|S|| = |tr(S^-1 dS)| <= d ||S^-1|| ||dS||``,
    and a float32 ``S`` carries ``||dS|| ~ eps32 ||S||``: the bound ``d * eps32 * cond(S)``
    per step (plus the score's own rounding). Measured: the error is at most 0.3 of this bound
    here and at most ``1.0 * eps32 * cond`` on ring seeds 1-3 (``cond`` 4e6-1e7: the floor
    holds the directions the demonstrations do not vary in).
    """
    pos, ori = (_planar_demos if demos == "planar" else _ring_demos)(generator)
    systems = systems_2d() if demos == "planar" else systems_3d()
    ref = Skill.fit(pos, ori, systems, 3, references=references, criterion="likelihood")
    low = Skill.fit(pos.float(), ori.float(), systems, 3, references=references, criterion="likelihood")
    assert low.h.dtype == low.scores.dtype == torch.float32
    assert torch.equal(low.selected, ref.selected)
    phases = PhaseModel(low.phases.priors.double(), low.phases.means.double(), low.phases.covs.double())
    monkeypatch.setattr(PhaseModel, "fit", classmethod(lambda cls, *args, **kwargs: phases))
    same_phases = Skill.fit(pos, ori, systems, 3, references=references, criterion="likelihood")
    eps = torch.finfo(torch.float32).eps
    cond = torch.stack([torch.linalg.cond(r.covs) for r in same_phases.references])  # (n_systems, T)
    bound = systems[0].manifold.dim * eps * (cond + same_phases.scores.abs())
    error = (low.scores.double() - same_phases.scores).abs()
    assert (error <= bound).all(), (error / bound).max()
    if demos == "planar":
        for strategy in ("selected", "fusion", "system:1"):
            residual, precision = low.residual(ARM, strategy, torch.tensor([0.1, 0.0]), torch.tensor(0.2))
            assert precision.dtype == torch.float32
            f, J = residual.jacobian(torch.zeros(2, 30, 3))
            assert f.dtype == J.dtype == torch.float32


@pytest.mark.parametrize("strategy", ["selected", "fusion"])
def test_ilqr_on_the_planar_arm_in_float32(strategy, generator):
    pos, ang = _planar_demos(generator)
    costs = {}
    for dtype in (F64, torch.float32):
        skill = Skill.fit(pos.to(dtype), ang.to(dtype), systems_2d(), 3, reg=1e-3)
        residual, precision = skill.residual(
            ARM, strategy, torch.tensor([0.1, 0.0], dtype=dtype), torch.tensor(0.2, dtype=dtype)
        )
        q0 = torch.tensor([[0.3, 0.4, 0.2], [-0.2, 0.8, 0.4]], dtype=dtype)
        result = ilqr(residual, q0, skill.n_steps, 0.05, 0.1, precision, max_iter=50)
        assert result.u.dtype == result.cost.dtype == result.gains.dtype == dtype
        assert all(r == "converged" for r in result.reason), result.reason
        costs[dtype] = result.cost
    torch.testing.assert_close(costs[torch.float32].double(), costs[F64], rtol=1e-3, atol=1e-3)
