"""Nonlinear models (`models.NonlinearModel`, the native tank ring) and the real-time-iteration
nonlinear MPC (`centralized-nmpc`)."""

import json
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hdmpc.benchmarks.fourtank import FourTankExperiment, run_controller
from hdmpc.controllers import CONTROLLERS, MpcTuning, PlantDesign
from hdmpc.models import NonlinearModel
from hdmpc.plants import FourTank, FourTankParams

# -- a user's plant: two masses on hardening springs (N, m, s), forces as inputs ---------------

K1, K3, DAMPING = 1.0, 4.0, 0.2
U_MAX = 2.0


def springs(x, u):
    p1, p2, v1, v2 = x
    s1 = K1 * p1 + K3 * p1**3
    s12 = K1 * (p2 - p1) + K3 * (p2 - p1) ** 3
    return np.array([v1, v2, -s1 + s12 - DAMPING * v1 + u[0], -s12 - DAMPING * v2 + u[1]])


def springs_jacobian(x, u):
    p1, p2 = x[0], x[1]
    d1, d12 = K1 + 3 * K3 * p1**2, K1 + 3 * K3 * (p2 - p1) ** 2
    fx = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-d1 - d12, d12, -DAMPING, 0], [d12, -d12, 0, -DAMPING]])
    return fx, np.array([[0, 0], [0, 0], [1, 0], [0, 1.0]])


def springs_design(model: NonlinearModel) -> PlantDesign:
    return PlantDesign(model=model, x_op=np.zeros(4), u_op=np.zeros(2), x_min=np.full(4, -3.0),
                       x_max=np.full(4, 3.0), u_min=np.full(2, -U_MAX), u_max=np.full(2, U_MAX),
                       tracked=np.eye(4)[:2])


SPRINGS = NonlinearModel(springs, nx=4, nu=2, ts_s=0.2, jacobian=springs_jacobian, substeps=4)


def closed_loop(ctrl, model, x0, setpoint, samples, force=(0.0, 0.0)):
    force = np.asarray(force)
    x, cost, inputs = np.array(x0, dtype=float), 0.0, []
    for _ in range(samples):
        u = ctrl.step(x, setpoint)
        inputs.append(u)
        cost += float((x[:2] - setpoint) @ (x[:2] - setpoint) + 0.01 * u @ u)
        x = model.step(x, u + force)
    return x, cost, np.array(inputs)


# -- the model class ------------------------------------------------------------------------------

def test_central_differences_match_the_analytic_jacobian():
    fd = NonlinearModel(springs, nx=4, nu=2, ts_s=0.2)
    x, u = np.array([0.3, -0.2, 0.1, 0.4]), np.array([0.5, -0.3])
    for ours, exact in zip(fd.jacobians(x, u), SPRINGS.jacobians(x, u)):
        assert np.abs(ours - exact).max() < 1e-8


def test_rk4_sensitivities_are_the_derivatives_of_the_step():
    x, u = np.array([0.8, -0.5, 0.3, -0.1]), np.array([1.0, -0.7])
    _, a, b = SPRINGS.step_sensitivities(x, u)
    h = 1e-6
    for j in range(4):
        e = np.eye(4)[j] * h
        assert np.abs((SPRINGS.step(x + e, u) - SPRINGS.step(x - e, u)) / (2 * h) - a[:, j]).max() < 1e-8
    for j in range(2):
        e = np.eye(2)[j] * h
        assert np.abs((SPRINGS.step(x, u + e) - SPRINGS.step(x, u - e)) / (2 * h) - b[:, j]).max() < 1e-8


@pytest.mark.parametrize(("f", "match"), [
    (lambda x, u: np.zeros(3), r"f: expected shape \(4,\)"),
    (lambda x, u: np.full(4, np.nan), "f: returned NaN or inf"),
    (lambda x, u: 1 / 0, "f: raised ZeroDivisionError"),
    (lambda x, u: "fast", "f: expected an array of numbers"),
])
def test_a_bad_f_is_refused_by_name(f, match):
    model = NonlinearModel(f, nx=4, nu=2, ts_s=0.2)
    with pytest.raises(ValueError, match=match):
        model.step(np.zeros(4), np.zeros(2))


@pytest.mark.parametrize(("jacobian", "match"), [
    (lambda x, u: np.eye(4), r"jacobian: expected a pair"),
    (lambda x, u: (np.eye(3), np.zeros((4, 2))), r"jacobian: ∂f/∂x: expected shape \(4, 4\)"),
    (lambda x, u: (np.eye(4), np.full((4, 2), np.inf)), r"jacobian: ∂f/∂u: NaN or inf"),
    (lambda x, u: [][1], "jacobian: raised IndexError"),
])
def test_a_bad_jacobian_is_refused_by_name(jacobian, match):
    model = NonlinearModel(springs, nx=4, nu=2, ts_s=0.2, jacobian=jacobian)
    with pytest.raises(ValueError, match=match):
        model.step_sensitivities(np.zeros(4), np.zeros(2))


