"""Linear MPC problems solved in the Rust core (Clarabel, the dense active-set solver or the
Riccati interior-point method), with
per-problem accounting.

An `MpcProblem` is built once (QP structure, factorisation pattern) and re-solved each sample
with new vectors only. Every solve is counted; a solve without a usable solution falls back to
the shifted previous plan (done in the Rust QP layer), so the controller always has an input,
and the event is counted.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import FrozenInstanceError, dataclass
from typing import Literal, Optional, Union

import numpy as np

from . import _core
from ._validate import FloatArray, IntArray, as_matrix, as_vector, positive_float, positive_int
from .disturbance import DisturbanceModel
from .models import LinearModel, dare
from .plants import FourTank

Form = Literal["sparse", "condensed"]
SolverKind = Literal["auto", "clarabel", "active-set", "riccati"]
TerminalKind = Literal["free", "equality"]


@dataclass
class SolveCounters:
    """What one QP did over a run: solves, solver iterations (interior-point iterations for
    Clarabel, constraint additions and drops for the active-set solver), time inside the solver
    (s), fallbacks and plans that lean on the state-bound slack."""

    solves: int = 0
    iterations: int = 0
    solver_time_s: float = 0.0
    fallbacks: int = 0
    soft_violations: int = 0

    def record(self, iterations: int, solve_time_s: float, fallback: bool,
               soft_violation: bool = False) -> None:
        """Counts one solve (as Python numbers: results.json holds them)."""
        self.solves += 1
        self.iterations += int(iterations)
        self.solver_time_s += float(solve_time_s)
        self.fallbacks += int(fallback)
        self.soft_violations += int(soft_violation)


class _SolutionField:
    """A `Plan` field read from the Rust solution on first access and kept in the plan's dict
    (a non-data descriptor: later reads find the value there), so that a solve builds no array
    its caller does not read."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, plan: Optional[Plan], owner: type) -> object:
        if plan is None:
            return self
        value = getattr(plan._solution, self.name)
        plan.__dict__[self.name] = value
        return value


class Plan:
    """An input plan u_0..u_{N−1} (N, nu) with its predicted states x_1..x_N (N, nx). Read-only
    (assigning a field raises `dataclasses.FrozenInstanceError`). `MpcProblem.solve` returns
    plans whose arrays are made on first access."""

    inputs: FloatArray
    states: FloatArray
    objective: float
    status: str
    slack: float
    x_s: FloatArray
    u_s: FloatArray
    fallback: bool
    """The solver gave no usable plan (`status` says why); this is the previous plan shifted."""
    state_multipliers: FloatArray
    """(N, nx): ∂(optimal cost)/∂x_k through the active state bounds (Σ sign·λ of their rows)."""

    _solution: _core.MpcSolution
    """Where the fields come from, for a plan `MpcProblem.solve` made (set by `_plan_of`)."""

    _FIELDS = ("inputs", "states", "objective", "status", "slack", "x_s", "u_s", "fallback",
               "state_multipliers")

    def __init__(self, inputs: FloatArray, states: FloatArray, objective: float, status: str,
                 slack: float, x_s: Optional[FloatArray] = None, u_s: Optional[FloatArray] = None,
                 fallback: bool = False, state_multipliers: Optional[FloatArray] = None) -> None:
        empty = np.zeros(0)
        self.__dict__.update(
            inputs=inputs, states=states, objective=objective, status=status, slack=slack,
            x_s=empty if x_s is None else x_s, u_s=empty if u_s is None else u_s, fallback=fallback,
            state_multipliers=empty if state_multipliers is None else state_multipliers,
        )

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"cannot delete field {name!r}")

    def __reduce__(self) -> tuple[type[Plan], tuple[object, ...]]:
        # Pickled with its values (to other processes), not the Rust solution.
        return Plan, tuple(getattr(self, name) for name in self._FIELDS)

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in self._FIELDS)
        return f"Plan({fields})"


# The fields' descriptors, set after the class body so that the class declares each field with
# its type (what readers, type checkers and the API pages see).
for _name in Plan._FIELDS:
    setattr(Plan, _name, _SolutionField(_name))
del _name


def _plan_of(solution: _core.MpcSolution, _new: Callable[[type[Plan]], Plan] = object.__new__) -> Plan:
    """The plan of a solution, its fields read when first asked for (the default argument and
    the direct dict entry keep this a few bytecodes: it runs once per solve)."""
    plan = _new(Plan)
    plan.__dict__["_solution"] = solution
    return plan


