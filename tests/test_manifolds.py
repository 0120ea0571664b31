"""Manifolds: property checks shared by every manifold, independent references, bad input.

Every manifold of ``conftest.MANIFOLDS`` runs every shared check, in float32 and float64 and
for batch shapes ``()``, ``(5,)`` and ``(2, 3)``. Expected values come from closed forms
written here (ambient-coordinate Log/Exp, chordal distances, wrapped angles, arithmetic
means), from geomstats (spheres) and from scipy (rotations), never from running the code.

Near-singular angles: ``1e-9`` and ``R - 1e-7`` in float64, where ``R`` is the injectivity
radius of the factor (``pi`` on spheres, ``pi / 2`` on unit quaternions); float32 cannot
resolve those (``pi - 1e-7`` rounds to ``pi``, a 1e-9 rotation leaves a point unchanged), so it
uses ``1e-5`` and ``R - 1e-3``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from torch import Tensor

from torchgeom.manifolds import NORM_TOLERANCE, Euclidean, Manifold, Product, Sphere, UnitQuaternion

F64 = torch.float64
PI = math.pi
PLUS_Z = (0.0, 0.0, 1.0)

SPHERES = [Sphere(1), Sphere(2), Sphere(2, origin=PLUS_Z), Sphere(3), UnitQuaternion()]
SPHERE_IDS = ["S1", "S2", "S2@+z", "S3", "UnitQuaternion"]


# -- helpers ------------------------------------------------------------------------
def factors_of(m: Manifold) -> tuple[Manifold, ...]:
    return tuple(m.factors) if isinstance(m, Product) else (m,)


def is_quaternion(f: Manifold) -> bool:
    return isinstance(f, UnitQuaternion)


def is_sphere(f: Manifold) -> bool:
    """A plain sphere (unit quaternions excluded: their points come with a sign)."""
    return isinstance(f, Sphere) and not is_quaternion(f)


def radius(f: Manifold) -> float:
    """Injectivity radius of one factor: Log(Exp(v)) == v for |v| below it."""
    if is_quaternion(f):
        return PI / 2
    if isinstance(f, Sphere):
        return PI
    return math.inf


def blocks(m: Manifold, tangent: bool = False) -> list[slice]:
    """Per-factor slices of the ambient (or tangent) coordinates, from the factors' sizes."""
    out, start = [], 0
    for f in factors_of(m):
        size = f.dim if tangent else f.ambient_dim
        out.append(slice(start, start + size))
        start += size
    return out


def unit(x: Tensor) -> Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)


def random_points(m: Manifold, shape: tuple[int, ...], dtype: torch.dtype, g: torch.Generator) -> Tensor:
    """Random points ``shape + (ambient_dim,)``, drawn in float64 and then cast.

    Points of ``S^d`` (d >= 2) keep 0.1 away (in ``1 + o . x``) from the antipode of the
    origin, where the tangent basis is undefined; that region has tests of its own.
    """
    parts = []
    for f in factors_of(m):
        if isinstance(f, Euclidean):
            parts.append(torch.randn(*shape, f.dim, dtype=F64, generator=g))
            continue
        p = unit(torch.randn(*shape, f.ambient_dim, dtype=F64, generator=g))
        if is_sphere(f) and f.dim >= 2:
            o = f.origin()
            for _ in range(100):
                bad = 1 + p @ o < 0.1
                if not bool(bad.any()):
                    break
                p = torch.where(bad[..., None], unit(torch.randn(p.shape, dtype=F64, generator=g)), p)
        parts.append(p)
    return torch.cat(parts, -1).to(dtype)


def tangent_with_lengths(m: Manifold, shape: tuple[int, ...], dtype: torch.dtype, g: torch.Generator, length) -> Tensor:
    """Tangent vectors ``shape + (dim,)`` whose block of factor ``f`` has norm ``length(f, shape)``."""
    parts = []
    for f in factors_of(m):
        direction = unit(torch.randn(*shape, f.dim, dtype=F64, generator=g))
        parts.append(direction * torch.as_tensor(length(f, shape), dtype=F64)[..., None])
    return torch.cat(parts, -1).to(dtype)


def random_tangent(m: Manifold, shape, dtype, g: torch.Generator, fraction: float = 0.9) -> Tensor:
    """Tangent vectors inside ``fraction`` of every factor's injectivity radius (R^d: norm < 3)."""

    def length(f, shape):
        cap = 3.0 if math.isinf(radius(f)) else fraction * radius(f)
        return cap * torch.rand(shape, dtype=F64, generator=g)

    return tangent_with_lengths(m, shape, dtype, g, length)


def align(m: Manifold, x: Tensor, ref: Tensor) -> Tensor:
    """``x`` with each unit-quaternion block negated where it points away from ``ref``'s."""
    parts = []
    for f, s in zip(factors_of(m), blocks(m)):
        xi = x[..., s]
        if is_quaternion(f):
            xi = torch.where((xi * ref[..., s]).sum(-1, keepdim=True) < 0, -xi, xi)
        parts.append(xi)
    return torch.cat(parts, -1)


def negate_quaternions(m: Manifold, x: Tensor) -> Tensor:
    parts = [-x[..., s] if is_quaternion(f) else x[..., s] for f, s in zip(factors_of(m), blocks(m))]
    return torch.cat(parts, -1)


def factor_dists(m: Manifold, x: Tensor, y: Tensor) -> list[Tensor]:
    """Geodesic distance of every factor from chordal distances (float64, no Log involved)."""
    x, y = x.to(F64), y.to(F64)
    out = []
    for f, s in zip(factors_of(m), blocks(m)):
        a, b = x[..., s], y[..., s]
        if isinstance(f, Euclidean):
            out.append(torch.linalg.vector_norm(a - b, dim=-1))
            continue
        minus = torch.linalg.vector_norm(a - b, dim=-1)
        plus = torch.linalg.vector_norm(a + b, dim=-1)
        if is_quaternion(f):  # q and -q are one rotation: the nearer of the two
            minus, plus = torch.minimum(minus, plus), torch.maximum(minus, plus)
        out.append(2 * torch.atan2(minus, plus))
    return out


