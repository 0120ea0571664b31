"""The Panda experiments' command line: which objects run (``--objects`` and ``--object-spec``)."""

from __future__ import annotations

import shutil

import pytest

from experiments import panda
from torchgeom.sim.objects import objects_dir


def _names(argv, defaults=("chips_can", "baseball")):
    args = panda.arguments("t", "out", list(defaults), "noise").parse_args(argv)
    specs, methods = panda.parse_lists(args)
    return [s.name for s in specs], [s.source for s in specs], methods


def test_without_either_option_the_defaults_run():
    assert _names([])[0] == ["chips_can", "baseball"]


def test_an_object_spec_without_objects_runs_the_given_files_only(tmp_path):
    own = tmp_path / "my_can.toml"
    shutil.copy(objects_dir() / "chips_can.toml", own)
    names, sources, _ = _names(["--object-spec", str(own)])
    assert names == ["chips_can"] and sources == [str(own)]


def test_a_specs_object_may_also_be_named_in_objects_and_runs_once(tmp_path):
    own = tmp_path / "my_can.toml"
    shutil.copy(objects_dir() / "chips_can.toml", own)
    names, sources, _ = _names(["--objects", "baseball,chips_can", "--object-spec", str(own)])
    assert names == ["baseball", "chips_can"] and sources[1] == str(own)  # the file, in the order named


def test_unknown_methods_and_empty_lists_are_refused_by_option():
    with pytest.raises(SystemExit, match="--methods: unknown"):
        _names(["--methods", "M9"])
    with pytest.raises(SystemExit, match="--objects / --object-spec: no object given"):
        _names(["--objects", ""])


def test_a_spread_the_objects_files_lack_is_refused_by_option():
    assert _names(["--spread", "wide"])[0] == ["chips_can", "baseball"]  # both have [teacher.wide]
    with pytest.raises(SystemExit, match="--spread wide: no such teacher in the files of lid_box"):
        _names(["--spread", "wide", "--objects", "chips_can,lid_box"])
