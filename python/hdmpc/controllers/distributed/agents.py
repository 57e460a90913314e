"""The agent every distributed scheme builds on: estimator, targets, peers' plans and the
channel; the engine-backed agent; an agent hosted by another process."""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

from ..._validate import FloatArray
from ...batched import (
    Peers,
    PlanLayoutSpec,
    SourceSpec,
)
from ...comm import Channel
from ...disturbance import DisturbanceModel
from ...estimators import OffsetFreeEstimator
from ...models import LinearModel
from ..base import MpcTuning
from .costs import LocalCost
from .plans import PeerPlan, PlanCodec, shift
from .targets import TARGET_LAYER
from .views import LocalView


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
        self.estimator = OffsetFreeEstimator(LinearModel(m.a, known, m.c, m.ts_s), *tuning.noise,
                                             disturbance=agent_disturbance(view, tuning, offset_free))
        self.offset_free = offset_free
        self._reports_offset = offset_free and bool(self.estimator.disturbance.tracked_d.any())
        """Whether d̂ moves this agent's tracked outputs (C_d ≠ 0 on them), so that the target
        layer needs T_i C_d d̂ besides B_d d̂."""
        q, r = tuning.weights(view.local)
        if terminal_weight is None:
            p = local_terminal_weight(view, tuning)
            self.cost = LocalCost(q, r, p, {})
        else:
            # The cross terms are those of the view: none where the controller took only blocks.
            self.cost = LocalCost(q, r, terminal_weight[np.ix_(view.states, view.states)],
                                  {j: p for j, p in view.terminal.items()})
        self.horizon = tuning.horizon
        self._no_terms = np.zeros((self.horizon, len(view.states)))
        """Zero additive terms, which `coupling` adds d̂_i to (cheaper than tiling it, per call)."""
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

    def take_estimate(self, x_hat: FloatArray, d_hat: FloatArray) -> Optional[FloatArray]:
        """The sample's x̂_i and the disturbance's additive term `d_hat` = B_d d̂_i (from the
        local measurement, `EstimatorBank`); returns the report to the target layer: `d_hat`
        (if modelled), followed by T_i C_d d̂_i, what d̂_i adds to the agent's tracked outputs,
        where that is not zero by construction (C_d ≠ 0); None without a disturbance model."""
        self.x_hat, self.d_hat = x_hat, d_hat
        if self._reports_offset:
            return np.concatenate([d_hat, self.estimator.tracked_offset()])
        return d_hat if self.offset_free else None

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

    def share_estimate(self) -> None:
        """x̂_i to the out-neighbours whose dynamics x_i enters (for the schemes whose plans
        carry inputs only: `book_estimates`)."""
        for j, link in self.view.out_links.items():
            if link.through_states:
                self.channel.send(self.name, j, "estimate", self.x_hat)

    def book_estimates(self, received: dict[str, FloatArray]) -> None:
        """The in-neighbours' state estimates of this sample (the first n_x,j entries of each
        payload in `received`), where their states enter this agent's dynamics: its estimator
        takes x̂_j as applied and its prediction holds x_j there over the horizon. Without it the
        book would hold the peer's first steady target, shifted forever, and the estimator would
        take the gap for a disturbance (measured: an offset of 6.4e-4 in a tracked output under
        a constant input disturbance of ≤ 0.05 on a random 3-agent plant). A lost estimate
        leaves the last one, shifted."""
        for j in self._known_x:
            x = received.get(j)
            if x is not None:
                self.book[j].states = np.tile(x[: self.view.peers[j].nx], (self.horizon, 1))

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
        c = self.d_hat + self._no_terms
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


def agent_disturbance(view: LocalView, tuning: MpcTuning, offset_free: bool) -> DisturbanceModel:
    """The disturbance model of agent `view.name`'s estimator (`MpcTuning.disturbance_model` on
    its local design: (A_ii, B_ii, C_i) and its tracked outputs), or a ValueError naming the
    agent, the condition and the choices. The agent estimates from its own outputs, its
    in-neighbours' states and inputs entering as the channel reports them: the tests are on its
    own pair (A_ii, C_i)."""
    try:
        return tuning.disturbance_model(view.local, offset_free, view.name)
    except ValueError as exc:
        raise ValueError(f"{exc} (a distributed agent's estimator sees its own outputs y_i = C_i x_i and "
                         f"its in-neighbours' states and inputs through the channel: the test is on "
                         f"(A_ii, C_i); sd-dmpc is the distributed scheme without a disturbance "
                         f"model)") from None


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