def reference_dist(m: Manifold, x: Tensor, y: Tensor) -> Tensor:
    return torch.sqrt(sum(d**2 for d in factor_dists(m, x, y)))


def sphere_log_ambient(x: Tensor, base: Tensor) -> Tensor:
    """Log on a sphere in ambient coordinates: ``theta (x - c b) / |x - c b|``, float64."""
    c = (x * base).sum(-1, keepdim=True)
    w = x - c * base
    s = torch.linalg.vector_norm(w, dim=-1, keepdim=True)
    return torch.atan2(s, c) * w / s


def ambient_residual(x: Tensor, mu: Tensor, weights: Tensor) -> Tensor:
    """``|sum_n w_n Log_mu(x_n)| / sum w`` on a sphere, in ambient coordinates (zero at a mean)."""
    r = sphere_log_ambient(x.to(F64), mu.to(F64)[..., None, :])
    w = weights.to(F64)[..., None]
    return torch.linalg.vector_norm((w * r).sum(-2) / w.sum(-2), dim=-1)


def sphere_error(m: Manifold, x: Tensor) -> float:
    """Largest ``| |x_f| - 1 |`` over the sphere factors (0 if there are none)."""
    errs = [
        (torch.linalg.vector_norm(x[..., s].to(F64), dim=-1) - 1).abs().max().item()
        for f, s in zip(factors_of(m), blocks(m))
        if isinstance(f, Sphere)
    ]
    return max(errs, default=0.0)


def clustered(m: Manifold, shape, n: int, dtype, g: torch.Generator, fraction: float = 0.25):
    """``n`` samples ``shape + (n, ambient_dim)`` within ``fraction`` of the radius of a centre."""
    centre = random_points(m, shape, F64, g)
    v = random_tangent(m, (*shape, n), F64, g, fraction)
    return m.exp(v, centre[..., None, :]).to(dtype), centre


def ambient_cluster(centre: Tensor, spread: float, n: int, g: torch.Generator) -> Tensor:
    """``n`` points of a sphere around ``centre (k,)``, by the ambient Exp (no tangent basis used)."""
    u = spread * torch.randn(n, centre.shape[-1], dtype=F64, generator=g)
    u = u - (u @ centre)[:, None] * centre
    r = torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    return torch.cos(r) * centre + torch.sin(r) / r * u


def angle_point(a: Tensor) -> Tensor:
    return torch.stack((torch.cos(a), torch.sin(a)), -1)


def wrap(a: Tensor) -> Tensor:
    """Angles in ``(-pi, pi]``."""
    return PI - torch.remainder(PI - a, 2 * PI)


# -- round trips ----------------------------------------------------------------------
def test_exp_of_log_returns_the_point(manifold, dtype, batch_shape, generator, close):
    x = random_points(manifold, batch_shape, dtype, generator)
    base = random_points(manifold, batch_shape, dtype, generator)
    v = manifold.log(x, base)
    assert v.shape == (*batch_shape, manifold.dim) and v.dtype == dtype
    y = manifold.exp(v, base)
    assert y.shape == x.shape and y.dtype == dtype
    # Exp(Log) is well conditioned everywhere but at the antipode; 10x the base tolerance.
    close(align(manifold, y, x), x, factor=10)
    assert sphere_error(manifold, y) < 10 * torch.finfo(dtype).eps


def test_log_of_exp_returns_the_vector(manifold, dtype, batch_shape, generator, close):
    base = random_points(manifold, batch_shape, dtype, generator)
    v = random_tangent(manifold, batch_shape, dtype, generator, fraction=0.9)
    x = manifold.exp(v, base)
    # Log at 0.9 R is ill conditioned by about 1 / (0.1 pi) in direction; vectors reach 3 in R^d.
    close(manifold.log(x, base), v, factor=30)


PRODUCTS = [
    Product([Sphere(1), Euclidean(2), UnitQuaternion()]),
    Product([Sphere(2, origin=PLUS_Z), Euclidean(1), UnitQuaternion()]),
    Product([Euclidean(2), Sphere(1)]),
]


@pytest.mark.parametrize("manifold", PRODUCTS, ids=["S1xR2xS3", "S2@+zxR1xS3", "R2xS1"])
def test_product_acts_blockwise(manifold, dtype, batch_shape, generator, close):
    """Paper eq. 9: Log and Exp of a product are the factors' maps, concatenated."""
    assert manifold.dim == sum(f.dim for f in manifold.factors)
    assert manifold.ambient_dim == sum(f.ambient_dim for f in manifold.factors)
    x = random_points(manifold, batch_shape, dtype, generator)
    base = random_points(manifold, batch_shape, dtype, generator)
    v = random_tangent(manifold, batch_shape, dtype, generator)
    pb, tb = blocks(manifold), blocks(manifold, tangent=True)
    log = torch.cat([f.log(x[..., p], base[..., p]) for f, p in zip(manifold.factors, pb)], -1)
    exp = torch.cat([f.exp(v[..., t], base[..., p]) for f, p, t in zip(manifold.factors, pb, tb)], -1)
    close(manifold.log(x, base), log, factor=0.1)
    close(manifold.exp(v, base), exp, factor=0.1)
    close(manifold.origin(dtype), torch.cat([f.origin(dtype) for f in manifold.factors]), factor=0)


# -- distances --------------------------------------------------------------------------
def test_dist_is_symmetric_and_the_norm_of_log(manifold, dtype, batch_shape, generator, close):
    x = random_points(manifold, batch_shape, dtype, generator)
    y = random_points(manifold, batch_shape, dtype, generator)
    d = manifold.dist(x, y)
    assert d.shape == batch_shape and d.dtype == dtype
    close(d, manifold.dist(y, x), factor=10)
    close(d, torch.linalg.vector_norm(manifold.log(x, y), dim=-1), factor=1)
    close(d, reference_dist(manifold, x, y).to(dtype), factor=10)


