"""Grasp families: where and how the scripted teacher grasps an object, read from its file.

An object's ``[teacher]`` table names one family and its parameters; ``parse_family``
validates it and returns a frozen dataclass whose ``sample`` draws grasp poses of the hand
(``panda_hand``) in the object frame. Every family builds the hand frame from two
directions: its z axis is the *approach* (the fingers point along it; the grasp point
between the fingertips lies ``GRASP_DEPTH`` ahead of the hand) and its y axis is the
direction the fingers *close* along.

Families (units in the table: metres, degrees, seconds):

- ``ring``: side grasps around the object's z axis, at ``grasp_height``, the hand coming
  in towards the axis from an azimuth within ``azimuth_bands``, tilted down by ``tilt``.
- ``handle``: the same around a vertical bar at ``center`` (a handle), at a height within
  ``height``.
- ``cap``: grasps over a sphere's centre, approaching from a polar angle within ``polar``
  (0 = straight down) and an azimuth within ``azimuth_bands``, any ``roll`` about the approach.
- ``face``: the hand comes straight at a face of a box (``face``: ``+x``, ``-x``, ``+y``,
  ``-y``, ``+z``), the fingers closing along ``close_axis``, at ``grasp_point`` shifted
  within ``offset`` along the face.
- ``rim``: top grasps of a bowl's wall at ``radius`` and ``height``, the fingers closing
  radially across the wall.
- ``hinge``: a lid's lip at ``grasp_point`` (shifted within ``edge_offset`` along ``edge``),
  approached along ``approach``, closing along ``close``; then opened by an angle within
  ``open_angle`` about the object's hinge.

Common keys give the human-like variation (``position_noise`` m and ``angle_noise`` deg
along the path, ``start_noise`` rad per joint around the home pose), the pre-grasp
distance and the timing (``duration`` of the reach, ``dwell`` at the grasp).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, NamedTuple

import numpy as np

from torchgeom import checks

__all__ = [
    "GRASP_DEPTH",
    "Grasp",
    "Family",
    "Ring",
    "Handle",
    "Cap",
    "Face",
    "Rim",
    "Hinge",
    "FAMILIES",
    "parse_family",
    "rotate_about_axis",
    "axis_rotations",
]

#: Distance from the ``panda_hand`` frame to the grasp point between the fingertips (m).
GRASP_DEPTH = 0.105


class Grasp(NamedTuple):
    """A sampled grasp in the object frame.

    position ``(3,)``: the hand (``panda_hand``) origin; rotation ``(3, 3)``: the hand's axes
    as columns; approach ``(3,)``: the unit direction the hand moves in to grasp (its z axis);
    open_angle: the lid's opening (rad) for ``hinge``, else ``None``.
    """

    position: np.ndarray
    rotation: np.ndarray
    approach: np.ndarray
    open_angle: float | None = None


def _hand(grasp_point: np.ndarray, approach: np.ndarray, close: np.ndarray, open_angle: float | None = None) -> Grasp:
    """The hand pose whose fingers point along ``approach`` and close along ``close``."""
    z = approach / np.linalg.norm(approach)
    y = close - (close @ z) * z
    norm = np.linalg.norm(y)
    if norm < 1e-6:
        raise ValueError(f"the closing direction {close.tolist()} is parallel to the approach {z.tolist()}")
    y = y / norm
    x = np.cross(y, z)
    R = np.stack((x, y, z), -1)
    return Grasp(grasp_point - GRASP_DEPTH * z, R, z, open_angle)


def axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotations ``(N, 3, 3)`` by ``angles (N,)`` (rad) about the unit ``axis (3,)`` (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def rotate_about_axis(
    points: np.ndarray, rotations: np.ndarray, origin: np.ndarray, axis: np.ndarray, angles: np.ndarray
):
    """Poses turned by ``angles (N,)`` about the line through ``origin (3,)`` along ``axis (3,)``.

    Args:
        points: ``(3,)`` a position; rotations: ``(3, 3)`` a rotation.

    Returns:
        positions ``(N, 3)`` and rotations ``(N, 3, 3)``.
    """
    turn = axis_rotations(axis, angles)
    return origin + (turn @ (points - origin)), turn @ rotations


def _stratified(n: int, bands: tuple[tuple[float, float], ...], rng: np.random.Generator) -> np.ndarray:
    """``n`` angles (rad) spread over the bands: demonstration i in band ``i % len(bands)``,
    each band cut into as many equal bins as it holds demonstrations, one draw per bin."""
    out = np.empty(n)
    for b, (lo, hi) in enumerate(bands):
        idx = np.arange(b, n, len(bands))
        edges = np.linspace(lo, hi, len(idx) + 1)
        out[idx] = rng.permutation(edges[:-1] + (edges[1:] - edges[:-1]) * rng.random(len(idx)))
    return np.radians(out)


def _uniform(rng: np.random.Generator, bounds: tuple[float, float], n: int) -> np.ndarray:
    return rng.uniform(bounds[0], bounds[1], n)


# -- key kinds: each checks the value of the key ``name`` and returns it in the dataclass's
# form; the scalars themselves are checked by torchgeom.checks.
Kind = Callable[[str, Any], Any]


def _fraction(name: str, value: Any) -> float:
    """A number in ``[0, 1]``."""
    return checks.check_number(name, value, 0, 1)


def _sequence(name: str, value: Any, size: int, layout: str) -> list | tuple:
    """``value`` if it is a list of ``size`` items, else ``ValueError`` naming ``layout``."""
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise ValueError(f"{name} must be {layout}, got {value!r}")
    return value


def _numbers(name: str, value: Any, size: int, layout: str) -> tuple[float, ...]:
    """``value`` as ``size`` finite floats (a list; ``layout`` in errors)."""
    return tuple(checks.check_number(f"{name}[{i}]", v) for i, v in enumerate(_sequence(name, value, size, layout)))


def _range(name: str, value: Any) -> tuple[float, float]:
    lo, hi = _numbers(name, value, 2, "[min, max]")
    if lo > hi:
        raise ValueError(f"{name} must be [min, max] with min <= max, got {value!r}")
    return lo, hi


def _positive_range(name: str, value: Any) -> tuple[float, float]:
    lo, hi = _range(name, value)
    checks.check_positive(f"{name}[0]", lo)
    return lo, hi


def _bands(name: str, value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, (list, tuple)) or not value:
        raise ValueError(f"{name} must be a non-empty list of [min, max] bands, got {value!r}")
    return tuple(_range(f"{name}[{i}]", band) for i, band in enumerate(value))


def _vector(name: str, value: Any) -> tuple[float, float, float]:
    return _numbers(name, value, 3, "[x, y, z]")


def _direction(name: str, value: Any) -> tuple[float, float, float]:
    """A unit vector (the value normalised)."""
    vector = np.array(_vector(name, value))
    norm = np.linalg.norm(vector)
    if norm < 1e-9:
        raise ValueError(f"{name} must be a non-zero direction, got {value!r}")
    return tuple((vector / norm).tolist())


def _point2(name: str, value: Any) -> tuple[float, float]:
    return _numbers(name, value, 2, "[x, y]")


def _offsets(name: str, value: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    pair = _sequence(name, value, 2, "a pair [[min, max], [min, max]]")
    return _range(f"{name}[0]", pair[0]), _range(f"{name}[1]", pair[1])


def _choice(*options: str) -> Kind:
    return functools.partial(checks.check_choice, options=options)


_HAND_X = _choice("down", "up")


@dataclasses.dataclass(frozen=True)
class Family:
    """Keys every family has: the teacher's human-like variation, pre-grasp and timing.

    Attributes:
        pregrasp_distance: the pre-grasp pose lies this far back along the approach (m).
        position_noise: std of the smooth deviation of the hand's path (m).
        angle_noise: std of the smooth deviation of the hand's orientation (deg).
        start_noise: std of each joint of the start configuration around the home pose (rad).
        duration: ``[min, max]`` time from the start to the grasp (s); each demonstration draws one.
        dwell: time still at the grasp pose before the fingers close (s).
    """

    pregrasp_distance: float
    position_noise: float
    angle_noise: float
    start_noise: float
    duration: tuple[float, float]
    dwell: float

    name: ClassVar[str] = ""
    KINDS: ClassVar[dict[str, Kind]] = {
        "pregrasp_distance": checks.check_positive,
        "position_noise": checks.check_nonnegative,
        "angle_noise": checks.check_nonnegative,
        "start_noise": checks.check_nonnegative,
        "duration": _positive_range,
        "dwell": checks.check_nonnegative,
    }

    def sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        """``n`` grasps in the object frame, drawn with ``rng``."""
        return self._sample(checks.check_int("n", n, 1), rng)

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        raise NotImplementedError(f"{type(self).__name__} must implement _sample")


def _side(center: np.ndarray, heights: np.ndarray, azimuths: np.ndarray, tilts: np.ndarray, hand_x: str) -> list[Grasp]:
    """Grasps of a vertical axis through ``center`` from the given azimuths (rad), the hand
    tilted down by ``tilts`` (rad), the fingers closing horizontally."""
    grasps = []
    for h, az, tilt in zip(heights, azimuths, tilts):
        outward = np.array([math.cos(az), math.sin(az), 0.0])
        approach = -math.cos(tilt) * outward - math.sin(tilt) * np.array([0.0, 0.0, 1.0])
        tangent = np.array([-math.sin(az), math.cos(az), 0.0])
        # Closing along +tangent puts the hand's x axis up, along -tangent down.
        close = tangent if hand_x == "up" else -tangent
        grasps.append(_hand(center + np.array([0.0, 0.0, h]), approach, close))
    return grasps


@dataclasses.dataclass(frozen=True)
class Ring(Family):
    """Side grasps around the object's z axis (a cylinder)."""

    grasp_height: float = 0.0
    azimuth_bands: tuple[tuple[float, float], ...] = ()
    tilt: tuple[float, float] = (0.0, 0.0)
    hand_x: str = "down"

    name: ClassVar[str] = "ring"
    KINDS: ClassVar[dict[str, Kind]] = {
        **Family.KINDS,
        "grasp_height": checks.check_number,
        "azimuth_bands": _bands,
        "tilt": _range,
        "hand_x": _HAND_X,
    }

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        azimuths = _stratified(n, self.azimuth_bands, rng)
        tilts = np.radians(_uniform(rng, self.tilt, n))
        return _side(np.zeros(3), np.full(n, self.grasp_height), azimuths, tilts, self.hand_x)


