"""Decentralized MPC: pairing by the relative gain array, explicit pairings, the closed loop."""

import numpy as np
import pytest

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
    assert Decentralized(d, MpcTuning()).pairing == {"agent1": (1,), "agent2": (0,)}
    assert Decentralized(d, MpcTuning(), pairing="partition").pairing == {"agent1": (0,), "agent2": (1,)}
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
    assert dec.summary()["design"] == {"pairing": {"agent1": [1], "agent2": [0]}, "pairing_rule": "rga"}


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
