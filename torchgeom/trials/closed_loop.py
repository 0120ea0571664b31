"""Trials under a perturbation, each run open loop, with feedback about its plan and under a
receding horizon: :class:`ClosedLoopCell`, a :class:`~torchgeom.trials.executor.Cell` of
:func:`~torchgeom.trials.run_sweep`.

A cell holds trials of one object, method and :class:`TrialConditions`. Its solve (in a worker)
plans every trial from one observation of its object's pose, the first sample of the trial's
:class:`~torchgeom.control.PoseSource` (seeded by the trial): every controller plans from an
estimate, as a robot's would. Each trial then runs once per controller
(:func:`~torchgeom.control.trial_controller`, built in the trial's worker), the object where the
set-up put it, under the same disturbance (drawn from the trial's seed); the receding horizon's
source, made afresh with the same seed, hands its first re-solve the same noise. An estimate the
receding horizon refuses (the object knocked over: no yaw) fails the trial as ``refused``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from torchgeom import checks
from torchgeom.control import CONTROLLERS, PoseSource, trial_controller
from torchgeom.imitation.multimode import MultiModeSkill
from torchgeom.imitation.options import SolverOptions, TrialOptions
from torchgeom.imitation.planning import Plan, plan, save_plans
from torchgeom.robots import Panda
from torchgeom.sim import ObjectMove, ObjectSpec, Push
from torchgeom.trials.executor import SimCell, TrialJob, execute_plan, panda_setups, verdict_outcome
from torchgeom.trials.setups import TrialSetups

__all__ = ["PERTURBATIONS", "TrialConditions", "ClosedLoopCell", "estimates"]

#: The perturbations of :meth:`TrialConditions.of`.
PERTURBATIONS = ("object", "push", "perception")


@dataclasses.dataclass(frozen=True)
class TrialConditions:
    """What a closed-loop trial runs under.

    Attributes:
        disturbance: the object moved or the hand pushed during the approach, or None.
        pose_noise: ``(position std (m), yaw std (rad))`` of the observed object pose.
        rate: pose observations per second.
        period: plan steps between the receding horizon's re-solves.
    """

    disturbance: ObjectMove | Push | None = None
    pose_noise: tuple[float, float] = (0.0, 0.0)
    rate: float = 10.0
    period: int = 2

    def __post_init__(self) -> None:
        if self.disturbance is not None and not isinstance(self.disturbance, (ObjectMove, Push)):
            raise TypeError(f"disturbance must be an ObjectMove, a Push or None, got {type(self.disturbance).__name__}")
        if len(self.pose_noise) != 2:
            raise ValueError(f"pose_noise must be (position std m, yaw std rad), got {self.pose_noise!r}")
        self.source(0)  # checks the noise and the rate
        checks.check_int("period", self.period, 1)

    @classmethod
    def of(
        cls, kind: str, size: Sequence[float], pose_noise: tuple[float, float], rate: float = 10.0, period: int = 2
    ) -> TrialConditions:
        """The conditions of a perturbation ``kind`` (one of :data:`PERTURBATIONS`) of ``size``:

        - ``object``: ``size = (distance m, yaw rad)``, an :class:`ObjectMove`, poses observed with
          ``pose_noise``;
        - ``push``: ``size = (force N,)``, a :class:`Push`, poses observed with ``pose_noise``;
        - ``perception``: ``size = (position std m, yaw std rad)``, the observed poses' noise
          (``pose_noise`` unused); no disturbance.

        A size of zeros is no disturbance (the unperturbed trial)."""
        checks.check_choice("kind", kind, PERTURBATIONS)
        size = tuple(float(x) for x in size)
        expected = 1 if kind == "push" else 2
        if len(size) != expected:
            raise ValueError(f"a {kind} size holds {expected} number(s), got {size!r}")
        if kind == "perception":
            return cls(None, size, rate, period)
        still = not any(size)
        disturbance = None if still else ObjectMove(*size) if kind == "object" else Push(size[0])
        return cls(disturbance, tuple(pose_noise), rate, period)

    def source(self, seed: int) -> PoseSource:
        """A trial's pose source, seeded by its simulator seed."""
        return PoseSource(self.pose_noise[0], self.pose_noise[1], self.rate, seed)

    def to_json(self) -> dict:
        """JSON-able (SI units: m, rad, N, s, Hz)."""
        d = self.disturbance
        return {
            "disturbance": None if d is None else {"kind": type(d).__name__, **dataclasses.asdict(d)},
            "pose_noise": list(self.pose_noise),
            "rate": self.rate,
            "period": self.period,
        }


