"""DMPC based on a cooperative game (Maestre, Muñoz de la Peña, Camacho, Optimal Control
Applications and Methods 32(2), 2011; row 4 of Table 2.2).

Per sample, each agent i (neighbour j):

1. (x̂_i, d̂_i) ← local estimator; send d̂_i; targets from the plant's steady-state map
2. U_i^s ← the shifted plan of the last decision (last input repeated)
3. U_i* ← argmin_{U_i} J_i(U_i, U_j^s)                       (own QP)
4. U_j^w ← argmin_{U_j} J_i(U_i*, U_j) + ‖U_j − u_s,j‖²_{R_j}  (what i wishes j would do; "3x3")
5. send U_i* and U_j^w in one message; options_i = {U_i^s, U_i*, U_i^w}
6. evaluate J_i on every pair of options; send the table
7. both pick the pair with the least J_1 + J_2 (identical tables, so the same pair); apply u_i(0)

The shifted pair is always an option, so the chosen global cost never exceeds it. Choices where
the paper is silent: the shifted plan repeats the last input (instead of a terminal controller),
the wish adds the neighbour's own input cost (so that it is a well-posed QP), and ties go to the
first option in the order (shifted, selfish, wished). `option_set="2x2"` drops the wish.
"""

from __future__ import annotations

import itertools

import numpy as np

from .._validate import FloatArray
from ..comm import Channel
from ..models import LinearModel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, LocalView

OPTION_SETS = ("3x3", "2x2")


def shift(plan: FloatArray) -> FloatArray:
    """The plan one sample later: drop u(0), repeat the last input."""
    return np.vstack([plan[1:], plan[-1:]])


class GameAgent(DistributedAgent):
    def __init__(self, design: PlantDesign, view: LocalView, tuning: MpcTuning, channel: Channel,
                 wish: bool) -> None:
        super().__init__(design, view, tuning, channel)
        self.own_qp = tuning.problem(view.local, p=self.cost.p)
        self.wish_qp = None
        if wish:
            m = view.local.model
            (x_lo, x_hi), _ = view.local.deviation_bounds()
            q, _ = tuning.weights(view.local)
            r_nb = tuning.r_scale * np.eye(len(view.neighbour_inputs))
            self.wish_qp = MpcProblem(
                LinearModel(m.a, view.b_neighbour, m.c, m.ts_s), tuning.horizon, q, r_nb,
                (x_lo, x_hi), view.neighbour_u_bounds, p=self.cost.p,
                form=tuning.form_for(len(view.neighbour_inputs)), solver=tuning.solver,
                soft_penalty=tuning.soft_penalty,
            )
        self.chosen: tuple[FloatArray, FloatArray] | None = None
        self.last_table: FloatArray | None = None

    def problems(self) -> list[MpcProblem]:
        return [self.own_qp] + ([self.wish_qp] if self.wish_qp is not None else [])

    def reset(self) -> None:
        super().reset()
        self.chosen = None

    def propose(self, setpoint: FloatArray) -> None:
        v = self.view
        self.set_targets(setpoint)
        n = self.tuning.horizon
        if self.chosen is None:
            self.chosen = (np.tile(self.u_s, (n, 1)), np.tile(self.u_s_nb, (n, 1)))
        self.shifted = tuple(shift(p) for p in self.chosen)
        c_own = (self.shifted[1] @ v.b_neighbour.T) + self.d_hat
        self.selfish = self.own_qp.solve(
            self.x_hat, x_ref=self.x_s, u_ref=self.u_s, c=c_own.ravel()
        ).inputs
        proposal = [self.selfish]
        if self.wish_qp is not None:
            c_wish = (self.selfish @ v.local.model.b.T) + self.d_hat
            self.wished = self.wish_qp.solve(
                self.x_hat, x_ref=self.x_s, u_ref=self.u_s_nb, c=c_wish.ravel()
            ).inputs
            proposal.append(self.wished)
        self.channel.send(v.name, v.neighbour, "proposal", np.concatenate([p.ravel() for p in proposal]))

    def evaluate(self) -> None:
        n = self.tuning.horizon
        received = self.channel.receive(self.view.name, "proposal")[0].payload
        plans = len(received) // (n * len(self.view.neighbour_inputs))
        nb_selfish, *wished_for_me = np.split(received, plans)
        own = [self.shifted[0], self.selfish]
        other = [self.shifted[1], nb_selfish.reshape(n, -1)]
        if self.wish_qp is not None:
            own.append(wished_for_me[0].reshape(n, -1))
            other.append(self.wished)
        self.options = (own, other)
        table = np.array([
            self.cost.value(self.x_hat, self.d_hat, u_i, u_j, self.x_s, self.u_s)
            for u_i, u_j in itertools.product(own, other)
        ])
        self.own_table = table
        self.channel.send(self.view.name, self.view.neighbour, "costs", table)

    def decide(self, first: bool) -> FloatArray:
        """Both agents sum the same two tables; `first` says whether this agent's options index
        the rows (agent 1) or the columns (agent 2), so both read the same pair."""
        nb_table = self.channel.receive(self.view.name, "costs")[0].payload
        own, other = self.options
        k = len(own)
        mine = self.own_table.reshape(k, k)
        theirs = nb_table.reshape(k, k).T
        total = mine + theirs
        self.last_table = total if first else total.T
        i, j = np.unravel_index(int(np.argmin(self.last_table)), self.last_table.shape)
        pick_own, pick_other = (i, j) if first else (j, i)
        self.chosen = (own[pick_own], other[pick_other])
        return self.applied(self.chosen[0][0], self.chosen[1][0])


class CooperativeGame(DistributedController):
    name = "cooperative-game"
    blocks_moves = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, option_set: str = "3x3",
                 threads: bool = False) -> None:
        """`threads=True`: see `DistributedController`; the inputs are the same as in-process."""
        if option_set not in OPTION_SETS:
            raise ValueError(f"option_set: expected one of {', '.join(OPTION_SETS)}, got {option_set!r}")
        super().__init__(design, tuning, threads)
        self.agents = [GameAgent(design, v, tuning, self.channel, wish=option_set == "3x3")
                       for v in self.views(design)]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.phase(lambda _, a: a.measure(y[a.view.outputs]))
        self.phase(lambda _, a: a.propose(setpoint))
        self.phase(lambda _, a: a.evaluate())
        return self.assemble(self.phase(lambda rank, a: a.decide(first=rank == 0)))
