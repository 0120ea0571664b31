"""Teacher spreads: ``[teacher.wide]`` variants of an object's teacher, and the reachability scan
they are chosen from."""

from __future__ import annotations

import numpy as np
import pytest

from torchgeom.sim import load_object, object_names
from torchgeom.sim.objects import objects_dir
from torchgeom.sim.reachability import pinned_family, scan, widest_arc

# The can's file without its own variant, so that each test adds the one it needs.
CAN = (objects_dir() / "chips_can.toml").read_text().split("\n[teacher.wide]")[0]


def _can(tmp_path, extra: str):
    path = tmp_path / "can.toml"
    path.write_text(CAN + extra)
    return load_object(path)


def test_a_variant_replaces_only_the_keys_it_sets(tmp_path):
    spec = _can(tmp_path, "\n[teacher.wide]\nazimuth_bands = [[100.0, 260.0]]\ntilt = [0.0, 4.0]\n")
    assert spec.spreads == ("narrow", "wide")
    narrow, wide = spec.spread("narrow"), spec.spread("wide")
    assert narrow is spec and narrow.teacher.azimuth_bands == ((110.0, 150.0), (210.0, 250.0))
    assert wide.teacher.azimuth_bands == ((100.0, 260.0),) and wide.teacher.tilt == (0.0, 4.0)
    # Everything else is the [teacher] table's, and the object is the same object.
    assert wide.teacher.dwell == narrow.teacher.dwell and wide.teacher.grasp_height == narrow.teacher.grasp_height
    assert wide.name == spec.name and wide.shapes == spec.shapes and wide.position == spec.position
    with pytest.raises(ValueError, match=r"spread must be one of \['narrow', 'wide'\] for chips_can"):
        spec.spread("huge")


def test_a_bad_variant_is_refused_by_its_table_name(tmp_path):
    with pytest.raises(ValueError, match=r"unknown key \[teacher.wide\].azimuth for family 'ring'"):
        _can(tmp_path, "\n[teacher.wide]\nazimuth = [[100.0, 260.0]]\n")
    with pytest.raises(ValueError, match=r"\[teacher.wide\].tilt"):
        _can(tmp_path, "\n[teacher.wide]\ntilt = [0.0]\n")
    with pytest.raises(ValueError, match=r"\[teacher.narrow\] is the \[teacher\] table itself"):
        _can(tmp_path, "\n[teacher.narrow]\ntilt = [0.0, 1.0]\n")


def test_every_grasp_object_has_a_wide_teacher():
    for name in object_names():
        spec = load_object(name)
        if spec.task == "grasp":
            assert spec.spreads == ("narrow", "wide"), name


def test_pinning_fixes_the_scanned_parameters_and_removes_the_noise():
    can = load_object("chips_can").teacher
    pinned = pinned_family(can, {"azimuth_bands": 180.0, "tilt": 5.0})
    assert pinned.azimuth_bands == ((180.0, 180.0),) and pinned.tilt == (5.0, 5.0)
    assert pinned.position_noise == pinned.angle_noise == pinned.start_noise == 0.0
    (grasp,) = pinned.sample(1, np.random.default_rng(0))
    approach = grasp.approach / np.linalg.norm(grasp.approach)
    # From azimuth 180 (the robot's side, -x), tilted 5 degrees down: the approach points +x and down.
    np.testing.assert_allclose(approach, [np.cos(np.radians(5)), 0.0, -np.sin(np.radians(5))], atol=1e-12)
    box = load_object("cracker_box").teacher
    assert pinned_family(box, {"offset.1": 0.03}).offset == (box.offset[0], (0.03, 0.03))
    with pytest.raises(ValueError, match="has no parameter 'azimuth'"):
        pinned_family(can, {"azimuth": 1.0})
    with pytest.raises(ValueError, match="cannot scan the family parameter 'hand_x'"):
        pinned_family(can, {"hand_x": 1.0})


def test_the_widest_arc_wraps_around_the_circle():
    az = list(range(0, 360, 30))
    ok = [True, True, False, False, True, True, True, False, False, False, True, True]
    assert widest_arc(az, ok) == (300.0, 390.0)  # 300, 330, 0, 30: four points across 0
    ok[2] = ok[3] = True
    assert widest_arc(az, ok) == (300.0, 540.0)
    assert widest_arc(az, [True] * 12) == (0.0, 360.0)
    with pytest.raises(ValueError, match="no azimuth"):
        widest_arc(az, [False] * 12)


@pytest.mark.pybullet
def test_the_scan_finds_the_side_the_robot_reaches():
    # Inverse kinematics only, the hand level: the can's side facing the robot is reachable,
    # the far side is not.
    result = scan(load_object("chips_can"), {"azimuth_bands": [0.0, 180.0], "tilt": [0.0]}, execute=False)
    assert result.reasons.tolist() == [["ik"], ["success"]]
    assert result.reachable.tolist() == [[False], [True]]
