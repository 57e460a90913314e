"""The HD-MPC four-tank experiment (spec section 2.1) and the benchmark table (Table 2.2).

Schedule: set-points (0.65, 0.65) m until 3000 s, (0.30, 0.30) until 6000 s, (0.50, 0.75) until
9000 s, (0.90, 0.75) until 12000 s; Ts = 5 s; 2400 samples from t = 0; J over [2700, 12000) s.

Start: every run starts at the benchmark operating point h⁰ = (0.65, 0.66, 0.65, 0.66) m, the
linearisation point (notes §2). It is close to, but not exactly, the steady state of the first
set-point, so the first 2700 s do what the real experiment did: steer the plant to the operating
point and let the estimators converge before the index window opens ("identical initial
conditions for each controller", spec 2.1).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Optional

import numpy as np

from .._validate import FloatArray, as_vector, positive_float, positive_int
from ..comm import Faults, Outage
from ..controllers import CONTROLLERS, Controller, ControllerReport, MpcTuning, PlantDesign
from ..engines import Engine, LocalPool
from ..metrics import change_times, mean_std, performance_index, settling_times, transient_index
from ..plants import FourTank, FourTankParams, fourtank_partition
from ..transport import RayAgents

PUBLISHED_TABLE_2_2 = {
    # name: (J, J_t, t_s [s], N, floats, transmissions) — real-plant experiments (spec Table 2.2)
    "centralized-tracking": (28.4, 28.12, 3280, 5, None, None),
    "centralized-regulation": (25.46, 23.78, 2735, 5, None, None),
    "decentralized": (39.54, 21.2, 1685, 5, 0, 0),
    "cooperative-game": (30.71, 28.19, 2410, 5, 20, 3),
    "sd-dmpc": (35.65, 23.28, 2505, 100, 33, 10),
    "sd-dmpc-kf": (28.61, 28.26, 1895, 100, 33, 10),
    "bargaining-game": (46.32, 39.52, 3715, 5, 6, 2),
    "serial": (44.59, 41.94, 3130, 5, 10, "[2,7]"),
}

PUBLISHED_JSON = {
    "note": "spec Table 2.2: experiments on the real plant; ours are simulations",
    "columns": ["J", "J_t", "t_s", "N", "floats", "transmissions"],
    "rows": PUBLISHED_TABLE_2_2,
}


ROW_OPTIONS: dict[str, dict[str, object]] = {
    "decentralized": {"pairing": "rga"},
}
"""Constructor options a row of Table 2.2 asks for beyond the defaults: the decentralized row
pairs by the relative gain array, since pairing is the spec's question there (README, "Pairing
per row")."""


def published_text(name: str) -> str:
    """The spec's J / J_t / t_s of a row, or "-" for a row the spec does not have."""
    pub = PUBLISHED_TABLE_2_2.get(name)
    return f"{pub[0]:.2f} / {pub[1]:.2f} / {pub[2]}" if pub else "-"