_FLOAT64 = np.dtype(np.float64)


def _vec(name: str, value: Optional[object]) -> Optional[FloatArray]:
    if value is None:
        return None
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.ndim == 1:
        return value
    return as_vector(name, value)


class MpcProblem:
    """min Σ_{k<N} ‖x_k − x_ref‖²_Q + ‖u_k − u_ref‖²_R + ‖x_N − x_ref‖²_P + u_linᵀU + ρ ε + ρ₂ ε²
    s.t. x_{k+1} = A x_k + B u_k + c_k, u_min ≤ u_k ≤ u_max, x_min − ε ≤ x_k ≤ x_max + ε, ε ≥ 0.

    With `tracking=(H, T)` the reference becomes the artificial steady state (x_s, u_s) of
    Limon et al. (Automatica 44(9), 2008), with (I − A) x_s − B u_s = c_ss and the offset cost
    ‖H x_s − y_target‖²_T. `terminal="equality"` adds x_N = x_ref (or x_s). With tracking,
    `terminal_set=(G, g)` adds the hard rows G (x_N, x_s, u_s) ≤ g (G has 2 n_x + n_u columns):
    the invariant set for tracking of Limon et al.
    (`controllers.centralized_tracking.tracking_invariant_set`); it needs `terminal="free"`.

    Units are those of the model (the four-tank: m and m³/h in deviation from the operating point).
    `p` defaults to the LQR Riccati solution, so the terminal cost is the unconstrained cost-to-go.
    `control_horizon` N_c < N frees only u_0..u_{N_c−1} and holds u_k = u_{N_c−1} for k ≥ N_c
    (move blocking); plans and `u_lin` keep all N steps.

    `solver`: "clarabel" (interior point, any problem), "active-set" (dense dual active set,
    DAQP's method: needs a positive definite Hessian, use with `form="condensed"`), "riccati"
    (structured interior point whose cost grows linearly with N: `form="sparse"`, no tracking, no
    terminal equality), or "auto": form and solver by the measured table of benches/README.md,
    whatever `form` asks (the condensed form with the active set where its Hessian is positive
    definite and it has ≤ 1100 variables (≤ 350 beyond 20 states), else the sparse form with
    Riccati where that applies and n_x ≤ 20, else Clarabel in the form asked for). The sparse form
    is assembled from the non-zeros of A, B, Q, R and P: its memory grows with theirs, not with
    (N·n_x)². `solver_name` and `form` tell what is used. `warm_start`: the active-set solver
    starts from the last active set (shifted by one stage when x0 moved); off, from the
    unconstrained minimiser every time (same solutions: tested).

    `stage=(G_x, G_u, g)` adds the rows G_x x_k + G_u u_k ≤ g (model units) at every predicted
    stage: rows without states at u_0..u_{N−1}, hard (an applied input outside them by a
    solver's tolerance is projected back, and the plan of last resort satisfies them); rows with
    states at x_1..x_N (u_N read as u_{N−1}), softened by the state bounds' slack; with tracking
    also at (x_s, u_s). "riccati" refuses rows with two variables or more ("auto" then takes
    the active set or Clarabel).
    """

    def __init__(
        self,
        model: LinearModel,
        horizon: int,
        q: object,
        r: object,
        x_bounds: tuple[object, object],
        u_bounds: tuple[object, object],
        p: Optional[object] = None,
        terminal: TerminalKind = "free",
        tracking: Optional[tuple[object, object]] = None,
        terminal_set: Optional[tuple[object, object]] = None,
        form: Form = "sparse",
        soft_penalty: float = 1e4,
        soft_quadratic: float = 1e2,
        max_iter: int = 100,
        tolerance: float = 1e-8,
        iterative_refinement: bool = True,
        solver: SolverKind = "clarabel",
        control_horizon: Optional[int] = None,
        warm_start: bool = True,
        stage: Optional[tuple[object, object, object]] = None,
    ) -> None:
        nx, nu = model.nx, model.nu
        q_ = as_matrix("q", q, nx, nx)
        r_ = as_matrix("r", r, nu, nu)
        p_ = dare(model.a, model.b, q_, r_) if p is None else as_matrix("p", p, nx, nx)
        if form not in ("sparse", "condensed"):
            raise ValueError(f"form: expected 'sparse' or 'condensed', got {form!r}")
        if terminal not in ("free", "equality"):
            raise ValueError(f"terminal: expected 'free' or 'equality', got {terminal!r}")
        tracking_h = tracking_w = None
        if tracking is not None:
            tracking_h = as_matrix("tracking[0]", tracking[0], cols=nx)
            nt = tracking_h.shape[0]
            tracking_w = as_matrix("tracking[1]", tracking[1], nt, nt)
        set_a = set_b = None
        if terminal_set is not None:
            if tracking is None:
                raise ValueError("terminal_set: a set on (x_N, x_s, u_s) needs tracking=(H, T)")
            set_a = as_matrix("terminal_set[0]", terminal_set[0], cols=2 * nx + nu)
            set_b = as_vector("terminal_set[1]", terminal_set[1], set_a.shape[0])
            if terminal != "free":
                raise ValueError(f"terminal: expected 'free' with a terminal_set, got {terminal!r}")
        stage_gx = stage_gu = stage_g = None
        if stage is not None:
            stage_g = as_vector("stage[2]", stage[2])
            stage_gx = as_matrix("stage[0]", stage[0], stage_g.size, nx)
            stage_gu = as_matrix("stage[1]", stage[1], stage_g.size, nu)
        self.model = model
        self.horizon = positive_int("horizon", horizon, maximum=1000)
        self.control_horizon = (self.horizon if control_horizon is None else
                                positive_int("control_horizon", control_horizon, maximum=self.horizon))
        self._qp = _core.MpcQp(
            model.a,
            model.b,
            q_,
            r_,
            p_,
            self.horizon,
            as_vector("x_bounds[0]", x_bounds[0], nx, allow_inf=True),
            as_vector("x_bounds[1]", x_bounds[1], nx, allow_inf=True),
            as_vector("u_bounds[0]", u_bounds[0], nu, allow_inf=True),
            as_vector("u_bounds[1]", u_bounds[1], nu, allow_inf=True),
            terminal=terminal,
            tracking_h=tracking_h,
            tracking_weight=tracking_w,
            terminal_set_a=set_a,
            terminal_set_b=set_b,
            soft_penalty=positive_float("soft_penalty", soft_penalty),
            soft_quadratic=positive_float("soft_quadratic", soft_quadratic, allow_zero=True),
            form=form,
            max_iter=positive_int("max_iter", max_iter),
            tolerance=positive_float("tolerance", tolerance),
            iterative_refinement=bool(iterative_refinement),
            solver=solver,
            control_horizon=self.control_horizon,
            warm_start=bool(warm_start),
            stage_gx=stage_gx,
            stage_gu=stage_gu,
            stage_g=stage_g,
        )

    @property
    def counters(self) -> SolveCounters:
        """What every `solve` so far did (counted in the Rust core)."""
        return SolveCounters(*self._qp.counters())

    @property
    def n_variables(self) -> int:
        return self._qp.n_variables

    @property
    def n_constraints(self) -> int:
        return self._qp.n_constraints

    @property
    def form(self) -> str:
        return self._qp.form

    @property
    def solver_name(self) -> str:
        return self._qp.solver

    @property
    def core(self) -> _core.MpcQp:
        """The Rust QP object (to build composite Rust controllers from this problem)."""
        return self._qp

    def moves(self, plan: FloatArray) -> FloatArray:
        """The free moves u_0..u_{N_c−1} of an (N, n_u) plan: what a blocked plan carries."""
        return plan[: self.control_horizon]

    def expand(self, moves: FloatArray) -> FloatArray:
        """The (N, n_u) plan of (N_c, n_u) free moves (the last one held)."""
        tail = np.repeat(moves[-1:], self.horizon - self.control_horizon, axis=0)
        return np.concatenate([moves, tail])

    def reset(self) -> None:
        """Forget the previous plan (used by the fallback)."""
        self._qp.reset()

    def solve(
        self,
        x0: object,
        x_ref: Optional[object] = None,
        u_ref: Optional[object] = None,
        c: Optional[object] = None,
        u_lin: Optional[object] = None,
        y_target: Optional[object] = None,
        c_ss: Optional[object] = None,
    ) -> Plan:
        """Solve for the current state; a failed solve returns the shifted previous plan."""
        # Counted in Rust (`counters`); the plan's arrays are made when read.
        return _plan_of(self._qp.solve(
            _vec("x0", x0),
            None if x_ref is None else _vec("x_ref", x_ref),
            None if u_ref is None else _vec("u_ref", u_ref),
            None if c is None else _vec("c", c),
            None if u_lin is None else _vec("u_lin", u_lin),
            None if y_target is None else _vec("y_target", y_target),
            None if c_ss is None else _vec("c_ss", c_ss),
        ))


