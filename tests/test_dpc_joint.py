"""DPC's regional constraints (3.13): rows of `models.JointConstraint` held on the true states
and the applied inputs, their constraint neighbours, Assumption 3 (ii), refusals, and the trucks'
--max-spread."""

import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from test_dpc import MASSES_TUNING, _masses_sets, _three_masses

from hdmpc.benchmarks.trucks import TrucksExperiment, max_spread, run_trucks, spread_rows
from hdmpc.controllers.dpc import DpcController, DpcDesign
from hdmpc.models import JointConstraint

D = 0.6
"""m: the rows |p1 − p3| ≤ D, p1 + p3 ≤ D of the three masses (m1 and m3 share no A_ij)."""
U1 = 1.4
"""The local input row −u1 ≤ U1 (from XBAR0 the free run reaches u1 = −1.61, its limit is 2)."""


def _rows():
    gx = np.zeros((3, 6))
    gx[0, [0, 4]] = (1.0, -1.0)
    gx[1, [0, 4]] = (-1.0, 1.0)
    gx[2, [0, 4]] = (1.0, 1.0)
    gu = np.zeros((1, 3))
    gu[0, 0] = -1.0
    return (JointConstraint(gx=gx, limit=[D, D, D]), JointConstraint(gu=gu, limit=[U1]))


@pytest.fixture(scope="module")
def joint_masses():
    part = _three_masses()
    return part, DpcDesign.build(part, **_masses_sets(), tuning=MASSES_TUNING, joint=_rows())


def _closed_loop(part, design, xbar0, samples=150, sigma0=None):
    """True states x and applied inputs u by sample, and the controller; x_0 = x̄_0 + σ_0 with σ_0
    given or drawn in Π Σ_i (seeded)."""
    if sigma0 is None:
        rng = np.random.default_rng(3)
        sigma0 = np.concatenate([rng.dirichlet(np.ones(len(v))) @ v
                                 for v in (loc.sigma.vertices() for loc in design.locals)])
    x = xbar0 + sigma0
    ctrl = DpcController(design)
    ctrl.start(xbar0)
    xs, us, nominal = [], [], []
    for _ in range(samples):
        u = ctrl.step(part.model.c @ x)
        xs.append(x)
        us.append(u)
        # every agent's rows on its plan: gx x̂_k + gu û_k + neighbours' references − limit, k < N
        nominal.append(max((
            float((a.plan[0][:-1] @ a.loc.joint.gx.T + a.plan[1] @ a.loc.joint.gu.T + a._joint_refs()
                   - a.loc.joint.limit).max()) for a in ctrl.agents if a.loc.joint is not None), default=0.0))
        x = part.model.a @ x + part.model.b @ u
    return np.array(xs), np.array(us), np.array(nominal), ctrl


XBAR0 = np.array([0.0, 0.3, 0.0, 0.0, 0.0, -0.3])


def test_rows_create_constraint_neighbours_without_a_dynamic_link(joint_masses):
    part, design = joint_masses
    assert not np.any(part.model.a[np.ix_([0, 1], [4, 5])])  # m1 and m3: no A_ij
    free = DpcDesign.build(part, **_masses_sets(), tuning=MASSES_TUNING)
    chain = {("m2", "m1"), ("m1", "m2"), ("m3", "m2"), ("m2", "m3")}
    assert set(free.edges) == chain and set(design.edges) == chain | {("m3", "m1"), ("m1", "m3")}
    by = {loc.name: loc for loc in design.locals}
    assert by["m1"].sources == ("m2", "m3") and by["m3"].sources == ("m1", "m2")
    assert by["m1"].receivers == ("m2", "m3") and by["m3"].receivers == ("m1", "m2")
    # the observer (3.3) reads dynamic neighbours' estimates only
    assert by["m1"].estimate_receivers == ("m2",) and by["m3"].estimate_receivers == ("m2",)
    assert by["m2"].joint is None and set(by["m1"].joint.reference) == {"m3"}
    assert by["m1"].joint.names == ("joint[0] row 0", "joint[0] row 1", "joint[0] row 2",
                                    "joint[1] row 0")
    ctrl = DpcController(design)
    ctrl.start(XBAR0)
    samples = 3
    for _ in range(samples):
        ctrl.step(part.model.c @ XBAR0)
    # x̃_[0:N−1] once and x̃_{t+N} per sample to every receiver, x̄_t to the estimate receivers
    N = design.tuning.horizon
    floats = sum(len(loc.receivers) * (N + samples) * loc.nx + len(loc.estimate_receivers) * samples * loc.nx
                 for loc in design.locals)
    assert ctrl.report().floats == pytest.approx(floats / (samples * 3), rel=1e-12)
    agents = {a.name: a for a in ctrl.agents}
    np.testing.assert_array_equal(np.array(agents["m1"].neighbour_refs["m3"]),
                                  np.array(agents["m3"].reference))


