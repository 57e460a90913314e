"""A chain of three agents of unequal sizes: 1 state and 1 input, 3 states and 2 inputs, 2 states
and 1 input. Agent 1's state drives agent 2, agent 2's second input pushes agent 3, and agent 3's
state feeds back into agent 2. Every scheme of hdmpc runs on it beside the centralized MPC.
Run: python examples/unequal_chain.py
"""

import numpy as np

from hdmpc import LinearModel, PartitionedModel, Subsystem, compare, format_table
from hdmpc.controllers import MpcTuning, PlantDesign

a = np.array([
    [0.90, 0.00, 0.00, 0.00, 0.00, 0.00],
    [0.10, 0.80, 0.10, 0.00, 0.00, 0.05],
    [0.00, 0.00, 0.85, 0.10, 0.00, 0.00],
    [0.00, 0.05, 0.00, 0.90, 0.00, 0.00],
    [0.00, 0.00, 0.00, 0.00, 0.70, 0.20],
    [0.00, 0.00, 0.00, 0.00, -0.20, 0.75],
])
b = np.array([
    [0.50, 0.00, 0.00, 0.00],
    [0.00, 0.40, 0.00, 0.00],
    [0.00, 0.10, 0.30, 0.00],
    [0.00, 0.00, 0.40, 0.00],
    [0.00, 0.00, 0.10, 0.50],
    [0.00, 0.00, 0.00, 0.30],
])
model = LinearModel(a, b, np.eye(6), 1.0)
agents = (Subsystem("small", (0,), (0,), (0,)), Subsystem("large", (1, 2, 3), (1, 2), (1, 2, 3)),
          Subsystem("medium", (4, 5), (3,), (4, 5)))
tracked = np.zeros((3, 6))
tracked[[0, 1, 2], [0, 1, 4]] = 1.0
design = PlantDesign(model=model, x_op=np.zeros(6), u_op=np.zeros(4), x_min=np.full(6, -3.0),
                     x_max=np.full(6, 3.0), u_min=np.full(4, -1.0), u_max=np.full(4, 1.0),
                     tracked=tracked, partition=PartitionedModel(model, agents))

if __name__ == "__main__":
    x0 = np.array([1.0, -0.5, 0.2, 0.0, 0.8, -0.3])
    setpoints = np.zeros((30, 3))
    setpoints[15:] = [0.5, -0.3, 0.4]
    rows = compare(design, model, x0, setpoints, 30, MpcTuning(horizon=8),
                   max_iterations=50)
    graph = design.partition.graph
    print("Unequal chain of 3 agents, N = 8, 30 samples; in-neighbours "
          f"{ {n: graph.in_neighbours(n) for n in graph.agents} }")
    print(format_table(rows))
