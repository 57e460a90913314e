"""What the distributed four-tank schemes share: an agent's local view of an input-coupled plant.

Agent i sees x_i⁺ = A_ii x_i + B_ii u_i + B_ij u_j + d_i (the four-tank partition couples the
agents through the pumps only). Each agent holds its local model, its own constraints and those
of its neighbour's input, a local offset-free estimator (fed with its own input and the
neighbour's applied input, which the schemes exchange), and the plant's steady-state map for the
set-point targets (the spec's Table 2.1 lists "local model (full model)" for the game schemes).
Everything else an agent learns about its neighbour comes through the channel.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from .._validate import FloatArray, positive_float, positive_int
from ..comm import Channel
from ..estimators import OffsetFreeEstimator
from ..models import LinearModel, steady_state_target
from ..mpc import MpcProblem
from .base import Controller, MpcTuning, PlantDesign

T = TypeVar("T")


def input_coupled_pair(design: PlantDesign, scheme: str) -> tuple[str, str]:
    """The two agent names, after checking that the partition couples them through inputs only."""
    part = design.partition
    if part is None or len(part.subsystems) != 2:
        raise ValueError(f"design.partition: {scheme} expects a partition into two agents")
    first, second = (s.name for s in part.subsystems)
    if np.abs(part.a_block(first, second)).max() > 0 or np.abs(part.a_block(second, first)).max() > 0:
        raise ValueError(f"design.partition: {scheme} expects agents coupled through their inputs only")
    return first, second


@dataclass(frozen=True)
class LocalView:
    """Agent `name`'s model, indices into the global vectors, and its neighbour's input limits."""

    name: str
    neighbour: str
    local: PlantDesign
    b_neighbour: FloatArray
    states: list[int]
    inputs: list[int]
    neighbour_inputs: list[int]
    neighbour_states: list[int]
    outputs: list[int]
    setpoints: list[int]
    neighbour_u_bounds: tuple[FloatArray, FloatArray]

    @classmethod
    def of(cls, design: PlantDesign, name: str, neighbour: str) -> LocalView:
        part = design.partition
        assert part is not None
        me, other = part.subsystem(name), part.subsystem(neighbour)
        nb_in = list(other.inputs)
        return cls(
            name=name,
            neighbour=neighbour,
            local=design.local(name),
            b_neighbour=part.b_block(name, neighbour),
            states=list(me.states),
            inputs=list(me.inputs),
            neighbour_inputs=nb_in,
            neighbour_states=list(other.states),
            outputs=list(me.outputs),
            setpoints=design.tracked_rows(name),
            neighbour_u_bounds=(
                design.u_min[nb_in] - design.u_op[nb_in], design.u_max[nb_in] - design.u_op[nb_in]
            ),
        )


class LocalCost:
    """J_i(U_i, U_j) = Σ_{k<N} ‖x_k − x_s‖²_Q + ‖u_k − u_s‖²_R + ‖x_N − x_s‖²_P along the local
    prediction x_{k+1} = A x_k + B u_k + B_ij v_k + d, with the prediction matrices built once.

    With `global_p` (the centralized terminal weight), P = P_ii and the agent also owns its half
    of the cross term, 2 (x_iN − x_s,i)ᵀ P_ij (x_jN − x_s,j), with x_jN the neighbour's
    prediction: the agents' costs then add up to exactly the centralized MPC cost. Without it, P
    is the agent's own LQR cost-to-go and there is no cross term."""

    def __init__(self, view: LocalView, tuning: MpcTuning, global_p: FloatArray | None = None) -> None:
        m = view.local.model
        self.q, self.r = tuning.weights(view.local)
        if global_p is None:
            self.p = tuning.terminal_weight(view.local)
            self.p_cross = np.zeros((m.nx, len(view.neighbour_states)))
        else:
            self.p = global_p[np.ix_(view.states, view.states)]
            self.p_cross = global_p[np.ix_(view.states, view.neighbour_states)]
        n, nx = tuning.horizon, m.nx
        powers = [np.linalg.matrix_power(m.a, k) for k in range(n + 1)]
        self.phi = np.vstack(powers[1:])
        self.g_own = self._toeplitz(powers, m.b, n)
        self.g_nb = self._toeplitz(powers, view.b_neighbour, n)
        self.g_d = self._toeplitz(powers, np.eye(nx), n) @ np.tile(np.eye(nx), (n, 1))
        self.horizon, self.nx = n, nx
        # The same maps on the free moves: with a control horizon the prediction costs
        # O(N·N_c), not O(N²), and gradients come out per free move.
        self.moves = tuning.control_horizon or n
        self.g_own_moves = self.g_own @ self._blocking(m.nu)
        self.g_nb_moves = self.g_nb @ self._blocking(view.b_neighbour.shape[1])
        self._build_quadratic_form()

    def _blocking(self, nu: int) -> FloatArray:
        """T with U = T·(free moves): the last move repeats over the held stages."""
        t = np.zeros((self.horizon, self.moves))
        t[np.arange(self.horizon), np.minimum(np.arange(self.horizon), self.moves - 1)] = 1.0
        return np.kron(t, np.eye(nu))

    @staticmethod
    def _toeplitz(powers: list[FloatArray], b: FloatArray, n: int) -> FloatArray:
        nx, nu = b.shape
        g = np.zeros((n * nx, n * nu))
        for k in range(n):
            for j in range(k + 1):
                g[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = powers[k - j] @ b
        return g

    def _states(self, x0: FloatArray, d: FloatArray, u_own: FloatArray, u_nb: FloatArray) -> FloatArray:
        """Predicted x_1..x_N for (N, n_u) plans whose moves are held after the control horizon."""
        k = self.moves
        return (self.phi @ x0 + self.g_own_moves @ u_own[:k].ravel() + self.g_nb_moves @ u_nb[:k].ravel()
                + self.g_d @ d)

    def terminal_state(
        self, x0: FloatArray, d: FloatArray, u_own: FloatArray, u_nb: FloatArray
    ) -> FloatArray:
        return self._states(x0, d, u_own, u_nb)[-self.nx:]

    def gradient_wrt_neighbour(self, x0: FloatArray, d: FloatArray, u_own: FloatArray,
                               u_nb: FloatArray, x_s: FloatArray, dx_nb_end: FloatArray) -> FloatArray:
        """∂J_i/∂(U_j's free moves) (N_c·n_uj,) through this agent's states, with the neighbour's
        terminal deviation dx_nb_end held: how the neighbour's inputs move this agent's cost."""
        dx = (self._states(x0, d, u_own, u_nb) - np.tile(x_s, self.horizon)).reshape(self.horizon, self.nx)
        end = dx[-1] @ self.p + self.p_cross @ dx_nb_end
        weighted = np.vstack([dx[:-1] @ self.q, end[None, :]]).ravel()
        return 2.0 * self.g_nb_moves.T @ weighted

    def cross_gradient(self, dx_nb_end: FloatArray, through: str) -> FloatArray:
        """∂/∂(free moves) of the cross term 2 dx_iNᵀ P_ij dx_jN with dx_jN held, for the
        agent's own inputs (`through="own"`) or its copy of the neighbour's (`"neighbour"`),
        (N_c·n_u,)."""
        g = self.g_own_moves if through == "own" else self.g_nb_moves
        return 2.0 * g[-self.nx:].T @ (self.p_cross @ dx_nb_end)

    def quadratic_form(self, x0: FloatArray, d: FloatArray, x_s: FloatArray, u_s: FloatArray
                       ) -> tuple[FloatArray, FloatArray, float]:
        """(H, g, c) with J_i = UᵀHU + gᵀU + c for U = (U_i, U_j) flattened, own block first,
        all N moves free. H depends on the model and weights only and is built once."""
        n_own = self.g_own.shape[1]
        e0 = self.phi @ x0 + self.g_d @ d - np.tile(x_s, self.horizon)
        u_bar = np.tile(u_s, self.horizon)
        g = 2.0 * self._mt_w @ e0
        g[:n_own] -= 2.0 * self._r_bar @ u_bar
        dx0 = x0 - x_s
        c = float(e0 @ self._w @ e0 + u_bar @ self._r_bar @ u_bar + dx0 @ self.q @ dx0)
        return self._hessian, g, c

    def _build_quadratic_form(self) -> None:
        m = np.hstack([self.g_own, self.g_nb])
        n_own = self.g_own.shape[1]
        self._w = np.kron(np.eye(self.horizon), self.q)
        self._w[-self.nx:, -self.nx:] = self.p
        self._r_bar = np.kron(np.eye(self.horizon), self.r)
        self._mt_w = m.T @ self._w
        h = self._mt_w @ m
        h[:n_own, :n_own] += self._r_bar
        # Exactly symmetric, from the upper triangle: the triangle is what neighbours receive.
        self._hessian = np.triu(h) + np.triu(h, 1).T

    def value(self, x0: FloatArray, d: FloatArray, u_own: FloatArray, u_nb: FloatArray,
              x_s: FloatArray, u_s: FloatArray) -> float:
        x = self._states(x0, d, u_own, u_nb)
        dx = np.vstack([x0, x.reshape(self.horizon, self.nx)]) - x_s
        du = u_own - u_s
        stage = np.einsum("ki,ij,kj->", dx[:-1], self.q, dx[:-1]) + np.einsum("ki,ij,kj->", du, self.r, du)
        return float(stage + dx[-1] @ self.p @ dx[-1])


class DistributedAgent:
    """Estimator, targets and channel access shared by the agents of the distributed schemes."""

    def __init__(self, design: PlantDesign, view: LocalView, tuning: MpcTuning, channel: Channel,
                 offset_free: bool = True, coupled_terminal: bool = False) -> None:
        """`coupled_terminal`: use the centralized terminal weight's blocks and cross term (the
        iterative schemes, which can then reach the centralized optimum)."""
        self.view = view
        self.channel = channel
        self.tuning = tuning
        m = view.local.model
        both_inputs = LinearModel(m.a, np.hstack([m.b, view.b_neighbour]), m.c, m.ts_s)
        self.estimator = OffsetFreeEstimator(both_inputs, tuning.state_noise, tuning.disturbance_noise,
                                             tuning.measurement_noise, disturbance=offset_free)
        self._global = design
        self._y_op = view.local.y_op
        self.cost = LocalCost(view, tuning, tuning.terminal_weight(design) if coupled_terminal else None)
        self.plan: FloatArray | None = None
        self.nb_plan: FloatArray | None = None

    def estimate(self, y_local: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.estimator.correct(y_local - self._y_op)

    def measure(self, y_local: FloatArray) -> None:
        """x̂_i, d̂_i from the local measurement; d̂_i goes to the neighbour."""
        self.x_hat, self.d_hat = self.estimate(y_local)
        self.channel.send(self.view.name, self.view.neighbour, "disturbance", self.d_hat)

    def set_targets(self, setpoint: FloatArray) -> None:
        """x_s,i, u_s,i and the neighbour's u_s,j for this sample."""
        self.x_s, u_s = self.targets(self.d_hat, setpoint)
        self.u_s, self.u_s_nb = u_s[self.view.inputs], u_s[self.view.neighbour_inputs]

    def targets(self, d_own: FloatArray, setpoint: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(x_s,i, u_s,i) and the neighbour's u_s,j from the plant's steady-state map, with the
        disturbance estimates of both agents (the neighbour's arrives on the channel)."""
        (msg,) = self.channel.receive(self.view.name, "disturbance")
        g = self._global
        d = np.zeros(g.model.nx)
        d[self.view.states] = d_own
        d[self.view.neighbour_states] = msg.payload
        r = setpoint - g.tracked @ g.x_op
        x_s, u_s, _ = steady_state_target(g.model.a, g.model.b, g.tracked, r, c=d)
        return x_s[self.view.states], u_s

    def applied(self, u_own: FloatArray, u_nb: FloatArray) -> FloatArray:
        """Tells the estimator both applied inputs; returns the own absolute input."""
        self.estimator.predict(np.concatenate([u_own, u_nb]))
        return self.view.local.u_op + u_own

    def problems(self) -> list[MpcProblem]:
        """The agent's QPs; every scheme's agent lists its own."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget estimates and plans (the schemes keep theirs in `plan` and `nb_plan`)."""
        self.estimator.restart()
        self.plan = None
        self.nb_plan = None
        for p in self.problems():
            p.reset()


class DistributedController(Controller):
    """Two agents over an input-coupled partition; iterative schemes count their iterations.

    `threads=True` runs each agent's part of a phase in its own thread (the agents still share
    nothing but the channel; the QP solves run without the GIL, so they overlap)."""

    agents: list[DistributedAgent]
    blocks_moves: ClassVar[bool] = False
    """Whether the scheme accepts a control horizon shorter than N."""

    def __init__(self, design: PlantDesign, tuning: MpcTuning, threads: bool = False) -> None:
        if not self.blocks_moves and tuning.control_horizon not in (None, tuning.horizon):
            raise ValueError(f"control_horizon: {self.name} needs all N moves free "
                             f"(None or {tuning.horizon}), got {tuning.control_horizon}")
        self.names = input_coupled_pair(design, self.name)
        super().__init__(design, tuning, agents=self.names)
        self.iterations: list[int] = []
        self._pool = ThreadPoolExecutor(max_workers=1) if threads else None

    def close(self) -> None:
        """Stops the worker thread of a threaded controller (a no-op otherwise)."""
        pool = getattr(self, "_pool", None)  # absent if __init__ refused the configuration
        if pool is not None:
            pool.shutdown(wait=False)
            self._pool = None

    def __del__(self) -> None:
        self.close()

    def phase(self, work: Callable[[int, Any], T]) -> list[T]:
        """One communication round: every agent's part (the first in the calling thread, the
        other in the pool when threaded), then a barrier."""
        if self._pool is None:
            return [work(rank, a) for rank, a in enumerate(self.agents)]
        other = self._pool.submit(work, 1, self.agents[1])
        return [work(0, self.agents[0]), other.result()]

    def views(self, design: PlantDesign) -> list[LocalView]:
        first, second = self.names
        return [LocalView.of(design, first, second), LocalView.of(design, second, first)]

    @staticmethod
    def iteration_limits(max_iterations: int, tolerance: float) -> tuple[int, float]:
        return positive_int("max_iterations", max_iterations), positive_float("tolerance", tolerance)

    def problems(self) -> Sequence[MpcProblem]:
        return [p for a in self.agents for p in a.problems()]

    def reset(self) -> None:
        for a in self.agents:
            a.reset()
        self.iterations = []

    def assemble(self, inputs: Sequence[FloatArray]) -> FloatArray:
        """The plant input from each agent's own (absolute) input."""
        u = np.empty(self.design.model.nu)
        for a, u_i in zip(self.agents, inputs):
            u[a.view.inputs] = u_i
        return u

    def events(self) -> dict[str, int]:
        return {"iterations_total": int(sum(self.iterations))} if self.iterative else {}
