"""The `hdmpc` command line.

    hdmpc fourtank [--controllers NAME[,NAME...]] [--out DIR] [--horizon N] [--max-iterations K]
                   [--no-plots] [--noise SIGMA] [--mismatch F] [--estimator-noise SIGMA]
                   [--seed S | --seeds K] [--jobs J]
    hdmpc fourtank ... [--message-loss P] [--agent-outage NAME:T0:T1]...
    hdmpc fourtank ... [--backend inprocess|ray] [--workers W] [--ray-address ADDRESS]
    hdmpc faults [--loss P[,P...]] [--controllers ...] [--seeds K] [--agent-outage NAME:T0:T1]...
                 [--jobs J] [--out DIR] [--no-plots] [--backend ...] [--workers W] [--ray-address ADDRESS]
    hdmpc scale [--units M[,M...]] [--controllers ...] [--horizon N] [--max-iterations K] [--samples S]
                [--threads T] [--out DIR] [--no-plots] [--message-loss P] [--agent-outage ...] [--seed S]
                [--backend ...] [--workers W] [--ray-address ADDRESS]
    hdmpc trucks [--trucks M] [--samples S] [--max-spread D] [--out DIR] [--no-plots]

--seeds K makes `hdmpc fourtank` a Monte-Carlo run (one run per controller and seed; --jobs
processes, default the number of cores); --noise, --mismatch, --estimator-noise or --seed without
it is one run per controller with seed S (default 0) that keeps every output of a nominal run.
Sweeps (Monte-Carlo runs, `hdmpc faults`, `hdmpc scale`) run on the local pool or, with
--backend ray, as Ray tasks (`engines`): --workers runs at once, --ray-address joins an existing
cluster. The rule for
--backend ray --workers W: a command with two or more runs to sweep puts the runs on W Ray
workers; one that runs its closed loops one at a time (`hdmpc fourtank` without a Monte-Carlo
switch, or a sweep of a single run) puts each loop's agents on W Ray actors (`transport`).
`hdmpc trucks` runs the spec's four trucks (section 3.5), or with --trucks M the platoon of M
trucks (`plants.TrucksParams.platoon`), with --max-spread D under |p_i − p_{i+1}| ≤ D m (DPC's
regional constraints, 3.13), and exits with status 1 when a check of the run fails or the
off-line design cannot hold D.
Bad arguments print one line naming what is allowed and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, NoReturn, Optional, Union

from ._validate import MAX_THREADS
from .comm import Faults, Outage
from .controllers import CONTROLLERS
from .engines import BackendInfo, Engine, EngineError, LocalPool, RayEngine
from .transport import RayAgents

if TYPE_CHECKING:
    from .benchmarks.fourtank import MonteCarlo, RunIndices

EXIT_USAGE = 2
MAX_HORIZON = 1000
MAX_ITERATIONS = 100_000
MAX_SEEDS = 100_000
MAX_JOBS = 1024
MAX_TRUCKS = 100_000
MAX_SAMPLES = 1_000_000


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
    coupled = [n for n, c in CONTROLLERS.items() if c.dynamic_coupling]
    ft.add_argument("--controllers", default=",".join(coupled),
                    help=f"comma-separated, from: {', '.join(CONTROLLERS)} (default: all that run on "
                         f"coupled plants)")
    ft.add_argument("--out", default="hdmpc-out", help="folder for results.json, CSV and PNG files")
    ft.add_argument("--horizon", default=None,
                    help="prediction horizon N in samples (default: each controller's, as in Table 2.2)")
    ft.add_argument("--max-iterations", default=None,
                    help="iteration limit of the iterative distributed schemes (default: theirs)")
    ft.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    mc = ft.add_argument_group("Monte-Carlo runs (any of these switches the mode on)")
    mc.add_argument("--noise", default=None, help="σ of white Gaussian noise on the measured levels, m "
                                                  "(the estimators then assume it: V = σ²)")
    mc.add_argument("--estimator-noise", default=None, metavar="SIGMA",
                    help="σ the estimators assume, m (default: --noise's; V = σ², disturbance "
                         "variance 1e-12 m⁴ / V)")
    mc.add_argument("--mismatch", default=None,
                    help="each a_i and γ of the simulated plant scaled by U[1 − F, 1 + F], 0 ≤ F < 1")
    seeds = mc.add_mutually_exclusive_group()
    seeds.add_argument("--seed", default=None,
                       help="one run per controller with seed S ≥ 0 (default 0), with every output of "
                            "a nominal run")
    seeds.add_argument("--seeds", default=None, help="K runs per controller, seeds 0..K−1: the "
                                                     "Monte-Carlo table")
    _engine_options(mc, "the Monte-Carlo runs", "the number of cores", jobs=True)
    faults = ft.add_argument_group("faults in the agents' channel")
    _fault_options(faults)
    fs = sub.add_parser("faults", help="the four-tank benchmark at several message-loss rates")
    fs.add_argument("--loss", default="0,0.05,0.1,0.2,0.4", help="comma-separated loss rates in [0, 1]")
    fs.add_argument("--controllers", default=",".join(DISTRIBUTED),
                    help=f"comma-separated, from: {', '.join(CONTROLLERS)} (default: the distributed ones)")
    fs.add_argument("--seeds", default="3", help="runs per controller and rate, seeds 0..K−1 (default 3)")
    fs.add_argument("--agent-outage", action="append", default=[], metavar="NAME:T0:T1",
                    help="agent NAME down during [T0, T1) s in every run (repeatable)")
    fs.add_argument("--out", default="hdmpc-faults", help="folder for results.json and faults.png")
    fs.add_argument("--no-plots", action="store_true", help="skip faults.png")
    _engine_options(fs.add_argument_group("where the runs execute"), "the runs", "the number of cores",
                    jobs=True)
    sc = sub.add_parser("scale", help="the tank ring of M units under every scheme: time, J gap and "
                                      "floats against M")
    sc.add_argument("--units", default="2,10,100,1000",
                    help="comma-separated ring sizes M (default 2,10,100,1000)")
    sc.add_argument("--controllers", default=None,
                    help="comma-separated schemes (default: every one that runs at each size)")
    sc.add_argument("--horizon", default=None, help="prediction horizon N in samples (default 10)")
    sc.add_argument("--max-iterations", default=None,
                    help="iteration limit of the iterative schemes (default 10)")
    sc.add_argument("--samples", default=None, help="samples of 5 s per run (default 240)")
    sc.add_argument("--supply-limit", default=None, metavar="Q",
                    help="a shared supply: Σ_i q_i ≤ Q m³/h over the pumps at every sample (schemes "
                         "that cannot hold it are skipped with their reason)")
    sc.add_argument("--threads", default=None, metavar="T",
                    help="the distributed schemes' agents solve on T threads (default 1; the "
                         "centralized and decentralized MPCs have one solver)")
    sc.add_argument("--out", default="hdmpc-scale", help="folder for results.json and scale.png")
    sc.add_argument("--no-plots", action="store_true", help="skip scale.png")
    scale_faults = sc.add_argument_group("faults in the agents' channel")
    _fault_options(scale_faults)
    scale_faults.add_argument("--seed", default=None, help="seed S ≥ 0 of the message losses (default 0)")
    _engine_options(sc.add_argument_group("where the runs execute (each in a fresh process)"), "the runs",
                    "1, so that timings do not share the cores", jobs=False)
    tr = sub.add_parser("trucks", help="run the four-truck output-feedback DPC example (spec section 3.5)")
    tr.add_argument("--trucks", default=None,
                    help="M trucks: the spec's four repeated in a chain (default 4, the spec's example)")
    tr.add_argument("--samples", default=None, help="closed-loop samples of 0.1 s (default 300)")
    tr.add_argument("--max-spread", default=None, metavar="D",
                    help="|p_i − p_{i+1}| ≤ D m for consecutive trucks on the true positions at every "
                         "sample (DPC's regional constraints; exit 1 if the off-line design cannot)")
    tr.add_argument("--out", default="hdmpc-trucks", help="folder for results.json, trucks.csv and PNG files")
    tr.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    return p


DISTRIBUTED = ("cooperative-game", "sd-dmpc", "sd-dmpc-kf", "bargaining-game", "serial", "admm")


def _fault_options(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--message-loss", default=None,
                       help="each message between agents lost with probability P (seeded by --seed)")
    group.add_argument("--agent-outage", action="append", default=[], metavar="NAME:T0:T1",
                       help="agent NAME neither computes nor sends during [T0, T1) s (repeatable)")


BACKENDS = ("inprocess", "ray")


def _engine_options(group: argparse._ArgumentGroup, runs: str, local_default: str, jobs: bool) -> None:
    """--backend, --workers (and its older name --jobs), --ray-address."""
    group.add_argument("--backend", default="inprocess", choices=BACKENDS,
                       help=f"where {runs} execute: this machine's processes (default) or Ray tasks")
    workers = group.add_mutually_exclusive_group()
    workers.add_argument("--workers", default=None,
                         help=f"{runs} executing at once (inprocess: processes, default {local_default}; "
                              "ray: tasks of one CPU each, default the cluster's CPUs)")
    if jobs:
        workers.add_argument("--jobs", default=None, help="the same as --workers (its older name)")
    group.add_argument("--ray-address", default=None, metavar="ADDRESS",
                       help="join the Ray cluster at ADDRESS (host:port; default: start a local Ray "
                            "instance and shut it down after the run)")


def _workers(args: argparse.Namespace) -> Optional[int]:
    """--workers or --jobs, checked (None: not given); --ray-address only with --backend ray."""
    if args.backend == "inprocess" and args.ray_address is not None:
        _usage_error("--ray-address: expected with --backend ray only")
    jobs = getattr(args, "jobs", None)
    if jobs is not None:
        return _count("--jobs", jobs, MAX_JOBS)
    return _count("--workers", args.workers, MAX_JOBS)


def _engine(args: argparse.Namespace, local_default: int) -> Engine:
    """The engine the arguments ask for; Ray is imported (and started or joined) only here."""
    workers = _workers(args)
    if args.backend == "inprocess":
        return LocalPool(workers or local_default)
    try:
        return RayEngine(args.ray_address, workers)
    except EngineError as exc:
        _usage_error(f"--backend ray: {exc}")


Runner = Union[Engine, RayAgents]
"""What executes a command's runs: an engine for a sweep's runs, or actors for each run's agents."""


