"""The Panda experiments' modes: the can's two bands found, one skill per mode on one time base,
each trial keeping its cheapest mode's plan, ``--undo modes`` the plain fit, the table's note."""

import numpy as np
import pytest
import torch

from experiments import panda
from torchgeom import ILQRResult


def fake_result(costs, reasons, fill):
    B = len(costs)
    return ILQRResult(
        u=torch.zeros(B, 4, 7), q=torch.full((B, 4, 7), float(fill)), cost=torch.tensor(costs, dtype=torch.float64),
        cost_history=torch.zeros(1, B), iterations=torch.full((B,), fill), converged=torch.ones(B, dtype=torch.bool),
        reason=list(reasons), gains=None, start=torch.full((B,), fill),
    )  # fmt: skip


def test_each_trial_keeps_the_plan_of_its_cheapest_mode_among_those_with_a_plan(monkeypatch):
    results = {
        "a": fake_result([5.0, 1.0, 3.0, 2.0, 7.0], ["converged", "max_iter", "converged", "singular step", "singular step"], 0),
        "b": fake_result([4.0, 2.0, 3.0, 9.0, 8.0], ["max_iter", "converged", "converged", "converged", "singular step"], 1),
    }  # fmt: skip
    monkeypatch.setattr(panda, "plan", lambda skill, *args: results[skill])
    solve = panda.plan_modes(["a", "b"], "fusion", np.zeros((5, 7)), np.zeros((5, 3)), np.zeros(5))
    # trial 2 ties (mode 0); trial 3's cheaper solve gave no plan; trial 4 has none at all (mode 0)
    assert solve["mode"].tolist() == [1, 0, 0, 1, 0]
    assert solve["q"][:, 0, 0].tolist() == [1, 0, 0, 1, 0] and solve["start"].tolist() == [1, 0, 0, 1, 0]
    assert solve["cost"].tolist() == [4.0, 1.0, 3.0, 9.0, 7.0] and solve["iterations"].tolist() == [1, 0, 0, 1, 0]
    assert solve["reason"] == ["max_iter", "max_iter", "converged", "converged", "singular step"]
    inf = float("inf")
    assert solve["mode_costs"].tolist() == [[5.0, 4.0], [1.0, 2.0], [3.0, 3.0], [inf, 9.0], [inf, inf]]


def test_one_mode_passes_its_solve_through(monkeypatch):
    monkeypatch.setattr(panda, "plan", lambda skill, *args: fake_result([3.0, 1.0], ["converged"] * 2, 2))
    solve = panda.plan_modes(["only"], "M1", np.zeros((2, 7)), np.zeros((2, 3)), np.zeros(2))
    assert solve["mode"].tolist() == [0, 0] and solve["cost"].tolist() == [3.0, 1.0]


def test_the_table_names_the_modes_and_separates_their_selections():
    result = {
        "methods": ["selected"], "records": [],
        "summary": {"chips_can": {"selected": {"successes": 9, "trials": 10}}, "bowl": {"selected": {"successes": 10, "trials": 10}}},
        "selection": {"chips_can": {"selected": ["M2", "M2", "|", "M1", "M2"]}, "bowl": {"selected": ["M1", "M1"]}},
        "skills": {"chips_can": {"modes": ["a", "b"]}, "bowl": {"modes": ["c"]}},
    }  # fmt: skip
    table = panda.markdown_table(result, "t")
    assert "| chips_can (modes 2) | 9/10 [M2 M2 | M1 M2] |" in table
    assert "| bowl | 10/10 [M1 M1] |" in table


@pytest.fixture(scope="module")
def can(tmp_path_factory):
    out = tmp_path_factory.mktemp("can")
    recordings, _ = panda.teach_or_load(panda.load_object("chips_can"), out, 0)
    return recordings


@pytest.mark.pybullet
@pytest.mark.slow
def test_the_cans_two_bands_are_two_modes_fitted_on_one_time_base(can):
    frame = panda.skill_frame(panda.load_object("chips_can"))
    p, R, q, close = panda.aligned(can, frame)
    side = (torch.atan2(p[:, close, 1], p[:, close, 0]) > 0).long()  # the robot's left front or right
    labels = panda.grasp_modes(can, frame)
    assert labels.tolist() == (side if side[0] == 0 else 1 - side).tolist() and labels.bincount().tolist() == [3, 3]
    skills = panda.fit_modes(can, frame=frame)
    assert [s.demos for s in skills] == [torch.nonzero(labels == k).flatten().tolist() for k in (0, 1)]
    for skill in skills:
        assert skill.n_steps == p.shape[1] and skill.close_step == close
        sub = panda.aligned(can, frame, skill.demos)
        assert torch.equal(sub[0], p[skill.demos]) and torch.equal(sub[2], q[skill.demos]) and sub[3] == close
        assert torch.equal(skill.joint_states, q[skill.demos])
    # each mode's Cartesian reference at closing stands off the axis like its demonstrations
    # (one skill of both bands puts it between them, inside their ring)
    radius = p[:, close, :2].norm(dim=-1)
    one = panda.fit_modes(can, frame=frame, undo=["modes"])
    assert len(one) == 1 and one[0].demos == list(range(6))
    assert one[0].references[0].means[close, :2].norm() < radius.min() - 0.02
    for skill in skills:
        assert skill.references[0].means[close, :2].norm() > radius[skill.demos].min() - 0.005
    plain = panda.fit(can, frame=frame)
    assert all(torch.equal(a.means, b.means) and torch.equal(a.covs, b.covs) for a, b in zip(plain.references, one[0].references))
    assert panda.settings(["modes"])["modes"] == "one" and panda.SETTINGS["modes"] == "approach"
