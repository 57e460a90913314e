"""Peer measurement (issue 20): AgentLib-MPC 1.1.1's nonlinear consensus ADMM on the 2-agent
four-tank, time per control step. Not part of hdmpc and never one of its dependencies: it runs
only in a bench environment of its own,

    python3 -m venv /work/bench-agentlib
    /work/bench-agentlib/bin/pip install agentlib-mpc==1.1.1     # brings agentlib, casadi (ipopt)
    /work/bench-agentlib/bin/python benches/agentlib_fourtank.py [--steps 30] [--iterations 20]
        [--penalty 10] [--multiple-shooting] [--results-file]

Results and the hdmpc side of the comparison: benches/README.md, "AgentLib-MPC 1.1.1 nonlinear
ADMM against admm-nmpc (issue 20)".

The plant is eq. (2.1) with hdmpc's numbers (`hdmpc.plants.FourTankParams`, copied below as
numbers, levels in m, flows in m³/h, time in s), split as `hdmpc.plants.FOURTANK_AGENTS`:
agent 1 holds h1, h3 and pump a, agent 2 holds h2, h4 and pump b. Tank 3 is filled by pump b and
tank 4 by pump a, so each agent has two consensus couplings: its own pump's flow (an output
copy of its control) and the other pump's flow (an input of its model).

AgentLib's settings are those of its own two-agent ADMM example (examples/admm: admm_local
module in one LocalMASAgency, `casadi_admm` backend, direct collocation of order 2 on Legendre
points, IPOPT with print level 0, `max_iterations` 20, the default penalty factor 10); only the
sample time (5 s) and the horizon (N = 5) are hdmpc's four-tank rows'. The costs use hdmpc's
default weights: (h_i − s_i)² + 0.01 (q − q_s)², with q_s the plant's steady flows for the
set-point (computed here from eq. (2.1)), no terminal weight (AgentLib has none), hard level
and flow bounds.

Scenario: start at h⁰ = (0.65, 0.66, 0.65, 0.66) m, set-point (0.30, 0.30) m (the benchmark's
second phase), `--steps` control steps. A CasADi simulator agent (AgentLib's `simulator`
module) closes the loop every 5 s. Timing: the wall time of each control step (one
`env.run(until=...)` over 5 s of simulated time, both agents' 20 ADMM iterations and the
simulator), and inside it the time of every local NLP solve (the backend's `solve`, wrapped
here) and of the simulator; medians over the steps after the first.
"""

# The model configs' list fields are pydantic fields (AgentLib's CasadiModelConfig), not shared
# class attributes:
# ruff: noqa: RUF012

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time
import warnings

import casadi as ca
from agentlib_mpc.models.casadi_model import (
    CasadiInput,
    CasadiModel,
    CasadiModelConfig,
    CasadiOutput,
    CasadiParameter,
    CasadiState,
)

# eq. (2.1)'s numbers as in hdmpc.plants.FourTankParams (m², m, m³/h, s)
AREA = 0.06
OUTLET = (1.310e-4, 1.507e-4, 9.267e-5, 8.816e-5)
GAMMA = (0.3, 0.4)
G = 9.81
H_MIN = (0.2, 0.2, 0.2, 0.2)
H_MAX = (1.36, 1.36, 1.30, 1.30)
Q_MAX = (3.26, 4.0)
H0 = (0.65, 0.66, 0.65, 0.66)
Q0 = (1.63, 2.00)
TS = 5.0
SETPOINT = (0.30, 0.30)


def outflow(k: int, h):
    """Tank k's outflow a_k √(2 g h) / S, m/s."""
    return OUTLET[k] * ca.sqrt(2 * G * h) / AREA


def pumped(q_m3h):
    """A flow in m³/h as a level rate over one tank's area, m/s."""
    return q_m3h / 3600.0 / AREA


def steady_flows(s1: float, s2: float) -> tuple[float, float]:
    """The flows (m³/h) that hold h1 = s1, h2 = s2 in eq. (2.1): at rest tank 3 passes
    (1 − γb) qb and tank 4 (1 − γa) qa, so a1√(2g s1) = γa qa + (1 − γb) qb and
    a2√(2g s2) = (1 − γa) qa + γb qb, linear in (qa, qb)."""
    ga, gb = GAMMA
    r1 = OUTLET[0] * (2 * G * s1) ** 0.5 * 3600.0
    r2 = OUTLET[1] * (2 * G * s2) ** 0.5 * 3600.0
    det = ga * gb - (1 - gb) * (1 - ga)
    return (gb * r1 - (1 - gb) * r2) / det, (ga * r2 - (1 - ga) * r1) / det


