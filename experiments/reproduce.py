"""The main job (`make reproduce`): every experiment of the project on its defaults.

    python -m experiments.reproduce [--out results]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments import geometry_table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Run every experiment on its built-in defaults.")
    parser.add_argument("--out", type=Path, default=Path("results"), help="root output folder")
    args = parser.parse_args(argv)
    geometry_table.main(["--out", str(args.out / "geometry_table")])


if __name__ == "__main__":
    main()