def _runner(args: argparse.Namespace, runs: int, agents: int, local_default: int) -> Runner:
    """The --backend rule: with ray, a command with two or more `runs` to sweep puts them on Ray
    tasks (`_engine`); one that runs its closed loops one at a time (`runs` ≤ 1; 0: not a
    sweep) puts each loop's agents on --workers actors (default 2, at most `agents`)."""
    if args.backend != "ray" or runs >= 2:
        return _engine(args, local_default)
    workers = _workers(args) or min(2, agents)
    if workers > agents:
        _usage_error(f"--workers: expected at most {agents} (each Ray actor hosts one agent or more), "
                     f"got {workers}")
    try:
        return RayAgents(workers, args.ray_address)
    except EngineError as exc:
        _usage_error(f"--backend ray: {exc}")


def _where(runner: Runner, names: Sequence[str] = (),
           classes: Optional[Mapping[str, type[Any]]] = None) -> str:
    """Where the runs, or the agents of `names` (classes by name), execute."""
    if isinstance(runner, RayAgents):
        local = [n for n in names if not runner.hosts((classes or CONTROLLERS)[n])]
        rest = f" ({', '.join(local)} in this process: no agents on a channel)" if local else ""
        return f"with each run's agents on {runner.workers} Ray actors{rest}"
    if runner.name == "ray":
        return f"as Ray tasks, {runner.workers} at a time"
    return f"in {runner.workers} process(es)"


