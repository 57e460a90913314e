"""What every distributed scheme shares, for M agents on any coupling graph.

Agent i sees its part of the partitioned plant (spec eq. 3.2),

    x_i⁺ = A_ii x_i + B_ii u_i + Σ_{j ∈ in(i)} (A_ij x_j + B_ij u_j) + d_i,

with in(i) the agents whose state or input enters its dynamics (`models.CouplingGraph`). It holds
its local model, its own constraints and its in-neighbours' input limits, a local offset-free
estimator fed with its own applied input and what its in-neighbours applied and estimated, and its
share of the centralized cost (`LocalCost`). Everything else it learns about other agents comes
through the channel, from the agents it is coupled to: its in- and out-neighbours and the agents
its terminal weight couples it to (`LocalView.peers`).

Targets come from the layer above the agents (`TargetLayer`, the "hierarchical" of HD-MPC): the
agents report their disturbance estimates, the layer solves the plant's steady-state target
problem once per sample and sends each agent its own rows and its peers'. For two agents this
is the computation each agent used to repeat with its neighbour's estimate, and the same floats
per agent (d̂_i, sent once per sample).

A plan message from agent j to agent i carries what i's problem uses of j: j's inputs when
B_ij ≠ 0, j's states x_j,0..x_j,N−1 when A_ij ≠ 0 (x_j,0 is j's estimate), and j's predicted
terminal deviation x_jN − x_s,j when i's terminal weight couples them; schemes append their own
fields (a step, copies, residuals). `PlanCodec` is that layout, shared by sender and receiver.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Optional, TypeVar, Union, cast

import numpy as np

from .._validate import FloatArray, positive_float, positive_int
from ..batched import (
    AdmmGroup,
    CopyBlockSpec,
    CopyingAgentSpec,
    Peers,
    PlanLayoutSpec,
    SensitivityGroup,
    SerialGroup,
    SourceSpec,
)
from ..comm import Bulk, Channel
from ..estimators import OffsetFreeEstimator
from ..models import AdmissibleTarget, LinearModel, Link
from ..mpc import ConicProgram, MpcProblem, SparseMatrix
from ..transport import SERVICE_SHARD, Shard
from .base import Controller, MpcTuning, PlantDesign

T = TypeVar("T")

TARGET_LAYER = "targets"
"""The channel name of the target layer."""


def shift(plan: FloatArray) -> FloatArray:
    """The plan one sample later: drop the first row, repeat the last."""
    return np.vstack([plan[1:], plan[-1:]])


@dataclass(frozen=True)
class Peer:
    """What agent i knows of another agent j it is coupled to."""

    name: str
    states: list[int]
    inputs: list[int]
    into_me: Optional[Link]
    """How j enters i's dynamics (None: it does not)."""
    from_me: Optional[Link]
    """How i enters j's dynamics (None: it does not)."""
    terminal: Optional[FloatArray]
    """P_ij, the terminal weight's block coupling i's and j's terminal states (None: zero)."""
    u_bounds: tuple[FloatArray, FloatArray]
    """j's input limits, in deviation from the operating point."""

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.inputs)


@dataclass(frozen=True)
class LocalView:
    """Agent `name`'s model and indices, and what it knows of the agents it is coupled to."""

    name: str
    local: PlantDesign
    states: list[int]
    inputs: list[int]
    outputs: list[int]
    peers: dict[str, Peer]
    """Every agent coupled to this one through the dynamics (either way) or the terminal weight,
    in the partition's order."""

    @property
    def in_links(self) -> dict[str, Link]:
        return {n: p.into_me for n, p in self.peers.items() if p.into_me is not None}

    @property
    def out_links(self) -> dict[str, Link]:
        return {n: p.from_me for n, p in self.peers.items() if p.from_me is not None}

    @property
    def terminal(self) -> dict[str, FloatArray]:
        return {n: p.terminal for n, p in self.peers.items() if p.terminal is not None}


def decompose(design: PlantDesign, tuning: MpcTuning, scheme: str,
              terminal_weight: Optional[FloatArray] = None) -> list[LocalView]:
    """Every agent's view of the design, after checking what the distributed schemes assume:
    a partition into agents that each have states and inputs, tracked outputs inside one agent,
    a state weight without blocks between agents. `terminal_weight` (the centralized P) adds
    its off-diagonal blocks as couplings."""
    part = design.partition
    if part is None:
        raise ValueError(f"design.partition: {scheme} needs a partition into agents")
    for sub in part.subsystems:
        if not sub.inputs:
            raise ValueError(f"design.partition: agent {sub.name!r} has no inputs ({scheme} needs them)")
    _check_tracked_rows(design)
    q, _ = tuning.weights(design)
    names = [sub.name for sub in part.subsystems]
    shared_cost = part.agent_pairs(q, "states", "states")
    if shared_cost:
        a, b = min(shared_cost)
        raise ValueError(f"q: the state weight couples agents {names[a]!r} and {names[b]!r}; "
                         f"{scheme} needs a block-diagonal one (each agent owns its stage cost)")
    terminal_peers: dict[int, set[int]] = {k: set() for k in range(len(names))}
    if terminal_weight is not None:
        for a, b in part.agent_pairs(terminal_weight, "states", "states"):
            terminal_peers[a].add(b)
    graph = part.graph
    order = {name: k for k, name in enumerate(names)}
    views = []
    for k, sub in enumerate(part.subsystems):
        coupled = {order[n] for n in graph.neighbours(sub.name)} | terminal_peers[k]
        peers = {}
        for j in sorted(coupled):
            other = part.subsystems[j]
            p_ij = None if terminal_weight is None or j not in terminal_peers[k] else \
                terminal_weight[np.ix_(sub.states, other.states)]
            into, out = graph.links.get((sub.name, other.name)), graph.links.get((other.name, sub.name))
            us = list(other.inputs)
            peers[other.name] = Peer(other.name, list(other.states), us, into, out, p_ij,
                                     (design.u_min[us] - design.u_op[us], design.u_max[us] - design.u_op[us]))
        views.append(LocalView(sub.name, design.local(sub.name), list(sub.states), list(sub.inputs),
                               list(sub.outputs), peers))
    return views


