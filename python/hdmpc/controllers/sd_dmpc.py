"""Sensitivity-driven DMPC (Scheu & Marquardt, J. Process Control 21, 2011; rows 5–6 of Table 2.2).

Per sample, each agent i (neighbour j):

1. x̂_i ← local estimator (`sd-dmpc-kf`: Kalman filter with a disturbance model, d̂_i sent to j;
   `sd-dmpc`: the same filter without disturbance states, d̂ = 0); targets from the plant's
   steady-state map
2. U_i^0 ← the shifted previous plan; send it with its predicted terminal deviation dx_iN
3. iterate p = 0, 1, …:
   a. s_{i→j} = ∂J_i/∂U_j at (U_i^p, U_j^p), dx_jN held; send it
   b. U_i^new = argmin_{U_i} J_i(U_i, U_j^p) + (s_{j→i} + ∂_{U_i}[2 dx_iNᵀ P_ij dx_jN])ᵀ U_i
      s.t. own constraints (QP)
   c. U_i^{p+1} = (1 − ω) U_i^p + ω U_i^new; send U_i^{p+1}, dx_iN and ‖U_i^{p+1} − U_i^p‖∞
   d. stop when both steps are below `tolerance` or after `max_iterations`
4. apply u_i(0)

J_i is agent i's share of the centralized cost: its stage costs, the P_ii block of the
centralized terminal weight and its half of the cross term (`LocalCost`). A fixed point
satisfies the first-order conditions of the centralized MPC under both agents' constraints,
which is why the scheme reaches the centralized regulation optimum. The damping ω and the shifted
start are choices of ours; the paper's are not public. ω = 0.25, measured for `sd-dmpc-kf` at
N = 100, N_c = 3: J 20.72 with 10 iterations and 20.682 with 200, the centralized MPC's 20.682
with the same N and N_c; ω = 0.5 limit-cycles there (J 63.1, and still 59.6 after 200
iterations), ω = 0.1 converges too slowly (21.01 with 10).

Control horizon: U_i holds N_c = 3 free moves over the N = 100 steps (u_k = u_{N_c−1} for
k ≥ N_c) by default, and plans and sensitivities travel as N_c values per input. The spec is
silent on it; the choice is inferred from Table 2.2, which lists 33 floats in 10 transmissions
per agent per sample at N = 100: full 100-step plans would take ≥ 100 floats in each message.
`MpcTuning(control_horizon=...)` sets it (None: all N moves free).

Coupled constraints: the only ones are the soft level bounds, which the neighbour's pump moves.
Adding their first-order price (the neighbour's bound multipliers from `Plan.state_multipliers`
times ∂x_j/∂U_i) to s_{j→i} was measured worse, with ω = 0.5: J 149 / 166 (sd-dmpc / -kf,
10 iterations) against 65 / 63 without, and 81 / 72 with the price taken only from slack-free
plans. The multipliers of a softened bound are penalty-sized (1e4 per m), which a first-order
scheme overshoots; they are left out (and ω = 0.25 reaches the centralized optimum without
them, tested).
"""

from __future__ import annotations

import numpy as np

from .._validate import FloatArray, positive_float
from ..comm import Channel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .cooperative_game import shift
from .distributed import DistributedAgent, DistributedController, LocalView


