"""Sweeps of trials: plan every cell (a batch of trials planned together, e.g. an object and a
method) in one batched solve, run its trials, in parallel workers, and log each record as it
comes.

:func:`run_sweep` knows cells only by :class:`Cell`'s three calls, so the Panda sweeps
(:class:`SimCell`: plans in the library's plan files, trials in PyBullet) and the planar
experiments (their own cells, scored without the simulator) run the same loop; and it knows
workers only by the :class:`~torchgeom.executors.Executor` interface, so the loop is the same
here, in local processes or on a Ray cluster (:class:`~torchgeom.executors.ExecutorOptions`). A
cell's plans are written before any of its trials runs, and each record is appended to the
:class:`~torchgeom.trials.log.TrialLog` by this process (the driver) as soon as its trial is
scored, so a sweep killed at any moment loses only trials not yet logged, which a resume runs.
With more than one worker the solves run in the workers too, one per worker at a time, each
cell's trials submitted as soon as its plans are saved; the plans and records are those of one
process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import torch
from tqdm import tqdm

from torchgeom.executors import ExecutorOptions, ordered
from torchgeom.imitation.multimode import MultiModeSkill
from torchgeom.imitation.options import SolverOptions, TrialOptions
from torchgeom.imitation.planning import Plan, plan, save_plans
from torchgeom.recordings import Recording
from torchgeom.robots import Panda
from torchgeom.sim import ObjectMove, ObjectSpec, Push, Verdict, run_trial, scorer_constants
from torchgeom.trials.log import TrialLog, fingerprint, versions
from torchgeom.trials.setups import TrialSetups, draw_setups

__all__ = [
    "Cell",
    "SimCell",
    "Timing",
    "TrialJob",
    "execute_plan",
    "execute_plans",
    "verdict_outcome",
    "panda_setups",
    "plan_path",
    "run_sweep",
    "sim_fingerprint",
]

#: A trial to run: ``(function, argument)``; the function (module-level, so that it pickles)
#: returns the record's outcome, a dict with ``success`` at least.
TrialJob = tuple[Callable[[Any], dict], Any]


def plan_path(out: Path, task: str, method: str) -> Path:
    """Where a sweep in the folder ``out`` keeps the plan file of ``task`` and ``method``."""
    return Path(out) / "plans" / f"{task}__{method.replace(':', '-')}.npz"


@dataclasses.dataclass
class Timing:
    """Wall time (s) of a run by stage (simulation summed over the workers), and the CPU time
    (s) of planning and simulation (they overlap with workers; the load shows in wall - CPU)."""

    teaching: float = 0.0
    fitting: float = 0.0
    planning: float = 0.0
    simulation: float = 0.0
    total: float = 0.0
    planning_cpu: float = 0.0
    simulation_cpu: float = 0.0


class Cell(Protocol):
    """A batch of trials planned together."""

    label: str  #: shown on the progress bar

    def __len__(self) -> int:
        """The number of trials still to run."""

    def plan(self) -> Any:
        """Plan every trial (in a worker process with more than one worker: the cell pickles)."""

    def jobs(self, planned: Any, seconds: float) -> list[tuple[dict, TrialJob]]:
        """In the driver, after :meth:`plan` took ``seconds``: save the plans, then per trial
        the record's fields and the job that scores it."""


@dataclasses.dataclass
class SimCell:
    """Trials of one object and method in the simulator, planned in one batched solve per mode.

    Attributes:
        spec: the object.
        method: the method's name in the log (e.g. ``"selected"``).
        skill: the skill planned.
        solver: how it is planned.
        setups: the trials still to run.
        plan_file: where their plans are written.
        fields: record fields every trial of the cell logs (task, seed, ...).
        folder: the sweep's folder (the records name the plan file relative to it).
    """

    spec: ObjectSpec
    method: str
    skill: MultiModeSkill
    solver: SolverOptions
    setups: TrialSetups
    plan_file: Path
    fields: dict[str, Any]
    folder: Path

    @classmethod
    def draw(
        cls,
        spec: ObjectSpec,
        method: str,
        skill: MultiModeSkill,
        solver: SolverOptions,
        seed: int,
        trials: Sequence[int],
        options: TrialOptions,
        folder: Path,
        fields: dict[str, Any],
    ) -> SimCell:
        """The cell of ``trials`` of seed ``seed``: their set-ups drawn (:func:`panda_setups`),
        their plans kept in the sweep folder ``folder`` (:func:`plan_path`)."""
        setups = panda_setups(spec, skill, seed, trials, options)
        return cls(spec, method, skill, solver, setups, plan_path(folder, spec.name, method), fields, Path(folder))

    @property
    def label(self) -> str:
        return f"{self.spec.name} {self.method}"

    def __len__(self) -> int:
        return len(self.setups)

    def plan(self) -> Plan:
        s = self.setups
        return plan(self.skill, Panda(), s.starts, s.object_positions, object_yaw=s.object_yaws, options=self.solver)

    def jobs(self, planned: Plan, seconds: float) -> list[tuple[dict, TrialJob]]:
        save_plans(self.plan_file, planned, self.setups.trials, self.setups.seeds, add=True)
        out = []
        for j, i in enumerate(self.setups.trials.tolist()):
            fields = {**self.record(planned, j, seconds), "id": f"{self.spec.name}/{self.method}/{i}"}
            out.append((fields, (_simulate_job, (self.spec, planned.select([j]), int(self.setups.seeds[j])))))
        return out

    def record(self, planned: Plan, row: int, seconds: float) -> dict[str, Any]:
        """The log fields of the trial of set-up ``row``: the cell's, its method and trial, its plan's
        outcome (:func:`trial_fields`), the plan file and its share of the solve's ``seconds``."""
        return {
            **self.fields,
            "method": self.method,
            "trial": int(self.setups.trials[row]),
            **trial_fields(planned, row),
            "plan_file": str(self.plan_file.relative_to(self.folder)),
            "plan_seconds": seconds / len(self.setups),
        }


