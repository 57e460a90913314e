"""The schemes with interconnection copies (serial, ADMM): the copying QP and its agent."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..._validate import FloatArray
from ...batched import (
    CopyBlockSpec,
    CopyingAgentSpec,
)
from ...comm import Channel
from ...models import LinearModel
from ...mpc import MpcProblem
from ..base import MpcTuning
from .agents import DistributedAgent, EngineAgent
from .views import LocalView


@dataclass
class CopyBlock:
    """One block of an agent's local copy of an in-neighbour's coupling variables."""

    owner: str
    kind: str
    """"inputs" (u_j,0..u_j,N−1) or "states" (x_j,0..x_j,N−1)."""
    matrix: FloatArray
    """B_ij or A_ij: how the block enters this agent's dynamics."""
    lower: FloatArray
    upper: FloatArray
    columns: slice = field(default_factory=lambda: slice(0, 0))
    """Its columns among the augmented QP's inputs."""


class CopyingQp:
    """The local QP of the schemes with interconnection copies (serial, ADMM): agent i decides
    its inputs U_i and copies of the coupling variables of its in-neighbours (their inputs
    where B_ij ≠ 0, their states where A_ij ≠ 0), as extra inputs of its model,

        x_i⁺ = A_ii x_i + B_ii u_i + Σ_j (B_ij ũ_j + A_ij x̃_j) + d_i.

    Quadratic penalties on the copies and on the own variables other agents copy (their weights
    `copy_weight` and `own_input_weight` / `own_state_weight`, fixed by the scheme) are built into
    the QP once; every linear term (multipliers, the values copied, the stage references, the
    terminal cross terms) is passed per solve as a linear term on the inputs (by the engines of
    `batched`, which solve it). `r_extra` (n_u,i, n_u,i) adds a scheme's own quadratic term on
    the own inputs at every stage. The agent's own joint rows (`view.local.joint`) hold on its
    inputs and states, the copies' columns left out of them."""

    def __init__(self, agent: DistributedAgent, copy_weight: float, own_input_weight: float,
                 own_state_weight: float, r_extra: Optional[FloatArray] = None) -> None:
        view, tuning = agent.view, agent.tuning
        m = view.local.model
        self.blocks: list[CopyBlock] = []
        for j, link in view.in_links.items():
            peer = view.peers[j]
            if link.through_inputs:
                self.blocks.append(CopyBlock(j, "inputs", link.b, *peer.u_bounds))
            if link.through_states:
                inf = np.full(peer.nx, np.inf)
                self.blocks.append(CopyBlock(j, "states", link.a, -inf, inf))
        nu = m.nu
        at = nu
        for b in self.blocks:
            b.columns = slice(at, at + b.matrix.shape[1])
            at += b.matrix.shape[1]
        self.nu, self.width = nu, at
        b_aug = np.hstack([m.b] + [b.matrix for b in self.blocks])
        r = np.zeros((at, at))
        r[:nu, :nu] = agent.cost.r + own_input_weight * np.eye(nu) + (0.0 if r_extra is None else r_extra)
        r[nu:, nu:] = copy_weight * np.eye(at - nu)
        self.own_state_weight = own_state_weight
        q = agent.cost.q + own_state_weight * np.eye(m.nx)
        (x_lo, x_hi), (u_lo, u_hi) = view.local.deviation_bounds()
        lower = np.concatenate([u_lo] + [b.lower for b in self.blocks])
        upper = np.concatenate([u_hi] + [b.upper for b in self.blocks])
        stage = None
        if view.local.joint:
            gx, gu, limit = view.local.joint_deviation()
            stage = (gx, np.hstack([gu, np.zeros((len(limit), at - nu))]), limit)
        self.weights = (q, r, agent.cost.p)
        """(Q, R, P) of the QP: the augmented inputs' R and the states' Q with the penalties in."""
        self.bounds = ((x_lo, x_hi), (lower, upper))
        """The QP's state limits and its augmented inputs' (deviations; copies of states free)."""
        self.qp = MpcProblem(LinearModel(m.a, b_aug, m.c, m.ts_s), tuning.horizon, q, r, (x_lo, x_hi),
                             (lower, upper), p=agent.cost.p, form=tuning.form_for(at), solver=tuning.solver,
                             soft_penalty=tuning.soft_penalty, stage=stage)


class CopyingAgent(EngineAgent):
    """An agent of a scheme with interconnection copies (serial, ADMM): its `CopyingQp`, whose
    iterations its group's engine runs."""

    def __init__(self, view: LocalView, tuning: MpcTuning, channel: Channel,
                 terminal_weight: Optional[FloatArray], weights: tuple[float, float, float],
                 r_extra: Optional[FloatArray] = None) -> None:
        super().__init__(view, tuning, channel, terminal_weight=terminal_weight)
        self.local = CopyingQp(self, *weights, r_extra=r_extra)

    def problems(self) -> list[MpcProblem]:
        return [self.local.qp]

    def copying_spec(self) -> CopyingAgentSpec:
        """What the group's engine needs of this agent (its QP, copies, couplings)."""
        index = self.channel.index
        return CopyingAgentSpec(
            index[self.name], self.local.qp, len(self.view.inputs), self.cost.r,
            [CopyBlockSpec(index[b.owner], b.kind == "states", b.columns.start, b.matrix.shape[1])
             for b in self.local.blocks],
            [(index[j], p) for j, p in self.cost.terminal.items()],
            [(index[j], lk.through_inputs, lk.through_states) for j, lk in self.view.out_links.items()],
            self.engine_peers())
