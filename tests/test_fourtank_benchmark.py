"""The four-tank experiment end to end: closed loop, indices, CSV/JSON contract, CLI errors."""

import json

import numpy as np
import pytest

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import FourTankExperiment, run_controller
from hdmpc.metrics import performance_index

CENTRALIZED = ("centralized-tracking", "centralized-regulation")


@pytest.fixture(scope="module")
def runs():
    return {name: run_controller(name) for name in (*CENTRALIZED, "decentralized")}


def test_schedule_and_window_match_the_spec():
    exp = FourTankExperiment()
    t, s = exp.times(), exp.setpoints()
    assert t[0] == 0 and t[-1] == 11995 and len(t) == 2400
    assert ((t >= 2700) & (t < 12000)).sum() == 1860
    np.testing.assert_array_equal(s[t == 2995][0], [0.65, 0.65])
    np.testing.assert_array_equal(s[t == 3000][0], [0.30, 0.30])
    np.testing.assert_array_equal(s[t == 6000][0], [0.50, 0.75])
    np.testing.assert_array_equal(s[t == 11995][0], [0.90, 0.75])


@pytest.mark.parametrize("name", CENTRALIZED)
def test_centralized_closed_loop_satisfies_the_constraints(runs, name):
    run, p = runs[name], FourTankParams()
    assert (run.h >= np.array(p.h_min_m) - 1e-3).all() and (run.h <= np.array(p.h_max_m) + 1e-3).all()
    assert (run.q >= 0).all() and (run.q <= np.array(p.q_max_m3h)).all()
    assert run.report.fallbacks == 0


@pytest.mark.parametrize("name", CENTRALIZED)
def test_offset_free_controllers_reach_every_setpoint(runs, name):
    run = runs[name]
    for end in (2995, 5995, 8995, 11995):
        k = int(np.flatnonzero(run.t == end)[0])
        np.testing.assert_allclose(run.h[k, :2], run.s[k], atol=2e-3)


def test_experiment_refuses_a_window_outside_the_run():
    with pytest.raises(ValueError, match="index_window_s"):
        FourTankExperiment(n_samples=400)
    with pytest.raises(ValueError, match="schedule"):
        FourTankExperiment(schedule=((100.0, 0.5, 0.5),))


@pytest.mark.parametrize("name", CENTRALIZED)
def test_offset_free_with_the_model_linearised_at_the_equilibrium(name):
    run = run_controller(name, FourTankExperiment(linearize_at="equilibrium"))
    for end in (5995, 8995, 11995):
        k = int(np.flatnonzero(run.t == end)[0])
        np.testing.assert_allclose(run.h[k, :2], run.s[k], atol=2e-3)
    assert run.report.fallbacks == 0


def test_benchmark_setpoints_are_admissible_and_the_region_is_bounded():
    from hdmpc.benchmarks.fourtank import admissible_setpoints

    params = FourTankParams()
    for _, s1, s2 in FourTankExperiment().schedule:
        assert admissible_setpoints(params, np.array([s1]), np.array([s2]))[0, 0]
    grid = np.linspace(0.2, 1.36, 30)
    ok = admissible_setpoints(params, grid, grid)
    assert 0 < ok.mean() < 1
    assert not admissible_setpoints(params, np.array([0.9]), np.array([0.2]))[0, 0]  # qa < 0


def test_regulation_beats_decentralized(runs):
    assert runs["centralized-regulation"].J < runs["decentralized"].J


def test_reported_j_equals_j_recomputed_from_the_log(runs, tmp_path):
    for name, run in runs.items():
        path = tmp_path / f"{name}.csv"
        run.write_csv(str(path))
        data = np.genfromtxt(path, delimiter=",", names=True)
        t, h = data["t"], np.column_stack([data["h1"], data["h2"]])
        q, s = np.column_stack([data["qa"], data["qb"]]), np.column_stack([data["s1"], data["s2"]])
        j = performance_index(t, h, s, q, run.q_steady)
        assert j == pytest.approx(run.J, rel=1e-8)
        by_hand = sum(
            (h[k] - s[k]) @ (h[k] - s[k]) + 0.01 * (q[k] - run.q_steady[k]) @ (q[k] - run.q_steady[k])
            for k in range(len(t)) if 2700 <= t[k] < 12000
        )
        assert by_hand == pytest.approx(run.J, rel=1e-8)


def test_computation_is_measured(runs):
    assert runs["centralized-regulation"].report.qps_per_step == 1.0
    assert runs["decentralized"].report.qps_per_step == 2.0
    assert runs["decentralized"].report.floats == 0.0
    assert runs["centralized-regulation"].report.solver_time_s > 0