@dataclass(frozen=True)
class ConicSolution:
    """One solve of a `ConicProgram`: primal x, dual z, Clarabel's status, interior-point
    iterations and time inside the solver (s)."""

    x: FloatArray
    z: FloatArray
    status: str
    iterations: int
    solve_time_s: float

    @property
    def solved(self) -> bool:
        return self.status in ("solved", "almost_solved")



def _index_array(name: str, value: object) -> IntArray:
    arr = np.asarray(value)
    if arr.ndim != 1 or not (arr.size == 0 or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name}: expected a 1-D array of integers, got {arr.dtype} of shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.int64)


@dataclass(frozen=True)
class SparseMatrix:
    """A sparse matrix as COO triplets: `values[k]` at (`rows[k]`, `cols[k]`) of a `shape`
    matrix; repeated entries add up. The triplets given (explicit zeros included) are the
    matrix's pattern, which is where a `ConicProgram`'s A may later be updated."""

    rows: IntArray
    cols: IntArray
    values: FloatArray
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        if not (isinstance(self.shape, tuple) and len(self.shape) == 2):
            raise ValueError(f"shape: expected (rows, cols), got {self.shape!r}")
        m, n = (positive_int(f"shape[{axis}]", v, minimum=0) for axis, v in enumerate(self.shape))
        values = as_vector("values", self.values)
        rows, cols = _index_array("rows", self.rows), _index_array("cols", self.cols)
        for name, idx, bound in (("rows", rows, m), ("cols", cols, n)):
            if len(idx) != len(values):
                raise ValueError(f"{name}: expected {len(values)} indices (one per value), got {len(idx)}")
            if len(idx) and (idx.min() < 0 or idx.max() >= bound):
                raise ValueError(f"{name}: expected indices in 0..{bound - 1}, got {idx.min()}..{idx.max()}")
        for name, value in (("rows", rows), ("cols", cols), ("values", values), ("shape", (m, n))):
            object.__setattr__(self, name, value)

    @classmethod
    def from_dense(cls, a: object) -> SparseMatrix:
        """The non-zero entries of a dense matrix."""
        a_ = as_matrix("a", a)
        rows, cols = np.nonzero(a_)
        return cls(rows, cols, a_[rows, cols], a_.shape)

    @classmethod
    def stack(cls, blocks: Sequence[SparseMatrix]) -> SparseMatrix:
        """The blocks one above the other (equal column counts)."""
        widths = {b.shape[1] for b in blocks}
        if len(widths) != 1:
            raise ValueError(f"blocks: expected one column count, got {sorted(widths)}")
        offsets = np.cumsum([0] + [b.shape[0] for b in blocks])
        return cls(np.concatenate([b.rows + at for b, at in zip(blocks, offsets)]),
                   np.concatenate([b.cols for b in blocks]), np.concatenate([b.values for b in blocks]),
                   (int(offsets[-1]), widths.pop()))

    def matvec(self, x: object) -> FloatArray:
        """A x from the triplets, O(nnz): no dense product, so no BLAS threads woken (they spin
        for a while after each call and take the cores from the agents' Rust threads)."""
        x_ = as_vector("x", x, self.shape[1])
        return np.bincount(self.rows, weights=self.values * x_[self.cols], minlength=self.shape[0])

    def rmatvec(self, y: object) -> FloatArray:
        """Aᵀ y, as `matvec`."""
        y_ = as_vector("y", y, self.shape[0])
        return np.bincount(self.cols, weights=self.values * y_[self.rows], minlength=self.shape[1])

    def toarray(self) -> FloatArray:
        """The dense matrix (for small matrices: tests, inspection)."""
        out = np.zeros(self.shape)
        np.add.at(out, (self.rows, self.cols), self.values)
        return out

    def _triplets(self) -> Triplets:
        return self.rows, self.cols, self.values, self.shape


