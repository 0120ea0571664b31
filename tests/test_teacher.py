"""The scripted teacher: deterministic, recorded poses consistent with the joints, demonstrations
that succeed in the simulator, and the recording <-> run_trial indexing pinned."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet
import pytest
import torch

from torchgeom.recordings import load_recording, save_recording
from torchgeom.robots import panda_urdf_path
from torchgeom.sim import execute
from torchgeom.sim.objects import load_object
from torchgeom.sim.teacher import DT, replay, run_teacher, teach


@pytest.fixture(scope="module")
def turned_cube():
    """The cube turned by 0.6 rad and moved: object frame and world frame differ in every way."""
    spec = load_object("rubiks_cube")
    return dataclasses.replace(spec, yaw=0.6, position=(0.48, -0.05, spec.position[2]))


def test_same_seed_same_demonstrations_other_seed_others(turned_cube):
    a = teach(turned_cube, n_demos=2, seed=3, validate=False)
    b = teach(turned_cube, n_demos=2, seed=3, validate=False)
    c = teach(turned_cube, n_demos=2, seed=4, validate=False)
    for x, y in zip(a, b):
        assert np.array_equal(x.joint_positions, y.joint_positions) and np.array_equal(x.ee_quaternion, y.ee_quaternion)
    assert not np.array_equal(a[0].joint_positions[:5], c[0].joint_positions[:5])


def test_recorded_poses_are_pybullet_forward_kinematics_in_the_object_frame(turned_cube, tmp_path):
    """Independent of torchgeom's kinematics: PyBullet's link frame of panda_hand, expressed in
    the object frame with PyBullet's own transform algebra."""
    rec = teach(turned_cube, n_demos=1, seed=0, validate=False)[0]
    rec = load_recording(save_recording(rec, tmp_path / "demo.npz"))
    assert rec.object_name == "rubiks_cube"
    client = pybullet.connect(pybullet.DIRECT)
    try:
        robot = pybullet.loadURDF(panda_urdf_path(), useFixedBase=True, physicsClientId=client)
        w, x, y, z = rec.object_quaternion
        inv_p, inv_q = pybullet.invertTransform(rec.object_position.tolist(), [x, y, z, w])
        for t in range(0, rec.n_steps, 7):
            for j, q in enumerate(rec.joint_positions[t]):
                pybullet.resetJointState(robot, j, q, physicsClientId=client)
            state = pybullet.getLinkState(robot, 8, computeForwardKinematics=True, physicsClientId=client)
            p, q = pybullet.multiplyTransforms(inv_p, inv_q, state[4], state[5])
            np.testing.assert_allclose(rec.ee_position[t], p, atol=1e-6)
            expected = np.array([q[3], q[0], q[1], q[2]])
            expected *= np.sign(expected @ rec.ee_quaternion[t]) / np.linalg.norm(expected)
            np.testing.assert_allclose(rec.ee_quaternion[t], expected, atol=1e-6)
    finally:
        pybullet.disconnect(client)
    np.testing.assert_allclose(rec.object_quaternion, [np.cos(0.3), 0, 0, np.sin(0.3)])
    np.testing.assert_allclose(rec.time, np.arange(rec.n_steps) * DT)


def test_grasp_recordings_close_at_their_end_after_a_dwell(turned_cube):
    rec = teach(turned_cube, n_demos=1, seed=1, validate=False)[0]
    assert rec.close_step == rec.n_steps - 1
    assert (rec.gripper[:-1] == 0).all() and rec.gripper[-1] == 1
    dwell = round(turned_cube.teacher.dwell / DT)
    still = np.abs(np.diff(rec.joint_positions[-dwell:], axis=0)).max()
    assert still < 1e-4  # the hand holds its grasp pose before closing


def test_replay_hands_run_trial_the_plan_after_the_start(monkeypatch, turned_cube):
    rec = teach(turned_cube, n_demos=1, seed=2, validate=False)[0]
    seen = {}

    def fake_run_trial(spec, plan, dt, *, q_start, close_step, **options):
        seen.update(plan=np.asarray(plan), dt=dt, q_start=q_start, close_step=close_step)
        return "verdict"

    monkeypatch.setattr(execute, "run_trial", fake_run_trial)
    assert replay(turned_cube, rec) == "verdict"
    assert np.array_equal(seen["q_start"], rec.joint_positions[0])
    assert np.array_equal(seen["plan"], rec.joint_positions[1:])
    # The step run_trial closes after is the recording's first closed step.
    assert np.array_equal(seen["plan"][seen["close_step"]], rec.joint_positions[rec.close_step])
    assert seen["dt"] == pytest.approx(DT)


