"""Tests of the batched Gauss-Newton iLQR (torchgeom.control, paper eq. 8)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import least_squares

from torchgeom.control import dense_step, ilqr, residual_jacobian, riccati_step, rollout

DT = 0.1
LINKS = torch.tensor([1.0, 0.8, 0.6], dtype=torch.float64)


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(1234)


# -- a small planar reaching problem -------------------------------------------------
def fk(q: torch.Tensor) -> torch.Tensor:
    """End-effector position ``(..., 2)`` of a planar arm with links ``LINKS``."""
    theta = q.cumsum(-1)
    lengths = LINKS.to(q.dtype)
    return torch.stack(((lengths * theta.cos()).sum(-1), (lengths * theta.sin()).sum(-1)), -1)


def fk_jacobian(q: torch.Tensor) -> torch.Tensor:
    """Analytic ``(..., 2, D)`` Jacobian of :func:`fk`."""
    theta = q.cumsum(-1)
    lengths = LINKS.to(q.dtype)
    tail = lambda x: x.flip(-1).cumsum(-1).flip(-1)  # noqa: E731
    return torch.stack((-tail(lengths * theta.sin()), tail(lengths * theta.cos())), -2)


class Reach:
    """Residual ``fk(q_t) - target_b`` with an optional analytic ``jacobian``."""

    def __init__(self, targets: torch.Tensor, analytic: bool = False, flip_jacobian_of: int | None = None):
        self.targets = targets  # (B, 2)
        self.flip = flip_jacobian_of
        if analytic or flip_jacobian_of is not None:
            self.jacobian = self._jacobian

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        return fk(q) - self.targets[:, None]

    def _jacobian(self, q):
        J = fk_jacobian(q)
        if self.flip is not None:  # a wrong Jacobian: its Gauss-Newton step climbs
            J = J.clone()
            J[self.flip] = -J[self.flip]
        return self(q), J


T = 20
TARGETS = torch.tensor([[1.0, 1.2], [-0.5, 1.5], [0.3, -1.4], [1.9, 0.2]], dtype=torch.float64)


def reach_precision(horizon: int = T) -> torch.Tensor:
    """Final-step target (1e3) plus a weak via point at the middle step, ``(T, 2, 2)``."""
    Q = torch.zeros(horizon, 2, 2, dtype=torch.float64)
    Q[-1] = 1e3 * torch.eye(2, dtype=torch.float64)
    Q[horizon // 2] = torch.tensor([[20.0, 5.0], [5.0, 10.0]], dtype=torch.float64)
    return Q


def q0_batch(B: int) -> torch.Tensor:
    return torch.linspace(0.1, 0.9, B * 3, dtype=torch.float64).reshape(B, 3)


# -- the step: dense == Riccati == literal eq. 8 ---------------------------------------
def random_model(gen, B=3, horizon=7, D=3, r=2, rank_deficient=True):
    J = torch.randn(B, horizon, r, D, generator=gen, dtype=torch.float64)
    A = torch.randn(B, horizon, r, r, generator=gen, dtype=torch.float64)
    Q = A @ A.transpose(-1, -2) + 0.1 * torch.eye(r, dtype=torch.float64)
    f = torch.randn(B, horizon, r, generator=gen, dtype=torch.float64)
    M = torch.randn(D, D, generator=gen, dtype=torch.float64)
    R = 0.05 * (M @ M.T) + 0.01 * torch.eye(D, dtype=torch.float64)
    u = torch.randn(B, horizon, D, generator=gen, dtype=torch.float64)
    return J, Q, f, R, u


def literal_eq8(J, Q, f, R, u, dt):
    """Eq. 8 written literally with S_u, block-diagonal J and Q, one problem at a time."""
    B, horizon, r, D = J.shape
    Su = dt * torch.kron(torch.tril(torch.ones(horizon, horizon, dtype=J.dtype)), torch.eye(D, dtype=J.dtype))
    Rb = torch.kron(torch.eye(horizon, dtype=J.dtype), R)
    out = []
    for b in range(B):
        Jb, Qb = torch.block_diag(*J[b]), torch.block_diag(*Q[b])
        lhs = Su.T @ Jb.T @ Qb @ Jb @ Su + Rb
        rhs = -Su.T @ Jb.T @ Qb @ f[b].reshape(-1) - Rb @ u[b].reshape(-1)
        out.append(torch.linalg.lstsq(lhs, rhs.unsqueeze(-1)).solution.reshape(horizon, D))
    return torch.stack(out)


def gauss_newton_model(J, Q, f):
    return J.transpose(-1, -2) @ Q @ J, (J.transpose(-1, -2) @ Q @ f.unsqueeze(-1)).squeeze(-1)


def test_dense_riccati_and_literal_eq8_agree_on_random_problem(gen):
    J, Q, f, R, u = random_model(gen)  # r = 2 < D = 3: every H_t is singular
    H, g = gauss_newton_model(J, Q, f)
    du_dense, ok_dense = dense_step(H, g, R, u, DT)
    du_ric, gains, ok_ric = riccati_step(H, g, R, u, DT)
    du_ref = literal_eq8(J, Q, f, R, u, DT)
    assert ok_dense.all() and ok_ric.all()
    assert gains.shape == (3, 7, 3, 3)
    torch.testing.assert_close(du_dense, du_ref, atol=1e-8, rtol=0)
    torch.testing.assert_close(du_ric, du_dense, atol=1e-8, rtol=0)


def test_dense_and_riccati_agree_inside_a_real_iteration(gen):
    u = 0.3 * torch.randn(4, T, 3, generator=gen, dtype=torch.float64)
    q = rollout(q0_batch(4), u, DT)
    f, J = residual_jacobian(Reach(TARGETS), q)
    Q = reach_precision().expand(4, T, 2, 2)
    H, g = gauss_newton_model(J, Q, f)
    R = 1e-2 * torch.eye(3, dtype=torch.float64)
    du_dense, _ = dense_step(H, g, R, u, DT)
    du_ric, _, _ = riccati_step(H, g, R, u, DT)
    torch.testing.assert_close(du_ric, du_dense, atol=1e-8, rtol=0)
    torch.testing.assert_close(du_dense, literal_eq8(J, Q, f, R, u, DT), atol=1e-8, rtol=0)
    # And the whole solve: both solvers follow the same iterates.
    args = (Reach(TARGETS), q0_batch(4), T, DT, 1e-2, reach_precision())
    dense, ric = ilqr(*args, solver="dense"), ilqr(*args, solver="riccati")
    torch.testing.assert_close(dense.u, ric.u, atol=1e-8, rtol=0)
    assert dense.reason == ric.reason == ["converged"] * 4


def test_autograd_jacobian_matches_analytic(gen):
    q = torch.randn(2, 5, 3, generator=gen, dtype=torch.float64)
    f, J = residual_jacobian(Reach(TARGETS[:2]), q)
    torch.testing.assert_close(J, fk_jacobian(q), atol=1e-12, rtol=0)
    # central finite differences on one entry
    eps = 1e-6
    dq = torch.zeros_like(q)
    dq[1, 3, 2] = eps
    fd = (Reach(TARGETS[:2])(q + dq) - Reach(TARGETS[:2])(q - dq))[1, 3] / (2 * eps)
    torch.testing.assert_close(fd, J[1, 3, :, 2], atol=1e-8, rtol=0)


# -- the solver ------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["riccati", "cyclic", "dense"])
def test_batched_solve_equals_one_by_one(solver):
    B = 4
    scale = torch.tensor([1.0, 2.0, 0.5, 1.0], dtype=torch.float64)
    Q = reach_precision().expand(B, T, 2, 2) * scale[:, None, None, None]  # per-problem precision
    batched = ilqr(Reach(TARGETS), q0_batch(B), T, DT, 1e-2, Q, solver=solver)
    assert batched.converged.all()
    for b in range(B):
        single = ilqr(Reach(TARGETS[b : b + 1]), q0_batch(B)[b : b + 1], T, DT, 1e-2, Q[b : b + 1], solver=solver)
        torch.testing.assert_close(batched.u[b], single.u[0], atol=1e-10, rtol=0)
        torch.testing.assert_close(batched.cost[b], single.cost[0], atol=1e-12, rtol=1e-10)
        assert batched.iterations[b] == single.iterations[0]
        assert batched.reason[b] == single.reason[0]
    # never accepts a step that raises the true cost
    assert (batched.cost_history.diff(dim=0) <= 0).all()
    torch.testing.assert_close(batched.cost_history[-1], batched.cost)


def scipy_reference(q0, target, Q, R, active, limits=None, limit_weight=0.0):
    """Minimise the same cost with scipy's least_squares over u (stacked residuals)."""
    horizon, D = Q.shape[0], q0.shape[-1]
    w, V = torch.linalg.eigh(Q)
    Lq = V @ torch.diag_embed(w.clamp_min(0).sqrt()) @ V.transpose(-1, -2)  # Q = Lq Lq^T (Lq symmetric)
    Lr = torch.linalg.cholesky(R)

    def stacked(x):
        u = torch.as_tensor(x).reshape(1, horizon, D)
        q = rollout(q0, u, DT)
        f = (fk(q) - target)[0] * active[:, None]
        parts = [(Lq.transpose(-1, -2) @ f.unsqueeze(-1)).reshape(-1), (u[0] @ Lr).reshape(-1)]
        if limits is not None:
            viol = torch.relu(q[0] - limits[1]) + torch.relu(limits[0] - q[0])
            parts.append(limit_weight**0.5 * viol.reshape(-1))
        return torch.cat(parts)

    def jac(x):
        return torch.autograd.functional.jacobian(stacked, torch.as_tensor(x)).numpy()

    sol = least_squares(
        lambda x: stacked(torch.as_tensor(x)).numpy(),
        np.zeros(horizon * D),
        jac=jac,
        method="trf",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=2000,
    )
    return 2.0 * sol.cost, torch.as_tensor(sol.x).reshape(horizon, D)


