"""Per-sample time of a closed loop whose agents run on Ray actors (`transport.RayAgents`)
against the same loop in one process, measured in one session, alternating the two back-ends
(benches/README.md, "Agents on Ray actors").

    PYTHONPATH=python python benches/ray_agents.py [--repeats R] [--skip-1000] [--only TEXT]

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


def empty_round_ms(rounds: int = 500) -> list[float]:
    """The cost of one barrier between two actors with nothing to run or send (ms), as each
    actor sees it."""
    import ray

    from hdmpc.comm import Channel
    from hdmpc.transport import Mailbox, Shard

    @ray.remote(num_cpus=1, max_concurrency=2)
    class Host:
        def __init__(self, k: int) -> None:
            self.mailbox = Mailbox()
            self.shard = Shard(k, [["a"], ["b"]], self.mailbox, 60.0)
            self.shard.channel_like(Channel(["a", "b"]))

        def connect(self, hosts: list) -> None:
            self.shard.connect({k: (lambda r, i, p, h=h: h.deliver.remote(r, i, p))
                                for k, h in enumerate(hosts)})

        def deliver(self, r: int, i: int, packet: object) -> None:
            self.mailbox.deliver(r, i, packet)

        def rounds(self, n: int) -> float:
            start = time.perf_counter()
            for _ in range(n):
                self.shard.round(lambda p: None, [0, 1])
            return (time.perf_counter() - start) / n

    hosts = [Host.remote(k) for k in range(2)]
    ray.get([h.connect.remote(hosts) for h in hosts], timeout=60)
    out = [1e3 * t for t in ray.get([h.rounds.remote(rounds) for h in hosts], timeout=600)]
    for h in hosts:
        ray.kill(h)
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--skip-1000", action="store_true")
    parser.add_argument("--only", default="", help="run the cases whose label contains TEXT")
    args = parser.parse_args()
    cases: list[tuple[str, object]] = [
        ("four-tank serial (N = 5)", lambda a: fourtank("serial", a)),
        ("four-tank admm (N = 5)", lambda a: fourtank("admm", a)),
        ("ring M = 100 serial (N = 10)", lambda a: ring("serial", 100, 16, 10, a)),
        ("ring M = 100 admm (N = 10)", lambda a: ring("admm", 100, 16, 10, a)),
    ]
    if not args.skip_1000:
        cases.append(("ring M = 1000 admm (N = 10)", lambda a: ring("admm", 1000, 4, 10, a)))
        cases.append(("ring M = 1000 serial (N = 10)", lambda a: ring("serial", 1000, 4, 10, a)))
    for n in (10, 30, 60, 100):
        cases.append((f"ring M = 2 serial (N = {n})", lambda a, n=n: ring("serial", 2, 24, n, a)))
    for n in (30, 100):
        cases.append((f"ring M = 10 serial (N = {n})", lambda a, n=n: ring("serial", 10, 12, n, a)))
    cases = [(label, run) for label, run in cases if args.only in label]
    print(f"load average at start: {os.getloadavg()}", flush=True)
    with RayAgents(2) as agents:
        for _ in range(3):
            print(f"empty round, ms (each actor): {[round(t, 2) for t in empty_round_ms()]}; "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)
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