def panda_setups(
    spec: ObjectSpec, skill: MultiModeSkill, seed: int, trials: Sequence[int], options: TrialOptions
) -> TrialSetups:
    """The set-ups of ``trials`` of seed ``seed`` on ``spec`` (:func:`draw_setups`): starts from
    the Gaussian of ``skill``'s demonstration starts within the Panda's joint limits, the object
    at its nominal pose (perturbed as ``options`` says)."""
    limits = tuple(x.numpy() for x in Panda().joint_limits)
    return draw_setups(spec.name, skill.starts, spec.position, spec.yaw, seed, trials, options, limits)


def sim_fingerprint(config: dict[str, Any], recordings: Sequence[Recording], spec: ObjectSpec) -> str:
    """The fingerprint of a group of simulated trials (:meth:`TrialLog.register`): the
    result-changing ``config``, everything the fit and the trials read of the recordings, the
    scorer's constants (:func:`torchgeom.sim.scorer_constants`) and the package versions."""
    arrays = [
        [
            torch.from_numpy(getattr(r, k))
            for k in ("time", "joint_positions", "gripper", "ee_position", "ee_quaternion")
        ]
        for r in recordings
    ]
    return fingerprint(config, arrays, scorer_constants(spec), versions())


def execute_plan(
    spec: ObjectSpec,
    plans: Plan,
    row: int,
    seed: int,
    record_frames: bool = False,
    *,
    object_pose: tuple[Sequence[float], float] | None = None,
    controller: Callable | None = None,
    disturbance: ObjectMove | Push | None = None,
) -> Verdict:
    """Run plan ``row`` of ``plans`` in the simulator (a ``solver`` failure, not run, where the
    solver gave no plan); ``seed`` seeds the trial. ``object_pose``: where the object stands,
    ``(position (3,), yaw)`` (default: where the plan was made for); ``controller`` and
    ``disturbance``: :func:`~torchgeom.sim.run_trial`'s."""
    numpy = lambda t: t.detach().cpu().double().numpy()  # noqa: E731  (plans of a skill on any device)
    position, yaw = (
        (numpy(plans.object_position[row]), float(plans.object_yaw[row])) if object_pose is None else object_pose
    )
    return run_trial(
        spec,
        numpy(plans.states[row]),
        plans.dt,
        q_start=numpy(plans.start[row]),
        close_step=plans.close_step,
        object_position=position,
        object_yaw=yaw,
        seed=int(seed),
        solver_reason=None if plans.planned[row] else plans.status[row],
        record_frames=record_frames,
        controller=controller,
        disturbance=disturbance,
    )


def execute_plans(
    spec: ObjectSpec, plans: Plan, seeds: Sequence[int], workers: int | ExecutorOptions = 1
) -> Iterator[Verdict]:
    """The verdict of every plan of ``plans`` (seeded by ``seeds``), in order, from ``workers``
    local simulator processes (1: this one) or the executor ``workers`` names."""
    jobs = [(spec, plans.select([b]), int(seeds[b])) for b in range(len(plans))]
    with contextlib.closing(_options(workers).open()) as executor:
        yield from ordered(executor, _verdict_job, jobs)


def _options(workers: int | ExecutorOptions) -> ExecutorOptions:
    return workers if isinstance(workers, ExecutorOptions) else ExecutorOptions(workers=workers)


