"""Shared machinery of the Panda experiments (Table I and the box opening), scored by physics.

The method lives in the library (:mod:`torchgeom.imitation`, :mod:`torchgeom.trials`); this
module composes it for a sweep: per object, teach (or load) the demonstrations, fit the skill
(:class:`~torchgeom.imitation.MultiModeSkill`, saved to ``OUT/skills/NAME.skill``), draw the
trials' set-ups (:func:`~torchgeom.trials.draw_setups`: starts from the demonstrations' start
Gaussian, never a demonstration's own, and with ``--object-noise`` the object's pose), plan
every trial of a method in one batched solve per mode, execute each plan in PyBullet and log
each verdict as it comes (:func:`~torchgeom.trials.run_sweep`), so a killed sweep resumes where
it stopped and a sweep of another configuration is refused.

Outputs in ``--out``: ``demos/NAME/`` (the recordings and the teacher's report),
``skills/NAME.skill`` (and ``NAME.likelihood.skill``), ``trials.jsonl``, ``config.json``,
``summary.json``, ``plans/NAME__METHOD.npz`` (the library's plan files), ``determinants.txt``,
``timing.json`` and the table and figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from torchgeom.imitation import MultiModeSkill, SkillOptions, SolverOptions, TrialOptions, object_defaults
from torchgeom.recordings import Recording, load_recordings
from torchgeom.sim import ObjectSpec, load_object
from torchgeom.trials import (
    SimCell,
    Timing,
    TrialLog,
    add_executor_arguments,
    executor_options,
    run_sweep,
    sim_fingerprint,
)

#: Table I's methods: one system each (the paper's baselines), the paper's selection, fusion.
STRATEGIES = {"M1": "system:0", "M2": "system:1", "M3": "system:2", "selected": "selected", "fusion": "fusion"}
#: ``selected`` under the likelihood criterion, run where it selects otherwise than ``logdet``.
LIKELIHOOD = "selected:likelihood"
#: Demonstrations taught per object.
DEMONSTRATIONS = 6

#: The fixes that ``--undo`` takes back, one or more per run (an ablation), each as the options
#: it changes (recorded in ``config.json``, so runs that undo different fixes never share a log).
#: ``floor``: no physical floor, the ridge the library used before it (1e-6 in each system's own
#: coordinates); ``fade``: fused residuals keep their full weight at their charts' singular sets;
#: ``warm-start``: the solver starts from zero commands; ``grasp-orientation``: the
#: demonstrations keep the finger order they were taught in; ``modes``: one skill of every
#: demonstration, however they group.
UNDO = {
    "floor": {"skill": {"floor": None, "reg": 1e-6}},
    "fade": {"solver": {"fusion_fade": 0.0}},
    "warm-start": {"solver": {"warm_starts": False}},
    "grasp-orientation": {"skill": {"symmetry": False}},
    "modes": {"skill": {"modes": False}},
}
#: ``--object-noise``: the object's position uniform in a disc of this radius (m) about its
#: nominal place, its yaw uniform within this many degrees of its nominal yaw.
OBJECT_NOISE = (0.05, 30.0)


# -- set-up ------------------------------------------------------------------------------
def arguments(
    description: str, default_out: str, default_objects: Sequence[str], noise_help: str
) -> argparse.ArgumentParser:
    """The shared command line of the Panda experiments."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--objects", help=f"comma-separated (default {','.join(default_objects)}, or none where --object-spec is given)"
    )
    parser.add_argument(
        "--object-spec",
        type=Path,
        action="append",
        default=[],
        help="an object file (TOML) of your own; repeatable (its object may also be named in --objects)",
    )
    parser.set_defaults(default_objects=list(default_objects))
    parser.add_argument(
        "--methods", default=",".join(STRATEGIES), help=f"comma-separated from {','.join(STRATEGIES)} (default all)"
    )
    parser.add_argument("--trials", type=int, default=50, help="trials per object and method (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the trials (default 0)")
    parser.add_argument(
        "--spread",
        default="narrow",
        help="the teacher's spread: narrow (default: each object file's [teacher]) or wide ([teacher.wide])",
    )
    parser.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default {default_out})")
    parser.add_argument("--workers", type=int, default=1, help="parallel solves and simulators (default 1)")
    add_executor_arguments(parser)
    parser.add_argument("--object-noise", action="store_true", help=noise_help)
    parser.add_argument(
        "--phases",
        type=int,
        default=SkillOptions().phases,
        help=f"phases of the skill (default {SkillOptions().phases}, the paper's)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument(
        "--undo",
        action="append",
        choices=list(UNDO),
        default=[],
        help="take back one of the library's fixes (an ablation; repeatable): "
        + "; ".join(
            f"{k}: " + ", ".join(f"{a} {b}" for part in v.values() for a, b in part.items()) for k, v in UNDO.items()
        ),
    )
    return parser


