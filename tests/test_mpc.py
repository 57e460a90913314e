import pickle
from dataclasses import FrozenInstanceError

import numpy as np
import pytest
from hypothesis import assume, event, example, given
from hypothesis import strategies as st

from hdmpc import LinearModel, MpcProblem, Plan
from hdmpc.models import dare
from hdmpc.mpc import SolveCounters


@st.composite
def stable_problems(draw):
    nx = draw(st.integers(2, 4))
    nu = draw(st.integers(1, 2))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(nx, nx))
    a *= draw(st.floats(0.3, 0.95)) / max(abs(np.linalg.eigvals(a)))
    b = rng.normal(size=(nx, nu))
    x_hi = rng.uniform(0.2, 2.0, nx)
    x_lo = -rng.uniform(0.2, 2.0, nx)
    u_hi = rng.uniform(0.1, 1.0, nu)
    u_lo = -rng.uniform(0.1, 1.0, nu)
    spread = draw(st.sampled_from([0.9, 1.3]))
    x0 = rng.uniform(spread * x_lo, spread * x_hi)
    horizon = draw(st.integers(1, 8))
    return LinearModel(a, b, np.eye(nx), 1.0), horizon, (x_lo, x_hi), (u_lo, u_hi), x0



def _case(a, b, horizon, x_bounds, u_bounds, x0):
    """A case of `stable_problems` from literal values."""
    a = np.array(a, dtype=float)

    def pair(bounds):
        return tuple(np.array(v, dtype=float) for v in bounds)

    return (LinearModel(a, np.array(b, dtype=float), np.eye(len(a)), 1.0), horizon,
            pair(x_bounds), pair(u_bounds), np.array(x0, dtype=float))


# Drawn by CI: u_0's lower bound weakly active (multiplier 0); both interior points stopped
# 1.9e-5 inside it before the Riccati method polished its active set.
WEAKLY_ACTIVE = _case([[0.44209095, -0.30359774], [-0.04612454, -0.20407819]],
                      [[0.31838043], [-1.08194403]], 1,
                      ([-0.35578209, -1.96587381], [1.42539856, 1.07995714]),
                      ([-0.16309716], [0.27739442]), [0.76625542, 0.42206075])
# Drawn by a stress run: a row whose slack and multiplier both vanish; the Riccati method's
# absolute dual test was never met and its step overflowed after 14 iterations.
VANISHING_ROW = _case(
    [[-0.8098972029702801, 0.8402378099869072, 0.4279641369917653, -0.18306506331080516],
     [-0.1415538677365478, 0.8044975027888213, 0.12431784051189597, 0.02780653633905637],
     [0.01571360161357112, 0.22876287003853124, -0.3952665676121335, -0.10651739879913104],
     [0.16792659412698463, -0.28535470328782947, -0.4988266336899525, 0.22079122346561394]],
    [[0.22521703378960148, 0.00320038137957656], [1.135769928221905, -1.1957214286056916],
     [-0.4928669983132637, 0.2566858587001566], [0.6713398734508347, 0.45502881276863477]], 6,
    ([-1.532663927752494, -0.7787977301864648, -1.579512793791794, -0.29933730602703845],
     [0.9558801682242901, 0.2625958630073552, 1.8447559451962037, 0.7223561866309602]),
    ([-0.8541271671159097, -0.6596392596193971], [0.2675541760343255, 0.8303666788113306]),
    [-0.8489647323859857, -0.9291753854582735, 1.1044746884009045, 0.7477380256292692])
# Drawn by CI: Clarabel's u_0 crossed its upper bound by 4.9e-9 in closed loop.
CROSSED_BOUND = _case([[1.3551253, 2.44585417], [-0.26971195, -0.07171004]],
                      [[0.79688469, 1.35073029], [-0.48003854, -0.28561892]], 1,
                      ([-1.54001019, -1.62246707], [0.81260545, 1.8995927]),
                      ([-0.2730707, -0.4917562], [0.51519138, 0.20231367]),
                      [-1.04631452, -1.22128957])

def _plan_cost(model, q, r, xb, x0, inputs, soft=(1e4, 1e2)):
    """The documented MPC cost of `inputs` from x0, priced independently of any solver: states
    by simulation, P the LQR cost-to-go (MpcProblem's default), ε the least slack that admits
    the states. Every plan inside the input box costs at least the optimum."""
    p = dare(model.a, model.b, q, r)
    x, cost, eps = np.asarray(x0, float), 0.0, 0.0
    for u in inputs:
        cost += x @ q @ x + u @ r @ u
        x = model.a @ x + model.b @ u
        eps = max(eps, (x - xb[1]).max(), (xb[0] - x).max())
    return cost + x @ p @ x + soft[0] * eps + soft[1] * eps**2


def _in_box(inputs, box):
    return (inputs >= box[0]).all() and (inputs <= box[1]).all()


