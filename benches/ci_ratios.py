"""CI's benchmark gate (.ci/run): ratios of two benchmarks of one pytest-benchmark run, each
against its value in benches/ci_ratios.json; exits 1 when a ratio grew beyond its `limit`
times that value (each limit above the spread measured on a loaded machine, below the
regression the ratio is there to catch: benches/README.md).

Ratios, not times: the machines CI runs on are shared and their speed varies from run to run,
while both sides of a ratio run in the same minute on the same machine. Each side is the
fastest round (load only ever adds time, so the minimum is the least noisy statistic of a
shared machine). The machines' speed also jumps between two levels (250 and 450 µs for the
same 64 solves, benches/README.md), so .ci/run fails only when three attempts of the list all
fail. Usage: `python benches/ci_ratios.py BENCH.json [--update]`; `--update` writes
the run's ratios into the file (after a deliberate change, with the measurement in
benches/README.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

STORED = Path(__file__).with_name("ci_ratios.json")


def fastest_rounds(run: dict) -> dict[str, float]:
    """Each benchmark's fastest round (s), by its test name with parameters."""
    return {b["name"]: b["stats"]["min"] for b in run["benchmarks"]}


def main(argv: list[str]) -> int:
    if len(argv) not in (1, 2) or (len(argv) == 2 and argv[1] != "--update"):
        print(__doc__, file=sys.stderr)
        return 2
    times = fastest_rounds(json.loads(Path(argv[0]).read_text()))
    stored = json.loads(STORED.read_text())
    failed = []
    for ratio in stored["ratios"]:
        missing = [n for n in (ratio["numerator"], ratio["denominator"]) if n not in times]
        if missing:
            print(f"ci_ratios: the run has no benchmark {missing}", file=sys.stderr)
            return 1
        value = times[ratio["numerator"]] / times[ratio["denominator"]]
        grown = value / ratio["value"]
        verdict = "ok" if grown <= ratio["limit"] else f"REGRESSION (limit {ratio['limit']}x)"
        print(f"{ratio['what']}: {value:.3g} (stored {ratio['value']:.3g}, {grown:.2f}x) {verdict}")
        if grown > ratio["limit"]:
            failed.append(ratio["what"])
        ratio["value"] = round(value, 4)
    if len(argv) == 2:
        STORED.write_text(json.dumps(stored, indent=2, ensure_ascii=False) + "\n")
        return 0
    if failed:
        print(f"ci_ratios: grew beyond their limits: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