class SensitivityAgent(DistributedAgent):
    def __init__(self, design: PlantDesign, view: LocalView, tuning: MpcTuning, channel: Channel,
                 offset_free: bool) -> None:
        super().__init__(design, view, tuning, channel, offset_free, coupled_terminal=True)
        self.own_qp = tuning.problem(view.local, p=self.cost.p)

    def problems(self) -> list[MpcProblem]:
        return [self.own_qp]

    def start(self, setpoint: FloatArray) -> None:
        self.set_targets(setpoint)
        n = self.tuning.horizon
        self.plan = np.tile(self.u_s, (n, 1)) if self.plan is None else shift(self.plan)
        self.nb_plan = np.tile(self.u_s_nb, (n, 1)) if self.nb_plan is None else shift(self.nb_plan)
        self._send_plan(step=None)

    def _send_plan(self, step: float | None) -> None:
        """The plan's free moves, the terminal deviation it predicts (with the neighbour's latest
        plan) and, inside the iteration, the step just taken."""
        end = self.cost.terminal_state(self.x_hat, self.d_hat, self.plan, self.nb_plan) - self.x_s
        tail = [] if step is None else [step]
        moves = self.own_qp.moves(self.plan).ravel()
        self.channel.send(self.view.name, self.view.neighbour, "plan", np.concatenate([moves, end, tail]))

    def receive_plan(self) -> float:
        """Takes the neighbour's newest plan and terminal deviation; returns its step (∞ at the
        start of a sample)."""
        (msg,) = self.channel.receive(self.view.name, "plan")
        n_moves = self.own_qp.control_horizon * len(self.view.neighbour_inputs)
        nx_nb = len(self.view.neighbour_states)
        payload = msg.payload
        self.nb_plan = self.own_qp.expand(payload[:n_moves].reshape(self.own_qp.control_horizon, -1))
        self.nb_end = payload[n_moves : n_moves + nx_nb]
        return float(payload[-1]) if payload.size > n_moves + nx_nb else np.inf

    def send_sensitivity(self) -> None:
        """∂J_i/∂(the neighbour's free moves)."""
        s = self.cost.gradient_wrt_neighbour(self.x_hat, self.d_hat, self.plan, self.nb_plan, self.x_s,
                                             self.nb_end)
        self.channel.send(self.view.name, self.view.neighbour, "sensitivity", s)

    def improve(self, damping: float) -> float:
        """One sensitivity-augmented local QP; returns the own step size (∞-norm)."""
        v = self.view
        (msg,) = self.channel.receive(v.name, "sensitivity")
        c = self.nb_plan @ v.b_neighbour.T + self.d_hat
        moves_gradient = msg.payload + self.cost.cross_gradient(self.nb_end, through="own")
        u_lin = self.own_qp.lift_gradient(moves_gradient.reshape(self.own_qp.control_horizon, -1)).ravel()
        new = self.own_qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s, c=c.ravel(), u_lin=u_lin).inputs
        updated = (1.0 - damping) * self.plan + damping * new
        step = float(np.abs(updated - self.plan).max())
        self.plan = updated
        self._send_plan(step)
        return step

    def apply(self) -> FloatArray:
        assert self.plan is not None and self.nb_plan is not None
        return self.applied(self.plan[0], self.nb_plan[0])


class SensitivityDrivenDmpc(DistributedController):
    name = "sd-dmpc"
    blocks_moves = True
    default_horizon = 100
    default_control_horizon = 3
    iterative = True
    offset_free = False

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 10,
                 tolerance: float = 1e-6, damping: float = 0.25, threads: bool = False) -> None:
        """`threads=True` solves the two agents' QPs of every iteration in parallel threads."""
        super().__init__(design, tuning, threads)
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.damping = positive_float("damping", damping)
        if self.damping > 1:
            raise ValueError(f"damping: expected a value in (0, 1], got {damping}")
        self.agents = [SensitivityAgent(design, v, tuning, self.channel, self.offset_free)
                       for v in self.views(design)]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        for a in self.agents:
            a.measure(y[a.view.outputs])
        for a in self.agents:
            a.start(setpoint)
        for a in self.agents:
            a.receive_plan()
        p = 0
        while p < self.max_iterations:
            for a in self.agents:
                a.send_sensitivity()
            own_steps = self.phase(lambda _, a: a.improve(self.damping))
            nb_steps = [a.receive_plan() for a in self.agents]
            p += 1
            if max(own_steps + nb_steps) < self.tolerance:
                break
        self.iterations.append(p)
        return self.assemble([a.apply() for a in self.agents])


class SensitivityDrivenDmpcKf(SensitivityDrivenDmpc):
    """`sd-dmpc` with the disturbance-augmented Kalman filter (offset-free)."""

    name = "sd-dmpc-kf"
    offset_free = True
