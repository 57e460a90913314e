"""Dual decomposition with a coordinator: accelerated dual gradient steps on the prices of the
joint rows (Giselsson, Doan, Keviczky, De Schutter & Rantzer, Automatica 49(3), 2013; the FISTA
step of Beck & Teboulle, SIAM J. Imaging Sci. 2(1), 2009, on the dual), for M agents without
dynamic coupling that share rows Σ_i G_i u_i,k ≤ g at every stage k (`PlantDesign.joint`).

The dual of min Σ_i J_i(u_i) s.t. Σ_i G_i u_i,k ≤ g, u_i ∈ U_i is d(λ) = Σ_i min_{U_i} [J_i(u_i) +
Σ_k λ_kᵀ G_i u_i,k] − Σ_k λ_kᵀ g, λ ≥ 0, with ∇d = Σ_i G_i u_i(λ) − g, Lipschitz with
L = λ_max(Σ_i R_i H_i⁻¹ R_iᵀ) (R_i = I_N ⊗ G_i, H_i agent i's condensed Hessian; the local
limits only make the dual flatter). Per sample:

1. every agent: (x̂_i, d̂_i) ← local estimator; d̂_i to the target layer; (x_s,i, u_s,i) back
2. coordinator: λ⁰ ← last sample's prices shifted by one stage (0 at the start), λ⁻¹ = λ⁰
3. for j = 0, 1, …, max_iterations − 1:
   a. coordinator: v = λʲ + β (λʲ − λʲ⁻¹), β = max(0, (p − 1)/(p + 2)), p the steps since the
      last restart; to each agent the prices of its rows
   b. agent i: u_i = argmin J_i(u_i) + Σ_k v_kᵀ G_i u_i,k over its local QP (input box, its local
      rows, softened state bounds); its contributions G_i u_i,k to the coordinator
   c. coordinator: λʲ⁺¹ = max(0, v + (Σ_i G_i u_i − (g − ε)) / L); stop once the projected dual
      gradient L‖λʲ⁺¹ − v‖∞ ≤ tolerance (then Σ_i G_i u_i ≤ g − ε + tolerance); restart the
      momentum (p ← 0) when the step turns against it, (λʲ⁺¹ − v)ᵀ(λʲ⁺¹ − λʲ) < 0
      (O'Donoghue & Candès, Found. Comput. Math. 15(3), 2015: the dual of a QP is locally
      quadratic on a fixed active set, where restarted FISTA converges linearly; on the tests'
      plants it cut the iterations to 1e-11 about eightfold). Counted as `momentum_restarts`.
4. primal recovery, where the last iterate's u_0 breaks a row (iterations cut short, or within
   the tolerance of it): the coordinator sends θ ∈ [0, 1), the largest step from the hold input
   h towards the iterate that keeps every shared row; each agent applies h_i + θ (u_i,0 − h_i),
   which keeps its box and local rows too (both ends satisfy them: convexity). h, fixed
   off-line, lies inside the box and at least half the largest margin t* inside every hard row
   (t* ≤ 1 input unit, the distance to the rows' planes), the nearest such input to the
   operating point: a violation δ of the iterate then moves u_0 by O(δ / t*), not to h.
   Counted as `primal_recoveries`.
5. every agent applies its u_i,0

Choices where the paper leaves them (or is not to hand, notes: next-stage-2.md §3): the step
1/L from the condensed Hessians (computed once, off-line), the restart, the hold input h;
tightening ε (option `tightening`, units of the rows, default 0: the recovery then guarantees
the rows, and ε > 0 makes it rare); the stopping rule on the projected dual gradient. Plants
with dynamic coupling are refused (the coupling equations are not dualised); shared rows with
states are refused (prices on inputs).
Per iteration the agents' local QPs are solved in a Python loop (M Rust solves, ~30 µs each
here): fine for tens of agents, the cost grows linearly in M. Under message loss the recovery's
guarantee needs every θ to arrive (an agent that misses one applies h_i).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any, ClassVar, Optional

import numpy as np

from .._validate import FloatArray, Threads, positive_float
from ..comm import Channel
from ..mpc import ConicProgram, MpcProblem
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, local_terminal_weight
from .distributed.views import JointPolicy, LocalView

COORDINATOR = "coordinator"
"""The channel name of the coordinator of the shared rows (here and in `admm`'s exchange form)."""


def condensed_hessian(a: FloatArray, b: FloatArray, q: FloatArray, r: FloatArray, p: FloatArray,
                      horizon: int) -> FloatArray:
    """H of ½ uᵀH u for Σ_{k<N} ‖x_k‖²_Q + ‖u_k‖²_R + ‖x_N‖²_P with x_0 = 0 (u stacked by stage):
    2 (Γᵀ Q̄ Γ + I ⊗ R), Γ the prediction matrix of x_1..x_N."""
    nx, nu = b.shape
    gamma = np.zeros((horizon * nx, horizon * nu))
    power = b
    for lag in range(horizon):
        for k in range(lag, horizon):
            gamma[k * nx:(k + 1) * nx, (k - lag) * nu:(k - lag + 1) * nu] = power
        power = a @ power
    weights = np.kron(np.eye(horizon), q)
    weights[-nx:, -nx:] = p
    return 2.0 * (gamma.T @ weights @ gamma + np.kron(np.eye(horizon), r))


class RowsAgent(DistributedAgent):
    """An agent in shared rows (`rows`, indices among the shared rows, with its block G_i of
    them), whose input the coordinator's primal recovery may move."""

    rows: list[int]
    block: FloatArray

    def apply_recovered(self, hold: FloatArray) -> None:
        """Step 4–5: u_i,0, or h_i + θ (u_i,0 − h_i) when the coordinator sent θ."""
        assert self.plan is not None
        u0 = self.plan[0]
        if self.rows:
            theta = self.channel.collect(self.name, "recover").get(COORDINATOR)
            if theta is not None:
                u0 = hold + float(theta[0]) * (u0 - hold)
        self.applied(u0)


class PricedAgent(RowsAgent):
    """Agent i: its local QP, priced on the shared rows it takes part in (`rows`, indices among
    the shared rows, with its block G_i of them). `r_extra`: added to its input weight R (a
    scheme's own quadratic term on the inputs, per stage)."""

    message: ClassVar[str] = "prices"
    """What the coordinator sends each iteration: (N, |rows|) values that set the QP's linear
    term (`linear_term`)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, rows: list[int],
                 block: FloatArray, r_extra: Optional[FloatArray] = None) -> None:
        super().__init__(view, tuning, channel)
        self.qp: MpcProblem = tuning.problem(view.local, p=self.cost.p, r_extra=r_extra)
        self.rows, self.block = rows, block
        self._received = np.zeros((tuning.horizon, len(rows)))
        """The coordinator's last message (kept when one is lost)."""

    def problems(self) -> list[Any]:
        return [self.qp]

    def respond(self, iteration: int) -> None:
        """Step 3b: the local QP at the prices received (the last ones if a message was lost);
        an agent in no shared row solves once per sample."""
        if not self.rows and iteration > 0:
            return
        received = self.channel.collect(self.name, self.message).get(COORDINATOR)
        if received is not None:
            self._received = received.reshape(self.horizon, len(self.rows))
        u_lin = self.linear_term(self._received)
        plan = self.qp.solve(self.x_hat, x_ref=self.x_s, u_ref=self.u_s,
                             c=np.tile(self.d_hat, self.horizon), u_lin=u_lin.ravel())
        self.plan = plan.inputs
        if self.rows:
            self.channel.send(self.name, COORDINATOR, "rows", plan.inputs @ self.block.T)

    def linear_term(self, prices: FloatArray) -> FloatArray:
        """u_lin (N, n_u,i) of the local QP: the priced rows Σ_k λ_kᵀ G_i u_i,k."""
        return prices @ self.block


def shift_stage(values: FloatArray) -> FloatArray:
    """(N, ·) values of the last sample moved one stage earlier, the last stage repeated."""
    return np.vstack([values[1:], values[-1:]])


class RowCoordinator:
    """What a coordinator of the shared rows keeps: the agents' contributions G_i u_i,k (the
    last one of an agent whose message was lost), their stage sums `rows`, and the primal
    recovery."""

    def __init__(self, channel: Channel, agents: Sequence[RowsAgent], limit: FloatArray,
                 hold_rows: FloatArray) -> None:
        self.channel, self.agents, self.limit = channel, agents, limit
        n, m = agents[0].horizon, len(limit)
        self.rows = np.zeros((n, m))
        self.contributions = {a.name: np.zeros((n, len(a.rows))) for a in agents if a.rows}
        self.recoveries = 0
        self._hold_rows = hold_rows

    def reset(self) -> None:
        self.contributions = {name: np.zeros_like(w) for name, w in self.contributions.items()}

    def events(self) -> dict[str, int]:
        """What it counted (only non-zero counts)."""
        return {"primal_recoveries": self.recoveries} if self.recoveries else {}

    def start(self) -> None:
        """A sample's start: the contributions shifted by a stage."""
        self.contributions = {name: shift_stage(w) for name, w in self.contributions.items()}

    def gather(self) -> None:
        """The contributions received, and `rows`."""
        for name, contribution in self.channel.collect(COORDINATOR, "rows").items():
            self.contributions[name] = contribution.reshape(self.rows.shape[0], -1)
        self.rows = self.summed()

    def summed(self) -> FloatArray:
        """Σ_i G_i u_i,k of the contributions kept, (N, m)."""
        total = np.zeros_like(self.rows)
        for a in self.agents:
            if a.rows:
                total[:, a.rows] += self.contributions[a.name]
        return total

    def recover(self) -> None:
        """θ to every agent with shared rows where the last iterate's u_0 breaks one."""
        now, hold = self.rows[0], self._hold_rows
        over = now > self.limit
        if not over.any():
            return
        theta = float(np.clip(((self.limit - hold)[over] / (now - hold)[over]).min(), 0.0, 1.0))
        self.recoveries += 1
        for a in self.agents:
            if a.rows:
                self.channel.send(COORDINATOR, a.name, "recover", [theta])


class PriceCoordinator(RowCoordinator):
    """The layer above the agents that prices the shared rows: restarted FISTA on the dual
    (step 1/L), the warm start from the shifted prices, and the primal recovery."""

    def __init__(self, channel: Channel, agents: Sequence[RowsAgent], limit: FloatArray,
                 hold_rows: FloatArray, lipschitz: float, tightening: float) -> None:
        super().__init__(channel, agents, limit, hold_rows)
        self.lipschitz, self.tightening = lipschitz, tightening
        self.prices = np.zeros_like(self.rows)
        self._previous = self.prices
        self.point = self.prices
        self.residual = np.inf
        self.restarts = 0
        self._momentum = 0
        """Steps since the last restart (p of step 3a)."""

    def reset(self) -> None:
        super().reset()
        self.prices = np.zeros_like(self.prices)

    def events(self) -> dict[str, int]:
        out = super().events()
        if self.restarts:
            out["momentum_restarts"] = self.restarts
        return out

    def start(self) -> None:
        """Step 2: the last sample's prices shifted by a stage."""
        super().start()
        self.prices = shift_stage(self.prices)
        self._previous = self.prices
        self._momentum = 0

    def send_prices(self) -> None:
        """Step 3a: the extrapolated prices v, each agent its rows."""
        p = self._momentum
        beta = max(0.0, (p - 1) / (p + 2))
        self.point = self.prices + beta * (self.prices - self._previous)
        for a in self.agents:
            if a.rows:
                self.channel.send(COORDINATOR, a.name, "prices", self.point[:, a.rows])

    def update(self) -> None:
        """Step 3c: the projected gradient step from v (a lost contribution: its last one)."""
        self.gather()
        gradient = self.rows - (self.limit - self.tightening)
        new = np.maximum(0.0, self.point + gradient / self.lipschitz)
        ascent = new - self.point
        self.residual = self.lipschitz * float(np.abs(ascent).max())
        if float((ascent * (new - self.prices)).sum()) < 0.0:
            self._momentum = 0
            self.restarts += 1
        else:
            self._momentum += 1
        self._previous, self.prices = self.prices, new


class Coordinated(DistributedController):
    """A scheme whose coordinator (`coordinator`) holds the shared rows: the primal recovery at a
    sample's end (step 4) towards the hold input `hold`, and the coordinator's counts."""

    coordinator: RowCoordinator
    hold: FloatArray

    def recovered_inputs(self) -> FloatArray:
        """Steps 4–5: θ from the coordinator where the last iterate breaks a row, then the
        agents' inputs h_i + θ (u_i,0 − h_i)."""
        self.serve(self.coordinator.recover)
        self.phase(lambda a: a.apply_recovered(self.hold[a.view.inputs]))
        return self.held_inputs()

    def reset(self) -> None:
        super().reset()
        self.coordinator.reset()

    def events(self) -> dict[str, int]:
        return {**super().events(), **self.coordinator.events()}


class DualDecomposition(Coordinated):
    name = "dual-decomposition"
    iterative = True
    placeable: ClassVar[bool] = False
    """The coordinator reads its agents' results between rounds: one process."""
    services: ClassVar[tuple[str, ...]] = (COORDINATOR,)
    joint_policy: ClassVar[JointPolicy] = "all"
    dynamic_coupling: ClassVar[bool] = False

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 200,
                 tolerance: float = 1e-6, tightening: float = 0.0, threads: Threads = 1) -> None:
        """`tolerance` on the projected dual gradient and `tightening` ε, both in the rows'
        units; `max_iterations` per sample."""
        refuse_dynamic_coupling(design, self.name)
        shared = SharedRows(design, self.name)
        super().__init__(design, tuning, threads)
        self.max_iterations, self.tolerance = self.iteration_limits(max_iterations, tolerance)
        self.tightening = positive_float("tightening", tightening, allow_zero=True)
        self.agents = [PricedAgent(v, tuning, self.channel, *shared.of(v)) for v in self.views]
        self.hold = shared.hold
        self.coordinator = PriceCoordinator(self.channel, self.agents, shared.limit, shared.hold_rows,
                                            shared.lipschitz(self.views, tuning), self.tightening)

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        c = self.coordinator
        self.serve(c.start)
        j = 0
        while j < self.max_iterations:
            lost = self.channel.lost_in_sample
            self.serve(c.send_prices)
            self.phase(partial(PricedAgent.respond, iteration=j))
            self.serve(c.update)
            j += 1
            if c.residual <= self.tolerance or self.lost_since(lost):
                break
        self.iterations.append(j)
        return self.recovered_inputs()


