"""Figures of the four-tank benchmark (matplotlib, written as PNG files).

- setpoints.png: the set-point schedule (spec Figure 2.1);
- levels.png: h1, h2 of every controller with the set-points;
- upper_tanks.png: h3, h4 with their limits (the (0.50, 0.75) phase runs close to h4max);
- inputs.png: qa, qb with the pump limits;
- setpoint_region.png: the admissible set-points with the benchmark's marked (spec Figure 2.2);
- NAME_response.png: one controller's four levels and two flows with their limits.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .benchmarks.fourtank import FourTankExperiment, RunResult, admissible_setpoints
from .plants import FourTankParams


def _save(fig: plt.Figure, path: str) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_setpoints(experiment: FourTankExperiment, path: str) -> str:
    t = experiment.times()
    s = experiment.setpoints()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.step(t, s[:, 0], where="post", label="s1 (h1)")
    ax.step(t, s[:, 1], where="post", label="s2 (h2)", linestyle="--")
    ax.axvspan(*experiment.index_window_s, color="0.93", zorder=0, label="J window")
    ax.set(xlabel="time [s]", ylabel="set-point [m]", title="Set-point signals (spec Figure 2.1)")
    ax.legend(loc="upper left")
    return _save(fig, path)


def plot_setpoint_region(params: FourTankParams, experiment: FourTankExperiment, path: str,
                         points: int = 150) -> str:
    """Set-points (s1, s2) whose nonlinear steady state respects every level and flow limit."""
    s1 = np.linspace(params.h_min_m[0], params.h_max_m[0], points)
    s2 = np.linspace(params.h_min_m[1], params.h_max_m[1], points)
    ok = admissible_setpoints(params, s1, s2)
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.contourf(s1, s2, ok.astype(float), levels=[0.5, 1.5], colors=["#9ecae1"])
    ax.contour(s1, s2, ok.astype(float), levels=[0.5], colors="k", linewidths=0.8)
    for k, (_, a, b) in enumerate(experiment.schedule):
        ax.plot(a, b, "o", color="C3")
        ax.annotate(f" {k + 1}", (a, b))
    ax.set(xlabel="s1 = h1 set-point [m]", ylabel="s2 = h2 set-point [m]",
           title="Admissible set-points (spec Figure 2.2)")
    return _save(fig, path)


def _overlay(
    runs: Mapping[str, RunResult], columns: list[tuple[str, str, int]], title: str, path: str,
    limits: list[tuple[float, float]], setpoints: bool = False,
) -> str:
    fig, axes = plt.subplots(len(columns), 1, figsize=(9, 2.6 * len(columns)), sharex=True)
    for ax, (attr, label, col), (lo, hi) in zip(axes, columns, limits):
        for name, run in runs.items():
            ax.plot(run.t, getattr(run, attr)[:, col], label=name, linewidth=1.1)
        if setpoints:
            first = next(iter(runs.values()))
            ax.step(first.t, first.s[:, col], where="post", color="k", linestyle=":", label="set-point")
        for v in (lo, hi):
            ax.axhline(v, color="r", linewidth=0.7, linestyle="--")
        ax.set_ylabel(label)
    axes[0].set_title(title)
    axes[0].legend(fontsize=8, ncol=2, loc="upper left")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def plot_response(run: RunResult, params: FourTankParams, path: str) -> str:
    """One controller: h1, h2 with set-points, h3, h4 and both flows, limits dashed."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    panels = [
        (axes[0], run.h[:, :2], ["h1", "h2"], "lower tanks [m]", params.h_min_m[0], params.h_max_m[0]),
        (axes[1], run.h[:, 2:], ["h3", "h4"], "upper tanks [m]", params.h_min_m[2], params.h_max_m[2]),
        (axes[2], run.q, ["qa", "qb"], "flows [m³/h]", 0.0, max(params.q_max_m3h)),
    ]
    for ax, data, labels, ylabel, lo, hi in panels:
        for col, label in enumerate(labels):
            ax.plot(run.t, data[:, col], label=label, linewidth=1.1)
        for v in (lo, hi):
            ax.axhline(v, color="r", linewidth=0.7, linestyle="--")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8, loc="upper left")
    for col in range(2):
        axes[0].step(run.t, run.s[:, col], where="post", color="k", linestyle=":", linewidth=0.9)
    axes[0].set_title(f"{run.name}: J = {run.J:.2f}, t_s = {run.t_s:.0f} s (simulation)")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def plot_runs(runs: Mapping[str, RunResult], params: FourTankParams, out_dir: str) -> list[str]:
    """Per-controller responses and the overlaid level and flow figures; returns the paths."""
    h_lo, h_hi, q_lo, q_hi = params.h_min_m, params.h_max_m, params.q_min_m3h, params.q_max_m3h
    responses = [plot_response(run, params, os.path.join(out_dir, f"{name}_response.png"))
                 for name, run in runs.items()]
    return [
        *responses,
        _overlay(runs, [("h", "h1 [m]", 0), ("h", "h2 [m]", 1)], "Controlled levels",
                 os.path.join(out_dir, "levels.png"), [(h_lo[0], h_hi[0]), (h_lo[1], h_hi[1])],
                 setpoints=True),
        _overlay(runs, [("h", "h3 [m]", 2), ("h", "h4 [m]", 3)], "Upper tanks (limits dashed)",
                 os.path.join(out_dir, "upper_tanks.png"), [(h_lo[2], h_hi[2]), (h_lo[3], h_hi[3])]),
        _overlay(runs, [("q", "qa [m³/h]", 0), ("q", "qb [m³/h]", 1)], "Pump flows (limits dashed)",
                 os.path.join(out_dir, "inputs.png"), [(q_lo[0], q_hi[0]), (q_lo[1], q_hi[1])]),
    ]
