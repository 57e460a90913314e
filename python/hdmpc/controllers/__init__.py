"""The benchmark controllers, by their command-line names."""

from __future__ import annotations

from .admm import Admm
from .admm_nmpc import AdmmNmpc
from .bargaining import BargainingGame
from .base import Controller, ControllerReport, MpcTuning, PlantDesign
from .centralized_nmpc import CentralizedNmpc
from .centralized_regulation import CentralizedRegulation
from .centralized_tracking import CentralizedTracking
from .cooperative_game import CooperativeGame
from .decentralized import Decentralized
from .dpc import DpcController, DpcDesign, DpcTuning
from .dual_decomposition import DualDecomposition
from .sd_dmpc import SensitivityDrivenDmpc, SensitivityDrivenDmpcKf
from .serial import SerialDmpc

CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c
    for c in (
        CentralizedTracking,
        CentralizedRegulation,
        Decentralized,
        CooperativeGame,
        SensitivityDrivenDmpc,
        SensitivityDrivenDmpcKf,
        BargainingGame,
        SerialDmpc,
        Admm,
        CentralizedNmpc,
        AdmmNmpc,
        DualDecomposition,
    )
}
"""Controller classes by CLI name, in the order of Table 2.2 (then ADMM and the nonlinear MPCs,
which the spec does not have). DPC (chapter 3, `hdmpc trucks`) is
not among them: it is designed from sets and an output-feedback partition, not a `PlantDesign`."""

__all__ = [
    "CONTROLLERS",
    "Admm",
    "AdmmNmpc",
    "BargainingGame",
    "CentralizedNmpc",
    "CentralizedRegulation",
    "CentralizedTracking",
    "Controller",
    "ControllerReport",
    "CooperativeGame",
    "Decentralized",
    "DpcController",
    "DpcDesign",
    "DpcTuning",
    "DualDecomposition",
    "MpcTuning",
    "PlantDesign",
    "SensitivityDrivenDmpc",
    "SensitivityDrivenDmpcKf",
    "SerialDmpc",
]
