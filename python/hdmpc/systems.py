"""The models' dynamics: linear ones (discretisation, LQR, Lyapunov, steady-state targets) and
nonlinear ones (`NonlinearModel`, a user's f(x, u), linearised where a linear scheme needs it).
Public through `hdmpc.models`.

Matrices are numpy arrays; the numerics run in the Rust core.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray

from . import _core, integrate
from ._validate import FloatArray, IntArray, as_matrix, as_vector, positive_float, positive_int


def expm(a: object) -> FloatArray:
    """Matrix exponential e^A (Padé 13 with scaling and squaring)."""
    return _core.expm(as_matrix("a", a))


def discretize_zoh(a: object, b: object, ts: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretisation of ẋ = A x + B u with sampling time `ts` (s)."""
    a_ = as_matrix("a", a)
    b_ = as_matrix("b", b, rows=a_.shape[0])
    return _core.discretize_zoh(a_, b_, positive_float("ts", ts))


def dare(a: object, b: object, q: object, r: object) -> FloatArray:
    """Stabilising solution X of the discrete algebraic Riccati equation.

    Raises ValueError if (a, b) is not stabilisable or (q, a) not detectable.
    """
    a_ = as_matrix("a", a)
    b_ = as_matrix("b", b, rows=a_.shape[0])
    return _core.dare(a_, b_, as_matrix("q", q), as_matrix("r", r))


def spectral_radius(a: object) -> float:
    """max |λ_i(A)| of a square matrix."""
    a_ = as_matrix("a", a)
    if a_.shape[0] != a_.shape[1]:
        raise ValueError(f"a: expected a square matrix, got shape {a_.shape}")
    return float(_core.spectral_radius(a_))


def dlqr(a: object, b: object, q: object, r: object) -> tuple[FloatArray, FloatArray]:
    """Infinite-horizon discrete LQR: (K, X) with u = −K x."""
    a_ = as_matrix("a", a)
    b_ = as_matrix("b", b, rows=a_.shape[0])
    return _core.dlqr(a_, b_, as_matrix("q", q), as_matrix("r", r))


def dlyap(f: object, q: object) -> FloatArray:
    """P with Fᵀ P F − P = −Q (F Schur), through the Kronecker form: for the small matrices of
    one agent (cost O(n⁶))."""
    f_ = as_matrix("f", f)
    n = f_.shape[0]
    q_ = as_matrix("q", q, n, n)
    vec = np.linalg.solve(np.eye(n * n) - np.kron(f_.T, f_.T), q_.reshape(-1))
    p = vec.reshape(n, n)
    return 0.5 * (p + p.T)


def steady_state_target(
    a: object, b: object, h: object, r: object, c: Optional[object] = None
) -> tuple[FloatArray, FloatArray, float]:
    """Steady state of x⁺ = A x + B u + c with H x_s = r: returns (x_s, u_s, residual norm).

    Least squares / minimum norm when the system [I − A, −B; H, 0] is not square.
    """
    a_ = as_matrix("a", a)
    nx = a_.shape[0]
    c_ = np.zeros(nx) if c is None else as_vector("c", c, nx)
    return _core.steady_state_target(
        a_, as_matrix("b", b, rows=nx), as_matrix("h", h, cols=nx), c_, as_vector("r", r)
    )


