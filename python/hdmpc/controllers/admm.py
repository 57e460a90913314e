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

Joint rows (`PlantDesign.joint`): the exchange (sharing) form of Boyd et al. §7.3 on top
(`ExchangeAdmm`, which `Admm(...)` builds for such a design), with or without dynamic coupling:
one ADMM whose second block holds the consensus values and the exchange variables z_i, so both
are updated from the same iterate. With w_i = G_i u_i,k agent i's contributions to the shared
rows Σ_i w_i ≤ g (per row r and stage k, n_r agents take part), per sample:

1. as steps 1–2 above; the coordinator shifts its w_i, w̄, z̄ and scaled duals y by a stage
2. iterate p = 0, 1, …:
   a. coordinator → agent i: the target c_i = w_i − w̄ + z̄ − y of its rows
   b. agent i: step 3a with ρ_e/2 Σ_k ‖G_i u_i,k − c_i,k‖² added; w_i to the coordinator
   c. steps 3b–3c (none without dynamic coupling)
   d. coordinator: w̄ = Σ_i w_i / n_r, z̄ = min(w̄ + y, g / n_r) (the projection on the shared row),
      y ← y + w̄ − z̄; primal residual ‖Σ_i w_i − n_r z̄‖∞, dual residual the largest change of any
      z_i = w_i − w̄ + z̄, both in the rows' units
   e. stop when these and step 3d's test are all within `tolerance`, or after `max_iterations`
3. the primal recovery of `dual_decomposition` (θ towards its hold input, counted), then u_i,0

At a fixed point Σ_i w_i ≤ g with the prices ρ_e y as multipliers and every copy at its owner's
value: the centralized optimum. The penalty defaults to ρ_e = 100/L, L = λ_max(Σ_i R_i H_i⁻¹ R_iᵀ)
from the agents' own condensed Hessians (the dual's Lipschitz constant without dynamic coupling,
in cost per row unit²): of 0.3/L, 1/L, 3/L, 10/L, 30/L and 100/L, the fewest iterations to 1e-9
over five of the tests' uncoupled plants (mean per sample 430, 270, 53, 54 and 1302; 10/L gave 58
to over 3000, and ρ = 1/√(λ_min λ_max) of QP-optimal ADMM tunings did not predict the best one
here). A lost message voids the round for the coordinator too (`rounds`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Optional

import numpy as np

from .._validate import FloatArray, Threads, positive_float
from ..batched import AdmmGroup, CopyingAgentSpec, PlanLayoutSpec
from ..comm import Channel
from .base import MpcTuning, PlantDesign
from .distributed import CopyingAgent, LocalView
from .distributed.views import JointPolicy
from .dual_decomposition import COORDINATOR, Coordinated, RowCoordinator, RowsAgent, SharedRows, shift_stage
from .rounds import EngineRounds


class AdmmAgent(CopyingAgent):
    """Agent i: its estimator and targets here; its QP, multipliers, consensus values, copies
    and book of the peers' plans in the group's engine (`batched.AdmmGroup`)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray], r_extra: Optional[FloatArray] = None) -> None:
        links = view.out_links.values()
        self.owned = [k for k, used in (("inputs", any(lk.through_inputs for lk in links)),
                                        ("states", any(lk.through_states for lk in links))) if used]
        half = 0.5 * penalty
        own_weights = tuple(half if kind in self.owned else 0.0 for kind in ("inputs", "states"))
        super().__init__(view, tuning, channel, terminal_weight, (half, *own_weights), r_extra)

    def engine_spec(self) -> tuple[CopyingAgentSpec, bool, bool, list[PlanLayoutSpec]]:
        audience = self.audience_layouts(self.horizon)
        return self.copying_spec(), "inputs" in self.owned, "states" in self.owned, audience


class Admm(EngineRounds):
    name = "admm"
    iterative = True
    has_engine = True
    group: AdmmGroup

    def __new__(cls, design: PlantDesign, *args: Any, **kwargs: Any) -> Admm:
        """The exchange form on top for a design with joint rows."""
        if cls is Admm and design.joint:
            return super().__new__(ExchangeAdmm)
        return super().__new__(cls)

    @classmethod
    def placeable_on(cls, design: PlantDesign) -> bool:
        """Not with joint rows: `ExchangeAdmm`'s coordinator reads the agents between rounds."""
        return cls.placeable and not design.joint

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.05, threads: Threads = 1) -> None:
        """`penalty`: ρ, per (unit of the coupling variables)²; `tolerance`: ε of the residual
        test, in the coupling variables' units (the four-tank: m³/h); `threads`: the threads T
        the agents' local QPs are solved on (Rust threads; True: one per core)."""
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
        residuals, consensus = self.group.average(mask, self.channel.receive_bulk("copies"), self.threads)
        self.channel.send_bulk("consensus", consensus)
        out = [(0.0, 0.0, 0.0)] * len(mask)
        for k, row in zip((k for k, on in enumerate(mask) if on), residuals.tolist()):
            out[k] = tuple(row)
        return out

    def update_duals(self, agents: list[AdmmAgent]) -> None:
        """Step c for a group's working agents."""
        self.group.update_duals(self.mask(agents), self.channel.receive_bulk("consensus"), self.threads)


