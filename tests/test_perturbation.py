"""Perturbations during the approach and the sweep that measures them: the object moved at the
drawn step by the drawn amount, and knocks measured from where it was moved to; the push's force on the hand, each physics step of 0.2 s from
the drawn step (a zero push is no push, bit for bit); plans made from the pose source's first
sample; the sweep resumed without new trials; the command line refused by option."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import torch
from test_feedback_sim import DT, HOME, Replay, _plan, _same

from experiments import perturbation as pert
from torchgeom.control.closed_loop import upright_yaw
from torchgeom.sim import ObjectMove, Push, World, run_trial
from torchgeom.sim.world import TIME_STEP
from torchgeom.trials import TrialConditions, TrialSetups, estimates

pytestmark = pytest.mark.pybullet

T = 40  # closes after step 39: the window is steps 8 .. 31


def test_the_draws_are_seeded_within_their_window_and_ranges():
    move = ObjectMove(0.02, math.radians(15))
    substeps = [12] * T
    draws = [move.draw(seed, T - 1, substeps, TIME_STEP) for seed in range(200)]
    steps = np.array([d.step for d in draws])
    assert steps.min() == 8 and steps.max() == 31  # ceil(0.2 * 39) .. floor(0.8 * 39), both reached
    assert all(d.begin == 12 * d.step for d in draws)
    radii = np.array([np.linalg.norm(d.offset) for d in draws])
    assert radii.max() <= 0.02 and radii.max() > 0.019 and max(abs(d.turn) for d in draws) <= math.radians(15)
    again = move.draw(7, T - 1, substeps, TIME_STEP)
    assert (again.step, again.turn) == (draws[7].step, draws[7].turn) and np.array_equal(again.offset, draws[7].offset)
    assert len({d.step for d in draws[:10]}) > 3  # the seed decides
    push = Push(30.0).draw(7, T - 1, substeps, TIME_STEP)
    assert push.step == draws[7].step  # the time comes first: the same for every kind
    assert push.length == 48 and np.isclose(np.linalg.norm(push.force), 30.0) and push.force[2] == 0.0
    for bad, message in (
        (lambda: ObjectMove(0.02, 0.1, window=(0.5, 0.2)), r"ObjectMove.window\[1\] must lie in \[0.5, 1.0\]"),
        (lambda: Push(-1.0), r"Push.force must be"),
        (lambda: Push(10.0, window=(0.2,)), r"Push.window must be \(low, high\)"),
    ):
        with pytest.raises(ValueError, match=message):
            bad()


def test_the_object_moves_at_the_drawn_step_by_the_drawn_amount():
    plan = _plan(T)
    base = run_trial("chips_can", plan, DT, q_start=HOME, seed=3)
    moved = run_trial("chips_can", plan, DT, q_start=HOME, seed=3, disturbance=ObjectMove(0.02, math.radians(15)))
    drawn = ObjectMove(0.02, math.radians(15)).draw(3, T - 1, [12] * T, TIME_STEP)
    told = moved.details["disturbance"]
    assert told["step"] == drawn.step and np.allclose(told["offset_m"], drawn.offset)
    a, b = base.details["object_trajectory"], moved.details["object_trajectory"]  # after settling, then each step
    k = drawn.step
    assert np.array_equal(a[: k + 1], b[: k + 1])  # untouched until the drawn step starts
    np.testing.assert_allclose(b[k + 1, :3] - a[k + 1, :3], drawn.offset, rtol=0, atol=2e-4)
    assert abs(upright_yaw(b[k + 1, 3:]) - upright_yaw(a[k + 1, 3:]) - drawn.turn) < 1e-3
    np.testing.assert_allclose(b[-1, :3] - a[-1, :3], drawn.offset, rtol=0, atol=1e-3)  # and it stays there
    # The move is not a knock: the hand never touches the can, so the trial misses as it does unmoved.
    assert base.reason == "missed" and moved.reason == "missed"
    assert moved.details["displacement"] < 1e-3 < float(np.linalg.norm(drawn.offset))


def test_the_push_acts_on_the_hand_for_its_duration_and_a_zero_push_is_no_push(monkeypatch):
    plan = _plan(T)
    calls = []
    apply = World.apply_force

    def spy(self, body, link, force, position):
        calls.append((len(replay.joints) - 1, np.array(force), np.array(position), link))
        apply(self, body, link, force, position)

    monkeypatch.setattr(World, "apply_force", spy)
    free = Replay(plan)
    base = run_trial("chips_can", plan, DT, q_start=HOME, seed=5, controller=free)
    assert calls == []
    replay = Replay(plan)
    zero = run_trial("chips_can", plan, DT, q_start=HOME, seed=5, controller=replay, disturbance=Push(0.0))
    assert len(calls) == round(0.2 / TIME_STEP)  # applied, with zero force, at every physics step
    zero.details.pop("disturbance")
    _same(zero, base)
    assert np.array_equal(np.stack(replay.joints), np.stack(free.joints))

    calls.clear()
    replay = Replay(plan)
    pushed = run_trial("chips_can", plan, DT, q_start=HOME, seed=5, controller=replay, disturbance=Push(200.0))
    drawn = Push(200.0).draw(5, T - 1, [12] * T, TIME_STEP)
    assert pushed.details["disturbance"]["step"] == drawn.step
    assert len(calls) == 48  # 0.2 s of physics steps, over plan steps step .. step + 3 (12 each)
    assert sorted({c[0] for c in calls}) == list(range(drawn.step, drawn.step + 4))
    for _, force, _, link in calls:
        assert np.array_equal(force, drawn.force) and link == 8  # the hand link, at its origin
    q0, q1 = np.stack(free.joints), np.stack(replay.joints)
    assert np.array_equal(q0[: drawn.step + 1], q1[: drawn.step + 1])  # measured before the push: the same
    assert np.abs(q1 - q0).max() > 0.02  # the hand deviates


def test_every_controller_plans_from_the_sources_first_sample():
    conditions = TrialConditions.of("perception", (0.005, math.radians(3)), (0.0, 0.0))
    setups = TrialSetups(
        np.arange(3),
        np.zeros((3, 7)),
        np.array([[0.5, 0.1, 0.0], [0.5, -0.1, 0.0], [0.6, 0.0, 0.0]]),
        np.array([0.0, 0.3, -0.2]),
        np.array([11, 12, 13]),
    )
    position, yaw = estimates(conditions, setups)
    for j in range(3):
        truth = torch.as_tensor(setups.object_positions[j : j + 1]), torch.as_tensor(setups.object_yaws[j : j + 1])
        first = conditions.source(int(setups.seeds[j]))(0.0, *truth)  # what the MPC's first re-solve sees
        assert torch.equal(first.position[0], position[j]) and torch.equal(first.yaw[0], yaw[j])
    assert 0 < float((position - torch.as_tensor(setups.object_positions)).abs().max()) < 0.03
    assert TrialConditions.of("object", (0.0, 0.0), (0.002, 0.01)).disturbance is None  # size 0: unperturbed
    with pytest.raises(ValueError, match=r"a push size holds 1 number"):
        TrialConditions.of("push", (10.0, 2.0), (0.0, 0.0))


@pytest.mark.slow
def test_the_sweep_writes_its_results_and_resumes_without_new_trials(tmp_path, chips_can_demos, monkeypatch, capsys):
    shutil.copytree(chips_can_demos, tmp_path / "demos" / "seed0" / "chips_can")
    argv = ["--objects", "chips_can", "--seeds", "0", "--trials", "1", "--sizes", "0.02:15", "--methods", "selected"]
    argv += ["--controllers", "open,mpc", "--period", "10", "--out", str(tmp_path)]
    summary = pert.main(argv)
    cells = summary["chips_can"]
    assert set(cells) == {"selected/open", "selected/mpc"}
    assert all(c["0.02:15"]["trials"] == 1 for c in cells.values())
    records = (tmp_path / "trials.jsonl").read_text().splitlines()
    assert len(records) == 2 and '"disturbance": {"kind": "object"' in records[0]
    assert (tmp_path / "chips_can-object.png").stat().st_size > 0
    assert "| selected/mpc |" in (tmp_path / "perturbation-object.md").read_text()

    def no_sweep(*args, **kwargs):
        raise AssertionError("a resumed sweep with nothing to do ran trials")

    monkeypatch.setattr(pert, "run_sweep", no_sweep)
    assert pert.main(argv + ["--no-figures"]) == summary
    assert (tmp_path / "trials.jsonl").read_text().splitlines() == records


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--sizes", "0.02:15:3"], r"--sizes: '0.02:15:3' is not M:DEG"),
        (["--sizes", "two"], r"--sizes: 'two' is not M:DEG"),
        (["--sizes", "0.02"], r"--sizes: '0.02' is not M:DEG"),
        (["--sizes", "0,-0.01:5"], r"--sizes: '-0.01:5' is not M:DEG \(numbers >= 0\)"),
        (["--perturbation", "push", "--sizes", "10:5"], r"--sizes: '10:5' is not N"),
        (["--perturbation", "perception", "--pose-noise", "2:1"], r"--pose-noise: not with --perturbation perception"),
        (["--pose-noise", "2"], r"--pose-noise: '2' is not MM:DEG"),
        (["--controllers", "pid"], r"--controllers: unknown \['pid'\]"),
        (["--methods", "M4"], r"--methods: unknown \['M4'\]"),
        (["--trials", "0"], r"--trials and --workers must be >= 1"),
    ],
)
def test_the_command_line_refuses_by_option(argv, message):
    with pytest.raises(SystemExit, match=message):
        pert.parse(pert.arguments().parse_args(["--objects", "chips_can", *argv]))


def test_an_unknown_perturbation_is_refused_by_its_option(capsys):
    with pytest.raises(SystemExit):
        pert.arguments().parse_args(["--perturbation", "wind"])
    assert "argument --perturbation: invalid choice: 'wind'" in capsys.readouterr().err
