import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hdmpc import (
    FourTank,
    LinearModel,
    PartitionedModel,
    Subsystem,
    _core,
    dare,
    discretize_zoh,
    dlqr,
    expm,
    fourtank_partition,
    steady_state_target,
)

small = st.floats(-1.0, 1.0)


def series_zoh(a, b, ts, terms=40):
    n = a.shape[0]
    ad = np.zeros((n, n))
    bd_factor = np.zeros((n, n))
    power = np.eye(n)
    for k in range(terms):
        ad += power * ts**k / math.factorial(k)
        bd_factor += power * ts ** (k + 1) / math.factorial(k + 1)
        power = power @ a
    return ad, bd_factor @ b


@given(arrays(np.float64, (3, 3), elements=small), arrays(np.float64, (3, 2), elements=small),
       st.floats(0.01, 2.0))
def test_zoh_matches_series_expansion(a, b, ts):
    ad, bd = discretize_zoh(a, b, ts)
    ad_s, bd_s = series_zoh(a, b, ts)
    np.testing.assert_allclose(ad, ad_s, atol=1e-11)
    np.testing.assert_allclose(bd, bd_s, atol=1e-11)


def test_expm_of_large_norm_matches_eigen_decomposition():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(4, 4))
    lam = np.array([-3.0, 1.5, 0.2, -8.0])
    a = v @ np.diag(lam) @ np.linalg.inv(v)
    expected = v @ np.diag(np.exp(lam)) @ np.linalg.inv(v)
    np.testing.assert_allclose(expm(a), expected, rtol=1e-9, atol=1e-9)


def test_dare_satisfies_riccati_equation_and_stabilises():
    a = np.array([[1.2, 0.5], [0.0, 0.9]])
    b = np.array([[0.0], [1.0]])
    q, r = np.eye(2), np.array([[0.3]])
    x = dare(a, b, q, r)
    k = np.linalg.solve(r + b.T @ x @ b, b.T @ x @ a)
    np.testing.assert_allclose(a.T @ x @ a - a.T @ x @ b @ k + q, x, atol=1e-9)
    kk, _ = dlqr(a, b, q, r)
    np.testing.assert_allclose(kk, k, atol=1e-9)
    assert _core.spectral_radius(a - b @ kk) < 1


def test_non_stabilisable_pair_raises_value_error():
    a = np.diag([1.5, 0.5])
    b = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="stabilisable"):
        dlqr(a, b, np.eye(2), np.eye(1))
    assert not _core.is_stabilizable(a, b)


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="b"):
        dare(np.eye(2), np.ones((3, 1)), np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="r"):
        dare(np.eye(2) * 0.5, np.ones((2, 1)), np.eye(2), -np.eye(1))
    with pytest.raises(ValueError, match="a"):
        expm(np.ones((2, 3)))
    with pytest.raises(TypeError, match="a"):
        expm("not a matrix")
    with pytest.raises(ValueError, match="ts"):
        discretize_zoh(np.eye(2), np.ones((2, 1)), 0.0)


def test_steady_state_target_solves_the_target_equations():
    a = np.array([[0.9, 0.1], [0.0, 0.8]])
    b = np.array([[0.0], [0.5]])
    h = np.array([[1.0, 0.0]])
    xs, us, res = steady_state_target(a, b, h, [0.4], c=[0.01, -0.02])
    assert res < 1e-12
    np.testing.assert_allclose(a @ xs + b @ us + [0.01, -0.02], xs, atol=1e-12)
    assert xs[0] == pytest.approx(0.4)


def test_fourtank_partition_has_input_coupling_only():
    model = FourTank().linear_model(5.0)
    part = fourtank_partition(model)
    assert part.neighbours("agent1") == ("agent2",)
    np.testing.assert_array_equal(part.a_block("agent1", "agent2"), np.zeros((2, 2)))
    assert np.abs(part.b_block("agent1", "agent2")).max() > 0.01
    local = part.local_model("agent1")
    assert local.nx == 2 and local.nu == 1


def test_partition_of_three_subsystems_and_bad_partitions():
    rng = np.random.default_rng(0)
    a = np.diag([0.5, 0.6, 0.7, 0.8, 0.9])
    a[0, 4] = 0.1
    model = LinearModel(a, rng.normal(size=(5, 3)), np.eye(5), ts_s=1.0)
    subs = [Subsystem("s1", (0, 1), (0,)), Subsystem("s2", (2,), (1,)), Subsystem("s3", (3, 4), (2,))]
    part = PartitionedModel(model, tuple(subs))
    assert "s3" in part.neighbours("s1")
    with pytest.raises(ValueError, match="states"):
        PartitionedModel(model, (subs[0], subs[1]))
    with pytest.raises(ValueError, match="subsystem"):
        part.a_block("nope", "s1")


class _StateSpace:
    """What python-control's StateSpace offers that from_statespace reads."""

    def __init__(self, a, b, c, d, dt):
        self.A, self.B, self.C, self.D = (np.asarray(m, float) for m in (a, b, c, d))
        self.dt = dt


def test_from_statespace_takes_a_discrete_system_and_discretises_a_continuous_one():
    from hdmpc import LinearModel

    sys = _StateSpace([[0.9, 0.1], [0.0, 0.8]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]], 2.0)
    m = LinearModel.from_statespace(sys)
    assert m.ts_s == 2.0 and m.nx == 2 and m.nu == 1 and m.ny == 1
    np.testing.assert_array_equal(m.a, sys.A)
    assert LinearModel.from_statespace(sys, ts_s=2.0).ts_s == 2.0
    cont = _StateSpace([[-1.0]], [[1.0]], [[1.0]], [[0.0]], 0)
    d = LinearModel.from_statespace(cont, ts_s=0.5)
    assert d.ts_s == 0.5
    np.testing.assert_allclose(d.a, [[np.exp(-0.5)]], rtol=1e-12)
    np.testing.assert_allclose(d.b, [[1 - np.exp(-0.5)]], rtol=1e-12)
    unspecified = _StateSpace([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    assert LinearModel.from_statespace(unspecified, ts_s=1.0).ts_s == 1.0


@pytest.mark.parametrize(
    ("sys", "ts", "error", "message"),
    [
        (_StateSpace([[-1]], [[1]], [[1]], [[0]], 0), None, ValueError, "sys.dt: a continuous-time"),
        (_StateSpace([[-1]], [[1]], [[1]], [[0]], None), None, ValueError, "needs ts_s"),
        (_StateSpace([[0.5]], [[1]], [[1]], [[0]], True), None, ValueError, "sampling time unspecified"),
        (_StateSpace([[0.5]], [[1]], [[1]], [[0]], 1.0), 2.0, ValueError, "ts_s: expected the discrete"),
        (_StateSpace([[0.5]], [[1]], [[1]], [[0.3]], 1.0), None, ValueError, "sys.D: expected zeros"),
        (_StateSpace([[0.5]], [[1, 2]], [[1]], [[0]], 1.0), None, ValueError, "sys.D: expected shape"),
        (object(), None, TypeError, "lacks A, B, C, D, dt"),
    ],
)
def test_from_statespace_refuses_what_it_cannot_take_by_name(sys, ts, error, message):
    from hdmpc import LinearModel

    with pytest.raises(error, match=message):
        LinearModel.from_statespace(sys, ts_s=ts)