def _check_tracked_rows(design: PlantDesign) -> None:
    part = design.partition
    assert part is not None
    for row, owners in enumerate(design.tracked_owners):
        if len(owners) > 1:
            spanned = [part.subsystems[k].name for k in owners]
            raise ValueError(f"tracked: output {row} spans agents {spanned}; each tracked output must "
                             f"belong to one agent")


class Prediction:
    """X = Φ x_0 + Γ U + G c for x_{k+1} = A x_k + B u_k + c_k, k < N: stacked X = (x_1..x_N),
    U = (u_0..u_{N−1}), c = (c_0..c_{N−1}). With a control horizon N_c, `moves` maps the free
    moves to U (the last one held). Dense and built once: the agents' models are small."""

    def __init__(self, a: FloatArray, b: FloatArray, horizon: int, control_horizon: int) -> None:
        nx, nu = b.shape
        n = horizon
        powers = [np.linalg.matrix_power(a, k) for k in range(n + 1)]
        self.phi = np.vstack(powers[1:])
        self.g = np.zeros((n * nx, n * nx))
        self.gamma = np.zeros((n * nx, n * nu))
        for k in range(n):
            for j in range(k + 1):
                self.g[k * nx:(k + 1) * nx, j * nx:(j + 1) * nx] = powers[k - j]
                self.gamma[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = powers[k - j] @ b
        blocking = np.zeros((n, control_horizon))
        blocking[np.arange(n), np.minimum(np.arange(n), control_horizon - 1)] = 1.0
        self.gamma_moves = self.gamma @ np.kron(blocking, np.eye(nu))
        self.horizon, self.nx, self.nu, self.control_horizon = n, nx, nu, control_horizon

    def states(self, x0: FloatArray, moves: FloatArray, c: FloatArray) -> FloatArray:
        """(N, n_x) predicted x_1..x_N for (N_c, n_u) free moves and (N, n_x) additive terms."""
        x = self.phi @ x0 + self.gamma_moves @ moves[: self.control_horizon].ravel() + self.g @ c.ravel()
        return x.reshape(self.horizon, self.nx)


class LocalCost:
    """Agent i's share of the centralized cost,

        J_i = Σ_{k<N} ‖x_ik − x_s,i‖²_{Q_ii} + ‖u_ik − u_s,i‖²_{R_ii} + ‖x_iN − x_s,i‖²_{P_ii}
              + Σ_{j≠i} (x_iN − x_s,i)ᵀ P_ij (x_jN − x_s,j),

    so that Σ_i J_i is the centralized cost exactly (Q and R block-diagonal by agent, P the
    centralized terminal weight, `terminal` its off-diagonal blocks). In the gradient of the
    centralized cost with respect to this agent's states, the others' held, the cross terms
    enter twice (once from each side's share: `cross_gradient`)."""

    def __init__(self, q: FloatArray, r: FloatArray, p: FloatArray, terminal: dict[str, FloatArray]) -> None:
        self.q, self.r, self.p, self.terminal = q, r, p, terminal

    def cross_gradient(self, ends: dict[str, FloatArray]) -> FloatArray:
        """(n_x,): ∂/∂x_iN of the terminal cross terms, both shares, the peers' ends held."""
        out = np.zeros(self.p.shape[0])
        for j, p_ij in self.terminal.items():
            out += 2.0 * p_ij @ ends[j]
        return out

    def value(self, x0: FloatArray, states: FloatArray, inputs: FloatArray, x_s: FloatArray,
              u_s: FloatArray, ends: dict[str, FloatArray]) -> float:
        dx = np.vstack([x0, states]) - x_s
        du = inputs - u_s
        stage = np.einsum("ki,ij,kj->", dx[:-1], self.q, dx[:-1]) + np.einsum("ki,ij,kj->", du, self.r, du)
        cross = sum(float(dx[-1] @ p_ij @ ends[j]) for j, p_ij in self.terminal.items())
        return float(stage + dx[-1] @ self.p @ dx[-1] + cross)


@dataclass
class PeerPlan:
    """The last plan received from a peer (what this agent uses of it)."""

    inputs: Optional[FloatArray] = None
    """(N, n_u,j) j's inputs, when they enter this agent's dynamics."""
    states: Optional[FloatArray] = None
    """(N, n_x,j) x_j,0..x_j,N−1, when they enter this agent's dynamics."""
    end: Optional[FloatArray] = None
    """x_jN − x_s,j, when the terminal weight couples the two agents."""

    def shifted(self) -> PeerPlan:
        return PeerPlan(None if self.inputs is None else shift(self.inputs),
                        None if self.states is None else shift(self.states), self.end)


@dataclass(frozen=True)
class PlanCodec:
    """The layout of a plan message from `sender` to `receiver`: inputs (as `moves` rows),
    states, terminal deviation, then `extra` scheme fields of the given lengths."""

    input_width: int
    state_width: int
    end_width: int
    moves: int
    horizon: int
    extra: tuple[int, ...] = ()

    @classmethod
    def between(cls, into_receiver: Optional[Link], sender_nx: int, sender_nu: int, coupled_ends: bool,
                moves: int, horizon: int, extra: tuple[int, ...] = ()) -> PlanCodec:
        uses_u = into_receiver is not None and into_receiver.through_inputs
        uses_x = into_receiver is not None and into_receiver.through_states
        return cls(sender_nu if uses_u else 0, sender_nx if uses_x else 0, sender_nx if coupled_ends else 0,
                   moves, horizon, extra)

    @property
    def size(self) -> int:
        """Floats in the message."""
        return (self.moves * self.input_width + self.horizon * self.state_width + self.end_width
                + sum(self.extra))

    def pack(self, inputs: FloatArray, states: FloatArray, end: FloatArray,
             extra: Sequence[FloatArray] = ()) -> FloatArray:
        parts = []
        if self.input_width:
            parts.append(inputs[: self.moves].ravel())
        if self.state_width:
            parts.append(states.ravel())
        if self.end_width:
            parts.append(end)
        parts.extend(np.ravel(e) for e in extra)
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, payload: FloatArray, expand: Callable[[FloatArray], FloatArray]
               ) -> tuple[PeerPlan, list[FloatArray]]:
        at = 0

        def take(n: int) -> FloatArray:
            nonlocal at
            at += n
            return payload[at - n: at]

        plan = PeerPlan()
        if self.input_width:
            plan.inputs = expand(take(self.moves * self.input_width).reshape(self.moves, -1))
        if self.state_width:
            plan.states = take(self.horizon * self.state_width).reshape(self.horizon, -1)
        if self.end_width:
            plan.end = take(self.end_width).copy()
        return plan, [take(n) for n in self.extra]


