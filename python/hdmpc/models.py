"""Linear models: discretisation, LQR, steady-state targets, and partitioned LTI systems.

Matrices are numpy arrays; the numerics run in the Rust core.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Optional

import numpy as np

from . import _core
from ._validate import FloatArray, as_matrix, as_vector, positive_float


def expm(a: object) -> FloatArray:
    """Matrix exponential e^A (Padé 13 with scaling and squaring)."""
    return _core.expm(as_matrix("a", a))


def discretize_zoh(a: object, b: object, ts: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretisation of ẋ = A x + B u with sampling time `ts` (s)."""
    a_ = as_matrix("a", a)
    b_ = as_matrix("b", b, rows=a_.shape[0])
    return _core.discretize_zoh(a_, b_, positive_float("ts", ts))


def dare(a: object, b: object, q: object, r: object) -> FloatArray:
    """Stabilising solution X of the discrete algebraic Riccati equation.

    Raises ValueError if (a, b) is not stabilisable or (q, a) not detectable.
    """
    a_ = as_matrix("a", a)
    b_ = as_matrix("b", b, rows=a_.shape[0])
    return _core.dare(a_, b_, as_matrix("q", q), as_matrix("r", r))


def spectral_radius(a: object) -> float:
    """max |λ_i(A)| of a square matrix."""
    a_ = as_matrix("a", a)
    if a_.shape[0] != a_.shape[1]:
        raise ValueError(f"a: expected a square matrix, got shape {a_.shape}")
    return float(_core.spectral_radius(a_))


def dlqr(a: object, b: object, q: object, r: object) -> tuple[FloatArray, FloatArray]:
    """Infinite-horizon discrete LQR: (K, X) with u = −K x."""
    a_ = as_matrix("a", a)
    b_ = as_matrix("b", b, rows=a_.shape[0])
    return _core.dlqr(a_, b_, as_matrix("q", q), as_matrix("r", r))


def steady_state_target(
    a: object, b: object, h: object, r: object, c: Optional[object] = None
) -> tuple[FloatArray, FloatArray, float]:
    """Steady state of x⁺ = A x + B u + c with H x_s = r: returns (x_s, u_s, residual norm).

    Least squares / minimum norm when the system [I − A, −B; H, 0] is not square.
    """
    a_ = as_matrix("a", a)
    nx = a_.shape[0]
    c_ = np.zeros(nx) if c is None else as_vector("c", c, nx)
    return _core.steady_state_target(
        a_, as_matrix("b", b, rows=nx), as_matrix("h", h, cols=nx), c_, as_vector("r", r)
    )


@dataclass(frozen=True)
class LinearModel:
    """x⁺ = A x + B u, y = C x (discrete, sampling time `ts_s` in s) or ẋ = A x + B u (ts_s = 0)."""

    a: FloatArray
    b: FloatArray
    c: FloatArray
    ts_s: float = 0.0

    def __post_init__(self) -> None:
        a = as_matrix("a", self.a)
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"a: expected a square matrix, got shape {a.shape}")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", as_matrix("b", self.b, rows=a.shape[0]))
        object.__setattr__(self, "c", as_matrix("c", self.c, cols=a.shape[0]))
        object.__setattr__(self, "ts_s", positive_float("ts_s", self.ts_s, allow_zero=True))

    @property
    def nx(self) -> int:
        return int(self.a.shape[0])

    @property
    def nu(self) -> int:
        return int(self.b.shape[1])

    @property
    def ny(self) -> int:
        return int(self.c.shape[0])

    def discretize(self, ts_s: float) -> LinearModel:
        """Zero-order-hold discretisation of a continuous model."""
        if self.ts_s != 0.0:
            raise ValueError(f"ts_s: model is already discrete (ts_s = {self.ts_s} s)")
        ad, bd = discretize_zoh(self.a, self.b, ts_s)
        return LinearModel(ad, bd, self.c, ts_s)


@dataclass(frozen=True)
class Subsystem:
    """Indices of one subsystem's states, inputs and outputs in the global model."""

    name: str
    states: tuple[int, ...]
    inputs: tuple[int, ...]
    outputs: tuple[int, ...] = ()


@dataclass(frozen=True)
class Link:
    """How agent `source` enters agent `target`'s dynamics: x_t⁺ = … + A_ts x_s + B_ts u_s."""

    target: str
    source: str
    a: FloatArray
    """A_ts (n_x,t × n_x,s); all zeros when only inputs couple."""
    b: FloatArray
    """B_ts (n_x,t × n_u,s); all zeros when only states couple."""
    through_states: bool
    through_inputs: bool


