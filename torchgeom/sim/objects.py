"""Objects as data files: TOML specs under ``urdf/objects/`` and the URDF generated from them.

A spec names the object's primitive shapes (cylinder, sphere, box, capsule) with sizes and
poses in the *object frame* (the frame the skill's coordinate systems use), its mass and
friction, the nominal world pose of the object frame, an optional revolute hinge (a lid),
the task (``"grasp"`` or ``"lid"``), the success parameters and the teacher's ``[teacher]``
table. ``docs/objects.md`` documents every key. Parsing is strict: an unknown key, a missing
size, a negative mass or an unknown value is a ``ValueError`` naming the file and the key.
"""

from __future__ import annotations

import atexit
import dataclasses
import hashlib
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from torchgeom import checks
from torchgeom.sim.families import Family, parse_family

__all__ = [
    "Shape",
    "Hinge",
    "Success",
    "ObjectSpec",
    "load_object",
    "object_names",
    "data_dir",
    "objects_dir",
    "urdf_text",
    "urdf_path",
]

SHAPE_SIZES: dict[str, tuple[str, ...]] = {
    "cylinder": ("radius", "length"),
    "capsule": ("radius", "length"),
    "sphere": ("radius",),
    "box": ("size",),
}
TASKS = ("grasp", "lid")
# Success parameters fixed by the evaluation protocol; a spec may state others explicitly.
GRASP_SUCCESS = {"lift_height": 0.10, "hold_time": 1.0, "knock_distance": 0.015, "knock_angle": 0.15}
LID_SUCCESS = {"min_contact_fraction": 0.9, "knock_distance": 0.015, "knock_angle": 0.15}
LID_REQUIRED = ("opening_angle", "max_contact_force")


@dataclass(frozen=True)
class Shape:
    """One primitive: ``kind``, sizes in metres (``size`` is a box's full edge lengths), pose in
    the object frame (``position (3,)``, roll-pitch-yaw ``rpy (3,)``), and its ``link``
    (``"body"``, or ``"lid"`` for the hinged part). Cylinders and capsules lie along their z."""

    kind: str
    sizes: dict[str, Any]
    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    link: str = "body"
    color: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 1.0)


@dataclass(frozen=True)
class Hinge:
    """A revolute joint between body and lid: a point on the axis and the axis (object frame),
    limits (rad; ``lower`` is the closed stop), viscous damping (N m s/rad), the lid's mass (kg)
    and the motor force left as joint friction (N m; 0 = a free, passive lid)."""

    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float
    damping: float
    mass: float
    friction: float


@dataclass(frozen=True)
class Success:
    """Success parameters (metres, seconds, radians, newtons); see ``docs/objects.md``."""

    values: dict[str, float]

    def __getitem__(self, key: str) -> float:
        return self.values[key]


