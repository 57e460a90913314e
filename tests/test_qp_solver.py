"""The dense dual active-set solver on its own: random strictly convex QPs with boxes and general
rows, feasible by construction, against Clarabel and against the KKT conditions; warm starts
against cold ones; infeasible data.

KKT tolerance (stated, relative to the data's scale s = max(1, ‖H‖∞‖x‖∞, ‖g‖∞, ‖A‖∞‖x‖∞, ‖b‖∞)):
stationarity, primal feasibility and complementarity ≤ 1e-9 · s, multipliers ≥ −1e-12 · s.
The problems are strictly convex, so none is unbounded; a singular H is refused (ValueError).
"""

import numpy as np
import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st

from hdmpc import _core
from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design
from hdmpc.controllers import MpcTuning
from hdmpc.mpc import ConicProgram
from hdmpc.plants import FourTank

KKT_TOL = 1e-9


@st.composite
def qps(draw):
    """min ½xᵀHx + gᵀx s.t. A_eq x = b_eq, A_in x ≤ b_in with a box among A_in's rows, feasible
    at a drawn point x_f. Degenerate cases on demand: rows through x_f (weakly active or tied),
    redundant copies (scaled) of rows, and boxes that pin a variable (lo = hi)."""
    n = draw(st.integers(1, 10))
    m = draw(st.integers(0, 12))
    m_eq = draw(st.integers(0, min(2, n - 1)))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    c = rng.normal(size=(n, n))
    h = c.T @ c + draw(st.sampled_from([1e-2, 1.0])) * np.eye(n)
    g = draw(st.sampled_from([1.0, 30.0])) * rng.normal(size=n)
    x_f = rng.uniform(-0.5, 0.5, n)
    a = rng.normal(size=(m, n))
    margin = rng.uniform(0.0, 0.5, m)
    if draw(st.booleans()):
        margin[rng.random(m) < 0.4] = 0.0  # through x_f: weakly active or tied rows
    b = a @ x_f + margin
    if m and draw(st.booleans()):
        k = rng.integers(m)
        scale = rng.uniform(0.5, 3.0)
        a, b = np.vstack([a, scale * a[k]]), np.append(b, scale * b[k])  # redundant copy
    lo, hi = x_f - rng.uniform(0.0, 1.0, n), x_f + rng.uniform(0.0, 1.0, n)
    if draw(st.booleans()):
        k = rng.integers(n)
        lo[k] = hi[k] = x_f[k]  # a pinned variable: both bounds active, one multiplier free
    a_in = np.vstack([a, np.eye(n), -np.eye(n)])
    b_in = np.concatenate([b, hi, -lo])
    a_eq = rng.normal(size=(m_eq, n))
    return h, g, a_eq, a_eq @ x_f, a_in, b_in


def _clarabel(h, g, a_eq, b_eq, a_in, b_in):
    cones = [("zero", len(b_eq)), ("nonneg", len(b_in))]
    prog = _core.ConicProgram(h, g, np.vstack([a_eq, a_in]), np.concatenate([b_eq, b_in]), cones,
                              tolerance=1e-10)
    x, _, status, _, _ = prog.solve()
    return x, status


def _assert_kkt(h, g, a_eq, b_eq, a_in, b_in, x, lam):
    scale = max(1.0, np.abs(h).max() * np.abs(x).max(), np.abs(g).max(), np.abs(a_in).max() *
                np.abs(x).max(), np.abs(b_in).max())
    tol = KKT_TOL * scale
    r_in = a_in @ x - b_in
    assert r_in.max() <= tol, f"violation {r_in.max()}"
    if len(b_eq):
        assert np.abs(a_eq @ x - b_eq).max() <= tol
    assert lam.min() >= -1e-12 * scale
    assert np.abs(lam * r_in).max() <= tol, "complementarity"
    grad = h @ x + g + a_in.T @ lam
    if len(b_eq):  # the equality multipliers are free: the best ν by least squares
        nu = np.linalg.lstsq(a_eq.T, -grad, rcond=None)[0]
        grad = grad + a_eq.T @ nu
    assert np.abs(grad).max() <= tol, f"stationarity {np.abs(grad).max()}"


PINNED_AND_TIED = (np.diag([2.0, 1.0]), np.array([-4.0, -2.0]), np.zeros((0, 2)), np.zeros(0),
                   np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]),
                   np.array([1.0, 1.0, 0.5, 0.5, -0.5, 0.0]))


