"""Figures of the four-tank benchmark (matplotlib, written as PNG files).

- setpoints.png: the set-point schedule (spec Figure 2.1);
- levels.png: h1, h2 of every controller with the set-points;
- upper_tanks.png: h3, h4 with their limits (the (0.50, 0.75) phase runs close to h4max);
- inputs.png: qa, qb with the pump limits;
- setpoint_region.png: the admissible set-points with the benchmark's marked (spec Figure 2.2);
- NAME_response.png: one controller's four levels and two flows with their limits;
- montecarlo.png: box plot of J per controller over noisy, mismatched runs;
- faults.png: J against the message-loss rate, one line per scheme (`hdmpc faults`).

Four-truck DPC (spec chapter 3): sigma_sets.png (Figure 3.2), tube_sets.png (Figure 3.3),
truck_inputs.png (Figure 3.4), truck_states.png (Figure 3.5); a platoon of more trucks draws
SHOWN_TRUCKS of them, spread from the first to the last.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .benchmarks.faults import FaultSweep
from .benchmarks.fourtank import FourTankExperiment, MonteCarloResult, RunResult, admissible_setpoints
from .benchmarks.scale import BASELINE, ScaleResult
from .benchmarks.trucks import TrucksResult
from .controllers.dpc import DpcDesign
from .plants import FourTankParams
from .sets import Polytope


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
        for k, (name, run) in enumerate(runs.items()):
            # Ten colours in the cycle: from the eleventh run on, the colours repeat dashed.
            ax.plot(run.t, getattr(run, attr)[:, col], label=name, linewidth=1.1, color=f"C{k % 10}",
                    linestyle="-" if k < 10 else "--")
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


def plot_montecarlo(result: MonteCarloResult, path: str) -> str:
    """J of every run, one box per controller, with the published J marked."""
    from .benchmarks.fourtank import PUBLISHED_TABLE_2_2

    names = list(result.runs)
    values = [[r.J for r in result.runs[n]] for n in names]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.boxplot(values, showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20, ha="right")
    published = [(i + 1, PUBLISHED_TABLE_2_2[n][0]) for i, n in enumerate(names) if n in PUBLISHED_TABLE_2_2]
    if published:
        ax.plot(*zip(*published), "k*", label="published J (real plant)")
        ax.legend(loc="best")
    mc = result.montecarlo
    ax.set(ylabel="J", title=f"J over {len(mc.seeds)} run(s): noise σ = {mc.noise_m} m, "
                             f"mismatch ±{100 * mc.mismatch:g} % (simulation)")
    return _save(fig, path)


def plot_faults(sweep: FaultSweep, path: str) -> str:
    """J (mean, with ±1 std bars over the seeds) against the message-loss rate, one line per
    scheme."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name in sweep.names:
        mean, std = zip(*sweep.j(name))
        ax.errorbar(sweep.rates, mean, yerr=std, marker="o", capsize=3, label=name)
    ax.set(xlabel="message loss rate P", ylabel="J", yscale="log",
           title=f"Four-tank benchmark under message loss ({len(sweep.results[0].montecarlo.seeds)} "
                 f"seed(s) per point)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def plot_scale(result: ScaleResult, path: str) -> str:
    """Per-sample time, J gap to the centralized MPC and floats per agent against the ring size
    M, log–log (the gap on a symmetric log axis: a scheme may beat the baseline's J)."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    names = list(dict.fromkeys(r.controller for r in result.runs))
    for k, name in enumerate(names):
        style = {"marker": "o", "label": name, "color": f"C{k}"}  # one colour per scheme in every panel
        runs = sorted((r for r in result.runs if r.controller == name), key=lambda r: r.units)
        m = [r.units for r in runs]
        axes[0].plot(m, [1e3 * r.per_sample_s for r in runs], **style)
        gaps = [(r.units, result.gap_percent(r)) for r in runs]
        shown = [(u, g) for u, g in gaps if g is not None]
        if name != BASELINE and shown:
            axes[1].plot(*zip(*shown), **style)
        if any(r.floats > 0 for r in runs):
            axes[2].plot(m, [r.floats for r in runs], **style)
    axes[0].set(xscale="log", yscale="log", xlabel="units M", ylabel="time per sample [ms]",
                title="Computation")
    axes[1].set(xscale="log", xlabel="units M", ylabel="J gap to centralized [%]", title="Optimality")
    axes[1].set_yscale("symlog", linthresh=0.1)
    axes[2].set(xscale="log", yscale="log", xlabel="units M", ylabel="floats per agent per sample",
                title="Communication")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"Tank ring, N = {result.experiment['horizon']}, {result.experiment['samples']} samples, "
                 f"≤ {result.experiment['max_iterations']} iterations (J per unit against the centralized "
                 f"MPC on the same ring)")
    return _save(fig, path)


def _polygon(ax: plt.Axes, poly: Polytope, **style: object) -> None:
    """A 2-D polytope drawn from its vertices, ordered by angle about their mean."""
    v = np.asarray(poly.vertices())
    mid = v.mean(axis=0)
    v = v[np.argsort(np.arctan2(v[:, 1] - mid[1], v[:, 0] - mid[0]))]
    ax.fill(v[:, 0], v[:, 1], **style)  # type: ignore[arg-type]


SHOWN_TRUCKS = 4
"""The truck figures draw every truck up to this many, else this many spread over the platoon."""


def _shown_trucks(n: int) -> tuple[list[int], str]:
    """Indices of the trucks drawn among n, and a title suffix naming them when some are left out."""
    shown = sorted(set(np.linspace(0, n - 1, min(n, SHOWN_TRUCKS)).round().astype(int).tolist()))
    if len(shown) == n:
        return shown, ""
    return shown, f" — trucks {', '.join(str(i + 1) for i in shown)} of {n}"


def _per_truck_sets(design: DpcDesign, layers: list[tuple[str, str, str]], title: str, path: str) -> str:
    shown, suffix = _shown_trucks(len(design.locals))
    fig, axes = plt.subplots(1, len(shown), figsize=(3.4 * len(shown), 3.4))
    for ax, loc in zip(np.atleast_1d(axes), [design.locals[i] for i in shown]):
        for attr, label, color in layers:
            _polygon(ax, getattr(loc, attr), facecolor=color, edgecolor="k", linewidth=0.7, alpha=0.6,
                     label=label)
        ax.set(title=loc.name, xlabel="position [m]", ylabel="velocity [m/s]")
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="upper left")
    fig.suptitle(title + suffix)
    return _save(fig, path)


def plot_sigma_sets(design: DpcDesign, path: str) -> str:
    """Σ_i, the bounds of the estimation errors (spec Figure 3.2)."""
    return _per_truck_sets(design, [("sigma", r"$\Sigma_i$", "#9ecae1")], "Sets Σ_i (spec Figure 3.2)", path)


def plot_tube_sets(design: DpcDesign, path: str) -> str:
    """𝓔_i ⊇ E_i ⊕ Z_i, with Z_i and E_i drawn inside (spec Figure 3.3)."""
    layers = [("deviation", r"$\mathcal{E}_i$", "#deebf7"), ("e", "$E_i$", "#9ecae1"),
              ("z", "$Z_i$", "#fc9272")]
    return _per_truck_sets(design, layers, r"Sets $\mathcal{E}_i$, $E_i$, $Z_i$ (spec Figure 3.3)", path)


def plot_truck_inputs(result: TrucksResult, path: str) -> str:
    """Left u_i with |u_i| ≤ u_max_i, right û_i with the tightened Û_i, dotted (spec Figure 3.4)."""
    shown, suffix = _shown_trucks(result.params.n_trucks)
    fig, axes = plt.subplots(len(shown), 2, figsize=(10, 2 * len(shown)), sharex=True, squeeze=False)
    for row, i in enumerate(shown):
        loc, u_max = result.design.locals[i], result.params.u_max[i]
        axes[row, 0].plot(result.t, result.u[:, i], linewidth=1.1)
        for v in (-u_max, u_max):
            axes[row, 0].axhline(v, color="r", linestyle=":", linewidth=0.9)
        axes[row, 1].plot(result.t, result.u_hat[:, i], linewidth=1.1)
        if loc.u_hat is not None:
            for d in (-1.0, 1.0):
                axes[row, 1].axhline(d * float(loc.u_hat.support(np.array([d]))), color="r", linestyle=":",
                                     linewidth=0.9)
        axes[row, 0].set_ylabel(f"u{i + 1}")
        axes[row, 1].set_ylabel(f"û{i + 1}")
    axes[0, 0].set_title("applied u_t (limits dotted)")
    axes[0, 1].set_title("nominal û_t/t (Û_i dotted)")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Input trajectories (spec Figure 3.4)" + suffix)
    return _save(fig, path)


def plot_truck_states(result: TrucksResult, path: str) -> str:
    """Positions p_i (solid), first entries of x̃_t (dotted) and of x̂_t/t (dashed) (spec Figure 3.5)."""
    shown, suffix = _shown_trucks(result.params.n_trucks)
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2 * len(shown)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for i, ax in zip(shown, axes):
        ax.plot(result.t, result.x[:, 2 * i], label="p (true)", linewidth=1.2)
        ax.plot(result.t, result.x_ref[:, 2 * i], ":", color="k", label="x̃ (reference)")
        ax.plot(result.t, result.x_hat[:, 2 * i], "--", color="C3", label="x̂ (nominal)", linewidth=0.9)
        ax.set_ylabel(f"p{i + 1} [m]")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Controlled positions with DPC (spec Figure 3.5)" + suffix)
    return _save(fig, path)


def plot_trucks(result: TrucksResult, out_dir: str) -> list[str]:
    """Figures 3.2–3.5 of the trucks' run (at most SHOWN_TRUCKS trucks each); returns the paths."""
    return [
        plot_sigma_sets(result.design, os.path.join(out_dir, "sigma_sets.png")),
        plot_tube_sets(result.design, os.path.join(out_dir, "tube_sets.png")),
        plot_truck_inputs(result, os.path.join(out_dir, "truck_inputs.png")),
        plot_truck_states(result, os.path.join(out_dir, "truck_states.png")),
    ]
