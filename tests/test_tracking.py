"""Centralized MPC for tracking with Limon et al.'s invariant set for tracking (Automatica 2008)."""

import numpy as np
import pytest

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import fourtank_design, run_controller
from hdmpc.controllers import MpcTuning
from hdmpc.controllers.centralized_tracking import tracking_invariant_set
from hdmpc.models import dlqr
from hdmpc.mpc import MpcProblem


@pytest.fixture(scope="module")
def design():
    return fourtank_design(FourTankParams(), 5.0)


@pytest.fixture(scope="module")
def omega(design):
    return tracking_invariant_set(design, MpcTuning())


def _extended(design):
    a, b = design.model.a, design.model.b
    q, r = MpcTuning().weights(design)
    k, _ = dlqr(a, b, q, r)
    return a, b, k, np.linalg.solve(np.eye(4) - a, b)


def test_set_is_invariant_and_admissible_under_the_terminal_law(design, omega):
    """Boundary points found by shooting rays from (e, θ) = 0: one step of the terminal law keeps
    them in the set, and their state and input satisfy the limits."""
    a, b, k, m_x = _extended(design)
    g = np.hstack([omega.a[:, :4], omega.a[:, 8:]])  # rows on (e, θ), from G_e (x_N − x_s) + G_θ u_s
    np.testing.assert_allclose(omega.a[:, 4:8], -omega.a[:, :4])
    assert (omega.b > 0).all()  # (e, θ) = 0, the operating point, is inside
    (x_lo, x_hi), (u_lo, u_hi) = design.deviation_bounds()
    rng = np.random.default_rng(0)
    d = rng.normal(size=(3000, 6))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    reach = np.min(np.where(d @ g.T > 0, omega.b / np.maximum(d @ g.T, 1e-300), np.inf), axis=1)
    z = d * reach[:, None]
    e, theta = z[:, :4], z[:, 4:]
    x, u = e + theta @ m_x.T, -e @ k.T + theta
    assert (x >= x_lo - 1e-7).all() and (x <= x_hi + 1e-7).all()
    assert (u >= u_lo - 1e-7).all() and (u <= u_hi + 1e-7).all()
    nxt = np.hstack([e @ (a - b @ k).T, theta])
    assert (nxt @ g.T <= omega.b + 1e-7).all()


def test_set_holds_the_benchmark_steady_states(design, omega):
    """Every set-point of the schedule has a linear-model steady state (x_s, u_s) with e = 0 in
    Ω_t^λ (they lie inside λ (X × U), the (0.50, 0.75) one with h4 0.10 m below its limit)."""
    from hdmpc.models import steady_state_target

    for s in ((0.65, 0.65), (0.30, 0.30), (0.50, 0.75), (0.90, 0.75)):
        x_s, u_s, _ = steady_state_target(design.model.a, design.model.b, design.tracked,
                                          np.array(s) - design.x_op[:2])
        assert (omega.a @ np.concatenate([x_s, x_s, u_s]) <= omega.b).all()
    # Outside λ (X × U) no steady state is in the set, even with e = 0.
    u_big = np.array(FourTankParams().q_max_m3h) - design.u_op
    x_big = np.linalg.solve(np.eye(4) - design.model.a, design.model.b @ u_big)
    assert not (omega.a @ np.concatenate([x_big, x_big, u_big]) <= omega.b).all()


def test_set_size_and_lambda_are_recorded(omega, design):
    assert omega.lam == 0.99 and omega.rows == omega.a.shape[0] > 100
    assert omega.iterations > 10 and omega.seconds > 0
    assert tracking_invariant_set(design, MpcTuning()) is omega  # kept for the process


def test_set_is_kept_on_disk_and_a_broken_file_is_recomputed(design, tmp_path, monkeypatch):
    from hdmpc.controllers import centralized_tracking as ct

    monkeypatch.setenv("HDMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(ct, "_CACHE", {})
    first = tracking_invariant_set(design, MpcTuning(), 0.9)
    (path,) = tmp_path.glob("tracking-set-*.npz")
    monkeypatch.setattr(ct, "_CACHE", {})
    monkeypatch.setattr(ct, "_compute", None)  # a recomputation would fail
    again = tracking_invariant_set(design, MpcTuning(), 0.9)
    np.testing.assert_array_equal(again.a, first.a)
    np.testing.assert_array_equal(again.b, first.b)
    assert (again.iterations, again.seconds) == (first.iterations, first.seconds)
    path.write_bytes(b"not an npz file")
    monkeypatch.undo()
    monkeypatch.setenv("HDMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(ct, "_CACHE", {})
    fresh = tracking_invariant_set(design, MpcTuning(), 0.9)
    np.testing.assert_array_equal(fresh.b, first.b)


def test_tracking_mpc_is_within_30_percent_of_the_regulation_mpc():
    """Issue 10's target at the table's N = 5 (the terminal equality gave 1.83×)."""
    track, reg = run_controller("centralized-tracking"), run_controller("centralized-regulation")
    assert track.J <= 1.3 * reg.J
    assert track.report.fallbacks == 0
    assert track.max_level_violation_m() == 0.0
    omega = track.summary()["design"]["terminal_set"]
    assert omega["lambda"] == 0.99 and omega["rows"] > 100 and omega["offline_s"] > 0


@pytest.mark.parametrize("lam", [0.0, 1.0, -0.5, 1.5])
def test_lambda_outside_the_unit_interval_is_refused(design, lam):
    with pytest.raises(ValueError, match="lam: expected a contraction factor in"):
        tracking_invariant_set(design, MpcTuning(), lam)


def test_problem_refuses_a_terminal_set_it_cannot_use(design, omega):
    q, r = MpcTuning().weights(design)
    x_b, u_b = design.deviation_bounds()
    args = (design.model, 5, q, r, x_b, u_b)
    tracking = (design.tracked, np.eye(2))
    with pytest.raises(ValueError, match="terminal_set: a set on"):
        MpcProblem(*args, terminal_set=(omega.a, omega.b))
    with pytest.raises(ValueError, match="terminal: expected 'free'"):
        MpcProblem(*args, tracking=tracking, terminal="equality", terminal_set=(omega.a, omega.b))
    with pytest.raises(ValueError, match="terminal_set\\[0\\]"):
        MpcProblem(*args, tracking=tracking, terminal_set=(omega.a[:, :9], omega.b))
