"""Three masses on a line, joined to a wall and to each other by hardening springs (force
k1 d + k3 d³: at 0.5 m the cubic term equals the linear one), each pushed by its own force
(|u| ≤ 2 N). Started far from rest, where the linearisation is poor; the nonlinear MPCs
(real-time iteration: centralized, and distributed by ADMM with one agent per mass) beside the
linear MPCs designed on the linearisation at rest.

The agents' coupling graph is found by `PartitionedModel` from the sampled sensitivities of one
sample of the model (here every mass with every other: the RK4 substeps carry a push along the
chain within a sample).
Run: python examples/nonlinear_springs.py
"""

import numpy as np

from hdmpc import compare, format_table
from hdmpc.controllers import MpcTuning, PlantDesign
from hdmpc.models import NonlinearModel, PartitionedModel, Subsystem

MASSES = 3
K1, K3 = 1.0, 4.0          # N/m, N/m³
DAMPING = 0.2              # N·s/m
U_MAX = 2.0                # N


def spring(d):
    return K1 * d + K3 * d**3


def spring_slope(d):
    return K1 + 3.0 * K3 * d**2


def f(x, u):
    """ẋ for positions p (m) and velocities v (m/s) of unit masses, forces u (N)."""
    p, v = x[:MASSES], x[MASSES:]
    stretch = np.diff(np.concatenate([[0.0], p]))          # wall–1, 1–2, 2–3
    force = -spring(stretch) + np.append(spring(stretch[1:]), 0.0)
    return np.concatenate([v, force - DAMPING * v + u])


def jacobian(x, u):
    p = x[:MASSES]
    slope = spring_slope(np.diff(np.concatenate([[0.0], p])))
    k = np.diag(-slope - np.append(slope[1:], 0.0)) + np.diag(slope[1:], 1) + np.diag(slope[1:], -1)
    fx = np.block([[np.zeros((MASSES, MASSES)), np.eye(MASSES)], [k, -DAMPING * np.eye(MASSES)]])
    return fx, np.vstack([np.zeros((MASSES, MASSES)), np.eye(MASSES)])


model = NonlinearModel(f, nx=2 * MASSES, nu=MASSES, ts_s=0.2, jacobian=jacobian, substeps=4)
agents = tuple(Subsystem(f"mass{i + 1}", (i, MASSES + i), (i,), (i, MASSES + i)) for i in range(MASSES))
design = PlantDesign(model=model, x_op=np.zeros(2 * MASSES), u_op=np.zeros(MASSES),
                     x_min=np.full(2 * MASSES, -3.0), x_max=np.full(2 * MASSES, 3.0),
                     u_min=np.full(MASSES, -U_MAX), u_max=np.full(MASSES, U_MAX),
                     tracked=np.eye(2 * MASSES)[:MASSES], partition=PartitionedModel(model, agents))
X0 = np.array([1.2, -0.4, 0.9, 0.0, 0.0, 0.0])
"""The start (m, m/s): far from rest, the springs at up to 1.6 m of stretch."""
SAMPLES, TUNING = 40, MpcTuning(horizon=10)
ADMM_ITERATIONS = 100
"""The ADMM schemes' iterations per sample at most (their tolerance ends most samples sooner)."""

if __name__ == "__main__":
    rows = compare(design, model, X0, np.zeros(MASSES), SAMPLES, TUNING,
                   names=["centralized-regulation", "centralized-tracking", "admm", "centralized-nmpc",
                          "admm-nmpc"], max_iterations=ADMM_ITERATIONS)
    print(f"{MASSES} masses on hardening springs, N = {TUNING.horizon}, {SAMPLES} samples of 0.2 s "
          f"from {X0[:MASSES]} m")
    print(format_table(rows))
