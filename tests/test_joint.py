"""Joint constraints between agents (issue 19): the API's checks, the centralized MPCs holding
the rows, every other scheme holding them or refusing by name, and dual decomposition reaching
the centralized plan."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from partitioned_plants import random_design

from hdmpc import simulate
from hdmpc.controllers import CONTROLLERS, MpcTuning
from hdmpc.controllers.admm import ExchangeAdmm
from hdmpc.controllers.centralized_agents import CentralizedOverAgents
from hdmpc.models import JointConstraint
from hdmpc.mpc import ConicProgram

STEPS = 12
HORIZON = 4


def _setpoints(design, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.tile(rng.uniform(-2.0, 2.0, design.tracked.shape[0]), (STEPS, 1))


def binding_design(seed: int, agents: int = 3, coupled: bool = False):
    """A plant (without dynamic coupling unless `coupled`) and one or two random rows on the
    inputs of every agent, each limited half way between its least value over the input box and
    the largest the unconstrained centralized MPC's inputs reach on it: binding, and feasible."""
    design = random_design(seed, agents, state_coupling=coupled, input_coupling=coupled)
    rng = np.random.default_rng(seed + 1)
    gu = rng.uniform(0.2, 1.0, (int(rng.integers(1, 3)), design.model.nu)) * rng.choice([-1.0, 1.0],
                                                                                       design.model.nu)
    run = simulate(CentralizedOverAgents(design, MpcTuning(horizon=HORIZON)), design.model,
                   np.zeros(design.model.nx), _setpoints(design, seed), steps=STEPS)
    reached = (run.u @ gu.T).max(axis=0)
    least = -np.abs(gu).sum(axis=1)  # over the box −1 ≤ u ≤ 1
    limit = 0.5 * (reached + least)
    return replace(design, joint=(JointConstraint(gu=gu, limit=limit),)), gu


def _run(name: str, design, seed: int, **options):
    tuning = MpcTuning(horizon=HORIZON)
    controller = CONTROLLERS.get(name, CentralizedOverAgents)(design, tuning, **options)
    run = simulate(controller, design.model, np.zeros(design.model.nx), _setpoints(design, seed), steps=STEPS)
    return run, controller


# -- the API ------------------------------------------------------------------------------------


def test_joint_constraint_errors_name_the_constraint_and_the_fault():
    design = random_design(0, 2, state_coupling=False, input_coupling=False)
    nx, nu = design.model.nx, design.model.nu
    ok = JointConstraint(gu=np.ones((1, nu)), limit=[1.0])
    bad = {
        "expected shape": JointConstraint(gu=np.ones((1, nu + 1)), limit=[1.0]),
        "finite": JointConstraint(gx=np.full((1, nx), np.nan), limit=[1.0]),
        "all zeros": JointConstraint(gu=np.zeros((1, nu)), limit=[1.0]),
        "no input inside the limits": JointConstraint(gu=np.ones((1, nu)), limit=[-nu - 0.5]),
        "at least one": JointConstraint(limit=[1.0]),
    }
    for fault, jc in bad.items():
        with pytest.raises(ValueError, match=rf"joint\[1\].*{fault}"):
            replace(design, joint=(ok, jc))
    # Each satisfiable alone (u_0 ≤ −0.5 and u_0 ≥ 0.5), not together.
    e0 = np.eye(nu)[:1]
    with pytest.raises(ValueError, match="together"):
        replace(design, joint=(JointConstraint(gu=e0, limit=[-0.5]), JointConstraint(gu=-e0, limit=[-0.5])))
    # A state row is soft: the box check does not apply to it.
    replace(design, joint=(JointConstraint(gx=np.ones((1, nx)), gu=np.ones((1, nu)), limit=[-nu - 0.5]),))