def test_bad_arguments_are_refused_by_name():
    with pytest.raises(TypeError, match="f: expected a callable"):
        NonlinearModel("springs", nx=4, nu=2, ts_s=0.2)
    with pytest.raises(TypeError, match="jacobian: expected a callable"):
        NonlinearModel(springs, nx=4, nu=2, ts_s=0.2, jacobian=np.eye(4))
    with pytest.raises(ValueError, match="ts_s"):
        NonlinearModel(springs, nx=4, nu=2, ts_s=0.0)
    with pytest.raises(ValueError, match="c: expected shape"):
        NonlinearModel(springs, nx=4, nu=2, ts_s=0.2, c=np.eye(3))


def test_a_discrete_model_steps_by_f_itself():
    model = NonlinearModel(lambda x, u: 0.5 * x + np.sin(u), nx=1, nu=1, ts_s=1.0, continuous=False)
    assert model.step([2.0], [0.0])[0] == 1.0
    _, a, b = model.step_sensitivities([2.0], [0.0])
    assert abs(a[0, 0] - 0.5) < 1e-9 and abs(b[0, 0] - 1.0) < 1e-9
    assert model.residual([2.0], [0.0])[0] == -1.0


def test_plant_design_checks_the_equilibrium_and_linearises_there():
    with pytest.raises(ValueError, match=r"x_op, u_op: not an equilibrium.*state 2"):
        springs_design(SPRINGS).__class__(
            model=SPRINGS, x_op=np.zeros(4), u_op=np.array([0.5, 0.0]), x_min=np.full(4, -3.0),
            x_max=np.full(4, 3.0), u_min=np.full(2, -2.0), u_max=np.full(2, 2.0), tracked=np.eye(4)[:2])
    design = springs_design(SPRINGS)
    assert design.nonlinear is SPRINGS
    fx, fu = springs_jacobian(np.zeros(4), np.zeros(2))
    # the ZOH of the Jacobians: e^{A ts} to first order is I + A ts
    assert np.abs(design.model.a - (np.eye(4) + 0.2 * fx)).max() < 0.05
    assert design.model.b.shape == fu.shape


@pytest.mark.parametrize("scheme", ["centralized-regulation", "centralized-tracking"])
def test_linear_schemes_run_on_a_nonlinear_design(scheme):
    design = springs_design(SPRINGS)
    ctrl = CONTROLLERS[scheme](design, MpcTuning(horizon=10))
    x, _, u = closed_loop(ctrl, SPRINGS, [0.3, -0.2, 0.0, 0.0], np.zeros(2), 60)
    assert np.abs(x).max() < 1e-2 and np.abs(u).max() <= U_MAX + 1e-9


# -- the four-tank's native model -----------------------------------------------------------------

P = FourTankParams()


def eq_2_1(h, q):
    """Spec eq. (2.1), written out here independently of the Rust core (h in m, q in m³/h)."""
    a1, a2, a3, a4 = P.outlet_m2
    ga, gb = P.gamma
    qa, qb = np.asarray(q) / 3600.0

    def out(a, level):
        return a * np.sqrt(2 * P.gravity_m_s2 * level)

    return np.array([-out(a1, h[0]) + out(a3, h[2]) + ga * qa, -out(a2, h[1]) + out(a4, h[3]) + gb * qb,
                     -out(a3, h[2]) + (1 - gb) * qb, -out(a4, h[3]) + (1 - ga) * qa]) / P.area_m2


levels = st.lists(st.floats(0.1, 1.35), min_size=4, max_size=4)
flows = st.lists(st.floats(0.0, 3.2), min_size=2, max_size=2)


@given(levels, flows)
def test_the_native_fourtank_is_eq_2_1_with_its_jacobians(h, q):
    native = FourTank(P).nonlinear_model(5.0)
    h, q = np.array(h), np.array(q)
    assert np.abs(native.derivative(h, q) - eq_2_1(h, q)).max() < 1e-15
    fd = NonlinearModel(eq_2_1, nx=4, nu=2, ts_s=5.0)
    for ours, numeric in zip(native.jacobians(h, q), fd.jacobians(h, q)):
        assert np.abs(ours - numeric).max() < 1e-8 * max(1.0, np.abs(ours).max())


@given(levels, flows)
def test_the_native_shooting_is_the_python_rk4_of_eq_2_1(h, q):
    native = FourTank(P).nonlinear_model(5.0)
    python = NonlinearModel(eq_2_1, nx=4, nu=2, ts_s=5.0, jacobian=native.jacobian, substeps=native.substeps)
    h, q = np.array(h), np.array(q)
    for ours, theirs in zip(native.step_sensitivities(h, q), python.step_sensitivities(h, q)):
        assert np.abs(ours - theirs).max() < 1e-12


def test_the_native_model_pickles_with_its_parameters():
    # Designs travel to Ray actors by pickle; the Rust ring inside is rebuilt from the parameters.
    native = FourTank(P).nonlinear_model(5.0)
    copy = pickle.loads(pickle.dumps(native))
    h, q = np.array([0.6, 0.7, 0.5, 0.8]), np.array([1.5, 2.5])
    assert copy.ts_s == native.ts_s and np.array_equal(copy.step(h, q), native.step(h, q))


