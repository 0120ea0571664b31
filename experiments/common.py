"""Shared helpers of the experiment scripts that write one JSON report: the parsed command line
as JSON (:func:`json_options`) and the report's file (:func:`write_report`). The trial log the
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
