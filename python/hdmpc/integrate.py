"""The numerics of a user's nonlinear model (`models.NonlinearModel`): the checked call of the
user's functions, one sample by classical RK4 with its exact sensitivities, and finite-difference
Jacobians.

The sensitivities are those of the integrator itself (the chain rule through the four stages of
every substep), not of the exact flow: the QP of a shooting method then linearises the very map
the prediction uses, so a converged plan is a fixed point of that map to round-off.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Optional

import numpy as np

from ._validate import FloatArray

Vector = Callable[[FloatArray, FloatArray], Any]
Jacobian = Callable[[FloatArray, FloatArray], Any]

FD_STEP = float(np.finfo(np.float64).eps) ** (1.0 / 3.0)
"""Relative step of the central differences (6.1e-6): it balances the O(h²) truncation error
against the O(ε/h) round-off, so an entry is accurate to about ε^(2/3) ≈ 4e-11 relative to the
scale of f and its third derivative."""


def checked_vector(name: str, f: Vector, x: FloatArray, u: FloatArray, n: int) -> FloatArray:
    """f(x, u) as a finite float vector of length n; ValueError naming `name` otherwise (a wrong
    shape, a non-finite entry, or an exception raised inside f)."""
    try:
        out = f(x.copy(), u.copy())
    except Exception as exc:
        raise ValueError(f"{name}: raised {type(exc).__name__} at x = {x.tolist()}, u = {u.tolist()}: "
                         f"{exc}") from exc
    try:
        arr = np.asarray(out, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected an array of numbers, got {type(out).__name__}") from exc
    if arr.shape not in ((n,), (n, 1)):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    # One sum instead of an elementwise test: NaN and inf propagate through it, and this check
    # runs on every one of the thousands of calls of a sample.
    if not np.isfinite(arr.sum()):
        raise ValueError(f"{name}: returned NaN or inf at x = {x.tolist()}, u = {u.tolist()}")
    return arr.reshape(n)


def checked_jacobians(jacobian: Jacobian, x: FloatArray, u: FloatArray, n_out: int
                      ) -> tuple[FloatArray, FloatArray]:
    """(∂f/∂x, ∂f/∂u) from the user's `jacobian`, checked like `checked_vector`."""
    try:
        out = jacobian(x.copy(), u.copy())
    except Exception as exc:
        raise ValueError(f"jacobian: raised {type(exc).__name__} at x = {x.tolist()}, u = {u.tolist()}: "
                         f"{exc}") from exc
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise ValueError("jacobian: expected a pair (∂f/∂x, ∂f/∂u)")
    parts = []
    for label, part, cols in (("∂f/∂x", out[0], len(x)), ("∂f/∂u", out[1], len(u))):
        try:
            arr = np.asarray(part, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"jacobian: {label}: expected an array of numbers") from exc
        if arr.shape != (n_out, cols):
            raise ValueError(f"jacobian: {label}: expected shape ({n_out}, {cols}), got {arr.shape}")
        if not np.isfinite(arr.sum()):  # as in `checked_vector`
            raise ValueError(f"jacobian: {label}: NaN or inf at x = {x.tolist()}, u = {u.tolist()}")
        parts.append(arr)
    return parts[0], parts[1]


def central_differences(f: Callable[[FloatArray, FloatArray], FloatArray], x: FloatArray, u: FloatArray,
                        n_out: int) -> tuple[FloatArray, FloatArray]:
    """(∂f/∂x, ∂f/∂u) by central differences of step `FD_STEP` · max(1, |z_j|) per variable."""
    z = np.concatenate([x, u])
    nx = len(x)
    jac = np.empty((n_out, len(z)))
    for j in range(len(z)):
        h = FD_STEP * max(1.0, abs(z[j]))
        up, down = z.copy(), z.copy()
        up[j] += h
        down[j] -= h
        jac[:, j] = (f(up[:nx], up[nx:]) - f(down[:nx], down[nx:])) / (2.0 * h)
    return jac[:, :nx], jac[:, nx:]


def rk4(f: Callable[[FloatArray, FloatArray], FloatArray], x: FloatArray, u: FloatArray, dt_s: float,
        substeps: int) -> FloatArray:
    """x after dt_s seconds of ẋ = f(x, u), u held, by `substeps` classical RK4 steps."""
    h = dt_s / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def rk4_sensitivities(f: Callable[[FloatArray, FloatArray], FloatArray],
                      jac: Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]],
                      x: FloatArray, u: FloatArray, dt_s: float, substeps: int,
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(x⁺, ∂x⁺/∂x, ∂x⁺/∂u) of `rk4`: the stages' Jacobians chained through every substep."""
    nx, nu = len(x), len(u)
    h = dt_s / substeps
    sx, su = np.eye(nx), np.zeros((nx, nu))
    for _ in range(substeps):
        stages: list[tuple[FloatArray, FloatArray, FloatArray]] = []
        point, dpoint_x, dpoint_u = x, sx, su
        for weight in (0.5, 0.5, 1.0, None):
            k = f(point, u)
            fx, fu = jac(point, u)
            dk_x, dk_u = fx @ dpoint_x, fx @ dpoint_u + fu
            stages.append((k, dk_x, dk_u))
            if weight is not None:
                point, dpoint_x, dpoint_u = x + weight * h * k, sx + weight * h * dk_x, su + weight * h * dk_u
        (k1, a1, b1), (k2, a2, b2), (k3, a3, b3), (k4, a4, b4) = stages
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        sx = sx + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        su = su + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    return x, sx, su


def optional_callable(name: str, value: Optional[Any]) -> None:
    """TypeError unless `value` is None or callable."""
    if value is not None and not callable(value):
        raise TypeError(f"{name}: expected a callable f(x, u), got {type(value).__name__}")
