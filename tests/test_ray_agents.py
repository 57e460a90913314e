"""Agents on Ray actors (`transport`): the same numbers and inputs as in one process for the
four-tank rows and the tank ring at M = 50 on two actors, bulk messages routed between shards, and
the failures: a killed actor and a silent one name their agents. One local Ray instance of 2 CPUs
for the module; skipped without Ray (`pip install ".[ray]"`; `.ci/run` installs it)."""

import json
import os
import signal
import threading

import numpy as np
import pytest

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import (
    FourTankExperiment,
    MonteCarlo,
    fourtank_design,
    run_controller,
    run_montecarlo,
)
from hdmpc.benchmarks.scale import SCALE_CONTROLLERS, RingExperiment, ring_design, run_ring
from hdmpc.comm import Bulk, Channel, Faults, Outage
from hdmpc.controllers import CONTROLLERS, SerialDmpc
from hdmpc.plants import TankRing
from hdmpc.transport import AgentsLostError, Mailbox, RayAgents, Shard, shard_names

ray = pytest.importorskip("ray")

SHORT = FourTankExperiment(n_samples=40, schedule=((0.0, 0.65, 0.65), (70.0, 0.30, 0.30),
                                                   (140.0, 0.50, 0.75)), index_window_s=(35.0, 200.0))
"""Three phases in 200 s: two set-point changes inside the index window."""
DISTRIBUTED = ("cooperative-game", "sd-dmpc", "sd-dmpc-kf", "bargaining-game", "serial", "admm")


@pytest.fixture(scope="module")
def session():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture(scope="module")
def actors(session):
    """Two actors per controller, in the module's Ray session (left running)."""
    with RayAgents(2) as agents:
        yield agents


def test_shards_are_contiguous_and_balanced():
    names = [f"a{k}" for k in range(7)]
    assert shard_names(names, 3) == [["a0", "a1", "a2"], ["a3", "a4"], ["a5", "a6"]]
    assert shard_names(names, 7) == [[n] for n in names]
    for bad, match in ((0, "workers: expected an integer in 1"), (8, "workers: expected at most 7")):
        with pytest.raises(ValueError, match=match):
            shard_names(names, bad)


def _two_shards(agents, services=()):
    """Shard 0 hosting agents[:2] and shard 1 the rest, wired to each other in this process."""
    plan = [list(agents[:2]), list(agents[2:])]
    shards = [Shard(k, plan, Mailbox(), timeout_s=10.0) for k in range(2)]
    for s in shards:
        s.connect({k: other.mailbox.deliver for k, other in enumerate(shards)})
        s.channel_like(Channel(agents, services))
    return shards


def _in_threads(*calls):
    """Runs the shards' halves of a round at once (each waits for the other at the barrier)."""
    out = [None] * len(calls)

    def run(k):
        out[k] = calls[k]()

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(calls))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=20)
    return out


def test_messages_cross_shards_at_the_barrier_in_one_process_order():
    names = ["a", "b", "c", "d"]
    shards = _two_shards(names)
    senders = ["d", "a", "c", "b"]  # the round's items: shards interleaved

    def half(shard):
        def send(p):
            shard.channel.send(senders[p], "b" if senders[p] != "b" else "c", "x", [float(p)])
            return senders[p]
        return lambda: shard.round(send, [shard.homes[n] for n in senders])

    results = _in_threads(half(shards[0]), half(shards[1]))
    assert results == [senders, senders]  # every item's result in every shard
    inbox = shards[0].channel.receive("b", "x")
    assert [m.sender for m in inbox] == ["d", "a", "c"]  # the items' order, not the shards'
    assert [m.sender for m in shards[1].channel.receive("c", "x")] == ["b"]
    assert shards[1].channel.receive("b", "x") == []  # b lives in shard 0 only
    for s in shards:
        s.channel.end_sample()
    # Each message counted once, by its sender's shard: 2 + 2 of the 4 messages.
    assert [s.channel.transmissions_total for s in shards] == [2, 2]


def test_bulk_messages_are_split_by_the_receivers_shard():
    names = ["a", "b", "c", "d"]
    shards = _two_shards(names)
    bulk = Bulk(np.array([0, 1, 0]), np.array([2, 3, 1]), np.array([0, 1, 3, 4]), np.array([1.0, 2, 3, 4]))

    def sends_bulk(shard):
        def work(p):
            if p == 0:
                shard.channel.send_bulk("z", bulk)
        return lambda: shard.round(work, [0, 1])

    _in_threads(sends_bulk(shards[0]), sends_bulk(shards[1]))
    here, there = (s.channel.receive_bulk("z") for s in shards)
    np.testing.assert_array_equal(here.receivers, [1])  # a → b stays in shard 0
    np.testing.assert_array_equal(here.data, [4.0])
    np.testing.assert_array_equal(there.receivers, [2, 3])  # to c and d, in the order sent
    np.testing.assert_array_equal(there.data, [1.0, 2.0, 3.0])
    for s in shards:
        s.channel.end_sample()
    assert shards[0].channel.floats_total == 4 and shards[1].channel.floats_total == 0


