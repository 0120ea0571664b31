"""Table I of the paper (sec. IV-C): grasping six objects with the Panda, scored by physics.

    python -m experiments.table1 [--trials 50] [--objects chips_can,cracker_box] [--methods M1,selected]
                                 [--workers 2] [--object-noise] [--object-spec my.toml] [--out results/table1]

Per object: six taught demonstrations, a skill of four phases in the Cartesian (M1), cylindrical
(M2) and spherical (M3) systems, and trials of M1, M2, M3 (one system each), ``selected`` (the
paper, logdet criterion; also ``selected:likelihood`` where that criterion selects otherwise)
and ``fusion``. Writes ``trials.jsonl``, ``summary.json``, ``table1.md``, the plans
(``plans/*.npz``, replayable with ``python -m experiments.replay``) and the figures. A rerun
with the same ``--out`` resumes; one with another configuration is refused.
"""

from __future__ import annotations

from collections.abc import Sequence

from experiments import panda
from torchgeom.sim import object_names

GRASP_OBJECTS = [n for n in object_names() if n != "lid_box"]


def main(argv: Sequence[str] | None = None) -> dict:
    parser = panda.arguments(
        __doc__.split("\n")[0],
        "results/table1",
        GRASP_OBJECTS,
        f"perturb each trial's object: position within {100 * panda.OBJECT_NOISE[0]:g} cm, "
        f"yaw within {panda.OBJECT_NOISE[1]:g} degrees (default off, as in Table I)",
    )
    args = parser.parse_args(argv)
    result = panda.run(args, "table1", panda.OBJECT_NOISE)
    noise = " with object noise" if args.object_noise else ""
    title = f"Table I{noise}: successful grasps by physics (seed {args.seed})"
    panda.publish(result, args.out, "table1.md", title, figures=not args.no_figures)
    return result


if __name__ == "__main__":
    main()
