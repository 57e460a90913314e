"""Single-agent MPC building blocks: one estimator and one QP over the agent's own model.

The centralized tracking controller is one such agent over the full plant; the decentralized one
is several, each over its own subsystem.
"""

from __future__ import annotations

from typing import Optional

from .._validate import FloatArray
from ..estimators import OffsetFreeEstimator
from ..mpc import MpcProblem, Plan, TerminalKind
from .base import MpcTuning, PlantDesign


class _EstimatingAgent:
    """`agent`: the agent's name in error messages (None: the centralized controller)."""

    def __init__(self, design: PlantDesign, tuning: MpcTuning, offset_free: bool,
                 agent: Optional[str] = None) -> None:
        self.design = design
        self.estimator = OffsetFreeEstimator(
            design.model, *tuning.noise, disturbance=tuning.disturbance_model(design, offset_free, agent),
        )
        self.plan: Plan | None = None
        self._y_op = design.y_op
        self._r_op = design.tracked @ design.x_op

    def estimate(self, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(x̂, B_d d̂) from the measurement (the first one starts the filter)."""
        return self.estimator.correct(y - self._y_op)

    def apply(self, plan: Plan) -> FloatArray:
        """Keeps the plan, tells the estimator the input, returns the absolute input."""
        self.plan = plan
        u = plan.inputs[0]
        self.estimator.predict(u)
        return self.design.u_op + u

    def reset(self) -> None:
        self.estimator.restart()
        self.problem.reset()
        self.plan = None


class TrackingAgent(_EstimatingAgent):
    """MPC for tracking (Limon, Alvarado, Alamo, Camacho, Automatica 44(9), 2008):

    1. x̂ (and d̂ when offset-free) ← estimator(y); the model's additive term is B_d d̂ and the
       set-points are shifted by what d̂ adds to the tracked outputs (`hdmpc.disturbance`)
    2. plan, (x_s, u_s) ← argmin MPC with the artificial steady state (x_s, u_s) as decision
       variables, the terminal ingredient `terminal` (x_N = x_s by default, or only the cost)
       and, if given, `terminal_set` (rows on (x_N, x_s, u_s), the paper's invariant set for
       tracking), and offset cost ‖H x_s − s‖²_T with T = offset_weight · H P Hᵀ (the paper's
       T = 100 P, seen from the tracked outputs)
    3. apply u_0
    """

    def __init__(
        self, design: PlantDesign, tuning: MpcTuning, offset_free: bool, terminal: TerminalKind = "equality",
        terminal_set: Optional[tuple[FloatArray, FloatArray]] = None, agent: Optional[str] = None,
    ) -> None:
        super().__init__(design, tuning, offset_free, agent)
        p = tuning.terminal_weight(design)
        h = design.tracked
        self.problem: MpcProblem = tuning.problem(
            design, p=p, terminal=terminal, tracking=(h, tuning.offset_weight * (h @ p @ h.T)),
            terminal_set=terminal_set,
        )

    def step(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        x_hat, c = self.estimate(y)
        target = setpoint - self._r_op - self.estimator.tracked_offset()
        plan = self.problem.solve(x_hat, c=c, y_target=target, c_ss=c)
        return self.apply(plan)
