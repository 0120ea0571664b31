"""Smoke run of the iLQR benchmark script (no timing thresholds: times only have to be sane)."""

import json

import pytest

from scripts import benchmark_ilqr

SPLIT = ("jacobian", "solve", "line_search", "other")


def test_quick_benchmark_writes_a_consistent_report(tmp_path, capsys):
    out = tmp_path / "bench.json"
    report = benchmark_ilqr.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved == json.loads(json.dumps(report))
    assert set(saved) == {"config", "machine", "runs", "peers", "targets", "notes"}
    assert {"torch", "threads", "cpu_count"} <= set(saved["machine"])
    assert saved["machine"]["threads"] >= 1

    runs = saved["runs"]
    main = benchmark_ilqr.MAIN
    assert main in ("riccati", "cyclic")
    sizes = saved["config"]["batch_sizes"]
    assert {(r["solver"], r["problem"], r["mode"], r["batch_size"]) for r in runs} == {
        (s, "cartesian", m, b) for s in ("dense", "riccati", "cyclic") for m in ("batched", "loop") for b in sizes
    } | {(main, name, "batched", 2) for name in ("selected", "fusion")} | {(main, "lean", "batched", b) for b in sizes}
    for run in runs:
        assert run["wall_s"] > 0 and run["per_problem_s"] > 0
        assert set(run["timings"]) == set(SPLIT)
        assert all(run["timings"][k] >= 0 for k in SPLIT) and run["timings"]["jacobian"] > 0
        assert sum(run["timings"].values()) == pytest.approx(run["wall_s"], rel=0.1, abs=0.02)
        # early_stop=False: every problem runs exactly the requested iterations, none fails.
        assert run["exact_iterations"] and run["iterations"] == saved["config"]["iterations"]
        assert set(run["reasons"]) == {"max_iter"}
        if run["mode"] == "loop":
            assert run["max_abs_u_difference_to_batched"] < 1e-8

    assert saved["peers"] == []  # --quick runs no peer
    assert len(saved["targets"]) == 8
    for target in saved["targets"]:
        assert target["status"] == "n/a"  # the quick setting is not the target's
        assert target["value"] is None or target["value"] >= 0
    assert [t["name"].split()[0] for t in saved["targets"][-2:]] == ["riccati", "cyclic"]
    assert all(t["value"] < 1e-8 for t in saved["targets"][-2:])  # their steps equal the dense one
    printed = capsys.readouterr().out
    assert (
        "per prob." in printed
        and "riccati vs dense" in printed
        and "cyclic vs dense" in printed
        and "numpy reference" in printed
    )


def test_mpc_benchmark_times_every_re_solve_of_the_batch(tmp_path, capsys, chips_can_demos):
    from scripts import benchmark_mpc

    out = tmp_path / "mpc.json"
    report = benchmark_mpc.main(
        ["--batch", "2", "--methods", "M1", "--period", "5", "--demos", str(chips_can_demos.parent), "--out", str(out)]
    )
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    (row,) = report["rows"]
    assert row["method"] == "M1" and row["batch"] == 2
    assert row["solves"] == 20  # steps 0, 5, .., 95 of the can's 100
    assert row["period_s"] == pytest.approx(0.25)  # 5 steps of 0.05 s
    assert 0 < row["median_s"] <= row["p95_s"] <= row["max_s"] and 0 < row["cpu_median_s"] <= row["cpu_max_s"]
    assert row["real_time"] == (row["max_s"] < row["period_s"])
    assert "converged" in row["status"] or "max_iter" in row["status"]
    assert "M1" in capsys.readouterr().out


def test_mpc_benchmark_refuses_a_bad_option():
    from scripts import benchmark_mpc

    with pytest.raises(SystemExit, match="--methods"):
        benchmark_mpc.main(["--methods", "M9"])
