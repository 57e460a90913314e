"""The controller of M agents: the rounds of a scheme's algorithm box (`phase`, `batch`,
`serve`, `per_agent`), in one process, on threads, or across processes (`host`)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, ClassVar, Optional, TypeVar, Union, cast

import numpy as np

from ..._validate import FloatArray, Threads, positive_float, positive_int, thread_count
from ...batched import (
    AdmmGroup,
    SensitivityGroup,
    SerialGroup,
)
from ...comm import Bulk
from ...estimators import EstimatorBank
from ...shards import SERVICE_SHARD, Shard
from ..base import Controller, MpcTuning, PlantDesign
from .agents import DistributedAgent, EngineAgent, RemoteAgent
from .targets import TARGET_LAYER, TargetLayer
from .views import JointPolicy, decompose

T = TypeVar("T")


def _agent_of(item: Any) -> Any:
    """The agent of a phase's item (an agent, or a tuple whose first element is the agent)."""
    return item[0] if isinstance(item, tuple) else item


class DistributedController(Controller):
    """M agents over a partition; iterative schemes count their iterations.

    `threads=T` (T > 1, or True for one per core) runs the agents' parts of every phase on T
    threads: the local QPs on Rust threads for the schemes with an engine, the agents on a
    Python thread pool otherwise (the agents still share nothing but the channel; the QP solves
    release the GIL, so they overlap).

    In several processes (`transport`, after `host`): every process builds the controller and
    runs `compute`, but each round (`phase`, `batch`, `serve`, `each_agent`) runs only the
    process's own agents, and its results reach every process at the round's barrier. A
    scheme's `compute` must therefore reach its agents through these rounds only, and a message
    sent in a round is read in a later one (as with threads)."""

    agents: list[DistributedAgent]
    blocks_moves: ClassVar[bool] = False
    """Whether the scheme accepts a control horizon shorter than N."""
    offset_free: ClassVar[bool] = True
    placeable: ClassVar[bool] = True
    """Whether its agents can be hosted by several processes (`transport.RayAgents`)."""

    services: ClassVar[tuple[str, ...]] = ()
    """Channel participants besides the agents and the target layer."""

    @classmethod
    def placeable_on(cls, design: PlantDesign) -> bool:
        """Whether its agents can be hosted by several processes for `design`."""
        return cls.placeable

    joint_policy: ClassVar[JointPolicy] = "none"
    """Which joint rows the scheme holds (`views.JointPolicy`); it refuses the others."""
    has_engine: ClassVar[bool] = False
    """Whether the agents' iterations run in a Rust engine (`batched`, the attribute `group`)."""

    def __init__(self, design: PlantDesign, tuning: MpcTuning, threads: Threads = 1,
                 terminal: str = "local") -> None:
        """`terminal`: the agents' terminal weights. "local": each agent's own LQR cost-to-go of
        (A_ii, B_ii); "blocks": the P_ii blocks of the centralized LQR cost-to-go, no cross terms
        (each agent's cost stays local); "coupled": its blocks and the cross terms P_ij, shared
        so that the agents' costs add up to the centralized cost (the iterative schemes)."""
        if not self.blocks_moves and tuning.control_horizon not in (None, tuning.horizon):
            raise ValueError(f"control_horizon: {self.name} needs all N moves free "
                             f"(None or {tuning.horizon}), got {tuning.control_horizon}")
        if terminal not in ("local", "blocks", "coupled"):
            raise ValueError(f"terminal: expected 'local', 'blocks' or 'coupled', got {terminal!r}")
        if terminal == "local" and tuning.terminal == "structured":
            terminal = "blocks"  # the structured weight is the agents' own blocks, checked together
        self.terminal_weight = None if terminal == "local" else tuning.terminal_weight(design)
        self.views = decompose(design, tuning, self.name,
                               self.terminal_weight if terminal == "coupled" else None, self.joint_policy)
        super().__init__(design, tuning, agents=[v.name for v in self.views],
                         services=(TARGET_LAYER, *self.services))
        self.targets = TargetLayer(design, self.views, self.channel, self.offset_free)
        self.iterations: list[int] = []
        self.early_stops = 0
        self.void_rounds = 0
        """Rounds voided by a lost message and played again (the schemes that do so)."""
        self.threads = thread_count(threads)
        """The threads the agents' parts of a round run on (1: one after the other): their local
        QPs on Rust threads for the schemes with an engine (`group`), the agents on a Python
        thread pool otherwise."""
        self._pool = ThreadPoolExecutor(max_workers=min(len(self.views), self.threads)) \
            if self.threads > 1 and not self.has_engine else None
        self.shard: Optional[Shard] = None
        self._bank: Optional[tuple[EstimatorBank, dict[str, int]]] = None
        self._working: Optional[tuple[tuple[int, int, int], list[Any], list[bool]]] = None

    def host(self, shard: Shard) -> None:
        """Keeps the agents of `shard` in this process and routes the channel to the other
        shards' processes (`transport.ShardChannel`); the other agents become `RemoteAgent`s."""
        if self.threads > 1:
            raise ValueError("threads: a controller whose agents are in several processes runs "
                             f"on one thread each, got threads={self.threads}")
        channel = shard.channel_like(self.channel)
        channel.set_faults(self.channel.faults)
        agents: list[Any] = []
        for a in self.agents:
            if a.name in shard.hosted:
                a.channel = channel
                agents.append(a)
            else:
                agents.append(RemoteAgent(a.name, a.view))
        self.agents = cast(list[DistributedAgent], agents)
        self.targets.channel = channel
        self.channel = channel
        self.shard = shard
        self._bank = None  # rebuilt over the agents this process keeps

    def hosted(self) -> list[DistributedAgent]:
        """The agents this process runs (all of them in one process)."""
        if self.shard is None:
            return self.agents
        return [a for a in self.agents if a.name in self.shard.hosted]

    def close(self) -> None:
        """Stops the worker threads of a threaded controller (a no-op otherwise)."""
        pool = getattr(self, "_pool", None)  # absent if __init__ refused the configuration
        if pool is not None:
            pool.shutdown(wait=False)
            self._pool = None

    def __del__(self) -> None:
        self.close()

    def phase(self, work: Callable[[Any], T], agents: Optional[Iterable[Any]] = None) -> list[T]:
        """One communication round: every agent's part (in the pool when threaded), then a
        barrier. Agents in an outage take no part (an item may be an agent or a tuple whose
        first element is the agent)."""
        group = [item for item in (self.agents if agents is None else agents)
                 if not self.channel.down(_agent_of(item).name)]
        if self.shard is not None:
            homes = self.shard.homes
            return self.shard.round(lambda p: work(group[p]), [homes[_agent_of(item).name] for item in group])
        if self._pool is None or len(group) < 2:
            return [work(a) for a in group]
        return list(self._pool.map(work, group))

    def batch(self, work: Callable[[list[Any]], T]) -> list[T]:
        """One communication round done for a group of agents at once (a Rust engine's phase):
        `work` gets the working agents (not in an outage) of each group, in the partition's
        order, and returns the group's result. In one process there is one group, all agents;
        in several, a group per process (its shard), the results in the shards' order."""
        working = self.working()
        if self.shard is None:
            return [work(working)]
        return self.shard.round(lambda _: work(working), range(self.shard.count))

    def working(self) -> list[Any]:
        """This process's agents not in an outage at the current sample; found once per sample
        (a sample runs tens of rounds, and at M = 1000 each search cost ~0.2 ms)."""
        key = (self.channel.samples, id(self.channel), id(self.channel.faults))
        if self._working is None or self._working[0] != key:
            agents = [a for a in self.hosted() if not self.channel.down(a.name)]
            names = {a.name for a in agents}
            self._working = (key, agents, [a.name in names for a in self.agents])
        return self._working[1]

    def serve(self, work: Callable[[], None]) -> None:
        """A round of the channel's services (the target layer): `work` runs in the process that
        hosts them, then the barrier."""
        if self.shard is None:
            work()
        else:
            self.shard.round(lambda _: work(), [SERVICE_SHARD])

    def each_agent(self, value: Callable[[DistributedAgent], T]) -> list[T]:
        """`value(a)` of every agent, outage or not, in the partition's order, no messages sent:
        what the controller reads of its agents outside the phases (inputs held, counters)."""
        if self.shard is None:
            return [value(a) for a in self.agents]
        homes = self.shard.homes
        return self.shard.round(lambda p: value(self.agents[p]), [homes[a.name] for a in self.agents])

    group: Optional[Union[AdmmGroup, SensitivityGroup, SerialGroup]] = None
    """The engine of a scheme whose agents compute in Rust (`batched`), else None."""

    def mask(self, agents: Iterable[Any]) -> list[bool]:
        """The engine's mask of `agents`, in the partition's order."""
        if self._working is not None and agents is self._working[1]:
            return self._working[2]
        names = {a.name for a in agents}
        return [a.name in names for a in self.agents]

    def per_agent(self, work: Callable[[list[bool]], Sequence[T]]) -> list[T]:
        """An engine's step as a round: `work(mask)` runs on the mask of the group's working
        agents and returns a value for every agent of the partition (meaningful for the masked
        ones); each agent's value is taken from the group that ran it."""
        parts = self.batch(lambda agents: list(work(self.mask(agents))))
        if len(parts) == 1:
            return parts[0]
        return [parts[self.home(a.name)][k] for k, a in enumerate(self.agents)]

    def home(self, name: str) -> int:
        """The group (process) whose engine runs agent `name`: 0 in one process."""
        return 0 if self.shard is None else self.shard.homes[name]

    def start_group(self, agents: list[EngineAgent]) -> None:
        """Step 2 for an engine's agents: their sample, their peers' plans, the carried state
        shifted (or set up afresh)."""
        assert self.group is not None
        place = {a.name: k for k, a in enumerate(self.agents)}
        for a in agents:
            k, fresh = place[a.name], a.plan is None
            if fresh:
                self.group.reset(k)
            self.group.start(k, fresh, a.x_hat, a.d_hat, a.x_s, a.u_s, a.target_message)

    def finish_group(self, agents: list[EngineAgent]) -> None:
        """Every working agent takes its plan and book back from the engine."""
        assert self.group is not None
        place = {a.name: k for k, a in enumerate(self.agents)}
        for a in agents:
            k = place[a.name]
            a.take_back(self.group.plan(k), self.group.known(k))

    def begin_sample(self, y: FloatArray, setpoint: FloatArray) -> None:
        """Estimates, reports to the target layer, targets, and the peers' plans shifted. An
        agent back from an outage starts afresh (estimator restarted, plans from the targets)."""
        for a in self.hosted():
            down = self.channel.down(a.name)
            if a.was_down and not down:
                a.reset()
            a.was_down = down
        self.batch(lambda agents: self.measure(agents, y))
        self.serve(lambda: self.targets.publish(setpoint))
        targets = self.channel.collect_bulk("targets")
        self.phase(lambda a: (a.receive_targets(targets.get(a.name, {})), a.start_book()))

    def measure(self, agents: list[DistributedAgent], y: FloatArray) -> None:
        """The working agents' estimates from the plant's outputs y (each agent reads its own
        rows: one Rust call for the group, `EstimatorBank`) and their reports to the target
        layer, sent in one bulk (counted and exposed to faults message by message)."""
        bank, place = self._estimator_bank()
        estimates = bank.correct([place[a.name] for a in agents], y)
        reports = [(a, r) for a, (x, d) in zip(agents, estimates)
                   if (r := a.take_estimate(x, d)) is not None]
        if reports:
            index = self.channel.index
            self.channel.send_bulk("disturbance", Bulk.of([index[a.name] for a, _ in reports],
                                                          [index[TARGET_LAYER]] * len(reports),
                                                          [r for _, r in reports]))

    def _estimator_bank(self) -> tuple[EstimatorBank, dict[str, int]]:
        """The bank of this process's agents' estimators, built at the first sample (after
        `host`), and each agent's place in it."""
        if self._bank is None:
            hosted = self.hosted()
            self._bank = (EstimatorBank([a.estimator for a in hosted], [a.view.outputs for a in hosted],
                                        [a.view.local.y_op for a in hosted]),
                          {a.name: k for k, a in enumerate(hosted)})
        return self._bank

    @staticmethod
    def iteration_limits(max_iterations: int, tolerance: float) -> tuple[int, float]:
        return positive_int("max_iterations", max_iterations), positive_float("tolerance", tolerance)

    def problems(self) -> Sequence[Any]:
        if self.group is not None:
            return [self.group]
        return [p for a in self.hosted() for p in a.problems()]

    def reset(self) -> None:
        for a in self.hosted():
            a.reset()
        self.iterations = []
        self.early_stops = 0
        self.void_rounds = 0

    def apply(self) -> FloatArray:
        """Every working agent applies its u_i(0); returns the plant input (`held_inputs`)."""
        self.phase(lambda a: a.apply())
        return self.held_inputs()

    def held_inputs(self) -> FloatArray:
        """The plant input: each agent's last applied input (an agent in an outage holds its
        actuators there)."""
        u = np.empty(self.design.model.nu)
        for a, last in zip(self.agents, self.each_agent(lambda a: a.last_input)):
            u[a.view.inputs] = last
        return u

    def outage_now(self) -> bool:
        """Whether some agent (in any process) is in an outage at the current sample."""
        return bool(self.channel.faults.outages) and any(self.channel.down(a.name) for a in self.agents)

    def lost_since(self, count: int) -> bool:
        """Whether a message was lost since the channel's `lost_in_sample` was `count`: an agent
        waited in vain, and ends the sample's iterations at the round's barrier (counted)."""
        if self.channel.lost_in_sample > count:
            self.early_stops += 1
            return True
        return False

    def design_summary(self) -> dict[str, object]:
        """Each agent's disturbance model (`hdmpc.disturbance`: its kind and n_d)."""
        kinds = self.each_agent(lambda a: a.estimator.disturbance.summary())
        return {"disturbance": {a.name: k for a, k in zip(self.agents, kinds)}}

    def events(self) -> dict[str, int]:
        out = {"iterations_total": int(sum(self.iterations))} if self.iterative else {}
        if self.targets.unreachable:
            out["unreachable_setpoints"] = self.targets.unreachable
        if self.early_stops:
            out["iterations_ended_by_loss"] = self.early_stops
        if self.void_rounds:
            out["rounds_void_by_loss"] = self.void_rounds
        return out
