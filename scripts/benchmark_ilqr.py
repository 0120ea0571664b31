"""Wall time of the batched Gauss-Newton iLQR on Panda pose tracking (DESIGN.md, "Optimal control").

The problem: the Franka Panda (D = 7 joints, end link ``panda_hand``) tracks a Cartesian pose
trajectory (``Cartesian3D``, R^3 x S^3) for T steps. The references are the forward kinematics
of a minimum-jerk joint-space path from a start to a goal configuration; each problem starts
from its own random configuration near the start (seeded, inside the joint limits). Residuals
count from step ``--start`` on (the paper switches references on at the 20th step), joint
limits enter as residuals. Every solve runs exactly ``--iterations`` Gauss-Newton iterations
(``ilqr(..., early_stop=False)``), for each solver (``dense``: the (DT x DT) Cholesky solve of
eq. 8; ``riccati``: the O(T D^3) recursion), once batched over B problems and once one problem
at a time (B = 1 solves; ``--loop-max`` caps how many are looped, the rest is extrapolated
from their mean time and marked so). The time split comes from ``ilqr(..., timings=...)``.

    python -m scripts.benchmark_ilqr                      # B in {1, 10, 50, 200}, T = 100, 20 iterations
    python -m scripts.benchmark_ilqr --quick --out /tmp/bench.json   # a smoke run of a few seconds

Targets, as ratios measured in the same run (Riccati solver for the batching targets):
batched B = 50 per problem >= 10x faster than the loop of B = 1 solves; Riccati >= 5x faster
than dense at T = 100 (B = 50); 50 problems of 20 iterations in < 2 s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import torch

from torchgeom import Cartesian3D, Panda, PoseResidual, ilqr

F64 = torch.float64
SPLIT = ("jacobian", "solve", "line_search", "other")  # "gains" is off: compute_gains=False
Q_START = (0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8)
Q_GOAL = (0.8, 0.3, 0.2, -1.5, 0.1, 1.9, 0.4)
TARGET_B, TARGET_T, TARGET_ITERATIONS = 50, 100, 20


class Benchmark:
    """The tracking problem of the module docstring, and solves of its first B problems."""

    def __init__(self, horizon: int, n_problems: int, args: argparse.Namespace, device: torch.device):
        self.horizon, self.args = horizon, args
        self.robot = Panda()
        lower, upper = (x.to(device) for x in self.robot.joint_limits)
        self.limits = (lower, upper)
        like = dict(dtype=F64, device=device)
        start, goal = torch.tensor(Q_START, **like), torch.tensor(Q_GOAL, **like)
        s = torch.linspace(0, 1, horizon + 1, **like)[1:, None]  # q_1 .. q_T
        path = start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (goal - start)  # minimum jerk
        system = Cartesian3D()
        means = system.encode(*self.robot.fk(path))  # (T, 7)
        self.residual = PoseResidual(self.robot, system, means)
        weights = torch.tensor([args.position_weight] * 3 + [args.rotation_weight] * 3, **like)
        self.precision = torch.diag(weights).expand(horizon, 6, 6)
        g = torch.Generator().manual_seed(args.seed)
        noise = 2 * torch.rand(n_problems, 7, generator=g, dtype=F64) - 1
        margin = 0.05
        self.q0 = torch.minimum(torch.maximum(start + args.spread * noise.to(device), lower + margin), upper - margin)

    def solve(self, q0: torch.Tensor, solver: str, iterations: int) -> tuple[float, dict[str, float], object]:
        """One ``ilqr`` call: wall seconds, its time split and its result."""
        timings: dict[str, float] = {}
        if q0.is_cuda:
            torch.cuda.synchronize(q0.device)
        begin = time.perf_counter()
        result = ilqr(self.residual, q0, self.horizon, self.args.dt, self.args.control_weight, self.precision,
                      start=self.args.start, joint_limits=self.limits, max_iter=iterations,
                      solver=solver, compute_gains=False, early_stop=False, timings=timings)
        if q0.is_cuda:
            torch.cuda.synchronize(q0.device)
        wall = time.perf_counter() - begin
        timings.pop("gains", None)
        return wall, timings, result

    def fastest(self, q0: torch.Tensor, solver: str, iterations: int) -> tuple[float, dict[str, float], object]:
        """The fastest of ``--repeats`` calls of :meth:`solve` (the least disturbed by other load)."""
        return min((self.solve(q0, solver, iterations) for _ in range(self.args.repeats)), key=lambda run: run[0])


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
    return {"name": name, "value": value if measured else None, "target": goal,
            "comparison": ">=" if higher_is_better else "<",
            "status": status, "detail": detail}


def _row(run: dict) -> str:
    t = run["timings"]
    wall = run["wall_s"]
    share = "  ".join(f"{t[k]:8.3f} ({100 * t[k] / wall:3.0f}%)" for k in SPLIT)
    mode = run["mode"] if run["mode"] == "batched" else f"loop {run['problems_timed']}/{run['batch_size']}"
    mark = "*" if run["extrapolated"] else " "
    return (f"{run['solver']:8s} {mode:12s} {run['batch_size']:5d} {wall:10.3f}{mark} {run['per_problem_s']:10.4f}  "
            f"{share}  {run['iterations']:4d}")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 10, 50, 200],
                        help="B values (default 1 10 50 200)")
    parser.add_argument("--horizon", type=int, default=TARGET_T, help="T (default 100)")
    parser.add_argument("--iterations", type=int, default=TARGET_ITERATIONS,
                        help="Gauss-Newton iterations per solve (default 20)")
    parser.add_argument("--solvers", nargs="+", choices=("dense", "riccati"), default=["dense", "riccati"])
    parser.add_argument("--loop-max", type=int, default=10,
                        help="at most this many problems are solved one at a time; the loop time of larger B is "
                             "extrapolated from their mean (default 10)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="solves per setting (each batch, each looped problem); the fastest is kept (default 1)")
    parser.add_argument("--dt", type=float, default=0.05, help="integrator time step in s (default 0.05)")
    parser.add_argument("--start", type=int, default=20, help="residuals count from this step on (default 20)")
    parser.add_argument("--control-weight", type=float, default=1e-2, help="R = this times I (default 1e-2)")
    parser.add_argument("--position-weight", type=float, default=1e3,
                        help="precision of the position residual (default 1e3)")
    parser.add_argument("--rotation-weight", type=float, default=1e2,
                        help="precision of the rotation residual (default 1e2)")
    parser.add_argument("--spread", type=float, default=0.5,
                        help="initial states: start + U(-spread, spread) rad (default 0.5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: torch's default for this machine)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark_ilqr.json"), help="JSON output file")
    parser.add_argument("--quick", action="store_true",
                        help="smoke configuration: B in {1, 2}, T = 10, 2 iterations, start 2, loop 2")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_sizes, args.horizon, args.iterations, args.start = [1, 2], 10, 2, 2
        args.loop_max, args.repeats = 2, 1
    for name in ("horizon", "iterations", "loop_max", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0 <= args.start < args.horizon:
        parser.error(f"--start must lie in [0, {args.horizon}) (the horizon), got {args.start}")
    if min(args.batch_sizes) < 1:
        parser.error(f"--batch-sizes must be >= 1, got {args.batch_sizes}")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    sizes = sorted(set(args.batch_sizes))
    n_loop = min(max(sizes), args.loop_max)

    machine = {
        "torch": torch.__version__, "threads": torch.get_num_threads(),
        "interop_threads": torch.get_num_interop_threads(),
        "cpu_count": os.cpu_count(), "platform": platform.platform(), "processor": platform.processor(),
        "python": platform.python_version(), "device": str(device),
        "loadavg_before": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    if device.type == "cuda":
        machine["gpu"] = torch.cuda.get_device_name(device)
    print(f"torch {machine['torch']}, {machine['threads']} threads, {machine['cpu_count']} CPUs, device {device}, "
          f"load average {machine['loadavg_before']}")
    print(f"Panda pose tracking (Cartesian3D), T = {args.horizon}, D = 7, {args.iterations} Gauss-Newton iterations "
          f"per solve (no early stop), B in {sizes}")

    bench = Benchmark(args.horizon, max(sizes), args, device)
    runs: list[dict] = []
    for solver in args.solvers:
        bench.solve(bench.q0[:1], solver, 1)  # warm-up: caches, lazy initialisation
        single = [bench.fastest(bench.q0[i : i + 1], solver, args.iterations) for i in range(n_loop)]
        for B in sizes:
            wall, timings, result = bench.fastest(bench.q0[:B], solver, args.iterations)
            runs.append({"solver": solver, "mode": "batched", "batch_size": B, "problems_timed": B,
                         "extrapolated": False, "wall_s": wall, "per_problem_s": wall / B,
                         "timings": {k: timings[k] for k in SPLIT}, **_summary([result], args.iterations)})
            n = min(B, n_loop)
            scale = B / n
            loop_u = torch.cat([r.u for _, _, r in single[:n]])
            runs.append({"solver": solver, "mode": "loop", "batch_size": B, "problems_timed": n,
                         "extrapolated": n < B, "wall_s": scale * sum(w for w, _, _ in single[:n]),
                         "per_problem_s": sum(w for w, _, _ in single[:n]) / n,
                         "timings": {k: scale * sum(t[k] for _, t, _ in single[:n]) for k in SPLIT},
                         "max_abs_u_difference_to_batched": float((loop_u - result.u[:n]).abs().max()),
                         **_summary([r for _, _, r in single[:n]], args.iterations)})
            print(f"  {solver} B = {B}: batched {wall:.3f} s, loop {runs[-1]['wall_s']:.3f} s"
                  f"{' (extrapolated)' if n < B else ''}", flush=True)

    header = (f"{'solver':8s} {'mode':12s} {'B':>5s} {'wall [s]':>11s} {'per prob.':>10s}  "
              + "  ".join(f"{k:>15s}" for k in SPLIT) + f"  {'iter':>4s}")
    print()
    print(header)
    print("-" * len(header))
    for run in runs:
        print(_row(run))
    print(f"* extrapolated: loop times of B > {n_loop} are B x the mean of the first {n_loop} single solves; "
          "split columns: seconds (share of wall)")

    def find(solver: str, mode: str, B: int) -> dict | None:
        return next((r for r in runs if (r["solver"], r["mode"], r["batch_size"]) == (solver, mode, B)), None)

    B_t = TARGET_B if TARGET_B in sizes else max(sizes)
    full = B_t == TARGET_B and args.horizon == TARGET_T and args.iterations == TARGET_ITERATIONS
    nan = float("nan")
    ric_b, ric_l, den_b = find("riccati", "batched", B_t), find("riccati", "loop", B_t), find("dense", "batched", B_t)
    targets = [
        _target(f"batched B={B_t} vs loop of B=1 solves, per problem (riccati)",
                ric_l["per_problem_s"] / ric_b["per_problem_s"] if ric_b and ric_l else nan, 10.0, True, full,
                "loop per-problem time / batched per-problem time"),
        _target(f"riccati vs dense at T={args.horizon}, whole solve (B={B_t})",
                den_b["wall_s"] / ric_b["wall_s"] if ric_b and den_b else nan, 5.0, True, full,
                "dense wall / riccati wall"),
        _target(f"riccati vs dense at T={args.horizon}, linear solve only (B={B_t})",
                den_b["timings"]["solve"] / ric_b["timings"]["solve"] if ric_b and den_b else nan, 5.0, True, full,
                "dense 'solve' seconds / riccati 'solve' seconds"),
        _target(f"{B_t} Panda problems, {args.iterations} iterations, wall time [s] (riccati, batched)",
                ric_b["wall_s"] if ric_b else nan, 2.0, False, full, "seconds"),
    ]
    print()
    for t in targets:
        value = "not measured" if t["value"] is None else f"{t['value']:.3g}"
        print(f"{t['status']:4s}  {t['name']}: {value} (target {t['comparison']} {t['target']:g})")
    if not full:
        print(f"(targets are judged at B = {TARGET_B}, T = {TARGET_T}, {TARGET_ITERATIONS} iterations; "
              "this configuration differs: n/a)")

    machine["loadavg_after"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    config.update(batch_sizes=sizes, dof=7, loop_problems=n_loop, residual="PoseResidual(Panda, Cartesian3D)",
                  q_start=list(Q_START), q_goal=list(Q_GOAL))
    report = {"config": config, "machine": machine, "runs": runs, "targets": targets}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
