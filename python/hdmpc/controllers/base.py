"""What every controller shares: the plant design it is given, its tuning, and its report.

A controller maps a measurement y (absolute units) and set-points s of the tracked outputs to
an input u (absolute units). Internally models are in deviation from the operating point.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import ClassVar, Optional, Protocol

import numpy as np

from .._validate import FloatArray, as_matrix, as_vector, positive_float, positive_int
from ..comm import Channel, Faults, per_agent_sample
from ..disturbance import (
    DISTURBANCE_CHOICES,
    DisturbanceModel,
    DisturbanceSetting,
    choice_for,
    choose_disturbance,
)
from ..models import JointConstraint, LinearModel, NonlinearModel, PartitionedModel, dare, structured_terminal
from ..mpc import ConicProgram, Form, MpcProblem, SolveCounters, SolverKind


@dataclass(frozen=True)
class JointRows:
    """The rows of a design's joint constraints, stacked: gx x + gu u ≤ limit (absolute units),
    with the index of each row's constraint in `PlantDesign.joint` and whether it is hard (on
    the inputs alone)."""

    gx: FloatArray
    gu: FloatArray
    limit: FloatArray
    constraint: np.ndarray
    hard: np.ndarray

    def __len__(self) -> int:
        return int(self.limit.size)

    def name(self, row: int) -> str:
        """How errors name a stacked row: its constraint and its row in it."""
        k = int(self.constraint[row])
        return f"joint[{k}] row {row - int(np.flatnonzero(self.constraint == k)[0])}"


def stack_joint(joint: Sequence[JointConstraint], nx: int, nu: int) -> JointRows:
    """The rows of `joint` stacked, each constraint checked (`JointConstraint.rows`; errors
    name it as joint[k])."""
    if isinstance(joint, JointConstraint) or not isinstance(joint, Sequence):
        raise TypeError(f"joint: expected a sequence of JointConstraint, got {type(joint).__name__}")
    parts = []
    for k, jc in enumerate(joint):
        if not isinstance(jc, JointConstraint):
            raise TypeError(f"joint[{k}]: expected a JointConstraint, got {type(jc).__name__}")
        try:
            parts.append(jc.rows(nx, nu))
        except ValueError as exc:
            raise ValueError(f"joint[{k}]: {exc}") from None
    if not parts:
        return JointRows(np.zeros((0, nx)), np.zeros((0, nu)), np.zeros(0), np.zeros(0, dtype=np.int64),
                         np.zeros(0, dtype=bool))
    return JointRows(np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts]),
                     np.concatenate([p[2] for p in parts]),
                     np.concatenate([np.full(len(p[2]), k) for k, p in enumerate(parts)]),
                     np.concatenate([~p[0].any(axis=1) for p in parts]))


def _least_over_box(gu: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """min over lo ≤ u ≤ hi of each row of gu u (−inf where an unbounded side lets it fall)."""
    with np.errstate(invalid="ignore"):
        return np.where(gu > 0, gu * lo, np.where(gu < 0, gu * hi, 0.0)).sum(axis=1)


@dataclass(frozen=True)
class PlantDesign:
    """The plant as a controller designer sees it.

    `model` is discrete and in deviation variables x − x_op, u − u_op, y − C x_op. Bounds are
    absolute (the four-tank: levels in m, flows in m³/h). `tracked` (n_t × n_x) selects the
    outputs that follow set-points (the four-tank: h1, h2).

    `model` may also be a `NonlinearModel` in absolute units: (x_op, u_op) must then be an
    equilibrium of it (ValueError naming the residual otherwise), `model` becomes its
    linearisation there (`NonlinearModel.linearize`), on which every linear scheme runs, and the
    nonlinear model is kept in `nonlinear` for the nonlinear schemes.
    """

    model: LinearModel
    x_op: FloatArray
    u_op: FloatArray
    x_min: FloatArray
    x_max: FloatArray
    u_min: FloatArray
    u_max: FloatArray
    tracked: FloatArray
    partition: Optional[PartitionedModel] = None
    nonlinear: Optional[NonlinearModel] = None
    """The nonlinear model `model` linearises (None: the design was given a linear one)."""
    joint: tuple[JointConstraint, ...] = ()
    """Constraints gx x_k + gu u_k ≤ limit over the whole plant (`models.JointConstraint`)."""
    joint_rows: JointRows = field(init=False, repr=False, compare=False)
    """`joint`'s rows stacked and checked."""

    def __post_init__(self) -> None:
        if isinstance(self.model, NonlinearModel):
            self._linearise(self.model)
        elif self.partition is not None and not self.partition.linear:
            raise ValueError("partition: a PartitionedModel of a NonlinearModel needs that model as the "
                             "design's `model` (the design linearises both)")
        nx, nu = self.model.nx, self.model.nu
        for name, n in (("x_op", nx), ("u_op", nu)):
            object.__setattr__(self, name, as_vector(name, getattr(self, name), n))
        for name, n in (("x_min", nx), ("x_max", nx), ("u_min", nu), ("u_max", nu)):
            object.__setattr__(self, name, as_vector(name, getattr(self, name), n, allow_inf=True))
        object.__setattr__(self, "tracked", as_matrix("tracked", self.tracked, cols=nx))
        object.__setattr__(self, "joint", tuple(self.joint))
        object.__setattr__(self, "joint_rows", self._stack_joint())

    def _stack_joint(self) -> JointRows:
        """The joint constraints' rows, checked: shapes, finite entries, no all-zero row, and
        hard rows that inputs inside the limits satisfy, one by one and together."""
        rows = stack_joint(self.joint, self.model.nx, self.model.nu)
        least = _least_over_box(rows.gu, self.u_min, self.u_max)
        for r in np.flatnonzero(rows.hard & (least > rows.limit)):
            raise ValueError(f"{rows.name(int(r))}: no input inside the limits u_min..u_max satisfies it "
                             f"(gu u ≥ {least[r]:.6g} over the input box, limit {rows.limit[r]:.6g})")
        if rows.hard.sum() > 1 and not _inputs_exist(rows.gu[rows.hard], rows.limit[rows.hard],
                                                     self.u_min, self.u_max):
            names = sorted({f"joint[{int(k)}]" for k in rows.constraint[rows.hard]})
            raise ValueError(f"{', '.join(names)}: the rows on inputs alone admit no input inside the "
                             f"limits u_min..u_max together")
        return rows

    def joint_deviation(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The joint rows in the model's deviation variables: gx dx + gu du ≤ limit − gx x_op −
        gu u_op."""
        r = self.joint_rows
        return r.gx, r.gu, r.limit - r.gx @ self.x_op - r.gu @ self.u_op

    @cached_property
    def joint_agents(self) -> list[tuple[int, ...]]:
        """For each joint row, the indices of the agents whose states or inputs it touches."""
        if self.partition is None:
            raise ValueError("partition: this design has no partition into agents")
        owners = self.partition.owners
        r = self.joint_rows
        return [tuple(np.union1d(owners["states"][np.flatnonzero(r.gx[k])],
                                 owners["inputs"][np.flatnonzero(r.gu[k])]).tolist()) for k in range(len(r))]

    @property
    def shared_rows(self) -> list[int]:
        """The truly joint rows: those touching two agents or more."""
        return [k for k, agents in enumerate(self.joint_agents) if len(agents) > 1]

    def local_rows(self, agent: str) -> list[int]:
        """The joint rows that touch `agent` alone: its local constraints."""
        assert self.partition is not None
        i = self.partition.subsystems.index(self.partition.subsystem(agent))
        return [k for k, agents in enumerate(self.joint_agents) if agents == (i,)]

    def _linearise(self, model: NonlinearModel) -> None:
        if self.nonlinear is not None:
            raise ValueError("nonlinear: give a NonlinearModel as `model`, not both")
        x_op, u_op = as_vector("x_op", self.x_op, model.nx), as_vector("u_op", self.u_op, model.nu)
        model.check_equilibrium(x_op, u_op)
        object.__setattr__(self, "nonlinear", model)
        linear = model.linearize(x_op, u_op)
        object.__setattr__(self, "model", linear)
        part = self.partition
        if part is not None and not part.linear:
            if part.model is not model:
                raise ValueError("partition: its NonlinearModel is not the design's `model` (expected "
                                 "PartitionedModel(model, subsystems) of the same object)")
            x_box = (as_vector("x_min", self.x_min, model.nx, allow_inf=True),
                     as_vector("x_max", self.x_max, model.nx, allow_inf=True))
            u_box = (as_vector("u_min", self.u_min, model.nu, allow_inf=True),
                     as_vector("u_max", self.u_max, model.nu, allow_inf=True))
            object.__setattr__(self, "partition", part.linearized(linear, x_box, u_box, x_op, u_op))

    @property
    def y_op(self) -> FloatArray:
        return self.model.c @ self.x_op

    def deviation_bounds(self) -> tuple[tuple[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]:
        x = (self.x_min - self.x_op, self.x_max - self.x_op)
        return x, (self.u_min - self.u_op, self.u_max - self.u_op)

    def local(self, agent: str, inputs: Optional[Sequence[int]] = None) -> PlantDesign:
        """The design an agent of the partition sees: its own states, outputs and the tracked
        outputs that are its own states, and the inputs `inputs` (default: the partition's for
        that agent, e.g. a different pairing); the couplings are dropped."""
        if self.partition is None:
            raise ValueError("partition: this design has no partition into agents")
        sub = self.partition.subsystem(agent)
        xs = list(sub.states)
        us = list(sub.inputs if inputs is None else inputs)
        own = self.partition.local_model(agent)
        model = own if inputs is None else LinearModel(own.a, self.model.b[np.ix_(xs, us)], own.c, own.ts_s)
        rows = self.tracked_rows(agent)
        return PlantDesign(
            model=model,
            x_op=self.x_op[xs],
            u_op=self.u_op[us],
            x_min=self.x_min[xs],
            x_max=self.x_max[xs],
            u_min=self.u_min[us],
            u_max=self.u_max[us],
            tracked=self.tracked[np.ix_(rows, xs)],
            joint=self._joint_within(xs, us),
        )

    def _joint_within(self, xs: list[int], us: list[int]) -> tuple[JointConstraint, ...]:
        """The joint rows whose states and inputs all lie in (xs, us), as one constraint on
        those variables (none if no row does)."""
        keep = self.rows_within(xs, us)
        if not keep:
            return ()
        r = self.joint_rows
        return (JointConstraint(r.gx[np.ix_(keep, xs)], r.gu[np.ix_(keep, us)], r.limit[keep]),)

    def rows_within(self, xs: Sequence[int], us: Sequence[int]) -> list[int]:
        """The joint rows whose states and inputs all lie in (xs, us)."""
        r = self.joint_rows
        outside_x = np.setdiff1d(np.arange(self.model.nx), xs)
        outside_u = np.setdiff1d(np.arange(self.model.nu), us)
        return np.flatnonzero(~(r.gx[:, outside_x].any(axis=1) | r.gu[:, outside_u].any(axis=1))).tolist()

    def tracked_rows(self, agent: str) -> list[int]:
        """Indices of the set-points that belong to `agent`."""
        if self.partition is None:
            raise ValueError("partition: this design has no partition into agents")
        return self._tracked_by_agent.get(agent, [])

    @cached_property
    def tracked_owners(self) -> list[list[int]]:
        """For each tracked output, the indices of the agents whose states it reads."""
        if self.partition is None:
            raise ValueError("partition: this design has no partition into agents")
        owner = self.partition.owners["states"]
        return [np.unique(owner[np.flatnonzero(h)]).tolist() for h in self.tracked]

    @cached_property
    def _tracked_by_agent(self) -> dict[str, list[int]]:
        """The set-points of each agent: the rows of `tracked` on its states alone."""
        assert self.partition is not None
        out: dict[str, list[int]] = {}
        for row, agents in enumerate(self.tracked_owners):
            if len(agents) == 1:
                out.setdefault(self.partition.subsystems[agents[0]].name, []).append(row)
        return out


def _inputs_exist(gu: FloatArray, limit: FloatArray, lo: FloatArray, hi: FloatArray) -> bool:
    """Whether some lo ≤ u ≤ hi satisfies gu u ≤ limit (an LP in Clarabel, zero objective)."""
    nu = gu.shape[1]
    up, down = np.isfinite(hi), np.isfinite(lo)
    box = [(np.eye(nu)[up], hi[up]), (-np.eye(nu)[down], -lo[down])]
    a = np.vstack([gu] + [m for m, _ in box])
    b = np.concatenate([limit] + [v for _, v in box])
    return ConicProgram(np.zeros((nu, nu)), np.zeros(nu), a, b, [("nonneg", len(b))]).solve().solved


ACTIVE_SET_MAX_VARIABLES = 350
"""Largest condensed QP given to the dense active-set solver (the Rust core's measured crossover
with the Riccati method, `AUTO_ACTIVE_SET_MAX_VARIABLES`; benches/README.md)."""


TERMINAL_WEIGHTS = ("global-lqr", "local-lqr", "structured")


def _check_disturbance_choice(name: str, d: object) -> None:
    if isinstance(d, str) and d not in DISTURBANCE_CHOICES:
        raise ValueError(f"{name}: expected one of {', '.join(DISTURBANCE_CHOICES)} or a pair "
                         f"(B_d, C_d), got {d!r}")
    if not isinstance(d, (str, tuple)) or (isinstance(d, tuple) and len(d) != 2):
        raise TypeError(f"{name}: expected one of {', '.join(DISTURBANCE_CHOICES)} or a pair "
                        f"(B_d, C_d), got {type(d).__name__}")


@dataclass(frozen=True)
class MpcTuning:
    """Weights and solver choices. Defaults mirror the benchmark index J (notes: controllers.md):
    Q = Hᵀ H on the tracked outputs, R = 0.01 I; the paper's own tuning is not public."""

    horizon: int = 5
    control_horizon: Optional[int] = None
    """Free input moves N_c ≤ N (u_k = u_{N_c−1} for k ≥ N_c); None: N (no blocking)."""
    q: Optional[FloatArray] = None
    """State weight (n_x × n_x); default Hᵀ H."""
    r_scale: float = 0.01
    """R = r_scale · I, in 1/(m³/h)² relative to the level weight."""
    offset_weight: float = 100.0
    """Tracking MPC: T = offset_weight · H P Hᵀ on ‖H x_s − y_t‖² (Limon et al. 2008 take
    T = 100 P; P is the LQR cost-to-go)."""
    form: str = "auto"
    """"auto": condensed while the inputs over the horizon number ≤ 350 (the dense active-set
    solver's range), sparse beyond (the Riccati method's and Clarabel's banded KKT); or
    "condensed" / "sparse". With `solver="auto"` the Rust core picks the form as well."""
    solver: SolverKind = "auto"
    """"auto": the dense active-set solver where the condensed Hessian is positive definite and
    small, the Riccati interior-point method on long sparse regulation QPs, Clarabel elsewhere
    (measured per problem, benches/README.md)."""
    iterative_refinement: bool = True
    """Clarabel's KKT refinement (off: ~40 % faster Clarabel solves here)."""
    terminal: str = "global-lqr"
    """Terminal weight P: "global-lqr", "local-lqr" or "structured" (see `terminal_weight`)."""
    soft_penalty: float = 1e4
    """Linear (exact) penalty on the state-bound slack, per m."""
    state_noise: float = 1e-8
    """Estimator: process noise variance on x, m²."""
    disturbance_noise: float = 1e-6
    """Estimator: random-walk variance of the disturbance, m² per sample."""
    measurement_noise: float = 1e-6
    """Estimator: measurement noise variance, m²."""
    disturbance: DisturbanceSetting = "auto"
    """Offset-free estimators' disturbance model: "auto" (the first of "state", "output", "input"
    that is detectable and removes offsets in the tracked outputs), one of those, or an explicit
    pair (B_d, C_d); or, for the decentralized and distributed controllers, a mapping from agent
    names to such choices (each pair sized for its agent's states and outputs; agents not named
    take "auto"); see `hdmpc.disturbance`."""

    def __post_init__(self) -> None:
        if self.form not in ("auto", "condensed", "sparse"):
            raise ValueError(f"form: expected 'auto', 'condensed' or 'sparse', got {self.form!r}")
        if self.terminal not in TERMINAL_WEIGHTS:
            raise ValueError(f"terminal: expected one of {', '.join(TERMINAL_WEIGHTS)}, "
                             f"got {self.terminal!r}")
        positive_int("horizon", self.horizon)
        positive_float("r_scale", self.r_scale)
        positive_float("offset_weight", self.offset_weight)
        for name in ("state_noise", "disturbance_noise", "measurement_noise"):
            positive_float(name, getattr(self, name))
        d = self.disturbance
        if isinstance(d, Mapping):
            for agent, choice in d.items():
                _check_disturbance_choice(f"disturbance[{agent!r}]", choice)
        else:
            _check_disturbance_choice("disturbance", d)

    def for_sensor_noise(self, sigma: float) -> MpcTuning:
        """This tuning with the estimators set for white sensor noise of standard deviation
        `sigma` (model units, the four-tank: m): V = σ², and the disturbance variance scaled by
        the inverse, W_d = W_d · V_this / σ², which keeps √(W_d V), the steady variance of the
        disturbance estimate's noise for a random walk seen through white noise, at this
        tuning's level (the defaults: 1e-6 m², 1e-6 m²; σ = 5 mm gives V = 2.5e-5 m²,
        W_d = 4e-8 m²). Measured on the four-tank (σ = 5 mm, 5 % mismatch, 10 seeds, the
        regulation MPC): J 38.66 with W_d = V, 23.55 with W_d kept at 1e-6, 21.13 with this
        rule, 20.94 at 1e-8 (nominal 20.45)."""
        v = positive_float("sigma", sigma) ** 2
        return replace(self, measurement_noise=v,
                       disturbance_noise=self.disturbance_noise * self.measurement_noise / v)

    @property
    def noise(self) -> tuple[float, float, float]:
        """The estimators' variances (state, disturbance, measurement), model units squared."""
        return (self.state_noise, self.disturbance_noise, self.measurement_noise)

    def disturbance_model(self, design: PlantDesign, offset_free: bool = True,
                          agent: Optional[str] = None) -> DisturbanceModel:
        """The estimator's disturbance model for `design` (an agent's, named `agent` in errors,
        or the whole plant's): `disturbance.choose_disturbance` with this tuning's weights."""
        q, r = self.weights(design)
        return choose_disturbance(design.model, design.tracked, choice_for(self.disturbance, agent), agent,
                                  offset_free, q, r, self.noise)

    def weights(self, design: PlantDesign) -> tuple[FloatArray, FloatArray]:
        nx, nu = design.model.nx, design.model.nu
        q = design.tracked.T @ design.tracked if self.q is None else as_matrix("q", self.q, nx, nx)
        return q, self.r_scale * np.eye(nu)

    def form_for(self, n_inputs: int) -> Form:
        """The QP form for a problem with `n_inputs` inputs per step (resolves "auto")."""
        if self.form != "auto":
            return self.form  # type: ignore[return-value]
        moves = self.control_horizon or self.horizon
        return "condensed" if moves * n_inputs <= ACTIVE_SET_MAX_VARIABLES else "sparse"

    def terminal_weight(self, design: PlantDesign) -> FloatArray:
        """P. "global-lqr" (default, or without a partition): the LQR cost-to-go of the whole
        (A, B, Q, R); the iterative distributed schemes split it exactly (`LocalCost`).
        "local-lqr": block-diagonal, each agent's own LQR cost-to-go of (A_ii, B_ii, Q_ii, R_ii):
        what agents without any exchange would use (measured: J 34.4 instead of 20.4 for the
        centralized regulation MPC, N = 5). "structured": block-diagonal with a checked decrease
        condition for the whole plant, built agent by agent (`models.structured_terminal`): the
        terminal weight of large plants, where a centralized Riccati equation is out of reach."""
        q, r = self.weights(design)
        part = design.partition
        if self.terminal == "global-lqr" or part is None:
            return dare(design.model.a, design.model.b, q, r)
        if self.terminal == "structured":
            return structured_terminal(part, q, r).p
        p = np.zeros_like(q)
        for sub in part.subsystems:
            xs, us = list(sub.states), list(sub.inputs)
            local = part.local_model(sub.name)
            p[np.ix_(xs, xs)] = dare(local.a, local.b, q[np.ix_(xs, xs)], r[np.ix_(us, us)])
        return p

    def problem(self, design: PlantDesign, r_extra: Optional[FloatArray] = None,
                **kwargs: object) -> MpcProblem:
        """The MPC QP of `design` with this tuning; `r_extra` (n_u, n_u) added to R: a scheme's
        own quadratic term on the inputs at every stage (not in the terminal weight)."""
        q, r = self.weights(design)
        if r_extra is not None:
            r = r + as_matrix("r_extra", r_extra, design.model.nu, design.model.nu)
        if "p" not in kwargs:  # not setdefault: it would solve a DARE the caller does not need
            kwargs["p"] = self.terminal_weight(design)
        x_bounds, u_bounds = design.deviation_bounds()
        if design.joint and "stage" not in kwargs:
            kwargs["stage"] = design.joint_deviation()
        return MpcProblem(
            design.model, self.horizon, q, r, x_bounds, u_bounds,
            form=self.form_for(design.model.nu), soft_penalty=self.soft_penalty,
            iterative_refinement=self.iterative_refinement, solver=self.solver,
            control_horizon=self.control_horizon,
            **kwargs,  # type: ignore[arg-type]
        )


@dataclass(frozen=True)
class ControllerReport:
    """Computation and communication of one run, measured."""

    samples: int
    qps_per_step: float
    qp_variables: int
    qp_constraints: int
    solver_time_s: float
    solver_iterations_per_qp: float
    """Interior-point iterations (Clarabel) or constraint additions and drops (active set)."""
    fallbacks: int
    soft_violations: int
    floats: float
    """Floats sent per agent per sample, mean over the run."""
    transmissions: float
    """Messages sent per agent per sample, mean over the run."""
    solvers: list[str] = field(default_factory=list)
    events: dict[str, int] = field(default_factory=dict)
    messages_sent: int = 0
    """Messages agents and the target layer sent over the run (lost ones included)."""
    messages_lost: int = 0
    outage_samples: int = 0
    """Agent-samples spent in an outage."""
    """Controller-specific counted events (e.g. targets outside the constraints)."""


class Accounted(Protocol):
    """Anything that solves QPs for a controller and counts what it did."""

    @property
    def counters(self) -> SolveCounters: ...

    @property
    def n_variables(self) -> int: ...

    @property
    def n_constraints(self) -> int: ...

    @property
    def solver_name(self) -> str: ...


@dataclass(frozen=True)
class Tally:
    """What a run's QPs and channel counted, as totals: the parts of a `ControllerReport` that
    add up over the processes hosting a controller's agents (`transport`)."""

    solves: int
    iterations: int
    solver_time_s: float
    fallbacks: int
    soft_violations: int
    qp_variables: int
    qp_constraints: int
    solvers: frozenset[str]
    floats: int
    """Floats the agents sent over the run."""
    transmissions: int
    messages_sent: int
    messages_lost: int
    outage_samples: int
    channel_samples: int
    """Samples the channel closed (what the per-agent means divide by)."""

    @classmethod
    def of(cls, problems: Sequence[Accounted], channel: Channel) -> Tally:
        return cls(
            solves=sum(p.counters.solves for p in problems),
            iterations=sum(p.counters.iterations for p in problems),
            solver_time_s=sum(p.counters.solver_time_s for p in problems),
            fallbacks=sum(p.counters.fallbacks for p in problems),
            soft_violations=sum(p.counters.soft_violations for p in problems),
            qp_variables=max((p.n_variables for p in problems), default=0),
            qp_constraints=max((p.n_constraints for p in problems), default=0),
            solvers=frozenset(p.solver_name for p in problems),
            floats=channel.floats_total,
            transmissions=channel.transmissions_total,
            messages_sent=channel.messages_sent,
            messages_lost=channel.messages_lost,
            outage_samples=channel.outage_samples,
            channel_samples=channel.samples,
        )

    def report(self, samples: int, agents: int, events: dict[str, int]) -> ControllerReport:
        return ControllerReport(
            samples=samples,
            qps_per_step=self.solves / max(1, samples),
            qp_variables=self.qp_variables,
            qp_constraints=self.qp_constraints,
            solver_time_s=self.solver_time_s,
            solver_iterations_per_qp=self.iterations / max(1, self.solves),
            fallbacks=self.fallbacks,
            soft_violations=self.soft_violations,
            floats=per_agent_sample(self.floats, self.channel_samples, agents),
            transmissions=per_agent_sample(self.transmissions, self.channel_samples, agents),
            solvers=sorted(self.solvers),
            events=events,
            messages_sent=self.messages_sent,
            messages_lost=self.messages_lost,
            outage_samples=self.outage_samples,
        )


def account(problems: Sequence[Accounted], samples: int, channel: Channel,
            events: dict[str, int]) -> ControllerReport:
    """The computation (from the QPs' counters) and communication (from the channel) of a run."""
    return Tally.of(problems, channel).report(samples, len(channel.agents), events)


class Controller(ABC):
    """Base of the benchmark controllers; subclasses implement `step` like their paper's box."""

    name: ClassVar[str]
    default_horizon: ClassVar[int] = 5
    """N used when the caller does not set one (spec Table 2.2's column N)."""
    default_control_horizon: ClassVar[Optional[int]] = None
    """Free input moves N_c when the caller does not set them (None: all N)."""
    iterative: ClassVar[bool] = False
    """Whether the constructor takes `max_iterations` (the iterative distributed schemes)."""
    needs_nonlinear_model: ClassVar[bool] = False
    """Whether the controller needs the design's `nonlinear` model (the nonlinear MPCs)."""
    dynamic_coupling: ClassVar[bool] = True
    """Whether it runs on plants whose agents are coupled through their dynamics (the
    four-tank): the rows of `hdmpc fourtank` by default."""

    @classmethod
    def runs_on(cls, design: PlantDesign) -> bool:
        """Whether the controller applies to `design` (the default rows of `compare`): a
        nonlinear model where it needs one, no dynamic coupling where it cannot take it."""
        if cls.needs_nonlinear_model and design.nonlinear is None:
            return False
        coupled = design.partition is not None and bool(design.partition.graph.links)
        return cls.dynamic_coupling or not coupled

    @classmethod
    def default_tuning(cls, horizon: Optional[int] = None) -> MpcTuning:
        """The benchmark tuning at N = `horizon` (default: the controller's), with the
        controller's control horizon capped at N."""
        n = horizon or cls.default_horizon
        nc = cls.default_control_horizon
        return MpcTuning(horizon=n, control_horizon=None if nc is None else min(nc, n))

    def __init__(self, design: PlantDesign, tuning: MpcTuning, agents: Sequence[str],
                 services: Sequence[str] = ()) -> None:
        self.design = design
        self.tuning = tuning
        self.channel = Channel(agents, services, ts_s=design.model.ts_s or 1.0)
        self.samples = 0

    @abstractmethod
    def problems(self) -> Sequence[Accounted]:
        """Every QP the controller solves, for accounting."""

    @abstractmethod
    def reset(self) -> None:
        """Forget all state (estimates, previous plans)."""

    @abstractmethod
    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        """One sample of the algorithm: absolute measurement and set-points → absolute input."""

    def step(self, y: object, setpoint: object) -> FloatArray:
        """Validates, runs one sample, and closes the sample on the channel."""
        y_ = as_vector("y", y, self.design.model.ny)
        s_ = as_vector("setpoint", setpoint, self.design.tracked.shape[0])
        u = self.compute(y_, s_)
        self.channel.end_sample()
        self.samples += 1
        return u

    def close(self) -> None:  # noqa: B027 (a hook: most controllers start nothing)
        """Releases what the controller started (threads, actors); nothing by default."""

    def set_faults(self, faults: Faults) -> None:
        """Message loss and agent outages on this controller's channel (`comm.Faults`); a
        controller without a channel between agents has nothing to lose."""
        self.channel.set_faults(faults)

    def report(self) -> ControllerReport:
        return account(self.problems(), self.samples, self.channel, self.events())

    def events(self) -> dict[str, int]:
        """Counted events beyond fallbacks and soft-constraint use; none by default."""
        return {}

    def design_summary(self) -> dict[str, object]:
        """What the controller chose off-line that a reader of the results should see (e.g. a
        terminal set's size, a pairing); JSON-serialisable, empty by default."""
        return {}
