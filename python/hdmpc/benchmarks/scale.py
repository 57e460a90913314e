"""How the schemes scale: the tank ring of M units (`plants.TankRing`) under every scheme, with
computation, communication and optimality against M (`hdmpc scale`).

The experiment is the four-tank benchmark's mapped onto the ring: odd units follow s1, even
units s2, the schedule compressed to `samples` samples of 5 s with each phase keeping its
fraction of the run, and J per unit is the benchmark index (spec eq. 2.2) summed over the
units and divided by M, over the same fraction of the run as the benchmark's window
(2700–12000 s of 12000 s). For M = 2 with 2400 samples this is the benchmark itself.

Every controller meets the same optimisation problem: N = `horizon`, Q on the lower tanks,
R = 0.01 I, the structured terminal weight (block-diagonal, checked decrease condition,
`models.structured_terminal`), the agents' local offset-free estimators and the target layer.
The baseline is the centralized MPC over those estimators (`CentralizedOverAgents`), so that
the "J gap" measures the price of distribution alone. Each run is a fresh process (local or a
Ray worker, `engines`), so that the peak memory (`peak_rss_mb`) is that run's.

A shared supply (`supply_limit_m3h` Q): the joint row Σ_i q_i ≤ Q m³/h on the pumps' absolute
flows at every sample (`models.JointConstraint`, hard). A scheme that cannot hold it refuses it
(it is probed on the ring of min(M, 2) units) and the run is skipped with its reason; every run
reports its largest total flow `max_supply_m3h`, limited or not.
"""

from __future__ import annotations

import inspect
import resource
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Optional

import numpy as np

from .._validate import MAX_THREADS, FloatArray, positive_float, positive_int
from ..comm import Faults
from ..controllers import CONTROLLERS, Controller, MpcTuning, PlantDesign
from ..controllers.centralized_agents import CentralizedOverAgents
from ..engines import Engine, LocalPool
from ..metrics import INPUT_WEIGHT
from ..models import JointConstraint
from ..plants import TankRing
from ..transport import RayAgents
from .fourtank import FourTankExperiment

BASELINE = "centralized-regulation"
"""The baseline's name: the regulation MPC, one QP over the whole plant (`CentralizedOverAgents`)."""

SCALE_CONTROLLERS: dict[str, type[Controller]] = {
    BASELINE: CentralizedOverAgents,
    **{name: CONTROLLERS[name] for name in ("decentralized", "sd-dmpc", "sd-dmpc-kf", "serial", "admm",
                                            "cooperative-game", "bargaining-game", "centralized-nmpc",
                                            "admm-nmpc")},
}
"""The schemes `hdmpc scale` runs, the baseline first, by the names `hdmpc fourtank` gives them."""

SCALE_ALIASES = {"centralized": BASELINE}
"""Earlier names still accepted (the baseline was "centralized" before issue 18)."""


def scheme_name(name: str) -> str:
    """The scheme's one name (an alias of `SCALE_ALIASES` resolved)."""
    return SCALE_ALIASES.get(name, name)

LIMITS: dict[str, tuple[int, str]] = {
    "bargaining-game": (4, "each agent predicts the whole plant, so a sample costs ~M³ "
                           "(measured 78 ms per sample at M = 4, 2.8 s at M = 10)"),
}
"""The largest M a scheme runs at, and why (beyond it the run is skipped, not started)."""

SWEEP_LIMITS: dict[str, tuple[int, str]] = {
    "centralized-nmpc": (100, "its shooting QP takes the whole ring's dense sensitivities, N·(2M)² "
                              "entries (1.1 GB and ~1.2 s per sample at M = 1000)"),
    "admm-nmpc": (100, "its Newton target and its agents' Python QP calls take ~1.2 s per sample at "
                       "M = 1000"),
}
"""The largest M a scheme runs at in the default sweep (no `--controllers`), and why; named
explicitly it runs at any size."""


