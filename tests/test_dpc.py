"""Output-feedback DPC (spec chapter 3): the design's sets, the closed loop, the messages, the
four-truck example and its command line."""

import csv
import json
import os

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from hdmpc.benchmarks.trucks import TrucksExperiment, run_trucks, trucks_design
from hdmpc.controllers.dpc import DpcController, DpcDesign, DpcTuning, place_poles
from hdmpc.models import LinearModel, PartitionedModel, Subsystem
from hdmpc.plants import Trucks, TrucksParams
from hdmpc.sets import DEFAULT_TOL, Polytope

TOL = DEFAULT_TOL
"""The set toolbox builds hulls and removes redundancy to DEFAULT_TOL (1e-7, a distance: its
rows have unit norm), so the inclusions below hold to that and no better (measured: the RPI
inequalities of the trucks' Z_i hold to 1.1e-8)."""


# ---------------------------------------------------------------- pole placement


@given(
    st.lists(st.floats(-2, 2), min_size=4, max_size=4),
    st.lists(st.floats(-2, 2), min_size=2, max_size=2),
    st.lists(st.floats(-0.9, 0.9), min_size=2, max_size=2),
)
@example([2.0, 0.125, 0.0, 2.0], [1.0, 0.25], [0.0, 0.0])
def test_place_poles_puts_the_eigenvalues_where_asked(a, b, poles):
    """The characteristic polynomial s² − tr(M) s + det(M) of M = A − BK is the one asked for.
    Not the eigenvalues themselves: a repeated pole makes M defective, and eig then errs by
    √(round-off) (1.9e-6 for the pinned double pole at 0, drawn by a seed sweep)."""
    a_, b_ = np.array(a).reshape(2, 2), np.array(b).reshape(2, 1)
    ctrb = np.hstack([b_, a_ @ b_])
    if abs(np.linalg.det(ctrb)) < 1e-3:
        return  # near-uncontrollable: ill-posed, rejected separately
    m = a_ - b_ @ place_poles(a_, b_, poles)
    rounding = 1e-12 * (1.0 + np.abs(m).max()) ** 2
    np.testing.assert_allclose([np.trace(m), np.linalg.det(m)], [sum(poles), np.prod(poles)],
                               rtol=0, atol=rounding)


def test_place_poles_three_states_complex_pair():
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.2, -0.5, 1.1]])
    b = np.array([[0.0], [0.0], [1.0]])
    poles = [0.3 + 0.2j, 0.3 - 0.2j, -0.1]
    got = np.sort_complex(np.linalg.eigvals(a - b @ place_poles(a, b, poles)))
    np.testing.assert_allclose(got, np.sort_complex(np.array(poles)), atol=1e-9)


@pytest.mark.parametrize(
    ("a", "b", "poles", "match"),
    [
        (np.eye(2), np.ones((2, 2)), [0.1, 0.2], "b: pole placement needs a single input"),
        (np.eye(2), np.ones((2, 1)), [0.1, 0.2], r"\(a, b\): not controllable"),
        (np.eye(2), np.array([[0.0], [1.0]]), [0.1], "poles: expected 2 poles"),
        (np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.0], [1.0]]), [0.1j, 0.2], "conjugate pairs"),
    ],
)
def test_place_poles_rejects_what_it_cannot_do(a, b, poles, match):
    with pytest.raises(ValueError, match=match):
        place_poles(a, b, poles)


# ---------------------------------------------------------------- four trucks


@pytest.fixture(scope="module")
def trucks_run():
    return run_trucks()


@pytest.fixture(scope="module")
def design(trucks_run):
    return trucks_run.design


def test_trucks_inputs_within_limits_at_every_sample(trucks_run):
    u_max = np.array(TrucksParams().u_max)
    assert (np.abs(trucks_run.u) <= u_max + 1e-9).all()
    assert u_max.tolist() == [0.5, 0.5, 0.5, 1.0]  # spec section 3.5
    assert np.abs(trucks_run.u).max(axis=0)[0] > 0.4  # the limit is active, not trivially met


def _members(poly, points):
    return [bool(poly.contains(p)) for p in points]


