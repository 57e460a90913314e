import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hdmpc import FourTank, FourTankParams
from hdmpc.models import LinearModel
from hdmpc.plants import TankRing

PLANT = FourTank()
levels = st.tuples(*[st.floats(0.2, 1.36)] * 4).map(np.array)
flows = st.tuples(st.floats(0.0, 3.26), st.floats(0.0, 4.0)).map(np.array)


@given(levels, flows)
def test_rk4_step_within_1e7_m_of_tight_adaptive_reference(h, q):
    fast = PLANT.step(h, q, 5.0)
    exact = PLANT.core.step_reference(h, q, 5.0, 1e-13)
    assert np.abs(fast - exact).max() <= 1e-7


@pytest.mark.parametrize("s", [(0.65, 0.65), (0.3, 0.3), (0.5, 0.75), (0.9, 0.75)])
def test_steady_state_is_equilibrium_and_inside_limits(s):
    h, q = PLANT.steady_state(*s)
    assert np.abs(PLANT.core.derivative(h, q)).max() < 1e-15
    p = FourTankParams()
    assert (h >= np.array(p.h_min_m)).all() and (h <= np.array(p.h_max_m)).all()
    assert (q >= 0).all() and (q <= np.array(p.q_max_m3h)).all()
    np.testing.assert_allclose(PLANT.step(h, q, 5.0), h, atol=1e-12)


def test_empty_tank_never_gives_nan():
    h = np.zeros(4)
    for _ in range(100):
        h = PLANT.step(h, np.zeros(2), 5.0)
        assert np.isfinite(h).all() and (h >= 0).all()
    h = PLANT.step(np.array([1e-12, 0.0, 1e-9, 0.0]), np.array([0.5, 0.0]), 5.0)
    assert np.isfinite(h).all() and (h >= 0).all()


def test_pumps_saturate_at_their_limits():
    h = np.full(4, 0.5)
    np.testing.assert_array_equal(PLANT.step(h, [10.0, 10.0], 5.0), PLANT.step(h, [3.26, 4.0], 5.0))


@pytest.mark.parametrize(
    ("h", "q", "dt", "exc", "name"),
    [
        ([0.5, 0.5, 0.5], [1.0, 1.0], 5.0, ValueError, "h_m"),
        ([0.5, 0.5, 0.5, np.nan], [1.0, 1.0], 5.0, ValueError, "h_m"),
        ([0.5] * 4, [1.0, np.inf], 5.0, ValueError, "q_m3h"),
        ([0.5] * 4, [1.0, 1.0], -5.0, ValueError, "dt"),
        ([0.5, -0.1, 0.5, 0.5], [1.0, 1.0], 5.0, ValueError, "h"),
        ("abcd", [1.0, 1.0], 5.0, TypeError, "h_m"),
    ],
)
def test_bad_step_input_names_the_argument(h, q, dt, exc, name):
    with pytest.raises(exc, match=name):
        PLANT.step(h, q, dt)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="params"):
        FourTank(FourTankParams(area_m2=-1.0))
    with pytest.raises(ValueError, match="outlet_m2"):
        FourTank(FourTankParams(outlet_m2=(1.0, 2.0)))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_substep_s"):
        FourTank(max_substep_s=0.0)


def test_steady_state_refuses_setpoints_needing_negative_flow():
    with pytest.raises(ValueError, match="setpoint"):
        PLANT.steady_state(0.9, 0.1)


def test_equilibrium_inverts_the_steady_state_map():
    for s in [(0.65, 0.65), (0.5, 0.75)]:
        h, q = PLANT.steady_state(*s)
        np.testing.assert_allclose(PLANT.equilibrium(q), h, rtol=1e-12)
    h_eq = PLANT.equilibrium(PLANT.params.q0_m3h)
    # notes §3: the printed h⁰ is close to, not at, the equilibrium of q⁰
    assert 1e-3 < np.abs(h_eq - np.array(PLANT.params.h0_m)).max() < 2e-2


def test_a_level_never_passes_the_rim_and_the_excess_is_counted():
    from hdmpc.plants import FourTank, FourTankParams

    plant = FourTank(FourTankParams(height_m=(1.40, 1.40, 1.40, 1.0)))
    h, lost = np.array([0.65, 0.66, 0.65, 0.95]), np.zeros(4)
    for _ in range(100):  # pump a at its limit fills tank 4 (70 % of 3.26 m³/h) past its rim
        h, spilled = plant.step_spilling(h, [3.26, 0.0], 5.0)
        assert (h >= 0).all() and (h <= plant.params.height_m).all()
        lost += spilled
    assert h[3] == 1.0 and lost[3] > 0 and (lost[:3] == 0).all()
    # Volume balance of tank 4 at its rim: in = out + spilled.
    p = plant.params
    out = p.outlet_m2[3] * np.sqrt(2 * p.gravity_m_s2 * 1.0) * 5.0
    _, spilled = plant.step_spilling(h, [3.26, 0.0], 5.0)
    assert spilled[3] == pytest.approx(0.7 * 3.26 / 3600 * 5.0 - out, rel=1e-9)