@given(stable_problems())
def test_condensed_and_sparse_give_the_same_optimum(case):
    """Clarabel on both stackings: plans of the same cost, priced by simulation, and inside the
    input box exactly. Plans are compared entry by entry in the Riccati test below, against an
    exact solver: an interior point determines a plan only to √gap where a bound is weakly
    active (1.9e-5 seen on a drawn problem)."""
    model, horizon, xb, ub, x0 = case
    q, r = np.eye(model.nx), 0.1 * np.eye(model.nu)
    plans = [MpcProblem(model, horizon, q, r, xb, ub, form=form).solve(x0)
             for form in ("sparse", "condensed")]
    assume(all(plan.status == "solved" for plan in plans))
    sparse, condensed = (_plan_cost(model, q, r, xb, x0, plan.inputs) for plan in plans)
    assert abs(sparse - condensed) <= 1e-7 * max(1.0, condensed)  # measured ≤ 1.4e-8
    assert all(_in_box(plan.inputs, ub) for plan in plans)


@given(stable_problems())
def test_active_set_finds_the_clarabel_optimum_or_better(case):
    """The exact solver's plan costs no more than Clarabel's, both priced by simulation (the
    solvers' own objectives cannot be compared so: Clarabel's point may cross a soft bound by
    its 1e-8 feasibility tolerance, which the 1e4 penalty turns into 1e-5 of cost), and its
    reported objective is that price."""
    model, horizon, xb, ub, x0 = case
    q, r = np.eye(model.nx), 0.1 * np.eye(model.nu)
    exact = MpcProblem(model, horizon, q, r, xb, ub, form="condensed", solver="active-set")
    ipm = MpcProblem(model, horizon, q, r, xb, ub, form="sparse", solver="clarabel")
    assert exact.solver_name == "active-set"
    a, b = exact.solve(x0), ipm.solve(x0)
    assume(b.status == "solved")
    assert a.status == "solved"
    cost_a = _plan_cost(model, q, r, xb, x0, a.inputs)
    scale = max(1.0, cost_a)
    assert abs(a.objective - cost_a) <= 1e-9 * scale  # measured ≤ 7.8e-13
    assert cost_a <= _plan_cost(model, q, r, xb, x0, b.inputs) + 1e-10 * scale
    assert b.objective - a.objective <= 1e-6 * scale
    assert _in_box(a.inputs, ub) and _in_box(b.inputs, ub)


@given(stable_problems(), st.integers(1, 40))
@example(WEAKLY_ACTIVE, 1)
@example(VANISHING_ROW, 1)
def test_riccati_finds_the_exact_active_set_optimum(case, extra_steps):
    """The structured interior point (sparse form) against the exact dual active set on the
    same QP, at horizons past the active set's own range as well."""
    model, horizon, xb, ub, x0 = case
    horizon += extra_steps
    q, r = np.eye(model.nx), 0.1 * np.eye(model.nu)
    ipm = MpcProblem(model, horizon, q, r, xb, ub, form="sparse", solver="riccati")
    exact = MpcProblem(model, horizon, q, r, xb, ub, form="condensed", solver="active-set")
    assert ipm.solver_name == "riccati"
    a, b = ipm.solve(x0), exact.solve(x0)
    assert a.status == b.status == "solved"
    scale = max(1.0, abs(b.objective))
    assert abs(a.objective - b.objective) <= 1e-7 * scale
    assert (a.inputs <= ub[1] + 1e-7).all() and (a.inputs >= ub[0] - 1e-7).all()
    if b.slack < 1e-7:
        event("inputs compared")
        np.testing.assert_allclose(a.inputs, b.inputs, atol=1e-5)


def test_plan_prices_the_states_on_their_bounds():
    """A reference above the upper bound: the plan rides the bound, whose multipliers come out
    positive on the states that touch it and zero elsewhere (complementarity)."""
    model = _double_integrator()
    prob = MpcProblem(model, 20, np.eye(2), np.eye(1), ([-5.0, -1.0], [0.5, 1.0]), ([-1.0], [1.0]),
                      form="condensed", solver="active-set")
    plan = prob.solve([0.0, 0.0], x_ref=[1.0, 0.0])
    assert plan.state_multipliers.shape == (20, 2) and plan.slack < 1e-9
    on_bound = np.isclose(plan.states[:, 0], 0.5, atol=1e-9)
    assert on_bound.any()
    assert (plan.state_multipliers[on_bound, 0] >= 0).all() and plan.state_multipliers[on_bound, 0].max() > 0
    assert np.all(plan.state_multipliers[~on_bound, 0] == 0)


