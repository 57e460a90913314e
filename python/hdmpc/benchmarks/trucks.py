"""The four-truck example of spec section 3.5, controlled by output-feedback DPC (chapter 3), and
its extension to a platoon of M trucks (`plants.TrucksParams.platoon`: the spec's four repeated).

From the spec: masses, springs, dampers and input limits (`plants.TrucksParams`); Ts = 0.1 s;
positions measured; observer start x̄_0^[i] = (5 m, 0 m/s); true start x_0 = x̄_0 + σ_0 with
σ_0^[i] drawn in Σ_i; observer and auxiliary-controller poles 0.5 and 0.6; N = 30; initial
position references exponential from the initial conditions with decay rate 0.96.

Chosen here (the spec does not give them): the velocity references are the derivative of the
continuous exponential through the position references, ṽ_k = p̃_k ln(0.96) / Ts; σ_0 is a
random convex combination of the vertices of Σ_i (seeded); Σ_i must fit in the box ±0.05 m,
±0.3 m/s; 𝓔_i is a scaling of the box ±1 m, ±3 m/s; Q_i = I, R_i = 1 (`DpcTuning`); 300
samples (30 s). For M trucks every truck starts the same way (x̄_0^[i] = (5 m, 0 m/s)).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

from .._validate import FloatArray, positive_float, positive_int
from ..controllers.base import ControllerReport
from ..controllers.dpc import DpcController, DpcDesign, DpcTuning, LocalDesign
from ..models import JointConstraint
from ..plants import Trucks, TrucksParams
from ..sets import Polytope

MEMBERSHIP_TOL = 1e-7
"""Largest facet excess that still counts as inside a set: the QPs are solved to 1e-8."""
LISTED_TRUCKS = 4
"""`TrucksChecks.lines` lists every truck's largest |u_i| up to this many trucks, the worst beyond."""


@dataclass(frozen=True)
class TrucksExperiment:
    """The experiment of spec section 3.5; every field is a parameter a user may change."""

    n_samples: int = 300
    xbar0: tuple[float, float] = (5.0, 0.0)
    """Observer initial state of every truck (m, m/s), spec section 3.5."""
    reference_decay: float = 0.96
    """Per-sample decay of the initial position references (spec section 3.5)."""
    sigma_box: tuple[float, float] = (0.05, 0.3)
    """Half-widths (m, m/s) of the box each Σ_i must fit in."""
    deviation_box: tuple[float, float] = (1.0, 3.0)
    """Half-widths (m, m/s) of the box 𝓔_i⁰, the largest 𝓔_i allowed."""
    seed: int = 0
    """Seed of the initial estimation errors σ_0."""
    converged_norm: float = 1e-3
    """The run converged if ‖x‖ (m, m/s stacked) at the last sample is below this."""
    max_spread_m: Optional[float] = None
    """D: |p_i − p_{i+1}| ≤ D m for every pair of consecutive trucks, on the true positions at
    every sample, as regional state constraints of DPC (3.13) (`spread_rows`); None: free."""

    def __post_init__(self) -> None:
        positive_int("n_samples", self.n_samples)
        positive_int("seed", self.seed, minimum=0)
        positive_float("converged_norm", self.converged_norm)
        if self.max_spread_m is not None:
            positive_float("max_spread_m", self.max_spread_m)
        if not 0.0 < self.reference_decay < 1.0:
            raise ValueError(f"reference_decay: expected a value in (0, 1), got {self.reference_decay}")
        for name in ("sigma_box", "deviation_box"):
            box = np.asarray(getattr(self, name), dtype=float)
            if box.shape != (2,) or not (box > 0).all():
                raise ValueError(f"{name}: expected two half-widths > 0 (m, m/s), got {getattr(self, name)}")


