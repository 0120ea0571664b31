"""Demonstration recordings: one ``.npz`` file per demonstration, in a fixed schema.

A recording is what a person (or the scripted teacher) showed the robot once: the joint
trajectory, the gripper command, and the hand's poses in the object frame, with the pose of
the object in the world. The schema (version 1; documented in ``docs/demonstrations.md``):

==================== =========== =====================================================
field                shape       meaning
==================== =========== =====================================================
``schema_version``   ()          int, 1
``object_name``      ()          str, the object demonstrated on
``time``             (T,)        s, starting at 0, strictly increasing
``joint_positions``  (T, 7)      rad, the arm joints base to tip
``gripper``          (T,)        command: 0 open, 1 closed (values in [0, 1])
``ee_position``      (T, 3)      m, ``panda_hand`` origin in the object frame
``ee_quaternion``    (T, 4)      ``panda_hand`` orientation in the object frame, (w, x, y, z)
``object_position``  (3,)        m, the object frame's origin in the world (robot base) frame
``object_quaternion`` (4,)       the object frame's orientation in the world, (w, x, y, z)
==================== =========== =====================================================

Files from a real robot in this schema load exactly like the teacher's. The skill is fitted on
``ee_position`` / ``ee_quaternion`` only; the joint trajectories give the start states of
trials (:func:`start_gaussian`, :func:`sample_starts`).
"""

from __future__ import annotations

import dataclasses
import os
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from torchgeom import checks
from torchgeom.rotations import quaternion_to_matrix

__all__ = [
    "SCHEMA_VERSION",
    "Recording",
    "save_recording",
    "load_recording",
    "load_recordings",
    "start_gaussian",
    "sample_starts",
    "object_frame_poses",
]

SCHEMA_VERSION = 1
N_JOINTS = 7
_UNIT_TOLERANCE = 1e-6


@dataclasses.dataclass(frozen=True, eq=False)
class Recording:
    """One demonstration (NumPy float64 arrays; shapes as in the module's table)."""

    object_name: str
    time: np.ndarray
    joint_positions: np.ndarray
    gripper: np.ndarray
    ee_position: np.ndarray
    ee_quaternion: np.ndarray
    object_position: np.ndarray
    object_quaternion: np.ndarray
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        # float64 whatever the source wrote (float32 logs, integer time stamps).
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
                object.__setattr__(self, field.name, value.astype(np.float64))
        _validate(self, "Recording")

    @property
    def n_steps(self) -> int:
        return int(self.time.shape[0])

    @property
    def dt(self) -> float:
        """The median time step (s)."""
        return float(np.median(np.diff(self.time)))

    @property
    def close_step(self) -> int | None:
        """Index of the first step commanded closed (``gripper >= 0.5``), ``None`` if never."""
        closed = np.flatnonzero(self.gripper >= 0.5)
        return int(closed[0]) if closed.size else None

    @property
    def start(self) -> np.ndarray:
        """``(7,)`` the joint configuration the demonstration starts from."""
        return self.joint_positions[0]

    def ee_rotation(self) -> Tensor:
        """``(T, 3, 3)`` float64 rotations of the hand in the object frame."""
        return quaternion_to_matrix(torch.from_numpy(self.ee_quaternion))


_FIELDS = tuple(f.name for f in dataclasses.fields(Recording))


def _validate(rec: Recording, source: str) -> None:
    """Raise ``ValueError`` naming ``source`` and the field for any departure from the schema."""
    if rec.schema_version != SCHEMA_VERSION:
        raise ValueError(f"{source}: schema_version must be {SCHEMA_VERSION}, got {rec.schema_version!r}")
    if not isinstance(rec.object_name, str) or not rec.object_name:
        raise ValueError(f"{source}: object_name must be a non-empty string, got {rec.object_name!r}")
    T = None
    shapes = {
        "time": ("T",),
        "joint_positions": ("T", N_JOINTS),
        "gripper": ("T",),
        "ee_position": ("T", 3),
        "ee_quaternion": ("T", 4),
        "object_position": (3,),
        "object_quaternion": (4,),
    }
    for name, expected in shapes.items():
        value = getattr(rec, name)
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
            raise ValueError(f"{source}: {name} must be a numeric array, got {type(value).__name__}")
        if value.ndim != len(expected):
            raise ValueError(f"{source}: {name} must have shape {_layout(expected)}, got {value.shape}")
        if "T" in expected:
            T = value.shape[0] if T is None else T
            if value.shape[0] != T:
                raise ValueError(f"{source}: {name} has {value.shape[0]} steps but time has {T}")
        want = tuple(T if d == "T" else d for d in expected)
        if value.shape != want:
            raise ValueError(f"{source}: {name} must have shape {_layout(expected)}, got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(
                f"{source}: {name} must be finite, got {int((~np.isfinite(value)).sum())} NaN/inf value(s)"
            )
    if T < 2:
        raise ValueError(f"{source}: time must have at least 2 steps, got {T}")
    if rec.time[0] != 0 or not (np.diff(rec.time) > 0).all():
        raise ValueError(f"{source}: time must start at 0 and increase strictly, got {rec.time[:3].tolist()}...")
    if ((rec.gripper < 0) | (rec.gripper > 1)).any():
        raise ValueError(f"{source}: gripper must lie in [0, 1], got [{rec.gripper.min()}, {rec.gripper.max()}]")
    for name in ("ee_quaternion", "object_quaternion"):
        norm = np.linalg.norm(getattr(rec, name), axis=-1)
        if (np.abs(norm - 1) > _UNIT_TOLERANCE).any():
            raise ValueError(
                f"{source}: {name} must hold unit quaternions, got norms in [{norm.min():.6g}, {norm.max():.6g}]"
            )


