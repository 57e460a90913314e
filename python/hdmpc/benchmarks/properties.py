"""Table 2.1 of the spec (qualitative properties per controller), regenerated with evidence.

Each entry comes from something the code knows or measured, printed beside the published one:

- model: the largest model an agent's QP holds (states of its prediction model), against the
  plant's;
- optimality: the gap (max |u − u_c|, m³/h) between the controller's first input and the
  centralized regulation MPC's (same N and N_c) at one sample from the same state, with the
  iterative schemes allowed `GAP_ITERATIONS` iterations; "optimal" when it is ≤ `OPTIMAL_GAP_M3H`;
- constraints: the nominal run's largest level violation (within ±1 cm counts as kept, the spec's
  real-plant observation), the samples whose command left the pump range (before the pumps'
  saturation; n/a for the regulator, whose loop runs in Rust), and the spills over a tank's rim;
- stability: what the run shows of it: the largest mean |Δq| per sample over the last 1000 s of
  a phase (a loop at rest: ~0; chattering: large), not a proof;
- optimisation class: what each agent solves: a QP (`mpc.MpcProblem`, the Rust regulator, the
  nonlinear MPCs' shooting QP), an NLP (the bargaining game's Nash program, a convex NLP solved by
  a barrier method; the spec says NLP), or any other conic program.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np

from ..batched import EngineGroup
from ..controllers import CONTROLLERS, CentralizedRegulation, Controller, PlantDesign
from ..metrics import input_activity
from ..mpc import MpcProblem, NashBargaining
from ..shooting import ShootingQp
from .fourtank import ROW_OPTIONS, RunResult

PUBLISHED_TABLE_2_1 = {
    # name: (model, optimality, constraints, stability, optimisation) — spec Table 2.1; the spec
    # has one SD-DMPC row for both variants; "-" where the spec's cell is empty.
    "centralized-tracking": ("linear, full model", "suboptimal", "constraints", "stability", "QP"),
    "centralized-regulation": ("linear, full model", "optimal", "constraints", "stability", "QP"),
    "decentralized": ("linear, local model", "suboptimal", "-", "-", "QP"),
    "cooperative-game": (
        "linear, local model (full model)", "suboptimal", "constraints", "(stability)", "QP"
    ),
    "sd-dmpc": ("linear, local model", "optimal", "constraints", "-", "QP"),
    "sd-dmpc-kf": ("linear, local model", "optimal", "constraints", "-", "QP"),
    "bargaining-game": ("linear, local model", "suboptimal", "constraints", "-", "NLP"),
    "serial": ("linear, local model", "optimal", "constraints", "-", "QP"),
}

GAP_ITERATIONS = 500
"""Iterations the iterative schemes get for the optimality gap."""
OPTIMAL_GAP_M3H = 1e-4
"""Largest first-input gap (m³/h) to the centralized regulation MPC still called optimal."""
GAP_STATE_M = (0.40, 0.90, 0.30, 1.20)
"""Levels (m) of the one sample at which the gap is measured: away from every steady state, with
h4 near its limit."""
GAP_SETPOINT_M = (0.50, 0.75)
LEVEL_BAND_M = 0.01
"""Levels within the limits ± 1 cm count as kept (issue 10; the spec saw no active state limit)."""


@dataclass(frozen=True)
class Properties:
    """One row of Table 2.1 with its evidence."""

    name: str
    model_states: int
    plant_states: int
    gap_m3h: float
    max_level_violation_m: float
    commands_outside_limits: Optional[int]
    spills: int
    activity_m3h: float
    optimisation: str

    def cells(self) -> tuple[str, str, str, str, str]:
        model = ("full" if self.model_states == self.plant_states else "local") + \
            f" ({self.model_states} of {self.plant_states} states)"
        optimal = "optimal" if self.gap_m3h <= OPTIMAL_GAP_M3H else "suboptimal"
        kept = "kept" if self.max_level_violation_m <= LEVEL_BAND_M else "violated"
        n_out = "n/a" if self.commands_outside_limits is None else self.commands_outside_limits
        constraints = (f"levels {kept} (max {100 * self.max_level_violation_m:.1f} cm out), "
                       f"{n_out} commands outside pump limits, {self.spills} spills")
        return (model, f"{optimal} (gap {self.gap_m3h:.1e} m³/h)", constraints,
                f"mean |Δq| at rest {self.activity_m3h:.1e} m³/h", self.optimisation)

    def to_json_dict(self) -> dict[str, object]:
        published = PUBLISHED_TABLE_2_1.get(self.name)
        columns = ("model", "optimality", "constraints", "stability", "optimisation")
        return {
            "evidence": asdict(self),
            "ours": dict(zip(columns, self.cells())),
            "published": dict(zip(columns, published)) if published else None,
        }


def _optimisation(controller: Controller) -> str:
    """"QP" for `MpcProblem`s, the Rust regulator's QP and the nonlinear MPC's shooting QP (one per
    real-time iteration); "NLP" for the bargaining game's Nash program; "conic" for any other."""
    if isinstance(controller, CentralizedRegulation):
        return "QP"
    kinds = {"QP" if isinstance(p, (MpcProblem, ShootingQp)) else "NLP" if isinstance(p, NashBargaining)
             else "conic" for p in _programs(controller)}
    return " + ".join(sorted(kinds))


