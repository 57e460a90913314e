"""Distributed nonlinear MPC (`admm-nmpc`) and the partition of a nonlinear model
(`PartitionedModel` of a `NonlinearModel`: sampled or declared coupling graph)."""

import runpy
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hdmpc.benchmarks.fourtank import FourTankExperiment, run_controller
from hdmpc.controllers import CONTROLLERS, MpcTuning, PlantDesign
from hdmpc.models import COUPLING_SAMPLES, LinearModel, NonlinearModel, PartitionedModel, Subsystem
from hdmpc.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# -- a discrete plant of three agents: b's state enters a's dynamics through a square (zero
#    sensitivity at the operating point), c's input enters b's; c is alone --------------------


def chain(x, u):
    return np.array([0.5 * x[0] + u[0] + 0.2 * x[1] ** 2, 0.6 * x[1] + u[1] + 0.3 * u[2], 0.7 * x[2] + u[2]])


AGENTS = tuple(Subsystem(name, (k,), (k,), (k,)) for k, name in enumerate("abc"))
CHAIN = NonlinearModel(chain, nx=3, nu=3, ts_s=1.0, continuous=False)


def chain_design(model=CHAIN, **partition):
    return PlantDesign(model=model, x_op=np.zeros(3), u_op=np.zeros(3), x_min=np.full(3, -2.0),
                       x_max=np.full(3, 2.0), u_min=np.full(3, -1.0), u_max=np.full(3, 1.0),
                       tracked=np.eye(3)[:1], partition=PartitionedModel(model, AGENTS, **partition))


def test_the_sampled_graph_finds_a_coupling_the_linearisation_lacks():
    design = chain_design()
    # at the operating point ∂f_a/∂x_b = 0.4 x_b = 0: the linear model alone has no such link
    assert design.model.a[0, 1] == 0.0
    links = design.partition.graph.links
    assert sorted(links) == [("a", "b"), ("b", "c")]
    assert links[("a", "b")].through_states and not links[("a", "b")].through_inputs
    assert links[("b", "c")].through_inputs and not links[("b", "c")].through_states
    assert COUPLING_SAMPLES == 32
    # the linear schemes run on it (the link's block is the linearisation's, zero)
    CONTROLLERS["admm"](design, MpcTuning(horizon=4)).step(np.zeros(3), np.zeros(1))


def test_a_declared_graph_is_taken_when_it_covers_the_sampled_one():
    design = chain_design(coupling=[("a", "b", "states"), ("b", "c", "inputs"), ("c", "a", "states")])
    links = design.partition.graph.links
    assert sorted(links) == [("a", "b"), ("b", "c"), ("c", "a")]
    assert not links[("c", "a")].a.any()  # declared only: a zero block


def test_a_declared_graph_missing_a_sampled_link_is_refused():
    with pytest.raises(ValueError, match=r"coupling: misses \('a', 'b', 'states'\): the model's sensitivit"):
        chain_design(coupling=[("b", "c", "inputs")])
    with pytest.raises(ValueError, match=r"coupling\[0\]: source 'z' is not a subsystem"):
        chain_design(coupling=[("a", "z", "states")])
    with pytest.raises(ValueError, match=r"coupling\[0\]: expected kind 'states' or 'inputs'"):
        chain_design(coupling=[("a", "b", "outputs")])


def test_a_declared_graph_of_a_linear_model_must_cover_its_matrices():
    model = LinearModel(np.array([[0.5, 0.1], [0.0, 0.6]]), np.eye(2), np.eye(2), 1.0)
    subs = (Subsystem("a", (0,), (0,), (0,)), Subsystem("b", (1,), (1,), (1,)))
    assert sorted(PartitionedModel(model, subs).graph.links) == [("a", "b")]
    with pytest.raises(ValueError, match=r"coupling: misses \('a', 'b', 'states'\): the model's A_ij"):
        PartitionedModel(model, subs, coupling=[])
    both = PartitionedModel(model, subs, coupling=[("a", "b", "states"), ("b", "a", "inputs")])
    assert sorted(both.graph.links) == [("a", "b"), ("b", "a")]


def test_a_nonlinear_partition_needs_the_designs_own_model():
    other = NonlinearModel(chain, nx=3, nu=3, ts_s=1.0, continuous=False)
    with pytest.raises(ValueError, match="partition: its NonlinearModel is not the design's"):
        PlantDesign(model=CHAIN, x_op=np.zeros(3), u_op=np.zeros(3), x_min=-np.ones(3), x_max=np.ones(3),
                    u_min=-np.ones(3), u_max=np.ones(3), tracked=np.eye(3)[:1],
                    partition=PartitionedModel(other, AGENTS))
    with pytest.raises(ValueError, match="partition: a PartitionedModel of a NonlinearModel needs"):
        PlantDesign(model=CHAIN.linearize(np.zeros(3), np.zeros(3)), x_op=np.zeros(3), u_op=np.zeros(3),
                    x_min=-np.ones(3), x_max=np.ones(3), u_min=-np.ones(3), u_max=np.ones(3),
                    tracked=np.eye(3)[:1], partition=PartitionedModel(CHAIN, AGENTS))
    with pytest.raises(ValueError, match="model: a PartitionedModel of a NonlinearModel has its coupling"):
        _ = PartitionedModel(CHAIN, AGENTS).graph