UNREACHABLE_TOL = 1e-6
"""A QP target further than this from the set-point (in the tracked outputs' units, m for the
tanks) counts as unreachable."""

DENSE_TARGET_MAX_STATES = 64
"""Plants up to this many states get their targets from `models.AdmissibleTarget` (dense: the
least-squares map, then its active-set QP where that leaves the limits); larger ones from one
sparse QP per sample (`SteadyTargetQp`), where the dense map (a pseudo-inverse) would cost O(n³)
to build and O(n²) per sample."""


class SteadyTargetQp:
    """The admissible steady-state target of `models.AdmissibleTarget` (Muske & Badgwell 2002,
    eq. 13: min ‖H x_s − r‖² + ε(‖x_s‖² + ‖u_s‖²), ε = 1e-8, s.t. the steady state of the model
    with the additive term c, and the limits) as one Clarabel QP, built once from the plant's
    non-zeros and re-solved per sample with new r and c: 26 ms in Clarabel at 3000 unknowns (the
    tank ring of 1000 units) against seconds for the dense route."""

    EPSILON = 1e-8

    def __init__(self, design: PlantDesign) -> None:
        m = design.model
        nx, nu = m.nx, m.nu
        n = nx + nu
        h = design.tracked
        (x_lo, x_hi), (u_lo, u_hi) = design.deviation_bounds()
        lo, hi = np.concatenate([x_lo, u_lo]), np.concatenate([x_hi, u_hi])
        upper, lower = np.flatnonzero(np.isfinite(hi)), np.flatnonzero(np.isfinite(lo))
        tracked = SparseMatrix.from_dense(2.0 * h.T @ h)
        hessian = SparseMatrix(np.concatenate([tracked.rows, np.arange(n)]),
                               np.concatenate([tracked.cols, np.arange(n)]),
                               np.concatenate([tracked.values, np.full(n, 2.0 * self.EPSILON)]), (n, n))
        bounds = [SparseMatrix(np.arange(len(idx)), idx, np.full(len(idx), sign), (len(idx), n))
                  for idx, sign in ((upper, 1.0), (lower, -1.0))]
        steady = SparseMatrix.from_dense(np.hstack([np.eye(nx) - m.a, -m.b]))
        self._limits = np.concatenate([hi[upper], -lo[lower]])
        self._h, self.nx, self._no_input_term = h, nx, np.zeros(nu)
        self._qp = ConicProgram(hessian, np.zeros(n), SparseMatrix.stack([steady, *bounds]),
                                np.concatenate([np.zeros(nx), self._limits]),
                                [("zero", nx), ("nonneg", len(upper) + len(lower))])

    def target(self, r: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        """(x_s, u_s) and whether the set-point was unreachable: its closest admissible steady
        state misses it by more than `UNREACHABLE_TOL`, or there is none (then the operating
        point)."""
        self._qp.update(q=np.concatenate([-2.0 * self._h.T @ r, self._no_input_term]),
                        b=np.concatenate([c, self._limits]))
        sol = self._qp.solve()
        if not sol.solved:
            return np.zeros(self.nx), np.zeros_like(self._no_input_term), True
        x_s = sol.x[: self.nx]
        return x_s, sol.x[self.nx:], bool(np.abs(self._h @ x_s - r).max() > UNREACHABLE_TOL)


class TargetLayer:
    """The layer above the agents: steady-state targets (x_s, u_s) of the whole plant for the
    set-points, from the disturbance estimates the agents report (the least-squares target of
    `models.steady_state_target`, the closest admissible one where that leaves the limits; for
    large plants both at once, `SteadyTargetQp`). It sends each agent its own rows and its
    peers'; what it sends is counted apart from the agents' messages (`Channel.service_floats`)."""

    def __init__(self, design: PlantDesign, views: Sequence[LocalView], channel: Channel,
                 reports_disturbance: bool) -> None:
        self.design, self.views, self.channel = design, views, channel
        self.reports_disturbance = reports_disturbance
        self.disturbance = np.zeros(design.model.nx)
        """The last d̂ each agent reported (a lost report leaves its last one)."""
        self.calculation: Union[AdmissibleTarget, SteadyTargetQp] = (
            AdmissibleTarget(design.model.a, design.model.b, design.tracked, *design.deviation_bounds())
            if design.model.nx <= DENSE_TARGET_MAX_STATES else SteadyTargetQp(design))
        self.unreachable = 0
        """Samples whose set-point had no admissible steady state (the closest one was used)."""
        nx = design.model.nx
        rows = [np.concatenate([v.states, nx + np.asarray(v.inputs, dtype=np.int64)]
                               + [np.concatenate([p.states, nx + np.asarray(p.inputs, dtype=np.int64)])
                                  for p in v.peers.values()]).astype(np.int64) for v in views]
        self._rows = np.concatenate(rows)
        """Each agent's message: its rows of (x_s, u_s), then its peers', in the views' order."""
        self._bulk = Bulk(np.full(len(views), channel.index[TARGET_LAYER], dtype=np.int64),
                          np.array([channel.index[v.name] for v in views], dtype=np.int64),
                          np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64),
                          np.zeros(0))

    def publish(self, setpoint: FloatArray) -> None:
        g = self.design
        d = self.disturbance
        if self.reports_disturbance:
            received = self.channel.collect(TARGET_LAYER, "disturbance")
            for v in self.views:
                if v.name in received:
                    d[v.states] = received[v.name]
        x_s, u_s, unreachable = self.calculation.target(setpoint - g.tracked @ g.x_op, d)
        self.unreachable += unreachable
        self.channel.send_bulk("targets", replace(self._bulk, data=np.concatenate([x_s, u_s])[self._rows]))