def _write_results(out: str, doc: dict[str, object], backend: BackendInfo) -> None:
    """`out/results.json`, with what ran the runs as "backend"."""
    doc["backend"] = backend.to_json_dict()
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(doc, fh, indent=2)


def _in_this_process() -> BackendInfo:
    """The back-end of closed loops run one at a time here, agents and all."""
    return BackendInfo("inprocess", 1, [os.getpid()], None, "agents")


def _outages(texts: Sequence[str], names: Optional[Sequence[str]] = None) -> tuple[Outage, ...]:
    """Outages of the agents `names` (default: the four-tank's, agent1 and agent2)."""
    from .plants import FOURTANK_AGENTS

    try:
        outages = tuple(Outage.parse(t) for t in texts)
    except ValueError as exc:
        _usage_error(f"--{exc}".replace("agent_outage:", "agent-outage:", 1))
    names = [a.name for a in FOURTANK_AGENTS] if names is None else names
    for o in outages:
        if o.agent not in names:
            _usage_error(f"--agent-outage: expected an agent from {', '.join(names)}, got {o.agent!r}")
    return outages


def _loss(flag: str, text: str) -> float:
    return _number(flag, text, "a probability in [0, 1]", lambda p: 0.0 <= p <= 1.0)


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


def _number(flag: str, arg: Optional[str], allowed: str, ok: Callable[[float], bool]) -> float:
    try:
        v = float(arg) if arg is not None else 0.0
    except ValueError:
        _usage_error(f"{flag}: expected {allowed}, got {arg!r}")
    if not (math.isfinite(v) and ok(v)):
        _usage_error(f"{flag}: expected {allowed}, got {arg}")
    return v


