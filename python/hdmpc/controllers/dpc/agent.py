"""DPC on-line: one agent per subsystem (its observer, references and i-DPC problem) and the
controller that runs them over a counting channel."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..._validate import FloatArray, as_matrix, as_vector
from ...comm import Channel
from ..base import ControllerReport, account
from .design import DpcDesign, LocalDesign
from .qp import DpcQp


class DpcAgent:
    """Subsystem i's controller: its observer, its reference and its neighbours' references (the
    pieces received), its i-DPC problem, and its last plan."""

    def __init__(self, loc: LocalDesign, horizon: int, channel: Channel) -> None:
        self.loc, self.N, self.channel = loc, horizon, channel
        self.qp = DpcQp(loc, horizon)
        self.events = {"infeasible": 0, "shifted_plan": 0, "auxiliary_law": 0}
        self.xbar = np.zeros(loc.nx)
        self.reference: deque[FloatArray] = deque()
        self.neighbour_refs: dict[str, deque[FloatArray]] = {}
        self.plan: Optional[tuple[FloatArray, FloatArray]] = None
        self.u = np.zeros(loc.nu)

    @property
    def name(self) -> str:
        return self.loc.name

    def start(self, xbar0: FloatArray, reference: FloatArray) -> None:
        """x̄_0 and x̃_[0:N−1]; the reference goes to the receivers (its first transmission)."""
        self.xbar = xbar0.copy()
        self.reference = deque(reference)
        self.plan = None
        for other in self.loc.receivers:
            self.channel.send(self.name, other, "initial-reference", reference)

    def receive_initial_references(self) -> None:
        msgs = {m.sender: m for m in self.channel.receive(self.name, "initial-reference")}
        self.neighbour_refs = {
            j: deque(msgs[j].payload.reshape(self.N, -1)) for j in self.loc.sources
        }

    def _coupling(self) -> FloatArray:
        """Σ_j A_ij x̃_k^[j], k = t..t+N−1: the known input of the nominal model (3.5)."""
        out = np.zeros((self.N, self.loc.nx))
        for j, a_ij in self.loc.couplings.items():
            out += np.array(self.neighbour_refs[j]) @ a_ij.T
        return out

    def _joint_refs(self) -> Optional[FloatArray]:
        """Σ_{j ∈ 𝓗_i} G_j x̃_k^[j], k = t..t+N−1 (N × r): the neighbours' part of the regional
        constraints (3.13), None without rows."""
        joint = self.loc.joint
        if joint is None:
            return None
        out = np.zeros((self.N, len(joint.limit)))
        for j, g_j in joint.reference.items():
            out += np.array(self.neighbour_refs[j]) @ g_j.T
        return out

    def feasible(self) -> bool:
        """Whether the i-DPC problem of this sample has a solution (solved, not counted)."""
        return self.qp.solve(self.xbar, np.array(self.reference), self._coupling(), self._joint_refs(),
                             record=False) is not None

    def plan_and_send(self) -> FloatArray:
        """Steps 1–4 of the algorithm box; returns u_t^[i]."""
        loc = self.loc
        coupling = self._coupling()
        plan = self.qp.solve(self.xbar, np.array(self.reference), coupling, self._joint_refs())
        solved = plan is not None
        if plan is None:
            self.events["infeasible"] += 1
            plan = self._fallback_plan(coupling)
        self.plan = plan
        x_hat, u_hat = plan
        self.u = u_hat[0] + loc.k_aux @ (self.xbar - x_hat[0])  # (3.16)
        if not solved:
            self.u = self._scaled_into_u(self.u)  # a plan not re-optimised may leave U_i
        new_ref = x_hat[self.N]  # (3.17)
        self.reference.append(new_ref)
        for other in loc.receivers:
            self.channel.send(self.name, other, "reference", new_ref)
        for other in loc.estimate_receivers:
            self.channel.send(self.name, other, "estimate", self.xbar)
        return self.u

    def _fallback_plan(self, coupling: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The shifted previous plan with û_{t+N−1} = K x̂_{t+N−1} appended (section 3.6.2), or,
        without a plan, the auxiliary law from x̂ = x̄ (û = K x̄, applied scaled into U_i)."""
        loc = self.loc
        if self.plan is not None:
            self.events["shifted_plan"] += 1
            x_prev, u_prev = self.plan
            x_last = x_prev[-1]
            u_last = loc.k_aux @ x_last
            x_next = loc.a @ x_last + loc.b @ u_last + coupling[-1]
            return np.vstack([x_prev[1:], x_next]), np.vstack([u_prev[1:], u_last])
        self.events["auxiliary_law"] += 1
        x, xs, us = self.xbar.copy(), [], []
        for k in range(self.N):
            xs.append(x)
            us.append(loc.k_aux @ x)
            x = loc.a @ x + loc.b @ us[-1] + coupling[k]
        return np.vstack([*xs, x]), np.vstack(us)

    def _scaled_into_u(self, u: FloatArray) -> FloatArray:
        """The largest α u, α ∈ [0, 1], inside U_i (which holds the origin): last resort only."""
        s = self.loc.u_set
        if s is None:
            return u
        ratios = s.A @ u
        pos = ratios > 0
        return u * min(1.0, float((s.b[pos] / ratios[pos]).min())) if pos.any() else u

    def update(self, y: FloatArray) -> None:
        """Step 5: receive the neighbours' pieces, shift the references, observer (3.3)."""
        loc = self.loc
        refs = {m.sender: m.payload for m in self.channel.receive(self.name, "reference")}
        estimates = {m.sender: m.payload for m in self.channel.receive(self.name, "estimate")}
        x_next = loc.a @ self.xbar + loc.b @ self.u - loc.l_obs @ (y - loc.c @ self.xbar)
        for j, a_ij in loc.couplings.items():
            x_next += a_ij @ estimates[j]
        for j, ref in self.neighbour_refs.items():
            ref.popleft()
            ref.append(refs[j])
        self.reference.popleft()
        self.xbar = x_next