# -- broadcasting ---------------------------------------------------------------------
def test_base_broadcasts_against_a_batch_of_points(manifold, dtype, generator, close):
    base = random_points(manifold, (), dtype, generator)
    x = random_points(manifold, (5,), dtype, generator)
    v = random_tangent(manifold, (5,), dtype, generator)
    log = manifold.log(x, base)
    assert log.shape == (5, manifold.dim)
    close(log, torch.stack([manifold.log(xi, base) for xi in x]), factor=0.1)
    close(log, manifold.log(x, base.expand(5, -1)), factor=0.1)
    exp = manifold.exp(v, base)
    assert exp.shape == (5, manifold.ambient_dim)
    close(exp, torch.stack([manifold.exp(vi, base) for vi in v]), factor=0.1)
    close(manifold.dist(x, base), torch.stack([manifold.dist(xi, base) for xi in x]), factor=0.1)
    # Outer broadcast: bases (2, 1, .) against points (5, .) give (2, 5, .).
    bases = random_points(manifold, (2, 1), dtype, generator)
    outer = manifold.log(x, bases)
    assert outer.shape == (2, 5, manifold.dim)
    close(outer[1, 3], manifold.log(x[3], bases[1, 0]), factor=0.1)
    with pytest.raises(ValueError, match=r"leading dimensions of x, base must broadcast"):
        manifold.log(x, random_points(manifold, (4,), dtype, generator))
    with pytest.raises(ValueError, match=r"leading dimensions of v, base must broadcast"):
        manifold.exp(v, random_points(manifold, (4,), dtype, generator))


# -- unit quaternions: q and -q ---------------------------------------------------------
def test_quaternion_results_do_not_depend_on_the_sign(quaternion_manifold, dtype, batch_shape, generator, close):
    m = quaternion_manifold
    x = random_points(m, batch_shape, dtype, generator)
    base = random_points(m, batch_shape, dtype, generator)
    log = m.log(x, base)
    close(m.log(negate_quaternions(m, x), base), log, factor=0.1)
    close(m.log(x, negate_quaternions(m, base)), log, factor=0.1)
    close(m.dist(negate_quaternions(m, x), base), m.dist(x, base), factor=0.1)
    v = random_tangent(m, batch_shape, dtype, generator)
    y = m.exp(v, base)
    close(align(m, m.exp(v, negate_quaternions(m, base)), y), y, factor=0.1)
    # Log picks the sign with mu . x >= 0: the quaternion block is at most pi / 2 long.
    for f, t in zip(factors_of(m), blocks(m, tangent=True)):
        if is_quaternion(f):
            assert torch.linalg.vector_norm(log[..., t], dim=-1).max() <= PI / 2 + 1e-6


def test_quaternion_mean_does_not_depend_on_sample_signs(quaternion_manifold, dtype, generator, close):
    m = quaternion_manifold
    x, _ = clustered(m, (3,), 7, dtype, generator)
    flip = torch.rand(3, 7, 1, generator=generator) < 0.5
    flipped = torch.where(flip, negate_quaternions(m, x), x)
    assert bool(flip.any()) and not bool(flip.all())
    mean = m.mean(x)
    close(align(m, m.mean(flipped), mean), mean, factor=10)


# -- near-singular inputs ------------------------------------------------------------------
SMALL = {torch.float64: 1e-9, torch.float32: 1e-5}
BELOW_CUT = {torch.float64: 1e-7, torch.float32: 1e-3}


@pytest.mark.parametrize("where", ["small", "below-cut"])
def test_near_singular_angles(manifold, dtype, where, generator, close):
    """Angles of 1e-9 (1e-5) and R - 1e-7 (R - 1e-3) in float64 (float32) in every curved factor."""
    eps = torch.finfo(dtype).eps
    gap = BELOW_CUT[dtype]

    def length(f, shape):
        if math.isinf(radius(f)):
            return torch.full(shape, 0.5, dtype=F64)
        return torch.full(shape, SMALL[dtype] if where == "small" else radius(f) - gap, dtype=F64)

    base = random_points(manifold, (6,), dtype, generator)
    v = tangent_with_lengths(manifold, (6,), dtype, generator, length)
    x = manifold.exp(v, base)
    r = manifold.log(x, base)
    assert bool(torch.isfinite(r).all())
    # Distances are well conditioned at both ends: each factor's length comes back to 50 eps
    # (a bare arccos would lose the small angle entirely, 1e-9 against its 1.5e-8 resolution).
    for t in blocks(manifold, tangent=True):
        close(torch.linalg.vector_norm(r[..., t], dim=-1), torch.linalg.vector_norm(v[..., t], dim=-1), factor=0.5)
    # The direction of Log near the cut locus is conditioned by R / gap.
    direction = 1.0 if where == "small" else PI / gap
    torch.testing.assert_close(r, v, rtol=0, atol=10 * eps * max(direction, 10))
    close(manifold.dist(x, base), torch.linalg.vector_norm(v.to(F64), dim=-1).to(dtype), factor=0.5)


def test_log_of_the_base_is_zero(manifold, dtype, batch_shape, generator, close):
    base = random_points(manifold, batch_shape, dtype, generator)
    zero = torch.zeros(*batch_shape, manifold.dim, dtype=dtype)
    close(manifold.log(base.clone(), base), zero, factor=0.1)
    close(manifold.dist(base.clone(), base), zero[..., 0], factor=0.1)
    close(align(manifold, manifold.exp(zero, base), base), base, factor=0.1)


