"""The agents' per-iteration numerics in Rust, for a group of agents at once (the agents one
process hosts): their local QPs solved in parallel without the GIL, their messages handed out
and taken back as `comm.Bulk`, so that the Channel still counts, loses and delivers every one.

A scheme module keeps its algorithm box and calls one method per step for the whole group.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np
from numpy.typing import NDArray

from . import _core
from ._validate import FloatArray
from .comm import Bulk
from .mpc import MpcProblem, SolveCounters


@dataclass(frozen=True)
class CopyBlockSpec:
    """Columns [first, first + width) of an agent's QP inputs: its copy of agent `owner`'s
    inputs (states=False) or states x_0..x_N−1 (states=True)."""

    owner: int
    states: bool
    first: int
    width: int


@dataclass(frozen=True)
class PlanLayoutSpec:
    """A plan message between an agent and `peer`: widths of its inputs, states x_0..x_N−1 and
    terminal deviation x_N − x_s (0 where the message leaves them out)."""

    peer: int
    inputs: int
    states: int
    end: int


@dataclass(frozen=True)
class SourceSpec:
    """A peer whose plan an agent's engine keeps: the layout of its messages, where its steady
    target sits in the target layer's message to the agent (x_s, then u_s: first entry and
    length) and its input limits (deviations): a fresh book holds that target, clipped."""

    layout: PlanLayoutSpec
    x_s: tuple[int, int]
    u_s: tuple[int, int]
    u_min: FloatArray
    u_max: FloatArray


@dataclass(frozen=True)
class Peers:
    """What an engine keeps of an agent's peers: its sources, and the (source, its states?)
    whose first rows the agent's estimator takes as applied, in its model's order."""

    sources: Sequence[SourceSpec]
    known: Sequence[tuple[int, bool]]

    def arguments(self) -> tuple[list[tuple[int, int, int, int, int, int, int, int, FloatArray, FloatArray]],
                                 list[tuple[int, bool]]]:
        return ([(s.layout.peer, s.layout.inputs, s.layout.states, s.layout.end, *s.x_s, *s.u_s,
                  np.asarray(s.u_min, dtype=np.float64), np.asarray(s.u_max, dtype=np.float64))
                 for s in self.sources], list(self.known))


@dataclass(frozen=True)
class CopyingAgentSpec:
    """What a group of a copying scheme (serial, ADMM) needs of an agent; indices are Channel
    participant indices."""

    index: int
    qp: MpcProblem
    """The local QP: own inputs first, then the copies; the scheme's penalties in its weights."""
    nu: int
    r: FloatArray
    """R_ii, (n_u, n_u)."""
    blocks: Sequence[CopyBlockSpec]
    terminal: Sequence[tuple[int, FloatArray]]
    """(peer, P_ij) terminal cross blocks."""
    copied_by: Sequence[tuple[int, bool, bool]]
    """(out-neighbour, copies my inputs?, copies my states?)."""
    peers: Peers

    def arguments(self) -> tuple[int, _core.MpcQp, int, FloatArray, list[tuple[int, bool, int, int]],
                                 list[tuple[int, FloatArray]], list[tuple[int, bool, bool]]]:
        return (self.index, self.qp.core, self.nu, np.asarray(self.r, dtype=np.float64),
                [(b.owner, b.states, b.first, b.width) for b in self.blocks],
                [(j, np.asarray(p, dtype=np.float64)) for j, p in self.terminal], list(self.copied_by))


def _bulk(arrays: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], FloatArray]) -> Bulk:
    """An engine's messages: their layout built and their data checked finite in Rust, their
    indices the channel's (the agents were added with them)."""
    return Bulk(*arrays, checked=True)


def _layouts(specs: Sequence[PlanLayoutSpec]) -> list[tuple[int, int, int, int]]:
    return [(s.peer, s.inputs, s.states, s.end) for s in specs]


