"""pytest-benchmark: the centralized MPC of a "tank ring" of M two-tank units (n_x = 2M,
n_u = M, N = 10) in the sparse form with Clarabel: building `MpcProblem` and solving it; and
the ring's steady-state target as a sparse `ConicProgram` in (x_s, u_s).
Unit i's input fills its lower tank (share γ) and unit i+1's upper tank (1 − γ), so the ring
couples every unit to the next; A, B, Q, P are block-sparse and P is block-diagonal.

The normal run measures M = 10 and 100 (n_x = 20, 200); the sizes of benches/README.md beyond
that run one per process, for its peak memory:
`python tests/benchmarks/test_sparse_mpc_bench.py --units 1000 [--solver clarabel] [--solves 4]`
(`--target` for the steady-state target QP instead)."""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import pytest

from hdmpc import LinearModel, MpcProblem
from hdmpc.mpc import ConicProgram, SparseMatrix

HORIZON = 10
GAMMA = 0.6


def ring_model(units: int) -> tuple[SparseMatrix, SparseMatrix]:
    """A and B of the ring (state 2i: unit i's lower tank, 2i + 1 its upper tank)."""
    nx, nu, unit = 2 * units, units, np.arange(units)
    lo, up = 2 * unit, 2 * unit + 1
    a = SparseMatrix(np.concatenate([lo, lo, up]), np.concatenate([lo, up, up]),
                     np.repeat([0.99, 0.009, 0.985], units), (nx, nx))
    b = SparseMatrix(np.concatenate([lo, np.roll(up, -1)]), np.concatenate([unit, unit]),
                     np.repeat([0.001 * GAMMA, 0.001 * (1.0 - GAMMA)], units), (nx, nu))
    return a, b


def ring(units: int) -> dict:
    """The ring's model, weights and bounds as `MpcProblem`'s keyword arguments."""
    nx, nu = 2 * units, units
    a, b = (m.toarray() for m in ring_model(units))
    p = np.kron(np.eye(units), [[50.0, 5.0], [5.0, 20.0]])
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


def steady_state_target(units: int, seed: int = 0) -> dict:
    """The ring's target problem in v = (x_s, u_s), 3M unknowns: min ½ vᵀ diag(10⁻³, 10⁻²) v
    s.t. (I − A) x_s − B u_s = 0, x_s,lower = r (a random set-point per unit), the MPC's
    bounds; as `ConicProgram`'s arguments, A and the weight as `SparseMatrix`."""
    a, b = ring_model(units)
    nx, nu = 2 * units, units
    n = nx + nu
    eye = np.arange(nx)
    # Rows 0..nx−1: (I − A) x_s − B u_s; rows nx..nx+M−1: the lower levels; then v ≤ hi, −v ≤ −lo.
    rows = [eye, a.rows, b.rows, nx + np.arange(units)]
    cols = [eye, a.cols, nx + b.cols, 2 * np.arange(units)]
    vals = [np.ones(nx), -a.values, -b.values, np.ones(units)]
    bound_rows = nx + units + np.arange(2 * n)
    rows.append(bound_rows)
    cols.append(np.tile(np.arange(n), 2))
    vals.append(np.repeat([1.0, -1.0], n))
    m = nx + units + 2 * n
    constraints = SparseMatrix(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), (m, n))
    hi = np.concatenate([np.full(nx, 0.7), np.full(nu, 1.6)])
    lo = np.concatenate([np.full(nx, -0.45), np.full(nu, -1.6)])
    # Lower levels follow 0.024 u_{i−1} + 0.06 u_i at rest: these set-points need |u| ≤ 1.4.
    setpoint = np.random.default_rng(seed).uniform(-0.03, 0.05, units)
    weight = np.concatenate([np.full(nx, 1e-3), np.full(nu, 1e-2)])
    return {
        "p": SparseMatrix(np.arange(n), np.arange(n), weight, (n, n)),
        "q": np.zeros(n),
        "a": constraints,
        "b": np.concatenate([np.zeros(nx), setpoint, hi, -lo]),
        "cones": [("zero", nx + units), ("nonneg", 2 * n)],
    }


@pytest.mark.parametrize("units", [10, 100])
def test_bench_ring_target(benchmark, units):
    prog = ConicProgram(**steady_state_target(units))
    sol = benchmark.pedantic(prog.solve, rounds=3, iterations=1, warmup_rounds=1)
    assert sol.solved


def drifting_setpoints(units: int, count: int = 8) -> list[np.ndarray]:
    """The target's right-hand side over `count` samples: the set-point of `steady_state_target`
    drifting by up to 1 mm per sample, as a disturbance estimate moves it."""
    base = steady_state_target(units)["b"]
    rng = np.random.default_rng(3)
    nx = 2 * units
    out = []
    b = base.copy()
    for _ in range(count):
        b = b.copy()
        b[nx:nx + units] += rng.uniform(-1e-3, 1e-3, units)
        out.append(b)
    return out


@pytest.mark.parametrize("keep", [False, True], ids=["clarabel", "kept-active-set"])
@pytest.mark.parametrize("units", [100, 1000])
def test_bench_ring_target_resolve(benchmark, units, keep):
    """Eight re-solves of the ring's target with a drifting set-point: Clarabel each time, or
    the factor on the kept active rows (`ConicProgram(keep_active_set=True)`); the same optima."""
    args = steady_state_target(units)
    prog = ConicProgram(**args, keep_active_set=keep)
    plain = ConicProgram(**args)
    rhs = drifting_setpoints(units)

    def cycle():
        out = []
        for b in rhs:
            prog.update(b=b)
            out.append(prog.solve())
        return out

    sols = benchmark.pedantic(cycle, rounds=3, iterations=1, warmup_rounds=1)
    for b, sol in zip(rhs, sols):
        plain.update(b=b)
        ref = plain.solve()
        assert sol.solved and ref.solved
        np.testing.assert_allclose(sol.x, ref.x, atol=1e-6)
    if keep:
        assert sum(sol.iterations == 0 for sol in sols) >= len(sols) - 1
    benchmark.extra_info["s_per_solve_median"] = benchmark.stats.stats.median / len(rhs)


def measure_target(units: int) -> None:
    start = time.perf_counter()
    prog = ConicProgram(**steady_state_target(units))
    build_s = time.perf_counter() - start
    sol = prog.solve()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"target M={units} variables={3 * units} build_s={build_s:.3f} solve_s={sol.solve_time_s:.3f} "
          f"iterations={sol.iterations} status={sol.status} peak_rss_mb={peak / 1024:.0f}")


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
    cli.add_argument("--target", action="store_true")
    opts = cli.parse_args()
    if opts.target:
        measure_target(opts.units)
    else:
        measure(opts.units, opts.solver, opts.solves)
