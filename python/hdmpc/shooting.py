"""The real-time iteration's QP over N shooting intervals (Diehl, Bock & Schlöder, SIAM J.
Control Optim. 43(5), 2005), the local problem of `centralized-nmpc` and of each `admm-nmpc`
agent:

    minimise   Σ_k ‖ν_k − ν_s‖²_R + Σ_{k<N} ‖ξ_k − ξ_s‖²_Q + ‖ξ_N − ξ_s‖²_P + lᵀ(ν, ξ) + ρ₁ε + ρ₂ε²
    subject to ξ_{k+1} = A_k ξ_k + B_k ν_k + c_k (ξ_0 given),  ν_min ≤ ν_k ≤ ν_max,
               ξ_min − ε ≤ ξ_k ≤ ξ_max + ε (k = 1..N),  ε ≥ 0

in the deviations of the caller's model (units of its states and inputs). The soft state
bounds share one slack ε (m for the tanks), as the linear MPCs' do: ρ₁ = `soft_penalty` makes
the penalty exact (ε = 0 whenever a plan inside the bounds exists and ρ₁ exceeds the sum of
the state rows' multipliers), ρ₂ = 100 (`MpcProblem`'s `soft_quadratic`) keeps the Hessian
positive definite.

Two forms of one problem, chosen as the linear MPCs choose theirs (`MpcTuning.form_for`):

- "condensed": the states eliminated (ξ = Γν + o, the shooting gaps c_k in o), the dense dual
  active-set method of the Rust core, the condensed QP built and factorised once per
  linearisation and warm-started from the last active set (an `admm-nmpc` agent's iterations
  within a sample change l alone);
- "sparse": states kept as variables, one Clarabel program whose pattern is built once, for
  horizons × inputs beyond the dense method's range.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from . import _core
from ._validate import FloatArray
from .mpc import ConicProgram, Form, SolveCounters, SparseMatrix

SOFT_QUADRATIC = 1e2
"""ρ₂ of the slack, as `MpcProblem`'s `soft_quadratic`."""

Bounds = tuple[FloatArray, FloatArray]
Plan = tuple[FloatArray, FloatArray]
Pattern = tuple[NDArray[np.bool_], NDArray[np.bool_]]
"""Where ∂x⁺/∂x (n_x × n_x) and ∂x⁺/∂u (n_x × n_u) may be nonzero
(`NonlinearModel.sensitivity_pattern`)."""