@dataclasses.dataclass(frozen=True)
class Handle(Family):
    """Side grasps of a vertical handle bar whose axis passes through ``center`` (x, y)."""

    center: tuple[float, float] = (0.0, 0.0)
    height: tuple[float, float] = (0.0, 0.0)
    azimuth_bands: tuple[tuple[float, float], ...] = ()
    tilt: tuple[float, float] = (0.0, 0.0)
    hand_x: str = "down"

    name: ClassVar[str] = "handle"
    KINDS: ClassVar[dict[str, Kind]] = {
        **Family.KINDS,
        "center": _point2,
        "height": _range,
        "azimuth_bands": _bands,
        "tilt": _range,
        "hand_x": _HAND_X,
    }

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        azimuths = _stratified(n, self.azimuth_bands, rng)
        heights = _uniform(rng, self.height, n)
        tilts = np.radians(_uniform(rng, self.tilt, n))
        return _side(np.array([*self.center, 0.0]), heights, azimuths, tilts, self.hand_x)


@dataclasses.dataclass(frozen=True)
class Cap(Family):
    """Grasps over a sphere whose centre is ``grasp_height`` above the object origin."""

    grasp_height: float = 0.0
    polar: tuple[float, float] = (0.0, 0.0)
    azimuth_bands: tuple[tuple[float, float], ...] = ()
    roll: tuple[float, float] = (0.0, 0.0)

    name: ClassVar[str] = "cap"
    KINDS: ClassVar[dict[str, Kind]] = {
        **Family.KINDS,
        "grasp_height": checks.check_number,
        "polar": _range,
        "azimuth_bands": _bands,
        "roll": _range,
    }

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        azimuths = _stratified(n, self.azimuth_bands, rng)
        polars = np.radians(_uniform(rng, self.polar, n))
        rolls = np.radians(_uniform(rng, self.roll, n))
        center = np.array([0.0, 0.0, self.grasp_height])
        grasps = []
        for az, th, roll in zip(azimuths, polars, rolls):
            approach = -np.array([math.sin(th) * math.cos(az), math.sin(th) * math.sin(az), math.cos(th)])
            # The tangent of the azimuth circle is perpendicular to the approach at every polar
            # angle (the top included), so the roll is measured from a frame without a jump.
            tangent = np.array([-math.sin(az), math.cos(az), 0.0])
            close = math.cos(roll) * tangent + math.sin(roll) * np.cross(approach, tangent)
            grasps.append(_hand(center, approach, close))
        return grasps


