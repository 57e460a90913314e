"""The rounds of the iterative schemes whose agents compute in a Rust engine (`sd-dmpc`,
`sd-dmpc-kf`, `serial`, `admm`) under message loss.

A round is one exchange of the scheme's messages between every working agent (sensitivities and
plans, a sweep's iterates, copies and consensus values). If one of them is lost while every agent
is up, the round is void: at its barrier every working agent goes back to the state it had at the
round's start (its plan, its book of the peers' plans, the scheme's multipliers, duals or
consensus values) and the round is repeated, within the same budget of rounds per sample. So
every value an agent acts on, and every value its estimator is told was applied, comes from a
round whose messages all arrived: a lost message never lets a stale value act as a fresh one.
The barrier already tells every agent whether the round's stopping test holds; it tells them
this too (in several processes, `transport.ShardChannel.lost_in_sample` is the whole
controller's). While an agent is in an outage every round loses the messages to it; then the
sample's rounds end at the first loss, as before (`DistributedController.lost_since`), and
nothing is undone.

Without loss nothing is saved or undone: the fault-free run is unchanged bit for bit.
"""

from __future__ import annotations

from typing import Union

from ..batched import AdmmGroup, SensitivityGroup, SerialGroup
from .distributed import DistributedController


class EngineRounds(DistributedController):
    """A `DistributedController` whose rounds run in its engine (`group`) and are void when
    they lose a message (module doc). Counts the void rounds (`rounds_void_by_loss`)."""

    group: Union[AdmmGroup, SensitivityGroup, SerialGroup]

    def begin_round(self) -> int:
        """Before a round: under message loss the working agents keep what it changes. Returns
        the channel's `lost_in_sample`, for `void_round` and `lost_since`."""
        if self.channel.faults.message_loss > 0.0:
            self.batch(lambda agents: self.group.save(self.mask(agents)))
        return self.channel.lost_in_sample

    def void_round(self, lost: int) -> bool:
        """Whether the round lost a message (since `lost_in_sample` was `lost`) while every agent
        is up; then the working agents go back to the round's start (counted)."""
        if self.channel.lost_in_sample == lost or self.outage_now():
            return False
        self.batch(lambda agents: self.group.restore(self.mask(agents)))
        self.void_rounds += 1
        return True
