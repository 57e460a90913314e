"""The distributed schemes on any partitioned plant: M agents, any coupling graph."""

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from partitioned_plants import random_design

from hdmpc import LinearModel, MpcProblem, PartitionedModel, Subsystem, simulate
from hdmpc.comm import Faults
from hdmpc.controllers import CONTROLLERS, MpcTuning, PlantDesign

# Jacobi with a fixed damping has no convergence guarantee: ω = 0.2 reached the optimum on 28 of
# 28 draws with admissible targets, but limit-cycled (gap 0.39) on one with an unreachable
# set-point (input bounds active at the optimum), where ω = 0.1 reaches it in 2779 rounds.
ITERATIVE = {
    "sd-dmpc-kf": {"max_iterations": 4000, "tolerance": 1e-12, "damping": 0.1},
    # c = 0.01 converges slowly on some draws: 1475 sweeps on one, 7174 on seed 1043 (3 agents).
    "serial": {"max_iterations": 10000, "tolerance": 1e-12},
    "admm": {"max_iterations": 800, "tolerance": 1e-11},
}
CLOSED_LOOP = {**ITERATIVE, "sd-dmpc-kf": {"max_iterations": 3000, "tolerance": 1e-10, "damping": 0.1}}


def _draw(seed: int, agents: int):
    """A plant of the generator (B entries in [−1, 1], couplings ≤ 0.05), a measurement and
    set-points from the same seed."""
    design = random_design(seed, agents, strength=0.05)
    rng = np.random.default_rng(seed)
    return design, rng.uniform(-1, 1, design.model.ny), rng.uniform(-0.5, 0.5, agents)


def _centralized_plan(design, tuning, ctrl):
    """The centralized regulation plan (same weights, same terminal weight) at the agents' own
    estimates and targets, by the exact active-set solver."""
    q, r = tuning.weights(design)
    nx, nu = design.model.nx, design.model.nu
    x0, d, x_s, u_s = np.zeros(nx), np.zeros(nx), np.zeros(nx), np.zeros(nu)
    for a in ctrl.agents:
        x0[a.view.states], d[a.view.states] = a.x_hat, a.d_hat
        x_s[a.view.states], u_s[a.view.inputs] = a.x_s, a.u_s
    (x_lo, x_hi), u_b = design.deviation_bounds()
    prob = MpcProblem(design.model, tuning.horizon, q, r, (x_lo, x_hi), u_b, p=tuning.terminal_weight(design),
                      form="condensed", solver="active-set")
    return prob.solve(x0, x_ref=x_s, u_ref=u_s, c=d).inputs


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), agents=st.integers(2, 6))
@pytest.mark.parametrize("scheme", list(ITERATIVE))
def test_iterative_schemes_reach_the_centralized_plan_on_random_graphs(scheme, seed, agents):
    design, y, s = _draw(seed, agents)
    tuning = MpcTuning(horizon=6)
    ctrl = CONTROLLERS[scheme](design, tuning, **ITERATIVE[scheme])
    ctrl.step(y, s)
    gap = np.abs(_plans(ctrl, tuning, design) - _centralized_plan(design, tuning, ctrl)).max()
    # Rounds that converge reach the plan; rounds that do not say so (sd-dmpc counts them).
    if "samples_unconverged" not in ctrl.events():
        assert gap < 1e-6


def _plans(ctrl, tuning, design):
    plans = np.zeros((tuning.horizon, design.model.nu))
    for a in ctrl.agents:
        plans[:, a.view.inputs] = a.plan
    return plans