@dataclass(frozen=True)
class FourTankExperiment:
    """The benchmark test; every field is a parameter a user may change."""

    ts_s: float = 5.0
    n_samples: int = 2400
    schedule: tuple[tuple[float, float, float], ...] = (
        (0.0, 0.65, 0.65),
        (3000.0, 0.30, 0.30),
        (6000.0, 0.50, 0.75),
        (9000.0, 0.90, 0.75),
    )
    """(start time s, s1 m, s2 m) of each phase."""
    index_window_s: tuple[float, float] = (2700.0, 12000.0)
    initial_levels_m: Optional[tuple[float, float, float, float]] = None
    """Default: the operating point h⁰ of the plant parameters."""
    settle_band_fraction: float = 0.05
    linearize_at: str = "h0"
    """Controllers' linear model: at the printed operating point h⁰ ("h0") or at the exact
    equilibrium of q⁰ ("equilibrium"); see `FourTank.linear_model`."""

    def __post_init__(self) -> None:
        if self.linearize_at not in ("h0", "equilibrium"):
            raise ValueError(f"linearize_at: expected 'h0' or 'equilibrium', got {self.linearize_at!r}")
        positive_float("ts_s", self.ts_s)
        positive_int("n_samples", self.n_samples)
        if not 0 < self.settle_band_fraction < 1:
            raise ValueError(
                f"settle_band_fraction: expected a value in (0, 1), got {self.settle_band_fraction}"
            )
        starts = [p[0] for p in self.schedule]
        if not starts or starts[0] != 0.0 or starts != sorted(starts):
            raise ValueError("schedule: expected phases in time order, the first starting at 0 s")
        lo, hi = self.index_window_s
        if not 0 <= lo < hi <= self.n_samples * self.ts_s:
            raise ValueError(
                f"index_window_s: expected 0 ≤ start < end ≤ {self.n_samples * self.ts_s} s "
                f"(the run's length), got {self.index_window_s}"
            )

    def times(self) -> FloatArray:
        return np.arange(self.n_samples) * self.ts_s

    def setpoints(self) -> FloatArray:
        """(n_samples, 2) set-points in m."""
        t = self.times()
        starts = np.array([p[0] for p in self.schedule])
        levels = np.array([p[1:] for p in self.schedule])
        return levels[np.searchsorted(starts, t, side="right") - 1]


def admissible_setpoints(
    params: FourTankParams, s1_m: FloatArray, s2_m: FloatArray
) -> FloatArray:
    """Boolean grid (len(s2_m), len(s1_m)): whether the set-point (s1, s2) has a steady state of
    the nonlinear plant with every level and flow inside its limits (spec Figure 2.2)."""
    plant = FourTank(params)
    h_lo, h_hi = plant.state_bounds()
    q_lo, q_hi = plant.input_bounds()
    ok = np.zeros((len(s2_m), len(s1_m)), dtype=bool)
    for i, s2 in enumerate(s2_m):
        for j, s1 in enumerate(s1_m):
            try:
                h, q = plant.steady_state(float(s1), float(s2))
            except ValueError:
                continue
            inside = (h >= h_lo).all() and (h <= h_hi).all() and (q >= q_lo).all() and (q <= q_hi).all()
            ok[i, j] = bool(inside)
    return ok


def fourtank_design(params: FourTankParams, ts_s: float, linearize_at: str = "h0") -> PlantDesign:
    """Linear model (ZOH, all levels measured) at h⁰ or at the equilibrium of q⁰, limits,
    tracked h1, h2, two-agent partition; the nonlinear model eq. (2.1) (native, `nonlinear`)
    for the nonlinear rows."""
    plant = FourTank(params)
    h_lin = np.array(params.h0_m) if linearize_at == "h0" else plant.equilibrium(params.q0_m3h)
    model = plant.linear_model(ts_s, h_lin)
    return PlantDesign(
        model=model,
        x_op=h_lin,
        u_op=np.array(params.q0_m3h),
        x_min=np.array(params.h_min_m),
        x_max=np.array(params.h_max_m),
        u_min=np.array(params.q_min_m3h),
        u_max=np.array(params.q_max_m3h),
        tracked=np.eye(2, 4),
        partition=fourtank_partition(model),
        nonlinear=plant.nonlinear_model(ts_s),
    )


