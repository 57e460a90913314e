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

from functools import partial
from typing import Optional

from .._validate import FloatArray, Threads, positive_float
from ..batched import CopyingAgentSpec, PlanLayoutSpec, SerialGroup
from ..comm import Channel
from .base import MpcTuning, PlantDesign
from .distributed import CopyingAgent, LocalView
from .rounds import EngineRounds


class SerialAgent(CopyingAgent):
    """Agent i: its estimator and targets here; its augmented-Lagrangian QP, copies,
    multipliers and book of the peers' plans in the group's engine (`batched.SerialGroup`)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray]) -> None:
        kinds = [[k for k, used in (("inputs", link.through_inputs), ("states", link.through_states)) if used]
                 for link in view.out_links.values()]
        c = 0.5 * penalty
        super().__init__(view, tuning, channel, terminal_weight,
                         (c, c * sum("inputs" in k for k in kinds), c * sum("states" in k for k in kinds)))

    def engine_spec(self) -> tuple[CopyingAgentSpec, list[PlanLayoutSpec]]:
        """Its spec, and its iterate messages' layouts to every peer (the copies of that
        peer's variables follow in each)."""
        index, n = self.channel.index, self.horizon
        peers = [PlanLayoutSpec(index[j], c.input_width, c.state_width, c.end_width)
                 for j in self.view.peers for c in [self.codec_to(j, n)]]
        return self.copying_spec(), peers


class SerialDmpc(EngineRounds):
    name = "serial"
    iterative = True
    has_engine = True
    group: SerialGroup

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.01, threads: Threads = 1) -> None:
        """`threads=T` solves the agents of a stage on T Rust threads (True: one per core)."""
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        penalty = positive_float("penalty", penalty)
        self.agents = [SerialAgent(v, tuning, self.channel, penalty, self.terminal_weight)
                       for v in self.views]
        self.group = SerialGroup(penalty, [a.engine_spec() for a in self.agents])
        part = design.partition
        assert part is not None
        terminal_edges = [(v.name, j) for v in self.views for j in v.terminal]
        self.stages = [set(colour) for colour in part.graph.colouring(terminal_edges)]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.batch(self.start_group)
        s = 0
        while s < self.max_iterations:
            lost = self.begin_round()
            for stage in self.stages:
                self.batch(partial(self.solve_stage, stage=stage))
                self.batch(self.deliver)
            mismatches = self.per_agent(partial(self.group.update_multipliers, threads=self.threads))
            s += 1
            if self.void_round(lost):
                continue
            if self.lost_since(lost) or max(mismatches, default=0.0) < self.tolerance:
                break
        self.iterations.append(s)
        self.batch(self.finish_group)
        return self.apply()

    def solve_stage(self, agents: list[SerialAgent], stage: set[str]) -> None:
        """A stage of the sweep: the group's working agents of one colour solve and send."""
        mask = [m and a.name in stage for m, a in zip(self.mask(agents), self.agents)]
        self.channel.send_bulk("iterate", self.group.solve(mask, self.threads))

    def deliver(self, agents: list[SerialAgent]) -> None:
        """The stage's iterates into the group's mailboxes (read at the agents' next step)."""
        self.group.deliver(self.channel.receive_bulk("iterate"))
