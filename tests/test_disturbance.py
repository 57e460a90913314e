"""Disturbance models that fit the plant (issue 18): the choice, its errors, partial measurements
on the centralized, decentralized and distributed controllers."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from partitioned_plants import measured_design, random_design

from hdmpc import FourTankParams, LinearModel, PartitionedModel, Subsystem
from hdmpc.benchmarks.fourtank import fourtank_design
from hdmpc.controllers import (
    CONTROLLERS,
    CentralizedRegulation,
    CentralizedTracking,
    Decentralized,
    MpcTuning,
    PlantDesign,
)
from hdmpc.disturbance import choose_disturbance
from hdmpc.estimators import KalmanFilter, OffsetFreeEstimator


def _design(a, b, c, tracked, u_lim=1.0) -> PlantDesign:
    model = LinearModel(np.atleast_2d(a), np.atleast_2d(b), np.atleast_2d(c), 1.0)
    nx, nu = model.nx, model.nu
    return PlantDesign(model=model, x_op=np.zeros(nx), u_op=np.zeros(nu), x_min=np.full(nx, -np.inf),
                       x_max=np.full(nx, np.inf), u_min=np.full(nu, -u_lim), u_max=np.full(nu, u_lim),
                       tracked=np.atleast_2d(tracked))


def test_the_fourtank_keeps_a_disturbance_on_every_state():
    d = fourtank_design(FourTankParams(), 5.0)
    model = MpcTuning().disturbance_model(d)
    assert model.kind == "state" and model.nd == 4
    np.testing.assert_array_equal(model.b_d, np.eye(4))
    assert not model.c_d.any() and not model.tracked_d.any()


def test_a_stable_plant_measured_in_part_gets_output_disturbances():
    # Two tanks in series, only the lower one measured and tracked.
    d = _design([[0.9, 0.0], [0.1, 0.8]], [[0.5], [0.0]], [[0.0, 1.0]], [[0.0, 1.0]])
    model = MpcTuning().disturbance_model(d)
    assert model.kind == "output" and model.nd == 1
    np.testing.assert_array_equal(model.tracked_d, [[1.0]])


def test_an_integrator_measured_by_position_gets_input_disturbances():
    # A mass: position measured and tracked, force input; A has a double eigenvalue at 1.
    d = _design([[1.0, 1.0], [0.0, 1.0]], [[0.5], [1.0]], [[1.0, 0.0]], [[1.0, 0.0]])
    model = MpcTuning().disturbance_model(d)
    assert model.kind == "input"
    with pytest.raises(ValueError, match=r"centralized: the disturbance model fails \('output': rank"):
        MpcTuning(disturbance="output").disturbance_model(d)


def test_the_errors_name_the_agent_the_condition_and_the_choices():
    # The second state integrates and is not measured: (A, C) is not detectable.
    d = _design([[0.5, 0.0], [0.0, 1.0]], [[1.0], [1.0]], [[1.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"agent 'area2': \(A, C\) is not detectable: the mode λ = 1"):
        choose_disturbance(d.model, d.tracked, agent="area2")
    # Tracking an unmeasured state: no model makes it offset-free.
    d = _design([[0.5, 0.0], [0.1, 0.6]], [[1.0], [0.0]], [[1.0, 0.0]], [[0.0, 1.0]])
    with pytest.raises(ValueError, match="centralized: tracked output 0 is not a combination of the"):
        CentralizedRegulation(d, MpcTuning())
    # An integrator and two stable states, two measured, one input: 'state' has too many
    # disturbances, 'output' cannot see the integrator's, 'input' (n_d = 1 < n_y = 2) leaves an
    # offset (measured by hand: −0.082 for a disturbance of 0.05 on the second state).
    d = _design(np.diag([1.0, 0.5, 0.6]), [[1.0], [1.0], [1.0]], np.eye(2, 3), [[1.0, 0.0, 0.0]])
    with pytest.raises(ValueError) as err:
        CentralizedRegulation(d, MpcTuning(disturbance="auto"))
    text = str(err.value)
    assert text.startswith("centralized: no disturbance model passes ('state'")
    assert "'output': rank" in text and "'input': n_d = 1 < n_y = 2 and a steady innovation" in text
    assert "choices: 'auto', 'state'" in text


def test_an_explicit_pair_is_checked_and_used():
    d = _design([[0.9, 0.0], [0.1, 0.8]], [[0.5], [0.0]], [[0.0, 1.0]], [[0.0, 1.0]])
    model = MpcTuning(disturbance=([[0.0], [1.0]], [[0.0]])).disturbance_model(d)
    assert model.kind == "explicit"
    with pytest.raises(ValueError, match=r"disturbance\[1\] \(C_d\): expected shape"):
        MpcTuning(disturbance=([[0.0], [1.0]], [[0.0, 1.0]])).disturbance_model(d)
    with pytest.raises(ValueError, match="n_d = 2 > n_y = 1"):
        MpcTuning(disturbance=(np.eye(2), np.zeros((1, 2)))).disturbance_model(d)
    with pytest.raises(ValueError, match="disturbance: expected one of auto, state, output, input"):
        MpcTuning(disturbance="states")
    with pytest.raises(TypeError, match="disturbance: expected one of"):
        MpcTuning(disturbance=[1.0])  # type: ignore[arg-type]


def test_the_estimator_with_an_output_model_recovers_a_sensor_offset():
    model = LinearModel([[0.9, 0.0], [0.1, 0.8]], [[0.5], [0.0]], [[0.0, 1.0]], 1.0)
    dist = choose_disturbance(model, [[0.0, 1.0]], "output")
    est = OffsetFreeEstimator(model, disturbance=dist)
    x = np.array([0.3, -0.2])
    for k in range(400):
        est.correct(model.c @ x + 0.05)
        u = np.array([0.2 * np.sin(k / 9)])
        est.predict(u)
        x = model.a @ x + model.b @ u
    x_hat, c = est.correct(model.c @ x + 0.05)
    assert est.d_hat == pytest.approx([0.05], abs=1e-6)
    np.testing.assert_array_equal(c, [0.0, 0.0])  # B_d = 0
    assert est.tracked_offset() == pytest.approx([0.05], abs=1e-6)
    np.testing.assert_allclose(x_hat, x, atol=1e-5)


# -- hypothesis: random partitioned plants with random measured subsets --------------------------

def _pbh_detectable(a: np.ndarray, c: np.ndarray) -> bool:
    """The oracle: PBH on every mode with |λ| ≥ 1 (independent of hdmpc.disturbance)."""
    n = a.shape[0]
    for lam in np.linalg.eigvals(a):
        if abs(lam) >= 1 - 1e-9:
            s = np.linalg.svd(np.vstack([lam * np.eye(n) - a, c]), compute_uv=False)
            if s[-1] <= 1e-7 * max(1.0, s[0]):
                return False
    return True


def _square_model_fits(model: LinearModel, tracked: np.ndarray) -> bool:
    """Whether some n_d = n_y choice of the three is detectable (augmented PBH) with the tracked
    outputs measured: then Lemma 1.10 makes it offset-free, and the choice must not be refused."""
    nx, ny, nu = model.nx, model.ny, model.nu
    t = tracked @ np.linalg.pinv(model.c)
    if np.abs(t @ model.c - tracked).max() > 1e-9:
        return False
    pairs = [(np.zeros((nx, ny)), np.eye(ny))]
    if nx == ny:
        pairs.append((np.eye(nx), np.zeros((ny, nx))))
    if nu == ny:
        pairs.append((model.b, np.zeros((ny, nu))))
    for b_d, c_d in pairs:
        nd = b_d.shape[1]
        aa = np.block([[model.a, b_d], [np.zeros((nd, nx)), np.eye(nd)]])
        if _pbh_detectable(aa, np.hstack([model.c, c_d])):
            return True
    return False


def _closed_loop(controller, design: PlantDesign, delta: np.ndarray, r: np.ndarray, steps: int) -> np.ndarray:
    """Tracked outputs after `steps` samples on the plant with a constant input disturbance δ."""
    m = design.model
    x = np.zeros(m.nx)
    for _ in range(steps):
        u = controller.step(m.c @ x, r)
        x = m.a @ x + m.b @ (u + delta)
    return design.tracked @ x


def _settled(controller, design: PlantDesign, delta: np.ndarray, r: np.ndarray, atol: float = 1e-6,
             chunk: int = 300, limit: int = 1200) -> np.ndarray:
    """`_closed_loop`'s tracked outputs, run on in chunks of `chunk` samples until they are within
    `atol` of r or `limit` samples have passed: a draw's slowest mode sets how long it takes
    (measured: 4.8e-6 after 300 samples, 5e-16 after 1200, with or without the disturbance)."""
    m = design.model
    x = np.zeros(m.nx)
    for k in range(limit):
        u = controller.step(m.c @ x, r)
        x = m.a @ x + m.b @ (u + delta)
        if (k + 1) % chunk == 0 and np.abs(design.tracked @ x - r).max() <= atol:
            break
    return design.tracked @ x


def _reachable(design: PlantDesign, delta: np.ndarray, r: np.ndarray) -> bool:
    """Whether the plant has a steady state with H x = r under δ, its inputs well inside the box."""
    m = design.model
    nx, nu = m.nx, m.nu
    lhs = np.block([[np.eye(nx) - m.a, -m.b], [design.tracked, np.zeros((len(r), nu))]])
    z = np.linalg.lstsq(lhs, np.concatenate([m.b @ delta, r]), rcond=None)[0]
    ok = np.abs(lhs @ z - np.concatenate([m.b @ delta, r])).max() < 1e-9
    return bool(ok and np.abs(z[nx:]).max() < 0.8 and np.abs(z[:nx]).max() < 50)


def _estimator_pole(design: PlantDesign, tuning: MpcTuning) -> float:
    """|λ|max of the offset-free estimator's error dynamics (I − L C) A of the augmented model
    with the tuning's disturbance model: offsets decay no faster than this per sample."""
    m, dist = design.model, tuning.disturbance_model(design)
    nx, nd = m.nx, dist.nd
    a = np.block([[m.a, dist.b_d], [np.zeros((nd, nx)), np.eye(nd)]])
    c = np.hstack([m.c, dist.c_d])
    w = np.diag(np.r_[np.full(nx, tuning.state_noise), np.full(nd, tuning.disturbance_noise)])
    gain = KalmanFilter(a, np.zeros((nx + nd, 1)), c, w, tuning.measurement_noise * np.eye(m.ny)).gain
    return float(np.abs(np.linalg.eigvals((np.eye(nx + nd) - gain @ c) @ a)).max())


