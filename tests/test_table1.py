"""Table I's sweep machinery on a tiny sweep: files that agree with the log, refusal of another
configuration, a real SIGKILL followed by a resume, a replay that gives the logged verdict."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from experiments import panda, replay, table1
from torchgeom.imitation import MultiModeSkill, load_plans, planning
from torchgeom.recordings import load_recordings
from torchgeom.rotations import HALF_TURN
from torchgeom.sim import load_object
from torchgeom.skill import DEFAULT_FLOOR, Skill
from torchgeom.trials import executor

pytestmark = [pytest.mark.pybullet, pytest.mark.slow]

ROOT = Path(__file__).parents[1]
OBJECTS = ["cracker_box", "rubiks_cube"]
SMALL = ["--methods", "M1,M3", "--trials", "1", "--no-figures"]


def lines(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def taught(tmp_path_factory):
    """The two objects' demonstrations, taught once for the module."""
    demos = tmp_path_factory.mktemp("taught") / "demos"
    for name in OBJECTS:
        panda.teach_or_load(load_object(name), demos, 0)
    return demos


def fresh(tmp_path, taught, name="out"):
    out = tmp_path / name
    shutil.copytree(taught, out / "demos")
    return out


@pytest.fixture(scope="module")
def smoke(taught, tmp_path_factory):
    out = fresh(tmp_path_factory.mktemp("smoke"), taught)
    table1.main(["--objects", ",".join(OBJECTS), *SMALL, "--out", str(out)])
    return out


def test_smoke_sweep_writes_a_summary_and_a_table_that_agree_with_the_log(smoke):
    records = lines(smoke / "trials.jsonl")
    assert sorted((r["task"], r["method"], r["trial"]) for r in records) == sorted(
        (o, m, 0) for o in OBJECTS for m in ("M1", "M3")
    )
    summary = json.loads((smoke / "summary.json").read_text())
    for name in OBJECTS:
        for method in ("M1", "M3"):
            mine = [r for r in records if (r["task"], r["method"]) == (name, method)]
            assert summary[name][method] == {"successes": sum(r["success"] for r in mine), "trials": len(mine)}
    table = (smoke / "table1.md").read_text()
    rows = {
        line.split("|")[1].strip(): line.split("|")[2:-1]
        for line in table.splitlines()
        if line.startswith("| ") and "object" not in line
    }
    assert set(rows) == set(OBJECTS)
    for name, cells in rows.items():
        for method, cell in zip(("M1", "M3"), cells):
            c = summary[name][method]
            count = f"{c['successes']}/{c['trials']}"
            assert (f"**{count}**" in cell) == (c["successes"] < 0.8 * c["trials"]) and count in cell
            failures = Counter(
                r["reason"] for r in records if (r["task"], r["method"]) == (name, method) and not r["success"]
            )
            for reason, n in failures.items():
                assert f"{reason} {n}" in cell
    for r in records:  # every trial's plan is on disk, with its set-up, and the solve is logged
        plans, trials, _ = load_plans(smoke / r["plan_file"], [r["trial"]])
        assert plans.states.shape[2] == 7 and plans.states.isfinite().all() and plans.start.shape == (1, 7)
        assert trials.tolist() == [r["trial"]] and plans.status == [r["solver"]] and float(plans.cost[0]) == r["cost"]
        skill = MultiModeSkill.load(smoke / "skills" / f"{r['task']}.skill")  # as the sweep fitted it
        assert r["iterations"] >= 1 and r["warm_start"] in skill.mode_demos[r["mode"]]  # a recording of the kept mode


def test_trials_start_from_the_start_gaussian_not_from_a_demonstration(smoke):
    recordings = load_recordings(smoke / "demos" / "cracker_box")
    plans, _, _ = load_plans(smoke / "plans" / "cracker_box__M1.npz", [0])
    demo_starts = np.stack([r.start for r in recordings])
    assert np.abs(demo_starts - plans.start[0].numpy()).max(-1).min() > 1e-3
    assert np.allclose(plans.object_position[0].numpy(), load_object("cracker_box").position)  # no noise by default


def test_a_rerun_with_another_configuration_is_refused(smoke):
    with pytest.raises(ValueError, match="another configuration"):
        table1.main(["--objects", OBJECTS[0], *SMALL, "--object-noise", "--out", str(smoke)])


def test_a_replayed_trial_gives_the_logged_verdict_and_a_filmstrip(smoke):
    record = lines(smoke / "trials.jsonl")[0]
    verdict, logged, path = replay.replay(smoke, record["id"])
    assert (verdict.success, verdict.reason) == (logged["success"], logged["reason"])
    assert path is not None and path.stat().st_size > 10_000