def _seed(arg: str) -> int:
    try:
        seed = int(arg)
    except ValueError:
        _usage_error(f"--seed: expected an integer ≥ 0, got {arg!r}")
    if seed < 0:
        _usage_error(f"--seed: expected an integer ≥ 0, got {seed}")
    return seed


def _montecarlo(args: argparse.Namespace) -> Optional[MonteCarlo]:
    """The Monte-Carlo set-up the arguments ask for, or None for the nominal run."""
    from .benchmarks.fourtank import MonteCarlo

    if all(getattr(args, k) is None for k in ("noise", "mismatch", "seed", "seeds", "estimator_noise")):
        return None
    noise = _number("--noise", args.noise, "a standard deviation ≥ 0 m", lambda v: v >= 0)
    estimator = None if args.estimator_noise is None else _number(
        "--estimator-noise", args.estimator_noise, "a standard deviation > 0 m", lambda v: v > 0)
    mismatch = _number("--mismatch", args.mismatch, "a fraction F with 0 ≤ F < 1", lambda v: 0 <= v < 1)
    if args.seed is not None:
        seeds: tuple[int, ...] = (_seed(args.seed),)
    else:
        k = _count("--seeds", args.seeds, MAX_SEEDS) or 1
        seeds = tuple(range(k))
    loss = _loss("--message-loss", args.message_loss) if args.message_loss is not None else 0.0
    return MonteCarlo(noise, mismatch, seeds, loss, _outages(args.agent_outage), estimator)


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
    from .benchmarks.fourtank import fourtank_design, run_benchmark
    from .benchmarks.properties import measure_properties, properties_markdown, properties_table
    from .plants import FOURTANK_AGENTS

    names = _controllers(args.controllers)
    horizon = _count("--horizon", args.horizon, MAX_HORIZON)
    iterations = _count("--max-iterations", args.max_iterations, MAX_ITERATIONS)
    montecarlo = _montecarlo(args)
    loss = _loss("--message-loss", args.message_loss) if args.message_loss is not None else 0.0
    faults = Faults(loss, _outages(args.agent_outage))
    _workers(args)
    sweep = montecarlo is not None and args.seeds is not None
    runs = len(names) * len(montecarlo.seeds) if montecarlo is not None and sweep else 0
    out = _writable_folder(args.out)
    if montecarlo is not None and sweep:
        with _runner(args, runs, len(FOURTANK_AGENTS), os.cpu_count() or 1) as runner:
            return _fourtank_montecarlo(names, montecarlo, horizon, iterations, runner, out, args.no_plots)
    seeded = None if montecarlo is None else (montecarlo, montecarlo.seeds[0])
    n_text = "each controller's N" if horizon is None else f"N = {horizon}"
    if seeded is not None:
        n_text += f", seed {seeded[1]}"
    if args.backend == "inprocess":
        print(f"hdmpc fourtank: {len(names)} controller(s), {n_text}, results in {out}", file=sys.stderr)
        result = run_benchmark(names, horizon=horizon, progress=_progress, max_iterations=iterations,
                               faults=faults, seeded=seeded)
        backend = _in_this_process()
    else:
        with _runner(args, runs, len(FOURTANK_AGENTS), 1) as agents:
            assert isinstance(agents, RayAgents)
            print(f"hdmpc fourtank: {len(names)} controller(s), {n_text}, {_where(agents, names)}, results "
                  f"in {out}", file=sys.stderr)
            result = run_benchmark(names, horizon=horizon, progress=_progress, max_iterations=iterations,
                                   faults=faults, transport=agents, seeded=seeded)
            backend = agents.info()
    design = fourtank_design(result.params, result.experiment.ts_s, result.experiment.linearize_at)
    properties = [measure_properties(run, design) for run in result.runs.values()]
    doc = result.to_json_dict()
    doc["table_2_1"] = {p.name: p.to_json_dict() for p in properties}
    _write_results(out, doc, backend)
    with open(os.path.join(out, "properties.md"), "w") as fh:
        fh.write(properties_markdown(properties))
    for name, run in result.runs.items():
        run.write_csv(os.path.join(out, f"{name}.csv"))
    if not args.no_plots:
        from .plots import plot_runs, plot_setpoint_region, plot_setpoints

        plot_setpoints(result.experiment, os.path.join(out, "setpoints.png"))
        plot_setpoint_region(result.params, result.experiment, os.path.join(out, "setpoint_region.png"))
        plot_runs(result.runs, result.params, out)
    print(result.table())
    print()
    print(properties_table(properties))
    return 0


