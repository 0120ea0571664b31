"""Smoke runs of the experiment scripts on small settings."""

import importlib
import json
import math
import warnings

import pytest
import torch

from experiments import geometry_table
from torchgeom import Skill, systems_2d


def test_geometry_table_selects_the_known_geometry(tmp_path, capsys):
    table = geometry_table.main(["--samples", "12", "--seed", "1", "--out", str(tmp_path)])
    assert min(table["ring"], key=table["ring"].get) == "cylindrical"
    assert min(table["face"], key=table["face"].get) == "cartesian"
    saved = json.loads((tmp_path / "logdet.json").read_text())
    assert saved["logdet"] == table
    likelihood = saved["likelihood"]
    assert likelihood["ring"]["cartesian"] == table["ring"]["cartesian"]  # no volume term in Cartesian
    assert likelihood["ring"]["cylindrical"] < table["ring"]["cylindrical"]  # log rho < 0 at rho < 1 m
    assert "selected" in capsys.readouterr().out


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_planar_grasp_smoke_run_writes_results_and_resumes(tmp_path, capsys):
    from experiments import planar_grasp

    argv = [
        "--trials",
        "2",
        "--seeds",
        "0",
        "1",
        "--max-iter",
        "5",
        "--batch",
        "2",
        "--shown",
        "2",
        "--out",
        str(tmp_path),
    ]
    summary = planar_grasp.main(argv)
    assert (
        "scale paper: arm links 2, 2, 1; task lengths x4 of the metre set-up; joint limits: none"
        in capsys.readouterr().out
    )
    assert set(summary["planar_grasp"]) == {"M1", "M2", "selected", "fusion"}
    assert all(c["trials"] == 4 and set(c["per_seed"]) == {"0", "1"} for c in summary["planar_grasp"].values())
    records = _lines(tmp_path / "trials.jsonl")
    assert len(records) == 16 and {"success", "along_error", "lateral_error", "solver", "seed"} <= set(records[0])
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved == summary
    for name in ("planar_grasp_gaussians.png", "planar_grasp_reproductions.png", "planar_grasp_phases.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    # Resuming runs nothing new; more trials add only the missing ones, with the same set-ups.
    planar_grasp.main(argv + ["--no-plots"])
    assert len(_lines(tmp_path / "trials.jsonl")) == 16
    planar_grasp.main(
        ["--trials", "3", "--seeds", "0", "--max-iter", "5", "--methods", "M2", "--no-plots", "--out", str(tmp_path)]
    )
    extended = _lines(tmp_path / "trials.jsonl")
    assert len(extended) == 17 and (extended[-1]["seed"], extended[-1]["trial"]) == (0, 2)
    with pytest.raises(ValueError, match="another configuration"):
        planar_grasp.main(["--trials", "2", "--seeds", "0", "--max-iter", "6", "--out", str(tmp_path), "--no-plots"])


def test_trial_setups_do_not_depend_on_the_number_of_trials():
    from experiments import planar, planar_grasp

    task = planar_grasp.make_task(planar.SCALES["paper"], 0)
    few, many = planar.trial_setups(task, 0, 3), planar.trial_setups(task, 0, 7)
    for a, b in zip(few, many):
        assert torch.equal(a, b[:3])
    other = planar.trial_setups(task, 1, 3)
    assert not torch.equal(few[0], other[0])


def test_planar_box_opening_smoke_run_at_metre_scale(tmp_path, capsys):
    from experiments import planar_box_opening

    argv = [
        "--trials",
        "2",
        "--seed",
        "3",
        "--scale",
        "metre",
        "--joint-limits",
        "pi",
        "--max-iter",
        "5",
        "--out",
        str(tmp_path),
        "--no-plots",
        "--methods",
        "M2",
        "fusion",
    ]
    with pytest.warns(UserWarning, match="only 1 demonstration"):
        summary = planar_box_opening.main(argv)
    assert summary["planar_box_opening"]["M2"]["trials"] == 2
    assert (
        "scale metre: arm links 0.5, 0.4, 0.3; task lengths x1 of the metre set-up; joint limits: pi"
        in capsys.readouterr().out
    )
    assert "M2 polar" in (tmp_path / "determinants.txt").read_text()


def _skill(module, unit: float, criterion: str, reg: float = 1e-6) -> Skill:
    positions, angles = module.demonstrations(torch.Generator().manual_seed(0), unit)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the box's single demonstration
        return Skill.fit(positions, angles, systems_2d(), 3, criterion=criterion, reg=reg, phase_reg=reg)


@pytest.mark.parametrize("task", ["planar_grasp", "planar_box_opening"])
@pytest.mark.parametrize("factor", [0.25, 4.0, 40.0])
def test_likelihood_selection_is_unchanged_when_positions_are_scaled(task, factor):
    """Scaling positions by c adds 2 log c per position coordinate to the Cartesian determinant
    (two coordinates), and to the polar one 2 log c (radius) plus 2 log c (the volume term
    2 E[log rho]): the same shift, so the likelihood criterion selects the same systems. The
    ridges of the Gaussians and of the phase GMM are in absolute units and do not scale: they
    are made negligible here (at the default 1e-6 the box's hold phase, with a variance of a few
    1e-6 m^2, changes its selection between the metre and the paper scale)."""
    module = importlib.import_module(f"experiments.{task}")
    base, scaled = _skill(module, 1.0, "likelihood", 1e-12), _skill(module, factor, "likelihood", 1e-12)
    assert torch.equal(base.selected, scaled.selected)
    assert torch.equal(base.selected_per_phase, scaled.selected_per_phase)
    shift = scaled.phase_scores - base.phase_scores
    torch.testing.assert_close(shift, torch.full_like(shift, 4 * math.log(factor)), atol=1e-4, rtol=0)


def test_logdet_selection_can_change_when_positions_are_scaled():
    """Under ``logdet`` the Cartesian score moves by 4 log c and the polar one by 2 log c, so a
    change of units alone changes what is selected."""
    from experiments import planar_grasp

    small, large = _skill(planar_grasp, 0.01, "logdet", 1e-12), _skill(planar_grasp, 100.0, "logdet", 1e-12)
    assert (small.selected_per_phase == 0).all()  # centimetre-small spreads: Cartesian wins
    assert (large.selected_per_phase == 1).all()  # the same data in larger units: polar wins
    shift = (large.phase_scores - small.phase_scores) / math.log(1e4)
    torch.testing.assert_close(shift, torch.tensor([[4.0] * 3, [2.0] * 3], dtype=shift.dtype), atol=1e-3, rtol=0)


def test_json_reports_keep_every_option_and_paths_as_text(tmp_path, capsys):
    import argparse
    from pathlib import Path

    from experiments.common import json_options, write_report

    args = argparse.Namespace(out=Path("a/b.json"), trials=3, seeds=[0, 1], batch=25)
    assert json_options(args) == {"batch": 25, "out": "a/b.json", "seeds": [0, 1], "trials": 3}
    assert list(json_options(args, ("batch",))) == ["out", "seeds", "trials"]
    path = tmp_path / "new" / "report.json"
    write_report(path, {"config": json_options(args), "rows": [1.5]})
    assert json.loads(path.read_text()) == {"config": json_options(args), "rows": [1.5]}
    assert f"wrote {path}" in capsys.readouterr().out