Triplets = tuple[IntArray, IntArray, FloatArray, tuple[int, int]]


def _matrix_arg(name: str, value: object, rows: Optional[int] = None,
                cols: Optional[int] = None) -> Union[FloatArray, Triplets]:
    """A dense array or the triplets of a `SparseMatrix`, with the expected shape."""
    if not isinstance(value, SparseMatrix):
        return as_matrix(name, value, rows, cols)
    for axis, (want, got) in enumerate(zip((rows, cols), value.shape)):
        if want is not None and want != got:
            raise ValueError(f"{name}: expected shape {(rows, cols)}, got {value.shape} (axis {axis})")
    return value._triplets()


class ConicProgram:
    """min ½xᵀPx + qᵀx s.t. A x + s = b, s ∈ K over Clarabel, built once and updated in place.
    `cones`: blocks of ("zero" | "nonneg", rows), ("soc", dimension), ("exp", count). P and A
    are dense arrays or `SparseMatrix` (never made dense): P is the whole symmetric matrix,
    not a triangle. `structure` (dense or sparse) marks entries of A that later updates may
    fill; default: the nonzeros of a dense `a`, the triplets of a sparse one. `update(a=...)`
    takes either kind, inside the structure.

    `keep_active_set` (quadratic programs: a zero cone first, then non-negative ones): each
    solve first solves the KKT system on the rows active at the last interior-point solution,
    with its LDLᵀ factor kept while those rows stay, and takes that point only if it is
    optimal (the other rows hold and the multipliers are ≥ 0 to 1e-10, the KKT residual is
    within 1e-11, both relative to the data's scale: tighter than Clarabel's 1e-8); otherwise
    Clarabel solves. A solve of
    0 iterations was such a solve. For programs re-solved with data that move little (the
    steady-state target of a large plant: `controllers.distributed.SteadyTargetQp`)."""

    def __init__(self, p: object, q: object, a: object, b: object, cones: list[tuple[str, int]],
                 structure: Optional[object] = None, tolerance: float = 1e-8,
                 keep_active_set: bool = False) -> None:
        a_ = _matrix_arg("a", a)
        m, n = a_[3] if isinstance(a_, tuple) else a_.shape
        self._shape = (m, n)
        self._core = _core.ConicProgram(
            _matrix_arg("p", p, n, n), as_vector("q", q, n), a_, as_vector("b", b, m), cones,
            structure=None if structure is None else _matrix_arg("structure", structure, m, n),
            tolerance=positive_float("tolerance", tolerance),
            keep_active_set=keep_active_set,
        )

    def update(self, q: Optional[object] = None, a: Optional[object] = None,
               b: Optional[object] = None) -> None:
        self._core.update(q=_vec("q", q), a=None if a is None else _matrix_arg("a", a, *self._shape),
                          b=_vec("b", b))

    def solve(self) -> ConicSolution:
        x, z, status, iterations, seconds = self._core.solve()
        return ConicSolution(x, z, status, iterations, seconds)


