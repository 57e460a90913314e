"""Centralized nonlinear MPC by the real-time iteration (RTI; Diehl, Bock & Schlöder, SIAM J.
Control Optim. 43(5), 2005), offset-free.

The plant is the design's `NonlinearModel` F (one sample of ẋ = f(x, u) by RK4, or a discrete
f), in deviations ξ = x − x_op, ν = u − u_op. Per sample:

1. (ξ̂, d̂) ← ξ̂⁻ = F(ξ̂, ν) + B_d d̂ predicted by the nonlinear model, corrected from
   y = C ξ + C_d d with the steady-state Kalman gain of the offset-free model linearised at the
   operating point: an extended estimator with a fixed gain (our choice over an EKF: no
   covariance to carry, and the disturbance integrates the innovations, so the estimate is
   offset-free at any steady state the filter is stable at). (B_d, C_d) is the plant's
   disturbance model, `MpcTuning(disturbance=...)` as for the linear MPCs (`hdmpc.disturbance`;
   the four-tank's is B_d = I, C_d = 0), so agents that measure some states only are served
2. (ξ_s, ν_s) ← ξ_s = F(ξ_s, ν_s) + B_d d̂, H ξ_s = s − T C_d d̂: Newton steps, each the
   admissible target of the model linearised at the last target (`models.NonlinearTarget`)
3. the shooting nodes (ξ̄_k, ν̄_k): last sample's plan shifted (the RTI's initialisation)
4. one QP in (ν_0..ν_{N−1}, ξ_1..ξ_N): ξ_{k+1} = A_k ξ_k + B_k ν_k + c_k, with (A_k, B_k) the
   sensitivities of F at the nodes and c_k = F(ξ̄_k, ν̄_k) + B_d d̂ − A_k ξ̄_k − B_k ν̄_k (multiple
   shooting: the gaps are closed by the QP); the cost Σ ‖ξ_k − ξ_s‖²_Q + ‖ν_k − ν_s‖²_R +
   ‖ξ_N − ξ_s‖²_P is already quadratic, so its Gauss–Newton Hessian is exact. Input limits
   hard, state limits soft (exact penalty, as in the linear MPCs)
5. apply ν_0; with `sqp_iterations` > 1, steps 3–4 repeat from the new plan (full SQP steps)

The QP is one Clarabel program whose pattern is built once; each iteration updates its
dynamics blocks, right-hand side and linear term. A failed QP applies the shifted plan's first
input (counted).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

import numpy as np

from .._validate import FloatArray, positive_int
from ..disturbance import DisturbanceModel
from ..estimators import KalmanFilter
from ..models import NonlinearModel, NonlinearTarget
from ..mpc import ConicProgram, SolveCounters, SparseMatrix
from .base import Accounted, Controller, MpcTuning, PlantDesign


class ShootingQp:
    """The RTI's QP over N shooting intervals: variables (ν_0..ν_{N−1}, ξ_1..ξ_N, slacks of the
    bounded states); rows: the linearised dynamics (equalities), input limits, the state limits
    softened by the slacks, slacks ≥ 0."""

    def __init__(self, nx: int, nu: int, horizon: int, q: FloatArray, r: FloatArray, p: FloatArray,
                 x_bounds: tuple[FloatArray, FloatArray], u_bounds: tuple[FloatArray, FloatArray],
                 soft_penalty: float) -> None:
        n = horizon
        self.nx, self.nu, self.horizon = nx, nu, n
        soft = np.flatnonzero(np.isfinite(x_bounds[0]) | np.isfinite(x_bounds[1]))
        self._soft = soft
        self.n_u, self.n_x, self.n_s = n * nu, n * nx, n * len(soft)
        n_var = self.n_u + self.n_x + self.n_s
        weights = [2.0 * r] * n + [2.0 * q] * (n - 1) + [2.0 * p]
        self._hessian_blocks = weights
        self._dyn_rows, self._dyn_cols = self._dynamics_pattern()
        rows_b, cols_b, vals_b, rhs_b = self._bound_rows(x_bounds, u_bounds)
        eq = n * nx
        a_rows = np.concatenate([self._dyn_rows, eq + rows_b])
        a_cols = np.concatenate([self._dyn_cols, cols_b])
        self._bound_values, self._bound_rhs = vals_b, rhs_b
        self._linear_slack = np.full(self.n_s, soft_penalty)
        self._shape = (eq + len(rhs_b), n_var)
        self._a_rows, self._a_cols = a_rows, a_cols
        a = SparseMatrix(a_rows, a_cols, self._values(np.zeros((n, nx, nx)), np.zeros((n, nx, nu))),
                         self._shape)
        self.program = ConicProgram(self._hessian(n_var), np.zeros(n_var), a,
                                    np.concatenate([np.zeros(eq), rhs_b]),
                                    [("zero", eq), ("nonneg", len(rhs_b))])
        self.counters = SolveCounters()
        self._last_dynamics: Optional[tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = None
        self.n_variables, self.n_constraints = n_var, self._shape[0]
        self.solver_name = "clarabel"

    def u(self, k: int) -> slice:
        return slice(k * self.nu, (k + 1) * self.nu)

    def x(self, k: int) -> slice:
        """ξ_k for k = 1..N."""
        at = self.n_u + (k - 1) * self.nx
        return slice(at, at + self.nx)

    def _hessian(self, n_var: int) -> SparseMatrix:
        rows, cols, vals = [], [], []
        at = 0
        for w in self._hessian_blocks:
            r_, c_ = np.nonzero(np.ones_like(w))
            rows.append(at + r_)
            cols.append(at + c_)
            vals.append(w[r_, c_])
            at += w.shape[0]
        return SparseMatrix(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (n_var, n_var))

    def _dynamics_pattern(self) -> tuple[FloatArray, FloatArray]:
        """Rows k·n_x.. of ξ_{k+1} − A_k ξ_k − B_k ν_k: the identity, then A_k (k ≥ 1), then B_k."""
        nx, nu, n = self.nx, self.nu, self.horizon
        rows, cols = [], []
        grid_x = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
        grid_u = np.meshgrid(np.arange(nx), np.arange(nu), indexing="ij")
        for k in range(n):
            base = k * nx
            rows.append(base + np.arange(nx))
            cols.append(self.x(k + 1).start + np.arange(nx))
            if k >= 1:
                rows.append(base + grid_x[0].ravel())
                cols.append(self.x(k).start + grid_x[1].ravel())
            rows.append(base + grid_u[0].ravel())
            cols.append(self.u(k).start + grid_u[1].ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def _values(self, a: FloatArray, b: FloatArray) -> FloatArray:
        vals = []
        for k in range(self.horizon):
            vals.append(np.ones(self.nx))
            if k >= 1:
                vals.append(-a[k].ravel())
            vals.append(-b[k].ravel())
        return np.concatenate([*vals, self._bound_values])

    def _bound_rows(self, x_bounds: tuple[FloatArray, FloatArray], u_bounds: tuple[FloatArray, FloatArray]
                    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        rhs: list[float] = []

        def row(entries: Sequence[tuple[int, float]], bound: float) -> None:
            for col, val in entries:
                rows.append(len(rhs))
                cols.append(col)
                vals.append(val)
            rhs.append(bound)

        slack_at = self.n_u + self.n_x
        for k in range(self.horizon):
            for j in range(self.nu):
                col = self.u(k).start + j
                if np.isfinite(u_bounds[1][j]):
                    row([(col, 1.0)], u_bounds[1][j])
                if np.isfinite(u_bounds[0][j]):
                    row([(col, -1.0)], -u_bounds[0][j])
            for s, j in enumerate(self._soft):
                col, slack = self.x(k + 1).start + j, slack_at + k * len(self._soft) + s
                if np.isfinite(x_bounds[1][j]):
                    row([(col, 1.0), (slack, -1.0)], x_bounds[1][j])
                if np.isfinite(x_bounds[0][j]):
                    row([(col, -1.0), (slack, -1.0)], -x_bounds[0][j])
                row([(slack, -1.0)], 0.0)
        return (np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64),
                np.asarray(vals), np.asarray(rhs))

    def solve(self, xi0: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray, xi_s: FloatArray,
              nu_s: FloatArray, extra: Optional[FloatArray] = None
              ) -> Optional[tuple[FloatArray, FloatArray]]:
        """(ν_0..ν_{N−1}, ξ_1..ξ_N) of the QP with sensitivities a (N, n_x, n_x), b (N, n_x, n_u)
        and offsets c (N, n_x) for the initial state ξ_0 = xi0; None if it failed (counted).
        `extra`: a linear term added to the cost on (ν_0..ν_{N−1}, ξ_1..ξ_N) (a distributed
        scheme's multipliers and penalties, `admm_nmpc`)."""
        n, nx = self.horizon, self.nx
        rhs = c.copy()
        rhs[0] += a[0] @ xi0
        references = np.concatenate([-w @ ref for w, ref in
                                     zip(self._hessian_blocks, [nu_s] * n + [xi_s] * n)])
        if extra is not None:
            references = references + extra
        linear = np.concatenate([references, self._linear_slack])
        # The same dynamics as the last solve (a distributed agent's iterations within a sample)
        # keep the program's rows: only the linear term changes.
        last = self._last_dynamics
        same = last is not None and a is last[0] and b is last[1] and c is last[2] and \
            np.array_equal(xi0, last[3])
        if same:
            self.program.update(q=linear)
        else:
            self.program.update(q=linear,
                                a=SparseMatrix(self._a_rows, self._a_cols, self._values(a, b), self._shape),
                                b=np.concatenate([rhs.ravel(), self._bound_rhs]))
            self._last_dynamics = (a, b, c, xi0.copy())
        sol = self.program.solve()
        leans_on_slack = sol.solved and self.n_s > 0 and sol.x[self.n_u + self.n_x:].max() > 1e-6
        self.counters.record(sol.iterations, sol.solve_time_s, not sol.solved, leans_on_slack)
        if not sol.solved:
            return None
        return sol.x[: self.n_u].reshape(n, self.nu), sol.x[self.n_u: self.n_u + self.n_x].reshape(n, nx)


class CentralizedNmpc(Controller):
    """The RTI of the module docstring on the design's nonlinear model."""

    name = "centralized-nmpc"
    needs_nonlinear_model = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, sqp_iterations: int = 1) -> None:
        super().__init__(design, tuning, agents=("central",))
        self.model = self._nonlinear(design)
        self.sqp_iterations = positive_int("sqp_iterations", sqp_iterations)
        m = design.model
        q, r = tuning.weights(design)
        x_bounds, u_bounds = design.deviation_bounds()
        self.qp = ShootingQp(m.nx, m.nu, tuning.horizon, q, r, tuning.terminal_weight(design),
                             x_bounds, u_bounds, tuning.soft_penalty)
        self._u_bounds = u_bounds
        self.disturbance = tuning.disturbance_model(design)
        self._gain = self._estimator_gain(design, tuning, self.disturbance)
        self.target = NonlinearTarget(self.model, design.x_op, design.u_op, design.tracked, x_bounds,
                                      u_bounds)
        self.targets_outside_bounds = 0
        self.reset()

    @staticmethod
    def _nonlinear(design: PlantDesign) -> NonlinearModel:
        if design.joint:
            raise ValueError("joint: centralized-nmpc cannot hold joint constraints (its shooting QP has "
                             "no rows for them yet); centralized-regulation and centralized-tracking "
                             "hold them")
        if design.nonlinear is None:
            raise ValueError("design: centralized-nmpc needs a design built from a NonlinearModel "
                             "(PlantDesign(model=NonlinearModel(...), ...))")
        return design.nonlinear

    @staticmethod
    def _estimator_gain(design: PlantDesign, tuning: MpcTuning, dist: DisturbanceModel) -> FloatArray:
        """The filter gain of the offset-free model ξ⁺ = A ξ + B ν + B_d d, d⁺ = d,
        y = C ξ + C_d d at the operating point (variances of `tuning`); `dist` has passed the
        detectability checks of `hdmpc.disturbance`."""
        m = design.model
        nx, nd = m.nx, dist.nd
        a_aug = np.block([[m.a, dist.b_d], [np.zeros((nd, nx)), np.eye(nd)]])
        c_aug = np.hstack([m.c, dist.c_d])
        w = np.diag(np.concatenate([np.full(nx, tuning.state_noise), np.full(nd, tuning.disturbance_noise)]))
        v = tuning.measurement_noise * np.eye(m.ny)
        return KalmanFilter(a_aug, np.zeros((nx + nd, 1)), c_aug, w, v).gain

    # -- the algorithm box ----------------------------------------------------------------------

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        xi_hat, d_hat = self._correct(y - self.design.y_op)
        r = setpoint - self.design.tracked @ self.design.x_op - self.disturbance.tracked_term(d_hat)
        xi_s, nu_s, outside = self.target.target(r, self.disturbance.state_term(d_hat))
        self.targets_outside_bounds += outside
        plan_u, plan_x = self._initial_nodes(xi_hat, nu_s)
        for _ in range(self.sqp_iterations):
            solved = self._sqp_step(xi_hat, d_hat, plan_u, plan_x, xi_s, nu_s)
            if solved is None:
                break
            plan_u, plan_x = solved
        self._plan = (plan_u, plan_x)
        nu0 = np.clip(plan_u[0], *self._u_bounds)
        self._predict(xi_hat, d_hat, nu0)
        return self.design.u_op + nu0

    def _correct(self, dy: FloatArray) -> tuple[FloatArray, FloatArray]:
        nx = self.design.model.nx
        if self._prior is None:
            xi = np.linalg.lstsq(self.design.model.c, dy, rcond=None)[0]
            self._prior = np.concatenate([xi, np.zeros(self.disturbance.nd)])
        xi_prior, d_prior = self._prior[:nx], self._prior[nx:]
        innovation = dy - self.design.model.c @ xi_prior - self.disturbance.c_d @ d_prior
        est = self._prior + self._gain @ innovation
        return est[:nx], est[nx:]

    def _predict(self, xi: FloatArray, d: FloatArray, nu: FloatArray) -> None:
        self._prior = np.concatenate([self._shoot(xi, nu) + self.disturbance.state_term(d), d])

    def _shoot(self, xi: FloatArray, nu: FloatArray) -> FloatArray:
        g = self.design
        return self.model.step(g.x_op + xi, g.u_op + nu) - g.x_op

    def _sensitivities(self, xi: FloatArray, nu: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.target.sensitivities(xi, nu)

    def _initial_nodes(self, xi0: FloatArray, nu_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Last plan shifted (its last input held, its last state shot once more), or the steady
        input held from ξ̂ (the first sample)."""
        n = self.tuning.horizon
        if self._plan is None:
            plan_u = np.tile(np.clip(nu_s, *self._u_bounds), (n, 1))
            plan_x = np.empty((n, xi0.size))
            x = xi0
            for k in range(n):
                x = self._shoot(x, plan_u[k])
                plan_x[k] = x
            return plan_u, plan_x
        u_prev, x_prev = self._plan
        plan_u = np.vstack([u_prev[1:], u_prev[-1:]])
        plan_x = np.vstack([x_prev[1:], self._shoot(x_prev[-1], u_prev[-1])[None, :]])
        return plan_u, plan_x

    def _sqp_step(self, xi0: FloatArray, d: FloatArray, plan_u: FloatArray, plan_x: FloatArray,
                  xi_s: FloatArray, nu_s: FloatArray) -> Optional[tuple[FloatArray, FloatArray]]:
        nodes = np.vstack([xi0[None, :], plan_x[:-1]])
        nxt, a, b = self._sensitivities(nodes, plan_u)
        linear_part = np.einsum("kij,kj->ki", a, nodes) + np.einsum("kij,kj->ki", b, plan_u)
        c = nxt + self.disturbance.state_term(d) - linear_part
        return self.qp.solve(xi0, a, b, c, xi_s, nu_s)

    # -- bookkeeping ----------------------------------------------------------------------------

    def problems(self) -> Sequence[Accounted]:
        return (self.qp,)

    def events(self) -> dict[str, int]:
        return {"targets_outside_bounds": self.targets_outside_bounds}

    def reset(self) -> None:
        self._prior: Optional[FloatArray] = None
        self._plan: Optional[tuple[FloatArray, FloatArray]] = None
        self.target.reset()