@pytest.mark.parametrize("case", ["target_and_via_point", "start_diag_weight_limits"])
def test_optimum_matches_scipy_least_squares(case):
    q0 = torch.tensor([[0.3, 0.4, -0.2]], dtype=torch.float64)
    target = torch.tensor([[0.4, 1.6]], dtype=torch.float64)
    Q = reach_precision()
    active = torch.ones(T, dtype=torch.float64)
    kwargs = {}
    R = 1e-2 * torch.eye(3, dtype=torch.float64)
    limits, weight = None, 0.0
    if case == "start_diag_weight_limits":
        Q = Q + torch.diag_embed(torch.full((T, 2), 2.0, dtype=torch.float64))  # track everywhere ...
        kwargs["track_from"] = 5  # ... but from the 6th step on
        active[:5] = 0.0
        R = torch.diag(torch.tensor([1e-2, 3e-2, 5e-2], dtype=torch.float64))
        limits = (torch.tensor([-1.0, -1.0, -0.3]), torch.tensor([1.0, 1.0, 0.3]))
        limits = tuple(x.to(torch.float64) for x in limits)
        kwargs.update(joint_limits=limits, limit_weight=1e2)
        weight = 1e2
    control = torch.diagonal(R) if case == "start_diag_weight_limits" else 1e-2
    result = ilqr(Reach(target), q0, T, DT, control, Q, **kwargs)
    assert result.converged.all(), result.reason
    ref_cost, ref_u = scipy_reference(q0, target, Q, R, active, limits, weight)
    assert abs(result.cost.item() - ref_cost) <= 1e-6 * ref_cost
    torch.testing.assert_close(result.u[0], ref_u, atol=1e-4, rtol=0)


