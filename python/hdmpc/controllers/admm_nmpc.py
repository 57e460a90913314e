"""Distributed nonlinear MPC by consensus ADMM: `admm`'s algorithm box, with each agent's local
QP the real-time-iteration QP (`centralized_nmpc`) of its own rows of the nonlinear model.

The plant is the design's `NonlinearModel`, F its one-sample map, in deviations from
(x_op, u_op). Agent i's dynamics are F's rows of its states, F_i(x_i, u_i, x_j, u_j) over its
in-neighbours j of the design's coupling graph (for a `PartitionedModel` of a NonlinearModel:
the graph of F's sampled sensitivities, so F_i depends on nothing else). Per sample, as in
`admm` except where marked:

1. (x̂_i, d̂_i) ← the agent's offset-free estimator, its time update the nonlinear prediction
   x̂_i⁺ = F_i(x̂_i, u_i, x̂_j, u_j) + B_d d̂_i from what it and its in-neighbours applied
   (changed: the linear filter's gain, the nonlinear model's prediction, as the centralized
   NMPC does); the target layer's targets are the nonlinear steady state
   ξ_s = F(ξ_s, ν_s) + B_d d̂ of `models.NonlinearTarget` (changed; a target that left the
   limits counts as an unreachable set-point, `unreachable_setpoints`)
2. z, the scaled duals and the peers' consensus values ← the previous sample's, shifted
3. each agent linearises F_i along its shifted plan and its in-neighbours' shifted consensus
   values (the shooting nodes: x̂_i, then its predicted states; multiple shooting, the gaps
   closed by the QP): x_i,k+1 = A_k x_i,k + B_k [u_i,k; ṽ_ij,k] + c_k, the copies ṽ_ij of the
   in-neighbours' inputs and states entering through their sensitivity blocks (changed: `admm`'s
   blocks are the linear model's, constant)
4. `admm`'s iterations 3a–d on these QPs (`relinearise`: step 3 again before every solve, along
   the agent's last iterate and the consensus values it heard, so that a fixed point is a KKT
   point of the nonlinear problem, the plan of `centralized-nmpc` with full SQP steps)
5. apply u_i(0)

The consensus, the duals, the residuals and the messages (copies, consensus values, counted by
the Channel) are `admm`'s engine's (`batched.AdmmGroup`); only step a's QP is solved here
(`hdmpc.shooting`: condensed once per linearisation on the Rust core's dense active-set method,
warm-started from the agent's last active set), with the engine's linear terms (multipliers, consensus
values, the stage references and the terminal cross terms). With the same linearisation the
QPs of all agents are a splitting of the centralized RTI QP, so enough iterations reach its
plan. The linearisation points are not quite `centralized-nmpc`'s: at node 0 an agent
linearises in its neighbours' states at their shifted consensus values (the centralized QP at
their estimates), and on the first sample at the steady targets held (the centralized RTI
shoots its nodes forward from the estimate); with `relinearise` both reach the same KKT point.
On the four-tank the closed loops agree to the digits `hdmpc fourtank` prints (J 20.3283 both).
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

from .._validate import FloatArray, Threads, thread_count
from ..comm import Channel
from ..models import NonlinearModel, NonlinearTarget, PartitionedModel
from ..shooting import shooting_qp
from .admm import Admm, AdmmAgent
from .base import Accounted, MpcTuning, PlantDesign
from .distributed import LocalView
from .distributed.targets import target_calculation


class AgentDynamics:
    """Agent i's rows of the plant's one-sample map F, in deviations, as a function of its own
    states, its inputs and the columns of its QP's copies (`CopyingQp`'s layout: own inputs
    first, then each copy block of an in-neighbour's inputs or states). The plant's other
    states and inputs are held at the operating point: F_i does not depend on them, so the
    model integrates only what F_i needs where it can (`NonlinearModel.local_shooting`)."""

    def __init__(self, design: PlantDesign, model: NonlinearModel, agent: AdmmAgent) -> None:
        view = agent.view
        self.model, self.x_op, self.u_op = model, design.x_op, design.u_op
        self.states = np.asarray(view.states)
        nu, width = agent.local.nu, agent.local.width
        state_blocks, input_blocks = [], []
        for b in agent.local.blocks:
            block = (np.asarray(getattr(view.peers[b.owner], b.kind)), np.arange(width)[b.columns])
            (state_blocks if b.kind == "states" else input_blocks).append(block)
        own_inputs = np.asarray(view.inputs)
        self.x_cols = np.concatenate([self.states, *(idx for idx, _ in state_blocks)]).astype(np.int64)
        self.u_cols = np.concatenate([own_inputs, *(idx for idx, _ in input_blocks)]).astype(np.int64)
        self._x_from_nu = np.concatenate([np.zeros(0, dtype=np.int64), *(c for _, c in state_blocks)])
        self._u_from_nu = np.concatenate([np.arange(nu), *(c for _, c in input_blocks)]).astype(np.int64)
        """The QP's input columns that are F_i's state columns past the own states, and its input
        columns, in the order of `x_cols` and `u_cols`."""
        self.width = width
        self._shoot = model.local_shooting(self.states, self.x_cols, self.u_cols, self.x_op, self.u_op)
        self._x_base, self._u_base = self.x_op[self.x_cols], self.u_op[self.u_cols]
        self._own_op = self.x_op[self.states]

    def shoot(self, xi: FloatArray, nu: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """From K nodes: own states ξ_i (K, n_x,i) and the QP's inputs (K, width); the next own
        states (K, n_x,i) and the sensitivities to the own states (K, n_x,i, n_x,i) and to the
        QP's inputs (K, n_x,i, width)."""
        x_local = self._x_base + np.hstack([xi, nu[:, self._x_from_nu]])
        u_local = self._u_base + nu[:, self._u_from_nu]
        nxt, ax, au = self._shoot(x_local, u_local)
        own = len(self.states)
        b = np.zeros((xi.shape[0], own, self.width))
        b[:, :, self._x_from_nu] = ax[:, :, own:]
        b[:, :, self._u_from_nu] += au
        return nxt - self._own_op, ax[:, :, :own], b


