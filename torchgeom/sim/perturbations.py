"""What perturbs a trial: the object placed off its pose at the start, or, once during the
approach, the object moved or the hand pushed.

- :class:`Perturbation`: the object's start pose offset (the plan is then made for where the
  object is not); :func:`~torchgeom.sim.run_trial`'s ``perturbation``.
- :class:`ObjectMove`, :class:`Push`: :func:`~torchgeom.sim.run_trial`'s ``disturbance``. From the
  trial's seed each draws one plan step uniform among the whole steps in ``window`` (default
  :data:`WINDOW`: 20 % to 80 %) of the close step, and what happens at its start: the object
  teleported (:meth:`~torchgeom.sim.Scene.move_object`, velocity zeroed) by an offset of
  :class:`Perturbation`'s distribution, or a horizontal force of a stated magnitude in a uniform
  direction on the hand for ``duration`` (default :data:`PUSH_TIME`) seconds, at the hand link's
  origin in the world frame, applied before every physics step it lasts. The draw comes from a
  generator of its own (the seed and :data:`STREAM`), apart from the start placement's, and the
  step is drawn first: one seed gives every kind and magnitude the same time, and sizes of one
  kind the same direction, scaled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchgeom import checks
from torchgeom.sim.scene import Scene

__all__ = ["Perturbation", "ObjectMove", "Push", "Moved", "Pushed", "WINDOW", "PUSH_TIME", "STREAM"]

#: The part of the approach a disturbance happens in: a fraction of the close step.
WINDOW = (0.2, 0.8)
#: Seconds a push lasts.
PUSH_TIME = 0.2
#: The second key of a disturbance's generator, ``default_rng([seed, STREAM])``.
STREAM = 21


@dataclass(frozen=True)
class Perturbation:
    """Object pose perturbation: a horizontal offset uniform in the disc of radius ``position``
    (m), a yaw offset uniform in ``[-yaw, yaw]`` (rad). Off unless passed to a trial; the Panda
    experiments' ``--object-noise`` draws the same distribution."""

    position: float = 0.02
    yaw: float = math.radians(15)

    def __post_init__(self) -> None:
        checks.check_nonnegative("Perturbation.position", self.position)
        checks.check_nonnegative("Perturbation.yaw", self.yaw)

    def draw(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """``(offset (3,), yaw offset)`` from ``rng`` (three uniform draws)."""
        radius, angle = self.position * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        return radius * np.array([math.cos(angle), math.sin(angle), 0.0]), float(rng.uniform(-self.yaw, self.yaw))

    def perturb(self, position: Sequence[float], yaw: float, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """The object pose ``(position (3,), yaw)`` moved by offsets :meth:`draw` from ``rng``."""
        offset, turn = self.draw(rng)
        return np.asarray(position, dtype=np.float64) + offset, float(yaw) + turn

    def sample(self, seed: int) -> tuple[np.ndarray, float]:
        """:meth:`draw` from a generator seeded by ``seed`` (an int >= 0)."""
        return self.draw(np.random.default_rng(checks.check_int("seed", seed, 0)))


def _check_window(name: str, window: tuple[float, float]) -> None:
    """``ValueError`` unless ``window`` is ``(low, high)`` with ``0 <= low <= high <= 1``."""
    if len(window) != 2:
        raise ValueError(f"{name} must be (low, high), fractions of the close step, got {window!r}")
    low = checks.check_number(f"{name}[0]", window[0], 0.0, 1.0)
    checks.check_number(f"{name}[1]", window[1], low, 1.0)


def _draw_step(rng: np.random.Generator, close_step: int, window: tuple[float, float]) -> int:
    """A plan step uniform among the whole steps in ``[low, high] x close_step`` (the nearest one
    where the interval holds none)."""
    close_step = checks.check_int("close_step", close_step, 0)
    low, high = math.ceil(window[0] * close_step), math.floor(window[1] * close_step)
    return int(rng.integers(low, high + 1)) if low <= high else round(window[0] * close_step)


def _generator(seed: int) -> np.random.Generator:
    return np.random.default_rng([checks.check_int("seed", seed, 0), STREAM])


@dataclass(frozen=True)
class Moved:
    """A drawn :class:`ObjectMove`: at the start of plan ``step`` (physics step ``begin`` of the
    plan) the object is moved by ``offset (3,)`` (m, horizontal) and turned by ``turn`` (rad)
    about the vertical through its frame's origin."""

    step: int
    begin: int
    offset: np.ndarray
    turn: float

    def act(self, scene: Scene, stepped: int) -> bool:
        """Before the plan's physics step ``stepped`` (0: its first); True where it moved the object
        (the trial then measures knocks from the new pose, not from where the object stood)."""
        if stepped != self.begin:
            return False
        scene.move_object(self.offset, self.turn)
        return True

    def describe(self) -> dict:
        """JSON-able: the kind, the step, the distance (m), the offset and the turn (deg)."""
        return {
            "kind": "object",
            "step": self.step,
            "distance_m": float(np.linalg.norm(self.offset)),
            "offset_m": [float(x) for x in self.offset],
            "turn_deg": math.degrees(self.turn),
        }


@dataclass(frozen=True)
class Pushed:
    """A drawn :class:`Push`: ``force (3,)`` (N, world frame) on the hand from the start of plan
    ``step`` (physics step ``begin`` of the plan) for ``length`` physics steps."""

    step: int
    begin: int
    length: int
    force: np.ndarray

    def act(self, scene: Scene, stepped: int) -> bool:
        """Before the plan's physics step ``stepped`` (0: its first); False: the object is not moved."""
        if self.begin <= stepped < self.begin + self.length:
            scene.push_hand(self.force)
        return False

    def describe(self) -> dict:
        """JSON-able: the kind, the step, the force's magnitude (N), its vector and the physics steps."""
        return {
            "kind": "push",
            "step": self.step,
            "force_n": float(np.linalg.norm(self.force)),
            "force": [float(x) for x in self.force],
            "physics_steps": self.length,
        }


def _begin(step: int, substeps: Sequence[int]) -> int:
    """The physics step (counted from the plan's start) at which plan step ``step`` starts."""
    if not 0 <= step < len(substeps):
        raise ValueError(f"the drawn step {step} is not a step of the plan's {len(substeps)}")
    return int(sum(substeps[:step]))


@dataclass(frozen=True)
class ObjectMove:
    """The object teleported once during the approach: offset uniform in the disc of radius
    ``position`` (m), turned uniformly within ``[-yaw, yaw]`` (rad), at a plan step uniform in
    ``window`` (fractions of the close step)."""

    position: float
    yaw: float
    window: tuple[float, float] = WINDOW

    def __post_init__(self) -> None:
        Perturbation(self.position, self.yaw)  # checks the ranges
        _check_window("ObjectMove.window", self.window)

    def draw(self, seed: int, close_step: int, substeps: Sequence[int], step_time: float) -> Moved:
        """The move of the trial of ``seed`` (an int >= 0) whose gripper closes after plan step
        ``close_step``; ``substeps``: the physics steps of each plan step (of ``step_time`` s,
        unused here: :class:`Push`'s signature)."""
        rng = _generator(seed)
        step = _draw_step(rng, close_step, self.window)
        offset, turn = Perturbation(self.position, self.yaw).draw(rng)
        return Moved(step, _begin(step, substeps), offset, turn)


@dataclass(frozen=True)
class Push:
    """A horizontal push on the hand of ``force`` newtons, in a uniform direction, for
    ``duration`` seconds from a plan step uniform in ``window`` (fractions of the close step)."""

    force: float
    duration: float = PUSH_TIME
    window: tuple[float, float] = WINDOW

    def __post_init__(self) -> None:
        checks.check_nonnegative("Push.force", self.force)
        checks.check_positive("Push.duration", self.duration)
        _check_window("Push.window", self.window)

    def draw(self, seed: int, close_step: int, substeps: Sequence[int], step_time: float) -> Pushed:
        """The push of the trial of ``seed`` (an int >= 0) whose gripper closes after plan step
        ``close_step``; ``substeps``: the physics steps of each plan step, of ``step_time`` s."""
        rng = _generator(seed)
        step = _draw_step(rng, close_step, self.window)
        angle = rng.uniform(0.0, 2.0 * math.pi)
        force = self.force * np.array([math.cos(angle), math.sin(angle), 0.0])
        length = max(1, round(self.duration / checks.check_positive("step_time", step_time)))
        return Pushed(step, _begin(step, substeps), length, force)
