"""The centralized regulation MPC over the agents' estimators: the baseline of `hdmpc scale`.

It solves the same optimisation problem as the distributed schemes on a large plant, so that
their gap to it measures what the distribution costs and nothing else: the agents' local
offset-free estimators, the target layer's targets, the same (structured) terminal weight, one
QP over the whole plant. Per sample:

1. every agent: (x̂_i, d̂_i) ← local estimator; d̂_i to the target layer; targets from it;
   x̂_i to the central solver
2. central: plan ← argmin Σ ‖x_k − x_s‖²_Q + ‖u_k − u_s‖²_R + ‖x_N − x_s‖²_P
   s.t. x⁺ = A x + B u + d̂, input limits, softened state limits (the sparse form on the plant's
   structure)
3. central → every agent: its u_i(0), and its in-neighbours' u_j(0) and x̂_j where they enter
   its dynamics (what its estimator needs); the agent applies u_i(0)

The spec's centralized regulation MPC (row 2 of Table 2.2) is `CentralizedRegulation`, with a
Kalman filter of the whole plant and the centralized LQR terminal weight.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from .._validate import FloatArray
from .base import MpcTuning, PlantDesign
from .distributed import DistributedAgent, DistributedController, PeerPlan
from .distributed.views import JointPolicy

CENTRAL = "central"
"""The channel name of the central solver."""


class CentralizedOverAgents(DistributedController):
    name = "centralized-regulation"
    """The regulation MPC's name on every command (`hdmpc scale` runs this form of it)."""
    services: ClassVar[tuple[str, ...]] = (CENTRAL,)
    placeable: ClassVar[bool] = False
    """One QP over the whole plant, fed from every agent's attributes: nothing to spread."""
    joint_policy: ClassVar[JointPolicy] = "all"
    """Its one QP holds every joint row (`MpcTuning.problem`)."""

    def __init__(self, design: PlantDesign, tuning: MpcTuning) -> None:
        super().__init__(design, tuning, terminal="blocks")
        assert self.terminal_weight is not None
        self.agents = [DistributedAgent(v, tuning, self.channel, terminal_weight=self.terminal_weight)
                       for v in self.views]
        self.qp = tuning.problem(design, p=self.terminal_weight)
        self._x_hat = np.zeros(design.model.nx)
        self._states = {v.name: v.states for v in self.views}

    def problems(self) -> Sequence[Any]:
        return [self.qp]

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        self.begin_sample(y, setpoint)
        self.phase(lambda a: self.channel.send(a.name, CENTRAL, "estimate", a.x_hat))
        nx, nu, n = self.design.model.nx, self.design.model.nu, self.tuning.horizon
        x_s, u_s, d_hat = np.zeros(nx), np.zeros(nu), np.zeros(nx)
        for name, x_i in self.channel.collect(CENTRAL, "estimate").items():
            self._x_hat[self._states[name]] = x_i
        for a in self.agents:
            x_s[a.view.states], u_s[a.view.inputs] = a.x_s, a.u_s
            d_hat[a.view.states] = self.targets.disturbance[a.view.states]
        plan = self.qp.solve(self._x_hat, x_ref=x_s, u_ref=u_s, c=np.tile(d_hat, n)).inputs[0]
        for a in self.agents:
            self.channel.send(CENTRAL, a.name, "inputs", self._payload(a, plan))
        self.phase(self._apply)
        return self.held_inputs()

    def _payload(self, agent: DistributedAgent, u0: FloatArray) -> FloatArray:
        parts = [u0[agent.view.inputs]]
        for j, link in agent.view.in_links.items():
            peer = agent.view.peers[j]
            if link.through_inputs:
                parts.append(u0[peer.inputs])
            if link.through_states:
                parts.append(self._x_hat[peer.states])
        return np.concatenate(parts)

    @staticmethod
    def _apply(agent: DistributedAgent) -> None:
        """The agent applies its input and tells its estimator what its in-neighbours applied
        (a lost message: it holds its last input, and its estimator its last knowledge)."""
        payload = agent.channel.collect(agent.name, "inputs").get(CENTRAL)
        if payload is None:
            agent.applied(agent.last_input - agent.view.local.u_op)
            return
        nu = len(agent.view.inputs)
        at = nu
        for j, link in agent.view.in_links.items():
            peer = agent.view.peers[j]
            inputs = states = None
            if link.through_inputs:
                inputs, at = payload[at: at + peer.nu][None], at + peer.nu
            if link.through_states:
                states, at = payload[at: at + peer.nx][None], at + peer.nx
            agent.book[j] = PeerPlan(inputs, states)
        agent.applied(payload[:nu])
