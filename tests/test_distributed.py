"""The distributed schemes: properties of the algorithms and their measured communication."""

import numpy as np
import pytest

from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design
from hdmpc.controllers import CooperativeGame, MpcTuning, SensitivityDrivenDmpcKf
from hdmpc.plants import FourTank

EXP = FourTankExperiment(n_samples=300, index_window_s=(0.0, 1500.0))


def _setpoints():
    s = EXP.setpoints()
    s[100:200] = (0.3, 0.3)
    s[200:] = (0.5, 0.75)
    return s


def _run(controller, on_sample=None):
    plant = FourTank()
    h = np.array(plant.params.h0_m)
    inputs = []
    for k, s in enumerate(_setpoints()):
        q = controller.step(h, s)
        if on_sample is not None:
            on_sample(k, controller)
        inputs.append(q)
        h = plant.step(h, q, EXP.ts_s)
    return np.array(inputs)


def _game(**kwargs):
    plant = FourTank()
    return CooperativeGame(fourtank_design(plant.params, EXP.ts_s), MpcTuning(), **kwargs)


@pytest.mark.parametrize("option_set", ["3x3", "2x2"])
def test_cooperative_game_never_chooses_worse_than_the_shifted_plans(option_set):
    checked = []

    def check(_, ctrl):
        table = ctrl.agents[0].last_table
        np.testing.assert_array_equal(table, ctrl.agents[1].last_table)  # both decide alike
        assert table.min() <= table[0, 0]  # (shifted, shifted) is option (0, 0)
        lead = ctrl.agents[0]
        picked = [i for i, opt in enumerate(lead.edge_options[0]) if opt is lead.plan]
        assert picked, "the applied plan is one of the options"
        checked.append(table.min())

    u = _run(_game(option_set=option_set), check)
    assert len(checked) == len(u) and np.isfinite(u).all()


def test_cooperative_game_communication_matches_its_message_pattern():
    n = MpcTuning().horizon
    ctrl = _game()
    _run(ctrl)
    report = ctrl.report()
    # per agent per sample: d̂ (2) + own optimum and wish for the neighbour (2N) + 9 costs
    assert report.floats == 2 + 2 * n + 9
    assert report.transmissions == 3
    assert report.qps_per_step == 4
    small = _game(option_set="2x2")
    _run(small)
    assert small.report().floats == 2 + n + 4 and small.report().qps_per_step == 2


def test_cooperative_game_agents_in_threads_give_the_same_inputs():
    sequential = _run(_game())
    threaded = _run(_game(threads=True))
    np.testing.assert_array_equal(threaded, sequential)


def test_sensitivity_driven_agents_in_threads_give_the_same_inputs():
    design = fourtank_design(FourTank().params, EXP.ts_s)
    sequential = _run(SensitivityDrivenDmpcKf(design, MpcTuning(horizon=8)))
    threaded = _run(SensitivityDrivenDmpcKf(design, MpcTuning(horizon=8), threads=True))
    np.testing.assert_array_equal(threaded, sequential)


def test_cooperative_game_refuses_an_unknown_option_set():
    with pytest.raises(ValueError, match="option_set"):
        _game(option_set="4x4")


def _centralized_problem(ctrl, design, horizon, control_horizon=None):
    """The centralized regulation QP (its weights and terminal weight) at the agents' own
    estimates and targets: the optimum the iterative schemes must reach."""
    from hdmpc import MpcProblem

    tuning = MpcTuning(horizon=horizon, control_horizon=control_horizon)
    q, r = tuning.weights(design)
    nx, nu = design.model.nx, design.model.nu
    x0, d, x_s, u_s = np.zeros(nx), np.zeros(nx), np.zeros(nx), np.zeros(nu)
    for a in ctrl.agents:
        idx, inp = a.view.states, a.view.inputs
        np.testing.assert_array_equal(a.cost.q, q[np.ix_(idx, idx)])  # same weights
        x0[idx], d[idx], x_s[idx], u_s[inp] = a.x_hat, a.d_hat, a.x_s, a.u_s
    (x_lo, x_hi), u_b = design.deviation_bounds()
    prob = MpcProblem(design.model, horizon, q, r, (x_lo, x_hi), u_b, p=tuning.terminal_weight(design),
                      form="condensed", solver="active-set", control_horizon=control_horizon)
    return prob.solve(x0, x_ref=x_s, u_ref=u_s, c=d)


