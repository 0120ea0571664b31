"""Skill files and device moves: a versioned file format, below :class:`~torchgeom.skill.Skill`.

A skill file is ``torch.save`` of one plain dictionary, readable with
``torch.load(path, weights_only=True)`` (no pickled classes, so loading a file cannot run code)::

    {"format": "torchgeom.skill", "schema_version": 2, "package_version": "0.1.0",
     "kind": "Skill" | "MultiModeSkill",   # what the state holds
     "state": {attribute: value, ...},      # everything the skill holds, encoded below
     "metadata": {...}}                     # the caller's own (e.g. the recordings it came from)

A ``"Skill"`` state is the attributes of one :class:`~torchgeom.skill.Skill`; a
``"MultiModeSkill"`` state holds one such state per mode under ``"modes"`` beside the
pipeline's own fields (:class:`torchgeom.imitation.MultiModeSkill`). Files of schema version 1
hold a ``"Skill"`` and still load.

Encoding of the state: tensors, numbers, strings, ``None`` and lists stay as they are; every
other value becomes a dictionary ``{"__type__": NAME, ...}``: ``tuple`` and ``dict``
(``items``), the dataclasses ``References`` and ``PhaseModel`` (``fields``),
``ManifoldGaussian`` (``manifold``, ``mean``, ``cov``), the manifolds ``Euclidean``, ``Sphere``,
``UnitQuaternion``, ``Product`` and the coordinate systems (their constructor's numbers, as
Python floats). A value of any other type is refused at save time, naming the attribute.
Tensors are stored exactly, so a loaded skill computes the same references, selection,
residuals and plans as the one saved, bit for bit.

:func:`move` applies ``Tensor.to(device, dtype)`` to every floating tensor of an encoding
(integer tensors change device only). Coordinate systems and manifolds hold float64 constants
that they convert to their inputs' dtype and device when used, so they are not moved.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from torchgeom import coordinates
from torchgeom.gaussian import ManifoldGaussian
from torchgeom.manifolds import Euclidean, Manifold, Product, Sphere, UnitQuaternion
from torchgeom.phases import PhaseModel
from torchgeom.references import References
from torchgeom.version import __version__

__all__ = [
    "FORMAT",
    "SCHEMA_VERSION",
    "KINDS",
    "write_file",
    "read_file",
    "read_as",
    "check_skill_state",
    "move",
    "encode",
    "decode",
]

FORMAT = "torchgeom.skill"
#: Incremented whenever a file of the previous version would load into a different skill
#: (2: the ``kind`` field and multi-mode skills; version 1 files hold a ``"Skill"``).
SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
#: What a file's state can hold.
KINDS = ("Skill", "MultiModeSkill")

_DATACLASSES: dict[str, type] = {"References": References, "PhaseModel": PhaseModel}
_SYSTEMS: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        coordinates.Cartesian3D,
        coordinates.Cylindrical,
        coordinates.Spherical,
        coordinates.Cartesian2D,
        coordinates.Polar,
    )
}


def _package_version() -> str:
    return __version__


# -- encoding --------------------------------------------------------------------------------
def _system_params(system: coordinates.CoordinateSystem) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if hasattr(system, "min_radius"):
        params["min_radius"] = float(system.min_radius)
    if isinstance(system, coordinates.Spherical):
        params["origin"] = system.origin.tolist()
    return params


def _manifold(manifold: Manifold, where: str) -> dict[str, Any]:
    if isinstance(manifold, Product):
        return {"__type__": "Product", "factors": [_manifold(f, where) for f in manifold.factors]}
    if isinstance(manifold, UnitQuaternion):
        return {"__type__": "UnitQuaternion"}
    if isinstance(manifold, Sphere):
        return {"__type__": "Sphere", "d": manifold.dim, "origin": manifold.origin().tolist()}
    if isinstance(manifold, Euclidean):
        return {"__type__": "Euclidean", "d": manifold.dim}
    raise TypeError(f"{where}: cannot save a manifold of type {type(manifold).__name__}")


def encode(value: Any, where: str = "state") -> Any:
    """``value`` as plain tensors, numbers, strings, lists and dicts (see the module docstring);
    ``where`` names the value in errors."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Tensor):
        return value.detach()
    if isinstance(value, list):
        return [encode(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, tuple):
        return {"__type__": "tuple", "items": [encode(v, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"{where}: only dicts with string keys can be saved")
        return {"__type__": "dict", "items": {k: encode(v, f"{where}.{k}") for k, v in value.items()}}
    if isinstance(value, ManifoldGaussian):
        return {
            "__type__": "ManifoldGaussian",
            "manifold": _manifold(value.manifold, where),
            "mean": value.mean.detach(),
            "cov": value.cov.detach(),
        }
    if isinstance(value, Manifold):
        return _manifold(value, where)
    name = type(value).__name__
    if _SYSTEMS.get(name) is type(value):
        return {"__type__": name, "params": _system_params(value)}
    if _DATACLASSES.get(name) is type(value):
        fields = {f.name: encode(getattr(value, f.name), f"{where}.{f.name}") for f in dataclasses.fields(value)}
        return {"__type__": name, "fields": fields}
    raise TypeError(f"{where}: cannot save a value of type {name} (not among the skill file's types)")


# -- decoding --------------------------------------------------------------------------------
def _decode_manifold(data: dict, where: str) -> Manifold:
    kind = data.get("__type__")
    if kind == "Product":
        return Product([_decode_manifold(f, f"{where}.factors[{i}]") for i, f in enumerate(data["factors"])])
    if kind == "UnitQuaternion":
        return UnitQuaternion()
    if kind == "Sphere":
        return Sphere(int(data["d"]), origin=torch.tensor(data["origin"], dtype=torch.float64))
    if kind == "Euclidean":
        return Euclidean(int(data["d"]))
    raise ValueError(f"{where}: unknown manifold type {kind!r}")


def decode(data: Any, where: str = "state") -> Any:
    """The inverse of :func:`encode`; ``ValueError`` naming ``where`` on a malformed entry."""
    if data is None or isinstance(data, (bool, int, float, str, Tensor)):
        return data
    if isinstance(data, list):
        return [decode(v, f"{where}[{i}]") for i, v in enumerate(data)]
    if not isinstance(data, dict) or "__type__" not in data:
        raise ValueError(f"{where}: expected an encoded value, got {type(data).__name__}")
    kind = data["__type__"]
    try:
        if kind == "tuple":
            return tuple(decode(v, f"{where}[{i}]") for i, v in enumerate(data["items"]))
        if kind == "dict":
            return {k: decode(v, f"{where}.{k}") for k, v in data["items"].items()}
        if kind == "ManifoldGaussian":
            gaussian = ManifoldGaussian(
                _decode_manifold(data["manifold"], f"{where}.manifold"), data["mean"], data["cov"]
            )
            # The constructor validates and re-projects the mean onto the manifold: keep the saved bits.
            gaussian.mean, gaussian.cov = data["mean"], data["cov"]
            return gaussian
        if kind in ("Product", "UnitQuaternion", "Sphere", "Euclidean"):
            return _decode_manifold(data, where)
        if kind in _SYSTEMS:
            params = dict(data["params"])
            if "origin" in params:
                params["origin"] = torch.tensor(params["origin"], dtype=torch.float64)
            return _SYSTEMS[kind](**params)
        if kind in _DATACLASSES:
            return _DATACLASSES[kind](**{k: decode(v, f"{where}.{k}") for k, v in data["fields"].items()})
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{where}: malformed {kind} entry ({err})") from None
    raise ValueError(f"{where}: unknown type {kind!r}")


def _is_tensor(value: Any, dims: int) -> bool:
    return isinstance(value, Tensor) and value.is_floating_point() and value.dim() == dims


def _is_symmetry(value: Any) -> bool:
    if not (_is_tensor(value, 2) and tuple(value.shape) == (3, 3)):
        return False
    eye = torch.eye(3, dtype=value.dtype)
    return (
        bool((value.T @ value - eye).abs().max() < 1e-6)
        and bool((value @ value - eye).abs().max() < 1e-6)
        and float(torch.linalg.det(value)) > 0
    )


def _is_list_of(value: Any, kind: type, n: int | None = None) -> bool:
    return (
        isinstance(value, list) and bool(value) and all(isinstance(v, kind) for v in value) and n in (None, len(value))
    )


def check_skill_state(state: dict[str, Any]) -> None:
    """Every attribute a :class:`~torchgeom.skill.Skill` reads is there, of its type, and of sizes consistent with
    the others (``N`` systems, ``K`` phases, ``T`` steps); ``ValueError`` naming the first that is not."""
    systems, h = state.get("systems"), state.get("h")
    N = len(systems) if isinstance(systems, list) else None
    T = h.shape[-1] if isinstance(h, Tensor) else None
    expected: dict[str, tuple[str, Callable[[Any], bool]]] = {
        "systems": ("a non-empty list of coordinate systems", lambda v: _is_list_of(v, coordinates.CoordinateSystem)),
        "h": ("a floating tensor (K, T)", lambda v: _is_tensor(v, 2)),
        "phases": (
            "a PhaseModel with K components",
            lambda v: isinstance(v, PhaseModel) and v.priors.shape == h.shape[:1],
        ),
        "gaussians": (f"a list of {N} ManifoldGaussian", lambda v: _is_list_of(v, ManifoldGaussian, N)),
        "terminal": (
            f"None or a list of {N} ManifoldGaussian",
            lambda v: v is None or _is_list_of(v, ManifoldGaussian, N),
        ),
        "terminal_cov": ("'phase' or 'final'", lambda v: v in ("phase", "final")),
        "references": (
            f"a list of {N} References of {T} steps",
            lambda v: _is_list_of(v, References, N) and all(_is_tensor(r.means, 2) and len(r.means) == T for r in v),
        ),
        "regularisation": (
            f"a list of {N} floating tensors (C, dim, dim)",
            lambda v: _is_list_of(v, Tensor, N) and all(_is_tensor(r, 3) for r in v),
        ),
        "_volumes": (f"a floating tensor ({N}, C)", lambda v: _is_tensor(v, 2) and len(v) == N),
        "scores": (f"a floating tensor ({N}, {T})", lambda v: _is_tensor(v, 2) and tuple(v.shape) == (N, T)),
        "criterion": ("'logdet' or 'likelihood'", lambda v: v in ("logdet", "likelihood")),
        "tie_margin": ("a number >= 0", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0),
        "scale": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
        "demonstrations": (
            f"a tuple (positions (M, {T}, p), orientations)",
            lambda v: isinstance(v, tuple) and len(v) == 2 and _is_tensor(v[0], 3) and v[0].shape[1] == T,
        ),
        "joint_states": (
            f"None or a floating tensor (M, {T}, D)",
            lambda v: v is None or (_is_tensor(v, 3) and v.shape[1] == T),
        ),
        "anchors": (
            f"a list of pairs (step, n) of ints, 0 <= step < {T}",
            lambda v: (
                isinstance(v, list)
                and all(
                    isinstance(a, (tuple, list)) and len(a) == 2 and all(type(x) is int for x in a) and 0 <= a[0] < T
                    for a in v
                )
            ),
        ),
        "anchor_gaussians": (
            f"None or a list of {N} ManifoldGaussian",
            lambda v: v is None or _is_list_of(v, ManifoldGaussian, N),
        ),
        "turned": (
            f"None or a boolean tensor ({N}, M), M the demonstrations",
            lambda v: (
                v is None
                or (
                    isinstance(v, Tensor)
                    and v.dtype == torch.bool
                    and v.dim() == 2
                    and len(v) == N
                    and v.shape[1] == len(state["demonstrations"][0])
                )
            ),
        ),
        "symmetry": (
            "a rotation (3, 3) with S @ S = I where turned is given, else None",
            lambda v: (v is None) == (state["turned"] is None) and (v is None or _is_symmetry(v)),
        ),
    }
    for name, (description, ok) in expected.items():
        if name not in state:
            raise ValueError(f"field 'state.{name}' is missing (expected {description})")
        value = state[name]
        try:
            good = bool(ok(value))
        except (AttributeError, TypeError, ValueError, IndexError):  # a neighbour it is compared with is mangled too
            good = False
        if not good:
            shown = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
            shown = repr(value) if isinstance(value, (str, int, float)) else shown
            raise ValueError(f"state.{name}: expected {description}, got {shown}")


def complete_skill_state(state: dict[str, Any]) -> dict[str, Any]:
    """A decoded Skill state with the fields files of earlier versions lack filled in, checked
    (:func:`check_skill_state`)."""
    # Files written before anchors existed hold skills without them.
    state.setdefault("anchors", [])
    state.setdefault("anchor_gaussians", None)
    state.setdefault("turned", None)  # and before the symmetry
    state.setdefault("symmetry", None)
    check_skill_state(state)
    return state


def _check_finite(data: Any, where: str) -> None:
    """Every floating tensor of an encoded tree is free of NaN (inf may be legitimate)."""
    if isinstance(data, Tensor):
        if data.is_floating_point() and bool(torch.isnan(data).any()):
            raise ValueError(f"{where}: holds NaN")
    elif isinstance(data, list):
        for i, v in enumerate(data):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(data, dict):
        for k, v in data.items():
            _check_finite(v, where if k in ("items", "fields") else f"{where}.{k}")


# -- files -----------------------------------------------------------------------------------
def write_file(
    path: str | os.PathLike, kind: str, state: dict[str, Any], metadata: dict[str, Any] | None = None
) -> Path:
    """Write an encoded ``state`` of ``kind`` (one of :data:`KINDS`) and the caller's
    ``metadata`` (plain tensors, numbers, strings, lists and string-keyed dicts) to ``path``."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if metadata is not None and not isinstance(metadata, dict):
        raise TypeError(f"metadata must be a dict or None, got {type(metadata).__name__}")
    payload = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "package_version": _package_version(),
        "kind": kind,
        "state": state,
        "metadata": encode(metadata or {}, "metadata"),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    return path


def read_as(
    path: str | os.PathLike,
    kind: str,
    from_state: Callable[[dict[str, Any]], Any],
    refusal: str,
    map_location: str | torch.device | None = None,
) -> tuple[Any, dict[str, Any]]:
    """``(from_state(state), metadata)`` of the skill file ``path``, which must hold a ``kind``
    (else ``ValueError`` with ``refusal``); every error names the file."""
    found, state, metadata = read_file(path, map_location)
    if found != kind:
        raise ValueError(f"{path}: {refusal}")
    try:
        return from_state(state), metadata
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def read_file(
    path: str | os.PathLike, map_location: str | torch.device | None = None
) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """``(kind, state, metadata)`` of the skill file ``path``: the state decoded, not checked.

    Raises:
        ValueError: naming the file (and the field) when it is not a readable skill file, is of
            another schema version, or holds NaN.
    """
    path = Path(path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such skill file") from None
    except (OSError, RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as err:
        raise ValueError(
            f"{path}: not a readable torchgeom skill file ({type(err).__name__}: {str(err).splitlines()[0]})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a torchgeom skill file (its 'format' field is not {FORMAT!r})")
    version = payload.get("schema_version")
    if version not in READABLE_VERSIONS:
        raise ValueError(
            f"{path}: schema_version is {version!r} (written by torchgeom {payload.get('package_version', '?')}); "
            f"this torchgeom ({_package_version()}) reads schema versions {list(READABLE_VERSIONS)}: refit the skill "
            "from its demonstrations, or load it with the torchgeom version that wrote it"
        )
    kind = payload.get("kind", "Skill")
    if kind not in KINDS:
        raise ValueError(f"{path}: field 'kind' is {kind!r}; expected one of {KINDS}")
    state = payload.get("state")
    if not isinstance(state, dict) or not state:
        raise ValueError(f"{path}: field 'state' must be a non-empty dict of the skill's attributes")
    try:
        _check_finite(state, "state")
        decoded = {name: decode(value, f"state.{name}") for name, value in state.items()}
        metadata = decode(payload.get("metadata", {"__type__": "dict", "items": {}}), "metadata")
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    return kind, decoded, metadata


# -- device and dtype ------------------------------------------------------------------------
def _map_tensors(data: Any, fn: Callable[[Tensor], Tensor]) -> Any:
    if isinstance(data, Tensor):
        return fn(data)
    if isinstance(data, list):
        return [_map_tensors(v, fn) for v in data]
    if isinstance(data, dict):
        return {k: _map_tensors(v, fn) for k, v in data.items()}
    return data


def move(encoded: Any, device: str | torch.device | None = None, dtype: torch.dtype | None = None) -> Any:
    """An encoding (:func:`encode`) with every tensor moved to ``device`` and floating ones
    to ``dtype``."""
    if dtype is not None and (not isinstance(dtype, torch.dtype) or not dtype.is_floating_point):
        raise TypeError(f"dtype must be a floating torch.dtype or None, got {dtype!r}")
    device = None if device is None else torch.device(device)

    def to(t: Tensor) -> Tensor:
        return t.to(device=device, dtype=dtype) if t.is_floating_point() else t.to(device=device)

    return _map_tensors(encoded, to)