def _fourtank_montecarlo(
    names: list[str], montecarlo: MonteCarlo, horizon: Optional[int], iterations: Optional[int],
    runner: Runner, out: str, no_plots: bool,
) -> int:
    from tqdm import tqdm

    from .benchmarks.fourtank import run_montecarlo

    total = len(names) * len(montecarlo.seeds)
    print(f"hdmpc fourtank: Monte-Carlo, {len(names)} controller(s) × {len(montecarlo.seeds)} seed(s) "
          f"{_where(runner, names)}, results in {out}", file=sys.stderr)
    with tqdm(total=total, desc="runs", unit="run", file=sys.stderr) as bar:
        def done(run: RunIndices) -> None:
            bar.set_postfix_str(f"{run.name} seed {run.seed}")
            bar.update(1)

        agents = runner if isinstance(runner, RayAgents) else None
        result = run_montecarlo(names, montecarlo, horizon=horizon, max_iterations=iterations,
                                on_done=done, engine=runner if isinstance(runner, Engine) else None,
                                transport=agents)
    _write_results(out, result.to_json_dict(), runner.info())
    if not no_plots:
        from .plots import plot_montecarlo

        plot_montecarlo(result, os.path.join(out, "montecarlo.png"))
    print(result.table())
    return 0


def faults_sweep(args: argparse.Namespace) -> int:
    """`hdmpc faults`: the benchmark at each loss rate, J mean ± std per scheme and rate."""
    from tqdm import tqdm

    from .benchmarks.faults import run_fault_sweep
    from .plants import FOURTANK_AGENTS

    names = _controllers(args.controllers)
    rates = [_loss("--loss", t.strip()) for t in args.loss.split(",") if t.strip()]
    if not rates:
        _usage_error("--loss: expected one or more probabilities in [0, 1]")
    seeds = _count("--seeds", args.seeds, MAX_SEEDS) or 3
    outages = _outages(args.agent_outage)
    runs = len(names) * len(rates) * seeds
    out = _writable_folder(args.out)
    with _runner(args, runs, len(FOURTANK_AGENTS), os.cpu_count() or 1) as runner:
        print(f"hdmpc faults: {len(names)} controller(s) × {len(rates)} loss rate(s) × {seeds} seed(s) "
              f"{_where(runner, names)}, results in {out}", file=sys.stderr)
        agents = runner if isinstance(runner, RayAgents) else None
        with tqdm(total=runs, desc="runs", unit="run", file=sys.stderr) as bar:
            engine = runner if isinstance(runner, Engine) else None
            sweep = run_fault_sweep(names, rates, seeds, outages, engine, on_done=lambda _: bar.update(1),
                                    transport=agents)
        _write_results(out, sweep.to_json_dict(), runner.info())
    if not args.no_plots:
        from .plots import plot_faults

        plot_faults(sweep, os.path.join(out, "faults.png"))
    print(sweep.table())
    return 0


MAX_UNITS = 100_000
MAX_SAMPLES = 1_000_000


