"""The command line: help with examples, bad files refused by name without a traceback, and
the fit -> report -> plan -> execute chain on the chips can in the simulator."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from torchgeom.cli import PLAN_FIELDS, main
from torchgeom.recordings import Recording, save_recording

ROOT = Path(__file__).resolve().parents[1]


def _recording(T: int = 12, shift: float = 0.0) -> Recording:
    """A valid recording of made-up numbers (enough for the file checks; never fitted)."""
    t = np.arange(T) * 0.05
    position = np.stack((0.3 - 0.02 * np.arange(T), np.full(T, shift), np.full(T, 0.1)), -1)
    quaternion = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    return Recording(
        "chips_can",
        t,
        np.zeros((T, 7)),
        (t > t[-3]).astype(float),
        position,
        quaternion,
        np.array([0.55, 0.0, 0.125]),
        np.array([1.0, 0.0, 0.0, 0.0]),
    )


def _write_npz(path: Path, **changes) -> Path:
    """A recording file with some fields replaced (or removed, when given None)."""
    rec = _recording()
    fields = {
        k: getattr(rec, k)
        for k in (
            "schema_version",
            "object_name",
            "time",
            "joint_positions",
            "gripper",
            "ee_position",
            "ee_quaternion",
            "object_position",
            "object_quaternion",
        )
    }
    for k, v in changes.items():
        if v is None:
            fields.pop(k)
        else:
            fields[k] = v
    np.savez(path, **fields)
    return path


def _run(argv, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("command", ["fit", "report", "plan", "execute"])
def test_every_command_has_help_with_an_example(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert f"example:\n  python -m torchgeom {command} " in out


def _bad_files(tmp: Path) -> list[tuple[list[Path], str]]:
    good = [save_recording(_recording(shift=0.01 * m), tmp / f"good_{m}.npz") for m in range(2)]
    nan = _recording().ee_position.copy()
    nan[3, 1] = np.nan
    cases = [
        ([_write_npz(tmp / "nan.npz", ee_position=nan)], r"nan\.npz: ee_position must be finite"),
        ([_write_npz(tmp / "schema.npz", schema_version=np.array(7))], r"schema\.npz: schema_version must be 1, got 7"),
        ([_write_npz(tmp / "short.npz", gripper=np.zeros(11))], r"short\.npz: gripper has 11 steps but time has 12"),
        ([_write_npz(tmp / "missing.npz", ee_quaternion=None)], r"missing\.npz: missing field 'ee_quaternion'"),
        ([good[0]], r"good_0\.npz: 1 demonstration\(s\); a skill needs at least 2"),
    ]
    other = _recording()
    other = Recording(
        "baseball",
        *(
            getattr(other, k)
            for k in (
                "time",
                "joint_positions",
                "gripper",
                "ee_position",
                "ee_quaternion",
                "object_position",
                "object_quaternion",
            )
        ),
    )
    cases.append(
        ([good[0], save_recording(other, tmp / "ball.npz")], r"ball\.npz: object_name is 'baseball', but .*good_0\.npz")
    )
    junk = tmp / "junk.npz"
    junk.write_bytes(b"not a zip")
    cases.append(([junk], r"junk\.npz: not a readable \.npz recording"))
    return cases


def test_malformed_demonstration_files_are_refused_by_name(tmp_path, capsys):
    import re

    for files, message in _bad_files(tmp_path):
        code, _, err = _run(["fit", *files, "--out", tmp_path / "s.skill"], capsys)
        assert code == 2 and re.search(message, err), (message, err)
        assert err.startswith("torchgeom fit: error: ") and "Traceback" not in err
        assert not (tmp_path / "s.skill").exists()


def test_a_bad_file_exits_non_zero_without_a_traceback_in_a_real_process(tmp_path):
    nan = _recording().ee_position.copy()
    nan[0, 0] = np.nan
    bad = _write_npz(tmp_path / "bad_demo.npz", ee_position=nan)
    done = subprocess.run(
        [sys.executable, "-m", "torchgeom", "fit", str(bad), str(bad), "--out", str(tmp_path / "s")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert "bad_demo.npz: ee_position must be finite" in done.stderr and "Traceback" not in done.stderr


def test_bad_skill_plan_and_start_files_are_refused_by_name(tmp_path, capsys):
    junk = tmp_path / "junk.skill"
    junk.write_bytes(b"\x00" * 10)
    code, _, err = _run(["report", junk], capsys)
    assert code == 2 and "junk.skill: not a readable torchgeom skill file" in err
    code, _, err = _run(["plan", junk, "--object-pose", 0.5, 0, 0, "--starts", 2, "--out", tmp_path / "p.npz"], capsys)
    assert code == 2 and "junk.skill" in err
    plan = tmp_path / "plan.npz"
    np.savez(plan, plan_version=2, trial=np.arange(3))
    code, _, err = _run(["execute", plan, "--object", "chips_can"], capsys)
    assert code == 2 and "plan.npz: missing field" in err
    np.savez(plan, plan_version=1, time=np.arange(3) * 0.05)  # the old command line's plan file
    code, _, err = _run(["execute", plan, "--object", "chips_can"], capsys)
    assert code == 2 and "plan.npz: plan_version is 1; this torchgeom reads version 2: plan again" in err
    code, _, err = _run(["execute", tmp_path / "none.npz", "--object", "chips_can"], capsys)
    assert code == 2 and "none.npz: no such plan file" in err


@pytest.mark.pybullet
def test_fit_report_plan_execute_on_the_chips_can(chips_can_demos, tmp_path, capsys):
    skill = tmp_path / "can.skill"
    code, out, err = _run(["fit", chips_can_demos, "--out", skill], capsys)
    assert code == 0, err
    assert "|Sigma| per phase" in out and "selected per phase: P1 M" in out and skill.exists()
    assert "closing at step 99, in the object frame" in out and "2 mode(s)" in out  # the can's two bands
    code, out, _ = _run(["report", skill, "--out", tmp_path / "report"], capsys)
    assert code == 0
    for name in ("determinants.png", "timeline.png"):
        assert (tmp_path / "report" / name).read_bytes()[:4] == b"\x89PNG"
    # A malformed start is refused by name; then two drawn starts.
    bad_start = tmp_path / "q.npy"
    np.save(bad_start, np.full(6, 0.1))
    plans = tmp_path / "plans.npz"
    code, _, err = _run(["plan", skill, "--object-pose", 0.55, 0, 0.125, "--start", bad_start, "--out", plans], capsys)
    assert code == 2 and "q.npy: the start must be a numeric (7,) or (B, 7) array" in err
    argv = [
        "plan",
        skill,
        "--object-pose",
        0.55,
        0,
        0.125,
        1,
        0,
        0,
        0,
        "--starts",
        2,
        "--strategy",
        "fusion",
        "--max-iter",
        40,
        "--out",
        plans,
    ]
    code, out, err = _run(argv, capsys)
    assert code == 0, err
    with np.load(plans) as data:
        assert set(PLAN_FIELDS) == set(data.files)
        q, q0 = data["states"], data["start"]
        assert q.shape[0] == 2 and q.shape[2] == 7 and q0.shape == (2, 7) and float(data["dt"]) == 0.05
        # The commands integrate to the states, and the gains are there for every step.
        np.testing.assert_allclose(q, q0[:, None] + 0.05 * np.cumsum(data["commands"], 1), atol=1e-9)
        assert data["gains"].shape == (2, q.shape[1], 7, 7) and np.abs(data["gains"]).max() > 0
        assert list(data["status"]) == ["converged", "converged"], data["status"]
        assert (data["warm_start"] >= 0).all()  # started from a demonstration's joint motion
        assert data["mode_costs"].shape == (2, 2) and np.isfinite(data["mode_costs"]).all()  # planned under both modes
    code, out, err = _run(["execute", plans, "--object", "chips_can", "--workers", 2], capsys)
    assert code == 0, err
    assert "2/2 succeeded on chips_can" in out, out
