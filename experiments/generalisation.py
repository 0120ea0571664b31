"""How success grows with the number and the spread of the demonstrations, per geometry: the
paper's claim that the right coordinate system lets a few demonstrations generalise, measured.

    python -m experiments.generalisation --objects chips_can,baseball,bowl --trials 20 --workers 2
    python -m experiments.generalisation --demos 3,6 --spreads wide --methods selected,fusion --protocols library

Per object, spread (``narrow``: the object file's ``[teacher]``; ``wide``: its ``[teacher.wide]``,
chosen from the Panda's reachability, ``experiments.reachability``) and seed, the teacher
demonstrates the largest number of ``--demos`` once; every smaller set is a nested subset of
it (the first ``n`` of one seeded permutation: the 3 are among the 4, the 4 among the 6), drawn
before any method runs. Each set is fitted under each protocol:
- ``paper``: one Gaussian per phase of all demonstrations (no modes), no gripper symmetry, the
  ``logdet`` criterion;
- ``library``: the library's defaults (modes, the gripper's half-turn symmetry).
Every method then plans the same trials: starts drawn from the start Gaussian of the whole
taught set (never a demonstration's own start) and the object moved within 5 cm and 30
degrees, so that the counts of different ``n``, methods and protocols are paired.

Writes ``OUT/trials.jsonl`` (one line per trial as it finishes; a rerun resumes, another
configuration is refused), ``summary.json`` (object -> spread -> protocol -> method -> n:
successes, trials, per-seed counts, failure reasons), ``generalisation.md`` and per object
``NAME.png`` (success against the number of demonstrations, one line per method, narrow and
wide side by side, protocols as rows; bars: the range over seeds).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from experiments.common import choices, ints
from experiments.panda import LIKELIHOOD, OBJECT_NOISE, STRATEGIES, teach_or_load
from torchgeom.executors import add_executor_arguments, executor_options
from torchgeom.imitation import (
    MultiModeSkill,
    SkillOptions,
    SolverOptions,
    TrialOptions,
    object_defaults,
    paper_protocol,
)
from torchgeom.plotting import success_curve
from torchgeom.robots import Panda
from torchgeom.sim import ObjectSpec, load_object
from torchgeom.trials import (
    SimCell,
    Timing,
    TrialLog,
    cell_text,
    draw_setups,
    nested_subset,
    plan_path,
    run_sweep,
    select,
    sim_fingerprint,
    tally,
)

GRASP_OBJECTS = ("baseball", "bowl", "chips_can", "cracker_box", "pitcher", "rubiks_cube")
METHODS = (*STRATEGIES, LIKELIHOOD)
PROTOCOLS = ("paper", "library")
SPREADS = ("narrow", "wide")
#: Seeds reported; no setting of the project was chosen on them.
SEEDS = (100, 101, 102)
DEMOS = (2, 3, 4, 6, 10)
KEY = ("task", "spread", "protocol", "demos", "method", "seed", "trial")


def protocol_options(spec: ObjectSpec, protocol: str, criterion: str = "logdet") -> SkillOptions:
    """The skill options of ``protocol`` for ``spec`` (``criterion`` for ``selected:likelihood``)."""
    options = dataclasses.replace(object_defaults(spec), criterion=criterion)
    return paper_protocol(options) if protocol == "paper" else options


def arguments() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--objects", help=f"comma-separated (default {','.join(GRASP_OBJECTS)})")
    parser.add_argument("--object-spec", type=Path, action="append", default=[], help="an object file; repeatable")
    parser.add_argument(
        "--demos", default=",".join(map(str, DEMOS)), help="numbers of demonstrations (default %(default)s)"
    )
    parser.add_argument("--spreads", default=",".join(SPREADS), help="teacher spreads (default %(default)s)")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated (default %(default)s)")
    parser.add_argument("--protocols", default=",".join(PROTOCOLS), help="comma-separated (default %(default)s)")
    parser.add_argument(
        "--taught",
        type=int,
        help="demonstrations taught per object, spread and seed, of which the --demos sets are nested subsets "
        "(default the largest of --demos; keep it fixed to add numbers to a sweep)",
    )
    parser.add_argument("--trials", type=int, default=20, help="trials per cell (default %(default)s)")
    parser.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="comma-separated (default %(default)s)")
    parser.add_argument("--workers", type=int, default=1, help="parallel simulator processes (default 1)")
    add_executor_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("results/generalisation"), help="output folder")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument(
        "--report",
        action="store_true",
        help="only summarise the trials OUT's log holds for the selection (its first --trials per cell); run none",
    )
    parser.add_argument(
        "--planar",
        action="store_true",
        help="the planar grasp's curve instead: --demos demonstrations spread over its arc, methods M1, M2, "
        "selected and fusion, into OUT/planar",
    )
    return parser


def parse(args: argparse.Namespace) -> dict:
    given = [load_object(p) for p in args.object_spec]
    names = [n for n in (args.objects or ("" if given else ",".join(GRASP_OBJECTS))).split(",") if n]
    own = {s.name: s for s in given}
    specs = [own.pop(n) if n in own else load_object(n) for n in names] + list(own.values())
    if not specs:
        raise SystemExit("--objects / --object-spec: no object given")
    lids = [s.name for s in specs if s.task != "grasp"]
    if lids:
        raise SystemExit(f"--objects: {lids} are not grasp objects")
    spreads = choices(args.spreads, "--spreads", SPREADS)
    for spec in specs:
        missing = [s for s in spreads if s not in spec.spreads]
        if missing:
            raise SystemExit(f"--spreads: {spec.name} has no teacher for {missing} (its file has {spec.spreads})")
    if args.trials < 1 or args.workers < 1:
        raise SystemExit(f"--trials and --workers must be >= 1, got {args.trials} and {args.workers}")
    demos = ints(args.demos, "--demos", 2)
    taught = demos[-1] if args.taught is None else args.taught
    if taught < demos[-1]:
        raise SystemExit(f"--taught must be at least the largest of --demos ({demos[-1]}), got {taught}")
    return {
        "specs": specs,
        "demos": demos,
        "taught": taught,
        "spreads": spreads,
        "methods": choices(args.methods, "--methods", METHODS),
        "protocols": choices(args.protocols, "--protocols", PROTOCOLS),
        "seeds": ints(args.seeds, "--seeds", 0),
        "trials": args.trials,
    }


def planar_curve(args: argparse.Namespace) -> dict:
    """The planar grasp (``experiments.planar_grasp``) for every number of ``--demos``, each in
    ``OUT/planar/nN`` (resumable there), and its curve: ``OUT/planar/summary.json`` (n -> the
    planar summary), ``planar.md`` and ``planar_grasp.png``."""
    from experiments import planar_grasp

    demos, seeds = ints(args.demos, "--demos", 2), ints(args.seeds, "--seeds", 0)
    out = args.out / "planar"
    curve = {}
    for n in demos:
        argv = ["--demos", str(n), "--trials", str(args.trials), "--seeds", *map(str, seeds)]
        argv += ["--out", str(out / f"n{n}"), "--workers", str(args.workers), "--executor", args.executor]
        argv += ["--no-plots", *(["--ray-address", args.ray_address] if args.ray_address else [])]
        curve[str(n)] = planar_grasp.main(argv)["planar_grasp"]
    (out / "summary.json").write_text(json.dumps(curve, indent=2))
    methods = list(next(iter(curve.values())))
    lines = ["# Planar grasp: success against the number of demonstrations", ""]
    lines.append(f"Successes of {args.trials} trials per seed, summed over seeds {', '.join(map(str, seeds))}.")
    lines += ["", "| method | " + " | ".join(f"n={n}" for n in demos) + " |", "|---" * (len(demos) + 1) + "|"]
    for m in methods:
        cells = [curve[str(n)][m] for n in demos]
        row = [cell_text(c) for c in cells]
        lines.append(f"| {m} | " + " | ".join(row) + " |")
    (out / "planar.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if not args.no_figures:
        summary = {
            "planar_grasp": {"ring": {"paper scale": {m: {str(n): curve[str(n)][m] for n in demos} for m in methods}}}
        }
        layout = {"spreads": ["ring"], "protocols": ["paper scale"], "methods": methods, "demos": demos}
        print(f"figure: {figure(summary, 'planar_grasp', layout, out / 'planar_grasp.png')}")
    return curve


def run(argv: Sequence[str] | None = None) -> dict:
    args = arguments().parse_args(argv)
    if args.planar:
        return planar_curve(args)
    torch.set_num_threads(1)
    plan = parse(args)
    executor = executor_options(args)  # before any work: a wrong --ray-address fails here
    n_max = plan["taught"]
    trial_options = TrialOptions(object_noise=OBJECT_NOISE)
    log = TrialLog(args.out, key=KEY)
    timing, wall = Timing(), time.perf_counter()
    limits = tuple(x.numpy() for x in Panda().joint_limits)
    cells = []
    for spec in [] if args.report else plan["specs"]:
        for spread in plan["spreads"]:
            for seed in plan["seeds"]:
                root = args.out / "demos" / spread / f"seed{seed}"
                taught, seconds = teach_or_load(spec, root, seed, n_max, spread)
                timing.teaching += seconds
                # One set of trials for every n, method and protocol: the whole set's start Gaussian.
                starts = np.stack([r.start for r in taught])
                tag = f"{spec.name} {spread}"
                for n in plan["demos"]:
                    chosen = nested_subset(spec.name, seed, n_max, n)
                    recordings = [taught[i] for i in chosen]
                    for protocol in plan["protocols"]:
                        started = time.perf_counter()
                        fitted = {}
                        for method in plan["methods"]:
                            criterion = "likelihood" if method == LIKELIHOOD else "logdet"
                            if criterion not in fitted:
                                options = protocol_options(spec, protocol, criterion)
                                fitted[criterion] = (
                                    options,
                                    MultiModeSkill.fit(recordings, options, spec.skill_frame()),
                                )
                        timing.fitting += time.perf_counter() - started
                        group = f"{spec.name} {spread} {protocol} n{n} seed {seed}"
                        config = {
                            "spread": spread,
                            "protocol": protocol,
                            "demos": chosen,
                            "taught": n_max,
                            # Both criteria's options, whichever methods run: a later run of
                            # other methods adds to the same groups.
                            "skill": {
                                c: protocol_options(spec, protocol, c).to_json() for c in ("logdet", "likelihood")
                            },
                            "solver": SolverOptions().to_json(),
                            "trials": trial_options.to_json(),
                            "seed": seed,
                            "source": spec.source,
                        }
                        log.register(group, config, sim_fingerprint(config, recordings, spec))
                        fields = {"task": spec.name, "spread": spread, "protocol": protocol, "demos": n, "seed": seed}
                        for method in plan["methods"]:
                            todo = sorted(set(range(args.trials)) - log.done(**fields, method=method))
                            if not todo:
                                continue
                            skill = fitted["likelihood" if method == LIKELIHOOD else "logdet"][1]
                            strategy = "selected" if method == LIKELIHOOD else STRATEGIES[method]
                            label = f"{spread}-{protocol}-n{n}-s{seed}"
                            cells.append(
                                SimCell(
                                    spec,
                                    method,
                                    skill,
                                    dataclasses.replace(SolverOptions(), strategy=strategy),
                                    draw_setups(
                                        tag, starts, spec.position, spec.yaw, seed, todo, trial_options, limits
                                    ),
                                    plan_path(args.out, f"{spec.name}__{label}", method),
                                    fields,
                                    args.out,
                                )
                            )
    if cells:
        run_sweep(cells, log, executor, timing)
        timing.total = time.perf_counter() - wall
        (args.out / "timing.json").write_text(json.dumps(dataclasses.asdict(timing), indent=2))
    summary = summarise(log.records, plan)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = markdown(summary, plan)
    (args.out / "generalisation.md").write_text(table)
    print(table)
    if not args.no_figures:
        for spec in plan["specs"]:
            path = figure(summary, spec.name, plan, args.out / f"{spec.name}.png")
            print(f"figure: {path}")
    return summary


def summarise(records: Sequence[dict], plan: dict) -> dict:
    """object -> spread -> protocol -> method -> n -> the cell of :func:`torchgeom.trials.tally`
    (successes, trials, per seed, the rate's mean and spread over seeds, failure reasons), for
    the objects, seeds and first ``trials`` trials of ``plan``."""
    chosen = select(records, task={s.name for s in plan["specs"]}, seed=plan["seeds"], trial=range(plan["trials"]))
    out: dict = {}
    for (task, spread, protocol, method, n), cell in sorted(
        tally(chosen, ("task", "spread", "protocol", "method", "demos")).items()
    ):
        out.setdefault(task, {}).setdefault(spread, {}).setdefault(protocol, {}).setdefault(method, {})[str(n)] = cell
    return out


def markdown(summary: dict, plan: dict) -> str:
    """One table per object: rows spread, protocol and method; columns the numbers of demonstrations."""
    demos = plan["demos"]
    lines = ["# Success against the number of demonstrations", ""]
    lines.append(
        "Successes of all seeds' trials (per seed in brackets); object moved within 5 cm and 30 degrees; "
        f"seeds {', '.join(map(str, plan['seeds']))}."
    )
    for task, spreads in summary.items():
        lines += ["", f"## {task}", "", "| spread | protocol | method | " + " | ".join(f"n={n}" for n in demos) + " |"]
        lines.append("|---" * (3 + len(demos)) + "|")
        for spread, protocols in spreads.items():
            for protocol, methods in protocols.items():
                for method in plan["methods"]:
                    cells = methods.get(method, {})
                    row = [spread, protocol, method]
                    row += [cell_text(cells.get(str(n))) for n in demos]
                    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def figure(summary: dict, task: str, plan: dict, path: Path) -> Path:
    """Success rate against the number of demonstrations: spreads as columns, protocols as rows,
    one line per method (the mean over seeds), bars from the worst to the best seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spreads, protocols = plan["spreads"], plan["protocols"]
    fig, axes = plt.subplots(
        len(protocols), len(spreads), figsize=(4.2 * len(spreads), 3.2 * len(protocols)), squeeze=False, sharey=True
    )
    for i, protocol in enumerate(protocols):
        for j, spread in enumerate(spreads):
            ax = axes[i, j]
            methods = summary.get(task, {}).get(spread, {}).get(protocol, {})
            for k, method in enumerate(plan["methods"]):
                cells = methods.get(method, {})
                ns = [n for n in plan["demos"] if str(n) in cells]
                if not ns:
                    continue
                shift = (k - (len(plan["methods"]) - 1) / 2) * 0.06
                success_curve(ax, np.array(ns) * (1 + shift), [cells[str(n)] for n in ns], label=method)
            ax.set_xscale("log")
            ax.minorticks_off()
            ax.set_xticks(plan["demos"], [str(n) for n in plan["demos"]])
            ax.set_xlim(plan["demos"][0] / 1.3, plan["demos"][-1] * 1.3)
            ax.set_ylim(-0.05, 1.05)
            ax.set_title(f"{spread} demonstrations, {protocol} protocol", fontsize=9)
            ax.set_xlabel("demonstrations")
            ax.grid(alpha=0.3)
        axes[i, 0].set_ylabel("success rate")
    if axes[0, -1].get_legend_handles_labels()[0]:
        axes[0, -1].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{task}: success against the number of demonstrations\n(bars: the range over seeds)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    run()
