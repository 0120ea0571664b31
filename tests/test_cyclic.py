"""The cyclic-reduction step (torchgeom.control.cyclic) against the Riccati and dense steps."""

import numpy as np
import pytest
import torch

from torchgeom import Cartesian3D, Panda, PoseResidual, ilqr
from torchgeom.control import cyclic_step, dense_step, dense_system, riccati_step

F64 = torch.float64


def _model(seed, B, T, D, r=2, dtype=F64):
    """Random Gauss-Newton models: r < D (every H_t singular), per-problem precisions, a full R,
    commands with R u != 0."""
    g = torch.Generator().manual_seed(seed)
    J = torch.randn(B, T, r, D, generator=g, dtype=F64)
    A = torch.randn(B, T, r, r, generator=g, dtype=F64)
    Q = A @ A.transpose(-1, -2) + 0.1 * torch.eye(r, dtype=F64)
    f = torch.randn(B, T, r, generator=g, dtype=F64)
    M = torch.randn(D, D, generator=g, dtype=F64)
    R = 0.05 * (M @ M.T) + 0.01 * torch.eye(D, dtype=F64)
    u = torch.randn(B, T, D, generator=g, dtype=F64)
    H = J.transpose(-1, -2) @ Q @ J
    gradient = (J.transpose(-1, -2) @ Q @ f.unsqueeze(-1)).squeeze(-1)
    return tuple(x.to(dtype) for x in (H, gradient, R, u))


# T = 1, 2, 3, odd, a power of two, one past it, and the experiments' 100: every way a level can end.
@pytest.mark.parametrize("T", [1, 2, 3, 5, 8, 16, 17, 100])
@pytest.mark.parametrize("damped", [False, True])
def test_cyclic_equals_riccati_and_dense(T, damped):
    H, g, R, u = _model(T, 3, T, 3)
    lam = torch.tensor([0.0, 0.5, 30.0], dtype=F64) if damped else None
    du, ok = cyclic_step(H, g, R, u, 0.1, lam)
    assert ok.all()
    torch.testing.assert_close(du, dense_step(H, g, R, u, 0.1, lam)[0], atol=1e-8, rtol=0)
    torch.testing.assert_close(du, riccati_step(H, g, R, u, 0.1, lam)[0], atol=1e-8, rtol=0)
    assert du.abs().max() > 0.1  # a step that could be wrong


def _refined(H, g, R, u, dt, lam):
    """The dense step refined twice with residuals in extended precision (numpy longdouble)."""
    A, b = dense_system(H, g, R, u, dt, lam)
    A_long, b_long = A.numpy().astype(np.longdouble), b.numpy().astype(np.longdouble)
    x = dense_step(H, g, R, u, dt, lam)[0].reshape(b.shape)
    for _ in range(2):
        residual = b_long - np.einsum("bij,bj->bi", A_long, x.numpy().astype(np.longdouble))
        x = x + torch.linalg.solve(A, torch.from_numpy(residual.astype(np.float64)))
    return x.reshape(u.shape)


def test_cyclic_on_an_ill_conditioned_seven_joint_model():
    # Precision eigenvalues over 8 decades, as in the skills' residuals (condition numbers of the
    # step's system up to 7e9); D = 7, r = 6.
    _, g, R, u = _model(7, 4, 100, 7, r=6)
    scale = torch.logspace(-1, 7, 6, dtype=F64)
    V = torch.linalg.qr(torch.randn(6, 6, dtype=F64, generator=torch.Generator().manual_seed(3)))[0]
    J = torch.randn(4, 100, 6, 7, dtype=F64, generator=torch.Generator().manual_seed(4))
    H = J.transpose(-1, -2) @ (V * scale) @ V.T @ J
    lam = torch.tensor([1e-3, 1.0, 0.0, 1e4], dtype=F64)
    reference = _refined(H, g, R, u, 0.05, lam)
    size = reference.abs().amax((1, 2))
    du, ok = cyclic_step(H, g, R, u, 0.05, lam)
    assert ok.all()
    for step in (du, riccati_step(H, g, R, u, 0.05, lam)[0]):
        assert ((step - reference).abs().amax((1, 2)) < 1e-8 * size).all()


