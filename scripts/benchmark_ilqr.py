"""Wall time of the batched Gauss-Newton iLQR on Panda pose tracking, with its peers in the same run.

The problem: the Franka Panda (D = 7 joints, end link ``panda_hand``) tracks a Cartesian pose
trajectory (``Cartesian3D``, R^3 x S^3) for T steps. The references are the forward kinematics
of a minimum-jerk joint-space path from a start to a goal configuration; each problem starts
from its own random configuration near the start (seeded, inside the joint limits). Residuals
count from step ``--track-from`` on (the paper switches references on at the 20th step), joint
limits enter as residuals. Every solve runs exactly ``--iterations`` Gauss-Newton iterations
(``ilqr(..., early_stop=False)``), for each solver (``dense``: the (DT x DT) Cholesky solve of
eq. 8, at B <= ``--dense-max``; ``riccati``: the O(T D^3) recursion; ``cyclic``: block cyclic
reduction, log2 T batched levels), once batched over B
problems and once one problem at a time (B = 1 solves; ``--loop-max`` caps how many are looped,
the rest is extrapolated from their mean time and marked so). The time split comes from
``ilqr(..., timings=...)``.

Rows measured in the same process and run:

- ``numpy-rcfs``: the per-problem numpy solver of ``scripts.rcfs_reference`` (the literal
  matrices of eq. 8, as the paper group's RCFS scripts write them; one BLAS thread);
- ``crocoddyl``: FDDP of ``scripts.crocoddyl_reference`` (joint torques of the rigid-body
  dynamics: a different problem on the same references, see there), run in a subprocess so
  that a crash of its binary wheels only skips the row; skipped with a note when missing;
- ``selected`` / ``fusion``: the project on a skill fitted to synthetic demonstrations (six
  approaches around a vertical axis, three systems), B = ``--skill-batch``;
- ``lean``: the project (its default solver, batched) on the numpy reference's own problem, whose residual
  (``scripts.analytic_pose``: position error and SO(3) rotation vector, closed-form Jacobian)
  costs little beside the kinematics: the solver's own share of the time.

    python -m scripts.benchmark_ilqr                       # B in {1, 50, 200, 1200}, T = 100, 20 iterations
    python -m scripts.benchmark_ilqr --quick --out /tmp/bench.json   # a smoke run of a few seconds

Targets, as ratios measured in the same run (the library's default solver): 50 problems of 20 iterations in
< 0.5 s on the Cartesian problem and on the skill's selected and fusion residuals; per problem
>= 100x faster than the numpy reference; 1200 problems in < 10 s; batched B = 50 per problem
>= 10x faster than the loop of B = 1 solves; the Riccati, cyclic and dense steps equal to 1e-8.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from experiments.common import json_options, write_report
from scripts import crocoddyl_reference, rcfs_reference
from scripts.analytic_pose import LeanPoseResidual
from scripts.benchmark_problem import Q_GOAL, Q_START, Benchmark
from torchgeom import Panda, Skill, ilqr, rotations, systems_3d

F64 = torch.float64
SPLIT = ("jacobian", "solve", "line_search", "other")  # "gains" is off: compute_gains=False
TARGET_B, TARGET_T, TARGET_ITERATIONS, TARGET_LARGE_B = 50, 100, 20, 1200
SOLVERS = ("dense", "riccati", "cyclic")
MAIN = inspect.signature(ilqr).parameters["solver"].default  # the solver of the lean, skill and target rows


def skill_problems(robot: Panda, horizon: int, device: torch.device) -> dict[str, tuple]:
    """``strategy -> (residual, precision)`` of a skill fitted to six synthetic approaches
    (around a vertical axis, pointing at it, radius 0.4 -> 0.1 m), object at (0.5, 0, 0.2)."""
    phi = torch.linspace(0, 2 * math.pi, 7, dtype=F64)[:-1, None].expand(6, horizon)
    radial = torch.stack((phi.cos(), phi.sin(), torch.zeros_like(phi)), -1)
    positions = torch.linspace(0.4, 0.1, horizon, dtype=F64)[:, None] * radial
    skill = Skill.fit(positions, rotations.approach_frame(-radial), systems_3d(), n_phases=3)
    obj = torch.tensor([0.5, 0.0, 0.2], dtype=F64, device=device)
    return {name: skill.residual(robot, name, obj) for name in ("selected", "fusion")}


def numpy_reference(bench: Benchmark, n: int, iterations: int) -> dict:
    """Per-problem seconds and final costs of the RCFS-style numpy solver on the first n problems."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # the bench extra is missing: numpy keeps its own thread setting
        threadpool_limits = contextlib.nullcontext
    chain = rcfs_reference.NumpyChain(bench.robot._kernel)
    p_ref, R_ref = (x.cpu().numpy() for x in bench.reference_pose)
    limits = tuple(x.cpu().numpy() for x in bench.limits)
    walls, costs = [], []
    cpu = time.process_time()
    with threadpool_limits(1):  # at 2 threads on a shared machine numpy's LAPACK is ~10x slower
        for q0 in bench.q0[:n].cpu().numpy():
            begin = time.perf_counter()
            _, cost = rcfs_reference.solve(
                chain,
                q0,
                p_ref,
                R_ref,
                bench.weights.cpu().numpy(),
                bench.args.control_weight,
                bench.args.dt,
                bench.args.track_from,
                limits,
                1e3,
                iterations,
            )
            walls.append(time.perf_counter() - begin)
            costs.append(cost)
    return {
        "name": "numpy-rcfs",
        "problems_timed": n,
        "per_problem_s": float(np.mean(walls)),
        "cpu_per_problem_s": (time.process_time() - cpu) / n,
        "final_cost_mean": float(np.mean(costs)),
        "first_cost": costs[0],
        "note": "numpy, one problem at a time, literal eq. 8 matrices, the lean problem",
    }


