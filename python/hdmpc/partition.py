"""Partitioned models: subsystems, the coupling graph between them (from the matrices, or
sampled from a nonlinear model's sensitivities) and the block-structured terminal weight. Public
through `hdmpc.models`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Optional, Union

import numpy as np

from ._validate import FloatArray, as_vector
from .systems import LinearModel, NonlinearModel, dlqr, dlyap, spectral_radius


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
    has an entry of magnitude > `tol`, sorted (i first), from the nonzero pattern
    (`PartitionedModel.agent_pairs`)."""
    if matrix not in ("a", "b"):
        raise ValueError(f"matrix: expected 'a' or 'b', got {matrix!r}")
    lti = partition.linear_model()
    m = lti.a if matrix == "a" else lti.b
    return sorted(partition.agent_pairs(m, "states", "states" if matrix == "a" else "inputs", tol))


class CouplingGraph:
    """The agent graph of a partition: j is an in-neighbour of i when A_ij ≠ 0 or B_ij ≠ 0
    (j's state or input enters i's dynamics), and i is then an out-neighbour of j.

    Agents keep the partition's order everywhere (neighbour lists, colouring), so every scheme
    visits them in the same order in every run."""

    def __init__(self, partition: PartitionedModel) -> None:
        self.agents = tuple(s.name for s in partition.subsystems)
        by_x, by_u = partition.coupled_pairs()
        # Found from the non-zero pattern, not by visiting all M² pairs; sorted so that the
        # links keep the partition's order (target, then source).
        self.links: dict[tuple[str, str], Link] = {}
        for t, src in sorted(by_x | by_u):
            target, source = self.agents[t], self.agents[src]
            self.links[(target, source)] = Link(target, source, partition.a_block(target, source),
                                                partition.b_block(target, source), (t, src) in by_x,
                                                (t, src) in by_u)
        self._order = {a: k for k, a in enumerate(self.agents)}
        self._in: dict[str, list[str]] = {a: [] for a in self.agents}
        self._out: dict[str, list[str]] = {a: [] for a in self.agents}
        for target, source in self.links:
            self._in[target].append(source)
            self._out[source].append(target)

    def in_neighbours(self, agent: str) -> tuple[str, ...]:
        """Agents whose state or input enters `agent`'s dynamics."""
        return tuple(self._in[agent])

    def out_neighbours(self, agent: str) -> tuple[str, ...]:
        """Agents whose dynamics `agent`'s state or input enters."""
        return tuple(self._out[agent])

    def neighbours(self, agent: str) -> tuple[str, ...]:
        """In- and out-neighbours, in the partition's order."""
        either = set(self._in[agent]) | set(self._out[agent])
        return tuple(sorted(either, key=self._order.__getitem__))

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


COUPLING_SAMPLES = 32
"""Points of the state and input box (besides its centre) at which `PartitionedModel` samples a
nonlinear model's Jacobians for its coupling graph."""


def _box_points(lo: FloatArray, hi: FloatArray, centre: FloatArray, count: int, seed: int) -> FloatArray:
    """`centre`, then `count` points uniform in [lo, hi] (a fixed seed: the same graph every
    run); an infinite side is replaced by centre ∓ max(1, |centre|) (model units)."""
    reach = np.maximum(1.0, np.abs(centre))
    lo_, hi_ = np.where(np.isfinite(lo), lo, centre - reach), np.where(np.isfinite(hi), hi, centre + reach)
    rng = np.random.default_rng(seed)
    return np.vstack([centre[None, :], lo_ + (hi_ - lo_) * rng.random((count, lo.size))])