def test_tightening_is_the_support_of_the_tube_sets(joint_masses):
    """Below (3.13): x^[i] ∈ x̂ ⊕ Z_i ⊕ Σ_i, x^[j] ∈ x̃ ⊕ 𝓔_j ⊕ Σ_j, u^[i] = û + K_i z."""
    _, design = joint_masses
    by = {loc.name: loc for loc in design.locals}
    e = np.array([1.0, 0.0])
    for me, other in (("m1", "m3"), ("m3", "m1")):
        a, b = by[me], by[other]
        for row, (own, theirs) in enumerate(((1, -1), (-1, 1), (1, 1))):
            gi, gj = own * e, theirs * e
            expected = (a.z.support(gi) + a.sigma.support(gi) + b.deviation.support(gj) + b.sigma.support(gj))
            # rel 1e-6: the supports of H-polytopes are LPs solved to ~1e-8
            assert a.joint.tightening[row] == pytest.approx(expected, rel=1e-6)
            assert a.joint.limit[row] == pytest.approx(D - expected, rel=1e-6)
    m1 = by["m1"]
    assert m1.joint.tightening[3] == pytest.approx(m1.z.support(-m1.k_aux[0]), rel=1e-6)  # u1 = û1 + K z


def test_terminal_sets_meet_assumption_3_ii(joint_masses):
    """ĥ(x̂, x̂) ≤ 0 on Π X̂_j^F: every vertex pair of the terminal sets satisfies every row."""
    _, design = joint_masses
    by = {loc.name: loc for loc in design.locals}
    for me, other in (("m1", "m3"), ("m3", "m1")):
        a, b = by[me], by[other]
        own, theirs = a.terminal.vertices(), b.terminal.vertices()
        for row in range(3):
            values = ((own @ a.joint.gx[row] + own @ a.k_aux.T @ a.joint.gu[row])[:, None]
                      + (theirs @ a.joint.reference[other][row])[None, :])
            assert values.max() <= a.joint.limit[row] + 1e-9
    m1 = by["m1"]
    assert (m1.terminal.vertices() @ m1.k_aux.T @ m1.joint.gu[3]).max() <= m1.joint.limit[3] + 1e-9


def test_rows_hold_on_the_true_states_and_inputs_in_closed_loop(joint_masses):
    part, design = joint_masses
    free = DpcDesign.build(part, **_masses_sets(), tuning=MASSES_TUNING)
    _, u_free, _, _ = _closed_loop(part, free, XBAR0, samples=40)
    assert (-u_free[:, 0]).max() > U1 + 0.2  # without the rows the input row is broken
    x, u, nominal, ctrl = _closed_loop(part, design, XBAR0)
    assert ctrl.report().events["infeasible"] == 0
    p1, p3 = x[:, 0], x[:, 4]
    assert np.abs(p1 - p3).max() <= D and (p1 + p3).max() <= D  # true states, every sample
    assert (-u[:, 0]).max() <= U1 + 1e-7  # applied input, every sample
    assert nominal.max() <= 1e-7  # the plans meet the tightened rows (3.13)
    assert nominal.max() >= -1e-6  # and a row is active on some plan: it shaped the inputs
    for sub in part.subsystems:  # the state sets still hold
        assert np.all(np.abs(x[:, list(sub.states)]) <= 3.0)
    assert np.linalg.norm(x[-1]) < 1e-3


@pytest.mark.parametrize("corner", range(4))
def test_rows_hold_from_the_corners_of_the_initial_error_sets(joint_masses, corner):
    """σ_0 at vertices of Σ_i (the spec's initial-condition sets), each mass at a different one:
    the worst starts for the tube."""
    part, design = joint_masses
    sigma0 = np.concatenate([(v := loc.sigma.vertices())[(corner + 3 * k) % len(v)]
                             for k, loc in enumerate(design.locals)])
    x, u, nominal, ctrl = _closed_loop(part, design, XBAR0, samples=80, sigma0=sigma0)
    assert ctrl.report().events["infeasible"] == 0
    assert np.abs(x[:, 0] - x[:, 4]).max() <= D and (x[:, 0] + x[:, 4]).max() <= D
    assert (-u[:, 0]).max() <= U1 + 1e-7 and nominal.max() <= 1e-7