def test_riccati_refuses_what_it_cannot_solve():
    model = _double_integrator()
    bounds = ([-1.0] * 2, [1.0] * 2), ([-1.0], [1.0])
    with pytest.raises(ValueError, match="sparse MPC form"):
        MpcProblem(model, 3, np.eye(2), np.eye(1), *bounds, form="condensed", solver="riccati")
    with pytest.raises(ValueError, match="terminal equality"):
        MpcProblem(model, 3, np.eye(2), np.eye(1), *bounds, form="sparse", solver="riccati",
                   terminal="equality")
    two = LinearModel(model.a, np.hstack([model.b, 0.5 * model.b]), np.eye(2), 1.0)
    auto = MpcProblem(two, 600, np.eye(2), np.eye(2), bounds[0], ([-1.0] * 2, [1.0] * 2), form="condensed",
                      solver="auto")
    assert (auto.solver_name, auto.form) == ("riccati", "sparse")  # 1201 variables: past the active set


def test_auto_solver_picks_the_form_too_and_falls_back_to_clarabel():
    model = _double_integrator()
    bounds = ([-1.0] * 2, [1.0] * 2), ([-1.0], [1.0])
    # The sparse Hessian is singular along x2, the condensed one is not: auto condenses.
    sparse = MpcProblem(model, 3, np.diag([1.0, 0.0]), np.eye(1), *bounds, form="sparse", solver="auto")
    assert (sparse.solver_name, sparse.form) == ("active-set", "condensed")
    for form in ("sparse", "condensed"):
        long = MpcProblem(model, 100, np.eye(2), np.eye(1), *bounds, form=form, solver="auto")
        assert (long.solver_name, long.form) == ("active-set", "condensed")  # was Clarabel: 100×
    # Tracking with a terminal equality: no Riccati structure, a singular condensed Hessian.
    tracking = MpcProblem(model, 3, np.zeros((2, 2)), np.eye(1), *bounds, p=np.zeros((2, 2)), form="sparse",
                          solver="auto", terminal="equality", tracking=(np.zeros((1, 2)), np.eye(1)))
    assert (tracking.solver_name, tracking.form) == ("clarabel", "sparse")
    with pytest.raises(ValueError, match="solver"):
        MpcProblem(model, 3, np.diag([1.0, 0.0]), np.eye(1), *bounds, form="sparse", solver="active-set")


def test_auto_leaves_riccati_to_small_state_dimensions():
    """Past 20 states the Riccati method's dense stage factorisations lose to Clarabel's sparse
    one (benches/README.md): a long horizon (no active set) takes Clarabel in the sparse form."""
    for nx, engine in ((20, "riccati"), (21, "clarabel")):
        b = np.linspace(0.1, 0.2, nx)[:, None]
        model = LinearModel(0.9 * np.eye(nx), np.hstack([b, b[::-1]]), np.eye(nx), 1.0)
        prob = MpcProblem(model, 600, np.eye(nx), np.eye(2), ([-1.0] * nx, [1.0] * nx),
                          ([-1.0] * 2, [1.0] * 2), p=np.eye(nx), form="condensed", solver="auto")
        assert (prob.solver_name, prob.form) == (engine, "sparse")


def _double_integrator():
    a = np.array([[1.0, 1.0], [0.0, 1.0]])
    b = np.array([[0.5], [1.0]])
    return LinearModel(a, b, np.eye(2), 1.0)


def test_infeasible_solve_leaves_an_input_and_counts_it():
    model = _double_integrator()
    # Terminal equality at x_ref far away with |u| ≤ 0.01 in 2 steps: primal infeasible.
    prob = MpcProblem(model, 2, np.eye(2), np.eye(1), ([-np.inf] * 2, [np.inf] * 2), ([-0.01], [0.01]),
                      terminal="equality")
    plan = prob.solve([0.0, 0.0], x_ref=[5.0, 0.0])
    assert plan.fallback and plan.inputs.shape == (2, 1)
    assert np.isfinite(plan.inputs).all() and abs(plan.inputs).max() <= 0.01
    assert prob.counters.fallbacks == 1
    ok = prob.solve([0.0, 0.0], x_ref=[0.0, 0.0])
    assert not ok.fallback and prob.counters.solves == 2


def test_soft_state_bound_violation_is_counted_not_fatal():
    model = _double_integrator()
    prob = MpcProblem(model, 5, np.eye(2), np.eye(1), ([-1.0, -1.0], [1.0, 1.0]), ([-0.1], [0.1]))
    plan = prob.solve([0.5, 1.0])  # the velocity cannot be braked inside the bound in one step
    assert plan.slack > 0 and prob.counters.soft_violations == 1
    assert abs(plan.inputs).max() <= 0.1 + 1e-7


