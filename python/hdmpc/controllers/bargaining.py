"""Feasible-cooperation DMPC based on a bargaining game (Valencia, Espinosa, De Schutter,
Staňková, IFAC World Congress 2011; row 7 of Table 2.2).

For M agents (M players) on any coupling graph. Per sample, each agent i:

1. (x̂_i, d̂_i) ← local estimator; d̂_i to the target layer; targets from it; where states couple
   the agents, x̂_i and d̂_i go to every other agent too (each needs the whole initial state to
   write its cost as a function of the joint plan)
2. U_i^d ← argmin_{U_i} J_i(U_i, U_−i^s), the best reply to the others' shifted plans (QP)
3. send every other agent U_i^d and J_i as a quadratic form in the joint plan U = (U_1..U_M):
   UᵀH_iU + g_iᵀU + c_i (H_i only on the first sample: it depends on the model and weights alone)
4. disagreement points d_k = J_k(U_1^d..U_M^d); every agent solves the same Nash bargaining
   problem
       max_U Σ_k log(d_k − J_k(U))   s.t. every agent's input limits
   exactly, as a conic program (Clarabel): max Σ t_k with (t_k, 1, s_k) ∈ K_exp (t_k ≤ log s_k)
   and s_k ≤ d_k − J_k(U) written as the second-order cone ‖(2 L_k U, r_k − 1)‖ ≤ r_k + 1,
   r_k = d_k − c_k − g_kᵀU − s_k, H_k = L_kᵀL_k
5. feasible cooperation: when the bargaining problem has a solution that leaves every agent
   strictly below its disagreement point, apply it; otherwise each agent applies U_i^d (counted)

Size: with n = N Σ_i n_u,i joint inputs the program has n + 2M variables, 2n bound rows, M
second-order cones of dimension n + 2 (each dense in U) and M exponential cones: its matrix grows
as M·n, i.e. as M² for agents of a fixed size, and each of the M agents solves it, so a sample
costs O(M³) or more; every agent also needs every other agent's cost (all-to-all messages, the
"full model" of the spec's Table 2.1). J_i is written with the whole plant's prediction, so it
is exact under state coupling too; the best reply of step 2 holds the others' states at their
estimates x̂_j (`DistributedAgent.book_estimates`), which the estimator also takes as applied.

The paper solves an NLP; the problem is convex (a sum of logarithms of concave functions), so
the conic form finds its exact optimum. Choices of ours: the disagreement point (the best
replies), the terminal costs, and exchanging the cost models (the paper's messages are not
public). Terminal costs: each agent's own LQR cost-to-go of (A_ii, B_ii). It is the cause of
the slow drift in phases 3 and 4 (measured, nominal four-tank run): the levels are still 5 cm and
6 cm off their set-points at the ends of those phases (J 34.82). With the blocks P_ii of the
centralized cost-to-go they are 5 mm and 2 mm off and J is 22.01, but the inputs no longer come
to rest (mean |Δq| over the last 1000 s of a phase 0.034 m³/h against the 0.02 the benchmark's
properties ask, tests/test_properties.py), so the local weights stay. The disagreement spikes right after a
set-point change are samples where no joint plan is better for both agents than their best
replies (the program is infeasible: Clarabel reports it failed), e.g. the first ten samples
after the step at 3000 s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

import numpy as np

from .._validate import FloatArray
from ..comm import Channel
from ..mpc import ConicProgram, SolveCounters
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, LocalView, Prediction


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
        self.program = ConicProgram(np.zeros((nz, nz)), q, self.a, self.b, cones,
                                    structure=structure.astype(float))
        self.counters = SolveCounters()
        self.n_variables, self.n_constraints = nz, len(self.b)
        self.solver_name = "clarabel"

    def reset(self) -> None:
        """Nothing to forget: Clarabel starts every solve afresh."""

    def solve(self, linear: list[FloatArray], constants: list[float], disagreement: list[float]
              ) -> tuple[FloatArray | None, str, float]:
        """U at the bargaining solution (None if there is none), the solver status, time (s).

        Each player's cost enters divided by its disagreement value, max Σ_k log(1 − J_k/d_k):
        the same optimum (log(d − J) = log d + log(1 − J/d)), but the cone rows are of order one
        whatever the costs' units. Unscaled (costs of 1e-4 m² here), Clarabel stopped at
        "almost solved" in 595 of the first phase's 600 samples and failed in 62 of the second's."""
        players = zip(self._g_rows, self.factors, linear, constants, disagreement)
        for (first, last), factor, g, c, d in players:
            scale = 1.0 / d if d > 0 else 1.0
            self.a[first + 1: last, : self.n] = -2.0 * np.sqrt(scale) * factor
            self.a[first, : self.n] = self.a[last, : self.n] = scale * g
            self.b[first], self.b[last] = scale * (d - c) + 1.0, scale * (d - c) - 1.0
        self.program.update(a=self.a, b=self.b)
        sol = self.program.solve()
        self.counters.record(sol.iterations, sol.solve_time_s, not sol.solved)
        return (sol.x[: self.n] if sol.solved else None), sol.status, sol.solve_time_s


class BargainingAgent(DistributedAgent):
    """A player: its local QP for the best reply, and its cost over the joint plan from the
    whole plant's prediction (the rows of its own states)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, design: PlantDesign,
                 order: list[LocalView], terminal_weight: Optional[FloatArray] = None) -> None:
        super().__init__(view, tuning, channel, terminal_weight=terminal_weight)
        self.own_qp = tuning.problem(view.local, p=self.cost.p)
        self.order = order
        phi, self.gamma, g_d = _joint_prediction(view, order, design, tuning.horizon)
        # Only the states whose x_0 or d reach this agent's prediction (its own, without state
        # coupling): the products then run over what matters, in the local order.
        self._reach = np.flatnonzero(np.abs(phi).max(axis=0) + np.abs(g_d).max(axis=0))
        self.phi, self.g_d = phi[:, self._reach], g_d[:, self._reach]
        self.nx_all = design.model.nx
        self.mine = slice(*self._block(view.name))
        self.state_coupled = design.partition is not None and design.partition.graph.state_coupled
        self.bargaining: NashBargaining | None = None
        self.cooperated = 0
        self.disagreed = 0
        self.offers_missing = 0
        self._hessians: dict[str, FloatArray] = {}
        self._asked = False
        self._samples = 0
        self._build_hessian()

    def _block(self, name: str) -> tuple[int, int]:
        at = 0
        for v in self.order:
            size = self.horizon * len(v.inputs)
            if v.name == name:
                return at, at + size
            at += size
        raise KeyError(name)

    def _build_hessian(self) -> None:
        """H_i of J_i = UᵀH_iU + g_iᵀU + c_i, built in the agent's own-inputs-first column order
        (sums in a fixed order whatever the agent's place) and returned to the joint order."""
        n, nx = self.horizon, len(self.view.states)
        size = self.gamma.shape[1]
        mine = np.arange(size)[self.mine]
        own_first = np.r_[mine, np.delete(np.arange(size), mine)]
        self._back = np.argsort(own_first)
        self._w = np.kron(np.eye(n), self.cost.q)
        self._w[-nx:, -nx:] = self.cost.p
        self._r_bar = np.kron(np.eye(n), self.cost.r)
        gamma = self.gamma[:, own_first]
        self._mt_w = gamma.T @ self._w
        h = self._mt_w @ gamma
        h[: len(mine), : len(mine)] += self._r_bar
        # Exactly symmetric, from the upper triangle.
        h = np.triu(h) + np.triu(h, 1).T
        self.hessian = h[np.ix_(self._back, self._back)]

    def problems(self) -> list:  # the QP and, once built, the conic program
        return [self.own_qp] + ([self.bargaining] if self.bargaining is not None else [])

    def share_state(self) -> None:
        """Where states couple: x̂_i and d̂_i to every other agent (step 1)."""
        if self.state_coupled:
            for v in self.order:
                if v.name != self.name:
                    self.channel.send(self.name, v.name, "state", np.concatenate([self.x_hat, self.d_hat]))

    def offer(self) -> None:
        """Steps 2–3: the best reply and the cost as a quadratic form in the joint plan."""
        assert self.plan is not None
        x0, d = self._whole_state()
        self.reply = self.own_qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s,
                                       c=self.coupling().ravel()).inputs
        e0 = self.phi @ x0[self._reach] + self.g_d @ d[self._reach] - np.tile(self.x_s, self.horizon)
        u_bar = np.tile(self.u_s, self.horizon)
        g = 2.0 * self._mt_w @ e0
        g[: len(u_bar)] -= 2.0 * self._r_bar @ u_bar
        g = g[self._back]
        dx0 = self.x_hat - self.x_s
        c = float(e0 @ self._w @ e0 + u_bar @ self._r_bar @ u_bar + dx0 @ self.cost.q @ dx0)
        self.form = (g, c)
        # The triangle travels on the first sample; after it, only while this agent lacks one
        # (lost) or answers an agent that still lacks one (its triangle came again last sample).
        resend = self.bargaining is None or self._asked
        hessian = self.hessian[np.triu_indices(len(g))] if resend else np.zeros(0)
        offer = np.concatenate([self.reply.ravel(), g, [c], hessian])
        for v in self.order:
            if v.name != self.name:
                self.channel.send(self.name, v.name, "offer", offer)

    def _whole_state(self) -> tuple[FloatArray, FloatArray]:
        """The plant's x̂ and d̂ as far as this agent's cost needs them (its own, and everyone's
        where states couple; the in-neighbours' x̂_j also go into the book, for the best reply
        and the estimator)."""
        x0, d = np.zeros(self.nx_all), np.zeros(self.nx_all)
        x0[self.view.states], d[self.view.states] = self.x_hat, self.d_hat
        if self.state_coupled:
            received = self.channel.collect(self.name, "state")
            self.book_estimates(received)
            for v in self.order:
                if v.name in received:
                    k = len(v.states)
                    x0[v.states], d[v.states] = received[v.name][:k], received[v.name][k:]
        return x0, d

    def decide(self) -> FloatArray:
        """Steps 4–5, with every player's offer."""
        n = self.horizon
        offers = self.channel.collect(self.name, "offer")
        size = len(self.form[0])
        self._asked = False
        for v in self.order:
            if v.name in offers and offers[v.name].size > n * len(v.inputs) + size + 1:
                upper = np.zeros((size, size))
                upper[np.triu_indices(size)] = offers[v.name][n * len(v.inputs) + size + 1:]
                self._asked |= self._samples > 0  # after the first sample: it still lacks one
                self._hessians[v.name] = upper + np.triu(upper, 1).T
        self._samples += 1
        others = [v.name for v in self.order if v.name != self.name]
        if any(j not in offers or j not in self._hessians for j in others):
            # An offer (or a triangle) is lost: no common program to solve; the disagreement
            # point, this agent's best reply, needs no agreement.
            self.disagreed += 1
            self.offers_missing += 1
            self.plan = self.reply
            return self.applied(self.plan[0])
        forms, replies = [], []
        for v in self.order:
            if v.name == self.name:
                forms.append((self.hessian, *self.form))
                replies.append(self.reply.ravel())
                continue
            payload, k = offers[v.name], n * len(v.inputs)
            g, c = payload[k: k + size], float(payload[k + size])
            forms.append((self._hessians[v.name], g, c))
            replies.append(payload[:k])
        if self.bargaining is None:
            self.bargaining = NashBargaining([f[0] for f in forms], *self._joint_bounds())
        joint = np.concatenate(replies)
        disagreement = [float(joint @ h @ joint + g @ joint + c) for h, g, c in forms]
        u, status, _ = self.bargaining.solve([f[1] for f in forms], [f[2] for f in forms], disagreement)
        costs = None if u is None else [float(u @ h @ u + g @ u + c) for h, g, c in forms]
        self.last = (u, forms, disagreement, costs, status)
        if costs is not None and all(jk < dk for jk, dk in zip(costs, disagreement)):
            self.cooperated += 1
            chosen = u
        else:
            self.disagreed += 1
            chosen = joint
        for v in self.order:
            lo, hi = self._block(v.name)
            plan = chosen[lo:hi].reshape(n, -1)
            if v.name == self.name:
                self.plan = plan
            elif v.name in self.book and self.book[v.name].inputs is not None:
                self.book[v.name].inputs = plan
        assert self.plan is not None
        return self.applied(self.plan[0])

    def _joint_bounds(self) -> tuple[FloatArray, FloatArray]:
        n = self.horizon
        lo, hi = [], []
        for v in self.order:
            _, (u_lo, u_hi) = v.local.deviation_bounds()
            lo.append(np.tile(u_lo, n))
            hi.append(np.tile(u_hi, n))
        return np.concatenate(lo), np.concatenate(hi)