@pytest.mark.parametrize("scheme", ["sd-dmpc-kf", "serial"])
@pytest.mark.parametrize("h", [(0.65, 0.66, 0.65, 0.66), (0.40, 0.90, 0.30, 1.20)])
def test_iterative_schemes_converge_to_the_centralized_optimum(scheme, h):
    """The per-sample gap to the centralized regulation plan shrinks with the iterations."""
    from hdmpc.controllers import CONTROLLERS

    design = fourtank_design(FourTank().params, EXP.ts_s)
    gaps = []
    for iterations in (1, 5, 25, 400):
        ctrl = CONTROLLERS[scheme](design, MpcTuning(), max_iterations=iterations, tolerance=1e-12)
        ctrl.step(np.array(h), np.array([0.5, 0.75]))
        reference = _centralized_problem(ctrl, design, MpcTuning().horizon)
        plans = np.zeros_like(reference.inputs)
        for a in ctrl.agents:
            plans[:, a.view.inputs] = a.plan
        gaps.append(float(np.abs(plans - reference.inputs).max()))
    assert gaps[-1] < 1e-6, gaps
    assert gaps[0] > gaps[1] > gaps[2] > gaps[3], gaps


@pytest.mark.parametrize("h", [(0.65, 0.66, 0.65, 0.66), (0.40, 0.90, 0.30, 1.20)])
def test_sd_dmpc_reaches_the_centralized_optimum_at_the_table_horizon(h):
    """The same at Table 2.2's N = 100 with the default control horizon (N_c = 3) and damping:
    the blocked centralized plan is reached (the damping 0.5 of the first build limit-cycled
    here)."""
    design = fourtank_design(FourTank().params, EXP.ts_s)
    tuning = SensitivityDrivenDmpcKf.default_tuning()
    gaps = []
    for iterations in (1, 10, 300):
        ctrl = SensitivityDrivenDmpcKf(design, tuning, max_iterations=iterations, tolerance=1e-12)
        ctrl.step(np.array(h), np.array([0.5, 0.75]))
        reference = _centralized_problem(ctrl, design, tuning.horizon, tuning.control_horizon)
        plans = np.zeros_like(reference.inputs)
        for a in ctrl.agents:
            plans[:, a.view.inputs] = a.plan
        gaps.append(float(np.abs(plans - reference.inputs).max()))
    assert gaps[-1] < 1e-6, gaps
    assert gaps[0] > gaps[1] > gaps[2], gaps


@pytest.mark.parametrize("scheme", ["sd-dmpc-kf", "serial"])
def test_iterative_schemes_reach_the_centralized_index_in_closed_loop(scheme):
    """The issue's acceptance run: N = 5, 200 iterations, J within 1 % of centralized-regulation."""
    from hdmpc.benchmarks.fourtank import run_benchmark

    result = run_benchmark(["centralized-regulation", scheme], horizon=5, max_iterations=200)
    j_central, j_scheme = (result.runs[n].J for n in ("centralized-regulation", scheme))
    assert abs(j_scheme - j_central) <= 0.01 * j_central


def test_serial_communication_matches_its_message_pattern():
    from hdmpc.controllers import SerialDmpc

    design = fourtank_design(FourTank().params, EXP.ts_s)
    n = 5
    ctrl = SerialDmpc(design, MpcTuning(horizon=n), max_iterations=6)
    _run(ctrl)
    s = np.array(ctrl.iterations)
    report = ctrl.report()
    # per agent per sample: d̂ (2), then per outer iteration one iterate (U_i, v_i, dx_iN): 2N + 2
    assert report.floats == pytest.approx(np.mean(2 + s * (2 * n + 2)))
    assert report.transmissions == pytest.approx(np.mean(1 + s))
    assert report.qps_per_step == pytest.approx(np.mean(2 * s))


def test_sd_dmpc_communication_matches_its_message_pattern():
    from hdmpc.controllers import SensitivityDrivenDmpc

    design = fourtank_design(FourTank().params, EXP.ts_s)
    n = 5
    ctrl = SensitivityDrivenDmpc(design, MpcTuning(horizon=n), max_iterations=8)
    _run(ctrl)
    p = np.array(ctrl.iterations)
    assert (p >= 1).all() and (p <= 8).all()
    report = ctrl.report()
    # per agent per sample: start plan and terminal deviation (N + 2), then per iteration a
    # sensitivity (N) and the new plan, terminal deviation and step (N + 3); no d̂ (sd-dmpc has no
    # disturbance model, so it reports none)
    assert report.floats == pytest.approx(np.mean(n + 2 + p * (2 * n + 3)))
    assert report.transmissions == pytest.approx(np.mean(1 + 2 * p))
    assert report.qps_per_step == pytest.approx(np.mean(2 * p))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_iterations": 0}, "max_iterations"),
        ({"damping": 1.5}, "damping"),
        ({"tolerance": -1.0}, "tolerance"),
    ],
)
def test_sd_dmpc_refuses_bad_configuration(kwargs, match):
    from hdmpc.controllers import SensitivityDrivenDmpc

    design = fourtank_design(FourTank().params, EXP.ts_s)
    with pytest.raises(ValueError, match=match):
        SensitivityDrivenDmpc(design, MpcTuning(), **kwargs)