def estimates(conditions: TrialConditions, setups: TrialSetups) -> tuple[torch.Tensor, torch.Tensor]:
    """Each trial's first observed object pose: ``position (n, 3)``, ``yaw (n,)`` (float64), the
    first sample of its source (:meth:`TrialConditions.source` of its seed) of its set-up's pose."""
    positions, yaws = [], []
    for j in range(len(setups)):
        position = torch.as_tensor(setups.object_positions[j : j + 1], dtype=torch.float64)
        yaw = torch.as_tensor(setups.object_yaws[j : j + 1], dtype=torch.float64)
        estimate = conditions.source(int(setups.seeds[j]))(0.0, position, yaw)
        positions.append(estimate.position[0])
        yaws.append(estimate.yaw[0])
    return torch.stack(positions), torch.stack(yaws)


@dataclasses.dataclass
class ClosedLoopCell(SimCell):
    """Trials of one object, method and :class:`TrialConditions`, planned in one batched solve per
    mode, each run by some of :data:`~torchgeom.control.CONTROLLERS`.

    Attributes (beyond :class:`~torchgeom.trials.executor.SimCell`'s; ``solver`` with gains for
    feedback, ``setups`` the trials with a run still to do, ``fields`` with the perturbation and
    its size):
        runs: ``(trial, controller)`` still to run.
        conditions: what they run under.
    """

    runs: list[tuple[int, str]]
    conditions: TrialConditions

    def __post_init__(self) -> None:
        unknown = sorted({c for _, c in self.runs} - set(CONTROLLERS))
        if unknown:
            raise ValueError(f"runs: unknown controllers {unknown}, expected some of {list(CONTROLLERS)}")
        missing = sorted({i for i, _ in self.runs} - set(self.setups.trials.tolist()))
        if missing:
            raise ValueError(f"runs: trials {missing} have no set-up")
        if not self.solver.gains and any(c == "feedback" for _, c in self.runs):
            raise ValueError("feedback runs need the plans' gains: solver.gains must be True")

    @classmethod
    def draw(
        cls,
        spec: ObjectSpec,
        method: str,
        skill: MultiModeSkill,
        solver: SolverOptions,
        seed: int,
        runs: Sequence[tuple[int, str]],
        conditions: TrialConditions,
        plan_file: Path,
        fields: dict[str, Any],
        folder: Path,
        options: TrialOptions = TrialOptions(),
    ) -> ClosedLoopCell:
        """The cell of ``runs`` (``(trial, controller)``) of seed ``seed``, their trials' set-ups
        drawn (:func:`~torchgeom.trials.executor.panda_setups`)."""
        trials = sorted({i for i, _ in runs})
        setups = panda_setups(spec, skill, seed, trials, options)
        return cls(spec, method, skill, solver, setups, Path(plan_file), fields, Path(folder), list(runs), conditions)

    def __len__(self) -> int:
        return len(self.runs)

    def plan(self) -> Plan:
        """Every trial planned from its first pose estimate (:func:`estimates`)."""
        s = self.setups
        position, yaw = estimates(self.conditions, s)
        return plan(self.skill, Panda(), s.starts, position, object_yaw=yaw, options=self.solver)

    def jobs(self, planned: Plan, seconds: float) -> list[tuple[dict, TrialJob]]:
        save_plans(self.plan_file, planned, self.setups.trials, self.setups.seeds, add=True)
        row = {i: j for j, i in enumerate(self.setups.trials.tolist())}
        sphere = all(s.kind == "sphere" for s in self.spec.shapes)  # its heading means nothing
        out = []
        for i, controller in self.runs:
            j = row[i]
            fields = {**self.record(planned, j, seconds), "controller": controller}
            pose = (self.setups.object_positions[j], float(self.setups.object_yaws[j]))
            skill = self.skill if controller == "mpc" else None  # only a receding horizon needs it
            job = (self.spec, planned.select([j]), int(self.setups.seeds[j]), pose, controller, skill, sphere)
            out.append((fields, (_closed_loop_job, (*job, self.solver, self.conditions))))
        return out


def _closed_loop_job(job: tuple) -> dict:
    """One run of a trial (in a worker): its controller built here, the trial simulated, its outcome."""
    spec, plans, seed, pose, kind, skill, sphere, solver, conditions = job
    controller = None
    if plans.planned[0]:
        source = conditions.source(seed)
        controller = trial_controller(kind, plans, skill, Panda(), solver, source, conditions.period, sphere)
    try:
        verdict = execute_plan(
            spec, plans, 0, seed, object_pose=pose, controller=controller, disturbance=conditions.disturbance
        )
    except ValueError as error:
        if not str(error).startswith("pose estimate:"):
            raise
        return {"success": False, "reason": "refused", "details": {"error": str(error)}}
    return verdict_outcome(verdict)
