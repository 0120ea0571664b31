"""Shared machinery of the experiment scripts: a resumable trial log and the summary file.

Every trial is one JSON line in ``trials.jsonl``, written as soon as it is scored, so an
interrupted run resumes where it stopped (trials already logged are not run again).
``summary.json`` is ``{task: {method: {"successes": int, "trials": int}}}``.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path


class TrialLog:
    """Append-only log of scored trials in ``folder/trials.jsonl``.

    Args:
        folder: output folder (created).
        config: the run's settings; a log written with other settings is not resumed but
            raises, so results of different set-ups never mix.
    """

    def __init__(self, folder: Path, config: dict):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / "trials.jsonl"
        config_path = self.folder / "config.json"
        if config_path.exists() and self.path.exists():
            previous = json.loads(config_path.read_text())
            if previous != config:
                raise ValueError(
                    f"{self.folder} holds trials of another configuration ({previous}); "
                    "use another --out or delete it"
                )
        config_path.write_text(json.dumps(config, indent=2, sort_keys=True))
        self.records: list[dict] = []
        if self.path.exists():
            self.records = [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]

    def done(self, task: str, method: str) -> set[int]:
        """Indices of the trials of ``method`` on ``task`` already logged."""
        return {r["trial"] for r in self.records if r["task"] == task and r["method"] == method}

    def append(self, record: dict) -> None:
        """Log one trial (keys ``task``, ``method``, ``trial``, ``success`` at least)."""
        self.records.append(record)
        with self.path.open("a") as handle:
            handle.write(json.dumps(record) + "\n")

    def summary(self) -> dict:
        """Write and return ``summary.json``."""
        table: dict = defaultdict(dict)
        for r in self.records:
            cell = table[r["task"]].setdefault(r["method"], {"successes": 0, "trials": 0})
            cell["trials"] += 1
            cell["successes"] += int(r["success"])
        (self.folder / "summary.json").write_text(json.dumps(table, indent=2))
        return dict(table)


def print_summary(summary: dict) -> None:
    """Print success counts, one line per task and method."""
    for task, methods in summary.items():
        cells = "  ".join(f"{m}: {c['successes']}/{c['trials']}" for m, c in methods.items())
        print(f"{task:<14} {cells}")