def test_antipodal_points_are_pi_apart(curved_manifold, dtype, generator, close):
    """``x = -base`` on a sphere: Log has length pi (some direction); ``-q`` is the same rotation."""
    m = curved_manifold
    base = random_points(m, (7,), dtype, generator)
    parts, expected = [], []
    for f, s in zip(factors_of(m), blocks(m)):
        parts.append(base[..., s] if isinstance(f, Euclidean) else -base[..., s])
        expected.append(PI if is_sphere(f) else 0.0)
    x = torch.cat(parts, -1)
    r = m.log(x, base)
    assert bool(torch.isfinite(r).all())
    for t, e in zip(blocks(m, tangent=True), expected):
        close(torch.linalg.vector_norm(r[..., t], dim=-1), torch.full((7,), e, dtype=dtype), factor=1)
    close(m.dist(x, base), torch.full((7,), PI * math.sqrt(sum(e > 0 for e in expected)), dtype=dtype), factor=1)


# -- tangent bases ----------------------------------------------------------------------
@pytest.mark.parametrize("sphere", SPHERES, ids=SPHERE_IDS)
def test_tangent_basis_is_orthonormal_and_orthogonal_to_base(sphere, dtype, batch_shape, generator, close):
    base = random_points(sphere, batch_shape, dtype, generator)
    B = sphere.basis(base)
    assert B.shape == (*batch_shape, sphere.dim, sphere.ambient_dim)
    eye = torch.eye(sphere.dim, dtype=dtype).expand(*batch_shape, -1, -1)
    close(B @ B.transpose(-1, -2), eye, factor=1)
    close(B @ base[..., :, None], torch.zeros(*batch_shape, sphere.dim, 1, dtype=dtype), factor=1)
    # Parallel transport keeps the orientation of the canonical frame [e_0; e_1 .. e_d]
    # (for unit quaternions, of the base taken with w >= 0).
    b = torch.where(base[..., :1] < 0, -base, base) if is_quaternion(sphere) else base
    frame = torch.cat((b[..., None, :], B), -2).to(F64)
    close(torch.linalg.det(frame).to(dtype), torch.ones(batch_shape, dtype=dtype), factor=1)


@pytest.mark.parametrize("sphere", SPHERES, ids=SPHERE_IDS)
def test_log_and_exp_are_the_ambient_maps_in_the_basis(sphere, dtype, generator, close):
    x = random_points(sphere, (8,), dtype, generator)
    base = random_points(sphere, (8,), dtype, generator)
    B = sphere.basis(base).to(F64)
    xa, ba = x.to(F64), base.to(F64)
    if is_quaternion(sphere):  # Log works at the base with w >= 0 and the nearer sign of x
        ba = torch.where(ba[..., :1] < 0, -ba, ba)
        xa = torch.where((xa * ba).sum(-1, keepdim=True) < 0, -xa, xa)
    ambient = (sphere.log(x, base).to(F64)[..., None, :] @ B)[..., 0, :]
    close(ambient.to(dtype), sphere_log_ambient(xa, ba).to(dtype), factor=10)
    v = random_tangent(sphere, (8,), F64, generator)
    u = (v[..., None, :] @ B)[..., 0, :]
    n = torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    expected = torch.cos(n) * ba + torch.sin(n) / n * u
    close(align(sphere, sphere.exp(v.to(dtype), base), expected), expected.to(dtype), factor=10)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_basis_at_the_default_origin_is_canonical(d, close):
    sphere = Sphere(d)
    e = torch.eye(d + 1, dtype=F64)
    close(sphere.origin(), e[0], factor=0)
    close(sphere.basis(e[0]), e[1:], factor=0)
    # e_1 is a quarter turn from e_0 along the first basis vector.
    close(sphere.log(e[1], e[0]), PI / 2 * torch.eye(d, dtype=F64)[0], factor=1)
    close(sphere.exp(PI / 2 * torch.eye(d, dtype=F64)[-1], e[0]), e[-1], factor=1)


def test_circle_coordinate_is_the_signed_angle(dtype, generator, close):
    circle = Sphere(1)
    a = (torch.rand(50, dtype=F64, generator=generator) * 2 - 1) * PI
    t = (torch.rand(50, dtype=F64, generator=generator) * 2 - 1) * 0.999 * PI
    t[:3] = torch.tensor([0.0, 1e-9, -1e-9], dtype=F64)
    pa, pb = angle_point(a).to(dtype), angle_point(a + t).to(dtype)
    # log of angle b from angle a is wrap(b - a), whatever the winding of a + t.
    close(circle.log(pb, pa)[..., 0], wrap(t).to(dtype), factor=1)
    close(circle.exp(t.to(dtype)[..., None], pa), pb, factor=1)
    close(circle.basis(pa)[..., 0, :], angle_point(a + PI / 2).to(dtype), factor=0.1)
    # Across the cut at +-pi and exactly at the antipode.
    close(
        circle.log(
            angle_point(torch.tensor([3.0, -3.0], dtype=F64)).to(dtype),
            angle_point(torch.tensor([-3.0, 3.0], dtype=F64)).to(dtype),
        )[..., 0],
        torch.tensor([6.0 - 2 * PI, 2 * PI - 6.0], dtype=dtype),
        factor=1,
    )
    close(circle.log(-pa, pa).abs()[..., 0], torch.full((50,), PI, dtype=dtype), factor=1)


# -- gradients ----------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["random", "x == base"])
def test_gradcheck_log(manifold, case, generator):
    base = random_points(manifold, (3,), F64, generator).requires_grad_()
    x = base.detach().clone() if case == "x == base" else random_points(manifold, (3,), F64, generator)
    x.requires_grad_()
    assert torch.autograd.gradcheck(lambda x, b: manifold.log(x, b), (x, base))
    if case == "x == base":
        g = torch.autograd.grad(manifold.log(x, base).sum(), (x, base))
        assert all(bool(torch.isfinite(gi).all()) for gi in g)


