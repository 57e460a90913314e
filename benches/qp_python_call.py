"""The Python call of one QP against its engine and DAQP, interleaved: per round the three calls
one after the other, order rotated (`MpcProblem.solve`; the engine's call `MpcQp.solve`; DAQP's
Python call on the very same QP, as tests/benchmarks/test_bench_qp.py sets it up), 64 states
each; µs per solve, median (min) over rounds. Interleaving keeps the three under the same load
on a shared machine. Needs daqp (`pip install ".[bench]"`). Run: `python benches/qp_python_call.py`."""

import statistics
import sys
import time
from pathlib import Path

import daqp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "benchmarks"))
from test_bench_qp import _daqp_problem, problem, states

ROUNDS = {5: 300, 25: 100, 100: 30}


def measure(horizon: int, rounds: int, xs: list) -> dict[str, list[float]]:
    """µs per solve of each call, one entry per round."""
    prob, engine = problem(horizon), problem(horizon).core
    h, a_general, data = _daqp_problem(problem(horizon, form="condensed", solver="active-set").core, xs)
    model = daqp.Model()
    f0, upper0, lower0 = data[0]
    model.setup(h, f0, a_general, upper0, lower0)

    def python_call():
        for x in xs:
            prob.solve(x)

    def engine_call():
        for x in xs:
            engine.solve(x)

    def daqp_call():
        for f, upper, lower in data:
            model.update(f=f, bupper=upper, blower=lower)
            model.solve()

    calls = [("MpcProblem.solve", python_call), ("engine", engine_call), ("daqp", daqp_call)]
    for _, call in calls:
        call()
    times: dict[str, list[float]] = {name: [] for name, _ in calls}
    for r in range(rounds):
        for name, call in calls[r % 3:] + calls[: r % 3]:
            start = time.perf_counter()
            call()
            times[name].append((time.perf_counter() - start) / len(xs) * 1e6)
    return times


def main() -> None:
    xs = states()
    for horizon, rounds in ROUNDS.items():
        times = measure(horizon, rounds, xs)
        med = {n: statistics.median(v) for n, v in times.items()}
        low = {n: min(v) for n, v in times.items()}
        cells = "  ".join(f"{n} {med[n]:.2f} ({low[n]:.2f})" for n in times)
        ratio, above = med["MpcProblem.solve"] / med["daqp"], med["MpcProblem.solve"] - med["engine"]
        print(f"N = {horizon:3d}: {cells}  | MpcProblem.solve / daqp {ratio:.2f}, +{above:.2f} µs")


if __name__ == "__main__":
    main()
