"""Sweeps on Ray (a local instance of 2 CPUs): the results of a local run bit for bit, a worker
killed mid-trial that loses and repeats nothing, a killed driver that resumes with every trial
once, a wrong --ray-address that fails fast by name. Ray is in the ``test`` extra: these run in CI."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import ray

from experiments import planar_grasp, table1
from torchgeom import cli
from torchgeom.executors import ExecutorOptions
from torchgeom.imitation import load_plans
from torchgeom.trials import TrialLog, run_sweep
from torchgeom.trials.ray_executor import _probe

ROOT = Path(__file__).parents[1]
PLANAR = ["--trials", "4", "--seeds", "0", "--max-iter", "5", "--batch", "2", "--methods", "M2", "fusion", "--no-plots"]
RAY = ["--executor", "ray", "--workers", "2"]
TIMES = ("sim_seconds", "sim_cpu_seconds", "plan_seconds")  # wall and CPU times: the only fields that may differ


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance of 2 CPUs for the module; its address for the subprocesses."""
    ray.init(num_cpus=2, include_dashboard=False)
    # The workers import this module's functions by value (they need not find tests/).
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def results(folder: Path) -> dict:
    """The records of a sweep by key, without their times."""
    return {
        (r["task"], r["method"], r["seed"], r["trial"]): {k: v for k, v in r.items() if k not in TIMES}
        for r in lines(folder / "trials.jsonl")
    }


def test_panda_trials_on_ray_give_the_local_plans_and_verdicts_bit_for_bit(cluster, tmp_path, capsys):
    argv = ["--objects", "rubiks_cube", "--methods", "M1", "--trials", "2", "--no-figures"]
    table1.main([*argv, "--out", str(tmp_path / "local")])
    shutil.copytree(tmp_path / "local" / "demos", tmp_path / "ray" / "demos")  # taught once
    table1.main([*argv, *RAY, "--out", str(tmp_path / "ray")])
    local, remote = results(tmp_path / "local"), results(tmp_path / "ray")
    assert len(local) == 2 and remote == local  # verdicts, costs and the physics' details
    assert (tmp_path / "ray" / "summary.json").read_bytes() == (tmp_path / "local" / "summary.json").read_bytes()
    a, b = (load_plans(tmp_path / f / "plans" / "rubiks_cube__M1.npz")[0] for f in ("local", "ray"))
    assert a.states.equal(b.states) and a.cost.equal(b.cost)
    # The command line's execute on Ray: the verdicts of the sweep, in the plan file's order.
    plan_file = tmp_path / "ray" / "plans" / "rubiks_cube__M1.npz"
    capsys.readouterr()
    assert cli.main(["execute", str(plan_file), "--object", "rubiks_cube", *RAY]) == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("plan ")]
    trials = load_plans(plan_file)[1].tolist()
    expected = ["success" if local[("rubiks_cube", "M1", 0, t)]["success"] else "failed" for t in trials]
    assert [line.split(": ")[1].split(" ")[0] for line in printed] == expected


class DyingCell:
    """Three trials, planned as nothing; trial 1 kills its worker (SIGKILL) the first time it runs."""

    label = "dying"

    def __init__(self, marker: Path):
        self.marker = marker

    def __len__(self) -> int:
        return 3

    def plan(self) -> None:
        return None

    def jobs(self, planned: None, seconds: float) -> list:
        fields = {"task": "t", "method": "m", "seed": 0}
        return [({**fields, "trial": i}, (dies_once, (self.marker, i))) for i in range(3)]


def dies_once(job: tuple[Path, int]) -> dict:
    marker, trial = job
    if trial == 1 and not marker.exists():
        marker.write_text(str(os.getpid()))
        time.sleep(0.5)  # mid-trial: the other worker's trials are under way
        os.kill(os.getpid(), signal.SIGKILL)
    return {"success": True, "pid": os.getpid()}


def test_a_worker_killed_mid_trial_loses_and_repeats_nothing(cluster, tmp_path):
    log = TrialLog(tmp_path)
    run_sweep([DyingCell(tmp_path / "killed")], log, ExecutorOptions("ray", 2))
    killed = int((tmp_path / "killed").read_text())
    records = lines(tmp_path / "trials.jsonl")
    assert sorted(r["trial"] for r in records) == [0, 1, 2]  # each exactly once
    retried = next(r for r in records if r["trial"] == 1)
    assert retried["pid"] != killed  # run again, by the restarted worker


def test_a_planar_sweep_on_ray_its_driver_killed_and_resumed_gives_the_local_results_bit_for_bit(cluster, tmp_path):
    argv = [*PLANAR, "--trials", "4", "--batch", "1"]
    planar_grasp.main([*argv, "--out", str(tmp_path / "local")])  # this process, one thread
    process = subprocess.Popen(
        [sys.executable, "-m", "experiments.planar_grasp", *argv, *RAY, "--ray-address", cluster]
        + ["--out", str(tmp_path / "ray")],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    log = tmp_path / "ray" / "trials.jsonl"
    deadline = time.monotonic() + 600  # generous: a loaded machine starts Ray and plans slowly
    while time.monotonic() < deadline and process.poll() is None:
        if log.exists() and log.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.02)
    assert process.poll() is None, "the sweep ended before it could be killed"
    assert log.exists(), "the sweep logged no trial within the deadline"
    process.send_signal(signal.SIGKILL)
    process.wait()
    before = log.read_bytes()
    assert 3 <= before.count(b"\n") < 8
    planar_grasp.main([*argv, *RAY, "--out", str(tmp_path / "ray")])  # its actors gone with it: the 2 CPUs free
    assert log.read_bytes().startswith(before[: before.rfind(b"\n") + 1])  # the logged trials kept as they were
    keys = [(r["method"], r["trial"]) for r in lines(log)]
    assert sorted(keys) == sorted((m, i) for m in ("M2", "fusion") for i in range(4))  # each exactly once
    assert results(tmp_path / "ray") == results(tmp_path / "local")  # costs as floats, equal to the last bit
    assert (tmp_path / "ray" / "summary.json").read_bytes() == (tmp_path / "local" / "summary.json").read_bytes()


def test_an_unreachable_ray_address_fails_fast_naming_the_option(tmp_path):
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "experiments.planar_grasp", *PLANAR, *RAY, "--ray-address", "127.0.0.1:1"]
        + ["--out", str(tmp_path)],
        cwd=ROOT,
        env={k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0 and time.monotonic() - started < 60
    assert "--ray-address 127.0.0.1:1: no Ray head answers there" in done.stderr
    assert not (tmp_path / "trials.jsonl").exists()  # refused before any work
    with pytest.raises(ValueError, match=r"--ray-address: got 'head'; give host:port"):
        _probe("head")


def test_more_workers_than_the_clusters_cpus_are_refused(cluster):
    with pytest.raises(ValueError, match=r"--workers 3: the Ray cluster has 2 CPUs"):
        ExecutorOptions("ray", 3).open()
