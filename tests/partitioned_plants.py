"""Random partitioned plants for the M-agent tests: stable local blocks, sparse weak couplings."""

from __future__ import annotations

import numpy as np

from hdmpc import LinearModel, PartitionedModel, Subsystem
from hdmpc.controllers import PlantDesign


def random_design(seed: int, agents: int, state_coupling: bool = True, input_coupling: bool = True,
                  bounded_states: bool = False, strength: float = 0.15, max_inputs: int = 2) -> PlantDesign:
    """A plant of `agents` agents with 1–3 states and 1–`max_inputs` inputs each, every agent coupled to
    the next (a chain) and, with probability 1/2, to another one; each agent tracks its first
    state. Local blocks are stable (spectral radius ≤ 0.95), couplings of size ≤ `strength`."""
    rng = np.random.default_rng(seed)
    sizes = [(int(rng.integers(1, 4)), int(rng.integers(1, max_inputs + 1))) for _ in range(agents)]
    nx, nu = sum(s[0] for s in sizes), sum(s[1] for s in sizes)
    a, b = np.zeros((nx, nx)), np.zeros((nx, nu))
    xs, us, x_at, u_at = [], [], 0, 0
    for n_x, n_u in sizes:
        xs.append(list(range(x_at, x_at + n_x)))
        us.append(list(range(u_at, u_at + n_u)))
        x_at, u_at = x_at + n_x, u_at + n_u
    for i, (n_x, n_u) in enumerate(sizes):
        block = rng.normal(size=(n_x, n_x))
        a[np.ix_(xs[i], xs[i])] = 0.95 * block / max(1.0, np.abs(np.linalg.eigvals(block)).max())
        b[np.ix_(xs[i], us[i])] = rng.uniform(-1.0, 1.0, size=(n_x, n_u))
    for i in range(agents):
        partners = {(i + 1) % agents} if agents > 1 else set()
        if agents > 2 and rng.random() < 0.5:
            partners.add(int(rng.integers(0, agents)))
        for j in partners - {i}:
            kind = rng.integers(0, 3) if state_coupling and input_coupling else (0 if state_coupling else 1)
            if kind in (0, 2) and state_coupling:
                a[np.ix_(xs[j], xs[i])] = strength * rng.uniform(-1, 1, size=(len(xs[j]), len(xs[i])))
            if kind in (1, 2) and input_coupling:
                b[np.ix_(xs[j], us[i])] = strength * rng.uniform(-1, 1, size=(len(xs[j]), len(us[i])))
    model = LinearModel(a, b, np.eye(nx), 1.0)
    subs = tuple(Subsystem(f"agent{i + 1}", tuple(xs[i]), tuple(us[i]), tuple(xs[i])) for i in range(agents))
    tracked = np.zeros((agents, nx))
    for i in range(agents):
        tracked[i, xs[i][0]] = 1.0
    x_lim = 5.0 if bounded_states else np.inf
    return PlantDesign(model=model, x_op=np.zeros(nx), u_op=np.zeros(nu), x_min=np.full(nx, -x_lim),
                       x_max=np.full(nx, x_lim), u_min=np.full(nu, -1.0), u_max=np.full(nu, 1.0),
                       tracked=tracked, partition=PartitionedModel(model, subs))


def measured_design(seed: int, agents: int, integrating: bool = False, strength: float = 0.05) -> PlantDesign:
    """`random_design` with each agent measuring a random non-empty subset of its states (its
    tracked first state with probability 3/4) and, with `integrating`, the first agent's first
    state an integrator (its row of A: 1 on the diagonal, 0 elsewhere; its other states' block
    rescaled to spectral radius ≤ 0.9), so that the output disturbance model fails there and the
    input one may not."""
    base = random_design(seed, agents, strength=strength)
    rng = np.random.default_rng(seed + 1_000_003)
    a = base.model.a.copy()
    part = base.partition
    assert part is not None
    if integrating:
        first, *rest = part.subsystems[0].states
        a[first, :] = 0.0
        a[first, first] = 1.0
        # The rest of the block keeps its modes inside the unit circle (the weights see only x_0).
        if rest:
            block = a[np.ix_(rest, rest)]
            a[np.ix_(rest, rest)] = 0.9 * block / max(0.9, np.abs(np.linalg.eigvals(block)).max())
    rows, subs = [], []
    for sub in part.subsystems:
        states = list(sub.states)
        keep = [states[0]] if rng.random() < 0.75 else []
        keep += [s for s in states[1:] if rng.random() < 0.5]
        if not keep:
            keep = [states[int(rng.integers(len(states)))]]
        outputs = tuple(range(len(rows), len(rows) + len(keep)))
        rows.extend(keep)
        subs.append(Subsystem(sub.name, sub.states, sub.inputs, outputs))
    c = np.eye(base.model.nx)[rows]
    model = LinearModel(a, base.model.b, c, 1.0)
    return PlantDesign(model=model, x_op=base.x_op, u_op=base.u_op, x_min=base.x_min, x_max=base.x_max,
                       u_min=base.u_min, u_max=base.u_max, tracked=base.tracked,
                       partition=PartitionedModel(model, tuple(subs)))
