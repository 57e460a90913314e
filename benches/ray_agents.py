"""Per-sample time of a closed loop whose agents run on Ray actors (`transport.RayAgents`)
against the same loop in one process, measured in one session, alternating the two back-ends
(benches/README.md, "Agents on Ray actors").

    PYTHONPATH=python python benches/ray_agents.py [--repeats R] [--skip-1000]

Times exclude building the controller and starting the actors: the four-tank rows from
`run_controller`'s loop (the plant's step included, 0.3 µs), the ring from `run_ring`'s (the
controller's `step` alone). Both back-ends run the same numbers (checked: equal J).
"""

from __future__ import annotations

import argparse
import os
import time

from hdmpc.benchmarks.fourtank import FourTankExperiment, run_controller
from hdmpc.benchmarks.scale import RingExperiment, run_ring
from hdmpc.controllers import CONTROLLERS
from hdmpc.transport import RayAgents

FOURTANK = FourTankExperiment(n_samples=240, index_window_s=(0.0, 1200.0))
"""The benchmark's first 1200 s (its first set-point), 240 samples."""


def fourtank(name: str, agents: RayAgents | None) -> tuple[float, float]:
    run = run_controller(name, FOURTANK, tuning=CONTROLLERS[name].default_tuning(), transport=agents)
    return run.wall_s / FOURTANK.n_samples, run.J


def ring(name: str, units: int, samples: int, horizon: int, agents: RayAgents | None) -> tuple[float, float]:
    run = run_ring(name, RingExperiment(units=units, samples=samples, horizon=horizon), agents)
    return run.per_sample_s, run.J


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--skip-1000", action="store_true")
    args = parser.parse_args()
    cases: list[tuple[str, object]] = [
        ("four-tank serial (N = 5)", lambda a: fourtank("serial", a)),
        ("four-tank admm (N = 5)", lambda a: fourtank("admm", a)),
        ("ring M = 100 serial (N = 10)", lambda a: ring("serial", 100, 16, 10, a)),
        ("ring M = 100 admm (N = 10)", lambda a: ring("admm", 100, 16, 10, a)),
    ]
    if not args.skip_1000:
        cases.append(("ring M = 1000 admm (N = 10)", lambda a: ring("admm", 1000, 4, 10, a)))
    for n in (10, 30, 60, 100):
        cases.append((f"ring M = 2 serial (N = {n})", lambda a, n=n: ring("serial", 2, 24, n, a)))
    for n in (30, 100):
        cases.append((f"ring M = 10 serial (N = {n})", lambda a, n=n: ring("serial", 10, 12, n, a)))
    print(f"load average at start: {os.getloadavg()}", flush=True)
    with RayAgents(2) as agents:
        print("| case | in-process ms/sample | Ray W = 2 ms/sample | Ray / in-process |", flush=True)
        print("|---|---|---|---|", flush=True)
        for label, run in cases:
            local, remote = [], []
            for _ in range(args.repeats):
                t_local, j_local = run(None)  # type: ignore[operator]
                t_ray, j_ray = run(agents)  # type: ignore[operator]
                assert abs(j_ray - j_local) <= 1e-9 * abs(j_local), (label, j_local, j_ray)
                local.append(1e3 * t_local)
                remote.append(1e3 * t_ray)
            ratios = [r / lo for r, lo in zip(remote, local)]
            print(f"| {label} | {' / '.join(f'{v:.1f}' for v in local)} | "
                  f"{' / '.join(f'{v:.1f}' for v in remote)} | {' / '.join(f'{v:.2f}' for v in ratios)} |",
                  flush=True)
    print(f"load average at end: {os.getloadavg()}; {time.strftime('%H:%M')}", flush=True)


if __name__ == "__main__":
    main()