class TankPairConfig(CasadiModelConfig):
    """One agent: a lower tank (index `low`) fed by its own pump and drained into by an upper
    tank (`up`) that the other agent's pump fills."""

    inputs: list[CasadiInput] = [
        CasadiInput(name="q", value=1.0, unit="m3/h", description="own pump (control)"),
        CasadiInput(name="q_other", value=1.0, unit="m3/h", description="other agent's pump (coupling)"),
        CasadiInput(name="s", value=0.3, unit="m", description="set-point of the lower tank"),
        CasadiInput(name="q_s", value=1.0, unit="m3/h", description="steady flow of the own pump"),
    ]
    states: list[CasadiState] = [
        CasadiState(name="h_low", value=0.65, unit="m", description="lower tank level"),
        CasadiState(name="h_up", value=0.65, unit="m", description="upper tank level"),
    ]
    parameters: list[CasadiParameter] = [
        CasadiParameter(name="w_h", value=1.0, unit="1/m2", description="level weight"),
        CasadiParameter(name="w_q", value=0.01, unit="h2/m6", description="flow weight"),
    ]
    outputs: list[CasadiOutput] = [
        CasadiOutput(name="q_out", value=1.0, unit="m3/h", description="copy of q (coupling)"),
    ]


class TankPair(CasadiModel):
    config: TankPairConfig
    low, up, own_gamma, other_gamma = 0, 2, 0, 1

    def setup_system(self):
        self.h_low.ode = (-outflow(self.low, self.h_low) + outflow(self.up, self.h_up)
                          + GAMMA[self.own_gamma] * pumped(self.q))
        self.h_up.ode = -outflow(self.up, self.h_up) + (1 - GAMMA[self.other_gamma]) * pumped(self.q_other)
        self.q_out.alg = self.q
        self.constraints = []
        return self.w_h * (self.h_low - self.s) ** 2 + self.w_q * (self.q - self.q_s) ** 2


class Agent1Model(TankPair):
    """h1, h3, pump a: tank 3 is filled by pump b."""


class Agent2Model(TankPair):
    """h2, h4, pump b: tank 4 is filled by pump a."""

    low, up, own_gamma, other_gamma = 1, 3, 1, 0


class PlantConfig(CasadiModelConfig):
    inputs: list[CasadiInput] = [
        CasadiInput(name="qa", value=Q0[0], unit="m3/h"),
        CasadiInput(name="qb", value=Q0[1], unit="m3/h"),
    ]
    states: list[CasadiState] = [CasadiState(name=f"h{i + 1}", value=H0[i], unit="m") for i in range(4)]
    outputs: list[CasadiOutput] = [CasadiOutput(name=f"h{i + 1}_out", value=H0[i], unit="m")
                                   for i in range(4)]


class Plant(CasadiModel):
    config: PlantConfig

    def setup_system(self):
        ga, gb = GAMMA
        self.h1.ode = -outflow(0, self.h1) + outflow(2, self.h3) + ga * pumped(self.qa)
        self.h2.ode = -outflow(1, self.h2) + outflow(3, self.h4) + gb * pumped(self.qb)
        self.h3.ode = -outflow(2, self.h3) + (1 - gb) * pumped(self.qb)
        self.h4.ode = -outflow(3, self.h4) + (1 - ga) * pumped(self.qa)
        for i in range(4):
            getattr(self, f"h{i + 1}_out").alg = getattr(self, f"h{i + 1}")
        return 0


def admm_agent(agent: int, iterations: int, penalty: float, shooting: bool, results_dir: str | None) -> dict:
    """Agent 1 (h1, h3, qa) or 2 (h2, h4, qb): the example's ADMM module with our model."""
    own, other = ("qa", "qb") if agent == 1 else ("qb", "qa")
    low, up = (1, 3) if agent == 1 else (2, 4)
    k = agent - 1
    backend = {
        "type": "casadi_admm",
        "model": {"type": {"file": os.path.abspath(__file__), "class_name": f"Agent{agent}Model"}},
        "discretization_options": ({"method": "multiple_shooting"} if shooting
                                   else {"collocation_order": 2, "collocation_method": "legendre"}),
        "solver": {"name": "ipopt", "options": {"ipopt.print_level": 0}},
    }
    if results_dir is not None:
        backend.update(results_file=os.path.join(results_dir, f"agent{agent}.csv"),
                       overwrite_result_file=True)
    return {
        "id": f"agent{agent}",
        "modules": [
            {"module_id": "com", "type": "local_broadcast"},
            {
                "module_id": "admm_module",
                "type": "agentlib_mpc.admm_local",
                "optimization_backend": backend,
                "time_step": TS,
                "prediction_horizon": 5,
                "max_iterations": iterations,
                "penalty_factor": penalty,
                "parameters": [{"name": "w_h", "value": 1.0}, {"name": "w_q", "value": 0.01}],
                "inputs": [{"name": "s", "value": SETPOINT[k]},
                           {"name": "q_s", "value": steady_flows(*SETPOINT)[k]}],
                "controls": [{"name": "q", "alias": own, "value": Q0[k], "lb": 0.0, "ub": Q_MAX[k]}],
                "states": [
                    {"name": "h_low", "alias": f"h{low}", "value": H0[low - 1],
                     "lb": H_MIN[low - 1], "ub": H_MAX[low - 1]},
                    {"name": "h_up", "alias": f"h{up}", "value": H0[up - 1],
                     "lb": H_MIN[up - 1], "ub": H_MAX[up - 1]},
                ],
                "couplings": [
                    {"name": "q_out", "alias": f"{own}_coupling", "value": Q0[k]},
                    {"name": "q_other", "alias": f"{other}_coupling", "value": Q0[1 - k],
                     "lb": 0.0, "ub": Q_MAX[1 - k]},
                ],
            },
        ],
    }


