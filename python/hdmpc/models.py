"""Models: linear and nonlinear dynamics (`LinearModel`, `NonlinearModel`; `hdmpc.systems`),
partitions into subsystems (`PartitionedModel`; `hdmpc.partition`), joint constraints between
agents, and the steady-state targets the controllers track.

Matrices are numpy arrays; the numerics run in the Rust core.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from . import _core
from ._validate import FloatArray, as_matrix, as_vector
from .partition import (
    COUPLING_SAMPLES,
    CouplingGraph,
    Link,
    PartitionedModel,
    StructuredTerminal,
    Subsystem,
    connected_groups,
    coupled_blocks,
    structured_terminal,
)
from .systems import (
    EQUILIBRIUM_TOL,
    LinearModel,
    NonlinearModel,
    dare,
    discretize_zoh,
    dlqr,
    dlyap,
    expm,
    spectral_radius,
    steady_state_target,
)

__all__ = [
    "COUPLING_SAMPLES",
    "EQUILIBRIUM_TOL",
    "TARGET_NEWTON_STEPS",
    "TARGET_TOL",
    "AdmissibleTarget",
    "CouplingGraph",
    "JointConstraint",
    "LinearModel",
    "Link",
    "NonlinearModel",
    "NonlinearTarget",
    "PartitionedModel",
    "StructuredTerminal",
    "Subsystem",
    "connected_groups",
    "coupled_blocks",
    "dare",
    "discretize_zoh",
    "dlqr",
    "dlyap",
    "expm",
    "spectral_radius",
    "steady_state_target",
    "structured_terminal",
]



@dataclass(frozen=True)
class JointConstraint:
    """Rows gx x_k + gu u_k ≤ limit over the whole plant's state and input vectors, in absolute
    units (the plant's: m, m³/h), held at every predicted stage (inputs k = 0..N−1, states
    k = 1..N; at k = N the input is the plan's last one, held), hence by every applied input.

    `gx` (m, n_x) or None, `gu` (m, n_u) or None, `limit` (m,). Rows with states are soft like
    the state bounds (the same exact penalty: no violation whenever a plan without one exists);
    rows on the inputs alone are hard. A row that touches one agent's states and inputs only is
    a local constraint of that agent (`PlantDesign.joint_rows`). Checked against the plant by
    `PlantDesign` (errors name the constraint by its index in `joint`)."""

    gx: Optional[FloatArray] = None
    gu: Optional[FloatArray] = None
    limit: Optional[FloatArray] = None

    def rows(self, nx: int, nu: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(gx, gu, limit) as full (m, n_x), (m, n_u), (m,) arrays; ValueError on wrong shapes,
        non-finite entries or an all-zero row."""
        if self.limit is None:
            raise ValueError("limit: expected a vector of m row limits, got None")
        limit = np.array(self.limit, dtype=float, ndmin=1)
        if limit.ndim != 1 or limit.size == 0:
            raise ValueError(f"limit: expected shape (m,) with m ≥ 1, got {limit.shape}")
        if self.gx is None and self.gu is None:
            raise ValueError("gx, gu: expected at least one of them")
        m = limit.size
        out = []
        for name, g, n in (("gx", self.gx, nx), ("gu", self.gu, nu)):
            arr = np.zeros((m, n)) if g is None else np.array(g, dtype=float, ndmin=2)
            if arr.shape != (m, n):
                raise ValueError(f"{name}: expected shape ({m}, {n}), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{name}: expected finite entries")
            out.append(arr)
        if not np.isfinite(limit).all():
            raise ValueError("limit: expected finite entries")
        zero = np.flatnonzero(~(out[0].any(axis=1) | out[1].any(axis=1)))
        if zero.size:
            raise ValueError(f"row {int(zero[0])} is all zeros (expected a nonzero entry in gx or gu)")
        return out[0], out[1], limit


class AdmissibleTarget:
    """The standard target calculation under limits: the steady state closest to the set-point,

        min_{x_s, u_s} ‖H x_s − r‖² + ε (‖x_s‖² + ‖u_s‖²)
        s.t. x_s = A x_s + B u_s + c,  x_min ≤ x_s ≤ x_max,  u_min ≤ u_s ≤ u_max,

    for set-points no admissible steady state reaches (Muske & Badgwell, J. Process Control 12,
    2002, eq. 13 without output weights); ε = 1e-8 makes the optimum unique where H does not pin
    every state. The Rust core's dense active-set QP, built once (the centralized regulator uses
    the same one). Units: the model's (deviation variables)."""

    def __init__(self, a: object, b: object, h: object, x_bounds: tuple[object, object],
                 u_bounds: tuple[object, object]) -> None:
        a_ = as_matrix("a", a)
        nx = a_.shape[0]
        b_ = as_matrix("b", b, rows=nx)
        h_ = as_matrix("h", h, cols=nx)
        nu = b_.shape[1]
        lo = (as_vector("x_bounds[0]", x_bounds[0], nx, allow_inf=True),
              as_vector("u_bounds[0]", u_bounds[0], nu, allow_inf=True))
        hi = (as_vector("x_bounds[1]", x_bounds[1], nx, allow_inf=True),
              as_vector("u_bounds[1]", u_bounds[1], nu, allow_inf=True))
        self._core = _core.AdmissibleTarget(a_, b_, h_, lo[0], hi[0], lo[1], hi[1])
        self.lower, self.upper = np.concatenate(lo), np.concatenate(hi)
        self.nx, self.nt = nx, h_.shape[0]

    def target(self, r: object, c: Optional[object] = None) -> tuple[FloatArray, FloatArray, bool]:
        """The target calculation: (x_s, u_s) for the set-point deviation r and the additive term
        c, the least-squares steady state (its map computed once), or the closest admissible one
        where that leaves the limits; and whether it left them."""
        c_ = np.zeros(self.nx) if c is None else as_vector("c", c, self.nx)
        return self._core.target(as_vector("r", r, self.nt), c_)

    def solve(self, r: object, c: Optional[object] = None) -> Optional[tuple[FloatArray, FloatArray]]:
        """(x_s, u_s) for the set-point deviation r and the additive term c, or None when no
        steady state lies within the limits."""
        c_ = np.zeros(self.nx) if c is None else as_vector("c", c, self.nx)
        return self._core.solve(as_vector("r", r, self.nt), c_)

    def admissible(self, x_s: FloatArray, u_s: FloatArray, tol: float = 1e-9) -> bool:
        """Whether a steady state lies inside the limits (to `tol`)."""
        z = np.concatenate([x_s, u_s])
        return bool(np.all(z >= self.lower - tol) and np.all(z <= self.upper + tol))


TARGET_NEWTON_STEPS = 5
"""Most Newton steps of `NonlinearTarget` per call (it starts from the last target, so one
step is usually enough once the set-point is held)."""
TARGET_TOL = 1e-10
"""A Newton step of `NonlinearTarget` smaller than this (state units) ends the steps."""


class NonlinearTarget:
    """The steady-state target of a nonlinear model under limits, in deviations ξ = x − x_op,
    ν = u − u_op: ξ_s = F(ξ_s, ν_s) + c, H ξ_s = r, with F one sample of `model`, by Newton
    steps from the last target, each the admissible target (`AdmissibleTarget`) of the model
    linearised at the last iterate (at most `TARGET_NEWTON_STEPS`, until a step is below
    `TARGET_TOL`). Bounds are deviations (x_bounds, u_bounds); c is an additive term per
    sample (the disturbance's B_d d̂)."""

    def __init__(self, model: NonlinearModel, x_op: FloatArray, u_op: FloatArray, tracked: FloatArray,
                 x_bounds: tuple[FloatArray, FloatArray], u_bounds: tuple[FloatArray, FloatArray],
                 linear_target: Callable[..., Any] = AdmissibleTarget) -> None:
        """`linear_target`: each Newton step's admissible target, built from (A, B, H, x_bounds,
        u_bounds) of the linearisation (default `AdmissibleTarget`, dense; large plants take
        a sparse one, `controllers.distributed.SteadyTargetQp`)."""
        self.model, self.x_op, self.u_op, self.tracked = model, x_op, u_op, tracked
        self.x_bounds, self.u_bounds = x_bounds, u_bounds
        self.linear_target = linear_target
        self.reset()

    def reset(self) -> None:
        self.last = (np.zeros(self.model.nx), np.zeros(self.model.nu))

    def sensitivities(self, xi: FloatArray, nu: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F and its sensitivities from nodes ξ (K × n_x) with inputs ν (K × n_u), in deviations."""
        nxt, a, b = self.model.shoot(self.x_op + xi, self.u_op + nu)
        return nxt - self.x_op, a, b

    def target(self, r: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        """(ξ_s, ν_s) for the tracked deviation r and the additive term c, and whether the last
        Newton step's target left the limits (the closest admissible one was taken)."""
        xi_s, nu_s = self.last
        (x_lo, x_hi), (u_lo, u_hi) = self.x_bounds, self.u_bounds
        h = self.tracked
        outside = False
        for _ in range(TARGET_NEWTON_STEPS):
            nxt, a, b = (v[0] for v in self.sensitivities(xi_s[None, :], nu_s[None, :]))
            local = self.linear_target(a, b, h, (x_lo - xi_s, x_hi - xi_s), (u_lo - nu_s, u_hi - nu_s))
            dx, du, outside = local.target(r - h @ xi_s, nxt + c - xi_s)
            xi_s, nu_s = xi_s + dx, nu_s + du
            if max(np.abs(dx).max(), np.abs(du).max()) < TARGET_TOL:
                break
        self.last = (xi_s, nu_s)
        return xi_s, nu_s, bool(outside)
