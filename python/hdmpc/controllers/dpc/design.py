"""DPC's off-line design (spec chapter 3, the design choices of the package docstring): the
gains, weights and sets of every subsystem, `DpcDesign.build`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..._validate import FloatArray, as_matrix, as_vector, positive_float, positive_int
from ...models import (
    JointConstraint,
    PartitionedModel,
    connected_groups,
    coupled_blocks,
    dlyap,
    spectral_radius,
)
from ...mpc import ConicProgram
from ...sets import Polytope, max_positively_invariant, mrpi_outer
from ..base import stack_joint
from .regional import INTERIOR_MARGIN, LocalJoint, LpRows, RegionalRows

MIN_SCALING = 1e-6
"""Lower bound of the LP scalings: keeps every designed set a neighbourhood of the origin."""


SUPPORT_TAIL = 1e-12
"""The minimal-RPI support sums of the 𝓔 LP stop at the first power F^k with entries below this."""




THIN_IMAGE = 1e-6
"""A term A_ij 𝓔_j of W_i (3.4) thinner than this (σ_min(A_ij) times the radius of the ball
about the origin inside 𝓔_j, in the state's units) is not added by an exact Minkowski sum, whose
vertex enumeration fails on nearly flat sets (in a chain of trucks, the ZOH couples trucks two
apart by ~1e-4 with σ_min ~2e-8), but bounded: the facets of the rest of W_i move out by the
term's support. That outer bound of W_i keeps Z_i robustly invariant for (3.7). Ten times the
set toolbox's tolerance (sets.DEFAULT_TOL); the spec's four trucks have no thin term (σ_min ≥
1.3e-5)."""


BATCH_SUBSYSTEMS = 64
"""The set-scaling LPs, the Schur checks of Assumptions 1 and 3 (i) and γ of (3.18) are computed
on batches of whole coupled groups of subsystems (connected components of A_ij ≠ 0), at most this
many subsystems per batch unless one group is larger. Groups share no variable, so per batch the
result is exact; the batches keep the dense matrices small, so the design's cost grows linearly
with the number of subsystems. A system of at most this many subsystems is one batch. The LPs'
groups also join subsystems that share a regional row (3.13): a chain of rows through every
subsystem (the trucks' --max-spread) makes them one LP, whose size grows with the number of
subsystems."""


def place_poles(a: object, b: object, poles: Sequence[complex]) -> FloatArray:
    """Gain G (1 × n) with eig(A − B G) = `poles`, for a single-input pair (Ackermann's formula).

    Ackermann is exact for the low orders of one subsystem (2 states per truck, spec section
    3.5). It degrades as the controllability matrix grows ill-conditioned, so larger or
    multi-input subsystems pass their own gains to `DpcDesign.build`.
    """
    a_ = as_matrix("a", a)
    n = a_.shape[0]
    if a_.shape != (n, n):
        raise ValueError(f"a: expected a square matrix, got shape {a_.shape}")
    b_ = as_matrix("b", b, rows=n)
    if b_.shape[1] != 1:
        raise ValueError(f"b: pole placement needs a single input column, got shape {b_.shape}")
    p = np.asarray(poles, dtype=complex).ravel()
    if p.shape != (n,):
        raise ValueError(f"poles: expected {n} poles, got {p.size}")
    coeff = np.poly(p)
    if np.abs(coeff.imag).max() > 1e-9 * max(1.0, np.abs(coeff).max()):
        raise ValueError(f"poles: complex poles must come in conjugate pairs, got {list(p)}")
    ctrb = np.hstack([np.linalg.matrix_power(a_, k) @ b_ for k in range(n)])
    if np.linalg.matrix_rank(ctrb) < n:
        raise ValueError("(a, b): not controllable, the poles cannot be placed")
    phi = sum(c * np.linalg.matrix_power(a_, n - k) for k, c in enumerate(coeff.real))
    last = np.zeros(n)
    last[-1] = 1.0
    return (np.linalg.solve(ctrb.T, last) @ phi).reshape(1, n)


def _spectral_radius(m: FloatArray) -> float:
    return spectral_radius(m) if m.size else 0.0


def _require_schur(what: str, m: FloatArray) -> None:
    rho = _spectral_radius(m)
    if rho >= 1.0:
        raise ValueError(f"{what}: expected a Schur matrix, spectral radius {rho:.6g} ≥ 1")


def _max_scalings(rows: FloatArray, rhs: FloatArray, what: str) -> FloatArray:
    """argmax Σ s_i subject to rows · s ≤ rhs and MIN_SCALING ≤ s_i ≤ 1: one Clarabel LP."""
    m = rows.shape[1]
    a = np.vstack([rows, np.eye(m), -np.eye(m)])
    b = np.concatenate([rhs, np.ones(m), np.full(m, -MIN_SCALING)])
    sol = ConicProgram(np.zeros((m, m)), -np.ones(m), a, b, [("nonneg", len(b))]).solve()
    s, status = sol.x, sol.status
    if status != "solved" or (rows @ s - rhs).max() > 1e-9 * max(1.0, np.abs(rhs).max()):
        raise ValueError(f"{what}: the set-scaling LP has no solution with all scalings in "
                         f"[{MIN_SCALING:g}, 1] (solver status {status!r})")
    return np.clip(s, MIN_SCALING, 1.0)




def _invariance_rows(i: int, blocks: Mapping[int, FloatArray], shapes: Sequence[Polytope],
                     offset: FloatArray) -> LpRows:
    """Subsystem i's rows of the largest s ∈ (0, 1]^M with Π s_j S_j invariant for x⁺ = F x + d,
    d_i in a set with support `offset` along the facets of S_i: Σ_j s_j h_{S_j}(F_ijᵀ c_l) +
    h_{D_i}(c_l) ≤ s_i d_l for every facet c_lᵀ x ≤ d_l of S_i (notes §6.4); the condition is
    exact for products. `blocks`: the nonzero F_ij of row i, by j (F_ii included)."""
    shape = shapes[i]
    coeffs = {j: np.asarray(shapes[j].support(shape.A @ f_ij)) for j, f_ij in blocks.items()}
    coeffs[i] = coeffs.get(i, 0.0) - shape.b
    return [(coeffs, -offset)]


def _assembled(partition: PartitionedModel, agents: Sequence[int], blocks: Sequence[FloatArray],
               base: Optional[FloatArray] = None) -> FloatArray:
    """`base` (zeros if None) on the states of `agents` (in the model's state order), with the
    diagonal block of each agent replaced by its entry of `blocks`."""
    xs = sorted(x for i in agents for x in partition.subsystems[i].states)
    out = np.zeros((len(xs), len(xs))) if base is None else base[np.ix_(xs, xs)]
    at = {x: k for k, x in enumerate(xs)}
    for i, blk in zip(agents, blocks):
        local = [at[x] for x in partition.subsystems[i].states]
        out[np.ix_(local, local)] = blk
    return out


def _batches(groups: Sequence[Sequence[int]], size: int) -> list[list[int]]:
    """Consecutive groups merged while a batch holds at most `size` members (a larger group is a
    batch of its own); each batch sorted."""
    out: list[list[int]] = []
    current: list[int] = []
    for g in groups:
        if current and len(current) + len(g) > size:
            out.append(sorted(current))
            current = []
        current += g
    if current:
        out.append(sorted(current))
    return out


@dataclass(frozen=True)
class DpcTuning:
    """The free parameters of the design, each defaulting to the spec where it gives one."""

    horizon: int = 30
    """N, samples (spec section 3.5)."""
    controller_poles: tuple[complex, ...] = (0.5, 0.6)
    """Poles of A_ii + B_i K_i (spec section 3.5)."""
    observer_poles: tuple[complex, ...] = (0.5, 0.6)
    """Poles of A_ii + L_i C_i (spec section 3.5)."""
    state_weight: float = 1.0
    """Q_i = state_weight · I in l_i (3.15); the spec's weights are not given."""
    input_weight: float = 1.0
    """R_i = input_weight · I in l_i (3.15); R_i ≻ 0 meets the rank condition below (3.15)."""
    kappa: float = 0.1
    """κ of (3.18)."""
    theta: float = 0.5
    """𝓔-scaling LP: the truncated minimal RPI set of (3.7) must fit in θ 𝓔_i, so E_i ⊇ (1 − θ)
    𝓔_i up to the outer approximation's ε (notes §6.3)."""
    contraction: float = 0.9
    """λ of the local shapes of Σ_i and X̂_i^F (λ-contractive sets); must exceed the local
    spectral radii."""
    tube_share: float = 0.5
    """Largest fraction of U_i (X_i) the tube K_i Z_i (Z_i ⊕ Σ_i) may take in the 𝓔 LP."""
    mrpi_eps: float = 1e-3
    """ε of the outer approximation of the minimal RPI sets Z_i (RKKM05)."""
    support_terms: int = 200
    """At most this many powers F_ii^k in the minimal-RPI support sums of the 𝓔 LP; the sum
    stops earlier once F_ii^k is negligible (the computed Z_i is checked exactly afterwards)."""

    def __post_init__(self) -> None:
        positive_int("horizon", self.horizon)
        positive_int("support_terms", self.support_terms)
        for name in ("state_weight", "input_weight", "kappa", "mrpi_eps"):
            positive_float(name, getattr(self, name))
        for name in ("theta", "contraction", "tube_share"):
            v = positive_float(name, getattr(self, name))
            if v >= 1.0:
                raise ValueError(f"{name}: expected a value in (0, 1), got {v}")
        for name in ("controller_poles", "observer_poles"):
            poles = np.asarray(getattr(self, name), dtype=complex)
            if poles.ndim != 1 or not poles.size or (np.abs(poles) >= 1).any():
                raise ValueError(f"{name}: expected poles inside the unit circle, got {getattr(self, name)}")



@dataclass(frozen=True)
class LocalDesign:
    """What subsystem i's agent knows: its own model and sets, the couplings A_ij of its
    dynamic neighbours j ∈ N_i (through which it reads their transmitted references), and its
    regional constraints with the entries of its constraint neighbours j ∈ 𝓗_i."""

    name: str
    a: FloatArray
    """A_ii."""
    b: FloatArray
    """B_i (B_ii)."""
    c: FloatArray
    """C_i."""
    couplings: Mapping[str, FloatArray]
    """A_ij for j ∈ N_i."""
    receivers: tuple[str, ...]
    """The subsystems that have i as a dynamic or constraint neighbour: they receive i's
    reference (`estimate_receivers` also its estimate)."""
    k_aux: FloatArray
    l_obs: FloatArray
    q: FloatArray
    r: FloatArray
    p: FloatArray
    sigma: Polytope
    """Σ_i: bound on the estimation error x − x̄ (Assumption 1)."""
    deviation: Polytope
    """𝓔_i: bound on x̄ − x̃ (section 3.3)."""
    z: Polytope
    """Z_i: RPI set of (3.7), bound on x̄ − x̂ (3.8)."""
    e: Polytope
    """E_i = 𝓔_i ⊖ Z_i: bound on x̂ − x̃ (3.9)."""
    x_hat: Optional[Polytope]
    """X̂_i (3.11); None if the states are unconstrained."""
    u_hat: Optional[Polytope]
    """Û_i (3.12); None if the inputs are unconstrained."""
    u_set: Optional[Polytope]
    """U_i, for the last-resort input of an agent without a plan."""
    terminal: Polytope
    """X̂_i^F (3.14)."""

    sources: tuple[str, ...] = ()
    """N_i ∪ 𝓗_i: the subsystems whose references i reads (dynamic and constraint neighbours)."""
    estimate_receivers: tuple[str, ...] = ()
    """The subsystems that have i as a dynamic neighbour: they also receive i's estimate x̄_t,
    which their observer (3.3) reads."""
    joint: Optional[LocalJoint] = None
    """The regional constraints on i (3.13); None if it has none."""

    @property
    def nx(self) -> int:
        return int(self.a.shape[0])

    @property
    def nu(self) -> int:
        return int(self.b.shape[1])


@dataclass(frozen=True)
class DpcDesign:
    """The off-line part of DPC: gains, weights and sets of every subsystem (see the module
    docstring for each choice), with the LP scalings found on the way."""

    partition: PartitionedModel
    tuning: DpcTuning
    locals: tuple[LocalDesign, ...]
    sigma_scalings: FloatArray
    """s: Σ_i = s_i S_i."""
    deviation_scalings: FloatArray
    """μ: 𝓔_i = μ_i 𝓔_i⁰."""
    terminal_scalings: FloatArray
    """f: X̂_i^F = f_i T_i."""
    terminal_gamma: float
    """γ: P_i = γ P_i⁰ meets (3.18)."""

    @classmethod
    def build(
        cls,
        partition: PartitionedModel,
        input_sets: Sequence[Optional[Polytope]],
        sigma_bounds: Sequence[Polytope],
        deviation_shapes: Sequence[Polytope],
        state_sets: Optional[Sequence[Optional[Polytope]]] = None,
        tuning: Optional[DpcTuning] = None,
        gains: Optional[Sequence[tuple[object, object]]] = None,
        joint: Sequence[JointConstraint] = (),
    ) -> DpcDesign:
        """Designs DPC for `partition` (a discrete model, one entry per subsystem in every
        sequence, in the partition's order). Raises ValueError naming the assumption or the set
        that cannot be met.

        input_sets: U_i (None: unconstrained). sigma_bounds: the region each Σ_i must fit in.
        deviation_shapes: 𝓔_i⁰, the largest 𝓔_i allowed. state_sets: X_i (None: unconstrained).
        gains: (K_i, L_i) per subsystem instead of pole placement. joint: the regional
        constraints H_s(x) ≤ 0 of section 3.2 as `models.JointConstraint` rows gx x + gu u ≤
        limit over the whole model's state and input (the model's units), held on the true
        states and the applied inputs at every sample (3.13); ValueError naming the row
        ("joint[k] row r") for a row DPC cannot hold.
        """
        return _Builder(partition, input_sets, sigma_bounds, deviation_shapes, state_sets,
                        tuning or DpcTuning(), gains, joint).build()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(loc.name for loc in self.locals)

    @property
    def edges(self) -> tuple[tuple[str, str], ...]:
        """The edges (j, i) of the graph 𝓖 of section 3.2, j ∈ N_i ∪ 𝓗_i: j sends i its references."""
        return tuple((j, loc.name) for loc in self.locals for j in loc.sources)

    def collective(self, which: str) -> FloatArray:
        """A + B K ("controller") or A + L C ("observer") of the model with B's diagonal blocks."""
        if which not in ("controller", "observer"):
            raise ValueError(f"which: expected 'controller' or 'observer', got {which!r}")
        diag = [loc.a + (loc.b @ loc.k_aux if which == "controller" else loc.l_obs @ loc.c)
                for loc in self.locals]
        return _assembled(self.partition, range(len(self.locals)), diag, self.partition.model.a)

    def auxiliary_reference(self, xbar0: object) -> FloatArray:
        """x̃_k = (A + B K)^k x̄_0, k = 0..N−1 (N × n): a default initial reference (notes §6.5)."""
        x = as_vector("xbar0", xbar0, self.partition.model.nx)
        f = self.collective("controller")
        out = np.empty((self.tuning.horizon, x.size))
        for k in range(self.tuning.horizon):
            out[k] = x
            x = f @ x
        return out


class _Builder(RegionalRows):
    """The design steps in order; each method is one step of notes §6.3–6.4."""

    def __init__(self, partition: PartitionedModel, input_sets: Sequence[Optional[Polytope]],
                 sigma_bounds: Sequence[Polytope], deviation_shapes: Sequence[Polytope],
                 state_sets: Optional[Sequence[Optional[Polytope]]], tuning: DpcTuning,
                 gains: Optional[Sequence[tuple[object, object]]], joint: Sequence[JointConstraint]) -> None:
        if not isinstance(partition, PartitionedModel):
            raise TypeError(f"partition: expected a PartitionedModel, got {type(partition).__name__}")
        if partition.model.ts_s == 0.0:
            raise ValueError("partition: expected a discrete model (ts_s > 0), got a continuous one")
        if not isinstance(tuning, DpcTuning):
            raise TypeError(f"tuning: expected a DpcTuning, got {type(tuning).__name__}")
        self.part, self.tuning = partition, tuning
        self.subs = partition.subsystems
        self.m = len(self.subs)
        self.u_sets = self._per_subsystem("input_sets", input_sets, "inputs", optional=True)
        self.x_sets = self._per_subsystem(
            "state_sets", state_sets if state_sets is not None else [None] * self.m, "states", optional=True)
        self.sigma_bounds = self._required("sigma_bounds", sigma_bounds)
        self.shapes = self._required("deviation_shapes", deviation_shapes)
        a_pairs = coupled_blocks(partition, "a")
        self.a_off: list[dict[int, FloatArray]] = [{} for _ in range(self.m)]
        """A_ij ≠ 0, j ≠ i, by j."""
        for i, j in a_pairs:
            self.a_off[i][j] = self.blk(partition.model.a, i, j)
        self.in_neighbours: list[list[int]] = [[] for _ in range(self.m)]
        """N_i: the j whose state enters i's dynamics (|A_ij| > coupling_tol, section 3.2)."""
        self.receivers: list[list[int]] = [[] for _ in range(self.m)]
        """The i that have j as a dynamic neighbour (their observers read j's estimate), by j."""
        for i, j in coupled_blocks(partition, "a", partition.coupling_tol):
            self.in_neighbours[i].append(j)
            self.receivers[j].append(i)
        self.rows = stack_joint(joint, partition.model.nx, partition.model.nu)
        self.row_agents = self._row_agents()
        self.constraint_neighbours: list[list[int]] = [[] for _ in range(self.m)]
        """𝓗_i: the j ≠ i whose states enter a regional constraint on i (section 3.2)."""
        for agents, by_state in self.row_agents:
            for i in agents:
                for j in by_state:
                    if j != i and j not in self.constraint_neighbours[i]:
                        self.constraint_neighbours[i].append(j)
        self.sources = [sorted(set(self.in_neighbours[i]) | set(self.constraint_neighbours[i]))
                        for i in range(self.m)]
        """N_i ∪ 𝓗_i: the edges (j, i) of the graph of section 3.2, by i."""
        row_pairs = [(agents[0], j) for agents, _ in self.row_agents for j in agents[1:]]
        self.batches = _batches(connected_groups(self.m, a_pairs), BATCH_SUBSYSTEMS)
        """Groups coupled by A_ij: the Schur checks and γ of (3.18) need no more."""
        self.lp_batches = _batches(connected_groups(self.m, [*a_pairs, *row_pairs]), BATCH_SUBSYSTEMS)
        """Groups coupled by A_ij or by a regional row: a row on i reads μ_j, f_j of its 𝓗_i."""
        self._check_structure()
        self.k, self.l = self._gains(gains)
        a, lam = partition.model.a, tuning.contraction
        self.f_ctrl = [self.blk(a, i, i) + self.b[i] @ self.k[i] for i in range(self.m)]
        self.f_obs = [self.blk(a, i, i) + self.l[i] @ self.c[i] for i in range(self.m)]
        for i, name in enumerate(self.names):
            _require_schur(f"Assumption 2: A_ii + B_i K_i of {name}", self.f_ctrl[i])
            for what, f in (("A_ii + B_i K_i", self.f_ctrl[i]), ("A_ii + L_i C_i", self.f_obs[i])):
                if _spectral_radius(f) >= lam:
                    raise ValueError(f"contraction: λ = {lam} must exceed the spectral radius "
                                     f"{_spectral_radius(f):.4g} of {what} of {name}")

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.subs]

    def blk(self, m: FloatArray, i: int, j: int) -> FloatArray:
        return m[np.ix_(self.subs[i].states, self.subs[j].states)]

    def _per_subsystem(self, arg: str, sets: Sequence[Optional[Polytope]], kind: str,
                       optional: bool = False) -> list[Optional[Polytope]]:
        if isinstance(sets, Polytope) or not isinstance(sets, Sequence) or len(sets) != self.m:
            raise TypeError(f"{arg}: expected a sequence of {self.m} Polytopes (one per subsystem)")
        for sub, s in zip(self.subs, sets):
            if s is None and optional:
                continue
            if not isinstance(s, Polytope):
                raise TypeError(f"{arg}: expected Polytope entries, got {type(s).__name__} for {sub.name}")
            if s.dim != len(getattr(sub, kind)):
                raise ValueError(f"{arg}: the set of {sub.name} has dimension {s.dim}, "
                                 f"expected {len(getattr(sub, kind))} ({kind})")
            if s.is_empty() or (s.b <= INTERIOR_MARGIN).any():
                raise ValueError(f"{arg}: the set of {sub.name} must hold the origin in its interior")
        return list(sets)

    def _required(self, arg: str, sets: Sequence[Polytope]) -> list[Polytope]:
        """A state-space set for every subsystem (None not allowed)."""
        checked = self._per_subsystem(arg, sets, "states")
        return [s for s in checked if s is not None]

    def _check_structure(self) -> None:
        """Section 3.2: C block diagonal; B's off-diagonal blocks go to the observer error."""
        part, model = self.part, self.part.model
        self.b = [part.b_block(i, i) for i in range(self.m)]
        for sub in self.subs:
            others = np.delete(model.c[list(sub.outputs)], list(sub.states), axis=1)
            if not sub.outputs or np.any(others):
                raise ValueError(f"partition: the outputs of {sub.name} must depend on its own states "
                                 "only (C block diagonal, spec section 3.2)")
        self.c = [part.c_block(i) for i in range(self.m)]
        self.b_off: list[dict[int, FloatArray]] = [{} for _ in range(self.m)]
        """B_ij ≠ 0, j ≠ i, by j."""
        for i, j in coupled_blocks(part, "b"):
            if self.u_sets[j] is None:
                raise ValueError(f"input_sets: {self.names[j]}'s input enters {self.names[i]} (B_ij ≠ 0), "
                                 "so its input set must be bounded")
            self.b_off[i][j] = part.b_block(i, j)

    def _gains(self, gains: Optional[Sequence[tuple[object, object]]]) -> tuple[list, list]:
        t = self.tuning
        if gains is not None:
            if not isinstance(gains, Sequence) or len(gains) != self.m:
                raise TypeError(f"gains: expected {self.m} pairs (K_i, L_i)")
            pairs = list(zip(gains, self.subs))
            k = [as_matrix("gains (K_i)", g[0], len(s.inputs), len(s.states)) for g, s in pairs]
            l_ = [as_matrix("gains (L_i)", g[1], len(s.states), len(s.outputs)) for g, s in pairs]
            return k, l_
        k, l_ = [], []
        for i in range(self.m):
            a_ii = self.blk(self.part.model.a, i, i)
            k.append(-place_poles(a_ii, self.b[i], t.controller_poles))
            l_.append(-place_poles(a_ii.T, self.c[i].T, t.observer_poles).T)
        return k, l_

    def _blocks(self, diagonal: list[FloatArray]) -> list[dict[int, FloatArray]]:
        """The nonzero blocks of row i of the collective matrix with `diagonal`, by column j."""
        out = [dict(off) for off in self.a_off]
        for i, d in enumerate(diagonal):
            if np.any(d):
                out[i][i] = d
        return out

    def _collective(self, diagonal: list[FloatArray], batch: Sequence[int]) -> FloatArray:
        """The collective matrix with `diagonal` on the states of `batch`: exact, no A_ij leaves it."""
        return _assembled(self.part, batch, [diagonal[i] for i in batch], self.part.model.a)

    def _scalings(self, rows: Sequence[LpRows], what: str) -> FloatArray:
        """The scalings of `_max_scalings` for the LP of every subsystem's `rows`, one LP per
        batch: batches share no scaling, so together they solve the LP over all subsystems."""
        out = np.empty(self.m)
        for batch in self.lp_batches:
            at = {i: k for k, i in enumerate(batch)}
            mats, rhs = [], []
            for i in batch:
                for coeffs, r in rows[i]:
                    mat = np.zeros((len(r), len(batch)))
                    for j, col in coeffs.items():
                        mat[:, at[j]] = col
                    mats.append(mat)
                    rhs.append(r)
            out[batch] = _max_scalings(np.vstack(mats), np.concatenate(rhs), what)
        return out

    def build(self) -> DpcDesign:
        t = self.tuning
        for batch in self.batches:
            _require_schur("Assumption 1: A + L C", self._collective(self.f_obs, batch))
            _require_schur("Assumption 3 (i): A + B K", self._collective(self.f_ctrl, batch))
        sigma, s = self._sigma_sets()
        deviation, mu = self._deviation_sets(sigma)
        try:
            z = [self._z_set(i, sigma, deviation) for i in range(self.m)]
            e = [self._e_set(i, deviation[i], z[i]) for i in range(self.m)]
            u_hat = [self._tightened_input(i, z[i]) for i in range(self.m)]
            x_hat = [self._tightened_state(i, z[i], sigma[i]) for i in range(self.m)]
        except ValueError as exc:
            if not (mu < self.free_mu - MIN_SCALING).any():
                raise
            # the LP's bound of Z_i is not Z_i (thin couplings, THIN_IMAGE): the 𝓔_i the rows
            # shrank can be too small for the Z_i computed from them
            raise ValueError(f"{self._row_names()}: dpc cannot hold these joint rows: the sets 𝓔_i they "
                             f"shrink fail: {exc}") from None
        joints = [self._local_joint(i, sigma, deviation, z[i]) for i in range(self.m)]
        terminal, f = self._terminal_sets(x_hat, u_hat, joints)
        p, gamma = self._terminal_weights()
        locals_ = tuple(
            LocalDesign(
                name=self.names[i], a=self.blk(self.part.model.a, i, i), b=self.b[i], c=self.c[i],
                couplings={self.names[j]: self.a_off[i][j] for j in self.in_neighbours[i]},
                receivers=tuple(self.names[j] for j in range(self.m) if i in self.sources[j]),
                estimate_receivers=tuple(self.names[j] for j in self.receivers[i]),
                sources=tuple(self.names[j] for j in self.sources[i]), joint=joints[i],
                k_aux=self.k[i], l_obs=self.l[i],
                q=t.state_weight * np.eye(len(self.subs[i].states)),
                r=t.input_weight * np.eye(len(self.subs[i].inputs)), p=p[i],
                sigma=sigma[i], deviation=deviation[i], z=z[i], e=e[i], x_hat=x_hat[i], u_hat=u_hat[i],
                u_set=self.u_sets[i], terminal=terminal[i],
            )
            for i in range(self.m)
        )
        return DpcDesign(self.part, t, locals_, s, mu, f, gamma)

    def _coupling_offsets(self, shapes: Sequence[Polytope]) -> list[FloatArray]:
        """h_{D_i}(c_l) with D_i = ⊕_j B_ij U_j, along the facets of each shape."""
        out = []
        for i, shape in enumerate(shapes):
            h = np.zeros(len(shape.b))
            for j, b_ij in self.b_off[i].items():
                u_j = self.u_sets[j]
                assert u_j is not None  # checked in _check_structure
                h += np.asarray(u_j.support(shape.A @ b_ij))
            out.append(h)
        return out

    def _contractive_shape(self, f: FloatArray, bound: Polytope) -> Polytope:
        """The λ-contractive set of f inside `bound`: the maximal positively invariant set of f/λ."""
        return max_positively_invariant(f / self.tuning.contraction, bound).set.remove_redundancy()

    def _sigma_sets(self) -> tuple[list[Polytope], FloatArray]:
        shapes = [self._contractive_shape(self.f_obs[i], self.sigma_bounds[i]) for i in range(self.m)]
        blocks, offsets = self._blocks(self.f_obs), self._coupling_offsets(shapes)
        s = self._scalings([_invariance_rows(i, blocks[i], shapes, offsets[i]) for i in range(self.m)],
                           "Assumption 1: Σ_i jointly invariant for A + L C")
        return [shape.scale(si) for shape, si in zip(shapes, s)], s

    def _tube_support(self, i: int, dirs: FloatArray, sigma: list[Polytope]
                      ) -> tuple[dict[int, FloatArray], FloatArray]:
        """h_{Z∞,i}(d) ≈ Σ_k h_{W_i}((F_ii^k)ᵀ d) for each row d of `dirs`, split as g · μ + β:
        g_j = Σ_k h_{𝓔_j⁰}((F_ii^k A_ij)ᵀ d) for j ∈ N_i (g by j) and β = Σ_k h_{Σ_i}(−(F_ii^k L_i
        C_i)ᵀ d)."""
        f = self.f_ctrl[i]
        powers = [np.eye(f.shape[0])]
        while len(powers) < self.tuning.support_terms and np.abs(powers[-1]).max() > SUPPORT_TAIL:
            powers.append(f @ powers[-1])
        n_terms = len(powers)
        stacked = np.vstack([dirs @ pk for pk in powers])  # rows dᵀ F^k

        def summed(m: Polytope, mat: FloatArray) -> FloatArray:
            return np.asarray(m.support(stacked @ mat)).reshape(n_terms, len(dirs)).sum(axis=0)

        g = {j: summed(self.shapes[j], self.a_off[i][j]) for j in self.in_neighbours[i]}
        return g, summed(sigma[i], -self.l[i] @ self.c[i])

    def _deviation_rows(self, i: int, sigma: list[Polytope]) -> LpRows:
        """Subsystem i's rows of the 𝓔 LP: the tube's support along 𝓔_i⁰'s facets within θ μ_i,
        and K_i Z_i (Z_i ⊕ Σ_i) within `tube_share` of U_i (X_i)."""
        theta, share = self.tuning.theta, self.tuning.tube_share
        shape = self.shapes[i]
        g, beta = self._tube_support(i, shape.A, sigma)
        g[i] = -theta * shape.b
        rows = [(g, -beta)]
        u = self.u_sets[i]
        if u is not None:
            g, beta = self._tube_support(i, u.A @ self.k[i], sigma)
            rows.append((g, share * u.b - beta))
        x = self.x_sets[i]
        if x is not None:
            g, beta = self._tube_support(i, x.A, sigma)
            rows.append((g, share * x.b - beta - np.asarray(sigma[i].support(x.A))))
        return rows

    def _deviation_sets(self, sigma: list[Polytope]) -> tuple[list[Polytope], FloatArray]:
        """𝓔_i = μ_i 𝓔_i⁰ from the 𝓔 LP; with regional rows also `free_mu`, the μ of the LP without
        them (a failure of that LP is not the rows')."""
        rows = [self._deviation_rows(i, sigma) for i in range(self.m)]
        self.free_mu = mu = self._scalings(
            rows, "Assumption 4: 𝓔_i ⊇ Z_i with room, and the tube inside U_i, X_i")
        if len(self.rows):
            joint = [self._joint_deviation_rows(i, sigma) for i in range(self.m)]
            try:
                mu = self._scalings([own + extra for own, extra in zip(rows, joint)],
                                    "Assumption 4 with the joint rows")
            except ValueError:
                raise ValueError(f"{self._row_names()}: dpc cannot hold these joint rows: no scaling of the "
                                 f"sets 𝓔_i meets Assumption 4 with every row's tightening within "
                                 f"tube_share = {self.tuning.tube_share:g} of its limit") from None
        return [shape.scale(mi) for shape, mi in zip(self.shapes, mu)], mu

    def _z_set(self, i: int, sigma: list[Polytope], deviation: list[Polytope]) -> Polytope:
        """Z_i: ε-outer minimal RPI set of (3.7) for W_i = ⊕_j A_ij 𝓔_j ⊕ (−L_i C_i) Σ_i, or for an
        outer bound of W_i where a term A_ij 𝓔_j is thin (see THIN_IMAGE)."""
        w = sigma[i].linear_map(-self.l[i] @ self.c[i])
        thin = []
        for j in self.in_neighbours[i]:
            a_ij = self.a_off[i][j]
            if np.linalg.svd(a_ij, compute_uv=False).min() * deviation[j].b.min() > THIN_IMAGE:
                w = w.minkowski_sum(deviation[j].linear_map(a_ij))
            else:
                thin.append(j)
        if thin:  # w ⊕ A_ij 𝓔_j ⊆ {x : c_lᵀ x ≤ d_l + h_{A_ij 𝓔_j}(c_l)} for the facets of w
            w = Polytope(w.A, w.b + sum(np.asarray(deviation[j].support(w.A @ self.a_off[i][j]))
                                        for j in thin))
        return mrpi_outer(self.f_ctrl[i], w, self.tuning.mrpi_eps).set.remove_redundancy()

    def _e_set(self, i: int, deviation: Polytope, z: Polytope) -> Polytope:
        e = deviation.pontryagin_difference(z).remove_redundancy()
        if e.is_empty() or (e.b <= INTERIOR_MARGIN).any():
            raise ValueError(f"Assumption 4: E_{self.names[i]} = 𝓔_i ⊖ Z_i has no interior around the "
                             "origin (Z_i does not fit in 𝓔_i with room)")
        return e

    def _tightened_input(self, i: int, z: Polytope) -> Optional[Polytope]:
        u = self.u_sets[i]
        if u is None:
            return None
        u_hat = u.pontryagin_difference(z.linear_map(self.k[i])).remove_redundancy()
        if u_hat.is_empty() or (u_hat.b <= INTERIOR_MARGIN).any():
            raise ValueError(f"input_sets: Û of {self.names[i]} = U_i ⊖ K_i Z_i has no interior "
                             "around the origin")
        return u_hat

    def _tightened_state(self, i: int, z: Polytope, sigma: Polytope) -> Optional[Polytope]:
        x = self.x_sets[i]
        if x is None:
            return None
        x_hat = x.pontryagin_difference(z.minkowski_sum(sigma)).remove_redundancy()
        if x_hat.is_empty() or (x_hat.b <= INTERIOR_MARGIN).any():
            raise ValueError(f"state_sets: X̂ of {self.names[i]} = X_i ⊖ (Z_i ⊕ Σ_i) has no interior "
                             "around the origin")
        return x_hat

    def _terminal_sets(self, x_hat: list[Optional[Polytope]], u_hat: list[Optional[Polytope]],
                       joints: list[Optional[LocalJoint]]) -> tuple[list[Polytope], FloatArray]:
        shapes = []
        for i in range(self.m):
            u_hat_i = u_hat[i]
            by_input = None if u_hat_i is None else u_hat_i.preimage(self.k[i])  # {x : K_i x ∈ Û_i}
            admissible = [s for s in (x_hat[i], by_input) if s is not None]
            if not admissible:
                raise ValueError(f"input_sets: {self.names[i]} has neither state nor input constraints, "
                                 "so no bounded terminal set can be designed")
            bound = admissible[0] if len(admissible) == 1 else admissible[0].intersect(admissible[1])
            shapes.append(self._contractive_shape(self.f_ctrl[i], bound))
        blocks = self._blocks(self.f_ctrl)
        rows = [_invariance_rows(i, blocks[i], shapes, np.zeros(len(shapes[i].b)))
                + self._terminal_joint_rows(i, shapes, joints[i]) for i in range(self.m)]
        f = self._scalings(rows, "Assumption 3 (ii)–(iii): X̂^F invariant for A + B K, and inside the "
                                 "tightened regional constraints")
        return [shape.scale(fi) for shape, fi in zip(shapes, f)], f

    def _terminal_weights(self) -> tuple[list[FloatArray], float]:
        """P_i = γ P_i⁰ with γ the least scale meeting (3.18) for the coupled F = A + B K."""
        t = self.tuning
        q_l = [t.state_weight * np.eye(f.shape[0]) + t.input_weight * k.T @ k
               for f, k in zip(self.f_ctrl, self.k)]
        p0 = [dlyap(f, q) for f, q in zip(self.f_ctrl, q_l)]
        gamma = 0.0
        for batch in self.batches:  # (3.18) holds for the whole F if it holds on every batch
            f = self._collective(self.f_ctrl, batch)
            p0_all = _assembled(self.part, batch, [p0[i] for i in batch])
            ql_all = _assembled(self.part, batch, [q_l[i] for i in batch])
            decrease = p0_all - f.T @ p0_all @ f
            decrease = 0.5 * (decrease + decrease.T)
            try:
                chol = np.linalg.cholesky(decrease)
            except np.linalg.LinAlgError:
                raise ValueError("Assumption 3 (v): the block-diagonal Lyapunov weight of the local "
                                 "A_ii + B_i K_i does not decrease along the coupled A + B K") from None
            inv = np.linalg.inv(chol)
            gamma = max(gamma, (1.0 + t.kappa) * float(np.linalg.eigvalsh(inv @ ql_all @ inv.T).max()))
        return [gamma * p for p in p0], gamma