def settings(undo: Sequence[str] = (), skill: SkillOptions = SkillOptions()) -> tuple[SkillOptions, SolverOptions]:
    """The library's default options (``skill`` for the skill's) with the fixes named in
    ``undo`` (keys of :data:`UNDO`) taken back."""
    unknown = [u for u in undo if u not in UNDO]
    if unknown:
        raise ValueError(f"undo: unknown {unknown}; choose from {list(UNDO)}")
    solver = SolverOptions()
    for u in undo:
        skill = dataclasses.replace(skill, **UNDO[u].get("skill", {}))
        solver = dataclasses.replace(solver, **UNDO[u].get("solver", {}))
    return skill, solver


def parse_objects(args: argparse.Namespace) -> list[ObjectSpec]:
    """The object specs of ``--objects`` and ``--object-spec`` (``args.default_objects`` where
    neither is given), each with a teacher of ``--spread`` (errors name the option)."""
    given = [load_object(p) for p in args.object_spec]
    objects = args.objects if args.objects is not None else "" if given else ",".join(args.default_objects)
    names = [n for n in objects.split(",") if n]
    own = {s.name: s for s in given}  # a spec's object may be named in --objects too
    specs = [own.pop(n) if n in own else load_object(n) for n in names] + list(own.values())
    if not specs:
        raise SystemExit("--objects / --object-spec: no object given")
    without = [s.name for s in specs if args.spread not in s.spreads]
    if without:
        raise SystemExit(f"--spread {args.spread}: no such teacher in the files of {', '.join(without)}")
    return specs


def parse_lists(args: argparse.Namespace) -> tuple[list[ObjectSpec], list[str]]:
    """The object specs (:func:`parse_objects`) and methods named on the command line (errors
    name the option)."""
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in STRATEGIES]
    if unknown or not methods:
        raise SystemExit(f"--methods: unknown {unknown or 'empty list'}; choose from {','.join(STRATEGIES)}")
    if args.trials < 1 or args.workers < 1:
        raise SystemExit(f"--trials and --workers must be >= 1, got {args.trials} and {args.workers}")
    return parse_objects(args), list(dict.fromkeys(methods))


def teach_or_load(
    spec: ObjectSpec, root: Path, seed: int, n: int = DEMONSTRATIONS, spread: str = "narrow"
) -> tuple[list[Recording], float]:
    """``n`` demonstrations of the object by the teacher of ``spread`` and ``seed``, from
    ``root/NAME`` (taught there first unless its ``teacher.json`` says they are these), and the
    teaching time spent now (s; 0 when loaded)."""
    from experiments.teach import teach_object

    folder = root / spec.name
    report = folder / "teacher.json"
    if report.exists():
        taught = json.loads(report.read_text())
        # Files taught before spreads were recorded are narrow ones.
        if (taught.get("seed"), taught.get("spread", "narrow"), taught.get("demonstrations")) == (seed, spread, n):
            return load_recordings(folder, spec.name), 0.0
    started = time.perf_counter()
    teach_object(spec, root, n, seed, spread)
    return load_recordings(folder, spec.name), time.perf_counter() - started