def test_cli_writes_the_csv_and_json_contract(tmp_path, run_cli):
    out = tmp_path / "res"
    proc = run_cli("fourtank", "--controllers", "centralized-regulation", "--out", str(out), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "centralized-regulation" in proc.stdout
    doc = json.loads((out / "results.json").read_text())
    row = doc["controllers"]["centralized-regulation"]
    for key in ("J", "J_t", "t_s", "N", "floats", "transmissions", "qps_per_step", "qp_variables",
                "wall_s", "solver_s"):
        assert key in row
    assert row["N"] == 5
    assert row["spilled_m3"] == [0.0] * 4 and row["events"]["spills"] == 0
    assert doc["plant"]["height_m"] == [1.4] * 4
    lines = (out / "centralized-regulation.csv").read_text().splitlines()
    assert lines[0] == "t,h1,h2,h3,h4,qa,qb,s1,s2"
    assert len(lines) == 2401
    assert lines[1].startswith("0,") and lines[-1].startswith("11995,")
    assert not list(out.glob("*.png"))


def test_cli_draws_figures(tmp_path, run_cli):
    proc = run_cli("fourtank", "--controllers", "decentralized", "--out", str(tmp_path), "--horizon", "3")
    assert proc.returncode == 0, proc.stderr
    figures = ("setpoints.png", "levels.png", "inputs.png", "upper_tanks.png", "setpoint_region.png",
               "decentralized_response.png")
    for fig in figures:
        assert (tmp_path / fig).stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "allowed"),
    [
        (["fourtank", "--controllers", "nope"], "centralized-regulation"),
        (["fourtank", "--horizon", "0"], "integer ≥ 1"),
        (["fourtank", "--horizon", "x"], "integer ≥ 1"),
        (["fourtank", "--max-iterations", "0"], "integer ≥ 1"),
        (["fourtank", "--out", "/proc/forbidden/dir"], "writable folder"),
        (["fourtank", "--noise", "-0.001"], "--noise: expected a standard deviation ≥ 0 m"),
        (["fourtank", "--noise", "x"], "--noise: expected a standard deviation ≥ 0 m"),
        (["fourtank", "--mismatch", "1"], "--mismatch: expected a fraction F with 0 ≤ F < 1"),
        (["fourtank", "--mismatch", "nan"], "--mismatch: expected a fraction F with 0 ≤ F < 1"),
        (["fourtank", "--estimator-noise", "0"], "--estimator-noise: expected a standard deviation > 0 m"),
        (["fourtank", "--seeds", "0"], "--seeds: expected an integer ≥ 1"),
        (["fourtank", "--seed", "-1"], "--seed: expected an integer ≥ 0"),
        (["fourtank", "--seed", "1", "--seeds", "2"], "not allowed with argument"),
        (["fourtank", "--seeds", "2", "--jobs", "0"], "--jobs: expected an integer ≥ 1"),
        (["trucks", "--bogus"], "unrecognized arguments"),
        (["trucks", "--out", "/proc/forbidden/dir"], "writable folder"),
    ],
)
def test_cli_bad_arguments_exit_2_with_one_line(args, allowed, run_cli):
    proc = run_cli(*args)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert allowed in proc.stderr


def test_regulator_step_by_step_matches_the_rust_loop():
    from hdmpc.benchmarks.fourtank import fourtank_design
    from hdmpc.controllers import CentralizedRegulation, MpcTuning
    from hdmpc.plants import FourTank

    exp = FourTankExperiment(n_samples=300, index_window_s=(0.0, 1500.0))
    plant = FourTank()
    design = fourtank_design(plant.params, exp.ts_s)
    s = exp.setpoints()
    s[150:] = (0.3, 0.3)
    h0 = np.array(plant.params.h0_m)
    fast_h, fast_q, _ = CentralizedRegulation(design, MpcTuning()).simulate(plant, s, h0, exp.ts_s)
    ctrl = CentralizedRegulation(design, MpcTuning())
    h = h0.copy()
    for k in range(len(s)):
        q = ctrl.step(h, s[k])
        np.testing.assert_allclose(q, fast_q[k], atol=1e-12)
        np.testing.assert_allclose(h, fast_h[k], atol=1e-12)
        h = plant.step(h, q, exp.ts_s)


@pytest.mark.parametrize("name", CENTRALIZED)
def test_clarabel_and_active_set_give_the_same_closed_loop(runs, name):
    """The decentralized run is left out: its plans lean on the level slack in over half of the
    solves, where an interior-point plan is fixed only to the solver gap and the loop (pumps at
    their limits) amplifies it; per-QP agreement is tested in tests/test_mpc.py."""
    from hdmpc.controllers import MpcTuning

    # Inputs are not compared sample by sample: in flat valleys of the tracking cost Clarabel's
    # 1e-8 gap leaves the plan uncertain by ~1e-3 m³/h while the active-set plan is exact
    # (its objective is lower, tests/test_mpc.py); the indices must agree.
    ipm = run_controller(name, tuning=MpcTuning(solver="clarabel", form="sparse"))
    assert runs[name].report.solvers == ["active-set"] and ipm.report.solvers == ["clarabel"]
    assert pytest.approx(runs[name].J, rel=1e-4) == ipm.J
    assert ipm.t_s == pytest.approx(runs[name].t_s, abs=10.0)
