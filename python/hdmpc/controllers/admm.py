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

Joint rows (`PlantDesign.joint`) shared by agents without dynamic coupling: the exchange
(sharing) form of Boyd et al. §7.3 instead (`ExchangeAdmm`, which `Admm(...)` builds for such a
design). With w_i = G_i u_i,k agent i's contributions to the shared rows Σ_i w_i ≤ g (per row r
and stage k, n_r agents take part), per sample:

1. as step 1 above; the coordinator shifts its w_i, w̄, z̄ and scaled duals y by a stage
2. iterate p = 0, 1, …:
   a. coordinator → agent i: the target c_i = w_i − w̄ + z̄ − y of its rows
   b. agent i: u_i ← argmin J_i(u_i) + ρ/2 Σ_k ‖G_i u_i,k − c_i,k‖² over its local limits; w_i to
      the coordinator
   c. coordinator: w̄ = Σ_i w_i / n_r, z̄ = min(w̄ + y, g / n_r) (the projection on the shared row),
      y ← y + w̄ − z̄; primal residual ‖Σ_i w_i − n_r z̄‖∞, dual residual the largest change of any
      z_i = w_i − w̄ + z̄, both in the rows' units
   d. stop when both are ≤ `tolerance`, or after `max_iterations`
3. the primal recovery of `dual_decomposition` (θ towards its hold input, counted), then u_i,0

At a fixed point Σ_i w_i ≤ g with the prices ρ y as multipliers: the centralized optimum. The
penalty defaults to ρ = 100/L, L = λ_max(Σ_i R_i H_i⁻¹ R_iᵀ) the dual's Lipschitz constant (so
in cost per row unit²): of 0.3/L, 1/L, 3/L, 10/L, 30/L and 100/L, the fewest iterations to 1e-9
over five of the tests' plants (mean per sample 430, 270, 53, 54 and 1302; 10/L gave 58 to over
3000, and ρ = 1/√(λ_min λ_max) of QP-optimal ADMM tunings did not predict the best one here).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any, ClassVar, Optional

import numpy as np

from .._validate import FloatArray, positive_float
from ..batched import AdmmGroup, CopyingAgentSpec, PlanLayoutSpec
from ..comm import Channel
from .base import MpcTuning, PlantDesign
from .distributed import CopyingAgent, LocalView
from .distributed.views import JointPolicy
from .dual_decomposition import COORDINATOR, Coordinated, PricedAgent, RowCoordinator, SharedRows, shift_stage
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

    def __new__(cls, design: PlantDesign, *args: Any, **kwargs: Any) -> Admm:
        """The exchange form for a design whose agents have joint rows and no dynamic coupling."""
        part = design.partition
        if cls is Admm and design.joint and part is not None and not part.graph.links:
            return super().__new__(ExchangeAdmm)
        return super().__new__(cls)

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.05, threads: bool = False) -> None:
        """`penalty`: ρ, per (unit of the coupling variables)²; `tolerance`: ε of the residual
        test, in the coupling variables' units (the four-tank: m³/h); `threads`: the agents'
        local QPs solved in parallel (Rust threads, one per core)."""
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.penalty = positive_float("penalty", penalty)
        self.agents = [self.make_agent(v, tuning) for v in self.views]
        self.group = AdmmGroup(self.penalty, [a.engine_spec() for a in self.agents])

    def make_agent(self, view: LocalView, tuning: MpcTuning) -> AdmmAgent:
        """Agent `view.name` of this scheme (`admm_nmpc` builds its nonlinear agents here)."""
        return AdmmAgent(view, tuning, self.channel, self.penalty, self.terminal_weight)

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