# -- failures stay inside their problem ---------------------------------------------------
class Sqrt:
    """Reach plus ``0 sqrt(s_b (q_t0^2 + 1))``: zero, but its Jacobian is NaN where ``s_b = 0``."""

    def __init__(self, targets, scale):
        self.reach, self.scale = Reach(targets), scale

    def __call__(self, q):
        return torch.cat((self.reach(q), 0.0 * torch.sqrt(self.scale[:, None, None] * (q[..., :1] ** 2 + 1))), -1)


@pytest.mark.parametrize("solver", ["riccati", "cyclic", "dense"])
@pytest.mark.parametrize("mode", ["nan residual", "nan jacobian", "indefinite precision", "wrong jacobian"])
def test_a_failing_problem_does_not_affect_the_others(mode, solver):
    good = [0, 2, 3]
    targets, Q = TARGETS.clone(), reach_precision().expand(4, T, 2, 2).clone()
    expected = {
        "nan residual": "non-finite cost",
        "nan jacobian": "non-finite jacobian",
        "indefinite precision": "indefinite precision",
        "wrong jacobian": "line search failed",
    }[mode]

    def make(index):
        if mode == "nan residual":
            t = targets.clone()
            t[1] = float("nan")
            return Reach(t[index]), Q[index]
        if mode == "nan jacobian":
            scale = torch.tensor([1.0, 0.0, 1.0, 1.0], dtype=torch.float64)
            P = torch.zeros(4, T, 3, 3, dtype=torch.float64)
            P[..., :2, :2] = Q
            P[..., 2, 2] = 1.0
            return Sqrt(targets[index], scale[index]), P[index]
        if mode == "indefinite precision":
            P = Q.clone()
            P[1] = -P[1]
            return Reach(targets[index]), P[index]
        return Reach(targets[index], flip_jacobian_of=1 if 1 in index else None), Q[index]

    everything = ilqr(*make([0, 1, 2, 3])[:1], q0_batch(4), T, DT, 1e-2, make([0, 1, 2, 3])[1], solver=solver)
    others = ilqr(*make(good)[:1], q0_batch(4)[good], T, DT, 1e-2, make(good)[1], solver=solver)
    assert everything.reason[1] == expected
    assert not everything.converged[1]
    assert [everything.reason[b] for b in good] == others.reason == ["converged"] * 3
    torch.testing.assert_close(everything.u[good], others.u, atol=1e-10, rtol=0)
    torch.testing.assert_close(everything.cost[good], others.cost, atol=0, rtol=1e-10)
    assert torch.isfinite(everything.u).all() and torch.isfinite(everything.gains).all()
    finite = torch.isfinite(everything.cost_history[:, 1])
    assert (everything.cost_history[:, 1][finite].diff() <= 0).all()