def refuse_dynamic_coupling(design: PlantDesign, scheme: str) -> None:
    """ValueError naming a coupling when `design`'s agents are coupled through their dynamics."""
    part = design.partition
    if part is not None and part.graph.links:
        target, source = next(iter(part.graph.links))
        raise ValueError(f"design.partition: {scheme} needs a plant without dynamic coupling "
                         f"(agent {source!r} enters {target!r} through A_ij or B_ij) to hold joint "
                         f"rows; it coordinates joint rows only (admm holds both)")


class SharedRows:
    """A design's shared joint rows in deviation variables (gu (m, n_u), limit (m,)), checked
    for a scheme that coordinates them (`scheme`): rows on inputs only; the hold input h of the
    primal recovery."""

    def __init__(self, design: PlantDesign, scheme: str) -> None:
        shared = design.shared_rows
        rows = design.joint_rows
        for r in shared:
            if not rows.hard[r]:
                raise ValueError(f"{rows.name(r)}: {scheme} coordinates joint rows on inputs only; this "
                                 f"one has states")
        _, gu, limit = design.joint_deviation()
        self.gu, self.limit = gu[shared], limit[shared]
        self.hold = hold_input(design)
        self.hold_rows = self.gu @ self.hold

    def of(self, view: LocalView) -> tuple[list[int], FloatArray]:
        """The rows agent `view` takes part in (indices among the shared rows) and its block."""
        mine = [k for k in range(len(self.limit)) if self.gu[k, view.inputs].any()]
        return mine, self.gu[np.ix_(mine, view.inputs)]

    def curvature(self, views: Sequence[LocalView], tuning: MpcTuning) -> FloatArray:
        """M = Σ_i R_i H_i⁻¹ R_iᵀ, (N·m)² stacked by stage, from the agents' condensed Hessians
        H_i (their own A_ii, B_ii, Q, R and LQR P): the dual's Hessian bound without dynamic
        coupling (with it, the scale of the exchange form's penalty)."""
        n, m = tuning.horizon, len(self.limit)
        total = np.zeros((n * m, n * m))
        for v in views:
            rows, block = self.of(v)
            if not rows:
                continue
            q, r = tuning.weights(v.local)
            model = v.local.model
            h = condensed_hessian(model.a, model.b, q, r, local_terminal_weight(v, tuning), n)
            stacked = np.kron(np.eye(n), block)
            at = np.concatenate([k * m + np.asarray(rows) for k in range(n)])
            total[np.ix_(at, at)] += stacked @ np.linalg.solve(h, stacked.T)
        return total

    def lipschitz(self, views: Sequence[LocalView], tuning: MpcTuning) -> float:
        """L = λ_max(M) (1 without rows)."""
        return float(np.linalg.eigvalsh(self.curvature(views, tuning)).max()) if len(self.limit) else 1.0