def test_rows_split_into_local_and_shared_by_the_agents_they_touch():
    design = random_design(0, 3, state_coupling=False, input_coupling=False)
    part = design.partition
    nu = design.model.nu
    first = part.subsystems[0]
    local = np.zeros((1, nu))
    local[0, first.inputs[0]] = 1.0
    joint = replace(design, joint=(JointConstraint(gu=local, limit=[0.5]),
                                   JointConstraint(gu=np.ones((1, nu)), limit=[0.5])))
    assert joint.shared_rows == [1]
    assert joint.local_rows(first.name) == [0]
    assert joint.local_rows(part.subsystems[1].name) == []
    sub = joint.local(first.name)
    assert len(sub.joint) == 1 and sub.joint_rows.gu.shape == (1, len(first.inputs))


# -- the centralized MPCs and the refusals ------------------------------------------------------


def _worst_hard_violation(design, u: np.ndarray) -> float:
    rows = design.joint_rows
    return float((u @ rows.gu[rows.hard].T - rows.limit[rows.hard]).max())


def _a_plan_keeps(design, gx: np.ndarray, limit: float, x0: np.ndarray) -> bool:
    """Whether inputs inside the box keep gx x_k ≤ limit and the state bounds at k = 1..N from
    x0 on the nominal model (an LP in Clarabel)."""
    a, b = design.model.a, design.model.b
    nx, nu = b.shape
    rows, rhs = [], []
    reach = np.zeros((nx, HORIZON * nu))
    free = x0
    for k in range(HORIZON):
        reach = a @ reach
        reach[:, k * nu:(k + 1) * nu] = b
        free = a @ free
        rows += [gx @ reach, reach, -reach]
        rhs += [limit - gx @ free, design.x_max - free, free - design.x_min]
    rows += [np.eye(HORIZON * nu), -np.eye(HORIZON * nu)]
    rhs += [np.full(HORIZON * nu, design.u_max[0]), np.full(HORIZON * nu, -design.u_min[0])]
    m = np.vstack(rows)
    return ConicProgram(np.zeros((m.shape[1],) * 2), np.zeros(m.shape[1]), m, np.concatenate(rhs),
                        [("nonneg", m.shape[0])]).solve().solved


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 10_000))
@example(278)  # no plan keeps the row from sample 10 on
def test_a_state_row_holds_on_the_plants_states_wherever_a_plan_can_keep_it(seed):
    """A soft row on the difference of two agents' tracked states, set-points pulling them apart,
    limited to half the difference the unconstrained MPC reaches. The exact penalty leaves no
    violation at x_{k+1} wherever some plan from x_k keeps the row over the horizon (the row's
    set is not invariant: on seed 278 no plan keeps it from sample 10 on, and the penalty then
    lets it go by 0.05–0.13)."""
    design = random_design(seed, 2, state_coupling=False, input_coupling=False, bounded_states=True)
    first, second = (sub.states[0] for sub in design.partition.subsystems)
    gx = np.zeros((1, design.model.nx))
    gx[0, first], gx[0, second] = 1.0, -1.0
    setpoints = np.tile([1.5, -1.5], (STEPS, 1))
    for name in ("centralized-regulation", "centralized-tracking"):
        free = simulate(CONTROLLERS[name](design, MpcTuning(horizon=HORIZON)), design.model,
                        np.zeros(design.model.nx), setpoints, steps=STEPS)
        reached = float((free.x @ gx.T).max())
        if reached < 1e-3:
            continue  # the set-points do not pull the states apart on this plant
        limit = 0.5 * reached
        joint = replace(design, joint=(JointConstraint(gx=gx, limit=[limit]),))
        run = simulate(CONTROLLERS[name](joint, MpcTuning(horizon=HORIZON)), joint.model,
                       np.zeros(joint.model.nx), setpoints, steps=STEPS)
        kept = [k for k in range(STEPS) if _a_plan_keeps(design, gx, limit, run.x[k])]
        assert 0 in kept  # from x_0 = 0, u = 0 keeps the row
        assert float((run.x[np.array(kept) + 1] @ gx.T).max()) <= limit + 1e-7, name


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 10_000))
@example(1124)  # rows that exclude the operating point: the tracking set's centre moves
@example(652)  # ... and the tracking set's constraint set has a line in it (an LP breakdown, fixed)
def test_every_scheme_holds_the_rows_or_refuses_by_name(seed):
    design, _ = binding_design(seed)
    for name in CONTROLLERS:
        try:
            run, _ = _run(name, design, seed)
        except ValueError as exc:
            assert "joint" in str(exc) and name in str(exc), (name, str(exc))
            assert name not in ("centralized-regulation", "dual-decomposition", "admm")
            if name == "centralized-tracking":
                assert "invariant set for tracking could not be computed" in str(exc)
            continue
        assert _worst_hard_violation(design, run.u) <= 1e-9, name


