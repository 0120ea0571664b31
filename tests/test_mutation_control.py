"""Solver pieces whose behaviour no other test pinned down (found by mutation testing):
the fade weight's formula, dtypes that follow the solver's inputs, per-problem failure flags of
the dense step, the residuals' dimensions and index checks, and the warm starts' validation."""

from __future__ import annotations

import math

import pytest
import torch

from torchgeom import PlanarArm, systems_2d
from torchgeom.control.dense import dense_step
from torchgeom.control.residuals import PoseResidual, SelectedResidual, StackedResidual
from torchgeom.control.riccati import riccati_step
from torchgeom.control.warm_start import demonstration_commands

F64, F32 = torch.float64, torch.float32
ARM = PlanarArm([0.5, 0.4, 0.3])
CARTESIAN, POLAR = systems_2d()


def _states(B=2, T=4, seed=0, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    return (torch.tensor([0.4, 0.9, 0.6], dtype=F64) + 0.3 * torch.randn(B, T, 3, dtype=F64, generator=g)).to(dtype)


def _means(system, q, dtype=F64):
    """References near (not at) the arm's poses at ``q[0]``, in the object frame of the base."""
    position, angle = ARM.fk(q[0].double() + 0.05)
    return system.encode(position, angle).to(dtype)


# -- PoseResidual -------------------------------------------------------------------------
def test_fade_weight_is_one_minus_exp_of_minus_the_squared_distance_ratio():
    """``w(d) = 1 - exp(-(d / L)^2)``, ``d`` the distance from the polar chart's singular point
    (the object origin): checked where ``d`` is near ``L`` (a cubed ratio differs there)."""
    q = _states()
    plain = PoseResidual(ARM, POLAR, _means(POLAR, q))
    position, _ = ARM.fk(q)
    d = position.norm(dim=-1)
    L = float(d.median())
    faded = PoseResidual(ARM, POLAR, _means(POLAR, q), fade_length=L)
    weight = 1 - torch.exp(-((d / L) ** 2))
    assert ((d / L - 1).abs() < 0.5).any()  # premise: ratios where the exponent's power matters
    torch.testing.assert_close(faded(q), weight[..., None] * plain(q), rtol=1e-12, atol=1e-14)


def test_fade_length_must_be_finite():
    q = _states()
    with pytest.raises(ValueError, match="fade_length must be a finite number >= 0, got inf"):
        PoseResidual(ARM, POLAR, _means(POLAR, q), fade_length=float("inf"))


def test_the_residual_follows_the_references_dtype_whatever_the_object_poses():
    """float32 references with a float64 object pose: residuals and Jacobians in float32."""
    q = _states(dtype=F32)
    p0, a0 = torch.tensor([0.1, -0.05], dtype=F64), torch.tensor(0.3, dtype=F64)
    for system in (CARTESIAN, POLAR):
        residual = PoseResidual(ARM, system, _means(system, q, F32), p0, a0)
        f, J = residual.jacobian(q)
        assert residual(q).dtype == f.dtype == J.dtype == F32, system


def test_selected_and_stacked_residuals_report_their_dimension():
    q = _states()
    parts = [PoseResidual(ARM, s, _means(s, q)) for s in (CARTESIAN, POLAR)]
    selected = SelectedResidual(parts, torch.tensor([0, 1, 1, 0]))
    stacked = StackedResidual(parts)
    assert selected.dim == selected(q).shape[-1] == parts[0].dim
    assert stacked.dim == stacked(q).shape[-1] == sum(p.dim for p in parts)


@pytest.mark.parametrize("index", [[[0, 1, 1, 0]], [0, -1, 1, 0], [0, 2, 1, 0]], ids=["2-d", "negative", "too-large"])
def test_selected_residual_refuses_a_bad_system_index(index):
    q = _states()
    parts = [PoseResidual(ARM, s, _means(s, q)) for s in (CARTESIAN, POLAR)]
    with pytest.raises(ValueError, match=r"index must be a \(T,\) tensor of values in \[0, 2\)"):
        SelectedResidual(parts, torch.tensor(index))


# -- the dense step -----------------------------------------------------------------------
def test_dense_step_flags_only_the_problem_whose_step_overflows():
    """A finite model whose step overflows (huge gradients) is flagged with a zero step; the
    other problem of the batch keeps its step."""
    B, T, D = 2, 3, 2
    H = torch.eye(D, dtype=F64).expand(B, T, D, D).clone()
    g = torch.ones(B, T, D, dtype=F64)
    g[1] = 1e308  # finite, but its reverse sums overflow
    R = torch.eye(D, dtype=F64)
    du, ok = dense_step(H, g, R, torch.zeros(B, T, D, dtype=F64), 0.1)
    assert ok.tolist() == [True, False]
    assert torch.isfinite(du).all() and (du[1] == 0).all() and (du[0] != 0).all()
    alone, ok0 = dense_step(H[:1], g[:1], R, torch.zeros(1, T, D, dtype=F64), 0.1)
    assert bool(ok0) and torch.equal(du[:1], alone)


# -- warm starts ----------------------------------------------------------------------------
def _demos(M=2, T=6):
    s = torch.linspace(0, 1, T, dtype=F64)[None, :, None]
    return (
        torch.tensor([0.2, 0.5, -0.1], dtype=F64)
        + s * torch.tensor([0.4, -0.3, 0.2], dtype=F64) * torch.arange(1, M + 1)[:, None, None]
    )


def test_the_default_shift_is_fade():
    d, q0 = _demos(), torch.zeros(1, 3, dtype=F64)
    assert torch.equal(demonstration_commands(d, q0, 0.1), demonstration_commands(d, q0, 0.1, shift="fade"))


def test_warm_start_commands_follow_q0s_dtype():
    u = demonstration_commands(_demos(), torch.zeros(1, 3, dtype=F32), 0.1)
    assert u.dtype == F32


def test_the_shortest_demonstration_and_horizon_accepted_are_two_steps():
    d, q0 = _demos(T=2), torch.zeros(1, 3, dtype=F64)
    assert demonstration_commands(d, q0, 0.1).shape == (1, 2, 2, 3)
    assert demonstration_commands(_demos(), q0, 0.1, horizon=2).shape == (1, 2, 2, 3)


@pytest.mark.parametrize(
    "states, got",
    [
        ([torch.zeros(1, 3, dtype=F64)], r"got \(1, 3\)"),  # one sample: no motion
        ([torch.zeros(4, 2, 3, dtype=F64)], r"got \(4, 2, 3\)"),  # not (T_m, D)
        ([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]], "got list"),  # not a tensor
    ],
    ids=["one-sample", "3-d", "nested-list"],
)
def test_a_malformed_demonstration_is_refused_by_index(states, got):
    with pytest.raises(ValueError, match=r"joint_states\[0\] must be a \(T_m >= 2, 3\) tensor .*" + got):
        demonstration_commands(states, torch.zeros(1, 3, dtype=F64), 0.1)


