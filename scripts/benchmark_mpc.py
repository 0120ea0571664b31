"""Replanning time of the receding horizon for a batch of trials, against its control period.

The chips can's skill (its six demonstrations, taught once into ``--demos`` or loaded from there)
plans ``--batch`` trials at once (starts no demonstration used, the object at its nominal pose);
:class:`~torchgeom.control.RecedingHorizon` then runs every trial on the single integrator, the
plant the plans model, with the observed object moved by ``--move`` (m, along x) from
``--move-step`` on, so that the re-solves have work to do. Each re-solve (every ``--period`` plan
steps, all trials in one batched iLQR per mode) is timed, wall and CPU, on one torch thread.

Printed per method: the first re-solve (the longest horizon), the median, the 95th percentile
and the largest, and the control rate at which the largest still fits in its period (wall seconds; the CPU
seconds beside them are the better estimate on a shared machine); saved as JSON in ``--out``. MPC runs in real time at ``1 / (period * dt)`` Hz when the largest re-solve
takes less than ``period * dt`` s.

    python -m scripts.benchmark_mpc                       # 50 trials, M1, selected, fusion, 10 Hz
    python -m scripts.benchmark_mpc --batch 5 --methods selected --out /tmp/mpc.json
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from experiments.common import choices
from experiments.panda import STRATEGIES, teach_or_load
from torchgeom.control import PoseEstimate, RecedingHorizon
from torchgeom.imitation import MultiModeSkill, SolverOptions, TrialOptions, object_defaults, plan
from torchgeom.robots import Panda
from torchgeom.sim import load_object
from torchgeom.trials import draw_setups

METHODS = ("M1", "selected", "fusion")


class TimedHorizon(RecedingHorizon):
    """A receding horizon that records the wall and CPU seconds of each re-solve."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seconds: list[tuple[float, float]] = []

    def replan(self, step: int, q: torch.Tensor, estimate: PoseEstimate) -> None:
        wall, cpu = time.perf_counter(), time.process_time()
        super().replan(step, q, estimate)
        self.seconds.append((time.perf_counter() - wall, time.process_time() - cpu))


def measure(skill: MultiModeSkill, setups, method: str, args: argparse.Namespace) -> dict:
    """Plan the batch under ``method``, run it under a timed receding horizon; the timings."""
    options = SolverOptions(strategy=STRATEGIES[method])
    robot = Panda()
    begin = time.perf_counter()
    plans = plan(skill, robot, setups.starts, setups.object_positions, object_yaw=setups.object_yaws, options=options)
    plan_s = time.perf_counter() - begin
    mpc = TimedHorizon(skill, robot, plans, period=args.period, options=options)
    position = torch.as_tensor(setups.object_positions, dtype=plans.start.dtype)
    yaw = torch.as_tensor(setups.object_yaws, dtype=plans.start.dtype)
    q = plans.start.clone()
    for t in range(skill.n_steps):
        seen = position.clone()
        if t >= args.move_step:
            seen[:, 0] += args.move
        q = mpc.target(t, q, PoseEstimate(seen, yaw, t * plans.dt))
    wall = np.array([w for w, _ in mpc.seconds])
    cpu = np.array([c for _, c in mpc.seconds])
    period_s = args.period * plans.dt
    return {
        "method": method,
        "batch": len(plans),
        "plan_s": plan_s,
        "solves": len(wall),
        "period_s": period_s,
        "first_s": float(wall[0]),
        "median_s": float(np.median(wall)),
        "p95_s": float(np.percentile(wall, 95)),
        "max_s": float(wall.max()),
        "cpu_median_s": float(np.median(cpu)),
        "cpu_max_s": float(cpu.max()),
        "cpu_total_s": float(cpu.sum()),
        "real_time": bool(wall.max() < period_s),
        "rate_hz_at_max": float(1.0 / wall.max()),
        "status": sorted(set(mpc.status)),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--batch", type=int, default=50, help="trials re-solved at once (default 50)")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated (default %(default)s)")
    parser.add_argument("--period", type=int, default=2, help="plan steps between re-solves (default 2: 10 Hz)")
    parser.add_argument("--move", type=float, default=0.02, help="the observed object's shift in m (default 0.02)")
    parser.add_argument("--move-step", type=int, default=10, help="the plan step it moves at (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and trials (default 0)")
    parser.add_argument("--demos", type=Path, default=Path("results/demos"), help="demonstrations folder")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark_mpc.json"), help="JSON output file")
    args = parser.parse_args(argv)
    methods = choices(args.methods, "--methods", METHODS)
    for name in ("batch", "period"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(1)
    spec = load_object("chips_can")
    recordings, _ = teach_or_load(spec, args.demos, args.seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the selection's stability report: beside the point
        skill = MultiModeSkill.fit(recordings, object_defaults(spec), spec.skill_frame())
    if not 0 <= args.move_step < skill.n_steps:
        parser.error(f"--move-step must lie in [0, {skill.n_steps}), got {args.move_step}")
    limits = tuple(x.numpy() for x in Panda().joint_limits)
    setups = draw_setups(
        spec.name, skill.starts, spec.position, spec.yaw, args.seed, range(args.batch), TrialOptions(), limits
    )
    rows = []
    print(
        f"{'method':9s} {'B':>3s} {'solves':>6s} {'first':>7s} {'median':>7s} {'p95':>7s} {'max':>7s} "
        f"{'cpu med':>7s} {'cpu max':>7s}  period  real time"
    )
    for method in methods:
        row = measure(skill, setups, method, args)
        rows.append(row)
        print(
            f"{method:9s} {row['batch']:3d} {row['solves']:6d} {row['first_s']:7.3f} {row['median_s']:7.3f} "
            f"{row['p95_s']:7.3f} {row['max_s']:7.3f} {row['cpu_median_s']:7.3f} {row['cpu_max_s']:7.3f}  "
            f"{row['period_s']:.2f} s  "
            f"{'yes' if row['real_time'] else 'no'} (max fits {row['rate_hz_at_max']:.1f} Hz)",
            flush=True,
        )
    report = {"object": spec.name, "period": args.period, "move": args.move, "seed": args.seed, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
