"""The `hdmpc` command line.

    hdmpc fourtank [--controllers NAME[,NAME...]] [--out DIR] [--horizon N] [--max-iterations K]
                   [--no-plots]
    hdmpc trucks [--out DIR] [--no-plots]

`hdmpc trucks` exits with status 1 when a check of the run fails (spec section 3.5).
Bad arguments print one line naming what is allowed and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from typing import NoReturn, Optional

from .controllers import CONTROLLERS

EXIT_USAGE = 2
MAX_HORIZON = 1000
MAX_ITERATIONS = 100_000


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"hdmpc: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _usage_error(message: str) -> NoReturn:
    print(f"hdmpc: {message}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hdmpc", description="Hierarchical and distributed MPC benchmarks.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    ft = sub.add_parser("fourtank", help="run the HD-MPC four-tank benchmark (spec chapter 2)")
    ft.add_argument("--controllers", default=",".join(CONTROLLERS),
                    help=f"comma-separated, from: {', '.join(CONTROLLERS)} (default: all)")
    ft.add_argument("--out", default="hdmpc-out", help="folder for results.json, CSV and PNG files")
    ft.add_argument("--horizon", default=None,
                    help="prediction horizon N in samples (default: each controller's, as in Table 2.2)")
    ft.add_argument("--max-iterations", default=None,
                    help="iteration limit of the iterative distributed schemes (default: theirs)")
    ft.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    tr = sub.add_parser("trucks", help="run the four-truck output-feedback DPC example (spec section 3.5)")
    tr.add_argument("--out", default="hdmpc-trucks", help="folder for results.json, trucks.csv and PNG files")
    tr.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    return p


def _controllers(arg: str) -> list[str]:
    names = [n.strip() for n in arg.split(",") if n.strip()]
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown or not names:
        _usage_error(f"unknown controller {', '.join(unknown) or '(none given)'}; "
                     f"allowed: {', '.join(CONTROLLERS)}")
    return names


def _count(flag: str, arg: Optional[str], maximum: int) -> Optional[int]:
    if arg is None:
        return None
    try:
        n = int(arg)
    except ValueError:
        _usage_error(f"{flag}: expected an integer ≥ 1, got {arg!r}")
    if not 1 <= n <= maximum:
        _usage_error(f"{flag}: expected an integer ≥ 1 and ≤ {maximum}, got {n}")
    return n


def _writable_folder(path: str) -> str:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path):
            pass
    except OSError as exc:
        _usage_error(f"--out: expected a writable folder, got {path!r} ({exc.strerror})")
    return path


def _progress(name: str, done: int, total: int) -> None:
    """Progress on stderr: rewritten in place on a terminal, a line per quarter otherwise."""
    percent = 100 * done // total
    if sys.stderr.isatty():
        end = "\n" if done == total else "\r"
        print(f"  {name:<24} {percent:3d} %", end=end, file=sys.stderr, flush=True)
    elif percent % 25 == 0:
        print(f"  {name:<24} {percent:3d} %", file=sys.stderr, flush=True)


def fourtank(args: argparse.Namespace) -> int:
    from .benchmarks.fourtank import run_benchmark

    names = _controllers(args.controllers)
    horizon = _count("--horizon", args.horizon, MAX_HORIZON)
    iterations = _count("--max-iterations", args.max_iterations, MAX_ITERATIONS)
    out = _writable_folder(args.out)
    n_text = "each controller's N" if horizon is None else f"N = {horizon}"
    print(f"hdmpc fourtank: {len(names)} controller(s), {n_text}, results in {out}", file=sys.stderr)
    result = run_benchmark(names, horizon=horizon, progress=_progress, max_iterations=iterations)
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(result.to_json_dict(), fh, indent=2)
    for name, run in result.runs.items():
        run.write_csv(os.path.join(out, f"{name}.csv"))
    if not args.no_plots:
        from .plots import plot_runs, plot_setpoint_region, plot_setpoints

        plot_setpoints(result.experiment, os.path.join(out, "setpoints.png"))
        plot_setpoint_region(result.params, result.experiment, os.path.join(out, "setpoint_region.png"))
        plot_runs(result.runs, result.params, out)
    print(result.table())
    return 0


def trucks(args: argparse.Namespace) -> int:
    from .benchmarks.trucks import run_trucks

    out = _writable_folder(args.out)
    print(f"hdmpc trucks: results in {out}", file=sys.stderr)
    result = run_trucks()
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(result.to_json_dict(), fh, indent=2)
    result.write_csv(os.path.join(out, "trucks.csv"))
    if not args.no_plots:
        from .plots import plot_trucks

        plot_trucks(result, out)
    print(result.summary_text())
    return 0 if result.checks.passed else 1


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "fourtank":
        return fourtank(args)
    if args.command == "trucks":
        return trucks(args)
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
