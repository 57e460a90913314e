"""The channel's second back-end: a distributed controller's agents in W processes (Ray actors).

Placement. The agents, in the partition's order, are cut into W contiguous shards of sizes
differing by at most one (`shard_names`); shard k lives in actor k. Every actor builds the same
controller (same class, design, tuning and options: a scheme's objects hold Rust solvers, which
are built where they run, not shipped) and runs the same `compute` — the scheme's algorithm box,
unchanged — but a communication round runs only its own shard's items (`Shard.round`). The
channel's services (the target layer above the agents) live in shard 0.

Routing (`shards.ShardChannel`, below both this module and the distributed controller): a
message is counted and exposed to faults by the sender's process, held until the round's
barrier and delivered in the order one process would have used, so a run gives the same
numbers, bit for bit, on either back-end.

Collective results. Everything the control flow of `compute` decides on (the phases' results:
mismatches, residuals, steps; the messages lost in the sample) reaches every actor at the
barrier, so every actor takes the same branch: the driver only starts samples, applies the
inputs to the plant and gathers the counts (`ShardedController`).

Failures (`AgentsLostError`). No wait is unbounded: an actor waits at most `round_timeout_s`
for its peers at a barrier, the driver at most `call_timeout_s` for a call (a sample, a report,
the start). An actor whose process dies (Ray reports it within about a second), or that stays
silent at a barrier past its peers' timeout, ends the run with an error naming its agents; the
other actors are told to stop. The lost agents are not turned into an outage: the interrupted
sample is half done in the surviving processes, and resuming would need every actor to
checkpoint its agents each sample and roll the sample back.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import replace
from types import TracebackType
from typing import Any, Optional, TypeGuard

import numpy as np

from ._validate import FloatArray, positive_float, positive_int
from .comm import Faults
from .controllers.base import Controller, ControllerReport, MpcTuning, PlantDesign, Tally
from .controllers.distributed import DistributedController
from .engines import BackendInfo, EngineError, ray_address, ray_session
from .shards import (
    ROUND_TIMEOUT_S,
    SERVICE_SHARD,
    Mailbox,
    Packet,
    PeerSilentError,
    Send,
    Shard,
    shard_names,
)

CALL_TIMEOUT_S = 3600.0
"""Default longest wait of the driver for one call on the actors (a sample, a report, the
start), s."""


POLL_S = 1.0
"""Longest single wait of the driver on Ray, s: it notices a dead actor at least this often."""


def shard_label(names: Sequence[str]) -> str:
    """A shard's agents in one line: all of them, or the first two and the last."""
    if len(names) <= 4:
        return ", ".join(names)
    return f"{names[0]}, {names[1]}, …, {names[-1]} ({len(names)} agents)"