@dataclass(frozen=True)
class ObjectSpec:
    """A parsed object file. ``position (3,)`` and ``yaw`` are the nominal world pose of the
    object frame; ``teacher`` is the ``[teacher]`` table parsed into a grasp family (``None``
    when the file has none: such an object can be executed but not taught), and
    ``teacher_variants`` the named variants of it (``[teacher.wide]``: the keys it sets replace
    the ``[teacher]`` table's), which :meth:`spread` selects."""

    name: str
    source: str
    task: str
    frame: str
    shapes: tuple[Shape, ...]
    mass: float
    lateral_friction: float
    spinning_friction: float
    rolling_friction: float
    fixed_base: bool
    position: tuple[float, float, float]
    yaw: float
    success: Success
    hinge: Hinge | None = None
    teacher: Family | None = None
    notes: str = ""
    teacher_variants: tuple[tuple[str, Family], ...] = ()

    @property
    def articulated(self) -> bool:
        return self.hinge is not None

    @property
    def spreads(self) -> tuple[str, ...]:
        """The teacher's spreads: ``"narrow"`` (the ``[teacher]`` table) and its variants' names."""
        return () if self.teacher is None else ("narrow", *(name for name, _ in self.teacher_variants))

    def spread(self, name: str) -> ObjectSpec:
        """This object with the teacher of spread ``name`` (one of :attr:`spreads`)."""
        if name not in self.spreads:
            raise ValueError(
                f"spread must be one of {list(self.spreads)} for {self.name} ({self.source}), got {name!r}"
            )
        if name == "narrow":
            return self
        return dataclasses.replace(self, teacher=dict(self.teacher_variants)[name])

    def skill_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The frame a skill's coordinate systems are attached to, in the object frame,
        ``(origin (3,), rotation (3, 3))``: the object frame, or for a hinged object the hinge's
        (:func:`torchgeom.alignment.hinge_frame`: its z axis along the hinge, about which the
        lid turns)."""
        from torchgeom.alignment import hinge_frame, identity_frame

        return identity_frame() if self.hinge is None else hinge_frame(self.hinge.position, self.hinge.axis)


def data_dir() -> Path:
    """The bundled object files and the table: ``torchgeom/urdf/`` in an installed wheel,
    ``urdf/`` at the root of a source tree (or an editable install of it)."""
    package = Path(__file__).resolve().parents[1]
    installed = package / "urdf"
    return installed if installed.is_dir() else package.parent / "urdf"


def objects_dir() -> Path:
    """The bundled object files, ``data_dir() / "objects"``."""
    return data_dir() / "objects"


def object_names() -> list[str]:
    """Names of the bundled objects, sorted."""
    return sorted(p.stem for p in objects_dir().glob("*.toml"))


# -- strict reading ---------------------------------------------------------------
class _Table:
    """A TOML table read key by key; ``done()`` refuses the keys nobody asked for."""

    def __init__(self, data: object, source: str, where: str) -> None:
        if not isinstance(data, dict):
            raise ValueError(f"{source}: '{where}' must be a table, got {type(data).__name__}")
        self.data, self.source, self.where, self.used = data, source, where, set()

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def label(self, name: str) -> str:
        """How errors name the key: the file and the key's path."""
        return f"{self.source}: key '{self.key(name)}'"

    def error(self, name: str, message: str) -> ValueError:
        return ValueError(f"{self.label(name)} {message}")

    def has(self, name: str) -> bool:
        return name in self.data

    def get(self, name: str, default: object = ..., kind: type | tuple[type, ...] | None = None) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is ...:
                raise self.error(name, "is missing")
            return default
        value = self.data[name]
        if kind is not None and (not isinstance(value, kind) or isinstance(value, bool) and bool not in _tuple(kind)):
            raise self.error(name, f"must be {_kind_name(kind)}, got {value!r}")
        return value

    def number(
        self, name: str, default: object = ..., *, minimum: float | None = None, positive: bool = False
    ) -> float:
        value = self.get(name, default, (int, float))
        low = 0 if positive else minimum
        return checks.check_number(self.label(name), value, low, low_open=positive)

    def choice(self, name: str, options: Sequence[str], default: object = ...) -> str:
        """The string at ``name``, one of ``options``."""
        return checks.check_choice(self.label(name), self.get(name, default, str), options)

    def vector(self, name: str, size: int, default: object = ...) -> tuple[float, ...]:
        value = self.get(name, default, (list, tuple))
        if len(value) != size or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise self.error(name, f"must be a list of {size} numbers, got {value!r}")
        return tuple(checks.check_number(self.label(f"{name}[{i}]"), v) for i, v in enumerate(value))

    def sub(self, name: str, required: bool = True) -> _Table | None:
        if not required and name not in self.data:
            self.used.add(name)
            return None
        return _Table(self.get(name), self.source, self.key(name))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(
                unknown[0], "is not a known key" + (f" (also unknown: {unknown[1:]})" if unknown[1:] else "")
            )


def _tuple(kind: type | tuple[type, ...]) -> tuple[type, ...]:
    return kind if isinstance(kind, tuple) else (kind,)


def _kind_name(kind: type | tuple[type, ...]) -> str:
    names = {
        int: "a number",
        float: "a number",
        str: "a string",
        bool: "true or false",
        list: "a list",
        dict: "a table",
    }
    return " or ".join(dict.fromkeys(names.get(k, k.__name__) for k in _tuple(kind)))


