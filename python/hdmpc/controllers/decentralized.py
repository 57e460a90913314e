"""Decentralized MPC for tracking (row 3 of Table 2.2).

Each agent runs the MPC for tracking on its own subsystem model, ignoring the coupling through
the other agents' inputs, with its own measurement and set-point. The agents never use the
channel.

Pairing: which inputs each agent drives. By default the partition's, as the user declared them.
`pairing="rga"` chooses by the relative gain array (Bristol 1966) of the plant's steady-state
gain from the inputs to the tracked outputs, G = H (I − A)⁻¹ B: each tracked output is paired
with one input so that every paired relative gain is positive and their sum of distances to 1 is
least, and an agent drives the inputs paired with its tracked outputs. The RGA needs a
well-defined G: it refuses a plant with an eigenvalue of A within `RGA_MIN_DISTANCE` of 1 (an
integrator, or a mode too slow for G to mean anything; for unstable plants G says little about
the closed loop either) or an I − A whose condition number exceeds `RGA_MAX_CONDITION`. Any
pairing (the RGA's or explicit) that hands an agent an input without effect on the agent's own
states is refused: the agent's model could not move it. The four-tank row asks for the RGA
(pairing is the spec's question there, `benchmarks.fourtank.ROW_OPTIONS`). On the four-tank the
diagonal pairing
(h1 with qa) has λ11 = γaγb/(γa + γb − 1) = −0.40 (Johansson, IEEE TCST 8(3), 2000): the RGA
pairs agent 1 (h1, h3) with qb and agent 2 (h2, h4) with qb's partner qa (λ12 = 1.40). Each
agent's model is then (A_ii, B_i,paired): with qb, agent 1 sees its pump fill h3, which drains
into h1, so h3 is no longer invisible to the agent that overfills it.

Choices: the terminal ingredient is the cost ‖x_N − x_s‖²_P only (a terminal equality can be
infeasible for a local model that ignores the other pump). By default there is no disturbance
model (`offset_free=False`): the spec reports the decentralized scheme settling fast to an
equilibrium away from the set-point, which is what a controller without offset removal does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import permutations
from typing import Union

import numpy as np

from .._validate import FloatArray, as_matrix
from ..mpc import MpcProblem
from .agents import TrackingAgent
from .base import Controller, MpcTuning, PlantDesign
from .distributed.views import refuse_joint

Pairing = Mapping[str, Sequence[int]]
"""Agent name → indices of the inputs it drives (each input driven by exactly one agent)."""

MAX_RGA_SIZE = 8
"""Largest square gain whose pairings are enumerated (8! = 40320 permutations)."""

RGA_MIN_DISTANCE = 1e-3
"""Smallest |1 − λ| over the eigenvalues λ of A for which the steady-state gain is used: a mode
with time constant beyond ~1000 samples (the four-tank's slowest: |1 − λ| = 0.020)."""
RGA_MAX_CONDITION = 1e6
"""Largest condition number of I − A for which the steady-state gain is used (the four-tank's:
2.5)."""


def relative_gain_array(gain: object) -> FloatArray:
    """Λ = G ∘ (G⁻¹)ᵀ (element-wise) of a square, non-singular steady-state gain G."""
    g = as_matrix("gain", gain)
    if g.shape[0] != g.shape[1]:
        raise ValueError(f"gain: expected a square matrix, got shape {g.shape}")
    if np.linalg.matrix_rank(g) < g.shape[0]:
        raise ValueError("gain: expected a non-singular matrix (no relative gain array otherwise)")
    return g * np.linalg.inv(g).T


def steady_state_gain(design: PlantDesign) -> FloatArray:
    """G = H (I − A)⁻¹ B: tracked outputs per unit input at steady state (the four-tank: m per
    m³/h). Raises ValueError where G is ill-defined (see the module doc)."""
    a, b = design.model.a, design.model.b
    eye = np.eye(design.model.nx)
    closest = float(np.abs(1.0 - np.linalg.eigvals(a)).min())
    if closest < RGA_MIN_DISTANCE:
        raise ValueError(
            f"pairing: the RGA needs a steady-state gain, and A has an eigenvalue within {closest:.3g} "
            f"of 1 (< {RGA_MIN_DISTANCE}: an integrating or near-integrating mode); use the "
            f"partition's pairing (default) or an explicit one")
    cond = float(np.linalg.cond(eye - a))
    if cond > RGA_MAX_CONDITION:
        raise ValueError(
            f"pairing: the RGA needs a steady-state gain, and I − A is ill-conditioned (condition "
            f"number {cond:.3g} > {RGA_MAX_CONDITION:g}); use the partition's pairing (default) or "
            f"an explicit one")
    return design.tracked @ np.linalg.solve(eye - a, b)


def check_inputs_act(design: PlantDesign, pairing: Mapping[str, Sequence[int]], rule: str) -> None:
    """Raises ValueError when `pairing` gives an agent an input that moves none of its states."""
    part = design.partition
    assert part is not None
    for name, inputs in pairing.items():
        states = list(part.subsystem(name).states)
        for i in inputs:
            if not np.any(design.model.b[states, i]):
                raise ValueError(
                    f"pairing: {rule} gives agent {name!r} input {i}, which does not act on its own "
                    f"states {states} (B[states, {i}] = 0); pass another pairing")


def rga_pairing(design: PlantDesign) -> dict[str, tuple[int, ...]]:
    """The input pairing by the relative gain array (see the module doc). Raises ValueError when
    the gain is not square, no pairing has all relative gains positive, or an agent tracks no
    output (then pass an explicit pairing)."""
    part = design.partition
    if part is None:
        raise ValueError("design.partition: pairing needs a partition into agents")
    g = steady_state_gain(design)
    n = g.shape[0]
    if g.shape[1] != n or n > MAX_RGA_SIZE:
        raise ValueError(
            f"pairing: the RGA pairs a square gain of at most {MAX_RGA_SIZE} inputs, got "
            f"{g.shape[0]} tracked outputs × {g.shape[1]} inputs; pass an explicit pairing"
        )
    lam = relative_gain_array(g)
    rows = range(n)
    admissible = [p for p in permutations(range(n)) if all(lam[i, p[i]] > 0 for i in rows)]
    if not admissible:
        raise ValueError("pairing: no pairing has every relative gain positive; pass an explicit pairing")
    best = min(admissible, key=lambda p: sum(abs(lam[i, p[i]] - 1.0) for i in rows))
    pairing = {}
    for sub in part.subsystems:
        outs = design.tracked_rows(sub.name)
        if not outs:
            raise ValueError(f"pairing: agent {sub.name!r} tracks no output; pass an explicit pairing")
        pairing[sub.name] = tuple(sorted(best[i] for i in outs))
    check_inputs_act(design, pairing, "the RGA")
    return pairing


def check_pairing(design: PlantDesign, pairing: object) -> dict[str, tuple[int, ...]]:
    """An explicit pairing, validated: every agent of the partition drives at least one input,
    every input is driven by exactly one agent."""
    part = design.partition
    if part is None:
        raise ValueError("design.partition: pairing needs a partition into agents")
    if not isinstance(pairing, Mapping):
        raise TypeError(f"pairing: expected 'rga', 'partition' or a mapping agent → inputs, got {pairing!r}")
    names = [s.name for s in part.subsystems]
    unknown = [k for k in pairing if k not in names]
    if unknown:
        raise ValueError(f"pairing: unknown agent {unknown[0]!r}; expected agents {', '.join(names)}")
    nu = design.model.nu
    owner: dict[int, str] = {}
    out = {}
    for name in names:
        inputs = pairing.get(name, ())
        if isinstance(inputs, (str, bytes)) or not isinstance(inputs, Sequence):
            raise TypeError(f"pairing: agent {name!r}: expected a sequence of input indices, got {inputs!r}")
        if not inputs:
            raise ValueError(f"pairing: agent {name!r} drives no input")
        for i in inputs:
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < nu:
                raise ValueError(f"pairing: agent {name!r}: input {i!r} is not an index in 0..{nu - 1}")
            if int(i) in owner:
                raise ValueError(f"pairing: input {i} is given to both {owner[int(i)]!r} and {name!r}")
            owner[int(i)] = name
        out[name] = tuple(sorted(int(i) for i in inputs))
    missing = [i for i in range(nu) if i not in owner]
    if missing:
        raise ValueError(f"pairing: input {missing[0]} is driven by no agent")
    check_inputs_act(design, out, "the explicit pairing")
    return out


class Decentralized(Controller):
    """`pairing`: "partition" (default: each agent drives the inputs of its subsystem, as the
    partition declares them), "rga" (`rga_pairing`, a ValueError where it does not apply) or an
    explicit mapping agent → input indices. `pairing_used` says which was taken. `offset_free`:
    each agent estimates a disturbance model of its own (`MpcTuning.disturbance`), which needs
    its tracked outputs measured; without it the agents estimate their states only."""

    name = "decentralized"

    def __init__(
        self, design: PlantDesign, tuning: MpcTuning, offset_free: bool = False,
        pairing: Union[str, Pairing] = "partition",
    ) -> None:
        part = design.partition
        if part is None:
            raise ValueError("design.partition: the decentralized controller needs a partition into agents")
        names = tuple(s.name for s in part.subsystems)
        super().__init__(design, tuning, agents=names)
        own = {s.name: tuple(s.inputs) for s in part.subsystems}
        self.pairing_used = pairing if isinstance(pairing, str) else "explicit"
        if pairing == "rga":
            self.pairing = rga_pairing(design)
        elif pairing == "partition":
            self.pairing = own
        else:
            self.pairing = check_pairing(design, pairing)
        # A joint row inside one agent's states and paired inputs is held by its local QP.
        refuse_joint(design, self.name, [(part.subsystem(n).states, self.pairing[n]) for n in names])
        self.agents = {
            n: TrackingAgent(design.local(n, self.pairing[n]), tuning, offset_free, terminal="free", agent=n)
            for n in names
        }
        self._outputs = {n: list(part.subsystem(n).outputs) for n in names}
        self._inputs = {n: list(self.pairing[n]) for n in names}
        self._setpoints = {n: design.tracked_rows(n) for n in names}

    def problems(self) -> Sequence[MpcProblem]:
        return tuple(a.problem for a in self.agents.values())

    def reset(self) -> None:
        for a in self.agents.values():
            a.reset()

    def design_summary(self) -> dict[str, object]:
        return {"pairing": {n: list(u) for n, u in self.pairing.items()}, "pairing_rule": self.pairing_used,
                "disturbance": {n: a.estimator.disturbance.kind for n, a in self.agents.items()}}

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        u = np.empty(self.design.model.nu)
        for name, agent in self.agents.items():
            u[self._inputs[name]] = agent.step(y[self._outputs[name]], setpoint[self._setpoints[name]])
        return u
