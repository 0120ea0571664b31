"""Shared test set-up: per-test seeding, dtype-dependent tolerances, manifold fixtures."""

from __future__ import annotations

import random
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from torchgeom.manifolds import Euclidean, Manifold, Product, Sphere, UnitQuaternion

PLUS_Z = (0.0, 0.0, 1.0)

# The suite's tensors are small: intra-op threads only add synchronisation, which costs
# milliseconds per batched LAPACK call when another process holds the second core.
torch.set_num_threads(1)


def _manifolds() -> list[Manifold]:
    """One instance of every manifold kind the library offers, and the products it uses."""
    return [
        Euclidean(3),
        Sphere(1),
        Sphere(2),
        Sphere(2, origin=PLUS_Z),
        Sphere(3),
        UnitQuaternion(),
        Product([Sphere(1), Euclidean(2), UnitQuaternion()]),
        Product([Sphere(2, origin=PLUS_Z), Euclidean(1), UnitQuaternion()]),
        Product([Euclidean(2), Sphere(1)]),
    ]


def _label(m: Manifold) -> str:
    """A readable test id; ``Sphere(2, origin=+z)`` is told apart from ``Sphere(2)``."""
    factors = m.factors if isinstance(m, Product) else (m,)
    names = []
    for f in factors:
        name = repr(f)
        if isinstance(f, Sphere) and not isinstance(f, UnitQuaternion) and f.dim >= 2:
            if not torch.equal(f.origin(), torch.eye(f.ambient_dim, dtype=torch.float64)[0]):
                name += "@+z"
        names.append(name)
    return " x ".join(names)


def factors_of(m: Manifold) -> tuple[Manifold, ...]:
    return tuple(m.factors) if isinstance(m, Product) else (m,)


def _has(m: Manifold, kind: type) -> bool:
    return any(isinstance(f, kind) for f in factors_of(m))


MANIFOLDS = _manifolds()
QUATERNION_MANIFOLDS = [m for m in MANIFOLDS if _has(m, UnitQuaternion)]
CURVED_MANIFOLDS = [m for m in MANIFOLDS if _has(m, Sphere)]  # unit quaternions are spheres too


# -- seeding ----------------------------------------------------------------------
def _seed_of(request: pytest.FixtureRequest) -> int:
    """A seed fixed by the test's id: reruns and test order do not change the data."""
    return zlib.crc32(request.node.nodeid.encode()) % 2**31


@pytest.fixture(autouse=True)
def _seed_everything(request: pytest.FixtureRequest) -> None:
    seed = _seed_of(request)
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


@pytest.fixture
def generator(request: pytest.FixtureRequest) -> torch.Generator:
    """A CPU ``torch.Generator`` seeded for this test; pass it as ``generator=``."""
    return torch.Generator().manual_seed(_seed_of(request))


# -- tolerances -------------------------------------------------------------------
def tolerance(dtype: torch.dtype, factor: float = 1.0) -> dict[str, float]:
    """``assert_close`` keywords: an absolute tolerance of ``factor * 100`` machine epsilons.

    That is about 2.2e-14 in float64 and 1.2e-5 in float32 for ``factor = 1``; tests raise
    ``factor`` by the conditioning of what they check (and say why), never by trial.
    """
    return {"rtol": 0.0, "atol": factor * 100 * torch.finfo(dtype).eps}


def assert_close(actual: torch.Tensor, expected: torch.Tensor, factor: float = 1.0, msg: str = "") -> None:
    """``torch.testing.assert_close`` with :func:`tolerance` for ``expected``'s dtype (shapes must match)."""
    assert actual.shape == expected.shape, f"{msg} shape {tuple(actual.shape)} != {tuple(expected.shape)}"
    tol = tolerance(expected.dtype, factor)
    torch.testing.assert_close(actual, expected.to(actual.dtype), **tol, msg=lambda m: f"{msg}\n{m}")


def assert_same_tree(a, b, where: str = "state") -> None:
    """Two encodings (a skill's state) equal bit for bit: tensors of one dtype and shape with equal
    entries, dicts with the same keys, lists of the same length, other values equal (NaN to NaN)."""
    assert type(a) is type(b), where
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same_tree(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_tree(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), where


@pytest.fixture
def tol():
    """The :func:`tolerance` helper, for tests that want the numbers."""
    return tolerance


@pytest.fixture
def close():
    """The :func:`assert_close` helper."""
    return assert_close


# -- parametrisation --------------------------------------------------------------
@pytest.fixture(params=MANIFOLDS, ids=_label)
def manifold(request: pytest.FixtureRequest) -> Manifold:
    """Every manifold of the list above, one test each."""
    return request.param


@pytest.fixture(params=QUATERNION_MANIFOLDS, ids=_label)
def quaternion_manifold(request: pytest.FixtureRequest) -> Manifold:
    """The manifolds with a unit-quaternion factor."""
    return request.param


@pytest.fixture(params=CURVED_MANIFOLDS, ids=_label)
def curved_manifold(request: pytest.FixtureRequest) -> Manifold:
    """The manifolds with at least one sphere (or unit-quaternion) factor."""
    return request.param


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    return request.param


@pytest.fixture(params=[(), (5,), (2, 3)], ids=["batch()", "batch(5)", "batch(2,3)"])
def batch_shape(request: pytest.FixtureRequest) -> tuple[int, ...]:
    return request.param


@pytest.fixture(scope="session")
def chips_can_demos(tmp_path_factory) -> Path:
    """The teacher's six chips can demonstrations (as `python -m experiments.teach` writes them),
    taught once per test session."""
    from experiments.teach import teach_object
    from torchgeom.sim import load_object

    out = tmp_path_factory.mktemp("demos")
    teach_object(load_object("chips_can"), out, 6, 0)
    return out / "chips_can"