def test_trucks_set_memberships_at_every_sample(trucks_run):
    r = trucks_run
    for loc, sub in zip(r.design.locals, r.design.partition.subsystems):
        xs = list(sub.states)
        assert all(_members(loc.sigma, r.x[:, xs] - r.xbar[:, xs])), f"x − x̄ ∉ Σ of {loc.name}"
        assert all(_members(loc.z, r.xbar[:, xs] - r.x_hat[:, xs])), f"x̄ − x̂ ∉ Z of {loc.name}"
        assert all(_members(loc.e, r.x_hat[:, xs] - r.x_ref[:, xs])), f"x̂ − x̃ ∉ E of {loc.name}"
    assert r.checks.passed


def test_trucks_converge_to_the_origin(trucks_run):
    start = np.linalg.norm(trucks_run.x[0])
    assert start > 9.0  # four trucks 5 m away
    assert trucks_run.checks.final_state_norm < 1e-3
    assert trucks_run.report.events == {"infeasible": 0, "shifted_plan": 0, "auxiliary_law": 0}


def test_trucks_control_law_and_reference_update(trucks_run):
    r = trucks_run
    for loc, sub in zip(r.design.locals, r.design.partition.subsystems):
        xs, us = list(sub.states), list(sub.inputs)
        expected = r.u_hat[:, us] + (r.xbar[:, xs] - r.x_hat[:, xs]) @ loc.k_aux.T  # (3.16)
        np.testing.assert_allclose(r.u[:, us], expected, atol=1e-12)


def test_observer_error_follows_a_plus_lc(trucks_run):
    """σ⁺ = (A + L C) σ + B_off u: the observer (3.3) leaves out only B's off-diagonal blocks."""
    r, d = trucks_run, trucks_run.design
    f = d.collective("observer")
    b_off = Trucks().model.b - np.kron(np.eye(4), np.ones((2, 1))) * Trucks().model.b
    sigma = r.x - r.xbar
    np.testing.assert_allclose(sigma[1:], sigma[:-1] @ f.T + r.u[:-1] @ b_off.T, atol=1e-10)


# ---------------------------------------------------------------- the designed sets


def _w_support(design, i, dirs):
    """h_{W_i}(d) = Σ_j h_{𝓔_j}(A_ijᵀ d) + h_{Σ_i}(−(L_i C_i)ᵀ d) (below eq. 3.4)."""
    loc = design.locals[i]
    h = loc.sigma.support(dirs @ (-loc.l_obs @ loc.c))
    for other in design.locals:
        if other.name in loc.couplings:
            h = h + other.deviation.support(dirs @ loc.couplings[other.name])
    return h


def _block(design, m, i, j):
    si, sj = design.partition.subsystems[i], design.partition.subsystems[j]
    return m[np.ix_(si.states, sj.states)]


def _check_sets(design):
    part = design.partition
    f_obs, f_ctrl = design.collective("observer"), design.collective("controller")
    for i, loc in enumerate(design.locals):
        # E_i ⊕ Z_i ⊆ 𝓔_i (section 3.3)
        c, d = loc.deviation.A, loc.deviation.b
        assert (loc.e.support(c) + loc.z.support(c) <= d + TOL).all()
        # Z_i is RPI for (3.7): F_ii Z_i ⊕ W_i ⊆ Z_i
        c, d = loc.z.A, loc.z.b
        f_ii = loc.a + loc.b @ loc.k_aux
        assert (loc.z.support(c @ f_ii) + _w_support(design, i, c) <= d + TOL).all()
        # Π Σ_j invariant for σ⁺ = (A + L C) σ + B_off u (Assumption 1)
        c, d = loc.sigma.A, loc.sigma.b
        h = sum(other.sigma.support(c @ _block(design, f_obs, i, j))
                for j, other in enumerate(design.locals))
        b_rows = part.model.b[list(part.subsystems[i].states)]
        for j, other in enumerate(design.locals):
            if j != i and np.any(b_rows[:, list(part.subsystems[j].inputs)]):
                h = h + other.u_set.support(c @ b_rows[:, list(part.subsystems[j].inputs)])
        assert (h <= d + TOL).all()
        # Π X̂^F_j invariant for A + B K, inside X̂_i, K X̂^F_i ⊆ Û_i (Assumption 3 (iii)-(iv))
        c, d = loc.terminal.A, loc.terminal.b
        h = sum(other.terminal.support(c @ _block(design, f_ctrl, i, j))
                for j, other in enumerate(design.locals))
        assert (h <= d + TOL).all()
        if loc.u_hat is not None:
            assert (loc.terminal.support(loc.u_hat.A @ loc.k_aux) <= loc.u_hat.b + TOL).all()
            # Û_i ⊕ K_i Z_i ⊆ U_i (below 3.12)
            a_u, b_u = loc.u_set.A, loc.u_set.b
            assert (loc.u_hat.support(a_u) + loc.z.support(a_u @ loc.k_aux) <= b_u + TOL).all()
        if loc.x_hat is not None:
            assert (loc.terminal.support(loc.x_hat.A) <= loc.x_hat.b + TOL).all()
        # every set a neighbourhood of the origin
        for s in (loc.sigma, loc.deviation, loc.z, loc.e, loc.terminal):
            assert (s.b > 0).all()


