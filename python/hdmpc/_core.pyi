"""Stub of the Rust extension (kept by hand; checked with `python -m mypy.stubtest hdmpc._core`)."""

from typing import Optional, final

import numpy as np
from numpy.typing import NDArray

_F = NDArray[np.float64]

__version__: str
__all__ = [
    "ConicProgram",
    "FourTank",
    "KalmanFilter",
    "MpcQp",
    "MpcSolution",
    "OffsetFreeRegulator",
    "__version__",
    "dare",
    "discretize_zoh",
    "dlqr",
    "expm",
    "is_stabilizable",
    "simulate_fourtank_regulator",
    "spectral_radius",
    "steady_state_target",
]

def expm(a: _F) -> _F: ...
def discretize_zoh(a: _F, b: _F, ts: float) -> tuple[_F, _F]: ...
def dare(a: _F, b: _F, q: _F, r: _F) -> _F: ...
def dlqr(a: _F, b: _F, q: _F, r: _F) -> tuple[_F, _F]: ...
def is_stabilizable(a: _F, b: _F) -> bool: ...
def spectral_radius(a: _F) -> float: ...
def steady_state_target(a: _F, b: _F, h: _F, c: _F, r: _F) -> tuple[_F, _F, float]: ...

@final
class FourTank:
    def __new__(
        cls,
        area_m2: float,
        outlet_m2: _F,
        gamma: _F,
        gravity_m_s2: float,
        h_min_m: _F,
        h_max_m: _F,
        q_min_m3h: _F,
        q_max_m3h: _F,
        max_substep_s: float,
    ) -> FourTank: ...
    def step(self, h: _F, q: _F, dt: float) -> _F: ...
    def step_reference(self, h: _F, q: _F, dt: float, tol: float) -> _F: ...
    def derivative(self, h: _F, q: _F) -> _F: ...
    def steady_state(self, h1s: float, h2s: float) -> tuple[_F, _F]: ...
    def linearize(self, h0: _F) -> tuple[_F, _F]: ...
    @property
    def max_substep_s(self) -> float: ...

@final
class KalmanFilter:
    def __new__(cls, a: _F, b: _F, c: _F, w: _F, v: _F) -> KalmanFilter: ...
    @staticmethod
    def offset_free(
        a: _F,
        b: _F,
        c: _F,
        state_noise: float,
        disturbance_noise: float,
        measurement_noise: float,
        disturbance: bool = True,
    ) -> KalmanFilter: ...
    @property
    def n_states(self) -> int: ...
    @property
    def gain(self) -> _F: ...
    def reset(self, x0: _F) -> None: ...
    def restart(self) -> None: ...
    def correct(self, y: _F) -> _F: ...
    def predict(self, u: _F) -> None: ...

@final
class MpcSolution:
    @property
    def status(self) -> str: ...
    @property
    def usable(self) -> bool: ...
    @property
    def iterations(self) -> int: ...
    @property
    def solve_time_s(self) -> float: ...
    @property
    def objective(self) -> float: ...
    @property
    def slack(self) -> float: ...
    @property
    def fallback(self) -> bool: ...
    @property
    def soft_violation(self) -> bool: ...
    @property
    def inputs(self) -> _F: ...
    @property
    def states(self) -> _F: ...
    @property
    def state_multipliers(self) -> _F: ...
    @property
    def first_input(self) -> _F: ...
    @property
    def x_s(self) -> _F: ...
    @property
    def u_s(self) -> _F: ...

@final
class MpcQp:
    def __new__(
        cls,
        a: _F,
        b: _F,
        q: _F,
        r: _F,
        p: _F,
        horizon: int,
        x_min: _F,
        x_max: _F,
        u_min: _F,
        u_max: _F,
        terminal: str = "free",
        tracking_h: Optional[_F] = None,
        tracking_weight: Optional[_F] = None,
        soft_penalty: float = 1e4,
        soft_quadratic: float = 1e2,
        form: str = "sparse",
        max_iter: int = 100,
        tolerance: float = 1e-8,
        equilibrate: bool = True,
        iterative_refinement: bool = True,
        solver: str = "clarabel",
        control_horizon: Optional[int] = None,
    ) -> MpcQp: ...
    def solve(
        self,
        x0: _F,
        x_ref: Optional[_F] = None,
        u_ref: Optional[_F] = None,
        c: Optional[_F] = None,
        u_lin: Optional[_F] = None,
        y_target: Optional[_F] = None,
        c_ss: Optional[_F] = None,
    ) -> MpcSolution: ...
    def reset(self) -> None: ...
    @property
    def n_variables(self) -> int: ...
    @property
    def n_constraints(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def form(self) -> str: ...
    @property
    def solver(self) -> str: ...

@final
class OffsetFreeRegulator:
    def __new__(
        cls,
        qp: MpcQp,
        c: _F,
        tracked: _F,
        x_op: _F,
        u_op: _F,
        state_noise: float,
        disturbance_noise: float,
        measurement_noise: float,
    ) -> OffsetFreeRegulator: ...
    def step(self, y: _F, setpoint: _F) -> _F: ...
    def reset(self) -> None: ...
    def counters(self) -> tuple[int, int, float, int, int, int]: ...
    @property
    def n_variables(self) -> int: ...
    @property
    def n_constraints(self) -> int: ...
    @property
    def solver(self) -> str: ...

@final
class ConicProgram:
    def __new__(
        cls,
        p: _F,
        q: _F,
        a: _F,
        b: _F,
        cones: list[tuple[str, int]],
        structure: Optional[_F] = None,
        max_iter: int = 100,
        tolerance: float = 1e-8,
    ) -> ConicProgram: ...
    def update(self, q: Optional[_F] = None, a: Optional[_F] = None, b: Optional[_F] = None) -> None: ...
    def solve(self) -> tuple[_F, _F, str, int, float]: ...

def simulate_fourtank_regulator(
    plant: FourTank, controller: OffsetFreeRegulator, setpoints: _F, h0: _F, ts: float
) -> tuple[_F, _F]: ...
