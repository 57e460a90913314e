"""pytest-benchmark: the off-line DPC design of the four trucks and one closed-loop run (300
samples), and the design of the M-truck platoon. Run with `pytest tests/benchmarks/test_dpc_bench.py
--benchmark-only`."""

import pytest

from hdmpc.benchmarks.trucks import TrucksExperiment, run_trucks, trucks_design
from hdmpc.plants import TrucksParams


def test_bench_trucks_design(benchmark):
    design = benchmark.pedantic(trucks_design, args=(TrucksParams(), TrucksExperiment()), rounds=3,
                                iterations=1)
    benchmark.extra_info["z_facets"] = [len(loc.z.b) for loc in design.locals]
    assert len(design.locals) == 4


def test_bench_trucks_closed_loop(benchmark):
    run = benchmark.pedantic(run_trucks, rounds=3, iterations=1)
    samples = len(run.t)
    benchmark.extra_info["loop_us_per_sample"] = 1e6 * run.wall_s / samples
    benchmark.extra_info["solver_us_per_sample"] = 1e6 * run.report.solver_time_s / samples
    assert run.checks.passed


@pytest.mark.parametrize("n_trucks", [4, 16, 64])
def test_bench_platoon_design(benchmark, n_trucks):
    """The off-line design of the M-truck platoon (`TrucksParams.platoon`): its time per truck
    should not grow with M. M = 256 and 1000 are recorded with `hdmpc trucks --trucks M`."""
    design = benchmark.pedantic(trucks_design, args=(TrucksParams.platoon(n_trucks), TrucksExperiment()),
                                rounds=1, iterations=1)
    benchmark.extra_info["trucks"] = n_trucks
    assert len(design.locals) == n_trucks
