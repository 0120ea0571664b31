"""The executors behind the sweeps (no Ray needed): one interface, the same results in order,
options refused by name, the executor kept out of a log's fingerprint, a summary that does not
depend on the order the workers finished in, a clear message where Ray is asked for but not
installed."""

import argparse
import json
import sys

import pytest

from experiments import planar, planar_grasp
from torchgeom.executors import (
    ExecutorOptions,
    ProcessExecutor,
    SerialExecutor,
    add_executor_arguments,
    executor_options,
    ordered,
)
from torchgeom.trials import TrialLog


def square(x: int) -> int:
    return x * x


@pytest.mark.parametrize("make", [SerialExecutor, lambda: ProcessExecutor(2)], ids=["serial", "processes"])
def test_every_executor_hands_back_each_ticket_once_and_ordered_keeps_the_order(make):
    executor = make()
    try:
        tickets = [executor.submit(square, x) for x in range(5)]
        assert tickets == list(range(5))
        done = dict(executor.next_done() for _ in tickets)
        assert done == {t: t * t for t in tickets}
        assert list(ordered(executor, square, [3, 1, 2])) == [9, 1, 4]
    finally:
        executor.close()


def test_the_serial_executor_runs_each_job_when_its_result_is_asked_for_in_order():
    ran = []
    executor = SerialExecutor()
    for x in (2, 0, 1):
        executor.submit(ran.append, x)
    assert ran == []
    executor.next_done()
    assert ran == [2]


@pytest.mark.parametrize(
    "options, message",
    [
        (dict(executor="slurm"), r"--executor: got 'slurm'; choose from local, ray"),
        (dict(workers=0), r"--workers must be an int >= 1, got 0"),
        (dict(ray_address="head:6379"), r"--ray-address head:6379: only with --executor ray"),
    ],
)
def test_options_are_refused_by_the_flag_that_gave_them(options, message):
    with pytest.raises(ValueError, match=message):
        ExecutorOptions(**options)


def test_the_flags_parse_into_options_and_local_opens_a_pool_only_for_several_workers():
    parser = argparse.ArgumentParser()
    parser.add_argument("--workers", type=int, default=1)
    add_executor_arguments(parser)
    assert executor_options(parser.parse_args([])) == ExecutorOptions("local", 1, None)
    assert isinstance(ExecutorOptions().open(), SerialExecutor)
    pool = ExecutorOptions(workers=2).open()
    assert isinstance(pool, ProcessExecutor) and pool.workers == 2
    pool.close()


def test_the_executor_is_not_part_of_a_planar_sweeps_fingerprint():
    parse = planar.arguments("", "out").parse_args
    local = planar.result_config(parse([]))
    assert planar.result_config(parse(["--workers", "4", "--executor", "ray", "--ray-address", "h:1"])) == local
    assert planar.result_config(parse(["--dt", "0.2"])) != local  # premise: the config does see options


def test_executor_ray_without_ray_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as where it is not installed
    with pytest.raises(ImportError, match=r"--executor ray needs Ray.*pip install 'torchgeom\[ray\]'"):
        planar_grasp.main(["--executor", "ray", "--trials", "1", "--seeds", "0", "--out", str(tmp_path)])
    assert not (tmp_path / "trials.jsonl").exists()  # refused before any work


def test_summary_json_is_the_same_whatever_order_the_trials_finished_in(tmp_path):
    records = [
        {"task": t, "method": m, "seed": s, "trial": i, "success": (i + s) % 3 != 0}
        for t in ("b", "a")
        for m in ("fusion", "M1")
        for s in (10, 2)
        for i in range(3)
    ]
    for name, order in (("forward", records), ("backward", records[::-1])):
        log = TrialLog(tmp_path / name)
        for r in order:
            log.append(r)
        log.summary()
    forward, backward = ((tmp_path / n / "summary.json").read_bytes() for n in ("forward", "backward"))
    assert forward == backward
    assert list(json.loads(forward)) == ["a", "b"] and list(json.loads(forward)["a"]) == ["M1", "fusion"]
    assert list(json.loads(forward)["a"]["M1"]["per_seed"]) == ["2", "10"]  # seeds in numeric order
