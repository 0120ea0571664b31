"""The package's own facts agree with its metadata."""

import tomllib
from pathlib import Path

import torchgeom
from torchgeom.version import __version__

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_is_the_one_of_pyproject():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert torchgeom.__version__ == __version__ == declared