# -- a whole experiment ---------------------------------------------------------------------
def run(
    args: argparse.Namespace,
    task: str,
    noise_levels: tuple[float, float],
    skill_options: Callable[[ObjectSpec], SkillOptions] = object_defaults,
) -> dict:
    """Teach, fit, plan, execute and log every object and method of the command line; returns
    ``{"summary", "skills", "selection", "step_selection", "timing", "methods", "records", "specs"}`` for the
    caller's table and figures. ``skill_options``: each object's skill options (default the
    library's, :func:`torchgeom.imitation.object_defaults`), fitted with ``--phases``."""
    torch.set_num_threads(1)
    specs, methods = parse_lists(args)
    executor = executor_options(args)  # before any work: a wrong --ray-address fails here
    trial_options = TrialOptions(object_noise=noise_levels if args.object_noise else None)
    log = TrialLog(args.out)
    timing, wall = Timing(), time.perf_counter()
    cells, skills, selections, step_selections, reports, columns = [], {}, {}, {}, [], {}
    for spec in specs:
        recordings, seconds = teach_or_load(spec, args.out / "demos", args.seed, spread=args.spread)
        timing.teaching += seconds
        started = time.perf_counter()
        options, solver = settings(args.undo, dataclasses.replace(skill_options(spec), phases=args.phases))
        frame = spec.skill_frame()
        skill = MultiModeSkill.fit(recordings, options, frame)
        skills[spec.name] = {"skill": skill, "recordings": recordings}
        chosen = {"selected": skill.selection_labels()}
        planned = {"selected": skill.step_selection_labels()}
        object_methods = [(m, skill, STRATEGIES[m]) for m in methods]
        if "selected" in methods:
            other = MultiModeSkill.fit(recordings, dataclasses.replace(options, criterion="likelihood"), frame)
            skills[spec.name]["likelihood"] = other
            chosen[LIKELIHOOD] = other.selection_labels()
            planned[LIKELIHOOD] = other.step_selection_labels()
            if planned[LIKELIHOOD] != planned["selected"]:  # it plans otherwise
                object_methods.append((LIKELIHOOD, other, "selected"))
        timing.fitting += time.perf_counter() - started
        selections[spec.name] = chosen
        step_selections[spec.name] = planned
        reports.append(f"{spec.name}\n{skill.report()}\n(likelihood criterion selects {chosen.get(LIKELIHOOD)})")
        config = {
            "task": task,
            "demonstrations": DEMONSTRATIONS,
            "skill": options.to_json(),
            "solver": solver.to_json(),
            "trials": trial_options.to_json(),
            "undo": sorted(set(args.undo)),
            "seed": args.seed,
            **({} if args.spread == "narrow" else {"spread": args.spread}),  # narrow: the logs as before spreads
            "source": spec.source,
            "mode_demos": skill.mode_demos,
            "skill_frame": "object" if spec.hinge is None else "hinge",
        }
        log.register(f"{spec.name} seed {args.seed}", config, sim_fingerprint(config, recordings, spec))
        for name, fitted in (("", skill), (".likelihood", skills[spec.name].get("likelihood"))):
            if fitted is not None:  # after the log accepted this configuration: the figures load them
                fitted.save(args.out / "skills" / f"{spec.name}{name}.skill")
        fields = {"task": spec.name, "seed": args.seed, "object_noise": trial_options.object_noise is not None}
        for method, fitted, strategy in object_methods:
            columns.setdefault(method, None)
            todo = sorted(set(range(args.trials)) - log.done(task=spec.name, method=method, seed=args.seed))
            cells.append(
                SimCell.draw(
                    spec,
                    method,
                    fitted,
                    dataclasses.replace(solver, strategy=strategy),
                    args.seed,
                    todo,
                    trial_options,
                    args.out,
                    fields,
                )
            )
    run_sweep(cells, log, executor, timing)
    timing.total = time.perf_counter() - wall
    (args.out / "determinants.txt").write_text("\n\n".join(reports) + "\n")
    summary = {
        t: {m: {"successes": c["successes"], "trials": c["trials"]} for m, c in ms.items()}
        for t, ms in log.summary().items()
        if t in skills
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    (args.out / "timing.json").write_text(
        json.dumps(
            {
                "this_run": dataclasses.asdict(timing),
                "logged_trials": log.seconds(),
            },
            indent=2,
        )
    )
    return {
        "summary": summary,
        "skills": skills,
        "selection": selections,
        "step_selection": step_selections,
        "timing": timing,
        "methods": list(columns),
        "records": log.records,
        "specs": specs,
    }


# -- the table -------------------------------------------------------------------------------
def markdown_table(result: dict, title: str) -> str:
    """Table I as Markdown: objects as rows, methods as columns; ``selected`` cells carry the
    system chosen per phase in brackets; counts under 80% in bold; failure reasons per cell."""
    methods = result["methods"]
    reasons: dict[tuple[str, str], Counter] = {}
    for r in result["records"]:
        if not r["success"]:
            reasons.setdefault((r["task"], r["method"]), Counter())[r["reason"]] += 1
    lines = [f"# {title}", "", "| object | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for name, cells in result["summary"].items():
        n_modes = len(result["skills"][name]["skill"].modes)
        row = [name + (f" (modes {n_modes})" if n_modes > 1 else "")]
        for m in methods:
            c = cells.get(m)
            if c is None:
                row.append("=" if m == LIKELIHOOD else "")
                continue
            count = f"{c['successes']}/{c['trials']}"
            if c["successes"] < 0.8 * c["trials"]:
                count = f"**{count}**"
            if m in result["selection"][name]:
                count += " [" + " ".join(result["selection"][name][m]) + "]"
            why = reasons.get((name, m))
            if why:
                count += "<br>" + ", ".join(f"{k} {v}" for k, v in why.most_common())
            row.append(count)
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        f"{LIKELIHOOD}: `selected` under the likelihood criterion, run only where it selects otherwise "
        "(`=`: it plans the same systems as `selected`). Brackets: the system selected per phase (M1 Cartesian, "
        "M2 cylindrical, M3 spherical; `|` between the modes). Bold: under 80%. Below each count: the failure reasons. "
        "(modes N): the demonstrations grasp from N distinct directions, one skill each; every trial is "
        "planned under each and keeps the plan of lowest cost.",
        "",
        "Planned per step (steps first-last of each system; the per-step references blend neighbouring "
        "phases, so near a phase boundary the system planned can differ from the phase's):",
        "",
    ]
    for name, planned in result.get("step_selection", {}).items():
        runs = {m: ", ".join(labels).replace(", |, ", " | ") for m, labels in planned.items()}
        lines += [f"- {name}: " + "; ".join(f"`{m}` {text}" for m, text in runs.items())]
    return "\n".join(lines) + "\n"


def publish(result: dict, out: Path, filename: str, title: str, figures: bool) -> None:
    """Write and print the Markdown table ``out/filename``, print the time split, draw the figures."""
    table = markdown_table(result, title)
    (out / filename).write_text(table)
    print(table)
    t = result["timing"]
    print(
        f"wall {t.total:.0f} s: teaching {t.teaching:.0f}, fitting {t.fitting:.0f}, planning {t.planning:.0f}, "
        f"simulation {t.simulation:.0f} (summed over workers); CPU: planning {t.planning_cpu:.0f}, "
        f"simulation {t.simulation_cpu:.0f}"
    )
    if figures:
        from experiments import panda_figures  # matplotlib only when figures are asked for

        for path in panda_figures.draw_all(result, out):
            print(f"figure: {path}")