@pytest.mark.parametrize("case", ["random", "v == 0"])
def test_gradcheck_exp(manifold, case, generator):
    base = random_points(manifold, (3,), F64, generator).requires_grad_()
    v = random_tangent(manifold, (3,), F64, generator)
    if case == "v == 0":
        v = torch.zeros_like(v)
    v.requires_grad_()
    assert torch.autograd.gradcheck(lambda v, b: manifold.exp(v, b), (v, base))


def test_gradcheck_dist(manifold, generator):
    x = random_points(manifold, (3,), F64, generator).requires_grad_()
    y = random_points(manifold, (3,), F64, generator).requires_grad_()
    assert torch.autograd.gradcheck(lambda x, y: manifold.dist(x, y), (x, y))


# -- statistics ---------------------------------------------------------------------------
def test_mean_with_one_hot_weights_is_that_point(manifold, dtype, batch_shape, generator, close):
    x, _ = clustered(manifold, batch_shape, 6, dtype, generator)
    k = 4
    weights = torch.zeros(*batch_shape, 6, dtype=dtype)
    weights[..., k] = 1.0
    mean = manifold.mean(x, weights)
    assert mean.shape == (*batch_shape, manifold.ambient_dim) and mean.dtype == dtype
    close(align(manifold, mean, x[..., k, :]), x[..., k, :], factor=1)


def test_mean_of_a_symmetric_set_is_its_centre(manifold, dtype, batch_shape, generator, close):
    centre = random_points(manifold, batch_shape, dtype, generator)
    v = random_tangent(manifold, (*batch_shape, 4), dtype, generator, fraction=0.3)
    x = manifold.exp(torch.cat((v, -v), -2), centre[..., None, :])
    w = torch.rand(*batch_shape, 4, dtype=dtype, generator=generator) + 0.1
    for weights in (None, torch.cat((w, w), -1)):  # pairs +v, -v share a weight
        mean = manifold.mean(x, weights)
        # Stops when the step is below eps ** 0.75 (6e-6 in float32, 2e-12 in float64).
        torch.testing.assert_close(
            align(manifold, mean, centre), centre, rtol=0, atol=10 * torch.finfo(dtype).eps ** 0.75
        )


def test_mean_is_a_stationary_point_of_the_weighted_variance(manifold, dtype, batch_shape, generator):
    x, _ = clustered(manifold, batch_shape, 9, dtype, generator, fraction=0.4)
    weights = torch.rand(*batch_shape, 9, dtype=dtype, generator=generator)
    mean = manifold.mean(x, weights)
    r = manifold.log(x, mean[..., None, :])
    gradient = (weights[..., None] * r).sum(-2) / weights.sum(-1, keepdim=True)
    assert torch.linalg.vector_norm(gradient, dim=-1).max() < 10 * torch.finfo(dtype).eps ** 0.75


def test_mean_weights_broadcast_over_batch_dims(manifold, dtype, generator, close):
    x, _ = clustered(manifold, (2, 3), 5, dtype, generator)
    w = torch.rand(5, dtype=dtype, generator=generator) + 0.05
    mean = manifold.mean(x, w)
    assert mean.shape == (2, 3, manifold.ambient_dim)
    close(mean, manifold.mean(x, w.expand(2, 3, 5)), factor=0.1)
    close(mean, manifold.mean(x, w[None, None]), factor=0.1)
    each = torch.stack([torch.stack([manifold.mean(x[i, j], w) for j in range(3)]) for i in range(2)])
    # One at a time, each mean may stop a step earlier than in the batch: equal to the stopping tol.
    torch.testing.assert_close(mean, each, rtol=0, atol=10 * torch.finfo(dtype).eps ** 0.75)
    # Scaling the weights does not move the mean.
    close(manifold.mean(x, 7.5 * w), mean, factor=1)


@pytest.mark.parametrize("centre_angle", [0.3, PI - 0.2])
def test_euclidean_and_circle_means_have_closed_forms(centre_angle, dtype, generator, close):
    w = torch.rand(4, 11, dtype=F64, generator=generator) + 0.05
    points = torch.randn(4, 11, 3, dtype=F64, generator=generator)
    expected = (w[..., None] * points).sum(-2) / w.sum(-1, keepdim=True)
    close(Euclidean(3).mean(points.to(dtype), w.to(dtype)), expected.to(dtype), factor=10)
    # Angles within +-1 rad of a centre: the Fréchet mean is the mean of the unwrapped angles,
    # also when the samples straddle the cut at +-pi (centre pi - 0.2).
    t = centre_angle + (torch.rand(4, 11, dtype=F64, generator=generator) * 2 - 1)
    angle = (w * t).sum(-1) / w.sum(-1)
    mean = Sphere(1).mean(angle_point(wrap(t)).to(dtype), w.to(dtype))
    close(mean, angle_point(angle).to(dtype), factor=10)


def test_mean_tol_and_max_iter(manifold, dtype, generator, close):
    m = manifold
    x, _ = clustered(m, (4,), 12, dtype, generator, fraction=0.45)
    w = torch.rand(4, 12, dtype=dtype, generator=generator) + 0.05
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the defaults converge quietly
        tight = m.mean(x, w)
        loose = m.mean(x, w, tol=1e-2, max_iter=100)
        huge = m.mean(x, w, tol=1e3)
    assert float(m.dist(loose, tight).max()) < 1e-2
    # A tol above any step stops after the first Gauss-Newton step from the heaviest sample (eq. 5).
    start = x[torch.arange(4), w.argmax(-1)]
    step = (w[..., None] * m.log(x, start[:, None, :])).sum(-2) / w.sum(-1, keepdim=True)
    one_step = m.exp(step, start)
    close(align(m, huge, one_step), one_step, factor=1)
    with pytest.warns(RuntimeWarning, match=r"did not reach tol=.* in max_iter=1 iterations"):
        capped = m.mean(x, w, max_iter=1)
    close(align(m, capped, one_step), one_step, factor=1)
    with pytest.raises(ValueError, match=r"max_iter must be >= 1, got 0"):
        m.mean(x, max_iter=0)