@dataclass
class DpcSnapshot:
    """Collective vectors of one sample, in the model's state and input order."""

    xbar: FloatArray
    """x̄_t, the observers' estimates."""
    x_hat: FloatArray
    """x̂_{t/t}."""
    u_hat: FloatArray
    """û_{t/t}."""
    x_ref: FloatArray
    """x̃_t."""
    u: FloatArray
    """u_t (3.16)."""


class DpcController:
    """The on-line DPC loop over all subsystems of a `DpcDesign`."""

    def __init__(self, design: DpcDesign) -> None:
        if not isinstance(design, DpcDesign):
            raise TypeError(f"design: expected a DpcDesign, got {type(design).__name__}")
        self.design = design
        self.channel = Channel(design.names)
        self.agents = [DpcAgent(loc, design.tuning.horizon, self.channel) for loc in design.locals]
        self.samples = 0
        self._started = False
        self.last: Optional[DpcSnapshot] = None
        """The sample last stepped."""

    def start(self, xbar0: object, reference: Optional[object] = None) -> None:
        """Observer initial state x̄_0 (n,) and the initial reference x̃_[0:N−1] (N × n; default
        `DpcDesign.auxiliary_reference`). The references' transmission counts in sample 0."""
        n, N = self.design.partition.model.nx, self.design.tuning.horizon
        x0 = as_vector("xbar0", xbar0, n)
        ref = self.design.auxiliary_reference(x0) if reference is None else \
            as_matrix("reference", reference, N, n)
        for agent, sub in zip(self.agents, self.design.partition.subsystems):
            agent.start(x0[list(sub.states)], ref[:, list(sub.states)])
        for agent in self.agents:
            agent.receive_initial_references()
        self._started = True

    def infeasible_start(self) -> list[str]:
        """After `start`: the subsystems whose i-DPC problem has no solution at t = 0, i.e. the
        start (x̄_0, x̃_[0:N−1]) lies outside the region of initial conditions of Theorem 1 for
        them (Definition 1). Solves without counting; the first `step` then falls back there."""
        if not self._started:
            raise ValueError("start: call start(xbar0, reference) before infeasible_start")
        return [a.name for a in self.agents if not a.feasible()]

    def step(self, y: object) -> FloatArray:
        """One sample: every agent plans and sends, then every agent receives and updates its
        observer with its own measurement y_t^[i]. Returns u_t (m,)."""
        if not self._started:
            raise ValueError("start: call start(xbar0, reference) before the first step")
        model = self.design.partition.model
        y_ = as_vector("y", y, model.ny)
        u = np.zeros(model.nu)
        for agent, sub in zip(self.agents, self.design.partition.subsystems):
            u[list(sub.inputs)] = agent.plan_and_send()
        self.last = self._snapshot()
        for agent, sub in zip(self.agents, self.design.partition.subsystems):
            agent.update(y_[list(sub.outputs)])
        self.channel.end_sample()
        self.samples += 1
        return u

    def _snapshot(self) -> DpcSnapshot:
        """x̄_t, x̂_{t/t}, û_{t/t}, x̃_t and u_t, between planning and the observer update."""
        model = self.design.partition.model
        out = {k: np.zeros(model.nx) for k in ("xbar", "x_hat", "x_ref")}
        u_hat, u = np.zeros(model.nu), np.zeros(model.nu)
        for agent, sub in zip(self.agents, self.design.partition.subsystems):
            xs, us = list(sub.states), list(sub.inputs)
            out["xbar"][xs] = agent.xbar
            assert agent.plan is not None  # set by plan_and_send
            out["x_hat"][xs] = agent.plan[0][0]
            u_hat[us] = agent.plan[1][0]
            out["x_ref"][xs] = agent.reference[0]
            u[us] = agent.u
        return DpcSnapshot(out["xbar"], out["x_hat"], u_hat, out["x_ref"], u)

    def events(self) -> dict[str, int]:
        return {k: sum(a.events[k] for a in self.agents) for k in self.agents[0].events}

    def report(self) -> ControllerReport:
        return account([a.qp for a in self.agents], self.samples, self.channel, self.events())