@dataclass(frozen=True)
class PartitionedModel:
    """A discrete LTI model split into non-overlapping subsystems (spec chapter 3, eq. 3.2).

    Subsystem i sees x_i⁺ = A_ii x_i + B_ii u_i + Σ_j (A_ij x_j + B_ij u_j); j is a neighbour of i
    when A_ij or B_ij is non-zero (magnitude above `coupling_tol`).

    `model` may also be a `NonlinearModel`; a `PlantDesign` built from that model then finds
    the graph (`linearized`). The graph is of the model's one-sample map F (the RK4 map of a
    continuous f, f itself for a discrete one: what the controllers predict with), not of f:
    j's states enter i's dynamics when ∂F_i/∂x_j has an entry that is non-zero at one of
    1 + `COUPLING_SAMPLES` points (the operating point and 32 uniform ones of the design's state
    and input box, drawn with a fixed seed), likewise for its inputs. A structurally zero
    entry is one that is exactly zero at every sample. For a continuous f each RK4 stage
    reaches one neighbour further, so F usually couples agents that f's Jacobian does not
    (a chain of masses with 4 substeps: every mass within 16 links). Sampling cannot prove a
    zero: a coupling that only acts outside the samples is missed, so declare it.

    `coupling`: the graph declared instead, as (target, source, "states" | "inputs") triples
    (source's states or inputs enter target's dynamics). It must cover the pattern found
    (the matrices' above `coupling_tol`, or the sampled Jacobians'; ValueError naming the first
    missing link otherwise) and may add links (they carry zero blocks where the model has none).
    """

    model: Union[LinearModel, NonlinearModel]
    subsystems: tuple[Subsystem, ...]
    coupling_tol: float = field(default=0.0)
    coupling: Optional[Iterable[tuple[str, str, str]]] = None

    def __post_init__(self) -> None:
        if not isinstance(self.model, (LinearModel, NonlinearModel)):
            raise TypeError(f"model: expected a LinearModel or a NonlinearModel, got "
                            f"{type(self.model).__name__}")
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
        if self.coupling is not None:
            object.__setattr__(self, "coupling", self._declared(self.coupling))
            if isinstance(self.model, LinearModel):
                self._check_declared(self._matrix_pairs(), "the model's A_ij, B_ij")

    @property
    def linear(self) -> bool:
        return isinstance(self.model, LinearModel)

    def linear_model(self) -> LinearModel:
        """`model`, which must be linear (ValueError naming `model` for a NonlinearModel's
        partition, whose blocks are its design's linearisation's)."""
        if not isinstance(self.model, LinearModel):
            raise ValueError("model: this partition is of a NonlinearModel; its blocks are those of the "
                             "linearisation a PlantDesign makes (`design.partition`)")
        return self.model

    def _declared(self, coupling: Iterable[tuple[str, str, str]]) -> tuple[tuple[str, str, str], ...]:
        """The declared links as (target, source, kind) triples, checked."""
        names = [s.name for s in self.subsystems]
        out = []
        for k, item in enumerate(coupling):
            if not (isinstance(item, (tuple, list)) and len(item) == 3):
                raise ValueError(f"coupling[{k}]: expected (target, source, 'states' or 'inputs'), "
                                 f"got {item!r}")
            target, source, kind = item
            for role, name in (("target", target), ("source", source)):
                if name not in names:
                    raise ValueError(f"coupling[{k}]: {role} {name!r} is not a subsystem ({names})")
            if kind not in ("states", "inputs"):
                raise ValueError(f"coupling[{k}]: expected kind 'states' or 'inputs', got {kind!r}")
            if target == source:
                raise ValueError(f"coupling[{k}]: an agent is not its own neighbour ({target!r})")
            out.append((str(target), str(source), str(kind)))
        return tuple(sorted(set(out)))

    def _declared_pairs(self) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        assert self.coupling is not None
        order = {s.name: k for k, s in enumerate(self.subsystems)}
        by: dict[str, set[tuple[int, int]]] = {"states": set(), "inputs": set()}
        for target, source, kind in self.coupling:
            by[kind].add((order[target], order[source]))
        return by["states"], by["inputs"]

    def _matrix_pairs(self) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        m = self.model
        assert isinstance(m, LinearModel)
        return (self.agent_pairs(m.a, "states", "states", self.coupling_tol),
                self.agent_pairs(m.b, "states", "inputs", self.coupling_tol))

    def missing_links(self, found: tuple[set[tuple[int, int]], set[tuple[int, int]]],
                      have: Optional[tuple[set[tuple[int, int]], set[tuple[int, int]]]] = None
                      ) -> list[tuple[str, str, str]]:
        """The links of `found` ((i, j) pairs by states, by inputs) that `have` (default: this
        partition's graph, `coupled_pairs`) lacks, as (target, source, kind) triples."""
        have = self.coupled_pairs() if have is None else have
        names = [s.name for s in self.subsystems]
        return [(names[t], names[src], kind) for kind, h, need in zip(("states", "inputs"), have, found)
                for t, src in sorted(need - h)]

    def _check_declared(self, found: tuple[set[tuple[int, int]], set[tuple[int, int]]], where: str) -> None:
        """ValueError naming the first link of `found` that the declared `coupling` lacks."""
        missing = self.missing_links(found, self._declared_pairs())
        if missing:
            t, src, kind = missing[0]
            raise ValueError(f"coupling: misses ({t!r}, {src!r}, {kind!r}): {where} couple them "
                             f"({len(missing)} such link(s) missing)")

    def coupled_pairs(self) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        """(i, j), i ≠ j, agent indices: j's states enter i's dynamics (first set), j's inputs do
        (second): the declared `coupling` where given, else the matrices' pattern."""
        if not self.linear:
            raise ValueError("model: a PartitionedModel of a NonlinearModel has its coupling graph once a "
                             "PlantDesign takes it (`linearized`, over the design's box)")
        return self._declared_pairs() if self.coupling is not None else self._matrix_pairs()

    def sampled_pairs(self, x_box: tuple[object, object], u_box: tuple[object, object], x_op: object,
                      u_op: object) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        """The coupling of a nonlinear model's one-sample map found from its sensitivities at
        (x_op, u_op) and `COUPLING_SAMPLES` points of the box x_box = (x_min, x_max), u_box =
        (u_min, u_max) (absolute units; the class docstring says how)."""
        m = self.model
        if not isinstance(m, NonlinearModel):
            raise ValueError("model: sampling a coupling graph needs a NonlinearModel")
        xs = _box_points(as_vector("x_box[0]", x_box[0], m.nx, allow_inf=True),
                         as_vector("x_box[1]", x_box[1], m.nx, allow_inf=True),
                         as_vector("x_op", x_op, m.nx), COUPLING_SAMPLES, 0)
        us = _box_points(as_vector("u_box[0]", u_box[0], m.nu, allow_inf=True),
                         as_vector("u_box[1]", u_box[1], m.nu, allow_inf=True),
                         as_vector("u_op", u_op, m.nu), COUPLING_SAMPLES, 1)
        by_x, by_u = np.zeros((m.nx, m.nx)), np.zeros((m.nx, m.nu))
        # Point by point: K dense n_x × n_x blocks at once would not fit a large plant.
        for x, u in zip(xs, us):
            _, ax, au = m.step_sensitivities(x, u)
            by_x, by_u = np.maximum(by_x, np.abs(ax)), np.maximum(by_u, np.abs(au))
        return self.agent_pairs(by_x, "states", "states"), self.agent_pairs(by_u, "states", "inputs")

    def linearized(self, linear: LinearModel, x_box: tuple[object, object], u_box: tuple[object, object],
                   x_op: object, u_op: object) -> PartitionedModel:
        """The partition of `linear`, the linearisation of this partition's nonlinear model,
        with the nonlinear graph: the declared `coupling` (checked to cover the sampled one) or
        the sampled one (`sampled_pairs`), joined by the links `linear` itself has above
        `coupling_tol` (so the linear schemes keep every block of their model)."""
        found = self.sampled_pairs(x_box, u_box, x_op, u_op)
        if self.coupling is not None:
            self._check_declared(found, f"the model's sensitivities sampled at {COUPLING_SAMPLES + 1} points")
            found = self._declared_pairs()
        names = [s.name for s in self.subsystems]
        base = PartitionedModel(linear, self.subsystems, self.coupling_tol)
        lin_x, lin_u = base._matrix_pairs()
        triples = [(names[t], names[src], kind) for kind, pairs in (("states", found[0] | lin_x),
                                                                    ("inputs", found[1] | lin_u))
                   for t, src in pairs]
        return PartitionedModel(linear, self.subsystems, self.coupling_tol, coupling=triples)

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

    @cached_property
    def _by_name(self) -> dict[str, Subsystem]:
        return {s.name: s for s in self.subsystems}

    @cached_property
    def owners(self) -> dict[str, np.ndarray]:
        """The index of the agent owning each state ("states") and each input ("inputs")."""
        out = {}
        for kind, size in (("states", self.model.nx), ("inputs", self.model.nu)):
            owner = np.empty(size, dtype=np.int64)
            for k, sub in enumerate(self.subsystems):
                owner[list(getattr(sub, kind))] = k
            out[kind] = owner
        return out

    def agent_pairs(self, matrix: FloatArray, rows: str, cols: str, tol: float = 0.0) -> set[tuple[int, int]]:
        """(i, j), i ≠ j, for the agents whose blocks of `matrix` (rows indexed by the `rows`
        kind, "states" or "inputs", columns by `cols`) have an entry above `tol` in magnitude:
        O(entries), where visiting every pair of agents would be O(M²)."""
        r, c = np.nonzero(np.abs(matrix) > tol)
        i, j = self.owners[rows][r], self.owners[cols][c]
        keep = i != j
        return set(zip(i[keep].tolist(), j[keep].tolist()))

    def subsystem(self, name_or_index: str | int) -> Subsystem:
        if isinstance(name_or_index, int):
            if not 0 <= name_or_index < len(self.subsystems):
                raise ValueError(f"subsystem: expected an index in 0..{len(self.subsystems) - 1}")
            return self.subsystems[name_or_index]
        found = self._by_name.get(name_or_index)
        if found is None:
            raise ValueError(f"subsystem: expected one of {[s.name for s in self.subsystems]}")
        return found

    def a_block(self, i: str | int, j: str | int) -> FloatArray:
        si, sj = self.subsystem(i), self.subsystem(j)
        return self.linear_model().a[np.ix_(si.states, sj.states)]

    def b_block(self, i: str | int, j: str | int) -> FloatArray:
        si, sj = self.subsystem(i), self.subsystem(j)
        return self.linear_model().b[np.ix_(si.states, sj.inputs)]

    def c_block(self, i: str | int) -> FloatArray:
        s = self.subsystem(i)
        return self.linear_model().c[np.ix_(s.outputs, s.states)]

    def neighbours(self, i: str | int) -> tuple[str, ...]:
        """Subsystems whose state or input enters subsystem i's dynamics (its in-neighbours)."""
        return self.graph.in_neighbours(self.subsystem(i).name)

    def local_model(self, i: str | int) -> LinearModel:
        """(A_ii, B_ii, C_i): the subsystem alone, couplings dropped."""
        s = self.subsystem(i)
        c = self.c_block(i) if s.outputs else np.eye(len(s.states))
        return LinearModel(self.a_block(i, i), self.b_block(i, i), c, self.linear_model().ts_s)



