"""What every distributed scheme shares, for M agents on any coupling graph.

Agent i sees its part of the partitioned plant (spec eq. 3.2),

    x_i⁺ = A_ii x_i + B_ii u_i + Σ_{j ∈ in(i)} (A_ij x_j + B_ij u_j) + d_i,

with in(i) the agents whose state or input enters its dynamics (`models.CouplingGraph`). It holds
its local model, its own constraints and its in-neighbours' input limits, a local offset-free
estimator fed with its own applied input and what its in-neighbours applied and estimated, and its
share of the centralized cost (`LocalCost`). Everything else it learns about other agents comes
through the channel, from the agents it is coupled to: its in- and out-neighbours and the agents
its terminal weight couples it to (`LocalView.peers`).

Targets come from the layer above the agents (`TargetLayer`, the "hierarchical" of HD-MPC): the
agents report their disturbance estimates, the layer solves the plant's steady-state target
problem once per sample and sends each agent its own rows and its peers'. For two agents this
is the computation each agent used to repeat with its neighbour's estimate, and the same floats
per agent (d̂_i, sent once per sample).

A plan message from agent j to agent i carries what i's problem uses of j: j's inputs when
B_ij ≠ 0, j's states x_j,0..x_j,N−1 when A_ij ≠ 0 (x_j,0 is j's estimate), and j's predicted
terminal deviation x_jN − x_s,j when i's terminal weight couples them; schemes append their own
fields (a step, copies, residuals). `PlanCodec` is that layout, shared by sender and receiver.


The package, by concern: `views` (each agent's part of the design, `decompose`), `costs`
(predictions and the local share of the cost), `plans` (peers' plans and the message layout),
`targets` (the target layer), `agents` (the agent every scheme builds on), `controller` (the
rounds of M agents), `copying` (the copying QP of serial and ADMM).
"""

from __future__ import annotations

from .agents import DistributedAgent, EngineAgent, RemoteAgent, local_terminal_weight
from .controller import DistributedController
from .copying import CopyBlock, CopyingAgent, CopyingQp
from .costs import LocalCost, Prediction
from .plans import PeerPlan, PlanCodec, shift
from .targets import DENSE_TARGET_MAX_STATES, TARGET_LAYER, UNREACHABLE_TOL, SteadyTargetQp, TargetLayer
from .views import LocalView, Peer, decompose

__all__ = [
    "DENSE_TARGET_MAX_STATES",
    "TARGET_LAYER",
    "UNREACHABLE_TOL",
    "CopyBlock",
    "CopyingAgent",
    "CopyingQp",
    "DistributedAgent",
    "DistributedController",
    "EngineAgent",
    "LocalCost",
    "LocalView",
    "Peer",
    "PeerPlan",
    "PlanCodec",
    "Prediction",
    "RemoteAgent",
    "SteadyTargetQp",
    "TargetLayer",
    "decompose",
    "local_terminal_weight",
    "shift",
]
