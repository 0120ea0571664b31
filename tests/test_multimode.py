"""The pipeline's multi-mode skill: the can's two bands found, one skill per mode on one time
base, each problem keeping its cheapest mode's plan, modes switched off the plain fit, every
field declared and round-tripped bit for bit, the table's note."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import assert_same_tree

from experiments import panda
from torchgeom import ILQRResult, Panda
from torchgeom.alignment import align_at_close
from torchgeom.imitation import MultiModeSkill, SkillOptions, SolverOptions, plan, planning
from torchgeom.imitation.options import CloseAnchor
from torchgeom.sim import load_object


def fake_result(costs, reasons, fill):
    B = len(costs)
    return ILQRResult(
        u=torch.zeros(B, 4, 7),
        q=torch.full((B, 4, 7), float(fill)),
        cost=torch.tensor(costs, dtype=torch.float64),
        cost_history=torch.zeros(1, B),
        iterations=torch.full((B,), fill),
        converged=torch.ones(B, dtype=torch.bool),
        reason=list(reasons),
        gains=None,
        warm_start=torch.full((B,), fill),
    )


def fake_skill(modes: list, demos: list[list[int]]) -> MultiModeSkill:
    """A multi-mode skill of stand-in modes (the solver is replaced too)."""
    means = torch.zeros(4, 3, dtype=torch.float64)
    modes = [
        SimpleNamespace(tag=m, references=[SimpleNamespace(means=means)], systems=[0, 1, 2], n_steps=4) for m in modes
    ]
    frame = (torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64))
    return MultiModeSkill(
        modes, demos, 2, frame, 0.05, torch.zeros(sum(map(len, demos)), 7, dtype=torch.float64), "x", SkillOptions()
    )


def test_each_problem_keeps_the_plan_of_its_cheapest_mode_among_those_with_a_plan(monkeypatch):
    results = {
        "a": fake_result(
            [5.0, 1.0, 3.0, 2.0, 7.0], ["converged", "max_iter", "converged", "singular step", "singular step"], 0
        ),
        "b": fake_result(
            [4.0, 2.0, 3.0, 9.0, 8.0], ["max_iter", "converged", "converged", "converged", "singular step"], 1
        ),
    }
    monkeypatch.setattr(planning, "_solve", lambda mode, *args: results[mode.tag])
    skill = fake_skill(["a", "b"], [[0, 2, 4], [1, 3]])
    plans = plan(
        skill,
        Panda(),
        np.zeros((5, 7)),
        np.zeros(3),
        object_yaw=np.zeros(5),
        options=SolverOptions(strategy="fusion", track_from=1, gains=False),
    )
    # problem 2 ties (mode 0); problem 3's cheaper solve gave no plan; problem 4 has none at all (mode 0)
    assert plans.mode.tolist() == [1, 0, 0, 1, 0]
    assert plans.states[:, 0, 0].tolist() == [1, 0, 0, 1, 0]
    # the kept warm start (index 1 in mode 1, index 0 in mode 0) as an index among all the recordings
    assert plans.warm_start.tolist() == [3, 0, 0, 3, 0]
    assert plans.cost.tolist() == [4.0, 1.0, 3.0, 9.0, 7.0] and plans.iterations.tolist() == [1, 0, 0, 1, 0]
    assert plans.status == ["max_iter", "max_iter", "converged", "converged", "singular step"]
    assert plans.planned == [True, True, True, True, False]
    inf = float("inf")
    assert plans.mode_costs.tolist() == [[5.0, 4.0], [1.0, 2.0], [3.0, 3.0], [inf, 9.0], [inf, inf]]


def test_one_mode_passes_its_solve_through(monkeypatch):
    monkeypatch.setattr(planning, "_solve", lambda mode, *args: fake_result([3.0, 1.0], ["converged"] * 2, 2))
    plans = plan(
        fake_skill(["only"], [[0, 1, 2]]),
        Panda(),
        np.zeros((2, 7)),
        np.zeros((2, 3)),
        options=SolverOptions(track_from=1, gains=False),
    )
    assert plans.mode.tolist() == [0, 0] and plans.cost.tolist() == [3.0, 1.0] and plans.warm_start.tolist() == [2, 2]
    assert torch.isfinite(plans.object_yaw).all() and plans.object_yaw.tolist() == [0.0, 0.0]  # identity: upright


def test_the_table_names_the_modes_and_separates_their_selections():
    result = {
        "methods": ["selected"],
        "records": [],
        "summary": {
            "chips_can": {"selected": {"successes": 9, "trials": 10}},
            "bowl": {"selected": {"successes": 10, "trials": 10}},
        },
        "selection": {"chips_can": {"selected": ["M2", "M2", "|", "M1", "M2"]}, "bowl": {"selected": ["M1", "M1"]}},
        "skills": {
            "chips_can": {"skill": SimpleNamespace(modes=["a", "b"])},
            "bowl": {"skill": SimpleNamespace(modes=["c"])},
        },
    }
    table = panda.markdown_table(result, "t")
    assert "| chips_can (modes 2) | 9/10 [M2 M2 | M1 M2] |" in table
    assert "| bowl | 10/10 [M1 M1] |" in table
    result["step_selection"] = {"chips_can": {"selected": ["M2 0-39", "M1 40-59", "|", "M1 0-59"]}}
    assert "- chips_can: `selected` M2 0-39, M1 40-59 | M1 0-59" in panda.markdown_table(result, "t")


def test_the_step_selection_is_the_runs_of_the_per_step_winner():
    """What ``selected`` plans, per mode: runs of one system over steps 0 .. T - 1, which may differ
    from the per-phase labels (a phase's winner) near a boundary."""
    winners = [torch.tensor([0, 0, 1, 1, 1, 0, 2, 2]), torch.tensor([1] * 8)]
    fake = SimpleNamespace(modes=[SimpleNamespace(selected=w) for w in winners], systems=["a", "b", "c"])
    runs = MultiModeSkill.step_selection(fake)
    assert runs == [[("M1", 0, 1), ("M2", 2, 4), ("M1", 5, 5), ("M3", 6, 7)], [("M2", 0, 7)]]
    for mode_runs, chosen in zip(runs, winners):  # the runs tile the steps and name each step's winner
        steps = [(label, t) for label, a, b in mode_runs for t in range(a, b + 1)]
        assert [t for _, t in steps] == list(range(len(chosen)))
        assert [label for label, _ in steps] == [f"M{int(i) + 1}" for i in chosen]
    fake.step_selection = lambda: runs
    assert MultiModeSkill.step_selection_labels(fake) == ["M1 0-1", "M2 2-4", "M1 5-5", "M3 6-7", "|", "M2 0-7"]


@pytest.fixture(scope="module")
def can(tmp_path_factory):
    out = tmp_path_factory.mktemp("can")
    recordings, _ = panda.teach_or_load(load_object("chips_can"), out, 0)
    return recordings


@pytest.mark.pybullet
@pytest.mark.slow
def test_the_cans_two_bands_are_two_modes_fitted_on_one_time_base(can):
    aligned = align_at_close(can)
    p, q, close = aligned.positions, aligned.joints, aligned.close_step
    side = (torch.atan2(p[:, close, 1], p[:, close, 0]) > 0).long()  # the robot's left front or right
    skill = MultiModeSkill.fit(can)
    labels = torch.zeros(6, dtype=torch.long)
    for k, demos in enumerate(skill.mode_demos):
        labels[demos] = k
    assert labels.tolist() == (side if side[0] == 0 else 1 - side).tolist() and labels.bincount().tolist() == [3, 3]
    assert skill.close_step == close and skill.n_steps == p.shape[1]
    for mode, demos in zip(skill.modes, skill.mode_demos):
        sub = align_at_close(can, None, demos)
        assert torch.equal(sub.positions, p[demos]) and torch.equal(sub.joints, q[demos]) and sub.close_step == close
        assert torch.equal(mode.joint_states, q[demos])
    # each mode's Cartesian reference at closing stands off the axis like its demonstrations
    # (one skill of both bands puts it between them, inside their ring)
    radius = p[:, close, :2].norm(dim=-1)
    one = MultiModeSkill.fit(can, SkillOptions(modes=False))
    assert len(one.modes) == 1 and one.mode_demos == [list(range(6))]
    assert one.modes[0].references[0].means[close, :2].norm() < radius.min() - 0.02
    for mode, demos in zip(skill.modes, skill.mode_demos):
        assert mode.references[0].means[close, :2].norm() > radius[demos].min() - 0.005
    assert panda.settings(["modes"])[0].modes is False and SkillOptions().modes is True


@pytest.mark.pybullet
@pytest.mark.slow
def test_a_multi_mode_skill_round_trips_bit_for_bit_and_moves_to_float32(can, tmp_path):
    options = SkillOptions(close_anchor=CloseAnchor(5, "phase"))
    skill = MultiModeSkill.fit(can, options, (np.array([0.01, 0.0, 0.02]), np.eye(3)[[1, 0, 2]] * [1, 1, -1]))
    loaded, metadata = MultiModeSkill.read(skill.save(tmp_path / "can.skill", {"note": "x"}))
    assert metadata == {"note": "x"} and loaded.options == options and loaded.mode_demos == skill.mode_demos
    assert_same_tree(skill.state(), loaded.state())
    starts, position = skill.starts[:2] + 0.01, torch.tensor([0.55, 0.0, 0.0], dtype=torch.float64)
    a, b = (
        plan(s, Panda(), starts, position, object_yaw=0.3, options=SolverOptions(max_iter=2)) for s in (skill, loaded)
    )
    assert a.states.equal(b.states) and a.gains.equal(b.gains) and a.mode.equal(b.mode)
    converged = plan(loaded, Panda(), starts, position, object_yaw=0.3)  # float64, the defaults
    loaded.to(dtype=torch.float32)
    assert (
        all(m.references[0].means.dtype == torch.float32 for m in loaded.modes) and loaded.starts.dtype == torch.float32
    )
    assert loaded.frame[0].dtype == torch.float64  # the frame is the object's: it stays float64
    c = plan(loaded, Panda(), starts, position, object_yaw=0.3)
    assert c.states.dtype == torch.float32 and c.gains.dtype == torch.float32 and c.mode.equal(converged.mode)
    assert c.status == converged.status == ["converged", "converged"]
    # the same optimum: measured 3e-4 rad apart, costs equal to 1e-5
    assert (c.states.double() - converged.states).abs().max() < 1e-3
    torch.testing.assert_close(c.cost.double(), converged.cost, rtol=1e-4, atol=0)
    with pytest.raises(
        ValueError, match="holds a MultiModeSkill; load it with torchgeom.imitation.MultiModeSkill.load"
    ):
        from torchgeom import Skill

        Skill.load(tmp_path / "can.skill")
    skill.modes[0].save(tmp_path / "bare.skill")
    with pytest.raises(ValueError, match=r"bare Skill .*refit it from its recordings with `python -m torchgeom fit"):
        MultiModeSkill.load(tmp_path / "bare.skill")