class NmpcAgent(AdmmAgent):
    """An `admm` agent whose local QP is the RTI QP of its rows of the nonlinear model (module
    doc, steps 1 and 3), solved here; the engine keeps the rest."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel, penalty: float,
                 terminal_weight: Optional[FloatArray], design: PlantDesign, model: NonlinearModel,
                 relinearise: bool) -> None:
        super().__init__(view, tuning, channel, penalty, terminal_weight)
        self.dynamics = AgentDynamics(design, model, self)
        q, r, p = self.local.weights
        x_bounds, u_bounds = self.local.bounds
        width = self.local.width
        self.shooting = shooting_qp(tuning.form_for(width), len(view.states), width, tuning.horizon, q, r, p,
                                    x_bounds, u_bounds, tuning.soft_penalty)
        self.relinearise = relinearise
        self._linear: Optional[tuple[FloatArray, FloatArray, FloatArray]] = None
        # The estimator's rows of the peers (`peer_rows`: inputs of the in-neighbours whose
        # inputs enter, then states of those whose states do) as columns of the QP's inputs.
        cols = {(b.owner, b.kind): b.columns for b in self.local.blocks}
        self._peer_columns = [cols[(j, "inputs")] for j in self._known_u] + \
                             [cols[(j, "states")] for j in self._known_x]

    def take_estimate(self, x_hat: FloatArray, d_hat: FloatArray) -> Optional[FloatArray]:
        """As every agent's, and the sample's linearisation is yet to be made (step 3)."""
        self._linear = None
        return super().take_estimate(x_hat, d_hat)

    def local_solve(self, terms: tuple[FloatArray, FloatArray, FloatArray, FloatArray]
                    ) -> tuple[FloatArray, FloatArray]:
        """Step a: the RTI QP with the engine's linear terms `terms` (`AdmmGroup.step_terms`);
        the (inputs and copies, states) solution, or the iterate where the QP failed
        (counted)."""
        lin, lin_x, point, states = terms
        n, w, nx = self.horizon, self.local.width, len(self.view.states)
        point, states = point.reshape(n, w), states.reshape(n, nx)
        if self._linear is None or self.relinearise:
            nodes = np.vstack([self.x_hat[None, :], states[:-1]])
            nxt, a, b = self.dynamics.shoot(nodes, point)
            c = nxt + self.d_hat - np.einsum("kij,kj->ki", a, nodes) - np.einsum("kij,kj->ki", b, point)
            self._linear = (a, b, c)
        a, b, c = self._linear
        # The engine's terms carry the stage reference of the own inputs (−2 R u_s); the QP's
        # input reference is therefore zero, its state reference x_s as in the engine's QP.
        sol = self.shooting.solve(self.x_hat, a, b, c, self.x_s, np.zeros(w), np.concatenate([lin, lin_x]))
        if sol is None:
            return point.ravel(), states.ravel()
        return sol[0].ravel(), sol[1].ravel()

    def apply(self) -> FloatArray:
        """u_i(0) of the plan inside the input limits, as `centralized-nmpc` applies its own: the
        interior-point solution meets an active limit to its tolerance only (1.1e-9 m³/h over
        the four-tank's pump limit measured at empty tanks)."""
        assert self.plan is not None
        return self.applied(np.clip(self.plan[0], *self.view.local.deviation_bounds()[1]))

    def applied(self, u_own: FloatArray) -> FloatArray:
        """The estimator's time update by the nonlinear model (step 1); the own absolute input."""
        nu = np.zeros((1, self.local.width))
        nu[0, : self.local.nu] = u_own
        rows, at = self.peer_rows(), 0
        for cols in self._peer_columns:
            width = cols.stop - cols.start
            nu[0, cols] = rows[at: at + width]
            at += width
        nxt = self.dynamics.shoot(self.x_hat[None, :], nu)[0][0]
        self.estimator.predict_state(nxt + self.d_hat)
        self.last_input = self.view.local.u_op + u_own
        return self.last_input

    def reset(self) -> None:
        super().reset()
        self._linear = None


class AdmmNmpc(Admm):
    """The module docstring's scheme: `admm` on the agents' RTI QPs of the nonlinear model."""

    name = "admm-nmpc"
    needs_nonlinear_model = True
    placeable = False
    """Its step a addresses the engine's agents by their place in the partition and solves their
    QPs beside it: one process holds them all."""

    def __init__(self, design: PlantDesign, tuning: MpcTuning, max_iterations: int = 20,
                 tolerance: float = 1e-4, penalty: float = 0.05, threads: Threads = 1,
                 relinearise: bool = False) -> None:
        """`max_iterations`, `tolerance` (in the coupling variables' units), `penalty` ρ: as
        `admm`'s; `relinearise`: the agents linearise again before every iteration (module doc,
        step 4); `threads`: refused (the local QPs are solved one after the other here)."""
        if design.joint:
            raise ValueError("joint: admm-nmpc cannot hold joint constraints (its agents' shooting QPs "
                             "have no rows for them)")
        if design.nonlinear is None:
            raise ValueError("design: admm-nmpc needs a design built from a NonlinearModel "
                             "(PlantDesign(model=NonlinearModel(...), ...))")
        if thread_count(threads) > 1:
            raise ValueError(f"threads: admm-nmpc solves its agents' QPs in Python, one after the other "
                             f"(1), got {threads}")
        self._model: NonlinearModel = design.nonlinear
        self.relinearise = bool(relinearise)
        super().__init__(design, tuning, max_iterations, tolerance, penalty, threads)
        self._check_graph(design)
        x_bounds, u_bounds = design.deviation_bounds()
        self.targets.calculation = NonlinearTarget(  # type: ignore[assignment]
            self._model, design.x_op, design.u_op, design.tracked, x_bounds, u_bounds,
            target_calculation(design.model.nx))

    def _check_graph(self, design: PlantDesign) -> None:
        """An agent evaluates its rows of F with the states and inputs of agents outside its
        in-neighbours at the operating point: ValueError naming `design.partition` unless its
        graph covers the coupling sampled from F (a partition of the linearisation may miss one
        that vanishes at the operating point)."""
        part = design.partition
        assert part is not None
        probe = PartitionedModel(self._model, part.subsystems)
        x_box, u_box = (design.x_min, design.x_max), (design.u_min, design.u_max)
        missing = part.missing_links(probe.sampled_pairs(x_box, u_box, design.x_op, design.u_op))
        if missing:
            t, src, kind = missing[0]
            raise ValueError(f"design.partition: its graph lacks ({t!r}, {src!r}, {kind!r}), a coupling "
                             f"of the nonlinear model ({len(missing)} missing); partition the nonlinear "
                             f"model itself, PlantDesign(model=f_model, "
                             f"partition=PartitionedModel(f_model, subsystems))")

    def make_agent(self, view: LocalView, tuning: MpcTuning) -> NmpcAgent:
        return NmpcAgent(view, tuning, self.channel, self.penalty, self.terminal_weight, self.design,
                         self._model, self.relinearise)

    def solve(self, agents: list[Any]) -> None:
        """Step a: every working agent's RTI QP with the engine's terms, the solutions back to
        the engine, the copies to the owners."""
        place = {a.name: k for k, a in enumerate(self.agents)}
        solutions = [a.local_solve(self.group.step_terms(place[a.name])) for a in agents]
        self.channel.send_bulk("copies", self.group.take_solutions(self.mask(agents), solutions))

    def problems(self) -> list[Accounted]:
        return [a.shooting for a in self.hosted() if isinstance(a, NmpcAgent)]

    def reset(self) -> None:
        super().reset()
        calculation = getattr(self.targets, "calculation", None)
        if isinstance(calculation, NonlinearTarget):
            calculation.reset()
