"""Smoke runs of the experiment scripts on small settings."""

import json

import pytest

from experiments import geometry_table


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


def test_planar_grasp_smoke_run_writes_results_and_resumes(tmp_path):
    from experiments import planar_grasp

    argv = ["--trials", "2", "--max-iter", "5", "--batch", "2", "--out", str(tmp_path)]
    summary = planar_grasp.main(argv)
    assert set(summary["planar_grasp"]) == {"M1", "M2", "selected", "fusion"}
    assert all(c["trials"] == 2 for c in summary["planar_grasp"].values())
    records = _lines(tmp_path / "trials.jsonl")
    assert len(records) == 8 and {"success", "radius_error", "solver"} <= set(records[0])
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved == summary
    for name in ("planar_grasp_gaussians.png", "planar_grasp_reproductions.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    # Resuming runs nothing new; other settings in the same folder are refused.
    planar_grasp.main(argv + ["--no-plots"])
    assert len(_lines(tmp_path / "trials.jsonl")) == 8

    with pytest.raises(ValueError, match="another configuration"):
        planar_grasp.main(["--trials", "2", "--max-iter", "6", "--out", str(tmp_path), "--no-plots"])


def test_planar_box_opening_smoke_run(tmp_path):
    from experiments import planar_box_opening

    argv = ["--trials", "2", "--max-iter", "5", "--out", str(tmp_path), "--no-plots", "--methods", "M2", "fusion"]
    with pytest.warns(UserWarning, match="only 1 demonstration"):
        summary = planar_box_opening.main(argv)
    assert summary["planar_box_opening"]["M2"]["trials"] == 2
    assert "M2 polar" in (tmp_path / "determinants.txt").read_text()
