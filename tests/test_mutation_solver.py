"""Behaviours of the rewritten solver that no other test pinned down (found by mutation testing
of ``torchgeom.control.ilqr`` after the Levenberg-Marquardt retry): the damping updates,
checked element by element against their documented formulas."""

from __future__ import annotations

import pytest
import torch

from torchgeom import ilqr
from torchgeom.control.ilqr import _adapt_damping, _raise_damping

F64 = torch.float64
T = 4


class _Reach:
    """``f = q - target`` with ``J = I``; ``extra`` adds a column to J or an entry to f."""

    def __init__(self, extra=None):
        self.extra = extra

    def __call__(self, q):
        return q - 0.5

    def jacobian(self, q):
        f, J = self(q), torch.eye(q.shape[-1], dtype=q.dtype).expand(*q.shape, q.shape[-1])
        if self.extra == "J":
            J = torch.cat((J, J[..., :1]), -1)
        elif self.extra == "f":
            f = torch.cat((f, f[..., :1]), -1)
        return f, J


def _nielsen(lam, nu, accepted, alpha, rho):
    """Nielsen's update of one problem, written out: ``(lam, nu)``."""
    if not accepted:
        return lam, nu
    if alpha == 1:
        return min(max(lam * max(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12), 1e12), 2.0
    return min(max(lam * nu, 1e-12), 1e12), 2 * nu


def test_adapt_damping_follows_nielsens_rule_problem_by_problem():
    """Full steps with gain ratios where the cube, its sign and the floor 1/3 each matter; a
    shortened step; problems not accepted (with a full and a short step size), left as they are;
    the clamps at both ends."""
    rho = [1.0, 0.9, 0.6, 0.3, -0.5, 0.7, 0.7, 0.7, 1.0, 0.5]
    alpha = [1.0, 1.0, 1.0, 1.0, 1.0, 0.25, 1.0, 0.5, 1.0, 0.5]
    accepted = [True, True, True, True, True, True, False, False, True, True]
    lam = [1e-2, 1e-2, 1.0, 1e-3, 10.0, 1e-3, 0.5, 0.5, 2e-12, 1e12]
    nu = [2.0, 4.0, 8.0, 2.0, 2.0, 8.0, 16.0, 16.0, 2.0, 4.0]
    predicted = torch.tensor([0.5, 2.0, 1e-3, 3.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], dtype=F64)
    actual = torch.tensor(rho, dtype=F64) * predicted
    new_lam, new_nu = _adapt_damping(
        torch.tensor(lam, dtype=F64),
        torch.tensor(nu, dtype=F64),
        torch.tensor(accepted),
        torch.tensor(alpha, dtype=F64),
        actual,
        predicted,
    )
    expected = [_nielsen(*args) for args in zip(lam, nu, accepted, alpha, rho)]
    torch.testing.assert_close(new_lam, torch.tensor([e[0] for e in expected], dtype=F64), rtol=1e-12, atol=0)
    torch.testing.assert_close(new_nu, torch.tensor([e[1] for e in expected], dtype=F64), rtol=0, atol=0)
    # premises: the factor's floor 1/3 at rho = 1, a growth at rho = 0.3, lam's floor and ceiling
    assert new_lam[0] == pytest.approx(lam[0] / 3) and new_lam[3] > lam[3]
    assert new_lam[8] == 1e-12 and new_lam[9] == 1e12


def test_raise_damping_multiplies_by_nu_and_doubles_it_where_the_search_failed():
    lam = torch.tensor([1e-3, 1e-3, 1e11], dtype=F64)
    nu = torch.tensor([2.0, 8.0, 64.0], dtype=F64)
    failed = torch.tensor([False, True, True])
    new_lam, new_nu = _raise_damping(lam, nu, failed)
    assert new_lam.tolist() == [1e-3, 8e-3, 1e12]  # the last at its ceiling
    assert new_nu.tolist() == [2.0, 16.0, 128.0]


@pytest.mark.parametrize("extra", ["J", "f"])
def test_a_jacobian_of_the_wrong_shape_names_both_shapes(extra):
    """Either shape wrong on its own is refused (a J one column too wide would otherwise reach
    the step with a model of the wrong size)."""
    q0 = torch.zeros(2, 3, dtype=F64)
    with pytest.raises(ValueError, match=r"residual must give f of shape \(2, 4, 3\) and J of shape \(2, 4, 3, 3\)"):
        ilqr(_Reach(extra), q0, T, 0.1, 0.1, torch.eye(3, dtype=F64).expand(T, 3, 3))
    assert ilqr(_Reach(), q0, T, 0.1, 0.1, torch.eye(3, dtype=F64).expand(T, 3, 3)).converged.all()


def _reach_solve(**kwargs):
    """Two equal problems ``f = q - 0.5`` from ``q = 0``."""
    return ilqr(_Reach(), torch.zeros(2, 3, dtype=F64), T, 0.1, 0.1, torch.eye(3, dtype=F64).expand(T, 3, 3), **kwargs)


def test_step_tol_is_the_one_given():
    """A huge ``step_tol`` stops before the first step (``||du|| <= step_tol (1 + ||u||)``), whatever ``tol``."""
    stopped = _reach_solve(tol=1e-15, step_tol=1e3)
    assert stopped.iterations.tolist() == [0, 0] and stopped.reason == ["converged"] * 2
    assert (stopped.u == 0).all()
    moved = _reach_solve(tol=1e-15)
    assert (moved.iterations >= 1).all() and (moved.cost < stopped.cost).all()


def test_armijo_may_be_zero_and_must_be_below_one():
    assert _reach_solve(armijo=0.0).converged.all()  # any decrease accepted
    for armijo in (1.0, -1e-3):
        with pytest.raises(ValueError, match=rf"armijo must lie in \[0, 1\), got {armijo}"):
            _reach_solve(armijo=armijo)


C = 1.05  # f(q) = q + q^3 - C from q = 0: a full step of small damping overshoots


def _cubic(q):
    return q + q**3 - C


@pytest.mark.parametrize("damping", [None, 1.0])
def test_the_stopping_tests_before_a_step_undo_the_damping_and_only_the_damping(damping):
    """Before a step: stop when ``(1 + lambda) pred <= tol |cost|`` or ``(1 + lambda) ||du|| <=
    step_tol (1 + ||u||)``, ``lambda = 0`` without damping. Each tolerance just above and just
    below the first step's value, from commands ``u != 0``. The model of this linear residual is
    exact: ``pred`` is the first step's actual decrease."""
    u_init = torch.full((2, T, 3), 0.3, dtype=F64)
    first = _reach_solve(damping=damping, u_init=u_init, max_iter=1, tol=1e-15)
    assert first.iterations.tolist() == [1, 1]  # a full step: u - u_init is that step
    factor = 1 + (damping or 0.0)
    step = factor * (first.u - u_init).flatten(1).norm(dim=1).max().item() / (1 + u_init[0].norm().item())
    pred = factor * ((first.cost_history[0] - first.cost_history[1]) / first.cost_history[0]).max().item()
    for name, value in (("step_tol", step), ("tol", pred)):
        tight = dict(tol=1e-15, step_tol=1e-15, damping=damping, u_init=u_init)
        above, below = (_reach_solve(**(tight | {name: f * value})) for f in (1.2, 0.8))
        assert above.iterations.tolist() == [0, 0] and above.reason == ["converged"] * 2, name
        assert (below.iterations >= 1).all(), name


C = 1.05  # f(q) = q + q^3 - C from q = 0: a full step of small damping overshoots


def _cubic(q):
    return q + q**3 - C


def _cubic_solve(damping, max_iter):
    q0, precision = torch.zeros(1, 1, dtype=F64), torch.ones(1, 1, 1, dtype=F64)
    return ilqr(_cubic, q0, 1, 1.0, 0.02, precision, damping=damping, ls_max_steps=1, max_iter=max_iter, tol=1e-15)


@pytest.mark.parametrize("damping, failures, retry", [(0.3, 1, 0.6), (0.1, 2, 0.8)])
def test_a_retry_after_failed_searches_takes_the_step_of_the_raised_damping(damping, failures, retry):
    """Nielsen's rule from ``nu = 2``: ``lambda_0 -> 2 lambda_0 -> 8 lambda_0``. The retry's step
    is the first step of a solve started at that damping (the same model, at the same commands)."""
    solve = _cubic_solve(damping, failures + 1)
    history = solve.cost_history.flatten().tolist()
    assert history[: failures + 1] == [history[0]] * (failures + 1) and history[-1] < history[0]  # premise
    torch.testing.assert_close(solve.u, _cubic_solve(retry, 1).u, rtol=1e-12, atol=0)


@pytest.mark.parametrize("damping", [None, 1.0])
def test_the_step_test_undoes_the_damping_and_only_the_damping(damping):
    """Before a step: stop when ``(1 + lambda) ||du|| <= step_tol (1 + ||u||)``, ``lambda = 0``
    without damping. ``step_tol`` just above and just below the first step's value, ``u = 0``."""
    first = _reach_solve(damping=damping, max_iter=1, tol=1e-15)
    assert first.iterations.tolist() == [1, 1]  # a full step from u = 0: u is that step
    scaled = (1 + (damping or 0.0)) * first.u.flatten(1).norm(dim=1).max().item()
    assert _reach_solve(damping=damping, tol=1e-15, step_tol=1.2 * scaled).iterations.tolist() == [0, 0]
    assert (_reach_solve(damping=damping, tol=1e-15, step_tol=0.8 * scaled).iterations >= 1).all()


@pytest.mark.parametrize("scale", [1.0, 1e4, 1e8])
@pytest.mark.parametrize("horizon", [1, 3])
def test_a_solve_stalled_at_working_precision_is_converged(scale, horizon):
    """With tolerances below rounding the solve runs until no step lowers the cost; the model
    then predicts no decrease beyond ``100 eps |cost|`` (relative: the cost's scale must not
    matter), which is convergence, not a failed line search."""
    q0, precision = torch.zeros(1, 1, dtype=F64), scale * torch.ones(horizon, 1, 1, dtype=F64)
    result = ilqr(_cubic, q0, horizon, 1.0, 0.02 * scale, precision, tol=1e-300, step_tol=1e-300, max_iter=200)
    assert result.reason == ["converged"] and int(result.iterations) >= 5
    assert _reach_solve(tol=1e-300, step_tol=1e-300).reason == ["converged"] * 2


def test_a_problem_at_a_zero_cost_optimum_keeps_its_commands_without_early_stop():
    """Cost and prediction exactly 0: at working precision (``0 <= 0``), so no step is tried;
    without the early stop the solve runs out its iterations, not a failed line search."""
    result = ilqr(
        _Reach(),
        torch.full((1, 3), 0.5, dtype=F64),
        T,
        0.1,
        0.1,
        torch.eye(3, dtype=F64).expand(T, 3, 3),
        early_stop=False,
        max_iter=3,
    )
    assert result.cost.tolist() == [0.0] and result.reason == ["max_iter"] and result.iterations.tolist() == [0]
    stopped = ilqr(_Reach(), torch.full((1, 3), 0.5, dtype=F64), T, 0.1, 0.1, torch.eye(3, dtype=F64).expand(T, 3, 3))
    assert stopped.reason == ["converged"] and stopped.iterations.tolist() == [0]  # stopped before a step


def test_the_step_test_uses_each_problems_own_command_norm():
    """Problem 0 starts from large commands, problem 1 from zero: problem 1's threshold
    ``step_tol (1 + ||u_1||)`` must not take problem 0's commands into account."""
    q0, precision = torch.zeros(2, 3, dtype=F64), torch.eye(3, dtype=F64).expand(T, 3, 3)
    u_init = torch.zeros(2, T, 3, dtype=F64)
    u_init[0] = 3.0
    first = ilqr(_Reach(), q0[1:], T, 0.1, 0.1, precision, u_init=u_init[1:], damping=None, max_iter=1, tol=1e-15)
    step_tol = 0.8 * first.u.norm().item()  # problem 1 alone: a step is taken
    batch = ilqr(_Reach(), q0, T, 0.1, 0.1, precision, u_init=u_init, damping=None, tol=1e-15, step_tol=step_tol)
    alone = ilqr(
        _Reach(), q0[1:], T, 0.1, 0.1, precision, u_init=u_init[1:], damping=None, tol=1e-15, step_tol=step_tol
    )
    assert int(alone.iterations) >= 1 and int(batch.iterations[1]) == int(alone.iterations)
    torch.testing.assert_close(batch.u[1], alone.u[0], rtol=1e-12, atol=0)


def test_without_early_stop_every_iteration_runs_and_failures_keep_their_reason():
    """``early_stop=False``: a problem past convergence keeps its commands (reason
    ``"max_iter"``, not converged); one frozen at the start (an indefinite precision) stays so."""
    q0 = torch.zeros(2, 1, dtype=F64)
    precision = torch.ones(2, 1, 1, 1, dtype=F64)
    precision[1] = -1.0
    result = ilqr(_cubic, q0, 1, 1.0, 0.02, precision, early_stop=False, max_iter=40)
    reference = ilqr(_cubic, q0[:1], 1, 1.0, 0.02, precision[:1], tol=1e-300, step_tol=1e-300, max_iter=40)
    assert reference.reason == ["converged"] and int(reference.iterations) < 40  # premise: past convergence
    assert result.reason == ["max_iter", "indefinite precision"] and result.converged.tolist() == [False, False]
    assert len(result.cost_history) == 41 and (result.u[1] == 0).all()
    torch.testing.assert_close(result.cost[0], reference.cost[0], rtol=1e-12, atol=0)  # the same optimum


class _TinyUphillJacobian:
    """``f = q - 1`` with a reported Jacobian ``-eps``: the model predicts a decrease of about
    ``eps^2 / (eps^2 + R)`` of the cost 1, and every step along it raises the cost."""

    def __init__(self, eps):
        self.eps = eps

    def __call__(self, q):
        return torch.where(q > 5, torch.nan, q - 1)

    def jacobian(self, q):
        return self(q), torch.full((*q.shape, q.shape[-1]), -self.eps, dtype=q.dtype)


@pytest.mark.parametrize("damping", [None, 1e-3])
def test_a_failed_search_below_working_precision_is_convergence(damping):
    """Predicted decrease 1e-16 (below ``100 eps``): converged (stalled); 1e-6: a failed search.
    Tolerances below rounding: only the line search stops it (10 sizes: the smallest still
    raises the cost above its rounding). Without early stop the stalled problem keeps its
    commands, ``"max_iter"``, and a problem whose cost is not finite from the start keeps that
    reason."""
    q0 = torch.tensor([[0.0], [10.0]], dtype=F64)  # problem 1: a NaN cost
    for eps, reason in ((1e-8, "converged"), (1e-3, "line search failed")):
        result = ilqr(
            _TinyUphillJacobian(eps),
            q0[:1],
            1,
            1.0,
            1.0,
            torch.ones(1, 1, 1, dtype=F64),
            damping=damping,
            tol=1e-300,
            step_tol=1e-300,
            ls_max_steps=10,
        )  # only the line search can stop it
        assert result.reason == [reason] and result.iterations.tolist() == [0], eps
    result = ilqr(
        _TinyUphillJacobian(1e-8),
        q0,
        1,
        1.0,
        1.0,
        torch.ones(1, 1, 1, dtype=F64),
        damping=damping,
        early_stop=False,
        max_iter=20,
    )
    assert result.reason == ["max_iter", "non-finite cost"] and (result.u == 0).all()