class DistributedAgent:
    """Estimator, targets, peers' plans and the channel, shared by every scheme's agents.

    `terminal_weight`: the centralized P whose blocks the agent owns (the iterative schemes,
    which can then reach the centralized optimum); None: the agent's own LQR cost-to-go of
    (A_ii, B_ii) and no cross terms (the game schemes)."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, offset_free: bool = True,
                 terminal_weight: Optional[FloatArray] = None) -> None:
        self.view, self.channel, self.tuning = view, channel, tuning
        self.name = view.name
        m = view.local.model
        links = view.in_links
        self._known_u = [j for j, link in links.items() if link.through_inputs]
        self._known_x = [j for j, link in links.items() if link.through_states]
        known = np.hstack([m.b] + [links[j].b for j in self._known_u] + [links[j].a for j in self._known_x])
        self.estimator = OffsetFreeEstimator(LinearModel(m.a, known, m.c, m.ts_s), tuning.state_noise,
                                             tuning.disturbance_noise, tuning.measurement_noise,
                                             disturbance=offset_free)
        self.offset_free = offset_free
        q, r = tuning.weights(view.local)
        if terminal_weight is None:
            p = local_terminal_weight(view, tuning)
            self.cost = LocalCost(q, r, p, {})
        else:
            # The cross terms are those of the view: none where the controller took only blocks.
            self.cost = LocalCost(q, r, terminal_weight[np.ix_(view.states, view.states)],
                                  {j: p for j, p in view.terminal.items()})
        self.horizon = tuning.horizon
        self._y_op = view.local.y_op
        self.last_input = view.local.u_op.copy()
        self.was_down = False
        """The absolute input applied last (held by the actuators while the agent is down)."""
        self.plan: Optional[FloatArray] = None
        self.book: dict[str, PeerPlan] = {}
        nx, nu = len(view.states), len(view.inputs)
        self._own_target = (nx, nu)
        self._peer_target_rows: dict[str, tuple[slice, slice]] = {}
        at = nx + nu
        for name, p in view.peers.items():
            self._peer_target_rows[name] = (slice(at, at + p.nx), slice(at + p.nx, at + p.nx + p.nu))
            at += p.nx + p.nu
        self._targets = np.zeros(at)
        """The target layer's last message: own (x_s, u_s), then each peer's."""

    # -- one sample: estimate, report, targets ------------------------------------------------

    def measure(self, y_local: FloatArray) -> None:
        """x̂_i, d̂_i from the local measurement; d̂_i goes to the target layer (if modelled)."""
        self.x_hat, self.d_hat = self.estimator.correct(y_local - self._y_op)
        if self.offset_free:
            self.channel.send(self.name, TARGET_LAYER, "disturbance", self.d_hat)

    def receive_targets(self, received: dict[str, FloatArray]) -> None:
        """x_s, u_s of this agent and of its peers, from the target layer's message among
        those `received` (if it was lost: the last ones received, or the operating point
        before any)."""
        payload = received.get(TARGET_LAYER)
        if payload is not None:
            self._targets = payload
        nx, nu = self._own_target
        self.x_s, self.u_s = self._targets[:nx], self._targets[nx: nx + nu]

    @property
    def peer_targets(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(x_s, u_s) of each peer, as the target layer last sent them."""
        return {name: (self._targets[x], self._targets[u]) for name, (x, u) in self._peer_target_rows.items()}

    def start_book(self) -> None:
        """Peers' plans for this sample: last sample's shifted, or their steady targets."""
        n = self.horizon
        for name, p in self.view.peers.items():
            if name in self.book:
                self.book[name] = self.book[name].shifted()
                continue
            rows_x, rows_u = self._peer_target_rows[name]
            x_s, u_s = self._targets[rows_x], self._targets[rows_u]
            link = p.into_me
            self.book[name] = PeerPlan(
                np.tile(np.clip(u_s, *p.u_bounds), (n, 1)) if link is not None and link.through_inputs
                else None,
                np.tile(x_s, (n, 1)) if link is not None and link.through_states else None,
                np.zeros(p.nx) if p.terminal is not None else None,
            )

    def own_start(self) -> FloatArray:
        """This agent's plan for this sample: last sample's shifted, or its steady target held
        (inside the input limits: a target may lie outside them)."""
        if self.plan is not None:
            return shift(self.plan)
        _, bounds = self.view.local.deviation_bounds()
        return np.tile(np.clip(self.u_s, *bounds), (self.horizon, 1))

    # -- coupling ------------------------------------------------------------------------------

    def coupling(self, inputs: Optional[dict[str, Optional[FloatArray]]] = None) -> FloatArray:
        """(N, n_x) c_k = Σ_j A_ij x_j,k + B_ij u_j,k + d̂_i from the peers' latest plans, or
        with the peers' inputs in `inputs` instead (None: that peer's inputs left out)."""
        c = np.tile(self.d_hat, (self.horizon, 1))
        for j, link in self.view.in_links.items():
            plan = self.book[j]
            if link.through_inputs:
                u = plan.inputs if inputs is None or j not in inputs else inputs[j]
                if u is not None:
                    c += u @ link.b.T
            if link.through_states:
                c += plan.states @ link.a.T
        return c

    def ends(self) -> dict[str, FloatArray]:
        return {j: self.book[j].end for j in self.view.terminal}

    def codec_to(self, receiver: str, moves: int, extra: tuple[int, ...] = ()) -> PlanCodec:
        p = self.view.peers[receiver]
        nx, nu = len(self.view.states), len(self.view.inputs)
        return PlanCodec.between(p.from_me, nx, nu, p.terminal is not None, moves, self.horizon, extra)

    def codec_from(self, sender: str, moves: int, extra: tuple[int, ...] = ()) -> PlanCodec:
        p = self.view.peers[sender]
        return PlanCodec.between(p.into_me, p.nx, p.nu, p.terminal is not None, moves, self.horizon, extra)

    def audience(self) -> list[str]:
        """Peers that use this agent's plan: its out-neighbours and terminal peers."""
        return [n for n, p in self.view.peers.items() if p.from_me is not None or p.terminal is not None]

    def sources(self) -> list[str]:
        """Peers whose plans this agent uses: its in-neighbours and terminal peers."""
        return [n for n, p in self.view.peers.items() if p.into_me is not None or p.terminal is not None]

    # -- end of the sample ---------------------------------------------------------------------

    def applied(self, u_own: FloatArray) -> FloatArray:
        """Tells the estimator what was applied (own input, in-neighbours' inputs, their state
        estimates); returns the own absolute input."""
        self.estimator.predict(np.concatenate([u_own, self.peer_rows()]))
        self.last_input = self.view.local.u_op + u_own
        return self.last_input

    def peer_rows(self) -> FloatArray:
        """The in-neighbours' inputs and state estimates of this sample, as the book has them
        (what the estimator's model takes besides the own input)."""
        rows = [self.book[j].inputs[0] for j in self._known_u] + \
               [self.book[j].states[0] for j in self._known_x]
        return np.concatenate(rows) if rows else np.zeros(0)

    def apply(self) -> FloatArray:
        """Applies u_i(0) of the plan (`applied`)."""
        assert self.plan is not None
        return self.applied(self.plan[0])

    def problems(self) -> list[Any]:
        """The agent's QPs (and conic programs); every scheme's agent lists its own."""
        return []

    def reset(self) -> None:
        """Forget estimates and plans."""
        self.estimator.restart()
        self.plan = None
        self.book = {}
        for p in self.problems():
            p.reset()