def scale(args: argparse.Namespace) -> int:
    """`hdmpc scale`: every scheme on rings of each size, one fresh process per run."""
    from tqdm import tqdm

    from .benchmarks.scale import SCALE_CONTROLLERS, RingExperiment, run_scale, scheme_name, skip_reason

    units = [_count("--units", t.strip(), MAX_UNITS) for t in args.units.split(",") if t.strip()]
    if not units:
        _usage_error("--units: expected one or more ring sizes ≥ 1")
    names = list(SCALE_CONTROLLERS) if args.controllers is None else \
        [scheme_name(n.strip()) for n in args.controllers.split(",") if n.strip()]
    unknown = [n for n in names if n not in SCALE_CONTROLLERS]
    if unknown or not names:
        _usage_error(f"unknown controller {', '.join(unknown) or '(none given)'}; "
                     f"allowed: {', '.join(SCALE_CONTROLLERS)}")
    samples = _count("--samples", args.samples, MAX_SAMPLES) or 240
    if samples < 4:
        _usage_error(f"--samples: expected an integer ≥ 4, got {samples}")
    loss = _loss("--message-loss", args.message_loss) if args.message_loss is not None else 0.0
    seed = 0 if args.seed is None else _seed(args.seed)
    smallest = min(u for u in units if u is not None)
    outages = _outages(args.agent_outage, [f"agent{k + 1}" for k in range(smallest)])
    supply = None if args.supply_limit is None else \
        _number("--supply-limit", args.supply_limit, "a total flow Q > 0 m³/h", lambda v: v > 0)
    experiment = RingExperiment(
        samples=samples,
        supply_limit_m3h=supply,
        horizon=_count("--horizon", args.horizon, MAX_HORIZON) or 10,
        max_iterations=_count("--max-iterations", args.max_iterations, MAX_ITERATIONS) or 10,
        faults=Faults(loss, outages, seed),
        threads=_count("--threads", args.threads, MAX_THREADS) or 1,
    )
    if experiment.threads > 1 and args.backend == "ray":
        _usage_error("--threads: the Ray backend places each agent in its own task; give one or the other")
    sizes = [u for u in units if u is not None]
    explicit = args.controllers is not None
    runs = sum(skip_reason(n, m, supply, explicit, experiment.threads) is None for m in sizes for n in names)
    out = _writable_folder(args.out)
    with _runner(args, runs, smallest, 1) as runner:
        print(f"hdmpc scale: rings of {', '.join(map(str, units))} units × {len(names)} scheme(s), "
              f"{experiment.samples} samples each {_where(runner, names, SCALE_CONTROLLERS)}, results in "
              f"{out}", file=sys.stderr)
        agents = runner if isinstance(runner, RayAgents) else None
        with tqdm(total=len(units) * len(names), desc="runs", unit="run", file=sys.stderr) as bar:
            result = run_scale(sizes, names, experiment, on_done=lambda: bar.update(1),
                               engine=runner if isinstance(runner, Engine) else None, transport=agents,
                               explicit=explicit)
        _write_results(out, result.to_json_dict(), runner.info())
    if not args.no_plots:
        from .plots import plot_scale

        plot_scale(result, os.path.join(out, "scale.png"))
    print(result.table())
    return 0


def trucks(args: argparse.Namespace) -> int:
    from .benchmarks.trucks import TrucksExperiment, run_trucks
    from .plants import TrucksParams

    n_trucks = _count("--trucks", args.trucks, MAX_TRUCKS)
    samples = _count("--samples", args.samples, MAX_SAMPLES)
    out = _writable_folder(args.out)
    print(f"hdmpc trucks: {n_trucks or TrucksParams().n_trucks} trucks, results in {out}", file=sys.stderr)
    spread = None if args.max_spread is None else \
        _number("--max-spread", args.max_spread, "a distance D > 0 m", lambda v: v > 0)
    if spread is not None and n_trucks == 1:
        _usage_error("--max-spread: needs at least two trucks (--trucks M ≥ 2)")
    given: dict[str, Any] = {}  # only what was asked for: run_trucks' defaults are the spec's
    if n_trucks is not None:
        given["params"] = TrucksParams.platoon(n_trucks)
    if samples is not None or spread is not None:
        given["experiment"] = TrucksExperiment(n_samples=samples or TrucksExperiment().n_samples,
                                               max_spread_m=spread)
    try:
        result = run_trucks(**given)
    except ValueError as exc:  # the off-line design says what it cannot hold
        print(f"hdmpc trucks: the off-line DPC design failed: {exc}", file=sys.stderr)
        return 1
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(result.to_json_dict(), fh, indent=2)
    result.write_csv(os.path.join(out, "trucks.csv"))
    if not args.no_plots:
        from .plots import plot_trucks

        plot_trucks(result, out)
    print(result.summary_text())
    return 0 if result.checks.passed else 1


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "fourtank": fourtank, "trucks": trucks, "faults": faults_sweep, "scale": scale,
}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Runs a command; a sweep whose runs were lost (`engines.LostRunsError`) prints them, exit 1."""
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except EngineError as exc:
        print(f"hdmpc: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