@pytest.mark.parametrize("horizon", [True, 3.0, 1])
def test_the_horizon_must_be_an_int_of_at_least_two(horizon):
    with pytest.raises(ValueError, match="horizon must be an int >= 2"):
        demonstration_commands(_demos(), torch.zeros(1, 3, dtype=F64), 0.1, horizon=horizon)


def test_a_diverged_problem_does_not_raise_for_the_batch():
    """Inside a batched solve a problem's states may turn NaN: residuals and Jacobians of the
    others stay finite and nothing raises (the kinematics and charts are called unchecked)."""
    q = _states()
    q[1, 2] = float("nan")
    parts = [PoseResidual(ARM, s, _means(s, q[:1])) for s in (CARTESIAN, POLAR)]
    for residual in (parts[1], SelectedResidual(parts, torch.tensor([0, 1, 1, 0])), StackedResidual(parts)):
        f, J = residual.jacobian(q)
        assert torch.isfinite(residual(q)[0]).all() and torch.isfinite(f[0]).all() and torch.isfinite(J[0]).all()
        assert not torch.isfinite(f[1]).all()


def test_a_panda_residual_follows_float32_references_with_a_float64_object_pose():
    from torchgeom import Panda, systems_3d
    from torchgeom.rotations import rot_z

    panda, system = Panda(), systems_3d()[1]
    q = (
        torch.tensor([0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.8], dtype=F64)
        + 0.1 * torch.randn(1, 3, 7, dtype=F64, generator=torch.Generator().manual_seed(0))
    ).float()
    position, rotation = panda.fk(q[0].double() + 0.05)
    residual = PoseResidual(
        panda,
        system,
        system.encode(position, rotation).float(),
        torch.tensor([0.05, 0.0, 0.0], dtype=F64),
        rot_z(torch.tensor(math.cos(0.3), dtype=F64), torch.tensor(math.sin(0.3), dtype=F64)),
    )
    f, J = residual.jacobian(q)
    assert residual(q).dtype == f.dtype == J.dtype == F32


