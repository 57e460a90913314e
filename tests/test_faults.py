"""Message loss and agent outages in the channel: every distributed scheme survives them."""

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hdmpc.benchmarks.fourtank import FourTankExperiment, fourtank_design
from hdmpc.comm import Channel, Faults, Outage
from hdmpc.controllers import CONTROLLERS
from hdmpc.metrics import stage_cost
from hdmpc.plants import FourTank

DISTRIBUTED = ["cooperative-game", "sd-dmpc", "sd-dmpc-kf", "bargaining-game", "serial", "admm"]
EXP = FourTankExperiment()


def _run(name, faults, samples, start=0, horizon=None, after_step=None):
    """`samples` samples of the benchmark schedule from sample `start`, from h⁰; returns the
    applied inputs, levels and the controller. `after_step(k, controller)` after each step."""
    plant = FourTank()
    design = fourtank_design(plant.params, EXP.ts_s)
    cls = CONTROLLERS[name]
    ctrl = cls(design, cls.default_tuning(horizon))
    ctrl.set_faults(faults)
    h = np.array(plant.params.h0_m)
    lo, hi = plant.input_bounds()
    inputs, levels = [], []
    for s in EXP.setpoints()[start: start + samples]:
        u = ctrl.step(h, s)
        assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9), (name, u)
        if after_step is not None:
            after_step(len(inputs), ctrl)
        inputs.append(u)
        h = plant.step(h, u, EXP.ts_s)
        levels.append(h)
    return np.array(inputs), np.array(levels), ctrl


@pytest.mark.parametrize("name", DISTRIBUTED)
def test_without_loss_the_run_is_the_fault_free_one_bit_for_bit(name):
    clean, *_ = _run(name, Faults(), 30, horizon=5)
    seeded, *_ = _run(name, Faults(message_loss=0.0, seed=99), 30, horizon=5)
    np.testing.assert_array_equal(clean, seeded)


@pytest.mark.parametrize("name", ["serial", "admm", "bargaining-game"])
def test_the_same_seed_gives_the_same_faulty_run(name):
    a, *_ = _run(name, Faults(message_loss=0.3, seed=5), 30, horizon=5)
    b, *_ = _run(name, Faults(message_loss=0.3, seed=5), 30, horizon=5)
    c, *_ = _run(name, Faults(message_loss=0.3, seed=6), 30, horizon=5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(DISTRIBUTED), loss=st.floats(0.0, 0.6), seed=st.integers(0, 1000),
       window=st.tuples(st.integers(0, 30), st.integers(1, 30)), agent=st.sampled_from(["agent1", "agent2"]))
def test_any_loss_pattern_and_outage_leaves_inputs_in_range(name, loss, seed, window, agent):
    start = window[0] * EXP.ts_s
    outage = Outage(agent, start, start + window[1] * EXP.ts_s)
    faults = Faults(message_loss=loss, outages=(outage,), seed=seed)
    _, levels, ctrl = _run(name, faults, 40, horizon=5)
    report = ctrl.report()
    assert np.isfinite(levels).all()
    assert report.outage_samples == min(window[1], max(0, 40 - window[0]))
    assert report.messages_lost <= report.messages_sent


def _window_cost(inputs, levels, start):
    """J (spec eq. 2.2) over the run's samples: levels h1, h2 against the set-points, flows
    against their steady values."""
    plant = FourTank()
    s = EXP.setpoints()[start: start + len(inputs)]
    steady = {tuple(sp): plant.steady_state(*sp)[1] for sp in np.unique(s, axis=0)}
    q_s = np.array([steady[tuple(sp)] for sp in s])
    return float(stage_cost(levels[:, :2], s, inputs, q_s).sum())


LOSSY_RUN = (1400, 800)
"""Samples 1400–2199 of the benchmark: its last two set-point steps."""


