"""The Nash bargaining program (`mpc.NashBargaining`, the Rust barrier method) against the same
program as a Clarabel conic program (the bargaining game's solver before issue 21): one
optimum to the conic solver's accuracy, and no bargain exactly where none exists."""

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from hdmpc.mpc import BARGAIN_MIN_GAIN, ConicProgram, NashBargaining


def conic_bargain(hessians, lo, hi, linear, constants, disagreement):
    """max Σ t_k s.t. (t_k, 1, s_k) ∈ K_exp, s_k ≤ 1 − J_k(U)/d_k as a second-order cone
    ‖(2 L_k U/√d_k, r_k − 1)‖ ≤ r_k + 1 with r_k = 1 − (c_k + g_kᵀU)/d_k − s_k, H_k = L_kᵀL_k,
    and the box: U (None unless solved) and Clarabel's status."""
    n, k = len(lo), len(hessians)
    nz, t, s = n + 2 * k, n, n + k
    rows, rhs = [np.eye(nz)[:n], -np.eye(nz)[:n]], [hi, -lo]
    for i, (h, g, c, d) in enumerate(zip(hessians, linear, constants, disagreement)):
        lam, vec = np.linalg.eigh(h)
        factor = np.sqrt(np.clip(lam, 0.0, None))[:, None] * vec.T
        block = np.zeros((n + 2, nz))
        block[0, s + i] = block[-1, s + i] = 1.0
        block[0, :n] = block[-1, :n] = g / d
        block[1:-1, :n] = -2.0 * factor / np.sqrt(d)
        rows.append(block)
        rhs.append(np.concatenate([[(d - c) / d + 1.0], np.zeros(n), [(d - c) / d - 1.0]]))
    for i in range(k):
        block = np.zeros((3, nz))
        block[0, t + i], block[2, s + i] = -1.0, -1.0
        rows.append(block)
        rhs.append(np.array([0.0, 1.0, 0.0]))
    q = np.zeros(nz)
    q[t:s] = -1.0
    program = ConicProgram(np.zeros((nz, nz)), q, np.vstack(rows), np.concatenate(rhs),
                           [("nonneg", 2 * n)] + [("soc", n + 2)] * k + [("exp", k)])
    sol = program.solve()
    return (sol.x[:n] if sol.solved else None), sol.status


def game(seed: int, n: int, players: int, spread: float):
    """Random players' costs J_k(U) = (U − a_k)ᵀH_k(U − a_k) + e_k (H_k positive semidefinite,
    rank-deficient for n > 1; each player's favourite plan a_k, up to `spread` outside the box;
    e_k > 0 as a sum of squares would have it), a box, and the disagreement point: each player's
    cost at a random plan U^d inside the box, J_k(U^d) = d_k."""
    rng = np.random.default_rng(seed)
    hessians, linear, constants = [], [], []
    for _ in range(players):
        m = rng.standard_normal((n, max(1, n - 1)))
        h, a = m @ m.T, spread * rng.standard_normal(n)
        hessians.append(h)
        linear.append(-2.0 * h @ a)
        constants.append(float(a @ h @ a + rng.uniform(0.01, 0.5)))
    lo, hi = -np.ones(n), np.ones(n)
    start = rng.uniform(-0.9, 0.9, n)
    d = [float(start @ h @ start + g @ start + c) for h, g, c in zip(hessians, linear, constants)]
    return hessians, lo, hi, linear, constants, d, start


def log_value(u, hessians, linear, constants, d):
    gaps = [dk - (u @ h @ u + g @ u + c) for h, g, c, dk in zip(hessians, linear, constants, d)]
    return sum(np.log(x / dk) for x, dk in zip(gaps, d)) if min(gaps) > 0 else -np.inf


@given(st.integers(0, 10_000), st.integers(1, 8), st.integers(1, 4), st.sampled_from([0.1, 1.0, 5.0]))
@example(117, 1, 2, 0.1)  # Clarabel's bargain gains player 1 only 3.3e-10 of its cost: declined
def test_the_barrier_method_reaches_the_conic_programs_optimum(seed, n, players, spread):
    hessians, lo, hi, linear, constants, d, start = game(seed, n, players, spread)
    u, status, _ = NashBargaining(hessians, lo, hi).solve(linear, constants, d, start)
    reference, conic_status = conic_bargain(hessians, lo, hi, linear, constants, d)
    if reference is None:
        return  # Clarabel failed: nothing to compare (it fails on feasible programs, see below)
    ours, theirs = log_value(u, hessians, linear, constants, d) if u is not None else -np.inf, \
        log_value(reference, hessians, linear, constants, d)
    if not np.isfinite(theirs):
        return  # Clarabel's "almost solved" point leaves some player's region
    if u is None:
        # Declined: Clarabel's bargain gains some player no more than the documented threshold.
        gains = [1 - (reference @ h @ reference + g @ reference + c) / dk
                 for h, g, c, dk in zip(hessians, linear, constants, d)]
        assert status == "infeasible" and min(gains) <= BARGAIN_MIN_GAIN
        return
    assert status == "solved"
    assert np.all(u >= lo) and np.all(u <= hi)
    assert ours >= theirs - 1e-8, (ours, theirs, conic_status)


def test_opposed_players_have_no_bargain_and_a_shared_gain_has_one():
    # J_1 = (U − 1)², J_2 = (U + 1)² from U^d = 0: any move helps one and hurts the other.
    h, lo, hi = [np.eye(1)] * 2, -np.full(1, 3.0), np.full(1, 3.0)
    solver = NashBargaining(h, lo, hi)
    u, status, _ = solver.solve([np.array([-2.0]), np.array([2.0])], [1.0, 1.0], [1.0, 1.0], np.zeros(1))
    assert u is None and status == "infeasible" and solver.counters.fallbacks == 1
    # J_1 = (U − 1)², J_2 = (U − 2)²: both gain on (0, 2); the optimum against a fine grid.
    u, status, _ = solver.solve([np.array([-2.0]), np.array([-4.0])], [1.0, 4.0], [1.0, 4.0], np.zeros(1))
    grid = np.linspace(1e-6, 2 - 1e-6, 2_000_001)
    values = np.log(1 - (grid - 1) ** 2) + np.log(4 - (grid - 2) ** 2)
    assert status == "solved" and abs(u[0] - grid[np.argmax(values)]) < 2e-6


def test_bad_data_is_refused_by_name():
    with pytest.raises(ValueError, match="hessians"):
        NashBargaining([np.eye(2)], -np.ones(1), np.ones(1))
    with pytest.raises(ValueError, match=r"hessians\[1\]: expected a symmetric positive semidefinite"):
        NashBargaining([np.eye(2), np.diag([1.0, -1.0])], -np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="lo, hi"):
        NashBargaining([np.eye(1)], np.ones(1), -np.ones(1))
    solver = NashBargaining([np.eye(1)], -np.ones(1), np.ones(1))
    with pytest.raises(ValueError, match="disagreement"):
        solver.solve([np.zeros(1)], [0.0], [float("nan")], np.zeros(1))
    with pytest.raises(ValueError, match="linear"):
        solver.solve([np.zeros(2)], [0.0], [1.0], np.zeros(1))