# -- joint limits, start and mask --------------------------------------------------------
def test_joint_limits_are_respected_with_a_large_weight():
    q0 = torch.zeros(1, 3, dtype=torch.float64)
    target = torch.tensor([[-0.4, 1.2]], dtype=torch.float64)  # needs a strongly bent elbow
    lower = torch.tensor([-3.0, -0.5, -0.5], dtype=torch.float64)
    upper = torch.tensor([3.0, 0.5, 0.5], dtype=torch.float64)
    free = ilqr(Reach(target), q0, T, DT, 1e-2, reach_precision())
    assert (free.q.abs()[..., 1:] > 0.6).any()  # unconstrained optimum violates the limits
    limited = ilqr(Reach(target), q0, T, DT, 1e-2, reach_precision(), joint_limits=(lower, upper), limit_weight=1e7)
    assert limited.converged.all()
    assert (limited.q <= upper + 1e-3).all() and (limited.q >= lower - 1e-3).all()


class Noisy(Reach):
    """Reach plus garbage (NaN included) before ``start``."""

    def __init__(self, targets, start):
        super().__init__(targets)
        self.start = start

    def __call__(self, q):
        f = super().__call__(q).clone()
        f[:, : self.start] = f[:, : self.start] * 1e6 + 7.0
        f[:, 0] = float("nan")
        return f