class EngineAgent(DistributedAgent):
    """An agent whose group's engine (`batched`) runs its iterations and keeps its book of the
    peers' plans from sample to sample; this object keeps the estimator, the targets and what
    the estimator is told was applied."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._peer_rows = np.zeros(0)

    def start_book(self) -> None:
        """Nothing: the engine shifts its own book (or starts it from the targets)."""

    def audience_layouts(self, moves: int) -> list[PlanLayoutSpec]:
        """The plan messages' layouts to the audience (inputs as `moves` rows)."""
        index = self.channel.index
        return [PlanLayoutSpec(index[j], c.input_width, c.state_width, c.end_width)
                for j in self.audience() for c in [self.codec_to(j, moves)]]

    def engine_peers(self) -> Peers:
        """The sources the engine keeps (their layouts, targets and input limits) and the
        rows the estimator takes from them."""
        index, n = self.channel.index, self.horizon
        sources = self.sources()
        specs = []
        for j in sources:
            c, (x, u), lo_hi = self.codec_from(j, n), self._peer_target_rows[j], self.view.peers[j].u_bounds
            specs.append(SourceSpec(PlanLayoutSpec(index[j], c.input_width, c.state_width, c.end_width),
                                    (x.start, x.stop - x.start), (u.start, u.stop - u.start), *lo_hi))
        known = [(sources.index(j), False) for j in self._known_u] + \
                [(sources.index(j), True) for j in self._known_x]
        return Peers(specs, known)

    @property
    def target_message(self) -> FloatArray:
        """The target layer's last message: own (x_s, u_s), then each peer's."""
        return self._targets

    def take_back(self, plan: FloatArray, peer_rows: FloatArray) -> None:
        """The engine's plan and the peers' rows the estimator takes, at the end of a sample."""
        self.plan, self._peer_rows = plan, peer_rows

    def peer_rows(self) -> FloatArray:
        return self._peer_rows


