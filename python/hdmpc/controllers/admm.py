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

import numpy as np

from .._validate import FloatArray, positive_float
from ..comm import Channel
from .base import MpcTuning, PlantDesign
from .distributed import CopyingAgent, DistributedController, LocalView


class AdmmAgent(CopyingAgent):
    carried = ("z", "y_own", "y_copy")

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray]) -> None:
        links = view.out_links.values()
        self.owned = [k for k, used in (("inputs", any(lk.through_inputs for lk in links)),
                                        ("states", any(lk.through_states for lk in links))) if used]
        half = 0.5 * penalty
        own_weights = tuple(half if kind in self.owned else 0.0 for kind in ("inputs", "states"))
        super().__init__(view, tuning, channel, terminal_weight, (half, *own_weights))
        self.rho = penalty
        self.z: dict[str, FloatArray] = {}
        self.y_own: dict[str, FloatArray] = {}
        self.y_copy: dict[int, FloatArray] = {}
        self.copies: dict[int, FloatArray] = {}

    def first_sample(self) -> None:
        self.z = {k: self.own_value(k).copy() for k in self.owned}
        self.y_own = {k: np.zeros_like(v) for k, v in self.z.items()}
        self.y_copy = {k: np.zeros((self.horizon, b.matrix.shape[1]))
                       for k, b in enumerate(self.local.blocks)}

    def solve(self) -> None:
        """Step a: the local QP, then each copy to its owner."""
        rho, n = self.rho, self.horizon
        nu, nx = len(self.view.inputs), len(self.view.states)
        lin = np.zeros((n, self.local.width))
        lin[:, :nu] = -2.0 * (self.u_s @ self.cost.r)
        lin_x = np.zeros((n, nx))
        if "inputs" in self.owned:
            lin[:, :nu] += self.y_own["inputs"] - rho * self.z["inputs"]
        if "states" in self.owned:  # on x_1..x_N−1; the penalty built into Q is centred on x_s
            lin_x[:-1] += (self.y_own["states"] - rho * self.z["states"])[1:] + rho * self.x_s
        for k, b in enumerate(self.local.blocks):
            lin[:, b.columns] = self.y_copy[k] - rho * self.peer_value(b.owner, b.kind)
        lin_x[-1] += self.cost.cross_gradient(self.ends())
        self.plan, self.copies, self.states = self.local.solve(self, lin, lin_x)
        for owner in dict.fromkeys(b.owner for b in self.local.blocks):
            mine = [self.copies[k].ravel() for k, b in enumerate(self.local.blocks) if b.owner == owner]
            self.channel.send(self.name, owner, "copies", np.concatenate(mine))

    def average(self) -> tuple[float, float, int]:
        """Step b: z ← mean of the own value and the copies; returns (r², s², entries summed)
        and sends z to the agents that use it."""
        received = self.channel.collect(self.name, "copies")
        values: dict[str, list[FloatArray]] = {k: [self.own_value(k)] for k in self.owned}
        for j, payload in received.items():
            link, at = self.view.out_links[j], 0
            for kind, used, width in (("inputs", link.through_inputs, len(self.view.inputs)),
                                      ("states", link.through_states, len(self.view.states))):
                if used:
                    size = self.horizon * width
                    values[kind].append(payload[at: at + size].reshape(self.horizon, width))
                    at += size
        primal = dual = 0.0
        entries = 0
        for kind, vs in values.items():
            z = np.mean(vs, axis=0)
            primal += sum(float(np.sum((v - z) ** 2)) for v in vs)
            dual += self.rho ** 2 * len(vs) * float(np.sum((z - self.z[kind]) ** 2))
            entries += z.size * len(vs)
            self.z[kind] = z
        end = self.states[-1] - self.x_s
        for j in self.audience():
            codec = self.codec_to(j, self.horizon)
            self.channel.send(self.name, j, "consensus",
                              codec.pack(self.z.get("inputs", self.plan), self.z.get("states", self.states),
                                         end))
        return primal, dual, entries

    def update_duals(self) -> None:
        """Step c, after the owners' consensus values arrived."""
        for j, payload in self.channel.collect(self.name, "consensus").items():
            self.book[j], _ = self.codec_from(j, self.horizon).unpack(payload, lambda moves: moves)
        for kind in self.owned:
            self.y_own[kind] = self.y_own[kind] + self.rho * (self.own_value(kind) - self.z[kind])
        for k, b in enumerate(self.local.blocks):
            gap = self.copies[k] - self.peer_value(b.owner, b.kind)
            self.y_copy[k] = self.y_copy[k] + self.rho * gap


class Admm(DistributedController):
    name = "admm"
    iterative = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.05, threads: bool = False) -> None:
        """`penalty`: ρ, per (unit of the coupling variables)²; `tolerance`: ε of the residual
        test, in the coupling variables' units (the four-tank: m³/h)."""
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.penalty = positive_float("penalty", penalty)
        self.agents = [AdmmAgent(v, tuning, self.channel, self.penalty, self.terminal_weight)
                       for v in self.views]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: a.start())
        p = 0
        while p < self.max_iterations:
            lost = self.channel.lost_in_sample
            self.phase(lambda a: a.solve())
            residuals = self.phase(lambda a: a.average())
            self.phase(lambda a: a.update_duals())
            p += 1
            eps2 = self.tolerance ** 2
            if self.lost_since(lost) or all(r <= e * eps2 and s <= e * eps2 for r, s, e in residuals):
                break
        self.iterations.append(p)
        return self.apply()
