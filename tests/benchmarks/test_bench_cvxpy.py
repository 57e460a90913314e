"""Baseline: the same offset-free regulation MPC written directly with cvxpy (DPP, Clarabel),
estimator and target in numpy, over the same 2400-sample experiment as hdmpc's run. Needs the
`bench` extra (cvxpy); skipped without it. The one-off DPP compilation happens in an untimed
warm-up solve."""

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
    params = {"x0": cp.Parameter(nx), "xs": cp.Parameter(nx), "us": cp.Parameter(nu), "d": cp.Parameter(nx)}
    # Parameters enter only affinely (through equality-bound copies), so the problem is DPP.
    x, u, eps = cp.Variable((n + 1, nx)), cp.Variable((n, nu)), cp.Variable(nonneg=True)
    xs, us = cp.Variable(nx), cp.Variable(nu)
    cost = sum(cp.quad_form(x[k] - xs, q) + cp.quad_form(u[k] - us, r) for k in range(n))
    cost += cp.quad_form(x[n] - xs, p) + tuning.soft_penalty * eps + 1e2 * cp.square(eps)
    cons = [x[0] == params["x0"], xs == params["xs"], us == params["us"]]
    for k in range(n):
        cons += [x[k + 1] == m.a @ x[k] + m.b @ u[k] + params["d"], u[k] >= u_lo, u[k] <= u_hi,
                 x[k + 1] >= x_lo - eps, x[k + 1] <= x_hi + eps]
    prob = cp.Problem(cp.Minimize(cost), cons)
    assert prob.is_dpp()
    return prob, params, u


def run_cvxpy(samples=2400):
    exp = FourTankExperiment(n_samples=samples)
    design = fourtank_design(FourTank().params, exp.ts_s)
    tuning = MpcTuning()
    prob, params, u = _cvxpy_controller(design, tuning)
    for name, value in params.items():
        value.value = np.zeros(value.shape) if name != "x0" else np.zeros(4)
    prob.solve(solver=cp.CLARABEL)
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
        params["x0"].value, params["xs"].value, params["us"].value = x_hat, xt, ut
        params["d"].value = d_hat
        prob.solve(solver=cp.CLARABEL)
        solver_s += prob.solver_stats.solve_time or 0.0
        du = np.ascontiguousarray(u.value[0])
        est.predict(du)
        h = plant.step(h, design.u_op + du, exp.ts_s)
    return time.perf_counter() - start, solver_s


def test_bench_cvxpy_centralized_regulation(benchmark):
    samples = 2400
    wall, solver = benchmark.pedantic(run_cvxpy, kwargs={"samples": samples}, rounds=3, iterations=1)
    benchmark.extra_info["us_per_sample"] = 1e6 * wall / samples
    benchmark.extra_info["solver_us_per_sample"] = 1e6 * solver / samples
