"""Feedback about a plan from its Riccati gains: ``K_t`` multiplies the measured minus the planned
state (on a linear-quadratic problem the feedback rollout from a moved start is the optimal plan
from it), a push is corrected where the cost cares and left alone where it does not, and a push
on a planar arm ends far nearer the goal than open loop."""

from __future__ import annotations

import pytest
import torch

from torchgeom import PlanarArm
from torchgeom.control import FeedbackPolicy, ilqr, rollout

DT = 0.05


class JointTracking:
    """``f_t(q) = q_t[:2] - ref_t``: the first two joints track a reference, the third is free."""

    def __init__(self, ref: torch.Tensor):
        self.ref = ref  # (T, 2)

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        return q[..., :2] - self.ref

    def jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        J = torch.zeros(*q.shape[:-1], 2, q.shape[-1], dtype=q.dtype)
        J[..., 0, 0] = J[..., 1, 1] = 1.0
        return self(q), J

    def take(self, index: torch.Tensor) -> JointTracking:
        return self


def _linear_problem(T: int = 40):
    s = torch.linspace(0, 1, T, dtype=torch.float64)
    ref = torch.stack((0.5 * s, -0.3 * s**2), -1)
    precision = torch.eye(2, dtype=torch.float64).expand(T, 2, 2) * 100.0
    return JointTracking(ref), precision


def _closed_loop(policy: FeedbackPolicy, q0: torch.Tensor, push: dict[int, torch.Tensor] | None = None, feedback=True):
    """States ``q_1 .. q_T`` of the single integrator under the policy (``feedback=False``: the plan's
    commands open loop), ``push[t]`` added to the state before step ``t``'s command."""
    q, out = q0.clone(), []
    for t in range(policy.horizon):
        if push and t in push:
            q = q + push[t]
        u = policy.command(t, q) if feedback else policy.commands[:, t]
        q = q + DT * u
        out.append(q)
    return torch.stack(out, 1)


def test_the_gains_multiply_the_measured_minus_the_planned_state():
    residual, precision = _linear_problem()
    q0 = torch.tensor([[0.1, 0.2, -0.1]], dtype=torch.float64)
    nominal = ilqr(residual, q0, 40, DT, 0.1, precision, tol=1e-14)
    policy = FeedbackPolicy(q0, nominal.q, nominal.u, nominal.gains, DT)
    moved = q0 + torch.tensor([[0.05, -0.04, 0.0]], dtype=torch.float64)
    optimal = ilqr(residual, moved, 40, DT, 0.1, precision, tol=1e-14)
    # Linear-quadratic: the feedback law is exact, so its rollout from the moved start is that start's plan.
    closed = _closed_loop(policy, moved)
    torch.testing.assert_close(closed, optimal.q, rtol=0, atol=1e-9)
    assert (closed - nominal.q).abs().max() > 1e-2  # premise: the moved start changes the plan


def test_a_push_is_corrected_where_the_cost_cares_and_left_where_it_does_not():
    residual, precision = _linear_problem()
    q0 = torch.tensor([[0.1, 0.2, -0.1]], dtype=torch.float64)
    nominal = ilqr(residual, q0, 40, DT, 0.1, precision, tol=1e-14)
    policy = FeedbackPolicy(q0, nominal.q, nominal.u, nominal.gains, DT)
    push = {20: torch.tensor([[0.1, -0.1, 0.1]], dtype=torch.float64)}
    final = {fb: _closed_loop(policy, q0, push, fb)[0, -1] - nominal.q[0, -1] for fb in (True, False)}
    torch.testing.assert_close(final[False], push[20][0], rtol=0, atol=1e-12)  # open loop keeps the push
    assert final[True][:2].abs().max() < 0.1 * push[20][0, :2].abs().min()  # tracked joints: corrected
    assert abs(float(final[True][2]) - 0.1) < 1e-12  # the free joint: no intervention
    assert float(nominal.gains[..., 2, :].abs().max()) == 0.0 and float(nominal.gains[..., :, 2].abs().max()) == 0.0


