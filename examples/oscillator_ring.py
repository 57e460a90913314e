"""A ring of four mass–spring oscillators, each an agent with its own force input.

Neighbouring masses are joined by springs (state coupling: each agent's velocity depends on its
neighbours' positions) and each actuator also pushes the next mass a little (input coupling).
Every scheme of hdmpc runs on the same partition and is compared with the centralized MPC.
Run: python examples/oscillator_ring.py
"""

import numpy as np

from hdmpc import LinearModel, PartitionedModel, Subsystem, compare, format_table
from hdmpc.controllers import MpcTuning, PlantDesign

M, TS_S = 4, 0.2
MASS_KG, SPRING_N_PER_M, RING_SPRING_N_PER_M, DAMPING_NS_PER_M = 1.0, 1.0, 0.3, 0.4
CROSS_PUSH = 0.2
"""Fraction of actuator i's force that also acts on mass i + 1."""

a = np.zeros((2 * M, 2 * M))
b = np.zeros((2 * M, M))
for i in range(M):
    p, v = 2 * i, 2 * i + 1
    left, right = (i - 1) % M, (i + 1) % M
    a[p, v] = 1.0
    a[v, p] = -(SPRING_N_PER_M + 2 * RING_SPRING_N_PER_M) / MASS_KG
    a[v, v] = -DAMPING_NS_PER_M / MASS_KG
    a[v, 2 * left] = a[v, 2 * right] = RING_SPRING_N_PER_M / MASS_KG
    b[v, i] = 1.0 / MASS_KG
    b[2 * right + 1, i] = CROSS_PUSH / MASS_KG
# Forward Euler at TS_S keeps the ring's sparsity (a ZOH discretisation couples every mass to
# every other through e^(A·Ts), with entries down to 1e-6): the agent graph is the ring itself.
model = LinearModel(np.eye(2 * M) + TS_S * a, TS_S * b, np.eye(2 * M), TS_S)
agents = tuple(Subsystem(f"mass{i + 1}", (2 * i, 2 * i + 1), (i,), (2 * i, 2 * i + 1)) for i in range(M))
tracked = np.zeros((M, 2 * M))
tracked[np.arange(M), 2 * np.arange(M)] = 1.0  # each agent tracks its position, m
design = PlantDesign(model=model, x_op=np.zeros(2 * M), u_op=np.zeros(M), x_min=np.full(2 * M, -2.0),
                     x_max=np.full(2 * M, 2.0), u_min=np.full(M, -1.0), u_max=np.full(M, 1.0),
                     tracked=tracked, partition=PartitionedModel(model, agents))

if __name__ == "__main__":
    x0 = np.zeros(2 * M)
    x0[::2] = [0.5, -0.4, 0.3, -0.2]  # initial positions, m
    setpoints = np.zeros((40, M))
    setpoints[20:] = [0.2, 0.2, -0.2, -0.2]
    rows = compare(design, model, x0, setpoints, 40, MpcTuning(horizon=10),
                   max_iterations=50)
    print(f"Ring of {M} oscillators, N = 10, 40 samples of {TS_S} s; graph "
          f"{ {n: design.partition.graph.in_neighbours(n) for n in design.partition.graph.agents} }")
    print(format_table(rows))