_AXES = {"x": np.eye(3)[0], "y": np.eye(3)[1], "z": np.eye(3)[2]}
_FACES = {"+x": _AXES["x"], "-x": -_AXES["x"], "+y": _AXES["y"], "-y": -_AXES["y"], "+z": _AXES["z"]}


@dataclasses.dataclass(frozen=True)
class Face(Family):
    """Grasps of a box through one face: the hand comes in along the face's inward normal."""

    face: str = "+z"
    close_axis: str = "x"
    grasp_point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    roll: tuple[float, float] = (0.0, 0.0)

    name: ClassVar[str] = "face"
    KINDS: ClassVar[dict[str, Kind]] = {
        **Family.KINDS,
        "face": _choice(*_FACES),
        "close_axis": _choice(*_AXES),
        "grasp_point": _vector,
        "offset": _offsets,
        "roll": _range,
    }

    def __post_init__(self) -> None:
        if abs(_FACES[self.face] @ _AXES[self.close_axis]) > 0.5:
            raise ValueError(f"close_axis {self.close_axis!r} must lie in the face {self.face!r}, not along its normal")

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        normal = _FACES[self.face]
        close = _AXES[self.close_axis]
        # The face's in-plane axes: the closing axis, then the one across it.
        across = np.cross(normal, close)
        shifts = _uniform(rng, self.offset[0], n)[:, None] * close + _uniform(rng, self.offset[1], n)[:, None] * across
        rolls = np.radians(_uniform(rng, self.roll, n))
        return [
            _hand(np.asarray(self.grasp_point) + shift, -normal, math.cos(r) * close + math.sin(r) * across)
            for shift, r in zip(shifts, rolls)
        ]