class ReachGoal:
    """The planar arm's hand position reaching ``goal`` over the last steps (autograd Jacobian)."""

    def __init__(self, arm: PlanarArm, goal: torch.Tensor):
        self.arm, self.goal = arm, goal

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        return self.arm.fk(q, check=False)[0] - self.goal


def test_feedback_brings_a_pushed_planar_arm_nearer_its_goal_than_open_loop():
    arm = PlanarArm([0.4, 0.3, 0.2])
    goal = torch.tensor([0.3, 0.5], dtype=torch.float64)
    T = 50
    weights = torch.zeros(T, dtype=torch.float64)
    weights[-15:] = 1e3
    precision = weights[:, None, None] * torch.eye(2, dtype=torch.float64)
    q0 = torch.tensor([[0.2, 0.5, 0.3]], dtype=torch.float64)
    nominal = ilqr(ReachGoal(arm, goal), q0, T, DT, 0.1, precision)
    assert nominal.converged.all()
    policy = FeedbackPolicy(q0, nominal.q, nominal.u, nominal.gains, DT)
    push = {30: torch.tensor([[0.15, -0.2, 0.1]], dtype=torch.float64)}  # a known push at step 30
    miss = {}
    for fb in (True, False):
        q = _closed_loop(policy, q0, push, fb)
        miss[fb] = float((arm.fk(q[0, -1])[0] - goal).norm())
    planned = float((arm.fk(nominal.q[0, -1])[0] - goal).norm())
    assert miss[False] > 0.05  # premise: the push moves the open-loop hand by centimetres
    assert miss[True] < 0.2 * miss[False] and miss[True] < planned + 0.01


def test_the_policy_refuses_malformed_plans_and_states():
    q0 = torch.zeros(2, 3, dtype=torch.float64)
    states = torch.zeros(2, 5, 3, dtype=torch.float64)
    gains = torch.zeros(2, 5, 3, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"gains must have shape \(2, 5, 3, 3\)"):
        FeedbackPolicy(q0, states, states, gains[:, :4], DT)
    with pytest.raises(ValueError, match="commands must be finite"):
        FeedbackPolicy(q0, states, torch.full_like(states, float("nan")), gains, DT)
    policy = FeedbackPolicy(q0, states, states, gains, DT)
    with pytest.raises(ValueError, match=r"q must have shape \(B, D\) = \(2, 3\)"):
        policy.command(0, torch.zeros(3))
    with pytest.raises(ValueError, match=r"step must be an int in \[0, T - 1 = 4\]"):
        policy.command(5, q0)
    with pytest.raises(ValueError, match="plan has no gains"):
        FeedbackPolicy.from_plan(type("P", (), {"gains": None})())


def test_the_target_is_the_single_integrators_next_state():
    q0 = torch.tensor([[0.1, 0.2]], dtype=torch.float64)
    u = torch.tensor([[[1.0, -1.0], [0.5, 0.5]]], dtype=torch.float64)
    K = -torch.eye(2, dtype=torch.float64).expand(1, 2, 2, 2) * 4.0
    policy = FeedbackPolicy(q0, rollout(q0, u, DT), u, K, DT)
    q = torch.tensor([[0.3, 0.2]], dtype=torch.float64)  # 0.2 ahead of the plan on joint 0
    expected = q + DT * (u[:, 0] - 4.0 * (q - q0))
    torch.testing.assert_close(policy.target(0, q), expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(policy.planned_state(1), rollout(q0, u, DT)[:, 0], rtol=0, atol=0)


def test_a_trial_controller_is_made_by_name():
    from torchgeom.control import CONTROLLERS, trial_controller

    assert CONTROLLERS == ("open", "feedback", "mpc")
    assert trial_controller("open", plan=None) is None  # open loop: run_trial's default
    with pytest.raises(ValueError, match=r"kind must be one of \['open', 'feedback', 'mpc'\], got 'pid'"):
        trial_controller("pid", plan=None)
    with pytest.raises(ValueError, match="an 'mpc' controller needs skill, robot and options"):
        trial_controller("mpc", plan=None)
