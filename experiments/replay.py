"""Re-execute one logged trial of a Panda experiment in a fresh simulator and draw its filmstrip.

    python -m experiments.replay --out results/table1 --trial chips_can/selected/3

The trial's start, object pose, seed and plan come from its plan file (``plans/*.npz``, the
library's plan file format, named in ``trials.jsonl``); the verdict is printed next to the logged one, and the filmstrip (start,
pre-grasp, grasp, lifted or opened) goes to ``OUT/replays/ID.png``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from torchgeom.imitation import load_plans
from torchgeom.sim import Verdict, filmstrip, load_object
from torchgeom.trials import execute_plan


def replay(out: Path, trial_id: str, *, frames: bool = True) -> tuple[Verdict, dict, Path | None]:
    """The new verdict of trial ``trial_id`` of the sweep in ``out``, its logged record and the filmstrip's path."""
    log = Path(out) / "trials.jsonl"
    if not log.exists():
        raise ValueError(f"--out: {out} holds no trials.jsonl")
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    matches = [r for r in records if r.get("id") == trial_id]
    if not matches:
        known = ", ".join(r["id"] for r in records[:5] if "id" in r)
        raise ValueError(f"--trial: no trial {trial_id!r} in {log} (ids look like {known}, ...)")
    record = matches[0]
    config = json.loads((Path(out) / "config.json").read_text())["groups"][f"{record['task']} seed {record['seed']}"][
        "config"
    ]
    spec = load_object(config["source"])
    plans, _, seeds = load_plans(Path(out) / record["plan_file"], [record["trial"]])
    verdict = execute_plan(spec, plans, 0, int(seeds[0]), record_frames=frames)
    path = None
    if frames and verdict.frames:
        path = Path(out) / "replays" / (trial_id.replace("/", "__").replace(":", "-") + ".png")
        path.parent.mkdir(parents=True, exist_ok=True)
        filmstrip(verdict.frames, path, f"{trial_id}: {verdict.reason}")
    return verdict, record, path


def main(argv: Sequence[str] | None = None) -> Verdict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="the sweep's output folder")
    parser.add_argument("--trial", required=True, help="the trial's id in trials.jsonl (OBJECT/METHOD/INDEX)")
    parser.add_argument("--no-frames", action="store_true", help="skip rendering and the filmstrip")
    args = parser.parse_args(argv)
    try:
        verdict, record, path = replay(args.out, args.trial, frames=not args.no_frames)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    same = (
        "the same as"
        if (verdict.success, verdict.reason) == (record["success"], record["reason"])
        else "DIFFERENT from"
    )
    print(
        f"{args.trial}: {'success' if verdict.success else 'failure'} ({verdict.reason}); {same} the logged "
        f"{'success' if record['success'] else 'failure'} ({record['reason']})"
    )
    if path is not None:
        print(f"filmstrip: {path}")
    return verdict


if __name__ == "__main__":
    main()
