"""The i-DPC problem (3.10)–(3.15) of one subsystem."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Optional

import numpy as np

from ..._validate import FloatArray
from ...mpc import ConicProgram, SolveCounters
from .design import LocalDesign


class DpcQp:
    """The i-DPC problem (3.10)–(3.15) as one Clarabel program built once, whose right-hand side
    is updated every sample. Variables (x̂_t..x̂_{t+N}, û_t..û_{t+N−1}); rows: nominal model (3.5)
    with the neighbours' references as known input, x̄_t − x̂_t ∈ Z_i (3.8), x̂_k − x̃_k ∈ E_i (3.9),
    x̂_k ∈ X̂_i (3.11), û_k ∈ Û_i (3.12), x̂_{t+N} ∈ X̂_i^F (3.14), and the regional constraints
    (3.13) at k = t..t+N−1 (`LocalJoint`), whose right-hand side holds the constraint neighbours'
    references."""

    def __init__(self, loc: LocalDesign, horizon: int) -> None:
        n, m, N = loc.nx, loc.nu, horizon
        self.n, self.m, self.N = n, m, N
        nz = (N + 1) * n + N * m
        weights = [loc.q] * N + [loc.p] + [loc.r] * N
        hess = np.zeros((nz, nz))
        pos = 0
        for w in weights:
            hess[pos:pos + len(w), pos:pos + len(w)] = 2.0 * w
            pos += len(w)
        dyn = np.zeros((N * n, nz))
        for k in range(N):
            r = slice(k * n, (k + 1) * n)
            dyn[r, self.x(k + 1)] = np.eye(n)
            dyn[r, self.x(k)] = -loc.a
            dyn[r, self.u(k)] = -loc.b
        # the order matters: solve() rewrites the Z and E right-hand sides by position
        blocks = [self._rows(-loc.z.A, loc.z.b, [0], self.x),
                  self._rows(loc.e.A, loc.e.b, list(range(N)), self.x)]
        if loc.x_hat is not None:
            blocks.append(self._rows(loc.x_hat.A, loc.x_hat.b, list(range(N)), self.x))
        if loc.u_hat is not None:
            blocks.append(self._rows(loc.u_hat.A, loc.u_hat.b, list(range(N)), self.u))
        blocks.append(self._rows(loc.terminal.A, loc.terminal.b, [N], self.x))
        self.n_joint = 0 if loc.joint is None else N * len(loc.joint.limit)
        if loc.joint is not None:  # last: solve() rewrites their right-hand side by position
            own = self._rows(loc.joint.gx, loc.joint.limit, list(range(N)), self.x)
            blocks.append((own[0] + self._rows(loc.joint.gu, loc.joint.limit, list(range(N)), self.u)[0],
                           own[1]))
        a = np.vstack([dyn] + [blk[0] for blk in blocks])
        self.b = np.concatenate([np.zeros(N * n)] + [blk[1] for blk in blocks])
        self.n_dyn, self.n_z = N * n, len(loc.z.b)
        cones = [("zero", self.n_dyn), ("nonneg", len(self.b) - self.n_dyn)]
        self.program = ConicProgram(hess, np.zeros(nz), a, self.b, cones)
        self.loc = loc
        self.counters = SolveCounters()
        self.n_variables, self.n_constraints = nz, len(self.b)
        self.solver_name = "clarabel"

    def x(self, k: int) -> slice:
        return slice(k * self.n, (k + 1) * self.n)

    def u(self, k: int) -> slice:
        start = (self.N + 1) * self.n + k * self.m
        return slice(start, start + self.m)

    def _rows(self, h: FloatArray, g: FloatArray, steps: Sequence[int], var: Callable[[int], slice]
              ) -> tuple[FloatArray, FloatArray]:
        nz = (self.N + 1) * self.n + self.N * self.m
        rows, rhs = [], []
        for k in steps:
            block = np.zeros((len(g), nz))
            block[:, var(k)] = h
            rows.append(block)
            rhs.append(g)
        return np.vstack(rows), np.concatenate(rhs)

    def solve(self, xbar: FloatArray, own_ref: FloatArray, coupling: FloatArray,
              joint_refs: Optional[FloatArray] = None, record: bool = True
              ) -> Optional[tuple[FloatArray, FloatArray]]:
        """(x̂_[t:t+N], û_[t:t+N−1]) or None if the problem is infeasible or unsolved.
        own_ref: x̃_[t:t+N−1] (N × n); coupling: Σ_j A_ij x̃_k^[j] (N × n); joint_refs: the
        neighbours' part of the regional rows, Σ_{j ∈ 𝓗_i} reference[j] x̃_k^[j] (N × r), if the
        subsystem has rows. record: count the solve in `counters` (False for a check that is no
        step of the algorithm)."""
        loc, n, N = self.loc, self.n, self.N
        b = self.b.copy()
        b[: self.n_dyn] = coupling.ravel()
        z0 = self.n_dyn
        b[z0:z0 + self.n_z] = loc.z.b - loc.z.A @ xbar
        e0, ne = z0 + self.n_z, len(loc.e.b)
        b[e0:e0 + N * ne] = (loc.e.b + own_ref @ loc.e.A.T).ravel()
        if loc.joint is not None:
            assert joint_refs is not None
            b[len(b) - self.n_joint:] = (loc.joint.limit - joint_refs).ravel()
        self.program.update(b=b)
        sol = self.program.solve()
        if record:
            self.counters.record(sol.iterations, sol.solve_time_s, not sol.solved)
        if not sol.solved:
            return None
        return sol.x[: (N + 1) * n].reshape(N + 1, n), sol.x[(N + 1) * n:].reshape(N, self.m)
