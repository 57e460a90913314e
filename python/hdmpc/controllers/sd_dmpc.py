"""Sensitivity-driven DMPC (Scheu & Marquardt, J. Process Control 21, 2011; rows 5–6 of Table 2.2),
for M agents on any coupling graph.

Per sample, each agent i:

1. x̂_i ← local estimator (`sd-dmpc-kf`: Kalman filter with a disturbance model, d̂_i reported to
   the target layer; `sd-dmpc`: the same filter without disturbance states, nothing reported);
   targets from the target layer
2. U_i^0 ← the shifted previous plan; send it to the peers that use it (inputs to agents whose
   dynamics they enter, states x_i,0..x_i,N−1 where A_ji ≠ 0, the terminal deviation x_iN − x_s,i
   where P_ji ≠ 0)
3. iterate p = 0, 1, … (Jacobi: every active agent at once):
   a. λ_i = ∂/∂X_i of J_i + s_iᵀX_i (the centralized cost's gradient on i's states, with the
      state part s_i of the sensitivities i received), carried back through i's dynamics to
      every in-neighbour j: s_{i→j} = ∂(that)/∂(U_j's free moves, x_j,1..x_j,N−1); send it
   b. U_i^new = argmin_{U_i} J_i(U_i; peers' plans) + (Σ_k s_{k→i} + ∂_{U_i}[cross terms])ᵀ U_i
      s.t. own constraints (QP; the state parts of s_{k→i} reach U_i through i's prediction)
   c. U_i^{p+1} = (1 − ω) U_i^p + ω U_i^new; send it (with its states and terminal deviation)
      and its step ‖U_i^{p+1} − U_i^p‖∞
   d. an agent stays active while its own step or a step it received is ≥ `tolerance`; an
      agent that has stopped wakes when a received step is large again, and its peers use its
      last plan and sensitivity meanwhile; the sample ends when no agent is active or after
      `max_iterations` rounds
4. apply u_i(0)

J_i is agent i's share of the centralized cost: its stage costs, the P_ii block of the
centralized terminal weight and its share of the cross terms (`LocalCost`). A fixed point
satisfies the first-order conditions of the centralized MPC under all agents' constraints (the
sensitivities are the adjoint of the coupled dynamics, passed one link per round), which is why
the scheme reaches the centralized regulation optimum. With two agents the stopping rule is the
old one (both steps below the tolerance), since each sees the other's step.

The damping ω and the shifted start are choices of ours; the paper's are not public. ω = 0.25,
measured for `sd-dmpc-kf` at N = 100, N_c = 3: J 20.72 with 10 iterations and 20.682 with 200,
the centralized MPC's 20.682 with the same N and N_c; ω = 0.5 limit-cycles there (J 63.1, and
still 59.6 after 200 iterations), ω = 0.1 converges too slowly (21.01 with 10).

Convergence: on a face where the active constraints do not change, step 3 is the damped
Jacobi iteration for the centralized QP, U⁺ = U + ω D⁻¹(b − H U) with H the centralized
(condensed) Hessian and D its blocks by agent, whose error map I − ω D⁻¹H has the eigenvalues
1 − ωλ, λ ∈ spec(D⁻¹H) ⊂ (0, ∞) for H ≻ 0. The rounds converge iff 0 < ω < 2 / λ_max(D⁻¹H),
at the rate max(|1 − ωλ_min|, |1 − ωλ_max|): strong coupling (λ_max large) needs a small ω, and
a small λ_min makes every ω slow. An agent detects the violated bound by its step: two steps in a
row that reverse the last one at ≥ 0.9 of its length mean an eigenvalue 1 − ωλ ≤ −0.9, and
it halves its own ω (down to 1/64 of the controller's; counted as `damping_reductions`).
A sample whose rounds end at `max_iterations` with an agent still active is counted as
`samples_unconverged`. The hypothesis draw of `tests/test_agents_graph.py` (seed 3176, 5
agents) has λ_max(D⁻¹H) = 40.1, so ω < 0.0498 is needed, and λ_min = 0.025: its agents halve
their damping, come within 1e-3 of the centralized plan, and report the sample unconverged.

Control horizon: U_i holds N_c = 3 free moves over the N = 100 steps (u_k = u_{N_c−1} for
k ≥ N_c) by default, and plans and input sensitivities travel as N_c values per input. The spec is
silent on it; the choice is inferred from Table 2.2, which lists 33 floats in 10 transmissions
per agent per sample at N = 100: full 100-step plans would take ≥ 100 floats in each message.
`MpcTuning(control_horizon=...)` sets it (None: all N moves free).

Coupled constraints: the only ones are the soft state bounds, which the neighbours move. Adding
their first-order price (the neighbour's bound multipliers from `Plan.state_multipliers`) to the
sensitivities was measured worse on the four-tank with ω = 0.5: J 149 / 166 (sd-dmpc / -kf, 10
iterations) against 65 / 63 without. The multipliers of a softened bound are penalty-sized (1e4
per m), which a first-order scheme overshoots; they are left out, so where a state bound is
active the fixed point is the centralized optimum only up to that price.
"""

