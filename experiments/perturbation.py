"""Closed loop against open loop on the Panda, with the object moved after the plan was made.

Per object: teach (or load) the six demonstrations, fit the skill, draw the trials' starts (the
demonstrations' start Gaussian, never a demonstration's own start) and plan every trial of a
method for the object's nominal pose, in one batched solve per mode. Each trial then runs once
per controller with the same perturbation: the object placed off its nominal pose by a
:class:`~torchgeom.sim.Perturbation` (``--displacement`` radius in m and yaw in degrees, seeded
by the trial), so the plan is made for where the object is not:

- ``open``: the plan open loop (today's execution);
- ``feedback``: ``u_t = u*_t + K_t (q_t - q*_t)`` about the plan from the measured joints
  (:class:`~torchgeom.control.FeedbackPolicy`); it tracks the plan, it cannot know the object moved;
- ``mpc``: the remaining horizon re-solved every ``--period`` steps from the measured joints and the
  object's pose observed through a :class:`~torchgeom.control.PoseSource` (``--pose-noise`` std in
  m and degrees, at ``--rate`` Hz) (:class:`~torchgeom.control.RecedingHorizon`).

Success is the simulator's physics scorer, as in Table I. Outputs in ``--out``: ``trials.jsonl``
(resumable, :class:`~torchgeom.trials.TrialLog`), ``config.json``, ``summary.json`` and
``perturbation.md``. Example (ten trials of the can)::

    python -m experiments.perturbation --objects chips_can --trials 10 --out runs/perturbation
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from experiments.panda import STRATEGIES, teach_or_load
from torchgeom.control import CONTROLLERS, PoseSource, trial_controller
from torchgeom.imitation import MultiModeSkill, SolverOptions, TrialOptions, object_defaults, plan
from torchgeom.robots import Panda
from torchgeom.sim import Perturbation, load_object, run_trial
from torchgeom.trials import TrialLog, sim_fingerprint
from torchgeom.trials.setups import draw_setups


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", default="chips_can", help="comma-separated object names")
    parser.add_argument("--methods", default="selected", help=f"comma-separated, of {list(STRATEGIES)}")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS), help=f"comma-separated, of {CONTROLLERS}")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--displacement", type=float, nargs=2, default=(0.02, 15.0), metavar=("M", "DEG"))
    parser.add_argument("--pose-noise", type=float, nargs=2, default=(0.002, 1.0), metavar=("M", "DEG"))
    parser.add_argument("--rate", type=float, default=10.0, help="pose observations per second")
    parser.add_argument("--period", type=int, default=2, help="plan steps between MPC re-solves")
    parser.add_argument("--out", type=Path, default=Path("runs/perturbation"))
    args = parser.parse_args(argv)
    for name, allowed in (("methods", STRATEGIES), ("controllers", CONTROLLERS)):
        values = getattr(args, name).split(",")
        unknown = [v for v in values if v not in allowed]
        if unknown:
            parser.error(f"--{name}: unknown {unknown}, expected some of {list(allowed)}")
        setattr(args, name, values)
    args.objects = args.objects.split(",")
    return args


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(1)
    log = TrialLog(args.out)
    perturbation = Perturbation(args.displacement[0], math.radians(args.displacement[1]))
    limits = tuple(x.numpy() for x in Panda().joint_limits)
    for name in args.objects:
        spec = load_object(name)
        recordings, _ = teach_or_load(spec, args.out / "demos", args.seed)
        options = object_defaults(spec)
        skill = MultiModeSkill.fit(recordings, options, spec.skill_frame())
        setups = draw_setups(
            spec.name, skill.starts, spec.position, spec.yaw, args.seed, range(args.trials), TrialOptions(), limits
        )
        for method in args.methods:
            solver = SolverOptions(strategy=STRATEGIES[method])
            config = {
                "skill": options.to_json(),
                "solver": solver.to_json(),
                "displacement": list(args.displacement),
                "pose_noise": list(args.pose_noise),
                "rate": args.rate,
                "period": args.period,
                "seed": args.seed,
                "sphere_heading": "the plan's yaw",  # a rolling sphere's frame heading is not observed
            }
            log.register(f"{spec.name} {method} seed {args.seed}", config, sim_fingerprint(config, recordings, spec))
            todo = {
                c: set(range(args.trials)) - log.done(task=spec.name, method=f"{method}/{c}") for c in args.controllers
            }
            if not any(todo.values()):
                continue
            started = time.perf_counter()
            plans = plan(
                skill, Panda(), setups.starts, setups.object_positions, object_yaw=setups.object_yaws, options=solver
            )
            plan_seconds = (time.perf_counter() - started) / len(plans)
            for j in range(args.trials):
                one = plans.select([j])
                seed = int(setups.seeds[j])
                for c in args.controllers:
                    if j not in todo[c]:
                        continue
                    started = time.perf_counter()
                    source = PoseSource(args.pose_noise[0], math.radians(args.pose_noise[1]), args.rate, seed)
                    sphere = all(s.kind == "sphere" for s in spec.shapes)
                    controller = (
                        trial_controller(c, one, skill, Panda(), solver, source, args.period, sphere)
                        if one.planned[0]
                        else None
                    )
                    try:
                        verdict = run_trial(
                            spec,
                            one.states[0],
                            one.dt,
                            q_start=one.start[0],
                            close_step=one.close_step,
                            object_position=one.object_position[0].numpy(),
                            object_yaw=float(one.object_yaw[0]),
                            seed=seed,
                            perturbation=perturbation,
                            solver_reason=None if one.planned[0] else one.status[0],
                            controller=controller,
                        )
                        success, reason = verdict.success, verdict.reason
                    except ValueError as error:  # an estimate refused (e.g. the object knocked over)
                        success, reason = False, f"refused: {error}"
                    offset, turn = perturbation.sample(seed)
                    log.append(
                        {
                            "task": spec.name,
                            "method": f"{method}/{c}",
                            "seed": args.seed,
                            "trial": j,
                            "success": bool(success),
                            "reason": reason,
                            "solver": one.status[0],
                            "displacement_m": float(math.hypot(offset[0], offset[1])),
                            "yaw_offset_deg": math.degrees(turn),
                            "plan_seconds": plan_seconds,
                            "sim_seconds": time.perf_counter() - started,
                        }
                    )
                    print(f"{spec.name} {method}/{c} trial {j}: {reason}", flush=True)
    summary = log.summary()
    (args.out / "perturbation.md").write_text(markdown_table(summary, args))
    return summary


def markdown_table(summary: dict, args: argparse.Namespace) -> str:
    """Successes per object (rows) and method/controller (columns)."""
    columns = [f"{m}/{c}" for m in args.methods for c in args.controllers]
    lines = [
        f"Object moved by up to {args.displacement[0] * 100:g} cm and {args.displacement[1]:g} deg after planning; "
        f"MPC every {args.period} steps from poses observed at {args.rate:g} Hz with noise "
        f"{args.pose_noise[0] * 1000:g} mm / {args.pose_noise[1]:g} deg (seed {args.seed}).",
        "",
        "| object | " + " | ".join(columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for task, cells in summary.items():
        row = [f"{cells[c]['successes']}/{cells[c]['trials']}" if c in cells else "-" for c in columns]
        lines.append(f"| {task} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    args = arguments(argv)
    print(json.dumps(run(args), indent=2))


if __name__ == "__main__":
    main()