class ExchangeAgent(RowsAgent, AdmmAgent):
    """Agent i of the exchange form: its ADMM agent plus ρ_e/2 Σ_k ‖G_i u_i,k − c_i,k‖² on the
    shared rows it takes part in (step 2b): ρ_e/2 G_iᵀG_i in its QP's input weight, the rest a
    linear term set each round."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray], rows: list[int], block: FloatArray,
                 row_penalty: float) -> None:
        self.rows, self.block, self.row_penalty = rows, block, row_penalty
        super().__init__(view, tuning, channel, penalty, terminal_weight,
                         r_extra=0.5 * row_penalty * block.T @ block)
        self._targets = np.zeros((tuning.horizon, len(rows)))
        """The coordinator's last targets (kept when one is lost)."""

    def input_terms(self) -> FloatArray:
        """−ρ_e c_i,kᵀ G_i per stage (N, n_u,i), from the targets received: with the weight in
        the QP, the added cost is ρ_e/2 ‖G_i u − c‖² (the engine's inputs are deviations)."""
        received = self.channel.collect(self.name, "targets").get(COORDINATOR)
        if received is not None:
            self._targets = received.reshape(self.horizon, len(self.rows))
        return -self.row_penalty * self._targets @ self.block


class ExchangeCoordinator(RowCoordinator):
    """The exchange form's coordinator: w̄, z̄ and the scaled duals y of the shared rows."""

    def __init__(self, channel: Channel, agents: Sequence[RowsAgent], limit: FloatArray,
                 hold_rows: FloatArray) -> None:
        super().__init__(channel, agents, limit, hold_rows)
        self.count = np.zeros(len(limit))
        """n_r, the agents in each shared row."""
        for a in agents:
            self.count[a.rows] += 1
        self.reset()
        self._saved = self._state()

    def reset(self) -> None:
        super().reset()
        self.mean, self.zbar, self.duals = (np.zeros_like(self.rows) for _ in range(3))
        self.primal = self.dual = np.inf

    def _state(self) -> tuple[Any, ...]:
        return dict(self.contributions), self.rows, self.mean, self.zbar, self.duals

    def save(self) -> None:
        """Keeps what a round changes (its arrays are replaced, never written in place)."""
        self._saved = self._state()

    def restore(self) -> None:
        """Back to the last `save` (a void round)."""
        contributions, self.rows, self.mean, self.zbar, self.duals = self._saved
        self.contributions = dict(contributions)
        self.primal = self.dual = np.inf

    def start(self) -> None:
        """Step 1: w_i, z̄ and y shifted by a stage (w̄ from the shifted w_i)."""
        super().start()
        self.zbar, self.duals = shift_stage(self.zbar), shift_stage(self.duals)
        self.mean = self.summed() / self.count

    def _local(self, a: RowsAgent) -> FloatArray:
        """z_i = w_i − w̄ + z̄ on agent a's rows."""
        return self.contributions[a.name] - self.mean[:, a.rows] + self.zbar[:, a.rows]

    def send_targets(self) -> None:
        """Step 2a."""
        for a in self.agents:
            if a.rows:
                self.channel.send(COORDINATOR, a.name, "targets", self._local(a) - self.duals[:, a.rows])

    def update(self) -> None:
        """Step 2d (a lost contribution: its last one)."""
        before = {a.name: self._local(a) for a in self.agents if a.rows}
        self.gather()
        self.mean = self.rows / self.count
        self.zbar = np.minimum(self.mean + self.duals, self.limit / self.count)
        self.duals = self.duals + self.mean - self.zbar
        self.primal = float(np.abs(self.rows - self.count * self.zbar).max(initial=0.0))
        self.dual = max((float(np.abs(self._local(a) - before[a.name]).max(initial=0.0))
                         for a in self.agents if a.rows), default=0.0)


