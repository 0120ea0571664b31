"""Defects of issue 23 (part 3), each pinned by a test that failed before its fix: errors inside
a residual, the damping after a failed line search, the pre-grasp frame's lead time, the
regularisation-flip search of float32 skills, and the error for demonstrations without spread."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import torch
from test_skill import _ring  # approaches from all around a vertical axis (the selection flips near 0.2)

from torchgeom import ilqr, systems_2d, systems_3d
from torchgeom.rotations import approach_frame
from torchgeom.sim import execute, run_trial
from torchgeom.sim.world import World
from torchgeom.skill import Skill

F64 = torch.float64
M, T = 6, 40


# -- ilqr: an error inside the residual is not a batch-size error --------------------------
@pytest.mark.parametrize(
    "error", [RuntimeError("boom inside the residual"), torch.OutOfMemoryError("out of memory inside")]
)
def test_an_error_inside_the_first_residual_call_propagates_unchanged(error):
    def broken(q):
        raise error

    with pytest.raises(type(error)) as raised:
        ilqr(broken, torch.zeros(2, 3, dtype=F64), 5, 0.1, 0.1, torch.eye(2, dtype=F64).expand(5, 2, 2))
    assert raised.value is error


# -- Levenberg-Marquardt: a failed line search raises that problem's damping ----------------
class _Reach2Link:
    """Reach residual of a 2-link arm; ``scale`` < 1 shrinks its Jacobian, so that the
    Gauss-Newton step overshoots ``1 / scale``-fold and a one-step line search fails."""

    def __init__(self, targets, scales):
        self.targets, self.scales = targets, scales

    def __call__(self, q):
        return torch.stack((q[..., 0].cos() + q[..., 1].cos(), q[..., 0].sin() + q[..., 1].sin()), -1) - self.targets

    def jacobian(self, q):
        s, c = q.sin(), q.cos()
        J = torch.stack((torch.stack((-s[..., 0], -s[..., 1]), -1), torch.stack((c[..., 0], c[..., 1]), -1)), -2)
        return self(q), J * self.scales[:, None, None, None]

    def take(self, index):
        return _Reach2Link(self.targets[index], self.scales[index])


def _reach(targets, scales):
    q0 = torch.tensor([[0.3, 0.9]], dtype=F64).expand(len(scales), 2)
    precision = torch.zeros(10, 2, 2, dtype=F64)
    precision[-1] = 1e2 * torch.eye(2, dtype=F64)
    residual = _Reach2Link(targets[:, None], torch.tensor(scales, dtype=F64))
    return ilqr(residual, q0, 10, 0.1, 1e-3, precision, damping=1e-3, ls_max_steps=1, max_iter=60)


def test_a_failed_line_search_raises_the_damping_of_its_problem_only():
    targets = torch.tensor([[0.5, 1.6], [0.5, 1.6]], dtype=F64)
    both = _reach(targets, [1 / 20, 1.0])  # problem 0's steps overshoot 20-fold, problem 1's do not
    failing, plain = _reach(targets[:1], [1 / 20]), _reach(targets[1:], [1.0])
    history = both.cost_history[:, 0]
    # Problem 0 retries from the same commands (its cost repeats) with a raised damping, and the
    # damped (shorter) steps then descend far below the cost where the first search failed.
    assert bool((history[1:] == history[:-1]).any())
    assert float(both.cost[0]) < 0.1 * float(history[1])
    # Per problem: the other problem's solve is that of its own batch, and so is the failing one's.
    assert torch.equal(both.u[1], plain.u[0]) and torch.equal(both.u[0], failing.u[0])


# -- the simulator: the pre-grasp frame's lead time is kept to the physics step ---------------
def test_the_pre_grasp_frame_is_taken_its_lead_time_before_closing_at_any_dt(monkeypatch):
    """At dt = 0.2 s the lead of 1.5 s is 7.5 plan steps: rounded to plan steps it was 1.6 s."""
    steps = [0]
    world_step = World.step

    def counting(self, n=1):
        world_step(self, n)
        steps[0] += n

    at = {}
    monkeypatch.setattr(World, "step", counting)
    monkeypatch.setattr(execute._Recorder, "frame", lambda self, label: at.setdefault(label, steps[0]))
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    run_trial("baseball", np.tile(home, (12, 1)), 0.2, q_start=home, close_step=10)
    closed = at["grasp"] - round(execute.CLOSE_TIME * 240)  # the physics step of the closing
    assert (closed - at["pre-grasp"]) / 240 == pytest.approx(execute.PREGRASP_LEAD, abs=0.5 / 240)


# -- Skill.stability: the flip search in float64 whatever the skill's dtype -------------------
def test_stability_of_a_float32_skill_is_searched_in_float64():
    skill32 = Skill.fit(*_ring(torch.Generator().manual_seed(0)), systems_3d(), 3).to(dtype=torch.float32)
    exact = copy.deepcopy(skill32).to(dtype=F64)  # the same numbers, exactly, in float64
    flips, expected = skill32.stability().flip_factor, exact.stability().flip_factor
    assert bool(torch.isfinite(expected).all())
    # In float32 the regularisation's difference from the covariances (data = cov - P) is lost
    # where P dominates: its flips were 25% off.
    torch.testing.assert_close(flips, expected, rtol=1e-12, atol=0)


# -- Skill.fit: demonstrations without spread -------------------------------------------------
def _still(M=3, T=10):
    """Demonstrations that all stand still at one pose."""
    position = torch.tensor([0.3, 0.0, 0.1], dtype=F64).expand(M, T, 3)
    return position, approach_frame(torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand(M, T, 3))


def test_identical_demonstrations_without_a_floor_name_the_system_phase_and_the_way_out():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "all demonstrations are identical"
        with pytest.raises(ValueError) as raised:
            Skill.fit(*_still(), systems_3d(), 2, floor=None)
    message = str(raised.value)
    assert "no spread" in message and "cartesian" in message.lower() and "phase" in message
    assert "floor=(length, angle)" in message and "reg > 0" in message and "Cholesky" not in message


def test_demonstrations_at_the_origin_say_so_without_blaming_a_floor_not_passed():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "all demonstrations are identical"
        with pytest.raises(ValueError) as raised:
            Skill.fit(torch.zeros(2, 10, 2, dtype=F64), torch.zeros(2, 10, dtype=F64), systems_2d(), 2)
    message = str(raised.value)
    assert not message.startswith("floor") and "no spread" in message and "object's origin" in message
    assert "floor=None" in message