class SharingAgent(PricedAgent):
    """Agent i of the exchange form: its local QP plus ρ/2 Σ_k ‖G_i u_i,k − c_i,k‖² (step 2b)."""

    message: ClassVar[str] = "targets"

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, rows: list[int],
                 block: FloatArray, penalty: float) -> None:
        super().__init__(view, tuning, channel, rows, block, r_extra=0.5 * penalty * block.T @ block)
        self.penalty = penalty

    def linear_term(self, targets: FloatArray) -> FloatArray:
        """−ρ (c_k − G_i u_s)ᵀ G_i per stage: the QP weighs ‖u − u_s‖² with R + ρ/2 G_iᵀG_i, whose
        cross term with u_s is undone here, so that the added cost is ρ/2 ‖G_i u − c‖²."""
        return -self.penalty * (targets - self.u_s @ self.block.T) @ self.block


class ExchangeCoordinator(RowCoordinator):
    """The exchange form's coordinator: w̄, z̄ and the scaled duals y of the shared rows."""

    def __init__(self, channel: Channel, agents: Sequence[PricedAgent], limit: FloatArray,
                 hold_rows: FloatArray) -> None:
        super().__init__(channel, agents, limit, hold_rows)
        self.count = np.zeros(len(limit))
        """n_r, the agents in each shared row."""
        for a in agents:
            self.count[a.rows] += 1
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.mean, self.zbar, self.duals = (np.zeros_like(self.rows) for _ in range(3))
        self.primal = self.dual = np.inf

    def start(self) -> None:
        """Step 1: w_i, z̄ and y shifted by a stage (w̄ from the shifted w_i)."""
        super().start()
        self.zbar, self.duals = shift_stage(self.zbar), shift_stage(self.duals)
        self.mean = self.summed() / self.count

    def _local(self, a: PricedAgent) -> FloatArray:
        """z_i = w_i − w̄ + z̄ on agent a's rows."""
        return self.contributions[a.name] - self.mean[:, a.rows] + self.zbar[:, a.rows]

    def send_targets(self) -> None:
        """Step 2a."""
        for a in self.agents:
            if a.rows:
                self.channel.send(COORDINATOR, a.name, "targets", self._local(a) - self.duals[:, a.rows])

    def update(self) -> None:
        """Step 2c (a lost contribution: its last one)."""
        before = {a.name: self._local(a) for a in self.agents if a.rows}
        self.gather()
        self.mean = self.rows / self.count
        self.zbar = np.minimum(self.mean + self.duals, self.limit / self.count)
        self.duals = self.duals + self.mean - self.zbar
        self.primal = float(np.abs(self.rows - self.count * self.zbar).max(initial=0.0))
        self.dual = max((float(np.abs(self._local(a) - before[a.name]).max(initial=0.0))
                         for a in self.agents if a.rows), default=0.0)


class ExchangeAdmm(Coordinated, Admm):
    """`admm` on agents without dynamic coupling that share joint rows: the exchange form (the
    module's second algorithm box)."""

    has_engine = False
    placeable: ClassVar[bool] = False
    """The coordinator reads its agents' results between rounds: one process."""
    services: ClassVar[tuple[str, ...]] = (COORDINATOR,)
    joint_policy: ClassVar[JointPolicy] = "all"

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: Optional[float] = None, threads: bool = False) -> None:
        """`penalty`: ρ, per (unit of the rows)² (default 100/L); `tolerance`: of both residuals,
        in the rows' units."""
        shared = SharedRows(design, self.name)
        EngineRounds.__init__(self, design, tuning, threads)  # not Admm's: no consensus engine
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.penalty = 100.0 / shared.lipschitz(self.views, tuning) if penalty is None else \
            positive_float("penalty", penalty)
        self.agents = [SharingAgent(v, tuning, self.channel, *shared.of(v), self.penalty) for v in self.views]
        self.hold = shared.hold
        self.coordinator = ExchangeCoordinator(self.channel, self.agents, shared.limit, shared.hold_rows)

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        c = self.coordinator
        self.serve(c.start)
        p = 0
        while p < self.max_iterations:
            lost = self.channel.lost_in_sample
            self.serve(c.send_targets)
            self.phase(partial(PricedAgent.respond, iteration=p))
            self.serve(c.update)
            p += 1
            if (c.primal <= self.tolerance and c.dual <= self.tolerance) or self.lost_since(lost):
                break
        self.iterations.append(p)
        return self.recovered_inputs()