def test_sigkill_mid_sweep_then_resume_neither_repeats_nor_loses_a_trial(tmp_path, taught):
    out = fresh(tmp_path, taught)
    argv = ["--objects", "cracker_box", "--methods", "M1,M3", "--trials", "2", "--no-figures", "--out", str(out)]
    process = subprocess.Popen(
        [sys.executable, "-m", "experiments.table1", *argv],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    log = out / "trials.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        if log.exists() and log.read_bytes().count(b"\n") >= 1:
            break
        time.sleep(0.02)
    assert process.poll() is None, "the sweep ended before it could be killed"
    process.send_signal(signal.SIGKILL)
    process.wait()
    before = log.read_bytes()
    assert 1 <= before.count(b"\n") < 4
    table1.main(argv)
    assert log.read_bytes().startswith(before[: before.rfind(b"\n") + 1])  # logged trials kept as they were
    keys = [(r["method"], r["trial"]) for r in lines(log)]
    assert sorted(keys) == [("M1", 0), ("M1", 1), ("M3", 0), ("M3", 1)]  # each exactly once
    with np.load(out / "plans" / "cracker_box__M3.npz") as data:
        assert sorted(data["trial"].tolist()) == [0, 1]
    assert re.search(r"\| cracker_box \| \**\d/2", (out / "table1.md").read_text())


class _Planned(Exception):
    """Raised by the stand-in solver once it has seen its arguments."""


@pytest.mark.parametrize("undo", [[], ["floor"], ["fade"], ["warm-start"], ["grasp-orientation"]])
def test_undo_reaches_the_skill_and_the_solver_and_the_configuration(tmp_path, taught, monkeypatch, undo):
    """Each --undo takes back its fix where it acts (the fit, the residual, the solver's starts)
    and only that one, and is recorded in the configuration (so runs that undo different fixes
    never share a log)."""
    seen = {}
    real_fit = Skill.fit

    def fit(*args, **kwargs):
        seen.setdefault("fit", []).append(kwargs)
        return real_fit(*args, **kwargs)

    def solver(residual, q0, *args, **kwargs):
        seen["fades"], seen["u_init"] = [r.fade_length for r in residual.residuals], kwargs["u_init"]
        raise _Planned

    monkeypatch.setattr(Skill, "fit", staticmethod(fit))
    monkeypatch.setattr(planning, "ilqr", solver)
    out = fresh(tmp_path, taught)
    with pytest.raises(_Planned):
        table1.main(
            [
                "--objects",
                "rubiks_cube",
                "--methods",
                "fusion",
                "--trials",
                "1",
                "--no-figures",
                "--out",
                str(out),
                *[a for u in undo for a in ("--undo", u)],
            ]
        )
    kwargs = seen["fit"][0]
    assert (kwargs["floor"], kwargs["reg"]) == ((None, 1e-6) if "floor" in undo else (DEFAULT_FLOOR, 0.0))
    assert all(("symmetry" in k) == ("grasp-orientation" not in undo) for k in seen["fit"])
    assert all(k["symmetry"] is HALF_TURN for k in seen["fit"] if "symmetry" in k)
    assert all(f == 0 for f in seen["fades"]) == ("fade" in undo)
    assert (seen["u_init"] is None) == ("warm-start" in undo)
    config = json.loads((out / "config.json").read_text())["groups"]["rubiks_cube seed 0"]["config"]
    skill, solver = panda.settings(undo)
    assert config["undo"] == undo and (config["skill"], config["solver"]) == (skill.to_json(), solver.to_json())
    default_skill, default_solver = panda.settings()
    changed = (config["skill"], config["solver"]) != (default_skill.to_json(), default_solver.to_json())
    assert changed == bool(undo)  # so is the fingerprint


def test_with_workers_the_solves_run_in_the_workers_and_give_the_same_plans_and_verdicts(
    smoke, tmp_path, taught, monkeypatch
):
    out = fresh(tmp_path, taught)

    def plan(*args, **kwargs):
        raise AssertionError("planned in the main process")

    monkeypatch.setattr(executor, "plan", plan)  # the spawned workers import their own
    table1.main(["--objects", ",".join(OBJECTS), *SMALL, "--workers", "2", "--out", str(out)])
    mine = {r["id"]: r for r in lines(out / "trials.jsonl")}
    reference = {r["id"]: r for r in lines(smoke / "trials.jsonl")}
    assert set(mine) == set(reference)
    for key, r in mine.items():
        assert (r["success"], r["reason"], r["cost"]) == (
            reference[key]["success"],
            reference[key]["reason"],
            reference[key]["cost"],
        )
        assert r["details"].get("displacement") == reference[key]["details"].get(
            "displacement"
        )  # the same physics, bit for bit
        a, b = (load_plans(folder / r["plan_file"], [r["trial"]])[0].states for folder in (out, smoke))
        assert a.equal(b)