@dataclass(frozen=True)
class StructuredTerminal:
    """A block-diagonal terminal weight P = diag(P_i) with block-diagonal terminal gains
    u_i = u_s,i − K_i (x_i − x_s,i), and the evidence that it is a control Lyapunov function of
    the whole plant: V_f(x⁺) − V_f(x) ≤ −(‖x‖²_Q + ‖Kx‖²_R) for x⁺ = (A − BK) x, checked block by
    block (`structured_terminal`)."""

    p: FloatArray
    """(n_x, n_x) block-diagonal."""
    gains: FloatArray
    """(n_u, n_x) K, block-diagonal: zero for the agents whose own dynamics A_ii are Schur."""
    margin: float
    """ε: the agents' local designs used Q_ii + ε I (0: the exact local solutions sufficed)."""
    worst_row: float
    """max over agents of λ_max(M_ii) + Σ_k ‖M_ik‖₂ for M = A_clᵀ P A_cl − P + Q + KᵀRK: ≤ 0
    proves M ≼ 0 (block Gershgorin), the decrease condition."""


def structured_terminal(partition: PartitionedModel, q: FloatArray, r: FloatArray,
                        margins: Sequence[float] = (0.0, 1e-3, 1e-2, 1e-1, 1.0)) -> StructuredTerminal:
    """A terminal weight that keeps each agent's cost local and the closed loop stable, built
    agent by agent (linear in M; no centralized Riccati equation).

    Agent i's block: where A_ii is Schur, the cost-to-go of its free response,
    P_i = A_iiᵀ P_i A_ii + Q_ii + ε I, with K_i = 0 (the terminal cost of Rawlings & Muske,
    IEEE TAC 38(10), 1993, for stable plants: every agent holds its steady input after the
    horizon); otherwise its LQR cost-to-go of (A_ii, B_ii, Q_ii + ε I, R_ii) and gain. The
    decrease condition of the whole plant is then checked on the blocks of
    M = A_clᵀ P A_cl − P + Q + KᵀRK (A_cl = A − BK, blocks only where agents are coupled): by
    block Gershgorin, M ≼ 0 when λ_max(M_ii) + Σ_{k≠i} ‖M_ik‖₂ ≤ 0 for every agent (Q and R
    block-diagonal by agent, as the distributed schemes require). The margin
    ε is the first of `margins` (relative to the largest entry of Q) that passes; the plant's
    coupling is what it must dominate. For a plant whose states are not coupled across agents
    (A block-diagonal) and Schur blocks, ε = 0 passes exactly: M = 0.

    Raises ValueError when no margin passes (the agents are coupled too strongly for a
    block-diagonal terminal weight)."""
    lti = partition.linear_model()
    a, b = lti.a, lti.b
    subs = partition.subsystems
    scale = max(float(np.abs(q).max()), 1e-12)
    graph = partition.graph
    order = {s.name: k for k, s in enumerate(subs)}
    # N(i): agent i and its in-neighbours, the blocks of row i of A_cl.
    rows = [[k] + [order[n] for n in graph.in_neighbours(s.name)] for k, s in enumerate(subs)]
    worst = np.inf
    for eps in margins:
        p_blocks, k_blocks = [], []
        for s in subs:
            xs, us = list(s.states), list(s.inputs)
            a_ii, q_ii = a[np.ix_(xs, xs)], q[np.ix_(xs, xs)] + eps * scale * np.eye(len(xs))
            if spectral_radius(a_ii) < 1.0:
                p_blocks.append(dlyap(a_ii, q_ii))
                k_blocks.append(np.zeros((len(us), len(xs))))
            else:
                k_i, p_i = dlqr(a_ii, b[np.ix_(xs, us)], q_ii, r[np.ix_(us, us)])
                p_blocks.append(p_i)
                k_blocks.append(k_i)
        worst = _decrease_check(partition, q, r, p_blocks, k_blocks, rows)
        if worst <= 1e-9 * max(float(np.abs(p).max()) for p in p_blocks):
            p_full, k_full = np.zeros_like(q), np.zeros((b.shape[1], a.shape[0]))
            for s, p_i, k_i in zip(subs, p_blocks, k_blocks):
                p_full[np.ix_(s.states, s.states)] = p_i
                k_full[np.ix_(s.inputs, s.states)] = k_i
            return StructuredTerminal(p_full, k_full, eps * scale, worst)
    raise ValueError(f"partition: no block-diagonal terminal weight passed the decrease check "
                     f"(margins up to {margins[-1]} × max Q; worst row {worst:.3g} > 0): the agents "
                     f"are coupled too strongly for one")