def _builds_or_names(build, model: LinearModel, tracked: np.ndarray, who: str):
    """The controller, or None after checking that the refusal names `who` and is justified."""
    try:
        return build()
    except ValueError as exc:
        assert str(exc).startswith(who), exc
        assert any(w in str(exc) for w in ("detectable", "disturbance model", "tracked output")), exc
        assert not _square_model_fits(model, tracked), f"refused a plant with a fitting model: {exc}"
        return None


PLANTS = st.tuples(st.integers(0, 10_000), st.integers(1, 3), st.booleans())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(PLANTS)
# An integrating plant whose estimator's slowest error pole is 0.999897: its offset decays at
# that rate, 6.6e-3 after 400 samples and 5.0e-3 after 3000 (measured, as 0.999897^2600
# predicts), so 400 samples cannot show it gone.
@example((2914, 3, True))
def test_centralized_regulation_builds_or_names_the_reason_and_removes_offsets(draw):
    seed, agents, integrating = draw
    design = measured_design(seed, agents, integrating)
    rng = np.random.default_rng(seed)
    delta = rng.uniform(-0.05, 0.05, design.model.nu)
    r = rng.uniform(-0.1, 0.1, design.tracked.shape[0])
    tuning = MpcTuning(horizon=8)
    ctrl = _builds_or_names(lambda: CentralizedRegulation(design, tuning), design.model,
                            design.tracked, "centralized")
    if ctrl is None:
        return
    assume(_reachable(design, delta, r))
    # Offsets vanish at the estimator's rate: 0.98^400 < 1e-3 of the initial error.
    assume(_estimator_pole(design, tuning) <= 0.98)
    np.testing.assert_allclose(_closed_loop(ctrl, design, delta, r, 400), r, atol=1e-4)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(PLANTS, st.booleans())
