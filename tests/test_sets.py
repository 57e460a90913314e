"""Polytopes, zonotopes and invariant sets (hdmpc.sets). Where possible the reference values come
from an independent route: support functions as maxima over the generating points, closed forms
for boxes and zonotopes, simulated trajectories, the shoelace formula."""

import numpy as np
import pytest
from hypothesis import assume, event, given
from hypothesis import strategies as st

from hdmpc.sets import (
    Polytope,
    Zonotope,
    max_control_invariant,
    max_positively_invariant,
    mrpi_outer,
)

SLACK = 1e-6  # LP accuracy (1e-8) plus the 1e-7 per-operation tolerance, with margin


def _rng(seed):
    return np.random.default_rng(seed)


def _schur(rng, n, rho):
    a = rng.normal(size=(n, n))
    return a * rho / max(abs(np.linalg.eigvals(a)))


def _points_around_origin(rng, n, k):
    """k random points whose hull contains the ball of radius 0.2 about 0: ±0.3 eᵢ are among them."""
    pts = rng.uniform(-1.0, 1.0, size=(k, n))
    return np.vstack([pts, 0.3 * np.eye(n), -0.3 * np.eye(n)])


def _support_points(points, d):
    return (np.atleast_2d(d) @ points.T).max(axis=1)


def _directions(rng, n, k=25):
    d = rng.normal(size=(k, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@st.composite
def disturbance_systems(draw):
    n = draw(st.integers(2, 3))
    rng = _rng(draw(st.integers(0, 2**31 - 1)))
    a = _schur(rng, n, draw(st.floats(0.2, 0.7)))
    # Polytope W only in 2-D (3-D polytope W is covered by test_3d_polytope_mrpi_with_many_nearly_
    # parallel_facets; random ones are too slow here); 3-D boxes go through the zonotope route.
    if n == 3 or draw(st.booleans()):
        r = rng.uniform(0.1, 1.0, n)
        w = Zonotope(np.zeros(n), np.diag(r)) if n == 3 else Polytope.from_box(-r, r)
        h_w = lambda d, r=r: np.abs(np.atleast_2d(d)) @ r  # noqa: E731
    else:
        pts = _points_around_origin(rng, n, 6)
        w = Polytope.from_vertices(pts)
        h_w = lambda d, pts=pts: _support_points(pts, d)  # noqa: E731
    eps = draw(st.sampled_from([1e-1, 1e-2]))
    return a, w, h_w, eps, rng


def _truncated_mrpi_support(a, h_w, d, terms=200):
    """h of ⊕_{i<terms} Aⁱ W: A is Schur with ρ ≤ 0.7, so Aⁱ for i ≥ 200 is below 1e-30."""
    total = np.zeros(len(d))
    power = np.eye(a.shape[0])
    for _ in range(terms):
        total += h_w(d @ power)
        power = a @ power
    return total


@given(disturbance_systems())
def test_mrpi_outer_is_rpi_and_eps_close_to_the_minimal_rpi_set(case):
    a, w, h_w, eps, rng = case
    res = mrpi_outer(a, w, eps)
    z = res.set
    assert 0 < res.alpha <= eps / (eps + res.m_s)
    # A Z ⊕ W ⊆ Z, row by row: h_Z(Aᵀ aᵢ) + h_W(aᵢ) ≤ bᵢ, h_Z from Z's vertices.
    v = z.vertices()
    assert ((v @ a.T @ z.A.T).max(axis=0) + h_w(z.A) <= z.b + SLACK).all()
    # F_∞ ⊆ Z ⊆ F_∞ ⊕ B∞(ε): h_F∞ ≤ h_Z ≤ h_F∞ + ε‖d‖₁.
    d = _directions(rng, a.shape[0])
    h_inf = _truncated_mrpi_support(a, h_w, d)
    h_z = _support_points(v, d)
    assert (h_inf <= h_z + SLACK).all()
    assert (h_z <= h_inf + eps * np.abs(d).sum(axis=1) + SLACK).all()


def test_mrpi_with_a_zonotope_w_matches_the_polytope_route():
    a = np.array([[0.5, 0.4], [-0.3, 0.6]])
    zono = Zonotope(np.zeros(2), np.array([[0.2, 0.1], [0.0, 0.3]]))
    poly = zono.to_polytope()
    rz, rp = mrpi_outer(a, zono, 1e-3), mrpi_outer(a, poly, 1e-3)
    assert (rz.s, rz.alpha) == pytest.approx((rp.s, rp.alpha), rel=1e-9)
    assert rz.zonotope is not None and rp.zonotope is None
    d = _directions(_rng(0), 2, 40)
    np.testing.assert_allclose(rz.zonotope.support(d), rp.set.support(d), atol=SLACK)
    np.testing.assert_allclose(rz.set.support(d), rz.zonotope.support(d), atol=SLACK)


def _rkkm05_iteration(a, eps, transpose):
    """RKKM05 Algorithm 1 for W = [−1, 1]² in closed form: h_W(d) = ‖d‖₁. The buggy variant
    (notes §3.1) uses h_W(Aˢ fᵢ), i.e. columns instead of rows of Aˢ."""
    n = a.shape[0]
    sums = np.zeros(n)
    power = np.eye(n)
    for s in range(1, 100):
        sums += np.abs(power).sum(axis=1)
        power = a @ power
        alpha = np.abs(power).sum(axis=1 if transpose else 0).max()
        if alpha <= eps / (eps + sums.max()):
            return s, alpha, sums.max()
    raise AssertionError("no convergence")


def test_rkkm05_example_s_and_alpha_and_the_transposition_bug():
    a_k = np.array([[1.0, 1.0], [0.0, 1.0]]) - np.array([[1.0], [1.0]]) @ np.array([[1.17, 1.03]])
    eps = 5e-5
    res = mrpi_outer(a_k, Polytope.from_box([-1, -1], [1, 1]), eps)
    s, alpha, m_s = _rkkm05_iteration(a_k, eps, transpose=True)
    assert res.s == s
    assert res.alpha == pytest.approx(alpha, rel=1e-9)
    assert res.m_s == pytest.approx(m_s, rel=1e-9)
    # Regression values (derived here, not quoted from the paper).
    assert (res.s, round(res.alpha, 10)) == (10, 1.91907e-05)
    buggy_s, buggy_alpha, _ = _rkkm05_iteration(a_k, eps, transpose=False)
    alpha_bug_at_s = np.abs(np.linalg.matrix_power(a_k, res.s)).sum(axis=0).max()
    assert f"{alpha_bug_at_s:.3g}" != f"{res.alpha:.3g}"
    assert (buggy_s, f"{buggy_alpha:.3g}") != (res.s, f"{res.alpha:.3g}")


@st.composite
def stable_with_box(draw):
    n = draw(st.integers(2, 3))
    rng = _rng(draw(st.integers(0, 2**31 - 1)))
    a = _schur(rng, n, draw(st.floats(0.5, 1.2)) if n == 2 else draw(st.floats(0.5, 0.95)))
    # ρ(A) > 1 is allowed in 2-D: O∞ is then a slab-like subset, still finitely determined or not.
    x = Polytope.from_box(-rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n))
    return a, x, rng


@given(stable_with_box())
def test_mpi_set_is_invariant_admissible_and_maximal(case):
    a, x, rng = case
    try:
        res = max_positively_invariant(a, x, max_iterations=60)
    except ValueError as exc:
        assert "max_iterations" in str(exc)
        return
    o = res.set
    assert x.contains_set(o)
    if not o.is_empty():
        v = o.vertices()
        assert ((v @ a.T @ o.A.T).max(axis=0) <= o.b + SLACK).all()
    # Finitely determined at t = iterations: x ∈ O iff A^k x ∈ X for k ≤ t (simulated here).
    lb, ub = x.bounding_box()
    for p in rng.uniform(lb, ub, size=(30, a.shape[0])):
        traj = [p]
        for _ in range(res.iterations + 20):
            traj.append(a @ traj[-1])
        traj = np.array(traj)
        if (traj @ x.A.T <= x.b - 1e-6).all():
            assert o.contains(p, tol=1e-6)
        if o.contains(p, tol=1e-9):
            assert x.contains(traj, tol=1e-6).all()


@given(disturbance_systems())
def test_robust_mpi_set_absorbs_the_disturbance(case):
    a, w, h_w, _, _ = case
    x = Polytope.from_box(-3 * np.ones(a.shape[0]), 3 * np.ones(a.shape[0]))
    o = max_positively_invariant(a, x, w).set
    assert x.contains_set(o)
    if o.is_empty():
        return
    v = o.vertices()
    assert ((v @ a.T @ o.A.T).max(axis=0) + h_w(o.A) <= o.b + SLACK).all()
    # The robust set contains the mRPI set whenever that fits in X (it is the largest RPI subset).
    z = mrpi_outer(a, w, 1e-2).set
    if x.contains_set(z):
        assert o.contains_set(z, tol=SLACK)


def _input_interval(c, a, b_mat, x, u_lo, u_hi):
    """The inputs u ∈ [u_lo, u_hi] with A x + B u ∈ C for scalar u, from C's rows directly."""
    coef = (c.A @ b_mat).ravel()
    rhs = c.b - c.A @ a @ x
    lo, hi = u_lo, u_hi
    for k, r in zip(coef, rhs):
        if k > 1e-12:
            hi = min(hi, r / k)
        elif k < -1e-12:
            lo = max(lo, r / k)
        elif r < -1e-7:
            return 1.0, 0.0
    return lo, hi


def test_mpi_iteration_on_a_sliver_of_an_unstable_mode_is_not_stopped_by_a_low_support():
    """Regression for the LP polish (lp.rs): with ρ(A) = 1.19 the sets O_k are slivers along
    the stable mode, cut by rows parallel to round-off. A polish to the least-squares point
    between such rows (feasible, but not on them) gave supports 2e-5 too low, and the
    iteration stopped at k = 57 at a set that A maps 1.6e-5 outside itself; O∞ here is a
    segment that no 60 iterations determine."""
    a = np.array([[0.0890473702156791, -0.2462234399437635],
                  [-0.19455998047783335, -1.1499728162962335]])
    x = Polytope.from_box([-1.400150788948481, -1.592840790217692], [0.7818516100499051, 0.5827199409996022])
    with pytest.raises(ValueError, match=r"max_iterations.*spectral radius is 1\.1875"):
        max_positively_invariant(a, x, max_iterations=60)


def test_mpi_set_with_a_mode_on_the_unit_circle_is_invariant():
    """Regression for the LP polish (lp.rs): eigenvalues −0.36 and −1 (as drawn, ρ = 1), so the
    rows of O_k turn towards each other by a factor 0.36 a step. A polish to a neighbouring vertex
    (tight and feasible rows whose span holds the direction, but one of them with a negative
    dual) gave a support 1e-6 too low and an O that A maps 1e-6 outside itself."""
    a = np.array([[-0.3800379744097512, 0.01897029640851767],
                  [0.5660225894801296, -0.9826802032170733]])
    x = Polytope.from_box([-1.261527291699045, -1.3974947258058434], [0.9502447639813937, 1.3206080657871646])
    o = max_positively_invariant(a, x, max_iterations=60).set
    assert x.contains_set(o)
    v = o.vertices()
    assert ((v @ a.T @ o.A.T).max(axis=0) <= o.b + SLACK).all()


@pytest.mark.parametrize(
    "x_lb,x_ub,u_max",
    [((-5, -5), (5, 5), 1.0), ((-5, -5), (10, 1), 1.0), ((-5, -5), (5, 5), 0.5)],
)
def test_double_integrator_control_invariant_set(x_lb, x_ub, u_max):
    """MPT3's Double_Integrator cases (notes §5.4), checked by property: C ⊆ X, every vertex has
    an admissible input keeping it in C, and C is not simply X (states at the corner with the
    velocity pointing outwards cannot be saved)."""
    a = np.array([[1.0, 1.0], [0.0, 1.0]])
    b = np.array([[1.0], [0.5]])
    x = Polytope.from_box(x_lb, x_ub)
    u = Polytope.from_box([-u_max], [u_max])
    c = max_control_invariant(a, b, x, u).set
    assert x.contains_set(c)
    assert not c.contains_set(x)
    for v in c.vertices():
        lo, hi = _input_interval(c, a, b, v, -u_max, u_max)
        assert lo <= hi + 1e-7, f"vertex {v} has no admissible input"
    # One step of the pre-set map adds nothing: Pre(C) ∩ X = C, checked at points just outside.
    centre, _ = c.chebyshev_ball()
    for v in c.vertices():
        out = centre + 1.02 * (v - centre)
        if x.contains(out):
            lo, hi = _input_interval(c, a, b, out, -u_max, u_max)
            assert lo > hi - 1e-9, f"{out} outside C can still be kept in C"


@given(st.integers(0, 2**31 - 1), st.floats(0.5, 1.3), st.floats(0.2, 1.0))
def test_control_invariant_set_of_random_systems_is_invariant_and_admissible(seed, rho, u_max):
    """Random 2-state, 1-input systems (stable or not), box X and U: C ⊆ X, and every vertex of
    C has an admissible input that keeps it in C, to the hull's documented accuracy (facets may
    move out by tol = 1e-7 per operation, and C is the result of many): the best admissible
    input leaves A v + B u at most 1e-6 outside C."""
    rng = _rng(seed)
    a = _schur(rng, 2, rho)
    b = rng.normal(size=(2, 1))
    x = Polytope.from_box(-rng.uniform(0.5, 2.0, 2), rng.uniform(0.5, 2.0, 2))
    u = Polytope.from_box([-u_max], [u_max])
    try:
        c = max_control_invariant(a, b, x, u, max_iterations=60).set
    except ValueError as err:
        assume("max_iterations" not in str(err))
        raise
    if c.is_empty():
        event("empty C")
        return
    assert x.contains_set(c)
    grid = np.linspace(-u_max, u_max, 2001)
    for v in c.vertices():
        lo, hi = _input_interval(c, a, b, v, -u_max, u_max)
        candidates = np.concatenate([grid, np.clip([lo, hi, 0.5 * (lo + hi)], -u_max, u_max)])
        successors = (a @ v)[None, :] + candidates[:, None] * b[:, 0][None, :]
        excess = (successors @ c.A.T - c.b).max(axis=1).min()
        assert excess <= 1e-6, f"vertex {v}: every admissible input leaves C by {excess}"


@st.composite
def point_polytopes(draw):
    n = draw(st.integers(2, 3))
    rng = _rng(draw(st.integers(0, 2**31 - 1)))
    p_pts = rng.normal(size=(draw(st.integers(n + 1, 9)), n))
    q_pts = rng.normal(size=(draw(st.integers(n + 1, 7)), n))
    return n, p_pts, q_pts, rng


@given(point_polytopes())
def test_minkowski_support_is_the_sum_of_supports(case):
    n, p_pts, q_pts, rng = case
    p, q = Polytope.from_vertices(p_pts), Polytope.from_vertices(q_pts)
    s = p.minkowski_sum(q)
    d = _directions(rng, n)
    expect = _support_points(p_pts, d) + _support_points(q_pts, d)
    np.testing.assert_allclose(s.support(d), expect, atol=SLACK)
    np.testing.assert_allclose(_support_points(s.vertices(), d), expect, atol=SLACK)


@given(point_polytopes())
def test_pontryagin_difference_then_sum_stays_inside(case):
    n, p_pts, q_pts, _ = case
    p = Polytope.from_vertices(p_pts)
    q = Polytope.from_vertices(0.2 * (q_pts - q_pts.mean(axis=0)))
    d = p.pontryagin_difference(q)
    assert d.dim == n
    if d.is_empty():
        return
    back = d.minkowski_sum(q)
    assert p.contains_set(back, tol=SLACK)
    # Every vertex x of P ⊖ Q has x + Q ⊆ P (brute force over Q's points).
    for v in d.vertices():
        assert p.contains(v + 0.2 * (q_pts - q_pts.mean(axis=0)), tol=SLACK).all()


@st.composite
def h_polytopes(draw):
    n = draw(st.integers(2, 3))
    rng = _rng(draw(st.integers(0, 2**31 - 1)))
    m = draw(st.integers(n + 1, 12))
    a = np.vstack([rng.normal(size=(m, n)), np.eye(n), -np.eye(n)])
    b = np.concatenate([rng.uniform(0.1, 1.0, m), 2 * np.ones(2 * n)])
    return Polytope(a, b), rng


@given(h_polytopes())
def test_support_lp_agrees_with_brute_force_over_vertices(case):
    p, rng = case
    v = p.vertices()
    active = (np.abs(v @ p.A.T - p.b) <= 1e-7).sum(axis=1)
    assert (v @ p.A.T <= p.b + 1e-9).all()
    assert (active >= p.dim).all()
    d = _directions(rng, p.dim)
    np.testing.assert_allclose(p.support(d), _support_points(v, d), atol=SLACK)
    # The hull of the vertices is the same set; removing redundancy keeps it.
    assert Polytope.from_vertices(v) == p
    assert p.remove_redundancy() == p


def _shoelace(v):
    c = v.mean(axis=0)
    v = v[np.argsort(np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0]))]
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


