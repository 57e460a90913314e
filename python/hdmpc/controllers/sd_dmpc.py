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

from typing import Optional

import numpy as np

from .._validate import FloatArray, positive_float
from ..comm import Channel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, LocalView, Prediction, on_moves


class SensitivityAgent(DistributedAgent):
    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, offset_free: bool,
                 terminal_weight: Optional[FloatArray]) -> None:
        super().__init__(view, tuning, channel, offset_free, terminal_weight)
        self.qp = tuning.problem(view.local, p=self.cost.p)
        self.moves = self.qp.control_horizon
        m = view.local.model
        self.prediction = Prediction(m.a, m.b, tuning.horizon, self.moves)
        self.step = 0.0

    def problems(self) -> list[MpcProblem]:
        return [self.qp]

    def start(self) -> None:
        self.plan = self.own_start()
        self.sensitivities: dict[str, FloatArray] = {}
        self.state_sensitivity = np.zeros((self.horizon, len(self.view.states)))
        self._predict()
        self._send_plan(step=None)

    def _predict(self) -> None:
        assert self.plan is not None
        self.states = self.prediction.states(self.x_hat, self.plan, self.coupling())

    def _send_plan(self, step: Optional[float]) -> None:
        """The plan's free moves, states and terminal deviation, as each peer uses them, and,
        inside the iteration, the step just taken."""
        assert self.plan is not None
        extra = () if step is None else (1,)
        trajectory, end = self.state_trajectory(self.states), self.states[-1] - self.x_s
        for j in self.audience():
            codec = self.codec_to(j, self.moves, extra)
            tail = () if step is None else [np.array([step])]
            self.channel.send(self.name, j, "plan", codec.pack(self.plan, trajectory, end, tail))

    def receive_plans(self, with_step: bool) -> float:
        """Takes the peers' newest plans; returns the largest step among them (0 if none)."""
        largest = 0.0
        extra = (1,) if with_step else ()
        for j, payload in self.channel.collect(self.name, "plan").items():
            plan, tail = self.codec_from(j, self.moves, extra).unpack(payload, self.qp.expand)
            self.book[j] = plan
            if tail:
                largest = max(largest, float(tail[0][0]))
        return largest

    def send_sensitivities(self) -> None:
        """∂(J_i + s_iᵀX_i)/∂(each in-neighbour's coupling variables), through i's dynamics, at
        the peers' newest plans."""
        self._predict()
        gradient = self.cost.state_gradient(self.states, self.x_s, self.ends()) + self.state_sensitivity
        by_c = self.prediction.through_c(gradient)
        for j, link in self.view.in_links.items():
            parts = []
            if link.through_inputs:
                parts.append(on_moves(by_c @ link.b, self.moves).ravel())
            if link.through_states:
                parts.append((by_c[1:] @ link.a).ravel())
            self.channel.send(self.name, j, "sensitivity", np.concatenate(parts))

    def improve(self, damping: float) -> float:
        """One sensitivity-augmented local QP; returns the own step size (∞-norm)."""
        assert self.plan is not None
        self.sensitivities.update(self.channel.collect(self.name, "sensitivity"))
        nu, nx = len(self.view.inputs), len(self.view.states)
        on_inputs = np.zeros((self.moves, nu))
        on_states = np.zeros((self.horizon, nx))
        for k, payload in self.sensitivities.items():
            link = self.view.out_links[k]
            at = 0
            if link.through_inputs:
                at = self.moves * nu
                on_inputs += payload[:at].reshape(self.moves, nu)
            if link.through_states:
                on_states[:-1] += payload[at:].reshape(self.horizon - 1, nx)
        self.state_sensitivity = on_states
        cross = on_states.copy()
        cross[-1] += self.cost.cross_gradient(self.ends())
        moves_gradient = on_inputs + self.prediction.through_moves(cross)
        new = self.qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s, c=self.coupling().ravel(),
                            u_lin=self.qp.lift_gradient(moves_gradient).ravel()).inputs
        updated = (1.0 - damping) * self.plan + damping * new
        self.step = float(np.abs(updated - self.plan).max())
        self.plan = updated
        self._predict()
        self._send_plan(self.step)
        return self.step


class SensitivityDrivenDmpc(DistributedController):
    name = "sd-dmpc"
    blocks_moves = True
    default_horizon = 100
    default_control_horizon = 3
    iterative = True
    offset_free = False

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 10,
                 tolerance: float = 1e-6, damping: float = 0.25, threads: bool = False) -> None:
        """`threads=True` solves the agents' QPs of every iteration in parallel threads."""
        super().__init__(design, tuning, threads, terminal="coupled")
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.damping = positive_float("damping", damping)
        if self.damping > 1:
            raise ValueError(f"damping: expected a value in (0, 1], got {damping}")
        self.agents = [SensitivityAgent(v, tuning, self.channel, self.offset_free, self.terminal_weight)
                       for v in self.views]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: a.start())
        self.phase(lambda a: a.receive_plans(with_step=False))
        active = list(self.agents)
        p = 0
        while active and p < self.max_iterations:
            lost = self.channel.lost_in_sample
            self.phase(lambda a: a.send_sensitivities(), active)
            steps = self.phase(lambda a: a.improve(self.damping), active)
            working = [a for a in self.agents if not self.channel.down(a.name)]
            moved = dict(zip((a.name for a in active if not self.channel.down(a.name)), steps))
            received = self.phase(lambda a: a.receive_plans(with_step=True), working)
            active = [a for a, r in zip(working, received)
                      if max(r, moved.get(a.name, 0.0)) >= self.tolerance]
            p += 1
            if self.lost_since(lost):
                break
        self.iterations.append(p)
        return self.apply()


class SensitivityDrivenDmpcKf(SensitivityDrivenDmpc):
    """`sd-dmpc` with the disturbance-augmented Kalman filter (offset-free)."""

    name = "sd-dmpc-kf"
    offset_free = True
