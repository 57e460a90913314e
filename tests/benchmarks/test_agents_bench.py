"""pytest-benchmark: one sample of the distributed schemes, on the four-tank and on chains of M
agents (`pytest tests/benchmarks/test_agents_bench.py --benchmark-only`). Each benchmark steps a
warmed-up controller once per round at a fixed number of iterations (tolerance 0), and the
centralized regulation MPC's sample on the same plant is the baseline of the same run."""

import numpy as np
import pytest

from hdmpc import LinearModel, PartitionedModel, Subsystem
from hdmpc.benchmarks.fourtank import fourtank_design
from hdmpc.controllers import CONTROLLERS, MpcTuning, PlantDesign
from hdmpc.plants import FourTank

ITERATIONS = 20


def chain_design(agents: int) -> PlantDesign:
    """M damped oscillators in a chain (2 states, 1 input each), each pulled by its left
    neighbour's position and pushed a little by its left neighbour's actuator (forward Euler
    at 0.2 s)."""
    n = 2 * agents
    a, b = np.eye(n), np.zeros((n, agents))
    for i in range(agents):
        p, v = 2 * i, 2 * i + 1
        a[p, v] += 0.2
        a[v, p] -= 0.2
        a[v, v] -= 0.2 * 0.4
        b[v, i] = 0.2
        if i > 0:
            a[v, 2 * (i - 1)] += 0.2 * 0.1
            b[v, i - 1] = 0.2 * 0.1
    model = LinearModel(a, b, np.eye(n), 0.2)
    subs = tuple(Subsystem(f"a{i}", (2 * i, 2 * i + 1), (i,), (2 * i, 2 * i + 1)) for i in range(agents))
    tracked = np.zeros((agents, n))
    tracked[np.arange(agents), 2 * np.arange(agents)] = 1.0
    return PlantDesign(model=model, x_op=np.zeros(n), u_op=np.zeros(agents), x_min=np.full(n, -5.0),
                       x_max=np.full(n, 5.0), u_min=np.full(agents, -1.0), u_max=np.full(agents, 1.0),
                       tracked=tracked, partition=PartitionedModel(model, subs))


def _stepper(name, design, horizon, iterations):
    cls = CONTROLLERS[name]
    options = {"max_iterations": iterations, "tolerance": 1e-300} if cls.iterative else {}
    tuning = MpcTuning(horizon=horizon, terminal="local-lqr") if design.model.nx > 4 else MpcTuning(horizon)
    ctrl = cls(design, tuning, **options)
    rng = np.random.default_rng(0)
    y = design.x_op + 0.1 * rng.standard_normal(design.model.ny)
    s = design.tracked @ design.x_op
    for _ in range(3):
        ctrl.step(y, s)
    return lambda: ctrl.step(y, s), ctrl


@pytest.mark.parametrize("name", ["centralized-regulation", "admm", "serial", "sd-dmpc-kf"])
def test_bench_fourtank_sample(benchmark, name):
    """The AgentLib-MPC comparison's shape: 2 agents, 2 states and 1 input each, N = 10."""
    step, ctrl = _stepper(name, fourtank_design(FourTank().params, 5.0), 10, ITERATIONS)
    benchmark.pedantic(step, rounds=50, iterations=1, warmup_rounds=2)
    if ctrl.iterative:
        benchmark.extra_info["us_per_iteration"] = 1e6 * benchmark.stats.stats.median / ITERATIONS


@pytest.mark.parametrize("agents", [2, 4, 8, 16, 32, 64])
@pytest.mark.parametrize("name", ["centralized-regulation", "admm", "serial", "sd-dmpc-kf"])
def test_bench_chain_sample(benchmark, name, agents):
    """Per-sample time against M on a chain (N = 10, 10 iterations; block-diagonal local LQR
    terminal weights, so every agent messages its chain neighbours only)."""
    step, _ = _stepper(name, chain_design(agents), 10, 10)
    benchmark.pedantic(step, rounds=5 if agents >= 32 else 15, iterations=1, warmup_rounds=1)
    benchmark.extra_info["agents"] = agents


def _ring_stepper(name, agents, threads=False):
    """A warmed-up controller of `hdmpc scale`'s set-up on the tank ring (N = 10, structured
    terminal weight, exactly 10 iterations per sample)."""
    from hdmpc.benchmarks.scale import SCALE_CONTROLLERS, RingExperiment, ring_design
    from hdmpc.plants import TankRing

    ring = TankRing(agents)
    design = ring_design(ring, 5.0)
    cls = SCALE_CONTROLLERS[name]
    options = {"max_iterations": 10, "tolerance": 1e-300} if cls.iterative else {}
    if threads:
        options["threads"] = True
    ctrl = cls(design, RingExperiment(units=agents).tuning(), **options)
    h = np.array(ring.params.h0_m)
    s = RingExperiment(units=agents, samples=40).setpoints()[12]  # the second phase: levels move
    for _ in range(2):
        ctrl.step(h, s)
    return lambda: ctrl.step(h, s)


@pytest.mark.parametrize("agents", [10, 100, 1000])
@pytest.mark.parametrize("name", ["centralized-regulation", "admm", "serial", "sd-dmpc-kf"])
def test_bench_ring_sample(benchmark, name, agents):
    """Issue 9's targets: per-sample time on the tank ring against M (N = 10, 10 iterations),
    the centralized MPC over the same estimators and terminal weight as the baseline."""
    step = _ring_stepper(name, agents)
    benchmark.pedantic(step, rounds=3 if agents >= 1000 else 10, iterations=1, warmup_rounds=1)
    benchmark.extra_info["agents"] = agents


@pytest.mark.parametrize("threads", [False, True])
@pytest.mark.parametrize("name", ["admm", "serial", "sd-dmpc-kf"])
def test_bench_ring_threads(benchmark, name, threads):
    """M = 1000 with the agents' local QPs of each step on Rust's thread pool (one thread per
    core) or in turn."""
    step = _ring_stepper(name, 1000, threads)
    benchmark.pedantic(step, rounds=5, iterations=1, warmup_rounds=1)