def test_mean_near_the_antipode_of_the_origin(dtype, generator):
    """The mean needs no basis: a cluster 1e-6 from -origin still converges to its mean."""
    for sphere in (Sphere(2), Sphere(2, origin=PLUS_Z)):
        far = -sphere.origin()
        t = torch.linalg.cross(far, torch.tensor([0.6, 0.8, 0.0], dtype=F64))
        centre = unit(far + 1e-6 * unit(t))
        spread = 1e-3 if dtype == torch.float64 else 3e-2
        x = ambient_cluster(centre, spread, 10, generator).to(dtype)
        w = torch.rand(10, dtype=dtype, generator=generator) + 0.1
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            mean = sphere.mean(x, w)
        assert sphere_error(sphere, mean) < 10 * torch.finfo(dtype).eps
        assert float(ambient_residual(x, mean, w)) < 10 * torch.finfo(dtype).eps ** 0.75 * spread
        # Exactly at the antipode the iteration hits the undefined basis: a clear error, not NaN.
        sym = torch.stack((far, unit(far + 1e-2 * unit(t)), unit(far - 1e-2 * unit(t)))).to(dtype)
        with pytest.raises(ValueError, match="mean of x on Sphere"):
            sphere.mean(sym)


# -- independent implementations: geomstats (spheres) and scipy (rotations) ---------------------
@pytest.fixture(scope="module")
def geomstats_hypersphere():
    if not hasattr(np, "trapz"):  # geomstats 2.8 imports numpy.trapz, removed in numpy 2.4
        np.trapz = np.trapezoid
    pytest.importorskip("geomstats")
    from geomstats.geometry.hypersphere import Hypersphere

    return Hypersphere


GS_SPHERES = [Sphere(2), Sphere(2, origin=PLUS_Z), Sphere(3)]
GS_IDS = ["S2", "S2@+z", "S3"]


@pytest.mark.parametrize("sphere", GS_SPHERES, ids=GS_IDS)
def test_sphere_log_dist_and_basis_match_geomstats(sphere, geomstats_hypersphere, generator):
    space = geomstats_hypersphere(dim=sphere.dim)
    x = random_points(sphere, (10,), F64, generator)
    base = random_points(sphere, (10,), F64, generator)
    ours = sphere.log(x, base)
    theirs = space.metric.log(x.numpy(), base.numpy())  # ambient coordinates
    np.testing.assert_allclose(np.linalg.norm(theirs, axis=-1), ours.norm(dim=-1).numpy(), atol=1e-12)
    np.testing.assert_allclose((ours[..., None, :] @ sphere.basis(base))[..., 0, :].numpy(), theirs, atol=1e-12)
    np.testing.assert_allclose(space.metric.dist(x.numpy(), base.numpy()), sphere.dist(x, base).numpy(), atol=1e-12)
    v = random_tangent(sphere, (10,), F64, generator)
    ambient = (v[..., None, :] @ sphere.basis(base))[..., 0, :]
    np.testing.assert_allclose(space.metric.exp(ambient.numpy(), base.numpy()), sphere.exp(v, base).numpy(), atol=1e-12)
    # The basis is e_1 .. e_d transported from e_0 to the origin, then to the base (docs/conventions.md, "Tangent bases").
    e = np.eye(sphere.ambient_dim)
    o = sphere.origin().numpy()
    at_origin = e[1:] if np.allclose(o, e[0]) else space.metric.parallel_transport(e[1:], e[0], end_point=o)
    np.testing.assert_allclose(sphere.basis(torch.as_tensor(o)).numpy(), at_origin, atol=1e-12)
    for b, basis in zip(base.numpy(), sphere.basis(base).numpy()):
        np.testing.assert_allclose(space.metric.parallel_transport(at_origin, o, end_point=b), basis, atol=1e-12)


@pytest.mark.parametrize("sphere", GS_SPHERES, ids=GS_IDS)
@pytest.mark.parametrize("near_antipode", [False, True], ids=["anywhere", "near -origin"])
def test_sphere_frechet_mean_matches_geomstats(sphere, near_antipode, geomstats_hypersphere, generator):
    from geomstats.learning.frechet_mean import FrechetMean

    space = geomstats_hypersphere(dim=sphere.dim)
    centre = random_points(sphere, (), F64, generator)
    if near_antipode:
        centre = unit(-sphere.origin() + 1e-5 * unit(torch.randn(sphere.ambient_dim, dtype=F64, generator=generator)))
    x = ambient_cluster(centre, 0.5, 15, generator)
    w = torch.rand(15, dtype=F64, generator=generator) + 0.05
    estimator = FrechetMean(space)
    estimator.optimizer.epsilon = 1e-26  # geomstats stops on the *squared* step <= epsilon * dim
    estimator.optimizer.max_iter = 1000
    estimator.fit(x.numpy(), weights=w.numpy())
    np.testing.assert_allclose(sphere.mean(x, w).numpy(), estimator.estimate_, atol=1e-9)


def _scipy_rotations(q: Tensor):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q.to(F64).numpy()[..., [1, 2, 3, 0]])  # scipy is (x, y, z, w)


def _scipy_quaternions(r) -> Tensor:
    return torch.as_tensor(r.as_quat()[..., [3, 0, 1, 2]])


def test_quaternion_dist_is_half_the_relative_rotation_angle(dtype, generator, close):
    Q = UnitQuaternion()
    q1 = random_points(Q, (20,), dtype, generator)
    q2 = random_points(Q, (20,), dtype, generator)
    angle = (_scipy_rotations(q1).inv() * _scipy_rotations(q2)).magnitude()
    close(Q.dist(q1, q2), torch.as_tensor(angle / 2, dtype=dtype), factor=10)
    close(Q.dist(q1, q1 * torch.tensor([-1.0], dtype=dtype)), torch.zeros(20, dtype=dtype), factor=0.1)


