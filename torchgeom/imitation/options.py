"""The pipeline's settings as frozen dataclasses: how a skill is fitted, how it is planned, how
trials are drawn.

One set of defaults serves the library, the command line and the experiments; each dataclass
is JSON-able (:meth:`to_json` / :meth:`from_json`), so a run records exactly what it used and
the trial log's fingerprint is made from it. The defaults are those of Table I (see
docs/method.md): blended references, the physical covariance floor, four phases, grasp modes,
the gripper's half-turn symmetry, R = 0.1 I, references tracked from step 20, 100 Gauss-Newton
iterations, warm starts from the demonstrations' joint motions.

Words, each with one meaning: a *start* is a joint state a plan begins from; a *warm start*
is an initial guess of the solver's commands; the references are *tracked from* a step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, TypeVar

from torchgeom import checks, coordinates
from torchgeom.skill import DEFAULT_FLOOR, FUSION_FADE, FUSION_POOL, FUSION_POOLS

__all__ = [
    "CloseAnchor",
    "SkillOptions",
    "SolverOptions",
    "TrialOptions",
    "SYSTEMS",
    "STRATEGIES",
    "LID_SKILL",
    "check_strategy",
    "object_defaults",
    "paper_protocol",
]

#: The coordinate systems :class:`SkillOptions` ``systems`` can name.
SYSTEMS = {
    "cartesian": coordinates.Cartesian3D,
    "cylindrical": coordinates.Cylindrical,
    "spherical": coordinates.Spherical,
}
#: The planning strategies of :meth:`torchgeom.skill.Skill.residual`, ``system:<i>`` aside.
STRATEGIES = ("selected", "fusion")

_T = TypeVar("_T")


def check_strategy(strategy: object, n_systems: int | None = None) -> str:
    """``strategy`` checked: ``"selected"``, ``"fusion"`` or ``"system:<i>"`` (``i`` below
    ``n_systems`` where given); ``ValueError`` naming the argument otherwise."""
    if strategy in STRATEGIES:
        return str(strategy)
    if isinstance(strategy, str) and strategy.startswith("system:"):
        index = strategy.removeprefix("system:")
        if index.isdigit() and (n_systems is None or int(index) < n_systems):
            return strategy
    bound = "" if n_systems is None else f" with i < {n_systems}"
    raise ValueError(f"strategy must be 'selected', 'fusion' or 'system:<i>'{bound}, got {strategy!r}")


def _int_at_least(name: str, value: object, low: int) -> None:
    if not checks.is_int(value) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")


class _Json:
    """``to_json`` / ``from_json`` for a frozen dataclass of numbers, strings, tuples, None and
    nested option dataclasses."""

    def to_json(self) -> dict[str, Any]:
        """The options as a JSON-able dict (tuples as lists)."""
        return json_value(self)

    @classmethod
    def from_json(cls: type[_T], data: dict[str, Any]) -> _T:
        """The options ``to_json`` wrote; ``ValueError`` naming an unknown or malformed field."""
        if not isinstance(data, dict):
            raise ValueError(f"{cls.__name__}: expected a dict of options, got {type(data).__name__}")
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown option(s) {unknown}; known {sorted(names)}")
        values = {}
        for name, value in data.items():
            nested = _NESTED.get((cls.__name__, name))
            if nested is not None and value is not None:
                value = nested.from_json(value)
            elif isinstance(value, list):
                value = tuple(value)
            values[name] = value
        return cls(**values)


def json_value(x: Any) -> Any:
    """Options (and what they hold) as plain JSON values."""
    if dataclasses.is_dataclass(x):
        return {f.name: json_value(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, (tuple, list)):
        return [json_value(v) for v in x]
    return x


@dataclass(frozen=True)
class CloseAnchor(_Json):
    """A dwell reference at the gripper's closing: the ``steps`` steps up to the close step hold
    the demonstrations' state at closing (:meth:`torchgeom.skill.Skill.fit`'s ``anchors``), with
    the closing states' own covariance (``cov="key"``) or the phase's (``"phase"``)."""

    steps: int = 10
    cov: str = "key"

    def __post_init__(self) -> None:
        _int_at_least("CloseAnchor.steps", self.steps, 1)
        if self.cov not in ("key", "phase"):
            raise ValueError(f"CloseAnchor.cov must be 'key' or 'phase', got {self.cov!r}")


@dataclass(frozen=True)
class SkillOptions(_Json):
    """How :meth:`~torchgeom.imitation.MultiModeSkill.fit` turns recordings into a skill.

    Attributes:
        systems: names of the coordinate systems (keys of :data:`SYSTEMS`), simplest first.
        phases: phases of the skill (the paper's 4), or ``"bic"`` (1..6 by BIC).
        criterion: ``"logdet"`` (the paper's, eq. 6) or ``"likelihood"``.
        references: ``"blended"`` (phase means mixed by their weights) or ``"stepwise"``.
        floor: ``(length, angle)`` covariance floor (:data:`torchgeom.skill.DEFAULT_FLOOR`), or None.
        reg: a further ridge in each system's own coordinates.
        terminal_steps: last steps that track the demonstrations' final states (0: none).
        modes: group the demonstrations by their approach at closing, one skill per mode
            (:func:`torchgeom.modes.find_modes`); False: one skill of them all.
        mode_min_size: the fewest demonstrations a mode may hold (three: half of six, so that
            a mode's spread is not one segment between two demonstrations; docs/method.md).
        symmetry: bring every demonstration to one finger order at closing (a parallel
            gripper's grasp is the same after a half turn about its approach).
        close_anchor: a :class:`CloseAnchor`, or None (Table I's grasps use none; the box
            opening holds the closing state for 10 steps).
    """

    systems: tuple[str, ...] = ("cartesian", "cylindrical", "spherical")
    phases: int | str = 4
    criterion: str = "logdet"
    references: str = "blended"
    floor: tuple[float, float] | None = DEFAULT_FLOOR
    reg: float = 0.0
    terminal_steps: int = 0
    modes: bool = True
    mode_min_size: int = 3
    symmetry: bool = True
    close_anchor: CloseAnchor | None = None

    def __post_init__(self) -> None:
        if (
            not self.systems
            or len(set(self.systems)) != len(self.systems)
            or any(n not in SYSTEMS for n in self.systems)
        ):
            raise ValueError(f"SkillOptions.systems must be distinct names from {list(SYSTEMS)}, got {self.systems!r}")
        if self.phases != "bic" and not (checks.is_int(self.phases) and self.phases >= 1):
            raise ValueError(f"SkillOptions.phases must be an int >= 1 or 'bic', got {self.phases!r}")
        if self.criterion not in ("logdet", "likelihood"):
            raise ValueError(f"SkillOptions.criterion must be 'logdet' or 'likelihood', got {self.criterion!r}")
        if self.references not in ("blended", "stepwise"):
            raise ValueError(f"SkillOptions.references must be 'blended' or 'stepwise', got {self.references!r}")
        if self.floor is not None and not (
            len(self.floor) == 2 and all(isinstance(v, (int, float)) and v > 0 and math.isfinite(v) for v in self.floor)
        ):
            raise ValueError(f"SkillOptions.floor must be None or (length, angle) > 0, got {self.floor!r}")
        if not (isinstance(self.reg, (int, float)) and self.reg >= 0 and math.isfinite(self.reg)):
            raise ValueError(f"SkillOptions.reg must be a finite number >= 0, got {self.reg!r}")
        _int_at_least("SkillOptions.terminal_steps", self.terminal_steps, 0)
        _int_at_least("SkillOptions.mode_min_size", self.mode_min_size, 2)  # torchgeom.modes' least
        for name in ("modes", "symmetry"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SkillOptions.{name} must be True or False, got {getattr(self, name)!r}")
        if self.close_anchor is not None and not isinstance(self.close_anchor, CloseAnchor):
            raise ValueError(f"SkillOptions.close_anchor must be a CloseAnchor or None, got {self.close_anchor!r}")


@dataclass(frozen=True)
class SolverOptions(_Json):
    """How a skill is planned (:func:`torchgeom.imitation.plan`).

    Attributes:
        strategy: ``"selected"``, ``"fusion"`` or ``"system:<i>"``.
        control_weight: ``R = control_weight * I`` on the joint velocities.
        track_from: the references are tracked from this step on (the paper's 20).
        max_iter: Gauss-Newton iterations at most.
        warm_starts: start the solver from each demonstration's joint motion replayed from the
            trial's start (and keep the best); False: from zero commands.
        fusion_fade: fade length of fused residuals near their charts' singular sets, as a
            share of the demonstrations' scale (:meth:`~torchgeom.skill.Skill.residual`).
        fusion_pool: ``"evidence"`` or ``"product"``.
        gains: compute the time-varying feedback gains of the plans.
    """

    strategy: str = "selected"
    control_weight: float = 0.1
    track_from: int = 20
    max_iter: int = 100
    warm_starts: bool = True
    fusion_fade: float = FUSION_FADE
    fusion_pool: str = FUSION_POOL
    gains: bool = True

    def __post_init__(self) -> None:
        check_strategy(self.strategy)
        checks.check_positive("SolverOptions.control_weight", self.control_weight)
        _int_at_least("SolverOptions.track_from", self.track_from, 0)
        _int_at_least("SolverOptions.max_iter", self.max_iter, 1)
        if not (isinstance(self.fusion_fade, (int, float)) and 0 <= self.fusion_fade < math.inf):
            raise ValueError(f"SolverOptions.fusion_fade must be a finite number >= 0, got {self.fusion_fade!r}")
        if self.fusion_pool not in FUSION_POOLS:
            raise ValueError(f"SolverOptions.fusion_pool must be one of {FUSION_POOLS}, got {self.fusion_pool!r}")
        for name in ("warm_starts", "gains"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SolverOptions.{name} must be True or False, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class TrialOptions(_Json):
    """How trials are drawn (:func:`torchgeom.trials.draw_setups`).

    Attributes:
        object_noise: ``(radius (m), yaw (deg))``: the object's position uniform in a disc of
            this radius about its nominal place and its yaw uniform within this many degrees
            of its nominal yaw; None: the nominal pose.
        start_reg: ridge (rad^2) of the demonstrations' start Gaussian the starts are drawn from.
        start_min_distance: a drawn start nearer than this (rad, max over joints) to a
            demonstration's start is drawn again: trials never reuse a demonstration's start.
    """

    object_noise: tuple[float, float] | None = None
    start_reg: float = 1e-4
    start_min_distance: float = 1e-3

    def __post_init__(self) -> None:
        if self.object_noise is not None and len(self.object_noise) != 2:
            raise ValueError(
                f"TrialOptions.object_noise must be None or (radius m, yaw deg), got {self.object_noise!r}"
            )
        if self.object_noise is not None:
            try:
                self.perturbation()  # checks the levels
            except (TypeError, ValueError) as err:
                raise ValueError(f"TrialOptions.object_noise: {err}") from None
        checks.check_positive("TrialOptions.start_reg", self.start_reg)
        checks.check_positive("TrialOptions.start_min_distance", self.start_min_distance)

    def perturbation(self):
        """The :class:`torchgeom.sim.Perturbation` of :attr:`object_noise`, or None."""
        if self.object_noise is None:
            return None
        from torchgeom.sim.execute import Perturbation  # the simulator only where noise is asked for

        return Perturbation(self.object_noise[0], math.radians(self.object_noise[1]))


_NESTED: dict[tuple[str, str], type] = {("SkillOptions", "close_anchor"): CloseAnchor}


#: Options whose default differs by task: a lid's skill holds the closing state (the box opening).
LID_SKILL = SkillOptions(close_anchor=CloseAnchor())


def object_defaults(spec: Any) -> SkillOptions:
    """The library's skill options for an object (a :class:`torchgeom.sim.ObjectSpec`):
    :data:`LID_SKILL` for an articulated one, the defaults otherwise."""
    return LID_SKILL if spec.articulated else SkillOptions()


def paper_protocol(options: SkillOptions) -> SkillOptions:
    """``options`` as the paper fits a skill: one Gaussian per phase of all the demonstrations
    (no modes) and no gripper symmetry; the rest (criterion, references, floor) as given."""
    return dataclasses.replace(options, modes=False, symmetry=False)
