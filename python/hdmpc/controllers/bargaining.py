"""Feasible-cooperation DMPC based on a bargaining game (Valencia, Espinosa, De Schutter,
Staňková, IFAC World Congress 2011; row 7 of Table 2.2).

Per sample, each agent i (neighbour j):

1. (x̂_i, d̂_i) ← local estimator; send d̂_i; targets from the plant's steady-state map
2. U_i^d ← argmin_{U_i} J_i(U_i, U_j^s), the best reply to the neighbour's shifted plan (QP)
3. send U_i^d and J_i as a quadratic form in (U_1, U_2): UᵀH_iU + g_iᵀU + c_i (H_i only on the
   first sample: it depends on the model and weights alone)
4. disagreement points d_k = J_k(U_1^d, U_2^d); both agents solve the same Nash bargaining problem
       max_U Σ_k log(d_k − J_k(U))   s.t. both agents' input limits
   exactly, as a conic program (Clarabel): max t_1 + t_2 with (t_k, 1, s_k) ∈ K_exp (t_k ≤ log s_k)
   and s_k ≤ d_k − J_k(U) written as the second-order cone ‖(2 L_k U, r_k − 1)‖ ≤ r_k + 1,
   r_k = d_k − c_k − g_kᵀU − s_k, H_k = L_kᵀL_k
5. feasible cooperation: when the bargaining problem has a solution that leaves every agent
   strictly below its disagreement point, apply it; otherwise each agent applies U_i^d (counted)

The paper solves an NLP; the problem is convex (a sum of logarithms of concave functions), so
the conic form finds its exact optimum. Choices of ours: the disagreement point (the pair of best
replies), the local LQR terminal costs, and exchanging the cost models (the paper's messages are
not public).
"""

from __future__ import annotations

import numpy as np

from .. import _core
from .._validate import FloatArray
from ..comm import Channel
from ..mpc import SolveCounters
from .base import MpcTuning, PlantDesign
from .cooperative_game import shift
from .distributed import DistributedAgent, DistributedController, LocalView


class NashBargaining:
    """max Σ_k log(d_k − UᵀH_kU − g_kᵀU − c_k) over U in a box, built once per controller."""

    def __init__(self, hessians: list[FloatArray], u_min: FloatArray, u_max: FloatArray) -> None:
        n, k = len(u_min), len(hessians)
        self.n, self.k = n, k
        self.factors = []
        for h in hessians:
            lam, vec = np.linalg.eigh(0.5 * (h + h.T))
            self.factors.append(np.sqrt(np.clip(lam, 0.0, None))[:, None] * vec.T)
        nz = n + 2 * k  # U, t_1..t_k, s_1..s_k
        t, s = n, n + k
        rows, rhs, dense = [], [], []
        eye = np.eye(nz)
        for sign, bound in ((1.0, u_max), (-1.0, -u_min)):
            rows.append(sign * eye[:n]), rhs.append(bound), dense.append(np.zeros((n, nz), bool))
        self._g_rows = []
        for i, factor in enumerate(self.factors):
            block = np.zeros((n + 2, nz))
            block[0, s + i] = block[-1, s + i] = 1.0
            block[1:-1, :n] = -2.0 * factor
            mask = np.zeros((n + 2, nz), bool)
            mask[[0, -1], :n] = True  # the g_k rows change every sample
            mask[1:-1, :n] = True
            self._g_rows.append(sum(len(r) for r in rows) + np.array([0, n + 1]))
            rows.append(block), rhs.append(np.zeros(n + 2)), dense.append(mask)
        for i in range(k):
            block = np.zeros((3, nz))
            block[0, t + i], block[2, s + i] = -1.0, -1.0
            rows.append(block), rhs.append(np.array([0.0, 1.0, 0.0])), dense.append(np.zeros((3, nz), bool))
        self.a = np.vstack(rows)
        self.b = np.concatenate(rhs)
        structure = (self.a != 0) | np.vstack(dense)
        q = np.zeros(nz)
        q[t:s] = -1.0
        cones = [("nonneg", 2 * n)] + [("soc", n + 2)] * k + [("exp", k)]
        self.program = _core.ConicProgram(np.zeros((nz, nz)), q, self.a, self.b, cones,
                                          structure=structure.astype(float))
        self.counters = SolveCounters()
        self.n_variables, self.n_constraints = nz, len(self.b)
        self.solver_name = "clarabel"

    def reset(self) -> None:
        """Nothing to forget: Clarabel starts every solve afresh."""

    def solve(self, linear: list[FloatArray], constants: list[float], disagreement: list[float]
              ) -> tuple[FloatArray | None, str, float]:
        """U at the bargaining solution (None if there is none), the solver status, time (s)."""
        for (first, last), g, c, d in zip(self._g_rows, linear, constants, disagreement):
            self.a[first, : self.n] = self.a[last, : self.n] = g
            self.b[first], self.b[last] = d - c + 1.0, d - c - 1.0
        self.program.update(a=self.a, b=self.b)
        x, _, status, iterations, seconds = self.program.solve()
        solved = status in ("solved", "almost_solved")
        n = self.counters
        n.solves += 1
        n.iterations += iterations
        n.solver_time_s += seconds
        n.fallbacks += not solved
        return (x[: self.n] if solved else None), status, seconds


