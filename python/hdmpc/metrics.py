"""Benchmark indices of spec section 2.1: J, and our documented definitions of J_t and t_s.

All functions take logged arrays: t in s (T,), tracked levels in m (T, n_t), set-points in m
(T, n_t), flows and their steady values in m³/h (T, n_u).

- J (spec 2.1): Σ over samples with t in [start, end) of Σ_j (h_j − s_j)² + 0.01 Σ_j (q_j − q_j^s)²,
  q^s the steady flow of the nonlinear model for the active set-point. With the benchmark's
  window [2700, 12000) s and Ts = 5 s this is exactly N_sim = 1860 samples.
- t_s (ours; the paper's definition is not public): for each set-point change, the time from the
  change until every tracked level stays within a band around the value it holds at the end of
  that set-point phase; the band is `band_fraction` × the largest set-point step of the change.
  Settling is to the level's own final value, not to the set-point, so a controller with a steady
  offset can settle fast (as the spec observes for the decentralized MPC). t_s is the sum over
  the changes, in s.
- J_t (ours): the J summand summed over the transient windows [change, change + t_s,i).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._validate import FloatArray

INPUT_WEIGHT = 0.01
"""Weight of the flow error in J, per (m³/h)² (spec section 2.1)."""


def stage_cost(h: FloatArray, s: FloatArray, q: FloatArray, q_s: FloatArray) -> FloatArray:
    """The summand of J per sample (m² and 0.01 (m³/h)²)."""
    return ((h - s) ** 2).sum(axis=1) + INPUT_WEIGHT * ((q - q_s) ** 2).sum(axis=1)


def performance_index(
    t: FloatArray, h: FloatArray, s: FloatArray, q: FloatArray, q_s: FloatArray,
    window_s: tuple[float, float] = (2700.0, 12000.0),
) -> float:
    """J over the samples with window_s[0] ≤ t < window_s[1]."""
    mask = (t >= window_s[0]) & (t < window_s[1])
    return float(stage_cost(h[mask], s[mask], q[mask], q_s[mask]).sum())


def change_times(t: FloatArray, s: FloatArray, after_s: float = 0.0) -> list[float]:
    """Times (s) at which any set-point changes, after `after_s`."""
    jumps = np.flatnonzero((np.abs(np.diff(s, axis=0)) > 0).any(axis=1)) + 1
    return [float(t[i]) for i in jumps if t[i] > after_s]


def settling_times(
    t: FloatArray, h: FloatArray, s: FloatArray, changes: Sequence[float], band_fraction: float = 0.05
) -> list[float]:
    """Settling time (s) of each change, measured against the level held at the end of the phase."""
    out = []
    bounds = [*changes, float(t[-1]) + (t[1] - t[0])]
    for start, end in zip(bounds[:-1], bounds[1:]):
        phase = (t >= start) & (t < end)
        idx = np.flatnonzero(phase)
        before = max(0, idx[0] - 1)
        step = float(np.abs(s[idx[0]] - s[before]).max())
        band = band_fraction * step
        final = h[idx[-1]]
        outside = np.flatnonzero((np.abs(h[idx] - final) > band).any(axis=1))
        # The last sample is the final value itself, so a sample after the last excursion exists.
        settled_at = t[idx[outside[-1] + 1]] if outside.size else start
        out.append(float(settled_at - start))
    return out


def transient_index(
    t: FloatArray, h: FloatArray, s: FloatArray, q: FloatArray, q_s: FloatArray,
    changes: Sequence[float], settling: Sequence[float],
) -> float:
    """J summed over the windows [change_i, change_i + t_s,i)."""
    cost = stage_cost(h, s, q, q_s)
    mask = np.zeros(t.shape, dtype=bool)
    for start, ts in zip(changes, settling):
        mask |= (t >= start) & (t < start + ts)
    return float(cost[mask].sum())


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1; 0 for a single value) of run indices."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        raise ValueError("values: expected at least one run")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def input_activity(t: FloatArray, q: FloatArray, s: FloatArray, last_s: float = 1000.0) -> float:
    """Largest, over the set-point phases, mean |Δq| per sample (m³/h) over a phase's last
    `last_s` seconds: ~0 for a loop that has come to rest, large for one that chatters."""
    starts = [float(t[0]), *change_times(t, s)]
    ends = [*starts[1:], float(t[-1]) + (t[1] - t[0])]
    worst = 0.0
    for start, end in zip(starts, ends):
        idx = np.flatnonzero((t >= max(start, end - last_s)) & (t < end))
        if idx.size > 1:
            worst = max(worst, float(np.abs(np.diff(q[idx], axis=0)).mean(axis=0).max()))
    return worst