from __future__ import annotations

from functools import partial
from typing import Optional

from .._validate import FloatArray, Threads, positive_float
from ..batched import SensitivityAgentSpec, SensitivityGroup
from ..comm import Channel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .distributed import EngineAgent, LocalView
from .rounds import EngineRounds


class SensitivityAgent(EngineAgent):
    """Agent i: its estimator and targets here; its QP, prediction, sensitivities and book of
    the peers' plans in the group's engine (`batched.SensitivityGroup`)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, offset_free: bool,
                 terminal_weight: Optional[FloatArray]) -> None:
        super().__init__(view, tuning, channel, offset_free, terminal_weight)
        self.qp = tuning.problem(view.local, p=self.cost.p)

    def problems(self) -> list[MpcProblem]:
        return [self.qp]

    def engine_spec(self) -> SensitivityAgentSpec:
        index = self.channel.index
        return SensitivityAgentSpec(
            index[self.name], self.qp, self.cost.q, self.cost.p,
            [(index[j], p) for j, p in self.cost.terminal.items()],
            [(index[j], lk.b if lk.through_inputs else None, lk.a if lk.through_states else None)
             for j, lk in self.view.in_links.items()],
            [(index[j], lk.through_inputs, lk.through_states) for j, lk in self.view.out_links.items()],
            self.audience_layouts(self.qp.control_horizon), self.engine_peers())


class SensitivityDrivenDmpc(EngineRounds):
    name = "sd-dmpc"
    blocks_moves = True
    default_horizon = 100
    default_control_horizon = 3
    iterative = True
    has_engine = True
    offset_free = False
    group: SensitivityGroup

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 10,
                 tolerance: float = 1e-6, damping: float = 0.25, threads: Threads = 1) -> None:
        """`threads=T` solves the agents' QPs of every iteration on T Rust threads (True: one
        per core)."""
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.damping = positive_float("damping", damping)
        if self.damping > 1:
            raise ValueError(f"damping: expected a value in (0, 1], got {damping}")
        self.agents = [SensitivityAgent(v, tuning, self.channel, self.offset_free, self.terminal_weight)
                       for v in self.views]
        self.group = SensitivityGroup([a.engine_spec() for a in self.agents])
        self.unconverged = 0
        """Samples whose rounds ended with an agent still active (its step or a step it heard
        ≥ `tolerance`): at the round limit, or at a loss during an outage."""

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.batch(self.start_group)
        self.batch(self.announce)
        self.per_agent(partial(self.receive_plans, with_step=False))
        working = [not self.channel.down(a.name) for a in self.agents]
        active = working
        p = 0
        while any(active) and p < self.max_iterations:
            lost = self.begin_round()
            self.batch(partial(self.send_sensitivities, active=active))
            steps = self.per_agent(partial(self.improve, active=active))
            received = self.per_agent(partial(self.receive_plans, with_step=True))
            p += 1
            if self.void_round(lost):
                continue
            active = [w and max(r, s if moved else 0.0) >= self.tolerance
                      for w, moved, r, s in zip(working, active, received, steps)]
            if self.lost_since(lost):
                break
        self.unconverged += any(active)
        self.iterations.append(p)
        self.batch(self.finish_group)
        return self.apply()

    def reset(self) -> None:
        super().reset()
        self.unconverged = 0

    def events(self) -> dict[str, int]:
        out = super().events()
        reductions = self.group.damping_reductions
        for key, value in (("samples_unconverged", self.unconverged), ("damping_reductions", reductions)):
            if value:
                out[key] = value
        return out

    def announce(self, agents: list[SensitivityAgent]) -> None:
        """Step 2's message: each working agent's shifted plan to the peers that use it."""
        self.channel.send_bulk("plan", self.group.announce(self.mask(agents)))

    def receive_plans(self, mask: list[bool], with_step: bool) -> list[float]:
        """The agents in `mask` take their peers' newest plans: the largest step each heard."""
        return self.group.receive_plans(mask, self.channel.receive_bulk("plan"), with_step, self.threads)

    def send_sensitivities(self, agents: list[SensitivityAgent], active: list[bool]) -> None:
        """Step 3a for the group's agents still iterating."""
        mask = [m and a for m, a in zip(self.mask(agents), active)]
        self.channel.send_bulk("sensitivity", self.group.sensitivities(mask, self.threads))

    def improve(self, mask: list[bool], active: list[bool]) -> list[float]:
        """Step 3b–c for the group's agents still iterating: every agent's last step."""
        moving = [m and a for m, a in zip(mask, active)]
        steps, plans = self.group.improve(moving, self.channel.receive_bulk("sensitivity"), self.damping,
                                          self.threads)
        self.channel.send_bulk("plan", plans)
        return steps


class SensitivityDrivenDmpcKf(SensitivityDrivenDmpc):
    """`sd-dmpc` with the disturbance-augmented Kalman filter (offset-free)."""

    name = "sd-dmpc-kf"
    offset_free = True
