"""Success rate of the planar grasp (experiments.planar_grasp) under the solver's robustness options.

The task, skill, trials, scorer and solver settings are those of ``python -m experiments.planar_grasp``
at its defaults (its own pieces: ``make_task``, ``teach``, ``fit_skill``, ``trial_setups``, the
scorer, its command-line defaults for everything else) except the warm starts from the
demonstrations, left out so that the configurations compare the solver alone; every
configuration solves the same 50 trials of a seed in one batch, only these change:

- ``gauss-newton``: plain Gauss-Newton steps, one (zero) start per problem;
- ``lm``: Levenberg-Marquardt damping (``damping=--damping``, the solver's default);
- ``multistart``: Gauss-Newton with the experiment's ``--line-starts N`` (the zero commands and N
  straight joint-space lines, the same for every trial; each trial keeps its best start);
- ``lm+multistart``: both.

    python -m scripts.planar_robustness --seeds 0 1 2 --out results/planar_robustness.json
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from experiments import planar, planar_grasp
from experiments.common import json_options, write_report
from torchgeom import ilqr

CONFIGS = {
    "gauss-newton": dict(damping=None, n_warm_starts=0),
    "lm": dict(damping="lm", n_warm_starts=0),
    "multistart": dict(damping=None, n_warm_starts="n"),
    "lm+multistart": dict(damping="lm", n_warm_starts="n"),
}


def run_seed(seed: int, args: argparse.Namespace) -> list[dict]:
    """Every method x configuration on the trials of one seed."""
    exp = planar.arguments("", "unused").parse_args([])  # the experiment's defaults
    scale = planar.SCALES[exp.scale]
    arm = scale.arm(exp.joint_limits)
    task = planar_grasp.make_task(scale, seed)
    joints = planar.teach(arm, task)
    skill = planar.fit_skill(task, exp, joints)
    q0, obj_pos, obj_angle = planar.trial_setups(task, seed, args.trials, avoid=joints[:, 0])
    rows = []
    for method in args.methods:
        residual, precision = skill.residual(arm, planar.METHODS[method], obj_pos, obj_angle, fade=exp.fade)
        for name in args.configs:
            config = CONFIGS[name]
            damping = args.damping if config["damping"] == "lm" else None
            starts = args.n_starts if config["n_warm_starts"] == "n" else 0
            u_init = planar.start_commands(q0, skill.n_steps, exp.dt, starts) if starts else None
            begin, begin_cpu = time.perf_counter(), time.process_time()
            result = ilqr(
                residual,
                q0,
                skill.n_steps,
                exp.dt,
                exp.control_weight,
                precision,
                track_from=exp.track_from,
                joint_limits=arm.joint_limits,
                max_iter=exp.max_iter,
                compute_gains=False,
                damping=damping,
                u_init=u_init,
            )
            wall, cpu = time.perf_counter() - begin, time.process_time() - begin_cpu
            scores = [
                planar.score_plan(task, arm, q0[i], result.q[i], obj_pos[i], obj_angle[i]) for i in range(args.trials)
            ]
            rows.append(
                {
                    "seed": seed,
                    "method": method,
                    "config": name,
                    "successes": sum(s["success"] for s in scores),
                    "trials": args.trials,
                    "wall_s": wall,
                    "cpu_s": cpu,
                    "cost_mean": float(result.cost.mean()),
                    "iterations_mean": float(result.iterations.double().mean()),
                    "converged": int(result.converged.sum()),
                }
            )
            print(
                f"seed {seed} {method:8s} {name:14s} {rows[-1]['successes']:3d}/{args.trials}  {wall:6.2f} s ({cpu:5.2f} cpu)  "
                f"cost {rows[-1]['cost_mean']:.4g}  iterations {rows[-1]['iterations_mean']:.1f}",
                flush=True,
            )
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--methods", nargs="+", default=list(planar.METHODS), choices=list(planar.METHODS))
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--damping", type=float, default=1e-3, help="initial Levenberg-Marquardt factor (default 1e-3)")
    parser.add_argument(
        "--n-starts",
        type=int,
        default=3,
        help="the experiment's --line-starts of the multi-start configurations (default 3)",
    )
    parser.add_argument("--out", type=Path, default=Path("results/planar_robustness.json"))
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    rows = [row for seed in args.seeds for row in run_seed(seed, args)]
    load_after = os.getloadavg()[0]
    print(
        f"\nload average {load_before:.1f} before, {load_after:.1f} after; per solve of {args.trials} trials: mean wall and CPU "
        f"seconds (min-max over seeds)"
    )
    print(
        f"{'method':8s} {'config':14s} {'successes (per seed)':>24s} {'total':>9s} {'wall [s] mean':>14s} "
        f"{'cpu [s] mean (min-max)':>24s}"
    )
    summary = []
    for method in args.methods:
        for name in args.configs:
            mine = [r for r in rows if r["method"] == method and r["config"] == name]
            total, trials = sum(r["successes"] for r in mine), sum(r["trials"] for r in mine)
            wall = sum(r["wall_s"] for r in mine) / len(mine)
            cpus = [r["cpu_s"] for r in mine]
            cpu = sum(cpus) / len(cpus)
            summary.append(
                {
                    "method": method,
                    "config": name,
                    "successes": total,
                    "trials": trials,
                    "wall_s_mean": wall,
                    "cpu_s_mean": cpu,
                    "cpu_s_min": min(cpus),
                    "cpu_s_max": max(cpus),
                }
            )
            per_seed = " ".join(str(r["successes"]) for r in mine)
            spread = f"{cpu:.2f} ({min(cpus):.2f}-{max(cpus):.2f})"
            print(f"{method:8s} {name:14s} {per_seed:>24s} {total:4d}/{trials:<4d} {wall:14.2f} {spread:>24s}")
    report = {"config": json_options(args), "load_average": [load_before, load_after], "rows": rows, "summary": summary}
    write_report(args.out, report)
    return report


if __name__ == "__main__":
    main()