def test_a_message_sent_outside_a_round_is_an_error():
    shard = _two_shards(["a", "b", "c"])[0]
    shard.channel.send("a", "c", "x", [1.0])
    with pytest.raises(RuntimeError, match="outside a communication round"):
        shard.channel.end_sample()


def _same(a, b, keys):
    for key in keys:
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-9, abs=0.0), key


@pytest.mark.parametrize("name", DISTRIBUTED)
def test_four_tank_rows_are_the_same_on_two_actors(actors, name):
    local = run_controller(name, SHORT, max_iterations=20)
    remote = run_controller(name, SHORT, max_iterations=20, transport=actors)
    _same(local, remote, ("J", "J_t", "t_s"))
    _same(local.report, remote.report,
          ("floats", "transmissions", "qps_per_step", "solver_iterations_per_qp"))
    assert remote.report.events == local.report.events
    np.testing.assert_array_equal(remote.q, local.q)  # the inputs, sample by sample


def test_a_montecarlo_run_with_its_agents_on_actors_is_the_local_one(actors):
    mc = MonteCarlo(noise_m=0.005, mismatch=0.05, seeds=(4,), message_loss=0.1)
    local = run_montecarlo(["serial"], mc, SHORT, max_iterations=20).row("serial")
    remote = run_montecarlo(["serial"], mc, SHORT, max_iterations=20, transport=actors).row("serial")
    assert remote["J_runs"] == pytest.approx(local["J_runs"], rel=1e-9, abs=0.0)
    assert remote["messages_lost"] == local["messages_lost"] > 0


def _ring_inputs(controller, ring, experiment):
    """The inputs of a closed loop on the ring, and the controller's report."""
    h, inputs = np.array(ring.params.h0_m), []
    controller.set_faults(experiment.faults)
    for sp in experiment.setpoints():
        inputs.append(controller.step(h, sp))
        h = ring.step(h, inputs[-1], experiment.ts_s)
    return np.array(inputs), controller.report()


RING = RingExperiment(units=50, samples=6, faults=Faults(0.1, (Outage("agent26", 5.0, 20.0),), seed=3))
"""The ring at M = 50, with message loss and an outage of an agent at the shards' border."""


@pytest.mark.parametrize("name", ["serial", "admm", "sd-dmpc-kf", "cooperative-game"])
def test_the_ring_of_50_on_two_actors_applies_the_same_inputs(actors, name):
    ring = TankRing(RING.units)
    design, cls = ring_design(ring, RING.ts_s), SCALE_CONTROLLERS[name]
    options = {"max_iterations": RING.max_iterations} if cls.iterative else {}
    in_process = cls(design, RING.tuning(), **options)
    local = _ring_inputs(in_process, ring, RING)
    controller = actors.build(cls, design, RING.tuning(), **options)
    try:
        remote = _ring_inputs(controller, ring, RING)
        iterations = controller.iterations
    finally:
        controller.close()
    np.testing.assert_array_equal(remote[0], local[0])
    a, b = local[1], remote[1]
    assert b.messages_lost == a.messages_lost > 0 and b.outage_samples == a.outage_samples == 3
    _same(a, b, ("floats", "transmissions", "qps_per_step"))
    assert (b.messages_sent, b.events) == (a.messages_sent, a.events)
    assert iterations == getattr(in_process, "iterations", [])


def test_run_ring_gives_the_same_indices_on_two_actors(actors):
    local, remote = run_ring("admm", RING), run_ring("admm", RING, actors)
    _same(local, remote, ("J", "floats", "transmissions", "iterations", "max_level_violation_m"))
    assert set(actors.info().worker_pids).isdisjoint({os.getpid()})


def test_controllers_without_agents_on_a_channel_stay_in_this_process(actors):
    design = fourtank_design(FourTankParams(), 5.0)
    for name in ("decentralized", "centralized-regulation"):
        controller = actors.build(CONTROLLERS[name], design, CONTROLLERS[name].default_tuning())
        assert type(controller) is CONTROLLERS[name]
    assert not actors.hosts(SCALE_CONTROLLERS["centralized-regulation"])


def test_more_workers_than_agents_is_refused(session):
    design = fourtank_design(FourTankParams(), 5.0)
    with RayAgents(3) as three, pytest.raises(ValueError, match=r"workers: expected at most 2 \(one agent"):
        three.build(SerialDmpc, design, SerialDmpc.default_tuning())


