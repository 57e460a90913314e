"""DPC's regional state constraints (3.13): the rows of `models.JointConstraint` that a
subsystem holds through its constraint neighbours' references, their tightening by the tube
sets, and their rows in the design's LPs (the 𝓔 LP and the terminal LP, Assumption 3 (ii)).
`RegionalRows` is the design builder's part for them (`design._Builder`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from ..._validate import FloatArray
from ...sets import Polytope

INTERIOR_MARGIN = 1e-9
"""A set holds the origin in its interior when every facet offset exceeds this."""


LpRows = list[tuple[dict[int, FloatArray], FloatArray]]
"""One subsystem's rows of a set-scaling LP: blocks (coefficients of s_j by subsystem j, rhs)."""


@dataclass(frozen=True)
class LocalJoint:
    """Subsystem i's rows of the regional constraints (3.13), as its i-DPC problem holds them at
    every stage k = t..t+N−1:

        gx x̂_k + gu û_k + Σ_{j ∈ 𝓗_i} reference[j] x̃_k^[j] ≤ limit,

    with `limit` the user's limit less `tightening`, the support of the tube sets along the row:
    h_{Z_i}(gxᵀ + K_iᵀ guᵀ) + h_{Σ_i}(gxᵀ) + Σ_{j≠i} [h_{𝓔_j ⊕ Σ_j}(gx_jᵀ) + h_{U_j}(gu_jᵀ)]. Then
    x_k ∈ x̂_k ⊕ Z_i ⊕ Σ_i, x_k^[j] ∈ x̃_k^[j] ⊕ 𝓔_j ⊕ Σ_j and u_j ∈ U_j give the row on the true
    states and the applied inputs (the property below (3.13))."""

    names: tuple[str, ...]
    """Each row's name in the user's `joint` ("joint[k] row r")."""
    gx: FloatArray
    """(r × n_i) the row's entries on i's states."""
    gu: FloatArray
    """(r × m_i) the row's entries on i's inputs."""
    reference: Mapping[str, FloatArray]
    """(r × n_j) the row's entries on the states of each constraint neighbour j."""
    limit: FloatArray
    """(r,) the tightened limit, in the model's units."""
    tightening: FloatArray
    """(r,) the user's limit minus `limit`, in the model's units."""