def _shape(table: _Table, has_hinge: bool) -> Shape:
    kind = table.choice("type", tuple(SHAPE_SIZES))
    sizes: dict[str, Any] = {}
    for size in SHAPE_SIZES[kind]:
        if size == "size":
            edges = table.vector("size", 3)
            if min(edges) <= 0:
                raise table.error("size", f"must hold 3 edge lengths > 0, got {list(edges)}")
            sizes["size"] = edges
        else:
            sizes[size] = table.number(size, positive=True)
    links = ("body", "lid") if has_hinge else ("body",)
    link = table.choice("link", links, "body")
    color = table.vector("color", 4, (0.8, 0.5, 0.2, 1.0))
    shape = Shape(
        kind, sizes, table.vector("position", 3, (0.0, 0.0, 0.0)), table.vector("rpy", 3, (0.0, 0.0, 0.0)), link, color
    )
    table.done()
    return shape


def _hinge(table: _Table) -> Hinge:
    axis = np.array(table.vector("axis", 3))
    norm = float(np.linalg.norm(axis))
    if norm < 1e-9:
        raise table.error("axis", f"must be a non-zero vector, got {axis.tolist()}")
    lower, upper = table.number("lower"), table.number("upper")
    if upper <= lower:
        raise table.error("upper", f"must exceed lower = {lower}, got {upper}")
    hinge = Hinge(
        position=table.vector("position", 3),
        axis=tuple(float(v) for v in axis / norm),
        lower=lower,
        upper=upper,
        damping=table.number("damping", minimum=0.0),
        mass=table.number("mass", positive=True),
        friction=table.number("friction", 0.0, minimum=0.0),
    )
    table.done()
    return hinge


def _success(table: _Table, task: str) -> Success:
    defaults = GRASP_SUCCESS if task == "grasp" else LID_SUCCESS
    required = () if task == "grasp" else LID_REQUIRED
    values = {key: table.number(key, positive=True) for key in required}
    values |= {key: table.number(key, default, positive=True) for key, default in defaults.items()}
    if task == "lid":
        checks.check_number(table.label("min_contact_fraction"), values["min_contact_fraction"], 0, 1, low_open=True)
    table.done()
    return Success(values)


def parse_object(data: dict, source: str) -> ObjectSpec:
    """An :class:`ObjectSpec` from a TOML document already read into ``data``."""
    top = _Table(data, source, "")
    name = top.get("name", kind=str)
    task = top.choice("task", TASKS)
    hinge_table = top.sub("hinge", required=False)
    hinge = _hinge(hinge_table) if hinge_table is not None else None
    if (task == "lid") != (hinge is not None):
        raise top.error("hinge", f"is required for task 'lid' and only for it (task {task!r})")
    raw_shapes = top.get("shapes", kind=list)
    if not raw_shapes:
        raise top.error("shapes", "must list at least one shape")
    shapes = tuple(_shape(_Table(s, source, f"shapes[{i}]"), hinge is not None) for i, s in enumerate(raw_shapes))
    if hinge is not None and not any(s.link == "lid" for s in shapes):
        raise top.error("shapes", 'must give the lid at least one shape (link = "lid")')
    placement = top.sub("placement")
    position, yaw = placement.vector("position", 3), placement.number("yaw", 0.0)
    placement.done()
    friction = top.sub("friction")
    lateral = friction.number("lateral", positive=True)
    spinning = friction.number("spinning", 0.0, minimum=0.0)
    rolling = friction.number("rolling", 0.0, minimum=0.0)
    friction.done()
    spec = ObjectSpec(
        name=name,
        source=source,
        task=task,
        frame=top.get("frame", kind=str),
        shapes=shapes,
        mass=top.number("mass", positive=True),
        lateral_friction=lateral,
        spinning_friction=spinning,
        rolling_friction=rolling,
        fixed_base=top.get("fixed_base", False, bool),
        position=position,
        yaw=yaw,
        success=_success(top.sub("success"), task),
        hinge=hinge,
        notes=top.get("notes", "", str),
        **_teachers(top.get("teacher", kind=dict) if top.has("teacher") else None, source),
    )
    top.done()
    return spec