@given(qps())
@example(PINNED_AND_TIED)
def test_active_set_finds_the_clarabel_optimum_with_kkt_residuals_below_tolerance(qp):
    h, g, a_eq, b_eq, a_in, b_in = qp
    solver = _core.ActiveSetQp(h, a_eq, a_in)
    x, status, active, lam, _, cold_restart = solver.solve(g, b_eq, b_in)
    assert status == "solved" and not cold_restart
    _assert_kkt(h, g, a_eq, b_eq, a_in, b_in, x, lam)
    assert set(np.flatnonzero(lam)) <= set(active)  # multipliers only on active rows
    event(f"active rows: {min(len(active), 5)}{'+' if len(active) >= 5 else ''}")
    ref, ref_status = _clarabel(h, g, a_eq, b_eq, a_in, b_in)
    assert ref_status in ("solved", "almost_solved")
    # Strict convexity makes the optimum unique; Clarabel reaches it to its tolerances.
    np.testing.assert_allclose(x, ref, atol=1e-6 * max(1.0, np.abs(ref).max()))


@given(qps(), st.integers(0, 2**31 - 1))
def test_warm_and_cold_starts_give_the_same_solution(qp, seed):
    h, g, a_eq, b_eq, a_in, b_in = qp
    solver = _core.ActiveSetQp(h, a_eq, a_in)
    cold = solver.solve(g, b_eq, b_in)
    rng = np.random.default_rng(seed)
    m = len(b_in)
    for warm in (cold[2], list(range(m)), [int(i) for i in np.flatnonzero(rng.random(m) < 0.5)]):
        x, status, _, lam, _, cold_restart = solver.solve(g, b_eq, b_in, warm)
        assert status == "solved" and not cold_restart
        np.testing.assert_allclose(x, cold[0], rtol=0, atol=1e-9 * max(1.0, np.abs(cold[0]).max()))
        _assert_kkt(h, g, a_eq, b_eq, a_in, b_in, x, lam)


def _conic(h, g, a_eq, b_eq, a_in, b_in, keep):
    return ConicProgram(h, g, np.vstack([a_eq, a_in]), np.concatenate([b_eq, b_in]),
                        [("zero", len(b_eq)), ("nonneg", len(b_in))], tolerance=1e-10, keep_active_set=keep)


@given(qps(), st.integers(0, 2**31 - 1))
def test_the_kept_active_set_gives_kkt_points_as_the_data_move(qp, seed):
    """Re-solves on the last active rows (degenerate ones included: tied, redundant, pinned)
    return optimal points, with their multipliers, whether they took the kept factor or went
    back to Clarabel."""
    h, g, a_eq, b_eq, a_in, b_in = qp
    prog = _conic(h, g, a_eq, b_eq, a_in, b_in, keep=True)
    rng = np.random.default_rng(seed)
    m_eq = len(b_eq)
    for step in range(4):
        sol = prog.solve()
        assert sol.status == "solved"
        event("kept" if sol.iterations == 0 else "clarabel")
        _assert_kkt(h, g, a_eq, b_eq, a_in, b_in, sol.x, sol.z[m_eq:])
        # The data drift a little (the in rows only relax, so the program stays feasible).
        g = g + 1e-3 * step * rng.normal(size=len(g))
        b_in = b_in + 1e-3 * rng.random(len(b_in))
        prog.update(q=g, b=np.concatenate([b_eq, b_in]))


def test_the_kept_active_set_is_taken_while_it_holds_and_left_when_it_does_not():
    # min ‖x − t‖² in the box [−1, 1]²: t's first entry beyond 1 keeps the bound x₁ ≤ 1 active.
    h, a_in, b_in = 2.0 * np.eye(2), np.vstack([np.eye(2), -np.eye(2)]), np.ones(4)
    prog = ConicProgram(h, np.zeros(2), a_in, b_in, [("nonneg", 4)], keep_active_set=True)
    plain = ConicProgram(h, np.zeros(2), a_in, b_in, [("nonneg", 4)])

    def solve(t):
        for p in (prog, plain):
            p.update(q=-2.0 * np.asarray(t))
        return prog.solve(), plain.solve()

    first, _ = solve([2.0, 0.3])
    assert first.iterations > 0  # nothing kept yet: Clarabel
    for t, kept in (([2.5, -0.2], True), ([0.5, 0.1], False), ([0.6, 0.2], True), ([0.7, 3.0], False)):
        sol, ref = solve(t)
        assert (sol.iterations == 0) == kept
        np.testing.assert_allclose(sol.x, np.clip(t, -1.0, 1.0), atol=1e-9)
        np.testing.assert_allclose(sol.z, ref.z, atol=1e-6)


