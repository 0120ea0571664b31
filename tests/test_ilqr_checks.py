"""Damping after a failed line search, and the solver's input checks."""

import pytest
import torch

from torchgeom import Cartesian3D, Panda, PoseResidual, ilqr

F64 = torch.float64
PANDA = Panda()
Q_START = torch.tensor([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8], dtype=F64)
T = 12


def _panda_problem(B, spread, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, T, dtype=F64)[:, None]
    path = Q_START + s * torch.tensor([0.8, 0.6, 0.2, 0.5, 0.1, 0.3, -0.4], dtype=F64)
    system = Cartesian3D()
    residual = PoseResidual(PANDA, system, system.encode(*PANDA.fk(path)))
    precision = torch.diag(torch.tensor([1e3] * 3 + [1e2] * 3, dtype=F64)).expand(T, 6, 6)
    q0 = Q_START + spread * (2 * torch.rand(B, 7, generator=g, dtype=F64) - 1)
    return residual, q0, precision


def _solve(residual, q0, precision, **options):
    return ilqr(residual, q0, T, 0.05, 1e-2, precision, joint_limits=PANDA.joint_limits, track_from=3, **options)


class _ScaledJacobian:
    """Reach residual of a 2-link arm whose Jacobian is 20x too small: the Gauss-Newton step
    overshoots 20-fold, and only a damped (shorter) step passes a one-step line search."""

    def __init__(self, target):
        self.target = target

    def __call__(self, q):
        return torch.stack((q[..., 0].cos() + q[..., 1].cos(), q[..., 0].sin() + q[..., 1].sin()), -1) - self.target

    def jacobian(self, q):
        s, c = q.sin(), q.cos()
        J = torch.stack((torch.stack((-s[..., 0], -s[..., 1]), -1), torch.stack((c[..., 0], c[..., 1]), -1)), -2)
        return self(q), J / 20


def _scaled_problem(damping):
    q0 = torch.tensor([[0.3, 0.9]], dtype=F64)
    precision = torch.zeros(10, 2, 2, dtype=F64)
    precision[-1] = 1e2 * torch.eye(2, dtype=F64)
    return ilqr(
        _ScaledJacobian(torch.tensor([0.5, 1.6], dtype=F64)),
        q0,
        10,
        0.1,
        1e-3,
        precision,
        damping=damping,
        ls_max_steps=1,
        max_iter=60,
    )


def test_damping_rises_after_a_failed_line_search_instead_of_stopping():
    plain = _scaled_problem(None)
    damped = _scaled_problem(1e-3)
    # Gauss-Newton stops at its first failed search; the damped solve retries from the same
    # commands with a larger damping (its cost history repeats) and goes on descending.
    assert plain.reason == ["line search failed"] and len(plain.cost_history) == int(plain.iterations) + 2
    assert len(damped.cost_history) > len(plain.cost_history) + 5
    assert int(damped.iterations) > int(plain.iterations) + 3
    assert float(damped.cost) < 0.1 * float(plain.cost)
    assert torch.all(damped.cost_history[1:] <= damped.cost_history[:-1])  # never a worse cost


class _CountingJacobian(_ScaledJacobian):
    """Records the states of every linearisation."""

    def __init__(self, target):
        super().__init__(target)
        self.states = []

    def jacobian(self, q):
        self.states.append(q.clone())
        return super().jacobian(q)


@pytest.mark.parametrize("max_iter", [10, 20])
def test_a_retry_reuses_its_model_and_counts_against_max_iter(max_iter):
    residual = _CountingJacobian(torch.tensor([0.5, 1.6], dtype=F64))
    precision = torch.zeros(10, 2, 2, dtype=F64)
    precision[-1] = 1e2 * torch.eye(2, dtype=F64)
    result = ilqr(
        residual,
        torch.tensor([[0.3, 0.9]], dtype=F64),
        10,
        0.1,
        1e-3,
        precision,
        damping=1e-3,
        ls_max_steps=1,
        max_iter=max_iter,
        compute_gains=False,
    )
    history = result.cost_history[:, 0]
    rounds = len(history) - 1
    retries = rounds - int(result.iterations)
    assert retries >= 5  # the problem does retry
    # Every round, retries included, is one of max_iter: this solve runs them all.
    assert result.reason == ["max_iter"] and rounds == max_iter
    # One linearisation per distinct state: at the start, and after each accepted step that
    # another round follows; none at a retry.
    moved = int((history[1:rounds] < history[: rounds - 1]).sum())
    assert len(residual.states) == 1 + moved < rounds
    for i, a in enumerate(residual.states):
        assert all(not torch.equal(a, b) for b in residual.states[:i])
    assert torch.all(history[1:] <= history[:-1])  # the damped retries never accept a worse cost


def test_half_precision_is_refused_naming_the_dtype():
    residual, q0, precision = _panda_problem(2, spread=0.1)
    with pytest.raises(TypeError, match="float16"):
        _solve(residual, q0.half(), precision)


def test_a_residual_error_is_not_relabelled():
    class Broken:
        def __call__(self, q):
            raise RuntimeError("boom inside the residual")

    with pytest.raises(RuntimeError, match="boom inside the residual"):
        ilqr(Broken(), torch.zeros(2, 3, dtype=F64), 5, 0.1, 0.1, torch.eye(2, dtype=F64).expand(5, 2, 2))


def test_per_problem_inputs_of_another_batch_name_the_input():
    residual, q0, precision = _panda_problem(3, spread=0.1)
    other = PoseResidual(PANDA, residual.system, residual.means.expand(5, *residual.means.shape))
    with pytest.raises(ValueError, match=r"means \(given for 5\).*B = 3"):
        _solve(other, q0, precision)
    # also with several starts per problem, where the solver repeats the problems (take) first
    for fewer_or_more in (2, 5):
        wrong = PoseResidual(PANDA, residual.system, residual.means.expand(fewer_or_more, *residual.means.shape))
        with pytest.raises(ValueError, match=rf"means \(given for {fewer_or_more}\).*B = 3"):
            _solve(wrong, q0, precision, n_warm_starts=2)


@pytest.mark.parametrize("value", [0, -1, 1.5, True])
def test_ls_candidates_is_validated_with_or_without_take(value):
    residual, q0, precision = _panda_problem(2, spread=0.1)

    class NoTake:
        def __call__(self, q):
            return residual(q)

    for r in (residual, NoTake()):
        with pytest.raises(ValueError, match="ls_candidates"):
            _solve(r, q0, precision, ls_candidates=value)
