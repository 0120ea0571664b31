"""The main job (`make reproduce`): every experiment of the project on its defaults.

    python -m experiments.reproduce [--out results]

Runs the geometry table (synthetic grasp poses), the planar Table II at both scales, and the
planar grasping and box-opening experiments at the paper's scale (50 trials per method and
seed, seeds 0-4: about 9 minutes of CPU, one thread), then a quick Table I and Panda box opening
in PyBullet (``QUICK_TRIALS`` trials per object and method). Interrupted runs resume where they stopped.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments import box_opening, geometry_table, planar_box_opening, planar_grasp, planar_table, table1

#: Trials per object and method of the quick Panda runs (the full sweeps: ``--trials 50``).
QUICK_TRIALS = 3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Run every experiment on its built-in defaults.")
    parser.add_argument("--out", type=Path, default=Path("results"), help="root output folder")
    args = parser.parse_args(argv)
    geometry_table.main(["--out", str(args.out / "geometry_table")])
    planar_table.main(["--out", str(args.out / "planar_table")])
    planar_grasp.main(["--out", str(args.out / "planar_grasp")])
    planar_box_opening.main(["--out", str(args.out / "planar_box_opening")])
    table1.main(["--trials", str(QUICK_TRIALS), "--out", str(args.out / "table1")])
    box_opening.main(["--trials", str(QUICK_TRIALS), "--out", str(args.out / "box_opening")])


if __name__ == "__main__":
    main()
