"""Object files and the scene: every bundled object loads, malformed files are refused by name,
the generated URDF's mass properties match closed forms, and resets leak nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomllib

from torchgeom.sim import Scene, load_object, object_names
from torchgeom.sim.objects import objects_dir

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
BUNDLED = ["baseball", "bowl", "chips_can", "cracker_box", "lid_box", "pitcher", "rubiks_cube"]

pytestmark = pytest.mark.pybullet


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


def test_bundled_objects_are_the_seven() -> None:
    assert object_names() == BUNDLED


@pytest.mark.parametrize("name", BUNDLED)
def test_every_object_loads_at_its_placement(scene: Scene, name: str) -> None:
    spec = load_object(name)
    scene.reset(spec, HOME)
    assert scene.world.body_count() == 3  # table, Panda, object
    pose = scene.object_pose()
    # PyBullet composes the centre-of-mass offset partly in single precision: 1e-6 tolerances.
    np.testing.assert_allclose(pose.position, spec.position, atol=1e-6)
    half = spec.yaw / 2  # the object frame turned by the file's yaw about z, (w, x, y, z)
    np.testing.assert_allclose(np.abs(pose.quaternion), np.abs([math.cos(half), 0, 0, math.sin(half)]), atol=1e-6)
    scene.step(120)  # 0.5 s: resting on the table, it stays where the file puts it
    assert np.linalg.norm(scene.object_pose().position - np.array(spec.position)) < 2e-3
    assert scene.finger_gap() == pytest.approx(0.08, abs=1e-3)
    if spec.task == "lid":
        assert scene.world.joint_count(scene.object) == 1
        assert abs(scene.lid_angle()) < 1e-3  # closed, and the passive lid stays closed
    else:
        with pytest.raises(ValueError, match="no hinge"):
            scene.lid_angle()


def test_a_spec_loads_from_any_path(tmp_path) -> None:
    text = (objects_dir() / "rubiks_cube.toml").read_text()
    path = tmp_path / "my_cube.toml"
    path.write_text(text.replace('name = "rubiks_cube"', 'name = "my_cube"'))
    assert load_object(path).name == "my_cube"
    assert load_object(str(path)).name == "my_cube"
    with pytest.raises(ValueError, match="no bundled object 'no_such_object'"):
        load_object("no_such_object")


def test_box_mass_properties_match_the_closed_form(scene: Scene) -> None:
    spec = load_object("cracker_box")
    scene.reset(spec, HOME)
    mass, inertia, frame = scene.world.dynamics(scene.object, -1)
    x, y, z = 0.06, 0.158, 0.21
    assert mass == pytest.approx(0.411)
    np.testing.assert_allclose(inertia, 0.411 / 12 * np.array([y * y + z * z, x * x + z * z, x * x + y * y]), rtol=1e-6)
    np.testing.assert_allclose(frame.position, 0.0, atol=1e-9)


def test_compound_centre_of_mass_is_volume_weighted(scene: Scene) -> None:
    spec = load_object("pitcher")
    scene.reset(spec, HOME)
    _, _, frame = scene.world.dynamics(scene.object, -1)
    volumes = [math.pi * 0.05**2 * 0.16, 0.02 * 0.02 * 0.10, 0.04 * 0.02 * 0.015, 0.04 * 0.02 * 0.015]
    xs = [0.0, -0.085, -0.065, -0.065]
    zs = [0.08, 0.09, 0.1325, 0.0475]
    expected = [np.dot(volumes, xs) / sum(volumes), 0.0, np.dot(volumes, zs) / sum(volumes)]
    np.testing.assert_allclose(frame.position, expected, atol=1e-8)


def test_two_hundred_resets_leak_no_bodies(scene: Scene) -> None:
    specs = [load_object("chips_can"), load_object("lid_box")]
    counts = set()
    for k in range(200):
        scene.reset(specs[k % 2], HOME, visuals=False)
        counts.add((scene.world.body_count(), scene.world.constraint_count()))
    assert counts == {(3, 1)}  # table, Panda, object; the finger gear constraint


def _write(tmp_path, name: str, edit) -> str:
    data = (objects_dir() / f"{name}.toml").read_text()
    path = tmp_path / f"bad_{name}.toml"
    path.write_text(edit(data))
    return str(path)


@pytest.mark.parametrize(
    "name, edit, key",
    [
        ("chips_can", lambda t: t.replace("mass = 0.205", "mass = 0.205\ncolour = 3"), "colour"),
        ("chips_can", lambda t: t.replace("radius = 0.0355", "radius = 0.0355\nheight = 0.2"), "shapes[0].height"),
        ("chips_can", lambda t: t.replace("radius = 0.0355\n", ""), "shapes[0].radius"),
        ("cracker_box", lambda t: t.replace("size = [0.06, 0.158, 0.21]", "size = [0.06, 0.158]"), "shapes[0].size"),
        ("chips_can", lambda t: t.replace("mass = 0.205", "mass = -0.2"), "mass"),
        ("chips_can", lambda t: t.replace('type = "cylinder"', 'type = "cone"'), "shapes[0].type"),
        ("chips_can", lambda t: t.replace('task = "grasp"', 'task = "throw"'), "task"),
        ("lid_box", lambda t: t.replace("damping = 0.05 ", "dampng = 0.05 "), "hinge.damping"),
        ("lid_box", lambda t: t.replace("opening_angle = 1.0 ", ""), "success.opening_angle"),
        ("baseball", lambda t: t.replace("lateral = 1.0", "lateral = 0.0"), "friction.lateral"),
    ],
)
def test_malformed_specs_are_refused_naming_file_and_key(tmp_path, name: str, edit, key: str) -> None:
    path = _write(tmp_path, name, edit)
    with pytest.raises(ValueError) as error:
        load_object(path)
    message = str(error.value)
    assert path in message and f"'{key}'" in message, message


def test_unknown_teacher_family_is_refused_naming_file(tmp_path) -> None:
    text = (objects_dir() / "chips_can.toml").read_text()
    assert 'family = "ring"' in text
    path = _write(tmp_path, "chips_can", lambda t: t.replace('family = "ring"', 'family = "spiral"'))
    with pytest.raises(ValueError, match="family") as error:
        load_object(path)
    assert path in str(error.value)


def test_bundled_files_state_their_placement_and_shrinking() -> None:
    """The files say where each object stands and which were shrunk to fit the gripper."""
    for name in BUNDLED:
        text = (objects_dir() / f"{name}.toml").read_text()
        data = tomllib.loads(text)
        assert "[placement]" in text and "#" in text.split("[placement]")[1].split("position")[0], name
        assert data["notes"].strip(), name
    assert "71 mm" in load_object("chips_can").notes and "Shrunk" in load_object("chips_can").notes


def test_base_pose_after_a_rebuild_reads_the_new_body_offset():
    """Body ids are reused after a reset: the cached inertial offset must be the new body's."""
    scene = Scene()
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    for name in ("baseball", "pitcher", "baseball", "pitcher"):  # centre of mass at the frame, then off it
        spec = load_object(name)
        scene.reset(spec, home, visuals=False)
        pose = scene.object_pose()
        np.testing.assert_allclose(pose.position, spec.position, atol=1e-7)  # PyBullet stores float32
        np.testing.assert_allclose(abs(pose.quaternion[0]), abs(math.cos(spec.yaw / 2)), atol=1e-7)
        # Independently: PyBullet's centre of mass sits at the body's own inertial offset (read afresh).
        _, _, inertial = scene.world.dynamics(scene.object, -1)
        c, s = math.cos(spec.yaw), math.sin(spec.yaw)
        expected = np.asarray(spec.position) + np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ inertial.position
        com = scene.world.client.getBasePositionAndOrientation(scene.object)[0]
        np.testing.assert_allclose(com, expected, atol=1e-7)
    scene.world.close()