def test_residuals_before_start_do_not_count():
    Q = reach_precision() + torch.eye(2, dtype=torch.float64)  # every step weighted
    start = 8
    clean = ilqr(Reach(TARGETS), q0_batch(4), T, DT, 1e-2, Q, track_from=start)
    noisy = ilqr(Noisy(TARGETS, start), q0_batch(4), T, DT, 1e-2, Q, track_from=start)
    mask = torch.arange(T) >= start
    masked = ilqr(Noisy(TARGETS, start), q0_batch(4), T, DT, 1e-2, Q, active=mask)
    assert clean.converged.all()
    torch.testing.assert_close(noisy.u, clean.u, atol=1e-12, rtol=0)
    torch.testing.assert_close(masked.u, clean.u, atol=1e-12, rtol=0)
    full = ilqr(Reach(TARGETS), q0_batch(4), T, DT, 1e-2, Q)
    assert (full.u - clean.u).abs().max() > 1e-3  # the early residuals do matter when on


# -- gains, jacobian method, dtype -------------------------------------------------------
def test_gains_are_the_feedback_of_the_optimal_policy(gen):
    # A linear residual makes the problem LQ: the optimum from a perturbed start is the
    # plan plus the feedback K_t applied to the state deviation, exactly.
    C = torch.randn(T, 2, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(T, 2, generator=gen, dtype=torch.float64)
    linear = lambda q: (C @ q.unsqueeze(-1)).squeeze(-1) - b  # noqa: E731
    Q = torch.eye(2, dtype=torch.float64).expand(T, 2, 2) * 10.0
    q0 = torch.zeros(1, 3, dtype=torch.float64)
    delta = torch.tensor([[0.05, -0.02, 0.03]], dtype=torch.float64)
    plan = ilqr(linear, q0, T, DT, 1e-1, Q, damping=None)
    moved = ilqr(linear, q0 + delta, T, DT, 1e-1, Q, damping=None)
    assert plan.iterations.item() == 1  # Gauss-Newton solves an LQ problem in one step
    states = torch.cat((q0[:, None], plan.q[:, :-1]), 1)
    moved_states = torch.cat((q0[:, None] + delta[:, None], moved.q[:, :-1]), 1)
    feedback = (plan.gains @ (moved_states - states).unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(moved.u, plan.u + feedback, atol=1e-9, rtol=0)


def test_jacobian_method_gives_the_autograd_result():
    auto = ilqr(Reach(TARGETS), q0_batch(4), T, DT, 1e-2, reach_precision())
    analytic = ilqr(Reach(TARGETS, analytic=True), q0_batch(4), T, DT, 1e-2, reach_precision())
    torch.testing.assert_close(analytic.u, auto.u, atol=1e-10, rtol=0)


def test_float32_follows_q0():
    result = ilqr(Reach(TARGETS.float()), q0_batch(4).float(), T, DT, 1e-2, reach_precision().float())
    assert result.u.dtype == result.cost.dtype == result.gains.dtype == torch.float32
    assert result.converged.all(), result.reason
    ref = ilqr(Reach(TARGETS), q0_batch(4), T, DT, 1e-2, reach_precision())
    torch.testing.assert_close(result.cost.double(), ref.cost, atol=1e-4, rtol=1e-3)


def test_max_iter_and_result_shapes():
    result = ilqr(Reach(TARGETS), q0_batch(4), T, DT, 1e-2, reach_precision(), max_iter=2)
    assert result.reason == ["max_iter"] * 4 and not result.converged.any()
    assert result.u.shape == result.q.shape == (4, T, 3)
    assert result.cost_history.shape == (3, 4) and result.gains.shape == (4, T, 3, 3)
    torch.testing.assert_close(result.q, rollout(q0_batch(4), result.u, DT))


# -- bad input ---------------------------------------------------------------------------
def _call(**change):
    args = dict(
        residual=Reach(TARGETS), q0=q0_batch(4), horizon=T, dt=DT, control_weight=1e-2, precision=reach_precision()
    )
    kwargs = {k: change.pop(k) for k in list(change) if k not in args}
    args.update(change)
    return ilqr(**args, **kwargs)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(q0=torch.full((4, 3), float("nan"), dtype=torch.float64)), "q0"),
        (dict(q0=torch.zeros(3, dtype=torch.float64)), r"q0 must have shape \(B, D\)"),
        (dict(dt=0.0), "dt"),
        (dict(dt=-0.1), "dt"),
        (dict(horizon=0), "horizon"),
        (dict(precision=torch.zeros(T, 3, 3, dtype=torch.float64)), "residual must map"),
        (dict(precision=torch.zeros(T + 1, 2, 2, dtype=torch.float64)), "precision"),
        (dict(precision=torch.zeros(2, T, 2, 2, dtype=torch.float64)), "precision"),
        (dict(residual=lambda q: q[..., 0]), "residual must map"),
        (dict(control_weight=torch.ones(4, dtype=torch.float64)), "control_weight"),
        (dict(control_weight=-1.0), "control_weight"),
        (dict(u_init=torch.zeros(4, T + 1, 3, dtype=torch.float64)), "u_init"),
        (dict(track_from=T + 1), "track_from"),
        (dict(active=torch.ones(T - 1, dtype=torch.bool)), "active"),
        (dict(solver="lu"), "solver"),
        (dict(horizon=2.5), "horizon"),
        (dict(max_iter=-1), "max_iter"),
        (dict(ls_factor=1.5), "ls_factor"),
        (dict(u_init=torch.full((4, T, 3), float("inf"), dtype=torch.float64)), "u_init"),
        (dict(joint_limits=(torch.zeros(3), -torch.ones(3))), "joint_limits"),
    ],
)
def test_bad_input_raises(change, match):
    with pytest.raises(ValueError, match=match):
        _call(**change)


