"""Smoke runs of the experiment scripts on small settings."""

import json

from experiments import geometry_table


def test_geometry_table_selects_the_known_geometry(tmp_path, capsys):
    table = geometry_table.main(["--samples", "12", "--seed", "1", "--out", str(tmp_path)])
    assert min(table["ring"], key=table["ring"].get) == "cylindrical"
    assert min(table["face"], key=table["face"].get) == "cartesian"
    saved = json.loads((tmp_path / "logdet.json").read_text())
    assert saved["logdet"] == table
    assert "selected" in capsys.readouterr().out
