"""The simulator's closed-loop hook: a controller that hands back the plan's own targets gives the
open-loop trial bit for bit; it is called once per plan step with the measured joints and the
object's true (perturbed) pose; a target that is not 7 finite numbers is refused; a feedback
policy runs through :class:`~torchgeom.control.TrialController`."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchgeom.control import FeedbackPolicy, TrialController
from torchgeom.sim import Perturbation, load_object, run_trial

pytestmark = pytest.mark.pybullet

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
DT = 0.05
T = 12


def _plan(steps: int = T) -> np.ndarray:
    """A short motion of ``steps`` steps that never reaches the can (the trial ends ``missed``)."""
    s = np.linspace(0, 1, steps)[:, None]
    return HOME + s * np.array([0.2, 0.1, 0.0, 0.1, 0.0, -0.1, 0.0])


class Replay:
    """A controller that returns the plan's targets and records what it was given."""

    def __init__(self, plan: np.ndarray):
        self.plan, self.calls = plan, []

    def __call__(self, step, q, position, quaternion):
        self.calls.append((step, np.array(q), np.array(position), np.array(quaternion)))
        return self.plan[step].copy()

    @property
    def joints(self) -> list[np.ndarray]:
        """The measured arm joints it was given, step by step."""
        return [q for _, q, _, _ in self.calls]


def _same(a, b) -> None:
    assert a.success == b.success and a.reason == b.reason
    assert a.details.keys() == b.details.keys()
    for k, v in a.details.items():
        assert np.array_equal(np.asarray(v), np.asarray(b.details[k])), k


def test_a_controller_returning_the_plan_is_the_open_loop_trial_bit_for_bit():
    spec = load_object("chips_can")
    plan = _plan()
    noise = Perturbation(0.02, math.radians(15))
    open_loop = run_trial(spec, plan, DT, q_start=HOME, seed=4, perturbation=noise)
    controller = Replay(plan)
    closed = run_trial(spec, plan, DT, q_start=HOME, seed=4, perturbation=noise, controller=controller)
    _same(closed, open_loop)
    assert [c[0] for c in controller.calls] == list(range(T))
    # The measured joints: the start, then near each previous target (position control's lag).
    assert np.abs(controller.calls[0][1] - HOME).max() < 1e-3
    assert max(np.abs(c[1] - plan[c[0] - 1]).max() for c in controller.calls[1:]) < 0.05
    # The object's true pose, the perturbed one, settled on the table.
    moved, yaw = noise.perturb(spec.position, spec.yaw, np.random.default_rng(4))
    assert np.abs(controller.calls[0][2][:2] - moved[:2]).max() < 2e-3
    quaternion = controller.calls[0][3]
    assert abs(2 * math.atan2(quaternion[3], quaternion[0]) - yaw) < 1e-2


@pytest.mark.parametrize("bad", [np.full(7, np.nan), np.zeros(6)])
def test_a_target_that_is_not_seven_finite_numbers_is_refused(bad):
    with pytest.raises(ValueError, match="controller must return 7 finite joint targets at step 0"):
        run_trial("chips_can", _plan(), DT, q_start=HOME, controller=lambda *args: bad)


def test_a_feedback_policy_runs_in_the_simulator():
    plan = torch.as_tensor(_plan())
    start = torch.as_tensor(HOME)[None]
    commands = torch.diff(torch.cat((start, plan))[None], dim=1) / DT
    gains = -5.0 * torch.eye(7, dtype=torch.float64).expand(1, T, 7, 7)
    policy = FeedbackPolicy(start, plan[None], commands, gains, DT)
    verdict = run_trial("chips_can", _plan(), DT, q_start=HOME, controller=TrialController(policy))
    assert verdict.reason == "missed"
    with pytest.raises(TypeError, match="policy must be a FeedbackPolicy or a RecedingHorizon"):
        TrialController(plan)
    two = FeedbackPolicy(
        start.expand(2, 7), plan[None].expand(2, T, 7), commands.expand(2, T, 7), gains.expand(2, T, 7, 7), DT
    )
    with pytest.raises(ValueError, match="policy must control one problem"):
        TrialController(two)