@dataclass(frozen=True)
class LinearModel:
    """x⁺ = A x + B u, y = C x (discrete, sampling time `ts_s` in s) or ẋ = A x + B u (ts_s = 0)."""

    a: FloatArray
    b: FloatArray
    c: FloatArray
    ts_s: float = 0.0

    def __post_init__(self) -> None:
        a = as_matrix("a", self.a)
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"a: expected a square matrix, got shape {a.shape}")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", as_matrix("b", self.b, rows=a.shape[0]))
        object.__setattr__(self, "c", as_matrix("c", self.c, cols=a.shape[0]))
        object.__setattr__(self, "ts_s", positive_float("ts_s", self.ts_s, allow_zero=True))

    @property
    def nx(self) -> int:
        return int(self.a.shape[0])

    @property
    def nu(self) -> int:
        return int(self.b.shape[1])

    @property
    def ny(self) -> int:
        return int(self.c.shape[0])

    @classmethod
    def from_statespace(cls, sys: object, ts_s: Optional[float] = None) -> LinearModel:
        """The model of any object with attributes A, B, C, D and dt (a python-control
        `StateSpace`, say; python-control is not imported). A discrete `sys` (dt > 0) is taken
        as it is; `ts_s`, if given, must equal dt. A continuous one (dt = 0 or None) is
        discretised with a zero-order hold at `ts_s` (s), and refused without it: the
        controllers need a discrete model. dt = True (discrete, sampling time unspecified) takes
        `ts_s`. D must be zero: the controllers' outputs have no direct feedthrough (y = C x)."""
        missing = [k for k in ("A", "B", "C", "D", "dt") if not hasattr(sys, k)]
        if missing:
            raise TypeError(f"sys: expected an object with attributes A, B, C, D and dt (e.g. a "
                            f"python-control StateSpace), {type(sys).__name__} lacks {', '.join(missing)}")
        a = as_matrix("sys.A", sys.A)
        b = as_matrix("sys.B", sys.B, rows=a.shape[0])
        c = as_matrix("sys.C", sys.C, cols=a.shape[0])
        d = as_matrix("sys.D", sys.D, c.shape[0], b.shape[1])
        if d.any():
            raise ValueError("sys.D: expected zeros (the controllers' models have no direct "
                             "feedthrough, y = C x); move the feedthrough into the states")
        dt = sys.dt
        ts = None if ts_s is None else positive_float("ts_s", ts_s)
        if dt is None or (not isinstance(dt, bool) and dt == 0):
            if ts is None:
                raise ValueError("sys.dt: a continuous-time system (dt = 0 or None) needs ts_s, the "
                                 "sampling time in s of its zero-order-hold discretisation")
            return cls(a, b, c).discretize(ts)
        if dt is True:
            if ts is None:
                raise ValueError("sys.dt: True (discrete, sampling time unspecified) needs ts_s in s")
            return cls(a, b, c, ts)
        dt_s = positive_float("sys.dt", dt)
        if ts is not None and not np.isclose(ts, dt_s, rtol=1e-12, atol=0.0):
            raise ValueError(f"ts_s: expected the discrete system's own dt = {dt_s} s, got {ts} s")
        return cls(a, b, c, dt_s)

    def discretize(self, ts_s: float) -> LinearModel:
        """Zero-order-hold discretisation of a continuous model."""
        if self.ts_s != 0.0:
            raise ValueError(f"ts_s: model is already discrete (ts_s = {self.ts_s} s)")
        ad, bd = discretize_zoh(self.a, self.b, ts_s)
        return LinearModel(ad, bd, self.c, ts_s)


LocalShooting = Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray, FloatArray]]
"""An agent's rows of a model's one-sample map over K nodes (`NonlinearModel.local_shooting`)."""

EQUILIBRIUM_TOL = 1e-8
"""Largest |f(x_op, u_op)| (state units per s; per sample for a discrete f) of an operating point
accepted as an equilibrium by `NonlinearModel.check_equilibrium`."""


