"""The package's own facts agree with its metadata."""

import subprocess
import sys
from pathlib import Path

import tomllib

import torchgeom
from torchgeom.version import __version__

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_is_the_one_of_pyproject():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert torchgeom.__version__ == __version__ == declared


def test_import_torchgeom_loads_no_plotting_library():
    # A notebook keeps its own matplotlib backend: figures import matplotlib when drawn, and
    # pytorch_kinematics (whose ik module imports pyplot) when a chain is built.
    code = (
        "import sys, torchgeom, torchgeom.sim, torchgeom.imitation, torchgeom.trials;"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'pytorch_kinematics'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