class RegionalRows:
    """The design steps of the regional rows; `design._Builder` supplies the subsystems, their
    sets and gains (`rows` the stacked joint rows, `row_agents` from `_row_agents`)."""

    rows: Any
    row_agents: list[tuple[list[int], list[int]]]
    part: Any
    subs: Sequence[Any]
    names: list[str]
    tuning: Any
    k: list[FloatArray]
    shapes: Sequence[Polytope]
    u_sets: Sequence[Optional[Polytope]]
    constraint_neighbours: list[list[int]]

    _tube_support: Callable[[int, FloatArray, list[Polytope]], tuple[dict[int, FloatArray], FloatArray]]

    def _row_agents(self) -> list[tuple[list[int], list[int]]]:
        """Per joint row: the subsystems it is a constraint on (states or inputs in it) and those
        whose states are in it. A neighbour's input enters as its worst case over U_j, so U_j
        must be bounded."""
        owners = self.part.owners
        out = []
        for r in range(len(self.rows)):
            if self.rows.limit[r] <= 0.0:  # every tightening is > 0, and X̂^F holds the origin
                raise ValueError(f"Assumption 3 (ii): {self.rows.name(r)} fails at the origin, where every "
                                 f"terminal set lies (limit {self.rows.limit[r]:.4g} ≤ 0, and the tube sets "
                                 f"tighten it further); dpc cannot hold this joint row")
            by_state = sorted(set(owners["states"][np.flatnonzero(self.rows.gx[r])].tolist()))
            by_input = sorted(set(owners["inputs"][np.flatnonzero(self.rows.gu[r])].tolist()))
            agents = sorted(set(by_state) | set(by_input))
            if len(agents) > 1:
                for j in by_input:
                    if self.u_sets[j] is None:
                        raise ValueError(f"{self.rows.name(r)}: dpc cannot hold this joint row: it bounds "
                                         f"{self.names[j]}'s input by U_j for the other subsystems, and "
                                         f"{self.names[j]} has no input set")
            out.append((agents, by_state))
        return out

    def _joint_deviation_rows(self, i: int, sigma: list[Polytope]) -> LpRows:
        """Subsystem i's rows of the 𝓔 LP for its regional constraints: each row's tightening
        (`LocalJoint`) within `tube_share` of its limit, linear in μ through h_{Z_i} (as in
        `_tube_support`) and h_{𝓔_j} = μ_j h_{𝓔_j⁰}. ValueError naming the row if the part no
        scaling changes already exceeds that share."""
        share = self.tuning.tube_share
        rows: LpRows = []
        for r in self._rows_on(i):
            g, beta = self._tube_support(i, self._own_direction(i, r)[None, :], sigma)
            fixed = beta + self._fixed_tightening(i, r, sigma)
            room = share * self.rows.limit[r] - fixed
            if room[0] <= 0.0:
                raise ValueError(
                    f"{self.rows.name(r)}: dpc cannot hold this joint row: on {self.names[i]}, the "
                    f"estimation error sets alone (Σ, the part of Z_i that Σ_i drives, and the "
                    f"neighbours' input sets) tighten it by {fixed[0]:.4g}, more than tube_share = "
                    f"{share:g} of its limit {self.rows.limit[r]:.4g}")
            for j, gx_j in self._neighbour_entries(i, r).items():
                g[j] = g.get(j, 0.0) + np.asarray(self.shapes[j].support(gx_j[None, :]))
            rows.append((g, room))
        return rows

    def _rows_on(self, i: int) -> list[int]:
        """The regional constraints on subsystem i (its 𝒞_i, section 3.2)."""
        return [r for r, (agents, _) in enumerate(self.row_agents) if i in agents]

    def _own_direction(self, i: int, r: int) -> FloatArray:
        """gx_iᵀ + K_iᵀ gu_iᵀ: the row's direction on z_i = x̄_i − x̂_i, which moves x_i by z_i and
        u_i by K_i z_i (3.16)."""
        sub = self.subs[i]
        return self.rows.gx[r, list(sub.states)] + self.k[i].T @ self.rows.gu[r, list(sub.inputs)]

    def _neighbour_entries(self, i: int, r: int) -> dict[int, FloatArray]:
        """gx_j of row r for the constraint neighbours j ≠ i with states in it."""
        return {j: self.rows.gx[r, list(self.subs[j].states)] for j in self.row_agents[r][1] if j != i}

    def _fixed_tightening(self, i: int, r: int, sigma: list[Polytope]) -> FloatArray:
        """The part of row r's tightening on i that no 𝓔 scaling changes: h_{Σ_i}(gx_iᵀ) +
        Σ_{j≠i} [h_{Σ_j}(gx_jᵀ) + h_{U_j}(gu_jᵀ)] ((1,) array)."""
        gx, gu = self.rows.gx[r], self.rows.gu[r]
        out = np.asarray(sigma[i].support(gx[None, list(self.subs[i].states)]), dtype=float)
        for j in self.row_agents[r][0]:
            if j == i:
                continue
            out = out + np.asarray(sigma[j].support(gx[None, list(self.subs[j].states)]))
            us = list(self.subs[j].inputs)
            u_j = self.u_sets[j]
            if u_j is not None and np.any(gu[us]):
                out = out + np.asarray(u_j.support(gu[None, us]))
        return out

    def _local_joint(self, i: int, sigma: list[Polytope], deviation: list[Polytope], z: Polytope
                     ) -> Optional[LocalJoint]:
        """Subsystem i's rows (3.13), tightened by the designed sets (LocalJoint)."""
        rows = self._rows_on(i)
        if not rows:
            return None
        tight = np.empty(len(rows))
        for k, r in enumerate(rows):
            t = float(np.asarray(z.support(self._own_direction(i, r)[None, :]))[0])
            t += float(self._fixed_tightening(i, r, sigma)[0])
            t += sum(float(np.asarray(deviation[j].support(g[None, :]))[0])
                     for j, g in self._neighbour_entries(i, r).items())
            tight[k] = t
        sub = self.subs[i]
        refs = {self.names[j]: self.rows.gx[np.ix_(rows, list(self.subs[j].states))]
                for j in self.constraint_neighbours[i]}
        return LocalJoint(names=tuple(self.rows.name(r) for r in rows),
                          gx=self.rows.gx[np.ix_(rows, list(sub.states))],
                          gu=self.rows.gu[np.ix_(rows, list(sub.inputs))], reference=refs,
                          limit=self.rows.limit[rows] - tight, tightening=tight)

    def _row_names(self) -> str:
        return ", ".join(self.rows.name(r) for r in range(len(self.rows)))

    def _terminal_joint_rows(self, i: int, shapes: Sequence[Polytope], joint: Optional[LocalJoint]) -> LpRows:
        """Assumption 3 (ii) as rows of the terminal LP: on Π f_j T_j, the tightened row of i with
        the neighbours' references at their terminal states (x̃_{t+N}^[j] = x̂_{t+N/t}^[j], (3.17))
        and û = K_i x̂: f_i h_{T_i}(gx_iᵀ + K_iᵀ gu_iᵀ) + Σ_{j ∈ 𝓗_i} f_j h_{T_j}(gx_jᵀ) ≤ limit.
        Exact for the product set; ValueError naming the row if the origin itself violates it."""
        if joint is None:
            return []
        out: LpRows = []
        for k, r in enumerate(self._rows_on(i)):
            if joint.limit[k] <= INTERIOR_MARGIN:
                raise ValueError(
                    f"Assumption 3 (ii): {joint.names[k]} fails at the origin for {self.names[i]}: "
                    f"its tube sets tighten it by {joint.tightening[k]:.4g}, leaving {joint.limit[k]:.4g} "
                    f"of its limit {self.rows.limit[r]:.4g}; dpc cannot hold this joint row")
            coeffs = {i: np.asarray(shapes[i].support(self._own_direction(i, r)[None, :]))}
            for j, g in self._neighbour_entries(i, r).items():
                coeffs[j] = np.asarray(shapes[j].support(g[None, :]))
            out.append((coeffs, joint.limit[k:k + 1]))
        return out
