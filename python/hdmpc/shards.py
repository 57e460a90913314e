"""Shards: a distributed controller's agents cut into processes, and the rounds between them.

This is the contract both sides need: `controllers.distributed` runs a scheme's rounds through a
`Shard`, and `transport` places the shards on Ray actors. It knows neither of them.

Routing (`ShardChannel`). A message is counted, and its loss drawn (`comm.Faults`: a function of
the sample, the link and its number on that link, not of the order of sending), by the sender's
process, exactly as in one process. It is held until the round's barrier; there every actor
sends each other actor one packet: the messages (and the parts of bulk messages) for that
actor's agents, its items' results and its count of messages lost in the sample. Messages then
enter the mailboxes in the order one process would have put them there (by the item that sent
them, then by sending order), so a run gives the same numbers, bit for bit, on either back-end.
Messages inside a shard never leave its process.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Optional, TypeVar

import numpy as np

from ._validate import positive_int
from .comm import Bulk, Channel, Message

T = TypeVar("T")


ROUND_TIMEOUT_S = 600.0
"""Default longest wait of an actor for its peers at one barrier, s (the M = 1000 ring's slowest
round takes seconds)."""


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