def _lossy_runs(name, p):
    """The lossy run of each seed (0, 1): its inputs and levels, after checking the channel
    lost about a fraction p and every iterative scheme (and the cooperative game) voided rounds."""
    start, samples = LOSSY_RUN
    for seed in (0, 1):
        inputs, levels, ctrl = _run(name, Faults(message_loss=p, seed=seed), samples, start=start)
        r = ctrl.report()
        n = r.messages_sent
        assert abs(r.messages_lost / n - p) <= 3 * np.sqrt(p * (1 - p) / n)
        if ctrl.iterative or name == "cooperative-game":
            assert ctrl.events()["rounds_void_by_loss"] > 0
        yield inputs, levels


def _assert_within_five_cm(levels):
    plant = FourTank()
    lo, hi = plant.state_bounds()
    assert levels.min() >= lo.min() - 0.05, levels.min(axis=0)
    assert (levels.max(axis=0) <= hi + 0.05).all(), levels.max(axis=0)
    assert (levels.max(axis=0) < plant.params.height_m).all(), levels.max(axis=0)  # no spill


@pytest.mark.parametrize("name", DISTRIBUTED)
def test_at_twenty_percent_loss_j_stays_within_one_and_a_half_times_the_fault_free_one(name):
    start, samples = LOSSY_RUN
    clean = _window_cost(*_run(name, Faults(), samples, start=start)[:2], start)
    for inputs, levels in _lossy_runs(name, 0.2):
        _assert_within_five_cm(levels)
        assert _window_cost(inputs, levels, start) <= 1.5 * clean


@pytest.mark.parametrize("name", DISTRIBUTED)
def test_at_forty_percent_loss_no_tank_spills_and_levels_stay_within_five_cm(name):
    for _, levels in _lossy_runs(name, 0.4):
        _assert_within_five_cm(levels)


@dataclass(frozen=True)
class LoseOne(Faults):
    """Loses the messages of one (sample, sender, receiver, topic) and nothing else."""

    message: tuple[int, str, str, str] = (0, "", "", "")

    def lost(self, sample, sender, receiver, topic, number):
        return (sample, sender, receiver, topic) == self.message


def test_a_lost_cost_table_leaves_the_two_agents_knowing_what_the_other_applied():
    """At sample 3 of the schedule the fault-free game takes the wishes, (2, 2). Agent 1's table
    to agent 2 lost: agent 1 takes the pair, agent 2 falls back to its current plan and asks
    agent 1 for its plan (and tells its own) before the inputs reach the estimators."""
    seen = {}

    def at(k, ctrl):
        a1, a2 = ctrl.agents
        if k == 3:
            seen["picks"] = (a1.plan is a1.edge_options[0][2], a2.plan is a2.edge_options[1][0])
        np.testing.assert_array_equal(a1.book["agent2"].inputs, a2.plan)
        np.testing.assert_array_equal(a2.book["agent1"].inputs, a1.plan)

    _, _, ctrl = _run("cooperative-game", LoseOne(message=(3, "agent1", "agent2", "costs")), 6, horizon=5,
                      after_step=at)
    assert seen["picks"] == (True, True)  # agent 1 took its wish, agent 2 its current plan
    assert ctrl.events()["fallbacks_without_agreement"] == 1 and ctrl.events()["plans_resynced"] == 1
    assert ctrl.report().messages_lost == 1


@pytest.mark.parametrize("name", DISTRIBUTED)
def test_an_agent_down_for_600_s_in_the_last_phase_is_survived(name):
    """Agent 2 is down during [9500, 10100) s of the schedule (samples 1900..2019): its pump
    holds its last flow, agent 1 carries on with its last plans, and agent 2 restarts afresh
    after it. The run starts at sample 1850, and the channel's clock at the run's start."""
    start = 1850
    faults = Faults(outages=(Outage("agent2", (1900 - start) * EXP.ts_s, (2020 - start) * EXP.ts_s),))
    inputs, levels, ctrl = _run(name, faults, 300, start=start, horizon=5)
    down = slice(1900 - start, 2020 - start)
    assert np.all(inputs[down, 1] == inputs[down.start - 1, 1])  # qb held
    assert not np.all(inputs[down.stop:, 1] == inputs[down.start - 1, 1])  # and moving again
    assert ctrl.report().outage_samples == 120
    assert np.isfinite(levels).all()