def test_refuses_an_object_without_a_teacher_and_bad_counts():
    spec = dataclasses.replace(load_object("chips_can"), teacher=None)
    with pytest.raises(ValueError, match="no \\[teacher\\] table"):
        run_teacher(spec)
    with pytest.raises(ValueError, match="n_demos"):
        run_teacher("chips_can", n_demos=0)
    with pytest.raises(ValueError, match="max_attempts"):
        run_teacher("chips_can", n_demos=3, max_attempts=2)
    with pytest.raises(ValueError, match="n_demos must be an int >= 1, got 2.0"):
        run_teacher("chips_can", n_demos=2.0)
    with pytest.raises(ValueError, match="max_attempts must be an int >= n_demos = 3, got np.int64\\(2\\)"):
        run_teacher("chips_can", n_demos=np.int64(3), max_attempts=np.int64(2))  # NumPy counts are checked as counts


@pytest.mark.pybullet
def test_teacher_demonstrations_succeed_when_replayed_in_the_simulator(turned_cube):
    result = run_teacher(turned_cube, n_demos=2, seed=0)
    assert len(result.recordings) == 2
    assert 0 < result.success_rate <= 1
    for rec in result.recordings:
        verdict = replay(turned_cube, rec)
        assert verdict.success, verdict.reason


@pytest.mark.pybullet
def test_teach_script_writes_loadable_recordings_a_report_and_a_figure(tmp_path):
    from experiments.teach import main
    from torchgeom.recordings import load_recordings
    from torchgeom.sim.objects import objects_dir

    (report,) = main(["--object-spec", str(objects_dir() / "cracker_box.toml"), "--out", str(tmp_path), "--demos", "2"])
    folder = tmp_path / "cracker_box"
    recordings = load_recordings(folder, "cracker_box")
    assert len(recordings) == 2 == report["demonstrations"]
    assert report["simulated_successes"] == 2 and 0 < report["teacher_success_rate"] <= 1
    png = (folder / "demonstrations.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert (folder / "teacher.json").exists()


def test_flipped_grasp_is_the_same_grasp_turned_half_a_turn_about_the_approach():
    from torchgeom.sim.teacher import flipped

    grasp = load_object("chips_can").teacher.sample(1, np.random.default_rng(0))[0]
    twin = flipped(grasp)
    turn = grasp.rotation.T @ twin.rotation  # in the hand's frame: pi about its z axis
    np.testing.assert_allclose(turn, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    assert np.array_equal(twin.position, grasp.position)


def test_path_deviation_has_the_stated_spread_and_starts_at_zero():
    from torchgeom.sim.teacher import NOISE_FADE, _smooth_noise

    rng = np.random.default_rng(0)
    draws = np.stack([_smooth_noise(200, rng, 0.002) for _ in range(400)])  # (400, 200, 3)
    assert np.abs(draws[:, 0]).max() == 0.0
    settled = draws[:, int(NOISE_FADE / DT) + 1 :]
    assert settled.std() == pytest.approx(0.002, rel=0.05)
    # Smooth: neighbouring steps are strongly correlated (a 0.4 s kernel, 0.05 s steps).
    a, b = settled[:, :-1].ravel(), settled[:, 1:].ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.95


def test_stored_quaternions_are_continuous_and_the_same_rotations():
    from torchgeom.rotations import quaternion_to_matrix
    from torchgeom.sim.teacher import continuous_quaternions

    angles = np.linspace(0.0, 4 * np.pi, 41)  # two full turns about x: w changes sign twice
    raw = np.stack([np.cos(angles / 2), np.sin(angles / 2), 0 * angles, 0 * angles], -1)
    raw *= np.where(raw[:, :1] < 0, -1.0, 1.0)  # the old storage: w >= 0, so it jumps
    assert np.linalg.norm(np.diff(raw, axis=0), axis=1).max() > 1.5
    q = continuous_quaternions(raw)
    assert q[0, 0] >= 0 and np.linalg.norm(np.diff(q, axis=0), axis=1).max() < 0.2
    np.testing.assert_allclose(
        quaternion_to_matrix(torch.from_numpy(q)), quaternion_to_matrix(torch.from_numpy(raw)), atol=1e-12
    )