def _ring_controller(agents, units=6):
    ring = TankRing(units)
    design = ring_design(ring, 5.0)
    return ring, agents.build(SerialDmpc, design, RingExperiment(units=units).tuning(), max_iterations=5)


def _step(controller, ring, samples):
    h = np.array(ring.params.h0_m)
    for _ in range(samples):
        h = ring.step(h, controller.step(h, np.full(ring.units, 0.65)), 5.0)


def test_reset_and_faults_reach_every_actor(actors):
    ring = TankRing(4)
    design, tuning = ring_design(ring, 5.0), RingExperiment(units=4).tuning()

    def inputs(controller):
        with pytest.raises(ValueError, match="agent_outage: expected agents from"):
            controller.set_faults(Faults(outages=(Outage("agent9", 0.0, 5.0),)))
        controller.set_faults(Faults(0.2, (Outage("agent3", 5.0, 15.0),), seed=1))
        h, out = np.array(ring.params.h0_m), []
        for k in range(6):
            if k == 3:
                controller.reset()  # estimates and plans forgotten; the channel's count goes on
            out.append(controller.step(h, np.full(4, 0.5)))
            h = ring.step(h, out[-1], 5.0)
        return np.array(out)

    local = inputs(SerialDmpc(design, tuning, max_iterations=5))
    controller = actors.build(SerialDmpc, design, tuning, max_iterations=5)
    try:
        np.testing.assert_array_equal(inputs(controller), local)
    finally:
        controller.close()


def test_a_killed_actor_ends_the_run_naming_its_agents(actors):
    ring, controller = _ring_controller(actors)
    try:
        _step(controller, ring, 2)
        os.kill(controller.pids[1], signal.SIGKILL)  # shard 1's process, between two samples
        with pytest.raises(AgentsLostError, match=r"agents agent4, agent5, agent6 lost \(sample 2: their "
                                                  r"Ray worker died\); the run is stopped") as caught:
            _step(controller, ring, 1)
        assert caught.value.agents == ["agent4", "agent5", "agent6"]
        with pytest.raises(RuntimeError, match="spent by an earlier failure"):
            _step(controller, ring, 1)
    finally:
        controller.close()


def test_an_actor_killed_inside_a_sample_is_named_too(actors):
    ring, controller = _ring_controller(actors)
    try:
        _step(controller, ring, 1)
        killer = threading.Timer(0.3, os.kill, (controller.pids[0], signal.SIGKILL))
        killer.start()  # while samples run: shard 1 is left waiting at a barrier, then stopped
        with pytest.raises(AgentsLostError, match=r"agents agent1, agent2, agent3 lost \(sample \d+: their "
                                                  r"Ray worker died\)") as caught:
            _step(controller, ring, 500)
        killer.join()
        assert caught.value.agents == ["agent1", "agent2", "agent3"]
    finally:
        controller.close()


def test_a_silent_actor_is_named_after_the_round_timeout(session):
    with RayAgents(2, round_timeout_s=2.0) as agents:
        ring, controller = _ring_controller(agents)
        pid = controller.pids[0]
        try:
            _step(controller, ring, 1)
            os.kill(pid, signal.SIGSTOP)  # alive but silent: shard 1 waits for it at a barrier
            with pytest.raises(AgentsLostError, match=r"agents agent1, agent2, agent3 lost \(sample 1: "
                                                      r"silent at a barrier for 2 s\)"):
                _step(controller, ring, 1)
        finally:
            os.kill(pid, signal.SIGCONT)
            controller.close()


@pytest.mark.parametrize(("options", "message"), [({"penalty": -1.0}, "penalty"),
                                                  ({"threads": True}, "threads: a controller whose agents")])
def test_an_error_in_the_actors_keeps_its_class(actors, options, message):
    ring = TankRing(4)
    with pytest.raises(ValueError, match=message):
        actors.build(SerialDmpc, ring_design(ring, 5.0), RingExperiment(units=4).tuning(), **options)


def test_cli_scale_of_one_run_places_its_agents_and_records_them(session, tmp_path, run_cli):
    proc = run_cli("scale", "--units", "4", "--controllers", "serial", "--samples", "6", "--backend", "ray",
                   "--ray-address", session, "--workers", "2", "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "with each run's agents on 2 Ray actors" in proc.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    backend = doc["backend"]
    assert (backend["name"], backend["workers"], backend["hosts"], backend["address"]) == \
        ("ray", 2, "agents", session)
    assert len(backend["worker_pids"]) == 2
    local = run_ring("serial", RingExperiment(units=4, samples=6))
    assert doc["runs"][0]["J"] == pytest.approx(local.J, rel=1e-9, abs=0.0)
    assert doc["runs"][0]["floats"] == pytest.approx(local.floats, rel=1e-9, abs=0.0)

