"""Demonstrations aligned in time at the gripper's closing, in a frame attached to the object.

Demonstrations close the gripper at different steps, and last different numbers of steps.
Resampling each whole demonstration to one length would put their closings at different
steps, and the skill's means about the closing would average hands still approaching with
hands already grasping. :func:`align_at_close` therefore resamples each recording in two parts:
its steps up to its close step (inclusive) to one common number of steps, and its steps from
the close step on to another. Every demonstration then closes at one step,
:attr:`AlignedDemonstrations.close_step`; the two parts share that step, kept once. The common
numbers are the largest of the recordings', so no demonstration loses samples. A grasp that
closes at its last step has no second part: the plain resampling.

Each part is resampled at equally spaced times from its first sample's time stamp to its last
(:mod:`torchgeom.demonstrations`): uniform stamps (the teacher's) are resampled over indices,
uneven ones (a real robot's log) are followed.

The poses are expressed in a frame given in the object frame, ``(origin (3,), rotation (3, 3))``:
:func:`identity_frame` (the object frame itself) or, for a hinged object, :func:`hinge_frame`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from torchgeom import checks, demonstrations
from torchgeom.recordings import N_JOINTS, Recording, object_frame_poses
from torchgeom.rotations import check_rotation

__all__ = ["Frame", "identity_frame", "hinge_frame", "check_frame", "AlignedDemonstrations", "align_at_close"]

#: A frame in the object frame: ``(origin (3,), rotation (3, 3))``, the rotation's columns its axes.
Frame = tuple[np.ndarray, np.ndarray]


def identity_frame() -> Frame:
    """The object frame itself: ``(zeros (3,), eye (3, 3))`` (new arrays on every call)."""
    return np.zeros(3), np.eye(3)


def hinge_frame(position: object, axis: object) -> Frame:
    """A hinge's frame in the object frame: its origin ``position (3,)``, its z axis along
    ``axis (3,)`` (about which the lid turns: the cylindrical system's axis), its x axis the
    object's x made orthogonal to z (the object's y where the hinge lies along x).

    Raises:
        ValueError: ``position`` or ``axis`` not a finite ``(3,)`` vector, or a zero ``axis``.
    """
    position = _vector("position", position)
    z = _vector("axis", axis)
    if not np.linalg.norm(z) > 0:
        raise ValueError(f"axis must be a nonzero vector (the hinge's direction), got {z.tolist()}")
    z = z / np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:  # a hinge along the object's x: take its y instead
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x = x / np.linalg.norm(x)
    return position, np.stack((x, np.cross(z, x), z), -1)


@dataclasses.dataclass(frozen=True, eq=False)
class AlignedDemonstrations:
    """``M`` demonstrations on one time base of ``T`` steps, every one closing at ``close_step``.

    Attributes:
        positions: ``(M, T, 3)`` hand positions in the frame (m), float64.
        rotations: ``(M, T, 3, 3)`` hand rotations in the frame, float64.
        joints: ``(M, T, 7)`` joint positions (rad), float64.
        gripper: ``(M, T)`` gripper commands, each step holding the last recorded command at or
            before its time (never a blend), so that each first reaches 0.5 at ``close_step``.
        close_step: the step at which every demonstration closes the gripper.
    """

    positions: Tensor
    rotations: Tensor
    joints: Tensor
    gripper: Tensor
    close_step: int

    @property
    def n_steps(self) -> int:
        """``T``, the common number of steps."""
        return int(self.positions.shape[1])


def align_at_close(
    recordings: Sequence[Recording], frame: Frame | None = None, demos: Sequence[int] | None = None
) -> AlignedDemonstrations:
    """The recordings' poses, joint states and gripper commands aligned at the gripper's
    closing (the module's docstring says how).

    Args:
        recordings: ``M`` recordings of one object, each closing the gripper after its first
            step; either all at their last step or all before it. Recordings that never close
            (a motion without a grasp) are resampled whole, their last step taken as the close step.
        frame: ``(origin (3,), rotation (3, 3))`` in the object frame, e.g. :func:`hinge_frame`;
            default the object frame.
        demos: only these recordings' rows (indices in ``[0, M)``), on the time base of all of
            them, so that every subset (a mode's skill) has the same steps and close step;
            default all.

    Raises:
        ValueError: no recordings, recordings of different objects, or one that never closes
            where others do, closes at its first step, or alone closes at its last step; a ``demos`` index out
            of range; a ``frame`` that is not a finite origin ``(3,)`` and rotation ``(3, 3)``.
    """
    closes = _check_recordings(recordings)
    rows = _check_demos(demos, len(recordings))
    positions, rotations = object_frame_poses(recordings)
    if frame is not None:
        origin, R = check_frame(frame)
        positions = [(p - origin) @ R for p in positions]
        rotations = [R.T @ r for r in rotations]
    before = max(closes) + 1
    after = max(r.n_steps - c for r, c in zip(recordings, closes))  # steps from the close step on
    parts = [_part(recordings, positions, rotations, [slice(None, c + 1) for c in closes], before)]
    if after > 1:  # the second part starts at the close step, which the first part ends with
        second = _part(recordings, positions, rotations, [slice(c, None) for c in closes], after)
        parts.append(tuple(x[:, 1:] for x in second))
    p, R, q, g = (torch.cat(xs, 1) for xs in zip(*parts))
    if rows is not None:
        p, R, q, g = (x[rows] for x in (p, R, q, g))
    return AlignedDemonstrations(p, R, q, g, before - 1)


def _part(
    recordings: Sequence[Recording], positions: list[Tensor], rotations: list[Tensor], segments: list[slice], n: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The recordings' ``segments`` resampled to ``n`` steps on their time stamps: positions
    ``(M, n, 3)``, rotations ``(M, n, 3, 3)``, joints ``(M, n, 7)``, gripper ``(M, n)``."""
    times = [torch.from_numpy(r.time[s]) for r, s in zip(recordings, segments)]
    p, R = demonstrations.prepare(
        [x[s] for x, s in zip(positions, segments)], [x[s] for x, s in zip(rotations, segments)], n, times
    )
    joints = [torch.from_numpy(r.joint_positions[s]) for r, s in zip(recordings, segments)]
    q = demonstrations.resample_joint_states(joints, n, N_JOINTS, times)
    g = torch.stack(
        [
            demonstrations.resample_held(torch.from_numpy(r.gripper[s]), n, t)
            for r, s, t in zip(recordings, segments, times)
        ]
    )
    return p, R, q, g


def _check_recordings(recordings: object) -> list[int]:
    """The recordings' close steps, or ``ValueError`` (``TypeError`` for a non-recording)."""
    if not isinstance(recordings, Sequence) or not recordings:
        raise ValueError(f"recordings must be a non-empty list of Recording, got {recordings!r}")
    for m, r in enumerate(recordings):
        if not isinstance(r, Recording):
            raise TypeError(f"recordings[{m}] must be a Recording, got {type(r).__name__}")
    names = [r.object_name for r in recordings]
    if len(set(names)) > 1:
        m = next(m for m, name in enumerate(names) if name != names[0])
        raise ValueError(
            f"recordings must all be of one object, got recordings[0] of {names[0]!r} and recordings[{m}] of {names[m]!r}"
        )
    closes = [r.close_step for r in recordings]
    if all(c is None for c in closes):  # a motion without a grasp: the plain resampling, "closing" at the end
        return [r.n_steps - 1 for r in recordings]
    for m, c in enumerate(closes):
        if c is None:
            k = next(k for k, c in enumerate(closes) if c is not None)
            raise ValueError(
                f"recordings[{m}] never closes the gripper (no command >= 0.5) but recordings[{k}] does: "
                "there is no common closing to align at"
            )
        if c == 0:
            raise ValueError(
                f"recordings[{m}] closes the gripper at its first step: there are no steps before the closing to align"
            )
    at_end = [c == r.n_steps - 1 for r, c in zip(recordings, closes)]
    if any(at_end) and not all(at_end):
        m, k = at_end.index(True), at_end.index(False)
        raise ValueError(
            f"recordings[{m}] closes the gripper at its last step but recordings[{k}] goes on after closing: "
            "every recording must close at its last step (a grasp), or every one before it"
        )
    return closes


def _check_demos(demos: Sequence[int] | None, M: int) -> list[int] | None:
    """``demos`` as a list of row indices in ``[0, M)``, or ``None`` for all rows."""
    if demos is None:
        return None
    try:
        rows = list(demos)
    except TypeError:
        rows = []
    if not rows or not all(checks.is_int(i) and 0 <= i < M for i in rows):
        raise ValueError(f"demos must be a non-empty list of recording indices in [0, {M}), got {demos!r}")
    return [int(i) for i in rows]


def check_frame(frame: object) -> tuple[Tensor, Tensor]:
    """``frame`` (arrays or tensors) as float64 tensors, origin ``(3,)`` and rotation ``(3, 3)``,
    or ``ValueError`` naming the part that is not."""
    if not isinstance(frame, (tuple, list)) or len(frame) != 2:
        raise ValueError(f"frame must be a pair (origin (3,), rotation (3, 3)), got {type(frame).__name__}")
    origin = torch.from_numpy(_vector("frame[0] (the origin)", frame[0]))
    name = "frame[1] (the rotation)"
    return origin, check_rotation(name, torch.from_numpy(_array(name, frame[1], (3, 3))))


def _vector(name: str, value: object) -> np.ndarray:
    """``value`` as a finite float64 ``(3,)`` array, or ``ValueError`` naming ``name``."""
    return _array(name, value, (3,))


def _array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (a copy), or ``ValueError`` naming ``name``."""
    if isinstance(value, Tensor):
        value = value.detach().cpu().numpy()
    try:
        out = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} must be an array of shape {shape} of numbers, got {type(value).__name__}") from err
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    if not np.isfinite(out).all():
        raise ValueError(f"{name} must be finite, got {out.tolist()}")
    return out
