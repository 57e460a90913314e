"""pytest-benchmark: the centralized four-tank regulation QP (N = 5, 25, 100) through hdmpc's
Python call and through DAQP's (`pip install ".[bench]"`), on the same QP and the same 64 states
as the criterion benchmarks (benches/core.rs). A round solves all 64 states in turn, so every
solver sees the same sequence; per-solve times are the round's median / 64 (benches/README.md).
DAQP is warm-started the way its workspace does it (the previous solve's active set)."""

import numpy as np
import pytest

from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design
from hdmpc.controllers import MpcTuning
from hdmpc.plants import FourTank

HORIZONS = [5, 25, 100]
ROUNDS = {5: 200, 25: 60, 100: 15}


def states(count=64):
    """benches/core.rs's `states`: the same LCG, the same 64 states."""
    seed, mask, out = 12345, (1 << 64) - 1, []
    for _ in range(count):
        x = []
        for _ in range(4):
            seed = (seed * 6364136223846793005 + 1442695040888963407) & mask
            x.append(-0.4 + (seed >> 11) / float(1 << 53))
        out.append(np.array(x))
    return out


def problem(horizon, **kwargs):
    design = fourtank_design(FourTank().params, FourTankExperiment().ts_s)
    return MpcTuning(horizon=horizon, **kwargs).problem(design)


def _per_solve(benchmark, xs):
    if benchmark.stats is not None:  # None with --benchmark-disable (CI: one round, the checks)
        benchmark.extra_info["us_per_solve_median"] = 1e6 * benchmark.stats.stats.median / len(xs)


@pytest.mark.parametrize("horizon", HORIZONS)
@pytest.mark.parametrize("form, solver", [("auto", "auto"), ("condensed", "auto"), ("sparse", "auto"),
                                          ("condensed", "active-set"), ("sparse", "riccati")])
def test_bench_hdmpc(benchmark, horizon, form, solver):
    prob = problem(horizon, form=form, solver=solver)
    core, xs = prob.core, states()

    def cycle():
        return [core.solve(x) for x in xs]

    sols = benchmark.pedantic(cycle, rounds=ROUNDS[horizon], iterations=1, warmup_rounds=1)
    assert all(s.status == "solved" for s in sols)
    _per_solve(benchmark, xs)
    benchmark.extra_info["solver"] = prob.solver_name
    benchmark.extra_info["form"] = prob.form
    benchmark.extra_info["iterations_mean"] = float(np.mean([s.iterations for s in sols]))


@pytest.mark.parametrize("horizon", HORIZONS)
def test_bench_mpc_problem_solve(benchmark, horizon):
    """The public Python call, `MpcProblem.solve` (plan object and counters included), on the
    same QPs as `test_bench_hdmpc`'s engine call: their difference is the Python layer's cost."""
    prob, xs = problem(horizon), states()

    def cycle():
        return [prob.solve(x) for x in xs]

    plans = benchmark.pedantic(cycle, rounds=ROUNDS[horizon], iterations=1, warmup_rounds=1)
    _per_solve(benchmark, xs)
    assert prob.counters.solves % len(xs) == 0 and prob.counters.fallbacks == 0
    # The plans' fields are the engine's: a second problem solving the same sequence from cold
    # gives the very same numbers (the warm start is tested to change no solution).
    engine = problem(horizon).core
    for plan, x in zip(plans, xs):
        sol = engine.solve(x)
        assert plan.status == sol.status == "solved" and not plan.fallback
        np.testing.assert_allclose(plan.inputs, sol.inputs, atol=1e-9)
        np.testing.assert_allclose(plan.states, sol.states, atol=1e-9)
        assert plan.inputs.shape == (horizon, 2) and plan.states.shape == (horizon, 4)


def _daqp_problem(core, xs):
    """The condensed QP as DAQP takes it: the single-variable rows as its simple bounds (the
    input box, the slack's sign), the rest as general rows, with the (f, b) of every state."""
    h, _, a, _, n_eq = core.dense_qp(xs[0])
    assert n_eq == 0
    single = (a != 0).sum(axis=1) == 1
    var = np.argmax(a != 0, axis=1)
    n = h.shape[0]
    data = []
    for x in xs:
        _, q, _, b, _ = core.dense_qp(x)
        lo, hi = np.full(n, -1e30), np.full(n, 1e30)
        for row in np.flatnonzero(single):
            limit = b[row] / a[row, var[row]]
            if a[row, var[row]] > 0:
                hi[var[row]] = min(hi[var[row]], limit)
            else:
                lo[var[row]] = max(lo[var[row]], limit)
        general = ~single
        upper = np.concatenate([hi, b[general]])
        lower = np.concatenate([lo, np.full(general.sum(), -1e30)])
        data.append((q.copy(), upper, lower))
    return h, np.ascontiguousarray(a[~single]), data


@pytest.mark.parametrize("horizon", HORIZONS)
def test_bench_daqp(benchmark, horizon):
    daqp = pytest.importorskip("daqp")
    prob = problem(horizon, form="condensed", solver="active-set")
    xs = states()
    h, a_general, data = _daqp_problem(prob.core, xs)
    model = daqp.Model()
    f0, upper0, lower0 = data[0]
    model.setup(h, f0, a_general, upper0, lower0)
    solve_times, iterations = [], []

    def cycle():
        out = []
        for f, upper, lower in data:
            model.update(f=f, bupper=upper, blower=lower)
            out.append(model.solve())
        return out

    sols = benchmark.pedantic(cycle, rounds=ROUNDS[horizon], iterations=1, warmup_rounds=1)
    for (x, _, exitflag, info), x0 in zip(sols, xs):
        assert exitflag == 1
        solve_times.append(info["solve_time"])
        iterations.append(info["iterations"])
        ours = prob.core.solve(x0).inputs.ravel()
        np.testing.assert_allclose(x[: ours.size], ours, atol=1e-6)
    _per_solve(benchmark, xs)
    benchmark.extra_info["daqp_reported_solve_us_median"] = 1e6 * float(np.median(solve_times))
    benchmark.extra_info["iterations_mean"] = float(np.mean(iterations))
