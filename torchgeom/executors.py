"""Where a sweep's jobs run: one small interface (:class:`Executor`), three implementations.

A job is ``function(argument)``, the function module-level (so that it pickles, by reference)
and the argument picklable. :func:`~torchgeom.trials.run_sweep` and
:func:`~torchgeom.trials.execute_plans` submit jobs and take each result as it finishes, and
so run the same loop in this process (:class:`SerialExecutor`), in local worker processes
(:class:`ProcessExecutor`) or on a Ray cluster (:class:`torchgeom.trials.ray_executor.RayExecutor`,
imported only when asked for: the base install does not need Ray). A job's result does not
depend on where it ran; every worker keeps torch on one thread (:func:`worker_init`) and its
own simulator between jobs (``torchgeom.sim.execute``'s module-level scene).

:class:`ExecutorOptions` names one of them (the command line's ``--executor``, ``--workers``
and ``--ray-address``: :func:`add_executor_arguments`, :func:`executor_options`) and opens it.
The module is outside :mod:`torchgeom.trials` so that the command line adds these options
without importing the simulator.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Any, Protocol

import torch

from torchgeom import checks

__all__ = [
    "EXECUTORS",
    "Executor",
    "ExecutorOptions",
    "ProcessExecutor",
    "SerialExecutor",
    "add_executor_arguments",
    "executor_options",
    "ordered",
    "worker_init",
]

#: The executors ``--executor`` chooses from.
EXECUTORS = ("local", "ray")


def worker_init() -> None:
    """Set up a worker process: torch on one thread (each worker runs one job at a time, and
    the workers together take the machine's cores)."""
    torch.set_num_threads(1)


class Executor(Protocol):
    """Runs submitted jobs, ``workers`` at a time, and hands back each result as it finishes."""

    workers: int  #: jobs that run at once

    def submit(self, function: Callable[[Any], Any], argument: Any) -> int:
        """Queue the job ``function(argument)``; returns its ticket (0, 1, ... in submission order)."""

    def next_done(self) -> tuple[int, Any]:
        """Wait for a submitted job to finish: its ticket and its result (its exception is
        raised here). Only while some job is submitted and not yet handed back."""

    def close(self) -> None:
        """Drop the jobs not yet handed back and release the workers."""


class SerialExecutor:
    """Every job in this process, in submission order, when its result is asked for (so a
    sweep runs exactly as a plain loop would, with the caller's torch threads)."""

    workers = 1

    def __init__(self) -> None:
        self._queue: deque[tuple[int, Callable[[Any], Any], Any]] = deque()
        self._tickets = itertools.count()

    def submit(self, function: Callable[[Any], Any], argument: Any) -> int:
        ticket = next(self._tickets)
        self._queue.append((ticket, function, argument))
        return ticket

    def next_done(self) -> tuple[int, Any]:
        ticket, function, argument = self._queue.popleft()
        return ticket, function(argument)

    def close(self) -> None:
        self._queue.clear()


class ProcessExecutor:
    """Jobs in ``workers`` local processes (spawned, so that no parent's simulator or torch
    state is inherited). A worker that dies breaks the pool: the sweep stops with
    ``BrokenProcessPool`` and a rerun resumes it."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=worker_init)
        self._futures: dict[Future, int] = {}
        self._tickets = itertools.count()

    def submit(self, function: Callable[[Any], Any], argument: Any) -> int:
        ticket = next(self._tickets)
        self._futures[self._pool.submit(function, argument)] = ticket
        return ticket

    def next_done(self) -> tuple[int, Any]:
        finished, _ = wait(self._futures, return_when=FIRST_COMPLETED)
        future = next(iter(finished))
        return self._futures.pop(future), future.result()

    def close(self) -> None:
        self._futures.clear()
        self._pool.shutdown(cancel_futures=True)


def ordered(executor: Executor, function: Callable[[Any], Any], arguments: Iterable[Any]) -> Iterator[Any]:
    """``function(a)`` for every ``a`` of ``arguments``, run by ``executor``, yielded in their order."""
    tickets = [executor.submit(function, a) for a in arguments]
    early: dict[int, Any] = {}
    for ticket in tickets:
        while ticket not in early:
            done, result = executor.next_done()
            early[done] = result
        yield early.pop(ticket)


@dataclasses.dataclass(frozen=True)
class ExecutorOptions:
    """Where a sweep runs (none of it changes a result, so none of it is in a log's fingerprint).

    Attributes:
        executor: ``"local"`` (this machine) or ``"ray"`` (a Ray cluster).
        workers: jobs at once: local processes (1: this process, no pool) or Ray actors (one
            CPU each).
        ray_address: the Ray head to connect to (``host:port``, ``ray://host:port`` or
            ``auto``); ``None`` starts a local Ray instance (or joins ``RAY_ADDRESS``).
    """

    executor: str = "local"
    workers: int = 1
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"--executor: got {self.executor!r}; choose from {', '.join(EXECUTORS)}")
        checks.check_int("--workers", self.workers, 1)
        if self.ray_address is not None and self.executor != "ray":
            raise ValueError(f"--ray-address {self.ray_address}: only with --executor ray")

    def open(self) -> Executor:
        """A started executor (the caller closes it)."""
        if self.executor == "ray":
            from torchgeom.trials.ray_executor import RayExecutor  # Ray only when asked for

            return RayExecutor(self.workers, self.ray_address, worker_init)
        return SerialExecutor() if self.workers == 1 else ProcessExecutor(self.workers)


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--executor`` and ``--ray-address`` to ``parser`` (which has its own ``--workers``)."""
    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help="where the solves and trials run: local (default: --workers processes here) or ray "
        "(--workers actors on a Ray cluster; pip install 'torchgeom[ray]'; docs/cluster.md)",
    )
    parser.add_argument(
        "--ray-address",
        metavar="ADDRESS",
        help="with --executor ray: the head's address (host:port, as `ray start --head` prints; "
        "default: a Ray instance on this machine)",
    )


def executor_options(args: argparse.Namespace) -> ExecutorOptions:
    """The :class:`ExecutorOptions` of parsed ``--executor``, ``--workers`` and ``--ray-address``
    (errors name the option); with ``--executor ray`` connected to the cluster now, so that a
    wrong address fails before any work is done (:func:`torchgeom.trials.ray_executor.connect`)."""
    options = ExecutorOptions(args.executor, args.workers, args.ray_address)
    if options.executor == "ray":
        from torchgeom.trials.ray_executor import connect

        connect(options.ray_address)
    return options
