"""Baseline: the same offset-free regulation MPC written directly with cvxpy (DPP, Clarabel),
estimator and target in numpy. Needs the `bench` extra (cvxpy); skipped without it."""

import time

import numpy as np
import pytest

from hdmpc import FourTank, OffsetFreeEstimator, steady_state_target
from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design
from hdmpc.controllers import MpcTuning

cp = pytest.importorskip("cvxpy")


def _cvxpy_controller(design, tuning):
    m = design.model
    q, r = tuning.weights(design)
    p = tuning.terminal_weight(design)
    n, nx, nu = tuning.horizon, m.nx, m.nu
    (x_lo, x_hi), (u_lo, u_hi) = design.deviation_bounds()
    x0, xs, us, d = (cp.Parameter(nx), cp.Parameter(nx), cp.Parameter(nu), cp.Parameter(nx))
    x, u, eps = cp.Variable((n + 1, nx)), cp.Variable((n, nu)), cp.Variable(nonneg=True)
    cost = sum(cp.quad_form(x[k] - xs, q) + cp.quad_form(u[k] - us, r) for k in range(n))
    cost += cp.quad_form(x[n] - xs, p) + tuning.soft_penalty * eps + 1e2 * cp.square(eps)
    cons = [x[0] == x0]
    for k in range(n):
        cons += [x[k + 1] == m.a @ x[k] + m.b @ u[k] + d, u[k] >= u_lo, u[k] <= u_hi,
                 x[k + 1] >= x_lo - eps, x[k + 1] <= x_hi + eps]
    return cp.Problem(cp.Minimize(cost), cons), (x0, xs, us, d), u


def run_cvxpy(samples=2400):
    exp = FourTankExperiment(n_samples=samples)
    design = fourtank_design(FourTank().params, exp.ts_s)
    tuning = MpcTuning()
    prob, (x0, xs, us, d), u = _cvxpy_controller(design, tuning)
    est = OffsetFreeEstimator(design.model, tuning.state_noise, tuning.disturbance_noise,
                              tuning.measurement_noise)
    plant = FourTank()
    h = np.array(plant.params.h0_m)
    m = design.model
    setpoints = exp.setpoints()
    solver_s = 0.0
    start = time.perf_counter()
    for k in range(samples):
        x_hat, d_hat = est.correct(h - design.y_op)
        xt, ut, _ = steady_state_target(m.a, m.b, design.tracked, setpoints[k] - design.x_op[:2], c=d_hat)
        x0.value, xs.value, us.value, d.value = x_hat, xt, ut, d_hat
        prob.solve(solver=cp.CLARABEL)
        solver_s += prob.solver_stats.solve_time or 0.0
        du = u.value[0]
        est.predict(du)
        h = plant.step(h, design.u_op + du, exp.ts_s)
    return time.perf_counter() - start, solver_s


def test_bench_cvxpy_centralized_regulation(benchmark):
    samples = 400
    wall, solver = benchmark.pedantic(run_cvxpy, kwargs={"samples": samples}, rounds=3, iterations=1)
    benchmark.extra_info["us_per_sample"] = 1e6 * wall / samples
    benchmark.extra_info["solver_us_per_sample"] = 1e6 * solver / samples