def _semidefinite(name: str, h: FloatArray) -> FloatArray:
    """h, or a ValueError naming it unless it is symmetric positive semidefinite (to 1e-9 of its
    largest entry): a player's cost is a sum of squares."""
    scale = max(1.0, float(np.abs(h).max()))
    lowest = float(np.linalg.eigvalsh(0.5 * (h + h.T)).min())
    asymmetry = float(np.abs(h - h.T).max())
    if asymmetry > 1e-12 * scale or lowest < -1e-9 * scale:
        raise ValueError(f"{name}: expected a symmetric positive semidefinite matrix, got least "
                         f"eigenvalue {lowest:.3g} and asymmetry {asymmetry:.3g}")
    return h


BARGAIN_MIN_GAIN = 1e-8
"""A bargain that lowers some player's cost by no more than this fraction of its disagreement
value is not taken (`NashBargaining`; the Rust core's `qp::nash::STRICT`)."""


class NashBargaining:
    """max Σ_k log(d_k − J_k(U)) over lo ≤ U ≤ hi, J_k(U) = UᵀH_kU + g_kᵀU + c_k (the players'
    costs, H_k positive semidefinite), by the Rust core's two-phase barrier method: phase I
    finds a plan that lowers every player's cost by more than `BARGAIN_MIN_GAIN` of its d_k or
    proves there is none, phase II follows the central path to within 2n·1e-11 of the optimum's
    value (`qp::nash`). H_k and the box are fixed; g_k, c_k and d_k change per solve."""

    solver_name = "barrier"

    def __init__(self, hessians: Sequence[FloatArray], u_min: FloatArray, u_max: FloatArray) -> None:
        n = len(u_min)
        self.lo = as_vector("u_min", u_min, n, allow_inf=True)
        self.hi = as_vector("u_max", u_max, n, allow_inf=True)
        matrices = [_semidefinite(f"hessians[{k}]", as_matrix("hessians", h, n, n))
                    for k, h in enumerate(hessians)]
        self._core = _core.NashBargaining(matrices, self.lo, self.hi)
        self.n, self.k = n, len(hessians)
        self.counters = SolveCounters()
        self.n_variables, self.n_constraints = n, 2 * n + self.k

    def reset(self) -> None:
        """Nothing to forget: every solve starts from the point it is given."""

    def solve(self, linear: Sequence[FloatArray], constants: Sequence[float], disagreement: Sequence[float],
              start: FloatArray) -> tuple[Optional[FloatArray], str, float]:
        """U at the bargaining solution (None if no plan is strictly better for every player),
        the status ("solved" or "infeasible") and the solve time (s); phase I starts from
        `start` (the disagreement plan, moved inside the box)."""
        u, status, steps, seconds = self._core.solve(
            [as_vector("linear", g, self.n) for g in linear], [float(c) for c in constants],
            [float(d) for d in disagreement], as_vector("start", start, self.n))
        self.counters.record(steps, seconds, u is None)
        return u, status, seconds