def crocoddyl_row(args: argparse.Namespace, n: int) -> dict:
    """Crocoddyl's FDDP per problem, in a subprocess (``python -m scripts.crocoddyl_reference``)."""
    missing = crocoddyl_reference.available()
    if missing is not None:
        return {"name": "crocoddyl", "skipped": missing}
    command = [
        sys.executable,
        "-m",
        "scripts.crocoddyl_reference",
        "--problems",
        str(n),
        "--iterations",
        str(args.iterations),
        "--horizon",
        str(args.horizon),
        "--seed",
        str(args.seed),
    ]
    command += [
        f"--{k.replace('_', '-')}={getattr(args, k)}"
        for k in ("dt", "track_from", "control_weight", "position_weight", "rotation_weight", "spread")
    ]
    done = subprocess.run(command, capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"name": "crocoddyl", "skipped": f"crashed (exit {done.returncode}): {last}"}
    return {"name": "crocoddyl", **json.loads(done.stdout.strip().splitlines()[-1])}


def _summary(results: list, iterations: int) -> dict:
    """Iteration counts and outcomes of one or more results."""
    reasons: dict[str, int] = {}
    for result in results:
        for why in result.reason:
            reasons[why] = reasons.get(why, 0) + 1
    accepted = torch.cat([r.iterations for r in results]).to(F64)
    cost = torch.cat([r.cost for r in results])
    return {
        "iterations": min(int(r.cost_history.shape[0] - 1) for r in results),
        "exact_iterations": all(r.cost_history.shape[0] - 1 == iterations for r in results),
        "accepted_steps_mean": float(accepted.mean()),
        "reasons": reasons,
        "final_cost_mean": float(cost.mean()),
    }


def _target(name: str, value: float, goal: float, higher_is_better: bool, applicable: bool, detail: str) -> dict:
    """One target line; ``value`` NaN (a solver or size not run) becomes None, status "n/a"."""
    measured = math.isfinite(value)
    ok = value >= goal if higher_is_better else value < goal
    status = ("PASS" if ok else "MISS") if applicable and measured else "n/a"
    return {
        "name": name,
        "value": value if measured else None,
        "target": goal,
        "comparison": ">=" if higher_is_better else "<",
        "status": status,
        "detail": detail,
    }


def _row(run: dict) -> str:
    t = run["timings"]
    wall = run["wall_s"]
    share = "  ".join(f"{t[k]:8.3f} ({100 * t[k] / wall:3.0f}%)" for k in SPLIT)
    mode = run["mode"] if run["mode"] == "batched" else f"loop {run['problems_timed']}/{run['batch_size']}"
    mark = "*" if run["extrapolated"] else " "
    return (
        f"{run['solver']:8s} {run['problem']:9s} {mode:12s} {run['batch_size']:5d} {wall:10.3f}{mark} "
        f"{run['cpu_s']:8.3f} {run['per_problem_s']:10.4f}  {share}  {run['iterations']:4d} "
        f"{run['final_cost_mean']:10.4g}"
    )