def test_quaternion_log_and_exp_match_rotation_vectors(dtype, generator, close):
    """At the identity Log is half the rotation vector; at ``mu`` it is the body-frame half rotation
    vector of ``mu^-1 x`` turned by the half rotation ``sqrt(mu)`` (parallel transport on S^3)."""
    from scipy.spatial.transform import Rotation

    Q = UnitQuaternion()
    x = random_points(Q, (20,), dtype, generator)
    mu = random_points(Q, (20,), dtype, generator)
    rx, rmu = _scipy_rotations(x), _scipy_rotations(mu)
    identity = Q.origin(dtype)
    close(Q.log(x, identity), torch.as_tensor(rx.as_rotvec() / 2, dtype=dtype), factor=10)
    body = (rmu.inv() * rx).as_rotvec() / 2
    expected = Rotation.from_rotvec(rmu.as_rotvec() / 2).apply(body)
    close(Q.log(x, mu), torch.as_tensor(expected, dtype=dtype), factor=10)
    rotvec = torch.as_tensor(rx.as_rotvec(), dtype=dtype)
    expected_q = _scipy_quaternions(Rotation.from_rotvec(rotvec.to(F64).numpy())).to(dtype)
    close(align(Q, Q.exp(rotvec / 2, identity), expected_q), expected_q, factor=10)


def test_quaternion_mean_of_rotations_about_one_axis(dtype, generator, close):
    """Rotations about one axis form a geodesic: their mean is the rotation by the mean angle."""
    from scipy.spatial.transform import Rotation

    axis = unit(torch.randn(3, dtype=F64, generator=generator))
    angles = 1.0 + 0.8 * (torch.rand(9, dtype=F64, generator=generator) * 2 - 1)
    w = torch.rand(9, dtype=F64, generator=generator) + 0.05
    q = _scipy_quaternions(Rotation.from_rotvec((angles[:, None] * axis).numpy()))
    q = q * torch.where(torch.rand(9, 1, generator=generator) < 0.5, -1.0, 1.0).to(F64)  # either sign
    mean_angle = float((w * angles).sum() / w.sum())
    expected = _scipy_quaternions(Rotation.from_rotvec((mean_angle * axis).numpy())).to(dtype)
    Q = UnitQuaternion()
    close(align(Q, Q.mean(q.to(dtype), w.to(dtype)), expected), expected, factor=10)


# -- bad input ----------------------------------------------------------------------------
def test_wrong_last_dim_is_rejected(manifold):
    a, d = manifold.ambient_dim, manifold.dim
    x, base = torch.zeros(2, a + 1, dtype=F64), manifold.origin()
    with pytest.raises(ValueError, match=rf"x must have shape \(\.\.\., {a}\).*got \(2, {a + 1}\)"):
        manifold.log(x, base)
    with pytest.raises(ValueError, match=rf"base must have shape \(\.\.\., {a}\)"):
        manifold.log(base, base[:-1])
    with pytest.raises(ValueError, match=rf"v must have shape \(\.\.\., {d}\).*got \(2, {d + 1}\)"):
        manifold.exp(torch.zeros(2, d + 1, dtype=F64), base)
    with pytest.raises(ValueError, match=r"x must have shape .*got \(\)"):
        manifold.dist(torch.tensor(1.0, dtype=F64), base)
    with pytest.raises(ValueError, match=rf"x must have shape \(\.\.\., N, {a}\)"):
        manifold.mean(base)


def test_non_float_input_is_rejected(manifold):
    base = manifold.origin()
    ints = torch.zeros(3, manifold.ambient_dim, dtype=torch.int64)
    with pytest.raises(TypeError, match=r"x must be a floating-point tensor, got dtype torch.int64"):
        manifold.log(ints, base)
    with pytest.raises(TypeError, match=r"base must be a floating-point tensor"):
        manifold.exp(torch.zeros(manifold.dim, dtype=F64), base.to(torch.int32))
    with pytest.raises(TypeError, match=r"v must be a floating-point tensor"):
        manifold.exp(torch.zeros(manifold.dim, dtype=torch.int64), base)
    with pytest.raises(TypeError, match=r"weights must be a floating-point tensor"):
        manifold.mean(base.expand(3, -1), torch.ones(3, dtype=torch.int64))
    with pytest.raises(TypeError, match=r"x must be a tensor or array-like of numbers, got str"):
        manifold.log("origin", base)
    with pytest.raises(TypeError, match=r"base must have the dtype and device of x"):
        manifold.log(base.float(), base)
    with pytest.raises(TypeError, match=r"base must have the dtype and device of v"):
        manifold.exp(torch.zeros(manifold.dim), base)
    # Array-likes are accepted, as float64.
    out = manifold.log(base.tolist(), base.tolist())
    assert out.dtype == F64 and out.shape == (manifold.dim,)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_input_is_rejected(manifold, bad):
    base = manifold.origin()
    x = base.expand(4, -1).clone()
    x[2, 0] = bad
    with pytest.raises(
        ValueError,
        match=rf"x must be finite, got 1 NaN/inf value\(s\) in a tensor of shape \(4, {manifold.ambient_dim}\)",
    ):
        manifold.log(x, base)
    with pytest.raises(ValueError, match=r"base must be finite"):
        manifold.log(base, x)
    v = torch.zeros(4, manifold.dim, dtype=F64)
    v[1, -1] = bad
    with pytest.raises(ValueError, match=r"v must be finite"):
        manifold.exp(v, base)
    with pytest.raises(ValueError, match=r"x must be finite"):
        manifold.mean(x)
    with pytest.raises(ValueError, match=r"weights must be finite"):
        manifold.mean(base.expand(4, -1), torch.tensor([1.0, bad, 1.0, 1.0], dtype=F64))