class ShardHost:
    """The body of one Ray actor: a controller with shard `index` of its agents."""

    def __init__(self) -> None:
        self.mailbox = Mailbox()

    def build(self, index: int, shards: list[list[str]], cls: type[DistributedController],
              design: PlantDesign, tuning: MpcTuning, options: dict[str, Any], timeout_s: float) -> int:
        """Builds the controller and keeps shard `index`; returns this process's id."""
        self.shard = Shard(index, shards, self.mailbox, timeout_s)
        self.controller = cls(design, tuning, **options)
        self.controller.host(self.shard)
        return os.getpid()

    def connect(self, actors: list[Any]) -> None:
        def sender(actor: Any) -> Send:
            return lambda round_, index, packet: actor.deliver.remote(round_, index, packet)

        self.shard.connect({k: sender(a) for k, a in enumerate(actors)})

    def deliver(self, round_: int, sender: int, packet: Packet) -> None:
        self.mailbox.deliver(round_, sender, packet)

    def abort(self, reason: str) -> None:
        self.mailbox.abort(reason)

    def step(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        return self.controller.step(y, setpoint)

    def set_faults(self, faults: Faults) -> None:
        self.controller.set_faults(faults)

    def reset(self) -> None:
        self.controller.reset()

    def summary(self) -> tuple[Tally, dict[str, int], list[int], dict[str, object]]:
        """This shard's counts, and (the same in every shard but for the services' counts, which
        shard 0 holds) the events, iterations and design summary."""
        c = self.controller
        events = c.events()  # a collective: every shard computes it at once
        return Tally.of(c.problems(), c.channel), events, list(c.iterations), c.design_summary()


class AgentsLostError(EngineError):
    """Agents hosted by another process were lost (it died or stayed silent); `agents` names
    them."""

    def __init__(self, message: str, agents: Sequence[str]) -> None:
        super().__init__(message)
        self.agents = list(agents)


class RayAgents:
    """Ray actors for the agents of distributed controllers: `build` makes a controller whose
    agents run on `workers` actors (one CPU each), one closed loop at a time. Without `address`
    a local Ray instance of `workers` CPUs is started and shut down on `close`; with it, that
    cluster is joined and left running (a session already open in this process is used as it
    is). `round_timeout_s` bounds an actor's wait at a barrier, `call_timeout_s` the driver's
    for a sample (`transport` module doc)."""

    name = "ray"

    def __init__(self, workers: int, address: Optional[str] = None, round_timeout_s: float = ROUND_TIMEOUT_S,
                 call_timeout_s: float = CALL_TIMEOUT_S) -> None:
        self.workers = positive_int("workers", workers)
        self.timeouts = (positive_float("round_timeout_s", round_timeout_s),
                         positive_float("call_timeout_s", call_timeout_s))
        self._ray, self._started = ray_session(address, workers)
        self._pids: set[int] = set()

    def __enter__(self) -> RayAgents:
        return self

    def __exit__(self, kind: Optional[type[BaseException]], exc: Optional[BaseException],
                 tb: Optional[TracebackType]) -> None:
        self.close()

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()

    @staticmethod
    def hosts(cls: type[Controller]) -> TypeGuard[type[DistributedController]]:
        """Whether `build` places the agents of `cls` on actors: the distributed schemes, whose
        agents talk through the channel only (not the centralized baseline over agents, nor
        controllers without agents on a channel)."""
        return issubclass(cls, DistributedController) and cls.placeable

    def build(self, cls: type[Controller], design: PlantDesign, tuning: MpcTuning,
              **options: Any) -> Controller:
        """`cls(design, tuning, **options)` with its agents on the actors (`hosts`); a controller
        that has none to place, or cannot place them for `design`, is built in this process."""
        if not (self.hosts(cls) and cls.placeable_on(design)):
            return cls(design, tuning, **options)
        controller = ShardedController(self._ray, cls, design, tuning, options, self.workers, *self.timeouts)
        self._pids.update(controller.pids)
        return controller

    def info(self) -> BackendInfo:
        """The back-end, and every actor process that hosted agents so far."""
        return BackendInfo(self.name, self.workers, sorted(self._pids), ray_address(self._ray), "agents")


class ShardedController(Controller):
    """A distributed controller whose agents run on Ray actors (`RayAgents.build`): the driver's
    side. `step` starts a sample on every actor and returns the plant input; `report` gathers
    the counts. Once a call has failed the controller is spent (`close` it)."""

    def __init__(self, ray: Any, cls: type[DistributedController], design: PlantDesign,
                 tuning: MpcTuning, options: dict[str, Any], workers: int, round_timeout_s: float,
                 call_timeout_s: float) -> None:
        if design.partition is None:
            raise ValueError(f"design.partition: {cls.name} needs a partition into agents")
        names = [s.name for s in design.partition.subsystems]
        self.shards = shard_names(names, workers)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < workers:
            raise EngineError(f"workers: {workers} actors of one CPU each, but the Ray cluster has "
                              f"{cpus} CPUs")
        # The driver's channel carries nothing: it checks fault models before they are sent.
        super().__init__(design, tuning, agents=names)
        self.name = cls.name  # type: ignore[misc]  # the hosted scheme's, per instance
        self._ray, self.round_timeout_s, self.call_timeout_s = ray, round_timeout_s, call_timeout_s
        self._spent: Optional[str] = None
        host = ray.remote(num_cpus=1, max_concurrency=2, max_restarts=0)(ShardHost)
        self.actors = [host.remote() for _ in self.shards]
        try:
            self.pids: list[int] = self._call("start", [
                a.build.remote(k, self.shards, cls, design, tuning, options, round_timeout_s)
                for k, a in enumerate(self.actors)])
            self._call("start", [a.connect.remote(self.actors) for a in self.actors])
        except BaseException:
            self.close()
            raise

    def _call(self, what: str, refs: list[Any]) -> list[Any]:
        """The actors' results of one call (a ref per actor); on the first failure every actor
        is told to stop and the controller is spent."""
        ray = self._ray
        if self._spent is not None:
            raise RuntimeError(f"controller: spent by an earlier failure ({self._spent}); build a new one")
        index = {ref: k for k, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        deadline = time.monotonic() + self.call_timeout_s
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                silent = [index[r] for r in pending]
                raise self._fail(f"{what}: no answer within {self.call_timeout_s:g} s", silent)
            ready, pending = ray.wait(pending, num_returns=1, timeout=min(POLL_S, left))
            for ref in ready:
                k = index[ref]
                try:
                    results[k] = ray.get(ref, timeout=self.call_timeout_s)
                except ray.exceptions.RayActorError:
                    raise self._fail(f"{what}: their Ray worker died", [k]) from None
                except ray.exceptions.RayTaskError as exc:
                    if isinstance(exc.cause, PeerSilentError):
                        what = f"{what}: silent at a barrier for {self.round_timeout_s:g} s"
                        raise self._fail(what, exc.cause.shards) from None
                    self._fail(f"{what}: {type(exc.cause).__name__} in shard {k}", [])
                    raise  # the scheme's own exception (a RayTaskError is also one of its class)
        return results

    def _fail(self, what: str, shards: Sequence[int]) -> AgentsLostError:
        """Stops every actor; the error naming the agents of `shards`."""
        lost = [name for k in shards for name in self.shards[k]]
        message = f"agents {shard_label(lost)} lost ({what}); the run is stopped" if lost else what
        self._spent = message
        for actor in self.actors:
            actor.abort.remote(message)
        return AgentsLostError(message, lost)

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        """One sample on every actor; the plant input (every actor has it, shard 0's is used)."""
        refs = [a.step.remote(y, setpoint) for a in self.actors]
        return np.asarray(self._call(f"sample {self.samples}", refs)[0])

    def set_faults(self, faults: Faults) -> None:
        super().set_faults(faults)
        self._call("set_faults", [a.set_faults.remote(faults) for a in self.actors])

    def reset(self) -> None:
        self._call("reset", [a.reset.remote() for a in self.actors])

    def problems(self) -> Sequence[Any]:
        """None here: the QPs live in the actors (`report` gathers their counts)."""
        return []

    def _summaries(self) -> list[tuple[Tally, dict[str, int], list[int], dict[str, object]]]:
        return self._call("report", [a.summary.remote() for a in self.actors])

    def report(self) -> ControllerReport:
        """The run's report: the shards' counts added (`merge_tallies`), the events of the shard
        that hosts the target layer."""
        parts = self._summaries()
        return merge_tallies([p[0] for p in parts]).report(self.samples, len(self.channel.agents),
                                                           parts[SERVICE_SHARD][1])

    @property
    def iterations(self) -> list[int]:
        """Iterations per sample (the same in every shard)."""
        return self._summaries()[SERVICE_SHARD][2]

    def design_summary(self) -> dict[str, object]:
        return self._summaries()[SERVICE_SHARD][3]

    def close(self) -> None:
        """Ends the actors (the controller is spent)."""
        for actor in self.actors:
            self._ray.kill(actor)
        self.actors = []
        self._spent = self._spent or "closed"

    def __del__(self) -> None:
        # The actors hold handles to each other, so Ray would keep them alive after this object.
        if getattr(self, "actors", None) and self._ray.is_initialized():
            self.close()


def merge_tallies(parts: Sequence[Tally]) -> Tally:
    """The shards' counts as one process's: sums, largest QP sizes, every solver; the outage
    samples (every shard counts them for all agents) once."""
    return replace(
        parts[0],
        solves=sum(p.solves for p in parts),
        iterations=sum(p.iterations for p in parts),
        solver_time_s=sum(p.solver_time_s for p in parts),
        fallbacks=sum(p.fallbacks for p in parts),
        soft_violations=sum(p.soft_violations for p in parts),
        qp_variables=max(p.qp_variables for p in parts),
        qp_constraints=max(p.qp_constraints for p in parts),
        solvers=frozenset().union(*(p.solvers for p in parts)),
        floats=sum(p.floats for p in parts),
        transmissions=sum(p.transmissions for p in parts),
        messages_sent=sum(p.messages_sent for p in parts),
        messages_lost=sum(p.messages_lost for p in parts),
    )