def _batched(solver: str, problem: str, B: int, wall: float, timings: dict, result, iterations: int) -> dict:
    return {
        "solver": solver,
        "problem": problem,
        "mode": "batched",
        "batch_size": B,
        "problems_timed": B,
        "extrapolated": False,
        "wall_s": wall,
        "per_problem_s": wall / B,
        "cpu_s": timings["cpu"],
        "timings": {k: timings[k] for k in SPLIT},
        **_summary([result], iterations),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--batch-sizes", type=int, nargs="+", default=[1, 50, 200, 1200], help="B values (default 1 50 200 1200)"
    )
    parser.add_argument("--horizon", type=int, default=TARGET_T, help="T (default 100)")
    parser.add_argument(
        "--iterations", type=int, default=TARGET_ITERATIONS, help="Gauss-Newton iterations per solve (default 20)"
    )
    parser.add_argument(
        "--solvers",
        nargs="+",
        choices=SOLVERS,
        default=list(SOLVERS),
        help=f"default: all; the lean and skill rows and the targets use the library's default, {MAIN!r}",
    )
    parser.add_argument(
        "--dense-max",
        type=int,
        default=1,
        help="the dense solver is timed at B <= this only (its system is (B, 700, 700); default 1); "
        "its first step is compared with the others' at B = 50 whatever this is",
    )
    parser.add_argument(
        "--loop-max",
        type=int,
        default=3,
        help="at most this many problems are solved one at a time; the loop time of larger B is "
        "extrapolated from their mean (default 3)",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="solves per setting (each batch, each looped problem); the fastest is kept (default 1)",
    )
    parser.add_argument(
        "--numpy-problems", type=int, default=1, help="problems timed with the numpy reference (0: skip; default 1)"
    )
    parser.add_argument(
        "--crocoddyl-problems", type=int, default=3, help="problems timed with Crocoddyl (0: skip; default 3)"
    )
    parser.add_argument("--skill-batch", type=int, default=TARGET_B, help="B of the skill rows (0: skip; default 50)")
    parser.add_argument("--dt", type=float, default=0.05, help="integrator time step in s (default 0.05)")
    parser.add_argument("--track-from", type=int, default=20, help="residuals count from this step on (default 20)")
    parser.add_argument("--control-weight", type=float, default=1e-2, help="R = this times I (default 1e-2)")
    parser.add_argument(
        "--position-weight", type=float, default=1e3, help="precision of the position residual (default 1e3)"
    )
    parser.add_argument(
        "--rotation-weight", type=float, default=1e2, help="precision of the rotation residual (default 1e2)"
    )
    parser.add_argument(
        "--spread", type=float, default=0.5, help="initial states: start + U(-spread, spread) rad (default 0.5)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1, ilqr's own default)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark_ilqr.json"), help="JSON output file")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke configuration: B in {1, 2}, T = 10, 2 iterations, start 2, loop 2, skill B 2, no peers",
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_sizes, args.horizon, args.iterations, args.track_from = [1, 2], 10, 2, 2
        args.loop_max, args.repeats, args.skill_batch, args.dense_max = 2, 1, 2, 2
        args.numpy_problems = args.crocoddyl_problems = 0
    for name in ("horizon", "iterations", "loop_max", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("numpy_problems", "crocoddyl_problems", "skill_batch", "dense_max"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not 0 <= args.track_from < args.horizon:
        parser.error(f"--track-from must lie in [0, {args.horizon}) (the horizon), got {args.track_from}")
    if min(args.batch_sizes) < 1:
        parser.error(f"--batch-sizes must be >= 1, got {args.batch_sizes}")
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    sizes = sorted(set(args.batch_sizes))
    n_loop = min(max(sizes), args.loop_max)

    machine = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "interop_threads": torch.get_num_interop_threads(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        "device": str(device),
        "loadavg_before": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    if device.type == "cuda":
        machine["gpu"] = torch.cuda.get_device_name(device)
    print(
        f"torch {machine['torch']}, {machine['threads']} threads, {machine['cpu_count']} CPUs, device {device}, "
        f"load average {machine['loadavg_before']}"
    )
    print(
        f"Panda pose tracking (Cartesian3D), T = {args.horizon}, D = 7, {args.iterations} Gauss-Newton iterations "
        f"per solve (no early stop), B in {sizes}"
    )

    bench = Benchmark(args.horizon, max(sizes + [args.skill_batch]), args, device)
    runs: list[dict] = []
    plans: dict[str, torch.Tensor] = {}
    # The solvers take turns at each size (and each looped problem), so that a change in the
    # machine's load during the run falls on all of them alike.
    timed = [solver for solver in args.solvers if solver != "dense" or min(sizes) <= args.dense_max]
    for solver in timed:
        bench.solve(bench.q0[:1], solver, 1)  # warm-up: caches, lazy initialisation
    singles = {solver: [] for solver in timed}
    for i in range(n_loop):
        for solver in timed:
            singles[solver].append(bench.fastest(bench.q0[i : i + 1], solver, args.iterations))
    for B in sizes:
        for solver in timed:
            if solver == "dense" and B > args.dense_max:
                continue
            single = singles[solver]
            wall, timings, result = bench.fastest(bench.q0[:B], solver, args.iterations)
            runs.append(_batched(solver, "cartesian", B, wall, timings, result, args.iterations))
            n = min(B, n_loop)
            scale = B / n
            loop_u = torch.cat([r.u for _, _, r in single[:n]])
            runs.append(
                {
                    "solver": solver,
                    "problem": "cartesian",
                    "mode": "loop",
                    "batch_size": B,
                    "problems_timed": n,
                    "extrapolated": n < B,
                    "wall_s": scale * sum(w for w, _, _ in single[:n]),
                    "per_problem_s": sum(w for w, _, _ in single[:n]) / n,
                    "cpu_s": scale * sum(t["cpu"] for _, t, _ in single[:n]),
                    "timings": {k: scale * sum(t[k] for _, t, _ in single[:n]) for k in SPLIT},
                    "max_abs_u_difference_to_batched": float((loop_u - result.u[:n]).abs().max()),
                    **_summary([r for _, _, r in single[:n]], args.iterations),
                }
            )
            print(
                f"  {solver} B = {B}: batched {wall:.3f} s, loop {runs[-1]['wall_s']:.3f} s"
                f"{' (extrapolated)' if n < B else ''}",
                flush=True,
            )
    if "dense" in args.solvers and len(args.solvers) > 1:  # the first Gauss-Newton step of the same problems
        B = min(TARGET_B, max(sizes))
        plans = {solver: bench.solve(bench.q0[:B], solver, 1)[2].u for solver in args.solvers}
    if MAIN in args.solvers:
        lean = LeanPoseResidual(bench.robot, *bench.reference_pose)
        bench.solve(bench.q0[:1], MAIN, 1, residual=lean)
        for B in sizes:
            wall, timings, result = bench.fastest(bench.q0[:B], MAIN, args.iterations, residual=lean)
            runs.append(_batched(MAIN, "lean", B, wall, timings, result, args.iterations))
            if B == 1:
                lean_cost = float(result.cost[0])
            print(f"  {MAIN} lean B = {B}: batched {wall:.3f} s", flush=True)
    if args.skill_batch and MAIN in args.solvers:
        for name, (residual, precision) in skill_problems(bench.robot, args.horizon, device).items():
            q0 = bench.q0[: args.skill_batch]
            bench.solve(q0[:1], MAIN, 1, residual=residual.take(torch.tensor([0])), precision=precision)
            wall, timings, result = bench.fastest(q0, MAIN, args.iterations, residual=residual, precision=precision)
            runs.append(_batched(MAIN, name, args.skill_batch, wall, timings, result, args.iterations))
            print(f"  {MAIN} {name} B = {args.skill_batch}: batched {wall:.3f} s", flush=True)

    peers = []
    if args.numpy_problems:
        peers.append(numpy_reference(bench, args.numpy_problems, args.iterations))
    if args.crocoddyl_problems:
        peers.append(crocoddyl_row(args, args.crocoddyl_problems))

    header = (
        f"{'solver':8s} {'problem':9s} {'mode':12s} {'B':>5s} {'wall [s]':>11s} {'cpu [s]':>8s} {'per prob.':>10s}  "
        + "  ".join(f"{k:>15s}" for k in SPLIT)
        + f"  {'iter':>4s} {'cost mean':>10s}"
    )
    print()
    print(header)
    print("-" * len(header))
    for run in runs:
        print(_row(run))
    for peer in peers:
        if "skipped" in peer:
            print(f"{peer['name']:18s} skipped: {peer['skipped']}")
        else:
            print(
                f"{peer['name']:18s} {'per problem':12s} {peer['problems_timed']:5d} {peer['per_problem_s']:10.3f}  "
                f"{peer['cpu_per_problem_s']:8.3f} {peer['per_problem_s']:10.4f}  cost mean {peer['final_cost_mean']:.4g}"
                f"  ({peer['note']})"
            )
    print(
        f"* extrapolated: loop times of B > {n_loop} are B x the mean of the first {n_loop} single solves; "
        "split columns: seconds (share of wall); cpu: the process's CPU seconds (peers: per problem)"
    )

    def find(solver: str, mode: str, B: int, problem: str = "cartesian") -> dict | None:
        return next(
            (r for r in runs if (r["solver"], r["mode"], r["batch_size"], r["problem"]) == (solver, mode, B, problem)),
            None,
        )

    full = args.horizon == TARGET_T and args.iterations == TARGET_ITERATIONS
    nan = float("nan")
    ric_b, ric_l = find(MAIN, "batched", TARGET_B), find(MAIN, "loop", TARGET_B)
    large = find(MAIN, "batched", TARGET_LARGE_B)
    numpy_row = next((p for p in peers if p["name"] == "numpy-rcfs"), None)
    targets = [
        _target(
            f"{TARGET_B} Panda problems, {args.iterations} iterations, wall time [s] ({MAIN}, batched)",
            ric_b["wall_s"] if ric_b else nan,
            0.5,
            False,
            full,
            "seconds",
        ),
    ]
    for name in ("selected", "fusion"):
        row = find(MAIN, "batched", TARGET_B, name)
        targets.append(
            _target(
                f"{TARGET_B} problems on a skill's {name} residual, wall time [s]",
                row["wall_s"] if row else nan,
                0.5,
                False,
                full,
                "seconds",
            )
        )
    targets += [
        _target(
            f"per problem vs the numpy reference ({MAIN}, B={TARGET_B})",
            numpy_row["per_problem_s"] / ric_b["per_problem_s"] if ric_b and numpy_row else nan,
            100.0,
            True,
            full,
            "numpy per-problem time / batched per-problem time",
        ),
        _target(
            f"{TARGET_LARGE_B} Panda problems, wall time [s] ({MAIN}, batched)",
            large["wall_s"] if large else nan,
            10.0,
            False,
            full,
            "seconds",
        ),
        _target(
            f"batched B={TARGET_B} vs loop of B=1 solves, per problem ({MAIN})",
            ric_l["per_problem_s"] / ric_b["per_problem_s"] if ric_b and ric_l else nan,
            10.0,
            True,
            full,
            "loop per-problem time / batched per-problem time",
        ),
    ]
    targets += [
        _target(
            f"{solver} vs dense first step, max |u difference|",
            float((plans[solver] - plans["dense"]).abs().max()) if plans else nan,
            1e-8,
            False,
            full,
            "one Gauss-Newton iteration from zero commands, the same B problems",
        )
        for solver in SOLVERS
        if solver != "dense" and solver in args.solvers
    ]
    lean_50, lean_large = find(MAIN, "batched", TARGET_B, "lean"), find(MAIN, "batched", TARGET_LARGE_B, "lean")
    notes = [
        _target(
            f"(lean residual) {TARGET_B} problems, wall time [s]",
            lean_50["wall_s"] if lean_50 else nan,
            0.5,
            False,
            full,
            "seconds, the numpy reference's problem",
        ),
        _target(
            f"(lean residual) {TARGET_LARGE_B} problems, wall time [s]",
            lean_large["wall_s"] if lean_large else nan,
            10.0,
            False,
            full,
            "seconds",
        ),
        _target(
            f"(lean residual) per problem vs the numpy reference, the same problem (B={TARGET_B})",
            numpy_row["per_problem_s"] / lean_50["per_problem_s"] if lean_50 and numpy_row else nan,
            100.0,
            True,
            full,
            "numpy per-problem time / batched per-problem time",
        ),
    ]
    print()
    for t in targets + notes:
        value = "not measured" if t["value"] is None else f"{t['value']:.3g}"
        print(f"{t['status']:4s}  {t['name']}: {value} (target {t['comparison']} {t['target']:g})")
    if numpy_row and MAIN in args.solvers and 1 in sizes:
        print(
            f"same problem, problem 0: numpy final cost {numpy_row['first_cost']:.6g}, project (lean) {lean_cost:.6g}"
        )
    if not full:
        print(
            f"(targets are judged at T = {TARGET_T}, {TARGET_ITERATIONS} iterations; this configuration differs: n/a)"
        )

    machine["loadavg_after"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    print(f"load average after: {machine['loadavg_after']}")
    config = json_options(args)
    config.update(
        batch_sizes=sizes,
        dof=7,
        loop_problems=n_loop,
        residual="PoseResidual(Panda, Cartesian3D)",
        q_start=list(Q_START),
        q_goal=list(Q_GOAL),
    )
    report = {"config": config, "machine": machine, "runs": runs, "peers": peers, "targets": targets, "notes": notes}
    write_report(args.out, report)
    return report


if __name__ == "__main__":
    main()
