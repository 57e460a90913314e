"""Decentralized MPC for tracking (row 3 of Table 2.2).

Each agent runs the MPC for tracking on its own subsystem model (A_ii, B_ii), ignoring the
coupling through the other agent's input, with its own measurement and set-point. The agents
never use the channel.

Choices: the terminal ingredient is the cost ‖x_N − x_s‖²_P only, because in agent 1's local
model h3 is driven by the other agent's pump alone, so a terminal equality x_N = x_s is
infeasible whenever h3 is away from its steady value. By default there is no disturbance model
(`offset_free=False`): the spec reports the decentralized scheme settling fast to an equilibrium
away from the set-point, which is what a controller without offset removal does. The
four-tank's wrong-way steady-state pairing (RGA λ11 = −0.40) makes any design that ignores the
coupling poor; the variants' measured indices are in benches/README.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._validate import FloatArray
from ..mpc import MpcProblem
from .agents import TrackingAgent
from .base import Controller, MpcTuning, PlantDesign


class Decentralized(Controller):
    name = "decentralized"

    def __init__(self, design: PlantDesign, tuning: MpcTuning, offset_free: bool = False) -> None:
        if design.partition is None:
            raise ValueError("design.partition: the decentralized controller needs a partition into agents")
        names = tuple(s.name for s in design.partition.subsystems)
        super().__init__(design, tuning, agents=names)
        self.agents = {
            n: TrackingAgent(design.local(n), tuning, offset_free, terminal="free") for n in names
        }
        self._outputs = {n: list(design.partition.subsystem(n).outputs) for n in names}
        self._inputs = {n: list(design.partition.subsystem(n).inputs) for n in names}
        self._setpoints = {n: design.tracked_rows(n) for n in names}

    def problems(self) -> Sequence[MpcProblem]:
        return tuple(a.problem for a in self.agents.values())

    def reset(self) -> None:
        for a in self.agents.values():
            a.reset()

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        u = np.empty(self.design.model.nu)
        for name, agent in self.agents.items():
            u[self._inputs[name]] = agent.step(y[self._outputs[name]], setpoint[self._setpoints[name]])
        return u
