"""Per-agent views of a partitioned design: what agent i holds of the plant and of the agents
it is coupled to, and the checks the distributed schemes make on the partition."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np

from ..._validate import FloatArray
from ...models import Link
from ..base import MpcTuning, PlantDesign


@dataclass(frozen=True)
class Peer:
    """What agent i knows of another agent j it is coupled to."""

    name: str
    states: list[int]
    inputs: list[int]
    into_me: Optional[Link]
    """How j enters i's dynamics (None: it does not)."""
    from_me: Optional[Link]
    """How i enters j's dynamics (None: it does not)."""
    terminal: Optional[FloatArray]
    """P_ij, the terminal weight's block coupling i's and j's terminal states (None: zero)."""
    u_bounds: tuple[FloatArray, FloatArray]
    """j's input limits, in deviation from the operating point."""

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.inputs)


@dataclass(frozen=True)
class LocalView:
    """Agent `name`'s model and indices, and what it knows of the agents it is coupled to."""

    name: str
    local: PlantDesign
    states: list[int]
    inputs: list[int]
    outputs: list[int]
    peers: dict[str, Peer]
    """Every agent coupled to this one through the dynamics (either way) or the terminal weight,
    in the partition's order."""

    @property
    def in_links(self) -> dict[str, Link]:
        return {n: p.into_me for n, p in self.peers.items() if p.into_me is not None}

    @property
    def out_links(self) -> dict[str, Link]:
        return {n: p.from_me for n, p in self.peers.items() if p.from_me is not None}

    @property
    def terminal(self) -> dict[str, FloatArray]:
        return {n: p.terminal for n, p in self.peers.items() if p.terminal is not None}


JointPolicy = Literal["none", "local", "all"]
"""What a scheme does with `PlantDesign.joint`: "none" holds no joint row (it refuses any),
"local" holds the rows of one agent in that agent's local QP (it refuses the shared ones),
"all" holds every row."""


def refuse_joint(design: PlantDesign, scheme: str,
                 local: Optional[Sequence[tuple[Sequence[int], Sequence[int]]]] = None) -> None:
    """No scheme ignores a joint row: ValueError naming the row and the scheme unless every row
    of `design.joint` lies inside one of `local`, the (states, inputs) of an agent whose local QP
    holds it (None: the scheme holds no joint row)."""
    rows = design.joint_rows
    held: set[int] = set()
    for xs, us in local or ():
        held.update(design.rows_within(xs, us))
    missing = [r for r in range(len(rows)) if r not in held]
    if missing:
        what = "only rows inside one agent" if local is not None else "no joint rows"
        raise ValueError(f"{rows.name(missing[0])}: {scheme} cannot hold joint constraints (it holds "
                         f"{what}); centralized-regulation and centralized-tracking hold them, "
                         f"dual-decomposition on agents without dynamic coupling, admm on any partition")


def decompose(design: PlantDesign, tuning: MpcTuning, scheme: str,
              terminal_weight: Optional[FloatArray] = None, joint: JointPolicy = "none") -> list[LocalView]:
    """Every agent's view of the design, after checking what the distributed schemes assume:
    a partition into agents that each have states, inputs and outputs of their own states only
    (`_check_outputs`), tracked outputs inside one agent, a state weight without blocks between
    agents, and joint rows the scheme holds (`joint`). `terminal_weight` (the centralized P) adds
    its off-diagonal blocks as couplings."""
    part = design.partition
    if part is None:
        raise ValueError(f"design.partition: {scheme} needs a partition into agents")
    if joint != "all":
        refuse_joint(design, scheme, None if joint == "none" else
                     [(sub.states, sub.inputs) for sub in part.subsystems])
    for sub in part.subsystems:
        if not sub.inputs:
            raise ValueError(f"design.partition: agent {sub.name!r} has no inputs ({scheme} needs them)")
    _check_tracked_rows(design)
    _check_outputs(design)
    q, _ = tuning.weights(design)
    names = [sub.name for sub in part.subsystems]
    shared_cost = part.agent_pairs(q, "states", "states")
    if shared_cost:
        a, b = min(shared_cost)
        raise ValueError(f"q: the state weight couples agents {names[a]!r} and {names[b]!r}; "
                         f"{scheme} needs a block-diagonal one (each agent owns its stage cost)")
    terminal_peers: dict[int, set[int]] = {k: set() for k in range(len(names))}
    if terminal_weight is not None:
        for a, b in part.agent_pairs(terminal_weight, "states", "states"):
            terminal_peers[a].add(b)
    graph = part.graph
    order = {name: k for k, name in enumerate(names)}
    views = []
    for k, sub in enumerate(part.subsystems):
        coupled = {order[n] for n in graph.neighbours(sub.name)} | terminal_peers[k]
        peers = {}
        for j in sorted(coupled):
            other = part.subsystems[j]
            p_ij = None if terminal_weight is None or j not in terminal_peers[k] else \
                terminal_weight[np.ix_(sub.states, other.states)]
            into, out = graph.links.get((sub.name, other.name)), graph.links.get((other.name, sub.name))
            us = list(other.inputs)
            peers[other.name] = Peer(other.name, list(other.states), us, into, out, p_ij,
                                     (design.u_min[us] - design.u_op[us], design.u_max[us] - design.u_op[us]))
        views.append(LocalView(sub.name, design.local(sub.name), list(sub.states), list(sub.inputs),
                               list(sub.outputs), peers))
    return views


def _check_tracked_rows(design: PlantDesign) -> None:
    part = design.partition
    assert part is not None
    for row, owners in enumerate(design.tracked_owners):
        if len(owners) > 1:
            spanned = [part.subsystems[k].name for k in owners]
            raise ValueError(f"tracked: output {row} spans agents {spanned}; each tracked output must "
                             f"belong to one agent")


def _check_outputs(design: PlantDesign) -> None:
    """Each agent measures something (its `Subsystem.outputs`, any subset of its states), and
    only its own states: its estimator sees y_i = C_ii x_i, its in-neighbours' states and inputs
    as the channel reports them, and a C_ij x_j term would be an error it cannot tell from a
    disturbance."""
    part = design.partition
    assert part is not None
    c = design.model.c
    owner = part.owners["states"]
    for k, sub in enumerate(part.subsystems):
        if not sub.outputs:
            raise ValueError(f"design.partition: agent {sub.name!r} lists no outputs (Subsystem.outputs); a "
                             f"distributed agent estimates from its own measurements: list the outputs "
                             f"it measures")
        rows, cols = np.nonzero(c[list(sub.outputs)])
        foreign = owner[cols] != k
        if foreign.any():
            i = int(np.argmax(foreign))
            other = part.subsystems[int(owner[cols[i]])].name
            raise ValueError(f"design.partition: agent {sub.name!r} measures output {sub.outputs[rows[i]]}, "
                             f"which reads state {int(cols[i])} of agent {other!r}; the distributed schemes "
                             f"need each agent's outputs on its own states only (measure it in {other!r}, "
                             f"or merge the two agents)")