@dataclass
class RunResult:
    """One controller's closed-loop run: logs (t s, h m, q m³/h, s m, q^s m³/h, volume spilled
    over each tank's rim per sample m³) and indices. `params` is the simulated plant's."""

    name: str
    t: FloatArray
    h: FloatArray
    q: FloatArray
    s: FloatArray
    q_steady: FloatArray
    report: ControllerReport
    wall_s: float
    horizon: int
    window_s: tuple[float, float]
    settle_band_fraction: float
    params: FourTankParams
    spilled_m3: FloatArray
    commands_outside_limits: Optional[int] = None
    """Samples whose command left the pump range before the saturation; None where the loop
    runs in Rust (the regulator, whose plans are clamped to the box there)."""
    design: dict[str, object] = field(default_factory=dict)
    """The controller's `design_summary` (terminal set size, pairing, ...)."""
    J: float = field(init=False)
    J_t: float = field(init=False)
    t_s: float = field(init=False)
    settling_s: list[float] = field(init=False)

    def __post_init__(self) -> None:
        self.J = performance_index(self.t, self.h[:, :2], self.s, self.q, self.q_steady, self.window_s)
        changes = change_times(self.t, self.s, after_s=self.window_s[0])
        self.settling_s = settling_times(self.t, self.h[:, :2], self.s, changes, self.settle_band_fraction)
        self.t_s = float(sum(self.settling_s))
        self.J_t = transient_index(
            self.t, self.h[:, :2], self.s, self.q, self.q_steady, changes, self.settling_s
        )

    def summary(self) -> dict[str, object]:
        r = self.report
        return {
            "J": self.J,
            "J_t": self.J_t,
            "t_s": self.t_s,
            "settling_s": self.settling_s,
            "N": self.horizon,
            "floats": r.floats,
            "transmissions": r.transmissions,
            "qps_per_step": r.qps_per_step,
            "qp_variables": r.qp_variables,
            "qp_constraints": r.qp_constraints,
            "wall_s": self.wall_s,
            "solver_s": r.solver_time_s,
            "solver_iterations_per_qp": r.solver_iterations_per_qp,
            "fallbacks": r.fallbacks,
            "soft_violations": r.soft_violations,
            "max_level_violation_m": self.max_level_violation_m(),
            "messages_sent": r.messages_sent,
            "messages_lost": r.messages_lost,
            "outage_samples": r.outage_samples,
            "spilled_m3": self.spilled_m3.sum(axis=0).tolist(),
            "qp_solvers": r.solvers,
            "events": {**r.events, "spills": self.spills()},
            "design": self.design,
        }

    def spills(self) -> int:
        """Samples during which some tank spilled over its rim (plants.FourTankParams.height_m)."""
        return int((self.spilled_m3 > 0).any(axis=1).sum())

    def max_level_violation_m(self) -> float:
        """Largest excursion of any level outside its limits over the run, m."""
        p = self.params
        over = np.maximum(self.h - np.array(p.h_max_m), np.array(p.h_min_m) - self.h)
        return float(max(0.0, over.max()))

    def write_csv(self, path: str) -> None:
        """Columns t,h1,h2,h3,h4,qa,qb,s1,s2; q is the flow applied during [t, t + Ts)."""
        data = np.column_stack([self.t, self.h, self.q, self.s])
        np.savetxt(path, data, delimiter=",", header="t,h1,h2,h3,h4,qa,qb,s1,s2", comments="", fmt="%.10g")


Progress = Callable[[str, int, int], None]


def run_controller(
    name: str,
    experiment: Optional[FourTankExperiment] = None,
    params: Optional[FourTankParams] = None,
    tuning: Optional[MpcTuning] = None,
    progress: Optional[Progress] = None,
    max_iterations: Optional[int] = None,
    plant_params: Optional[FourTankParams] = None,
    noise_m: Optional[FloatArray] = None,
    faults: Optional[Faults] = None,
    transport: Optional[RayAgents] = None,
) -> RunResult:
    """Runs one controller on the nonlinear plant through the whole schedule (defaults: the
    benchmark's experiment, plant and tuning; without a tuning, N is the controller's
    `default_horizon`). `max_iterations` applies to the iterative schemes only.

    The controller is designed from `params`; the simulated plant is `plant_params` (default:
    the same, a nominal run). `noise_m` (n_samples, 4), in m, is added to the levels the
    controller measures; the logs keep the true levels. `faults`: message loss and agent
    outages on the controller's channel (`comm.Faults`). `transport`: where the agents run
    (`transport.RayAgents`; default this process)."""
    if name not in CONTROLLERS:
        raise ValueError(f"name: expected one of {', '.join(CONTROLLERS)}, got {name!r}")
    cls = CONTROLLERS[name]
    experiment = experiment or FourTankExperiment()
    params = params or FourTankParams()
    plant_params = plant_params or params
    tuning = tuning or cls.default_tuning()
    if noise_m is not None:
        noise_m = np.asarray(noise_m, dtype=float)
        if noise_m.shape != (experiment.n_samples, 4) or not np.isfinite(noise_m).all():
            raise ValueError(f"noise_m: expected finite values of shape ({experiment.n_samples}, 4)")
    design = fourtank_design(params, experiment.ts_s, experiment.linearize_at)
    options = {"max_iterations": max_iterations} if cls.iterative and max_iterations else {}
    options.update(ROW_OPTIONS.get(name, {}))
    controller = cls(design, tuning, **options) if transport is None else \
        transport.build(cls, design, tuning, **options)
    try:
        return _run(name, controller, experiment, params, plant_params, tuning, progress, noise_m, faults)
    finally:
        controller.close()


