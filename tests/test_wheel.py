"""A non-editable install: the wheel carries every module and object file, and from another
working directory the installed package finds its objects, loads the Panda, fits and plans."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # No build isolation: the test environment has the build backend (setuptools in [test]),
    # so the test needs no network.
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", out, ROOT],
        check=True,
        cwd=out,
    )
    (path,) = out.glob("torchgeom-*.whl")
    return path


def test_the_wheel_holds_every_module_and_object_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "torchgeom").rglob("*.py")}
    data = {"torchgeom/" + p.relative_to(ROOT).as_posix() for p in (ROOT / "urdf").rglob("*") if p.is_file()}
    assert modules and data
    assert modules <= names, sorted(modules - names)
    assert data <= names, sorted(data - names)
    assert {"torchgeom/urdf/table.urdf", "torchgeom/urdf/objects/chips_can.toml"} <= data
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


@pytest.mark.pybullet
def test_the_installed_package_fits_and_plans_from_elsewhere(wheel, chips_can_demos, tmp_path):
    # A fresh environment: the wheel installed into it, the dependencies seen through a .pth
    # line (a path line adds no site directory, so the editable install's hook stays out).
    env_dir = tmp_path / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", env_dir], check=True)
    python = env_dir / "bin" / "python"
    site = Path(
        subprocess.check_output(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()
    )
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--target", site, wheel],
        check=True,
    )
    (site / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def run(*args: str) -> str:
        done = subprocess.run([python, *args], cwd=work, env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        return done.stdout

    where = run(
        "-c",
        "import torchgeom, torchgeom.sim as sim; from torchgeom.sim.objects import data_dir;"
        "print(torchgeom.__file__); print(data_dir()); print(sim.object_names()); torchgeom.Panda()",
    ).splitlines()
    assert Path(where[0]).is_relative_to(site) and Path(where[1]) == site / "torchgeom" / "urdf"
    assert "chips_can" in where[2] and "lid_box" in where[2]
    assert "fit" in run("-m", "torchgeom", "--help")
    run("-m", "torchgeom", "fit", str(chips_can_demos), "--out", "can.skill")
    argv = ["plan", "can.skill", "--object-pose", "0.55", "0", "0.125", "--starts", "2", "--max-iter", "20"]
    run("-m", "torchgeom", *argv, "--out", "plans.npz")
    assert (work / "plans.npz").stat().st_size > 0
