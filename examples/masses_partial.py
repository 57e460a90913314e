"""Three masses on a line, joined by springs (the outer ones also to walls) and damped, each an agent
with its own force input that measures its position only: half the states are measured.

Each agent's estimator picks a disturbance model that fits what it measures (`MpcTuning(
disturbance="auto")`: here an output disturbance per agent, since a disturbance on every state
would need the velocities measured) and estimates its velocity from its position and from the
positions its neighbours report. A constant force the controllers do not know (a slope, 0.2 N on
every mass) pushes the masses off their set-points: the schemes with a disturbance model remove
the offset, the decentralized MPC and sd-dmpc (none by default) do not: their velocity estimates
absorb the force. Every scheme runs beside the centralized MPC. Run: python
examples/masses_partial.py

Measured (this file as it is): offsets at the end ≤ 0.003 mm and costs 1.09–1.14 for the seven
rows with a disturbance model (the centralized regulation MPC: 1.097), 649 mm and 410 mm for
the decentralized MPC and sd-dmpc; `Decentralized(design, tuning, offset_free=True)` gets within
0.55 mm (cost 1.04).
"""

import time

import numpy as np

from hdmpc import LinearModel, PartitionedModel, Subsystem, simulate
from hdmpc.controllers import CONTROLLERS, MpcTuning, PlantDesign

M, TS_S = 3, 0.2
MASS_KG, WALL_SPRING_N_PER_M, SPRING_N_PER_M, DAMPING_NS_PER_M = 1.0, 1.0, 0.5, 0.8
SLOPE_FORCE_N = 0.2
"""The force the controllers do not know, on every mass."""

# Semi-implicit Euler at TS_S: v⁺ = v + Ts a, p⁺ = p + Ts v⁺. It keeps the line's sparsity (a
# mass sees its neighbours' positions only), and it is stable where forward Euler is not.
accel = np.zeros((M, 2 * M))  # acceleration per (p, v) of every mass, without the input
for i in range(M):
    p, v = 2 * i, 2 * i + 1
    accel[i, v] = -DAMPING_NS_PER_M / MASS_KG
    for j in (i - 1, i + 1):
        if 0 <= j < M:
            accel[i, p] -= SPRING_N_PER_M / MASS_KG
            accel[i, 2 * j] = SPRING_N_PER_M / MASS_KG
        else:
            accel[i, p] -= WALL_SPRING_N_PER_M / MASS_KG
a, b = np.eye(2 * M), np.zeros((2 * M, M))
for i in range(M):
    p, v = 2 * i, 2 * i + 1
    a[v] += TS_S * accel[i]
    a[p] += TS_S * a[v]
    b[v, i] = TS_S / MASS_KG
    b[p, i] = TS_S * b[v, i]
c = np.zeros((M, 2 * M))
c[np.arange(M), 2 * np.arange(M)] = 1.0  # positions only, m
model = LinearModel(a, b, c, TS_S)
agents = tuple(Subsystem(f"mass{i + 1}", (2 * i, 2 * i + 1), (i,), (i,)) for i in range(M))
design = PlantDesign(model=model, x_op=np.zeros(2 * M), u_op=np.zeros(M), x_min=np.full(2 * M, -1.0),
                     x_max=np.full(2 * M, 1.0), u_min=np.full(M, -1.0), u_max=np.full(M, 1.0),
                     tracked=c, partition=PartitionedModel(model, agents))


def plant(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The real line: the model's dynamics with the slope's force on every mass."""
    return model.a @ x + model.b @ (u + SLOPE_FORCE_N)


if __name__ == "__main__":
    steps = 150
    x0 = np.zeros(2 * M)
    x0[::2] = [0.3, -0.2, 0.2]  # initial positions, m
    setpoints = np.zeros((steps, M))
    setpoints[60:] = [0.3, -0.2, 0.1]
    tuning = MpcTuning(horizon=10)
    kinds = {ag.name: ag.estimator.disturbance.kind for ag in CONTROLLERS["serial"](design, tuning).agents}
    print(f"{M} masses on a line, positions measured, N = 10, {steps} samples of {TS_S} s, an unknown "
          f"force of {SLOPE_FORCE_N} N on every mass; the agents' disturbance models: {kinds}")
    print(f"{'controller':<24}{'cost':>10}{'offset [mm]':>13}{'floats':>9}{'msgs':>7}{'wall [s]':>10}")
    for name, cls in CONTROLLERS.items():
        if not cls.runs_on(design):  # the nonlinear MPC; dual decomposition (uncoupled agents only)
            continue
        start = time.perf_counter()
        controller = cls(design, tuning, **({"max_iterations": 50} if cls.iterative else {}))
        result = simulate(controller, plant, x0, setpoints, steps)
        offset_mm = 1e3 * np.abs(result.x[-1, ::2] - setpoints[-1]).max()
        print(f"{name:<24}{result.cost:>10.4g}{offset_mm:>13.3f}{result.report.floats:>9.1f}"
              f"{result.report.transmissions:>7.1f}{time.perf_counter() - start:>10.3f}")