def test_the_kept_active_set_is_for_quadratic_programs_only():
    with pytest.raises(ValueError, match="keep_active_set"):
        ConicProgram(np.eye(3), np.zeros(3), -np.eye(3), np.zeros(3), [("soc", 3)], keep_active_set=True)
    with pytest.raises(TypeError, match="keep_active_set"):
        ConicProgram(np.eye(1), np.zeros(1), np.eye(1), np.ones(1), [("nonneg", 1)], keep_active_set=1)


def test_infeasible_data_give_a_status_never_a_panic():
    # x₁ + x₂ ≥ 3 inside the unit box.
    a_in = np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    b_in = np.array([-3.0, 1.0, 1.0, 1.0, 1.0])
    solver = _core.ActiveSetQp(np.eye(2), np.zeros((0, 2)), a_in)
    for warm in (None, [0, 1], [0, 1, 2, 3, 4]):
        x, status, _, _, _, cold_restart = solver.solve(np.zeros(2), np.zeros(0), b_in, warm)
        assert status == "infeasible" and np.isfinite(x).all()
        assert cold_restart == (warm is not None)
    # Contradictory equalities.
    solver = _core.ActiveSetQp(np.eye(2), np.array([[1.0, 0.0], [2.0, 0.0]]), np.zeros((0, 2)))
    assert solver.solve(np.zeros(2), np.array([1.0, 3.0]), np.zeros(0))[1] == "infeasible"
    assert solver.solve(np.zeros(2), np.array([1.0, 2.0]), np.zeros(0))[1] == "solved"


@pytest.mark.parametrize("args, match", [
    ((np.array([[1.0, 2.0], [2.0, 1.0]]), np.zeros((0, 2)), np.zeros((0, 2))), "hessian"),
    ((np.diag([1.0, 0.0]), np.zeros((0, 2)), np.zeros((0, 2))), "hessian"),
    ((np.eye(2), np.zeros((1, 3)), np.zeros((0, 2))), "a_eq"),
    ((np.eye(2), np.zeros((0, 2)), np.full((1, 2), np.nan)), "a_in"),
])
def test_bad_data_is_refused_by_name(args, match):
    with pytest.raises(ValueError, match=match):
        _core.ActiveSetQp(*args)


def test_bad_vectors_and_warm_rows_are_refused_by_name():
    solver = _core.ActiveSetQp(np.eye(2), np.zeros((0, 2)), np.eye(2))
    with pytest.raises(ValueError, match="g"):
        solver.solve(np.zeros(3), np.zeros(0), np.ones(2))
    with pytest.raises(ValueError, match="b_in"):
        solver.solve(np.zeros(2), np.zeros(0), np.array([1.0, np.inf]))
    with pytest.raises(ValueError, match="warm"):
        solver.solve(np.zeros(2), np.zeros(0), np.ones(2), [2])
    with pytest.raises((OverflowError, TypeError)):
        solver.solve(np.zeros(2), np.zeros(0), np.ones(2), [-1])


def _fourtank_problem(horizon, **kwargs):
    design = fourtank_design(FourTank().params, FourTankExperiment().ts_s)
    return MpcTuning(horizon=horizon, form="condensed", solver="active-set").problem(design, **kwargs)


@pytest.mark.parametrize("horizon", [5, 25])
def test_warm_started_mpc_plans_are_the_cold_ones_along_a_closed_loop(horizon):
    """The shifted warm start of `MpcProblem` on the four-tank regulation QP, along a closed loop
    of its own plans from a state with active bounds, and re-solves of the same sample."""
    warm, cold = _fourtank_problem(horizon), _fourtank_problem(horizon, warm_start=False)
    x = np.array([0.35, 0.35, -0.3, 0.3])
    restarts = 0
    for _ in range(30):
        a, b = warm.core.solve(x), cold.core.solve(x)
        again = warm.core.solve(x)
        assert a.status == b.status == again.status == "solved"
        np.testing.assert_allclose(a.inputs, b.inputs, rtol=0, atol=1e-9)
        np.testing.assert_allclose(again.inputs, b.inputs, rtol=0, atol=1e-9)
        restarts += a.cold_restart + again.cold_restart
        x = a.states[0] + 0.02 * np.sin(np.arange(4) + x.sum())
    assert restarts == 0