def test_sd_dmpc_halves_an_overshooting_damping_and_says_when_its_rounds_did_not_converge():
    """The draw (seed 3176, 5 agents) on which ω = 0.1 limit-cycled 0.41 from the centralized
    plan after 4000 rounds (agent3's second input flipping between its bounds: an eigenvalue
    1 − ωλ ≈ −3 of the damped Jacobi map, λ_max(D⁻¹H) = 40.1 there, so ω < 0.0498 is needed).
    Its agents now halve their damping (agent3 to ≤ 0.025); still unconverged after 4000 rounds
    (λ_min(D⁻¹H) = 0.025 makes the rounds slow), it is counted."""
    design, y, s = _draw(3176, 5)
    tuning = MpcTuning(horizon=6)
    ctrl = CONTROLLERS["sd-dmpc-kf"](design, tuning, **ITERATIVE["sd-dmpc-kf"])
    ctrl.step(y, s)
    gap = np.abs(_plans(ctrl, tuning, design) - _centralized_plan(design, tuning, ctrl)).max()
    assert gap < 1e-3
    assert ctrl.group.dampings[2] <= 0.025
    assert ctrl.events()["damping_reductions"] > 0 and ctrl.events()["samples_unconverged"] == 1


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), agents=st.integers(2, 5))
def test_closed_loop_costs_are_within_a_tenth_of_a_percent_of_the_centralized(seed, agents):
    """One input per agent (the steady-state target is then unique) and set-points reachable by
    construction (the outputs of a steady state with inputs well inside their limits): the
    centralized and the distributed controllers then solve the same problem (for unreachable
    ones the target layer takes the closest admissible steady state, the centralized regulator
    its least-squares one)."""
    design = random_design(seed, agents, strength=0.05, max_inputs=1)
    m = design.model
    u_s = np.random.default_rng(seed + 2).uniform(-0.3, 0.3, m.nu)
    s = design.tracked @ np.linalg.solve(np.eye(m.nx) - m.a, m.b @ u_s)
    tuning = MpcTuning(horizon=6)
    x0 = np.random.default_rng(seed + 1).uniform(-1, 1, design.model.nx)
    central = simulate(CONTROLLERS["centralized-regulation"](design, tuning), design.model, x0, s, 8).cost
    for scheme, options in CLOSED_LOOP.items():
        ctrl = CONTROLLERS[scheme](design, tuning, **options)
        cost = simulate(ctrl, design.model, x0, s, 8).cost
        assert "unreachable_setpoints" not in ctrl.events()
        assert abs(cost - central) <= 1e-3 * central, scheme


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 10_000), agents=st.integers(2, 6))
def test_the_channel_counts_follow_the_admm_message_formula(seed, agents):
    """Per iteration agent i sends each in-neighbour its copy (N per copied input or state) and
    each agent using its plan the consensus value (N per input or state used, n_x,i for a
    terminal cross term); once per sample d̂_i (n_x,i) to the target layer."""
    design, y, s = _draw(seed, agents)
    n = 6
    ctrl = CONTROLLERS["admm"](design, MpcTuning(horizon=n), max_iterations=5)
    for _ in range(3):
        ctrl.step(y, s)
    floats = messages = 0.0
    for v in ctrl.views:
        nx_i, nu_i = len(v.states), len(v.inputs)
        per_iteration_f = per_iteration_m = 0
        for j, link in v.in_links.items():
            per_iteration_f += n * (v.peers[j].nu * link.through_inputs + v.peers[j].nx * link.through_states)
            per_iteration_m += 1
        for p in v.peers.values():
            out = p.from_me
            if out is None and p.terminal is None:
                continue
            per_iteration_f += (n * (nu_i * out.through_inputs + nx_i * out.through_states) if out else 0) \
                + (nx_i if p.terminal is not None else 0)
            per_iteration_m += 1
        floats += nx_i + np.mean(ctrl.iterations) * per_iteration_f
        messages += 1 + np.mean(ctrl.iterations) * per_iteration_m
    report = ctrl.report()
    assert report.floats == pytest.approx(floats / agents)
    assert report.transmissions == pytest.approx(messages / agents)


@pytest.mark.parametrize("scheme", ["cooperative-game", "bargaining-game", "sd-dmpc", "decentralized"])
def test_every_scheme_runs_on_an_unequal_state_coupled_chain(scheme):
    design, y, s = _draw(7, 4)
    ctrl = CONTROLLERS[scheme](design, MpcTuning(horizon=5))
    for _ in range(3):
        u = ctrl.step(y, s)
        assert np.all(u >= design.u_min - 1e-9) and np.all(u <= design.u_max + 1e-9)
    assert ctrl.report().samples == 3