def spread_rows(n_trucks: int, max_spread_m: float) -> JointConstraint:
    """|p_i − p_{i+1}| ≤ D for i = 1..M−1 as 2(M − 1) rows on the state (p_1, v_1, ..., p_M, v_M):
    p_i − p_{i+1} ≤ D and p_{i+1} − p_i ≤ D, m."""
    pairs = n_trucks - 1
    if pairs < 1:
        raise ValueError(f"max_spread_m: needs at least two trucks, got {n_trucks}")
    gx = np.zeros((2 * pairs, 2 * n_trucks))
    for i in range(pairs):
        gx[2 * i, [2 * i, 2 * i + 2]] = (1.0, -1.0)
        gx[2 * i + 1, [2 * i, 2 * i + 2]] = (-1.0, 1.0)
    return JointConstraint(gx=gx, limit=np.full(2 * pairs, max_spread_m))


def trucks_design(params: TrucksParams, experiment: TrucksExperiment,
                  tuning: Optional[DpcTuning] = None) -> DpcDesign:
    """DPC design for the trucks: U_i = [−u_max_i, u_max_i], no state constraints (spec 3.5), and
    the spread rows if `experiment.max_spread_m` is set."""
    plant = Trucks(params)
    sigma = Polytope.from_box(-np.array(experiment.sigma_box), np.array(experiment.sigma_box))
    dev = Polytope.from_box(-np.array(experiment.deviation_box), np.array(experiment.deviation_box))
    inputs = [Polytope.from_box([-u], [u]) for u in params.u_max]
    n = params.n_trucks
    joint = () if experiment.max_spread_m is None else (spread_rows(n, experiment.max_spread_m),)
    return DpcDesign.build(plant.partition(), inputs, [sigma] * n, [dev] * n, tuning=tuning, joint=joint)


def max_spread(x: FloatArray) -> float:
    """max over the samples and consecutive trucks of |p_i − p_{i+1}| (m), for states (p_1, v_1,
    ..., p_M, v_M) by row; 0 for one truck."""
    p = x[:, 0::2]
    return float(np.abs(np.diff(p, axis=1)).max()) if p.shape[1] > 1 else 0.0


def exponential_reference(xbar0: FloatArray, decay: float, ts_s: float, horizon: int) -> FloatArray:
    """x̃_k (N × 2M for xbar0 = (p_1, v_1, ..., p_M, v_M)): p̃_k = decay^k p̄_0 and ṽ_k = p̃_k
    ln(decay) / ts_s for every truck; m and m/s."""
    p0 = xbar0[0::2]
    p = decay ** np.arange(horizon)[:, None] * p0
    ref = np.empty((horizon, xbar0.size))
    ref[:, 0::2], ref[:, 1::2] = p, p * np.log(decay) / ts_s
    return ref


def _random_point(poly: Polytope, rng: np.random.Generator) -> FloatArray:
    """A random convex combination of the vertices of `poly`."""
    v = poly.vertices()
    return rng.dirichlet(np.ones(len(v))) @ v


def _excess(poly: Polytope, points: FloatArray) -> float:
    """max over the points and facets of aᵀx − b: ≤ 0 inside (a measure, not a set operation)."""
    return float((points @ poly.A.T - poly.b).max())