def test_decentralized_agents_build_or_name_the_reason_and_remove_offsets(draw, offset_free):
    seed, agents, integrating = draw
    design = measured_design(seed, agents, integrating, strength=0.02)
    part = design.partition
    built = None
    try:
        built = Decentralized(design, MpcTuning(horizon=8), offset_free=offset_free)
    except ValueError as exc:
        name = str(exc).split(":")[0]
        assert name.startswith("agent '"), exc
        local = design.local(name.split("'")[1])
        if offset_free:
            assert not _square_model_fits(local.model, local.tracked), exc
        else:
            assert not _pbh_detectable(local.model.a, local.model.c), exc
    locals_ = [design.local(s.name).model for s in part.subsystems]
    trackeds = [design.local(s.name).tracked for s in part.subsystems]
    if offset_free and all(_square_model_fits(m, t) for m, t in zip(locals_, trackeds)):
        assert built is not None
    if not offset_free and all(_pbh_detectable(m.a, m.c) for m in locals_):
        assert built is not None
    if built is None or not offset_free:
        return
    rng = np.random.default_rng(seed)
    delta = rng.uniform(-0.05, 0.05, design.model.nu)
    r = rng.uniform(-0.1, 0.1, design.tracked.shape[0])
    assume(_reachable(design, delta, r))
    y = _closed_loop(built, design, delta, r, 600)
    np.testing.assert_allclose(y, r, atol=1e-4)