class EngineGroup:
    """What every group has: agents addressed by their place k in the group; `active` masks
    the ones taking part in a step (an agent in an outage takes no part)."""

    _core: Union[_core.AdmmGroup, _core.SensitivityGroup, _core.SerialGroup]

    def __init__(self, qps: Sequence[MpcProblem], nu: Sequence[int]) -> None:
        self._qps, self._nu = list(qps), list(nu)

    def __len__(self) -> int:
        return len(self._qps)

    @property
    def problems(self) -> list[MpcProblem]:
        """The agents' local QPs as they were specified (the engine solves copies of them)."""
        return list(self._qps)

    def start(self, k: int, fresh: bool, x_hat: FloatArray, d_hat: FloatArray, x_s: FloatArray,
              u_s: FloatArray, targets: FloatArray) -> None:
        """Agent k's sample: its estimates and targets (deviations from the operating point),
        and the target layer's whole message to it (its peers' targets, where a fresh book
        starts). The engine keeps the book of peers' plans from sample to sample, shifted.
        `fresh`: the agent has no plan yet."""
        self._core.start(k, fresh, x_hat, d_hat, x_s, u_s, np.asarray(targets, dtype=np.float64))

    def plan(self, k: int) -> FloatArray:
        """Agent k's plan of own inputs (N, n_u)."""
        return self._core.plan(k, self._nu[k])

    def known(self, k: int) -> FloatArray:
        """The first rows of agent k's peers' plans that its estimator takes as applied."""
        return self._core.known(k)

    def reset(self, k: int) -> None:
        """Agent k restarts: no plan, no fallback plan."""
        self._core.reset(k)

    def save(self, active: Sequence[bool]) -> None:
        """The working agents keep what the next round changes (plan, book, the scheme's
        carried state)."""
        self._core.save(list(active))

    def restore(self, active: Sequence[bool]) -> None:
        """The working agents go back to their last `save` (a void round)."""
        self._core.restore(list(active))

    # -- what `controllers.base.account` reads ----------------------------------------------

    @property
    def counters(self) -> SolveCounters:
        solves, iterations, time_s, fallbacks, soft = self._core.counters()
        return SolveCounters(solves, iterations, time_s, fallbacks, soft)

    @property
    def n_variables(self) -> int:
        return max(q.n_variables for q in self._qps)

    @property
    def n_constraints(self) -> int:
        return max(q.n_constraints for q in self._qps)

    @property
    def solver_name(self) -> str:
        return "/".join(sorted({q.solver_name for q in self._qps}))