@dataclass(frozen=True)
class RingExperiment:
    """The benchmark's experiment on the tank ring; every field is a parameter a user may change."""

    units: int = 2
    samples: int = 240
    ts_s: float = 5.0
    horizon: int = 10
    max_iterations: int = 10
    """Iteration limit of the iterative schemes."""
    faults: Faults = field(default_factory=Faults)
    """Message loss and agent outages on the agents' channel (`comm.Faults`; none by default)."""
    supply_limit_m3h: Optional[float] = None
    """Q of the shared supply Σ_i q_i ≤ Q, m³/h (None: no such row)."""
    threads: int = 1
    """The threads T the distributed schemes' agents solve on (`DistributedController`); the
    centralized and decentralized MPCs have one solver and run as they are."""

    def __post_init__(self) -> None:
        positive_int("units", self.units)
        if self.supply_limit_m3h is not None:
            positive_float("supply_limit_m3h", self.supply_limit_m3h)
        positive_int("samples", self.samples, minimum=4)
        positive_int("horizon", self.horizon)
        positive_int("max_iterations", self.max_iterations)
        positive_int("threads", self.threads, maximum=MAX_THREADS)

    def setpoints(self) -> FloatArray:
        """(samples, M) lower-tank set-points, m: the benchmark's phases at their fractions of
        the run, s1 for odd units and s2 for even ones."""
        bench = FourTankExperiment()
        run = bench.n_samples * bench.ts_s
        starts = np.array([p[0] for p in bench.schedule]) / run * self.samples
        levels = np.array([p[1:] for p in bench.schedule])
        phase = np.searchsorted(starts, np.arange(self.samples), side="right") - 1
        return levels[phase][:, np.arange(self.units) % 2]

    def window(self) -> slice:
        """The samples J sums over: the benchmark window's fraction of the run."""
        bench = FourTankExperiment()
        run = bench.n_samples * bench.ts_s
        lo, hi = (round(t / run * self.samples) for t in bench.index_window_s)
        return slice(lo, hi)

    def tuning(self) -> MpcTuning:
        return MpcTuning(horizon=self.horizon, terminal="structured")


def ring_design(ring: TankRing, ts_s: float, supply_limit_m3h: Optional[float] = None) -> PlantDesign:
    """The ring's linear model at its operating point, limits, tracked lower tanks, one agent
    per unit, the native nonlinear model for the nonlinear MPCs; with `supply_limit_m3h` Q the
    joint row Σ_i q_i ≤ Q (m³/h)."""
    assert ring.params is not None
    p = ring.params
    model = ring.linear_model(ts_s)
    joint = () if supply_limit_m3h is None else \
        (JointConstraint(gu=np.ones((1, ring.units)), limit=[supply_limit_m3h]),)
    return PlantDesign(model=model, x_op=np.array(p.h0_m), u_op=np.array(p.q0_m3h),
                       x_min=np.array(p.h_min_m), x_max=np.array(p.h_max_m), u_min=np.array(p.q_min_m3h),
                       u_max=np.array(p.q_max_m3h), tracked=np.eye(ring.units, 2 * ring.units),
                       partition=ring.partition(model), joint=joint, nonlinear=ring.nonlinear_model(ts_s))


@dataclass(frozen=True)
class ScaleRun:
    """One scheme on one ring: indices, computation and communication (per sample, per agent)."""

    units: int
    controller: str
    J: float
    """Benchmark index per unit (m² and 0.01 (m³/h)²)."""
    per_sample_s: float
    """Wall time of the controller per sample (plant simulation excluded)."""
    solver_s: float
    """Time inside the QP solvers per sample."""
    floats: float
    """Floats sent per agent per sample."""
    transmissions: float
    """Messages sent per agent per sample."""
    iterations: float
    """Iterations per sample (0 for the non-iterative schemes)."""
    max_level_violation_m: float
    setup_s: float
    """Building the controller (terminal weight, estimators, QPs)."""
    peak_rss_mb: float
    """Peak resident memory of the run's process."""
    messages_sent: int = 0
    messages_lost: int = 0
    outage_samples: int = 0
    events: dict[str, int] = field(default_factory=dict)
    max_supply_m3h: float = 0.0
    """The largest total pump flow Σ_i q_i over the samples, m³/h."""


@dataclass(frozen=True)
class Skipped:
    units: int
    controller: str
    reason: str