@settings(max_examples=8, deadline=None)
@given(cols=st.lists(st.integers(0, 5), min_size=1, max_size=3, unique=True),
       coeffs=st.lists(st.floats(-1.0, 1.0).filter(lambda c: abs(c) > 0.05), min_size=3, max_size=3),
       limit=st.floats(0.05, 2.0))
def test_a_random_row_is_held_on_the_true_states_or_refused_by_name(cols, coeffs, limit):
    """One row over the masses' states: the design refuses it naming it, or every sample of the
    closed loop from a feasible start meets it on the true states (Theorem 1: no fallback)."""
    part = _three_masses()
    gx = np.zeros((1, 6))
    gx[0, cols] = coeffs[:len(cols)]
    try:
        design = DpcDesign.build(part, **_masses_sets(), tuning=MASSES_TUNING,
                                 joint=(JointConstraint(gx=gx, limit=[limit]),))
    except ValueError as exc:
        assert "joint[0] row 0" in str(exc) and "dpc cannot hold" in str(exc)
        return
    xbar0 = 0.2 * XBAR0
    probe = DpcController(design)
    probe.start(xbar0)
    assume(not probe.infeasible_start())
    x, _, nominal, ctrl = _closed_loop(part, design, xbar0, samples=60)
    assert ctrl.report().events["infeasible"] == 0
    assert (x @ gx[0]).max() <= limit and nominal.max() <= 1e-7


def test_assumption_3_ii_refuses_a_row_the_origin_breaks():
    part = _three_masses()
    gx = np.zeros((2, 6))
    gx[:, [0, 4]] = ((1.0, -1.0), (1.0, 1.0))
    with pytest.raises(ValueError, match=r"Assumption 3 \(ii\): joint\[0\] row 1 .*dpc cannot hold"):
        DpcDesign.build(part, **_masses_sets(), tuning=MASSES_TUNING,
                        joint=(JointConstraint(gx=gx, limit=[D, -0.01]),))


@pytest.mark.parametrize(("joint", "match"), [
    # the tube sets alone are wider than tube_share of the limit
    ((JointConstraint(gx=np.eye(6)[[0]] - np.eye(6)[[4]], limit=[0.1]),),
     r"joint\[0\] row 0: dpc cannot hold this joint row: on m1, the estimation error sets"),
    # room for each row alone is not room for Assumption 4 with every row
    ((JointConstraint(gx=np.eye(6)[[0]] - np.eye(6)[[4]], limit=[0.4]),),
     r"joint\[0\] row 0: dpc cannot hold these joint rows"),
    ((JointConstraint(gx=np.ones((1, 5)), limit=[1.0]),), r"joint\[0\]: gx: expected shape \(1, 6\)"),
    ((JointConstraint(gx=np.full((1, 6), np.nan), limit=[1.0]),), r"joint\[0\]: gx: expected finite"),
    ((JointConstraint(gx=np.zeros((1, 6)), limit=[1.0]),), r"joint\[0\]: row 0 is all zeros"),
])
def test_bad_rows_refused_by_name(joint, match):
    with pytest.raises(ValueError, match=match):
        DpcDesign.build(_three_masses(), **_masses_sets(), tuning=MASSES_TUNING, joint=joint)


def test_a_neighbour_input_without_an_input_set_is_refused():
    sets = _masses_sets()
    sets["input_sets"] = [sets["input_sets"][0], sets["input_sets"][1], None]
    row = JointConstraint(gx=np.eye(6)[[0]], gu=np.eye(3)[[2]], limit=[1.0])
    with pytest.raises(ValueError, match=r"joint\[0\] row 0: dpc cannot hold .*m3 has no input"):
        DpcDesign.build(_three_masses(), **sets, tuning=MASSES_TUNING, joint=(row,))


def test_joint_must_be_a_sequence_of_rows():
    with pytest.raises(TypeError, match="joint: expected a sequence of JointConstraint"):
        DpcDesign.build(_three_masses(), **_masses_sets(), tuning=MASSES_TUNING,
                        joint=JointConstraint(gx=np.eye(6)[[0]], limit=[1.0]))