def test_truck_sets_meet_the_inclusions_and_invariances(design):
    _check_sets(design)


def test_truck_terminal_weight_meets_3_18(design):
    f = design.collective("controller")
    n = f.shape[0]
    p, q = np.zeros((n, n)), np.zeros((n, n))
    for loc, sub in zip(design.locals, design.partition.subsystems):
        xs = np.ix_(sub.states, sub.states)
        p[xs], q[xs] = loc.p, loc.q + loc.k_aux.T @ loc.r @ loc.k_aux
    lhs = f.T @ p @ f - p + (1 + design.tuning.kappa) * q
    assert np.linalg.eigvalsh(0.5 * (lhs + lhs.T)).max() <= 1e-9 * np.abs(p).max()


def test_truck_gains_place_the_spec_poles(design):
    for loc in design.locals:
        for m in (loc.a + loc.b @ loc.k_aux, loc.a + loc.l_obs @ loc.c):
            np.testing.assert_allclose(np.sort(np.linalg.eigvals(m).real), [0.5, 0.6], atol=1e-9)


# ---------------------------------------------------------------- messages


def _receivers(design):
    return {loc.name: loc.receivers for loc in design.locals}


def _expected_counts(design, samples):
    """Per agent per sample, mean over the run: x̃_[0:N−1] once, then x̃_{t+N} and x̄_t each
    sample, to every receiver."""
    n_agents, N = len(design.locals), design.tuning.horizon
    floats = messages = 0
    for loc in design.locals:
        k = len(loc.receivers)
        floats += k * (N * loc.nx + samples * 2 * loc.nx)
        messages += k * (1 + samples * 2)
    return floats / (samples * n_agents), messages / (samples * n_agents)


def test_truck_messages_follow_the_algorithm(trucks_run):
    d = trucks_run.design
    assert _receivers(d) == {"truck1": ("truck2",), "truck2": ("truck1",), "truck3": ("truck4",),
                             "truck4": ("truck3",)}
    floats, messages = _expected_counts(d, len(trucks_run.t))
    assert trucks_run.report.floats == pytest.approx(floats, rel=1e-12)
    assert trucks_run.report.transmissions == pytest.approx(messages, rel=1e-12)


def test_neighbours_hold_exactly_the_references_sent(design):
    ctrl = DpcController(design)
    ctrl.start(np.tile([5.0, 0.0], 4))
    y = Trucks().measure(np.tile([5.0, 0.0], 4))
    for _ in range(3):
        ctrl.step(y)
    agents = {a.name: a for a in ctrl.agents}
    for a in ctrl.agents:
        # (3.17): the last reference sample is the last planned nominal state
        np.testing.assert_array_equal(a.reference[-1], a.plan[0][-1])
        for j in a.neighbour_refs:
            np.testing.assert_array_equal(np.array(a.neighbour_refs[j]), np.array(agents[j].reference))


# ---------------------------------------------------------------- a second, user-built system


