"""The library's plan files: written and read back exactly, a sweep's batches added, files of
other plans refused by field, rows selected and read in the order asked."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from torchgeom.imitation import Plan, load_plans, save_plans

F64 = torch.float64


def plans(B: int = 3, T: int = 5, D: int = 7, modes: int = 2, offset: float = 0.0, gains: bool = True) -> Plan:
    """``B`` made-up plans whose every number tells its row (``offset`` tells the batch)."""
    row = torch.arange(B, dtype=F64) + offset
    return Plan(
        start=row[:, None].expand(B, D).clone(),
        states=row[:, None, None].expand(B, T, D) + 0.5,
        commands=torch.zeros(B, T, D, dtype=F64),
        gains=row[:, None, None, None].expand(B, T, D, D).clone() if gains else None,
        close_step=T - 2,
        dt=0.05,
        status=["converged"] * (B - 1) + ["singular step"],
        cost=row + 1,
        iterations=torch.full((B,), 4),
        mode=torch.arange(B) % modes,
        mode_costs=row[:, None].expand(B, modes) + 2,
        warm_start=torch.arange(B),
        object_position=torch.zeros(B, 3, dtype=F64) + row[:, None],
        object_rotation=torch.eye(3, dtype=F64).expand(B, 3, 3),
        object_yaw=row.clone(),
        object_name="box",
        strategy="fusion",
    )


def test_a_file_reads_back_exactly(tmp_path):
    p = plans()
    loaded, trials, seeds = load_plans(save_plans(tmp_path / "p.npz", p, [4, 7, 9], [40, 70, 90]))
    assert trials.tolist() == [4, 7, 9] and seeds.tolist() == [40, 70, 90]
    for name in (
        "start",
        "states",
        "commands",
        "gains",
        "cost",
        "iterations",
        "mode",
        "mode_costs",
        "warm_start",
        "object_position",
        "object_rotation",
        "object_yaw",
    ):
        assert torch.equal(getattr(loaded, name), getattr(p, name)), name
    assert (loaded.status, loaded.close_step, loaded.dt, loaded.object_name, loaded.strategy) == (
        p.status,
        p.close_step,
        p.dt,
        p.object_name,
        p.strategy,
    )
    assert loaded.planned == [True, True, False]


def test_without_add_a_file_is_replaced_and_with_add_a_batch_joins_it(tmp_path):
    path = tmp_path / "p.npz"
    save_plans(path, plans(3), [0, 1, 2])
    save_plans(path, plans(2, offset=10), [0, 1])  # the command line: a new file
    assert load_plans(path)[1].tolist() == [0, 1]
    save_plans(path, plans(2, offset=20), [1, 5], add=True)  # a sweep: trial 1 replaced, 5 added
    loaded, trials, _ = load_plans(path)
    assert trials.tolist() == [0, 1, 5] and loaded.cost.tolist() == [11.0, 21.0, 22.0]


@pytest.mark.parametrize(
    "other, message",
    [
        (
            dataclasses.replace(plans(T=6), close_step=3),
            r"holds states of shape \(B, \.\.\.\) \(5, 7\), adding \(6, 7\)",
        ),
        (plans(modes=3), r"holds mode_costs"),
        (plans(gains=False), r"holds gains"),
    ],
)
def test_adding_plans_of_another_shape_is_refused_by_field(tmp_path, other, message):
    path = save_plans(tmp_path / "p.npz", plans(), [0, 1, 2])
    with pytest.raises(ValueError, match=r"p\.npz: " + message):
        save_plans(path, other, [3, 4, 5], add=True)


def test_bad_trial_lists_are_refused(tmp_path):
    with pytest.raises(ValueError, match="trials must be distinct"):
        save_plans(tmp_path / "p.npz", plans(), [1, 1, 2])
    with pytest.raises(ValueError, match=r"one integer per plan \(3\)"):
        save_plans(tmp_path / "p.npz", plans(), [1, 2])
    path = save_plans(tmp_path / "p.npz", plans(), [4, 7, 9])
    with pytest.raises(ValueError, match="trials: give at least one trial"):
        load_plans(path, [])
    with pytest.raises(ValueError, match=r"p\.npz: no trial 5"):
        load_plans(path, [4, 5])


def test_rows_come_in_the_order_asked_and_select_keeps_them_together(tmp_path):
    path = save_plans(tmp_path / "p.npz", plans(), [4, 7, 9])
    loaded, trials, _ = load_plans(path, [9, 4])
    assert (
        trials.tolist() == [9, 4]
        and loaded.cost.tolist() == [3.0, 1.0]
        and loaded.status == ["singular step", "converged"]
    )
    picked = plans().select([2, 0])
    assert picked.object_yaw.tolist() == [2.0, 0.0] and picked.gains[:, 0, 0, 0].tolist() == [2.0, 0.0]
    assert picked.status == ["singular step", "converged"] and len(picked) == 2 and picked.close_step == 3
