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
4. an agent on no edge (alone, or coupled to nobody) plays alone: U_i^c ← the better, by J_i,
   of U_i^c and its selfish plan
5. apply u_i(0) of U_i^c

Under message loss (`comm.Faults`), while every agent is up, an edge round that loses a message is
void: its agents go back to the round's start (plans, books, doubts) and play it again, at most
`max_replays` times (default 8; counted as `rounds_void_by_loss`), so that a pair is agreed on
complete tables far more often. Measured on the test's run (samples 1400–2199, seeds 0 and 1):
at 40 % loss the fallbacks below fell from 1229 / 1280 to 401 / 377, J from a spill (tank 4 at
its 1.4 m rim, both pumps at their maxima while the fallbacks held the shifted pair) to 1.03 /
1.01× the fault-free one with no level more than 0.7 cm above its limit; the replays cost
transmissions (12.6 per agent per sample at 40 %, 5.9 at 20 %, against 3 without loss). When the
replays run out, or an agent is down:
a player whose proposal is lost offers its current plan only;
a decider that lacks a table (or gets one of another shape) falls back to the current pair, the
option that needs no agreement (counted as `fallbacks_without_agreement`); an observer books each
player's plan from that player's own choice. A decider's partner may still have taken the pair
(its own tables arrived), so the two may now believe different plans of each other; an agent
that fell back, or lost a player's choice, doubts that peer. Before the inputs reach the
estimators, every agent in doubt sends its plan to the doubted peer, which books it and answers
with its own (the doubt ends with the answer, counted as `plans_resynced`; without one it asks
again next sample). Nothing is sent when nothing was lost: the fault-free run, its floats and
transmissions are unchanged. Measured at 20 % loss (the test's run, samples 1400–2199 of the
benchmark, seeds 0–2): before the resync the books stayed apart for up to 374 samples (agent 2
booked qa = 0 while agent 1 applied 3.26 m³/h, agent 1 booked qb = 4 while agent 2 applied 0),
the disturbance estimates absorbed the difference (d̂ of tanks 3 and 4: ∓0.05 m), the targets
left the limits and a tank ran dry on seeds 1 and 2 (on seed 0 a level rose 5.1 cm above its
limit); with it the books differ for at most 2 samples, no level goes below 0.30 m (limit
0.2 m) and none more than 3.6 cm above its upper limit. An acknowledgement of every choice would
cost a message per sample without loss; a notice from the agent that fell back, on which its
partner also falls back, leaves the books apart whenever the notice is lost (a tank still ran
dry on two of the three seeds).

The current pair is always an option, so every edge's choice lowers (or keeps) the summed cost of
the agents it affects, and the others' costs do not change: the global cost of the chosen plans
never exceeds that of the shifted plans. For two agents there is one edge and one round, the
original game. Where states couple, each agent sends its x̂_i to the agents whose dynamics x_i
enters, at the start of the sample; they hold x_j at x̂_j over the horizon (the options move
inputs) and their estimators take it as applied (`DistributedAgent.book_estimates`).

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

from typing import Optional

import numpy as np

from .._validate import FloatArray, Threads
from ..comm import Channel
from ..models import LinearModel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, LocalView, Prediction, local_terminal_weight