@pytest.mark.parametrize(("f", "jacobian", "match"), [
    # fine at the operating point, NaN elsewhere in the box: found while sampling the graph
    (lambda x, u: chain(x, u) + (np.nan if abs(x[2]) > 1.0 else 0.0), None, "f: returned NaN or inf"),
    (chain, lambda x, u: (np.zeros((3, 3)), np.zeros((3, 2))), r"jacobian: ∂f/∂u: expected shape \(3, 3\)"),
    (chain, lambda x, u: 1 / 0, "jacobian: raised ZeroDivisionError"),
])
def test_bad_functions_are_refused_by_name_on_the_partitioned_path(f, jacobian, match):
    model = NonlinearModel(f, nx=3, nu=3, ts_s=1.0, continuous=False, jacobian=jacobian)
    with pytest.raises(ValueError, match=match):
        chain_design(model)


# -- admm-nmpc ------------------------------------------------------------------------------------


def random_plant(seed: int, agents: int, states: int, nonlinearity: float):
    """x⁺ = A x + B u + γ tanh(G x + H u): A scaled to spectral radius 0.9, every agent coupled
    to every other through G, H (so the sampled graph is complete), equilibrium at 0."""
    rng = np.random.default_rng(seed)
    nx, nu = agents * states, agents
    a = rng.normal(size=(nx, nx))
    a *= 0.9 / max(abs(np.linalg.eigvals(a)))
    b = np.eye(nx)[:, ::states] + 0.3 * rng.normal(size=(nx, nu))
    g, h = 0.5 * rng.normal(size=(nx, nx)), 0.5 * rng.normal(size=(nx, nu))
    model = NonlinearModel(lambda x, u: a @ x + b @ u + nonlinearity * np.tanh(g @ x + h @ u),
                           nx=nx, nu=nu, ts_s=1.0, continuous=False)
    subs = tuple(Subsystem(f"a{i}", tuple(range(i * states, (i + 1) * states)), (i,),
                           tuple(range(i * states, (i + 1) * states))) for i in range(agents))
    design = PlantDesign(model=model, x_op=np.zeros(nx), u_op=np.zeros(nu), x_min=np.full(nx, -5.0),
                         x_max=np.full(nx, 5.0), u_min=np.full(nu, -5.0), u_max=np.full(nu, 5.0),
                         tracked=np.eye(nx)[:1], partition=PartitionedModel(model, subs))
    return design, rng.uniform(-0.3, 0.3, nx)


def plan_of(controller) -> np.ndarray:
    return np.hstack([a.plan for a in controller.agents])


def test_on_a_linear_plant_admm_nmpc_runs_admm_exactly():
    """The consensus, duals and messages are admm's engine's: on a linear plant every iterate,
    hence the plan and the messages counted, are admm's to round-off."""
    design, x0 = random_plant(3, 3, 2, 0.0)
    tuning = MpcTuning(horizon=5)
    nl = CONTROLLERS["admm-nmpc"](design, tuning, max_iterations=60, penalty=0.03)
    lin = CONTROLLERS["admm"](design, tuning, max_iterations=60, penalty=0.03)
    for _ in range(3):
        u_nl, u_lin = nl.step(x0, np.zeros(1)), lin.step(x0, np.zeros(1))
        assert np.abs(u_nl - u_lin).max() < 1e-9
    assert np.abs(plan_of(nl) - plan_of(lin)).max() < 1e-9
    assert nl.iterations == lin.iterations
    report, reference = nl.report(), lin.report()
    assert report.floats == reference.floats > 0 and report.transmissions == reference.transmissions


@settings(max_examples=8)  # each example runs ~150-400 relinearised iterations
@given(seed=st.integers(0, 10_000), agents=st.integers(2, 3), states=st.integers(1, 2))
def test_admm_nmpc_reaches_the_centralized_nmpc_plan(seed, agents, states):
    """Near the equilibrium: the agents relinearising at every iteration reach the plan of
    centralized-nmpc's full SQP (to 1e-5; its first RTI step differs from it by up to 0.2 here,
    so the comparison is with the nonlinear problem's solution, not a linearisation's)."""
    design, x0 = random_plant(seed, agents, states, 0.3)
    tuning = MpcTuning(horizon=4)
    central = CONTROLLERS["centralized-nmpc"](design, tuning, sqp_iterations=30)
    central.step(x0, np.zeros(1))
    distributed = CONTROLLERS["admm-nmpc"](design, tuning, max_iterations=800, tolerance=1e-8, penalty=0.03,
                                           relinearise=True)
    distributed.step(x0, np.zeros(1))
    assert distributed.iterations[0] < 800
    assert np.abs(plan_of(distributed) - central._plan[0]).max() < 1e-5


