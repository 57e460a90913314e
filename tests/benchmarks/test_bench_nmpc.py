"""pytest-benchmark: the nonlinear MPCs (real-time iteration, centralized and distributed by
ADMM) on the four-tank against the linear regulation MPC, whole runs of the benchmark (2400
samples), and one sample of each centralized one on the user-model path (Python f and
Jacobian). Run with `pytest tests/benchmarks --benchmark-only`."""

import numpy as np
import pytest

from hdmpc.benchmarks.fourtank import run_controller
from hdmpc.controllers import CONTROLLERS, MpcTuning, PlantDesign
from hdmpc.models import NonlinearModel


@pytest.mark.parametrize("name", ["centralized-regulation", "centralized-nmpc", "admm-nmpc"])
def test_bench_fourtank_run(benchmark, name):
    run = benchmark.pedantic(run_controller, args=(name,), rounds=3, iterations=1)
    benchmark.extra_info["J"] = run.J
    benchmark.extra_info["iterations_per_sample"] = run.report.events.get("iterations_total", 0) / len(run.t)
    benchmark.extra_info["us_per_sample"] = 1e6 * run.wall_s / len(run.t)
    benchmark.extra_info["solver_us_per_sample"] = 1e6 * run.report.solver_time_s / len(run.t)
    assert np.isfinite(run.J)


def pendulum(x, u):
    return np.array([x[1], -np.sin(x[0]) - 0.1 * x[1] + u[0]])


def pendulum_jacobian(x, u):
    return np.array([[0.0, 1.0], [-np.cos(x[0]), -0.1]]), np.array([[0.0], [1.0]])


@pytest.mark.parametrize("name", ["centralized-regulation", "centralized-nmpc"])
def test_bench_user_model_sample(benchmark, name):
    model = NonlinearModel(pendulum, nx=2, nu=1, ts_s=0.1, jacobian=pendulum_jacobian, substeps=2)
    design = PlantDesign(model=model, x_op=np.zeros(2), u_op=np.zeros(1), x_min=np.full(2, -4.0),
                         x_max=np.full(2, 4.0), u_min=[-1.0], u_max=[1.0], tracked=np.eye(2)[:1])
    ctrl = CONTROLLERS[name](design, MpcTuning(horizon=20))
    state = {"x": np.array([1.5, 0.0])}

    def sample():
        u = ctrl.step(state["x"], np.zeros(1))
        state["x"] = model.step(state["x"], u)

    benchmark(sample)
