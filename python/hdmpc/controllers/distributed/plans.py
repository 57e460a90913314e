"""Plans between agents: a peer's plan as received, and the layout of a plan message
(`PlanCodec`), shared by sender and receiver."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..._validate import FloatArray
from ...models import Link


def shift(plan: FloatArray) -> FloatArray:
    """The plan one sample later: drop the first row, repeat the last."""
    return np.vstack([plan[1:], plan[-1:]])


@dataclass
class PeerPlan:
    """The last plan received from a peer (what this agent uses of it)."""

    inputs: Optional[FloatArray] = None
    """(N, n_u,j) j's inputs, when they enter this agent's dynamics."""
    states: Optional[FloatArray] = None
    """(N, n_x,j) x_j,0..x_j,N−1, when they enter this agent's dynamics."""
    end: Optional[FloatArray] = None
    """x_jN − x_s,j, when the terminal weight couples the two agents."""

    def shifted(self) -> PeerPlan:
        return PeerPlan(None if self.inputs is None else shift(self.inputs),
                        None if self.states is None else shift(self.states), self.end)


@dataclass(frozen=True)
class PlanCodec:
    """The layout of a plan message from `sender` to `receiver`: inputs (as `moves` rows),
    states, terminal deviation, then `extra` scheme fields of the given lengths."""

    input_width: int
    state_width: int
    end_width: int
    moves: int
    horizon: int
    extra: tuple[int, ...] = ()

    @classmethod
    def between(cls, into_receiver: Optional[Link], sender_nx: int, sender_nu: int, coupled_ends: bool,
                moves: int, horizon: int, extra: tuple[int, ...] = ()) -> PlanCodec:
        uses_u = into_receiver is not None and into_receiver.through_inputs
        uses_x = into_receiver is not None and into_receiver.through_states
        return cls(sender_nu if uses_u else 0, sender_nx if uses_x else 0, sender_nx if coupled_ends else 0,
                   moves, horizon, extra)

    @property
    def size(self) -> int:
        """Floats in the message."""
        return (self.moves * self.input_width + self.horizon * self.state_width + self.end_width
                + sum(self.extra))

    def pack(self, inputs: FloatArray, states: FloatArray, end: FloatArray,
             extra: Sequence[FloatArray] = ()) -> FloatArray:
        parts = []
        if self.input_width:
            parts.append(inputs[: self.moves].ravel())
        if self.state_width:
            parts.append(states.ravel())
        if self.end_width:
            parts.append(end)
        parts.extend(np.ravel(e) for e in extra)
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, payload: FloatArray, expand: Callable[[FloatArray], FloatArray]
               ) -> tuple[PeerPlan, list[FloatArray]]:
        at = 0

        def take(n: int) -> FloatArray:
            nonlocal at
            at += n
            return payload[at - n: at]

        plan = PeerPlan()
        if self.input_width:
            plan.inputs = expand(take(self.moves * self.input_width).reshape(self.moves, -1))
        if self.state_width:
            plan.states = take(self.horizon * self.state_width).reshape(self.horizon, -1)
        if self.end_width:
            plan.end = take(self.end_width).copy()
        return plan, [take(n) for n in self.extra]