def test_centralized_tracking_holds_rows_whose_constraint_set_has_a_line():
    # Draw 652: an LP over the tracking set's unbounded (x, θ) set ran out of iterations
    # instead of reporting unboundedness, and the tracking set could not be computed.
    design, _ = binding_design(652)
    run, _ = _run("centralized-tracking", design, 652)
    assert _worst_hard_violation(design, run.u) <= 1e-9


@pytest.mark.parametrize("name, tolerance, coupled", [("dual-decomposition", 1e-11, False),
                                                      ("admm", 1e-9, False), ("admm", 1e-9, True)])
@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_the_coordinated_schemes_reach_the_centralized_plan(name, tolerance, coupled, seed):
    design, gu = binding_design(seed, coupled=coupled)
    central, _ = _run("centralized", design, seed)
    dual, controller = _run(name, design, seed, max_iterations=20_000, tolerance=tolerance)
    limit = design.joint_rows.limit
    assert (central.u @ gu.T - limit).max() > -1e-7, "the rows bind on the centralized run"
    assert _worst_hard_violation(design, dual.u) <= 1e-9
    assert np.abs(dual.u - central.u).max() < 1e-6
    assert abs(dual.cost - central.cost) <= 1e-3 * central.cost
    assert max(controller.iterations) > 1


@pytest.mark.parametrize("name", ["dual-decomposition", "admm"])
def test_the_coordinated_schemes_recover_a_feasible_input_when_cut_short(name):
    design, _ = binding_design(3)
    run, controller = _run(name, design, 3, max_iterations=2)
    assert _worst_hard_violation(design, run.u) <= 1e-9
    assert controller.report().events.get("primal_recoveries", 0) > 0
    assert controller.channel.service_floats > 0


def test_dual_decomposition_refuses_dynamic_coupling():
    design = random_design(0, 3)
    with pytest.raises(ValueError, match="dual-decomposition needs a plant without dynamic coupling"):
        CONTROLLERS["dual-decomposition"](design, MpcTuning(horizon=HORIZON))


@pytest.mark.parametrize("coupled", [False, True])
def test_admm_takes_the_exchange_form_for_joint_rows(coupled):
    design, _ = binding_design(0, coupled=coupled)
    assert isinstance(CONTROLLERS["admm"](design, MpcTuning(horizon=HORIZON)), ExchangeAdmm)
    assert not isinstance(CONTROLLERS["admm"](replace(design, joint=()), MpcTuning(horizon=HORIZON)),
                          ExchangeAdmm)


def test_admm_with_joint_rows_keeps_its_agents_in_one_process():
    design, _ = binding_design(0, coupled=True)
    assert CONTROLLERS["admm"].placeable_on(replace(design, joint=()))
    assert not CONTROLLERS["admm"].placeable_on(design)


def test_admm_refuses_joint_rows_with_states_by_name():
    design = random_design(0, 3)
    rows = JointConstraint(gx=np.ones((1, design.model.nx)), limit=[0.5])
    with pytest.raises(ValueError, match=r"joint\[0\].*admm coordinates joint rows on inputs only"):
        CONTROLLERS["admm"](replace(design, joint=(rows,)), MpcTuning(horizon=HORIZON))


def test_a_local_row_is_held_by_the_decentralized_mpc():
    design = random_design(1, 2, state_coupling=False, input_coupling=False)
    sub = design.partition.subsystems[0]
    gu = np.zeros((1, design.model.nu))
    gu[0, list(sub.inputs)] = 1.0
    joint = replace(design, joint=(JointConstraint(gu=gu, limit=[0.1]),))
    run, _ = _run("decentralized", joint, 1, pairing="partition")
    assert _worst_hard_violation(joint, run.u) <= 1e-9