class BargainingAgent(DistributedAgent):
    def __init__(self, design: PlantDesign, view: LocalView, tuning: MpcTuning, channel: Channel) -> None:
        super().__init__(design, view, tuning, channel)
        self.own_qp = tuning.problem(view.local, p=self.cost.p)
        self.bargaining: NashBargaining | None = None
        self.chosen: tuple[FloatArray, FloatArray] | None = None
        self.cooperated = 0
        self.disagreed = 0

    def problems(self) -> list:  # the QP and, once built, the conic program
        return [self.own_qp] + ([self.bargaining] if self.bargaining is not None else [])

    def reset(self) -> None:
        super().reset()
        self.chosen = None

    def offer(self, setpoint: FloatArray) -> None:
        v = self.view
        self.set_targets(setpoint)
        n = self.tuning.horizon
        if self.chosen is None:
            self.chosen = (np.tile(self.u_s, (n, 1)), np.tile(self.u_s_nb, (n, 1)))
        nb_shifted = shift(self.chosen[1])
        c = nb_shifted @ v.b_neighbour.T + self.d_hat
        self.reply = self.own_qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s, c=c.ravel()).inputs
        self.model = self.cost.quadratic_form(self.x_hat, self.d_hat, self.x_s, self.u_s)
        h, g, const = self.model
        hessian = h[np.triu_indices(len(g))] if self.bargaining is None else np.zeros(0)
        offer = np.concatenate([self.reply.ravel(), g, [const], hessian])
        self.channel.send(v.name, v.neighbour, "offer", offer)

    def decide(self, first: bool) -> FloatArray:
        """Bargain with the received offer; `first` says whose inputs come first in U."""
        v, n = self.view, self.tuning.horizon
        payload = self.channel.receive(v.name, "offer")[0].payload
        k_nb, k_own = n * len(v.neighbour_inputs), n * len(v.inputs)
        size = k_nb + k_own
        nb_reply = payload[:k_nb].reshape(n, -1)
        nb_g, nb_c = payload[k_nb : k_nb + size], float(payload[k_nb + size])
        h, g, c = self.model
        # Global order: agent 1's inputs, then agent 2's. Own models list own inputs first.
        own_perm = np.arange(size) if first else np.r_[k_own:size, :k_own]
        nb_perm = np.r_[k_nb:size, :k_nb] if first else np.arange(size)
        models = [(h[np.ix_(own_perm, own_perm)], g[own_perm], c)]
        if self.bargaining is None:
            upper = np.zeros((size, size))
            upper[np.triu_indices(size)] = payload[k_nb + size + 1 :]
            self.nb_hessian = upper + np.triu(upper, 1).T
            bounds = self._global_bounds(first)
            hessians = [models[0][0], self.nb_hessian[np.ix_(nb_perm, nb_perm)]]
            ordered = hessians if first else hessians[::-1]
            self.bargaining = NashBargaining(ordered, *bounds)
        models.append((self.nb_hessian[np.ix_(nb_perm, nb_perm)], nb_g[nb_perm], nb_c))
        if not first:
            models.reverse()  # agent 1's cost first, in both agents
        pair = np.concatenate([self.reply.ravel(), nb_reply.ravel()] if first
                              else [nb_reply.ravel(), self.reply.ravel()])
        disagreement = [float(pair @ hk @ pair + gk @ pair + ck) for hk, gk, ck in models]
        u, status, _ = self.bargaining.solve([m[1] for m in models], [m[2] for m in models], disagreement)
        costs = None if u is None else [float(u @ hk @ u + gk @ u + ck) for hk, gk, ck in models]
        self.last = (u, models, disagreement, costs, status)
        if costs is not None and all(jk < dk for jk, dk in zip(costs, disagreement)):
            self.cooperated += 1
            split = k_own if first else k_nb  # length of agent 1's block
            u1, u2 = u[:split], u[split:]
            own, other = (u1, u2) if first else (u2, u1)
            self.chosen = (own.reshape(n, -1), other.reshape(n, -1))
        else:
            self.disagreed += 1
            self.chosen = (self.reply, nb_reply)
        return self.applied(self.chosen[0][0], self.chosen[1][0])

    def _global_bounds(self, first: bool) -> tuple[FloatArray, FloatArray]:
        n = self.tuning.horizon
        _, (u_lo, u_hi) = self.view.local.deviation_bounds()
        nb_lo, nb_hi = self.view.neighbour_u_bounds
        own = (np.tile(u_lo, n), np.tile(u_hi, n))
        other = (np.tile(nb_lo, n), np.tile(nb_hi, n))
        lo = np.concatenate([own[0], other[0]] if first else [other[0], own[0]])
        hi = np.concatenate([own[1], other[1]] if first else [other[1], own[1]])
        return lo, hi


class BargainingGame(DistributedController):
    name = "bargaining-game"

    def __init__(self, design: PlantDesign, tuning: MpcTuning) -> None:
        super().__init__(design, tuning)
        self.agents = [BargainingAgent(design, v, tuning, self.channel) for v in self.views(design)]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        for a in self.agents:
            a.measure(y[a.view.outputs])
        for a in self.agents:
            a.offer(setpoint)
        return self.assemble([a.decide(first=rank == 0) for rank, a in enumerate(self.agents)])

    def events(self) -> dict[str, int]:
        lead = self.agents[0]
        return {"cooperated": lead.cooperated, "disagreed": lead.disagreed}
