"""The Rust agent engines behind the Channel: bulk messages and the ADMM group's guards."""

import os

import numpy as np
import pytest
from partitioned_plants import random_design

from hdmpc.comm import Bulk, Channel, Faults, offsets_of
from hdmpc.controllers import CONTROLLERS, MpcTuning


def _bulk(pairs, sizes):
    senders = np.array([s for s, _ in pairs], dtype=np.int64)
    receivers = np.array([r for _, r in pairs], dtype=np.int64)
    offsets = offsets_of(sizes)
    return Bulk(senders, receivers, offsets, np.arange(offsets[-1], dtype=np.float64))


def test_bulk_messages_are_counted_and_lost_as_single_messages_are():
    pairs, sizes = [(0, 1), (1, 2), (2, 0), (0, 2)], [3, 1, 2, 4]
    faults = Faults(message_loss=0.5, seed=7)
    one_by_one, in_bulk = (Channel(["a", "b", "c"], faults=faults) for _ in range(2))
    bulk = _bulk(pairs, sizes)
    for k, (s, r) in enumerate(pairs):
        payload = bulk.data[bulk.offsets[k]: bulk.offsets[k + 1]]
        one_by_one.send("abc"[s], "abc"[r], "x", payload)
    in_bulk.send_bulk("x", bulk)
    arrived = in_bulk.receive_bulk("x")
    expected = [(m.sender, m.receiver, list(m.payload))
                for name in "abc" for m in one_by_one.receive(name, "x")]
    got = [("abc"[s], "abc"[r], list(arrived.data[arrived.offsets[k]: arrived.offsets[k + 1]]))
           for k, (s, r) in enumerate(zip(arrived.senders, arrived.receivers))]
    assert sorted(got) == sorted(expected)
    assert 0 < len(arrived) < len(pairs)  # seed 7 loses some and keeps some
    assert in_bulk.messages_lost == one_by_one.messages_lost
    for ch in (one_by_one, in_bulk):
        ch.end_sample()
    assert in_bulk.mean_floats_per_agent() == one_by_one.mean_floats_per_agent() == sum(sizes) / 3
    assert in_bulk.mean_transmissions_per_agent() == 4 / 3


@pytest.mark.parametrize("bad, match", [
    (Bulk(np.array([0]), np.array([0]), np.array([0, 1]), np.zeros(1)), "itself"),
    (Bulk(np.array([0]), np.array([5]), np.array([0, 1]), np.zeros(1)), "receivers"),
    (Bulk(np.array([0]), np.array([1]), np.array([0, 2]), np.zeros(1)), "offsets"),
    (Bulk(np.array([0]), np.array([1]), np.array([0, 1]), np.array([np.nan])), "NaN"),
])
def test_bad_bulks_are_refused_with_a_clear_error(bad, match):
    with pytest.raises(ValueError, match=match):
        Channel(["a", "b"]).send_bulk("x", bad)


def test_admm_group_refuses_bulks_it_cannot_read():
    ctrl = CONTROLLERS["admm"](random_design(5, 3), MpcTuning(horizon=5))
    ctrl.step(np.zeros(ctrl.design.model.ny), np.zeros(len(ctrl.design.tracked)))
    group, active = ctrl.group, [True] * 3
    copies = group.solve(active)
    wrong = Bulk(copies.senders, copies.receivers, copies.offsets, copies.data)
    with pytest.raises(ValueError, match="copies"):
        short = Bulk(wrong.senders[:1], wrong.receivers[:1], np.array([0, 1]), wrong.data[:1])
        group.average(active, short)
    with pytest.raises(ValueError, match="active"):
        group.solve([True])
    with pytest.raises(ValueError, match="bulk"):
        group.update_duals(active, Bulk(np.array([0]), np.array([1]), np.array([0, 3]), np.zeros(1)))


@pytest.mark.parametrize("scheme", ["admm", "serial", "sd-dmpc-kf"])
def test_local_solves_on_any_number_of_threads_give_the_sequential_plans(scheme):
    design = random_design(11, 4)
    y, s = np.full(design.model.ny, 0.1), np.zeros(len(design.tracked))
    runs = []
    for threads in (1, 2, 3, True):
        ctrl = CONTROLLERS[scheme](design, MpcTuning(horizon=6), threads=threads)
        assert ctrl.threads == (os.cpu_count() if threads is True else threads)
        runs.append([ctrl.step(y, s) for _ in range(3)])
    for run in runs[1:]:
        np.testing.assert_array_equal(np.array(runs[0]), np.array(run))


def test_a_thread_count_is_checked_by_name():
    design = random_design(3, 2)
    for bad, error in ((0, ValueError), (-2, ValueError), (2.0, TypeError), ("2", TypeError)):
        with pytest.raises(error, match="threads"):
            CONTROLLERS["admm"](design, MpcTuning(horizon=4), threads=bad)


def test_an_engine_owns_its_agents_qps_and_their_facades_say_so():
    ctrl = CONTROLLERS["serial"](random_design(5, 3), MpcTuning(horizon=5))
    qp = ctrl.agents[0].local.qp
    assert qp.n_variables > 0 and qp.solver_name  # the description stays
    with pytest.raises(ValueError, match="handed to an agent engine"):
        qp.solve(np.zeros(qp.model.nx))
    ctrl.reset()  # nothing to forget in the façade: no error


def test_the_target_layer_takes_each_senders_newest_report_and_refuses_a_malformed_one():
    ctrl = CONTROLLERS["admm"](random_design(4, 3), MpcTuning(horizon=4))
    layer, channel = ctrl.targets, ctrl.channel
    view = ctrl.views[1]
    sender, receiver = channel.index[view.name], channel.index["targets"]
    k = len(view.states)

    def reports(*payloads):
        return Bulk.of([sender] * len(payloads), [receiver] * len(payloads), payloads)

    channel.send_bulk("disturbance", reports(np.full(k, 1.0), np.full(k, 2.0)))
    layer.publish(np.zeros(len(ctrl.design.tracked)))
    np.testing.assert_array_equal(layer.disturbance[view.states], np.full(k, 2.0))
    channel.send_bulk("disturbance", reports(np.zeros(k + 7)))
    with pytest.raises(ValueError, match="disturbance: a report of"):
        layer.publish(np.zeros(len(ctrl.design.tracked)))
