"""hdmpc: hierarchical and distributed model predictive control of large-scale linear and nonlinear
systems.

Numerics run in the Rust extension `hdmpc._core`; this package holds configuration, the
controllers' logic, the benchmarks and result analysis.
"""

from __future__ import annotations

from ._core import __version__
from .comm import Channel, Message
from .controllers import CONTROLLERS, Controller, ControllerReport, MpcTuning, PlantDesign
from .estimators import KalmanFilter, OffsetFreeEstimator
from .models import (
    LinearModel,
    PartitionedModel,
    Subsystem,
    dare,
    discretize_zoh,
    dlqr,
    expm,
    steady_state_target,
)
from .mpc import MpcProblem, Plan
from .plants import FourTank, FourTankParams, fourtank_partition
from .simulate import SimulationResult, compare, format_table, simulate

__all__ = [
    "CONTROLLERS",
    "Channel",
    "Controller",
    "ControllerReport",
    "FourTank",
    "FourTankParams",
    "KalmanFilter",
    "LinearModel",
    "Message",
    "MpcProblem",
    "MpcTuning",
    "OffsetFreeEstimator",
    "PartitionedModel",
    "Plan",
    "PlantDesign",
    "SimulationResult",
    "Subsystem",
    "__version__",
    "compare",
    "dare",
    "discretize_zoh",
    "dlqr",
    "expm",
    "format_table",
    "fourtank_partition",
    "simulate",
    "steady_state_target",
]
