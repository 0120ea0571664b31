"""Success rate of the planar grasp (experiments.planar_grasp) under the solver's robustness options.

The task, skill, trials and scorer are those of ``python -m experiments.planar_grasp`` (built from
its public pieces: demonstrations, object poses, initial states, scorer, arm and methods); every
configuration solves the same trials with the same solver settings, only these change:

- ``gauss-newton``: plain Gauss-Newton steps, one (zero) start per problem;
- ``lm``: Levenberg-Marquardt damping (``damping=--damping``);
- ``multistart``: Gauss-Newton with ``--n-starts`` generated starts added (zero + straight lines);
- ``lm+multistart``: both.

    python -m scripts.planar_robustness --seeds 0 1 2 --out results/planar_robustness.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from experiments import planar, planar_grasp
from torchgeom import Skill, ilqr, systems_2d

CONFIGS = {
    "gauss-newton": dict(damping=None, n_starts=0),
    "lm": dict(damping="lm", n_starts=0),
    "multistart": dict(damping=None, n_starts="n"),
    "lm+multistart": dict(damping="lm", n_starts="n"),
}


def run_seed(seed: int, args: argparse.Namespace) -> list[dict]:
    """Every method x configuration on the trials of one seed."""
    positions, angles = planar_grasp.demonstrations(torch.Generator().manual_seed(seed))
    skill = Skill.fit(positions, angles, systems_2d(), 3, criterion="logdet", references="stepwise")
    g = torch.Generator().manual_seed(seed + 1)  # the trials' stream, as in experiments.planar.run
    q0 = planar.initial_states(g, args.trials)
    obj_pos, obj_angle = planar_grasp.object_poses(g, args.trials)
    rows = []
    for method in args.methods:
        residual, precision = skill.residual(planar.ARM, planar.METHODS[method], obj_pos, obj_angle)
        for name in args.configs:
            config = CONFIGS[name]
            damping = args.damping if config["damping"] == "lm" else None
            n_starts = args.n_starts if config["n_starts"] == "n" else 0
            begin = time.perf_counter()
            result = ilqr(residual, q0, skill.n_steps, args.dt, args.control_weight, precision, start=args.start,
                          joint_limits=planar.ARM.joint_limits, max_iter=args.max_iter, compute_gains=False,
                          damping=damping, n_starts=n_starts)
            wall = time.perf_counter() - begin
            scores = [planar_grasp.score(skill, result.q[i], obj_pos[i], obj_angle[i]) for i in range(args.trials)]
            rows.append({"seed": seed, "method": method, "config": name, "successes": sum(s["success"] for s in scores),
                         "trials": args.trials, "wall_s": wall, "cost_mean": float(result.cost.mean()),
                         "iterations_mean": float(result.iterations.double().mean()),
                         "converged": int(result.converged.sum())})
            print(f"seed {seed} {method:8s} {name:14s} {rows[-1]['successes']:3d}/{args.trials}  {wall:6.2f} s  "
                  f"cost {rows[-1]['cost_mean']:.4g}  iterations {rows[-1]['iterations_mean']:.1f}", flush=True)
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--methods", nargs="+", default=list(planar.METHODS), choices=list(planar.METHODS))
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--damping", type=float, default=1e-3, help="initial Levenberg-Marquardt factor (default 1e-3)")
    parser.add_argument("--n-starts", type=int, default=3, help="generated starts added (default 3)")
    parser.add_argument("--start", type=int, default=10)
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--control-weight", type=float, default=0.1)
    parser.add_argument("--max-iter", type=int, default=100)
    parser.add_argument("--out", type=Path, default=Path("results/planar_robustness.json"))
    args = parser.parse_args(argv)
    rows = [row for seed in args.seeds for row in run_seed(seed, args)]
    print(f"\n{'method':8s} {'config':14s} {'successes (per seed)':>24s} {'total':>9s} {'wall [s] mean':>14s}")
    summary = []
    for method in args.methods:
        for name in args.configs:
            mine = [r for r in rows if r["method"] == method and r["config"] == name]
            total, trials = sum(r["successes"] for r in mine), sum(r["trials"] for r in mine)
            wall = sum(r["wall_s"] for r in mine) / len(mine)
            summary.append({"method": method, "config": name, "successes": total, "trials": trials, "wall_s_mean": wall})
            per_seed = " ".join(str(r["successes"]) for r in mine)
            print(f"{method:8s} {name:14s} {per_seed:>24s} {total:4d}/{trials:<4d} {wall:14.2f}")
    report = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
              "rows": rows, "summary": summary}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
