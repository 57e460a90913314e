"""Disturbance models of the offset-free estimators, chosen to fit the plant.

The estimators augment x⁺ = A x + B u, y = C x with a constant disturbance d (n_d entries):

    x⁺ = A x + B u + B_d d,   d⁺ = d,   y = C x + C_d d.

Choices (`MpcTuning(disturbance=...)`):

- "state": B_d = I, C_d = 0 (Maeder & Morari, CDC 2007, with n_d = n_x): a disturbance on every
  state equation. Needs every state measured (rank C = n_x); the four-tank's.
- "output": B_d = 0, C_d = I (n_d = n_y; "the most common choice", Pannocchia & Bemporad, IEEE
  TAC 52(6), 2007). Fails where A has an eigenvalue at 1 (integrators).
- "input": B_d = B, C_d = 0 (n_d = n_u; with n_u > n_y, B V_{n_y}: the n_y input directions of
  largest gain, V from the SVD of B): works on integrating plants without an invariant zero at
  z = 1.
- (B_d, C_d): the user's own.
- "auto" (default): the first of "state", "output", "input" that passes the checks below.

Checks, in order (each failure is a ValueError naming the agent, the condition and the choices):

1. (A, C) detectable: every mode with |λ| ≥ 1 is seen in y (PBH test).
2. The augmented model is detectable: n_d ≤ n_y and rank [[I − A, −B_d], [C, C_d]] = n_x + n_d
   (Rawlings, Mayne & Diehl 2017, Lemma 1.8; Pannocchia & Rawlings, AIChE J. 49(2), 2003).
3. Offset-free tracking of the tracked outputs H x: each row of H is a combination of the
   measured outputs (H = T C), and either n_d = n_y (Pannocchia & Rawlings 2003: at steady state
   the innovation is then zero, whatever K) or, for n_d < n_y, the steady-state tracking error
   left by an innovation e in the kernel of the filter's disturbance gain L_d,
   T [I + C ((I − A + B K)⁻¹ − I) L_x] e, vanishes for the unconstrained law u = u_s − K (x̂ − x_s)
   with K the LQR gain of the tuning's (Q, R) (the condition of Maeder, Borrelli & Morari,
   Automatica 45(10), 2009, derived for this filter form, which corrects before it predicts).

With the disturbance model the controllers use B_d d̂ as the model's additive term and shift the
set-points by what d̂ adds to the tracked outputs, T C_d d̂. State limits stay on x.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from ._validate import FloatArray, as_matrix
from .models import LinearModel, dare, dlqr

DisturbanceChoice = Union[str, tuple[object, object]]
""""auto", "state", "output", "input" or an explicit pair (B_d, C_d)."""
DisturbanceSetting = Union[DisturbanceChoice, Mapping[str, DisturbanceChoice]]
"""A choice for every estimator, or one per agent by name (agents not named: "auto")."""

DISTURBANCE_CHOICES = ("auto", "state", "output", "input")
AUTO_ORDER = ("state", "output", "input")
CHOICES_TEXT = "choices: 'auto', 'state', 'output', 'input', an explicit (B_d, C_d), or offset_free=False"

RANK_TOL = 1e-9
"""Relative singular-value tolerance of the rank and detectability tests."""
MARGINAL = 1e-9
"""Modes with |λ| ≥ 1 − MARGINAL count as not decaying (integrators included)."""
OFFSET_TOL = 1e-8
"""Relative size below which the n_d < n_y tracking-error map counts as zero."""


@dataclass(frozen=True)
class DisturbanceModel:
    """B_d (n_x × n_d), C_d (n_y × n_d) and `tracked_d` = T C_d (n_t × n_d), what d adds to the
    tracked outputs. `kind`: "state", "output", "input", "explicit" or "none" (n_d = 0)."""

    kind: str
    b_d: FloatArray
    c_d: FloatArray
    tracked_d: FloatArray

    @property
    def nd(self) -> int:
        return int(self.b_d.shape[1])

    def state_term(self, d: FloatArray) -> FloatArray:
        """B_d d, the additive term of the model (the identity's product skipped: the four-tank's
        d̂ passes unchanged, bit for bit)."""
        return d if self.kind == "state" else self.b_d @ d

    def tracked_term(self, d: FloatArray) -> FloatArray:
        """T C_d d, what d adds to the tracked outputs."""
        return self.tracked_d @ d

    def summary(self) -> dict[str, object]:
        return {"kind": self.kind, "n_d": self.nd}


def no_disturbance(model: LinearModel, n_tracked: int) -> DisturbanceModel:
    """n_d = 0: the estimator estimates x alone."""
    return DisturbanceModel("none", np.zeros((model.nx, 0)), np.zeros((model.ny, 0)),
                            np.zeros((n_tracked, 0)))


def _who(agent: Optional[str]) -> str:
    return "centralized" if agent is None else f"agent {agent!r}"


def _selection(c: FloatArray) -> Optional[list[int]]:
    """The state each row of C reads when C is a scaled selection (one non-zero per row), else
    None: then the tests below need no factorisation (the large rings)."""
    nz = c != 0.0
    if not (nz.sum(axis=1) == 1).all():
        return None
    return np.argmax(nz, axis=1).tolist()


def _full_rank(m: FloatArray) -> bool:
    if m.shape[1] == 0:
        return True
    if m.shape[0] < m.shape[1]:
        return False
    s = np.linalg.svd(m, compute_uv=False)
    return bool(s[-1] > RANK_TOL * max(1.0, s[0]))


def check_detectable(model: LinearModel, agent: Optional[str] = None) -> None:
    """Raises ValueError (naming the agent and the unseen mode) unless (A, C) is detectable."""
    a, c = model.a, model.c
    sel = _selection(c)
    if sel is not None and len(set(sel)) == model.nx:
        return  # every state measured
    for lam in np.linalg.eigvals(a):
        if abs(lam) < 1.0 - MARGINAL:
            continue
        if not _full_rank(np.vstack([lam * np.eye(model.nx) - a, c.astype(complex)])):
            raise ValueError(
                f"{_who(agent)}: (A, C) is not detectable: the mode λ = {complex(lam):.6g} (|λ| ≥ 1) "
                f"does not show in the {model.ny} measured output(s) y = C x; measure a state it moves")


def tracked_map(model: LinearModel, tracked: FloatArray, agent: Optional[str] = None) -> FloatArray:
    """T with H = T C (the tracked outputs as combinations of the measured ones), or ValueError
    naming the tracked output that is not measured."""
    c, h = model.c, tracked
    sel = _selection(c)
    if sel is not None:
        t = np.zeros((h.shape[0], model.ny))
        rows: dict[int, int] = {}
        for i, j in enumerate(sel):
            rows.setdefault(j, i)
        for j, i in rows.items():
            t[:, i] = h[:, j] / c[i, j]
        residual = np.abs(t @ c - h).max(initial=0.0)
    else:
        t = h @ np.linalg.pinv(c)
        residual = np.abs(t @ c - h).max(initial=0.0)
    scale = max(1.0, float(np.abs(h).max(initial=0.0)))
    if residual > RANK_TOL * 1e3 * scale:
        bad = int(np.argmax(np.abs(t @ c - h).max(axis=1)))
        raise ValueError(
            f"{_who(agent)}: tracked output {bad} is not a combination of the measured outputs (row "
            f"{bad} of `tracked` is not in the row space of C): offset-free tracking needs it "
            f"measured; measure it, or use offset_free=False")
    return t


def _candidate(model: LinearModel, kind: str) -> tuple[FloatArray, FloatArray]:
    nx, ny = model.nx, model.ny
    if kind == "state":
        return np.eye(nx), np.zeros((ny, nx))
    if kind == "output":
        return np.zeros((nx, ny)), np.eye(ny)
    if model.nu <= ny:
        return model.b.copy(), np.zeros((ny, model.nu))
    # More inputs than outputs: the n_y directions in which the inputs act most (B V_{n_y}).
    _, _, vt = np.linalg.svd(model.b)
    return model.b @ vt[:ny].T, np.zeros((ny, ny))


def _rank_failure(model: LinearModel, b_d: FloatArray, c_d: FloatArray) -> Optional[str]:
    """Why the augmented model is not detectable (None: it is), given (A, C) detectable."""
    nx, ny, nd = model.nx, model.ny, b_d.shape[1]
    if nd > ny:
        return f"n_d = {nd} > n_y = {ny} (at most one disturbance per measured output)"
    if nd == nx and (b_d == np.eye(nx)).all() and not c_d.any():
        # [[I − A, −I], [C, 0]] has rank n_x + rank C: the test is rank C = n_x.
        sel = _selection(model.c)
        ok = len(set(sel)) == nx if sel is not None else _full_rank(model.c)
    else:
        ok = _full_rank(np.block([[np.eye(nx) - model.a, -b_d], [model.c, c_d]]))
    if ok:
        return None
    return f"rank [[I − A, −B_d], [C, C_d]] < n_x + n_d = {nx + nd} (a disturbance is not seen in y)"


def _offset_failure(model: LinearModel, b_d: FloatArray, c_d: FloatArray, t: FloatArray,
                    q: FloatArray, r: FloatArray, noise: Sequence[float]) -> Optional[str]:
    """Why the model leaves an offset in the tracked outputs (None: it does not)."""
    nx, ny, nd = model.nx, model.ny, b_d.shape[1]
    if nd == ny:
        return None
    if nd == 0:
        return "n_d = 0: no disturbance to remove an offset with"
    state_noise, disturbance_noise, measurement_noise = noise
    aa = np.block([[model.a, b_d], [np.zeros((nd, nx)), np.eye(nd)]])
    ca = np.hstack([model.c, c_d])
    w = np.diag(np.r_[np.full(nx, state_noise), np.full(nd, disturbance_noise)])
    v = measurement_noise * np.eye(ny)
    p = dare(aa.T, ca.T, w, v)
    gain = np.linalg.solve(ca @ p @ ca.T + v, ca @ p).T
    l_x, l_d = gain[:nx], gain[nx:]
    _, s, vt = np.linalg.svd(l_d)
    rank = int((s > RANK_TOL * max(1.0, s[0] if s.size else 0.0)).sum())
    kernel = vt[rank:].T
    k, _ = dlqr(model.a, model.b, q, r)
    m = np.eye(nx) - model.a + model.b @ k
    offset = t @ (np.eye(ny) + model.c @ (np.linalg.solve(m, l_x) - l_x)) @ kernel
    if np.abs(offset).max(initial=0.0) <= OFFSET_TOL * max(1.0, float(np.abs(t).max(initial=0.0))):
        return None
    return (f"n_d = {nd} < n_y = {ny} and a steady innovation in ker L_d leaves an offset in the "
            f"tracked outputs (gain {np.abs(offset).max():.3g}; Maeder, Borrelli & Morari 2009)")


def choice_for(setting: DisturbanceSetting, agent: Optional[str]) -> DisturbanceChoice:
    """The choice of one estimator: `setting` itself, or its entry for `agent` ("auto" where the
    mapping does not name it). A mapping needs an agent: the centralized estimators take one
    choice."""
    if not isinstance(setting, Mapping):
        return setting
    if agent is None:
        raise ValueError("disturbance: a mapping by agent is for the decentralized and distributed "
                         "controllers; a centralized estimator takes one choice")
    return setting.get(agent, "auto")


def choose_disturbance(
    model: LinearModel, tracked: object, choice: DisturbanceChoice = "auto", agent: Optional[str] = None,
    offset_free: bool = True, q: Optional[object] = None, r: Optional[object] = None,
    noise: Sequence[float] = (1e-8, 1e-6, 1e-6),
) -> DisturbanceModel:
    """The disturbance model of an estimator on `model` (an agent's or the whole plant's), as the
    module doc says; `agent` names the agent in errors (None: "centralized"). Without
    `offset_free` the estimator estimates x alone (only (A, C) detectable is checked). `q`, `r`
    (default Hᵀ H, 0.01 I) and `noise` (state, disturbance, measurement variances) are the
    tuning's: they enter the n_d < n_y check only."""
    h = as_matrix("tracked", tracked, cols=model.nx)
    check_detectable(model, agent)
    if not offset_free:
        return no_disturbance(model, h.shape[0])
    t = tracked_map(model, h, agent)
    q_ = h.T @ h if q is None else as_matrix("q", q, model.nx, model.nx)
    r_ = 0.01 * np.eye(model.nu) if r is None else as_matrix("r", r, model.nu, model.nu)
    if isinstance(choice, str):
        if choice not in DISTURBANCE_CHOICES:
            raise ValueError(f"disturbance: expected one of {', '.join(DISTURBANCE_CHOICES)} or a pair "
                             f"(B_d, C_d), got {choice!r}")
        kinds = AUTO_ORDER if choice == "auto" else (choice,)
        candidates = [(kind, *_candidate(model, kind)) for kind in kinds]
    else:
        if not (isinstance(choice, tuple) and len(choice) == 2):
            raise TypeError(f"disturbance: expected one of {', '.join(DISTURBANCE_CHOICES)} or a pair "
                            f"(B_d, C_d), got {type(choice).__name__}")
        try:
            b_d = as_matrix("disturbance[0] (B_d)", choice[0], rows=model.nx)
            c_d = as_matrix("disturbance[1] (C_d)", choice[1], model.ny, b_d.shape[1])
        except ValueError as exc:
            # An agent's pair is sized for its own states and outputs, not the plant's.
            raise ValueError(f"{_who(agent)} ({model.nx} states, {model.ny} outputs): {exc}") from None
        candidates = [("explicit", b_d, c_d)]
    failures = []
    for kind, b_d, c_d in candidates:
        why = _rank_failure(model, b_d, c_d) or _offset_failure(model, b_d, c_d, t, q_, r_, noise)
        if why is None:
            return DisturbanceModel(kind, b_d, c_d, t @ c_d)
        failures.append(f"{kind!r}: {why}")
    what = "no disturbance model passes" if choice == "auto" else "the disturbance model fails"
    raise ValueError(f"{_who(agent)}: {what} ({'; '.join(failures)}); {CHOICES_TEXT}")