def _teachers(table: dict | None, source: str) -> dict[str, Any]:
    """``teacher`` and ``teacher_variants`` of a ``[teacher]`` table whose sub-tables
    (``[teacher.wide]``) are variants: each replaces the keys it sets."""
    if table is None:
        return {}
    base = {k: v for k, v in table.items() if not isinstance(v, dict)}
    variants = {k: v for k, v in table.items() if isinstance(v, dict)}
    if "narrow" in variants:
        raise ValueError(f"{source}: [teacher.narrow] is the [teacher] table itself; name the variant otherwise")
    return {
        "teacher": parse_family(base, source),
        "teacher_variants": tuple(
            (name, parse_family({**base, **keys}, source, f"teacher.{name}")) for name, keys in variants.items()
        ),
    }


def load_object(name_or_path: str | os.PathLike) -> ObjectSpec:
    """A bundled object by name (``"chips_can"``) or any spec file by path (``--object-spec``)."""
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"name_or_path must be an object name or a path, got {type(name_or_path).__name__}")
    text = os.fspath(name_or_path)
    path = Path(text)
    if not (path.suffix == ".toml" or os.sep in text or path.exists()):
        path = objects_dir() / f"{text}.toml"
        if not path.exists():
            raise ValueError(
                f"name_or_path: no bundled object {text!r}; known: {object_names()} (or pass a .toml path)"
            )
    if not path.is_file():
        raise ValueError(f"name_or_path: no object file at {str(path)!r}")
    with open(path, "rb") as handle:
        try:
            data = tomllib.load(handle)
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{path}: not valid TOML: {error}") from error
    return parse_object(data, str(path))


# -- URDF -------------------------------------------------------------------------
def _volume(shape: Shape) -> float:
    s = shape.sizes
    if shape.kind == "box":
        return float(np.prod(s["size"]))
    if shape.kind == "sphere":
        return 4 / 3 * math.pi * s["radius"] ** 3
    cylinder = math.pi * s["radius"] ** 2 * s["length"]
    return cylinder + (4 / 3 * math.pi * s["radius"] ** 3 if shape.kind == "capsule" else 0.0)


def _rpy_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF's fixed-axis roll, pitch, yaw


def _local_inertia(shape: Shape, mass: float) -> np.ndarray:
    """Inertia ``(3, 3)`` of a solid primitive of uniform density about its centre, shape axes."""
    s = shape.sizes
    if shape.kind == "box":
        x, y, z = s["size"]
        return mass / 12 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    r = s["radius"]
    if shape.kind == "sphere":
        return 0.4 * mass * r * r * np.eye(3)
    h = s["length"]
    if shape.kind == "cylinder":
        side = mass * (3 * r * r + h * h) / 12
        return np.diag([side, side, mass * r * r / 2])
    # Capsule: the cylinder plus two hemispheres (centroid 3r/8 from their flat faces).
    m_cyl = mass * math.pi * r * r * h / _volume(shape)
    m_hemi = (mass - m_cyl) / 2
    cyl = np.diag([m_cyl * (3 * r * r + h * h) / 12] * 2 + [m_cyl * r * r / 2])
    d = h / 2 + 3 * r / 8
    hemi_side = m_hemi * (83 / 320) * r * r + m_hemi * d * d
    return cyl + 2 * np.diag([hemi_side, hemi_side, 0.4 * m_hemi * r * r])


