"""DMPC based on a cooperative game (Maestre, Muñoz de la Peña, Camacho, Optimal Control
Applications and Methods 32(2), 2011; row 4 of Table 2.2), for M agents: the two-agent game is
played along every edge of the coupling graph, as the pairwise negotiations of Maestre, Muñoz de
la Peña, Camacho & Alamo's agent-negotiation DMPC (J. Process Control 21(5), 2011).

Per sample:

1. (x̂_i, d̂_i) ← local estimator; d̂_i to the target layer; targets from it
2. every agent's current plan U_i^c ← its plan of the last decision, shifted (last input repeated)
3. for each round of edges (edges whose affected agents are disjoint play at the same time;
   the affected agents of edge (i, j) are i, j and the agents whose dynamics U_i or U_j enter),
   the two agents of an edge (i, j) play the two-agent game with everyone else at U^c:
   a. U_i* ← argmin_{U_i} J_i(U_i; peers at U^c)                        (own QP)
      U_j^w ← argmin_{U_j} J_i(U_i*, U_j) + ‖U_j − u_s,j‖²_{R_j}        (i's wish for j; "3x3";
      only where U_j enters i's dynamics)
   b. send U_i* and U_j^w to the edge's other affected agents; options_i = {U_i^c, U_i*, U_i^w}
   c. every affected agent evaluates its J_k on every pair of options and sends the table to i
      and j
   d. i and j pick the pair with the least summed cost (the same pair: identical tables; ties to
      the first option in the order (current, selfish, wished)); U_i^c, U_j^c ← the pair, and
      the index of the pair goes to the edge's other affected agents
4. apply u_i(0) of U_i^c

The current pair is always an option, so every edge's choice lowers (or keeps) the summed cost of
the agents it affects, and the others' costs do not change: the global cost of the chosen plans
never exceeds that of the shifted plans. For two agents there is one edge and one round, the
original game. Peers' state trajectories, where states couple, are held at the last plan they sent
(the options move inputs).

Terminal ingredient: J_i's terminal weight is the agent's block P_ii of the centralized LQR
cost-to-go (no cross terms), for the selfish plan and for scoring the table; the wish is
proposed with the agent's own LQR cost-to-go of (A_ii, B_ii). Measured on the four-tank (nominal
run, mean |Δq| over the last 1000 s of phases 3 and 4, m³/h):
- local LQR weights everywhere (the first build): J 69.29, |Δq| up to 0.99: the 25 s horizon
  against 150–250 s time constants, with a weight that knows only the agent's own pump, made
  extreme plans look cheap, and the choice cycled (shifted, wish) → (shifted, selfish) →
  (shifted, shifted) with every table gain < 1 %;
- P_ii everywhere: J 40.77, |Δq| 0.49 / 0.58: the wishes became extreme (qb = 0) and the cycle
  stayed;
- P_ii for plans and scores, the local weight for the wish (this module): J 24.17, |Δq| ≤ 1e-4,
  levels within 0.7 cm of their limits; with noise σ = 5 mm and 5 % mismatch, 10 seeds,
  J 35.04 ± 0.91 (was 146.36 ± 58.93).
Choices where the papers are silent: the shifted plan repeats the last input (instead of a
terminal controller), the wish adds the neighbour's own input cost (so that it is a well-posed QP),
the edge order (the partition's order of agents, greedily grouped into rounds). `option_set="2x2"`
drops the wish.
"""

from __future__ import annotations

import itertools
from typing import Optional

import numpy as np

from .._validate import FloatArray
from ..comm import Channel
from ..models import LinearModel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, LocalView, Prediction, local_terminal_weight

OPTION_SETS = ("3x3", "2x2")