def test_tank_heights_are_checked():
    from hdmpc.plants import FourTank, FourTankParams

    with pytest.raises(ValueError, match="height_m"):
        FourTank(FourTankParams(height_m=(1.4, 1.4, 0.0, 1.4)))
    with pytest.raises(ValueError, match="tank heights"):
        FourTank().step([0.5, 0.5, 0.5, 1.5], [1.0, 1.0], 5.0)


# ---------------------------------------------------------------- the tank ring

def test_ring_of_two_units_is_the_four_tank_plant():
    from hdmpc.plants import FOURTANK_AGENTS, TankRing

    four, ring = FourTank(), TankRing(units=2)
    rng = np.random.default_rng(3)
    for _ in range(20):
        h = rng.uniform(0.0, 1.4, 4)
        q = rng.uniform(0.0, 4.0, 2)
        np.testing.assert_allclose(ring.step(h, q, 5.0), four.step(h, q, 5.0), rtol=0, atol=1e-15)
    model = ring.linear_model(5.0)
    reference = LinearModel(*four.core.linearize(np.array(FourTankParams().h0_m)), np.eye(4)).discretize(5.0)
    np.testing.assert_allclose(model.a, reference.a, atol=1e-15)
    np.testing.assert_allclose(model.b, reference.b, atol=1e-15)
    assert ring.partition(model).subsystems == FOURTANK_AGENTS
    h, q = ring.steady_state([0.5, 0.75])
    h4, q4 = four.steady_state(0.5, 0.75)
    np.testing.assert_allclose(h, h4, rtol=1e-14)
    np.testing.assert_allclose(q, q4, rtol=1e-14)


def test_ring_units_alternate_the_four_tank_parameters_and_conserve_water():
    from hdmpc.plants import TankRing

    ring = TankRing(units=5)
    p, four = ring.params, FourTankParams()
    assert p.outlet_lower_m2 == (four.outlet_m2[0], four.outlet_m2[1]) * 2 + (four.outlet_m2[0],)
    assert p.gamma[3] == four.gamma[1] and p.q_max_m3h[4] == four.q_max_m3h[0]
    # Over 10 ms (outflows nearly constant) the volume gained is the volume pumped in less what
    # the lower tanks drain: the ring loses no water between units.
    h0 = np.full(10, 0.3)
    q = np.array([1.0, 2.0, 0.5, 3.0, 1.5])
    h1, spilled = ring.step_spilling(h0, q, 0.01)
    outflow = np.array(p.outlet_lower_m2) * np.sqrt(2 * p.gravity_m_s2 * h0[:5])
    gained = p.area_m2 * (h1 - h0).sum()
    assert spilled.sum() == 0.0
    assert gained == pytest.approx((q.sum() / 3600.0 - outflow.sum()) * 0.01, rel=1e-4)


def test_ring_steady_state_holds_the_levels_and_the_model_is_its_jacobian():
    from hdmpc.plants import TankRing

    ring = TankRing(units=7)
    h, q = ring.steady_state(np.full(7, 0.6))
    np.testing.assert_allclose(ring.step(h, q, 500.0), h, atol=1e-12)
    np.testing.assert_allclose(ring.equilibrium(q), h, rtol=1e-12)
    model = ring.linear_model(5.0, h)
    dx = np.zeros(14)
    dx[[2, 9]] = 1e-4
    nonlinear = ring.step(h + dx, q, 5.0) - h
    np.testing.assert_allclose(nonlinear, model.a @ dx, atol=1e-8)
    assert model.a[0, 1] == 0.0 and model.b[7 + 1, 0] > 0.0  # pump 1 feeds U_2 only


def test_ring_refuses_bad_input():
    from hdmpc.plants import TankRing, TankRingParams

    with pytest.raises(ValueError, match="units"):
        TankRing(units=0)
    with pytest.raises(ValueError, match="params"):
        TankRing(units=3, params=TankRingParams.from_fourtank(4))
    ring = TankRing(units=3)
    with pytest.raises(ValueError, match="h_m"):
        ring.step(np.full(5, 0.5), np.ones(3), 5.0)
    with pytest.raises(ValueError, match="lower_m"):
        ring.steady_state([0.5, 0.5])
    with pytest.raises(ValueError, match="setpoint"):
        ring.steady_state([0.5, 0.5, -0.1])


def test_the_rings_models_share_one_read_only_output_map():
    ring = TankRing(5)
    linear, nonlinear = ring.linear_model(5.0), ring.nonlinear_model(5.0)
    assert linear.c is nonlinear.c is ring.output_map
    np.testing.assert_array_equal(linear.c, np.eye(10))
    with pytest.raises(ValueError, match="read-only"):
        linear.c[0, 0] = 2.0