# -- joint limits in the solver ---------------------------------------------------------------
@pytest.mark.parametrize("solver", ["riccati", "dense"])
def test_joint_limit_penalty_optimum_matches_least_squares(solver):
    """Residual-free problem, one joint starting below its lower limit and one above its upper:
    the cost is ``sum R u^2 + w sum violation^2`` (quadratic while the states violate, which
    they do at the optimum for a finite ``w``), so its minimiser is one least-squares solve and
    one Gauss-Newton step (no damping) reaches it."""
    import numpy as np

    from torchgeom import ilqr

    T, dt, R, w = 3, 0.1, 0.1, 10.0
    lower, upper = torch.tensor([-1.0, -1.0], dtype=F64), torch.tensor([1.0, 1.0], dtype=F64)
    q0 = torch.tensor([[-1.5, 1.5]], dtype=F64)  # 0.5 below lower, 0.5 above upper
    residual = lambda q: torch.zeros(*q.shape[:-1], 1, dtype=q.dtype)  # noqa: E731
    precision = torch.ones(T, 1, 1, dtype=F64)
    result = ilqr(
        residual,
        q0,
        T,
        dt,
        R,
        precision,
        joint_limits=(lower, upper),
        limit_weight=w,
        solver=solver,
        damping=None,
        max_iter=50,
    )
    # Per joint: violation v_t = 0.5 -/+ dt sum_{s < t} u_s (t = 1..T).
    S = dt * np.tril(np.ones((T, T)))
    A = np.vstack((np.sqrt(R) * np.eye(T), np.sqrt(w) * S))
    expected = []
    for sign in (1.0, -1.0):  # below lower: q must rise; above upper: q must fall
        b = np.concatenate((np.zeros(T), np.sqrt(w) * 0.5 * np.ones(T) * sign))
        expected.append(np.linalg.lstsq(A, b, rcond=None)[0])
    u = torch.tensor(np.stack(expected, -1), dtype=F64)[None]  # (1, T, 2)
    torch.testing.assert_close(result.u, u, rtol=0, atol=1e-8)
    q = q0[:, None] + dt * u.cumsum(1)
    assert (q[..., 0] < lower[0]).all() and (q[..., 1] > upper[1]).all()  # premise: still violating
    violation = (lower - q).clamp_min(0) + (q - upper).clamp_min(0)
    expected_cost = R * u.square().sum() + w * violation.square().sum()
    torch.testing.assert_close(result.cost, expected_cost[None], rtol=1e-10, atol=0)


# -- the line search on a cost given per step size ----------------------------------------------
def _search(costs: dict[float, float], *, cost0=1.0, pred=1.0, armijo=0.4, max_steps=30, candidates=4, B=1):
    """:func:`backtracking` along ``du = 1`` from ``u = 0``, where the true cost of step size ``a``
    is ``costs[a]`` (every problem alike); returns ``(alpha, cost, pending)``."""
    from torchgeom.control.line_search import backtracking

    def evaluate(u, index):
        a = u.mean(dim=(1, 2))
        return u.clone(), torch.tensor([costs[round(float(x), 12)] for x in a], dtype=F64)

    u = torch.zeros(B, 2, 1, dtype=F64)
    _, _, cost, alpha, pending = backtracking(
        evaluate,
        u,
        u.clone(),
        torch.ones_like(u),
        torch.full((B,), cost0, dtype=F64),
        torch.full((B,), pred, dtype=F64),
        torch.ones(B, dtype=torch.bool),
        factor=0.5,
        max_steps=max_steps,
        armijo=armijo,
        candidates=candidates,
    )
    return alpha.tolist(), cost.tolist(), pending.tolist()


def _costs(**by_exponent):
    """Costs of the step sizes 0.5^j: ``j3=0.2`` sets 0.5^3; the others raise the cost to 2."""
    return {0.5**j: by_exponent.get(f"j{j}", 2.0) for j in range(40)}


def test_line_search_tries_no_more_than_max_steps_sizes():
    """Only 0.5^3 decreases the cost, but ``max_steps = 2`` allows 1 and 0.5: nothing accepted."""
    assert _search(_costs(j3=0.0), max_steps=2) == ([1.0], [1.0], [True])
    assert _search(_costs(j3=0.0), max_steps=4) == ([0.125], [0.0], [False])


@pytest.mark.parametrize("B", [1, 2], ids=["one", "batch"])
def test_armijo_threshold_scales_with_the_step_size(B):
    """At 0.5 the cost 0.7 meets ``c0 - armijo a pred = 0.8``; a threshold that shrank the step's
    share (``armijo / a``: 0.2) would reject it. ``max_steps = 2``: 0.5 is the last size tried."""
    assert _search(_costs(j1=0.7), max_steps=2, B=B) == ([0.5] * B, [0.7] * B, [False] * B)
    assert _search(_costs(j1=0.7, j2=0.1), B=B) == ([0.5] * B, [0.7] * B, [False] * B)


def test_line_search_never_accepts_an_increase_below_the_armijo_margin():
    """0.5 raises the cost by 1e-4, far less than ``armijo a pred``; 0.25 lowers it."""
    assert _search(_costs(j1=1.0001, j2=0.5)) == ([0.25], [0.5], [False])