def simulator_agent() -> dict:
    return {
        "id": "simulation",
        "modules": [
            {"module_id": "com", "type": "local_broadcast"},
            {
                "module_id": "simulator",
                "type": "simulator",
                "model": {"type": {"file": os.path.abspath(__file__), "class_name": "Plant"},
                          "states": [{"name": f"h{i + 1}", "value": H0[i]} for i in range(4)]},
                "t_sample_communication": TS,
                "t_sample_simulation": TS,
                "outputs": [{"name": f"h{i + 1}_out", "alias": f"h{i + 1}", "value": H0[i]}
                            for i in range(4)],
                "inputs": [{"name": "qa", "alias": "qa", "value": Q0[0]},
                           {"name": "qb", "alias": "qb", "value": Q0[1]}],
            },
        ],
    }


class Timer:
    """Wraps a bound method and records the wall time of each call."""

    def __init__(self, obj, name: str) -> None:
        self.calls: list[float] = []
        inner = getattr(obj, name)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.calls.append(time.perf_counter() - t0)

        setattr(obj, name, timed)

    def take(self) -> list[float]:
        out, self.calls = self.calls, []
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--penalty", type=float, default=10.0,
                    help="ADMM penalty factor (AgentLib's default 10, which its two-agent example keeps)")
    ap.add_argument("--multiple-shooting", action="store_true",
                    help="multiple shooting instead of collocation (the variant its coordinated "
                         "two-agent example has commented out)")
    ap.add_argument("--results-file", action="store_true",
                    help="write the backend's results CSV every iteration, as AgentLib's example does")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    # casadi 3.8 warns once about AgentLib's numpy calls on casadi values (legacy behaviour kept)
    warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
    from agentlib.utils.multi_agent_system import LocalMASAgency

    with tempfile.TemporaryDirectory() as tmp:
        results_dir = tmp if args.results_file else None
        configs = [admm_agent(1, args.iterations, args.penalty, args.multiple_shooting, results_dir),
                   admm_agent(2, args.iterations, args.penalty, args.multiple_shooting, results_dir),
                   simulator_agent()]
        t0 = time.perf_counter()
        mas = LocalMASAgency(agent_configs=configs, env={"rt": False, "t_sample": TS}, variable_logging=False)
        setup_s = time.perf_counter() - t0
        solves = [Timer(mas.get_agent(f"agent{a}").get_module("admm_module").optimization_backend, "solve")
                  for a in (1, 2)]
        sim = mas.get_agent("simulation").get_module("simulator")
        sim_timer = Timer(sim.model, "do_step")
        steps, nlp, nlp_counts, sim_s = [], [], [], []
        for k in range(args.steps):
            t0 = time.perf_counter()
            mas.env.run(until=(k + 1) * TS)
            steps.append(time.perf_counter() - t0)
            calls = [c for s in solves for c in s.take()]
            nlp.append(sum(calls))
            nlp_counts.append(len(calls))
            sim_s.append(sum(sim_timer.take()))
        levels = {f"h{i + 1}": round(float(sim.model.get(f"h{i + 1}").value), 3) for i in range(4)}
        mas.terminate_agents()

    tail = slice(1, None)
    med_step = statistics.median(steps[tail])
    iters = statistics.median(nlp_counts[tail]) / 2
    print(f"agentlib-mpc 1.1.1 (casadi {ca.__version__}), N = 5, ts = {TS} s, {args.steps} steps, "
          f"max_iterations {args.iterations}, penalty factor {args.penalty:g}, "
          f"{'multiple shooting' if args.multiple_shooting else 'collocation (order 2, Legendre)'}, "
          f"results file {'on' if args.results_file else 'off'}")
    print(f"set-up (agents, models, NLPs) {setup_s:.2f} s; first step {1e3 * steps[0]:.0f} ms")
    print(f"median per control step {1e3 * med_step:.1f} ms (min {1e3 * min(steps[tail]):.1f}, "
          f"max {1e3 * max(steps[tail]):.1f}); ADMM iterations per step {iters:g} "
          f"(NLP solves per step, both agents: {statistics.median(nlp_counts[tail]):g})")
    print(f"median per ADMM iteration {1e3 * med_step / iters:.2f} ms; of a step: local NLP solves "
          f"{1e3 * statistics.median(nlp[tail]):.1f} ms, "
          f"simulator {1e3 * statistics.median(sim_s[tail]):.1f} ms")
    print(f"levels at the end, m: {levels}")


if __name__ == "__main__":
    sys.exit(main())