def test_cyclic_in_float32_follows_the_float64_step():
    H, g, R, u = _model(11, 3, 60, 4)
    lam = torch.tensor([0.0, 0.2, 5.0], dtype=F64)
    reference = dense_step(H, g, R, u, 0.1, lam)[0]
    du, ok = cyclic_step(*(x.float() for x in (H, g, R, u)), 0.1, lam.float())
    assert du.dtype == torch.float32 and ok.all()
    error = (du.double() - reference).abs().max() / reference.abs().max()
    riccati32 = riccati_step(*(x.float() for x in (H, g, R, u)), 0.1, lam.float())[0]
    assert error < 1e-4
    assert error < 10 * (riccati32.double() - reference).abs().max() / reference.abs().max() + 1e-6


# With T = 9, step 1 is eliminated at the first level, 4 at the third, 8 at the fourth, and 0
# is the last block left: every flag of the reduction is needed.
@pytest.mark.parametrize("T, t", [(9, 0), (9, 1), (9, 4), (9, 8), (1, 0)])
def test_an_indefinite_model_fails_its_problem_only(T, t):
    H, g, R, u = _model(5, 3, T, 3)
    broken = H.clone()
    broken[1, t] = -1e3 * torch.eye(3, dtype=F64)  # negative curvature far beyond R's
    du, ok = cyclic_step(broken, g, R, u, 0.1)
    assert ok.tolist() == [True, False, True]
    assert (du[1] == 0).all()
    good = torch.tensor([0, 2])
    torch.testing.assert_close(du[good], cyclic_step(H[good], g[good], R, u[good], 0.1)[0], atol=1e-12, rtol=0)
    nan = H.clone()
    nan[2, 0, 0, 0] = float("nan")
    assert cyclic_step(nan, g, R, u, 0.1)[1].tolist() == [True, True, False]
    huge = g.clone()
    huge[2] *= 1e308  # positive pivots, but the step overflows
    du, ok = cyclic_step(H, huge, R, u, 0.1)
    assert ok.tolist() == [True, True, False] and torch.isfinite(du).all()


def test_a_panda_solve_with_the_cyclic_step_follows_the_riccati_one():
    panda = Panda()
    T = 16
    s = torch.linspace(0, 1, T, dtype=F64)[:, None]
    start = torch.tensor([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8], dtype=F64)
    path = start + s * torch.tensor([0.8, 0.6, 0.2, 0.5, 0.1, 0.3, -0.4], dtype=F64)
    system = Cartesian3D()
    residual = PoseResidual(panda, system, system.encode(*panda.fk(path)))
    precision = torch.diag(torch.tensor([1e3] * 3 + [1e2] * 3, dtype=F64)).expand(T, 6, 6)
    q0 = start + 0.5 * (2 * torch.rand(4, 7, generator=torch.Generator().manual_seed(0), dtype=F64) - 1)
    R = torch.diag(torch.linspace(5e-3, 2e-2, 7, dtype=F64))
    args = (residual, q0, T, 0.05, R, precision)
    kwargs = dict(joint_limits=panda.joint_limits, track_from=3, max_iter=15)
    cyclic, riccati = ilqr(*args, solver="cyclic", **kwargs), ilqr(*args, solver="riccati", **kwargs)
    assert cyclic.reason == riccati.reason
    assert cyclic.iterations.tolist() == riccati.iterations.tolist()
    torch.testing.assert_close(cyclic.u, riccati.u, atol=1e-8, rtol=0)
    assert (cyclic.cost_history[-1] < 0.5 * cyclic.cost_history[0]).all()
