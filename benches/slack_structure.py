"""Issue 13: does the Clarabel path gain from another slack structure? The sparse four-tank
regulation QP (the 64 states of benches/core.rs) handed to Clarabel (pip `clarabel`, the same
solver as the Rust core's) in three forms: the one slack column hdmpc stacks (touching every
state-bound row), one slack per state-bound row, and one per stage. Each form is set up once
and updated in place (q, b), as the Rust path does; µs per solve, min of 3 passes; the inputs
against the active set's exact plan. Run: PYTHONPATH=python python benches/slack_structure.py 25 100
(results: benches/README.md, session of 2026-12-17)."""

import sys
import time
from pathlib import Path

import clarabel
import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "benchmarks"))
from test_bench_qp import problem, states


def reslacked(h, a, slack, groups):
    """(H, A, kept rows, kept columns) with the slack column replaced by one slack per group of
    rows (same weights, same coefficients) and the slack's sign row by one per new slack."""
    sign_rows = [r for r in np.flatnonzero(a[:, slack]) if np.count_nonzero(a[r]) == 1]
    rows = [r for r in range(a.shape[0]) if r not in sign_rows]
    keep = [c for c in range(h.shape[0]) if c != slack]
    k = len(groups)
    a2 = np.zeros((len(rows) + k, len(keep) + k))
    a2[: len(rows), : len(keep)] = a[np.ix_(rows, keep)]
    position = {r: i for i, r in enumerate(rows)}
    for j, group in enumerate(groups):
        for r in group:
            a2[position[r], len(keep) + j] = a[r, slack]
        a2[len(rows) + j, len(keep) + j] = -1.0
    h2 = np.zeros((len(keep) + k,) * 2)
    h2[: len(keep), : len(keep)] = h[np.ix_(keep, keep)]
    h2[len(keep):, len(keep):] = np.eye(k) * h[slack, slack]
    return h2, a2, rows, keep


def main(horizon):
    core, xs = problem(horizon, form="sparse", solver="clarabel").core, states()
    data = [core.dense_qp(x) for x in xs]
    h, _, a, _, n_eq = data[0]
    slack = int(np.argmax((a != 0).sum(axis=0)))
    bound_rows = [r for r in np.flatnonzero(a[:, slack]) if np.count_nonzero(a[r]) > 1]
    stage = {r: min(c for c in np.flatnonzero(a[r]) if c != slack) for r in bound_rows}
    by_stage = {}
    for r in bound_rows:
        by_stage.setdefault(stage[r] // 4, []).append(r)
    exact = problem(horizon, form="condensed", solver="active-set").core
    exact_u = [exact.solve(x).inputs.ravel() for x in xs]
    forms = {"one slack": None, "per row": [[r] for r in bound_rows], "per stage": list(by_stage.values())}
    for name, groups in forms.items():
        if groups is None:
            hh, aa, rows, keep, k = h, a, None, None, 0
        else:
            hh, aa, rows, keep = reslacked(h, a, slack, groups)
            k = len(groups)

        def vectors(q, b, rows=rows, keep=keep, k=k):
            if rows is None:
                return q, b
            return np.concatenate([q[keep], np.full(k, q[slack])]), np.concatenate([b[rows], np.zeros(k)])

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        cones = [clarabel.ZeroConeT(n_eq), clarabel.NonnegativeConeT(aa.shape[0] - n_eq)]
        q0, b0 = vectors(data[0][1], data[0][3])
        p_upper, a_csc = sp.csc_matrix(np.triu(hh)), sp.csc_matrix(aa)
        solver = clarabel.DefaultSolver(p_upper, q0, a_csc, b0, cones, settings)
        best, err, slacks = np.inf, 0.0, 0
        for _ in range(3):
            start = time.perf_counter()
            sols = []
            for _, q, _, b, _ in data:
                qq, bb = vectors(q, b)
                solver.update(q=qq, b=bb)
                sols.append(solver.solve())
            best = min(best, (time.perf_counter() - start) / len(data))
        for sol, u in zip(sols, exact_u):
            x = np.array(sol.x)
            err = max(err, np.abs(x[: u.size] - u).max())
            slacks += int((x[slack] if rows is None else x[-k:].max()) > 1e-6)
        print(f"N = {horizon:3d} {name:9s} {aa.shape[1]:5d} vars {aa.shape[0]:5d} rows: "
              f"{1e6 * best:8.1f} µs/solve, max |u − exact| {err:.1e}, "
              f"states with a positive slack {slacks} of {len(xs)}")


if __name__ == "__main__":
    for n in sys.argv[1:]:
        main(int(n))
