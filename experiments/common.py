"""Shared helpers of the experiment scripts: the parsed command line as JSON
(:func:`json_options`), a JSON report's file (:func:`write_report`), comma-separated choices and
integers read with errors that name the option (:func:`choices`, :func:`ints`). The trial log the
sweeps share is the library's (:mod:`torchgeom.trials.log`)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path


def json_options(args: argparse.Namespace, leave_out: Sequence[str] = ()) -> dict:
    """The parsed command line ``args`` as a JSON-able dict sorted by name (paths as strings),
    without the options named in ``leave_out``."""
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in sorted(vars(args).items()) if k not in leave_out}


def write_report(path: Path, report: dict) -> None:
    """Write ``report`` to ``path`` as indented JSON (creating its folder) and print where."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2))
    print(f"wrote {path}")


def choices(text: str, option: str, allowed: Sequence[str]) -> list[str]:
    """The distinct comma-separated items of ``text`` (in order), each one of ``allowed``, or
    ``SystemExit`` naming ``option``."""
    items = list(dict.fromkeys(x for x in text.split(",") if x))
    unknown = [x for x in items if x not in allowed]
    if unknown or not items:
        raise SystemExit(f"{option}: unknown {unknown or 'empty list'}; choose from {','.join(allowed)}")
    return items


def ints(text: str, option: str, low: int) -> list[int]:
    """The distinct comma-separated integers of ``text``, sorted, each ``>= low``, or
    ``SystemExit`` naming ``option``."""
    try:
        values = sorted({int(x) for x in text.split(",") if x})
    except ValueError:
        raise SystemExit(f"{option}: expected comma-separated integers, got {text!r}") from None
    if not values or values[0] < low:
        raise SystemExit(f"{option}: expected integers >= {low}, got {text!r}")
    return values
