"""The message channel: the only way an agent learns anything about another agent.

It counts what crosses it: floats and transmissions (messages) per agent per sample. These are
the communication columns of the benchmark table, measured rather than declared.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._validate import FloatArray


@dataclass(frozen=True)
class Message:
    sender: str
    receiver: str
    topic: str
    payload: FloatArray

    @property
    def floats(self) -> int:
        return int(self.payload.size)


class Channel:
    """Point-to-point mailboxes between named agents, with counters.

    Call `end_sample()` once per sample; `mean_floats_per_agent()` and
    `mean_transmissions_per_agent()` average over the samples closed so far and over agents.
    `services` are participants that are not agents (the target layer above them): they send
    and receive like agents, and what they send is counted apart (`service_floats`), so the
    per-agent means stay what the agents themselves send.
    Safe to use from several threads (agents running concurrently).
    """

    def __init__(self, agents: Sequence[str], services: Sequence[str] = ()) -> None:
        names = [*agents, *services]
        if len(set(names)) != len(names):
            raise ValueError(f"agents: expected distinct names (services included), got {names}")
        self.agents = tuple(agents)
        self.services = tuple(services)
        self._inbox: dict[str, list[Message]] = defaultdict(list)
        self._floats = dict.fromkeys(names, 0)
        self._messages = dict.fromkeys(names, 0)
        self.service_floats = 0
        self._samples = 0
        self._total_floats = 0
        self._total_messages = 0
        self._lock = threading.Lock()

    def send(self, sender: str, receiver: str, topic: str, payload: object) -> None:
        for role, name in (("sender", sender), ("receiver", receiver)):
            if name not in self._floats:
                raise ValueError(f"{role}: expected one of {list(self.agents)}, got {name!r}")
        if sender == receiver:
            raise ValueError(f"receiver: an agent does not message itself ({sender!r})")
        msg = Message(sender, receiver, topic, np.array(payload, dtype=np.float64, ndmin=1))
        if not np.isfinite(msg.payload).all():
            raise ValueError(f"payload: {sender!r} → {receiver!r} on {topic!r} holds NaN or inf")
        with self._lock:
            self._inbox[receiver].append(msg)
            self._floats[sender] += msg.floats
            self._messages[sender] += 1

    def receive(self, receiver: str, topic: str) -> list[Message]:
        """Takes the receiver's messages on `topic` out of its mailbox, oldest first."""
        with self._lock:
            box = self._inbox[receiver]
            taken = [m for m in box if m.topic == topic]
            self._inbox[receiver] = [m for m in box if m.topic != topic]
        return taken

    def collect(self, receiver: str, topic: str) -> dict[str, FloatArray]:
        """Takes the receiver's messages on `topic`, keyed by sender (a sender's newest wins)."""
        return {m.sender: m.payload for m in self.receive(receiver, topic)}

    def end_sample(self) -> None:
        with self._lock:
            self._close_sample()

    def _close_sample(self) -> None:
        self._samples += 1
        self._total_floats += sum(self._floats[a] for a in self.agents)
        self._total_messages += sum(self._messages[a] for a in self.agents)
        self.service_floats += sum(self._floats[s] for s in self.services)
        self._floats = dict.fromkeys(self._floats, 0)
        self._messages = dict.fromkeys(self._messages, 0)
        self._inbox.clear()

    @property
    def samples(self) -> int:
        return self._samples

    def mean_floats_per_agent(self) -> float:
        """Floats sent per agent per sample, averaged over the run."""
        return self._total_floats / max(1, self._samples * len(self.agents))

    def mean_transmissions_per_agent(self) -> float:
        """Messages sent per agent per sample, averaged over the run."""
        return self._total_messages / max(1, self._samples * len(self.agents))
