"""pytest-benchmark: full closed-loop runs (2400 samples). Run with
`pytest tests/benchmarks --benchmark-only` (skipped in the normal test run)."""

import numpy as np

from hdmpc.benchmarks.fourtank import run_controller
from hdmpc.controllers import MpcTuning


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