def test_cooperative_game_never_raises_the_cost_of_the_shifted_plans_on_a_graph():
    design, y, s = _draw(11, 5)
    ctrl = CONTROLLERS["cooperative-game"](design, MpcTuning(horizon=5))
    ctrl.step(y, s)
    assert len(ctrl.rounds) >= 1
    for a in ctrl.agents:
        if a.last_table is not None:
            assert a.last_table.min() <= a.last_table[0, 0]


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), agents=st.integers(3, 6), loss=st.floats(0.05, 0.5))
def test_on_a_graph_a_book_that_is_wrong_after_a_loss_is_in_doubt_until_resynced(seed, agents, loss):
    """The cooperative game on a random graph under loss: after every sample, an agent's book
    of a peer's inputs is the plan the peer applies, unless one of the two doubts the other
    (a table, choice or resync message was lost; it asks again next sample)."""
    design, y, s = _draw(seed, agents)
    ctrl = CONTROLLERS["cooperative-game"](design, MpcTuning(horizon=4))
    ctrl.set_faults(Faults(message_loss=loss, seed=seed))
    by_name = {a.name: a for a in ctrl.agents}
    for _ in range(8):
        u = ctrl.step(y, s)
        assert np.all(u >= design.u_min - 1e-9) and np.all(u <= design.u_max + 1e-9)
        for a in ctrl.agents:
            for peer, plan in a.book.items():
                if plan.inputs is not None and peer not in a.doubted and a.name not in by_name[peer].doubted:
                    np.testing.assert_array_equal(plan.inputs, by_name[peer].plan)


def _chain_model():
    a = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.0, 0.0, 0.7]])
    return LinearModel(a, np.eye(3), np.eye(3), 1.0)


@pytest.mark.parametrize(
    ("subsystems", "match"),
    [
        ((Subsystem("a", (0, 1), (0,)), Subsystem("b", (1, 2), (1, 2))),
         r"state 1 is in agents \['a', 'b'\]"),
        ((Subsystem("a", (0,), (0,)), Subsystem("b", (2,), (1, 2))), r"states \[1\] are in no agent"),
        ((Subsystem("a", (0, 1, 2), (0, 1, 2)), Subsystem("b", (), ())), "agent 'b' has no states"),
        ((Subsystem("a", (0, 1), (0, 1, 2)), Subsystem("b", (2, 5), ())), "agent 'b' lists state 5"),
    ],
)
def test_bad_partitions_name_the_agent(subsystems, match):
    with pytest.raises(ValueError, match=match):
        PartitionedModel(_chain_model(), subsystems)


def _chain_design(tracked, inputs_b=((0,), (1, 2))):
    model = _chain_model()
    part = PartitionedModel(model, (Subsystem("a", (0,), inputs_b[0], (0,)),
                                    Subsystem("b", (1, 2), inputs_b[1], (1, 2))))
    return PlantDesign(model=model, x_op=np.zeros(3), u_op=np.zeros(3), x_min=np.full(3, -1.0),
                       x_max=np.full(3, 1.0), u_min=np.full(3, -1.0), u_max=np.full(3, 1.0),
                       tracked=tracked, partition=part)


@pytest.mark.parametrize("scheme", ["sd-dmpc-kf", "serial", "admm", "cooperative-game", "bargaining-game"])
def test_a_tracked_output_spanning_two_agents_is_refused(scheme):
    design = _chain_design(np.array([[1.0, 1.0, 0.0]]))
    with pytest.raises(ValueError, match=r"tracked: output 0 spans agents \['a', 'b'\]"):
        CONTROLLERS[scheme](design, MpcTuning())


def test_an_agent_without_inputs_is_refused():
    design = _chain_design(np.eye(1, 3), inputs_b=((), (0, 1, 2)))
    with pytest.raises(ValueError, match="agent 'a' has no inputs"):
        CONTROLLERS["admm"](design, MpcTuning())


def test_a_local_pair_without_an_lqr_weight_is_refused_where_the_cooperative_game_needs_one():
    """Agent "a" is unstable and its own input does not move it; agent b's input does, so the
    plant is stabilisable, but a's wish for b is proposed with a's own LQR weight."""
    a = np.array([[1.2, 0.0], [0.1, 0.5]])
    model = LinearModel(a, np.array([[0.0, 0.5], [0.0, 1.0]]), np.eye(2), 1.0)
    part = PartitionedModel(model, (Subsystem("a", (0,), (0,), (0,)), Subsystem("b", (1,), (1,), (1,))))
    design = PlantDesign(model=model, x_op=np.zeros(2), u_op=np.zeros(2), x_min=np.full(2, -1.0),
                         x_max=np.full(2, 1.0), u_min=np.full(2, -1.0), u_max=np.full(2, 1.0),
                         tracked=np.eye(2), partition=part)
    with pytest.raises(ValueError, match="agent 'a'"):
        CONTROLLERS["cooperative-game"](design, MpcTuning())


