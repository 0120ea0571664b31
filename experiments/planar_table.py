"""Table II at both scales: per phase, the covariance determinants of M1 (Cartesian) and M2
(polar) for the planar grasping and box-opening demonstrations, and which system each
criterion selects (``logdet``, the paper's; ``likelihood``, see ``docs/method.md``).

    python -m experiments.planar_table --seeds 0 1 2 3 4 --out results/planar_table

Prints a Markdown table per task (determinants of the first seed; selections of every seed)
and writes ``planar_table.json``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import torch

from experiments import planar, planar_box_opening, planar_grasp
from torchgeom import Skill, systems_2d

TASKS = {"planar_grasp": planar_grasp, "planar_box_opening": planar_box_opening}


def fit(module, scale: planar.Scale, seed: int, criterion: str) -> Skill:
    task = module.make_task(scale, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the box's single demonstration, known
        return Skill.fit(task.positions, task.angles, systems_2d(), task.n_phases, criterion=criterion)


def table(seeds: list[int]) -> dict:
    """``{task: {scale: {"det": [[M1 per phase], [M2 per phase]], "likelihood_score": ...,
    "selected": {criterion: [per seed: system index per phase]}}}``."""
    result: dict = {}
    for name, module in TASKS.items():
        result[name] = {}
        for scale in planar.SCALES.values():
            cell: dict = {"selected": {}}
            for criterion in ("logdet", "likelihood"):
                skills = [fit(module, scale, s, criterion) for s in seeds]
                cell["selected"][criterion] = [s.selected_per_phase.tolist() for s in skills]
                if criterion == "logdet":
                    cell["det"] = torch.stack([g.logdet() for g in skills[0].gaussians]).exp().tolist()
                else:
                    cell["likelihood_score"] = skills[0].phase_scores.tolist()
            result[name][scale.name] = cell
    return result


def markdown(result: dict, seeds: list[int]) -> str:
    """The table as Markdown: a row per task, scale and system; phases in columns."""
    lines = []
    for name, scales in result.items():
        lines += [
            f"**{name}** (covariance determinants and likelihood-criterion scores of seed {seeds[0]}; selections of seeds {seeds})",
            "",
        ]
        lines += [
            "| scale | system | det P1 | det P2 | det P3 | score P1 | score P2 | score P3 |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for scale, cell in scales.items():
            for n, system in enumerate(("M1 cartesian", "M2 polar")):
                dets = " | ".join(f"{d:.1e}" for d in cell["det"][n])
                scores = " | ".join(f"{v:.2f}" for v in cell["likelihood_score"][n])
                lines.append(f"| {scale} | {system} | {dets} | {scores} |")
            for criterion, picks in cell["selected"].items():
                per_seed = ", ".join("".join(f"M{k + 1}" for k in p) for p in picks)
                lines.append(f"| {scale} | selected by {criterion} | {per_seed} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="seeds of the demonstrations")
    parser.add_argument("--out", type=Path, default=Path("results/planar_table"), help="output folder")
    args = parser.parse_args(argv)
    result = table(args.seeds)
    for scale in planar.SCALES.values():
        print(scale.describe())
    print(markdown(result, args.seeds))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "planar_table.json").write_text(json.dumps({"seeds": args.seeds, "table": result}, indent=2))
    return result


if __name__ == "__main__":
    main()