def _run(name: str, controller: Controller, experiment: FourTankExperiment, params: FourTankParams,
         plant_params: FourTankParams, tuning: MpcTuning, progress: Optional[Progress],
         noise_m: Optional[FloatArray], faults: Optional[Faults]) -> RunResult:
    plant = FourTank(plant_params)
    if faults is not None:
        controller.set_faults(faults)
    t = experiment.times()
    s = experiment.setpoints()
    steady = {tuple(sp): plant.steady_state(*sp)[1] for sp in np.unique(s, axis=0)}
    q_steady = np.array([steady[tuple(sp)] for sp in s])
    h = as_vector("initial_levels_m", experiment.initial_levels_m or params.h0_m, 4)
    start = time.perf_counter()
    simulate = getattr(controller, "simulate", None)
    if simulate is not None:
        log_h, log_q, spilled = simulate(plant, s, h, experiment.ts_s, noise_m)
        if progress is not None:
            progress(name, experiment.n_samples, experiment.n_samples)
    else:
        log_h, log_q, spilled, outside = _python_loop(
            name, controller, plant, s, h, experiment.ts_s, progress, noise_m
        )
    wall = time.perf_counter() - start
    return RunResult(
        name, t, log_h, log_q, s, q_steady, controller.report(), wall, tuning.horizon,
        experiment.index_window_s, experiment.settle_band_fraction, plant_params, spilled,
        None if simulate is not None else outside, controller.design_summary(),
    )