def test_bad_fault_settings_are_refused():
    with pytest.raises(ValueError, match="message_loss"):
        Faults(message_loss=1.5)
    with pytest.raises(ValueError, match="agent_outage"):
        Outage.parse("agent1:10")
    with pytest.raises(ValueError, match="agent_outage"):
        Outage.parse("agent1:20:10")
    with pytest.raises(ValueError, match="agent_outage"):
        Channel(["a", "b"], faults=Faults(outages=(Outage("c", 0.0, 1.0),)))
    assert Outage.parse("agent1:9500:10100") == Outage("agent1", 9500.0, 10100.0)


def test_cli_fault_options_reach_results_json(tmp_path, run_cli):
    import json

    done = run_cli("fourtank", "--controllers", "admm", "--message-loss", "0.1", "--agent-outage",
                   "agent2:9500:10100", "--no-plots", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    row = json.loads((tmp_path / "results.json").read_text())["controllers"]["admm"]
    assert row["outage_samples"] == 120
    assert 0 < row["messages_lost"] < row["messages_sent"]
    assert row["events"]["iterations_ended_by_loss"] > 0


def test_cli_fault_sweep_prints_and_draws(tmp_path, run_cli):
    import json

    done = run_cli("faults", "--loss", "0,0.3", "--controllers", "serial", "--seeds", "1", "--jobs", "1",
                   "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert "P = 0.3" in done.stdout and "serial" in done.stdout
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["loss_rates"] == [0.0, 0.3]
    rows = doc["controllers"]["serial"]
    assert rows[0]["messages_lost"] == 0 < rows[1]["messages_lost"]
    assert (tmp_path / "faults.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["fourtank", "--message-loss", "1.5"], "--message-loss"),
        (["fourtank", "--agent-outage", "agent9:0:10"], "--agent-outage"),
        (["fourtank", "--agent-outage", "agent1:10:5"], "--agent-outage"),
        (["faults", "--loss", "0,x"], "--loss"),
        (["faults", "--seeds", "0"], "--seeds"),
    ],
)
def test_cli_bad_fault_arguments_exit_2_with_one_line(args, match, run_cli):
    done = run_cli(*args)
    assert done.returncode == 2
    assert match in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_an_observer_that_loses_a_choice_resyncs_on_a_ring_of_three():
    """On the tank ring of three units agent2's pump feeds agent3, which watches the edge
    (agent1, agent2). Losing agent2's choice to agent3 at one sample (each of the first six in
    turn): after every sample every agent's book holds the plan each peer it tracks really
    applied, and each lost choice was repaired by one resync."""
    from hdmpc.benchmarks.scale import RingExperiment, ring_design
    from hdmpc.controllers import CONTROLLERS
    from hdmpc.plants import TankRing

    ring = TankRing(3)
    design = ring_design(ring, 5.0)
    experiment = RingExperiment(units=3, samples=40)
    setpoints = experiment.setpoints()[8:]  # from just before the first step
    resynced = 0
    for lost_at in range(6):
        ctrl = CONTROLLERS["cooperative-game"](design, experiment.tuning())
        ctrl.set_faults(LoseOne(message=(lost_at, "agent2", "agent3", "choice")))
        h = np.array(ring.params.h0_m)
        for s in setpoints[:8]:
            u = ctrl.step(h, s)
            h = ring.step(h, u, 5.0)
            for a in ctrl.agents:
                for j, link in a.view.in_links.items():
                    if link.through_inputs:
                        peer = next(p for p in ctrl.agents if p.name == j)
                        # to round-off: a plan that crossed the channel was shifted or blocked
                        np.testing.assert_allclose(a.book[j].inputs, peer.plan, rtol=0, atol=1e-12)
        assert ctrl.report().messages_lost == 1
        resynced += ctrl.events().get("plans_resynced", 0)
    assert resynced == 6