@pytest.mark.parametrize("scale", [1 + 10 * NORM_TOLERANCE, 1 - 10 * NORM_TOLERANCE, 0.0])
def test_points_off_the_manifold_are_rejected(curved_manifold, scale, generator):
    m = curved_manifold
    index = next(i for i, f in enumerate(factors_of(m)) if isinstance(f, Sphere))
    s = blocks(m)[index]
    name = "x" if not isinstance(m, Product) else rf"x\[\.\.\., {s.start}:{s.stop}\]"
    x = random_points(m, (3,), F64, generator)
    x[1, s] *= scale
    base = random_points(m, (3,), F64, generator)
    with pytest.raises(ValueError, match=rf"^{name} must have unit norm \(within {NORM_TOLERANCE:g}\)"):
        m.log(x, base)
    with pytest.raises(ValueError, match=rf"^{name.replace('x', 'base', 1)} must have unit norm"):
        m.exp(torch.zeros(3, m.dim, dtype=F64), x)
    with pytest.raises(ValueError, match=rf"^{name} must have unit norm"):
        m.mean(x[None])


@pytest.mark.parametrize("scale", [1 + NORM_TOLERANCE / 10, 1 - NORM_TOLERANCE / 10])
def test_points_within_tolerance_are_normalised(curved_manifold, scale, generator, close):
    m = curved_manifold
    x = random_points(m, (3,), F64, generator)
    base = random_points(m, (3,), F64, generator)
    v = random_tangent(m, (3,), F64, generator)
    factor = torch.cat(
        [torch.full((f.ambient_dim,), scale if isinstance(f, Sphere) else 1.0, dtype=F64) for f in factors_of(m)]
    )  # Euclidean blocks are left as they are
    close(m.log(x * factor, base * factor), m.log(x, base), factor=10)
    close(m.exp(v, base * factor), m.exp(v, base), factor=10)
    close(m.check_point(x * factor), x, factor=1)
    assert sphere_error(m, m.mean((x * factor)[None])) < 1e-15


def _antipode_of_origin(m: Manifold) -> Tensor:
    """The origin with every sphere block (not the quaternion ones) negated."""
    o = m.origin()
    return torch.cat([-o[s] if is_sphere(f) else o[s] for f, s in zip(factors_of(m), blocks(m))])


def test_base_at_the_antipode_of_the_origin(manifold, generator, close):
    far = _antipode_of_origin(manifold)
    x = random_points(manifold, (4,), F64, generator)
    v = random_tangent(manifold, (4,), F64, generator)
    undefined = [(f, s) for f, s in zip(factors_of(manifold), blocks(manifold)) if is_sphere(f) and f.dim >= 2]
    if undefined:  # S^d (d >= 2): the transported basis is undefined there
        s = undefined[0][1]
        name = "base" if not isinstance(manifold, Product) else rf"base\[\.\.\., {s.start}:{s.stop}\]"
        with pytest.raises(ValueError, match=rf"^{name} is at the antipode of the origin"):
            manifold.log(x, far)
        with pytest.raises(ValueError, match=rf"^{name} is at the antipode of the origin"):
            manifold.exp(v, far)
        # ... also a hair inside the 1e-8 guard
        near = far.clone()
        near[s] = unit(near[s] + 1e-9 * torch.ones_like(near[s]))
        with pytest.raises(ValueError, match="antipode of the origin"):
            manifold.log(x, near)
        if not isinstance(manifold, Product):
            with pytest.raises(ValueError, match=r"^base is at the antipode of the origin"):
                manifold.basis(far)
    else:  # S^1, unit quaternions (-identity is the identity) and R^d: defined and finite
        close(align(manifold, manifold.exp(manifold.log(x, far), far), x), x, factor=10)
        if isinstance(manifold, Sphere):
            assert bool(torch.isfinite(manifold.basis(far)).all())


def test_sphere_origin_and_constructor_validation():
    with pytest.raises(ValueError, match=r"origin must be finite"):
        Sphere(2, origin=(math.nan, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"origin must have shape \(3,\), got \(2,\)"):
        Sphere(2, origin=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"origin must have unit norm"):
        Sphere(2, origin=(0.0, 0.0, 2.0))
    with pytest.raises(ValueError, match=r"origin must not be -e_0"):
        Sphere(2, origin=(-1.0, 0.0, 0.0))
    with pytest.raises(TypeError, match=r"origin must be a floating-point tensor"):
        Sphere(2, origin=torch.tensor([0, 0, 1]))
    for bad in (0, -1, 2.0, "2"):
        with pytest.raises(ValueError, match=r"d must be a positive int"):
            Sphere(bad)
        with pytest.raises(ValueError, match=r"d must be a positive int"):
            Euclidean(bad)
    with pytest.raises(ValueError, match=r"factors must be a non-empty sequence of Manifold"):
        Product([])
    with pytest.raises(ValueError, match=r"factors must be a non-empty sequence of Manifold"):
        Product([Sphere(1), "R^2"])
    # An origin within tolerance of unit norm is normalised.
    torch.testing.assert_close(Sphere(2, origin=(0.0, 0.0, 1.0001)).origin(), torch.tensor(PLUS_Z, dtype=F64))


def test_bad_weights_and_sample_counts(manifold):
    x = manifold.origin().expand(2, 4, -1)
    with pytest.raises(ValueError, match=r"weights must not be all zero along the sample axis"):
        manifold.mean(x, torch.tensor([[1.0, 0, 0, 0], [0, 0, 0, 0]], dtype=F64))
    with pytest.raises(ValueError, match=r"weights must be non-negative, got minimum -0.5"):
        manifold.mean(x, torch.tensor([1.0, -0.5, 1.0, 1.0], dtype=F64))
    with pytest.raises(
        ValueError, match=r"weights must have shape \(\.\.\., N\) with N = 4 samples along the last axis, got \(3,\)"
    ):
        manifold.mean(x, torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match=r"x must hold at least one sample along axis -2, got N = 0"):
        manifold.mean(x[:, :0])
    with pytest.raises(ValueError, match=r"x must hold at least one sample"):
        manifold.mean(x[:, :0], torch.ones(2, 0, dtype=F64))