def run_ring(name: str, experiment: RingExperiment, transport: Optional[RayAgents] = None) -> ScaleRun:
    """Runs scheme `name` on the ring of `experiment.units` units, its agents in this process
    or placed by `transport` (`transport.RayAgents`)."""
    name = scheme_name(name)
    if name not in SCALE_CONTROLLERS:
        raise ValueError(f"name: expected one of {', '.join(SCALE_CONTROLLERS)}, got {name!r}")
    m = experiment.units
    ring = TankRing(m)
    design = ring_design(ring, experiment.ts_s, experiment.supply_limit_m3h)
    cls = SCALE_CONTROLLERS[name]
    start = time.perf_counter()
    options = _options(cls, experiment.max_iterations, experiment.threads)
    controller = cls(design, experiment.tuning(), **options) if transport is None else \
        transport.build(cls, design, experiment.tuning(), **options)
    setup = time.perf_counter() - start
    try:
        return _run_ring(name, controller, ring, experiment, setup)
    finally:
        controller.close()


def _options(cls: type[Controller], max_iterations: int, threads: int) -> dict[str, int]:
    """The experiment's options a scheme takes: its iteration limit (the iterative ones) and
    the thread count (the schemes whose agents solve apart, which take `threads`)."""
    options = {"max_iterations": max_iterations} if cls.iterative else {}
    if threads > 1 and "threads" in inspect.signature(cls.__init__).parameters:
        options["threads"] = threads
    return options


def _run_ring(name: str, controller: Controller, ring: TankRing, experiment: RingExperiment,
              setup: float) -> ScaleRun:
    m = experiment.units
    controller.set_faults(experiment.faults)
    s = experiment.setpoints()
    steady = {tuple(sp): ring.steady_state(sp)[1] for sp in np.unique(s, axis=0)}
    assert ring.params is not None
    h = np.array(ring.params.h0_m)
    lo, hi = ring.state_bounds()
    cost, violation, busy, supply = np.zeros(len(s)), 0.0, 0.0, -np.inf
    for k, sp in enumerate(s):
        tick = time.perf_counter()
        u = controller.step(h, sp)
        busy += time.perf_counter() - tick
        supply = max(supply, float(u.sum()))
        cost[k] = ((h[:m] - sp) ** 2).sum() + INPUT_WEIGHT * ((u - steady[tuple(sp)]) ** 2).sum()
        violation = max(violation, float(np.maximum(h - hi, lo - h).max()))
        h = ring.step(h, u, experiment.ts_s)
    report = controller.report()
    iterations = getattr(controller, "iterations", [])
    return ScaleRun(m, name, float(cost[experiment.window()].sum() / m), busy / len(s),
                    report.solver_time_s / len(s), report.floats, report.transmissions,
                    float(np.mean(iterations)) if iterations else 0.0, max(0.0, violation), setup,
                    resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, report.messages_sent,
                    report.messages_lost, report.outage_samples, dict(report.events), supply)


def skip_reason(name: str, units: int, supply_limit_m3h: Optional[float] = None,
                explicit: bool = False, threads: int = 1) -> Optional[str]:
    """Why scheme `name` does not run on `units` units (None: it runs): too large a ring (for
    the default sweep, `SWEEP_LIMITS`, unless the scheme was named `explicit`ly), or a supply
    limit or thread count it refuses (its ValueError, from building it on min(M, 2) units)."""
    limit = LIMITS.get(name)
    if limit is not None and units > limit[0]:
        return f"skipped above M = {limit[0]}: {limit[1]}"
    sweep = None if explicit else SWEEP_LIMITS.get(name)
    if sweep is not None and units > sweep[0]:
        return (f"skipped above M = {sweep[0]} in the default sweep: {sweep[1]}; name it in "
                f"--controllers to run it")
    if supply_limit_m3h is not None or threads > 1:
        return _refuses(name, min(units, 2), supply_limit_m3h, threads)
    return None