@given(st.integers(0, 2**31 - 1))
def test_volume_in_two_dimensions_matches_the_shoelace_formula(seed):
    pts = _rng(seed).normal(size=(12, 2))
    p = Polytope.from_vertices(pts)
    assert p.volume() == pytest.approx(_shoelace(p.vertices()), rel=1e-9)


def test_hand_computed_minkowski_and_pontryagin_cases():
    box = Polytope.from_box([-1, -1], [1, 1])
    assert box.minkowski_sum(Polytope.from_box([-2, 0], [2, 1])) == Polytope.from_box([-3, -1], [3, 2])
    big = Polytope.from_box([-3, -3], [3, 3])
    assert big.pontryagin_difference(box) == Polytope.from_box([-2, -2], [2, 2])
    tri = Polytope.from_vertices([[0, 0], [2, 0], [0, 2]])
    small = tri.pontryagin_difference(Polytope.from_box([0, 0], [0.5, 0.5]))
    assert small == Polytope.from_vertices([[0, 0], [1, 0], [0, 1]])
    pent = Polytope.from_vertices([[0, 0], [1, 0], [0, 1]]).minkowski_sum(box)
    assert pent.volume() == pytest.approx(8.5, rel=1e-12)
    assert len(pent.vertices()) == 5


def test_conventions_for_p_minus_p_and_empty_sets():
    p = Polytope.from_vertices([[0, 0], [3, 1], [1, 2]])
    zero = p.pontryagin_difference(p)
    assert not zero.is_empty()
    np.testing.assert_allclose(zero.vertices(), [[0.0, 0.0]], atol=1e-6)
    assert zero.volume() == 0.0
    empty = Polytope.empty(2)
    assert empty.is_empty() and empty.is_bounded()
    assert empty.support([1.0, 0.0]) == -np.inf
    assert not empty.contains([0.0, 0.0])
    assert p.contains_set(empty) and not empty.contains_set(p)
    assert p.pontryagin_difference(empty) == p
    assert p.minkowski_sum(empty).is_empty()
    assert empty.linear_map(np.ones((1, 2))).is_empty()
    assert empty.vertices().shape == (0, 2)
    assert empty.volume() == 0.0
    assert empty == Polytope.from_box([0, 0], [1, 1]).intersect(Polytope.from_box([2, 2], [3, 3]))
    with pytest.raises(ValueError, match="self"):
        empty.chebyshev_ball()


