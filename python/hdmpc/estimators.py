"""State and disturbance estimators (steady-state Kalman filters computed in the Rust core)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Union

import numpy as np

from . import _core
from ._validate import FloatArray, IntArray, as_matrix, as_vector, positive_float
from .disturbance import DisturbanceModel, no_disturbance
from .models import LinearModel, connected_groups


class KalmanFilter:
    """Steady-state Kalman filter for x⁺ = A x + B u + w, y = C x + v (cov w = W, cov v = V)."""

    def __init__(self, a: object, b: object, c: object, w: object, v: object) -> None:
        a_ = as_matrix("a", a)
        nx = a_.shape[0]
        c_ = as_matrix("c", c, cols=nx)
        self._core = _core.KalmanFilter(
            a_,
            as_matrix("b", b, rows=nx),
            c_,
            as_matrix("w", w, nx, nx),
            as_matrix("v", v, c_.shape[0], c_.shape[0]),
        )
        self.nx = nx

    @property
    def gain(self) -> FloatArray:
        return self._core.gain

    def reset(self, x0: object) -> None:
        """Sets the prior estimate x̂(0|−1)."""
        self._core.reset(as_vector("x0", x0, self.nx))

    def restart(self) -> None:
        """Forgets the estimate; the next measurement y starts the filter at x̂ = C⁺ y (also
        the state of a new filter)."""
        self._core.restart()

    def correct(self, y: object) -> FloatArray:
        return self._core.correct(np.asarray(y, dtype=np.float64))

    def predict(self, u: object) -> None:
        self._core.predict(np.asarray(u, dtype=np.float64))


def steady_kalman_gain(a: object, c: object, w: object, v: object) -> FloatArray:
    """The steady-state Kalman gain (n_x × n_y) of x⁺ = A x + w, y = C x + v, block by block:
    states and outputs split into the connected components of the nonzero patterns of A, C, W
    and V, and each component's filter is computed alone. A system that is block-diagonal
    under a permutation has a block-diagonal Riccati solution, so the gain is that of the whole
    (a ring of M units: M small Riccati equations instead of one of 4M states)."""
    a_ = as_matrix("a", a)
    nx = a_.shape[0]
    c_ = as_matrix("c", c, cols=nx)
    ny = c_.shape[0]
    w_, v_ = as_matrix("w", w, nx, nx), as_matrix("v", v, ny, ny)
    pairs = [*zip(*np.nonzero(a_)), *zip(*np.nonzero(w_))]
    pairs += [(nx + r, j) for r, j in zip(*np.nonzero(c_))]
    pairs += [(nx + r, nx + q) for r, q in zip(*np.nonzero(v_))]
    gain = np.zeros((nx, ny))
    for group in connected_groups(nx + ny, ((int(i), int(j)) for i, j in pairs)):
        states = [i for i in group if i < nx]
        outputs = [i - nx for i in group if i >= nx]
        if states and outputs:
            block = KalmanFilter(a_[np.ix_(states, states)], np.zeros((len(states), 1)),
                                 c_[np.ix_(outputs, states)], w_[np.ix_(states, states)],
                                 v_[np.ix_(outputs, outputs)])
            gain[np.ix_(states, outputs)] = block.gain
    return gain


class OffsetFreeEstimator:
    """Estimates x and a constant disturbance d of x⁺ = A x + B u + B_d d, y = C x + C_d d.

    `disturbance`: a `disturbance.DisturbanceModel` (`disturbance.choose_disturbance` picks one
    that fits the plant), or True for a disturbance on every state equation (B_d = I, C_d = 0;
    Maeder & Morari, CDC 2007, with n_d = n_x; needs every state measured), or False for none
    (x only, no offset removal). Variances in model units (the four-tank: m²): `state_noise` on
    x, `disturbance_noise` on d per sample, `measurement_noise` on y.
    """

    def __init__(
        self,
        model: LinearModel,
        state_noise: float = 1e-8,
        disturbance_noise: float = 1e-6,
        measurement_noise: float = 1e-6,
        disturbance: Union[bool, DisturbanceModel] = True,
    ) -> None:
        if isinstance(disturbance, bool):
            disturbance = (DisturbanceModel("state", np.eye(model.nx), np.zeros((model.ny, model.nx)),
                                            np.zeros((0, model.nx)))
                           if disturbance else no_disturbance(model, 0))
        self.disturbance = disturbance
        self._filter = _core.KalmanFilter.offset_free(
            model.a,
            model.b,
            model.c,
            as_matrix("disturbance.b_d", disturbance.b_d, rows=model.nx),
            as_matrix("disturbance.c_d", disturbance.c_d, model.ny, disturbance.nd),
            positive_float("state_noise", state_noise),
            positive_float("disturbance_noise", disturbance_noise),
            positive_float("measurement_noise", measurement_noise),
        )
        self.nx = model.nx
        self.nd = disturbance.nd
        self._zero_d = np.zeros(self.nx)
        self.d_hat = np.zeros(self.nd)
        """The last disturbance estimate (n_d)."""

    def reset(self, x0: object) -> None:
        """Sets the prior state estimate x0 (disturbance 0)."""
        self._filter.reset(np.concatenate([as_vector("x0", x0, self.nx), np.zeros(self.nd)]))

    def restart(self) -> None:
        """Forgets the estimate; the next measurement starts the filter at x̂ = C⁺ y, d̂ = 0
        (also the state of a new estimator)."""
        self._filter.restart()

    def correct(self, y: object) -> tuple[FloatArray, FloatArray]:
        """Measurement update: returns (x̂, B_d d̂), the state and the disturbance's additive term
        of the model (zeros without a disturbance model); d̂ itself is `d_hat`."""
        return self._estimate(self._filter.correct(np.asarray(y, dtype=np.float64)))

    def _estimate(self, est: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(x̂, B_d d̂) from the filter's augmented estimate; keeps d̂."""
        if not self.nd:
            return est, self._zero_d
        self.d_hat = est[self.nx :]
        return est[: self.nx], self.disturbance.state_term(self.d_hat)

    def tracked_offset(self) -> FloatArray:
        """T C_d d̂: what the last disturbance estimate adds to the tracked outputs."""
        return self.disturbance.tracked_term(self.d_hat)

    def predict(self, u: object) -> None:
        self._filter.predict(np.asarray(u, dtype=np.float64))

    def predict_state(self, x_next: object) -> None:
        """The time update with a prediction made elsewhere (a nonlinear model's, B_d d̂
        included): the prior x̂⁺ = `x_next`, d̂⁺ = d̂; the next `correct` applies the
        filter's gain to it as to its own prediction."""
        self._filter.reset(np.concatenate([as_vector("x_next", x_next, self.nx), self.d_hat]))


class EstimatorBank:
    """The measurement updates of many agents' estimators in one Rust call (`correct`): the
    same filters their `OffsetFreeEstimator`s hold, so each estimator stays the agent's own
    (its reset, restart and time update act on the filter the bank corrects). Agent k measures
    `y[outputs[k]]`, deviations from `y_op[k]` (the plant's units: m for the tanks)."""

    def __init__(self, estimators: Sequence[OffsetFreeEstimator], outputs: Sequence[IntArray],
                 y_op: Sequence[FloatArray]) -> None:
        self._estimators = list(estimators)
        self._core = _core.FilterBank([e._filter for e in self._estimators],
                                      [[int(r) for r in rows] for rows in outputs],
                                      [[float(v) for v in as_vector("y_op", op)] for op in y_op])

    def correct(self, agents: Sequence[int], y: object) -> list[tuple[FloatArray, FloatArray]]:
        """(x̂, B_d d̂) of the estimators `agents` (indices into the bank, in that order) from
        the plant's outputs y."""
        flat, starts = self._core.correct(list(agents), np.ascontiguousarray(y, dtype=np.float64))
        at = starts.tolist()
        return [self._estimators[k]._estimate(flat[at[i]: at[i + 1]]) for i, k in enumerate(agents)]
