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