def test_the_tracking_mpc_removes_an_offset_measuring_part_of_the_state():
    # Three stable states, the first and last measured, the last tracked; an input disturbance.
    a = [[0.8, 0.1, 0.0], [0.0, 0.7, 0.2], [0.1, 0.0, 0.9]]
    b = [[0.5, 0.0], [0.2, 0.4], [0.0, 0.3]]
    d = _design(a, b, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]])
    ctrl = CentralizedTracking(d, MpcTuning(horizon=8))
    assert ctrl.design_summary()["disturbance"] == {"kind": "output", "n_d": 2}
    y = _closed_loop(ctrl, d, np.array([0.05, -0.03]), np.array([0.2]), 300)
    np.testing.assert_allclose(y, [0.2], atol=1e-5)


# -- the distributed schemes: per-agent disturbance models, partial measurements ----------------

DISTRIBUTED = ("cooperative-game", "sd-dmpc", "sd-dmpc-kf", "bargaining-game", "serial", "admm")


def _agent_fits(design: PlantDesign, name: str, offset_free: bool) -> bool:
    """The oracle for one agent's own (A_ii, C_i) and tracked outputs."""
    local = design.local(name)
    if offset_free:
        return _square_model_fits(local.model, local.tracked)
    return _pbh_detectable(local.model.a, local.model.c)


@pytest.mark.parametrize("scheme", [s for s in DISTRIBUTED if s != "bargaining-game"])
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(PLANTS)
def test_distributed_agents_build_or_name_the_reason_and_remove_offsets(scheme, draw):
    _distributed_builds_or_names_and_removes_offsets(scheme, draw)


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(PLANTS)
def test_bargaining_agents_build_or_name_the_reason_and_remove_offsets(draw):
    # Fewer draws: a sample is a conic program per agent (~20 ms here against ~1 ms).
    _distributed_builds_or_names_and_removes_offsets("bargaining-game", draw)


def _distributed_builds_or_names_and_removes_offsets(scheme: str, draw: tuple[int, int, bool]) -> None:
    """Builds `scheme` on a random partitioned plant with random measured subsets: a refusal
    names an agent whose own model fails the oracle, and where every agent passes it the
    controller builds and brings the tracked outputs to their set-points under a constant input
    disturbance (undisturbed without a disturbance model)."""
    seed, agents, integrating = draw
    design = measured_design(seed, agents, integrating, strength=0.02)
    cls = CONTROLLERS[scheme]
    built = None
    try:
        built = cls(design, MpcTuning(horizon=8))
    except ValueError as exc:
        text = str(exc)
        assert text.startswith("agent '"), exc
        assert "the test is on (A_ii, C_i); sd-dmpc is the distributed scheme without" in text, exc
        assert not _agent_fits(design, text.split("'")[1], cls.offset_free), exc
    if all(_agent_fits(design, s.name, cls.offset_free) for s in design.partition.subsystems):
        assert built is not None
    if built is None:
        return
    rng = np.random.default_rng(seed)
    # Without a disturbance model (sd-dmpc) the plant runs undisturbed: the estimates from the
    # partial measurements still bring the tracked outputs to their set-points.
    delta = rng.uniform(-0.05, 0.05, design.model.nu) * cls.offset_free
    r = rng.uniform(-0.1, 0.1, design.tracked.shape[0])
    assume(_reachable(design, delta, r))
    np.testing.assert_allclose(_settled(built, design, delta, r), r, atol=1e-6)


