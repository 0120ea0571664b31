"""Jobs on a Ray cluster: :class:`RayExecutor`, the :class:`~torchgeom.executors.Executor` of
``--executor ray`` (imported only then; ``pip install 'torchgeom[ray]'``).

The jobs run on ``workers`` actors of one CPU each, each a long-lived process like a local
pool worker: torch on one thread, its own PyBullet client (``torchgeom.sim.execute``'s scene)
kept from one trial to the next. The driver hands a job to an idle actor only, so a long solve
never holds up the trials queued behind it. An actor that dies (its node lost, its process
killed) is restarted and the job it was running is run again, :data:`RETRIES` times at most;
the trial log is written by the driver alone, from the results it receives, so a retried trial
is logged once. A job's function travels by reference (its module must import on the
workers: ``torchgeom`` installed there, and for the experiments the source tree, see
docs/cluster.md); its argument (cells, plans, object specs) by value.
"""

from __future__ import annotations

import socket
from collections import deque
from collections.abc import Callable
from types import ModuleType
from typing import Any

__all__ = ["CONNECT_TIMEOUT", "RETRIES", "RayExecutor", "connect"]

#: Restarts of a dead actor, each running again the job it held; one more death fails the sweep
#: (a rerun resumes it).
RETRIES = 3
#: Seconds to wait for the head's port to answer before ``ray.init`` is tried (Ray itself
#: retries an unreachable head for minutes).
CONNECT_TIMEOUT = 10.0
INSTALL = "pip install 'torchgeom[ray]' (or pip install 'ray>=2.61')"


def _ray() -> ModuleType:
    try:
        import ray
    except ImportError:
        raise ImportError(f"--executor ray needs Ray, which is not installed: {INSTALL}") from None
    return ray


def _probe(address: str) -> None:
    """Raise ``ValueError`` naming ``--ray-address`` unless a TCP connection to ``address``
    (``[ray://]host:port``) opens within :data:`CONNECT_TIMEOUT` seconds."""
    host, colon, port = address.removeprefix("ray://").rpartition(":")
    if not colon or not host or not port.isdigit():
        raise ValueError(f"--ray-address: got {address!r}; give host:port (as `ray start --head` prints), or auto")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as error:
        raise ValueError(
            f"--ray-address {address}: no Ray head answers there ({error}); start one with "
            "`ray start --head` and pass the address it prints"
        ) from None


def connect(address: str | None) -> ModuleType:
    """Ray, connected: to the instance this process already joined (``ray.init`` by the caller),
    else to the head at ``address``, else (``None``) to a new local instance. Returns the module.

    Raises:
        ValueError: nothing answers at ``address``, or Ray refuses the connection.
    """
    ray = _ray()
    if ray.is_initialized():
        return ray
    if address not in (None, "auto", "local"):
        _probe(address)
    try:
        ray.init(address=address, include_dashboard=False)
    except ConnectionError as error:  # also Ray's AuthenticationError
        raise ValueError(f"--ray-address {address}: {error}") from None
    return ray


class _Worker:
    """One actor: a worker process that runs jobs one at a time, set up by ``initializer()``."""

    def __init__(self, initializer: Callable[[], None]) -> None:
        initializer()

    def run(self, function: Callable[[Any], Any], argument: Any) -> Any:
        return function(argument)


class RayExecutor:
    """Jobs on ``workers`` Ray actors, each holding one CPU of the cluster.

    Args:
        workers: actors (at most the cluster's CPUs: an actor beyond them would wait forever).
        address: see :func:`connect`.
        initializer: run by each actor when it starts (and restarts), as a process pool's.
    """

    def __init__(self, workers: int, address: str | None, initializer: Callable[[], None]) -> None:
        self._ray = ray = connect(address)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if workers > cpus:
            raise ValueError(f"--workers {workers}: the Ray cluster has {cpus} CPUs; give at most {cpus}")
        actor = ray.remote(num_cpus=1, max_restarts=RETRIES, max_task_retries=RETRIES)(_Worker)
        self.workers = workers
        self._actors = [actor.remote(initializer) for _ in range(workers)]
        self._idle = list(self._actors)
        self._backlog: deque[tuple[int, Callable[[Any], Any], Any]] = deque()
        self._running: dict[Any, tuple[int, Any]] = {}  # ObjectRef -> (ticket, actor)
        self._tickets = 0

    def submit(self, function: Callable[[Any], Any], argument: Any) -> int:
        ticket, self._tickets = self._tickets, self._tickets + 1
        self._backlog.append((ticket, function, argument))
        self._dispatch()
        return ticket

    def _dispatch(self) -> None:
        while self._idle and self._backlog:
            ticket, function, argument = self._backlog.popleft()
            actor = self._idle.pop()
            self._running[actor.run.remote(function, argument)] = (ticket, actor)

    def next_done(self) -> tuple[int, Any]:
        (ref,), _ = self._ray.wait(list(self._running), num_returns=1)
        ticket, actor = self._running.pop(ref)
        self._idle.append(actor)
        self._dispatch()
        return ticket, self._ray.get(ref)

    def close(self) -> None:
        self._backlog.clear()
        self._running.clear()
        for actor in self._actors:
            self._ray.kill(actor, no_restart=True)
        self._actors = self._idle = []
