"""The large-scale path at small sizes: the ring experiment, the structured terminal weight, the
sparse target layer, the centralized baseline over the agents' estimators and `hdmpc scale`."""

import json

import numpy as np
import pytest
from partitioned_plants import random_design

from hdmpc.benchmarks.fourtank import FourTankExperiment
from hdmpc.benchmarks.scale import (
    SCALE_CONTROLLERS,
    RingExperiment,
    _options,
    ring_design,
    run_ring,
    skip_reason,
)
from hdmpc.cli import main
from hdmpc.controllers import MpcTuning
from hdmpc.controllers.distributed import DENSE_TARGET_MAX_STATES, SteadyTargetQp
from hdmpc.models import steady_state_target, structured_terminal
from hdmpc.plants import TankRing


def test_the_ring_experiment_of_two_units_and_2400_samples_is_the_benchmark():
    bench = FourTankExperiment()
    ring = RingExperiment(units=2, samples=2400)
    np.testing.assert_array_equal(ring.setpoints(), bench.setpoints())
    assert ring.window() == slice(540, 2400)  # 2700 s to 12000 s at 5 s
    odd_even = RingExperiment(units=5, samples=40).setpoints()
    assert odd_even.shape == (40, 5)
    np.testing.assert_array_equal(odd_even[:, 0], odd_even[:, 4])
    np.testing.assert_array_equal(odd_even[:, 1], odd_even[:, 3])
    assert (odd_even[30:, 0], odd_even[30:, 1]) == pytest.approx((0.9, 0.75))  # the last phase


def _decrease_matrix(design, terminal):
    a, b = design.model.a, design.model.b
    q, r = MpcTuning().weights(design)
    a_cl = a - b @ terminal.gains
    return a_cl.T @ terminal.p @ a_cl - terminal.p + q + terminal.gains.T @ r @ terminal.gains


def test_the_structured_terminal_weight_decreases_exactly_on_the_ring():
    design = ring_design(TankRing(6), 5.0)
    q, r = MpcTuning().weights(design)
    terminal = structured_terminal(design.partition, q, r)
    assert terminal.margin == 0.0 and not terminal.gains.any()  # every unit is stable on its own
    assert np.abs(_decrease_matrix(design, terminal)).max() < 1e-12
    off = terminal.p.copy()
    for s in design.partition.subsystems:
        off[np.ix_(s.states, s.states)] = 0.0
    assert not off.any()


@pytest.mark.parametrize("seed", range(8))
def test_a_passed_decrease_check_is_a_true_decrease(seed):
    """Whenever the block check passes, the whole plant's decrease matrix is negative
    semidefinite (the check is sufficient); strongly coupled plants are refused, not passed."""
    design = random_design(seed, 5, strength=0.3)
    q, r = MpcTuning().weights(design)
    try:
        terminal = structured_terminal(design.partition, q, r)
    except ValueError as exc:
        assert "decrease check" in str(exc)
        return
    assert np.linalg.eigvalsh(_decrease_matrix(design, terminal)).max() <= 1e-9 * np.abs(terminal.p).max()


def test_too_strong_a_coupling_is_refused_with_the_reason():
    design = random_design(0, 4, strength=3.0)
    q, r = MpcTuning().weights(design)
    with pytest.raises(ValueError, match="coupled too strongly"):
        structured_terminal(design.partition, q, r)


def test_the_sparse_target_qp_is_the_least_squares_target_when_it_is_admissible():
    ring = TankRing(40)
    design = ring_design(ring, 5.0)
    assert design.model.nx > DENSE_TARGET_MAX_STATES
    target = SteadyTargetQp(design.model.a, design.model.b, design.tracked, *design.deviation_bounds())
    rng = np.random.default_rng(1)
    for _ in range(3):
        r = rng.uniform(-0.1, 0.1, 40)
        d = rng.uniform(-1e-4, 1e-4, 80)
        x_ls, u_ls, _ = steady_state_target(design.model.a, design.model.b, design.tracked, r, c=d)
        x_qp, u_qp, unreachable = target.target(r, d)
        assert not unreachable
        np.testing.assert_allclose(x_qp, x_ls, atol=1e-6)
        np.testing.assert_allclose(u_qp, u_ls, atol=1e-5)
    # A set-point above every limit: the closest admissible steady state, inside the limits.
    (x_lo, x_hi), (u_lo, u_hi) = design.deviation_bounds()
    x_far, u_far, unreachable = target.target(np.full(40, 2.0), np.zeros(80))
    assert unreachable
    assert ((x_lo - 1e-7 <= x_far) & (x_far <= x_hi + 1e-7)).all()
    assert ((u_lo - 1e-7 <= u_far) & (u_far <= u_hi + 1e-7)).all()


@pytest.mark.parametrize("scheme", ["sd-dmpc-kf", "serial", "admm"])
def test_iterative_schemes_reach_the_centralized_j_within_one_percent_with_many_iterations(scheme):
    experiment = RingExperiment(units=4, samples=40, max_iterations=300)
    baseline = run_ring("centralized-regulation", experiment)
    run = run_ring(scheme, experiment)
    assert pytest.approx(baseline.J, rel=0.01) == run.J
    assert run.iterations > 1.0  # they iterated: the optimum is not reached by the first guess


def test_every_scale_scheme_runs_a_short_ring_within_the_limits():
    experiment = RingExperiment(units=3, samples=12)
    for name in ("centralized-regulation", "decentralized", "sd-dmpc", "cooperative-game", "bargaining-game"):
        run = run_ring(name, experiment)
        assert np.isfinite(run.J) and run.per_sample_s > 0.0
        assert run.max_level_violation_m < 0.01