def mass_properties(shapes: list[Shape], mass: float, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass ``(3,)`` and inertia ``(3, 3)`` about it of shapes of one uniform density,
    positions taken relative to ``origin (3,)``."""
    volumes = np.array([_volume(s) for s in shapes])
    masses = mass * volumes / volumes.sum()
    centres = np.array([s.position for s in shapes]) - origin
    com = (masses[:, None] * centres).sum(0) / mass
    inertia = np.zeros((3, 3))
    for shape, m, c in zip(shapes, masses, centres):
        R = _rpy_matrix(shape.rpy)
        d = c - com
        inertia += R @ _local_inertia(shape, m) @ R.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    return com, inertia


def _fmt(values: object) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.atleast_1d(np.asarray(values, dtype=np.float64)))


def _geometry(shape: Shape) -> str:
    s = shape.sizes
    if shape.kind == "box":
        return f'<box size="{_fmt(s["size"])}"/>'
    if shape.kind == "sphere":
        return f'<sphere radius="{s["radius"]:.9g}"/>'
    return f'<{shape.kind} radius="{s["radius"]:.9g}" length="{s["length"]:.9g}"/>'


def _link(name: str, shapes: list[Shape], mass: float, origin: np.ndarray) -> str:
    com, inertia = mass_properties(shapes, mass, origin)
    i = inertia
    parts = [
        f'  <link name="{name}">',
        "    <inertial>",
        f'      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>',
        f'      <mass value="{mass:.9g}"/>',
        f'      <inertia ixx="{i[0, 0]:.9g}" ixy="{i[0, 1]:.9g}" ixz="{i[0, 2]:.9g}" iyy="{i[1, 1]:.9g}" iyz="{i[1, 2]:.9g}" izz="{i[2, 2]:.9g}"/>',
        "    </inertial>",
    ]
    for k, shape in enumerate(shapes):
        origin_xml = f'<origin xyz="{_fmt(np.array(shape.position) - origin)}" rpy="{_fmt(shape.rpy)}"/>'
        geometry = _geometry(shape)
        parts += [
            f"    <visual>{origin_xml}<geometry>{geometry}</geometry>"
            f'<material name="{name}_{k}"><color rgba="{_fmt(shape.color)}"/></material></visual>',
            f"    <collision>{origin_xml}<geometry>{geometry}</geometry></collision>",
        ]
    parts.append("  </link>")
    return "\n".join(parts)


def urdf_text(spec: ObjectSpec) -> str:
    """The URDF of a spec: link ``body`` (its link frame is the object frame) and, with a hinge,
    link ``lid`` on revolute joint ``hinge`` (lid frame on the axis, parallel to the object frame)."""
    body = [s for s in spec.shapes if s.link == "body"]
    parts = [
        f'<?xml version="1.0"?>\n<!-- generated from {os.path.basename(spec.source)} -->\n<robot name="{spec.name}">'
    ]
    parts.append(_link("body", body, spec.mass, np.zeros(3)))
    if spec.hinge is not None:
        h = spec.hinge
        at = np.array(h.position)
        parts.append(_link("lid", [s for s in spec.shapes if s.link == "lid"], h.mass, at))
        parts.append(
            '  <joint name="hinge" type="revolute">\n'
            f'    <parent link="body"/><child link="lid"/>\n'
            f'    <origin xyz="{_fmt(at)}" rpy="0 0 0"/><axis xyz="{_fmt(h.axis)}"/>\n'
            f'    <limit lower="{h.lower:.9g}" upper="{h.upper:.9g}" effort="100" velocity="10"/>\n'
            f'    <dynamics damping="{h.damping:.9g}"/>\n'
            "  </joint>"
        )
    parts.append("</robot>\n")
    return "\n".join(parts)


_URDF_DIR: Path | None = None


def urdf_path(spec: ObjectSpec) -> str:
    """A file holding :func:`urdf_text` (written once per content into a per-process temp folder)."""
    global _URDF_DIR
    if _URDF_DIR is None:
        _URDF_DIR = Path(tempfile.mkdtemp(prefix="torchgeom-urdf-"))
        atexit.register(shutil.rmtree, _URDF_DIR, True)
    text = urdf_text(spec)
    path = _URDF_DIR / f"{spec.name}-{hashlib.sha1(text.encode()).hexdigest()[:12]}.urdf"
    if not path.exists():
        path.write_text(text, encoding="utf-8")
    return str(path)
