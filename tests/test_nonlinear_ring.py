"""The nonlinear MPCs on large tank rings: the native ring's local shooting and sensitivity
pattern, the block-by-block Kalman gain, the sparse Newton target; at small sizes (the rings of
M = 100 and 1000 are `hdmpc scale`'s)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hdmpc.benchmarks.scale import RingExperiment, ring_design, run_ring, skip_reason
from hdmpc.controllers.distributed import DENSE_TARGET_MAX_STATES, SteadyTargetQp
from hdmpc.estimators import KalmanFilter, steady_kalman_gain
from hdmpc.models import AdmissibleTarget, NonlinearModel, NonlinearTarget
from hdmpc.plants import TankRing


def ring_nodes(seed: int, units: int, nodes: int):
    ring = TankRing(units)
    rng = np.random.default_rng(seed)
    h = rng.uniform(0.2, 1.0, (nodes, 2 * units))
    q = rng.uniform(0.5, 3.0, (nodes, units))
    return ring.nonlinear_model(5.0), h, q


@given(st.integers(0, 1000), st.integers(1, 6), st.data())
def test_the_rings_local_shooting_is_the_general_route(seed, units, data):
    """An agent's rows through `TankRing.shoot_units` equal the rows of the whole ring's shoot,
    for any set of whole units, with other columns among the local ones or held at the base."""
    model, h, q = ring_nodes(seed, units, 3)
    own = sorted(data.draw(st.sets(st.integers(0, units - 1), min_size=1)))
    rows = np.array(own + [units + i for i in own])
    extra_x = data.draw(st.sets(st.integers(0, 2 * units - 1)))
    x_cols = np.array(list(rows) + sorted(set(extra_x) - set(rows)), dtype=np.int64)
    u_cols = np.array(sorted(data.draw(st.sets(st.integers(0, units - 1)))), dtype=np.int64)
    x_base, u_base = h[0], q[0]
    local = (h[:, x_cols], q[:, u_cols])
    native = model.local_shooting(rows, x_cols, u_cols, x_base, u_base)(*local)
    general = NonlinearModel.local_shooting(model, rows, x_cols, u_cols, x_base, u_base)(*local)
    for got, want in zip(native, general):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)


@given(st.integers(0, 1000), st.integers(1, 6))
def test_the_rings_sensitivity_pattern_holds_every_nonzero(seed, units):
    model, h, q = ring_nodes(seed, units, 4)
    pa, pb = model.sensitivity_pattern()
    _, a, b = model.shoot(h, q)
    assert not np.any(a[:, ~pa]) and not np.any(b[:, ~pb])
    assert pa.sum() == 4 * units and pb.sum() == (4 * units if units > 1 else 2)


@given(st.integers(0, 1000), st.integers(1, 4), st.integers(1, 3))
def test_the_kalman_gain_by_blocks_is_the_whole_filters(seed, blocks, size):
    """A block-diagonal system with its states and outputs shuffled, and a coupled one (a
    single block): the gain equals the one filter's of the whole system."""
    rng = np.random.default_rng(seed)
    n = blocks * size
    a, c = np.zeros((n, n)), np.zeros((n, n))
    for k in range(blocks):
        s = slice(k * size, (k + 1) * size)
        a[s, s] = 0.9 * np.eye(size) + 0.1 * rng.standard_normal((size, size))
        c[s, s] = np.eye(size) + 0.2 * rng.standard_normal((size, size))
    perm_x, perm_y = rng.permutation(n), rng.permutation(n)
    a, c = a[np.ix_(perm_x, perm_x)], c[np.ix_(perm_y, perm_x)]
    w, v = np.diag(rng.uniform(0.1, 1.0, n)), np.diag(rng.uniform(0.1, 1.0, n))
    for a_, c_ in ((a, c), (a + 1e-3 * rng.standard_normal((n, n)), c)):
        whole = KalmanFilter(a_, np.zeros((n, 1)), c_, w, v).gain
        np.testing.assert_allclose(steady_kalman_gain(a_, c_, w, v), whole, rtol=1e-8, atol=1e-10)


