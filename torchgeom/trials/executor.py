"""Sweeps of trials: plan every cell (an object and a method) in one batched solve, execute its
trials in the simulator, in parallel processes, and log each verdict as it comes.

A cell's plans are written to its plan file before any of its trials runs, and each verdict is
appended to the :class:`~torchgeom.trials.log.TrialLog` as soon as it is scored, so a sweep
killed at any moment loses only trials not yet logged, which a resume runs. With ``workers >
1`` the solves run in the worker processes too, one per worker at a time, each cell's trials
submitted as soon as its plans are saved; the plans and verdicts are those of one process.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import torch
from tqdm import tqdm

from torchgeom.imitation.multimode import MultiModeSkill
from torchgeom.imitation.options import SolverOptions
from torchgeom.imitation.planning import Plan, plan, save_plans
from torchgeom.robots import Panda
from torchgeom.sim import ObjectSpec, Verdict, run_trial
from torchgeom.trials.log import TrialLog
from torchgeom.trials.setups import TrialSetups

__all__ = ["Cell", "Timing", "execute_plan", "execute_plans", "plan_path", "run_sweep"]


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


@dataclasses.dataclass
class Cell:
    """One object and method to run.

    Attributes:
        spec: the object.
        method: the method's name in the log (e.g. ``"selected"``).
        skill: the skill planned.
        solver: how it is planned.
        setups: the trials still to run.
        plan_file: where their plans are written.
        fields: record fields every trial of the cell logs (task, seed, ...).
    """

    spec: ObjectSpec
    method: str
    skill: MultiModeSkill
    solver: SolverOptions
    setups: TrialSetups
    plan_file: Path
    fields: dict[str, Any]


def execute_plan(spec: ObjectSpec, plans: Plan, row: int, seed: int, record_frames: bool = False) -> Verdict:
    """Run plan ``row`` of ``plans`` in the simulator (a ``solver`` failure, not run, where the
    solver gave no plan); ``seed`` seeds the trial."""
    return run_trial(
        spec, plans.states[row].numpy(), plans.dt, q_start=plans.start[row].numpy(), close_step=plans.close_step,
        object_position=plans.object_position[row].numpy(), object_yaw=float(plans.object_yaw[row]), seed=int(seed),
        solver_reason=None if plans.planned[row] else plans.status[row], record_frames=record_frames,
    )  # fmt: skip


def execute_plans(spec: ObjectSpec, plans: Plan, seeds: Sequence[int], workers: int = 1) -> Iterator[Verdict]:
    """The verdict of every plan of ``plans`` (seeded by ``seeds``), in order, from ``workers``
    simulator processes."""
    jobs = [(spec, plans.select([b]), int(seeds[b])) for b in range(len(plans))]
    if workers <= 1:
        yield from map(_verdict_job, jobs)
        return
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_worker_init) as pool:
        yield from pool.map(_verdict_job, jobs)


def _verdict_job(job: tuple[ObjectSpec, Plan, int]) -> Verdict:
    """The verdict of a one-plan job ``(spec, plans, seed)``."""
    spec, plans, seed = job
    return execute_plan(spec, plans, 0, seed)


def _worker_init() -> None:
    torch.set_num_threads(1)


def _plan_job(job: tuple[MultiModeSkill, SolverOptions, TrialSetups]) -> tuple[Plan, float, float]:
    """One cell's solves (in a worker or here): the plans, their wall and CPU seconds."""
    skill, solver, setups = job
    started, started_cpu = time.perf_counter(), time.process_time()
    plans = plan(skill, Panda(), setups.starts, setups.object_positions, object_yaw=setups.object_yaws, options=solver)
    return plans, time.perf_counter() - started, time.process_time() - started_cpu


def _execute_job(job: tuple[ObjectSpec, Plan, int]) -> tuple[bool, str, dict, float, float]:
    """One trial in a worker: ``(success, reason, details, wall seconds, CPU seconds)``."""
    started, started_cpu = time.perf_counter(), time.process_time()
    verdict = _verdict_job(job)
    details = {k: v for k, v in verdict.details.items() if isinstance(v, (int, float, str, bool, list))}
    return verdict.success, verdict.reason, details, time.perf_counter() - started, time.process_time() - started_cpu