def test_native_shooting_refuses_ragged_nodes():
    native = FourTank(P).nonlinear_model(5.0)
    with pytest.raises(ValueError, match="u: expected shape"):
        native.shoot(np.full((3, 4), 0.5), np.ones((2, 2)))


# -- centralized-nmpc -----------------------------------------------------------------------------

def test_nmpc_brings_the_springs_to_rest_within_the_limits_and_beats_the_linear_mpc():
    design, tuning = springs_design(SPRINGS), MpcTuning(horizon=15, r_scale=0.01)
    far = [1.2, -0.8, 0.0, 0.0]  # the hardening springs' force is 4x the linear one at 1 m
    x_n, cost_n, u_n = closed_loop(CONTROLLERS["centralized-nmpc"](design, tuning), SPRINGS, far,
                                   np.zeros(2), 80)
    _, cost_l, _ = closed_loop(CONTROLLERS["centralized-regulation"](design, tuning), SPRINGS, far,
                                 np.zeros(2), 80)
    assert np.abs(x_n).max() < 1e-4
    assert np.abs(u_n).max() <= U_MAX + 1e-9
    assert cost_n < 0.9 * cost_l


def test_nmpc_removes_a_constant_force_offset():
    design = springs_design(SPRINGS)
    ctrl = CONTROLLERS["centralized-nmpc"](design, MpcTuning(horizon=10))
    # held by forces inside the limits; at 0.5 m the cubic term equals the linear one
    setpoint = np.array([0.5, 0.4])
    x, _, _ = closed_loop(ctrl, SPRINGS, np.zeros(4), setpoint, 200, force=np.array([0.3, -0.2]))
    assert np.abs(x[:2] - setpoint).max() < 1e-5
    assert ctrl.targets_outside_bounds == 0


def test_nmpc_measuring_positions_only_removes_a_constant_force_offset():
    # y = (p1, p2): the state disturbance model is not detectable; "auto" picks another
    positions = NonlinearModel(springs, nx=4, nu=2, ts_s=0.2, c=np.eye(4)[:2], jacobian=springs_jacobian,
                               substeps=4)
    ctrl = CONTROLLERS["centralized-nmpc"](springs_design(positions), MpcTuning(horizon=10))
    assert ctrl.disturbance.kind != "state"
    setpoint, force, x = np.array([0.5, 0.4]), np.array([0.3, -0.2]), np.zeros(4)
    for _ in range(500):  # the output disturbance's estimate settles more slowly than the state one's
        x = positions.step(x, ctrl.step(positions.c @ x, setpoint) + force)
    assert np.abs(x[:2] - setpoint).max() < 1e-5


def test_nmpc_refuses_an_undetectable_disturbance_model_by_name():
    positions = NonlinearModel(springs, nx=4, nu=2, ts_s=0.2, c=np.eye(4)[:2], jacobian=springs_jacobian)
    with pytest.raises(ValueError, match="centralized: the disturbance model fails"):
        CONTROLLERS["centralized-nmpc"](springs_design(positions), MpcTuning(disturbance="state"))


def test_full_sqp_reaches_a_plan_that_closes_every_shooting_gap():
    design = springs_design(SPRINGS)
    ctrl = CONTROLLERS["centralized-nmpc"](design, MpcTuning(horizon=10), sqp_iterations=15)
    x0 = np.array([1.0, -0.6, 0.2, 0.0])
    ctrl.step(x0, np.zeros(2))
    plan_u, plan_x = ctrl._plan
    x = x0
    for k in range(10):
        x = SPRINGS.step(x, plan_u[k])
        assert np.abs(x - plan_x[k]).max() < 1e-8


def test_nmpc_needs_a_nonlinear_model_and_a_positive_iteration_count():
    design = springs_design(SPRINGS)
    linear = PlantDesign(design.model, design.x_op, design.u_op, design.x_min, design.x_max,
                         design.u_min, design.u_max, design.tracked)
    with pytest.raises(ValueError, match="centralized-nmpc needs a design built from a NonlinearModel"):
        CONTROLLERS["centralized-nmpc"](linear, MpcTuning())
    with pytest.raises(ValueError, match="sqp_iterations"):
        CONTROLLERS["centralized-nmpc"](design, MpcTuning(), sqp_iterations=0)


def test_fourtank_nmpc_row_tracks_the_first_phases():
    exp = FourTankExperiment(n_samples=900, index_window_s=(0.0, 4500.0))
    nmpc = run_controller("centralized-nmpc", exp)
    linear = run_controller("centralized-regulation", exp)
    assert nmpc.report.fallbacks == 0 and nmpc.spills() == 0
    assert abs(nmpc.h[-1, 0] - 0.30) < 1e-3 and abs(nmpc.h[-1, 1] - 0.30) < 1e-3
    # the same quality as the linear MPC's on the plant the linear model was made for
    assert nmpc.J < 1.1 * linear.J
    json.dumps(nmpc.summary())  # results.json's row (the counters were numpy integers once)
