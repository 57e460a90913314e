"""The hdmpc side of benches/agentlib_fourtank.py (issue 20): `admm-nmpc` (or another row) on
the 2-agent four-tank, the same scenario (start at h⁰, set-point (0.30, 0.30) m, N = 5, 5 s,
20 ADMM iterations per step), wall time of each `controller.step(y, setpoint)` with the plant
(`FourTank.step`) outside the timer; prints the median over steps 2..S.

    python benches/admm_nmpc_step.py [--controller admm-nmpc] [--steps 30]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from hdmpc.benchmarks.fourtank import fourtank_design
from hdmpc.controllers import CONTROLLERS
from hdmpc.plants import FourTank, FourTankParams

H0_M = (0.65, 0.66, 0.65, 0.66)
SETPOINT_M = (0.30, 0.30)
TS_S = 5.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="admm-nmpc")
    parser.add_argument("--steps", type=int, default=30)
    args = parser.parse_args()
    cls = CONTROLLERS[args.controller]
    options = {"max_iterations": 20, "tolerance": 1e-12} if cls.iterative else {}
    controller = cls(fourtank_design(FourTankParams(), TS_S), cls.default_tuning(5), **options)
    plant, h, setpoint = FourTank(FourTankParams()), np.array(H0_M), np.array(SETPOINT_M)
    seconds = []
    for _ in range(args.steps):
        start = time.perf_counter()
        q = controller.step(h, setpoint)
        seconds.append(time.perf_counter() - start)
        h = plant.step(h, q, TS_S)
    median_ms = 1e3 * statistics.median(seconds[1:])
    print(f"{args.controller}: median {median_ms:.2f} ms per step over steps 2..{args.steps}, "
          f"levels after {args.steps * TS_S:.0f} s {np.round(h, 3)} m")


if __name__ == "__main__":
    main()