def hold_input(design: PlantDesign) -> FloatArray:
    """h of step 4 (deviation): the input nearest the operating point inside the box and at
    least t*/2 inside every hard row, t* the largest such margin up to 1 (distance to the
    row's plane, in input units)."""
    (_, _), (lo, hi) = design.deviation_bounds()
    _, gu, limit = design.joint_deviation()
    hard = design.joint_rows.hard
    g, b = gu[hard], limit[hard]
    norms = np.linalg.norm(g, axis=1)
    nu = design.model.nu
    up, down = np.isfinite(hi), np.isfinite(lo)
    box = np.vstack([np.eye(nu)[up], -np.eye(nu)[down]])
    box_b = np.concatenate([hi[up], -lo[down]])
    # The margin: max t over (h, t) with g h + t ‖g_r‖ ≤ b, h in the box, t ≤ 1.
    a = np.block([[g, norms[:, None]], [box, np.zeros((len(box_b), 1))],
                  [np.zeros((1, nu)), np.ones((1, 1))]])
    rhs = np.concatenate([b, box_b, [1.0]])
    cost = np.zeros(nu + 1)
    cost[-1] = -1.0
    margin = ConicProgram(np.zeros((nu + 1, nu + 1)), cost, a, rhs, [("nonneg", len(rhs))]).solve()
    if not margin.solved:
        raise ValueError("joint: no input inside the limits satisfies every hard row")
    half = 0.5 * max(float(margin.x[-1]), 0.0)
    a = np.vstack([g, box])
    rhs = np.concatenate([b - half * norms, box_b])
    sol = ConicProgram(np.eye(nu), np.zeros(nu), a, rhs, [("nonneg", len(rhs))]).solve()
    if not sol.solved:
        raise ValueError("joint: no input inside the limits satisfies every hard row")
    # Inside the box exactly: an interior-point point may sit outside by its tolerance.
    return np.clip(sol.x, lo, hi)