def test_linear_maps_preimages_and_flat_sets():
    box = Polytope.from_box([-1, -1], [1, 1])
    rot = np.array([[0.0, -2.0], [1.0, 0.0]])
    assert box.linear_map(rot) == Polytope.from_box([-2, -1], [2, 1])
    seg = box.linear_map(np.array([[1.0, 1.0], [1.0, 1.0]]))
    np.testing.assert_allclose(sorted(seg.vertices().sum(axis=1)), [-4.0, 4.0], atol=1e-6)
    assert seg.volume() == 0.0 and seg.contains([1.5, 1.5]) and not seg.contains([1.0, 1.5])
    interval = box.linear_map(np.array([[1.0, 2.0]]))
    assert interval == Polytope.from_box([-3], [3])
    lifted = box.linear_map(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    assert lifted.dim == 3 and len(lifted.vertices()) == 4
    assert box.preimage(np.array([[2.0], [1.0]])) == Polytope.from_box([-0.5], [0.5])
    half_plane = Polytope(np.array([[1.0, 0.0]]), np.array([1.0]))
    assert half_plane.linear_map(np.eye(2) * 2).contains([1.9, 100.0])


def test_queries_on_a_box_and_a_triangle():
    tri = Polytope.from_vertices([[0, 0], [4, 0], [0, 3]])
    centre, radius = tri.chebyshev_ball()
    assert radius == pytest.approx(1.0, abs=1e-7)  # inradius of the 3-4-5 triangle
    np.testing.assert_allclose(centre, [1.0, 1.0], atol=1e-6)
    lb, ub = tri.bounding_box()
    np.testing.assert_allclose(np.concatenate([lb, ub]), [0, 0, 4, 3], atol=1e-7)
    assert tri.contains([[1, 1], [3, 3]]).tolist() == [True, False]
    assert tri.support([[1, 0], [0, 1]]).tolist() == pytest.approx([4.0, 3.0], abs=1e-7)
    padded = tri.intersect(Polytope.from_box([-1, -1], [10, 10]))
    assert padded.A.shape[0] == 7 and padded.remove_redundancy().A.shape[0] == 3
    assert tri.translate([1, 1]).contains([1, 1]) and not tri.translate([1, 1]).contains([0.5, 0.5])
    assert tri.scale(2.0).volume() == pytest.approx(24.0)
    assert not Polytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0])).is_bounded()