class ShootingQp(ABC):
    """The module's QP in either form (`shooting_qp`). `solve` takes a linearisation and the
    references; the same linearisation objects as the last solve's (`a`, `b`, `c` the same
    arrays, ξ_0 equal) keep the factorised problem and change its linear term only."""

    solver_name: str

    def __init__(self, nx: int, nu: int, horizon: int) -> None:
        self.nx, self.nu, self.horizon = nx, nu, horizon
        self.counters = SolveCounters()
        self._last: Optional[tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = None

    def solve(self, xi0: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray, xi_s: FloatArray,
              nu_s: FloatArray, extra: Optional[FloatArray] = None) -> Optional[Plan]:
        """(ν_0..ν_{N−1}, ξ_1..ξ_N) of the QP with sensitivities a (N, n_x, n_x), b (N, n_x, n_u)
        and offsets c (N, n_x) for the initial state ξ_0 = xi0; None if it failed (counted).
        `extra`: l, the linear term on (ν_0..ν_{N−1}, ξ_1..ξ_N) (a distributed scheme's
        multipliers and penalties, `admm_nmpc`)."""
        last = self._last
        if not (last is not None and a is last[0] and b is last[1] and c is last[2]
                and np.array_equal(xi0, last[3])):
            self._check_dynamics(xi0, a, b, c)
            self._set_dynamics(xi0, a, b, c)
            self._last = (a, b, c, xi0.copy())
        inputs, states, solved, iterations, seconds, slack = self._solve(xi_s, nu_s, extra)
        self.counters.record(iterations, seconds, not solved, solved and slack > 1e-6)
        return (inputs, states) if solved else None

    def _check_dynamics(self, xi0: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> None:
        n, nx, nu = self.horizon, self.nx, self.nu
        for name, value, shape in (("xi0", xi0, (nx,)), ("a", a, (n, nx, nx)), ("b", b, (n, nx, nu)),
                                   ("c", c, (n, nx))):
            if np.shape(value) != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {np.shape(value)}")

    @abstractmethod
    def _set_dynamics(self, xi0: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> None:
        """A new linearisation, its shapes checked."""

    @abstractmethod
    def _solve(self, xi_s: FloatArray, nu_s: FloatArray, extra: Optional[FloatArray]
               ) -> tuple[FloatArray, FloatArray, bool, int, float, float]:
        """(inputs (N, n_u), states (N, n_x), solved, iterations, solve time s, slack ε)."""


class CondensedShootingQp(ShootingQp):
    """The condensed form on the Rust core's dense active-set method."""

    solver_name = "active-set"

    def __init__(self, nx: int, nu: int, horizon: int, q: FloatArray, r: FloatArray, p: FloatArray,
                 x_bounds: Bounds, u_bounds: Bounds, soft_penalty: float) -> None:
        super().__init__(nx, nu, horizon)
        self._core = _core.ShootingQp(horizon, q, r, p, x_bounds[0], x_bounds[1], u_bounds[0], u_bounds[1],
                                      soft_linear=soft_penalty, soft_quadratic=SOFT_QUADRATIC)
        self.n_variables, self.n_constraints = self._core.n_variables, self._core.n_constraints

    def _set_dynamics(self, xi0: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> None:
        self._core.set_dynamics(xi0, a, b, c)

    def _solve(self, xi_s: FloatArray, nu_s: FloatArray, extra: Optional[FloatArray]
               ) -> tuple[FloatArray, FloatArray, bool, int, float, float]:
        inputs, states, status, iterations, seconds, slack = self._core.solve(xi_s, nu_s, extra)
        return inputs, states, status == "solved", iterations, seconds, slack


class SparseShootingQp(ShootingQp):
    """The sparse form on Clarabel: variables (ν_0..ν_{N−1}, ξ_1..ξ_N, ε); rows: the linearised
    dynamics (equalities), the input limits, the soft state limits, ε ≥ 0. The sensitivity
    blocks hold the entries of `pattern` only (default: all)."""

    solver_name = "clarabel"

    def __init__(self, nx: int, nu: int, horizon: int, q: FloatArray, r: FloatArray, p: FloatArray,
                 x_bounds: Bounds, u_bounds: Bounds, soft_penalty: float,
                 pattern: Optional[Pattern] = None) -> None:
        super().__init__(nx, nu, horizon)
        pa, pb = pattern if pattern is not None else (np.ones((nx, nx), bool), np.ones((nx, nu), bool))
        self._pattern_a, self._pattern_b = np.nonzero(pa), np.nonzero(pb)
        n = horizon
        soft = bool(np.isfinite(x_bounds[0]).any() or np.isfinite(x_bounds[1]).any())
        self.n_u, self.n_x, self.n_s = n * nu, n * nx, int(soft)
        n_var = self.n_u + self.n_x + self.n_s
        self._hessian_blocks = [2.0 * r] * n + [2.0 * q] * (n - 1) + [2.0 * p]
        self._dyn_rows, self._dyn_cols = self._dynamics_pattern()
        rows_b, cols_b, vals_b, rhs_b = self._bound_rows(x_bounds, u_bounds)
        eq = n * nx
        self._a_rows = np.concatenate([self._dyn_rows, eq + rows_b])
        self._a_cols = np.concatenate([self._dyn_cols, cols_b])
        self._bound_values, self._bound_rhs = vals_b, rhs_b
        self._linear_slack = np.full(self.n_s, soft_penalty)
        self._shape = (eq + len(rhs_b), n_var)
        a = SparseMatrix(self._a_rows, self._a_cols,
                         self._values(np.zeros((n, nx, nx)), np.zeros((n, nx, nu))), self._shape)
        self.program = ConicProgram(self._hessian(n_var), np.zeros(n_var), a,
                                    np.concatenate([np.zeros(eq), rhs_b]),
                                    [("zero", eq), ("nonneg", len(rhs_b))])
        self.n_variables, self.n_constraints = n_var, self._shape[0]

    def u(self, k: int) -> slice:
        return slice(k * self.nu, (k + 1) * self.nu)

    def x(self, k: int) -> slice:
        """ξ_k for k = 1..N."""
        at = self.n_u + (k - 1) * self.nx
        return slice(at, at + self.nx)

    def _hessian(self, n_var: int) -> SparseMatrix:
        rows, cols, vals = [], [], []
        at = 0
        for w in [*self._hessian_blocks, np.full((self.n_s, self.n_s), 2.0 * SOFT_QUADRATIC)]:
            r_, c_ = np.nonzero(w)
            rows.append(at + r_)
            cols.append(at + c_)
            vals.append(w[r_, c_])
            at += w.shape[0]
        return SparseMatrix(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (n_var, n_var))

    def _dynamics_pattern(self) -> tuple[FloatArray, FloatArray]:
        """Rows k·n_x.. of ξ_{k+1} − A_k ξ_k − B_k ν_k: the identity, then A_k (k ≥ 1), then B_k,
        each on its pattern."""
        nx, n = self.nx, self.horizon
        rows, cols = [], []
        for k in range(n):
            base = k * nx
            rows.append(base + np.arange(nx))
            cols.append(self.x(k + 1).start + np.arange(nx))
            if k >= 1:
                rows.append(base + self._pattern_a[0])
                cols.append(self.x(k).start + self._pattern_a[1])
            rows.append(base + self._pattern_b[0])
            cols.append(self.u(k).start + self._pattern_b[1])
        return np.concatenate(rows), np.concatenate(cols)

    def _values(self, a: FloatArray, b: FloatArray) -> FloatArray:
        vals = []
        for k in range(self.horizon):
            vals.append(np.ones(self.nx))
            if k >= 1:
                vals.append(-a[k][self._pattern_a])
            vals.append(-b[k][self._pattern_b])
        return np.concatenate([*vals, self._bound_values])

    def _bound_rows(self, x_bounds: Bounds, u_bounds: Bounds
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

        slack = self.n_u + self.n_x
        for k in range(self.horizon):
            for j in range(self.nu):
                col = self.u(k).start + j
                if np.isfinite(u_bounds[1][j]):
                    row([(col, 1.0)], u_bounds[1][j])
                if np.isfinite(u_bounds[0][j]):
                    row([(col, -1.0)], -u_bounds[0][j])
            for j in range(self.nx):
                col = self.x(k + 1).start + j
                if np.isfinite(x_bounds[1][j]):
                    row([(col, 1.0), (slack, -1.0)], x_bounds[1][j])
                if np.isfinite(x_bounds[0][j]):
                    row([(col, -1.0), (slack, -1.0)], -x_bounds[0][j])
        if self.n_s:
            row([(slack, -1.0)], 0.0)
        return (np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64),
                np.asarray(vals), np.asarray(rhs))

    def _set_dynamics(self, xi0: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> None:
        rhs = c.copy()
        rhs[0] += a[0] @ xi0
        self.program.update(a=SparseMatrix(self._a_rows, self._a_cols, self._values(a, b), self._shape),
                            b=np.concatenate([rhs.ravel(), self._bound_rhs]))

    def _solve(self, xi_s: FloatArray, nu_s: FloatArray, extra: Optional[FloatArray]
               ) -> tuple[FloatArray, FloatArray, bool, int, float, float]:
        n = self.horizon
        references = np.concatenate([-w @ ref for w, ref in
                                     zip(self._hessian_blocks, [nu_s] * n + [xi_s] * n)])
        if extra is not None:
            references = references + extra
        self.program.update(q=np.concatenate([references, self._linear_slack]))
        sol = self.program.solve()
        x = sol.x
        slack = float(x[-1]) if self.n_s else 0.0
        return (x[: self.n_u].reshape(n, self.nu), x[self.n_u: self.n_u + self.n_x].reshape(n, self.nx),
                sol.solved, sol.iterations, sol.solve_time_s, slack)


def shooting_qp(form: Form, nx: int, nu: int, horizon: int, q: FloatArray, r: FloatArray, p: FloatArray,
                x_bounds: Bounds, u_bounds: Bounds, soft_penalty: float,
                pattern: Optional[Pattern] = None) -> ShootingQp:
    """The module's QP in `form` ("condensed" or "sparse"; `MpcTuning.form_for(nu)` resolves
    "auto"). Weights Q, R, P in the cost's units per squared deviation, bounds in deviations
    (±inf where none), `soft_penalty` ρ₁ per unit of ε; `pattern`: the sensitivities' nonzeros
    (the sparse form stores only those)."""
    if form == "condensed":
        return CondensedShootingQp(nx, nu, horizon, q, r, p, x_bounds, u_bounds, soft_penalty)
    return SparseShootingQp(nx, nu, horizon, q, r, p, x_bounds, u_bounds, soft_penalty, pattern)
