"""`python -m torchgeom execute` refuses plan files it cannot run as they are meant, naming the
file and the field, before the simulator starts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torchgeom.cli import PLAN_FIELDS, main


def _plan(B: int = 1, T: int = 3, **changes) -> dict[str, np.ndarray]:
    """The fields of a well-formed plan file of made-up numbers."""
    fields = {
        "plan_version": np.array(1), "time": np.arange(T + 1) * 0.05, "joint_positions": np.zeros((B, T + 1, 7)),
        "gripper": np.zeros(T + 1), "commands": np.zeros((B, T, 7)), "gains": np.zeros((B, T, 7, 7)),
        "status": np.array(["converged"] * B), "converged": np.ones(B, bool), "cost": np.zeros(B),
        "warm_start": -np.ones(B, np.int64), "object_position": np.array([0.55, 0.0, 0.125]),
        "object_quaternion": np.array([1.0, 0.0, 0.0, 0.0]), "object_name": np.array("chips_can"),
        "strategy": np.array("selected"),
    }  # fmt: skip
    assert set(fields) == set(PLAN_FIELDS)  # premise: the file is complete but for the change
    fields.update(changes)
    return fields


def _execute(tmp_path: Path, capsys, fields: dict, *object_args: str) -> tuple[int, str]:
    path = tmp_path / "plan.npz"
    np.savez(path, **fields)
    code = main(["execute", str(path), *(object_args or ("--object", "chips_can"))])
    return code, capsys.readouterr().err


def test_a_plan_for_another_object_is_refused(tmp_path, capsys):
    code, err = _execute(tmp_path, capsys, _plan(object_name=np.array("baseball")))
    assert code == 2
    assert "plan.npz: the plan is for object_name 'baseball', but --object chips_can" in err
    assert "Traceback" not in err


def test_an_object_file_of_another_name_is_refused(tmp_path, capsys):
    from torchgeom.sim.objects import objects_dir

    code, err = _execute(tmp_path, capsys, _plan(object_name=np.array("baseball")),
                         "--object-spec", str(objects_dir() / "chips_can.toml"))  # fmt: skip
    assert code == 2 and "object_name 'baseball'" in err and "(name 'chips_can')" in err


@pytest.mark.parametrize(
    "fields, message",
    [
        (_plan(T=0), r"holds 1 plan\(s\) of 0 step\(s\)"),
        (_plan(B=0), r"holds 0 plan\(s\) of 3 step\(s\)"),
        (_plan(time=np.zeros(4)), r"time must run from 0 by one positive step dt"),
        (_plan(time=np.array([0.0, 0.05, 0.1, 0.2])), r"time must run from 0 by one positive step dt"),
        (_plan(time=np.arange(4) * 0.05 + 1.0), r"time must run from 0 by one positive step dt"),
        (_plan(object_name=np.array(["chips_can"])), r"object_name must be a \(\) string"),
        (_plan(object_name=np.array(3)), r"object_name must be a \(\) string"),
    ],
    ids=["T=0", "B=0", "dt=0", "uneven-time", "time-from-1", "name-array", "name-number"],
)
def test_empty_or_mistimed_plans_are_refused_by_field(tmp_path, capsys, fields, message):
    import re

    code, err = _execute(tmp_path, capsys, fields)
    assert code == 2 and re.search(r"plan\.npz: " + message, err), err


def test_a_float32_time_axis_passes_and_an_uneven_one_does_not(tmp_path, capsys):
    # float32 stamps summed step by step drift by ulps (about 1e-6 of a step at T = 100); the
    # object-name refusal, checked after the time axis, shows the plan got past that check.
    T = 100
    summed = np.concatenate([[0.0], np.cumsum(np.full(T, 0.05, np.float32))]).astype(np.float32)
    assert not np.allclose(np.diff(summed), np.diff(summed)[0], rtol=1e-6, atol=0)  # premise: not exactly even
    fields = _plan(T=T, time=summed, object_name=np.array("baseball"))
    code, err = _execute(tmp_path, capsys, fields)
    assert code == 2 and "object_name 'baseball'" in err, err
    uneven = summed.copy()
    uneven[50:] += np.float32(0.01 * 0.05)  # one step longer by 1 %
    code, err = _execute(tmp_path, capsys, _plan(T=T, time=uneven, object_name=np.array("baseball")))
    assert code == 2 and "time must run from 0 by one positive step dt" in err, err
