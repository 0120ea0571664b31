"""A skill learned from recordings, as a user with a robot fits it: the pipeline's skill.

:meth:`MultiModeSkill.fit` takes :class:`~torchgeom.recordings.Recording` s and
:class:`~torchgeom.imitation.options.SkillOptions`, and

1. expresses the hand's poses in the skill frame (the object frame, or a hinged object's hinge
   frame) and aligns the demonstrations in time at the gripper's closing
   (:func:`torchgeom.alignment.align_at_close`), so that every one closes at one step;
2. groups them into modes by the direction the hand approaches in at closing
   (:func:`torchgeom.modes.find_modes`): grasps from directions far apart average to a grasp no
   demonstration holds, so each mode gets a skill of its own, all on one time base;
3. fits one :class:`~torchgeom.skill.Skill` per mode, with the gripper's half-turn symmetry
   decided at the close step and, where asked, a dwell reference at closing (the close anchor).

Every field is declared here; :meth:`save` / :meth:`load` / :meth:`to` round-trip it bit for
bit in the skill file format (:mod:`torchgeom.skill_io`). A single-mode skill is one whose
:attr:`modes` holds one :class:`Skill`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchgeom import coordinates, skill_io
from torchgeom.alignment import AlignedDemonstrations, align_at_close, check_frame, identity_frame
from torchgeom.imitation.options import SYSTEMS, SkillOptions
from torchgeom.modes import find_modes
from torchgeom.recordings import Recording
from torchgeom.rotations import HALF_TURN
from torchgeom.skill import Skill

__all__ = ["MultiModeSkill", "MIN_DEMONSTRATIONS", "system_labels", "system_names"]

#: Time stamps are written with rounding errors (``k * dt`` in float64): the skill's step is
#: their median rounded to this many significant digits.
DT_DIGITS = 12


#: Fewer recordings give no spread to learn from (and no covariance of the starts).
MIN_DEMONSTRATIONS = 2


def system_labels(n: int) -> list[str]:
    """``["M1", ..., "Mn"]``: the paper's names of the systems, simplest first."""
    return [f"M{i + 1}" for i in range(n)]


def system_names(systems: Sequence[coordinates.CoordinateSystem]) -> list[str]:
    """``["M1 cartesian", ...]``: each system's label and name."""
    return [f"{label} {s.name}" for label, s in zip(system_labels(len(systems)), systems)]


