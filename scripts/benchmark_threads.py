"""Wall and CPU seconds of ``ilqr`` at 1 and 2 torch threads on the solver benchmark's problem.

    python -m scripts.benchmark_threads

B = 1 (20 iterations), 50 (5) and 1200 (2), each setting run twice in alternation (the
machine's load drifts), ``early_stop=False``; the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from scripts.benchmark_problem import Benchmark
from torchgeom import ilqr

SIZES = ((1, 20), (50, 5), (1200, 2))


def main() -> list[tuple]:
    args = argparse.Namespace(
        position_weight=1e3, rotation_weight=1e2, seed=0, spread=0.5, dt=0.05, control_weight=1e-2, track_from=20
    )
    bench = Benchmark(100, max(B for B, _ in SIZES), args, torch.device("cpu"))
    options = dict(track_from=args.track_from, joint_limits=bench.limits, compute_gains=False, early_stop=False)
    print("load average", os.getloadavg(), flush=True)
    rows = []
    for B, iterations in SIZES:
        for threads in (1, 2, 1, 2):
            ilqr(
                bench.residual,
                bench.q0[:1],
                100,
                args.dt,
                args.control_weight,
                bench.precision,
                max_iter=1,
                threads=threads,
                **options,
            )  # warm-up
            cpu, begin = time.process_time(), time.perf_counter()
            ilqr(
                bench.residual,
                bench.q0[:B],
                100,
                args.dt,
                args.control_weight,
                bench.precision,
                max_iter=iterations,
                threads=threads,
                **options,
            )
            wall, cpu = time.perf_counter() - begin, time.process_time() - cpu
            rows.append((B, threads, iterations, wall, cpu))
            print(
                f"B={B:5d} threads={threads} {iterations:2d} iterations: wall {wall:.3f} s, cpu {cpu:.3f} s", flush=True
            )
    print("load average", os.getloadavg())
    return rows


if __name__ == "__main__":
    main()