class GameAgent(DistributedAgent):
    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, wish: bool,
                 input_sizes: dict[str, int], terminal_weight: Optional[FloatArray]) -> None:
        """`input_sizes`: every agent's number of inputs (to read the proposals of players this
        agent is not coupled to, whose options then do not move its cost). `terminal_weight`:
        the centralized P whose diagonal block is this agent's terminal weight."""
        super().__init__(view, tuning, channel, terminal_weight=terminal_weight)
        self.input_sizes = input_sizes
        m = view.local.model
        self.own_qp = tuning.problem(view.local, p=self.cost.p)
        self.prediction = Prediction(m.a, m.b, tuning.horizon, tuning.horizon)
        self.wish_qps: dict[str, MpcProblem] = {}
        if wish:
            (x_lo, x_hi), _ = view.local.deviation_bounds()
            q, _ = tuning.weights(view.local)
            # The wish is proposed with the agent's own LQR cost-to-go, not its block of the
            # centralized one (module doc: with P_ii the wishes are extreme plans and the choice
            # cycles among them).
            p_wish = local_terminal_weight(view, tuning)
            for j, link in view.in_links.items():
                if link.through_inputs:
                    peer = view.peers[j]
                    self.wish_qps[j] = MpcProblem(
                        LinearModel(m.a, link.b, m.c, m.ts_s), tuning.horizon, q,
                        tuning.r_scale * np.eye(peer.nu), (x_lo, x_hi), peer.u_bounds, p=p_wish,
                        form=tuning.form_for(peer.nu), solver=tuning.solver, soft_penalty=tuning.soft_penalty,
                    )
        self.last_table: FloatArray | None = None
        self.fallbacks = 0
        self.affected_count = 0

    def problems(self) -> list[MpcProblem]:
        return [self.own_qp, *self.wish_qps.values()]

    def start(self) -> None:
        self.plan = self.own_start()

    def propose(self, partner: str, audience: list[str]) -> None:
        """The selfish plan against the peers' current plans and the wish for the partner."""
        self.selfish = self.own_qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s,
                                         c=self.coupling().ravel()).inputs
        proposal = [self.selfish]
        self.wished = None
        if partner in self.wish_qps:
            c = self.selfish @ self.view.local.model.b.T + self.coupling({partner: None})
            self.wished = self.wish_qps[partner].solve(self.x_hat, x_ref=self.x_s,
                                                      u_ref=self.peer_targets[partner][1], c=c.ravel()).inputs
            proposal.append(self.wished)
        payload = np.concatenate([p.ravel() for p in proposal])
        for k in audience:
            self.channel.send(self.name, k, "proposal", payload)

    def options(self, first: str, second: str) -> tuple[list[FloatArray], list[FloatArray]]:
        """Both players' options (current, selfish, wished) from the proposals received (and,
        for a player, its own)."""
        received = self.channel.collect(self.name, "proposal")
        n = self.horizon
        selfish: dict[str, FloatArray] = {}
        wishes: dict[str, FloatArray] = {}  # the wish of the key's partner for the key
        for player, partner in ((first, second), (second, first)):
            if player == self.name:
                selfish[player] = self.selfish
                if self.wished is not None:
                    wishes[partner] = self.wished
                continue
            payload = received.get(player)
            if payload is None:  # lost: this player offers its current plan only
                continue
            width = self.input_sizes[player]
            selfish[player] = payload[: n * width].reshape(n, width)
            if payload.size > n * width:
                wishes[partner] = payload[n * width:].reshape(n, self.input_sizes[partner])
        out = []
        for player in (first, second):
            current = self.plan if player == self.name else self._current(player)
            out.append([current] + ([selfish[player]] if player in selfish else [])
                       + ([wishes[player]] if player in wishes else []))
        return out[0], out[1]

    def _current(self, player: str) -> FloatArray:
        """A player's current plan as this agent knows it (its inputs, where they enter this
        agent's dynamics; otherwise its selfish plan stands in: it does not move this cost)."""
        plan = self.book.get(player)
        if plan is not None and plan.inputs is not None:
            return plan.inputs
        return np.zeros((self.horizon, self.input_sizes[player]))

    def evaluate(self, first: str, second: str, deciders: list[str]) -> None:
        """This agent's cost on every pair of the players' options, sent to the players."""
        self.edge_options = self.options(first, second)
        table = []
        for a, b in itertools.product(*self.edge_options):
            pair = {first: a, second: b}
            own = pair.get(self.name, self.plan)
            others = {j: u for j, u in pair.items() if j != self.name}
            states = self.prediction.states(self.x_hat, own, self.coupling(others))
            table.append(self.cost.value(self.x_hat, states, own, self.x_s, self.u_s, {}))
        self.own_table = np.array(table)
        self.expected_tables = self.affected_count - 1
        for k in deciders:
            self.channel.send(self.name, k, "costs", self.own_table)

    def decide(self, first: str, second: str, observers: list[str]) -> None:
        """Sums the tables (all affected agents'), takes the least pair and tells the observers."""
        tables = self.channel.collect(self.name, "costs")
        shape = tuple(len(o) for o in self.edge_options)
        complete = len(tables) >= self.expected_tables
        if not complete or any(t.shape != self.own_table.shape for t in tables.values()):
            # A table is lost: no agreement on a pair; keep the pair that needs none, the
            # current plans. (Measured at 20 % loss: each agent's best reply instead was worse,
            # J 324 against 146 and 31 on seeds 0 and 1; a tank ran dry.)
            self.fallbacks += 1
            index = 0
        else:
            total = self.own_table + sum(tables.values())
            self.last_table = total.reshape(shape)
            index = int(np.argmin(total))
        self._take(first, second, index)
        for k in observers:
            self.channel.send(self.name, k, "choice", np.array([float(index)]))

    def observe(self, first: str, second: str) -> None:
        """The players' choice (lost: the current plans stay, as they would for a player)."""
        choices = list(self.channel.collect(self.name, "choice").values())
        if choices:
            self._take(first, second, int(choices[0][0]))

    def _take(self, first: str, second: str, index: int) -> None:
        i, j = np.unravel_index(index, tuple(len(o) for o in self.edge_options))
        for player, options, pick in ((first, self.edge_options[0], i), (second, self.edge_options[1], j)):
            if player == self.name:
                self.plan = options[pick]
            elif player in self.book and self.book[player].inputs is not None:
                self.book[player].inputs = options[pick]