def connected_groups(n: int, pairs: Iterable[tuple[int, int]]) -> list[list[int]]:
    """The nodes 0..n−1 grouped by the undirected edges `pairs` (connected components): each
    group sorted, the groups in the order of their first node."""
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in pairs:
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return sorted(groups.values())


def coupled_blocks(partition: PartitionedModel, matrix: str, tol: float = 0.0) -> list[tuple[int, int]]:
    """The subsystem pairs (i, j), i ≠ j, whose block of the model's A ("a": A_ij) or B ("b": B_ij)
    has an entry of magnitude > `tol`, sorted (i first). Read from the matrix's nonzero pattern in
    one pass, so the cost is one scan of the matrix, not one per pair of subsystems."""
    if matrix not in ("a", "b"):
        raise ValueError(f"matrix: expected 'a' or 'b', got {matrix!r}")
    model = partition.model
    m = model.a if matrix == "a" else model.b
    kind = "states" if matrix == "a" else "inputs"
    row_owner, col_owner = np.empty(model.nx, dtype=np.intp), np.empty(m.shape[1], dtype=np.intp)
    for k, sub in enumerate(partition.subsystems):
        row_owner[list(sub.states)] = k
        col_owner[list(getattr(sub, kind))] = k
    rows, cols = np.nonzero(np.abs(m) > tol)
    pairs = np.unique(np.stack([row_owner[rows], col_owner[cols]], axis=1), axis=0)
    return [(int(i), int(j)) for i, j in pairs if i != j]


class CouplingGraph:
    """The agent graph of a partition: j is an in-neighbour of i when A_ij ≠ 0 or B_ij ≠ 0
    (j's state or input enters i's dynamics), and i is then an out-neighbour of j.

    Agents keep the partition's order everywhere (neighbour lists, colouring), so every scheme
    visits them in the same order in every run."""

    def __init__(self, partition: PartitionedModel) -> None:
        self.agents = tuple(s.name for s in partition.subsystems)
        tol = partition.coupling_tol
        by_x, by_u = (set(coupled_blocks(partition, m, tol)) for m in ("a", "b"))
        self.links: dict[tuple[str, str], Link] = {}
        for t, s in sorted(by_x | by_u):  # (target, source) in the partition's order
            target, source = self.agents[t], self.agents[s]
            self.links[(target, source)] = Link(target, source, partition.a_block(t, s),
                                                partition.b_block(t, s), (t, s) in by_x, (t, s) in by_u)

    def in_neighbours(self, agent: str) -> tuple[str, ...]:
        """Agents whose state or input enters `agent`'s dynamics."""
        return tuple(s for s in self.agents if (agent, s) in self.links)

    def out_neighbours(self, agent: str) -> tuple[str, ...]:
        """Agents whose dynamics `agent`'s state or input enters."""
        return tuple(t for t in self.agents if (t, agent) in self.links)

    def neighbours(self, agent: str) -> tuple[str, ...]:
        """In- and out-neighbours, in the partition's order."""
        return tuple(a for a in self.agents if (agent, a) in self.links or (a, agent) in self.links)

    def link(self, target: str, source: str) -> Link:
        return self.links[(target, source)]

    @property
    def state_coupled(self) -> bool:
        """Whether any agent's state enters another agent's dynamics."""
        return any(link.through_states for link in self.links.values())

    def colouring(self, extra_edges: Sequence[tuple[str, str]] = ()) -> list[tuple[str, ...]]:
        """Greedy colouring of the undirected graph (plus `extra_edges`), agents in the
        partition's order, each taking the smallest colour none of its coloured neighbours has:
        the agents of one colour are never adjacent, so they may solve in the same stage."""
        adjacent = {a: set(self.neighbours(a)) for a in self.agents}
        for a, b in extra_edges:
            adjacent[a].add(b)
            adjacent[b].add(a)
        colour: dict[str, int] = {}
        for a in self.agents:
            taken = {colour[b] for b in adjacent[a] if b in colour}
            colour[a] = min(c for c in range(len(self.agents)) if c not in taken)
        return [tuple(a for a in self.agents if colour[a] == c) for c in range(max(colour.values()) + 1)]