def test_indefinite_precision_fails_only_its_problem_even_when_the_step_is_regular():
    Q = reach_precision().expand(2, T, 2, 2).clone()
    Q[1, -1] = torch.tensor([[1.0, 3.0], [3.0, 1.0]], dtype=torch.float64)  # eigenvalues 4, -2
    result = ilqr(Reach(TARGETS[:2]), q0_batch(2), T, DT, 1e-2, Q)
    assert result.reason == ["converged", "indefinite precision"]
    alone = ilqr(Reach(TARGETS[:1]), q0_batch(2)[:1], T, DT, 1e-2, Q[:1])
    torch.testing.assert_close(result.u[:1], alone.u, atol=1e-10, rtol=0)


# -- line search, damping, multi-start, threads ------------------------------------------
class TakeReach(Reach):
    """Reach with ``take``: the line search may evaluate several step sizes at once."""

    def take(self, index):
        return type(self)(self.targets[index])


FAR = torch.tensor([[-1.5, -1.2], [0.2, 2.3], [-2.2, 0.4], [1.0, -1.9]], dtype=torch.float64)


def test_backtracking_with_several_candidates_accepts_the_sequential_step():
    # c(u) = (u - 1)^2 sin-modulated: the full step overshoots, 1/4 is the first accepted one.
    from torchgeom.control.line_search import backtracking

    def evaluate(trial_u, index):
        x = trial_u[:, 0, 0]
        return trial_u, (x - 1.0) ** 2 + 3.0 * torch.relu(x - 1.3)

    u = torch.zeros(3, 1, 1, dtype=torch.float64)
    du = torch.tensor([4.0, 1.0, -1.0], dtype=torch.float64).reshape(3, 1, 1)  # overshoot, exact, uphill
    cost = torch.ones(3, dtype=torch.float64)
    pred = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)
    pending = torch.ones(3, dtype=torch.bool)
    results = [
        backtracking(evaluate, u, u, du, cost, pred, pending, factor=0.5, max_steps=6, armijo=1e-4, candidates=k)
        for k in (1, 2, 4, 6)
    ]
    for new_u, _, new_cost, alpha, left in results:
        torch.testing.assert_close(alpha, torch.tensor([0.25, 1.0, 1.0], dtype=torch.float64))
        torch.testing.assert_close(new_cost, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        assert left.tolist() == [False, False, True]  # uphill: no step, commands kept
        assert new_u[2].item() == 0.0 and (new_cost <= cost).all()


@pytest.mark.parametrize("solver", ["riccati", "cyclic", "dense"])
def test_multi_candidate_line_search_follows_the_sequential_one(solver):
    args = (TakeReach(FAR), q0_batch(4), T, DT, 1e-3, reach_precision())
    sequential = ilqr(*args, solver=solver, ls_candidates=1, max_iter=40)
    batched = ilqr(*args, solver=solver, ls_candidates=4, max_iter=40)
    plain = ilqr(Reach(FAR), *args[1:], solver=solver, max_iter=40)  # no take: one step size at a time
    # Some full steps are rejected: the sequential search then evaluates the halved steps of the
    # problems still searching only, a batch of fewer than 4 (and the batched one 4 x those).
    sizes = []

    class Counting(TakeReach):
        def __call__(self, q):
            sizes.append(q.shape[0])
            return super().__call__(q)

    ilqr(Counting(FAR), *args[1:], solver=solver, ls_candidates=1, max_iter=40)
    assert min(sizes) < 4
    for other in (batched, plain):
        assert other.reason == sequential.reason
        torch.testing.assert_close(other.cost_history, sequential.cost_history, atol=1e-12, rtol=1e-10)
        torch.testing.assert_close(other.u, sequential.u, atol=1e-10, rtol=0)
        assert other.iterations.tolist() == sequential.iterations.tolist()


@pytest.mark.parametrize("solver", ["riccati", "dense"])
def test_damped_steps_agree_between_riccati_and_dense(gen, solver):
    J, Q, f, R, u = random_model(gen)
    H, g = gauss_newton_model(J, Q, f)
    lam = torch.tensor([0.0, 0.5, 30.0], dtype=torch.float64)
    du_dense, _ = dense_step(H, g, R, u, DT, lam)
    du_ric, _, _ = riccati_step(H, g, R, u, DT, lam)
    torch.testing.assert_close(du_ric, du_dense, atol=1e-8, rtol=0)
    # lambda = 0 is the Gauss-Newton step; larger damping shortens the step.
    torch.testing.assert_close(du_ric[0], riccati_step(H, g, R, u, DT)[0][0], atol=1e-12, rtol=0)
    scale = riccati_step(H, g, R, u, DT)[0].flatten(1).norm(dim=1)
    assert du_ric[2].norm() < scale[2]


def test_damping_never_raises_the_cost_and_reaches_the_gauss_newton_optimum(gen):
    # A linear residual: the cost is a convex quadratic with one minimiser.
    C = torch.randn(T, 2, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(T, 2, generator=gen, dtype=torch.float64)
    linear = lambda q: (C @ q.unsqueeze(-1)).squeeze(-1) - b  # noqa: E731
    Q = torch.eye(2, dtype=torch.float64).expand(T, 2, 2) * 10.0
    q0 = q0_batch(3)
    newton = ilqr(linear, q0, T, DT, 1e-1, Q, damping=None)
    assert newton.iterations.tolist() == [1, 1, 1]
    for damping in (1e-3, 1.0, 1e3):
        damped = ilqr(linear, q0, T, DT, 1e-1, Q, damping=damping, max_iter=300)
        assert damped.converged.all(), damped.reason
        assert (damped.cost_history.diff(dim=0) <= 0).all()
        torch.testing.assert_close(damped.cost, newton.cost, atol=0, rtol=1e-9)  # the stopping tolerance
        tight = ilqr(linear, q0, T, DT, 1e-1, Q, damping=damping, max_iter=300, tol=1e-15)
        torch.testing.assert_close(tight.u, newton.u, atol=1e-6, rtol=0)
    assert damped.iterations.min() > 1  # heavy damping takes several shortened steps


def test_damping_on_a_nonconvex_problem_never_accepts_a_worse_cost():
    result = ilqr(TakeReach(FAR), q0_batch(4), T, DT, 1e-3, reach_precision(), damping=1e-3)
    assert result.converged.all(), result.reason
    assert (result.cost_history.diff(dim=0) <= 0).all()


def test_multi_start_keeps_each_problems_best_start(gen):
    B, S = 4, 3
    starts = 2.0 * torch.randn(B, S, T, 3, generator=gen, dtype=torch.float64)
    Q = (
        reach_precision().expand(B, T, 2, 2)
        * torch.tensor([1.0, 2.0, 0.5, 1.0], dtype=torch.float64)[:, None, None, None]
    )
    best = ilqr(TakeReach(FAR), q0_batch(B), T, DT, 1e-2, Q, u_init=starts)
    singles = [ilqr(TakeReach(FAR), q0_batch(B), T, DT, 1e-2, Q, u_init=starts[:, s]) for s in range(S)]
    costs = torch.stack([r.cost for r in singles], 1)  # (B, S)
    assert best.warm_start.tolist() == costs.argmin(1).tolist()
    assert len(set(best.warm_start.tolist())) > 1  # the best start differs between problems
    torch.testing.assert_close(best.cost, costs.min(1).values, atol=1e-12, rtol=1e-10)
    for b in range(B):
        chosen = singles[best.warm_start[b]]
        torch.testing.assert_close(best.u[b], chosen.u[b], atol=1e-10, rtol=0)
        assert best.reason[b] == chosen.reason[b]
        # The batch runs as long as its slowest start; a finished start repeats its final cost.
        n = chosen.cost_history.shape[0]
        torch.testing.assert_close(best.cost_history[:n, b], chosen.cost_history[:, b])
        assert (best.cost_history[n:, b] == chosen.cost[b]).all()
    assert best.gains.shape == (B, T, 3, 3)


def test_generated_starts_are_zero_and_lines_inside_the_limits():
    lower = torch.tensor([-0.5, -0.5, -0.5], dtype=torch.float64)
    upper = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)
    q0 = q0_batch(4)
    one = ilqr(TakeReach(FAR), q0, T, DT, 1e-2, reach_precision(), joint_limits=(lower, upper), max_iter=0)
    many = ilqr(
        TakeReach(FAR),
        q0,
        T,
        DT,
        1e-2,
        reach_precision(),
        joint_limits=(lower, upper),
        max_iter=0,
        n_warm_starts=5,
        warm_start_spread=3.0,
    )
    # No iteration: each problem returns its best initial guess, never worse than the zero start.
    assert (many.cost <= one.cost).all() and many.warm_start.max() <= 5
    from torchgeom.control.ilqr import _warm_starts

    starts = _warm_starts(TakeReach(FAR), q0, T, DT, (lower, upper), None, 5, 3.0)
    assert starts.shape == (4, 6, T, 3) and (starts[:, 0] == 0).all()
    end = q0[:, None] + DT * starts.sum(2)  # q_T of each line
    assert (end >= lower - 1e-12).all() and (end <= upper + 1e-12).all()
    assert (starts[:, 1:].diff(dim=2) == 0).all()  # constant velocity: straight lines
    given = _warm_starts(TakeReach(FAR), q0, T, DT, None, torch.ones(4, T, 3, dtype=torch.float64), 2, 3.0)
    assert (given[:, 0] == 1).all() and (given[:, 1] == 0).all() and given.shape[1] == 3


def test_threads_are_restored_after_the_call():
    before = torch.get_num_threads()
    ilqr(Reach(TARGETS), q0_batch(4), T, DT, 1e-2, reach_precision(), max_iter=2, threads=1)
    assert torch.get_num_threads() == before


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(u_init=torch.zeros(4, 2, T + 1, 3, dtype=torch.float64)), "u_init"),
        (dict(u_init=torch.zeros(3, 2, T, 3, dtype=torch.float64)), "u_init"),
        (dict(n_warm_starts=-1), "n_warm_starts"),
        (dict(n_warm_starts=2), "take"),  # Reach has no take: it cannot repeat its problems
        (dict(warm_start_spread=0.0), "warm_start_spread"),
        (dict(damping=-1.0), "damping"),
        (dict(ls_candidates=0, residual=TakeReach(TARGETS)), "ls_candidates"),
        (dict(threads=0), "threads"),
    ],
)
def test_bad_robustness_options_raise(change, match):
    with pytest.raises(ValueError, match=match):
        _call(**change)
