"""The channel's second back-end: a distributed controller's agents in W processes (Ray actors).

Placement. The agents, in the partition's order, are cut into W contiguous shards of sizes
differing by at most one (`shard_names`); shard k lives in actor k. Every actor builds the same
controller (same class, design, tuning and options: a scheme's objects hold Rust solvers, which
are built where they run, not shipped) and runs the same `compute` — the scheme's algorithm box,
unchanged — but a communication round runs only its own shard's items (`Shard.round`). The
channel's services (the target layer above the agents) live in shard 0.

Routing (`ShardChannel`). A message is counted, and its loss drawn (`comm.Faults`: a function of
the sample, the link and its number on that link, not of the order of sending), by the sender's
process, exactly as in one process. It is held until the round's barrier; there every actor
sends each other actor one packet: the messages (and the parts of bulk messages) for that
actor's agents, its items' results and its count of messages lost in the sample. Messages then
enter the mailboxes in the order one process would have put them there (by the item that sent
them, then by sending order), so a run gives the same numbers, bit for bit, on either back-end.
Messages inside a shard never leave its process.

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
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from types import TracebackType
from typing import TYPE_CHECKING, Any, Optional, TypeGuard, TypeVar

import numpy as np

from ._validate import FloatArray, positive_float, positive_int
from .comm import Bulk, Channel, Faults, Message
from .controllers.base import Controller, ControllerReport, MpcTuning, PlantDesign, Tally
from .engines import BackendInfo, EngineError, ray_address, ray_session

if TYPE_CHECKING:
    from .controllers.distributed import DistributedController

T = TypeVar("T")

ROUND_TIMEOUT_S = 600.0
"""Default longest wait of an actor for its peers at one barrier, s (the M = 1000 ring's slowest
round takes seconds)."""
CALL_TIMEOUT_S = 3600.0
"""Default longest wait of the driver for one call on the actors (a sample, a report, the
start), s."""
POLL_S = 1.0
"""Longest single wait of the driver on Ray, s: it notices a dead actor at least this often."""
SERVICE_SHARD = 0
"""The shard whose process runs the channel's services (the target layer)."""

Key = tuple[int, int]
"""A message's place in a round: (the item that sent it, its number among the shard's sends)."""


def shard_names(names: Sequence[str], workers: int) -> list[list[str]]:
    """`names` cut into `workers` contiguous shards whose sizes differ by at most one (the
    larger first). ValueError unless 1 ≤ workers ≤ len(names)."""
    positive_int("workers", workers)
    if workers > len(names):
        raise ValueError(f"workers: expected at most {len(names)} (one agent per worker at least), "
                         f"got {workers}")
    size, extra = divmod(len(names), workers)
    out, at = [], 0
    for k in range(workers):
        n = size + (k < extra)
        out.append(list(names[at: at + n]))
        at += n
    return out


def shard_label(names: Sequence[str]) -> str:
    """A shard's agents in one line: all of them, or the first two and the last."""
    if len(names) <= 4:
        return ", ".join(names)
    return f"{names[0]}, {names[1]}, …, {names[-1]} ({len(names)} agents)"


@dataclass
class Packet:
    """What one actor sends another at a barrier."""

    results: list[Any]
    """The sender's items' results, in item order."""
    messages: list[tuple[Key, Message]] = field(default_factory=list)
    bulks: list[tuple[Key, str, Bulk]] = field(default_factory=list)
    lost: int = 0
    """Messages the sender's agents lost in the current sample so far."""


class ShardChannel(Channel):
    """The channel as one shard's process sees it: sends are counted and exposed to faults here
    (the sender's process); every message waits for the round's barrier (`take_outgoing`,
    `accept`), where it goes to its receiver's process. `lost_in_sample` is the whole
    controller's, as of the last barrier."""

    def __init__(self, agents: Sequence[str], services: Sequence[str], ts_s: float,
                 homes: dict[str, int]) -> None:
        """`homes`: every participant's shard."""
        super().__init__(agents, services, ts_s=ts_s)
        self.homes = homes
        self._home_of = np.array([homes[n] for n in self.names], dtype=np.int64)
        self._pending: list[tuple[Key, Message]] = []
        self._pending_bulk: list[tuple[Key, str, Bulk]] = []
        self._item = -1
        self._sent = 0
        self._remote_lost = 0

    def at(self, item: int) -> None:
        """Messages sent from now on come from item `item` of the round."""
        self._item = item

    def _key(self) -> Key:
        self._sent += 1
        return self._item, self._sent

    def _post(self, msg: Message) -> None:
        self._pending.append((self._key(), msg))

    def _post_bulk(self, topic: str, bulk: Bulk) -> None:
        self._pending_bulk.append((self._key(), topic, bulk))

    def take_outgoing(self) -> dict[int, tuple[list[tuple[Key, Message]], list[tuple[Key, str, Bulk]]]]:
        """The round's messages by the shard of their receivers (this shard's own included)."""
        out: dict[int, tuple[list[tuple[Key, Message]], list[tuple[Key, str, Bulk]]]] = defaultdict(
            lambda: ([], []))
        with self._lock:
            for key, msg in self._pending:
                out[self.homes[msg.receiver]][0].append((key, msg))
            for key, topic, bulk in self._pending_bulk:
                homes = self._home_of[bulk.receivers]
                for shard in np.unique(homes):
                    out[int(shard)][1].append((key, topic, bulk.select(homes == shard)))
            self._pending, self._pending_bulk = [], []
        return out

    def accept(self, messages: list[tuple[Key, Message]], bulks: list[tuple[Key, str, Bulk]],
               remote_lost: int) -> None:
        """Puts the round's messages for this shard into the mailboxes, in the order of one
        process: by sending item, then by sending order."""
        with self._lock:
            for _, msg in sorted(messages, key=lambda m: m[0]):
                self._inbox[msg.receiver].append(msg)
            for _, topic, bulk in sorted(bulks, key=lambda b: b[0]):
                self._bulk[topic].append(bulk)
            self._remote_lost = remote_lost

    @property
    def local_lost(self) -> int:
        """Messages this shard's agents lost in the current sample."""
        return self._lost_in_sample

    @property
    def lost_in_sample(self) -> int:
        return self._lost_in_sample + self._remote_lost

    def _close_sample(self) -> None:
        if self._pending or self._pending_bulk:
            raise RuntimeError("channel: messages were sent outside a communication round (a phase, "
                               "batch or service round); with agents in several processes they "
                               "would never arrive")
        super()._close_sample()
        self._remote_lost = 0


