"""Serial DMPC (Negenborn, De Schutter, Hellendoorn, Engineering Applications of Artificial
Intelligence 21, 2008; row 8 of Table 2.2), for M agents on any coupling graph.

Agent i keeps local copies ṽ_ij of the interconnection variables it depends on: the inputs of
each in-neighbour j where B_ij ≠ 0 and its states x_j,0..x_j,N−1 where A_ij ≠ 0 (`CopyingQp`).
The consistency constraints ṽ_ij = Z_j are priced by an augmented Lagrangian with multipliers
λ_ij and penalty c. Per sample:

1. (x̂_i, d̂_i) ← local estimator; d̂_i to the target layer; targets from it
2. λ, the copies and the peers' last iterates ← the previous sample's, shifted
3. repeat over outer iterations s, one Gauss–Seidel sweep each:
   for each colour of the graph in turn (agents of one colour are not coupled, so they solve
   at the same time, each with its peers' newest iterates):
      (U_i, ṽ_i) ← argmin J_i(U_i, ṽ_i) + Σ_{j ∈ in(i)} [λ_ijᵀ ṽ_ij + c/2 ‖ṽ_ij − Z_j‖²]
                                         + Σ_{k ∈ out(i)} [−λ_kiᵀ Z_i + c/2 ‖ṽ_ki − Z_i‖²]
                   s.t. own limits and the copied inputs' limits
      (J_i: the agent's share of the centralized cost, with the terminal cross terms at the
      peers' latest terminal deviations); send (U_i, X_i, ṽ_i, x_iN − x_s,i) to its peers,
      each what it uses
   λ_ij ← λ_ij + c (ṽ_ij − Z_j), and each agent mirrors its out-neighbours' λ_ki from the
   copies they sent (no message needed)
   stop when every mismatch ‖ṽ_ij − Z_j‖∞ < `tolerance` (each agent's own test, taken at the
   sweep's barrier) or after `max_iterations`
4. apply u_i(0)

Order: the greedy colouring of `CouplingGraph.colouring` over the dynamic and terminal couplings,
agents in the partition's order; for the four-tank, agent 1 then agent 2. At a fixed point
ṽ_ij = Z_j and the stationarity conditions of Σ_i J_i hold: the scheme reaches the centralized
optimum. Penalty c (default 0.01 per (m³/h)², the fastest of 0.01, 0.05, 0.2, 1 in our
convergence measurements on the four-tank) and the shifted warm start are our choices; the
paper's are not public.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from .._validate import FloatArray, positive_float
from ..comm import Channel
from .base import MpcTuning, PlantDesign
from .distributed import CopyingAgent, CopyingQp, DistributedAgent, DistributedController, LocalView


class CopyExchange:
    """The iterate messages of the copying schemes: to each peer, what it uses of this agent's
    plan, this agent's copies of that peer's variables, and the terminal deviation."""

    def __init__(self, agent: DistributedAgent, local: CopyingQp) -> None:
        self.agent, self.local = agent, local
        view = agent.view
        # What each out-neighbour copies of this agent: the (kind, matrix) blocks of its copy.
        self.copied_by = {k: [kind for kind, used in (("inputs", link.through_inputs),
                                                      ("states", link.through_states)) if used]
                          for k, link in view.out_links.items()}
        self.own_input_copiers = sum("inputs" in kinds for kinds in self.copied_by.values())
        self.own_state_copiers = sum("states" in kinds for kinds in self.copied_by.values())

    def payload(self, receiver: str, plan: FloatArray, trajectory: FloatArray, end: FloatArray,
                copies: dict[int, FloatArray]) -> FloatArray:
        codec = self.agent.codec_to(receiver, self.agent.horizon)
        mine = [copies[k] for k, b in enumerate(self.local.blocks) if b.owner == receiver]
        return np.concatenate([codec.pack(plan, trajectory, end), *(c.ravel() for c in mine)])

    def read(self, sender: str, payload: FloatArray) -> list[FloatArray]:
        """Stores the sender's plan in the book; returns its copies of this agent's variables,
        in the order of `copied_by[sender]`."""
        a = self.agent
        codec = a.codec_from(sender, a.horizon)
        plan, _ = codec.unpack(payload[: codec.size], lambda moves: moves)
        a.book[sender] = plan
        rest = payload[codec.size:]
        widths = {"inputs": len(a.view.inputs), "states": len(a.view.states)}
        out, at = [], 0
        for kind in self.copied_by.get(sender, []):
            size = a.horizon * widths[kind]
            out.append(rest[at: at + size].reshape(a.horizon, widths[kind]))
            at += size
        return out


class SerialAgent(CopyingAgent):
    carried = ("copies", "multipliers", "their_copies", "their_multipliers")

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray]) -> None:
        kinds = [[k for k, used in (("inputs", link.through_inputs), ("states", link.through_states)) if used]
                 for link in view.out_links.values()]
        c = 0.5 * penalty
        super().__init__(view, tuning, channel, terminal_weight,
                         (c, c * sum("inputs" in k for k in kinds), c * sum("states" in k for k in kinds)))
        self.penalty = penalty
        self.exchange = CopyExchange(self, self.local)
        self.copies: dict[int, FloatArray] = {}
        self.multipliers: dict[int, FloatArray] = {}
        self.their_copies: dict[str, list[FloatArray]] = {}
        self.their_multipliers: dict[str, list[FloatArray]] = {}

    def first_sample(self) -> None:
        n = self.horizon
        for k, b in enumerate(self.local.blocks):
            self.copies[k] = self.peer_value(b.owner, b.kind).copy()
            self.multipliers[k] = np.zeros((n, b.matrix.shape[1]))
        for j, kinds in self.exchange.copied_by.items():
            self.their_copies[j] = [self.own_value(kind).copy() for kind in kinds]
            self.their_multipliers[j] = [np.zeros_like(c) for c in self.their_copies[j]]

    def solve(self) -> None:
        """The augmented-Lagrangian QP over (U_i, ṽ_i), then sends the iterate to the peers."""
        c, n = self.penalty, self.horizon
        nu, nx = len(self.view.inputs), len(self.view.states)
        lin = np.zeros((n, self.local.width))
        lin[:, :nu] = -2.0 * (self.u_s @ self.cost.r)
        lin_x = np.zeros((n, nx))
        for j, kinds in self.exchange.copied_by.items():
            for kind, copy, mult in zip(kinds, self.their_copies[j], self.their_multipliers[j]):
                if kind == "inputs":
                    lin[:, :nu] += -c * copy - mult
                else:  # on x_1..x_N−1; the own-state penalty built into Q is centred on x_s
                    lin_x[:-1] += -c * copy[1:] - mult[1:] + c * self.x_s
        for k, b in enumerate(self.local.blocks):
            lin[:, b.columns] = -c * self.peer_value(b.owner, b.kind) + self.multipliers[k]
        lin_x[-1] += self.cost.cross_gradient(self.ends())
        self.plan, self.copies, self.states = self.local.solve(self, lin, lin_x)
        trajectory, end = self.state_trajectory(self.states), self.states[-1] - self.x_s
        for j in self.view.peers:
            payload = self.exchange.payload(j, self.plan, trajectory, end, self.copies)
            if payload.size:
                self.channel.send(self.name, j, "iterate", payload)

    def receive(self) -> None:
        for j, payload in self.channel.collect(self.name, "iterate").items():
            copies = self.exchange.read(j, payload)
            if j in self.exchange.copied_by:
                self.their_copies[j] = copies

    def update_multipliers(self) -> float:
        """λ_ij += c (ṽ_ij − Z_j) and the mirror update of the out-neighbours' λ_ki (they sent
        their copies, so no message is needed); returns this agent's largest mismatch."""
        mismatch = 0.0
        for k, b in enumerate(self.local.blocks):
            gap = self.copies[k] - self.peer_value(b.owner, b.kind)
            self.multipliers[k] = self.multipliers[k] + self.penalty * gap
            mismatch = max(mismatch, float(np.abs(gap).max()))
        for j, kinds in self.exchange.copied_by.items():
            self.their_multipliers[j] = [
                mult + self.penalty * (copy - self.own_value(kind))
                for kind, copy, mult in zip(kinds, self.their_copies[j], self.their_multipliers[j])
            ]
        return mismatch


class SerialDmpc(DistributedController):
    name = "serial"
    iterative = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.01, threads: bool = False) -> None:
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        penalty = positive_float("penalty", penalty)
        self.agents = [SerialAgent(v, tuning, self.channel, penalty, self.terminal_weight)
                       for v in self.views]
        part = design.partition
        assert part is not None
        terminal_edges = [(v.name, j) for v in self.views for j in v.terminal]
        by_name = {a.name: a for a in self.agents}
        self.stages = [[by_name[n] for n in colour] for colour in part.graph.colouring(terminal_edges)]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: a.start())
        s = 0
        while s < self.max_iterations:
            lost = self.channel.lost_in_sample
            for stage in self.stages:
                self.phase(lambda a: (a.receive(), a.solve()), stage)
            self.phase(lambda a: a.receive())
            mismatches = self.phase(lambda a: a.update_multipliers())
            s += 1
            if self.lost_since(lost) or max(mismatches, default=0.0) < self.tolerance:
                break
        self.iterations.append(s)
        return self.apply()