def _decrease_check(partition: PartitionedModel, q: FloatArray, r: FloatArray, p_blocks: list[FloatArray],
                    k_blocks: list[FloatArray], rows: list[list[int]]) -> float:
    """max over agents j of λ_max(M_jj) + Σ_{k≠j} ‖M_jk‖₂ for M = A_clᵀ P A_cl − P + Q + KᵀRK."""
    lti = partition.linear_model()
    a, b = lti.a, lti.b
    subs = partition.subsystems
    blocks: list[dict[int, FloatArray]] = [{} for _ in subs]
    for i, neighbours in enumerate(rows):
        xi = list(subs[i].states)
        a_cl = {j: a[np.ix_(xi, subs[j].states)] - b[np.ix_(xi, subs[j].inputs)] @ k_blocks[j]
                for j in neighbours}
        for j in neighbours:
            for k in neighbours:
                term = a_cl[j].T @ p_blocks[i] @ a_cl[k]
                blocks[j][k] = blocks[j][k] + term if k in blocks[j] else term
    worst = -np.inf
    for j, s in enumerate(subs):
        xs, us = list(s.states), list(s.inputs)
        own = blocks[j][j] - p_blocks[j] + q[np.ix_(xs, xs)] + k_blocks[j].T @ r[np.ix_(us, us)] @ k_blocks[j]
        off = sum(np.linalg.norm(m, 2) for k, m in blocks[j].items() if k != j)
        worst = max(worst, float(np.linalg.eigvalsh(0.5 * (own + own.T)).max()) + off)
    return worst
