"""Polytopic and zonotopic sets and the invariant sets of (tube) MPC, computed in Rust.

Conventions
-----------
* ``Polytope(A, b)`` is the H-representation {x : A x ≤ b}. Rows are stored scaled to unit
  Euclidean norm (``P.A``, ``P.b`` return the scaled rows), so every ``tol`` is a *distance in the
  units of x*; zero rows are dropped (or make the set empty when 0 ≤ b_i fails). No rows: ℝⁿ.
* Vertices are rows: an array of shape (k, n).
* Support function h_P(d) = sup{dᵀx : x ∈ P}: +inf when P is unbounded along d, -inf for ∅.
* Empty sets: ``is_empty()`` is True when even A x ≤ b + tol has no solution. ∅ ⊆ every set,
  ∅ ⊕ Q = ∅, M ∅ = ∅, ∅ ⊖ Q = ∅, and (a documented choice, as MPT3) P ⊖ ∅ = P.
* P ⊖ P = {0} for bounded P (not ∅ as in MPT3).
* Lower-dimensional (flat) sets are handled, not refused: their affine hull is found from the
  implicit equalities (LP duals) and vertices are enumerated inside it; flat hulls are stored
  with pairs of opposite rows. Their volume is 0.
* Vertex enumeration, hulls, Minkowski sums, volume and non-invertible linear maps need a
  *bounded* set (ValueError otherwise). Enumeration is a double description method: fine in
  the low dimensions of control sets (≤ 4–5), exponential in general.
* Tolerances: ``tol`` defaults to ``DEFAULT_TOL`` = 1e-7 everywhere; sets far from unit size
  may need another value. The LPs run at Clarabel's 1e-8, and an optimum is then moved onto its
  active rows wherever the KKT conditions certify that point (nearly always), so a support
  value is exact to round-off even at a sharp vertex, whose large duals would magnify the
  1e-8. Iteration limits raise ValueError naming ``max_iterations``.
* ``P == Q`` is ``P.equals(Q)`` (mutual containment within ``DEFAULT_TOL``, two LPs per row);
  polytopes are therefore not hashable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np

from . import _core
from ._validate import FloatArray, as_matrix, as_vector, positive_float, positive_int

__all__ = [
    "DEFAULT_MAX_ITERATIONS",
    "DEFAULT_TOL",
    "InvariantResult",
    "MrpiResult",
    "Polytope",
    "Zonotope",
    "max_control_invariant",
    "max_positively_invariant",
    "mrpi_outer",
]

DEFAULT_TOL = 1e-7
DEFAULT_MAX_ITERATIONS = 200


def _tol(value: Any) -> float:
    return positive_float("tol", value)


def _directions(name: str, d: Any, n: int) -> tuple[FloatArray, bool]:
    """Return d as a (k, n) array and whether a single (n,) vector was given."""
    if np.ndim(d) <= 1:
        return as_vector(name, d, n).reshape(1, n), True
    return as_matrix(name, d, cols=n), False


class Polytope:
    """The H-polytope {x : A x ≤ b} (see the module docstring for the conventions)."""

    __slots__ = ("_core",)
    __hash__ = None  # type: ignore[assignment]

    def __init__(self, A: Any, b: Any) -> None:
        A = as_matrix("A", A)
        if A.shape[1] == 0:
            raise ValueError("A: expected at least one column (dimension ≥ 1)")
        self._core = _core.Polytope(A, as_vector("b", b, A.shape[0]))

    @classmethod
    def _wrap(cls, core: _core.Polytope) -> Polytope:
        p = cls.__new__(cls)
        p._core = core
        return p

    @classmethod
    def from_box(cls, lb: Any, ub: Any) -> Polytope:
        """The box lb ≤ x ≤ ub; ±inf bounds give no row."""
        lb = as_vector("lb", lb, allow_inf=True)
        ub = as_vector("ub", ub, lb.shape[0], allow_inf=True)
        if lb.shape[0] == 0:
            raise ValueError("lb: expected at least one entry")
        if (lb > ub).any():
            raise ValueError("lb: expected lb ≤ ub elementwise")
        return cls._wrap(_core.Polytope.from_box(lb, ub))

    @classmethod
    def from_vertices(cls, V: Any, tol: float = DEFAULT_TOL) -> Polytope:
        """Convex hull of the rows of V (shape (k, n)); k = 0 gives ∅. Redundant points are
        fine; points closer than `tol` to a facet count as on it."""
        V = as_matrix("V", V)
        if V.shape[1] == 0:
            raise ValueError("V: expected at least one column (dimension ≥ 1)")
        return cls._wrap(_core.Polytope.from_vertices(V, _tol(tol)))

    @classmethod
    def empty(cls, n: int) -> Polytope:
        """The empty set in ℝⁿ."""
        n = positive_int("n", n)
        return cls._wrap(_core.Polytope(np.vstack([np.eye(1, n), -np.eye(1, n)]), -np.ones(2)))

    @property
    def A(self) -> FloatArray:  # noqa: N802 (the set's name in the literature)
        return self._core.a

    @property
    def b(self) -> FloatArray:
        return self._core.b

    @property
    def dim(self) -> int:
        return self._core.dim

    def _other(self, Q: Any, name: str = "Q") -> _core.Polytope:
        if not isinstance(Q, Polytope):
            raise TypeError(f"{name}: expected a Polytope, got {type(Q).__name__}")
        if Q.dim != self.dim:
            raise ValueError(f"{name}: expected a set in dimension {self.dim}, got dimension {Q.dim}")
        return Q._core

    def support(self, d: Any) -> Union[float, FloatArray]:
        """h_P(d) for d of shape (n,) (a float) or (k, n) (an array of k values); one LP each.
        +inf where unbounded, -inf for the empty set."""
        dirs, single = _directions("d", d, self.dim)
        values = np.array([self._core.support(row) for row in dirs])
        return float(values[0]) if single else values

    def contains(self, x: Any, tol: float = DEFAULT_TOL) -> Union[bool, np.ndarray]:
        """Whether A x ≤ b + tol, for x of shape (n,) (a bool) or (k, n) (a bool array)."""
        pts, single = _directions("x", x, self.dim)
        inside = (pts @ self.A.T <= self.b + _tol(tol)).all(axis=1)
        return bool(inside[0]) if single else inside

    def contains_set(self, Q: Polytope, tol: float = DEFAULT_TOL) -> bool:
        """Q ⊆ P within tol (h_Q(a_i) ≤ b_i + tol for every row of P). ∅ ⊆ P always."""
        return self._core.contains_set(self._other(Q), _tol(tol))

    def equals(self, Q: Polytope, tol: float = DEFAULT_TOL) -> bool:
        """P ⊆ Q and Q ⊆ P, each within tol."""
        return self._core.equals(self._other(Q), _tol(tol))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        return other.dim == self.dim and self.equals(other)

    def is_empty(self, tol: float = DEFAULT_TOL) -> bool:
        """True when A x ≤ b + tol has no solution (one LP)."""
        return self._core.is_empty(_tol(tol))

    def is_bounded(self, tol: float = DEFAULT_TOL) -> bool:
        """True for bounded (and for empty) sets; 2n LPs."""
        return self._core.is_bounded(_tol(tol))

    def chebyshev_ball(self, tol: float = DEFAULT_TOL) -> tuple[FloatArray, float]:
        """(centre, radius) of a largest inscribed Euclidean ball; radius 0 for flat sets.
        ValueError for ∅ and for sets with balls of any radius."""
        return self._core.chebyshev_ball(_tol(tol))

    def bounding_box(self, tol: float = DEFAULT_TOL) -> tuple[FloatArray, FloatArray]:
        """(lb, ub) of the tightest enclosing box, ±inf where unbounded; ValueError for ∅."""
        return self._core.bounding_box(_tol(tol))

    def linear_map(self, M: Any, tol: float = DEFAULT_TOL) -> Polytope:
        """The image M P for any M of shape (k, n), also singular or non-square (then P must be
        bounded: the image is the hull of the mapped vertices, flat if rank M < k)."""
        M = as_matrix("M", M, cols=self.dim)
        if M.shape[0] == 0:
            raise ValueError("M: expected at least one row")
        return Polytope._wrap(self._core.linear_map(M, _tol(tol)))

    def preimage(self, M: Any) -> Polytope:
        """{x : M x ∈ P} for M of shape (n, k)."""
        M = as_matrix("M", M, rows=self.dim)
        if M.shape[1] == 0:
            raise ValueError("M: expected at least one column")
        return Polytope._wrap(self._core.preimage(M))

    def translate(self, t: Any) -> Polytope:
        """P + t."""
        return Polytope._wrap(self._core.translate(as_vector("t", t, self.dim)))

    def scale(self, factor: float) -> Polytope:
        """factor·P for factor > 0."""
        return Polytope._wrap(self._core.scale(positive_float("factor", factor)))

    def intersect(self, Q: Polytope) -> Polytope:
        return Polytope._wrap(self._core.intersect(self._other(Q)))

    def minkowski_sum(self, Q: Polytope, tol: float = DEFAULT_TOL) -> Polytope:
        """P ⊕ Q (both bounded): hull of the pairwise vertex sums. ∅ ⊕ Q = ∅."""
        return Polytope._wrap(self._core.minkowski_sum(self._other(Q), _tol(tol)))

    def pontryagin_difference(self, Q: Polytope, tol: float = DEFAULT_TOL) -> Polytope:
        """P ⊖ Q = {x : x + Q ⊆ P} = {A x ≤ b − h_Q(a_i)} (rows kept, possibly redundant).
        P ⊖ P = {0}; P ⊖ ∅ = P; ∅ when Q is unbounded along a row of P."""
        return Polytope._wrap(self._core.pontryagin_difference(self._other(Q), _tol(tol)))

    def remove_redundancy(self, tol: float = DEFAULT_TOL) -> Polytope:
        """The same set without rows that are implied by the others within tol (one LP per row)."""
        return Polytope._wrap(self._core.remove_redundancy(_tol(tol)))

    def vertices(self, tol: float = DEFAULT_TOL) -> FloatArray:
        """Vertices as rows, shape (k, n) (k = 0 for ∅); ValueError if unbounded."""
        return self._core.vertices(_tol(tol))

    def volume(self, tol: float = DEFAULT_TOL) -> float:
        """n-dimensional volume (0 for ∅ and flat sets); ValueError if unbounded."""
        return self._core.volume(_tol(tol))

    def __repr__(self) -> str:
        return f"Polytope(dim={self.dim}, rows={self.A.shape[0]})"


class Zonotope:
    """{c + G ξ : ‖ξ‖∞ ≤ 1} with `generators` G of shape (n, m), one generator per column."""

    __slots__ = ("_core",)

    def __init__(self, center: Any, generators: Any) -> None:
        center = as_vector("center", center)
        if center.shape[0] == 0:
            raise ValueError("center: expected at least one entry")
        G = as_matrix("generators", generators, rows=center.shape[0])
        self._core = _core.Zonotope(center, G)

    @classmethod
    def _wrap(cls, core: _core.Zonotope) -> Zonotope:
        z = cls.__new__(cls)
        z._core = core
        return z

    @property
    def center(self) -> FloatArray:
        return self._core.center

    @property
    def generators(self) -> FloatArray:
        return self._core.generators

    @property
    def dim(self) -> int:
        return self._core.dim

    def support(self, d: Any) -> Union[float, FloatArray]:
        """Exact cᵀd + ‖Gᵀd‖₁ for d of shape (n,) or (k, n)."""
        dirs, single = _directions("d", d, self.dim)
        values = dirs @ self.center + np.abs(dirs @ self.generators).sum(axis=1)
        return float(values[0]) if single else values

    def minkowski_sum(self, Z: Zonotope) -> Zonotope:
        if not isinstance(Z, Zonotope):
            raise TypeError(f"Z: expected a Zonotope, got {type(Z).__name__}")
        if Z.dim != self.dim:
            raise ValueError(f"Z: expected a set in dimension {self.dim}, got dimension {Z.dim}")
        return Zonotope._wrap(self._core.minkowski_sum(Z._core))

    def linear_map(self, M: Any) -> Zonotope:
        M = as_matrix("M", M, cols=self.dim)
        if M.shape[0] == 0:
            raise ValueError("M: expected at least one row")
        return Zonotope._wrap(self._core.linear_map(M))

    def to_polytope(self, tol: float = DEFAULT_TOL) -> Polytope:
        """Exact H-rep (facet normals orthogonal to r − 1 generators, r = dim of the affine
        hull); generators shorter than tol are dropped. Refuses more than 2·10⁵ candidate facets."""
        return Polytope._wrap(self._core.to_polytope(_tol(tol)))

    def __repr__(self) -> str:
        return f"Zonotope(dim={self.dim}, generators={self.generators.shape[1]})"


@dataclass(frozen=True)
class MrpiResult:
    """F(α, s) = (1 − α)⁻¹ ⊕_{i<s} Aⁱ W, with F_∞ ⊆ set ⊆ F_∞ ⊕ {‖x‖∞ ≤ eps}.

    `m_s` is M(s) of RKKM05 eq. (13) (F_s ⊆ {‖x‖∞ ≤ M(s)}); `zonotope` is the same set as a
    Zonotope when W is one (exact generators, no enumeration), else None."""

    set: Polytope
    s: int
    alpha: float
    m_s: float
    zonotope: Optional[Zonotope]


@dataclass(frozen=True)
class InvariantResult:
    set: Polytope
    iterations: int


def _dynamics(A: Any, n: int, set_name: str) -> FloatArray:
    A = as_matrix("A", A)
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    if A.shape[0] != n:
        raise ValueError(f"{set_name}: expected a set in dimension {A.shape[0]}, got dimension {n}")
    return A


def _set_arg(name: str, value: Any) -> Union[_core.Polytope, _core.Zonotope]:
    if not isinstance(value, (Polytope, Zonotope)):
        raise TypeError(f"{name}: expected a Polytope or Zonotope, got {type(value).__name__}")
    return value._core


def mrpi_outer(
    A: Any,
    W: Union[Polytope, Zonotope],
    eps: float,
    *,
    max_iterations: int = 1000,
    tol: float = DEFAULT_TOL,
) -> MrpiResult:
    """ε-outer approximation of the minimal RPI set of x⁺ = A x + w, w ∈ W (Raković, Kerrigan,
    Kouramas, Mayne, IEEE TAC 50(3), 2005, Algorithm 1): the smallest s with
    α = max_i h_W((Aˢ)ᵀ f_i)/g_i ≤ ε/(ε + M(s)). A must be Schur and W bounded with the origin in
    its interior (distance > tol to every facet), else ValueError naming A or W. A zonotope W
    keeps F_s as generators (exact); a polytope W sums vertex sets with hull pruning each step.
    More than `max_iterations` terms raise ValueError."""
    w = _set_arg("W", W)
    A = _dynamics(A, W.dim, "W")
    eps = positive_float("eps", eps)
    max_iterations = positive_int("max_iterations", max_iterations)
    core_set, zono, s, alpha, m_s = _core.mrpi_outer(A, w, eps, max_iterations, _tol(tol))
    return MrpiResult(
        Polytope._wrap(core_set), s, alpha, m_s, None if zono is None else Zonotope._wrap(zono)
    )


def max_positively_invariant(
    A: Any,
    X: Polytope,
    W: Optional[Union[Polytope, Zonotope]] = None,
    *,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    tol: float = DEFAULT_TOL,
) -> InvariantResult:
    """Largest O ⊆ X with A O ⊕ W ⊆ O (W = None: {0}), by Gilbert & Tan (1991): rows
    H Aᵏ x ≤ h − Σ_{j<k} h_W((H Aʲ)ᵀ) appended while some are violated (by more than tol).
    Returns ∅ when no such set exists (e.g. W too large). Finite determination needs, e.g.,
    A Schur and X bounded with 0 inside; otherwise ValueError after `max_iterations`."""
    if not isinstance(X, Polytope):
        raise TypeError(f"X: expected a Polytope, got {type(X).__name__}")
    A = _dynamics(A, X.dim, "X")
    w = None
    if W is not None:
        w = _set_arg("W", W)
        if W.dim != X.dim:
            raise ValueError(f"W: expected a set in dimension {X.dim}, got dimension {W.dim}")
    max_iterations = positive_int("max_iterations", max_iterations)
    core_set, iterations = _core.max_positively_invariant(A, X._core, w, max_iterations, _tol(tol))
    return InvariantResult(Polytope._wrap(core_set), iterations)


def max_control_invariant(
    A: Any,
    B: Any,
    X: Polytope,
    U: Polytope,
    *,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    tol: float = DEFAULT_TOL,
) -> InvariantResult:
    """Largest C ⊆ X such that every x ∈ C has some u ∈ U with A x + B u ∈ C: the iteration
    C_{k+1} = Pre(C_k) ∩ C_k (as MPT3's invariantSet), Pre by vertex enumeration in (x, u) and
    projection; stops when C_k ⊆ C_{k+1} within tol. X and U must be bounded and non-empty.
    Returns ∅ when no non-empty control invariant subset exists; ValueError after
    `max_iterations` (C∞ need not be finitely determined)."""
    for name, value in (("X", X), ("U", U)):
        if not isinstance(value, Polytope):
            raise TypeError(f"{name}: expected a Polytope, got {type(value).__name__}")
    A = _dynamics(A, X.dim, "X")
    B = as_matrix("B", B, rows=X.dim, cols=U.dim)
    max_iterations = positive_int("max_iterations", max_iterations)
    core_set, iterations = _core.max_control_invariant(
        A, B, X._core, U._core, max_iterations, _tol(tol)
    )
    return InvariantResult(Polytope._wrap(core_set), iterations)