def _joint_prediction(view: LocalView, order: Sequence[LocalView], design: PlantDesign, n: int
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Agent `view`'s predicted states X_i (N·n_x,i) as Φ x_0 + Γ U + G d over the whole plant's
    x_0 and constant d (global state order) and the joint plan U (agents' blocks in `order`).

    Every agent's prediction is first written with its local model, the others' inputs entering
    through B_kj (what input coupling gives exactly); where states couple, the stacked
    predictions X = X⁰ + L S X (L: the local maps of the additive terms, S: the A_kj x_j terms)
    are then solved for X."""
    nx = design.model.nx
    blocks, at = {}, 0
    for v in order:
        blocks[v.name] = slice(at, at + n * len(v.states))
        at += n * len(v.states)
    columns = {}
    at = 0
    for v in order:
        columns[v.name] = slice(at, at + n * len(v.inputs))
        at += n * len(v.inputs)
    rows = blocks[order[-1].name].stop
    phi, gamma, g_d = np.zeros((rows, nx)), np.zeros((rows, at)), np.zeros((rows, nx))
    local_g, coupling = np.zeros((rows, rows)), np.zeros((rows, rows))
    for v in order:
        m, r = v.local.model, blocks[v.name]
        own = Prediction(m.a, m.b, n, n)
        phi[r][:, v.states] = own.phi
        gamma[r, columns[v.name]] = own.gamma
        local_g[r, r] = own.g
        g_d[r][:, v.states] = own.g @ np.tile(np.eye(len(v.states)), (n, 1))  # a constant d_i
        for j, link in v.in_links.items():
            if link.through_inputs:
                gamma[r, columns[j]] = Prediction(m.a, link.b, n, n).gamma
            if link.through_states:
                src, nxi, nxj = next(o for o in order if o.name == j), len(v.states), link.a.shape[1]
                phi[r][:, src.states] += own.g[:, :nxi] @ link.a  # x_j,0 enters at step 0
                for k in range(1, n):  # x_j,k (row k − 1 of X_j) enters at step k
                    coupling[r.start + k * nxi: r.start + (k + 1) * nxi,
                             blocks[j].start + (k - 1) * nxj: blocks[j].start + k * nxj] = link.a
    if coupling.any():
        closed = np.linalg.solve(np.eye(rows) - local_g @ coupling, np.hstack([phi, gamma, g_d]))
        phi, gamma, g_d = closed[:, :nx], closed[:, nx: nx + at], closed[:, nx + at:]
    mine = blocks[view.name]
    return phi[mine], gamma[mine], g_d[mine]


class BargainingGame(DistributedController):
    name = "bargaining-game"

    def __init__(self, design: PlantDesign, tuning: MpcTuning, threads: bool = False) -> None:
        super().__init__(design, tuning, threads)  # local terminal weights: see the module doc
        self.agents = [BargainingAgent(v, tuning, self.channel, design, self.views, self.terminal_weight)
                       for v in self.views]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: (setattr(a, "plan", a.own_start()), a.share_state()))
        self.phase(lambda a: a.offer())
        self.phase(lambda a: a.decide())
        return self.held_inputs()

    def events(self) -> dict[str, int]:
        """Samples of cooperation and of disagreement, as agent-samples over the agents (each
        decides for itself; without faults they decide alike), and lost offers."""
        m = len(self.agents)
        out = super().events()
        counts = self.each_agent(lambda a: (a.cooperated, a.disagreed, a.offers_missing))
        out.update(cooperated=sum(c[0] for c in counts) // m, disagreed=sum(c[1] for c in counts) // m)
        missing = sum(c[2] for c in counts)
        if missing:
            out["fallbacks_without_agreement"] = missing
        return out
