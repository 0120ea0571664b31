"""The experiments' trial log: distinct trials, torn lines, atomic writes, fingerprints, and a
real SIGKILL of a running experiment followed by a resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from experiments import planar, planar_grasp
from torchgeom.trials import log as common
from torchgeom.trials.log import TrialLog, fingerprint

ROOT = Path(__file__).parents[1]


def record(trial, method="M2", seed=0, success=True):
    return {"task": "t", "method": method, "seed": seed, "trial": trial, "success": success}


def lines(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def test_summary_counts_distinct_trials(tmp_path):
    log = TrialLog(tmp_path)
    log.append(record(0))
    log.append(record(1, success=False))
    # A duplicated line (e.g. two processes resumed the same trial) must not count twice.
    with (tmp_path / "trials.jsonl").open("a") as handle:
        handle.write(json.dumps(record(1, success=False)) + "\n")
    summary = TrialLog(tmp_path).summary()
    assert summary["t"]["M2"]["trials"] == 2 and summary["t"]["M2"]["successes"] == 1
    log.append(record(1))  # already logged: ignored
    assert len(lines(tmp_path / "trials.jsonl")) == 3


def test_summary_spread_over_seeds(tmp_path):
    log = TrialLog(tmp_path)
    for seed, successes in ((0, 1), (1, 3)):
        for i in range(4):
            log.append(record(i, seed=seed, success=i < successes))
    cell = log.summary()["t"]["M2"]
    assert cell["per_seed"] == {"0": {"successes": 1, "trials": 4}, "1": {"successes": 3, "trials": 4}}
    assert cell["rate_mean"] == pytest.approx(0.5) and cell["rate_std"] == pytest.approx(0.25 * 2**0.5)
    assert json.loads((tmp_path / "summary.json").read_text())["t"]["M2"] == cell


def test_a_torn_last_line_is_dropped_with_a_warning(tmp_path):
    log = TrialLog(tmp_path)
    log.append(record(0))
    log.append(record(1))
    path = tmp_path / "trials.jsonl"
    whole = path.read_bytes()
    path.write_bytes(whole + json.dumps(record(2)).encode()[:17])  # killed mid-write
    with pytest.warns(UserWarning, match="torn last line"):
        resumed = TrialLog(tmp_path)
    assert resumed.done(task="t", method="M2", seed=0) == {0, 1}
    assert path.read_bytes() == whole  # the torn bytes are cut, so the next line starts clean
    resumed.append(record(2))
    assert [r["trial"] for r in lines(path)] == [0, 1, 2]


def test_a_damaged_line_inside_the_log_raises(tmp_path):
    (tmp_path / "trials.jsonl").write_text(json.dumps(record(0)) + "\n{not json\n" + json.dumps(record(1)) + "\n")
    with pytest.raises(ValueError, match="line 2"):
        TrialLog(tmp_path)


def test_lines_are_written_in_one_write_and_synced(tmp_path, monkeypatch):
    writes, syncs = [], []
    real_write, real_fsync = os.write, os.fsync
    monkeypatch.setattr(common.os, "write", lambda fd, data: writes.append(bytes(data)) or real_write(fd, data))
    monkeypatch.setattr(common.os, "fsync", lambda fd: syncs.append(fd) or real_fsync(fd))
    log = TrialLog(tmp_path)
    for i in range(3):
        log.append(record(i))
    assert len(writes) == 3 and len(syncs) == 3
    assert all(w.endswith(b"\n") and w.count(b"\n") == 1 and json.loads(w)["trial"] == i for i, w in enumerate(writes))


def test_a_record_without_its_key_is_refused(tmp_path):
    with pytest.raises(ValueError, match="seed"):
        TrialLog(tmp_path).append({"task": "t", "method": "M2", "trial": 0, "success": True})


def test_fingerprint_covers_values_and_tensors():
    x = torch.arange(6, dtype=torch.float64).reshape(2, 3)
    base = fingerprint({"a": 1, "b": [1, 2]}, x)
    assert base == fingerprint({"b": [1, 2], "a": 1}, x.clone())  # key order does not matter
    assert base != fingerprint({"a": 1, "b": [1, 3]}, x)
    assert base != fingerprint({"a": 1, "b": [1, 2]}, x + 1e-12)
    assert base != fingerprint({"a": 1, "b": [1, 2]}, x.reshape(3, 2))
    assert base != fingerprint({"a": 1, "b": [1, 2]}, x.float())


def test_register_refuses_another_fingerprint_of_a_logged_group(tmp_path):
    log = TrialLog(tmp_path)
    log.register("t seed 0", {"max_iter": 5}, "aaa")
    log.append(record(0))
    resumed = TrialLog(tmp_path)
    resumed.register("t seed 0", {"max_iter": 5}, "aaa")  # the same set-up resumes
    resumed.register("t seed 1", {"max_iter": 5}, "bbb")  # a new group is fine
    with pytest.raises(ValueError, match=r"settings \['max_iter'\] differ"):
        TrialLog(tmp_path).register("t seed 0", {"max_iter": 6}, "ccc")
    with pytest.raises(ValueError, match="demonstrations, scorer constants or versions differ"):
        TrialLog(tmp_path).register("t seed 0", {"max_iter": 5}, "ddd")


SMALL = ["--trials", "2", "--seeds", "0", "--max-iter", "3", "--methods", "M2", "--no-plots"]


def test_experiment_resume_ignores_neutral_options_and_refuses_changed_results(tmp_path, monkeypatch):
    argv = SMALL + ["--out", str(tmp_path)]
    planar_grasp.main(argv + ["--batch", "2"])
    assert len(lines(tmp_path / "trials.jsonl")) == 2
    # Options that do not change results resume, and add only what is missing.
    planar_grasp.main(argv + ["--batch", "1", "--threads", "1", "--methods", "M2", "fusion"])
    assert len(lines(tmp_path / "trials.jsonl")) == 4
    with pytest.raises(ValueError, match=r"settings \['control_weight'\] differ"):
        planar_grasp.main(argv + ["--control-weight", "0.2"])
    # Edits to the scorer's constants or to the demonstrations are refused, not mixed in.
    monkeypatch.setattr(planar_grasp, "FINGER_PAD", 0.05)
    with pytest.raises(ValueError, match="scorer constants"):
        planar_grasp.main(argv)
    monkeypatch.undo()
    monkeypatch.setattr(planar_grasp, "RADII", (0.45, 0.30, 0.16))
    with pytest.raises(ValueError, match="demonstrations"):
        planar_grasp.main(argv)
    monkeypatch.undo()
    monkeypatch.setattr(planar, "versions", lambda: {"torchgeom": "9.9", "torch": torch.__version__})
    with pytest.raises(ValueError, match="versions"):
        planar_grasp.main(argv)


def test_sigkill_mid_run_then_resume_neither_repeats_nor_loses_a_trial(tmp_path):
    """Kill a running experiment with SIGKILL after a few trials are logged, resume it, and
    compare with an uninterrupted run: the same trials, each once, with the same results."""
    trials, methods = 6, ["M2", "fusion"]
    argv = [
        "--trials",
        str(trials),
        "--seeds",
        "0",
        "--max-iter",
        "5",
        "--batch",
        "1",
        "--no-plots",
        "--methods",
        *methods,
    ]
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        [sys.executable, "-m", "experiments.planar_grasp", *argv, "--out", str(killed)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    log = killed / "trials.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if log.exists() and log.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.02)
    assert process.poll() is None, "the experiment ended before it could be killed"
    process.send_signal(signal.SIGKILL)
    process.wait()
    before = log.read_bytes()
    n_before = before.count(b"\n")
    assert 3 <= n_before < trials * len(methods)
    planar_grasp.main(argv + ["--out", str(killed)])
    after = log.read_bytes()
    assert after.startswith(before[: before.rfind(b"\n") + 1])  # logged trials are kept, not rewritten
    records = lines(log)
    keys = [(r["method"], r["trial"]) for r in records]
    assert sorted(keys) == sorted((m, i) for m in methods for i in range(trials))  # each trial exactly once
    fresh = tmp_path / "fresh"
    planar_grasp.main(argv + ["--out", str(fresh)])
    expected = {(r["method"], r["trial"]): r for r in lines(fresh / "trials.jsonl")}
    for r in records:
        e = expected[(r["method"], r["trial"])]
        assert r["success"] == e["success"] and r["cost"] == pytest.approx(e["cost"], rel=1e-9)


def test_select_keeps_the_records_of_the_allowed_values_and_cell_text_lists_the_seeds():
    from torchgeom.trials import cell_text, select, tally

    records = [
        {"task": "a", "seed": s, "trial": t, "success": (s + t) % 2 == 0, "reason": "x"}
        for s in (101, 100)
        for t in range(3)
    ] + [{"task": "b", "seed": 100, "trial": 0, "success": True}]
    kept = select(records, task={"a"}, trial=range(2))
    assert [(r["seed"], r["trial"]) for r in kept] == [(101, 0), (101, 1), (100, 0), (100, 1)]
    assert select(records) == records
    (cell,) = tally(kept, ("task",)).values()
    assert cell_text(cell) == "2/4 (1 1)" and cell_text(None) == ""
    assert cell_text({"successes": 3, "trials": 4, "per_seed": {"2": {"successes": 1}, "1": {"successes": 2}}}) == (
        "3/4 (2 1)"  # seeds in order, whatever order they were counted in
    )