OPTION_SETS = ("3x3", "2x2")
REPLAYS = 8
"""Default `max_replays`: at 40 % loss a two-agent round (four messages) is clean with
probability 0.6⁴ ≈ 0.13, so nine tries leave it unagreed with probability 0.87⁹ ≈ 0.29."""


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
        self.peer_predictions = {j: Prediction(m.a, link.b, tuning.horizon, tuning.horizon)
                                 for j, link in view.in_links.items() if link.through_inputs}
        """The responses of this agent's states to the inputs of the peers whose inputs enter its
        dynamics (`scores`)."""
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
        self.proposal_lost = False
        """Whether a player's proposal of the current edge did not arrive."""
        self.doubted: set[str] = set()
        """Peers whose plan in this agent's book may not be the one they apply (a table or a
        choice was lost), until a resync answers (`request_plans`)."""
        self.resyncs = 0

    def problems(self) -> list[MpcProblem]:
        return [self.own_qp, *self.wish_qps.values()]

    def start(self) -> None:
        self.plan = self.own_start()

    def play_alone(self) -> None:
        """The game of an agent on no edge (alone in the partition, or coupled to nobody): its
        options are the current plan and the selfish one, scored by its own cost."""
        assert self.plan is not None
        c = self.coupling().ravel()
        selfish = self.own_qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s, c=c).inputs
        costs = self.scores({self.name: [self.plan, selfish]})
        if costs[1] < costs[0]:
            self.plan = selfish

    def scores(self, options: dict[str, list[FloatArray]]) -> FloatArray:
        """This agent's cost J_i on every combination of the players' `options` ((N, n_u) plans;
        one axis per player, in the order of `options`), everyone else at its current plan
        (this agent at its own where it does not play). The predicted states are affine in each
        player's inputs: each option's response is computed once, and the combinations are
        summed by broadcasting (a player whose inputs do not enter this agent's dynamics moves
        no state)."""
        assert self.plan is not None
        shape = tuple(len(o) for o in options.values())
        n, nx = self.horizon, len(self.view.states)
        x = self.prediction.free(self.x_hat, self.coupling({p: None for p in options if p != self.name}))
        inputs = self.plan
        if self.name not in options:
            x = x + self.prediction.responses(self.plan[None])[0]
        for axis, (player, plans) in enumerate(options.items()):
            stacked = np.stack(plans)
            axes = (1,) * axis + (len(plans),) + (1,) * (len(shape) - axis - 1)
            if player == self.name:
                inputs = stacked.reshape(axes + stacked.shape[1:])
            prediction = self.prediction if player == self.name else self.peer_predictions.get(player)
            if prediction is not None:
                x = x + prediction.responses(stacked).reshape((*axes, n * nx))
        states = x.reshape((*x.shape[:-1], n, nx))
        costs = self.cost.values(self.x_hat, states, inputs, self.x_s, self.u_s, {})
        return np.broadcast_to(costs, shape)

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
        self.proposal_lost = False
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
            if payload is None:  # lost: this agent cannot score the options the others see
                self.proposal_lost = True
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
        # Flattened in the order of the pairs' index (`_take`: first player's option major).
        self.own_table = self.scores(dict(zip((first, second), self.edge_options))).ravel()
        self.expected_tables = self.affected_count - 1
        # Without a proposal this table scores other option sets than the players' (of the
        # same length, possibly): an empty table says so, and the deciders fall back.
        sent = np.zeros(0) if self.proposal_lost else self.own_table
        for k in deciders:
            self.channel.send(self.name, k, "costs", sent)

    def decide(self, first: str, second: str, observers: list[str]) -> None:
        """Sums the tables (all affected agents'), takes the least pair and tells the observers."""
        tables = self.channel.collect(self.name, "costs")
        shape = tuple(len(o) for o in self.edge_options)
        complete = len(tables) >= self.expected_tables and not self.proposal_lost
        if not complete or any(t.shape != self.own_table.shape for t in tables.values()):
            # A table is lost: no agreement on a pair; keep the pair that needs none, the
            # current plans. (Measured at 20 % loss before the resync: each agent's best reply
            # instead was worse, J 324 against 146 and 31 on seeds 0 and 1; a tank ran dry.)
            # The partner may have taken the pair, so the two books may now differ either way
            # (also where only one of the two agents' dynamics holds the other's inputs).
            self.fallbacks += 1
            self.doubted.add(second if self.name == first else first)
            index = 0
        else:
            # Summed in the partition's order, so that both deciders of the edge add the same
            # numbers in the same order and break near-ties alike (the tables of two agents at
            # an input bound can differ in the last bit only; summed in different orders, the
            # two players once took different picks, 4e-16 apart).
            names = sorted([*tables, self.name], key=self.channel.index.__getitem__)
            total = np.zeros_like(self.own_table)
            for name in names:
                total = total + (self.own_table if name == self.name else tables[name])
            self.last_table = total.reshape(shape)
            index = int(np.argmin(total))
        self._take(first, second, index)
        for k in observers:
            self.channel.send(self.name, k, "choice", np.array([float(index)]))

    def observe(self, first: str, second: str) -> None:
        """Each player's plan from that player's own choice: the two players pick alike unless
        one of them fell back, and each knows its own pick. A lost choice leaves that player's
        current plan in the book, in doubt; so does a lost proposal (the choice indexes options
        this agent does not have)."""
        choices = self.channel.collect(self.name, "choice")
        shape = tuple(len(o) for o in self.edge_options)
        for s, (player, options) in enumerate(zip((first, second), self.edge_options)):
            if player in choices and not self.proposal_lost:
                self._believe(player, options[np.unravel_index(int(choices[player][0]), shape)[s]])
            elif player in self.book and self.book[player].inputs is not None:
                self.doubted.add(player)  # this book may be wrong; the player's of it is not

    def _take(self, first: str, second: str, index: int) -> None:
        picks = np.unravel_index(index, tuple(len(o) for o in self.edge_options))
        for player, options, pick in zip((first, second), self.edge_options, picks):
            if player == self.name:
                self.plan = options[pick]
            else:
                self._believe(player, options[pick])

    def _believe(self, peer: str, inputs: FloatArray) -> None:
        """Books `inputs` as the peer's plan, where its inputs enter this agent's dynamics."""
        if peer in self.book and self.book[peer].inputs is not None:
            self.book[peer].inputs = inputs

    # -- resync after a loss: no message when nothing was lost ---------------------------------
    # A lost table or choice can leave two agents believing different plans of each other (one
    # applies the pair, the other falls back to its current plan). Left alone, the books stay
    # apart for as long as the current plans keep being chosen (measured: 374 samples at 20 %
    # loss, a tank ran dry), and each estimator is told a neighbour input that was not applied.

    def request_plans(self) -> None:
        """To every doubted peer: this agent's plan, asking for the peer's."""
        assert self.plan is not None
        for peer in self.view.peers:
            if peer in self.doubted:
                self.channel.send(self.name, peer, "plan-request", self.plan.ravel())

    def answer_plans(self) -> None:
        """Books the requesters' plans and answers each with this agent's."""
        assert self.plan is not None
        for peer, payload in self.channel.collect(self.name, "plan-request").items():
            self._believe(peer, payload.reshape(self.horizon, self.input_sizes[peer]))
            self.channel.send(self.name, peer, "plan", self.plan.ravel())

    def settle_plans(self) -> None:
        """Books the answers; a peer that answered is no longer in doubt (one that did not is
        asked again next sample)."""
        for peer, payload in self.channel.collect(self.name, "plan").items():
            self._believe(peer, payload.reshape(self.horizon, self.input_sizes[peer]))
            self.doubted.discard(peer)
            self.resyncs += 1

    # -- a round that lost a message is played again from its start ----------------------------

    def save(self) -> None:
        """What an edge's round changes: the plan, the booked plans of peers, the doubts, the
        fallbacks counted (`restore`)."""
        booked = {p: b.inputs for p, b in self.book.items()}
        self._saved = (self.plan, booked, set(self.doubted), self.fallbacks, self.last_table)

    def restore(self) -> None:
        self.plan, booked, self.doubted, self.fallbacks, self.last_table = self._saved
        for p, inputs in booked.items():
            self.book[p].inputs = inputs

    def reset(self) -> None:
        super().reset()
        self.doubted.clear()


