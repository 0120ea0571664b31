"""Closed loop against open loop on the Panda, under perturbations during the approach.

    python -m experiments.perturbation --objects chips_can --perturbation object --trials 50
    python -m experiments.perturbation --perturbation push --sizes 0,100,150,200 --workers 2
    python -m experiments.perturbation --perturbation perception --sizes 0,2:1,5:3

Per object and seed (``--seeds``): the teacher's six demonstrations (taught once per seed), the
library's skill, and trials whose starts come from the demonstrations' start Gaussian (never a
demonstration's own). Per ``--sizes`` entry and method, the trials are planned in one batched
solve (:class:`~torchgeom.trials.ClosedLoopCell`), each from one noisy observation of its
object's pose, and each runs once per controller: ``open`` (the plan), ``feedback`` (about the
plan, from its Riccati gains) and ``mpc`` (re-solved every ``--period`` steps from poses observed
at ``--rate`` Hz). ``--perturbation`` (the library's :class:`~torchgeom.trials.TrialConditions`):

- ``object``: the object teleported once, at a plan step uniform in 20-80 % of the close step,
  by up to the size's distance and yaw (sizes ``M:DEG``); poses observed with ``--pose-noise``;
- ``push``: a horizontal force of the size (newtons) on the hand for 0.2 s from such a step;
  poses observed with ``--pose-noise``;
- ``perception``: nothing moves; the observed poses' noise is the size (``MM:DEG`` std).

A size of 0 is the unperturbed trial. The same trial (seed, index) draws the same start, time,
direction and noise for every method, controller and size. Success is the simulator's physics
scorer, as in Table I. Writes ``OUT/trials.jsonl`` (resumable; another configuration is
refused), ``summary.json`` (object -> method/controller -> size: :func:`~torchgeom.trials.tally`
cells), ``perturbation-KIND.md`` and per object ``NAME-KIND.png`` (success against the size, one
line per method and controller; bars: the range over seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from experiments.common import choices, ints
from experiments.generalisation import SEEDS
from experiments.panda import DEMONSTRATIONS, STRATEGIES, parse_objects, teach_or_load
from torchgeom.control import CONTROLLERS
from torchgeom.imitation import MultiModeSkill, SolverOptions, object_defaults
from torchgeom.plotting import success_figure
from torchgeom.sim import object_names
from torchgeom.sim.perturbations import PUSH_TIME, WINDOW
from torchgeom.trials import (
    PERTURBATIONS,
    ClosedLoopCell,
    TrialConditions,
    TrialLog,
    add_executor_arguments,
    cell_text,
    executor_options,
    plan_path,
    run_sweep,
    select,
    sim_fingerprint,
    tally,
)

METHODS = ("M1", "selected", "fusion")
#: ``--sizes`` by perturbation: object ``M:DEG``, push ``N``, perception ``MM:DEG``.
SIZES = {"object": "0,0.01:7.5,0.02:15,0.03:20", "push": "0,100,150,200", "perception": "0,2:1,5:3"}
#: The pose noise (``MM:DEG`` std) of the object and push perturbations.
POSE_NOISE = "2:1"
#: The figures' x axes: the label, and a size label's (its ``--sizes`` entry) position and tick.
AXES = {
    "object": ("object moved: distance (cm), yaw", lambda a, b=0.0: (100 * a, f"{100 * a:g} cm\n{b:g}°")),
    "push": ("push on the hand (N)", lambda a: (a, f"{a:g}")),
    "perception": ("pose noise (std): position (mm), yaw", lambda a, b=0.0: (a, f"{a:g} mm\n{b:g}°")),
}
#: The figures' line styles: a colour per method, a dash per controller.
COLOURS = {"M1": "tab:blue", "M2": "tab:purple", "M3": "tab:brown", "selected": "tab:orange", "fusion": "tab:green"}
DASHES = {"open": ":", "feedback": "--", "mpc": "-"}
KEY = ("task", "perturbation", "size", "method", "controller", "seed", "trial")


def arguments() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--objects", help="comma-separated (default every object, or none where --object-spec is given)"
    )
    parser.add_argument("--object-spec", type=Path, action="append", default=[], help="an object file; repeatable")
    parser.set_defaults(default_objects=object_names(), spread="narrow")
    parser.add_argument(
        "--methods", default=",".join(METHODS), help=f"comma-separated of {','.join(STRATEGIES)} (default %(default)s)"
    )
    parser.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated (default %(default)s)")
    parser.add_argument("--perturbation", choices=PERTURBATIONS, default="object", help="(default %(default)s)")
    parser.add_argument(
        "--sizes",
        help="comma-separated perturbation sizes: object M:DEG, push N, perception MM:DEG; 0 is none (default "
        + "; ".join(f"{k} {v}" for k, v in SIZES.items())
        + ")",
    )
    parser.add_argument(
        "--pose-noise",
        help=f"MM:DEG, the observed pose's noise (std) with the object and push perturbations (default {POSE_NOISE})",
    )
    parser.add_argument("--rate", type=float, default=10.0, help="pose observations per second (default 10)")
    parser.add_argument("--period", type=int, default=2, help="plan steps between MPC re-solves (default 2)")
    parser.add_argument("--trials", type=int, default=50, help="trials per cell and seed (default %(default)s)")
    parser.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="comma-separated (default %(default)s)")
    parser.add_argument("--workers", type=int, default=1, help="parallel solves and simulators (default 1)")
    add_executor_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("results/perturbation"), help="output folder")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    return parser


def _numbers(item: str, count: int, option: str, form: str) -> list[float]:
    """The ``count`` numbers >= 0 of ``item`` (``a:b`` or ``a``; ``0`` alone is zeros)."""
    parts = item.split(":")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise SystemExit(f"{option}: {item!r} is not {form}") from None
    if values == [0.0]:
        values = [0.0] * count
    if len(values) != count or not all(math.isfinite(v) and v >= 0 for v in values):
        raise SystemExit(f"{option}: {item!r} is not {form} (numbers >= 0)")
    return values


def parse_sizes(text: str, kind: str) -> list[tuple[str, tuple[float, ...]]]:
    """``--sizes`` of ``kind``: per distinct size its label (the numbers as given, in the command
    line's units) and its value for :meth:`TrialConditions.of` (m and rad; N)."""
    form = {"object": "M:DEG", "push": "N", "perception": "MM:DEG"}[kind]
    metres = 1e-3 if kind == "perception" else 1.0
    sizes = {}
    for item in text.split(","):
        values = _numbers(item.strip(), 1 if kind == "push" else 2, "--sizes", form)
        label = "0" if not any(values) else ":".join(f"{v:g}" for v in values)
        sizes[label] = tuple(values) if kind == "push" else (values[0] * metres, math.radians(values[1]))
    return list(sizes.items())


def parse(args: argparse.Namespace) -> dict:
    """The command line's selection (errors name the option)."""
    specs = parse_objects(args)
    if args.trials < 1 or args.workers < 1:
        raise SystemExit(f"--trials and --workers must be >= 1, got {args.trials} and {args.workers}")
    kind = args.perturbation
    if kind == "perception" and args.pose_noise is not None:
        raise SystemExit("--pose-noise: not with --perturbation perception (its --sizes are the pose noise)")
    noise = _numbers(args.pose_noise or POSE_NOISE, 2, "--pose-noise", "MM:DEG")
    if args.rate <= 0 or args.period < 1:
        raise SystemExit(f"--rate must be > 0 and --period >= 1, got {args.rate} and {args.period}")
    return {
        "specs": specs,
        "kind": kind,
        "methods": choices(args.methods, "--methods", list(STRATEGIES)),
        "controllers": choices(args.controllers, "--controllers", CONTROLLERS),
        "sizes": parse_sizes(args.sizes or SIZES[kind], kind),
        "pose_noise": (noise[0] / 1000, math.radians(noise[1])),
        "seeds": ints(args.seeds, "--seeds", 0),
        "trials": args.trials,
    }


def main(argv: Sequence[str] | None = None) -> dict:
    """Run (or resume) the sweep of the command line ``argv``; returns the summary."""
    args = arguments().parse_args(argv)
    chosen = parse(args)
    torch.set_num_threads(1)
    executor = executor_options(args)  # before any work: a wrong --ray-address fails here
    kind = chosen["kind"]
    log = TrialLog(args.out, key=KEY)
    wall, cells = time.perf_counter(), []
    for spec in chosen["specs"]:
        for seed in chosen["seeds"]:
            recordings, _ = teach_or_load(spec, args.out / "demos" / f"seed{seed}", seed)
            options = object_defaults(spec)
            skill = MultiModeSkill.fit(recordings, options, spec.skill_frame())
            config = {
                "demonstrations": DEMONSTRATIONS,
                "skill": options.to_json(),
                "solver": SolverOptions().to_json(),
                "perturbation": kind,
                "pose_noise": None if kind == "perception" else list(chosen["pose_noise"]),
                "rate": args.rate,
                "period": args.period,
                "window": list(WINDOW),
                "push_time": PUSH_TIME,
                "seed": seed,
                "source": spec.source,
                "sphere_heading": "the plan's yaw",  # a rolling sphere's frame heading is not observed
            }
            log.register(f"{spec.name} {kind} seed {seed}", config, sim_fingerprint(config, recordings, spec))
            for label, size in chosen["sizes"]:
                conditions = TrialConditions.of(kind, size, chosen["pose_noise"], args.rate, args.period)
                fields = {"task": spec.name, "perturbation": kind, "size": label, "seed": seed}
                for method in chosen["methods"]:
                    done = {c: log.done(**fields, method=method, controller=c) for c in chosen["controllers"]}
                    runs = [(i, c) for i in range(args.trials) for c in chosen["controllers"] if i not in done[c]]
                    if not runs:
                        continue
                    solver = SolverOptions(strategy=STRATEGIES[method])
                    where = plan_path(args.out, f"{spec.name}__{kind}-{label}-s{seed}", method)
                    cells.append(
                        ClosedLoopCell.draw(
                            spec, method, skill, solver, seed, runs, conditions, where, fields, args.out
                        )
                    )
    if cells:
        run_sweep(cells, log, executor)
    summary = summarise(log.records, chosen)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = markdown(summary, chosen)
    (args.out / f"perturbation-{kind}.md").write_text(table)
    print(table)
    print(f"wall {time.perf_counter() - wall:.0f} s")
    if not args.no_figures:
        for spec in chosen["specs"]:
            print(f"figure: {figure(summary, spec.name, chosen, args.out / f'{spec.name}-{kind}.png')}")
    return summary


def summarise(records: Sequence[dict], chosen: dict) -> dict:
    """object -> ``method/controller`` -> size label -> :func:`~torchgeom.trials.tally` cell, for
    the selection of ``chosen`` only (its first ``trials`` trials)."""
    wanted = {
        "task": {s.name for s in chosen["specs"]},
        "perturbation": {chosen["kind"]},
        "size": {label for label, _ in chosen["sizes"]},
        "method": set(chosen["methods"]),
        "controller": set(chosen["controllers"]),
        "seed": set(chosen["seeds"]),
        "trial": range(chosen["trials"]),
    }
    mine = select(records, **wanted)
    out: dict = {}
    for (task, method, controller, size), cell in tally(mine, ("task", "method", "controller", "size")).items():
        out.setdefault(task, {}).setdefault(f"{method}/{controller}", {})[size] = cell
    return out


def _columns(chosen: dict) -> list[str]:
    return [f"{m}/{c}" for m in chosen["methods"] for c in chosen["controllers"]]


def markdown(summary: dict, chosen: dict) -> str:
    """One table per object: rows method/controller, columns the sizes; all seeds' successes (per seed)."""
    labels = [label for label, _ in chosen["sizes"]]
    noise = (
        ""
        if chosen["kind"] == "perception"
        else " poses observed with {:g} mm / {:g} deg noise;".format(
            chosen["pose_noise"][0] * 1000, math.degrees(chosen["pose_noise"][1])
        )
    )
    lines = [f"# Success under the {chosen['kind']} perturbation", ""]
    lines.append(
        f"Successes of all seeds' trials (per seed in brackets);{noise} seeds {', '.join(map(str, chosen['seeds']))}."
    )
    for task, rows in summary.items():
        lines += [
            "",
            f"## {task}",
            "",
            "| method/controller | " + " | ".join(labels) + " |",
            "|---" * (1 + len(labels)) + "|",
        ]
        for name in _columns(chosen):
            cells = rows.get(name, {})
            row = [name]
            row += [cell_text(cells.get(label)) for label in labels]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def figure(summary: dict, task: str, chosen: dict, path: Path) -> Path:
    """Success against the perturbation's size: one line per method (colour) and controller (dash)."""
    xlabel, axis = AXES[chosen["kind"]]
    ticks = {label: axis(*map(float, label.split(":"))) for label, _ in chosen["sizes"]}
    lines, styles = {}, {}
    for method in chosen["methods"]:
        for controller in chosen["controllers"]:
            name = f"{method}/{controller}"
            cells = summary.get(task, {}).get(name, {})
            labels = [label for label in ticks if label in cells]
            if labels:
                lines[name] = ([ticks[label][0] for label in labels], [cells[label] for label in labels])
                styles[name] = {"color": COLOURS[method], "linestyle": DASHES[controller]}
    return success_figure(
        lines,
        path,
        title=f"{task}: success under the {chosen['kind']} perturbation (bars: the range over seeds)",
        xlabel=xlabel,
        ticks=([x for x, _ in ticks.values()], [t for _, t in ticks.values()]),
        styles=styles,
    )


if __name__ == "__main__":
    main()
