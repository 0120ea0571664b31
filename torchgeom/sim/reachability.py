"""Where the scripted teacher can grasp an object: a scan over its grasp family's parameters.

A teacher's spread (the azimuths, tilts, twists its demonstrations cover) must come from what
the Panda can do, never from what a method scores. :func:`scan` answers it per grid point of
chosen family parameters: the teacher's noise-free demonstration of that one grasp (from the
home pose, the hand turned the other way where the wrist stops it, as the teacher does) is
planned by inverse kinematics and, unless ``execute=False``, executed in the simulator, where
the grasp must hold through the lift. A point is reachable when both succeed.

Parameters are named as in the object file's ``[teacher]`` table; a range (``tilt``) or a set
of bands (``azimuth_bands``) is pinned to the scanned value, and ``offset.1`` names the second
range of ``offset`` (a face grasp's shift across the closing axis).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchgeom.robots import Panda
from torchgeom.sim.families import Family
from torchgeom.sim.objects import ObjectSpec
from torchgeom.sim.teacher import demonstrate

__all__ = ["Reachability", "scan", "pinned_family", "widest_arc"]


@dataclass
class Reachability:
    """A scan's outcome: ``axes`` (name -> the values scanned, in order) and ``reasons``, an
    object array of shape ``(len(values) for each axis)`` holding per grid point ``"success"``,
    ``"ik"`` (no path) or the simulator's failure reason."""

    object_name: str
    axes: dict[str, list[float]]
    reasons: np.ndarray

    @property
    def reachable(self) -> np.ndarray:
        """Boolean grid of the points whose demonstration succeeded."""
        return self.reasons == "success"

    def to_json(self) -> dict[str, Any]:
        return {"object": self.object_name, "axes": self.axes, "reasons": self.reasons.tolist()}


def _pin(value: Any, current: Any, name: str) -> Any:
    """``value`` in the form of the family field ``current`` holds: a band, a range or a number."""
    if isinstance(current, tuple) and current and isinstance(current[0], tuple):
        return ((value, value),)
    if isinstance(current, tuple) and len(current) == 2:
        return (value, value)
    if isinstance(current, (int, float)) and not isinstance(current, bool):
        return value
    raise ValueError(f"cannot scan the family parameter {name!r}: it holds {current!r}, not a number, range or band")


def pinned_family(family: Family, values: Mapping[str, float]) -> Family:
    """``family`` without its human-like noise and with each parameter of ``values`` pinned
    (``"offset.1"``: the second range of ``offset``)."""
    changes: dict[str, Any] = {"position_noise": 0.0, "angle_noise": 0.0, "start_noise": 0.0}
    for name, value in values.items():
        field, _, index = name.partition(".")
        if field not in {f.name for f in dataclasses.fields(family)}:
            raise ValueError(f"the {family.name!r} family has no parameter {field!r} (scanned as {name!r})")
        current = changes.get(field, getattr(family, field))
        if index:
            k = int(index)
            if not isinstance(current, tuple) or not 0 <= k < len(current):
                raise ValueError(f"{name!r}: {field!r} holds {current!r}, which has no element {k}")
            changes[field] = current[:k] + (_pin(float(value), current[k], name),) + current[k + 1 :]
        else:
            changes[field] = _pin(float(value), current, name)
    return dataclasses.replace(family, **changes)


def scan(
    spec: ObjectSpec,
    axes: Mapping[str, Sequence[float]],
    *,
    execute: bool = True,
    seed: int = 0,
    progress: bool = False,
) -> Reachability:
    """The teacher's reachability on the grid of ``axes`` (parameter name -> values; degrees
    and metres as in the object file).

    Args:
        spec: an object with a ``[teacher]`` family.
        axes: one to three parameters of the family and the values to scan.
        execute: also run each planned demonstration in the simulator (the lift included).
        seed: seeds the demonstrations' timing; their start is the home pose (no start noise).
        progress: a progress bar over the grid points.
    """
    if not isinstance(spec.teacher, Family):
        raise ValueError(f"{spec.source}: the object has no [teacher] table to scan")
    if not axes or not all(len(v) for v in axes.values()):
        raise ValueError(f"axes must name at least one parameter with at least one value, got {dict(axes)!r}")
    names = list(axes)
    values = {n: [float(v) for v in axes[n]] for n in names}
    robot = Panda()
    reasons = np.empty([len(values[n]) for n in names], dtype=object)
    grid = list(itertools.product(*(range(len(values[n])) for n in names)))
    if progress:
        from tqdm import tqdm

        grid = tqdm(grid, desc=f"reachability {spec.name}", unit="grasp")
    for index in grid:
        point = {n: values[n][i] for n, i in zip(names, index)}
        family = pinned_family(spec.teacher, point)
        pinned = dataclasses.replace(spec, teacher=family)
        rng = np.random.default_rng([seed, *index])
        _, success, reason = demonstrate(pinned, family.sample(1, rng)[0], rng, robot, validate=execute)
        reasons[index] = "success" if success else reason
    return Reachability(spec.name, values, reasons)


def widest_arc(azimuths: Sequence[float], reachable: Sequence[bool], period: float = 360.0) -> tuple[float, float]:
    """The widest run of reachable azimuths ``(start, end)`` (degrees, ``end`` may exceed
    ``period`` when the run wraps), on an evenly spaced scan covering the whole circle."""
    az = np.asarray(azimuths, dtype=np.float64)
    ok = np.asarray(reachable, dtype=bool)
    if az.ndim != 1 or az.shape != ok.shape or az.size < 2:
        raise ValueError(f"azimuths and reachable must be 1-D of one length >= 2, got {az.shape} and {ok.shape}")
    if ok.all():
        return float(az[0]), float(az[0] + period)
    if not ok.any():
        raise ValueError("no azimuth of the scan is reachable")
    n = az.size
    start = int(np.argmin(ok))  # a blocked point: runs begin after it
    best, run_start, best_run = 0, None, (0, 0)
    for k in range(1, n + 1):
        i = (start + k) % n
        if ok[i]:
            run_start = k if run_start is None else run_start
            if k - run_start + 1 > best:
                best, best_run = k - run_start + 1, (run_start, k)
        else:
            run_start = None
    first, last = ((start + best_run[0]) % n, (start + best_run[1]) % n)
    end = az[last] if last >= first else az[last] + period
    return float(az[first]), float(end)
