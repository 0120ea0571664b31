"""Grasp families: strict parsing of [teacher] tables and the geometry of the sampled grasps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchgeom.sim.families import FAMILIES, GRASP_DEPTH, parse_family, rotate_about_axis

COMMON = {
    "pregrasp_distance": 0.12,
    "position_noise": 0.002,
    "angle_noise": 2.0,
    "start_noise": 0.1,
    "duration": [3.0, 4.0],
    "dwell": 1.0,
}
TABLES = {
    "ring": {"grasp_height": 0.01, "azimuth_bands": [[100, 160], [200, 260]], "tilt": [0, 10], "hand_x": "down"},
    "handle": {
        "center": [-0.1, 0.0],
        "height": [0.0, 0.03],
        "azimuth_bands": [[170, 190]],
        "tilt": [0, 5],
        "hand_x": "down",
    },
    "cap": {"grasp_height": 0.0, "polar": [0, 30], "azimuth_bands": [[0, 360]], "roll": [-45, 45]},
    "face": {
        "face": "+z",
        "close_axis": "y",
        "grasp_point": [0, 0, 0.02],
        "offset": [[-0.01, 0.01], [-0.02, 0.02]],
        "roll": [-5, 5],
    },
    "rim": {"radius": 0.07, "height": 0.03, "azimuth_bands": [[150, 210]], "tilt": [0, 15]},
    "hinge": {
        "grasp_point": [0.1, 0.0, 0.05],
        "approach": [0, 0, -1],
        "close": [1, 0, 0],
        "edge": [0, 1, 0],
        "edge_offset": [-0.01, 0.01],
        "open_angle": [60, 70],
        "open_time": [2, 3],
        "wrist_turn": 1.0,
    },
}


def table(family: str) -> dict:
    return {"family": family, **COMMON, **TABLES[family]}


def grasp_point(g):
    return g.position + GRASP_DEPTH * g.approach


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_samples_are_proper_hand_frames(family):
    fam = parse_family(table(family), "obj.toml")
    assert fam.name == family
    grasps = fam.sample(7, np.random.default_rng(0))
    assert len(grasps) == 7
    for g in grasps:
        R = g.rotation
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(R[:, 2], g.approach, atol=1e-12)  # fingers point along the approach
    again = fam.sample(np.int64(7), np.random.default_rng(0))  # a NumPy count is a count
    for a, b in zip(grasps, again):
        assert np.array_equal(a.position, b.position) and np.array_equal(a.rotation, b.rotation)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="n must be an int >= 1"):
            fam.sample(bad, np.random.default_rng(0))


def test_ring_grasps_come_in_horizontally_at_the_axis_from_both_bands():
    fam = parse_family({**table("ring"), "tilt": [0, 0]}, "can.toml")
    grasps = fam.sample(6, np.random.default_rng(1))
    azimuths = []
    for g in grasps:
        np.testing.assert_allclose(grasp_point(g), [0, 0, 0.01], atol=1e-12)
        assert abs(g.approach[2]) < 1e-12
        # The fingers close horizontally (hand y level) and the hand's x axis points down.
        assert abs(g.rotation[2, 1]) < 1e-12 and g.rotation[2, 0] == pytest.approx(-1.0)
        azimuths.append(math.degrees(math.atan2(-g.approach[1], -g.approach[0])) % 360)
    azimuths = np.array(azimuths)
    assert ((azimuths >= 100) & (azimuths <= 160)).sum() == 3
    assert ((azimuths >= 200) & (azimuths <= 260)).sum() == 3


def test_cap_grasps_point_at_the_centre_within_the_polar_range():
    fam = parse_family(table("cap"), "ball.toml")
    for g in fam.sample(20, np.random.default_rng(2)):
        np.testing.assert_allclose(grasp_point(g), [0, 0, 0], atol=1e-12)
        polar = math.degrees(math.acos(-g.approach[2]))
        assert -1e-9 <= polar <= 30 + 1e-9


def test_face_grasps_close_along_the_named_axis():
    fam = parse_family(table("face"), "box.toml")
    for g in fam.sample(10, np.random.default_rng(3)):
        np.testing.assert_allclose(g.approach, [0, 0, -1], atol=1e-12)
        assert abs(g.rotation[1, 1]) >= math.cos(math.radians(5)) - 1e-12  # hand y along object y
        p = grasp_point(g)
        assert abs(p[2] - 0.02) < 1e-12 and abs(p[1]) <= 0.01 + 1e-12 and abs(p[0]) <= 0.02 + 1e-12


def test_rim_grasps_close_radially_on_the_rim():
    fam = parse_family(table("rim"), "bowl.toml")
    for g in fam.sample(8, np.random.default_rng(4)):
        p = grasp_point(g)
        assert math.hypot(p[0], p[1]) == pytest.approx(0.07) and p[2] == pytest.approx(0.03)
        tangent = np.array([-p[1], p[0], 0]) / math.hypot(p[0], p[1])
        # Across the wall: the closing axis lies in the vertical plane through the axis.
        assert abs(g.rotation[:, 1] @ tangent) < 1e-12


def test_hinge_arc_turns_the_grasp_about_the_axis():
    fam = parse_family(table("hinge"), "lid.toml")
    g = fam.sample(1, np.random.default_rng(5))[0]
    assert math.radians(60) <= g.open_angle <= math.radians(70)
    origin, axis = np.array([-0.05, 0.0, 0.05]), np.array([0.0, 1.0, 0.0])
    angles = np.linspace(0, g.open_angle, 5)
    positions, rotations = rotate_about_axis(g.position, g.rotation, origin, axis, angles)
    np.testing.assert_allclose(positions[0], g.position, atol=1e-15)
    # Distance to the axis is kept, and the hand turns by the same angle as its position.
    r0 = np.linalg.norm((g.position - origin) - ((g.position - origin) @ axis) * axis)
    for p, R, a in zip(positions, rotations, angles):
        d = p - origin
        assert np.linalg.norm(d - (d @ axis) * axis) == pytest.approx(r0)
        assert math.acos(np.clip((np.trace(R @ g.rotation.T) - 1) / 2, -1, 1)) == pytest.approx(a, abs=1e-7)


@pytest.mark.parametrize(
    "change, key",
    [
        ({"family": "spiral"}, "[teacher].family"),
        ({"azimuth_range": [0, 1]}, "[teacher].azimuth_range"),
        ({"duration": [4.0, 3.0]}, "[teacher].duration"),
        ({"position_noise": -1.0}, "[teacher].position_noise"),
        ({"tilt": "level"}, "[teacher].tilt"),
        ({"hand_x": "left"}, "[teacher].hand_x"),
        ({"azimuth_bands": []}, "[teacher].azimuth_bands"),
        ({"grasp_height": float("nan")}, "[teacher].grasp_height"),
        ({"dwell": True}, "[teacher].dwell"),
    ],
)
def test_malformed_tables_are_refused_naming_file_and_key(change, key):
    with pytest.raises(ValueError) as err:
        parse_family({**table("ring"), **change}, "urdf/objects/can.toml")
    assert "urdf/objects/can.toml" in str(err.value) and key in str(err.value)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_missing_keys_are_refused(family):
    for key in list(table(family)):
        if key == "family":
            continue
        bad = table(family)
        del bad[key]
        with pytest.raises(ValueError, match=rf"obj\.toml: missing key \[teacher\]\.{key}"):
            parse_family(bad, "obj.toml")


def test_face_refuses_a_closing_axis_along_the_normal():
    with pytest.raises(ValueError, match="box.toml.*close_axis"):
        parse_family({**table("face"), "close_axis": "z"}, "box.toml")


def test_hinge_opening_moves_the_grasp_point_on_the_arc_and_turns_the_hand_by_its_share():
    fam = parse_family({**table("hinge"), "wrist_turn": 0.5}, "lid.toml")
    g = fam.sample(1, np.random.default_rng(6))[0]
    origin, axis = np.array([0.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
    angles = np.linspace(0, g.open_angle, 6)
    positions, rotations = fam.opening(g, origin, axis, angles)
    start = grasp_point(g)
    for p, R, a in zip(positions, rotations, angles):
        point = p + GRASP_DEPTH * R[:, 2]
        # The grasp point turned by the full angle (closed form for a rotation about -y) ...
        c, s = math.cos(a), math.sin(a)
        np.testing.assert_allclose(
            point, [c * start[0] - s * start[2], start[1], s * start[0] + c * start[2]], atol=1e-12
        )
        # ... the hand by half of it.
        turned = math.acos(np.clip((np.trace(R @ g.rotation.T) - 1) / 2, -1, 1))
        assert turned == pytest.approx(a / 2, abs=1e-7)
