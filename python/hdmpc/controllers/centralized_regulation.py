"""Centralized standard MPC for regulation, offset-free (spec section 2.2, row 2 of Table 2.2).

Per sample (Maeder & Morari, CDC 2007):

1. (x̂, d̂) ← steady-state Kalman filter on x⁺ = A x + B u + B_d d, d⁺ = d, y = C x + C_d d
   (the tuning's disturbance model, `hdmpc.disturbance`; the four-tank's: B_d = I, C_d = 0)
2. (x_s, u_s) ← x_s = A x_s + B u_s + B_d d̂,  H x_s = s − T C_d d̂   (square here; least
   squares otherwise)
3. plan ← argmin Σ ‖x_k − x_s‖²_Q + ‖u_k − u_s‖²_R + ‖x_N − x_s‖²_P  s.t. x⁺ = A x + B u + B_d d̂,
   pump limits, softened level limits
4. apply u_0 (the shifted previous plan if the QP fails, counted)

The whole sample is one call into the Rust core (`mpc.OffsetFreeRegulator`), and a whole run
can stay there (`simulate`): this controller is the speed reference of the benchmark, so its
loop is kept free of Python overhead. The QP is the one `MpcTuning.problem` describes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

from .._validate import FloatArray
from ..mpc import OffsetFreeRegulator
from ..plants import FourTank
from .base import Accounted, Controller, MpcTuning, PlantDesign


class CentralizedRegulation(Controller):
    name = "centralized-regulation"

    def __init__(self, design: PlantDesign, tuning: MpcTuning) -> None:
        super().__init__(design, tuning, agents=("central",))
        self.disturbance = tuning.disturbance_model(design)
        self.core = OffsetFreeRegulator(
            tuning.problem(design), design.model.c, design.tracked, design.x_op, design.u_op,
            self.disturbance, tuning.noise,
        )

    def problems(self) -> Sequence[Accounted]:
        return (self.core,)

    def events(self) -> dict[str, int]:
        return {"targets_outside_bounds": self.core.targets_outside_bounds}

    def reset(self) -> None:
        self.core.reset()

    def design_summary(self) -> dict[str, object]:
        return {"disturbance": self.disturbance.summary()}

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        return self.core.step(y, setpoint)

    def simulate(
        self, plant: FourTank, setpoints: FloatArray, h0_m: FloatArray, ts_s: float,
        noise_m: Optional[FloatArray] = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """A whole closed-loop run in Rust: (levels m, applied flows m³/h, volume spilled per
        tank m³) per sample; the controller measures levels + `noise_m` (n, 4) when given."""
        h, q, spilled = self.core.simulate_fourtank(plant, setpoints, h0_m, ts_s, noise_m)
        self.samples += len(setpoints)
        self.channel.end_samples(len(setpoints))
        return h, q, spilled
