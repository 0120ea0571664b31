"""Receding-horizon replanning of the chips can's plans (Panda kinematics, the single integrator
as the plant): with no perturbation and exact observations it keeps the open-loop plan to 1e-6
rad; a perturbation of one trial of the batch (its joints pushed, its object moved) changes that
trial's plan only; a stale or non-finite pose estimate is refused; the tail residual is the
full one's tail."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from torchgeom import Panda
from torchgeom.control import PoseEstimate, PoseSource, RecedingHorizon, TailResidual, TrialController
from torchgeom.imitation import MultiModeSkill, SkillOptions, TrialOptions, plan
from torchgeom.recordings import load_recordings
from torchgeom.sim import load_object
from torchgeom.trials.setups import draw_setups


@pytest.fixture(scope="module")
def can(chips_can_demos):
    """The can's skill and the open-loop plans of four trials (starts no demonstration used)."""
    spec = load_object("chips_can")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the selection's stability report: beside the point
        skill = MultiModeSkill.fit(load_recordings(chips_can_demos, "chips_can"), SkillOptions(), spec.skill_frame())
    limits = tuple(x.numpy() for x in Panda().joint_limits)
    setups = draw_setups(spec.name, skill.starts, spec.position, spec.yaw, 7, [0, 1, 2, 3], TrialOptions(), limits)
    plans = plan(skill, Panda(), setups.starts, setups.object_positions, object_yaw=setups.object_yaws)
    assert all(s == "converged" for s in plans.status)
    return skill, plans, setups


def _run(skill, plans, setups, *, push=None, moved=None, period=2):
    """Execute ``plans`` on the single integrator under a receding horizon; ``push``: ``(step, row,
    dq)`` added to that trial's state; ``moved``: ``(row, offset (3,))`` of its observed object
    from step 10 on. Returns the executed states ``(B, T, D)`` and the controller."""
    mpc = RecedingHorizon(skill, Panda(), plans, period=period)
    q, out = plans.start.clone(), []
    for t in range(skill.n_steps):
        if push is not None and t == push[0]:
            q[push[1]] += push[2]
        position = torch.as_tensor(setups.object_positions).clone()
        if moved is not None and t >= 10:
            position[moved[0]] += torch.as_tensor(moved[1])
        estimate = PoseEstimate(position, torch.as_tensor(setups.object_yaws), t * plans.dt)
        q = mpc.target(t, q, estimate)
        out.append(q)
    return torch.stack(out, 1), mpc


def test_without_perturbation_the_receding_horizon_keeps_the_open_loop_plan(can):
    skill, plans, setups = can
    executed, mpc = _run(skill, plans, setups)
    assert mpc.solves == list(range(0, skill.n_steps, 2))  # 10 Hz at dt = 0.05 s
    assert float((executed - plans.states).abs().max()) < 1e-6


def test_a_perturbation_of_one_trial_changes_only_its_plan(can):
    skill, plans, setups = can
    # Premise: trial 2 is solved in one batch with an unperturbed trial (they share a mode).
    assert plans.mode[2] == plans.mode[1] and plans.mode[0] != plans.mode[2]
    base, _ = _run(skill, plans, setups)
    others = [0, 1, 3]
    for kwargs in (
        {"push": (20, 2, torch.tensor([0.05, -0.05, 0.05, 0.0, 0.05, 0.0, 0.0], dtype=torch.float64))},
        {"moved": (2, [0.02, -0.01, 0.0])},
    ):
        executed, mpc = _run(skill, plans, setups, **kwargs)
        assert float((executed[2] - base[2]).abs().max()) > 1e-2, kwargs  # the perturbed trial replans
        torch.testing.assert_close(executed[others], base[others], rtol=0, atol=1e-12, msg=str(kwargs))


def test_the_moved_object_moves_the_plan_with_it(can):
    skill, plans, setups = can
    offset = torch.tensor([0.02, -0.01, 0.0], dtype=torch.float64)
    executed, _ = _run(skill, plans, setups, moved=(1, offset))
    hand = Panda().fk(executed[1, -1])[0]
    planned_hand = Panda().fk(plans.states[1, -1])[0]
    # The grasp is made in the object frame: the final hand follows the object by about its offset.
    assert float((hand - planned_hand - offset).norm()) < 0.3 * float(offset.norm())


def test_stale_future_or_non_finite_estimates_are_refused(can):
    skill, plans, setups = can
    mpc = RecedingHorizon(skill, Panda(), plans, period=2)
    position = torch.as_tensor(setups.object_positions)
    yaw = torch.as_tensor(setups.object_yaws)
    q = plans.states[:, 9]
    with pytest.raises(ValueError, match=r"pose estimate: stale, measured at 0\.3 s, 0\.2 s before now \(0\.5 s\)"):
        mpc.target(10, q, PoseEstimate(position, yaw, 0.3))  # max_age: one period, 0.1 s
    with pytest.raises(ValueError, match=r"after now"):
        mpc.target(10, q, PoseEstimate(position, yaw, 0.6))
    bad = position.clone()
    bad[2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"position is not finite for problem\(s\) \[2\]"):
        mpc.target(10, q, PoseEstimate(bad, yaw, 0.5))
    with pytest.raises(ValueError, match=r"yaw is not finite for problem\(s\) \[0\]"):
        mpc.target(10, q, PoseEstimate(position, torch.tensor([np.inf, 0.0, 0.0, 0.0]), 0.5))
    assert mpc.solves == []  # nothing was planned from them
    mpc.target(10, q, PoseEstimate(position, yaw, 0.45))  # fresh enough
    assert mpc.solves == [10]


def test_the_tail_residual_is_the_full_residuals_tail(can):
    skill, plans, _ = can
    residual, _ = skill.modes[0].residual(Panda(), "selected", plans.object_position, plans.object_rotation)
    tail = TailResidual(residual, 30)
    f, J = residual.jacobian(plans.states)
    f_tail, J_tail = tail.jacobian(plans.states[:, 30:])
    torch.testing.assert_close(f_tail, f[:, 30:], rtol=0, atol=1e-12)
    torch.testing.assert_close(J_tail, J[:, 30:], rtol=0, atol=1e-12)
    torch.testing.assert_close(tail(plans.states[:, 30:]), f[:, 30:], rtol=0, atol=1e-12)
    assert tail.take(torch.tensor([2])).problem_counts() == residual.take(torch.tensor([2])).problem_counts()


def test_the_trial_controller_observes_through_its_source_and_refuses_a_fallen_object(can):
    skill, plans, setups = can
    one = plans.select([0])
    position, tilted = setups.object_positions[0], [math.cos(0.1), math.sin(0.1), 0.0, 0.0]  # tipped by 0.2 rad
    source = PoseSource(0.0, 0.0, rate=10.0)
    controller = TrialController(RecedingHorizon(skill, Panda(), one, period=2), source)
    with pytest.raises(ValueError, match=r"yaw is not finite for problem\(s\) \[0\]"):
        controller(0, one.start[0].numpy(), position, tilted)
    # A sphere's heading is the plan's: only its position is observed, and it is planned from.
    fresh = PoseSource(0.0, 0.0, rate=10.0)  # the first source holds its refused sample until 0.1 s
    sphere = TrialController(RecedingHorizon(skill, Panda(), one, period=2), fresh, yaw=float(one.object_yaw[0]))
    target = sphere(0, one.start[0].numpy(), position, tilted)
    assert np.abs(target - one.states[0, 0].numpy()).max() < 1e-6 and sphere.policy.solves == [0]