@dataclasses.dataclass(frozen=True)
class Rim(Family):
    """Top grasps of a bowl's wall at ``radius`` and ``height``, the fingers across the wall."""

    radius: float = 0.0
    height: float = 0.0
    azimuth_bands: tuple[tuple[float, float], ...] = ()
    tilt: tuple[float, float] = (0.0, 0.0)

    name: ClassVar[str] = "rim"
    KINDS: ClassVar[dict[str, Kind]] = {
        **Family.KINDS,
        "radius": checks.check_positive,
        "height": checks.check_number,
        "azimuth_bands": _bands,
        "tilt": _range,
    }

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        azimuths = _stratified(n, self.azimuth_bands, rng)
        tilts = np.radians(_uniform(rng, self.tilt, n))
        grasps = []
        for az, tilt in zip(azimuths, tilts):
            radial = np.array([math.cos(az), math.sin(az), 0.0])
            # Tilted by ``tilt`` outwards: the wrist leans away from the bowl's centre.
            approach = -math.cos(tilt) * np.array([0.0, 0.0, 1.0]) - math.sin(tilt) * radial
            grasps.append(_hand(self.radius * radial + np.array([0.0, 0.0, self.height]), approach, radial))
        return grasps


@dataclasses.dataclass(frozen=True)
class Hinge(Family):
    """A lid's lip grasped at ``grasp_point`` (lid closed), then opened about the object's hinge.

    Attributes:
        open_angle: ``[min, max]`` opening of the demonstration (deg) about the hinge axis.
        open_time: ``[min, max]`` duration of the opening (s).
        wrist_turn: share of the lid's angle the hand turns by while its grasp point follows
            the arc (1: the hand rigidly with the lid; less: the tab pivots between the pads,
            as a person's fingers let it, which keeps the wrist within reach).
    """

    grasp_point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    approach: tuple[float, float, float] = (0.0, 0.0, -1.0)
    close: tuple[float, float, float] = (1.0, 0.0, 0.0)
    edge: tuple[float, float, float] = (0.0, 1.0, 0.0)
    edge_offset: tuple[float, float] = (0.0, 0.0)
    open_angle: tuple[float, float] = (0.0, 0.0)
    open_time: tuple[float, float] = (1.0, 1.0)
    wrist_turn: float = 1.0

    name: ClassVar[str] = "hinge"
    KINDS: ClassVar[dict[str, Kind]] = {
        **Family.KINDS,
        "grasp_point": _vector,
        "approach": _direction,
        "close": _direction,
        "edge": _direction,
        "edge_offset": _range,
        "open_angle": _positive_range,
        "open_time": _positive_range,
        "wrist_turn": _fraction,
    }

    def __post_init__(self) -> None:
        if abs(np.dot(self.approach, self.close)) > 0.99:
            raise ValueError("close must not be parallel to approach")

    def opening(
        self, grasp: Grasp, origin: np.ndarray, axis: np.ndarray, angles: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hand poses ``(N, 3)``, ``(N, 3, 3)`` while the lid turns by ``angles (N,)`` (rad) about
        the hinge line through ``origin (3,)`` along ``axis (3,)`` (all in one frame): the grasp
        point turns with the lid, the hand by ``wrist_turn`` times the angle."""
        point = grasp.position + GRASP_DEPTH * grasp.rotation[:, 2]
        points, _ = rotate_about_axis(point, grasp.rotation, origin, axis, angles)
        _, rotations = rotate_about_axis(point, grasp.rotation, origin, axis, self.wrist_turn * angles)
        return points - GRASP_DEPTH * rotations[:, :, 2], rotations

    def _sample(self, n: int, rng: np.random.Generator) -> list[Grasp]:
        shifts = _uniform(rng, self.edge_offset, n)
        angles = np.radians(_uniform(rng, self.open_angle, n))
        point, edge = np.asarray(self.grasp_point), np.asarray(self.edge)
        approach, close = np.asarray(self.approach), np.asarray(self.close)
        return [_hand(point + s * edge, approach, close, float(a)) for s, a in zip(shifts, angles)]


FAMILIES: dict[str, type[Family]] = {f.name: f for f in (Ring, Handle, Cap, Face, Rim, Hinge)}


def parse_family(table: Mapping[str, Any], source: str, name: str = "teacher") -> Family:
    """The grasp family described by an object file's ``[teacher]`` table.

    Args:
        table: the table as read by ``tomllib`` (``family`` plus that family's keys).
        source: the file it came from, named in every error.
        name: the table's name in the errors (``teacher.wide`` for a variant).

    Raises:
        ValueError: an unknown family, an unknown or missing key, or a bad value; the
            message names ``source`` and the key (``[NAME].KEY``).
    """
    if not isinstance(table, Mapping):
        raise ValueError(f"{source}: [{name}] must be a table, got {type(table).__name__}")
    family = checks.check_choice(f"{source}: [{name}].family", table.get("family"), tuple(FAMILIES))
    cls = FAMILIES[family]
    kinds = cls.KINDS
    unknown = sorted(set(table) - set(kinds) - {"family"})
    if unknown:
        raise ValueError(
            f"{source}: unknown key [{name}].{unknown[0]} for family {family!r}; expected keys: {', '.join(kinds)}"
        )
    missing = [key for key in kinds if key not in table]
    if missing:
        raise ValueError(f"{source}: missing key [{name}].{missing[0]} for family {family!r}")
    values = {}
    for key, kind in kinds.items():
        try:
            values[key] = kind(f"[{name}].{key}", table[key])
        except (TypeError, ValueError) as err:  # a value of the wrong type is a bad file too
            raise ValueError(f"{source}: {err}") from None
    try:
        return cls(**values)
    except ValueError as err:
        raise ValueError(f"{source}: [{name}]: {err}") from None