def test_zonotope_support_sum_map_and_h_rep():
    z = Zonotope([1.0, 0.0], [[1.0, 0.0, 0.5], [0.0, 1.0, 0.5]])
    d = _directions(_rng(1), 2)
    p = z.to_polytope()
    np.testing.assert_allclose(p.support(d), z.support(d), atol=1e-7)
    m = np.array([[2.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(z.linear_map(m).support(d), z.support(d @ m), atol=1e-12)
    s = z.minkowski_sum(Zonotope([0.0, 1.0], [[0.2], [0.0]]))
    np.testing.assert_allclose(s.support(d), z.support(d) + d[:, 1] + 0.2 * abs(d[:, 0]), atol=1e-12)
    flat = Zonotope([0, 0, 0], [[1.0], [1.0], [0.0]]).to_polytope()
    assert flat.volume() == 0.0 and len(flat.vertices()) == 2


def test_bad_inputs_raise_errors_naming_the_argument():
    box = Polytope.from_box([-1, -1], [1, 1])
    with pytest.raises(ValueError, match="A: expected a Schur"):
        mrpi_outer(np.array([[1.1, 0.0], [0.0, 0.5]]), box, 1e-2)
    with pytest.raises(ValueError, match="W: expected a bounded set with the origin"):
        mrpi_outer(np.eye(2) * 0.5, Polytope.from_box([0, -1], [1, 1]), 1e-2)
    with pytest.raises(ValueError, match="W"):
        mrpi_outer(np.eye(3) * 0.5, box, 1e-2)
    with pytest.raises(ValueError, match="max_iterations"):
        mrpi_outer(np.eye(2) * 0.9, box, 1e-6, max_iterations=3)
    with pytest.raises(ValueError, match="eps"):
        mrpi_outer(np.eye(2) * 0.5, box, 0.0)
    with pytest.raises(ValueError, match="A"):
        Polytope([[1.0, np.nan]], [1.0])
    with pytest.raises(ValueError, match="b"):
        Polytope(np.eye(2), [1.0])
    with pytest.raises(TypeError, match="Q"):
        box.contains_set("box")
    with pytest.raises(ValueError, match="Q"):
        box.intersect(Polytope.from_box([0], [1]))
    with pytest.raises(ValueError, match="M"):
        box.linear_map(np.eye(3))
    with pytest.raises(ValueError, match="d"):
        box.support([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="tol"):
        box.vertices(tol=-1.0)
    half = Polytope(np.array([[1.0, 0.0]]), np.array([1.0]))
    with pytest.raises(ValueError, match="self: expected a bounded"):
        half.vertices()
    with pytest.raises(ValueError, match="Q: expected a bounded"):
        box.minkowski_sum(half)
    with pytest.raises(ValueError, match="lb"):
        Polytope.from_box([1.0], [0.0])
    with pytest.raises(ValueError, match="generators"):
        Zonotope([0.0, 0.0], np.ones((3, 1)))
    with pytest.raises(ValueError, match="max_iterations"):
        max_positively_invariant(np.array([[1.0, 1.0], [0.0, 1.0]]), box, max_iterations=5)
    with pytest.raises(ValueError, match="U"):
        max_control_invariant(np.eye(2), np.ones((2, 1)), box, Polytope(np.array([[1.0]]), np.array([1.0])))
    with pytest.raises(ValueError, match="B"):
        max_control_invariant(np.eye(2), np.ones((3, 1)), box, Polytope.from_box([-1], [1]))


def test_3d_polytope_mrpi_with_many_nearly_parallel_facets():
    """Regression: DD vertex enumeration used to drop vertices of this 3-D H-rep (and facets of
    the intermediate hulls), so the mRPI set was not RPI."""
    a = np.array([[0.10128057, 0.24079213, 0.0968414], [-0.38191709, 0.2653332, 0.13081927],
                  [-0.15736521, 0.17030864, 0.10684546]])
    pts = np.array([[-0.94488177, 0.50702622, 0.07628663], [-0.34053657, 0.57685741, -0.39361034],
                    [-0.09300422, -0.73191661, -0.19377403], [-0.59308952, -0.47537332, 0.50072935]])
    pts = np.vstack([pts, 0.3 * np.eye(3), -0.3 * np.eye(3)])
    z = mrpi_outer(a, Polytope.from_vertices(pts), 1e-2).set
    v = z.vertices()
    assert ((v @ a.T @ z.A.T).max(axis=0) + _support_points(pts, z.A) <= z.b + SLACK).all()


# Bug-2 regressions: flat images whose paired rows have offsets ~±1e-18 (a rank-1 map of a polygon
# through the origin) came out as a single vertex and were then lost in Minkowski sums.
_SEG_A = np.array([[1, 0], [-1, 0], [0, 1], [0, -1],
                   [-0.8903043038222094, 0.45536605779927336], [0.8903043038222094, -0.45536605779927336],
                   [-0.9375762353432617, 0.3477798195979125], [0.9375762353432617, -0.3477798195979125]])
_SEG_B = np.array([0.09999999999188522, 0.09999999999188522, 0.29999999997565563, 0.29999999997565563,
                   0.1238698405277173, 0.1238698405277173, 0.10672926551921312, 0.10672926551921312])


def test_rank_one_image_through_the_origin_is_a_segment_and_survives_a_sum():
    p = Polytope(_SEG_A, _SEG_B)
    m = np.array([[0.8917363007363021, 0.0], [1.9240857509186433, 0.0]])
    # Independent reference: the images of P's vertices (x₁ ∈ [−0.1, 0.1] on P, from its box rows).
    images = p.vertices() @ m.T
    extent = np.abs(images).max(axis=0)
    np.testing.assert_allclose(extent, [0.1 * m[0, 0], 0.1 * m[1, 0]], rtol=1e-6)
    seg = p.linear_map(m)
    v = seg.vertices()
    assert len(v) == 2
    np.testing.assert_allclose(np.sort(v, axis=0), [-extent, extent], atol=1e-7)
    s = seg.minkowski_sum(Polytope.from_box([-1e-3, -1e-3], [1e-3, 1e-3]))
    lb, ub = s.bounding_box()
    np.testing.assert_allclose(ub, extent + 1e-3, atol=1e-7)
    np.testing.assert_allclose(lb, -extent - 1e-3, atol=1e-7)


def test_flat_polygon_in_three_dimensions_mapped_and_summed():
    rng = _rng(7)
    p = Polytope(_SEG_A, _SEG_B)
    m = rng.normal(size=(3, 2))  # rank 2: P's image is a flat polygon in ℝ³ through the origin
    images = p.vertices() @ m.T
    flat = p.linear_map(m)
    assert flat.volume() == 0.0
    d = _directions(rng, 3, 40)
    np.testing.assert_allclose(flat.support(d), _support_points(images, d), atol=SLACK)
    np.testing.assert_allclose(_support_points(flat.vertices(), d), _support_points(images, d), atol=SLACK)
    # Summed with another flat set (a segment along a fixed direction) and with a small cube.
    seg_dir = np.array([0.3, -0.2, 0.5])
    seg = Polytope(_SEG_A, _SEG_B).linear_map(np.outer(seg_dir, [1.0, 0.0]))
    cube = Polytope.from_box(-1e-3 * np.ones(3), 1e-3 * np.ones(3))
    total = flat.minkowski_sum(seg).minkowski_sum(cube)
    expect = (_support_points(images, d) + 0.1 * np.abs(d @ seg_dir) + 1e-3 * np.abs(d).sum(axis=1))
    np.testing.assert_allclose(total.support(d), expect, atol=SLACK)


@st.composite
def maps_of_polytopes(draw):
    n = draw(st.integers(2, 3))
    k = draw(st.integers(1, 3))
    rank = draw(st.integers(0, min(n, k)))
    rng = _rng(draw(st.integers(0, 2**31 - 1)))
    pts = rng.normal(size=(draw(st.integers(n + 1, 8)), n))
    m = rng.normal(size=(k, rank)) @ rng.normal(size=(rank, n)) if rank else np.zeros((k, n))
    if draw(st.booleans()):
        pts = pts - pts.mean(axis=0)  # images through the origin: paired offsets ~0
    return pts, m, rng


@given(maps_of_polytopes())
def test_linear_map_support_equals_the_maximum_over_mapped_vertices(case):
    pts, m, rng = case
    p = Polytope.from_vertices(pts)
    image = p.linear_map(m)
    mapped = p.vertices() @ m.T
    d = _directions(rng, m.shape[0])
    np.testing.assert_allclose(image.support(d), _support_points(mapped, d), atol=SLACK)
    np.testing.assert_allclose(_support_points(image.vertices(), d), _support_points(mapped, d), atol=SLACK)
    # Minkowski sums with flat operands: the image, and the image plus a small box.
    box = Polytope.from_box(-0.01 * np.ones(m.shape[0]), 0.01 * np.ones(m.shape[0]))
    for q, h_q in [(image, _support_points(mapped, d)), (box, 0.01 * np.abs(d).sum(axis=1))]:
        s = image.minkowski_sum(q)
        np.testing.assert_allclose(s.support(d), _support_points(mapped, d) + h_q, atol=SLACK)


# A thin image: σ_min(M) = 0.009 (first case) and 0.038 (second), so each tip is cut by nearly
# parallel rows with LP duals ~10²; found by the CI's random draws (seeds 44 and 66).
_NEEDLES = [
    ([[0.61040077, 1.0954382, 0.18000626], [1.64637537, 0.23089509, 1.89132977],
      [1.29988711, 1.64123363, 1.85563273], [-1.29969359, -1.73388948, 0.43583591],
      [0.72448353, -0.120078, 0.22313077], [-1.29563041, -0.05344809, -0.36882145]],
     [[-1.01584844, -1.05489146, 1.36466002], [2.01461979, 2.51828808, -0.5278007],
      [1.31745167, 0.83532875, -4.82250459]]),
    ([[-0.16536411, -1.13850076, -0.2754037], [0.61485186, 0.98168364, -0.71006727],
      [0.9652576, -0.10607646, -0.00393346], [-0.96356108, -1.20649435, 1.53616432],
      [0.13418174, -1.01569716, 1.05924789], [-1.85898741, 1.03693068, 0.28314983],
      [-1.00164853, -0.43251559, 1.10603446]],
     [[0.44832177, -0.11892653, 0.1033495], [2.92235182, -1.66907873, 3.38263188],
      [-4.79438704, 2.2124993, -3.26804433]]),
]


@pytest.mark.parametrize("pts,m", _NEEDLES)
def test_support_at_the_tip_of_a_thin_image_is_exact(pts, m):
    """Regression: the image's H-rep was exact (its vertices are the mapped ones to 1e-12), but
    the support LP's interior-point optimum, feasible only to ~1e-8, was off by Σ duals ×
    infeasibility: 4.1e-6 and 3.2e-6 over these directions. Its optimum is now polished onto
    the active rows, so round-off is left; 1e-9 keeps a wide margin over the 4e-13 measured."""
    pts, m = np.array(pts), np.array(m)
    p = Polytope.from_vertices(pts)
    mapped = p.vertices() @ m.T
    d = _directions(_rng(0), 3, 200)
    np.testing.assert_allclose(p.linear_map(m).support(d), _support_points(mapped, d), atol=1e-9)


def test_mpi_of_an_unstable_spiral_says_it_is_not_finitely_determined():
    """A CI draw: |λ| = 1.1875 (complex pair), so the iterates shrink towards {0} and their LPs
    stalled (Clarabel's MaxIterations came out as a RuntimeError). It is the non-Schur verdict."""
    a = np.array([[3.8516727, 1.89257469], [-3.77186152, -1.48724304]])
    x = Polytope.from_box([-0.76348343, -0.55037836], [1.59448317, 1.78610641])
    with pytest.raises(ValueError, match=r"max_iterations.*spectral radius is 1\.1875"):
        max_positively_invariant(a, x, max_iterations=60)
