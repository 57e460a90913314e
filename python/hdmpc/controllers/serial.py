"""Serial DMPC (Negenborn, De Schutter, Hellendoorn, Engineering Applications of Artificial
Intelligence 21, 2008; row 8 of Table 2.2), adapted to the input-coupled four-tank.

Agent i keeps a local copy v_i of the interconnection variable it depends on, its neighbour's
input sequence (v_1 ≈ U_2: qb entering tank 3; v_2 ≈ U_1: qa entering tank 4). The consistency
constraints v_1 = U_2, v_2 = U_1 are priced by an augmented Lagrangian with multipliers λ_i and
penalty c. Per sample:

1. (x̂_i, d̂_i) ← local estimator; send d̂_i; targets from the plant's steady-state map
2. λ_i, and the neighbour's last (U_j, v_j), ← the previous sample's, shifted
3. repeat over outer iterations s:
   for agent 1, then agent 2 (serially; agent 2 sees agent 1's fresh iterate):
      (U_i, v_i) ← argmin J_i(U_i, v_i) + λ_iᵀ v_i − λ_jᵀ U_i
                         + c/2 ‖v_i − U_j‖² + c/2 ‖v_j − U_i‖²     s.t. own and v_i's limits
      (J_i: the agent's share of the centralized cost, with the cross term of the terminal
      weight at the neighbour's latest terminal deviation dx_jN)
      send (U_i, v_i, dx_iN)
   λ_i ← λ_i + c (v_i − U_j)   (each agent, locally, for its own constraint)
   stop when both mismatches ‖v_i − U_j‖∞ < `tolerance` or after `max_iterations`
4. apply u_i(0)

At a fixed point v_i = U_j and the stationarity conditions of min J_1 + J_2 hold: the scheme
reaches the centralized optimum of the summed local costs. Penalty c (default 0.01 per (m³/h)²,
the fastest of 0.01, 0.05, 0.2, 1 in our convergence measurements)
and the shifted warm start are our choices; the paper's are not public.
"""

from __future__ import annotations

import numpy as np

from .._validate import FloatArray, positive_float
from ..comm import Channel
from ..models import LinearModel
from ..mpc import MpcProblem
from .base import MpcTuning, PlantDesign
from .cooperative_game import shift
from .distributed import DistributedAgent, DistributedController, LocalView


class SerialAgent(DistributedAgent):
    def __init__(self, design: PlantDesign, view: LocalView, tuning: MpcTuning, channel: Channel,
                 penalty: float) -> None:
        super().__init__(design, view, tuning, channel, coupled_terminal=True)
        m = view.local.model
        nu, nv = m.nu, len(view.neighbour_inputs)
        (x_lo, x_hi), (u_lo, u_hi) = view.local.deviation_bounds()
        v_lo, v_hi = view.neighbour_u_bounds
        r = np.zeros((nu + nv, nu + nv))
        r[:nu, :nu] = self.cost.r + 0.5 * penalty * np.eye(nu)
        r[nu:, nu:] = 0.5 * penalty * np.eye(nv)
        q, _ = tuning.weights(view.local)
        # Inputs of this QP are (u_i, v_i): the agent's pump and its copy of the neighbour's.
        self.qp = MpcProblem(
            LinearModel(m.a, np.hstack([m.b, view.b_neighbour]), m.c, m.ts_s), tuning.horizon, q, r,
            (x_lo, x_hi), (np.concatenate([u_lo, v_lo]), np.concatenate([u_hi, v_hi])), p=self.cost.p,
            form=tuning.form_for(nu + nv), solver=tuning.solver, soft_penalty=tuning.soft_penalty,
        )
        self.penalty = penalty
        self.nu, self.nv = nu, nv
        self.copy: FloatArray | None = None
        self.multiplier: FloatArray | None = None
        self.nb_copy: FloatArray | None = None
        self.nb_multiplier: FloatArray | None = None

    def problems(self) -> list[MpcProblem]:
        return [self.qp]

    def start(self, setpoint: FloatArray) -> None:
        self.set_targets(setpoint)
        n = self.tuning.horizon
        if self.plan is None:
            self.plan, self.nb_copy = np.tile(self.u_s, (n, 1)), np.tile(self.u_s, (n, 1))
            self.nb_plan, self.copy = np.tile(self.u_s_nb, (n, 1)), np.tile(self.u_s_nb, (n, 1))
            self.multiplier, self.nb_multiplier = np.zeros((n, self.nv)), np.zeros((n, self.nu))
            self.nb_end = np.zeros(len(self.view.neighbour_states))
        else:
            self.plan, self.copy = shift(self.plan), shift(self.copy)
            self.nb_plan, self.nb_copy = shift(self.nb_plan), shift(self.nb_copy)
            self.multiplier, self.nb_multiplier = shift(self.multiplier), shift(self.nb_multiplier)

    def solve(self) -> None:
        """The augmented-Lagrangian QP over (U_i, v_i), then sends them to the neighbour."""
        c, n = self.penalty, self.tuning.horizon
        cross_u = self.cost.cross_gradient(self.nb_end, through="own").reshape(n, self.nu)
        cross_v = self.cost.cross_gradient(self.nb_end, through="neighbour").reshape(n, self.nv)
        lin_u = -2.0 * (self.u_s @ self.cost.r) - c * self.nb_copy - self.nb_multiplier + cross_u
        lin_v = -c * self.nb_plan + self.multiplier + cross_v
        plan = self.qp.solve(self.x_hat, x_ref=self.x_s, c=np.tile(self.d_hat, n),
                             u_lin=np.hstack([lin_u, lin_v]).ravel()).inputs
        self.plan, self.copy = plan[:, : self.nu], plan[:, self.nu :]
        end = self.cost.terminal_state(self.x_hat, self.d_hat, self.plan, self.copy) - self.x_s
        self.channel.send(self.view.name, self.view.neighbour, "iterate", np.concatenate([plan.ravel(), end]))

    def receive(self) -> None:
        (msg,) = self.channel.receive(self.view.name, "iterate")
        n, width = self.tuning.horizon, self.nu + self.nv
        both = msg.payload[: n * width].reshape(n, width)
        self.nb_plan, self.nb_copy = both[:, : self.nv], both[:, self.nv :]
        self.nb_end = msg.payload[n * width :]

    def update_multipliers(self) -> float:
        """λ_i += c (v_i − U_j) and the mirror update of the neighbour's λ_j (both agents hold
        the same iterates, so no message is needed); returns this agent's mismatch."""
        mismatch = self.copy - self.nb_plan
        self.multiplier = self.multiplier + self.penalty * mismatch
        self.nb_multiplier = self.nb_multiplier + self.penalty * (self.nb_copy - self.plan)
        return float(np.abs(mismatch).max())

    def apply(self) -> FloatArray:
        return self.applied(self.plan[0], self.nb_plan[0])


class SerialDmpc(DistributedController):
    name = "serial"
    iterative = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.01) -> None:
        super().__init__(design, tuning)
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        penalty = positive_float("penalty", penalty)
        self.agents = [SerialAgent(design, v, tuning, self.channel, penalty) for v in self.views(design)]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        first, second = self.agents
        for a in self.agents:
            a.measure(y[a.view.outputs])
        for a in self.agents:
            a.start(setpoint)
        s = 0
        while s < self.max_iterations:
            first.solve()
            second.receive()
            second.solve()
            first.receive()
            s += 1
            if max(a.update_multipliers() for a in self.agents) < self.tolerance:
                break
        self.iterations.append(s)
        return self.assemble([a.apply() for a in self.agents])
