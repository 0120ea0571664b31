"""Trials of a skill in the simulator: their set-ups, the resumable log, the sweep and where it runs;
closed-loop trials under perturbations (:mod:`~torchgeom.trials.closed_loop`)."""

from torchgeom.executors import (
    EXECUTORS,
    Executor,
    ExecutorOptions,
    ProcessExecutor,
    SerialExecutor,
    add_executor_arguments,
    executor_options,
)
from torchgeom.trials.closed_loop import PERTURBATIONS, ClosedLoopCell, TrialConditions, estimates
from torchgeom.trials.executor import (
    Cell,
    SimCell,
    Timing,
    TrialJob,
    execute_plan,
    execute_plans,
    panda_setups,
    plan_path,
    run_sweep,
    sim_fingerprint,
    verdict_outcome,
)
from torchgeom.trials.log import TrialLog, cell_text, fingerprint, print_summary, select, tally, versions
from torchgeom.trials.setups import (
    TrialSetups,
    draw_setups,
    nested_subset,
    trial_entropy,
    trial_generator,
    trial_seed,
)

__all__ = [
    "Cell",
    "SimCell",
    "TrialJob",
    "Timing",
    "execute_plan",
    "execute_plans",
    "panda_setups",
    "verdict_outcome",
    "ClosedLoopCell",
    "TrialConditions",
    "PERTURBATIONS",
    "estimates",
    "plan_path",
    "run_sweep",
    "sim_fingerprint",
    "EXECUTORS",
    "Executor",
    "ExecutorOptions",
    "ProcessExecutor",
    "SerialExecutor",
    "add_executor_arguments",
    "executor_options",
    "TrialLog",
    "fingerprint",
    "print_summary",
    "tally",
    "select",
    "cell_text",
    "versions",
    "TrialSetups",
    "draw_setups",
    "nested_subset",
    "trial_entropy",
    "trial_generator",
    "trial_seed",
]