def _refuses(name: str, units: int, supply_limit_m3h: Optional[float], threads: int) -> Optional[str]:
    experiment = RingExperiment(units=units)
    design = ring_design(TankRing(units), experiment.ts_s, supply_limit_m3h)
    cls = SCALE_CONTROLLERS[name]
    try:
        cls(design, experiment.tuning(), **_options(cls, experiment.max_iterations, threads)).close()
    except ValueError as exc:
        asked = "the supply limit" if supply_limit_m3h is not None else ""
        if threads > 1:
            asked += (" or " if asked else "") + f"{threads} threads"
        return f"refuses {asked}: {exc}"
    return None


@dataclass
class ScaleResult:
    runs: list[ScaleRun]
    skipped: list[Skipped]
    experiment: dict[str, object]

    def to_json_dict(self) -> dict[str, object]:
        return {"experiment": self.experiment, "runs": [asdict(r) for r in self.runs],
                "skipped": [asdict(s) for s in self.skipped]}

    def gap_percent(self, run: ScaleRun) -> Optional[float]:
        """J gap to the centralized MPC on the same ring, % (None without that baseline)."""
        base = [r for r in self.runs if r.units == run.units and r.controller == BASELINE]
        return None if not base else 100.0 * (run.J - base[0].J) / abs(base[0].J)

    def table(self) -> str:
        head = (f"{'M':>6} {'controller':<18}{'J/unit':>10}{'gap %':>9}{'ms/sample':>11}{'solver ms':>11}"
                f"{'floats':>8}{'msgs':>7}{'iter.':>7}{'setup s':>9}{'MB':>8}")
        lines = [head, "-" * len(head)]
        for r in self.runs:
            gap = self.gap_percent(r)
            shown = "–" if gap is None else f"{gap:.2f}"
            lines.append(f"{r.units:>6} {r.controller:<18}{r.J:>10.4f}{shown:>9}"
                         f"{1e3 * r.per_sample_s:>11.1f}{1e3 * r.solver_s:>11.1f}{r.floats:>8.1f}"
                         f"{r.transmissions:>7.1f}{r.iterations:>7.1f}{r.setup_s:>9.2f}{r.peak_rss_mb:>8.0f}")
        for s in self.skipped:
            lines.append(f"{s.units:>6} {s.controller:<18}{s.reason}")
        return "\n".join(lines)


def run_scale(units: Sequence[int], names: Sequence[str], experiment: RingExperiment,
              on_done: Optional[Callable[[], None]] = None, engine: Optional[Engine] = None,
              transport: Optional[RayAgents] = None, explicit: bool = False) -> ScaleResult:
    """Every scheme of `names` (`explicit`: named by the user, so `SWEEP_LIMITS` do not apply)
    on rings of each size in `units`, each run in a fresh process of
    `engine` (default: the local pool, one run at a time, so that timings do not share the
    cores), or, with a `transport`, in this process one after another, each run's agents placed
    by it (its `peak_rss_mb` is then this process's). `on_done()` after each run, skipped ones
    included."""
    if transport is not None and engine is not None:
        raise ValueError("transport: its runs execute in this process, one at a time; no engine")
    engine = engine or LocalPool(1)
    names = [scheme_name(n) for n in names]
    skipped, tasks = [], []
    for m in units:
        for name in names:
            reason = skip_reason(name, m, experiment.supply_limit_m3h, explicit, experiment.threads)
            if reason is not None:
                skipped.append(Skipped(m, name, reason))
            else:
                tasks.append((name, replace(experiment, units=m)))
    if on_done is not None:
        for _ in skipped:
            on_done()
    if transport is None:
        runs = engine.map_runs(run_ring, tasks, labels=[f"{name} M = {e.units}" for name, e in tasks],
                               on_done=None if on_done is None else lambda _: on_done(), fresh_process=True)
    else:
        runs = []
        for name, e in tasks:
            runs.append(run_ring(name, e, transport))
            if on_done is not None:
                on_done()
    info = {k: v for k, v in asdict(experiment).items() if k != "units"}
    info["faults"] = {"message_loss": experiment.faults.message_loss, "seed": experiment.faults.seed,
                      "outages": [asdict(o) for o in experiment.faults.outages]}
    return ScaleResult(runs, skipped, {**info, "terminal": "structured", "baseline": BASELINE})
