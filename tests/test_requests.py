"""Bad requests: for any finite measurement and any finite set-point, reachable or not, every
controller returns an input inside its limits (checked on `step` itself, not behind a clip)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hdmpc.benchmarks.fourtank import fourtank_design
from hdmpc.controllers import CONTROLLERS
from hdmpc.models import AdmissibleTarget, steady_state_target
from hdmpc.plants import FourTank

PLANT = FourTank()
DESIGN = fourtank_design(PLANT.params, 5.0)
LEVEL = st.floats(0.0, 1.4)
SETPOINT = st.floats(-10.0, 10.0)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(levels=st.lists(st.tuples(LEVEL, LEVEL, LEVEL, LEVEL), min_size=3, max_size=3),
       setpoints=st.lists(st.tuples(SETPOINT, SETPOINT), min_size=3, max_size=3))
@pytest.mark.parametrize("name", [n for n, c in CONTROLLERS.items() if c.dynamic_coupling])
def test_every_controller_keeps_its_inputs_in_range(name, levels, setpoints):
    cls = CONTROLLERS[name]
    ctrl = cls(DESIGN, cls.default_tuning(5))
    lo, hi = PLANT.input_bounds()
    for h, s in zip(levels, setpoints):
        u = ctrl.step(np.array(h), np.array(s))
        assert np.isfinite(u).all()
        assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9), (name, h, s, u)


@pytest.mark.parametrize("name", ["sd-dmpc", "sd-dmpc-kf", "cooperative-game", "serial", "admm"])
def test_an_unreachable_setpoint_is_replaced_by_the_closest_admissible_steady_state(name):
    """The issue's request: (5.0, −3.0) m from h⁰. The distributed schemes' target layer takes the
    closest admissible steady state, and counts it."""
    cls = CONTROLLERS[name]
    ctrl = cls(DESIGN, cls.default_tuning(5))
    u = ctrl.step(np.array(PLANT.params.h0_m), np.array([5.0, -3.0]))
    lo, hi = PLANT.input_bounds()
    assert np.all(u >= lo) and np.all(u <= hi)
    assert ctrl.events()["unreachable_setpoints"] == 1
    x_s = ctrl.agents[0].x_s
    (x_lo, x_hi), _ = DESIGN.deviation_bounds()
    states = ctrl.agents[0].view.states
    assert np.all(x_s >= x_lo[states] - 1e-6) and np.all(x_s <= x_hi[states] + 1e-6)


def test_the_admissible_target_is_the_least_squares_steady_state_inside_the_limits():
    m = DESIGN.model
    (x_lo, x_hi), (u_lo, u_hi) = DESIGN.deviation_bounds()
    target = AdmissibleTarget(m.a, m.b, DESIGN.tracked, (x_lo, x_hi), (u_lo, u_hi))
    reachable = np.array([0.05, -0.05])
    found = target.solve(reachable)
    assert found is not None
    x_s, u_s = found
    np.testing.assert_allclose(DESIGN.tracked @ x_s, reachable, atol=1e-6)  # reached exactly
    np.testing.assert_allclose(x_s, m.a @ x_s + m.b @ u_s, atol=1e-8)  # a steady state
    found = target.solve(np.array([4.35, -3.65]))  # far outside
    assert found is not None
    x_s, u_s = found
    assert target.admissible(x_s, u_s, tol=1e-6)
    np.testing.assert_allclose(x_s, m.a @ x_s + m.b @ u_s, atol=1e-7)
    # No admissible steady state is closer: the same problem from many feasible points.
    rng = np.random.default_rng(0)
    best = float(np.sum((DESIGN.tracked @ x_s - np.array([4.35, -3.65])) ** 2))
    for _ in range(200):
        u = rng.uniform(u_lo, u_hi)
        x = np.linalg.solve(np.eye(4) - m.a, m.b @ u)
        if target.admissible(x, u):
            assert np.sum((DESIGN.tracked @ x - np.array([4.35, -3.65])) ** 2) >= best - 1e-6


def test_the_target_calculation_is_least_squares_inside_the_limits_and_the_qp_outside():
    m = DESIGN.model
    target = AdmissibleTarget(m.a, m.b, DESIGN.tracked, *DESIGN.deviation_bounds())
    d = np.array([1e-4, -2e-4, 0.0, 5e-5])
    x_s, u_s, outside = target.target(np.array([0.05, -0.05]), d)
    x_ls, u_ls, _ = steady_state_target(m.a, m.b, DESIGN.tracked, np.array([0.05, -0.05]), c=d)
    assert not outside
    np.testing.assert_allclose(x_s, x_ls, rtol=0, atol=1e-14)
    np.testing.assert_allclose(u_s, u_ls, rtol=0, atol=1e-14)
    far = np.array([4.35, -3.65])
    x_s, u_s, outside = target.target(far, d)
    assert outside
    x_qp, u_qp = target.solve(far, d)
    np.testing.assert_array_equal(x_s, x_qp)
    np.testing.assert_array_equal(u_s, u_qp)


@pytest.fixture(scope="module")
def truck_design():
    from hdmpc.benchmarks.trucks import TrucksExperiment, trucks_design
    from hdmpc.plants import TrucksParams

    return TrucksParams(), trucks_design(TrucksParams(), TrucksExperiment())


POSITIONS_M = st.lists(st.floats(-100.0, 100.0), min_size=4, max_size=4)


@settings(max_examples=10, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(start=st.lists(st.floats(-10.0, 10.0), min_size=8, max_size=8),
       measurements=st.lists(POSITIONS_M, min_size=1, max_size=4))
def test_dpc_keeps_every_truck_input_in_its_set_for_any_measurement(truck_design, start, measurements):
    """DPC (chapter 3) on the four trucks: positions far outside the tubes it was designed for
    (its problems then go infeasible and the agents fall back, counted) still give |u_i| ≤ u_max,i."""
    from hdmpc.controllers import DpcController

    params, design = truck_design
    ctrl = DpcController(design)
    ctrl.start(np.array(start))
    for y in measurements:
        u = ctrl.step(np.array(y))
        assert np.isfinite(u).all()
        assert np.all(np.abs(u) <= np.array(params.u_max) + 1e-9), u
