"""torchgeom.alignment: hinge frames, and demonstrations aligned at the gripper's closing in a
frame attached to the object (float64 throughout)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchgeom.alignment import AlignedDemonstrations, align_at_close, hinge_frame, identity_frame
from torchgeom.recordings import Recording
from torchgeom.rotations import quaternion_to_matrix

F64 = torch.float64


def _recording(rng: np.random.Generator, T: int, close: int, name: str = "chips_can") -> Recording:
    """A smooth random demonstration of ``T`` steps at 20 Hz, closing the gripper at ``close``."""
    quat = np.array([1.0, 0.0, 0.0, 0.0]) + np.cumsum(0.05 * rng.standard_normal((T, 4)), 0)
    return Recording(
        object_name=name,
        time=np.arange(T) * 0.05,
        joint_positions=np.cumsum(0.02 * rng.standard_normal((T, 7)), 0),
        gripper=(np.arange(T) >= close).astype(np.float64),
        ee_position=np.array([0.0, 0.0, 0.3]) + np.cumsum(0.01 * rng.standard_normal((T, 3)), 0),
        ee_quaternion=quat / np.linalg.norm(quat, axis=-1, keepdims=True),
        object_position=np.array([0.55, 0.0, 0.125]),
        object_quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
    )


def _recordings(seed: int = 0) -> list[Recording]:
    rng = np.random.default_rng(seed)
    return [_recording(rng, T, c) for T, c in ((20, 8), (35, 20), (28, 15))]


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    return quaternion_to_matrix(torch.from_numpy(q / np.linalg.norm(q))).numpy()


# -- frames ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "axis", [(0.0, 2.0, 2.0), (0.0, 0.0, -1.0), (0.3, -0.4, 0.8), (-3.0, 0.0, 0.0), (1.0, 1e-9, 0.0)]
)
def test_hinge_frame_is_the_axis_with_the_objects_x_made_orthogonal(axis):
    """Checked against the frame's defining properties: a rotation whose z is the unit axis and
    whose x is, of the unit vectors orthogonal to z, the one nearest the object's x (its y
    where the axis lies along x)."""
    position = np.array([0.1, -0.2, 0.05])
    origin, R = hinge_frame(position, axis)
    z = np.asarray(axis) / np.linalg.norm(axis)
    np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R[:, 2], z, rtol=0, atol=1e-12)
    along_x = abs(z[0]) > 1 - 1e-9
    reference = 1 if along_x else 0  # the object's axis x is made orthogonal to z from
    # The largest component along e_ref a unit vector orthogonal to z can have: |e_ref - (e_ref . z) z|.
    assert R[reference, 0] == pytest.approx(np.sqrt(1 - z[reference] ** 2), abs=1e-9)
    np.testing.assert_array_equal(origin, position)
    position[0] = 9.0  # the frame is a copy, not a view of the caller's array
    assert origin[0] == 0.1


def test_identity_frame_is_the_object_frame_in_fresh_arrays():
    origin, R = identity_frame()
    assert origin.dtype == R.dtype == np.float64
    np.testing.assert_array_equal(origin, np.zeros(3))
    np.testing.assert_array_equal(R, np.eye(3))
    origin[0] = 1.0
    assert identity_frame()[0][0] == 0.0


@pytest.mark.parametrize(
    "position, axis, match",
    [
        ((0.0, np.nan, 0.0), (0.0, 0.0, 1.0), r"position must be finite"),
        ((0.0, 0.0), (0.0, 0.0, 1.0), r"position must have shape \(3,\)"),
        ((0.0, 0.0, 0.0), (0.0, 0.0, np.inf), r"axis must be finite"),
        ((0.0, 0.0, 0.0), np.eye(3), r"axis must have shape \(3,\)"),
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), r"axis must be a nonzero vector"),
        ("hinge", (0.0, 0.0, 1.0), r"position must be an array of shape \(3,\) of numbers"),
    ],
)
def test_hinge_frame_names_the_bad_argument(position, axis, match):
    with pytest.raises(ValueError, match=match):
        hinge_frame(position, axis)


# -- alignment ---------------------------------------------------------------------------
def _homogeneous(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` transforms of positions ``(..., 3)`` and rotations ``(..., 3, 3)``."""
    H = np.zeros(p.shape[:-1] + (4, 4))
    H[..., :3, :3], H[..., :3, 3], H[..., 3, 3] = R, p, 1.0
    return H