def test_admm_nmpc_refuses_what_it_cannot_run_by_name():
    linear = PlantDesign(model=CHAIN.linearize(np.zeros(3), np.zeros(3)), x_op=np.zeros(3), u_op=np.zeros(3),
                         x_min=-np.ones(3), x_max=np.ones(3), u_min=-np.ones(3), u_max=np.ones(3),
                         tracked=np.eye(3)[:1], partition=chain_design().partition)
    with pytest.raises(ValueError, match="design: admm-nmpc needs a design built from a NonlinearModel"):
        CONTROLLERS["admm-nmpc"](linear, MpcTuning(horizon=4))
    with pytest.raises(ValueError, match="threads: admm-nmpc"):
        CONTROLLERS["admm-nmpc"](chain_design(), MpcTuning(horizon=4), threads=True)
    with pytest.raises(ValueError, match="max_iterations"):
        CONTROLLERS["admm-nmpc"](chain_design(), MpcTuning(horizon=4), max_iterations=0)


def test_the_springs_example_both_nonlinear_mpcs_rest_and_admm_is_within_one_percent():
    ex = runpy.run_path(str(EXAMPLES / "nonlinear_springs.py"))
    design, model, x0, samples, tuning = ex["design"], ex["model"], ex["X0"], ex["SAMPLES"], ex["TUNING"]
    masses = ex["MASSES"]
    # the linearisation at rest is poor there: the springs' slope grows 1 + 12 d², d up to 1.6 m
    assert np.abs(np.diff(np.concatenate([[0.0], x0[:masses]]))).max() > 1.0
    costs = {}
    for name, options in (("centralized-nmpc", {}), ("admm-nmpc", {"max_iterations": ex["ADMM_ITERATIONS"]})):
        controller = CONTROLLERS[name](design, tuning, **options)
        run = simulate(controller, model, x0, np.zeros(masses), samples)
        assert np.abs(run.x[-1]).max() < 1e-3, name  # at rest: positions and velocities
        assert np.abs(run.u).max() <= ex["U_MAX"] + 1e-9, name
        costs[name] = run.cost
    assert abs(costs["admm-nmpc"] - costs["centralized-nmpc"]) <= 0.01 * costs["centralized-nmpc"]


def test_fourtank_admm_nmpc_row_follows_centralized_nmpc():
    exp = FourTankExperiment(n_samples=700, index_window_s=(0.0, 3500.0))
    central = run_controller("centralized-nmpc", exp)
    distributed = run_controller("admm-nmpc", exp)
    assert distributed.report.fallbacks == 0 and distributed.spills() == 0
    assert abs(distributed.J - central.J) <= 1e-3 * central.J
    assert distributed.report.floats > 0  # its messages went through the channel


def test_admm_nmpc_refuses_a_partition_of_the_linearisation_that_misses_a_coupling():
    # the linearisation at the operating point has no a ← b link (∂f_a/∂x_b = 0.4 x_b = 0 there)
    linear_part = PartitionedModel(CHAIN.linearize(np.zeros(3), np.zeros(3)), AGENTS)
    design = PlantDesign(model=CHAIN, x_op=np.zeros(3), u_op=np.zeros(3), x_min=np.full(3, -2.0),
                         x_max=np.full(3, 2.0), u_min=-np.ones(3), u_max=np.ones(3), tracked=np.eye(3)[:1],
                         partition=linear_part)
    with pytest.raises(ValueError, match=r"design.partition: its graph lacks \('a', 'b', 'states'\)"):
        CONTROLLERS["admm-nmpc"](design, MpcTuning(horizon=4))
    CONTROLLERS["admm"](design, MpcTuning(horizon=4))  # the linear scheme runs on the linearisation


def test_on_the_ring_admm_nmpc_matches_centralized_nmpc_and_voids_lossy_rounds():
    from hdmpc.benchmarks.scale import RingExperiment, run_ring
    from hdmpc.comm import Faults

    central = run_ring("centralized-nmpc", RingExperiment(units=3, samples=24))
    distributed = run_ring("admm-nmpc", RingExperiment(units=3, samples=24))
    assert abs(distributed.J - central.J) <= 1e-3 * central.J
    assert distributed.floats > 0 and distributed.iterations > 1
    faults = Faults(message_loss=0.2, seed=1)
    lossy = run_ring("admm-nmpc", RingExperiment(units=3, samples=24, faults=faults))
    assert lossy.messages_lost > 0 and lossy.events["rounds_void_by_loss"] > 0
    assert lossy.max_level_violation_m < 0.01
    assert abs(lossy.J - central.J) <= 0.05 * central.J
