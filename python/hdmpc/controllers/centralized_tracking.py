"""Centralized MPC for tracking (Limon et al., Automatica 44(9), 2008; row 1 of Table 2.2).

Terminal ingredient: the terminal *equality* x_N = x_s on the artificial steady state, instead of
the invariant set for tracking of the paper. For a fixed model this keeps the problem feasible
under any set-point change (the set-point enters the cost only); here the disturbance estimate
d̂ moves the model and the steady-state equation every sample, so that guarantee no longer holds
and a failed solve is caught by the counted fallback. Offset removal: the same disturbance
estimator as the regulation MPC.
"""

from __future__ import annotations

from collections.abc import Sequence

from .._validate import FloatArray
from ..mpc import MpcProblem
from .agents import TrackingAgent
from .base import Controller, MpcTuning, PlantDesign


class CentralizedTracking(Controller):
    name = "centralized-tracking"

    def __init__(self, design: PlantDesign, tuning: MpcTuning, offset_free: bool = True) -> None:
        super().__init__(design, tuning, agents=("central",))
        self.agent = TrackingAgent(design, tuning, offset_free)

    def problems(self) -> Sequence[MpcProblem]:
        return (self.agent.problem,)

    def reset(self) -> None:
        self.agent.reset()

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        return self.agent.step(y, setpoint)