class AdmmGroup(EngineGroup):
    """The ADMM agents of one group (`controllers.admm`): steps a–c of its algorithm box for
    every working agent per call. `agents`: (spec, owns inputs?, owns states?, the audience's
    layouts) each."""

    def __init__(self, penalty: float,
                 agents: Sequence[tuple[CopyingAgentSpec, bool, bool, Sequence[PlanLayoutSpec]]]) -> None:
        super().__init__([a.qp for a, *_ in agents], [a.nu for a, *_ in agents])
        self._core = core = _core.AdmmGroup(penalty)
        for a, owns_inputs, owns_states, audience in agents:
            index, qp, nu, r, blocks, terminal, copied_by = a.arguments()
            core.add_agent(index, qp, nu, r, owns_inputs, owns_states, blocks, terminal, copied_by,
                           _layouts(audience), *a.peers.arguments())

    def solve(self, active: Sequence[bool], threads: int = 1) -> Bulk:
        """Step a: the working agents' local QPs (on `threads` Rust threads);
        the copies for their owners."""
        assert isinstance(self._core, _core.AdmmGroup)
        return _bulk(self._core.solve(list(active), threads))

    def set_input_terms(self, k: int, terms: FloatArray) -> None:
        """Agent k's linear term (N, n_u) on its own inputs in its next solves (the exchange
        form's, `controllers.admm`)."""
        assert isinstance(self._core, _core.AdmmGroup)
        self._core.set_input_terms(k, np.ascontiguousarray(terms, dtype=float))

    def step_terms(self, k: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Agent k's step a for a local QP solved elsewhere (`controllers.admm_nmpc`): the
        linear terms on its QP's inputs (N, width) and on x_1..x_N (N, n_x), its iterate (its
        plan with the values it heard of its copies' owners in their columns, (N, width)) and
        its states x_1..x_N (N, n_x), all flattened row by row."""
        assert isinstance(self._core, _core.AdmmGroup)
        return self._core.step_terms(k)

    def take_solutions(self, active: Sequence[bool],
                       solutions: Sequence[tuple[FloatArray, FloatArray]]) -> Bulk:
        """Step a with the local QPs solved elsewhere: each working agent, in the group's order,
        takes its (inputs and copies, states x_1..x_N), flattened; the copies for their owners."""
        assert isinstance(self._core, _core.AdmmGroup)
        return _bulk(self._core.take_solutions(list(active), [(np.ascontiguousarray(u, dtype=np.float64),
                                                                np.ascontiguousarray(x, dtype=np.float64))
                                                               for u, x in solutions]))

    def average(self, active: Sequence[bool], copies: Bulk, threads: int = 1) -> tuple[FloatArray, Bulk]:
        """Step b (on `threads` Rust threads): (r², s², entries) per working agent, and their
        consensus values."""
        assert isinstance(self._core, _core.AdmmGroup)
        residuals, out = self._core.average(list(active), copies.arrays(), threads)
        return residuals, _bulk(out)

    def update_duals(self, active: Sequence[bool], consensus: Bulk, threads: int = 1) -> None:
        """Step c (on `threads` Rust threads), from the consensus values that arrived."""
        assert isinstance(self._core, _core.AdmmGroup)
        self._core.update_duals(list(active), consensus.arrays(), threads)


@dataclass(frozen=True)
class SensitivityAgentSpec:
    """What `SensitivityGroup` needs of an agent; indices are Channel participant indices."""

    index: int
    qp: MpcProblem
    """The local QP (own inputs, N_c free moves)."""
    q: FloatArray
    p: FloatArray
    """Q_ii, P_ii: the agent's stage and terminal weights (n_x, n_x)."""
    terminal: Sequence[tuple[int, FloatArray]]
    """(peer, P_ij) terminal cross blocks."""
    in_links: Sequence[tuple[int, Optional[FloatArray], Optional[FloatArray]]]
    """(in-neighbour, B_ij or None, A_ij or None)."""
    out_links: Sequence[tuple[int, bool, bool]]
    """(out-neighbour, its sensitivity holds input moves?, states x_1..x_N−1?)."""
    audience: Sequence[PlanLayoutSpec]
    peers: Peers


class SensitivityGroup(EngineGroup):
    """The sensitivity-driven agents of one group (`controllers.sd_dmpc`): steps 2 and 3a–c of
    its algorithm box for every agent in a mask per call."""

    def __init__(self, agents: Sequence[SensitivityAgentSpec]) -> None:
        super().__init__([a.qp for a in agents], [a.qp.model.nu for a in agents])
        self._core = core = _core.SensitivityGroup()

        def f64(m: Optional[FloatArray]) -> Optional[FloatArray]:
            return None if m is None else np.asarray(m, dtype=np.float64)

        for a in agents:
            core.add_agent(a.index, a.qp.core, f64(a.q), f64(a.p), [(j, f64(p)) for j, p in a.terminal],
                           [(j, f64(b), f64(m)) for j, b, m in a.in_links], list(a.out_links),
                           _layouts(a.audience), *a.peers.arguments())

    @property
    def _sd(self) -> _core.SensitivityGroup:
        assert isinstance(self._core, _core.SensitivityGroup)
        return self._core

    def announce(self, mask: Sequence[bool]) -> Bulk:
        """The plans of the agents in `mask`, without a step (the start of the sample)."""
        return _bulk(self._sd.announce(list(mask)))

    def sensitivities(self, mask: Sequence[bool], threads: int = 1) -> Bulk:
        """Step 3a for the agents in `mask` (on `threads` Rust threads)."""
        return _bulk(self._sd.sensitivities(list(mask), threads))

    def improve(self, mask: Sequence[bool], sensitivities: Bulk, damping: float, threads: int = 1
                ) -> tuple[list[float], Bulk]:
        """Step 3b–c for the agents in `mask` (every agent keeps the sensitivities it
        received): every agent's last step (∞-norm), and the plans sent."""
        steps, out = self._sd.improve(list(mask), sensitivities.arrays(), damping, threads)
        return steps, _bulk(out)

    def receive_plans(self, mask: Sequence[bool], plans: Bulk, with_step: bool,
                      threads: int = 1) -> list[float]:
        """The agents in `mask` take their peers' newest plans (on `threads` Rust threads): the
        largest step each heard."""
        return self._sd.receive_plans(list(mask), plans.arrays(), with_step, threads)

    @property
    def damping_reductions(self) -> int:
        """Steps whose damping an agent halved because its step overshot (`controllers.sd_dmpc`,
        "Convergence"), over the group's agents."""
        return self._sd.damping_reductions()

    @property
    def dampings(self) -> list[float]:
        """Each agent's damping ω_i in use (0 before its first step)."""
        return self._sd.dampings()


class SerialGroup(EngineGroup):
    """The serial agents of one group (`controllers.serial`): one stage of its sweep per call.
    `agents`: (spec, the iterate messages' layouts to every peer) each."""

    def __init__(self, penalty: float, agents: Sequence[tuple[CopyingAgentSpec, Sequence[PlanLayoutSpec]]]
                 ) -> None:
        super().__init__([a.qp for a, _ in agents], [a.nu for a, _ in agents])
        self._core = core = _core.SerialGroup(penalty)
        for a, peers in agents:
            core.add_agent(*a.arguments(), _layouts(peers), *a.peers.arguments())

    @property
    def _serial(self) -> _core.SerialGroup:
        assert isinstance(self._core, _core.SerialGroup)
        return self._core

    def deliver(self, iterates: Bulk) -> None:
        """Hands each agent the iterates sent to it (read when it next solves or updates)."""
        self._serial.deliver(iterates.arrays())

    def solve(self, mask: Sequence[bool], threads: int = 1) -> Bulk:
        """One stage of the sweep: the agents in `mask` (no two coupled) read what was
        delivered and solve; their iterates."""
        return _bulk(self._serial.solve(list(mask), threads))

    def update_multipliers(self, mask: Sequence[bool], threads: int = 1) -> list[float]:
        """The end of a sweep for the agents in `mask` (on `threads` Rust threads): each one's
        largest mismatch."""
        return self._serial.update_multipliers(list(mask), threads)
