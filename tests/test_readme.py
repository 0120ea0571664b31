"""The front page's and the library page's examples run as written, and every document the
front page names exists."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _example(path: Path) -> str:
    return re.search(r"```python\n(.*?)```", path.read_text(), re.S).group(1)


@pytest.mark.pybullet
def test_readme_example_fits_plans_and_executes(chips_can_demos, tmp_path, monkeypatch):
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "chips_can").symlink_to(chips_can_demos)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(_example(ROOT / "README.md"), "README.md", "exec"), namespace)
    assert len(namespace["recordings"]) == 6 and len(namespace["skill"].modes) == 2
    assert namespace["plans"].states.shape[:1] == (4,)
    # The comment in the example states the outcome; the simulator decides it.
    assert [v.reason for v in namespace["verdicts"]] == ["success"] * 4


def test_library_example_runs():
    namespace: dict = {}
    exec(compile(_example(ROOT / "docs" / "library.md"), "docs/library.md", "exec"), namespace)
    assert namespace["plan"].q.shape == (4, 40, 7)
    assert (namespace["skill"].selected == 1).all()  # the ring is cylindrical


def test_the_documents_the_front_page_names_exist():
    text = (ROOT / "README.md").read_text()
    named = set(re.findall(r"`((?:docs/)?[\w./-]+\.md)`", text)) | set(re.findall(r"\]\(([\w./-]+)\)", text))
    assert {"docs/results.md", "docs/library.md", "CONTRIBUTING.md", "docs/images/chips_can_filmstrip.png"} <= named
    missing = sorted(n for n in named if not (ROOT / n).exists())
    assert not missing, missing