def _three_masses(ts_s=0.1):
    """Three 1 kg masses in a chain (springs 1–2 and 2–3, 0.4 N/m), force u_i N, positions
    measured; forward-Euler model, so B is exactly block diagonal (the chapter's case)."""
    k = 0.4
    a_c = np.zeros((6, 6))
    for i in range(3):
        a_c[2 * i, 2 * i + 1] = 1.0
    for i, j in ((0, 1), (1, 2)):
        for me, other in ((i, j), (j, i)):
            a_c[2 * me + 1, 2 * me] -= k
            a_c[2 * me + 1, 2 * other] += k
    b_c = np.kron(np.eye(3), [[0.0], [1.0]])
    model = LinearModel(np.eye(6) + ts_s * a_c, ts_s * b_c, np.kron(np.eye(3), [[1.0, 0.0]]), ts_s)
    subs = tuple(Subsystem(f"m{i + 1}", states=(2 * i, 2 * i + 1), inputs=(i,), outputs=(i,))
                 for i in range(3))
    return PartitionedModel(model, subs)


MASSES_TUNING = DpcTuning(horizon=10, controller_poles=(0.6, 0.7), observer_poles=(0.5, 0.6),
                          contraction=0.8)


def _masses_sets():
    box = Polytope.from_box
    return dict(
        input_sets=[box([-2.0], [2.0])] * 3,
        sigma_bounds=[box([-0.01, -0.05], [0.01, 0.05])] * 3,
        deviation_shapes=[box([-0.5, -1.0], [0.5, 1.0])] * 3,
        state_sets=[box([-3.0, -3.0], [3.0, 3.0])] * 3,
    )


@pytest.fixture(scope="module")
def masses():
    part = _three_masses()
    return part, DpcDesign.build(part, **_masses_sets(), tuning=MASSES_TUNING)


def test_second_system_sets(masses):
    _, design = masses
    assert all(loc.x_hat is not None for loc in design.locals)
    # the middle mass's tube takes more of its neighbours' room: their 𝓔 scaling is active
    assert design.deviation_scalings[1] == pytest.approx(1.0)
    assert design.deviation_scalings[0] < 0.9 and design.deviation_scalings[2] < 0.9
    _check_sets(design)


def test_second_system_closed_loop(masses):
    part, design = masses
    xbar0 = np.array([0.4, 0.0, -0.2, 0.0, 0.3, 0.0])
    rng = np.random.default_rng(3)
    x = xbar0 + np.concatenate([rng.dirichlet(np.ones(len(v))) @ v
                                for v in (loc.sigma.vertices() for loc in design.locals)])
    ctrl = DpcController(design)
    ctrl.start(xbar0)
    samples, peak = 200, 0.0
    for _ in range(samples):
        u = ctrl.step(part.model.c @ x)
        snap = ctrl.last
        for loc, sub in zip(design.locals, part.subsystems):
            xs = list(sub.states)
            assert loc.sigma.contains(x[xs] - snap.xbar[xs])
            assert loc.z.contains(snap.xbar[xs] - snap.x_hat[xs])
            assert (np.abs(x[xs]) <= 3.0).all()
        assert (np.abs(u) <= 2.0 + 1e-9).all()
        peak = max(peak, np.abs(u).max())
        x = part.model.a @ x + part.model.b @ u
    assert peak > 1.8  # the input limit is nearly reached
    assert np.linalg.norm(x) < 1e-3 * np.linalg.norm(xbar0)
    assert ctrl.report().events["infeasible"] == 0
    # the middle mass has two receivers, the ends one each
    assert _receivers(design) == {"m1": ("m2",), "m2": ("m1", "m3"), "m3": ("m2",)}
    floats, messages = _expected_counts(design, samples)
    assert ctrl.report().floats == pytest.approx(floats, rel=1e-12)
    assert ctrl.report().transmissions == pytest.approx(messages, rel=1e-12)


def test_infeasible_start_falls_back_and_counts(masses):
    part, design = masses
    ctrl = DpcController(design)
    xbar0 = np.array([1.0, 0.0, -1.0, 0.0, 0.8, 0.0])
    ctrl.start(xbar0, np.zeros((design.tuning.horizon, 6)))  # x̄_0 − x̃_0 far outside 𝓔_i
    x = xbar0.copy()
    for _ in range(5):
        u = ctrl.step(part.model.c @ x)
        assert np.isfinite(u).all() and (np.abs(u) <= 2.0 + 1e-12).all()
        x = part.model.a @ x + part.model.b @ u
    events = ctrl.report().events
    assert events["infeasible"] >= 3 and events["auxiliary_law"] == 3  # one per agent at t = 0
    assert events["shifted_plan"] == events["infeasible"] - 3


# ---------------------------------------------------------------- bad input


