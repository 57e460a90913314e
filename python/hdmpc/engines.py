"""Where a sweep's runs execute: the one seam between a sweep (Monte-Carlo seeds, fault rates,
ring sizes) and the engine that runs its independent runs.

`Engine.map_runs(fn, tasks, labels, on_done)` calls `fn(*task)` for every task, calls
`on_done(result)` as each run finishes (in the order they finish: progress bars) and returns the
results in task order, so a sweep's numbers do not depend on the engine or on the finishing
order. Two engines:

- `LocalPool(workers)`: in this process (1 worker) or in a local process pool;
- `RayEngine(address, workers)`: Ray tasks, on a local Ray instance it starts and shuts down, or
  on an existing cluster (`address`). Ray is imported only when this engine is made.

Failures (both engines; `LostRunsError` names the runs):

- A run that raises propagates its exception unchanged; it is not re-run (runs are
  deterministic: it would raise again).
- Ray: a run whose worker process dies (killed, out of memory, node lost) is re-run once on a
  fresh worker (Ray's `max_retries=1`, system failures only; a run is a deterministic function
  of its task, so the re-run gives the same numbers). Lost a second time, the sweep stops with
  `LostRunsError` naming the run; the runs still in flight are cancelled. A run still unfinished
  `run_timeout_s` after its submission is cancelled and named the same way (at most `workers`
  runs are in flight, so a run starts when it is submitted while the cluster has the CPUs).
  Every wait on Ray has a timeout.
- Local pool: a dead worker process breaks the pool; the sweep stops with `LostRunsError` naming the
  runs that were in flight (a shared pool cannot tell which of them died; with
  `fresh_process=True` each run has its own process and exactly that run is named). No re-run.

The agents of a distributed controller are not tasks of this seam: they talk through
`comm.Channel` within one run, in one process or on Ray actors (`transport.RayAgents`).
"""

from __future__ import annotations

import multiprocessing
import os
import socket
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Optional, TypeVar

from ._validate import positive_int

R = TypeVar("R")

RAY_INSTALL_HINT = 'Ray is not installed: pip install "hdmpc[ray]" (or pip install ".[ray]" in a clone)'
RUN_TIMEOUT_S = 3600.0
"""Default longest run on Ray, s (the M = 1000 ring's slowest scheme takes minutes)."""
POLL_S = 1.0
"""Longest single wait on Ray, s: the loop checks the runs' deadlines at least this often."""
GET_TIMEOUT_S = 120.0
"""Longest wait for a finished run's result to arrive from its node, s."""
CONNECT_TIMEOUT_S = 10.0
"""Longest wait for a cluster's address to accept a connection, s (`ray.init` itself retries an
unreachable address for minutes)."""


class EngineError(RuntimeError):
    """An engine could not run a sweep (not installed, unreachable cluster)."""


class LostRunsError(EngineError):
    """Runs of a sweep were lost (their worker died or they timed out); `labels` names them."""

    def __init__(self, message: str, labels: Sequence[str]) -> None:
        super().__init__(message)
        self.labels = list(labels)


@dataclass(frozen=True)
class BackendInfo:
    """What ran a sweep, for `results.json`."""

    name: str
    """"inprocess" (this machine: this process or a local pool) or "ray"."""
    workers: int
    """Runs executed at once."""
    worker_pids: list[int]
    """Process ids that executed runs (on a cluster, each on its own node)."""
    address: Optional[str]
    """Ray's cluster (GCS) address; None for the local pool."""
    hosts: str = "runs"
    """What the workers executed: a sweep's "runs", or the "agents" of each closed loop
    (`transport.RayAgents`; in-process, the one process hosts them all)."""

    def to_json_dict(self) -> dict[str, object]:
        return {"name": self.name, "workers": self.workers, "worker_pids": self.worker_pids,
                "address": self.address, "hosts": self.hosts}


def _call(fn: Callable[..., R], task: tuple[Any, ...]) -> tuple[int, R]:
    """`fn(*task)` with the id of the process that ran it."""
    return os.getpid(), fn(*task)


