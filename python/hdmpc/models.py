"""Linear models: discretisation, LQR, steady-state targets, and partitioned LTI systems.

Matrices are numpy arrays; the numerics run in the Rust core.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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
        for kind, size in (("states", self.model.nx), ("inputs", self.model.nu)):
            used = sorted(i for s in self.subsystems for i in getattr(s, kind))
            if used != list(range(size)):
                raise ValueError(
                    f"subsystems: expected the {kind} 0..{size - 1} each in exactly one subsystem, "
                    f"got {used}"
                )
        names = [s.name for s in self.subsystems]
        if len(set(names)) != len(names):
            raise ValueError(f"subsystems: expected distinct names, got {names}")
        bad = [s.name for s in self.subsystems if any(not 0 <= i < self.model.ny for i in s.outputs)]
        if bad:
            raise ValueError(f"subsystems: outputs of {bad} outside 0..{self.model.ny - 1}")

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
        """Subsystems whose state or input enters subsystem i's dynamics."""
        me = self.subsystem(i)
        coupled = []
        for other in self.subsystems:
            if other.name == me.name:
                continue
            a_ij = np.abs(self.a_block(me.name, other.name))
            b_ij = np.abs(self.b_block(me.name, other.name))
            if (a_ij > self.coupling_tol).any() or (b_ij > self.coupling_tol).any():
                coupled.append(other.name)
        return tuple(coupled)

    def local_model(self, i: str | int) -> LinearModel:
        """(A_ii, B_ii, C_i): the subsystem alone, couplings dropped."""
        s = self.subsystem(i)
        c = self.c_block(i) if s.outputs else np.eye(len(s.states))
        return LinearModel(self.a_block(i, i), self.b_block(i, i), c, self.model.ts_s)
