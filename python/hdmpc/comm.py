"""The message channel: the only way an agent learns anything about another agent.

It counts what crosses it: floats and transmissions (messages) per agent per sample. These are
the communication columns of the benchmark table, measured rather than declared.
"""

from __future__ import annotations

import random
import threading
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ._validate import FloatArray, IntArray

SMALL_BULK = 16
"""Bulks of up to this many messages are counted one by one (`Channel.send_bulk`)."""


def offsets_of(sizes: Sequence[int]) -> IntArray:
    """Where each of messages of `sizes` floats starts in their joined data, and the end."""
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


@dataclass(frozen=True)
class Message:
    sender: str
    receiver: str
    topic: str
    payload: FloatArray

    @property
    def floats(self) -> int:
        return int(self.payload.size)


@dataclass(frozen=True)
class Bulk:
    """Many messages on one topic as flat arrays (what a Rust agent engine sends in one phase):
    message k goes from participant `senders[k]` to `receivers[k]` (indices into the channel's
    `names`) and carries `data[offsets[k]:offsets[k + 1]]`."""

    senders: IntArray
    receivers: IntArray
    offsets: IntArray
    data: FloatArray
    checked: bool = field(default=False, compare=False)
    """Set by the Rust engines (`batched`), which built the layout, checked the data finite and
    took the indices from this channel's `index`: the channel then skips its own checks."""

    @classmethod
    def of(cls, senders: Sequence[int], receivers: Sequence[int], payloads: Sequence[FloatArray]) -> Bulk:
        """Message k from participant `senders[k]` to `receivers[k]` carrying `payloads[k]`."""
        return cls(np.asarray(senders, dtype=np.int64), np.asarray(receivers, dtype=np.int64),
                   offsets_of([len(p) for p in payloads]),
                   np.concatenate(payloads) if len(payloads) else np.zeros(0))

    @classmethod
    def empty(cls) -> Bulk:
        none = np.zeros(0, dtype=np.int64)
        return cls(none, none, np.zeros(1, dtype=np.int64), np.zeros(0))

    def __len__(self) -> int:
        return len(self.senders)

    def arrays(self) -> tuple[IntArray, IntArray, IntArray, FloatArray]:
        """(senders, receivers, offsets, data): what an engine reads."""
        return self.senders, self.receivers, self.offsets, self.data

    @property
    def sizes(self) -> IntArray:
        return self.offsets[1:] - self.offsets[:-1]  # np.diff costs ~7 µs a call on a few messages

    def select(self, keep: NDArray[np.bool_]) -> Bulk:
        """The messages where `keep` is true, in their order."""
        if keep.all():
            return self
        sizes = self.sizes[keep]
        starts = self.offsets[:-1][keep]
        data = np.concatenate([self.data[a: a + n] for a, n in zip(starts, sizes)]) if len(sizes) \
            else np.zeros(0)
        return Bulk(self.senders[keep], self.receivers[keep], offsets_of(sizes), data, self.checked)

    @staticmethod
    def join(parts: Sequence[Bulk]) -> Bulk:
        """The messages of `parts`, in their order."""
        if not parts:
            return Bulk.empty()
        if len(parts) == 1:
            return parts[0]
        return Bulk(np.concatenate([p.senders for p in parts]), np.concatenate([p.receivers for p in parts]),
                    offsets_of(np.concatenate([p.sizes for p in parts])),
                    np.concatenate([p.data for p in parts]), all(p.checked for p in parts))


@dataclass(frozen=True)
class Outage:
    """Agent `agent` is down during [start_s, end_s) (s since the controller's first sample): it
    neither computes nor sends, and its actuators hold their last applied value."""

    agent: str
    start_s: float
    end_s: float

    @classmethod
    def parse(cls, text: str) -> Outage:
        """From "NAME:T0:T1" (s), the command line's form."""
        parts = text.rsplit(":", 2)
        try:
            if len(parts) != 3:
                raise ValueError
            outage = cls(parts[0], float(parts[1]), float(parts[2]))
        except ValueError:
            raise ValueError(f"agent_outage: expected NAME:T0:T1 with times in s, got {text!r}") from None
        if not outage.agent or not 0 <= outage.start_s < outage.end_s:
            raise ValueError(f"agent_outage: expected a name and 0 ≤ T0 < T1 (s), got {text!r}")
        return outage


