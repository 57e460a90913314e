"""Sparse data at scale: `SparseMatrix` triplets into `ConicProgram` (the same program as its
dense twin, bad triplets refused by name), the ring's 3000-unknown steady-state target, and
the sparse-form `MpcProblem` of a 200-state ring against its condensed form."""

import numpy as np
import pytest
from benchmarks.test_sparse_mpc_bench import ring, steady_state_target
from hypothesis import given
from hypothesis import strategies as st

from hdmpc import MpcProblem
from hdmpc.mpc import ConicProgram, SparseMatrix


def _sparse(m: np.ndarray) -> SparseMatrix:
    rows, cols = np.nonzero(m)
    return SparseMatrix(rows, cols, m[rows, cols], m.shape)


def _random_qp(seed: int):
    """A strictly convex QP with sparse P and A: equality rows, general rows and bounds."""
    rng = np.random.default_rng(seed)
    n, m_eq, m_in = int(rng.integers(3, 12)), int(rng.integers(0, 3)), int(rng.integers(1, 8))
    c = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.3)
    p = c @ c.T + 0.1 * np.eye(n)
    a = rng.normal(size=(m_eq + m_in, n)) * (rng.random((m_eq + m_in, n)) < 0.5)
    x_f = rng.uniform(-1.0, 1.0, n)
    b = a @ x_f + np.concatenate([np.zeros(m_eq), rng.uniform(0.0, 0.5, m_in)])
    a = np.vstack([a, np.eye(n), -np.eye(n)])
    b = np.concatenate([b, x_f + 1.0, 1.0 - x_f])
    return p, rng.normal(size=n) * 3.0, a, b, [("zero", m_eq), ("nonneg", m_in + 2 * n)]


@given(st.integers(0, 2**31 - 1))
def test_sparse_products_are_the_dense_ones_repeats_summed(seed):
    rng = np.random.default_rng(seed)
    m, n = (int(v) for v in rng.integers(1, 9, 2))
    entries = int(rng.integers(0, 2 * m * n))
    rows, cols = rng.integers(0, m, entries), rng.integers(0, n, entries)
    a = SparseMatrix(rows, cols, rng.normal(size=entries), (m, n))
    x, y = rng.normal(size=n), rng.normal(size=m)
    np.testing.assert_allclose(a.matvec(x), a.toarray() @ x, atol=1e-12)
    np.testing.assert_allclose(a.rmatvec(y), a.toarray().T @ y, atol=1e-12)
    with pytest.raises(ValueError, match="x"):
        a.matvec(np.zeros(n + 1))


@given(st.integers(0, 2**31 - 1))
def test_sparse_conic_program_is_the_dense_one(seed):
    p, q, a, b, cones = _random_qp(seed)
    dense = ConicProgram(p, q, a, b, cones).solve()
    sparse = ConicProgram(_sparse(p), q, _sparse(a), b, cones).solve()
    assert dense.solved and sparse.solved
    np.testing.assert_allclose(sparse.x, dense.x, atol=1e-6 * max(1.0, np.abs(dense.x).max()))


def test_repeated_triplets_add_up_and_updates_stay_in_the_pattern():
    p, q, a, b, cones = _random_qp(3)
    rows, cols = np.nonzero(p)
    halves = SparseMatrix(np.tile(rows, 2), np.tile(cols, 2), np.tile(p[rows, cols] / 2, 2), p.shape)
    np.testing.assert_array_equal(halves.toarray(), p)
    # An updated program keeps its first equilibration, a new one does not: they stop at
    # different points inside the tolerance, so both solve to 1e-10.
    prog = ConicProgram(halves, q, _sparse(a), b, cones, tolerance=1e-10)
    dense = ConicProgram(p, q, a, b, cones, tolerance=1e-10)
    np.testing.assert_allclose(prog.solve().x, dense.solve().x, atol=1e-7)
    prog.update(a=_sparse(2.0 * a))
    dense = ConicProgram(p, q, 2.0 * a, b, cones, tolerance=1e-10)
    np.testing.assert_allclose(prog.solve().x, dense.solve().x, atol=1e-7)
    i, j = np.argwhere(a == 0)[0]
    with pytest.raises(ValueError, match=r"^a: .*structure"):
        prog.update(a=SparseMatrix([i], [j], [1.0], a.shape))


def test_bad_triplets_are_refused_by_name():
    with pytest.raises(ValueError, match=r"^rows"):
        SparseMatrix([0, 1], [0], [1.0], (2, 2))
    with pytest.raises(ValueError, match=r"^rows"):
        SparseMatrix([0, 2], [0, 0], [1.0, 1.0], (2, 2))
    with pytest.raises(ValueError, match=r"^cols"):
        SparseMatrix([0, 1], [0, -1], [1.0, 1.0], (2, 2))
    with pytest.raises(ValueError, match=r"^rows"):
        SparseMatrix([0.5], [0], [1.0], (2, 2))
    with pytest.raises(ValueError, match=r"^values"):
        SparseMatrix([0], [0], [np.nan], (2, 2))
    with pytest.raises(ValueError, match=r"^shape"):
        SparseMatrix([0], [0], [1.0], (2,))
    with pytest.raises(ValueError, match=r"^shape\[1\]"):
        SparseMatrix([0], [0], [1.0], (2, -1))
    eye = SparseMatrix([0, 1], [0, 1], [1.0, 1.0], (2, 2))
    with pytest.raises(ValueError, match=r"^p"):
        ConicProgram(SparseMatrix([0], [0], [1.0], (3, 3)), np.zeros(2), eye, np.ones(2), [("nonneg", 2)])
    with pytest.raises(ValueError, match=r"^p"):  # not symmetric
        ConicProgram(SparseMatrix([0, 0], [0, 1], [1.0, 0.5], (2, 2)), np.zeros(2), eye, np.ones(2),
                     [("nonneg", 2)])
    with pytest.raises(ValueError, match=r"^structure"):
        ConicProgram(eye, np.zeros(2), eye, np.ones(2), [("nonneg", 2)],
                     structure=SparseMatrix([0], [0], [1.0], (3, 2)))


def test_the_rings_steady_state_target_solves_with_3000_unknowns():
    args = steady_state_target(1000)
    sol = ConicProgram(**args).solve()
    assert sol.solved
    a = args["a"]
    residual = np.zeros(a.shape[0])
    np.add.at(residual, a.rows, a.values * sol.x[a.cols])
    residual -= args["b"]
    n_eq = args["cones"][0][1]
    assert np.abs(residual[:n_eq]).max() < 1e-7
    assert residual[n_eq:].max() < 1e-7


def test_a_200_state_ring_in_the_sparse_form_matches_the_condensed_form():
    # R = I, not the benchmark's 0.01 I: with B ~ 1e-3 the cost is so flat in u there that the
    # 1e-8 gap fixes the inputs only to ~1e-3 (measured), while the objectives agree to 5e-10.
    args = {**ring(100), "r": np.eye(100)}
    x0 = np.random.default_rng(1).uniform(-0.4, 0.6, 200)
    plans = [MpcProblem(**{**args, "form": form}).solve(x0) for form in ("sparse", "condensed")]
    assert all(plan.status == "solved" for plan in plans)
    np.testing.assert_allclose(plans[0].inputs, plans[1].inputs, atol=1e-6)
    np.testing.assert_allclose(plans[0].states, plans[1].states, atol=1e-6)
    assert abs(plans[0].objective - plans[1].objective) < 1e-8 * abs(plans[1].objective)
