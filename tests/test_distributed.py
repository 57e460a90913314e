"""The distributed schemes: properties of the algorithms and their measured communication."""

import numpy as np
import pytest

from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design
from hdmpc.controllers import CooperativeGame, MpcTuning
from hdmpc.plants import FourTank

EXP = FourTankExperiment(n_samples=300, index_window_s=(0.0, 1500.0))


def _setpoints():
    s = EXP.setpoints()
    s[100:200] = (0.3, 0.3)
    s[200:] = (0.5, 0.75)
    return s


def _run(controller, on_sample=None):
    plant = FourTank()
    h = np.array(plant.params.h0_m)
    inputs = []
    for k, s in enumerate(_setpoints()):
        q = controller.step(h, s)
        if on_sample is not None:
            on_sample(k, controller)
        inputs.append(q)
        h = plant.step(h, q, EXP.ts_s)
    return np.array(inputs)


def _game(**kwargs):
    plant = FourTank()
    return CooperativeGame(fourtank_design(plant.params, EXP.ts_s), MpcTuning(), **kwargs)


@pytest.mark.parametrize("option_set", ["3x3", "2x2"])
def test_cooperative_game_never_chooses_worse_than_the_shifted_plans(option_set):
    checked = []

    def check(_, ctrl):
        table = ctrl.agents[0].last_table
        np.testing.assert_array_equal(table, ctrl.agents[1].last_table)  # both decide alike
        assert table.min() <= table[0, 0]  # (shifted, shifted) is option (0, 0)
        chosen = ctrl.agents[0].chosen
        picked = [i for i, opt in enumerate(ctrl.agents[0].options[0]) if opt is chosen[0]]
        assert picked, "the applied plan is one of the options"
        checked.append(table.min())

    u = _run(_game(option_set=option_set), check)
    assert len(checked) == len(u) and np.isfinite(u).all()


def test_cooperative_game_communication_matches_its_message_pattern():
    n = MpcTuning().horizon
    ctrl = _game()
    _run(ctrl)
    report = ctrl.report()
    # per agent per sample: d̂ (2) + own optimum and wish for the neighbour (2N) + 9 costs
    assert report.floats == 2 + 2 * n + 9
    assert report.transmissions == 3
    assert report.qps_per_step == 4
    small = _game(option_set="2x2")
    _run(small)
    assert small.report().floats == 2 + n + 4 and small.report().qps_per_step == 2


def test_cooperative_game_agents_in_threads_give_the_same_inputs():
    sequential = _run(_game())
    threaded = _run(_game(threads=True))
    np.testing.assert_array_equal(threaded, sequential)


def test_cooperative_game_refuses_an_unknown_option_set():
    with pytest.raises(ValueError, match="option_set"):
        _game(option_set="4x4")
