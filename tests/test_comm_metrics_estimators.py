import numpy as np
import pytest

from hdmpc import Channel, FourTank, OffsetFreeEstimator
from hdmpc.comm import Faults, Outage
from hdmpc.estimators import EstimatorBank
from hdmpc.metrics import change_times, settling_times, transient_index


def test_channel_counts_floats_and_transmissions_per_agent_per_sample():
    ch = Channel(["a", "b"])
    ch.send("a", "b", "plan", np.zeros(5))
    ch.send("b", "a", "cost", 1.0)
    assert [m.floats for m in ch.receive("b", "plan")] == [5]
    assert ch.receive("b", "plan") == []
    ch.end_sample()
    ch.end_sample()
    assert ch.mean_floats_per_agent() == pytest.approx(6 / 4)
    assert ch.mean_transmissions_per_agent() == pytest.approx(2 / 4)
    with pytest.raises(ValueError, match="receiver"):
        ch.send("a", "c", "x", 1.0)



@pytest.mark.parametrize("outages", [(), (Outage("b", 10.0, 25.0),)])
def test_end_samples_closes_what_as_many_end_sample_calls_would(outages):
    """A run kept in Rust closes its samples in one call (the regulation MPC's `simulate`)."""
    def channel():
        ch = Channel(["a", "b"], faults=Faults(outages=outages), ts_s=5.0)
        ch.send("a", "b", "plan", np.zeros(3))
        ch.end_sample()
        ch.send("b", "a", "cost", 1.0)
        return ch

    one_by_one, at_once = channel(), channel()
    for _ in range(7):
        one_by_one.end_sample()
    at_once.end_samples(7)
    at_once.end_samples(0)
    counters = ("samples", "floats_total", "transmissions_total", "outage_samples", "messages_sent")
    assert [getattr(at_once, c) for c in counters] == [getattr(one_by_one, c) for c in counters]
    assert at_once.samples == 8 and at_once.outage_samples == (3 if outages else 0)
    with pytest.raises(ValueError, match="count"):
        at_once.end_samples(-1)

def test_settling_is_measured_against_the_final_value():
    t = np.arange(0, 100.0, 1.0)
    s = np.where(t < 50, 0.0, 1.0)[:, None]
    h = np.where(t < 50, 0.0, 0.8 * (1 - np.exp(-(t - 50) / 5.0)))[:, None]  # offset of 0.2
    changes = change_times(t, s)
    assert changes == [50.0]
    (ts,) = settling_times(t, h, s, changes, band_fraction=0.05)
    # |0.8 e^{-τ/5} − 0.8 e^{-49/5}| ≤ 0.05 from τ ≈ 5 ln(16) ≈ 13.9 s on.
    assert ts == pytest.approx(14.0)
    jt = transient_index(t, h, s, np.zeros((100, 1)), np.zeros((100, 1)), changes, [ts])
    assert jt == pytest.approx(float(((h - s)[50:64] ** 2).sum()))


def test_offset_free_estimator_recovers_plant_model_mismatch():
    plant = FourTank()
    model = plant.linear_model(5.0)
    est = OffsetFreeEstimator(model)
    h0 = np.array(plant.params.h0_m)
    q0 = np.array(plant.params.q0_m3h)
    h = h0.copy()
    u = np.array([0.3, -0.2])
    for _ in range(600):
        x_hat, d_hat = est.correct(h - h0)
        est.predict(u)
        h = plant.step(h, q0 + u, 5.0)
    x_hat, d_hat = est.correct(h - h0)
    # At steady state the disturbance closes the gap between the linear model and the plant.
    np.testing.assert_allclose(x_hat, h - h0, atol=1e-6)
    np.testing.assert_allclose(model.a @ x_hat + model.b @ u + d_hat, x_hat, atol=1e-6)


def test_estimator_accepts_strided_arrays():
    plant = FourTank()
    est = OffsetFreeEstimator(plant.linear_model(5.0))
    y = np.asfortranarray(np.zeros((3, 4)))[1]
    u = np.zeros((4, 2), order="F")[0]
    assert not u.flags.c_contiguous
    est.correct(y)
    est.predict(u)


def test_a_bank_of_estimators_corrects_each_as_its_own_estimator_would():
    plant = FourTank()
    model = plant.linear_model(5.0)
    rng = np.random.default_rng(3)
    alone = [OffsetFreeEstimator(model) for _ in range(3)]
    banked = [OffsetFreeEstimator(model) for _ in range(3)]
    outputs = [np.array([0, 1, 2, 3]), np.array([3, 2, 1, 0]), np.array([1, 0, 3, 2])]
    y_op = [rng.normal(size=4) for _ in range(3)]
    bank = EstimatorBank(banked, outputs, y_op)
    for _ in range(5):
        y = np.asfortranarray(rng.normal(size=(2, 4)))[1]  # strided, as a row of a log
        got = bank.correct([2, 0], y)
        for (x, d), k in zip(got, [2, 0]):
            x_alone, d_alone = alone[k].correct(y[outputs[k]] - y_op[k])
            np.testing.assert_array_equal(x, x_alone)
            np.testing.assert_array_equal(d, d_alone)
        u = rng.normal(size=2)
        for e in (*alone, *banked):
            e.predict(u)
    assert not bank.correct([], np.zeros(4))
    bad = (([3], np.zeros(4), "agents"), ([0], np.zeros(3), "y"), ([1], np.full(4, np.nan), "y"))
    for agents, y, name in bad:
        with pytest.raises(ValueError, match=name):
            bank.correct(agents, y)
    with pytest.raises(ValueError, match="y_op"):
        EstimatorBank(banked, outputs, y_op[:2])