@dataclass(frozen=True)
class PartitionedModel:
    """A discrete LTI model split into non-overlapping subsystems (spec chapter 3, eq. 3.2).

    Subsystem i sees x_i⁺ = A_ii x_i + B_ii u_i + Σ_j (A_ij x_j + B_ij u_j); j is a neighbour of i
    when A_ij or B_ij is non-zero.
    """

    model: LinearModel
    subsystems: tuple[Subsystem, ...]
    coupling_tol: float = field(default=0.0)

    def __post_init__(self) -> None:
        if not self.subsystems:
            raise ValueError("subsystems: expected at least one subsystem")
        names = [s.name for s in self.subsystems]
        if len(set(names)) != len(names):
            raise ValueError(f"subsystems: expected distinct names, got {names}")
        for s in self.subsystems:
            if not s.states:
                raise ValueError(f"subsystems: agent {s.name!r} has no states")
        for kind, size in (("states", self.model.nx), ("inputs", self.model.nu)):
            self._check_cover(kind, size)
        bad = [s.name for s in self.subsystems if any(not 0 <= i < self.model.ny for i in s.outputs)]
        if bad:
            raise ValueError(f"subsystems: outputs of {bad} outside 0..{self.model.ny - 1}")

    def _check_cover(self, kind: str, size: int) -> None:
        """Each of the model's states (inputs) in exactly one agent; the error names the agents."""
        owners: dict[int, list[str]] = {}
        for s in self.subsystems:
            for i in getattr(s, kind):
                owners.setdefault(int(i), []).append(s.name)
        outside = {i: o for i, o in owners.items() if not 0 <= i < size}
        if outside:
            i, o = next(iter(outside.items()))
            raise ValueError(f"subsystems: agent {o[0]!r} lists {kind[:-1]} {i}, outside 0..{size - 1}")
        shared = {i: o for i, o in owners.items() if len(o) > 1}
        if shared:
            i, o = next(iter(shared.items()))
            raise ValueError(f"subsystems: {kind[:-1]} {i} is in agents {o} (expected exactly one)")
        missing = [i for i in range(size) if i not in owners]
        if missing:
            raise ValueError(f"subsystems: {kind} {missing} are in no agent (expected each in exactly one)")

    @cached_property
    def graph(self) -> CouplingGraph:
        """The agent graph (in- and out-neighbours by A_ij, B_ij ≠ 0, colouring)."""
        return CouplingGraph(self)

    def subsystem(self, name_or_index: str | int) -> Subsystem:
        if isinstance(name_or_index, int):
            if not 0 <= name_or_index < len(self.subsystems):
                raise ValueError(f"subsystem: expected an index in 0..{len(self.subsystems) - 1}")
            return self.subsystems[name_or_index]
        for s in self.subsystems:
            if s.name == name_or_index:
                return s
        raise ValueError(f"subsystem: expected one of {[s.name for s in self.subsystems]}")

    def a_block(self, i: str | int, j: str | int) -> FloatArray:
        si, sj = self.subsystem(i), self.subsystem(j)
        return self.model.a[np.ix_(si.states, sj.states)]

    def b_block(self, i: str | int, j: str | int) -> FloatArray:
        si, sj = self.subsystem(i), self.subsystem(j)
        return self.model.b[np.ix_(si.states, sj.inputs)]

    def c_block(self, i: str | int) -> FloatArray:
        s = self.subsystem(i)
        return self.model.c[np.ix_(s.outputs, s.states)]

    def neighbours(self, i: str | int) -> tuple[str, ...]:
        """Subsystems whose state or input enters subsystem i's dynamics (its in-neighbours)."""
        return self.graph.in_neighbours(self.subsystem(i).name)

    def local_model(self, i: str | int) -> LinearModel:
        """(A_ii, B_ii, C_i): the subsystem alone, couplings dropped."""
        s = self.subsystem(i)
        c = self.c_block(i) if s.outputs else np.eye(len(s.states))
        return LinearModel(self.a_block(i, i), self.b_block(i, i), c, self.model.ts_s)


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

    def solve(self, r: object, c: Optional[object] = None) -> Optional[tuple[FloatArray, FloatArray]]:
        """(x_s, u_s) for the set-point deviation r and the additive term c, or None when no
        steady state lies within the limits."""
        c_ = np.zeros(self.nx) if c is None else as_vector("c", c, self.nx)
        return self._core.solve(as_vector("r", r, self.nt), c_)

    def admissible(self, x_s: FloatArray, u_s: FloatArray, tol: float = 1e-9) -> bool:
        """Whether a steady state lies inside the limits (to `tol`)."""
        z = np.concatenate([x_s, u_s])
        return bool(np.all(z >= self.lower - tol) and np.all(z <= self.upper + tol))