def test_the_sparse_newton_target_is_the_dense_ones():
    """On a ring past the dense target's size both targets are one steady state of the
    nonlinear model."""
    units = DENSE_TARGET_MAX_STATES // 2 + 1
    ring = TankRing(units)
    design = ring_design(ring, 5.0)
    model = design.nonlinear
    x_bounds, u_bounds = design.deviation_bounds()
    rng = np.random.default_rng(3)
    r = rng.uniform(-0.1, 0.1, units)
    c = rng.uniform(-1e-4, 1e-4, 2 * units)
    targets = [NonlinearTarget(model, design.x_op, design.u_op, design.tracked, x_bounds, u_bounds, kind)
               .target(r, c) for kind in (AdmissibleTarget, SteadyTargetQp)]
    (x_dense, u_dense, _), (x_sparse, u_sparse, _) = targets
    np.testing.assert_allclose(x_sparse, x_dense, atol=1e-7)
    np.testing.assert_allclose(u_sparse, u_dense, atol=1e-6)
    steady = model.step(design.x_op + x_sparse, design.u_op + u_sparse) - design.x_op + c
    np.testing.assert_allclose(steady, x_sparse, atol=1e-9)


def test_both_nonlinear_schemes_run_a_ring_past_the_dense_sizes_and_agree():
    """M = 40 (80 states: the sparse target, the sparse shooting QP, the gain by blocks): the
    distributed plan's closed loop within 0.1 % of the centralized one's, inside the limits."""
    experiment = RingExperiment(units=40, samples=12, max_iterations=30)
    central, admm = (run_ring(name, experiment) for name in ("centralized-nmpc", "admm-nmpc"))
    assert central.max_level_violation_m <= 1e-9 and admm.max_level_violation_m <= 1e-9
    assert abs(admm.J - central.J) <= 1e-3 * central.J


def test_the_default_sweep_leaves_the_large_nonlinear_rings_to_an_explicit_request():
    assert skip_reason("admm-nmpc", 1000, explicit=True) is None
    assert skip_reason("centralized-nmpc", 1000, explicit=True) is None
    reason = skip_reason("centralized-nmpc", 1000)
    assert reason is not None and "--controllers" in reason
    assert skip_reason("admm-nmpc", 100) is None


@given(st.integers(0, 1000), st.integers(1, 6), st.integers(1, 9), st.floats(0.0, 1.0))
def test_the_target_qps_tracked_weight_is_h_transpose_h(seed, rows, cols, density):
    """The sparse target QP's 2 HᵀH, built from H's rows' nonzeros, is the dense product."""
    from hdmpc.controllers.distributed.targets import _gram
    from hdmpc.mpc import SparseMatrix

    rng = np.random.default_rng(seed)
    h = rng.standard_normal((rows, cols)) * (rng.uniform(size=(rows, cols)) < density)
    np.testing.assert_allclose(_gram(SparseMatrix.from_dense(h), 2.0).toarray(), 2.0 * h.T @ h, rtol=0,
                               atol=1e-12)


def test_the_rings_unit_shooting_refuses_bad_input_by_name():
    core = TankRing(3).core
    h, q = np.full((1, 1, 2), 0.5), np.full((1, 1, 2), 1.0)
    with pytest.raises(ValueError, match="units"):
        core.shoot_units([3], h, q, 5.0)
    with pytest.raises(ValueError, match="h, q"):
        core.shoot_units([0, 1], h, q, 5.0)
    with pytest.raises(ValueError, match=r"^h: expected finite"):
        core.shoot_units([0], np.full((1, 1, 2), np.nan), q, 5.0)
    with pytest.raises(ValueError, match="dt"):
        core.shoot_units([0], h, q, -1.0)