def test_a_solved_plan_is_a_read_only_plan_of_the_solution():
    """`solve` makes the plan's arrays when they are read (issue 21); what it holds is what the
    solution holds, typed as before, read-only, and pickled by value."""
    model = _double_integrator()
    prob = MpcProblem(model, 4, np.eye(2), np.eye(1), ([-1.0, -1.0], [1.0, 1.0]), ([-0.1], [0.1]),
                      form="condensed", solver="active-set")
    x0 = np.array([0.5, 0.2])
    sol = MpcProblem(model, 4, np.eye(2), np.eye(1), ([-1.0, -1.0], [1.0, 1.0]), ([-0.1], [0.1]),
                     form="condensed", solver="active-set").core.solve(x0)
    plan = prob.solve(x0)
    for name in ("inputs", "states", "x_s", "u_s", "state_multipliers"):
        np.testing.assert_array_equal(getattr(plan, name), getattr(sol, name))
        assert getattr(plan, name) is getattr(plan, name)  # made once, then kept
    assert plan.inputs.shape == (4, 1) and plan.states.shape == (4, 2)
    assert (plan.objective, plan.status, plan.slack, plan.fallback) == \
        (sol.objective, sol.status, sol.slack, sol.fallback)
    assert [type(v) for v in (plan.objective, plan.status, plan.slack, plan.fallback)] == \
        [float, str, float, bool]
    with pytest.raises(FrozenInstanceError):
        plan.inputs = np.zeros((4, 1))
    copy = pickle.loads(pickle.dumps(plan))
    np.testing.assert_array_equal(copy.states, plan.states)
    assert copy.status == plan.status and "Plan(inputs=" in repr(copy)
    by_hand = Plan(plan.inputs, plan.states, 1.0, "solved", 0.0)
    assert by_hand.x_s.shape == (0,) and by_hand.fallback is False
    assert prob.counters == SolveCounters(1, sol.iterations, prob.counters.solver_time_s, 0, 0)
    assert prob.counters.solver_time_s > 0

def test_unconstrained_plan_matches_lqr_when_p_is_the_riccati_solution():
    model = _double_integrator()
    q, r = np.eye(2), np.eye(1)
    inf = np.full(2, np.inf)
    prob = MpcProblem(model, 3, q, r, (-inf, inf), ([-np.inf], [np.inf]))
    from hdmpc import dlqr

    k, _ = dlqr(model.a, model.b, q, r)
    x0 = np.array([1.0, -0.5])
    np.testing.assert_allclose(prob.solve(x0).inputs[0], -k @ x0, atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"horizon": 0}, ValueError, "horizon"),
        ({"horizon": 2.5}, TypeError, "horizon"),
        ({"form": "dense"}, ValueError, "form"),
        ({"terminal": "set"}, ValueError, "terminal"),
        ({"q": np.ones((3, 3))}, ValueError, "q"),
        ({"r": -np.eye(1)}, ValueError, "r"),
        ({"soft_penalty": 0.0}, ValueError, "soft_penalty"),
        ({"u_bounds": ([1.0], [-1.0])}, ValueError, "u_min"),
    ],
)
def test_bad_configuration_is_refused_by_name(kwargs, exc, match):
    args = {"model": _double_integrator(), "horizon": 3, "q": np.eye(2), "r": np.eye(1),
            "x_bounds": ([-1.0] * 2, [1.0] * 2), "u_bounds": ([-1.0], [1.0])}
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        MpcProblem(**args)


def test_bad_solve_arguments_are_refused_by_name():
    prob = MpcProblem(_double_integrator(), 3, np.eye(2), np.eye(1), ([-1.0] * 2, [1.0] * 2), ([-1.0], [1.0]))
    with pytest.raises(ValueError, match="x0"):
        prob.solve([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="x0"):
        prob.solve([np.nan, 0.0])
    with pytest.raises(ValueError, match="c"):
        prob.solve([0.0, 0.0], c=[1.0, 2.0, 3.0])


@given(stable_problems(), st.sampled_from(["clarabel", "active-set"]))
@example(CROSSED_BOUND, "clarabel")
def test_nominal_closed_loop_respects_the_constraints(case, solver):
    """On its own model the loop applies u_0 and lands on the predicted x_1: inputs stay in their
    box, and a level-type bound is exceeded by no more than the slack the plan declared."""
    model, horizon, (x_lo, x_hi), (u_lo, u_hi), x0 = case
    prob = MpcProblem(model, horizon, np.eye(model.nx), 0.1 * np.eye(model.nu), (x_lo, x_hi),
                      (u_lo, u_hi), form="condensed", solver=solver)
    x = np.clip(x0, 0.5 * x_lo, 0.5 * x_hi)
    x_ref = 0.3 * x_hi
    for _ in range(25):
        plan = prob.solve(x, x_ref=x_ref)
        assert not plan.fallback
        u = plan.inputs[0]
        assert _in_box(u, (u_lo, u_hi))
        x = model.a @ x + model.b @ u
        violation = max(0.0, (x - x_hi).max(), (x_lo - x).max())
        assert violation <= plan.slack + 1e-6