@dataclass(frozen=True)
class TrucksChecks:
    """What the run must satisfy (spec sections 3.3–3.5). An excess is the largest aᵀx − b over
    the samples and facets of a set: ≤ 0 inside, ≤ MEMBERSHIP_TOL counts as inside."""

    max_abs_u: list[float]
    u_max: list[float]
    sigma_excess: list[float]
    """x − x̄ against Σ_i (Assumption 1)."""
    z_excess: list[float]
    """x̄ − x̂_{t/t} against Z_i (3.8)."""
    e_excess: list[float]
    """x̂_{t/t} − x̃_t against E_i (3.9)."""
    deviation_excess: list[float]
    """x̄ − x̃ against 𝓔_i (section 3.3)."""
    final_state_norm: float
    converged_norm: float
    max_spread_m: float
    """max |p_i − p_{i+1}| over the samples and consecutive trucks, true positions (m)."""
    spread_limit_m: Optional[float] = None
    """D of `TrucksExperiment.max_spread_m` (None: no spread rows)."""
    membership_tolerance: float = MEMBERSHIP_TOL

    @property
    def inputs_within_limits(self) -> bool:
        return all(a <= b + MEMBERSHIP_TOL for a, b in zip(self.max_abs_u, self.u_max))

    def inside(self, excess: list[float]) -> bool:
        return max(excess) <= self.membership_tolerance

    @property
    def converged(self) -> bool:
        return self.final_state_norm <= self.converged_norm

    @property
    def spread_within_limit(self) -> bool:
        return self.spread_limit_m is None or self.max_spread_m <= self.spread_limit_m + MEMBERSHIP_TOL

    @property
    def passed(self) -> bool:
        return (self.inputs_within_limits and self.inside(self.sigma_excess)
                and self.inside(self.z_excess) and self.converged and self.spread_within_limit)

    def to_json_dict(self) -> dict[str, object]:
        return {
            **asdict(self),
            "inputs_within_limits": self.inputs_within_limits,
            "observer_error_in_sigma": self.inside(self.sigma_excess),
            "xbar_minus_xhat_in_z": self.inside(self.z_excess),
            "xhat_minus_xref_in_e": self.inside(self.e_excess),
            "xbar_minus_xref_in_deviation_set": self.inside(self.deviation_excess),
            "converged": self.converged,
            "spread_within_limit": self.spread_within_limit,
            "passed": self.passed,
        }

    def lines(self) -> list[str]:
        def verdict(ok: bool) -> str:
            return "ok" if ok else "VIOLATED"

        if len(self.u_max) <= LISTED_TRUCKS:
            inputs = (f"  max |u_i|      {', '.join(f'{v:.4f}' for v in self.max_abs_u)} "
                      f"(limits {', '.join(f'{v:g}' for v in self.u_max)})")
        else:
            ratios = np.array(self.max_abs_u) / np.array(self.u_max)
            worst = int(ratios.argmax())
            inputs = (f"  max |u_i|/u_max_i {ratios[worst]:.4f} "
                      f"(truck{worst + 1}, the largest of {len(ratios)})")
        return [
            f"{inputs}: {verdict(self.inputs_within_limits)}",
            f"  x − x̄ ∈ Σ_i    {verdict(self.inside(self.sigma_excess))} "
            f"(largest facet excess {max(self.sigma_excess):.3g})",
            f"  x̄ − x̂ ∈ Z_i    {verdict(self.inside(self.z_excess))} "
            f"(largest facet excess {max(self.z_excess):.3g})",
            f"  final ‖x‖      {self.final_state_norm:.3g} "
            f"({'converged' if self.converged else 'NOT converged'}, threshold {self.converged_norm:g})",
            f"  max spread     {self.max_spread_m:.4f} m "
            + ("(free)" if self.spread_limit_m is None else
               f"(limit {self.spread_limit_m:g} m: {verdict(self.spread_within_limit)})"),
        ]