def test_threads_reach_the_distributed_schemes_and_leave_their_plans_unchanged():
    one, two = (run_ring("admm", RingExperiment(units=6, samples=8, threads=t)) for t in (1, 2))
    assert one.J == two.J and one.iterations == two.iterations
    for name in ("sd-dmpc", "sd-dmpc-kf", "serial", "admm", "cooperative-game"):
        assert _options(SCALE_CONTROLLERS[name], 10, 2).get("threads") == 2, name
    for name in ("centralized-regulation", "decentralized"):
        assert "threads" not in _options(SCALE_CONTROLLERS[name], 10, 2), name
    # The centralized MPC has one solver: it runs as it is.
    assert np.isfinite(run_ring("centralized-regulation", RingExperiment(units=3, samples=8, threads=2)).J)
    assert "refuses 2 threads" in skip_reason("admm-nmpc", 3, threads=2)
    assert skip_reason("admm", 3, threads=2) is None
    with pytest.raises(ValueError, match="threads"):
        RingExperiment(threads=0)


def test_an_exponential_scheme_is_skipped_at_scale_with_a_reason():
    assert skip_reason("bargaining-game", 1000) is not None
    assert skip_reason("admm", 1000) is None


def test_scale_command_writes_results_and_refuses_bad_arguments(tmp_path, capsys):
    out = tmp_path / "scale"
    code = main(["scale", "--units", "2,3", "--controllers", "centralized-regulation,admm", "--samples", "8",
                 "--out", str(out)])
    assert code == 0
    assert (out / "scale.png").stat().st_size > 10_000  # the three panels were drawn
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert [(r["units"], r["controller"]) for r in runs] == [(2, "centralized-regulation"), (2, "admm"),
                                                             (3, "centralized-regulation"), (3, "admm")]
    keys = {"units", "controller", "J", "per_sample_s", "solver_s", "floats", "transmissions", "iterations",
            "max_level_violation_m", "setup_s", "peak_rss_mb"}
    assert keys <= set(runs[0])
    for bad in (["--units", "0"], ["--controllers", "nope"], ["--samples", "2"], ["--horizon", "x"],
                ["--threads", "0"], ["--threads", "2", "--backend", "ray"]):
        with pytest.raises(SystemExit) as exc:
            main(["scale", *bad, "--out", str(out)])
        assert exc.value.code == 2
    assert "hdmpc:" in capsys.readouterr().err


def test_scale_runs_under_faults_and_counts_them(tmp_path):
    out = tmp_path / "faulty"
    code = main(["scale", "--units", "4", "--controllers", "admm", "--samples", "20", "--message-loss", "0.2",
                 "--agent-outage", "agent2:20:60", "--seed", "5", "--out", str(out), "--no-plots"])
    assert code == 0
    doc = json.loads((out / "results.json").read_text())
    run = doc["runs"][0]
    assert doc["experiment"]["faults"]["message_loss"] == 0.2
    assert run["outage_samples"] == 8  # agent2 down for 8 samples of 5 s
    sent, lost = run["messages_sent"], run["messages_lost"]
    assert abs(lost - 0.2 * sent) <= 3 * np.sqrt(sent * 0.2 * 0.8)
    assert run["max_level_violation_m"] < 0.05
    with pytest.raises(SystemExit) as exc:
        main(["scale", "--units", "4,8", "--agent-outage", "agent6:0:10", "--out", str(out)])
    assert exc.value.code == 2  # agent6 is not in the ring of 4


def test_the_scale_baseline_has_the_fourtank_name_and_keeps_its_old_one_as_an_alias():
    from hdmpc.benchmarks.scale import SCALE_CONTROLLERS, scheme_name
    from hdmpc.controllers import CONTROLLERS

    assert next(iter(SCALE_CONTROLLERS)) == "centralized-regulation" in CONTROLLERS
    assert set(SCALE_CONTROLLERS) <= set(CONTROLLERS)  # one name per scheme on every command
    assert scheme_name("centralized") == "centralized-regulation" and scheme_name("admm") == "admm"
    experiment = RingExperiment(units=2, samples=4, horizon=3)
    assert run_ring("centralized", experiment).controller == "centralized-regulation"


def test_a_supply_limit_holds_on_the_ring_or_the_scheme_is_skipped_with_its_refusal(tmp_path):
    """Σ_i q_i ≤ Q at 90 % of the largest total flow of the free run: the centralized MPC and
    admm (consensus on the ring's coupling, the exchange form on the supply) keep it at every
    sample; the schemes that cannot hold a joint row are skipped, saying why."""
    free = run_ring("centralized", RingExperiment(units=3, samples=24))
    q = 0.9 * free.max_supply_m3h
    for name in ("centralized", "admm"):
        limited = run_ring(name, RingExperiment(units=3, samples=24, supply_limit_m3h=q))
        assert limited.max_supply_m3h <= q + 1e-9, name
        assert limited.max_level_violation_m < 0.01, name
    assert skip_reason("admm", 3, q) is None
    reason = skip_reason("serial", 3, q)
    assert reason is not None and "joint" in reason and "serial" in reason
    out = tmp_path / "supply"
    code = main(["scale", "--units", "3", "--controllers", "centralized-regulation,admm,serial", "--samples",
                 "24", "--supply-limit", str(q), "--out", str(out), "--no-plots"])
    assert code == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["experiment"]["supply_limit_m3h"] == q
    assert [r["controller"] for r in doc["runs"]] == ["centralized-regulation", "admm"]
    assert all(r["max_supply_m3h"] <= q + 1e-9 for r in doc["runs"])
    assert [s["controller"] for s in doc["skipped"]] == ["serial"]
    with pytest.raises(SystemExit) as exc:
        main(["scale", "--supply-limit", "-1", "--out", str(out)])
    assert exc.value.code == 2
