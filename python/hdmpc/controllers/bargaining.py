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
   exactly, by a two-phase barrier method (`mpc.NashBargaining`, Rust): phase I from U^d finds
   a plan strictly better for every player or proves there is none, phase II follows the
   central path to the optimum
5. feasible cooperation: when the bargaining problem has a solution that leaves every agent
   strictly below its disagreement point, apply it; otherwise each agent applies U_i^d (counted)

Size: with n = N Σ_i n_u,i joint inputs each Newton step of the program forms M dense n × n
terms and solves one n × n system, so a sample costs O(M·n²) per step and agent, O(M⁴) for the
M agents of a fixed size; every agent also needs every other agent's cost (all-to-all messages, the
"full model" of the spec's Table 2.1). J_i is written with the whole plant's prediction, so it
is exact under state coupling too; the best reply of step 2 holds the others' states at their
estimates x̂_j (`DistributedAgent.book_estimates`), which the estimator also takes as applied.

The paper solves an NLP; the problem is convex (a sum of logarithms of concave functions), so a
barrier method finds its exact optimum (before: the same program as one Clarabel conic program
with M exponential and M second-order cones, 8× slower per solve and failing on some feasible
programs). Choices of ours: the disagreement point (the best replies), the terminal costs, and
exchanging the cost models (the paper's messages are not public). Terminal costs: each agent's
own LQR cost-to-go of (A_ii, B_ii). It is the cause of the slow drift in phases 3 and 4
(measured, nominal four-tank run): the levels are still 5.0 and 4.3 cm off their set-points at
the end of phase 3, 6.8 and 5.8 cm at the end of phase 4 (J 34.71). With the blocks P_ii of the
centralized cost-to-go they are 5 mm and 2 mm off and J is 22.01, but the inputs no longer come
to rest (mean |Δq| over the last 1000 s of a phase 0.034 m³/h against the 0.02 the benchmark's
properties ask, tests/test_properties.py), so the local weights stay. The disagreement spikes
right after a set-point change are samples where no joint plan is better for both agents than
their best replies (the program is infeasible: phase I proves it), e.g. the first ten samples
after the step at 3000 s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

import numpy as np

from .._validate import FloatArray, Threads
from ..comm import Channel
from ..mpc import NashBargaining
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, LocalView, Prediction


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

    def problems(self) -> list:  # the QP and, once built, the bargaining program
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
        u, status, _ = self.bargaining.solve([f[1] for f in forms], [f[2] for f in forms], disagreement,
                                             joint)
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

    def __init__(self, design: PlantDesign, tuning: MpcTuning, threads: Threads = 1) -> None:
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
