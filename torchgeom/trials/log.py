"""A resumable, crash-safe trial log, with the fingerprint that keeps sweeps of different
set-ups apart.

Every trial is one JSON line in ``trials.jsonl``, written as soon as it is scored, so an
interrupted run resumes where it stopped: trials already logged are not run again.

- **Atomic lines.** A line is written with one ``os.write`` of the complete line on a file
  opened for appending, then flushed to disk (``fsync``). A process killed mid-write can leave
  at most a torn last line; the next run drops it with a warning (and that trial runs again).
- **Distinct trials.** A trial is identified by the record's key fields (default ``task``,
  ``method``, ``seed``, ``trial``); a repeated key counts once (the first record is kept).
- **Fingerprints.** Each group of trials (e.g. one task and seed) is registered with what
  determines its results: the result-changing settings, the demonstrations, the scorer's
  constants and the package versions (:func:`fingerprint`). A folder whose log holds the same
  group with another fingerprint is refused, so results of different set-ups never mix.
  Settings that do not change results (batch size, threads, plots) are left out by the caller
  and never block a resume.

``summary.json`` is ``{task: {method: {"successes", "trials", "per_seed": {seed: {"successes",
"trials"}}, "rate_mean", "rate_std", "reasons"}}}`` (the rates' mean and sample standard deviation
over seeds, ``rate_std`` ``null`` with one seed; the failure reasons and their counts, :func:`tally`), tasks, methods and seeds in their sorted order:
the file is a function of the set of logged trials, not of the order they finished in (which
varies with the workers), byte for byte.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from collections import Counter, defaultdict
from collections.abc import Collection, Iterable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

DEFAULT_KEY = ("task", "method", "seed", "trial")


def versions() -> dict[str, str]:
    """The versions of the packages that compute a trial: ``{"torchgeom": ..., "torch": ...}``."""
    try:
        own = metadata.version("torchgeom")
    except metadata.PackageNotFoundError:
        own = "unknown"
    return {"torchgeom": own, "torch": torch.__version__}


def fingerprint(*parts: Any) -> str:
    """A SHA-256 hex digest of ``parts``: JSON-able values and tensors (by dtype, shape and bytes),
    nested in dicts, lists and tuples."""
    digest = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            digest.update(f"tensor {t.dtype} {tuple(t.shape)}".encode())
            digest.update(t.numpy().tobytes())
        elif isinstance(x, dict):
            digest.update(b"{")
            for k in sorted(x, key=str):
                digest.update(json.dumps(str(k)).encode())
                feed(x[k])
            digest.update(b"}")
        elif isinstance(x, (list, tuple)):
            digest.update(b"[")
            for item in x:
                feed(item)
            digest.update(b"]")
        else:
            digest.update(json.dumps(x, sort_keys=True).encode())

    feed(list(parts))
    return digest.hexdigest()


class TrialLog:
    """Append-only log of scored trials in ``folder/trials.jsonl``; fingerprints in ``config.json``.

    Args:
        folder: output folder (created).
        key: the record fields that identify one trial.
    """

    def __init__(self, folder: Path, key: Sequence[str] = DEFAULT_KEY):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / "trials.jsonl"
        self.config_path = self.folder / "config.json"
        self.key = tuple(key)
        self.groups: dict[str, dict] = {}
        if self.config_path.exists() and self.path.exists():
            self.groups = json.loads(self.config_path.read_text())["groups"]
        self._records: dict[tuple, dict] = {}
        for record in self._read():
            self._records.setdefault(self._key(record), record)

    def _key(self, record: dict) -> tuple:
        return tuple(record.get(k) for k in self.key)

    def _order(self, record: dict) -> tuple:
        """A sort key of records by their key fields (numbers before text, each in its order)."""
        return tuple((0, v, "") if isinstance(v, (int, float)) else (1, 0, str(v)) for v in self._key(record))

    def _read(self) -> list[dict]:
        """The complete lines of the log; a torn last line is dropped (and cut from the file)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        lines = data.split(b"\n")
        complete, tail = lines[:-1], lines[-1]  # tail: bytes after the last newline
        records = []
        for n, line in enumerate(complete):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise ValueError(
                    f"{self.path} line {n + 1} is not a JSON record ({error}); the log is damaged"
                ) from None
        if tail.strip():
            warnings.warn(
                f"{self.path}: dropped a torn last line ({len(tail)} bytes, the run was killed mid-write); "
                "that trial runs again",
                UserWarning,
                stacklevel=3,
            )
            with self.path.open("r+b") as handle:
                handle.truncate(len(data) - len(tail))
        return records

    def register(self, group: str, config: dict, fingerprint_: str) -> None:
        """Declare the group of trials about to be logged, with its result-determining ``config``
        (JSON-able, shown in errors) and :func:`fingerprint` of everything that determines its results.

        Raises:
            ValueError: the log holds trials of ``group`` made with another fingerprint.
        """
        entry = {"config": config, "fingerprint": fingerprint_}
        previous = self.groups.get(group)
        if previous is not None and previous["fingerprint"] != fingerprint_:
            changed = sorted(
                k for k in set(previous["config"]) | set(config) if previous["config"].get(k) != config.get(k)
            )
            what = (
                f"settings {changed} differ" if changed else "the demonstrations, scorer constants or versions differ"
            )
            raise ValueError(
                f"{self.folder} holds trials of {group} from another configuration ({what}; "
                f"logged {previous['config']}); use another --out or delete it"
            )
        self.groups[group] = entry
        tmp = self.config_path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"groups": self.groups}, indent=2, sort_keys=True))
        os.replace(tmp, self.config_path)

    @property
    def records(self) -> list[dict]:
        """The logged trials, one record per distinct key, in logging order."""
        return list(self._records.values())

    def done(self, **match: Any) -> set[int]:
        """``trial`` indices of the logged records whose fields equal ``match``."""
        return {r["trial"] for r in self._records.values() if all(r.get(k) == v for k, v in match.items())}

    def append(self, record: dict) -> None:
        """Log one trial (the key fields and ``success`` at least) as one atomic, synced line."""
        missing = [k for k in (*self.key, "success") if k not in record]
        if missing:
            raise ValueError(f"record must hold the fields {missing}, got {sorted(record)}")
        key = self._key(record)
        if key in self._records:
            return
        line = (json.dumps(record) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            written = os.write(fd, line)
            if written != len(line):
                raise OSError(f"short write to {self.path}: {written} of {len(line)} bytes")
            os.fsync(fd)
        finally:
            os.close(fd)
        self._records[key] = record

    def seconds(self) -> dict:
        """Planning and simulation seconds summed over every logged trial (across resumed runs)."""
        records = self.records
        return {
            "planning": sum(r.get("plan_seconds", 0.0) for r in records),
            "simulation": sum(r.get("sim_seconds", 0.0) for r in records),
            "simulation_cpu": sum(r.get("sim_cpu_seconds", 0.0) for r in records),
            "trials": len(records),
        }

    def summary(self) -> dict:
        """Write and return ``summary.json`` (see the module docstring)."""
        table: dict = defaultdict(dict)
        for (task, method), cell in tally(sorted(self._records.values(), key=self._order), ("task", "method")).items():
            table[task][method] = cell
        (self.folder / "summary.json").write_text(json.dumps(table, indent=2))
        return dict(table)


def tally(records: Iterable[dict], by: Sequence[str]) -> dict[tuple, dict]:
    """Success counts of ``records`` per value of their fields ``by`` (keys in the order first
    seen): per cell ``successes``, ``trials``, ``per_seed`` (seed -> successes, trials), the
    per-seed rates' ``rate_mean`` and sample ``rate_std`` (None with one seed) and the failure
    ``reasons`` (reason -> count, most common first)."""
    cells: dict[tuple, dict] = {}
    reasons: dict[tuple, Counter] = defaultdict(Counter)
    for r in records:
        key = tuple(r[k] for k in by)
        cell = cells.setdefault(key, {"successes": 0, "trials": 0, "per_seed": {}})
        seed = cell["per_seed"].setdefault(str(r.get("seed")), {"successes": 0, "trials": 0})
        for c in (cell, seed):
            c["trials"] += 1
            c["successes"] += int(r["success"])
        if not r["success"]:
            reasons[key][str(r.get("reason", "unrecorded"))] += 1  # JSON keys are strings
    for key, cell in cells.items():
        rates = [s["successes"] / s["trials"] for s in cell["per_seed"].values()]
        cell["rate_mean"] = sum(rates) / len(rates)
        cell["rate_std"] = (
            math.sqrt(sum((x - cell["rate_mean"]) ** 2 for x in rates) / (len(rates) - 1)) if len(rates) > 1 else None
        )
        cell["reasons"] = dict(reasons[key].most_common())
    return cells


def select(records: Iterable[dict], **allowed: Collection) -> list[dict]:
    """The records whose field ``k`` lies in ``allowed[k]`` for every field given (e.g.
    ``trial=range(n)``: the first ``n`` trials of a log that holds more)."""
    return [r for r in records if all(r.get(k) in values for k, values in allowed.items())]


def cell_text(cell: dict | None) -> str:
    """A :func:`tally` cell as ``successes/trials (per-seed successes)``, seeds in order; "" for None."""
    if cell is None:
        return ""
    seeds = " ".join(str(s["successes"]) for _, s in sorted(cell["per_seed"].items()))
    return f"{cell['successes']}/{cell['trials']} ({seeds})"


def print_summary(summary: dict) -> None:
    """Print success counts per task and method: per seed, the total, and the rate's mean +- std over seeds."""
    for task, methods in summary.items():
        print(task)
        for method, c in methods.items():
            seeds = "  ".join(f"s{s}: {v['successes']}/{v['trials']}" for s, v in c["per_seed"].items())
            spread = "" if c["rate_std"] is None else f" +- {100 * c['rate_std']:.0f}%"
            print(f"  {method:<9} {c['successes']}/{c['trials']} ({100 * c['rate_mean']:.0f}%{spread})   {seeds}")