def _verdict_job(job: tuple[ObjectSpec, Plan, int]) -> Verdict:
    """The verdict of a one-plan job ``(spec, plans, seed)``."""
    spec, plans, seed = job
    return execute_plan(spec, plans, 0, seed)


def _simulate_job(job: tuple[ObjectSpec, Plan, int]) -> dict:
    """A simulated trial's outcome for its record (:func:`verdict_outcome`)."""
    return verdict_outcome(_verdict_job(job))


def verdict_outcome(verdict: Verdict) -> dict:
    """What a trial's record keeps of its verdict: success, reason and the JSON-able details."""
    details = {k: v for k, v in verdict.details.items() if isinstance(v, (int, float, str, bool, list, dict))}
    return {"success": verdict.success, "reason": verdict.reason, "details": details}


def _plan_job(cell: Cell) -> tuple[Any, float, float]:
    """One cell's solve (in a worker or here): what it planned, its wall and CPU seconds."""
    started, started_cpu = time.perf_counter(), time.process_time()
    planned = cell.plan()
    return planned, time.perf_counter() - started, time.process_time() - started_cpu


def _trial_job(job: TrialJob) -> tuple[dict, float, float]:
    """One trial (in a worker or here): its outcome, wall and CPU seconds."""
    started, started_cpu = time.perf_counter(), time.process_time()
    function, argument = job
    outcome = function(argument)
    return outcome, time.perf_counter() - started, time.process_time() - started_cpu


def trial_fields(plans: Plan, row: int) -> dict[str, Any]:
    """What a trial's record says of its plan (JSON-able)."""
    return {
        "solver": plans.status[row],
        "cost": float(plans.cost[row]),
        "iterations": int(plans.iterations[row]),
        "warm_start": int(plans.warm_start[row]),
        "mode": int(plans.mode[row]),
        "mode_costs": [float(c) if math.isfinite(c) else None for c in plans.mode_costs[row].tolist()],  # None: no plan
    }


def run_sweep(
    cells: Sequence[Cell],
    log: TrialLog,
    workers: int | ExecutorOptions = 1,
    timing: Timing | None = None,
    on_record: Callable[[dict], None] | None = None,
) -> Timing:
    """Plan and run every cell's trials, in ``workers`` local processes (1: this one) or on the
    executor ``workers`` names, logging each record as it finishes (a progress bar shows the
    running success); returns the time spent (added to ``timing`` if given). A record holds the
    fields of :meth:`Cell.jobs`, the trial's outcome and the seconds it took (``sim_seconds``,
    ``sim_cpu_seconds``); ``on_record`` sees each record after it is logged."""
    timing = Timing() if timing is None else timing
    wins = done = 0
    pending: dict[int, tuple[str, Any]] = {}  # ticket -> ("plan", cell) or ("trial", the trial's record fields)

    def planned(cell: Cell, outcome: tuple[Any, float, float]) -> None:
        """Save a cell's plans, then submit its trials."""
        plans, seconds, cpu = outcome
        timing.planning += seconds
        timing.planning_cpu += cpu
        for fields, job in cell.jobs(plans, seconds):
            pending[executor.submit(_trial_job, job)] = ("trial", fields)

    def record(fields: dict, outcome: tuple[dict, float, float]) -> None:
        nonlocal wins, done
        result, sim_seconds, sim_cpu = outcome
        timing.simulation += sim_seconds
        timing.simulation_cpu += sim_cpu
        entry = {**fields, **result, "sim_seconds": sim_seconds, "sim_cpu_seconds": sim_cpu}
        log.append(entry)
        if on_record is not None:
            on_record(entry)
        wins += bool(entry["success"])
        done += 1
        bar.set_postfix_str(f"success {wins}/{done} ({100 * wins / done:.0f}%)")
        bar.update()

    def submit_plan(queue: list[Cell]) -> None:
        cell = queue.pop(0)
        pending[executor.submit(_plan_job, cell)] = ("plan", cell)

    queue = [c for c in cells if len(c)]
    with contextlib.closing(_options(workers).open()) as executor:
        bar = tqdm(total=sum(len(c) for c in cells), desc="trials", unit="trial")
        try:
            # One solve per worker in flight: each finished solve queues its trials and then the
            # next solve behind them, so solves and trials interleave and verdicts come early
            # (with one worker: each cell's trials right after its solve, then the next solve).
            for _ in range(min(executor.workers, len(queue))):
                submit_plan(queue)
            bar.set_description(f"{executor.workers} workers" if executor.workers > 1 else "trials")
            while pending:
                ticket, outcome = executor.next_done()
                kind, what = pending.pop(ticket)
                if kind == "plan":
                    planned(what, outcome)
                    if queue:
                        submit_plan(queue)
                else:
                    record(what, outcome)
            return timing
        finally:
            bar.close()