def local_terminal_weight(view: LocalView, tuning: MpcTuning) -> FloatArray:
    """The agent's own LQR cost-to-go of (A_ii, B_ii, Q_ii, R_ii)."""
    try:
        return tuning.terminal_weight(view.local)
    except ValueError as exc:
        raise ValueError(f"design.partition: agent {view.name!r}: its local pair (A_ii, B_ii) has no "
                         f"LQR terminal weight ({exc})") from None


class RemoteAgent:
    """An agent hosted by another process (`transport`): of it, this process knows its name and
    view; reading anything else of it here is a mistake, and fails."""

    def __init__(self, name: str, view: LocalView) -> None:
        self.name, self.view = name, view


def _agent_of(item: Any) -> Any:
    """The agent of a phase's item (an agent, or a tuple whose first element is the agent)."""
    return item[0] if isinstance(item, tuple) else item


class DistributedController(Controller):
    """M agents over a partition; iterative schemes count their iterations.

    `threads=True` runs the agents' parts of every phase in a thread pool (the agents still share
    nothing but the channel; the QP solves release the GIL, so they overlap).

    In several processes (`transport`, after `host`): every process builds the controller and
    runs `compute`, but each round (`phase`, `batch`, `serve`, `each_agent`) runs only the
    process's own agents, and its results reach every process at the round's barrier. A
    scheme's `compute` must therefore reach its agents through these rounds only, and a message
    sent in a round is read in a later one (as with threads)."""

    agents: list[DistributedAgent]
    blocks_moves: ClassVar[bool] = False
    """Whether the scheme accepts a control horizon shorter than N."""
    offset_free: ClassVar[bool] = True
    placeable: ClassVar[bool] = True
    """Whether its agents can be hosted by several processes (`transport.RayAgents`)."""

    services: ClassVar[tuple[str, ...]] = ()
    """Channel participants besides the agents and the target layer."""
    has_engine: ClassVar[bool] = False
    """Whether the agents' iterations run in a Rust engine (`batched`, the attribute `group`)."""

    def __init__(self, design: PlantDesign, tuning: MpcTuning, threads: bool = False,
                 terminal: str = "local") -> None:
        """`terminal`: the agents' terminal weights. "local": each agent's own LQR cost-to-go of
        (A_ii, B_ii); "blocks": the P_ii blocks of the centralized LQR cost-to-go, no cross terms
        (each agent's cost stays local); "coupled": its blocks and the cross terms P_ij, shared
        so that the agents' costs add up to the centralized cost (the iterative schemes)."""
        if not self.blocks_moves and tuning.control_horizon not in (None, tuning.horizon):
            raise ValueError(f"control_horizon: {self.name} needs all N moves free "
                             f"(None or {tuning.horizon}), got {tuning.control_horizon}")
        if terminal not in ("local", "blocks", "coupled"):
            raise ValueError(f"terminal: expected 'local', 'blocks' or 'coupled', got {terminal!r}")
        if terminal == "local" and tuning.terminal == "structured":
            terminal = "blocks"  # the structured weight is the agents' own blocks, checked together
        self.terminal_weight = None if terminal == "local" else tuning.terminal_weight(design)
        self.views = decompose(design, tuning, self.name,
                               self.terminal_weight if terminal == "coupled" else None)
        super().__init__(design, tuning, agents=[v.name for v in self.views],
                         services=(TARGET_LAYER, *self.services))
        self.targets = TargetLayer(design, self.views, self.channel, self.offset_free)
        self.iterations: list[int] = []
        self.early_stops = 0
        self.threads = bool(threads)
        """Whether the agents' parts of a round run in parallel: their local QPs on Rust threads
        for the schemes with an engine (`group`), the agents on a Python thread pool otherwise."""
        self._pool = ThreadPoolExecutor(max_workers=min(len(self.views), os.cpu_count() or 1)) \
            if threads and not self.has_engine else None
        self.shard: Optional[Shard] = None
        self._working: Optional[tuple[tuple[int, int, int], list[Any], list[bool]]] = None

    def host(self, shard: Shard) -> None:
        """Keeps the agents of `shard` in this process and routes the channel to the other
        shards' processes (`transport.ShardChannel`); the other agents become `RemoteAgent`s."""
        if self.threads:
            raise ValueError("threads: a controller whose agents are in several processes runs "
                             "without threads")
        channel = shard.channel_like(self.channel)
        channel.set_faults(self.channel.faults)
        agents: list[Any] = []
        for a in self.agents:
            if a.name in shard.hosted:
                a.channel = channel
                agents.append(a)
            else:
                agents.append(RemoteAgent(a.name, a.view))
        self.agents = cast(list[DistributedAgent], agents)
        self.targets.channel = channel
        self.channel = channel
        self.shard = shard

    def hosted(self) -> list[DistributedAgent]:
        """The agents this process runs (all of them in one process)."""
        if self.shard is None:
            return self.agents
        return [a for a in self.agents if a.name in self.shard.hosted]

    def close(self) -> None:
        """Stops the worker threads of a threaded controller (a no-op otherwise)."""
        pool = getattr(self, "_pool", None)  # absent if __init__ refused the configuration
        if pool is not None:
            pool.shutdown(wait=False)
            self._pool = None

    def __del__(self) -> None:
        self.close()

    def phase(self, work: Callable[[Any], T], agents: Optional[Iterable[Any]] = None) -> list[T]:
        """One communication round: every agent's part (in the pool when threaded), then a
        barrier. Agents in an outage take no part (an item may be an agent or a tuple whose
        first element is the agent)."""
        group = [item for item in (self.agents if agents is None else agents)
                 if not self.channel.down(_agent_of(item).name)]
        if self.shard is not None:
            homes = self.shard.homes
            return self.shard.round(lambda p: work(group[p]), [homes[_agent_of(item).name] for item in group])
        if self._pool is None or len(group) < 2:
            return [work(a) for a in group]
        return list(self._pool.map(work, group))

    def batch(self, work: Callable[[list[Any]], T]) -> list[T]:
        """One communication round done for a group of agents at once (a Rust engine's phase):
        `work` gets the working agents (not in an outage) of each group, in the partition's
        order, and returns the group's result. In one process there is one group, all agents;
        in several, a group per process (its shard), the results in the shards' order."""
        working = self.working()
        if self.shard is None:
            return [work(working)]
        return self.shard.round(lambda _: work(working), range(self.shard.count))

    def working(self) -> list[Any]:
        """This process's agents not in an outage at the current sample; found once per sample
        (a sample runs tens of rounds, and at M = 1000 each search cost ~0.2 ms)."""
        key = (self.channel.samples, id(self.channel), id(self.channel.faults))
        if self._working is None or self._working[0] != key:
            agents = [a for a in self.hosted() if not self.channel.down(a.name)]
            names = {a.name for a in agents}
            self._working = (key, agents, [a.name in names for a in self.agents])
        return self._working[1]

    def serve(self, work: Callable[[], None]) -> None:
        """A round of the channel's services (the target layer): `work` runs in the process that
        hosts them, then the barrier."""
        if self.shard is None:
            work()
        else:
            self.shard.round(lambda _: work(), [SERVICE_SHARD])

    def each_agent(self, value: Callable[[DistributedAgent], T]) -> list[T]:
        """`value(a)` of every agent, outage or not, in the partition's order, no messages sent:
        what the controller reads of its agents outside the phases (inputs held, counters)."""
        if self.shard is None:
            return [value(a) for a in self.agents]
        homes = self.shard.homes
        return self.shard.round(lambda p: value(self.agents[p]), [homes[a.name] for a in self.agents])

    group: Optional[Union[AdmmGroup, SensitivityGroup, SerialGroup]] = None
    """The engine of a scheme whose agents compute in Rust (`batched`), else None."""

    def mask(self, agents: Iterable[Any]) -> list[bool]:
        """The engine's mask of `agents`, in the partition's order."""
        if self._working is not None and agents is self._working[1]:
            return self._working[2]
        names = {a.name for a in agents}
        return [a.name in names for a in self.agents]

    def per_agent(self, work: Callable[[list[bool]], Sequence[T]]) -> list[T]:
        """An engine's step as a round: `work(mask)` runs on the mask of the group's working
        agents and returns a value for every agent of the partition (meaningful for the masked
        ones); each agent's value is taken from the group that ran it."""
        parts = self.batch(lambda agents: list(work(self.mask(agents))))
        if len(parts) == 1:
            return parts[0]
        return [parts[self.home(a.name)][k] for k, a in enumerate(self.agents)]

    def home(self, name: str) -> int:
        """The group (process) whose engine runs agent `name`: 0 in one process."""
        return 0 if self.shard is None else self.shard.homes[name]

    def start_group(self, agents: list[EngineAgent]) -> None:
        """Step 2 for an engine's agents: their sample, their peers' plans, the carried state
        shifted (or set up afresh)."""
        assert self.group is not None
        place = {a.name: k for k, a in enumerate(self.agents)}
        for a in agents:
            k, fresh = place[a.name], a.plan is None
            if fresh:
                self.group.reset(k)
            self.group.start(k, fresh, a.x_hat, a.d_hat, a.x_s, a.u_s, a.target_message)

    def finish_group(self, agents: list[EngineAgent]) -> None:
        """Every working agent takes its plan and book back from the engine."""
        assert self.group is not None
        place = {a.name: k for k, a in enumerate(self.agents)}
        for a in agents:
            k = place[a.name]
            a.take_back(self.group.plan(k), self.group.known(k))

    def begin_sample(self, y: FloatArray, setpoint: FloatArray) -> None:
        """Estimates, reports to the target layer, targets, and the peers' plans shifted. An
        agent back from an outage starts afresh (estimator restarted, plans from the targets)."""
        for a in self.hosted():
            down = self.channel.down(a.name)
            if a.was_down and not down:
                a.reset()
            a.was_down = down
        self.phase(lambda a: a.measure(y[a.view.outputs]))
        self.serve(lambda: self.targets.publish(setpoint))
        targets = self.channel.collect_bulk("targets")
        self.phase(lambda a: (a.receive_targets(targets.get(a.name, {})), a.start_book()))

    @staticmethod
    def iteration_limits(max_iterations: int, tolerance: float) -> tuple[int, float]:
        return positive_int("max_iterations", max_iterations), positive_float("tolerance", tolerance)

    def problems(self) -> Sequence[Any]:
        if self.group is not None:
            return [self.group]
        return [p for a in self.hosted() for p in a.problems()]

    def reset(self) -> None:
        for a in self.hosted():
            a.reset()
        self.iterations = []
        self.early_stops = 0

    def apply(self) -> FloatArray:
        """Every working agent applies its u_i(0); returns the plant input (`held_inputs`)."""
        self.phase(lambda a: a.apply())
        return self.held_inputs()

    def held_inputs(self) -> FloatArray:
        """The plant input: each agent's last applied input (an agent in an outage holds its
        actuators there)."""
        u = np.empty(self.design.model.nu)
        for a, last in zip(self.agents, self.each_agent(lambda a: a.last_input)):
            u[a.view.inputs] = last
        return u

    def lost_since(self, count: int) -> bool:
        """Whether a message was lost since the channel's `lost_in_sample` was `count`: an agent
        waited in vain, and ends the sample's iterations at the round's barrier (counted)."""
        if self.channel.lost_in_sample > count:
            self.early_stops += 1
            return True
        return False

    def events(self) -> dict[str, int]:
        out = {"iterations_total": int(sum(self.iterations))} if self.iterative else {}
        if self.targets.unreachable:
            out["unreachable_setpoints"] = self.targets.unreachable
        if self.early_stops:
            out["iterations_ended_by_loss"] = self.early_stops
        return out