class CooperativeGame(DistributedController):
    name = "cooperative-game"
    blocks_moves = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, option_set: str = "3x3",
                 threads: bool = False) -> None:
        """`threads=True`: see `DistributedController`; the inputs are the same as in-process."""
        if option_set not in OPTION_SETS:
            raise ValueError(f"option_set: expected one of {', '.join(OPTION_SETS)}, got {option_set!r}")
        super().__init__(design, tuning, threads, terminal="blocks")
        sizes = {v.name: len(v.inputs) for v in self.views}
        self.agents = [GameAgent(v, tuning, self.channel, option_set == "3x3", sizes, self.terminal_weight)
                       for v in self.views]
        self.by_name = {a.name: a for a in self.agents}
        self.rounds = self._edge_rounds()

    def _affected(self, edge: tuple[str, str]) -> list[str]:
        names = set(edge)
        for player in edge:
            names |= set(self.by_name[player].view.out_links)
        return [a.name for a in self.agents if a.name in names]

    def _edge_rounds(self) -> list[list[tuple[str, str]]]:
        """The graph's edges, greedily grouped into rounds of edges with disjoint affected sets."""
        order = [a.name for a in self.agents]
        edges = [(a, b) for a in order for b in order
                 if order.index(a) < order.index(b) and b in self.by_name[a].view.peers
                 and (b in self.by_name[a].view.in_links or b in self.by_name[a].view.out_links)]
        rounds: list[list[tuple[str, str]]] = []
        used: list[set[str]] = []
        for e in edges:
            affected = set(self._affected(e))
            for r, taken in zip(rounds, used):
                if not affected & taken:
                    r.append(e)
                    taken |= affected
                    break
            else:
                rounds.append([e])
                used.append(affected)
        return rounds

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: a.start())
        for edges in self.rounds:
            plays = [(e, self._affected(e)) for e in edges]
            for _, aff in plays:
                for k in aff:
                    self.by_name[k].affected_count = len(aff)
            self.phase(lambda job: job[0].propose(job[1], [k for k in job[2] if k != job[0].name]),
                       [(self.by_name[p], e[1 - s], aff) for e, aff in plays for s, p in enumerate(e)])
            self.phase(lambda job: job[0].evaluate(*job[1], [p for p in job[1] if p != job[0].name]),
                       [(self.by_name[k], e) for e, aff in plays for k in aff])
            self.phase(lambda job: job[0].decide(*job[1], [k for k in job[2] if k not in job[1]]),
                       [(self.by_name[p], e, aff) for e, aff in plays for p in e])
            self.phase(lambda job: job[0].observe(*job[1]),
                       [(self.by_name[k], e) for e, aff in plays for k in aff if k not in e])
        return self.apply()

    def events(self) -> dict[str, int]:
        out = super().events()
        fallbacks = sum(a.fallbacks for a in self.agents)
        if fallbacks:
            out["fallbacks_without_agreement"] = fallbacks
        return out
