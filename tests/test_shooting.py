"""The real-time iteration's shooting QP (`hdmpc.shooting`): the condensed form on the Rust
core's active-set method and the sparse form on Clarabel are one problem."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hdmpc.shooting import shooting_qp


def problem(seed: int, nx: int, nu: int, n: int, x_limit: float):
    """A random time-varying linearisation with weights, limits (the first state bounded at
    ±x_limit, the inputs at ±1) and references."""
    rng = np.random.default_rng(seed)
    a = np.eye(nx) + 0.3 * rng.standard_normal((n, nx, nx))
    b = rng.standard_normal((n, nx, nu))
    c = 0.1 * rng.standard_normal((n, nx))
    m = rng.standard_normal((nx, nx))
    q = m @ m.T + 0.1 * np.eye(nx)
    r = np.diag(rng.uniform(0.05, 1.0, nu))
    p = 3.0 * q
    x_lo, x_hi = np.full(nx, -np.inf), np.full(nx, np.inf)
    x_lo[0], x_hi[0] = -x_limit, x_limit
    bounds = ((x_lo, x_hi), (-np.ones(nu), np.ones(nu)))
    x0 = rng.uniform(-1.0, 1.0, nx)
    refs = (0.3 * rng.standard_normal(nx), 0.3 * rng.standard_normal(nu))
    extra = 0.2 * rng.standard_normal(n * (nu + nx))
    return (q, r, p, bounds), (x0, a, b, c), refs, extra


def both_forms(seed: int, nx: int, nu: int, n: int, x_limit: float, with_extra: bool):
    (q, r, p, (xb, ub)), (x0, a, b, c), (xi_s, nu_s), extra = problem(seed, nx, nu, n, x_limit)
    plans, qps = [], []
    for form in ("condensed", "sparse"):
        qp = shooting_qp(form, nx, nu, n, q, r, p, xb, ub, 1e4)
        plans.append(qp.solve(x0, a, b, c, xi_s, nu_s, extra if with_extra else None))
        qps.append(qp)
    return plans, qps, (x0, a, b, c), xb


@given(st.integers(0, 10_000), st.integers(1, 4), st.integers(1, 3), st.integers(1, 8),
       st.sampled_from([0.2, 1.0, 50.0]), st.booleans())
def test_the_condensed_and_the_sparse_form_give_one_plan(seed, nx, nu, n, x_limit, with_extra):
    """Binding input limits, binding or unreachable state limits (then the slack), a linear term
    or none: the two forms' plans agree to Clarabel's accuracy."""
    (condensed, sparse), qps, _, _ = both_forms(seed, nx, nu, n, x_limit, with_extra)
    assert condensed is not None and sparse is not None
    scale = 1.0 + max(np.abs(sparse[0]).max(), np.abs(sparse[1]).max())
    assert np.abs(condensed[0] - sparse[0]).max() < 1e-5 * scale
    assert np.abs(condensed[1] - sparse[1]).max() < 1e-5 * scale
    assert qps[0].counters.soft_violations == qps[1].counters.soft_violations


@given(st.integers(0, 10_000), st.integers(1, 4), st.integers(1, 3), st.integers(1, 8))
def test_the_condensed_plan_keeps_the_dynamics_and_the_input_limits(seed, nx, nu, n):
    (plan, _), _, (x0, a, b, c), _ = both_forms(seed, nx, nu, n, 1.0, True)
    assert plan is not None
    inputs, states = plan
    assert np.abs(inputs).max() <= 1.0 + 1e-9
    before = np.vstack([x0, states[:-1]])
    shot = np.einsum("kij,kj->ki", a, before) + np.einsum("kij,kj->ki", b, inputs) + c
    assert np.abs(shot - states).max() < 1e-9 * (1.0 + np.abs(states).max())


def test_a_new_linear_term_alone_keeps_the_linearisation_and_warm_starts():
    (q, r, p, (xb, ub)), (x0, a, b, c), (xi_s, nu_s), extra = problem(3, 3, 2, 6, 0.5)
    qp = shooting_qp("condensed", 3, 2, 6, q, r, p, xb, ub, 1e4)
    first = qp.solve(x0, a, b, c, xi_s, nu_s, extra)
    after_first = qp.counters.iterations
    again = qp.solve(x0, a, b, c, xi_s, nu_s, extra)
    assert first is not None and again is not None and after_first > 0
    np.testing.assert_allclose(first[0], again[0], rtol=0, atol=1e-12)
    # The second solve starts from the first's active set: no row to add or drop.
    assert qp.counters.solves == 2 and qp.counters.iterations == after_first
    moved = qp.solve(x0, a, b, c, xi_s, nu_s, 2.0 * extra)
    assert moved is not None and np.abs(moved[0] - first[0]).max() > 1e-6


@pytest.mark.parametrize("form", ["condensed", "sparse"])
def test_a_linearisation_of_the_wrong_shape_is_refused_by_name(form):
    (q, r, p, (xb, ub)), (x0, a, b, c), (xi_s, nu_s), _ = problem(0, 2, 1, 4, 1.0)
    qp = shooting_qp(form, 2, 1, 4, q, r, p, xb, ub, 1e4)
    with pytest.raises(ValueError, match=r"^a: expected shape"):
        qp.solve(x0, a[:3], b, c, xi_s, nu_s)
    with pytest.raises(ValueError, match=r"^b: expected shape"):
        qp.solve(x0, a, b[:, :, :0], c, xi_s, nu_s)
    with pytest.raises(ValueError, match=r"^xi0: expected shape"):
        qp.solve(x0[:1], a, b, c, xi_s, nu_s)


def test_non_finite_data_is_refused_by_name():
    (q, r, p, (xb, ub)), (x0, a, b, c), (xi_s, nu_s), _ = problem(0, 2, 1, 4, 1.0)
    qp = shooting_qp("condensed", 2, 1, 4, q, r, p, xb, ub, 1e4)
    bad = a.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"^a: expected finite"):
        qp.solve(x0, bad, b, c, xi_s, nu_s)
    with pytest.raises(ValueError, match=r"^xi_s: expected finite"):
        qp.solve(x0, a, b, c, np.full(2, np.inf), nu_s)