class PeerSilentError(RuntimeError):
    """A shard's peers sent nothing within the timeout at a barrier; `shards` names them."""

    def __init__(self, message: str, shards: Sequence[int]) -> None:
        super().__init__(message, list(shards))  # both in args: Ray pickles it back to the driver
        self.shards = list(shards)

    def __str__(self) -> str:
        return str(self.args[0])


class AbortedError(RuntimeError):
    """The driver stopped the run (another shard failed)."""


class Mailbox:
    """The packets other shards sent this one, by round; filled from Ray's threads (`deliver`),
    emptied by the controller's (`wait`)."""

    def __init__(self) -> None:
        self._packets: dict[int, dict[int, Packet]] = defaultdict(dict)
        self._ready = threading.Condition()
        self._aborted: Optional[str] = None

    def deliver(self, round_: int, sender: int, packet: Packet) -> None:
        with self._ready:
            self._packets[round_][sender] = packet
            self._ready.notify_all()

    def abort(self, reason: str) -> None:
        with self._ready:
            self._aborted = reason
            self._ready.notify_all()

    def wait(self, round_: int, senders: Sequence[int], timeout_s: float) -> dict[int, Packet]:
        deadline = time.monotonic() + timeout_s
        with self._ready:
            while True:
                if self._aborted is not None:
                    raise AbortedError(self._aborted)
                got = self._packets[round_]
                missing = [k for k in senders if k not in got]
                if not missing:
                    return self._packets.pop(round_)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise PeerSilentError(f"round {round_}: no packet from shard(s) {missing} within "
                                          f"{timeout_s:g} s", missing)
                self._ready.wait(left)


Send = Callable[[int, int, Packet], None]
"""Sends (round, sender shard, packet) to one peer."""


class Shard:
    """One process's part of a controller: which agents it hosts, and the rounds with the other
    shards (`round`: each runs its own items, then all exchange at the barrier)."""

    def __init__(self, index: int, shards: Sequence[Sequence[str]], mailbox: Mailbox,
                 timeout_s: float = ROUND_TIMEOUT_S) -> None:
        self.index, self.count = index, len(shards)
        self.hosted = frozenset(shards[index])
        self.homes = {name: k for k, names in enumerate(shards) for name in names}
        self.mailbox, self.timeout_s = mailbox, timeout_s
        self.peers: dict[int, Send] = {}
        self.channel: Optional[ShardChannel] = None
        self._round = 0

    def connect(self, peers: dict[int, Send]) -> None:
        self.peers = {k: send for k, send in peers.items() if k != self.index}

    def channel_like(self, channel: Channel) -> ShardChannel:
        """This shard's channel between the participants of `channel` (services in shard 0)."""
        homes = {**{s: SERVICE_SHARD for s in channel.services}, **self.homes}
        self.channel = ShardChannel(channel.agents, channel.services, channel.ts_s, homes)
        return self.channel

    def round(self, run: Callable[[int], T], owners: Sequence[int]) -> list[T]:
        """Item p runs (`run(p)`) in shard `owners[p]`; then the barrier. Returns every item's
        result, in item order, in every shard."""
        assert self.channel is not None, "Shard.channel_like first"
        mine = [p for p, k in enumerate(owners) if k == self.index]
        local = []
        for p in mine:
            self.channel.at(p)
            local.append(run(p))
        self.channel.at(-1)
        incoming = self._exchange(local)
        results: list[Any] = [None] * len(owners)
        for p, r in zip(mine, local):
            results[p] = r
        for k, packet in incoming.items():
            for p, r in zip((p for p, o in enumerate(owners) if o == k), packet.results):
                results[p] = r
        return results

    def _exchange(self, local: list[Any]) -> dict[int, Packet]:
        assert self.channel is not None
        round_ = self._round
        self._round += 1
        outgoing = self.channel.take_outgoing()
        lost = self.channel.local_lost
        for k, send in self.peers.items():
            messages, bulks = outgoing.get(k, ([], []))
            send(round_, self.index, Packet(local, messages, bulks, lost))
        incoming = self.mailbox.wait(round_, list(self.peers), self.timeout_s)
        own_messages, own_bulks = outgoing.get(self.index, ([], []))
        self.channel.accept([*own_messages, *(m for p in incoming.values() for m in p.messages)],
                            [*own_bulks, *(b for p in incoming.values() for b in p.bulks)],
                            sum(p.lost for p in incoming.values()))
        return incoming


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
        from .controllers.distributed import DistributedController

        return issubclass(cls, DistributedController) and cls.placeable

    def build(self, cls: type[Controller], design: PlantDesign, tuning: MpcTuning,
              **options: Any) -> Controller:
        """`cls(design, tuning, **options)` with its agents on the actors (`hosts`); a controller
        that has none to place is built in this process."""
        if not self.hosts(cls):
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