@dataclass
class CopyBlock:
    """One block of an agent's local copy of an in-neighbour's coupling variables."""

    owner: str
    kind: str
    """"inputs" (u_j,0..u_j,N−1) or "states" (x_j,0..x_j,N−1)."""
    matrix: FloatArray
    """B_ij or A_ij: how the block enters this agent's dynamics."""
    lower: FloatArray
    upper: FloatArray
    columns: slice = field(default_factory=lambda: slice(0, 0))
    """Its columns among the augmented QP's inputs."""


class CopyingQp:
    """The local QP of the schemes with interconnection copies (serial, ADMM): agent i decides
    its inputs U_i and copies of the coupling variables of its in-neighbours (their inputs
    where B_ij ≠ 0, their states where A_ij ≠ 0), as extra inputs of its model,

        x_i⁺ = A_ii x_i + B_ii u_i + Σ_j (B_ij ũ_j + A_ij x̃_j) + d_i.

    Quadratic penalties on the copies and on the own variables other agents copy (their weights
    `copy_weight` and `own_input_weight` / `own_state_weight`, fixed by the scheme) are built into
    the QP once; every linear term (multipliers, the values copied, the stage references, the
    terminal cross terms) is passed per solve as a linear term on the inputs (by the engines of
    `batched`, which solve it)."""

    def __init__(self, agent: DistributedAgent, copy_weight: float, own_input_weight: float,
                 own_state_weight: float) -> None:
        view, tuning = agent.view, agent.tuning
        m = view.local.model
        self.blocks: list[CopyBlock] = []
        for j, link in view.in_links.items():
            peer = view.peers[j]
            if link.through_inputs:
                self.blocks.append(CopyBlock(j, "inputs", link.b, *peer.u_bounds))
            if link.through_states:
                inf = np.full(peer.nx, np.inf)
                self.blocks.append(CopyBlock(j, "states", link.a, -inf, inf))
        nu = m.nu
        at = nu
        for b in self.blocks:
            b.columns = slice(at, at + b.matrix.shape[1])
            at += b.matrix.shape[1]
        self.nu, self.width = nu, at
        b_aug = np.hstack([m.b] + [b.matrix for b in self.blocks])
        r = np.zeros((at, at))
        r[:nu, :nu] = agent.cost.r + own_input_weight * np.eye(nu)
        r[nu:, nu:] = copy_weight * np.eye(at - nu)
        self.own_state_weight = own_state_weight
        q = agent.cost.q + own_state_weight * np.eye(m.nx)
        (x_lo, x_hi), (u_lo, u_hi) = view.local.deviation_bounds()
        lower = np.concatenate([u_lo] + [b.lower for b in self.blocks])
        upper = np.concatenate([u_hi] + [b.upper for b in self.blocks])
        self.qp = MpcProblem(LinearModel(m.a, b_aug, m.c, m.ts_s), tuning.horizon, q, r, (x_lo, x_hi),
                             (lower, upper), p=agent.cost.p, form=tuning.form_for(at), solver=tuning.solver,
                             soft_penalty=tuning.soft_penalty)


class CopyingAgent(EngineAgent):
    """An agent of a scheme with interconnection copies (serial, ADMM): its `CopyingQp`, whose
    iterations its group's engine runs."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel,
                 terminal_weight: Optional[FloatArray], weights: tuple[float, float, float]) -> None:
        super().__init__(view, tuning, channel, terminal_weight=terminal_weight)
        self.local = CopyingQp(self, *weights)

    def problems(self) -> list[MpcProblem]:
        return [self.local.qp]

    def copying_spec(self) -> CopyingAgentSpec:
        """What the group's engine needs of this agent (its QP, copies, couplings)."""
        index = self.channel.index
        return CopyingAgentSpec(
            index[self.name], self.local.qp, len(self.view.inputs), self.cost.r,
            [CopyBlockSpec(index[b.owner], b.kind == "states", b.columns.start, b.matrix.shape[1])
             for b in self.local.blocks],
            [(index[j], p) for j, p in self.cost.terminal.items()],
            [(index[j], lk.through_inputs, lk.through_states) for j, lk in self.view.out_links.items()],
            self.engine_peers())