class Engine(ABC):
    """Runs a sweep's independent runs; a context manager (it may hold a Ray session)."""

    name: str

    def __init__(self, workers: int) -> None:
        self.workers = positive_int("workers", workers)
        self._pids: set[int] = set()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, kind: Optional[type[BaseException]], exc: Optional[BaseException],
                 tb: Optional[TracebackType]) -> None:
        self.close()

    @abstractmethod
    def close(self) -> None:
        """Releases what the engine started."""

    def info(self) -> BackendInfo:
        """The engine and every worker process that has run a task so far."""
        return BackendInfo(self.name, self.workers, sorted(self._pids), self._address())

    def _address(self) -> Optional[str]:
        return None

    def map_runs(
        self,
        fn: Callable[..., R],
        tasks: Sequence[tuple[Any, ...]],
        labels: Optional[Sequence[str]] = None,
        on_done: Optional[Callable[[R], None]] = None,
        fresh_process: bool = False,
    ) -> list[R]:
        """`[fn(*task) for task in tasks]`, run by the engine; `on_done(result)` as each finishes.
        `labels` name the runs in errors (default "run I"); `fresh_process=True` runs each task
        in a process of its own (peak memory per run). `fn` and the tasks must be picklable."""
        labels = [f"run {i}" for i in range(len(tasks))] if labels is None else list(labels)
        if len(labels) != len(tasks):
            raise ValueError(f"labels: expected {len(tasks)} (one per task), got {len(labels)}")
        results: dict[int, R] = {}

        def finish(index: int, pid: int, result: R) -> None:
            self._pids.add(pid)
            results[index] = result
            if on_done is not None:
                on_done(result)

        self._run(fn, tasks, labels, finish, fresh_process)
        return [results[i] for i in range(len(tasks))]

    @abstractmethod
    def _run(self, fn: Callable[..., R], tasks: Sequence[tuple[Any, ...]], labels: list[str],
             finish: Callable[[int, int, R], None], fresh_process: bool) -> None:
        """Runs every task, calling `finish(index, pid, result)` as each one ends."""


def _lost(what: str, labels: Sequence[str], finished: int, total: int) -> LostRunsError:
    text = f"{what}: {', '.join(labels)}; {finished} of {total} runs had finished, the sweep is stopped"
    return LostRunsError(text, labels)


class LocalPool(Engine):
    """This machine: one worker runs the tasks in this process, more a process pool of that
    size (`concurrent.futures.ProcessPoolExecutor`)."""

    name = "inprocess"

    def close(self) -> None:
        """Nothing to release: a pool lives within one `map_runs`."""

    def _run(self, fn: Callable[..., R], tasks: Sequence[tuple[Any, ...]], labels: list[str],
             finish: Callable[[int, int, R], None], fresh_process: bool) -> None:
        if self.workers == 1 and not fresh_process:
            for i, task in enumerate(tasks):
                finish(i, *_call(fn, task))
            return
        spawn = multiprocessing.get_context("spawn")
        shared = None if fresh_process else ProcessPoolExecutor(max_workers=self.workers)
        queue = deque(range(len(tasks)))
        running: dict[Future[tuple[int, R]], tuple[int, ProcessPoolExecutor]] = {}
        finished = 0
        try:
            while queue or running:
                while queue and len(running) < self.workers:
                    i = queue.popleft()
                    pool = shared or ProcessPoolExecutor(max_workers=1, mp_context=spawn)
                    running[pool.submit(_call, fn, tasks[i])] = (i, pool)
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    i, pool = running.pop(future)
                    if pool is not shared:
                        pool.shutdown()
                    try:
                        pid, result = future.result()
                    except BrokenProcessPool:
                        others = [] if fresh_process else [j for j, _ in running.values()]
                        lost = [labels[j] for j in (i, *others)]
                        raise _lost("a worker process died; lost", lost, finished, len(tasks)) from None
                    finish(i, pid, result)
                    finished += 1
        finally:
            for _, pool in running.values():
                if pool is not shared:
                    pool.shutdown(cancel_futures=True)
            if shared is not None:
                shared.shutdown(cancel_futures=True)


def _probe(address: str) -> None:
    """Raises EngineError unless `address` ("host:port", "ray://host:port"; others are left to
    Ray, e.g. "auto") accepts a TCP connection within CONNECT_TIMEOUT_S."""
    host, _, port = address.split("://", 1)[-1].rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise EngineError(f"no Ray cluster reachable at {address} ({reason})") from None


