"""pytest-benchmark: full closed-loop runs (2400 samples). Run with
`pytest tests/benchmarks --benchmark-only` (skipped in the normal test run)."""

import numpy as np

from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design, run_controller
from hdmpc.controllers import CONTROLLERS, MpcTuning
from hdmpc.plants import FourTank, FourTankParams


def test_bench_regulation_sample(benchmark):
    """The speed reference's whole sample (filter, target, QP and plant): a round is the
    2400-sample run of a built controller, kept in Rust (`simulate`: one call), without the
    set-up. In CI's benchmark list (.ci/run): run once, it checks that the loop gives
    `run_controller`'s run bit for bit (J 20.45) and closes every sample on the channel;
    timed, benches/ci_ratios.py compares it with the engine's QP call of the same run."""
    experiment, params = FourTankExperiment(), FourTankParams()
    reference = run_controller("centralized-regulation")
    cls = CONTROLLERS["centralized-regulation"]
    ctrl = cls(fourtank_design(params, experiment.ts_s, experiment.linearize_at), cls.default_tuning())
    plant, s, h0 = FourTank(params), experiment.setpoints(), np.asarray(params.h0_m, dtype=float)

    def run():
        ctrl.reset()
        return ctrl.simulate(plant, s, h0, experiment.ts_s)

    levels, flows, _ = benchmark.pedantic(run, rounds=30, iterations=1, warmup_rounds=1)
    np.testing.assert_array_equal(levels, reference.h)
    np.testing.assert_array_equal(flows, reference.q)
    assert f"{reference.J:.2f}" == "20.45"
    assert ctrl.samples > 0 and ctrl.samples % len(s) == 0 and ctrl.channel.samples == ctrl.samples
    if benchmark.stats is not None:  # None with --benchmark-disable
        benchmark.extra_info["us_per_sample"] = 1e6 * benchmark.stats.stats.median / len(s)


def test_bench_centralized_regulation_run(benchmark):
    run = benchmark.pedantic(run_controller, args=("centralized-regulation",), rounds=5, iterations=1)
    samples = len(run.t)
    benchmark.extra_info["us_per_sample"] = 1e6 * run.wall_s / samples
    benchmark.extra_info["solver_us_per_sample"] = 1e6 * run.report.solver_time_s / samples
    benchmark.extra_info["outside_solver_fraction"] = 1 - run.report.solver_time_s / run.wall_s
    assert np.isfinite(run.J)


def test_bench_centralized_regulation_run_clarabel(benchmark):
    tuning = MpcTuning(solver="clarabel", form="sparse")
    run = benchmark.pedantic(run_controller, args=("centralized-regulation",), kwargs={"tuning": tuning},
                             rounds=5, iterations=1)
    benchmark.extra_info["us_per_sample"] = 1e6 * run.wall_s / len(run.t)
    benchmark.extra_info["solver_us_per_sample"] = 1e6 * run.report.solver_time_s / len(run.t)
    benchmark.extra_info["outside_solver_fraction"] = 1 - run.report.solver_time_s / run.wall_s
    assert run.report.solvers == ["clarabel"]


def test_bench_python_loop_controllers(benchmark):
    """The two controllers whose sample runs through Python (agents, channel, estimator calls)."""
    def both():
        return [run_controller(name) for name in ("centralized-tracking", "decentralized")]

    runs = benchmark.pedantic(both, rounds=3, iterations=1)
    for run in runs:
        benchmark.extra_info[f"{run.name}_us_per_sample"] = 1e6 * run.wall_s / len(run.t)
        benchmark.extra_info[f"{run.name}_solver_us_per_sample"] = 1e6 * run.report.solver_time_s / len(run.t)