def _two_agents(a, b, c, outputs, tracked) -> PlantDesign:
    """Agents 'a' (state 0, input 0) and 'b' (states 1, 2, input 1) with the given outputs."""
    model = LinearModel(np.array(a, float), np.array(b, float), np.array(c, float), 1.0)
    subs = (Subsystem("a", (0,), (0,), outputs[0]), Subsystem("b", (1, 2), (1,), outputs[1]))
    return PlantDesign(model=model, x_op=np.zeros(3), u_op=np.zeros(2), x_min=np.full(3, -np.inf),
                       x_max=np.full(3, np.inf), u_min=np.full(2, -1.0), u_max=np.full(2, 1.0),
                       tracked=np.array(tracked, float), partition=PartitionedModel(model, subs))


A3 = [[0.8, 0.05, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 0.7]]
B3 = [[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]


@pytest.mark.parametrize("scheme", DISTRIBUTED)
def test_distributed_errors_name_the_agent_the_condition_and_the_choices(scheme):
    cls = CONTROLLERS[scheme]
    # Agent b's state 1 integrates (a row of A without decay, driven by b's input) and b
    # measures only state 2, which state 1 does not move: (A_bb, C_b) is not detectable.
    a, b = np.array(A3), np.array(B3)
    a[1], a[2, 1], b[1, 1] = [0.0, 1.0, 0.0], 0.0, 1.0
    d = _two_agents(a, b, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], ((0,), (1,)), [[1.0, 0, 0], [0, 0, 1.0]])
    with pytest.raises(ValueError, match=r"^agent 'b': \(A, C\) is not detectable: the mode λ = 1") as err:
        cls(d, MpcTuning(horizon=5))
    assert "the test is on (A_ii, C_i); sd-dmpc is the distributed scheme without" in str(err.value)
    # Detectable, but b tracks its unmeasured state 1: only the scheme without a disturbance
    # model builds.
    d = _two_agents(A3, B3, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], ((0,), (1,)), [[1.0, 0, 0], [0, 1.0, 0]])
    if not cls.offset_free:
        cls(d, MpcTuning(horizon=5))
        return
    with pytest.raises(ValueError, match=r"^agent 'b': tracked output 0 is not a combination of the"):
        cls(d, MpcTuning(horizon=5))


def test_distributed_agents_measure_their_own_states_only():
    c = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    tracked = [[1.0, 0, 0], [0, 0, 1.0]]
    d = _two_agents(A3, B3, [[1.0, 0.5, 0.0], [0.0, 0.0, 1.0]], ((0,), (1,)), tracked)
    with pytest.raises(ValueError, match="agent 'a' measures output 0, which reads state 1 of agent 'b'"):
        CONTROLLERS["serial"](d, MpcTuning(horizon=5))
    d = _two_agents(A3, B3, c, ((0,), ()), tracked)
    with pytest.raises(ValueError, match=r"agent 'b' lists no outputs \(Subsystem.outputs\)"):
        CONTROLLERS["admm"](d, MpcTuning(horizon=5))


def test_distributed_agents_with_output_disturbances_report_them_to_the_target_layer():
    # b measures state 2 of its two and tracks it: an output disturbance (C_d ≠ 0) whose
    # estimate shifts b's set-point at the target layer; a's full measurement keeps B_d = I.
    d = _two_agents(A3, B3, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], ((0,), (1,)), [[1.0, 0, 0], [0, 0, 1.0]])
    ctrl = CONTROLLERS["serial"](d, MpcTuning(horizon=8))
    assert ctrl.design_summary()["disturbance"] == {"a": {"kind": "state", "n_d": 1},
                                                    "b": {"kind": "output", "n_d": 1}}
    delta, r = np.array([0.03, -0.04]), np.array([0.1, -0.2])
    np.testing.assert_allclose(_closed_loop(ctrl, d, delta, r, 300), r, atol=1e-9)
    assert ctrl.targets.tracked_offset[0] == 0.0 and abs(ctrl.targets.tracked_offset[1]) > 1e-3


