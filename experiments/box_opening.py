"""The Panda box opening (paper sec. IV-D, Fig. 20): open a hinged lid, scored by physics.

    python -m experiments.box_opening [--trials 50] [--methods M1,selected,fusion] [--workers 2]
                                      [--nominal-pose] [--out results/box_opening]

Six demonstrations of the lid_box (grasp the tab, pull it open along the arc about the hinge),
the skill of Table I's settings plus a dwell reference at the gripper's closing (the
demonstrations brought to one finger order first; see docs/method.md, "The box opening,
measured"), and trials of every method from the demonstrations' start
Gaussian with the box's pose varied too (position within 3 cm, yaw within 15 degrees; the paper
generalises over both; ``--nominal-pose`` keeps the box in place). A trial succeeds when the
lid opens past the object file's angle with the fingers on it and no excess force. The same
files, resume and replay as ``experiments.table1``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from experiments import panda
from torchgeom.imitation import LID_SKILL, CloseAnchor, object_defaults

#: The box's pose variation: position within this radius (m), yaw within this many degrees.
BOX_POSE = (0.03, 15.0)
#: The dwell reference at the gripper's closing: a lid's skill default (:data:`torchgeom.imitation.LID_SKILL`).
CLOSE_ANCHOR = LID_SKILL.close_anchor


def main(argv: Sequence[str] | None = None) -> dict:
    parser = panda.arguments(__doc__.split("\n")[0], "results/box_opening", ["lid_box"], "(the default here)")
    parser.add_argument(
        "--nominal-pose",
        dest="object_noise",
        action="store_false",
        help="keep the box at its nominal pose (default: varied)",
    )
    parser.add_argument(
        "--close-anchor",
        type=int,
        default=CLOSE_ANCHOR.steps,
        help=f"steps before closing that hold the demonstrations' state at closing (default {CLOSE_ANCHOR.steps}; 0: none)",
    )
    parser.add_argument(
        "--close-anchor-cov",
        choices=("key", "phase"),
        default=CLOSE_ANCHOR.cov,
        help=f"covariance of those steps: the closing states' own or the phase's (default {CLOSE_ANCHOR.cov})",
    )
    parser.set_defaults(object_noise=True)
    args = parser.parse_args(argv)
    anchor = CloseAnchor(args.close_anchor, args.close_anchor_cov) if args.close_anchor else None
    result = panda.run(
        args, "box_opening", BOX_POSE, lambda spec: dataclasses.replace(object_defaults(spec), close_anchor=anchor)
    )
    pose = "box pose varied" if args.object_noise else "box at its nominal pose"
    panda.publish(
        result,
        args.out,
        "box_opening.md",
        f"Box opening by physics ({pose}, seed {args.seed})",
        figures=not args.no_figures,
    )
    return result


if __name__ == "__main__":
    main()