@dataclass(eq=False)
class MultiModeSkill:
    """One :class:`~torchgeom.skill.Skill` per mode of the demonstrations, on one time base.

    Attributes:
        modes: the skills, one per mode (one: a single-mode skill).
        mode_demos: per mode the indices of the recordings it was fitted to.
        close_step: the skill step at which the gripper closes (every mode's).
        frame: the skill frame in the object frame, ``(origin (3,), rotation (3, 3))`` float64:
            the frame the coordinate systems are attached to.
        dt: seconds per skill step.
        starts: the demonstrations' start configurations ``(M, D)``: trials start from
            their Gaussian (:func:`torchgeom.trials.draw_setups`).
        object_name: the object the recordings were made on.
        options: the :class:`SkillOptions` it was fitted with.
    """

    modes: list[Skill]
    mode_demos: list[list[int]]
    close_step: int
    frame: tuple[Tensor, Tensor]
    dt: float
    starts: Tensor
    object_name: str
    options: SkillOptions

    @classmethod
    def fit(
        cls,
        recordings: Sequence[Recording],
        options: SkillOptions = SkillOptions(),
        frame: tuple[Any, Any] | None = None,
    ) -> MultiModeSkill:
        """Fit a skill to ``recordings`` (at least 2, of one object).

        Args:
            recordings: the demonstrations.
            options: how to fit (:class:`SkillOptions`; Table I's by default).
            frame: the skill frame ``(origin (3,), rotation (3, 3))`` in the object frame
                (arrays or tensors; :func:`torchgeom.alignment.hinge_frame` for a hinged
                object); default the object frame.
        """
        if not isinstance(options, SkillOptions):
            raise TypeError(f"options must be a SkillOptions, got {type(options).__name__}")
        if len(recordings) < MIN_DEMONSTRATIONS:
            raise ValueError(
                f"recordings: a skill needs at least {MIN_DEMONSTRATIONS} demonstrations, got {len(recordings)}"
            )
        frame = check_frame(identity_frame() if frame is None else frame)
        aligned = align_at_close(recordings, frame)
        if options.modes:
            labels = find_modes(aligned.rotations[:, aligned.close_step, :, 2], min_size=options.mode_min_size)
        else:
            labels = torch.zeros(len(recordings), dtype=torch.long)
        mode_demos = [torch.nonzero(labels == k).flatten().tolist() for k in range(int(labels.max()) + 1)]
        modes = [_fit_mode(aligned, demos, options) for demos in mode_demos]
        dt = float(f"{float(np.median([r.dt for r in recordings])):.{DT_DIGITS}g}")
        starts = torch.from_numpy(np.stack([r.start for r in recordings]))
        return cls(modes, mode_demos, aligned.close_step, frame, dt, starts, recordings[0].object_name, options)

    # -- what it holds ----------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Steps ``T`` of every mode's skill."""
        return self.modes[0].n_steps

    @property
    def systems(self) -> list[coordinates.CoordinateSystem]:
        return self.modes[0].systems

    def selection(self) -> list[list[int]]:
        """Per mode, the system selected per phase (indices into :attr:`systems`)."""
        return [[int(i) for i in skill.selected_per_phase] for skill in self.modes]

    def selection_labels(self) -> list[str]:
        """The system selected per phase as ``M1``.. labels, mode after mode (``|`` between them)."""
        names = system_labels(len(self.systems))
        return [x for k, mode in enumerate(self.selection()) for x in (["|"] if k else []) + [names[i] for i in mode]]

    def step_selection(self) -> list[list[tuple[str, int, int]]]:
        """Per mode, what ``selected`` plans: the runs of steps of one winning system (the argmin of
        the per-step scores, :attr:`~torchgeom.skill.Skill.selected`), as ``(label, first, last)``
        with steps ``0 .. T - 1``. The per-phase choice (:meth:`selection`) names each phase's
        winner; the per-step references blend neighbouring phases, so near a phase boundary the
        system planned can be another."""
        names = system_labels(len(self.systems))
        out = []
        for skill in self.modes:
            chosen = skill.selected.tolist()
            starts = [t for t in range(len(chosen)) if t == 0 or chosen[t] != chosen[t - 1]]
            ends = [t - 1 for t in starts[1:]] + [len(chosen) - 1]
            out.append([(names[chosen[a]], a, b) for a, b in zip(starts, ends)])
        return out

    def step_selection_labels(self) -> list[str]:
        """:meth:`step_selection` as ``M1 0-53`` labels, mode after mode (``|`` between them)."""
        return [
            x
            for k, runs in enumerate(self.step_selection())
            for x in (["|"] if k else []) + [f"{label} {a}-{b}" for label, a, b in runs]
        ]

    def report(self) -> str:
        """Each mode's determinant table (:meth:`Skill.report`) under a line naming its demonstrations."""
        return "\n".join(
            f"mode {k} (demonstrations {demos})\n{skill.report()}"
            for k, (skill, demos) in enumerate(zip(self.modes, self.mode_demos))
        )

    def describe(self) -> str:
        """One line per mode: its demonstrations, the system selected per phase and the systems
        planned per step (:meth:`step_selection`)."""
        names = system_names(self.systems)
        return "\n".join(
            f"mode {k}: demonstrations {demos}; selected per phase: "
            + ", ".join(f"P{p + 1} {names[i]}" for p, i in enumerate(chosen))
            + "; planned per step: "
            + ", ".join(f"{label} {a}-{b}" for label, a, b in runs)
            for k, (demos, chosen, runs) in enumerate(zip(self.mode_demos, self.selection(), self.step_selection()))
        )

    # -- files and devices --------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Every field, encoded for a skill file (:mod:`torchgeom.skill_io`)."""
        return {
            "modes": [{"__type__": "dict", "items": skill.state()} for skill in self.modes],
            "mode_demos": skill_io.encode(self.mode_demos, "mode_demos"),
            "close_step": self.close_step,
            "frame": skill_io.encode(self.frame, "frame"),
            "dt": self.dt,
            "starts": self.starts,
            "object_name": self.object_name,
            "options": skill_io.encode(self.options.to_json(), "options"),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> MultiModeSkill:
        """The skill of a decoded :meth:`state`, every field checked (``ValueError`` naming it)."""
        missing = [
            k
            for k in ("modes", "mode_demos", "close_step", "frame", "dt", "starts", "object_name", "options")
            if k not in state
        ]
        if missing:
            raise ValueError(f"field 'state.{missing[0]}' is missing")
        modes = state["modes"]
        if not isinstance(modes, list) or not modes or not all(isinstance(m, dict) for m in modes):
            raise ValueError("state.modes: expected a non-empty list of skill states")
        skills = []
        for k, mode in enumerate(modes):
            try:
                skills.append(Skill.from_state(mode))
            except ValueError as err:
                raise ValueError(f"state.modes[{k}]: {err}") from None
        T = skills[0].n_steps
        if any(s.n_steps != T for s in skills):
            raise ValueError(f"state.modes: every mode must have the same steps, got {[s.n_steps for s in skills]}")
        demos = state["mode_demos"]
        M = sum(len(d) for d in demos) if isinstance(demos, list) and all(isinstance(d, list) for d in demos) else -1
        if (
            M < 0
            or len(demos) != len(skills)
            or sorted(i for d in demos for i in d) != list(range(M))
            or any(len(d) != len(s.demonstrations[0]) for d, s in zip(demos, skills))
        ):
            raise ValueError(
                f"state.mode_demos: expected per mode the indices of its demonstrations, a partition of 0..M-1, got {demos!r}"
            )
        close = state["close_step"]
        if type(close) is not int or not 0 <= close < T:
            raise ValueError(f"state.close_step: expected an int in [0, {T}), got {close!r}")
        try:
            frame = check_frame(state["frame"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"state.frame: {err}") from None
        dt = state["dt"]
        if not isinstance(dt, float) or not dt > 0 or not math.isfinite(dt):
            raise ValueError(f"state.dt: expected a float > 0, got {dt!r}")
        starts = state["starts"]
        if not isinstance(starts, Tensor) or not starts.is_floating_point() or starts.dim() != 2 or len(starts) != M:
            raise ValueError(
                f"state.starts: expected a floating tensor ({M}, D), got {getattr(starts, 'shape', type(starts).__name__)}"
            )
        if not isinstance(state["object_name"], str):
            raise ValueError(f"state.object_name: expected a string, got {type(state['object_name']).__name__}")
        try:
            options = SkillOptions.from_json(state["options"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"state.options: {err}") from None
        return cls(skills, demos, close, frame, dt, starts, state["object_name"], options)

    def save(self, path: str | os.PathLike, metadata: dict | None = None) -> Path:
        """Write the skill (and the caller's ``metadata``) to ``path``; returns the path."""
        return skill_io.write_file(path, "MultiModeSkill", self.state(), metadata)

    @classmethod
    def read(
        cls, path: str | os.PathLike, map_location: str | torch.device | None = None
    ) -> tuple[MultiModeSkill, dict]:
        """The skill saved at ``path`` by :meth:`save` and its metadata. A file of a bare
        :class:`Skill` (e.g. written before multi-mode skills) is refused with how to refit."""
        refusal = (
            "holds a bare Skill (no close step, skill frame or modes); refit it from its recordings with "
            "`python -m torchgeom fit DEMOS --out SKILL` or MultiModeSkill.fit, or load it with Skill.load"
        )
        return skill_io.read_as(path, "MultiModeSkill", cls.from_state, refusal, map_location)

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: str | torch.device | None = None) -> MultiModeSkill:
        """The skill saved at ``path`` (:meth:`read` without the metadata)."""
        return cls.read(path, map_location)[0]

    def to(self, device: str | torch.device | None = None, dtype: torch.dtype | None = None) -> MultiModeSkill:
        """Move every mode's tensors (and :attr:`starts`) to ``device`` and ``dtype``, in place;
        returns the skill. The skill frame stays float64 on the CPU: it is data of the object
        (:func:`~torchgeom.imitation.plan` converts it to the solve's dtype and device)."""
        for skill in self.modes:
            skill.to(device, dtype)
        self.starts = skill_io.move(self.starts, device, dtype)
        return self


def _fit_mode(aligned: AlignedDemonstrations, demos: list[int], options: SkillOptions) -> Skill:
    """The skill of the demonstrations ``demos`` (one mode) on the time base of them all."""
    close = aligned.close_step
    extra: dict[str, Any] = {}
    if options.symmetry:
        extra.update(symmetry=HALF_TURN, symmetry_step=close)
    if options.close_anchor is not None:
        extra.update(anchors=[(close, options.close_anchor.steps)], anchor_cov=options.close_anchor.cov)
    return Skill.fit(
        aligned.positions[demos],
        aligned.rotations[demos],
        [SYSTEMS[name]() for name in options.systems],
        options.phases,
        references=options.references,
        floor=options.floor,
        reg=options.reg,
        terminal_steps=options.terminal_steps,
        criterion=options.criterion,
        joint_states=aligned.joints[demos],
        **extra,
    )