@pytest.mark.parametrize("scheme", ["cooperative-game", "bargaining-game"])
@pytest.mark.parametrize("seed, agents", [(2, 3), (0, 1)])
def test_the_games_remove_a_disturbance_where_states_couple_or_an_agent_plays_alone(scheme, seed, agents):
    # Seed 2: agent 1's dynamics take agent 3's states; before the agents sent their estimates,
    # the books held the first target and the game left an offset of 6.7e-5. One agent: the
    # cooperative game had no edge to play and held its first plan.
    design = random_design(seed, agents, strength=0.02)
    rng = np.random.default_rng(seed)
    delta = rng.uniform(-0.05, 0.05, design.model.nu)
    r = rng.uniform(-0.1, 0.1, design.tracked.shape[0])
    ctrl = CONTROLLERS[scheme](design, MpcTuning(horizon=8))
    np.testing.assert_allclose(_closed_loop(ctrl, design, delta, r, 300), r, atol=1e-9)


def test_the_fourtank_agents_keep_a_disturbance_on_every_state():
    d = fourtank_design(FourTankParams(), 5.0)
    for scheme in DISTRIBUTED:
        cls = CONTROLLERS[scheme]
        for agent in cls(d, cls.default_tuning()).agents:
            dist = agent.estimator.disturbance
            if cls.offset_free:
                assert dist.kind == "state"
                np.testing.assert_array_equal(dist.b_d, np.eye(2))
            else:
                assert dist.nd == 0


def test_distributed_estimators_take_the_declared_sensor_noise():
    d = fourtank_design(FourTankParams(), 5.0)
    tuning = CONTROLLERS["serial"].default_tuning().for_sensor_noise(0.005)
    agent = CONTROLLERS["serial"](d, tuning).agents[0]
    assert tuning.measurement_noise == pytest.approx(2.5e-5)
    m = agent.view.local.model  # the four-tank's agents couple through inputs only
    known = np.hstack([m.b] + [link.b for link in agent.view.in_links.values()])
    reference = OffsetFreeEstimator(LinearModel(m.a, known, m.c, m.ts_s), 1e-8, 4e-8, 2.5e-5,
                                    agent.estimator.disturbance)
    np.testing.assert_allclose(agent.estimator._filter.gain, reference._filter.gain, rtol=1e-12)
    nominal = CONTROLLERS["serial"](d, CONTROLLERS["serial"].default_tuning()).agents[0]
    assert np.abs(nominal.estimator._filter.gain - reference._filter.gain).max() > 1e-3


def test_agents_take_their_own_choices_from_a_mapping_by_name():
    # b measures state 2 of its two; its explicit pair, sized for b (2 states, 1 output): an
    # input disturbance on its state 2 equation. a takes "auto" (not named).
    d = _two_agents(A3, B3, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], ((0,), (1,)), [[1.0, 0, 0], [0, 0, 1.0]])
    pair = (np.array([[0.0], [1.0]]), np.zeros((1, 1)))
    ctrl = CONTROLLERS["serial"](d, MpcTuning(horizon=8, disturbance={"b": pair}))
    assert ctrl.design_summary()["disturbance"] == {"a": {"kind": "state", "n_d": 1},
                                                    "b": {"kind": "explicit", "n_d": 1}}
    delta, r = np.array([0.03, -0.04]), np.array([0.1, -0.2])
    np.testing.assert_allclose(_closed_loop(ctrl, d, delta, r, 300), r, atol=1e-9)


def test_a_pair_sized_for_the_plant_is_refused_on_an_agent_by_name():
    d = _two_agents(A3, B3, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], ((0,), (1,)), [[1.0, 0, 0], [0, 0, 1.0]])
    plant_pair = (np.eye(3)[:, :2], np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"^agent 'a' \(1 states, 1 outputs\): disturbance\[0\] \(B_d\)"):
        CONTROLLERS["admm"](d, MpcTuning(horizon=5, disturbance=plant_pair))
    with pytest.raises(ValueError, match="a mapping by agent is for the decentralized and distributed"):
        CONTROLLERS["centralized-regulation"](d, MpcTuning(horizon=5, disturbance={"b": "output"}))
    with pytest.raises(ValueError, match=r"disturbance\['b'\]: expected one of"):
        MpcTuning(disturbance={"b": "outputs"})