@dataclass
class TrucksResult:
    """One closed-loop run: true states x (m, m/s), applied inputs u, the observers' x̄, the
    nominal x̂_{t/t}, û_{t/t} and the references x̃_t per sample, and the checks."""

    t: FloatArray
    x: FloatArray
    u: FloatArray
    xbar: FloatArray
    x_hat: FloatArray
    u_hat: FloatArray
    x_ref: FloatArray
    x_final: FloatArray
    """The state after the last sample."""
    design: DpcDesign
    params: TrucksParams
    experiment: TrucksExperiment
    report: ControllerReport
    wall_s: float
    """Wall time of the closed loop (controller, plant and logging), s."""
    design_s: float
    """Wall time of the off-line design (`trucks_design`), s."""
    checks: TrucksChecks = field(init=False)

    def __post_init__(self) -> None:
        self.checks = TrucksChecks(
            max_abs_u=np.abs(self.u).max(axis=0).tolist(),
            u_max=list(self.params.u_max),
            sigma_excess=self._excess("sigma", self.x, self.xbar),
            z_excess=self._excess("z", self.xbar, self.x_hat),
            e_excess=self._excess("e", self.x_hat, self.x_ref),
            deviation_excess=self._excess("deviation", self.xbar, self.x_ref),
            final_state_norm=float(np.linalg.norm(self.x_final)),
            converged_norm=self.experiment.converged_norm,
            max_spread_m=max_spread(self.x),
            spread_limit_m=self.experiment.max_spread_m,
        )

    def _excess(self, attr: str, left: FloatArray, right: FloatArray) -> list[float]:
        """Per truck: the excess of left − right over the set `attr` of its local design."""
        out = []
        for loc, sub in zip(self.design.locals, self.design.partition.subsystems):
            xs = list(sub.states)
            out.append(_excess(getattr(loc, attr), left[:, xs] - right[:, xs]))
        return out

    @property
    def per_sample_s(self) -> float:
        """Closed-loop wall time per sample, s."""
        return self.wall_s / len(self.t)

    @property
    def cost(self) -> float:
        """J = Σ_t Σ_i l_i(x_t^[i], u_t^[i]) = Σ_t (q ‖x_t‖² + r ‖u_t‖²), the stage cost of (3.15)
        on the true states and the applied inputs (q, r: `DpcTuning.state_weight`,
        `input_weight`; x in m and m/s)."""
        t = self.design.tuning
        return float(t.state_weight * (self.x ** 2).sum() + t.input_weight * (self.u ** 2).sum())

    def to_json_dict(self) -> dict[str, object]:
        d, r = self.design, self.report
        return {
            "trucks": self.params.n_trucks,
            "design_s": self.design_s,
            "per_sample_s": self.per_sample_s,
            "J": self.cost,
            "max_spread_m": self.checks.max_spread_m,
            "checks": self.checks.to_json_dict(),
            "events": r.events,
            "communication": {"floats_per_agent_per_sample": r.floats,
                              "messages_per_agent_per_sample": r.transmissions},
            "computation": {"wall_s": self.wall_s, "solver_s": r.solver_time_s,
                            "qps_per_step": r.qps_per_step, "qp_variables": r.qp_variables,
                            "qp_constraints": r.qp_constraints,
                            "solver_iterations_per_qp": r.solver_iterations_per_qp,
                            "fallbacks": r.fallbacks},
            "design": {
                "sigma_scalings": d.sigma_scalings.tolist(),
                "deviation_scalings": d.deviation_scalings.tolist(),
                "terminal_scalings": d.terminal_scalings.tolist(),
                "terminal_gamma": d.terminal_gamma,
                "subsystems": {loc.name: _local_summary(loc) for loc in d.locals},
            },
            "experiment": asdict(self.experiment),
            "plant": asdict(self.params),
            "tuning": asdict(d.tuning),
        }

    def write_csv(self, path: str) -> None:
        """Columns t,p1,v1,...,pM,vM,u1..uM: t in s, true states (m, m/s), the input held over
        [t, t+Ts)."""
        n = self.params.n_trucks
        head = ",".join(["t", *[f"{c}{i + 1}" for i in range(n) for c in ("p", "v")],
                         *[f"u{i + 1}" for i in range(n)]])
        np.savetxt(path, np.column_stack([self.t, self.x, self.u]), delimiter=",", header=head,
                   comments="", fmt="%.10g")

    def summary_text(self) -> str:
        r = self.report
        return "\n".join([
            f"hdmpc trucks: {self.params.n_trucks} trucks, {len(self.t)} samples, "
            f"N = {self.design.tuning.horizon}",
            f"  design         {self.design_s:.2f} s off-line",
            f"  J              {self.cost:.6g} (Σ_t q ‖x_t‖² + r ‖u_t‖², true states)",
            f"  on-line        {1e3 * self.per_sample_s:.2f} ms per sample (wall {self.wall_s:.2f} s, "
            f"solver {r.solver_time_s:.2f} s)",
            *self.checks.lines(),
            f"  events         {r.events}",
            f"  communication  {r.floats:.2f} floats, {r.transmissions:.2f} messages per agent per sample",
        ])