class ExchangeAdmm(Coordinated, Admm):
    """`admm` on a design with joint rows: the consensus of `Admm` and the exchange form on the
    shared rows (the module's second algorithm box)."""

    placeable: ClassVar[bool] = False
    """The coordinator reads its agents' results between rounds: one process."""
    services: ClassVar[tuple[str, ...]] = (COORDINATOR,)
    joint_policy: ClassVar[JointPolicy] = "all"
    agents: list[ExchangeAgent]  # type: ignore[assignment]

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.05, row_penalty: Optional[float] = None,
                 threads: Threads = 1) -> None:
        """`penalty`: ρ of the consensus, per (unit of the coupling variables)²; `row_penalty`:
        ρ_e of the exchange, per (unit of the rows)² (default 100/L); `tolerance`: of every
        residual, in its variables' units."""
        shared = SharedRows(design, self.name)
        EngineRounds.__init__(self, design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.penalty = positive_float("penalty", penalty)
        self.row_penalty = 100.0 / shared.lipschitz(self.views, tuning) if row_penalty is None else \
            positive_float("row_penalty", row_penalty)
        self.agents = [ExchangeAgent(v, tuning, self.channel, self.penalty, self.terminal_weight,
                                     *shared.of(v), self.row_penalty) for v in self.views]
        self.group = AdmmGroup(self.penalty, [a.engine_spec() for a in self.agents])
        self.hold = shared.hold
        self.coordinator = ExchangeCoordinator(self.channel, self.agents, shared.limit, shared.hold_rows)

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.batch(self.start_group)
        c = self.coordinator
        self.serve(c.start)
        p = 0
        while p < self.max_iterations:
            lost = self.begin_round()
            self.serve(c.send_targets)
            self.batch(self.take_targets)
            self.batch(self.solve)
            self.batch(self.send_contributions)
            residuals = self.per_agent(self.average)
            self.batch(self.update_duals)
            self.serve(c.update)
            p += 1
            if self.void_round(lost):
                continue
            eps2 = self.tolerance ** 2
            if self.lost_since(lost) or (all(r <= e * eps2 and s <= e * eps2 for r, s, e in residuals)
                                         and c.primal <= self.tolerance and c.dual <= self.tolerance):
                break
        self.iterations.append(p)
        self.batch(self.finish_group)
        return self.recovered_inputs()

    def begin_round(self) -> int:
        if self.channel.faults.message_loss > 0.0:
            self.coordinator.save()
        return super().begin_round()

    def void_round(self, lost: int) -> bool:
        void = super().void_round(lost)
        if void:
            self.coordinator.restore()
        return void

    def take_targets(self, agents: list[ExchangeAgent]) -> None:
        """Step 2b's linear terms into the engine."""
        place = {a.name: k for k, a in enumerate(self.agents)}
        for a in agents:
            if a.rows:
                self.group.set_input_terms(place[a.name], a.input_terms())

    def send_contributions(self, agents: list[ExchangeAgent]) -> None:
        """Step 2b's w_i = G_i u_i,k, from the engine's plans."""
        place = {a.name: k for k, a in enumerate(self.agents)}
        for a in agents:
            if a.rows:
                plan = self.group.plan(place[a.name])
                self.channel.send(a.name, COORDINATOR, "rows", plan @ a.block.T)
