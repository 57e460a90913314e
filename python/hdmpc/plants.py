"""The HD-MPC four-tank plant (spec eq. 2.1), the tank ring of M units that generalises it, and
their linearised, partitioned models; the four trucks of spec section 3.5.

Parameters: Alvarado et al., J. Process Control 21(5) (2011) 800–815, as collected (third-party
and partly recalled, see the field docs) in shared/notes/fourtank-benchmark.md §2. Levels in m,
flows in m³/h, time in s.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from . import _core
from ._validate import FloatArray, IntArray, as_matrix, as_vector, positive_float, positive_int
from .models import LinearModel, NonlinearModel, PartitionedModel, Subsystem, connected_groups, discretize_zoh
from .systems import LocalShooting


@dataclass(frozen=True)
class FourTankParams:
    """Physical parameters and operating limits of the four-tank plant."""

    area_m2: float = 0.06
    """Cross-section S of every tank, m²."""
    outlet_m2: tuple[float, float, float, float] = (1.310e-4, 1.507e-4, 9.267e-5, 8.816e-5)
    """Discharge constants a1..a4, m²: 4-digit values recalled for the paper's Table 1 and not
    verified against it (notes §2); public copies print 1.31e-4, 1.51e-4, 9.27e-5, 8.82e-5."""
    gamma: tuple[float, float] = (0.3, 0.4)
    """Three-way valve ratios γa, γb: fraction of pump a (b) flow sent to tank 1 (2)."""
    gravity_m_s2: float = 9.81
    h_min_m: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 0.2)
    h_max_m: tuple[float, float, float, float] = (1.36, 1.36, 1.30, 1.30)
    q_min_m3h: tuple[float, float] = (0.0, 0.0)
    q_max_m3h: tuple[float, float] = (3.26, 4.0)
    h0_m: tuple[float, float, float, float] = (0.65, 0.66, 0.65, 0.66)
    """Operating point h⁰ of the benchmark (notes §2): the linearisation point."""
    q0_m3h: tuple[float, float] = (1.63, 2.00)
    """Operating flows q⁰ (notes §2)."""
    height_m: tuple[float, float, float, float] = (1.40, 1.40, 1.40, 1.40)
    """Physical height of each tank, m: a level that would rise above it spills over the rim (the
    water is lost, the level stays at the height). Our choice: neither the spec nor the notes
    give the rig's tank height, only the operating limits h_max_m (1.36 / 1.30 m), so 1.40 m puts
    the rim 4 cm above the highest limit."""


@dataclass
class FourTank:
    """Nonlinear four-tank plant integrated by RK4 with substeps of at most `max_substep_s`
    seconds (Rust core); with 1 s a 5 s sample is within 1e-7 m of a tight adaptive reference.
    It is the tank ring of two units (`TankRing`, `ring`) with the four-tank's interface."""

    params: FourTankParams = field(default_factory=FourTankParams)
    max_substep_s: float = 1.0

    def __post_init__(self) -> None:
        p = self.params
        for name, n in (("outlet_m2", 4), ("h_min_m", 4), ("h_max_m", 4), ("height_m", 4), ("h0_m", 4),
                        ("gamma", 2), ("q_min_m3h", 2), ("q_max_m3h", 2), ("q0_m3h", 2)):
            as_vector(name, getattr(p, name), n)
        self.ring = TankRing(2, TankRingParams.from_fourtank(2, p), self.max_substep_s)
        """The same plant as the tank ring of two units (tanks 3 and 4 are U_1 and U_2)."""

    @property
    def core(self) -> _core.TankRing:
        return self.ring.core

    def step(self, h_m: object, q_m3h: object, dt_s: float) -> FloatArray:
        """Levels (m) after dt_s seconds with flows q_m3h held (clamped to the pump limits); each
        level stays within [0, height_m]."""
        return self.ring.step(h_m, q_m3h, dt_s)

    def step_spilling(self, h_m: object, q_m3h: object, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """`step`, and the volume (m³) each tank spilled over its rim meanwhile."""
        return self.ring.step_spilling(h_m, q_m3h, dt_s)

    def steady_state(self, h1s_m: float, h2s_m: float) -> tuple[FloatArray, FloatArray]:
        """Steady levels (m) and flows (m³/h) of the nonlinear model for set-points h1s, h2s."""
        return self.ring.steady_state([float(h1s_m), float(h2s_m)])

    def equilibrium(self, q_m3h: object) -> FloatArray:
        """Steady levels (m) for constant flows q_m3h (m³/h): each tank's outflow equals its
        inflow, a_i √(2 g h_i) = inflow_i."""
        return self.ring.equilibrium(as_vector("q_m3h", q_m3h, 2))

    def nonlinear_model(self, ts_s: float) -> TankRingModel:
        """Eq. (2.1) as a native `NonlinearModel` sampled every ts_s s (`TankRing.nonlinear_model`)."""
        return self.ring.nonlinear_model(ts_s)

    def linear_model(self, ts_s: float, h0_m: object = None) -> LinearModel:
        """ZOH model of the Jacobians at h0_m (default: the benchmark operating point h⁰), in
        deviation variables x = h − h0 (m), u = q − q0 (m³/h); all four levels are measured
        (C = I). The printed h⁰ is not an exact equilibrium for q⁰ (notes §3): the small drift
        f(h⁰, q⁰) ≠ 0 is left out, and the offset-free estimators absorb it like any other
        plant–model mismatch. Pass h0_m = `equilibrium(q0)` for a drift-free model."""
        h0 = as_vector("h0_m", self.params.h0_m if h0_m is None else h0_m, 4)
        return self.ring.linear_model(ts_s, h0)

    def state_bounds(self) -> tuple[FloatArray, FloatArray]:
        return np.array(self.params.h_min_m), np.array(self.params.h_max_m)

    def input_bounds(self) -> tuple[FloatArray, FloatArray]:
        return np.array(self.params.q_min_m3h), np.array(self.params.q_max_m3h)


@dataclass(frozen=True)
class TankRingParams:
    """Parameters of the tank ring of M units, per unit or per tank (tanks in the state order
    L_1..L_M, U_1..U_M). `from_fourtank` repeats the four-tank's: odd units take (a1, a3, γa),
    even units (a2, a4, γb), with the four-tank's limits and operating point."""

    area_m2: float
    outlet_lower_m2: tuple[float, ...]
    """Discharge constant of each lower tank L_i, m²."""
    outlet_upper_m2: tuple[float, ...]
    """Discharge constant of each upper tank U_i, m²."""
    gamma: tuple[float, ...]
    """Valve ratio γ_i: the fraction of pump i's flow sent to L_i (the rest goes to U_{i+1})."""
    gravity_m_s2: float
    h_min_m: tuple[float, ...]
    h_max_m: tuple[float, ...]
    q_min_m3h: tuple[float, ...]
    q_max_m3h: tuple[float, ...]
    h0_m: tuple[float, ...]
    """Operating point: the linearisation levels, m."""
    q0_m3h: tuple[float, ...]
    """Operating flows, m³/h."""
    height_m: tuple[float, ...]
    """Physical height of each tank, m (water above it spills over the rim)."""

    @property
    def units(self) -> int:
        return len(self.gamma)

    @classmethod
    def from_fourtank(cls, units: int, four: Optional[FourTankParams] = None) -> TankRingParams:
        """M units repeating the four-tank's (default parameters unless `four` is given)."""
        m = positive_int("units", units)
        p = four or FourTankParams()

        def alternate(odd: float, even: float) -> tuple[float, ...]:
            return tuple(odd if i % 2 == 0 else even for i in range(m))

        def tanks(values: tuple[float, ...]) -> tuple[float, ...]:
            return alternate(values[0], values[1]) + alternate(values[2], values[3])

        def pumps(values: tuple[float, ...]) -> tuple[float, ...]:
            return alternate(values[0], values[1])

        return cls(p.area_m2, pumps(p.outlet_m2[:2]), pumps(p.outlet_m2[2:]), pumps(p.gamma), p.gravity_m_s2,
                   tanks(p.h_min_m), tanks(p.h_max_m), pumps(p.q_min_m3h), pumps(p.q_max_m3h), tanks(p.h0_m),
                   pumps(p.q0_m3h), tanks(p.height_m))


@dataclass
class TankRing:
    """The tank ring of M units: unit i has a lower tank L_i, an upper tank U_i and pump i; the
    pump sends γ_i q_i to L_i and (1 − γ_i) q_i to U_{i+1 mod M}; U_i drains into L_i and L_i
    drains out. With M = 2 it is eq. (2.1): U_1 is tank 3, U_2 tank 4 (`FourTank` is this ring).
    State order (L_1..L_M, U_1..U_M) in m, inputs (q_1..q_M) in m³/h; integrated by RK4 in the
    Rust core, substeps of at most `max_substep_s` s."""

    units: int = 2
    params: Optional[TankRingParams] = None
    """Default: `TankRingParams.from_fourtank(units)`."""
    max_substep_s: float = 1.0

    def __post_init__(self) -> None:
        m = positive_int("units", self.units)
        if self.params is None:
            self.params = TankRingParams.from_fourtank(m)
        p = self.params
        if p.units != m:
            raise ValueError(f"params: expected parameters of {m} units, got {p.units}")
        for name, n in (("h0_m", 2 * m), ("q0_m3h", m)):
            as_vector(f"params.{name}", getattr(p, name), n)
        self._core = _core.TankRing(
            float(p.area_m2), *(as_vector(f"params.{name}", getattr(p, name)) for name in (
                "outlet_lower_m2", "outlet_upper_m2", "gamma")),
            float(p.gravity_m_s2), *(as_vector(f"params.{name}", getattr(p, name)) for name in (
                "h_min_m", "h_max_m", "q_min_m3h", "q_max_m3h", "height_m")),
            positive_float("max_substep_s", self.max_substep_s),
        )

    def __reduce__(self) -> tuple[type, tuple[int, Optional[TankRingParams], float]]:
        # The Rust ring does not pickle; it is rebuilt from the parameters.
        return TankRing, (self.units, self.params, self.max_substep_s)

    @property
    def nx(self) -> int:
        return 2 * self.units

    @functools.cached_property
    def output_map(self) -> FloatArray:
        """C = I (every level measured): one read-only array, shared by the ring's linear and
        nonlinear models (at M = 1000 each copy would be 32 MB)."""
        c = np.eye(self.nx)
        c.flags.writeable = False
        return c

    @property
    def core(self) -> _core.TankRing:
        return self._core

    def step(self, h_m: object, q_m3h: object, dt_s: float) -> FloatArray:
        """Levels (m) after dt_s seconds with flows q_m3h held (clamped to the pump limits)."""
        return self.step_spilling(h_m, q_m3h, dt_s)[0]

    def step_spilling(self, h_m: object, q_m3h: object, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """`step`, and the volume (m³) each tank spilled over its rim meanwhile."""
        return self._core.step_spilling(as_vector("h_m", h_m, self.nx), as_vector("q_m3h", q_m3h, self.units),
                                        float(dt_s))

    def steady_state(self, lower_m: object) -> tuple[FloatArray, FloatArray]:
        """Steady levels (m) and flows (m³/h) holding the lower tanks at `lower_m` (M levels, m)."""
        return self._core.steady_state(as_vector("lower_m", lower_m, self.units))

    def equilibrium(self, q_m3h: object) -> FloatArray:
        """Steady levels (m) for constant flows q_m3h (m³/h): each tank's outflow equals its
        inflow, a √(2 g h) = inflow."""
        assert self.params is not None
        p = self.params
        q = as_vector("q_m3h", q_m3h, self.units) / 3600.0
        if (q < 0).any():
            raise ValueError(f"q_m3h: expected flows ≥ 0 m³/h, got {q * 3600.0}")
        gamma = np.array(p.gamma)
        upper = np.roll((1.0 - gamma) * q, 1)
        lower = gamma * q + upper
        outlets = np.concatenate([p.outlet_lower_m2, p.outlet_upper_m2])
        return np.concatenate([lower, upper]) ** 2 / (2.0 * p.gravity_m_s2 * outlets**2)

    def nonlinear_model(self, ts_s: float) -> TankRingModel:
        """The ring's ODE as a native `NonlinearModel` sampled every ts_s s: f, its Jacobians,
        one sample and a horizon's shooting intervals each one Rust call (`TankRingModel`)."""
        return TankRingModel(self, positive_float("ts_s", ts_s))

    def linear_model(self, ts_s: float, h0_m: object = None) -> LinearModel:
        """ZOH model of the Jacobians at h0_m (default: the operating point `params.h0_m`) in
        deviation variables (m, m³/h), all levels measured (C = I). Each unit's tanks depend on
        no other unit's levels, so A is block-diagonal by unit and the ZOH is taken unit by unit
        (exact, and linear in M): A_d = e^{A_i ts}, B_d's rows of unit i = ∫₀^ts e^{A_i s} ds B_i."""
        assert self.params is not None
        m = self.units
        h0 = as_vector("h0_m", self.params.h0_m if h0_m is None else h0_m, self.nx)
        a, b = self._core.linearize(h0)
        ts = positive_float("ts_s", ts_s)
        a_d, b_d = np.zeros_like(a), np.zeros_like(b)
        for i in range(m):
            rows = [i, m + i]
            block = a[np.ix_(rows, rows)]
            phi, psi = discretize_zoh(block, np.eye(2), ts)
            a_d[np.ix_(rows, rows)] = phi
            b_d[rows] = psi @ b[rows]
        return LinearModel(a_d, b_d, self.output_map, ts)

    def state_bounds(self) -> tuple[FloatArray, FloatArray]:
        assert self.params is not None
        return np.array(self.params.h_min_m), np.array(self.params.h_max_m)

    def input_bounds(self) -> tuple[FloatArray, FloatArray]:
        assert self.params is not None
        return np.array(self.params.q_min_m3h), np.array(self.params.q_max_m3h)

    def partition(self, model: LinearModel) -> PartitionedModel:
        """Agent i is unit i: its levels L_i, U_i (both measured) and pump i; the four-tank's
        partition generalised (`FOURTANK_AGENTS` for M = 2)."""
        m = self.units
        return PartitionedModel(model, tuple(
            Subsystem(f"agent{i + 1}", states=(i, m + i), inputs=(i,), outputs=(i, m + i)) for i in range(m)))


class TankRingModel(NonlinearModel):
    """The tank ring's ODE (levels m, flows m³/h, time s) as a `NonlinearModel` computed in
    Rust. `step` and `shoot` integrate by RK4 with the plant's substeps (⌈ts / max_substep_s⌉)
    but without the pump limits and the rims (the plant's clamps, which have no derivative): the
    prediction model of an optimiser that keeps its inputs inside the limits itself."""

    def __init__(self, ring: TankRing, ts_s: float) -> None:
        core = ring.core
        m = core.units
        super().__init__(core.derivative, 2 * m, m, ts_s, c=ring.output_map,
                         jacobian=lambda h, q: core.linearize(h),
                         substeps=max(1, math.ceil(ts_s / core.max_substep_s)))
        object.__setattr__(self, "_ring", ring)
        object.__setattr__(self, "_core", core)

    def __reduce__(self) -> tuple[type, tuple[TankRing, float]]:
        # The Rust ring does not pickle; its parameters do (designs travel to Ray actors).
        return TankRingModel, (self._ring, self.ts_s)

    def step(self, x: object, u: object) -> FloatArray:
        return self.shoot(as_vector("x", x, self.nx)[None, :], as_vector("u", u, self.nu)[None, :])[0][0]

    def step_sensitivities(self, x: object, u: object) -> tuple[FloatArray, FloatArray, FloatArray]:
        nxt, a, b = self.shoot(as_vector("x", x, self.nx)[None, :], as_vector("u", u, self.nu)[None, :])
        return nxt[0], a[0], b[0]

    def shoot(self, x: object, u: object) -> tuple[FloatArray, FloatArray, FloatArray]:
        xs = as_matrix("x", x, cols=self.nx)
        return self._core.shoot(xs, as_matrix("u", u, rows=xs.shape[0], cols=self.nu), self.ts_s)

    def sensitivity_pattern(self) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Unit i's levels move with its own levels and with its pump's and its feeder's flows
        only (`TankRing.shoot_units`)."""
        m = self._core.units
        pa, pb = np.zeros((2 * m, 2 * m), bool), np.zeros((2 * m, m), bool)
        for i in range(m):
            unit = [i, m + i]
            pa[np.ix_(unit, unit)] = True
            pb[unit, i] = pb[unit, (i - 1) % m] = True
        return pa, pb

    def local_shooting(self, rows: IntArray, x_cols: IntArray, u_cols: IntArray, x_base: FloatArray,
                       u_base: FloatArray) -> LocalShooting:
        """`NonlinearModel.local_shooting` for rows that are whole units (L_i and U_i together):
        a unit's levels depend on its own levels and on its pump's and its feeder's flows only,
        so only those units are integrated (`TankRing.shoot_units`), O(|rows|) per node, with
        the gathers and scatters indexed once here. Other rows take the general route."""
        m = self._core.units
        units = sorted({int(r) % m for r in rows})
        pos_x = {int(c): j for j, c in enumerate(x_cols)}
        pos_u = {int(c): j for j, c in enumerate(u_cols)}
        whole = sorted(int(r) for r in rows) == sorted(units + [m + i for i in units])
        if not (whole and all(i in pos_x and m + i in pos_x for i in units)):
            return super().local_shooting(rows, x_cols, u_cols, x_base, u_base)
        flows = [(i, (i - 1) % m) for i in units]
        levels = np.array([[pos_x[i], pos_x[m + i]] for i in units])
        q_cols = np.array([[pos_u.get(j, -1) for j in pair] for pair in flows])
        q_base = np.array([[u_base[j] for j in pair] for pair in flows], dtype=float)
        given = (q_cols >= 0).ravel()
        q_from = q_cols.ravel()[given]
        unit = np.array([units.index(int(r) % m) for r in rows])
        level = np.array([int(int(r) >= m) for r in rows])
        # Flat gathers and scatters, indexed once: the units' (k, U, 2[, 2]) results to the rows'
        # (k, R) values and (k, R, width) sensitivities.
        n_rows, n_x, n_u = len(rows), len(x_cols), len(u_cols)
        out = np.arange(n_rows)
        at = 2 * unit + level  # the row's (unit, level) among the units' outputs
        sens_x = levels[unit]  # the columns of the row's unit's (L, U)
        a_from = np.concatenate([2 * at, 2 * at + 1])
        a_to = np.concatenate([out * n_x + sens_x[:, 0], out * n_x + sens_x[:, 1]])
        sens_u = q_cols[unit]  # the columns of its (own, feeder) flows, −1 where held
        b_moves = []
        for col in (0, 1):
            hit = sens_u[:, col] >= 0
            b_moves.append((2 * at[hit] + col, out[hit] * n_u + sens_u[hit, col]))
        core, units_, ts, q_flat = self._core, units, self.ts_s, q_base.ravel()

        def shoot(x_local: FloatArray, u_local: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            k = x_local.shape[0]
            q = np.tile(q_flat, (k, 1))
            q[:, given] = u_local[:, q_from]
            nxt, a, b = core.shoot_units(units_, x_local[:, levels], q.reshape(k, -1, 2), ts)
            out_a = np.zeros((k, n_rows * n_x))
            out_a[:, a_to] = a.reshape(k, -1)[:, a_from]
            out_b = np.zeros((k, n_rows * n_u))
            b_flat = b.reshape(k, -1)
            for b_from, b_to in b_moves:  # separate statements: a ring of one unit feeds itself
                out_b[:, b_to] += b_flat[:, b_from]
            return nxt.reshape(k, -1)[:, at], out_a.reshape(k, n_rows, n_x), out_b.reshape(k, n_rows, n_u)

        return shoot


FOURTANK_AGENTS = (
    Subsystem("agent1", states=(0, 2), inputs=(0,), outputs=(0, 2)),
    Subsystem("agent2", states=(1, 3), inputs=(1,), outputs=(1, 3)),
)
"""Agent 1: h1, h3 and qa; agent 2: h2, h4 and qb (notes §6). Each measures its own two levels."""


def fourtank_partition(model: LinearModel) -> PartitionedModel:
    """The two-agent partition of the benchmark; the states are decoupled, the inputs are not."""
    return PartitionedModel(model, FOURTANK_AGENTS)


SPEC_TRUCKS = 4
"""Trucks in the spec's example (section 3.5): the period of `TrucksParams.platoon`."""


SPEC_LINKS = ((0.5, 0.2), None, (1.0, 0.3), (1.0, 0.3))
"""(k, h) of the link between truck i and truck i + 1 by i mod 4 (0-based), for
`TrucksParams.platoon`: the spec's k12, h12 and k34, h34 (section 3.5), no link 2–3 as in the
spec, and the link from a block's last truck to the next block's first one, which the spec does
not have (our choice: k34, h34 repeated, see `TrucksParams.platoon`)."""


@dataclass(frozen=True)
class TrucksParams:
    """A platoon of trucks; the default is the four of spec section 3.5 (Figure 3.1). Positions in
    m from each truck's equilibrium, velocities in m/s, time in s; u is the engine command (force
    100·u N). `platoon(m)` extends the spec's four to m trucks."""

    masses_kg: tuple[float, ...] = (3.0, 2.0, 3.0, 6.0)
    force_per_input_n: float = 100.0
    """Engine force per unit of command, N (spec: force 100 u)."""
    links: tuple[tuple[int, int, float, float], ...] = ((0, 1, 0.5, 0.2), (2, 3, 1.0, 0.3))
    """(truck i, truck j, spring k_ij in N/m, damper h_ij in N·s/m), 0-based: k12 = 0.5, h12 = 0.2,
    k34 = 1, h34 = 0.3 (spec section 3.5). Trucks 2 and 3 are not linked."""
    u_max: tuple[float, ...] = (0.5, 0.5, 0.5, 1.0)
    """|u_i| ≤ u_max_i (spec section 3.5)."""
    ts_s: float = 0.1
    """Sampling interval τ, s (spec section 3.5)."""

    @classmethod
    def platoon(cls, n_trucks: int) -> TrucksParams:
        """The spec's four trucks repeated to `n_trucks` (≥ 1): truck i (0-based) has the mass
        and the input limit of spec truck i mod 4 + 1, and truck i is linked to truck i + 1 with
        the (k, h) of `SPEC_LINKS[i mod 4]`. So every block of four is the spec's platoon (1–2
        and 3–4 linked, 2–3 not), and a block's fourth truck pulls the next block's first one.

        Why this chain: `platoon(4)` is exactly the spec's example, and repeating it keeps the
        spec's missing 2–3 link in every block, so the links form chains of at most four trucks
        (1–2, then 3–4–5–6, 7–8–9–10, ...). The exact ZOH model then couples a truck only to the
        trucks of its own chain (≤ 3 neighbours), so every subsystem's design stays local; a
        chain through all trucks would couple every pair after the ZOH (blocks decaying like
        (k τ² / m)^d / (2d)! at distance d), i.e. every truck a neighbour of every other."""
        n = positive_int("n_trucks", n_trucks)
        base = cls()
        links = tuple((i, i + 1, *kh) for i in range(n - 1)
                      if (kh := SPEC_LINKS[i % SPEC_TRUCKS]) is not None)
        return cls(masses_kg=tuple(base.masses_kg[i % SPEC_TRUCKS] for i in range(n)),
                   force_per_input_n=base.force_per_input_n, links=links,
                   u_max=tuple(base.u_max[i % SPEC_TRUCKS] for i in range(n)), ts_s=base.ts_s)

    @property
    def n_trucks(self) -> int:
        return len(self.masses_kg)

    @property
    def names(self) -> tuple[str, ...]:
        """truck1, truck2, ...: the subsystems of `Trucks.partition`."""
        return tuple(f"truck{i + 1}" for i in range(self.n_trucks))


@dataclass
class Trucks:
    """Spring-damper-coupled trucks, m_i v̇_i = 100 u_i − Σ_j [k_ij (p_i − p_j) + h_ij (v_i − v_j)],
    simulated exactly for inputs held over each sample (ZOH of the continuous model at
    `params.ts_s`). State (p1, v1, ..., pM, vM), outputs the positions p_i (spec: y_i = x_i,1)."""

    params: TrucksParams = field(default_factory=TrucksParams)

    def __post_init__(self) -> None:
        p = self.params
        n = p.n_trucks
        if n < 1:
            raise ValueError("masses_kg: expected at least one truck")
        if len(p.u_max) != n:
            raise ValueError(f"u_max: expected {n} limits (one per truck), got {len(p.u_max)}")
        for i, j, _, _ in p.links:
            if not (0 <= i < n and 0 <= j < n and i != j):
                raise ValueError(f"links: expected two distinct trucks in 0..{n - 1}, got ({i}, {j})")
        cont = self.continuous_model()
        a, b = np.zeros_like(cont.a), np.zeros_like(cont.b)
        # the ZOH of each group of linked trucks alone: exact, as no link leaves a group
        for trucks in connected_groups(n, [(i, j) for i, j, _, _ in p.links]):
            xs = [2 * i + k for i in trucks for k in (0, 1)]
            a[np.ix_(xs, xs)], b[np.ix_(xs, trucks)] = discretize_zoh(
                cont.a[np.ix_(xs, xs)], cont.b[np.ix_(xs, trucks)], p.ts_s)
        self._discrete = LinearModel(a, b, cont.c, p.ts_s)

    def continuous_model(self) -> LinearModel:
        """ẋ = A x + B u, y = C x; the interconnection enters A only."""
        p = self.params
        m = np.array(p.masses_kg, dtype=float)
        if (m <= 0).any():
            raise ValueError(f"masses_kg: expected masses > 0 kg, got {p.masses_kg}")
        n = p.n_trucks
        a, b = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
        for i in range(n):
            a[2 * i, 2 * i + 1] = 1.0
            b[2 * i + 1, i] = p.force_per_input_n / m[i]
        for i, j, k_n_m, h_ns_m in p.links:
            for me, other in ((i, j), (j, i)):
                row = 2 * me + 1
                a[row, [2 * me, 2 * other]] += np.array([-k_n_m, k_n_m]) / m[me]
                a[row, [2 * me + 1, 2 * other + 1]] += np.array([-h_ns_m, h_ns_m]) / m[me]
        return LinearModel(a, b, np.kron(np.eye(n), [[1.0, 0.0]]))

    @property
    def model(self) -> LinearModel:
        """The ZOH model at `params.ts_s`. Its B is not block diagonal: within a sample one
        truck's engine moves the trucks linked to it a little (|B_ij| ≤ 0.018 for the spec's
        parameters); `controllers.dpc` treats that as a bounded disturbance."""
        return self._discrete

    def partition(self) -> PartitionedModel:
        """One subsystem per truck: its (p_i, v_i), its u_i, and its measured position."""
        subs = tuple(
            Subsystem(name, states=(2 * i, 2 * i + 1), inputs=(i,), outputs=(i,))
            for i, name in enumerate(self.params.names)
        )
        return PartitionedModel(self._discrete, subs)

    def step(self, x: object, u: object) -> FloatArray:
        """State one sample later, with u held and clamped to |u_i| ≤ u_max_i."""
        n = self.params.n_trucks
        lim = np.array(self.params.u_max)
        u_ = np.clip(as_vector("u", u, n), -lim, lim)
        return self._discrete.a @ as_vector("x", x, 2 * n) + self._discrete.b @ u_

    def measure(self, x: object) -> FloatArray:
        """Positions p_1..p_M, m."""
        return self._discrete.c @ as_vector("x", x, 2 * self.params.n_trucks)