def _box(n, r):
    return Polytope.from_box(-r * np.ones(n), r * np.ones(n))


def _build(**overrides):
    args = dict(partition=_three_masses(), **_masses_sets(), tuning=MASSES_TUNING)
    args.update(overrides)
    return DpcDesign.build(**args)


def test_build_helper_is_feasible():
    assert len(_build().locals) == 3  # so each failure below is the override's


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        ({"input_sets": [_box(1, 2.0)] * 2}, TypeError, "input_sets"),
        ({"sigma_bounds": [_box(3, 0.02)] * 3}, ValueError, "sigma_bounds: the set of m1 has dimension 3"),
        ({"deviation_shapes": _box(2, 0.5)}, TypeError, "deviation_shapes"),
        ({"partition": "model"}, TypeError, "partition"),
        ({"tuning": {"horizon": 5}}, TypeError, "tuning"),
        ({"input_sets": [_box(1, 1e-3)] * 3}, ValueError, "set-scaling LP"),
        ({"gains": [(np.array([[0.5, 0.0]]), np.array([[-0.5], [-0.5]]))] * 3}, ValueError, "Assumption 2"),
        ({"tuning": DpcTuning(horizon=5, controller_poles=(0.7, 0.95))}, ValueError, "contraction"),
        ({"tuning": DpcTuning(horizon=5, controller_poles=(0.5, 0.6), contraction=0.9)}, ValueError,
         "Assumption 3 \\(v\\)"),
        ({"sigma_bounds": [_box(2, 0.2)] * 3}, ValueError, "Assumption 4"),
    ],
)
def test_design_rejects_bad_input_naming_it(overrides, error, match):
    with pytest.raises(error, match=match):
        _build(**overrides)


def test_continuous_model_rejected():
    part = _three_masses()
    cont = PartitionedModel(LinearModel(part.model.a, part.model.b, part.model.c), part.subsystems)
    with pytest.raises(ValueError, match="partition: expected a discrete model"):
        _build(partition=cont)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"horizon": 0}, "horizon"), ({"theta": 1.0}, "theta"),
     ({"observer_poles": (1.2, 0.5)}, "observer_poles"), ({"kappa": -1.0}, "kappa")],
)
def test_tuning_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DpcTuning(**kwargs)


def test_controller_rejects_bad_use(masses):
    _, design = masses
    with pytest.raises(TypeError, match="design"):
        DpcController("design")
    ctrl = DpcController(design)
    with pytest.raises(ValueError, match="start"):
        ctrl.step(np.zeros(3))
    with pytest.raises(ValueError, match="xbar0"):
        ctrl.start(np.zeros(5))
    ctrl.start(np.zeros(6))
    with pytest.raises(ValueError, match="y"):
        ctrl.step(np.zeros(4))


def test_experiment_rejects_bad_values():
    with pytest.raises(ValueError, match="reference_decay"):
        TrucksExperiment(reference_decay=1.0)
    with pytest.raises(ValueError, match="sigma_box"):
        TrucksExperiment(sigma_box=(0.05, -0.1))
    with pytest.raises(ValueError, match="masses_kg"):
        trucks_design(TrucksParams(masses_kg=(3.0, 0.0, 3.0, 6.0)), TrucksExperiment())


# ---------------------------------------------------------------- command line


