"""The four-tank benchmark under message loss: J of each scheme against the loss rate.

Every run is the benchmark's experiment with `comm.Faults(message_loss=P, outages, seed)` on the
controller's channel; seeds 0..K−1 per rate, the same seeds at every rate. Runs go through the
Monte-Carlo machinery (`engines`: a local process pool or Ray), without noise or model mismatch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..comm import Outage
from ..engines import Engine, LocalPool
from ..metrics import mean_std
from ..transport import RayAgents
from .fourtank import MonteCarlo, MonteCarloResult, RunDone, run_montecarlo


@dataclass
class FaultSweep:
    """One Monte-Carlo result per loss rate."""

    rates: list[float]
    results: list[MonteCarloResult]

    @property
    def names(self) -> list[str]:
        return list(self.results[0].runs)

    def j(self, name: str) -> list[tuple[float, float]]:
        """(mean, std) of J at each rate."""
        return [mean_std([r.J for r in result.runs[name]]) for result in self.results]

    def to_json_dict(self) -> dict[str, object]:
        return {
            "loss_rates": self.rates,
            "seeds": list(self.results[0].montecarlo.seeds),
            "controllers": {
                name: [{"loss": p, **result.row(name)} for p, result in zip(self.rates, self.results)]
                for name in self.names
            },
        }

    def table(self) -> str:
        head = f"{'controller':<20}" + "".join(f"{f'P = {p:g}':>17}" for p in self.rates)
        lines = [head, "-" * len(head)]
        for name in self.names:
            cells = "".join(f"{f'{m:.2f} ± {s:.2f}':>17}" for m, s in self.j(name))
            lines.append(f"{name:<20}{cells}")
        lost = [sum(r.messages_lost for rs in res.runs.values() for r in rs) for res in self.results]
        sent = [sum(r.messages_sent for rs in res.runs.values() for r in rs) for res in self.results]
        lines.append(f"{'messages lost':<20}" + "".join(f"{f'{100 * lo / max(1, se):.1f} %':>17}"
                                                      for lo, se in zip(lost, sent)))
        lines.append("J: mean ± std over the seeds (benchmark index, spec eq. 2.2).")
        return "\n".join(lines)


def run_fault_sweep(names: Sequence[str], rates: Sequence[float], seeds: int,
                    outages: tuple[Outage, ...] = (), engine: Engine | None = None,
                    on_done: RunDone | None = None, transport: RayAgents | None = None) -> FaultSweep:
    """Each controller at each loss rate with seeds 0..`seeds`−1, run by `engine` (default: in
    this process), or in this process with each run's agents placed by `transport`."""
    if transport is None:
        engine = engine or LocalPool(1)
    results = [run_montecarlo(names, MonteCarlo(seeds=tuple(range(seeds)), message_loss=float(p),
                                                outages=outages), engine=engine, on_done=on_done,
                              transport=transport)
               for p in rates]
    return FaultSweep([float(p) for p in rates], results)