# ---------------------------------------------------------------- the trucks


def test_spread_rows_and_measure():
    rows = spread_rows(3, 0.2)
    gx, _, limit = rows.rows(6, 3)
    x = np.array([0.3, 9.0, 0.1, -9.0, 0.25, 0.0])
    np.testing.assert_allclose(gx @ x, [0.2, -0.2, -0.15, 0.15])
    np.testing.assert_array_equal(limit, 0.2)
    assert max_spread(np.vstack([x, np.zeros(6)])) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="max_spread_m"):
        spread_rows(1, 0.2)
    with pytest.raises(ValueError, match="max_spread_m"):
        TrucksExperiment(max_spread_m=0.0)


def test_trucks_spread_within_a_feasible_limit():
    """D = 4 m: with the spec's sets (𝓔_i at full scale) each row is tightened by about 1.33 m,
    and the terminal sets shrink into the tightened rows; below 3.98 m they no longer hold the
    spec's start (next test). The run holds D and reports the measured spread."""
    free = run_trucks(TrucksExperiment(n_samples=60))
    held = run_trucks(TrucksExperiment(n_samples=60, max_spread_m=4.0))
    for r in (free, held):
        assert r.checks.max_spread_m == pytest.approx(max_spread(r.x))
    assert held.checks.spread_limit_m == 4.0 and held.checks.spread_within_limit
    assert held.report.events["infeasible"] == 0
    tight = [t for loc in held.design.locals for t in loc.joint.tightening]
    assert min(tight) > 1.3 and max(tight) < 1.35
    d = held.to_json_dict()
    assert d["max_spread_m"] == held.checks.max_spread_m and d["J"] == pytest.approx(held.cost)
    assert d["design"]["subsystems"]["truck2"]["joint"]["joint[0] row 0"]["tightening_m"] > 0.5
    assert free.to_json_dict()["design"]["subsystems"]["truck1"]["joint"] is None


def test_trucks_start_outside_the_feasible_region_refused():
    """D = 2 m designs (𝓔_i, X̂_i^F shrunk), but the spec's start is then infeasible at t = 0."""
    with pytest.raises(ValueError, match=r"outside the feasible region of the i-DPC problems of truck"):
        run_trucks(TrucksExperiment(n_samples=5, max_spread_m=2.0))


def test_infeasible_start_names_the_subsystems(joint_masses):
    _, design = joint_masses
    ctrl = DpcController(design)
    with pytest.raises(ValueError, match="start"):
        ctrl.infeasible_start()
    ctrl.start(XBAR0)
    assert ctrl.infeasible_start() == []
    bad = DpcController(design)
    bad.start(np.array([0.3, 0.0, 0.0, 0.0, -0.3, 0.0]))  # p1 − p3 = 0.6: no room for the tube
    assert bad.infeasible_start() == ["m1", "m3"]
    assert all(a.qp.counters.solves == 0 for a in bad.agents)  # a check, not a step: not counted


def test_cli_trucks_max_spread_0_1_refused_off_line(tmp_path, capsys):
    from hdmpc.cli import main

    assert main(["trucks", "--max-spread", "0.1", "--out", str(tmp_path), "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert "off-line DPC design failed: joint[0] row 0: dpc cannot hold this joint row" in err
    assert not (tmp_path / "results.json").exists()


def test_cli_trucks_max_spread_writes_the_spread(tmp_path, run_cli):
    proc = run_cli("trucks", "--max-spread", "4", "--samples", "30", "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 1, proc.stderr  # 3 s cannot converge; the spread check passes
    assert (tmp_path / "results.json").exists(), (proc.stdout, proc.stderr)
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["checks"]["spread_within_limit"] and res["checks"]["spread_limit_m"] == 4.0
    assert 0.0 < res["max_spread_m"] <= 4.0 and res["J"] > 0
    assert "max spread" in proc.stdout and "limit 4 m: ok" in proc.stdout


@pytest.mark.parametrize("value", ["0", "-1", "x", "inf"])
def test_cli_trucks_bad_max_spread_exit_2(value, tmp_path, capsys):
    from hdmpc.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["trucks", "--max-spread", value, "--out", str(tmp_path)])
    assert exc.value.code == 2 and "--max-spread" in capsys.readouterr().err
