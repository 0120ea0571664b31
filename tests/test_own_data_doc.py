"""docs/own-data.md runs as written: its ``sh`` and ``python`` blocks, in order, in an empty
folder, on the teacher's demonstrations; each ``output`` block matches what the command
before it printed ("..." stands for anything); its plan-file table lists the plan file's fields."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from torchgeom.imitation.planning import PLAN_FIELDS

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "own-data.md"


def blocks(text: str) -> list[tuple[str, str]]:
    """``(language, body)`` of every fenced code block, in order."""
    return re.findall(r"^```(\w+)\n(.*?)^```", text, flags=re.S | re.M)


def _pattern(line: str) -> re.Pattern:
    return re.compile(".*".join(re.escape(part) for part in line.split("...")))


def assert_output_matches(expected: str, actual: str) -> None:
    """Every line of ``expected`` matches a line of ``actual``, in order (other lines may come between)."""
    lines = actual.splitlines()
    i = 0
    for want in expected.strip().splitlines():
        pattern = _pattern(want.strip())
        while i < len(lines) and not pattern.fullmatch(lines[i].strip()):
            i += 1
        assert i < len(lines), f"the page shows\n  {want}\nbut the command printed\n{actual}"
        i += 1


def test_the_plan_file_table_lists_the_plan_fields():
    table = re.findall(r"^\| `(\w+)` \|", PAGE.read_text(), flags=re.M)
    assert table == list(PLAN_FIELDS)


def test_the_page_has_commands_and_checked_outputs():
    kinds = [language for language, _ in blocks(PAGE.read_text())]
    assert kinds.count("sh") >= 5 and kinds.count("output") >= 3 and "python" in kinds


@pytest.mark.pybullet
def test_the_walk_through_runs_as_written(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg")
    printed = ""
    for language, body in blocks(PAGE.read_text()):
        if language == "sh":
            printed = ""
            for line in body.strip().splitlines():
                argv = shlex.split(line)
                assert argv[0] == "python", line
                done = subprocess.run(
                    [sys.executable, *argv[1:]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
                )
                assert done.returncode == 0, f"{line}\n{done.stdout}\n{done.stderr}"
                printed += done.stdout
        elif language == "python":
            done = subprocess.run(
                [sys.executable, "-c", body], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
            )
            assert done.returncode == 0, f"{body}\n{done.stdout}\n{done.stderr}"
            printed = done.stdout
        elif language == "output":
            assert_output_matches(body, printed)
    assert (tmp_path / "can_report" / "timeline.png").exists() and (tmp_path / "lid_plans.npz").exists()
