"""The solver's guarantees tested where they can fail: full Gauss-Newton steps that overshoot
(the line search must backtrack), gains with a non-diagonal control weight (a transposed gain
differs) and an indefinite ``Quu`` (the "singular step" path)."""

import pytest
import torch

from torchgeom import ilqr

F64 = torch.float64
C = 1.05  # f(q) = q + q^3 - C: a full Gauss-Newton step from q = 0 lands at q = C, where |f| = C^3 > C


def _cubic(q):
    return q + q**3 - C


def _root():
    q = torch.tensor(C, dtype=F64)
    for _ in range(50):
        q = q - (q + q**3 - C) / (1 + 3 * q**2)
    return q


def test_the_full_step_overshoots():
    """The premise of the tests below: from q = 0 the undamped Gauss-Newton step raises the cost."""
    assert _cubic(torch.tensor(C)) ** 2 > _cubic(torch.tensor(0.0)) ** 2


@pytest.mark.parametrize("armijo", [1e-4, 0.5, 0.9])
@pytest.mark.parametrize("solver", ["riccati", "cyclic", "dense"])
def test_line_search_backtracks_and_never_accepts_a_cost_increase(armijo, solver):
    q0 = torch.zeros(3, 1, dtype=F64)
    q0[1] = -0.3  # three problems with different overshoots
    q0[2] = 0.2
    precision = torch.ones(1, 1, 1, dtype=F64)
    result = ilqr(_cubic, q0, 1, 1.0, 1e-8, precision, armijo=armijo, solver=solver, max_iter=50, tol=1e-14)
    history = result.cost_history
    assert (history.diff(dim=0) <= 0).all(), history
    assert all(r == "converged" for r in result.reason), result.reason
    torch.testing.assert_close(result.q[:, 0, 0], _root().expand(3), rtol=0, atol=1e-6)
    # The first accepted step of problem 0 is shorter than the full one, which lands at q = C.
    first = ilqr(_cubic, q0, 1, 1.0, 1e-8, precision, armijo=armijo, solver=solver, max_iter=1)
    assert 0 < first.q[0, 0, 0] < 0.9 * C


def _lq_problem(seed):
    """A linear residual ``f(q_t) = A (q_t - target_t)`` with random precisions: an LQ problem,
    solved exactly by one Gauss-Newton step, whose optimal commands are affine in ``q0``."""
    g = torch.Generator().manual_seed(seed)
    D, T = 3, 6
    A = torch.randn(D, D, dtype=F64, generator=g)
    target = torch.randn(T, D, dtype=F64, generator=g)
    L = torch.randn(T, D, D, dtype=F64, generator=g)
    precision = L @ L.transpose(-1, -2) + 0.1 * torch.eye(D, dtype=F64)
    S = torch.randn(D, D, dtype=F64, generator=g)
    R = 0.05 * (S @ S.T + torch.eye(D, dtype=F64))  # full, non-diagonal
    return (lambda q: (q - target) @ A.T), precision, R, T, (A, target)


def _lq_optimum(q0, dt, R, precision, A, target):
    """The LQ problem's minimiser as one least-squares solve over the stacked commands ``(T D,)``."""
    T, D = target.shape
    S = dt * torch.kron(torch.tril(torch.ones(T, T, dtype=F64)), torch.eye(D, dtype=F64))  # q - q0 = S u
    W = torch.block_diag(*(A.T @ Q @ A for Q in precision))
    H = S.T @ W @ S + torch.block_diag(*([R] * T))
    g = S.T @ W @ (q0.expand(T, D) - target).reshape(-1)
    return -torch.linalg.solve(H, g).reshape(T, D)


