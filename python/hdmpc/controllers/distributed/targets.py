"""The layer above the agents (the hierarchical layer of HD-MPC): the plant's steady-state
targets from the agents' disturbance reports, sent to each agent with its peers' rows."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Union

import numpy as np

from ..._validate import FloatArray, IntArray
from ...comm import Bulk, Channel, offsets_of
from ...models import AdmissibleTarget
from ...mpc import ConicProgram, SparseMatrix
from ..base import PlantDesign
from .views import LocalView

TARGET_LAYER = "targets"
"""The channel name of the target layer."""


UNREACHABLE_TOL = 1e-6
"""A QP target further than this from the set-point (in the tracked outputs' units, m for the
tanks) counts as unreachable."""


DENSE_TARGET_MAX_STATES = 64
"""Plants up to this many states get their targets from `models.AdmissibleTarget` (dense: the
least-squares map, then its active-set QP where that leaves the limits); larger ones from one
sparse QP per sample (`SteadyTargetQp`), where the dense map (a pseudo-inverse) would cost O(n³)
to build and O(n²) per sample."""


class SteadyTargetQp:
    """The admissible steady-state target of `models.AdmissibleTarget` (Muske & Badgwell 2002,
    eq. 13: min ‖H x_s − r‖² + ε(‖x_s‖² + ‖u_s‖²), ε = 1e-8, s.t. the steady state of the model
    with the additive term c, and the limits) as one sparse QP, built once from the plant's
    non-zeros and re-solved per sample with new r and c, on its kept active set where that is
    still optimal, else by Clarabel (`ConicProgram(keep_active_set=True)`): 0.25 ms against
    12 ms per solve at 3000 unknowns (the tank ring of 1000 units), seconds for the dense route."""

    EPSILON = 1e-8

    def __init__(self, a: FloatArray, b: FloatArray, h: FloatArray, x_bounds: tuple[FloatArray, FloatArray],
                 u_bounds: tuple[FloatArray, FloatArray]) -> None:
        """The model x⁺ = A x + B u (+ c per solve), the tracked outputs H x, the bounds in the
        model's (deviation) units: `AdmissibleTarget`'s arguments."""
        nx, nu = b.shape
        n = nx + nu
        (x_lo, x_hi), (u_lo, u_hi) = x_bounds, u_bounds
        lo, hi = np.concatenate([x_lo, u_lo]), np.concatenate([x_hi, u_hi])
        upper, lower = np.flatnonzero(np.isfinite(hi)), np.flatnonzero(np.isfinite(lo))
        self._h = SparseMatrix.from_dense(h)
        tracked = _gram(self._h, 2.0)
        hessian = SparseMatrix(np.concatenate([tracked.rows, np.arange(n)]),
                               np.concatenate([tracked.cols, np.arange(n)]),
                               np.concatenate([tracked.values, np.full(n, 2.0 * self.EPSILON)]), (n, n))
        bounds = [SparseMatrix(np.arange(len(idx)), idx, np.full(len(idx), sign), (len(idx), n))
                  for idx, sign in ((upper, 1.0), (lower, -1.0))]
        steady = SparseMatrix.from_dense(np.hstack([np.eye(nx) - a, -b]))
        self._limits = np.concatenate([hi[upper], -lo[lower]])
        self.nx, self._no_input_term = nx, np.zeros(nu)
        # The disturbance estimate drifts and the set-point steps now and then: the active
        # bounds mostly stay.
        self._qp = ConicProgram(hessian, np.zeros(n), SparseMatrix.stack([steady, *bounds]),
                                np.concatenate([np.zeros(nx), self._limits]),
                                [("zero", nx), ("nonneg", len(upper) + len(lower))], keep_active_set=True)

    def target(self, r: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        """(x_s, u_s) and whether the set-point was unreachable: its closest admissible steady
        state misses it by more than `UNREACHABLE_TOL`, or there is none (then the operating
        point)."""
        self._qp.update(q=np.concatenate([-2.0 * self._h.rmatvec(r), self._no_input_term]),
                        b=np.concatenate([c, self._limits]))
        sol = self._qp.solve()
        if not sol.solved:
            return np.zeros(self.nx), np.zeros_like(self._no_input_term), True
        x_s = sol.x[: self.nx]
        return x_s, sol.x[self.nx:], bool(np.abs(self._h.matvec(x_s) - r).max() > UNREACHABLE_TOL)


def _destination(report_to: tuple[int, IntArray], size: int, sender: int) -> IntArray:
    states, rows = report_to
    if size not in (states, len(rows)):
        raise ValueError(f"disturbance: a report of {states} or {len(rows)} entries from participant "
                         f"{sender} expected, got {size}")
    return rows[:size]


def _gram(h: SparseMatrix, scale: float) -> SparseMatrix:
    """scale·HᵀH from the products of H's nonzeros that share a row (repeats summed by the
    sparse matrix): O(Σ_r nnz_r²) where the dense product costs n_x²·n_t (4·10⁹ flops for the
    ring of 1000 units, built at every Newton step of a nonlinear target). `h`'s entries come
    row by row without repeats, as `SparseMatrix.from_dense` gives them."""
    rows, cols, entries = h.rows, h.cols, h.values
    per_row = np.bincount(rows, minlength=h.shape[0])
    first = np.concatenate([[0], np.cumsum(per_row)[:-1]])
    # Entry e pairs with every entry of its row: partners first[row]..first[row] + per_row[row].
    pairs = per_row[rows]
    left = np.repeat(np.arange(len(rows)), pairs)
    right = first[rows[left]] + np.arange(pairs.sum()) - np.repeat(np.cumsum(pairs) - pairs, pairs)
    values = scale * entries[left] * entries[right]
    n = h.shape[1]
    return SparseMatrix(cols[left].astype(np.int64), cols[right].astype(np.int64), values, (n, n))


def target_calculation(nx: int) -> type[Union[AdmissibleTarget, SteadyTargetQp]]:
    """The target calculation for a plant of `nx` states (`DENSE_TARGET_MAX_STATES`)."""
    return AdmissibleTarget if nx <= DENSE_TARGET_MAX_STATES else SteadyTargetQp


class TargetLayer:
    """The layer above the agents: steady-state targets (x_s, u_s) of the whole plant for the
    set-points, from the disturbance estimates the agents report (the least-squares target of
    `models.steady_state_target`, the closest admissible one where that leaves the limits; for
    large plants both at once, `SteadyTargetQp`), the set-points shifted by what the agents'
    disturbance estimates add to their tracked outputs (`hdmpc.disturbance`). It sends each
    agent its own rows and its peers'; what it sends is counted apart from the agents' messages
    (`Channel.service_floats`)."""

    def __init__(self, design: PlantDesign, views: Sequence[LocalView], channel: Channel,
                 reports_disturbance: bool) -> None:
        self.design, self.views, self.channel = design, views, channel
        self.reports_disturbance = reports_disturbance
        nx = design.model.nx
        self._reports = np.zeros(nx + design.tracked.shape[0])
        self.disturbance = self._reports[:nx]
        """The last B_d d̂ each agent reported, on its states (a lost report leaves its last one)."""
        self.tracked_offset = self._reports[nx:]
        """The last T_i C_d d̂ each agent reported, on its tracked rows: what its disturbance
        estimate adds to its tracked outputs (zero for agents whose C_d is zero, which send none)."""
        self._report_to = {channel.index[v.name]: (len(v.states), np.concatenate(
            [v.states, nx + np.asarray(design.tracked_rows(v.name), dtype=np.int64)]).astype(np.int64))
            for v in views}
        """Per agent (by channel index): where its report's entries go in (B_d d̂, T C_d d̂), its
        states', then its tracked rows' where it sends T_i C_d d̂."""
        self._destinations: tuple[bytes, IntArray] = (b"", np.zeros(0, dtype=np.int64))
        """The last sample's reports' layout (senders and sizes) and where their entries went:
        the same every sample unless a report was lost or its size changed."""
        self._tracked_op = design.tracked @ design.x_op
        """H x_op: the tracked outputs at the operating point (the set-points' origin)."""
        self.calculation: Union[AdmissibleTarget, SteadyTargetQp] = target_calculation(design.model.nx)(
            design.model.a, design.model.b, design.tracked, *design.deviation_bounds())
        self.unreachable = 0
        """Samples whose set-point had no admissible steady state (the closest one was used)."""
        rows = [np.concatenate([v.states, nx + np.asarray(v.inputs, dtype=np.int64)]
                               + [np.concatenate([p.states, nx + np.asarray(p.inputs, dtype=np.int64)])
                                  for p in v.peers.values()]).astype(np.int64) for v in views]
        self._rows = np.concatenate(rows)
        """Each agent's message: its rows of (x_s, u_s), then its peers', in the views' order."""
        self._bulk = Bulk(np.full(len(views), channel.index[TARGET_LAYER], dtype=np.int64),
                          np.array([channel.index[v.name] for v in views], dtype=np.int64),
                          offsets_of([len(r) for r in rows]),
                          np.zeros(0))

    def _take(self, reports: Bulk) -> None:
        """Each sender's newest report into (B_d d̂, T C_d d̂): its states', then its tracked
        rows' entries."""
        senders = reports.senders.tolist()
        newest = list({s: k for k, s in enumerate(senders)}.values())
        if len(newest) < len(senders):
            reports = reports.select(np.isin(np.arange(len(senders)), newest))
            senders = reports.senders.tolist()
        layout = b"".join(v.dtype.str.encode() + v.tobytes() for v in (reports.senders, reports.offsets))
        if layout != self._destinations[0]:
            self._destinations = (layout, np.concatenate(
                [_destination(self._report_to[s], n, s) for s, n in zip(senders, reports.sizes.tolist())]))
        self._reports[self._destinations[1]] = reports.data

    def publish(self, setpoint: FloatArray) -> None:
        if self.reports_disturbance:
            reports = self.channel.receive_bulk("disturbance")
            if len(reports):
                self._take(reports)
        r = setpoint - self._tracked_op - self.tracked_offset
        x_s, u_s, unreachable = self.calculation.target(r, self.disturbance)
        self.unreachable += unreachable
        self.channel.send_bulk("targets", replace(self._bulk, data=np.concatenate([x_s, u_s])[self._rows]))