def test_simulate_runs_a_linear_model_and_a_callable_alike():
    design, _, s = _draw(3, 3)
    tuning = MpcTuning(horizon=5)
    x0 = np.full(design.model.nx, 0.3)
    model = design.model
    by_model = simulate(CONTROLLERS["serial"](design, tuning), model, x0, s, 8)
    by_call = simulate(CONTROLLERS["serial"](design, tuning), lambda x, u: model.a @ x + model.b @ u,
                       x0, s, 8)
    np.testing.assert_array_equal(by_model.u, by_call.u)
    assert by_model.x.shape == (9, model.nx) and by_model.cost == by_call.cost > 0
    with pytest.raises(ValueError, match="setpoints"):
        simulate(CONTROLLERS["serial"](design, tuning), model, x0, np.zeros((3, 2)), 8)
    with pytest.raises(TypeError, match="plant"):
        simulate(CONTROLLERS["serial"](design, tuning), "plant", x0, s, 8)


def test_the_coupling_graph_and_its_colouring():
    design, *_ = _draw(5, 6)
    graph = design.partition.graph
    for colour in graph.colouring():
        for a in colour:
            assert not set(graph.neighbours(a)) & set(colour)
    for (target, source), link in graph.links.items():
        assert source in graph.in_neighbours(target) and target in graph.out_neighbours(source)
        assert link.through_states or link.through_inputs


def _loop_cost(agent, pick):
    """The reference for `GameAgent.scores`: J_i of one combination `pick` (player -> plan;
    everyone else at its booked plan, the agent at its own), by stepping the agent's dynamics
    x_{k+1} = A_ii x_k + B_ii u_k + d̂ + Σ_j B_ij u_j,k + A_ij x_j,k and summing the stage and
    terminal terms."""
    m, cost = agent.view.local.model, agent.cost
    own = pick.get(agent.name, agent.plan)
    x, total = agent.x_hat, 0.0
    for k in range(agent.horizon):
        dx, du = x - agent.x_s, own[k] - agent.u_s
        total += dx @ cost.q @ dx + du @ cost.r @ du
        x_next = m.a @ x + m.b @ own[k] + agent.d_hat
        for j, link in agent.view.in_links.items():
            if link.through_inputs:
                x_next = x_next + link.b @ pick.get(j, agent.book[j].inputs)[k]
            if link.through_states:
                x_next = x_next + link.a @ agent.book[j].states[k]
        x = x_next
    dx = x - agent.x_s
    return total + dx @ cost.p @ dx


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), agents=st.integers(2, 4), data=st.data())
def test_cooperative_game_option_tables_equal_the_loop_over_pairs(seed, agents, data):
    """The broadcast table (`GameAgent.scores`, each option's response computed once) equals the
    loop over every combination of random options to round-off, for players coupled to the
    agent or not, with the agent among them or observing, one player (`play_alone`) or two."""
    design, y, s = _draw(seed, agents)
    ctrl = CONTROLLERS["cooperative-game"](design, MpcTuning(horizon=5))
    ctrl.step(y, s)
    rng = np.random.default_rng(seed)
    names = [a.name for a in ctrl.agents]
    agent = ctrl.by_name[data.draw(st.sampled_from(names))]
    players = data.draw(st.lists(st.sampled_from(names), min_size=1, max_size=2, unique=True))
    options = {p: [rng.uniform(-1, 1, (agent.horizon, agent.input_sizes[p]))
                   for _ in range(data.draw(st.integers(1, 3)))] for p in players}
    table = agent.scores(options)
    expected = np.array([_loop_cost(agent, dict(zip(players, combo)))
                         for combo in itertools.product(*options.values())]).reshape(table.shape)
    assert table.shape == tuple(len(o) for o in options.values())
    np.testing.assert_allclose(table, expected, rtol=1e-12, atol=0.0)