def trial_fields(plans: Plan, row: int) -> dict[str, Any]:
    """What a trial's record says of its plan (JSON-able)."""
    return {
        "solver": plans.status[row], "cost": float(plans.cost[row]), "iterations": int(plans.iterations[row]),
        "warm_start": int(plans.warm_start[row]), "mode": int(plans.mode[row]),
        "mode_costs": [float(c) if math.isfinite(c) else None for c in plans.mode_costs[row].tolist()],  # None: no plan
    }  # fmt: skip


def run_sweep(cells: list[Cell], log: TrialLog, workers: int = 1, timing: Timing | None = None,
              on_record: Callable[[dict], None] | None = None) -> Timing:  # fmt: skip
    """Plan and execute every cell's trials, logging each verdict as it finishes (a progress
    bar shows the running success); returns the time spent (added to ``timing`` if given).
    A record holds the cell's ``fields``, ``method``, ``trial``, ``id``, the plan's
    (:func:`trial_fields`), the plan file (relative to the log's folder), the verdict and the
    seconds spent; ``on_record`` sees each record after it is logged."""
    timing = Timing() if timing is None else timing
    bar = tqdm(total=sum(len(c.setups) for c in cells), desc="trials", unit="trial")
    wins = done = 0
    pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_worker_init) if workers > 1 else None
    pending: dict = {}  # future -> ("plan", cell) or ("trial", the trial's record fields)

    def planned(cell: Cell, outcome: tuple[Plan, float, float]) -> None:
        """Save a cell's plans, then run (or submit) its trials."""
        plans, seconds, cpu = outcome
        timing.planning += seconds
        timing.planning_cpu += cpu
        save_plans(cell.plan_file, plans, cell.setups.trials, cell.setups.seeds)
        name = cell.spec.name
        for j, i in enumerate(cell.setups.trials.tolist()):
            fields = {
                **cell.fields, "method": cell.method, "trial": i, "id": f"{name}/{cell.method}/{i}", **trial_fields(plans, j),
                "plan_file": str(cell.plan_file.relative_to(log.folder)), "plan_seconds": seconds / len(cell.setups),
            }  # fmt: skip
            job = (cell.spec, plans.select([j]), int(cell.setups.seeds[j]))
            if pool is None:
                record(fields, _execute_job(job))
            else:
                pending[pool.submit(_execute_job, job)] = ("trial", fields)

    def record(fields: dict, outcome: tuple) -> None:
        nonlocal wins, done
        success, reason, details, sim_seconds, sim_cpu = outcome
        timing.simulation += sim_seconds
        timing.simulation_cpu += sim_cpu
        entry = {**fields, "success": success, "reason": reason, "sim_seconds": sim_seconds,
                 "sim_cpu_seconds": sim_cpu, "details": details}  # fmt: skip
        log.append(entry)
        if on_record is not None:
            on_record(entry)
        wins += success
        done += 1
        bar.set_postfix_str(f"success {wins}/{done} ({100 * wins / done:.0f}%)")
        bar.update()

    def submit_plan(queue: list[Cell]) -> None:
        """Plan the next cell of ``queue`` here, or submit its solve to the pool."""
        cell = queue.pop(0)
        job = (cell.skill, cell.solver, cell.setups)
        if pool is None:
            bar.set_description(f"{cell.spec.name} {cell.method}: planning {len(cell.setups)}")
            planned(cell, _plan_job(job))
        else:
            pending[pool.submit(_plan_job, job)] = ("plan", cell)

    queue = [c for c in cells if len(c.setups)]
    try:
        if pool is None:
            while queue:
                submit_plan(queue)
            return timing
        # One solve per worker in flight: each finished solve queues its trials and then the
        # next solve behind them, so solves and trials interleave and verdicts come early.
        for _ in range(min(workers, len(queue))):
            submit_plan(queue)
        bar.set_description(f"{workers} workers")
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                kind, what = pending.pop(future)
                if kind == "plan":
                    planned(what, future.result())
                    if queue:
                        submit_plan(queue)
                else:
                    record(what, future.result())
        return timing
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