def _local_summary(loc: LocalDesign) -> dict[str, object]:
    sets = {"sigma": loc.sigma, "deviation": loc.deviation, "z": loc.z, "e": loc.e, "terminal": loc.terminal}
    return {
        "K_aux": loc.k_aux.tolist(),
        "L": loc.l_obs.tolist(),
        "P": loc.p.tolist(),
        "facets": {name: len(s.b) for name, s in sets.items()},
        "u_hat_interval": None if loc.u_hat is None else
        [-float(loc.u_hat.support(np.array([-1.0]))), float(loc.u_hat.support(np.array([1.0])))],
        "joint": None if loc.joint is None else
        {name: {"tightening_m": float(t), "tightened_limit_m": float(b)}
         for name, t, b in zip(loc.joint.names, loc.joint.tightening, loc.joint.limit)},
    }


def run_trucks(
    experiment: Optional[TrucksExperiment] = None,
    params: Optional[TrucksParams] = None,
    tuning: Optional[DpcTuning] = None,
) -> TrucksResult:
    """Designs DPC off-line (timed), then runs the closed loop on the trucks for `n_samples`
    samples (timed); the default is the spec's four trucks. ValueError if the design fails or if
    the start is infeasible for some truck's i-DPC problem (`DpcController.infeasible_start`)."""
    experiment = experiment or TrucksExperiment()
    params = params or TrucksParams()
    start = time.perf_counter()
    design = trucks_design(params, experiment, tuning)
    design_s = time.perf_counter() - start
    plant = Trucks(params)
    rng = np.random.default_rng(experiment.seed)
    xbar0 = np.tile(np.array(experiment.xbar0, dtype=float), params.n_trucks)
    x = xbar0 + np.concatenate([_random_point(loc.sigma, rng) for loc in design.locals])
    ref0 = exponential_reference(xbar0, experiment.reference_decay, params.ts_s, design.tuning.horizon)
    controller = DpcController(design)
    n = experiment.n_samples
    logs = {k: np.empty((n, xbar0.size)) for k in ("x", "xbar", "x_hat", "x_ref")}
    logs_u = {k: np.empty((n, params.n_trucks)) for k in ("u", "u_hat")}
    start = time.perf_counter()
    controller.start(xbar0, ref0)
    infeasible = controller.infeasible_start()
    if infeasible:  # Theorem 1 needs a feasible start: say so before running without it
        raise ValueError(
            f"the start (x̄_0 = {experiment.xbar0} per truck, the exponential reference) is outside the "
            f"feasible region of the i-DPC problems of {', '.join(infeasible)} at t = 0 (Definition 1)"
            + ("" if experiment.max_spread_m is None else
               f"; the spread rows |p_i − p_(i+1)| ≤ {experiment.max_spread_m:g} m shrink 𝓔_i and "
               f"X̂_i^F below what that start needs"))
    for k in range(n):
        u = controller.step(plant.measure(x))
        snap = controller.last
        assert snap is not None
        logs["x"][k] = x
        logs["xbar"][k], logs["x_hat"][k], logs["x_ref"][k] = snap.xbar, snap.x_hat, snap.x_ref
        logs_u["u"][k], logs_u["u_hat"][k] = u, snap.u_hat
        x = plant.step(x, u)
    wall = time.perf_counter() - start
    return TrucksResult(
        t=np.arange(n, dtype=np.float64) * params.ts_s, x=logs["x"], u=logs_u["u"], xbar=logs["xbar"],
        x_hat=logs["x_hat"], u_hat=logs_u["u_hat"], x_ref=logs["x_ref"], x_final=x, design=design,
        params=params, experiment=experiment, report=controller.report(), wall_s=wall, design_s=design_s,
    )


__all__ = ["TrucksChecks", "TrucksExperiment", "TrucksResult", "exponential_reference", "run_trucks",
           "trucks_design"]