def ray_session(address: Optional[str], cpus: Optional[int]) -> tuple[Any, bool]:
    """Ray, initialised, and whether this call started it. A session already open in this
    process is used as it is; otherwise `address` is joined (probed first, `_probe`) or, without
    one, a local instance of `cpus` CPUs (default the machine's) is started. EngineError when
    Ray is not installed or the cluster is unreachable."""
    try:
        import ray
    except ImportError:
        raise EngineError(RAY_INSTALL_HINT) from None
    if ray.is_initialized():
        return ray, False
    if address:
        _probe(address)
    # "local": a new instance even where `ray start` left one running on this machine.
    options: dict[str, Any] = {"address": address} if address else {"address": "local", "num_cpus": cpus}
    try:
        ray.init(**options, ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
    except ConnectionError as exc:
        detail = " ".join(str(exc).split())
        raise EngineError(f"no Ray cluster reachable at {address} ({detail})") from None
    return ray, True


def ray_address(ray: Any) -> Optional[str]:
    """The open session's cluster (GCS) address, or None."""
    return str(ray.get_runtime_context().gcs_address) if ray.is_initialized() else None


class RayEngine(Engine):
    """Ray tasks, one CPU each, at most `workers` in flight. Without `address`, starts a local
    Ray instance (`workers` CPUs, default the machine's) and shuts it down on `close`; with it,
    joins that cluster (`workers` defaults to the cluster's CPUs) and leaves it running. A Ray
    session already open in this process is used as it is."""

    name = "ray"

    def __init__(self, address: Optional[str] = None, workers: Optional[int] = None,
                 run_timeout_s: float = RUN_TIMEOUT_S) -> None:
        if workers is not None:
            positive_int("workers", workers)
        if not run_timeout_s > 0:
            raise ValueError(f"run_timeout_s: expected a time > 0 s, got {run_timeout_s}")
        ray, self._started = ray_session(address, workers)
        self._ray = ray
        self.run_timeout_s = float(run_timeout_s)
        super().__init__(workers or max(1, int(ray.cluster_resources().get("CPU", 1))))
        # Ray's remote functions: a worker kept for many runs, or one that exits after its run.
        self._shared: Any = ray.remote(num_cpus=1, max_retries=1)(_call)
        self._fresh: Any = ray.remote(num_cpus=1, max_retries=1, max_calls=1)(_call)

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()

    def _address(self) -> Optional[str]:
        return ray_address(self._ray)

    def _run(self, fn: Callable[..., R], tasks: Sequence[tuple[Any, ...]], labels: list[str],
             finish: Callable[[int, int, R], None], fresh_process: bool) -> None:
        ray = self._ray
        remote = self._fresh if fresh_process else self._shared
        queue = deque(range(len(tasks)))
        running: dict[Any, tuple[int, float]] = {}  # ObjectRef → (task index, deadline)
        finished = 0
        try:
            while queue or running:
                while queue and len(running) < self.workers:
                    i = queue.popleft()
                    running[remote.remote(fn, tasks[i])] = (i, time.monotonic() + self.run_timeout_s)
                first_deadline = min(deadline for _, deadline in running.values())
                timeout = min(POLL_S, max(0.0, first_deadline - time.monotonic()))
                ready, _ = ray.wait(list(running), num_returns=1, timeout=timeout)
                for ref in ready:
                    i, _ = running.pop(ref)
                    try:
                        pid, result = ray.get(ref, timeout=GET_TIMEOUT_S)
                    except ray.exceptions.RayTaskError:
                        raise  # the run itself raised: its own exception, as in the local pool
                    except ray.exceptions.RayError as exc:
                        what = f"run lost on Ray ({type(exc).__name__}; a dead worker's run is re-run once)"
                        raise _lost(what, [labels[i]], finished, len(tasks)) from None
                    finish(i, pid, result)
                    finished += 1
                now = time.monotonic()
                late = [labels[i] for i, deadline in running.values() if deadline <= now]
                if late:
                    raise _lost(f"unfinished after {self.run_timeout_s:g} s", late, finished, len(tasks))
        finally:
            for ref in running:
                ray.cancel(ref, force=True)
