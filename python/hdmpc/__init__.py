"""hdmpc: hierarchical and distributed model predictive control of large-scale linear systems.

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
    "Subsystem",
    "__version__",
    "dare",
    "discretize_zoh",
    "dlqr",
    "expm",
    "fourtank_partition",
    "steady_state_target",
]
