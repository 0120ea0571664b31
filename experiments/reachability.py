"""Where the Panda can demonstrate each grasp object: the teacher's reachability over its
grasp family's parameters, the ground for the wide teacher variants (``[teacher.wide]``).

    python -m experiments.reachability --out results/reachability [--objects chips_can,bowl] [--no-execute]

Per object, every grid point is the teacher's noise-free demonstration of one grasp, planned by
inverse kinematics from the home pose and executed in the simulator through the lift
(``torchgeom.sim.reachability.scan``). Writes ``OUT/NAME.json`` (the grid and each point's
reason: ``success``, ``ik`` or the simulator's failure) as each object finishes (a rerun
skips objects already scanned with the same grid), ``OUT/NAME.png`` (the grid, reachable points
filled) and prints the widest reachable azimuth arc where azimuth is scanned.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from torchgeom.sim.objects import load_object
from torchgeom.sim.reachability import Reachability, scan, widest_arc

#: The grids scanned per object: the family's free directions (degrees and metres).
GRIDS: dict[str, dict[str, list[float]]] = {
    "chips_can": {"azimuth_bands": list(range(0, 360, 20)), "tilt": [0.0, 4.0, 8.0]},
    "bowl": {"azimuth_bands": list(range(0, 360, 20)), "tilt": [0.0, 15.0]},
    "baseball": {"polar": [0.0, 15.0, 30.0, 45.0, 60.0], "azimuth_bands": list(range(0, 360, 45))},
    "cracker_box": {"roll": list(range(-90, 91, 30)), "offset.1": [-0.06, -0.03, 0.0, 0.03, 0.06]},
    "rubiks_cube": {"roll": list(range(-90, 91, 15))},
    "pitcher": {"azimuth_bands": list(range(120, 241, 10)), "height": [0.06, 0.09, 0.12]},
}


def figure(result: Reachability, path: Path) -> None:
    """The grid, one cell per point: reachable filled, each failure labelled by its reason."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result.axes)
    reasons = result.reasons if len(names) == 2 else result.reasons[:, None]
    ys = result.axes[names[1]] if len(names) == 2 else [0.0]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(result.axes[names[0]])), 1.2 + 0.6 * len(ys)))
    colours = matplotlib.colors.ListedColormap(["0.92", "tab:green"])
    ax.imshow((reasons == "success").T.astype(float), origin="lower", cmap=colours, vmin=0, vmax=1, aspect="auto")
    for (i, j), reason in np.ndenumerate(reasons):
        if reason != "success":
            ax.text(i, j, reason.replace("_", "\n"), ha="center", va="center", fontsize=6, color="0.3")
    ax.set_xticks(range(len(result.axes[names[0]])), [f"{v:g}" for v in result.axes[names[0]]], fontsize=7)
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1] if len(names) == 2 else "")
    ax.set_title(f"{result.object_name}: the teacher's demonstration succeeds (green)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def arcs(result: Reachability) -> list[str]:
    """The widest reachable azimuth arc per value of the other axis (azimuth scans over the
    whole circle only)."""
    if "azimuth_bands" not in result.axes or len(result.axes) != 2:
        return []
    names = list(result.axes)
    k = names.index("azimuth_bands")
    other = names[1 - k]
    az = result.axes["azimuth_bands"]
    if az[-1] - az[0] + (az[1] - az[0]) < 360:
        return []
    out = []
    for j, v in enumerate(result.axes[other]):
        ok = result.reachable[:, j] if k == 0 else result.reachable[j, :]
        if ok.any():
            lo, hi = widest_arc(az, ok)
            out.append(f"{other} {v:g}: widest reachable azimuth arc {lo:g}-{hi:g} degrees")
        else:
            out.append(f"{other} {v:g}: no azimuth reachable")
    return out


def main(argv: Sequence[str] | None = None) -> list[Reachability]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--objects", default=",".join(GRIDS), help=f"comma-separated (default {','.join(GRIDS)})")
    parser.add_argument("--out", type=Path, default=Path("results/reachability"), help="output folder")
    parser.add_argument("--no-execute", action="store_true", help="inverse kinematics only, no simulator")
    args = parser.parse_args(argv)
    objects = [o for o in args.objects.split(",") if o]
    unknown = sorted(set(objects) - set(GRIDS))
    if unknown:
        parser.error(f"--objects: no reachability grid for {unknown}; known: {', '.join(GRIDS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in objects:
        path = args.out / f"{name}.json"
        grid = {k: [float(v) for v in vs] for k, vs in GRIDS[name].items()}
        done = json.loads(path.read_text()) if path.exists() else None
        if done and done["axes"] == grid and done.get("execute") == (not args.no_execute):
            result = Reachability(name, done["axes"], np.array(done["reasons"], dtype=object))
        else:
            result = scan(load_object(name), grid, execute=not args.no_execute, progress=True)
            path.write_text(json.dumps({**result.to_json(), "execute": not args.no_execute}, indent=1))
        figure(result, args.out / f"{name}.png")
        print(f"{name}: {int(result.reachable.sum())} of {result.reasons.size} grasps reachable")
        for line in arcs(result):
            print("  " + line)
        results.append(result)
    return results


if __name__ == "__main__":
    main()