class OffsetFreeRegulator:
    """The offset-free regulation MPC as one Rust object: steady-state Kalman filter on the model
    augmented with `disturbance` (`disturbance.choose_disturbance`), target calculation (least
    squares, the closest admissible steady state where that leaves the limits), and `problem`'s
    QP. `step` is one sample, absolute y and set-points in, absolute u out; `simulate_fourtank`
    keeps a whole four-tank run in Rust.
    Variances (state, disturbance, measurement) in the model's units squared."""

    def __init__(self, problem: MpcProblem, c: object, tracked: object, x_op: object, u_op: object,
                 disturbance: DisturbanceModel, noise: tuple[float, float, float]) -> None:
        nx = problem.model.nx
        c_ = as_matrix("c", c, cols=nx)
        tracked_ = as_matrix("tracked", tracked, cols=nx)
        nd = disturbance.nd
        self._core = _core.OffsetFreeRegulator(
            problem._qp, c_, tracked_,
            as_vector("x_op", x_op, nx), as_vector("u_op", u_op, problem.model.nu),
            as_matrix("disturbance.b_d", disturbance.b_d, nx, nd),
            as_matrix("disturbance.c_d", disturbance.c_d, c_.shape[0], nd),
            as_matrix("disturbance.tracked_d", disturbance.tracked_d, tracked_.shape[0], nd),
            *(positive_float(name, v) for name, v in zip(("state_noise", "disturbance_noise",
                                                          "measurement_noise"), noise)),
        )

    def step(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        return self._core.step(y, setpoint)

    def reset(self) -> None:
        self._core.reset()

    @property
    def counters(self) -> SolveCounters:
        solves, iterations, solver_s, fallbacks, soft, _ = self._core.counters()
        return SolveCounters(solves, iterations, solver_s, fallbacks, soft)

    @property
    def targets_outside_bounds(self) -> int:
        """Samples whose least-squares target left the limits."""
        return int(self._core.counters()[5])

    @property
    def n_variables(self) -> int:
        return self._core.n_variables

    @property
    def n_constraints(self) -> int:
        return self._core.n_constraints

    @property
    def solver_name(self) -> str:
        return self._core.solver

    def simulate_fourtank(self, plant: FourTank, setpoints: FloatArray, h0_m: FloatArray, ts_s: float,
                          noise_m: Optional[FloatArray] = None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """A whole closed-loop run in Rust: (levels m, applied flows m³/h, volume spilled per
        tank m³) per sample; the regulator measures levels + `noise_m` (n, 4) when given."""
        return _core.simulate_fourtank_regulator(
            plant.core, self._core, np.ascontiguousarray(setpoints, dtype=float),
            np.asarray(h0_m, dtype=float), positive_float("ts_s", ts_s),
            None if noise_m is None else np.ascontiguousarray(noise_m, dtype=float),
        )