def _python_loop(
    name: str, controller: Controller, plant: FourTank, s: FloatArray, h: FloatArray, ts_s: float,
    progress: Optional[Progress], noise_m: Optional[FloatArray],
) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """(levels, applied flows, spilled volumes, commands outside the pump range) per sample."""
    n = len(s)
    log_h, log_q, spilled = np.empty((n, 4)), np.empty((n, 2)), np.empty((n, 4))
    u_lo, u_hi = plant.input_bounds()
    every = max(1, n // 20)
    outside = 0
    for k in range(n):
        y = h if noise_m is None else h + noise_m[k]
        u = controller.step(y, s[k])
        q = np.clip(u, u_lo, u_hi)
        # 1e-9 m³/h: below it an excess is the solvers' rounding, not a command.
        outside += bool(np.abs(u - q).max() > 1e-9)
        log_h[k], log_q[k] = h, q
        h, spilled[k] = plant.step_spilling(h, q, ts_s)
        if progress is not None and (k + 1) % every == 0:
            progress(name, k + 1, n)
    return log_h, log_q, spilled, outside


@dataclass
class BenchmarkResult:
    runs: dict[str, RunResult]
    experiment: FourTankExperiment
    params: FourTankParams
    seeded: Optional[tuple[MonteCarlo, int]] = None
    """A single seeded run's set-up and seed (None: the nominal run)."""

    def to_json_dict(self) -> dict[str, object]:
        doc: dict[str, object] = {
            "controllers": {name: {**run.summary(), **self._seed()} for name, run in self.runs.items()},
            "experiment": asdict(self.experiment),
            "plant": asdict(self.params),
            "published": PUBLISHED_JSON,
        }
        if self.seeded is not None:
            mc, seed = self.seeded
            doc["montecarlo"] = {**asdict(mc), "seeds": [seed]}
            doc["seed"] = seed
            doc["simulated_plant"] = asdict(mc.draw(seed, self.params, self.experiment.n_samples)[0])
        return doc

    def _seed(self) -> dict[str, object]:
        return {} if self.seeded is None else {"seed": self.seeded[1]}

    def table(self) -> str:
        """Table 2.2 with our simulated indices beside the published (real-plant) ones."""
        head = (f"{'controller':<24}{'J':>8}{'J_t':>8}{'t_s [s]':>9}{'N':>5}{'floats':>8}{'trans':>7}"
                f"{'QPs/step':>9}{'vars':>6}{'wall [s]':>10}{'solver [s]':>11}   published J / J_t / t_s")
        lines = [head, "-" * len(head)]
        for name, run in self.runs.items():
            r = run.report
            lines.append(
                f"{name:<24}{run.J:>8.2f}{run.J_t:>8.2f}{run.t_s:>9.0f}{run.horizon:>5}"
                f"{r.floats:>8.1f}{r.transmissions:>7.1f}{r.qps_per_step:>9.2f}{r.qp_variables:>6}"
                f"{run.wall_s:>10.3f}{r.solver_time_s:>11.3f}   {published_text(name)}"
            )
        if self.seeded is None:
            ours = "Ours: nominal simulation of eq. (2.1). "
        else:
            mc, seed = self.seeded
            ours = (f"Ours: simulation of eq. (2.1), seed {seed}: noise σ = {mc.noise_m} m, a_i and γ "
                    f"scaled by U[1 − {mc.mismatch}, 1 + {mc.mismatch}], message loss {mc.message_loss:g}. ")
        lines.append(ours + "Published: real-plant experiments (spec Table 2.2).")
        return "\n".join(lines)


def run_benchmark(
    names: Sequence[str],
    experiment: Optional[FourTankExperiment] = None,
    params: Optional[FourTankParams] = None,
    horizon: Optional[int] = None,
    progress: Optional[Progress] = None,
    max_iterations: Optional[int] = None,
    faults: Optional[Faults] = None,
    transport: Optional[RayAgents] = None,
    seeded: Optional[tuple[MonteCarlo, int]] = None,
) -> BenchmarkResult:
    """Runs `names` in turn; `horizon` overrides every controller's default N; `transport`
    places each run's agents (`run_controller`). `seeded` = (set-up, seed): one run of the
    Monte-Carlo set-up's seed, with its plant, noise, faults and estimator tuning (`faults` is
    then the set-up's), keeping every output of a nominal run."""
    experiment = experiment or FourTankExperiment()
    params = params or FourTankParams()
    plant, noise = (None, None) if seeded is None else seeded[0].draw(seeded[1], params, experiment.n_samples)
    if seeded is not None:
        faults = seeded[0].faults(seeded[1])
    runs = {}
    for n in names:
        tuning = CONTROLLERS[n].default_tuning(horizon)
        if seeded is not None:
            tuning = seeded[0].tuning(tuning)
        runs[n] = run_controller(n, experiment, params, tuning, progress, max_iterations, plant, noise,
                                 faults, transport)
    return BenchmarkResult(runs, experiment, params, seeded)


MISMATCH_FACTORS = 6
"""Factors drawn per Monte-Carlo run: a1..a4, then γa, γb."""


@dataclass(frozen=True)
class MonteCarlo:
    """Noisy, mismatched runs: white Gaussian noise of σ = `noise_m` (m) on the four measured
    levels, and each a_i and γ of the simulated plant scaled by a factor drawn uniformly from
    [1 − mismatch, 1 + mismatch]; the controllers keep the nominal model. Run `seeds[i]` draws
    its factors, then its noise, from `numpy.random.default_rng(seed)`, so every controller
    meets the same plant and noise for a seed and the same seeds give the same numbers."""

    noise_m: float = 0.0
    mismatch: float = 0.0
    seeds: tuple[int, ...] = (0,)
    message_loss: float = 0.0
    """Each message lost with this probability (`comm.Faults`; the run's seed seeds it)."""
    outages: tuple[Outage, ...] = ()
    estimator_noise_m: Optional[float] = None
    """σ (m) the controllers' estimators assume; None: `noise_m` (and the nominal tuning's 1 mm
    without noise). See `MpcTuning.for_sensor_noise`."""

    def tuning(self, base: MpcTuning) -> MpcTuning:
        """The controllers' tuning for these runs: the estimators set for the declared noise
        (`estimator_noise_m`, else `noise_m`); `base` unchanged when neither is given."""
        sigma = self.estimator_noise_m if self.estimator_noise_m is not None else self.noise_m
        return base.for_sensor_noise(sigma) if sigma > 0 else base

    def faults(self, seed: int) -> Faults:
        return Faults(self.message_loss, self.outages, seed)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_m) and self.noise_m >= 0):
            raise ValueError(f"noise_m: expected a standard deviation ≥ 0 m, got {self.noise_m}")
        if not (np.isfinite(self.mismatch) and 0 <= self.mismatch < 1):
            raise ValueError(f"mismatch: expected a fraction in [0, 1), got {self.mismatch}")
        if not self.seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.seeds):
            raise ValueError(f"seeds: expected one or more integers ≥ 0, got {self.seeds}")
        sigma = self.estimator_noise_m
        if sigma is not None and not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"estimator_noise_m: expected a standard deviation > 0 m, got {sigma}")

    def draw(
        self, seed: int, params: FourTankParams, n_samples: int
    ) -> tuple[FourTankParams, Optional[FloatArray]]:
        """(simulated plant parameters, measurement noise (n_samples, 4) m or None) of a run.
        A scaled γ is capped at 1 (a valve cannot send more than the whole flow)."""
        rng = np.random.default_rng(seed)
        f = rng.uniform(1.0 - self.mismatch, 1.0 + self.mismatch, MISMATCH_FACTORS)
        a1, a2, a3, a4 = (np.array(params.outlet_m2) * f[:4]).tolist()
        ga, gb = np.minimum(np.array(params.gamma) * f[4:], 1.0).tolist()
        plant = replace(params, outlet_m2=(a1, a2, a3, a4), gamma=(ga, gb))
        noise = rng.normal(0.0, self.noise_m, (n_samples, 4)) if self.noise_m > 0 else None
        return plant, noise


