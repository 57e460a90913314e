"""Centralized standard MPC for regulation, offset-free (spec section 2.2, row 2 of Table 2.2).

One agent holds the full linear model; per sample it estimates state and disturbance, computes
the steady-state target of the set-points, and solves one QP (see `RegulationAgent`).
"""

from __future__ import annotations

from collections.abc import Sequence

from .._validate import FloatArray
from ..mpc import MpcProblem
from .agents import RegulationAgent
from .base import Controller, MpcTuning, PlantDesign


class CentralizedRegulation(Controller):
    name = "centralized-regulation"

    def __init__(self, design: PlantDesign, tuning: MpcTuning) -> None:
        super().__init__(design, tuning, agents=("central",))
        self.agent = RegulationAgent(design, tuning)

    def problems(self) -> Sequence[MpcProblem]:
        return (self.agent.problem,)

    def reset(self) -> None:
        self.agent.reset()

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        return self.agent.step(y, setpoint)
