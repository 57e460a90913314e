"""Decentralized MPC: pairing by the relative gain array, explicit pairings, the closed loop."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import fourtank_design, run_controller
from hdmpc.controllers import Decentralized, MpcTuning
from hdmpc.controllers.decentralized import relative_gain_array, rga_pairing, steady_state_gain


def design(gamma=(0.3, 0.4)):
    return fourtank_design(FourTankParams(gamma=gamma), 5.0)


def test_rga_of_the_fourtank_is_johanssons():
    lam = relative_gain_array(steady_state_gain(design()))
    ga, gb = 0.3, 0.4
    assert lam[0, 0] == pytest.approx(ga * gb / (ga + gb - 1), rel=1e-9)  # −0.40
    np.testing.assert_allclose(lam.sum(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(lam.sum(axis=1), 1.0, atol=1e-12)


def test_rga_pairs_off_diagonal_when_non_minimum_phase_and_diagonal_otherwise():
    # agent1 owns (h1, h3), agent2 (h2, h4); input 0 is qa, 1 is qb.
    assert rga_pairing(design()) == {"agent1": (1,), "agent2": (0,)}
    # γa + γb = 1.3 > 1 (Johansson's minimum-phase plant): λ11 = 0.42 / 0.3 = 1.4 > 0.
    assert rga_pairing(design((0.7, 0.6))) == {"agent1": (0,), "agent2": (1,)}


def test_controller_uses_the_pairing_it_is_given():
    d = design()
    assert Decentralized(d, MpcTuning()).pairing == {"agent1": (0,), "agent2": (1,)}  # the partition's
    assert Decentralized(d, MpcTuning(), pairing="rga").pairing == {"agent1": (1,), "agent2": (0,)}
    explicit = Decentralized(d, MpcTuning(), pairing={"agent1": [0], "agent2": [1]})
    assert explicit.pairing == {"agent1": (0,), "agent2": (1,)}
    # agent1's local input matrix is qb's column on (h1, h3): qb fills h3 only, within ZOH.
    b = explicit.agents["agent1"].design.model.b
    np.testing.assert_array_equal(b, d.model.b[np.ix_([0, 2], [0])])


@pytest.mark.parametrize(
    ("pairing", "error", "message"),
    [
        ({"agent1": [1], "agent3": [0]}, ValueError, "unknown agent 'agent3'"),
        ({"agent1": [0, 1]}, ValueError, "agent 'agent2' drives no input"),
        ({"agent1": [0], "agent2": [0]}, ValueError, "input 0 is given to both 'agent1' and 'agent2'"),
        ({"agent1": [1], "agent2": [2]}, ValueError, "agent 'agent2': input 2 is not an index in 0..1"),
        ({"agent1": [1], "agent2": [True]}, ValueError, "agent 'agent2': input True"),
        ({"agent1": 1, "agent2": [0]}, TypeError, "agent 'agent1': expected a sequence"),
        ("diagonal", TypeError, "expected 'rga', 'partition' or a mapping"),
        # qb (input 1) fills tanks 2 and 3, qa (0) tanks 1 and 4: agent1 owns (h1, h3).
        ({"agent1": [0, 1], "agent2": []}, ValueError, "agent 'agent2' drives no input"),
    ],
)
def test_bad_pairings_name_the_agent_and_the_fault(pairing, error, message):
    with pytest.raises(error, match=message):
        Decentralized(design(), MpcTuning(), pairing=pairing)


def test_rga_refuses_a_gain_without_a_positive_pairing():
    with pytest.raises(ValueError, match="non-singular"):
        relative_gain_array([[1.0, 2.0], [2.0, 4.0]])
    with pytest.raises(ValueError, match="square"):
        relative_gain_array([[1.0, 2.0]])


def test_rga_paired_loop_settles_first_within_the_limits():
    """The spec's observation (Table 2.2): the decentralized MPC settles fastest, to an offset,
    and costs more than the centralized MPC."""
    dec, reg = run_controller("decentralized"), run_controller("centralized-regulation")
    assert dec.max_level_violation_m() <= 0.01
    assert dec.t_s <= reg.t_s
    assert dec.J > reg.J
    assert dec.report.fallbacks == 0
    assert dec.summary()["design"] == {"pairing": {"agent1": [1], "agent2": [0]}, "pairing_rule": "rga",
                                       "disturbance": {"agent1": "none", "agent2": "none"}}


def test_diagonal_pairing_overfills_tank_3():
    """The wrong-way pairing the RGA avoids: agent 1 cannot see h3 rise (issue 10: 2.64 m in a
    tank without a rim); h3 reaches the rim and spills."""
    from hdmpc.benchmarks.fourtank import FourTankExperiment
    from hdmpc.plants import FourTank

    exp = FourTankExperiment()
    plant = FourTank()
    d = fourtank_design(plant.params, exp.ts_s)
    ctrl = Decentralized(d, MpcTuning(), pairing="partition")
    h = np.array(plant.params.h0_m)
    top, lost = h[2], np.zeros(4)
    for s in exp.setpoints():
        h, spilled = plant.step_spilling(h, ctrl.step(h, s), exp.ts_s)
        top, lost = max(top, h[2]), lost + spilled
    assert top == plant.params.height_m[2] > plant.params.h_max_m[2]
    assert lost[2] > 0.01  # m³, i.e. more than 17 cm of the tank's 0.06 m² cross-section


def _two_agents(a, b):
    from hdmpc import LinearModel, PartitionedModel, Subsystem
    from hdmpc.controllers import PlantDesign

    model = LinearModel(np.asarray(a, float), np.asarray(b, float), np.eye(2), 1.0)
    subs = (Subsystem("agent1", (0,), (0,), (0,)), Subsystem("agent2", (1,), (1,), (1,)))
    part = PartitionedModel(model, subs)
    return PlantDesign(model=model, x_op=np.zeros(2), u_op=np.zeros(2), x_min=np.full(2, -np.inf),
                       x_max=np.full(2, np.inf), u_min=np.full(2, -1.0), u_max=np.full(2, 1.0),
                       tracked=np.eye(2), partition=part)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), agents=st.integers(1, 5))
def test_the_default_pairing_is_the_partitions_on_random_plants(seed, agents):
    from partitioned_plants import random_design

    d = random_design(seed, agents)
    ctrl = Decentralized(d, MpcTuning(horizon=4))
    assert ctrl.pairing_used == "partition"
    assert ctrl.pairing == {s.name: tuple(s.inputs) for s in d.partition.subsystems}


def test_the_rga_refuses_a_near_integrating_plant_and_an_ill_conditioned_one():
    # The chain: the last agent's mode at 1.0005.
    with pytest.raises(ValueError, match=r"pairing: the RGA needs a steady-state gain, and A has an "
                                         r"eigenvalue within 0.0005 of 1"):
        Decentralized(_two_agents([[0.8, 0.0], [0.1, 1.0005]], np.eye(2)), MpcTuning(), pairing="rga")
    with pytest.raises(ValueError, match=r"I − A is ill-conditioned \(condition number 4"):
        Decentralized(_two_agents([[0.5, 1e7], [0.0, 0.5]], np.eye(2)), MpcTuning(), pairing="rga")
    # The partition's pairing still runs on both.
    Decentralized(_two_agents([[0.8, 0.0], [0.1, 1.0005]], np.eye(2)), MpcTuning())


def test_no_pairing_hands_an_agent_an_input_that_does_not_act_on_its_states():
    # u1 reaches x0 only through x1; λ11 = −1.67 makes the RGA pick agent1 ← u1.
    d = _two_agents([[0.5, 0.4], [0.0, 0.5]], [[-0.3, 0.0], [1.0, 1.0]])
    assert relative_gain_array(steady_state_gain(d))[0, 0] == pytest.approx(-5 / 3)
    with pytest.raises(ValueError, match=r"pairing: the RGA gives agent 'agent1' input 1, which does not "
                                         r"act on its own states \[0\]"):
        Decentralized(d, MpcTuning(), pairing="rga")
    with pytest.raises(ValueError, match="the explicit pairing gives agent 'agent1' input 1"):
        Decentralized(d, MpcTuning(), pairing={"agent1": [1], "agent2": [0]})
