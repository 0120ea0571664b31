"""Recording files: bit-for-bit round trips, refusal of malformed files, start-state sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgeom.recordings import (
    Recording,
    load_recording,
    load_recordings,
    object_frame_poses,
    sample_starts,
    save_recording,
    start_gaussian,
)
from torchgeom.rotations import quaternion_to_matrix


def make(rng: np.random.Generator, T: int = 30, name: str = "chips_can") -> Recording:
    quat = rng.standard_normal((T, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    gripper = np.zeros(T)
    gripper[-3:] = 1.0
    return Recording(
        object_name=name,
        time=np.arange(T) * 0.05,
        joint_positions=rng.standard_normal((T, 7)),
        gripper=gripper,
        ee_position=rng.standard_normal((T, 3)),
        ee_quaternion=quat,
        object_position=np.array([0.55, 0.0, 0.125]),
        object_quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
    )


def fields(rec: Recording) -> dict:
    return {k: getattr(rec, k) for k in rec.__dataclass_fields__}


def test_round_trip_is_bit_for_bit(tmp_path):
    rec = make(np.random.default_rng(0))
    path = save_recording(rec, tmp_path / "demo_00.npz")
    back = load_recording(path)
    for key, value in fields(rec).items():
        other = getattr(back, key)
        if isinstance(value, np.ndarray):
            assert other.dtype == value.dtype and np.array_equal(other.view(np.uint8), value.view(np.uint8)), key
        else:
            assert other == value, key
    assert back.close_step == 27 and back.dt == pytest.approx(0.05)


def test_float32_recordings_become_float64(tmp_path):
    """A robot's float32 log loads as the float64 the schema promises."""
    rec = make(np.random.default_rng(2))
    arrays = {k: (v.astype(np.float32) if isinstance(v, np.ndarray) else v) for k, v in fields(rec).items()}
    low = Recording(**arrays)
    assert all(getattr(low, k).dtype == np.float64 for k, v in arrays.items() if isinstance(v, np.ndarray))
    back = load_recording(save_recording(low, tmp_path / "demo_00.npz"))
    np.testing.assert_array_equal(back.joint_positions, rec.joint_positions.astype(np.float32).astype(np.float64))
    assert object_frame_poses([back])[0][0].dtype == torch.float64


def test_folder_loader_sorts_and_checks_the_object(tmp_path):
    rng = np.random.default_rng(1)
    for i in (2, 0, 1):
        save_recording(make(rng), tmp_path / f"demo_{i:02d}.npz")
    recs = load_recordings(tmp_path, "chips_can")
    assert len(recs) == 3
    save_recording(make(rng, name="baseball"), tmp_path / "demo_03.npz")
    with pytest.raises(ValueError, match="demo_03.npz: object_name is 'baseball'"):
        load_recordings(tmp_path, "chips_can")
    with pytest.raises(ValueError, match="no .npz recordings"):
        (tmp_path / "empty").mkdir()
        load_recordings(tmp_path / "empty")


def _write(path, arrays):
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)
    return path


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda a: a.pop("gripper"), "missing field 'gripper'"),
        (lambda a: a.update(extra=np.zeros(3)), "unknown field 'extra'"),
        (lambda a: a.update(joint_positions=a["joint_positions"][:, :6]), r"joint_positions must have shape \(T, 7\)"),
        (lambda a: a.update(ee_position=a["ee_position"][:-1]), "ee_position has 29 steps but time has 30"),
        (lambda a: a["ee_quaternion"].__setitem__((3, 1), np.nan), "ee_quaternion must be finite"),
        (lambda a: a.update(schema_version=np.array(2)), "schema_version must be 1"),
        (lambda a: a.update(time=a["time"][::-1].copy()), "time must start at 0"),
        (lambda a: a.update(ee_quaternion=2 * a["ee_quaternion"]), "ee_quaternion must hold unit quaternions"),
        (lambda a: a.update(object_position=np.zeros(4)), r"object_position must have shape \(3,\)"),
        (lambda a: a.update(gripper=a["gripper"] * 2), r"gripper must lie in \[0, 1\]"),
        (lambda a: a.update(object_name=np.zeros(2)), "object_name must be a string"),
    ],
)
def test_malformed_files_are_refused_naming_file_and_field(tmp_path, edit, field):
    arrays = {k: np.asarray(v) for k, v in fields(make(np.random.default_rng(2))).items()}
    edit(arrays)
    path = _write(tmp_path / "bad.npz", arrays)
    with pytest.raises(ValueError, match=rf"bad\.npz: {field}"):
        load_recording(path)


def test_not_an_npz_file_is_refused(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_text("not a zip")
    with pytest.raises(ValueError, match="junk.npz: not a readable"):
        load_recording(path)


def test_object_frame_poses_are_the_quaternions_as_matrices():
    rec = make(np.random.default_rng(3))
    positions, rotations = object_frame_poses([rec])
    assert torch.equal(positions[0], torch.from_numpy(rec.ee_position))
    from scipy.spatial.transform import Rotation

    wxyz = rec.ee_quaternion
    expected = Rotation.from_quat(np.concatenate((wxyz[:, 1:], wxyz[:, :1]), -1)).as_matrix()
    np.testing.assert_allclose(rotations[0].numpy(), expected, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(torch.from_numpy(wxyz)).numpy(), expected, atol=1e-12)


def test_start_gaussian_and_starts_away_from_the_demonstrations():
    rng = np.random.default_rng(4)
    recs = [make(rng) for _ in range(6)]
    mean, cov = start_gaussian(recs, reg=1e-4)
    starts = np.stack([r.start for r in recs])
    np.testing.assert_allclose(mean, starts.mean(0))
    np.testing.assert_allclose(cov, np.cov(starts.T) + 1e-4 * np.eye(7))
    # A min_distance of the order of the spread forces many redraws: none may come back close.
    draws = sample_starts(recs, 200, np.random.default_rng(5), min_distance=0.3)
    assert draws.shape == (200, 7)
    assert (np.abs(draws[:, None] - starts[None]).max(-1) >= 0.3).all()
    again = sample_starts(recs, 200, np.random.default_rng(5), min_distance=0.3)
    assert np.array_equal(draws, again)
    lower, upper = mean - 1.0, mean + 1.0
    limited = sample_starts(recs, 50, np.random.default_rng(6), joint_limits=(lower, upper))
    assert ((limited >= lower) & (limited <= upper)).all()