class CooperativeGame(DistributedController):
    name = "cooperative-game"
    blocks_moves = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, option_set: str = "3x3",
                 threads: Threads = 1, max_replays: int = REPLAYS) -> None:
        """`threads`: see `DistributedController`; the inputs are the same as in-process.
        `max_replays`: how often an edge's round that lost a message is played again in a
        sample (module doc; 0: never)."""
        if option_set not in OPTION_SETS:
            raise ValueError(f"option_set: expected one of {', '.join(OPTION_SETS)}, got {option_set!r}")
        if isinstance(max_replays, bool) or not isinstance(max_replays, int) or max_replays < 0:
            raise ValueError(f"max_replays: expected an integer ≥ 0, got {max_replays!r}")
        super().__init__(design, tuning, threads, terminal="blocks")
        self.max_replays = max_replays
        sizes = {v.name: len(v.inputs) for v in self.views}
        self.agents = [GameAgent(v, tuning, self.channel, option_set == "3x3", sizes, self.terminal_weight)
                       for v in self.views]
        self.by_name = {a.name: a for a in self.agents}
        self.position = {a.name: k for k, a in enumerate(self.agents)}
        self.rounds = self._edge_rounds()
        """The rounds of plays: each play an edge and its affected agents, in the partition's
        order (built once: the graph does not change)."""
        on_edges = {p for plays in self.rounds for edge, _ in plays for p in edge}
        self.lonely = [a.name for a in self.agents if a.name not in on_edges]
        """Agents on no edge, which play the game alone (`GameAgent.play_alone`): without it
        they would hold their first plan (measured: an offset of 0.97 on a one-agent plant)."""
        part = design.partition
        assert part is not None
        self.state_coupled = part.graph.state_coupled
        """Whether agents send their state estimates to the agents whose dynamics their states
        enter, each sample (the plans carry inputs only)."""

    def _affected(self, edge: tuple[str, str]) -> list[str]:
        names = set(edge)
        for player in edge:
            names |= set(self.by_name[player].view.out_links)
        return sorted(names, key=self.position.__getitem__)

    def _edge_rounds(self) -> list[list[tuple[tuple[str, str], list[str]]]]:
        """The graph's edges, in the partition's order, greedily grouped into rounds of edges
        with disjoint affected sets."""
        edges = [(a.name, b) for a in self.agents
                 for b in sorted(a.view.peers, key=self.position.__getitem__)
                 if self.position[a.name] < self.position[b]
                 and (b in a.view.in_links or b in a.view.out_links)]
        rounds: list[list[tuple[tuple[str, str], list[str]]]] = []
        used: list[set[str]] = []
        for e in edges:
            affected = self._affected(e)
            for plays, taken in zip(rounds, used):
                if not taken.intersection(affected):
                    plays.append((e, affected))
                    taken.update(affected)
                    break
            else:
                rounds.append([(e, affected)])
                used.append(set(affected))
        return rounds

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: a.start())
        if self.state_coupled:
            self.phase(lambda a: a.share_estimate())
            self.phase(lambda a: a.book_estimates(a.channel.collect(a.name, "estimate")))
        for plays in self.rounds:
            for _, aff in plays:
                for k in aff:
                    self.by_name[k].affected_count = len(aff)
            self._play_round(plays)
        if self.lonely:
            self.phase(lambda a: a.play_alone(), [self.by_name[n] for n in self.lonely])
        # Before the inputs reach the estimators: the books of agents in doubt made to agree.
        self.phase(lambda a: a.request_plans())
        self.phase(lambda a: a.answer_plans())
        self.phase(lambda a: a.settle_plans())
        return self.apply()

    def _play_round(self, plays: list[tuple[tuple[str, str], list[str]]]) -> None:
        """One round of edges (steps 3a–d); under message loss, while every agent is up, a round
        that lost a message is void: its agents go back to its start and play it again, at most
        `max_replays` times (counted as `rounds_void_by_loss`). Only with `Faults.message_loss` > 0,
        as in `rounds.EngineRounds`: other fault models go to the fallbacks at once."""
        affected = [self.by_name[k] for _, aff in plays for k in aff]
        lossy = self.channel.faults.message_loss > 0.0
        for attempt in range(self.max_replays + 1):
            lost = self.channel.lost_in_sample
            if lossy:
                self.phase(lambda a: a.save(), affected)
            self.phase(lambda job: job[0].propose(job[1], [k for k in job[2] if k != job[0].name]),
                       [(self.by_name[p], e[1 - s], aff) for e, aff in plays for s, p in enumerate(e)])
            self.phase(lambda job: job[0].evaluate(*job[1], [p for p in job[1] if p != job[0].name]),
                       [(self.by_name[k], e) for e, aff in plays for k in aff])
            self.phase(lambda job: job[0].decide(*job[1], [k for k in job[2] if k not in job[1]]),
                       [(self.by_name[p], e, aff) for e, aff in plays for p in e])
            self.phase(lambda job: job[0].observe(*job[1]),
                       [(self.by_name[k], e) for e, aff in plays for k in aff if k not in e])
            if (not lossy or self.channel.lost_in_sample == lost or attempt == self.max_replays
                    or self.outage_now()):
                return
            self.phase(lambda a: a.restore(), affected)
            self.void_rounds += 1

    def events(self) -> dict[str, int]:
        out = super().events()
        fallbacks = sum(self.each_agent(lambda a: a.fallbacks))
        if fallbacks:
            out["fallbacks_without_agreement"] = fallbacks
        resyncs = sum(self.each_agent(lambda a: a.resyncs))
        if resyncs:
            out["plans_resynced"] = resyncs
        return out
