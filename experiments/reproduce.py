"""The main job (`make reproduce`): every experiment of the project on its defaults.

    python -m experiments.reproduce [--out results]

Runs the geometry table (synthetic grasp poses), the planar grasping and the planar box
opening experiments (50 trials per method each). Interrupted runs resume where they stopped.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments import geometry_table, planar_box_opening, planar_grasp


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Run every experiment on its built-in defaults.")
    parser.add_argument("--out", type=Path, default=Path("results"), help="root output folder")
    args = parser.parse_args(argv)
    geometry_table.main(["--out", str(args.out / "geometry_table")])
    planar_grasp.main(["--out", str(args.out / "planar_grasp")])
    planar_box_opening.main(["--out", str(args.out / "planar_box_opening")])


if __name__ == "__main__":
    main()
