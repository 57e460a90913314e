"""pytest-benchmark: the centralized MPC of a "tank ring" of M two-tank units (n_x = 2M,
n_u = M, N = 10) in the sparse form with Clarabel: building `MpcProblem` and solving it.
Unit i's input fills its lower tank (share γ) and unit i+1's upper tank (1 − γ), so the ring
couples every unit to the next; A, B, Q, P are block-sparse and P is block-diagonal.

The normal run measures M = 10 and 100 (n_x = 20, 200); the sizes of benches/README.md beyond
that run one per process, for its peak memory:
`python tests/benchmarks/test_sparse_mpc_bench.py --units 1000 [--solver clarabel] [--solves 4]`."""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import pytest

from hdmpc import LinearModel, MpcProblem

HORIZON = 10
GAMMA = 0.6


def ring(units: int) -> dict:
    """The ring's model, weights and bounds as `MpcProblem`'s keyword arguments."""
    nx, nu = 2 * units, units
    a, b = np.zeros((nx, nx)), np.zeros((nx, nu))
    p = np.zeros((nx, nx))
    for i in range(units):
        lo, up = 2 * i, 2 * i + 1
        a[lo, lo], a[lo, up], a[up, up] = 0.99, 0.009, 0.985
        b[lo, i] = 0.001 * GAMMA
        b[2 * ((i + 1) % units) + 1, i] = 0.001 * (1.0 - GAMMA)
        p[lo:lo + 2, lo:lo + 2] = [[50.0, 5.0], [5.0, 20.0]]
    q = np.diag(np.tile([1.0, 0.0], units))
    return {
        "model": LinearModel(a, b, np.zeros((0, nx)), ts_s=5.0),
        "horizon": HORIZON,
        "q": q,
        "r": 0.01 * np.eye(nu),
        "p": p,
        "x_bounds": (np.full(nx, -0.45), np.full(nx, 0.7)),
        "u_bounds": (np.full(nu, -1.6), np.full(nu, 1.6)),
        "form": "sparse",
    }


def initial_states(units: int, count: int = 4) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [rng.uniform(-0.4, 0.6, 2 * units) for _ in range(count)]


@pytest.mark.parametrize("units", [10, 100])
def test_bench_ring_build(benchmark, units):
    args = ring(units)
    prob = benchmark.pedantic(lambda: MpcProblem(**args, solver="clarabel"), rounds=3, iterations=1)
    assert prob.n_variables == HORIZON * 3 * units + 1


@pytest.mark.parametrize("units", [10, 100])
def test_bench_ring_solve(benchmark, units):
    prob = MpcProblem(**ring(units), solver="clarabel")
    xs = initial_states(units)

    def cycle():
        return [prob.solve(x) for x in xs]

    plans = benchmark.pedantic(cycle, rounds=3, iterations=1, warmup_rounds=1)
    assert all(plan.status == "solved" for plan in plans)
    benchmark.extra_info["s_per_solve_median"] = benchmark.stats.stats.median / len(xs)


def measure(units: int, solver: str, solves: int) -> None:
    """Build time, per-solve times (median first) and peak memory of one process, one line."""
    args = ring(units)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    prob = MpcProblem(**args, solver=solver)
    build_s = time.perf_counter() - start
    times, statuses = [], []
    for x0 in initial_states(units, solves):
        start = time.perf_counter()
        plan = prob.solve(x0)
        times.append(time.perf_counter() - start)
        statuses.append(plan.status)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"M={units} nx={2 * units} solver={prob.solver_name} variables={prob.n_variables} "
          f"constraints={prob.n_constraints} build_s={build_s:.3f} "
          f"solve_median_s={np.median(times):.4f} solve_s={','.join(f'{t:.4f}' for t in times)} "
          f"statuses={','.join(sorted(set(statuses)))} "
          f"peak_rss_mb={peak / 1024:.0f} (inputs alone {before / 1024:.0f})")


if __name__ == "__main__":
    cli = argparse.ArgumentParser(description=__doc__)
    cli.add_argument("--units", type=int, default=1000)
    cli.add_argument("--solver", default="clarabel")
    cli.add_argument("--solves", type=int, default=4)
    opts = cli.parse_args()
    measure(opts.units, opts.solver, opts.solves)