def _layout(expected: tuple) -> str:
    return "(" + ", ".join(map(str, expected)) + ("," if len(expected) == 1 else "") + ")"


def save_recording(recording: Recording, path: str | os.PathLike) -> Path:
    """Write ``recording`` to ``path`` (``.npz``, uncompressed, so a load returns it bit for bit)."""
    if not isinstance(recording, Recording):
        raise TypeError(f"recording must be a Recording, got {type(recording).__name__}")
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path must end in .npz, got {str(path)!r}")
    arrays = {name: np.asarray(getattr(recording, name)) for name in _FIELDS}
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)
    return path


def load_recording(path: str | os.PathLike) -> Recording:
    """Read and validate one recording; every error names the file and the field."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path}: not a readable .npz recording ({err})") from None
    unknown = sorted(set(arrays) - set(_FIELDS))
    if unknown:
        raise ValueError(f"{path}: unknown field {unknown[0]!r}; the schema's fields are {', '.join(_FIELDS)}")
    missing = [name for name in _FIELDS if name not in arrays]
    if missing:
        raise ValueError(f"{path}: missing field {missing[0]!r}")
    fields: dict[str, object] = {}
    for name, value in arrays.items():
        if name == "object_name":
            if value.shape != () or value.dtype.kind != "U":
                raise ValueError(f"{path}: object_name must be a string, got an array of {value.dtype} {value.shape}")
            fields[name] = str(value)
        elif name == "schema_version":
            if value.shape != () or value.dtype.kind not in "iu":
                raise ValueError(f"{path}: schema_version must be an integer, got {value!r}")
            fields[name] = int(value)
        else:
            fields[name] = value
    try:
        return Recording(**fields)
    except ValueError as err:
        raise ValueError(str(err).replace("Recording:", f"{path}:", 1)) from None


def load_recordings(folder: str | os.PathLike, object_name: str | None = None) -> list[Recording]:
    """Every ``*.npz`` recording of ``folder``, sorted by file name.

    Args:
        folder: a directory of recordings (the teacher's or a user's own).
        object_name: when given, every recording must be of this object.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"folder must be a directory of .npz recordings, got {str(folder)!r}")
    files = sorted(folder.glob("*.npz"))
    if not files:
        raise ValueError(f"{folder}: no .npz recordings found")
    recordings = [load_recording(f) for f in files]
    for f, rec in zip(files, recordings):
        if object_name is not None and rec.object_name != object_name:
            raise ValueError(f"{f}: object_name is {rec.object_name!r}, expected {object_name!r}")
    return recordings


def object_frame_poses(recordings: Sequence[Recording]) -> tuple[list[Tensor], list[Tensor]]:
    """The skill's inputs: lists of positions ``(T_m, 3)`` and rotations ``(T_m, 3, 3)`` (float64)."""
    return [torch.from_numpy(r.ee_position) for r in recordings], [r.ee_rotation() for r in recordings]


def _starts(recordings: Sequence[Recording] | np.ndarray) -> np.ndarray:
    """The start configurations ``(M, 7)`` of recordings, or such an array as given."""
    if isinstance(recordings, np.ndarray):
        if recordings.ndim != 2 or recordings.shape[1] != N_JOINTS or not np.isfinite(recordings).all():
            raise ValueError(
                f"recordings: an array of starts must be finite and (M, {N_JOINTS}), got {recordings.shape}"
            )
        return recordings.astype(np.float64)
    return np.stack([r.start for r in recordings])


def start_gaussian(recordings: Sequence[Recording] | np.ndarray, reg: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(7,)`` and covariance ``(7, 7)`` of the recordings' start configurations (or of
    the starts ``(M, 7)`` given instead).

    ``reg`` (rad^2) is added to the diagonal: six starts in seven dimensions give a singular
    sample covariance.
    """
    if len(recordings) < 2:
        raise ValueError(f"recordings must hold at least 2 recordings for a covariance, got {len(recordings)}")
    if not reg >= 0:
        raise ValueError(f"reg must be >= 0, got {reg}")
    starts = _starts(recordings)
    return starts.mean(0), np.cov(starts, rowvar=False) + reg * np.eye(starts.shape[1])


def sample_starts(
    recordings: Sequence[Recording] | np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    reg: float = 1e-4,
    min_distance: float = 1e-3,
    joint_limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """``(n, 7)`` trial starts drawn from :func:`start_gaussian` of the recordings (or of the
    starts ``(M, 7)`` given instead), never a demonstration's own.

    A draw closer than ``min_distance`` (rad, max over joints) to a demonstration's start, or
    outside ``joint_limits``, is drawn again.
    """
    if not checks.is_int(n) or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    n = int(n)
    mean, cov = start_gaussian(recordings, reg)
    demo_starts = _starts(recordings)
    chol = np.linalg.cholesky(cov)
    out: list[np.ndarray] = []
    for _ in range(1000):
        draws = mean + rng.standard_normal((n, mean.shape[0])) @ chol.T
        far = np.abs(draws[:, None] - demo_starts[None]).max(-1).min(-1) >= min_distance
        if joint_limits is not None:
            far &= ((draws >= joint_limits[0]) & (draws <= joint_limits[1])).all(-1)
        out.extend(draws[far])
        if len(out) >= n:
            return np.stack(out[:n])
    raise ValueError("sample_starts: could not draw starts within the joint limits away from the demonstrations")
