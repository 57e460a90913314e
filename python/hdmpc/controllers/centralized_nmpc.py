"""Centralized nonlinear MPC by the real-time iteration (RTI; Diehl, Bock & Schlöder, SIAM J.
Control Optim. 43(5), 2005), offset-free.

The plant is the design's `NonlinearModel` F (one sample of ẋ = f(x, u) by RK4, or a discrete
f), in deviations ξ = x − x_op, ν = u − u_op. Per sample:

1. (ξ̂, d̂) ← ξ̂⁻ = F(ξ̂, ν) + B_d d̂ predicted by the nonlinear model, corrected from
   y = C ξ + C_d d with the steady-state Kalman gain of the offset-free model linearised at the
   operating point: an extended estimator with a fixed gain (our choice over an EKF: no
   covariance to carry, and the disturbance integrates the innovations, so the estimate is
   offset-free at any steady state the filter is stable at). (B_d, C_d) is the plant's
   disturbance model, `MpcTuning(disturbance=...)` as for the linear MPCs (`hdmpc.disturbance`;
   the four-tank's is B_d = I, C_d = 0), so agents that measure some states only are served
2. (ξ_s, ν_s) ← ξ_s = F(ξ_s, ν_s) + B_d d̂, H ξ_s = s − T C_d d̂: Newton steps, each the
   admissible target of the model linearised at the last target (`models.NonlinearTarget`)
3. the shooting nodes (ξ̄_k, ν̄_k): last sample's plan shifted (the RTI's initialisation)
4. one QP in (ν_0..ν_{N−1}, ξ_1..ξ_N): ξ_{k+1} = A_k ξ_k + B_k ν_k + c_k, with (A_k, B_k) the
   sensitivities of F at the nodes and c_k = F(ξ̄_k, ν̄_k) + B_d d̂ − A_k ξ̄_k − B_k ν̄_k (multiple
   shooting: the gaps are closed by the QP); the cost Σ ‖ξ_k − ξ_s‖²_Q + ‖ν_k − ν_s‖²_R +
   ‖ξ_N − ξ_s‖²_P is already quadratic, so its Gauss–Newton Hessian is exact. Input limits
   hard, state limits soft (exact penalty, as in the linear MPCs)
5. apply ν_0; with `sqp_iterations` > 1, steps 3–4 repeat from the new plan (full SQP steps)

The QP is `hdmpc.shooting`'s, in the form `MpcTuning.form` picks: condensed on the Rust core's
dense active-set method (the default up to 350 inputs over the horizon), or one sparse
Clarabel program whose pattern is built once. A failed QP applies the shifted plan's first
input (counted).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

import numpy as np

from .._validate import FloatArray, positive_int
from ..disturbance import DisturbanceModel
from ..estimators import steady_kalman_gain
from ..models import NonlinearModel, NonlinearTarget
from ..shooting import shooting_qp
from .base import Accounted, Controller, MpcTuning, PlantDesign
from .distributed.targets import target_calculation


class CentralizedNmpc(Controller):
    """The RTI of the module docstring on the design's nonlinear model."""

    name = "centralized-nmpc"
    needs_nonlinear_model = True

    def __init__(self, design: PlantDesign, tuning: MpcTuning, sqp_iterations: int = 1) -> None:
        super().__init__(design, tuning, agents=("central",))
        self.model = self._nonlinear(design)
        self.sqp_iterations = positive_int("sqp_iterations", sqp_iterations)
        m = design.model
        q, r = tuning.weights(design)
        x_bounds, u_bounds = design.deviation_bounds()
        self.qp = shooting_qp(tuning.form_for(m.nu), m.nx, m.nu, tuning.horizon, q, r,
                              tuning.terminal_weight(design), x_bounds, u_bounds, tuning.soft_penalty,
                              self.model.sensitivity_pattern())
        self._u_bounds = u_bounds
        self.disturbance = tuning.disturbance_model(design)
        self._gain = self._estimator_gain(design, tuning, self.disturbance)
        self.target = NonlinearTarget(self.model, design.x_op, design.u_op, design.tracked, x_bounds,
                                      u_bounds, target_calculation(m.nx))
        self.targets_outside_bounds = 0
        self.reset()

    @staticmethod
    def _nonlinear(design: PlantDesign) -> NonlinearModel:
        if design.joint:
            raise ValueError("joint: centralized-nmpc cannot hold joint constraints (its shooting QP has "
                             "no rows for them yet); centralized-regulation and centralized-tracking "
                             "hold them")
        if design.nonlinear is None:
            raise ValueError("design: centralized-nmpc needs a design built from a NonlinearModel "
                             "(PlantDesign(model=NonlinearModel(...), ...))")
        return design.nonlinear

    @staticmethod
    def _estimator_gain(design: PlantDesign, tuning: MpcTuning, dist: DisturbanceModel) -> FloatArray:
        """The filter gain of the offset-free model ξ⁺ = A ξ + B ν + B_d d, d⁺ = d,
        y = C ξ + C_d d at the operating point (variances of `tuning`), block by block where the
        model's pattern splits (`estimators.steady_kalman_gain`); `dist` has passed the
        detectability checks of `hdmpc.disturbance`."""
        m = design.model
        nx, nd = m.nx, dist.nd
        a_aug = np.block([[m.a, dist.b_d], [np.zeros((nd, nx)), np.eye(nd)]])
        c_aug = np.hstack([m.c, dist.c_d])
        w = np.diag(np.concatenate([np.full(nx, tuning.state_noise), np.full(nd, tuning.disturbance_noise)]))
        v = tuning.measurement_noise * np.eye(m.ny)
        return steady_kalman_gain(a_aug, c_aug, w, v)

    # -- the algorithm box ----------------------------------------------------------------------

    def compute(self, y: FloatArray, setpoint: FloatArray) -> FloatArray:
        xi_hat, d_hat = self._correct(y - self.design.y_op)
        r = setpoint - self.design.tracked @ self.design.x_op - self.disturbance.tracked_term(d_hat)
        xi_s, nu_s, outside = self.target.target(r, self.disturbance.state_term(d_hat))
        self.targets_outside_bounds += outside
        plan_u, plan_x = self._initial_nodes(xi_hat, nu_s)
        for _ in range(self.sqp_iterations):
            solved = self._sqp_step(xi_hat, d_hat, plan_u, plan_x, xi_s, nu_s)
            if solved is None:
                break
            plan_u, plan_x = solved
        self._plan = (plan_u, plan_x)
        nu0 = np.clip(plan_u[0], *self._u_bounds)
        self._predict(xi_hat, d_hat, nu0)
        return self.design.u_op + nu0

    def _correct(self, dy: FloatArray) -> tuple[FloatArray, FloatArray]:
        nx = self.design.model.nx
        if self._prior is None:
            xi = np.linalg.lstsq(self.design.model.c, dy, rcond=None)[0]
            self._prior = np.concatenate([xi, np.zeros(self.disturbance.nd)])
        xi_prior, d_prior = self._prior[:nx], self._prior[nx:]
        innovation = dy - self.design.model.c @ xi_prior - self.disturbance.c_d @ d_prior
        est = self._prior + self._gain @ innovation
        return est[:nx], est[nx:]

    def _predict(self, xi: FloatArray, d: FloatArray, nu: FloatArray) -> None:
        self._prior = np.concatenate([self._shoot(xi, nu) + self.disturbance.state_term(d), d])

    def _shoot(self, xi: FloatArray, nu: FloatArray) -> FloatArray:
        g = self.design
        return self.model.step(g.x_op + xi, g.u_op + nu) - g.x_op

    def _sensitivities(self, xi: FloatArray, nu: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.target.sensitivities(xi, nu)

    def _initial_nodes(self, xi0: FloatArray, nu_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Last plan shifted (its last input held, its last state shot once more), or the steady
        input held from ξ̂ (the first sample)."""
        n = self.tuning.horizon
        if self._plan is None:
            plan_u = np.tile(np.clip(nu_s, *self._u_bounds), (n, 1))
            plan_x = np.empty((n, xi0.size))
            x = xi0
            for k in range(n):
                x = self._shoot(x, plan_u[k])
                plan_x[k] = x
            return plan_u, plan_x
        u_prev, x_prev = self._plan
        plan_u = np.vstack([u_prev[1:], u_prev[-1:]])
        plan_x = np.vstack([x_prev[1:], self._shoot(x_prev[-1], u_prev[-1])[None, :]])
        return plan_u, plan_x

    def _sqp_step(self, xi0: FloatArray, d: FloatArray, plan_u: FloatArray, plan_x: FloatArray,
                  xi_s: FloatArray, nu_s: FloatArray) -> Optional[tuple[FloatArray, FloatArray]]:
        nodes = np.vstack([xi0[None, :], plan_x[:-1]])
        nxt, a, b = self._sensitivities(nodes, plan_u)
        linear_part = np.einsum("kij,kj->ki", a, nodes) + np.einsum("kij,kj->ki", b, plan_u)
        c = nxt + self.disturbance.state_term(d) - linear_part
        return self.qp.solve(xi0, a, b, c, xi_s, nu_s)

    # -- bookkeeping ----------------------------------------------------------------------------

    def problems(self) -> Sequence[Accounted]:
        return (self.qp,)

    def events(self) -> dict[str, int]:
        return {"targets_outside_bounds": self.targets_outside_bounds}

    def reset(self) -> None:
        self._prior: Optional[FloatArray] = None
        self._plan: Optional[tuple[FloatArray, FloatArray]] = None
        self.target.reset()