def test_a_step_that_keeps_the_cost_is_accepted_when_none_is_predicted():
    """``pred = 0``: the Armijo test is ``c(u + a du) <= c(u)``, equality included."""
    assert _search(_costs(j0=1.0), pred=0.0) == ([1.0], [1.0], [False])
    assert _search(_costs(j1=1.0), pred=0.0) == ([0.5], [1.0], [False])


def _small_problem():
    """A planar-arm reaching problem of two starts, 5 steps."""
    q = _states(B=2, T=5)
    residual = PoseResidual(ARM, POLAR, _means(POLAR, q))
    return residual, q[:, 0], torch.eye(POLAR.manifold.dim, dtype=F64).expand(5, -1, -1)


def test_timings_charge_every_phase_and_partition_the_call():
    """``timings`` gets the five documented keys, none negative, summing to no more than the
    call's own duration (the laps partition it); counted iterations are int64."""
    import time

    from torchgeom import ilqr

    residual, q0, precision = _small_problem()
    timings: dict[str, float] = {}
    begin = time.perf_counter()
    result = ilqr(residual, q0, 5, 0.1, 0.1, precision, max_iter=3, timings=timings)
    elapsed = time.perf_counter() - begin
    assert set(timings) == {"jacobian", "solve", "line_search", "gains", "other"}
    assert all(v >= 0 for v in timings.values()) and 0 < sum(timings.values()) <= elapsed
    assert result.iterations.dtype == torch.int64 and (result.iterations > 0).all()


@pytest.mark.parametrize("ls_factor", [0.0, 1.0])
def test_the_line_search_factor_must_lie_strictly_between_zero_and_one(ls_factor):
    from torchgeom import ilqr

    residual, q0, precision = _small_problem()
    with pytest.raises(ValueError, match="ls_factor"):
        ilqr(residual, q0, 5, 0.1, 0.1, precision, ls_factor=ls_factor)


def test_a_diagonal_control_weight_vector_is_the_diagonal_matrix():
    from torchgeom import ilqr

    residual, q0, precision = _small_problem()
    weight = torch.tensor([0.1, 0.3, 0.05], dtype=F64)
    a = ilqr(residual, q0, 5, 0.1, weight, precision, max_iter=5)
    b = ilqr(residual, q0, 5, 0.1, torch.diag(weight), precision, max_iter=5)
    torch.testing.assert_close(a.u, b.u, rtol=0, atol=1e-12)
    torch.testing.assert_close(a.cost, b.cost, rtol=1e-12, atol=0)


def test_a_failed_problem_gets_zero_gains_and_the_other_keeps_its_own():
    """Problem 1's residual is NaN wherever it is evaluated: it fails, its gains are zero (not
    NaN); problem 0 is solved and its gains are those of a solo solve."""
    from torchgeom import ilqr

    scale = torch.tensor([1.0, float("nan")], dtype=F64)[:, None, None]

    def residual(q):
        return (q - 0.3) * scale[: q.shape[0]]

    q0 = torch.zeros(2, 3, dtype=F64)
    precision = torch.eye(3, dtype=F64).expand(4, -1, -1)
    result = ilqr(residual, q0, 4, 0.1, 0.1, precision, max_iter=5)
    assert result.reason[1] != "converged" and result.reason[1] != "max_iter"
    assert (result.gains[1] == 0).all()
    solo = ilqr(lambda q: q - 0.3, q0[:1], 4, 0.1, 0.1, precision, max_iter=5)
    assert (solo.gains != 0).any()
    torch.testing.assert_close(result.gains[:1], solo.gains, rtol=1e-10, atol=1e-12)


def test_riccati_step_flags_only_the_problem_whose_step_overflows():
    """As for the dense step: the overflowing problem's step and gains are flagged (zero), the
    other problem keeps its solo step (the flags are per problem, not over the batch)."""
    B, T, D = 2, 3, 2
    H = torch.eye(D, dtype=F64).expand(B, T, D, D).clone()
    g = torch.ones(B, T, D, dtype=F64)
    g[1] = 1e308  # finite, but the value function's sums overflow
    R = torch.eye(D, dtype=F64)
    du, gains, ok = riccati_step(H, g, R, torch.zeros(B, T, D, dtype=F64), 0.1)
    assert ok.tolist() == [True, False]
    assert torch.isfinite(du).all() and (du[1] == 0).all() and (du[0] != 0).all()
    alone, _, ok0 = riccati_step(H[:1], g[:1], R, torch.zeros(1, T, D, dtype=F64), 0.1)
    assert bool(ok0) and torch.equal(du[:1], alone)
