"""Centralized MPC for tracking (Limon et al., Automatica 44(9), 2008; row 1 of Table 2.2).

Terminal ingredient: the paper's invariant set for tracking Ω_t^λ, a polytope on (x_N, θ) with
θ = u_s, used as hard rows of the QP. It is the maximal positively invariant set (Gilbert & Tan
1991, `hdmpc.sets.max_positively_invariant`) of the extended system

    e⁺ = (A − B K) e,  θ⁺ = θ,       e = x − x_s,  x_s = M_x θ,  M_x = (I − A)⁻¹ B,

under the terminal law u = −K e + u_s (K the LQR gain of (A, B, Q, R), P its cost-to-go), with
the constraints e + M_x θ ∈ X, −K e + θ ∈ U and the steady-state set contracted by λ:
(M_x θ, θ) ∈ λ (X × U) (deviation coordinates, so about the operating point); the design's
joint rows likewise, on (x, u) and λ-contracted on the steady state (hard in the set, as the
bounds; where they exclude the operating point, the contraction is about the steady state with
the largest margin instead). The contraction makes the set finitely determined (the θ part of
the dynamics is the identity). In the QP the rows read G_e (x_N − x_s) + G_θ u_s ≤ g, so they
hold for any steady state (x_s, u_s) of the QP's steady-state equation: e⁺ = (A − B K) e holds
whatever d̂ the equation carries.

Offset removal: the same disturbance estimator as the regulation MPC (the tuning's disturbance
model, `hdmpc.disturbance`). d̂ moves the model and the
steady state every sample, so recursive feasibility is not guaranteed as in the paper; a failed
solve is caught by the counted fallback.

The set is computed once per (design, tuning, λ) and kept for the process and on disk
(`cache_dir`): it takes seconds, since the slowest closed-loop mode, 0.97 per sample, needs ~110
Gilbert–Tan steps to come within the 1 % margin λ = 0.99 leaves.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import __version__
from .._validate import FloatArray
from ..models import dlqr
from ..mpc import ConicProgram, MpcProblem
from ..sets import Polytope, max_positively_invariant
from .agents import TrackingAgent
from .base import Controller, MpcTuning, PlantDesign

DEFAULT_LAMBDA = 0.99
"""λ of the contracted steady-state set (Limon et al. 2008 use 0.99 in their example)."""


@dataclass(frozen=True)
class TrackingSet:
    """Ω_t^λ as rows `a` (x_N, x_s, u_s) ≤ `b` (deviation units: m and m³/h), with how it was
    computed: λ, Gilbert–Tan iterations, off-line time in s."""

    a: FloatArray
    b: FloatArray
    lam: float
    iterations: int
    seconds: float

    @property
    def rows(self) -> int:
        return int(self.a.shape[0])


_CACHE: dict[str, TrackingSet] = {}

CACHE_DIR_ENV = "HDMPC_CACHE_DIR"
"""Folder of the on-disk cache of tracking sets (default: $XDG_CACHE_HOME/hdmpc or
~/.cache/hdmpc). Files are named by a SHA-256 of everything the set depends on."""


def cache_dir() -> str:
    """The on-disk cache folder (see `CACHE_DIR_ENV`)."""
    if os.environ.get(CACHE_DIR_ENV):
        return os.environ[CACHE_DIR_ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "hdmpc")


def tracking_invariant_set(
    design: PlantDesign, tuning: MpcTuning, lam: float = DEFAULT_LAMBDA
) -> TrackingSet:
    """Ω_t^λ of the module doc for the design's model, bounds and the tuning's weights; λ ∈ (0, 1).
    Kept for the process and on disk (`cache_dir`), keyed on the data it depends on and the
    package version; an unreadable cache file is recomputed, an unwritable folder skipped."""
    if not 0.0 < lam < 1.0:
        raise ValueError(f"lam: expected a contraction factor in (0, 1), got {lam}")
    a, b = design.model.a, design.model.b
    q, r = tuning.weights(design)
    (x_lo, x_hi), (u_lo, u_hi) = design.deviation_bounds()
    data = (a, b, q, r, x_lo, x_hi, u_lo, u_hi, [lam]) + (design.joint_deviation() if design.joint else ())
    digest = hashlib.sha256(__version__.encode())
    for m in data:
        digest.update(np.ascontiguousarray(m, dtype=float).tobytes())
    key = digest.hexdigest()
    if key in _CACHE:
        return _CACHE[key]
    path = os.path.join(cache_dir(), f"tracking-set-{key[:32]}.npz")
    try:
        with np.load(path) as f:
            out = TrackingSet(f["a"], f["b"], lam, int(f["iterations"]), float(f["seconds"]))
    except (OSError, KeyError, ValueError):
        out = _compute(design, tuning, lam)
        _store(path, out)
    _CACHE[key] = out
    return out


def _store(path: str, omega: TrackingSet) -> None:
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        # Written aside and renamed, so that a parallel run never reads half a file.
        with tempfile.NamedTemporaryFile(dir=os.path.dirname(path), suffix=".npz", delete=False) as fh:
            np.savez(fh, a=omega.a, b=omega.b, iterations=omega.iterations, seconds=omega.seconds)
        os.replace(fh.name, path)
    except OSError:
        pass


def _compute(design: PlantDesign, tuning: MpcTuning, lam: float) -> TrackingSet:
    start = time.perf_counter()
    a, b = design.model.a, design.model.b
    q, r = tuning.weights(design)
    (x_lo, x_hi), (u_lo, u_hi) = design.deviation_bounds()
    nx, nu = design.model.nx, design.model.nu
    k, _ = dlqr(a, b, q, r)
    m_x = np.linalg.solve(np.eye(nx) - a, b)
    a_ext = np.block([[a - b @ k, np.zeros((nx, nu))], [np.zeros((nu, nx)), np.eye(nu)]])
    state = np.hstack([np.eye(nx), m_x])
    inputs = np.hstack([-k, np.eye(nu)])
    steady = np.vstack([np.hstack([np.zeros((nx, nx)), m_x]), np.hstack([np.zeros((nu, nx)), np.eye(nu)])])
    rows, rhs = [], []
    for g, lo, hi in ((state, x_lo, x_hi), (inputs, u_lo, u_hi)):
        for sign, bound in ((1.0, hi), (-1.0, -lo)):
            finite = np.isfinite(bound)
            rows.append(sign * g[finite])
            rhs.append(bound[finite])
    # The steady-state set (M_x θ, θ) ∈ X × U and the joint rows on it, S θ ≤ s.
    s_rows, s_rhs = [], []
    for sign, bound in ((1.0, np.concatenate([x_hi, u_hi])), (-1.0, -np.concatenate([x_lo, u_lo]))):
        finite = np.isfinite(bound)
        s_rows.append(sign * steady[finite, nx:])
        s_rhs.append(bound[finite])
    if design.joint:
        # The joint rows on (x, u) = (e + M_x θ, −K e + θ), and on the steady state.
        gx, gu, limit = design.joint_deviation()
        rows.append(gx @ state + gu @ inputs)
        rhs.append(limit)
        s_rows.append(gx @ m_x + gu)
        s_rhs.append(limit)
    s_mat, s_vec = np.vstack(s_rows), np.concatenate(s_rhs)
    center = _steady_center(s_mat, s_vec)
    rows.append(np.hstack([np.zeros((len(s_vec), nx)), s_mat]))
    rhs.append(lam * s_vec + (1.0 - lam) * (s_mat @ center))
    # (e, θ) = (0, θ_c) is an equilibrium strictly inside: O∞ is computed about it, where the
    # routine wants the origin (no shift when θ_c = 0).
    offset = np.concatenate([np.zeros(nx), center])
    g_all = np.vstack(rows)
    constraints = Polytope(g_all, np.concatenate(rhs) - g_all @ offset)
    # The result comes without redundant rows (the Rust routine prunes it once at the end).
    try:
        result = max_positively_invariant(a_ext, constraints, max_iterations=1000)
    except ValueError as exc:
        if not design.joint:
            raise
        raise ValueError(f"joint: centralized-tracking's invariant set for tracking could not be "
                         f"computed with the joint rows ({exc}); centralized-regulation holds them "
                         f"without one") from None
    omega = result.set
    g_e, g_theta = omega.A[:, :nx], omega.A[:, nx:]
    return TrackingSet(np.hstack([g_e, -g_e, g_theta]), omega.b + omega.A @ offset, lam, result.iterations,
                       time.perf_counter() - start)


def _steady_center(s_mat: FloatArray, s_vec: FloatArray) -> FloatArray:
    """θ_c, the centre the steady-state set S θ ≤ s is contracted about (by λ, to λ s + (1 − λ)
    S θ_c): the operating point θ = 0 where it lies strictly inside (the paper's λ (X × U)),
    else the θ with the largest margin to every row (an LP; joint rows may exclude θ = 0, and a
    contraction about a point outside would not tighten them)."""
    n = s_mat.shape[1]
    if (s_vec > 0.0).all():
        return np.zeros(n)
    norms = np.linalg.norm(s_mat, axis=1)
    a = np.block([[s_mat, norms[:, None]], [np.zeros((1, n)), np.ones((1, 1))]])
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    sol = ConicProgram(np.zeros((n + 1, n + 1)), cost, a, np.concatenate([s_vec, [1.0]]),
                       [("nonneg", len(s_vec) + 1)]).solve()
    if not sol.solved or sol.x[-1] <= 0.0:
        raise ValueError("joint: no steady state lies strictly inside the limits and the joint rows "
                         "(centralized-tracking's invariant set needs one)")
    return sol.x[:n]


class CentralizedTracking(Controller):
    name = "centralized-tracking"

    def __init__(
        self, design: PlantDesign, tuning: MpcTuning, offset_free: bool = True, lam: float = DEFAULT_LAMBDA
    ) -> None:
        super().__init__(design, tuning, agents=("central",))
        self.terminal_set = tracking_invariant_set(design, tuning, lam)
        self.agent = TrackingAgent(design, tuning, offset_free, terminal="free",
                                   terminal_set=(self.terminal_set.a, self.terminal_set.b))

    def problems(self) -> Sequence[MpcProblem]:
        return (self.agent.problem,)

    def reset(self) -> None:
        self.agent.reset()

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        return self.agent.step(y, setpoint)

    def design_summary(self) -> dict[str, object]:
        t = self.terminal_set
        return {"terminal_set": {"rows": t.rows, "lambda": t.lam, "iterations": t.iterations,
                                 "offline_s": t.seconds},
                "disturbance": self.agent.estimator.disturbance.summary()}