def _programs(controller: Controller) -> list[object]:
    """What the controller's agents solve: its problems, an engine's agents' QPs in its place."""
    out: list[object] = []
    for p in controller.problems():
        out.extend(p.problems if isinstance(p, EngineGroup) else [p])
    return out


def measure_properties(run: RunResult, design: PlantDesign) -> Properties:
    """Table 2.1's row for `run` (a nominal benchmark run of one controller on `design`)."""
    cls = CONTROLLERS[run.name]
    tuning = cls.default_tuning(run.horizon)
    options: dict[str, object] = {"max_iterations": GAP_ITERATIONS} if cls.iterative else {}
    options.update(ROW_OPTIONS.get(run.name, {}))
    controller = cls(design, tuning, **options)
    h, s = np.array(GAP_STATE_M), np.array(GAP_SETPOINT_M)
    u = controller.step(h, s)
    reference = CentralizedRegulation(design, tuning).step(h, s)
    states = [p.model.nx if isinstance(p, MpcProblem) else p.nx for p in _programs(controller)
              if isinstance(p, (MpcProblem, ShootingQp))]
    return Properties(
        name=run.name,
        model_states=max(states) if states else design.model.nx,
        plant_states=design.model.nx,
        gap_m3h=float(np.abs(u - reference).max()),
        max_level_violation_m=run.max_level_violation_m(),
        commands_outside_limits=run.commands_outside_limits,
        spills=run.spills(),
        activity_m3h=input_activity(run.t, run.q, run.s),
        optimisation=_optimisation(controller),
    )


def properties_table(rows: list[Properties]) -> str:
    """Table 2.1, ours with evidence and the spec's entries, as plain text."""
    lines = ["Table 2.1 (ours, with evidence | published)"]
    for p in rows:
        pub = PUBLISHED_TABLE_2_1.get(p.name)
        lines.append(f"{p.name}:")
        for label, ours, theirs in zip(("model", "optimality", "constraints", "stability", "optimisation"),
                                       p.cells(), pub or ("-",) * 5):
            lines.append(f"  {label:<13}{ours:<78} | {theirs}")
    return "\n".join(lines)


def properties_markdown(rows: list[Properties]) -> str:
    """Table 2.1 as a Markdown table (properties.md)."""
    head = ("| controller | model | optimality | constraints | stability | optimisation |\n"
            "|---|---|---|---|---|---|")
    out = ["# Table 2.1, regenerated (hdmpc fourtank)", "",
           "Each cell: ours (from the code and the nominal run) / the spec's published entry.", "", head]
    for p in rows:
        pub = PUBLISHED_TABLE_2_1.get(p.name) or ("-",) * 5
        out.append(f"| {p.name} | " + " | ".join(f"{o} / {t}" for o, t in zip(p.cells(), pub)) + " |")
    out += ["", __doc__.split("\n\n", 1)[1].strip(), ""]
    return "\n".join(out)