def test_a_rotated_translated_frame_expresses_the_poses_in_it():
    """The hard case: a frame turned and moved in the object frame. Independently of the
    module's row-vector algebra, each aligned pose must be ``H_frame^-1 H_pose`` of the
    object-frame pose (4 x 4 transforms, a general inverse); joints, gripper and close step
    do not depend on the frame."""
    rng = np.random.default_rng(3)
    recordings = _recordings()
    frame = (np.array([0.2, -0.1, 0.4]), _random_rotation(rng))
    plain, framed = align_at_close(recordings), align_at_close(recordings, frame)
    expected = np.linalg.inv(_homogeneous(*frame)) @ _homogeneous(plain.positions.numpy(), plain.rotations.numpy())
    np.testing.assert_allclose(framed.positions.numpy(), expected[..., :3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(framed.rotations.numpy(), expected[..., :3, :3], rtol=0, atol=1e-12)
    assert framed.close_step == plain.close_step == 20
    assert torch.equal(framed.joints, plain.joints) and torch.equal(framed.gripper, plain.gripper)
    for x in (framed.positions, framed.rotations, framed.joints, framed.gripper):
        assert x.dtype == F64
    # The longest approach is not resampled: its poses are the recording's, moved into the frame.
    rec = recordings[1]
    own = np.linalg.inv(_homogeneous(*frame)) @ _homogeneous(rec.ee_position, rec.ee_rotation().numpy())
    np.testing.assert_allclose(framed.positions[1, :21].numpy(), own[:21, :3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(framed.rotations[1, :21].numpy(), own[:21, :3, :3], rtol=0, atol=1e-12)


def test_a_hinge_frame_puts_a_motion_along_the_hinge_on_its_z():
    """A hand sliding along a hinge, off its axis by a fixed offset along the object's x,
    moves along the hinge frame's z alone."""
    position, axis = np.array([0.05, 0.1, 0.2]), np.array([0.0, 0.6, 0.8])
    slide = [np.linspace(-0.1, 0.2, rec.n_steps)[:, None] * axis for rec in _recordings()]
    recordings = [
        dataclasses.replace(rec, ee_position=position + np.array([0.03, 0.0, 0.0]) + s)
        for rec, s in zip(_recordings(), slide)
    ]
    aligned = align_at_close(recordings, hinge_frame(position, axis))
    offset = torch.tensor([0.03, 0.0], dtype=F64).expand(3, aligned.n_steps, 2)
    torch.testing.assert_close(aligned.positions[..., :2], offset, rtol=0, atol=1e-12)
    torch.testing.assert_close(aligned.positions[:, 0, 2], torch.full((3,), -0.1, dtype=F64), rtol=0, atol=1e-12)


def test_demos_picks_rows_on_the_time_base_of_all():
    recordings = _recordings()
    full = align_at_close(recordings)
    part = align_at_close(recordings, demos=[2, 0])
    assert part.close_step == full.close_step and part.n_steps == full.n_steps
    for name in ("positions", "rotations", "joints", "gripper"):
        assert torch.equal(getattr(part, name), getattr(full, name)[[2, 0]]), name


def test_the_result_is_frozen():
    aligned = align_at_close(_recordings())
    assert isinstance(aligned, AlignedDemonstrations)
    with pytest.raises(dataclasses.FrozenInstanceError):
        aligned.close_step = 3


# -- input errors ------------------------------------------------------------------------
def _renamed(rec: Recording, name: str) -> Recording:
    return dataclasses.replace(rec, object_name=name)


def _gripper(rec: Recording, gripper: np.ndarray) -> Recording:
    return dataclasses.replace(rec, gripper=gripper)


def test_no_recordings_is_refused():
    with pytest.raises(ValueError, match=r"recordings must be a non-empty list of Recording, got \[\]"):
        align_at_close([])


def test_a_non_recording_is_refused():
    with pytest.raises(TypeError, match=r"recordings\[1\] must be a Recording, got dict"):
        align_at_close([_recordings()[0], {}])


def test_recordings_of_different_objects_are_refused():
    recordings = _recordings()
    recordings[2] = _renamed(recordings[2], "bowl")
    expected = r"recordings must all be of one object, got recordings\[0\] of 'chips_can' and recordings\[2\] of 'bowl'"
    with pytest.raises(ValueError, match=expected):
        align_at_close(recordings)


@pytest.mark.parametrize("demos", [[0, 3], [-1], [], [True], [0.0], 2])
def test_demos_out_of_range_or_not_indices_are_refused(demos):
    with pytest.raises(ValueError, match=r"demos must be a non-empty list of recording indices in \[0, 3\)"):
        align_at_close(_recordings(), demos=demos)


@pytest.mark.parametrize(
    "frame, match",
    [
        (np.eye(3), r"frame must be a pair \(origin \(3,\), rotation \(3, 3\)\), got ndarray"),
        ((np.zeros(3),), r"frame must be a pair"),
        ((np.zeros(2), np.eye(3)), r"frame\[0\] \(the origin\) must have shape \(3,\), got \(2,\)"),
        ((np.zeros(3), np.eye(4)), r"frame\[1\] \(the rotation\) must have shape \(3, 3\), got \(4, 4\)"),
        ((np.full(3, np.nan), np.eye(3)), r"frame\[0\] \(the origin\) must be finite"),
        ((np.zeros(3), 2 * np.eye(3)), r"frame\[1\] \(the rotation\) must hold rotation matrices"),
        ((np.zeros(3), np.diag([1.0, 1.0, -1.0])), r"frame\[1\] \(the rotation\) must hold rotation matrices"),
        ((np.zeros(3), "eye"), r"frame\[1\] \(the rotation\) must (be an array|have shape)"),
    ],
)
def test_a_malformed_frame_is_refused(frame, match):
    with pytest.raises(ValueError, match=match):
        align_at_close(_recordings(), frame)


def test_a_recording_that_never_closes_where_others_do_is_refused():
    recordings = _recordings()
    recordings[1] = _gripper(recordings[1], np.zeros(35))
    with pytest.raises(ValueError, match=r"recordings\[1\] never closes the gripper .* but recordings\[0\] does"):
        align_at_close(recordings)


def test_motions_without_a_grasp_are_resampled_whole_and_close_at_their_end():
    recordings = [_gripper(r, np.zeros(r.n_steps)) for r in _recordings()]
    aligned = align_at_close(recordings)
    T = max(r.n_steps for r in recordings)
    assert aligned.n_steps == T and aligned.close_step == T - 1 and (aligned.gripper == 0).all()
    for m, r in enumerate(recordings):  # each one's first and last pose kept, whatever its length
        torch.testing.assert_close(
            aligned.positions[m, [0, -1]], torch.from_numpy(r.ee_position[[0, -1]]), rtol=0, atol=1e-12
        )


def test_a_recording_closed_from_its_first_step_is_refused():
    recordings = _recordings()
    recordings[0] = _gripper(recordings[0], np.ones(20))
    with pytest.raises(ValueError, match=r"recordings\[0\] closes the gripper at its first step"):
        align_at_close(recordings)


def test_a_lone_closing_at_the_last_step_is_refused():
    """A grasp that closes at its end has no steps after closing to align with the others'."""
    recordings = _recordings()
    recordings[2] = _gripper(recordings[2], (np.arange(28) >= 27).astype(np.float64))
    with pytest.raises(
        ValueError, match=r"recordings\[2\] closes the gripper at its last step but recordings\[0\] goes on"
    ):
        align_at_close(recordings)


def test_grasps_that_all_close_at_their_last_step_are_resampled_whole():
    rng = np.random.default_rng(5)
    recordings = [_recording(rng, T, T - 1) for T in (12, 17)]
    aligned = align_at_close(recordings)
    assert aligned.close_step == 16 and aligned.n_steps == 17
    assert torch.equal(aligned.gripper, (torch.arange(17) >= 16).to(F64).expand(2, 17))