@dataclass(frozen=True)
class Faults:
    """The channel's fault model, the same for every scheme: each message is lost independently
    with probability `message_loss`, and agents are down during their `outages`. Seeded: a
    message's fate is a function of (seed, sample, sender, receiver, topic, its number on that
    link in the sample), so it does not depend on the order in which threads send. Without loss
    no random number is drawn: the run is the fault-free one bit for bit."""

    message_loss: float = 0.0
    outages: tuple[Outage, ...] = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.message_loss <= 1.0:
            raise ValueError(f"message_loss: expected a probability in [0, 1], got {self.message_loss}")

    def lost(self, sample: int, sender: str, receiver: str, topic: str, number: int) -> bool:
        if self.message_loss == 0.0:
            return False
        return random.Random(f"{self.seed}/{sample}/{sender}/{receiver}/{topic}/{number}").random() \
            < self.message_loss

    def down(self, agent: str, t_s: float) -> bool:
        return any(o.agent == agent and o.start_s <= t_s < o.end_s for o in self.outages)


class Channel:
    """Point-to-point mailboxes between named agents, with counters.

    Call `end_sample()` once per sample; `mean_floats_per_agent()` and
    `mean_transmissions_per_agent()` average over the samples closed so far and over agents.
    `services` are participants that are not agents (the target layer above them): they send
    and receive like agents, and what they send is counted apart (`service_floats`), so the
    per-agent means stay what the agents themselves send.
    `faults` (with the sampling time `ts_s`, s) drops messages and silences agents
    (`Faults`); `messages_sent`, `messages_lost` and `outage_samples` count what happened.
    Safe to use from several threads (agents running concurrently).
    """

    def __init__(self, agents: Sequence[str], services: Sequence[str] = (),
                 faults: Optional[Faults] = None, ts_s: float = 1.0) -> None:
        names = [*agents, *services]
        if len(set(names)) != len(names):
            raise ValueError(f"agents: expected distinct names (services included), got {names}")
        self.agents = tuple(agents)
        self.services = tuple(services)
        self.names = tuple(names)
        """Every participant, agents first: what a `Bulk`'s indices refer to."""
        self.index = {name: k for k, name in enumerate(names)}
        self._inbox: dict[str, list[Message]] = defaultdict(list)
        self._bulk: dict[str, list[Bulk]] = defaultdict(list)
        self._floats = np.zeros(len(names), dtype=np.int64)
        self._messages = np.zeros(len(names), dtype=np.int64)
        self.service_floats = 0
        self.faults = Faults()
        self.set_faults(faults or Faults())
        self.ts_s = ts_s
        self.messages_sent = 0
        self._sent_at_close = 0
        self.messages_lost = 0
        self.outage_samples = 0
        self._lost_in_sample = 0
        self._link_counts: dict[tuple[str, str, str], int] = defaultdict(int)
        self._samples = 0
        self._total_floats = 0
        self._total_messages = 0
        self._lock = threading.Lock()

    def send(self, sender: str, receiver: str, topic: str, payload: object) -> None:
        at = self.index.get(sender)
        if at is None or receiver not in self.index:
            role, name = ("sender", sender) if at is None else ("receiver", receiver)
            raise ValueError(f"{role}: expected one of {list(self.agents)}, got {name!r}")
        if sender == receiver:
            raise ValueError(f"receiver: an agent does not message itself ({sender!r})")
        data = np.array(payload, dtype=np.float64, ndmin=1)  # a copy: the sender may write on
        if not np.isfinite(data).all():
            raise ValueError(f"payload: {sender!r} → {receiver!r} on {topic!r} holds NaN or inf")
        with self._lock:
            self._floats[at] += data.size
            self._messages[at] += 1
            if self._arrives(sender, receiver, topic):
                self._post(Message(sender, receiver, topic, data))

    def send_bulk(self, topic: str, bulk: Bulk) -> None:
        """Sends every message of `bulk` on `topic`, counted and exposed to faults one by one
        exactly as `send` would (the same draws, in the bulk's order)."""
        if not bulk.checked:
            self._check_bulk(topic, bulk)
        with self._lock:
            self._count(bulk)
            if self.faults.message_loss == 0.0 and not self.faults.outages:
                self.messages_sent += len(bulk)
                arrived = bulk
            else:
                names = self.names
                keep = np.array([self._arrives(names[s], names[r], topic)
                                 for s, r in zip(bulk.senders, bulk.receivers)], dtype=bool)
                arrived = bulk.select(keep)
            if len(arrived):
                self._post_bulk(topic, arrived)

    def _count(self, bulk: Bulk) -> None:
        """Adds a bulk's floats and messages to its senders' counts (under the lock): one by one
        for the few messages of a small plant's round (numpy's fixed cost per call would be most
        of the round's time there), by bincount for many."""
        if len(bulk) <= SMALL_BULK:
            at = bulk.offsets.tolist()
            for k, s in enumerate(bulk.senders.tolist()):
                self._floats[s] += at[k + 1] - at[k]
                self._messages[s] += 1
            return
        everyone = len(self.names)
        self._floats += np.bincount(bulk.senders, weights=bulk.sizes, minlength=everyone).astype(np.int64)
        self._messages += np.bincount(bulk.senders, minlength=everyone)

    def _post(self, msg: Message) -> None:
        """Puts a message that arrives into its receiver's mailbox (under the lock; a channel
        between processes routes it instead, `transport.ShardChannel`)."""
        self._inbox[msg.receiver].append(msg)

    def _post_bulk(self, topic: str, bulk: Bulk) -> None:
        """Keeps the messages of a bulk that arrive for `receive_bulk` (under the lock)."""
        self._bulk[topic].append(bulk)

    def _check_bulk(self, topic: str, bulk: Bulk) -> None:
        """Checks the layout, the indices and the data."""
        n, offsets = len(bulk.senders), bulk.offsets
        if len(bulk.receivers) != n or len(offsets) != n + 1 or offsets[0] != 0 \
                or offsets[-1] != len(bulk.data):
            raise ValueError(f"bulk: on {topic!r}, expected senders and receivers of one length n and "
                             f"offsets of n + 1 rising from 0 to len(data)")
        sizes = np.diff(offsets)
        if n:
            ends = np.concatenate([bulk.senders, bulk.receivers])
            if ends.min() < 0 or ends.max() >= len(self.names):
                raise ValueError(f"bulk.senders, bulk.receivers: on {topic!r}, expected indices into "
                                 f"{len(self.names)} participants")
            if sizes.min() < 0:
                raise ValueError(f"bulk.offsets: on {topic!r}, expected them rising")
            if (bulk.senders == bulk.receivers).any():
                raise ValueError(f"bulk.receivers: on {topic!r}, an agent does not message itself")
        if not np.isfinite(bulk.data).all():
            raise ValueError(f"bulk.data: on {topic!r}, holds NaN or inf")

    def _arrives(self, sender: str, receiver: str, topic: str) -> bool:
        """Counts one message sent and draws its fate (under the lock)."""
        self.messages_sent += 1
        number = self._link_counts[(sender, receiver, topic)]
        self._link_counts[(sender, receiver, topic)] = number + 1
        if self.down(receiver) or self.faults.lost(self._samples, sender, receiver, topic, number):
            self.messages_lost += 1
            self._lost_in_sample += 1
            return False
        return True

    def receive(self, receiver: str, topic: str) -> list[Message]:
        """Takes the receiver's messages on `topic` out of its mailbox, oldest first."""
        with self._lock:
            box = self._inbox[receiver]
            taken = [m for m in box if m.topic == topic]
            self._inbox[receiver] = [m for m in box if m.topic != topic]
        return taken

    def receive_bulk(self, topic: str) -> Bulk:
        """Takes every message sent in bulk on `topic` that arrived, in the order sent (its
        receivers are those of the messages; a Rust engine hands each its own)."""
        with self._lock:
            parts = self._bulk.pop(topic, [])
        return Bulk.join(parts)

    def collect(self, receiver: str, topic: str) -> dict[str, FloatArray]:
        """Takes the receiver's messages on `topic`, keyed by sender (a sender's newest wins)."""
        return {m.sender: m.payload for m in self.receive(receiver, topic)}

    def collect_bulk(self, topic: str) -> dict[str, dict[str, FloatArray]]:
        """`receive_bulk`, by receiver and then sender (a sender's newest wins)."""
        bulk = self.receive_bulk(topic)
        out: dict[str, dict[str, FloatArray]] = defaultdict(dict)
        names, at = self.names, bulk.offsets
        for k, (s, r) in enumerate(zip(bulk.senders.tolist(), bulk.receivers.tolist())):
            out[names[r]][names[s]] = bulk.data[at[k]: at[k + 1]]
        return out

    def set_faults(self, faults: Faults) -> None:
        """Replaces the fault model (before a run, or between runs)."""
        unknown = [o.agent for o in faults.outages if o.agent not in self.agents]
        if unknown:
            raise ValueError(f"agent_outage: expected agents from {list(self.agents)}, got {unknown}")
        self.faults = faults

    def down(self, agent: str) -> bool:
        """Whether `agent` is in an outage at the current sample."""
        return bool(self.faults.outages) and self.faults.down(agent, self._samples * self.ts_s)

    @property
    def lost_in_sample(self) -> int:
        """Messages lost so far in the current sample (what a waiting agent notices)."""
        return self._lost_in_sample

    def end_sample(self) -> None:
        with self._lock:
            self._close_sample()

    def end_samples(self, count: int) -> None:
        """Closes `count` samples, as `count` calls of `end_sample` would, for a run kept outside
        the channel (nothing is sent after the first). Without outages this is O(1): a Python
        call per sample cost the Rust-side regulation run more than its own sample did."""
        if count < 0:
            raise ValueError(f"count: expected a number of samples ≥ 0, got {count}")
        with self._lock:
            if count == 0:
                return
            self._close_sample()
            if self.faults.outages:
                for _ in range(count - 1):
                    self._close_sample()
            else:
                self._samples += count - 1

    def _close_sample(self) -> None:
        if self.faults.outages:
            self.outage_samples += sum(self.down(a) for a in self.agents)
        self._samples += 1
        self._lost_in_sample = 0
        self._link_counts.clear()
        # Every message sent counts in messages_sent: a sample without one has no counts to
        # fold (the numpy sums cost a sample of the controllers that send nothing ~5 µs).
        if self.messages_sent != self._sent_at_close:
            self._sent_at_close = self.messages_sent
            agents = len(self.agents)
            self._total_floats += int(self._floats[:agents].sum())
            self._total_messages += int(self._messages[:agents].sum())
            self.service_floats += int(self._floats[agents:].sum())
            self._floats[:] = 0
            self._messages[:] = 0
        self._inbox.clear()
        self._bulk.clear()

    @property
    def samples(self) -> int:
        return self._samples

    @property
    def floats_total(self) -> int:
        """Floats the agents sent over the closed samples (services' apart)."""
        return self._total_floats

    @property
    def transmissions_total(self) -> int:
        """Messages the agents sent over the closed samples."""
        return self._total_messages

    def mean_floats_per_agent(self) -> float:
        """Floats sent per agent per sample, averaged over the run."""
        return per_agent_sample(self._total_floats, self._samples, len(self.agents))

    def mean_transmissions_per_agent(self) -> float:
        """Messages sent per agent per sample, averaged over the run."""
        return per_agent_sample(self._total_messages, self._samples, len(self.agents))


def per_agent_sample(total: int, samples: int, agents: int) -> float:
    """A run's total as a mean per agent per sample (0 before any sample)."""
    return total / max(1, samples * agents)