@pytest.mark.parametrize("solver", ["riccati", "dense"])
def test_gains_give_the_optimal_response_to_a_perturbed_start(solver):
    residual, precision, R, T, (A, target) = _lq_problem(0)
    assert not torch.allclose(R, torch.diag(torch.diagonal(R)))
    dt = 0.1
    q0 = torch.tensor([[0.2, -0.1, 0.3]], dtype=F64)
    e = torch.tensor([[0.05, 0.02, -0.04]], dtype=F64)
    kwargs = dict(solver=solver, max_iter=20, tol=1e-15, step_tol=1e-15)
    u_init = torch.randn(1, T, 3, dtype=F64, generator=torch.Generator().manual_seed(1))  # R u_0 != 0
    base = ilqr(residual, q0, T, dt, R, precision, u_init=u_init, **kwargs)
    moved = ilqr(residual, q0 + e, T, dt, R, precision, **kwargs)
    torch.testing.assert_close(base.u[0], _lq_optimum(q0[0], dt, R, precision, A, target), rtol=0, atol=1e-9)
    K = base.gains[0]  # (T, D, D)
    assert (K - K.transpose(-1, -2)).abs().max() > 1e-3  # a transposed gain would differ
    # Closed loop: du_t = K_t dq_t, dq_{t+1} = dq_t + dt du_t from dq_0 = e.
    dq, du = e[0], []
    for t in range(T):
        du.append(K[t] @ dq)
        dq = dq + dt * du[-1]
    torch.testing.assert_close(torch.stack(du), moved.u[0] - base.u[0], rtol=0, atol=1e-9)


def _singular(q):
    """r = 2 residual components: a constant and a steep one, ``1e6 q``."""
    return torch.cat((torch.ones_like(q), 1e6 * q), -1)


def test_an_indefinite_quu_fails_its_problem_only():
    """Problem 0's precision has an eigenvalue of -1e-14 (accepted as PSD up to rounding), which
    the steep residual turns into a negative curvature of -0.01 against R = 1e-6: ``Quu`` is
    indefinite. Problem 1 is the same problem with an identity precision."""
    T = 3
    q0 = torch.tensor([[0.1], [0.1]], dtype=F64)
    precision = torch.eye(2, dtype=F64).repeat(2, T, 1, 1)
    precision[0, :, 1, 1] = -1e-14
    batch = ilqr(_singular, q0, T, 1.0, 1e-6, precision, max_iter=10)
    assert batch.reason[0] == "singular step"
    assert not batch.converged[0]
    assert (batch.u[0] == 0).all()  # frozen at its start, finite
    assert batch.cost[0] == batch.cost_history[0, 0]
    solo = ilqr(_singular, q0[1:], T, 1.0, 1e-6, precision[1:], max_iter=10)
    assert batch.reason[1] == solo.reason[0] == "converged"
    torch.testing.assert_close(batch.u[1], solo.u[0], rtol=0, atol=0)
    assert torch.isfinite(batch.gains).all()


class _WrongSignJacobian:
    """``f(q) = q - target`` with the Jacobian's sign flipped: every model step points uphill, so
    no step size decreases the cost and the solver must say so."""

    def __init__(self, target):
        self.target = target

    def __call__(self, q):
        return q - self.target

    def jacobian(self, q):
        eye = torch.eye(q.shape[-1], dtype=q.dtype).expand(q.shape + (q.shape[-1],))
        return q - self.target, -eye


@pytest.mark.parametrize("early_stop", [True, False])
@pytest.mark.parametrize("damping", [None, 1e-3])
def test_a_model_that_points_uphill_is_a_failed_line_search_not_convergence(damping, early_stop):
    target = torch.tensor([[[1.0, 2.0]]], dtype=F64).expand(2, 4, 2)
    q0 = torch.tensor([[0.0, 0.0], [3.0, -1.0]], dtype=F64)
    precision = torch.eye(2, dtype=F64).expand(4, 2, 2)
    result = ilqr(
        _WrongSignJacobian(target), q0, 4, 0.5, 0.1, precision, damping=damping, early_stop=early_stop, max_iter=50
    )
    assert result.reason == ["line search failed"] * 2, result.reason
    assert not result.converged.any()
    assert (result.iterations == 0).all(), result.iterations  # no step changed the cost
    start = ilqr(_WrongSignJacobian(target), q0, 4, 0.5, 0.1, precision, max_iter=0).cost
    torch.testing.assert_close(result.cost, start, rtol=1e-12, atol=0)