RUN_INDICES = {"J": 2, "J_t": 2, "t_s": 0}
"""The indices a Monte-Carlo row summarises, with the decimals the table prints."""


@dataclass(frozen=True)
class RunIndices:
    """What a Monte-Carlo run keeps of a `RunResult` (the logs stay in the worker)."""

    name: str
    seed: int
    J: float
    J_t: float
    t_s: float
    max_level_violation_m: float
    spills: int
    fallbacks: int
    messages_sent: int = 0
    messages_lost: int = 0
    outage_samples: int = 0


def run_once(
    name: str, seed: int, mc: MonteCarlo, experiment: FourTankExperiment, params: FourTankParams,
    horizon: Optional[int], max_iterations: Optional[int], transport: Optional[RayAgents] = None,
) -> RunIndices:
    """One controller on the plant and noise of `seed` (a task of the sweep's engine), its
    agents placed by `transport` (`run_controller`)."""
    plant_params, noise = mc.draw(seed, params, experiment.n_samples)
    run = run_controller(name, experiment, params, mc.tuning(CONTROLLERS[name].default_tuning(horizon)),
                         None, max_iterations, plant_params, noise, mc.faults(seed), transport)
    r = run.report
    return RunIndices(name, seed, run.J, run.J_t, run.t_s, run.max_level_violation_m(), run.spills(),
                      r.fallbacks, r.messages_sent, r.messages_lost, r.outage_samples)