@dataclass(frozen=True, eq=False)
class NonlinearModel:
    """ẋ = f(x, u) (`continuous`, the default) or x⁺ = f(x, u), y = C x, sampled every `ts_s` s.

    `f(x, u)` takes and returns numpy vectors in absolute units (x of length `nx`, u of `nu`).
    `c` is the linear output map (default: every state measured, C = I). `jacobian(x, u)`, when
    given, returns (∂f/∂x, ∂f/∂u); otherwise hdmpc takes central differences of f with a relative
    step ε^(1/3) ≈ 6e-6 (`integrate.FD_STEP`), accurate to about 1e-10 relative to f's scale for
    smooth f. A continuous model is integrated over one sample by `substeps` classical RK4 steps
    (our default 10: the user knows the plant's time constants, hdmpc does not), and its
    sensitivities are those of that integrator. A wrong shape, a NaN or inf, or an exception in
    `f` or `jacobian` is a ValueError naming the function."""

    f: Callable[[FloatArray, FloatArray], Any]
    nx: int
    nu: int
    ts_s: float
    c: Optional[object] = None
    jacobian: Optional[Callable[[FloatArray, FloatArray], Any]] = None
    continuous: bool = True
    substeps: int = 10

    def __post_init__(self) -> None:
        if not callable(self.f):
            raise TypeError(f"f: expected a callable f(x, u), got {type(self.f).__name__}")
        integrate.optional_callable("jacobian", self.jacobian)
        object.__setattr__(self, "nx", positive_int("nx", self.nx))
        object.__setattr__(self, "nu", positive_int("nu", self.nu))
        object.__setattr__(self, "ts_s", positive_float("ts_s", self.ts_s))
        object.__setattr__(self, "substeps", positive_int("substeps", self.substeps))
        c = np.eye(self.nx) if self.c is None else as_matrix("c", self.c, cols=self.nx)
        object.__setattr__(self, "c", c)

    @property
    def output_map(self) -> FloatArray:
        """C (n_y × n_x)."""
        return np.asarray(self.c)

    @property
    def ny(self) -> int:
        return int(self.output_map.shape[0])

    def derivative(self, x: object, u: object) -> FloatArray:
        """f(x, u), checked: ẋ for a continuous model, x⁺ for a discrete one."""
        return integrate.checked_vector("f", self.f, *self._point(x, u), self.nx)

    def jacobians(self, x: object, u: object) -> tuple[FloatArray, FloatArray]:
        """(∂f/∂x, ∂f/∂u) at (x, u): the user's `jacobian`, or central differences of f."""
        return self._jacobians(*self._point(x, u))

    def step(self, x: object, u: object) -> FloatArray:
        """The state one sample (ts_s s) later, u held."""
        xv, uv = self._point(x, u)
        if not self.continuous:
            return self._f(xv, uv)
        return integrate.rk4(self._f, xv, uv, self.ts_s, self.substeps)

    def step_sensitivities(self, x: object, u: object) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(x⁺, ∂x⁺/∂x, ∂x⁺/∂u) of `step`: the discrete model linearised along a trajectory."""
        xv, uv = self._point(x, u)
        if not self.continuous:
            return (self._f(xv, uv), *self._jacobians(xv, uv))
        return integrate.rk4_sensitivities(self._f, self._jacobians, xv, uv, self.ts_s, self.substeps)

    def shoot(self, x: object, u: object) -> tuple[FloatArray, FloatArray, FloatArray]:
        """`step_sensitivities` from each of K nodes (x: K × n_x, u: K × n_u): the next states
        (K × n_x) and the sensitivities (K × n_x × n_x, K × n_x × n_u) of a shooting method's
        intervals. Native models (`plants.TankRing.nonlinear_model`) take all nodes in one call."""
        xs = as_matrix("x", x, cols=self.nx)
        us = as_matrix("u", u, rows=xs.shape[0], cols=self.nu)
        parts = [self.step_sensitivities(xk, uk) for xk, uk in zip(xs, us)]
        return (np.array([p[0] for p in parts]), np.array([p[1] for p in parts]),
                np.array([p[2] for p in parts]))

    def local_shooting(self, rows: IntArray, x_cols: IntArray, u_cols: IntArray, x_base: FloatArray,
                       u_base: FloatArray) -> LocalShooting:
        """`shoot`'s rows `rows` as a function of the state columns `x_cols` and the input
        columns `u_cols` alone, the others held at (x_base, u_base): a function of K nodes
        (x_local K × |x_cols|, u_local K × |u_cols|) returning (K × |rows|,
        K × |rows| × |x_cols|, K × |rows| × |u_cols|), the next states and the sensitivities to
        those columns. It is F_i of an agent whose rows depend on no other column (a partition
        whose graph covers F's coupling). This one shoots the whole model, O(n_x) per node
        whatever the rows; native models (`plants.TankRingModel`) integrate only what the rows
        need."""
        def shoot(x_local: FloatArray, u_local: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            k = x_local.shape[0]
            x, u = np.tile(x_base, (k, 1)), np.tile(u_base, (k, 1))
            x[:, x_cols], u[:, u_cols] = x_local, u_local
            nxt, ax, au = self.shoot(x, u)
            return nxt[:, rows], ax[:, rows][:, :, x_cols], au[:, rows][:, :, u_cols]

        return shoot

    def sensitivity_pattern(self) -> Optional[tuple[NDArray[np.bool_], NDArray[np.bool_]]]:
        """Where ∂x⁺/∂x (n_x × n_x) and ∂x⁺/∂u (n_x × n_u) can be nonzero anywhere, or None
        (unknown: dense). A user's f gives no structure to trust; native models know theirs."""
        return None

    def residual(self, x: object, u: object) -> FloatArray:
        """How far (x, u) is from an equilibrium: f(x, u) (continuous) or f(x, u) − x (discrete)."""
        xv, uv = self._point(x, u)
        return self._f(xv, uv) - (0.0 if self.continuous else xv)

    def check_equilibrium(self, x_op: object, u_op: object, tol: float = EQUILIBRIUM_TOL) -> None:
        """ValueError naming the residual unless (x_op, u_op) is an equilibrium to `tol`."""
        res = self.residual(x_op, u_op)
        worst = int(np.argmax(np.abs(res)))
        if abs(res[worst]) > tol:
            what = "f(x_op, u_op)" if self.continuous else "f(x_op, u_op) − x_op"
            raise ValueError(f"x_op, u_op: not an equilibrium of the model: {what} = {res.tolist()} "
                             f"(state {worst}: {res[worst]:.3g}, tolerance {tol:g})")

    def linearize(self, x_op: object, u_op: object) -> LinearModel:
        """The discrete model in deviations from (x_op, u_op): the ZOH of the Jacobians for a
        continuous f (exact for the linearisation), the Jacobians of a discrete one."""
        fx, fu = self.jacobians(x_op, u_op)
        if self.continuous:
            fx, fu = discretize_zoh(fx, fu, self.ts_s)
        return LinearModel(fx, fu, self.output_map, self.ts_s)

    def _f(self, x: FloatArray, u: FloatArray) -> FloatArray:
        return integrate.checked_vector("f", self.f, x, u, self.nx)

    def _jacobians(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self.jacobian is not None:
            return integrate.checked_jacobians(self.jacobian, x, u, self.nx)
        return integrate.central_differences(self._f, x, u, self.nx)

    def _point(self, x: object, u: object) -> tuple[FloatArray, FloatArray]:
        return as_vector("x", x, self.nx), as_vector("u", u, self.nu)
