"""Consensus ADMM on the interconnection variables (Boyd, Parikh, Chu, Peleato, Eckstein, Found.
Trends Mach. Learn. 3(1), 2011, §7; for DMPC: Conte, Summers, Zeilinger, Morari & Jones, IEEE CDC
2012), for M agents on any coupling graph: the ninth row of `hdmpc fourtank`.

Agent i owns its coupling variables Z_i (its inputs where an out-neighbour's dynamics use them,
its states x_i,0..x_i,N−1 where A_ki ≠ 0) and keeps local copies ṽ_ij of its in-neighbours' (as
`serial` does, `CopyingQp`). Every copy, and the owner's own value, must agree with the consensus
value z_j, which the owner holds. Per sample:

1. (x̂_i, d̂_i) ← local estimator; d̂_i to the target layer; targets from it
2. z, the scaled duals y and the peers' consensus values ← the previous sample's, shifted
3. iterate p = 0, 1, … (every agent at once):
   a. (U_i, ṽ_i) ← argmin J_i(U_i, ṽ_i) + y_iᵀZ_i + ρ/2 ‖Z_i − z_i‖²
                               + Σ_{j ∈ in(i)} [y_ijᵀ ṽ_ij + ρ/2 ‖ṽ_ij − z_j‖²]   s.t. local limits
      send each in-neighbour j the copy ṽ_ij
   b. each owner: z_j ← the mean of its own Z_j and the copies it received (the duals of one z
      sum to zero after the first update, so they drop out of the mean); primal residual
      r_j = ‖(Z_j, ṽ_·j) − z_j‖, dual residual s_j = ρ √(copies + 1) ‖z_j − z_j^prev‖; send z_j
      (with x_jN − x_s,j for the terminal cross terms) to the agents that copy it
   c. y ← y + ρ (value − z) for the own variables and every copy
   d. stop when every owner has r_j ≤ √p_j ε and s_j ≤ √p_j ε (Boyd §3.3.1's absolute test,
      p_j the number of entries it sums; the relative part needs the other agents' duals and is
      left out), taken at the round's barrier, or after `max_iterations`
4. apply u_i(0)

J_i is the agent's share of the centralized cost (`LocalCost`), the terminal cross terms at the
peers' latest terminal deviations: at a fixed point every copy equals its owner's value and the
stationarity conditions of Σ_i J_i hold, so ADMM reaches the centralized optimum. The penalty ρ
and the tolerance are ours (no benchmark publishes them); ρ = 0.05 (m³/h)⁻² was the fastest of
0.01, 0.02, 0.05, 0.1, 0.2 on the four-tank (iterations per sample at the default tolerance,
tests/benchmarks). Iterations per sample are in `iterations` and the report's events.
"""

from __future__ import annotations

from typing import Optional

from .._validate import FloatArray, positive_float
from ..batched import AdmmGroup, CopyingAgentSpec, PlanLayoutSpec
from ..comm import Channel
from .base import MpcTuning, PlantDesign
from .distributed import CopyingAgent, LocalView
from .rounds import EngineRounds


class AdmmAgent(CopyingAgent):
    """Agent i: its estimator and targets here; its QP, multipliers, consensus values, copies
    and book of the peers' plans in the group's engine (`batched.AdmmGroup`)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray]) -> None:
        links = view.out_links.values()
        self.owned = [k for k, used in (("inputs", any(lk.through_inputs for lk in links)),
                                        ("states", any(lk.through_states for lk in links))) if used]
        half = 0.5 * penalty
        own_weights = tuple(half if kind in self.owned else 0.0 for kind in ("inputs", "states"))
        super().__init__(view, tuning, channel, terminal_weight, (half, *own_weights))

    def engine_spec(self) -> tuple[CopyingAgentSpec, bool, bool, list[PlanLayoutSpec]]:
        audience = self.audience_layouts(self.horizon)
        return self.copying_spec(), "inputs" in self.owned, "states" in self.owned, audience


class Admm(EngineRounds):
    name = "admm"
    iterative = True
    has_engine = True
    group: AdmmGroup

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.05, threads: bool = False) -> None:
        """`penalty`: ρ, per (unit of the coupling variables)²; `tolerance`: ε of the residual
        test, in the coupling variables' units (the four-tank: m³/h); `threads`: the agents'
        local QPs solved in parallel (Rust threads, one per core)."""
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.penalty = positive_float("penalty", penalty)
        self.agents = [AdmmAgent(v, tuning, self.channel, self.penalty, self.terminal_weight)
                       for v in self.views]
        self.group = AdmmGroup(self.penalty, [a.engine_spec() for a in self.agents])

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.batch(self.start_group)
        p = 0
        while p < self.max_iterations:
            lost = self.begin_round()
            self.batch(self.solve)
            residuals = self.per_agent(self.average)
            self.batch(self.update_duals)
            p += 1
            if self.void_round(lost):
                continue
            eps2 = self.tolerance ** 2
            if self.lost_since(lost) or all(r <= e * eps2 and s <= e * eps2 for r, s, e in residuals):
                break
        self.iterations.append(p)
        self.batch(self.finish_group)
        return self.apply()

    def solve(self, agents: list[AdmmAgent]) -> None:
        """Step a for a group's working agents: their QPs, their copies to the owners."""
        self.channel.send_bulk("copies", self.group.solve(self.mask(agents), self.threads))

    def average(self, mask: list[bool]) -> list[tuple[float, float, float]]:
        """Step b: (r², s², entries) of every agent ((0, 0, 0) outside `mask`); the consensus
        values to the agents that copy them."""
        residuals, consensus = self.group.average(mask, self.channel.receive_bulk("copies"))
        self.channel.send_bulk("consensus", consensus)
        out = [(0.0, 0.0, 0.0)] * len(mask)
        for k, row in zip((k for k, on in enumerate(mask) if on), residuals.tolist()):
            out[k] = tuple(row)
        return out

    def update_duals(self, agents: list[AdmmAgent]) -> None:
        """Step c for a group's working agents."""
        self.group.update_duals(self.mask(agents), self.channel.receive_bulk("consensus"))