def _bargaining_records():
    from hdmpc.controllers import BargainingGame

    records = []

    def record(_, ctrl):
        lead, other = ctrl.agents
        records.append((lead.last, other.last, lead.bargaining))

    ctrl = BargainingGame(fourtank_design(FourTank().params, EXP.ts_s), MpcTuning())
    _run(ctrl, record)
    return ctrl, records


def test_bargaining_agents_agree_and_cooperate_only_when_both_gain():
    ctrl, records = _bargaining_records()
    cooperated = 0
    for (u, _, d, costs, _), (u_other, *_), _ in records:
        if u is None:
            assert u_other is None
            continue
        np.testing.assert_array_equal(u, u_other)  # both agents solved the same problem alike
        if all(j < dk for j, dk in zip(costs, d)):
            cooperated += 1
            assert all(j <= dk for j, dk in zip(costs, d))
    assert cooperated == ctrl.agents[0].cooperated > len(records) // 2


def test_bargaining_solution_satisfies_the_kkt_conditions_of_the_log_sum_problem():
    _, records = _bargaining_records()
    checked = 0
    for (u, models, d, costs, status), _, nbs in records:
        if u is None or status != "solved":
            continue
        lo, hi = nbs.lo, nbs.hi
        terms = [(2 * h @ u + g) / (dk - jk) for (h, g, _), dk, jk in zip(models, d, costs)]
        grad = sum(terms)  # ∇ of −Σ log(d_k − J_k)
        scale = max(np.abs(t).max() for t in terms)
        # The barrier method ends at μ = 1e-11: stationarity residuals up to 1.9e-6 of the largest
        # term (measured over the run; Clarabel's conic form left 3e-4), bounded by 1e-5.
        tol = 1e-5 * scale
        # A central point stops ~μ/|∂| short of an active bound: a bound counts as active within 1e-6.
        near = 1e-6
        inside = (u > lo + near) & (u < hi - near)
        assert np.abs(grad[inside]).max(initial=0.0) <= tol
        assert (grad[u >= hi - near] <= tol).all()  # pushing up is blocked by the upper bound
        assert (grad[u <= lo + near] >= -tol).all()
        checked += 1
    assert checked > len(records) // 4


def test_bargaining_communication_matches_its_message_pattern():
    ctrl, records = _bargaining_records()
    n = MpcTuning().horizon
    size = 2 * n
    report = ctrl.report()
    # per agent per sample: d̂ (2) + best reply (N) + cost gradient (2N) + constant (1); the
    # Hessian's upper triangle once, on the first sample
    expected = 2 + n + size + 1 + size * (size + 1) / 2 / len(records)
    assert report.floats == pytest.approx(expected)
    assert report.transmissions == 2


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"penalty": 0.0}, "penalty"), ({"max_iterations": 0}, "max_iterations")]
)
def test_serial_refuses_bad_configuration(kwargs, match):
    from hdmpc.controllers import SerialDmpc

    design = fourtank_design(FourTank().params, EXP.ts_s)
    with pytest.raises(ValueError, match=match):
        SerialDmpc(design, MpcTuning(), **kwargs)


@pytest.mark.parametrize(("name", "printed"),
                         [("serial", 20.45), ("admm", 20.45)])
def test_four_tank_rows_keep_their_index_on_the_m_agent_path(name, printed):
    """The four-tank is the M = 2 case of the general schemes: the two-agent code's J (serial;
    measured before the generalisation) to the printed digits, and ADMM's. (The cooperative
    game's inputs also equalled the two-agent code's, to 3e-14, until its terminal weights were
    changed on purpose: issue 10's chattering.)"""
    from hdmpc.benchmarks.fourtank import run_controller

    assert round(run_controller(name).J, 2) == printed