@dataclass
class MonteCarloResult:
    runs: dict[str, list[RunIndices]]
    """Per controller, its runs in seed order."""
    montecarlo: MonteCarlo
    experiment: FourTankExperiment
    params: FourTankParams

    def row(self, name: str) -> dict[str, object]:
        runs = self.runs[name]
        out: dict[str, object] = {"seeds": [r.seed for r in runs]}
        for index in RUN_INDICES:
            values = [float(getattr(r, index)) for r in runs]
            mean, std = mean_std(values)
            out.update({f"{index}_runs": values, f"{index}_mean": mean, f"{index}_std": std})
        out["max_level_violation_m"] = max(r.max_level_violation_m for r in runs)
        out["spills"] = sum(r.spills for r in runs)
        out["fallbacks"] = sum(r.fallbacks for r in runs)
        for key in ("messages_sent", "messages_lost", "outage_samples"):
            out[key] = sum(getattr(r, key) for r in runs)
        return out

    def to_json_dict(self) -> dict[str, object]:
        return {
            "controllers": {name: self.row(name) for name in self.runs},
            "montecarlo": asdict(self.montecarlo),
            "experiment": asdict(self.experiment),
            "plant": asdict(self.params),
            "published": PUBLISHED_JSON,
        }

    def table(self) -> str:
        """Mean ± standard deviation over the runs, beside the published (real-plant) figures."""
        mc = self.montecarlo
        head = (f"{'controller':<24}{'J':>16}{'J_t':>16}{'t_s [s]':>16}{'max viol. [m]':>15}{'spills':>8}"
                f"   published J / J_t / t_s")
        lines = [head, "-" * len(head)]
        for name in self.runs:
            row = self.row(name)
            cells = "".join(f"{row[f'{i}_mean']:>9.{d}f} ± {row[f'{i}_std']:<4.{d}f}"
                            for i, d in RUN_INDICES.items())
            lines.append(f"{name:<24}{cells}{row['max_level_violation_m']:>15.3f}{row['spills']:>8}   "
                         f"{published_text(name)}")
        lines.append(f"Mean ± std over {len(mc.seeds)} run(s): noise σ = {mc.noise_m} m on the measured "
                     f"levels, a_i and γ scaled by U[1 − {mc.mismatch}, 1 + {mc.mismatch}]. "
                     "Published: real-plant experiments (spec Table 2.2).")
        return "\n".join(lines)


RunDone = Callable[[RunIndices], None]


def run_montecarlo(
    names: Sequence[str],
    montecarlo: MonteCarlo,
    experiment: Optional[FourTankExperiment] = None,
    params: Optional[FourTankParams] = None,
    horizon: Optional[int] = None,
    max_iterations: Optional[int] = None,
    jobs: int = 1,
    on_done: Optional[RunDone] = None,
    engine: Optional[Engine] = None,
    transport: Optional[RayAgents] = None,
) -> MonteCarloResult:
    """Every controller on every seed's plant and noise, run by `engine` (default: the local
    pool of `jobs` processes; `jobs` is for that default only), or, with a `transport`, in this
    process one after another, each run's agents placed by it. The result does not depend on
    the engine, the transport, their workers or the order the runs finish in."""
    experiment = experiment or FourTankExperiment()
    params = params or FourTankParams()
    if transport is not None and (engine is not None or jobs != 1):
        raise ValueError("transport: its runs execute in this process, one at a time; no engine or jobs")
    if engine is None:
        engine = LocalPool(jobs)
    elif jobs != 1:
        raise ValueError("jobs: the default local pool's size; give it to the engine instead")
    pairs = [(n, s) for n in names for s in montecarlo.seeds]
    loss = f", message loss {montecarlo.message_loss:g}" if montecarlo.message_loss else ""
    done = engine.map_runs(
        run_once, [(n, s, montecarlo, experiment, params, horizon, max_iterations, transport)
                   for n, s in pairs],
        labels=[f"{n} seed {s}{loss}" for n, s in pairs], on_done=on_done,
    )
    runs = {n: [r for r in done if r.name == n] for n in names}
    return MonteCarloResult(runs, montecarlo, experiment, params)