def test_cli_trucks_writes_the_contract(tmp_path, run_cli):
    out = tmp_path / "res"
    proc = run_cli("trucks", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "converged" in proc.stdout
    with open(out / "trucks.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "p1", "v1", "p2", "v2", "p3", "v3", "p4", "v4", "u1", "u2", "u3", "u4"]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (TrucksExperiment().n_samples, 13)
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.1, atol=1e-12)
    assert (np.abs(data[:, 9:12]) <= 0.5 + 1e-9).all() and (np.abs(data[:, 12]) <= 1.0 + 1e-9).all()
    res = json.loads((out / "results.json").read_text())
    checks = res["checks"]
    assert checks["inputs_within_limits"] and checks["observer_error_in_sigma"]
    assert checks["xbar_minus_xhat_in_z"] and checks["converged"] and checks["passed"]
    assert checks["final_state_norm"] < 1e-3
    for fig in ("sigma_sets.png", "tube_sets.png", "truck_inputs.png", "truck_states.png"):
        assert (out / fig).stat().st_size > 10_000


def test_cli_trucks_exit_1_when_a_check_fails(tmp_path, monkeypatch, capsys):
    """20 samples (2 s) cannot bring 5 m to 1e-3: the convergence check fails, visibly."""
    import hdmpc.benchmarks.trucks as trucks
    from hdmpc.cli import main

    short = TrucksExperiment(n_samples=20)
    monkeypatch.setattr(trucks, "run_trucks", lambda: run_trucks(short))
    assert main(["trucks", "--out", str(tmp_path), "--no-plots"]) == 1
    assert "NOT converged" in capsys.readouterr().out
    assert json.loads((tmp_path / "results.json").read_text())["checks"]["passed"] is False


# ---------------------------------------------------------------- a platoon of M trucks


@pytest.fixture(scope="module")
def platoon_run():
    """Six trucks: one spec block and half of the next (1–2, 3–4–5–6 linked), 300 samples."""
    return run_trucks(params=TrucksParams.platoon(6))


def test_platoon_repeats_the_spec_trucks():
    assert TrucksParams.platoon(4) == TrucksParams()  # the spec's example, field by field
    p = TrucksParams.platoon(9)
    assert p.masses_kg == (3.0, 2.0, 3.0, 6.0) * 2 + (3.0,)
    assert p.u_max == (0.5, 0.5, 0.5, 1.0) * 2 + (0.5,)
    assert p.links == ((0, 1, 0.5, 0.2), (2, 3, 1.0, 0.3), (3, 4, 1.0, 0.3), (4, 5, 0.5, 0.2),
                       (6, 7, 1.0, 0.3), (7, 8, 1.0, 0.3))  # no 2–3 or 6–7 link, as in the spec
    assert TrucksParams.platoon(1).links == ()
    with pytest.raises(ValueError, match="n_trucks"):
        TrucksParams.platoon(0)


def test_platoon_model_is_the_exact_zoh_of_the_chain():
    """The ZOH per group of linked trucks equals the ZOH of the whole platoon."""
    plant = Trucks(TrucksParams.platoon(8))
    whole = plant.continuous_model().discretize(0.1)
    np.testing.assert_allclose(plant.model.a, whole.a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(plant.model.b, whole.b, rtol=0, atol=1e-15)
    assert not plant.model.a[:4, 4:].any() and not plant.model.a[4:, :4].any()  # 2–3 not linked


@pytest.mark.parametrize(("params", "match"), [
    (TrucksParams(u_max=(0.5, 0.5, 0.5)), "u_max: expected 4 limits"),
    (TrucksParams(links=((0, 4, 1.0, 0.3),)), "links: expected two distinct trucks in 0..3"),
    (TrucksParams(links=((1, 1, 1.0, 0.3),)), "links"),
])
def test_trucks_reject_inconsistent_params(params, match):
    with pytest.raises(ValueError, match=match):
        Trucks(params)


def test_four_trucks_are_todays_run(trucks_run):
    """`hdmpc trucks` before the platoon: the same design and the same run, to round-off."""
    assert trucks_run.design.terminal_gamma == pytest.approx(1.1369636055850911, rel=1e-12)
    np.testing.assert_allclose(trucks_run.checks.max_abs_u, [0.4442, 0.4639, 0.4461, 0.8869], atol=5e-5)
    assert [len(loc.z.b) for loc in trucks_run.design.locals] == [80, 83, 84, 81]
    assert trucks_run.checks.final_state_norm == pytest.approx(1.22e-11, rel=0.01)


def test_platoon_design_meets_the_inclusions(platoon_run):
    design = platoon_run.design
    _check_sets(design)
    # the ZOH couples truck 3 to every truck of its chain 3–4–5–6, and to no other
    assert _receivers(design)["truck3"] == ("truck4", "truck5", "truck6")
    assert _receivers(design)["truck1"] == ("truck2",)


def test_platoon_checks_pass(platoon_run):
    r = platoon_run
    assert r.checks.passed and r.checks.inputs_within_limits
    assert r.report.events == {"infeasible": 0, "shifted_plan": 0, "auxiliary_law": 0}
    for loc, sub in zip(r.design.locals, r.design.partition.subsystems):
        xs = list(sub.states)
        assert all(_members(loc.sigma, r.x[:, xs] - r.xbar[:, xs])), f"x − x̄ ∉ Σ of {loc.name}"
        assert all(_members(loc.z, r.xbar[:, xs] - r.x_hat[:, xs])), f"x̄ − x̂ ∉ Z of {loc.name}"
    floats, messages = _expected_counts(r.design, len(r.t))
    assert r.report.floats == pytest.approx(floats, rel=1e-12)
    assert r.report.transmissions == pytest.approx(messages, rel=1e-12)


def test_coupled_blocks_and_graph_match_the_pairwise_definition():
    """`coupled_blocks` and `CouplingGraph` read the nonzero pattern; the same as testing every pair."""
    from hdmpc.models import CouplingGraph, coupled_blocks

    rng = np.random.default_rng(5)
    for _ in range(50):
        nx, nu = int(rng.integers(1, 9)), int(rng.integers(0, 5))
        model = LinearModel(rng.normal(size=(nx, nx)) * (rng.random((nx, nx)) < 0.3),
                            rng.normal(size=(nx, nu)) * (rng.random((nx, nu)) < 0.3), np.eye(nx), 1.0)
        k = int(rng.integers(1, nx + 1))
        owner = rng.permutation(np.concatenate([np.arange(k), rng.integers(0, k, nx - k)]))
        u_owner = rng.integers(0, k, nu)
        subs = tuple(Subsystem(f"s{i}", states=tuple(np.flatnonzero(owner == i).tolist()),
                               inputs=tuple(np.flatnonzero(u_owner == i).tolist())) for i in range(k))
        part = PartitionedModel(model, subs, coupling_tol=float(rng.choice([0.0, 0.5])))
        tol = part.coupling_tol
        pairs = {m: [(i, j) for i in range(k) for j in range(k) if i != j
                     and (np.abs(getattr(part, f"{m}_block")(i, j)) > tol).any()] for m in ("a", "b")}
        assert coupled_blocks(part, "a", tol) == pairs["a"] and coupled_blocks(part, "b", tol) == pairs["b"]
        links = CouplingGraph(part).links
        assert list(links) == [(f"s{i}", f"s{j}") for i, j in sorted(set(pairs["a"]) | set(pairs["b"]))]
        for (t, s), link in links.items():
            np.testing.assert_array_equal(link.a, part.a_block(t, s))
            np.testing.assert_array_equal(link.b, part.b_block(t, s))
            assert link.through_states == ((int(t[1:]), int(s[1:])) in pairs["a"])
            assert link.through_inputs == ((int(t[1:]), int(s[1:])) in pairs["b"])


def test_truck_figures_draw_at_most_four_trucks(platoon_run, tmp_path):
    from hdmpc.plots import _shown_trucks, plot_trucks

    assert _shown_trucks(4) == ([0, 1, 2, 3], "")
    assert _shown_trucks(1000) == ([0, 333, 666, 999], " — trucks 1, 334, 667, 1000 of 1000")
    assert _shown_trucks(1)[0] == [0]
    for path in plot_trucks(platoon_run, str(tmp_path)):
        assert os.path.getsize(path) > 10_000


def test_cli_trucks_platoon(tmp_path, run_cli):
    out = tmp_path / "res"
    proc = run_cli("trucks", "--trucks", "6", "--samples", "300", "--out", str(out), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "6 trucks" in proc.stdout and "ms per sample" in proc.stdout and "s off-line" in proc.stdout
    res = json.loads((out / "results.json").read_text())
    assert res["trucks"] == 6 and res["design_s"] > 0 and res["per_sample_s"] > 0
    assert res["checks"]["passed"]
    with open(out / "trucks.csv") as fh:
        head = next(csv.reader(fh))
    assert head[-1] == "u6" and len(head) == 1 + 3 * 6


@pytest.mark.parametrize("args", [("--trucks", "0"), ("--trucks", "x"), ("--trucks", "2.5"),
                                  ("--trucks", "-4"), ("--samples", "0"), ("--samples", "1e3")])
def test_cli_trucks_bad_arguments_exit_2(args, tmp_path, capsys):
    from hdmpc.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["trucks", *args, "--out", str(tmp_path), "--no-plots"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hdmpc: {args[0]}: expected an integer") and "\n" not in err
