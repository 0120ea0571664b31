"""`python -m torchgeom execute` (and every reader of the library's plan files) refuses plan
files it cannot run as they are meant, naming the file and the field, before the simulator starts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torchgeom.cli import PLAN_FIELDS, main
from torchgeom.imitation import load_plans


def _plan(B: int = 1, T: int = 3, **changes) -> dict[str, np.ndarray]:
    """The fields of a well-formed plan file of made-up numbers."""
    fields = {
        "plan_version": np.array(2),
        "trial": np.arange(B),
        "seed": np.arange(B),
        "start": np.zeros((B, 7)),
        "states": np.zeros((B, T, 7)),
        "commands": np.zeros((B, T, 7)),
        "gains": np.zeros((B, T, 7, 7)),
        "close_step": np.array(max(T - 1, 0)),
        "dt": np.array(0.05),
        "status": np.array(["converged"] * B),
        "cost": np.zeros(B),
        "iterations": np.ones(B, np.int64),
        "mode": np.zeros(B, np.int64),
        "mode_costs": np.zeros((B, 1)),
        "warm_start": -np.ones(B, np.int64),
        "object_position": np.tile([0.55, 0.0, 0.125], (B, 1)),
        "object_rotation": np.tile(np.eye(3), (B, 1, 1)),
        "object_yaw": np.zeros(B),
        "object_name": np.array("chips_can"),
        "strategy": np.array("selected"),
    }
    assert set(fields) == set(PLAN_FIELDS)  # premise: the file is complete but for the change
    fields.update(changes)
    return {k: v for k, v in fields.items() if v is not None}


def _execute(tmp_path: Path, capsys, fields: dict, *object_args: str) -> tuple[int, str]:
    path = tmp_path / "plan.npz"
    np.savez(path, **fields)
    code = main(["execute", str(path), *(object_args or ("--object", "chips_can"))])
    return code, capsys.readouterr().err


def test_a_well_formed_file_loads_with_every_field(tmp_path):
    np.savez(tmp_path / "plan.npz", **_plan(B=2, T=4))
    plans, trials, seeds = load_plans(tmp_path / "plan.npz")
    assert len(plans) == 2 and plans.states.shape == (2, 4, 7) and plans.close_step == 3 and plans.dt == 0.05
    assert trials.tolist() == [0, 1] and seeds.tolist() == [0, 1] and plans.status == ["converged"] * 2
    np.savez(tmp_path / "bare.npz", **_plan(gains=None))  # gains are optional
    assert load_plans(tmp_path / "bare.npz")[0].gains is None


def test_a_plan_for_another_object_is_refused(tmp_path, capsys):
    code, err = _execute(tmp_path, capsys, _plan(object_name=np.array("baseball")))
    assert code == 2
    assert "plan.npz: the plan is for object_name 'baseball', but --object chips_can" in err
    assert "Traceback" not in err


def test_an_object_file_of_another_name_is_refused(tmp_path, capsys):
    from torchgeom.sim.objects import objects_dir

    code, err = _execute(
        tmp_path,
        capsys,
        _plan(object_name=np.array("baseball")),
        "--object-spec",
        str(objects_dir() / "chips_can.toml"),
    )
    assert code == 2 and "object_name 'baseball'" in err and "(name 'chips_can')" in err


@pytest.mark.parametrize(
    "fields, message",
    [
        (_plan(T=0), r"states must hold at least one step"),
        (_plan(B=0), r"holds no plan"),
        (_plan(dt=np.array(0.0)), r"dt is 0.0, expected a positive number of seconds"),
        (_plan(close_step=np.array(3)), r"close_step is 3, expected a step in \[0, 3\)"),
        (_plan(plan_version=np.array(1)), r"plan_version is 1; this torchgeom reads version 2: plan again"),
        (_plan(object_name=np.array(["chips_can"])), r"object_name has shape \(1,\), expected \(\)"),
        (_plan(states=np.full((1, 3, 7), np.nan)), r"states holds NaN/inf"),
        (_plan(seed=None), r"missing field 'seed'"),
        (_plan(start=np.zeros((1, 6))), r"states has shape \(1, 3, 7\), expected \(1, 3, 6\)"),
    ],
    ids=["T=0", "B=0", "dt=0", "close-step", "old-version", "name-array", "nan", "no-seed", "dof"],
)
def test_empty_or_malformed_plans_are_refused_by_field(tmp_path, capsys, fields, message):
    import re

    code, err = _execute(tmp_path, capsys, fields)
    assert code == 2 and re.search(r"plan\.npz: " + message, err), err


def test_an_object_not_upright_is_refused_before_the_simulator(tmp_path, capsys):
    code, err = _execute(tmp_path, capsys, _plan(object_yaw=np.array([np.nan])))
    assert code == 2 and "not a rotation about z" in err, err
