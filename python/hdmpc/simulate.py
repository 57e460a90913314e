"""The closed loop, so that users do not write it: plant ↔ controller for a number of samples."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from ._validate import FloatArray, as_array, as_vector, positive_int
from .controllers.base import Controller, ControllerReport
from .models import LinearModel, NonlinearModel, steady_state_target

Plant = Union[LinearModel, NonlinearModel, Callable[[FloatArray, FloatArray], FloatArray]]


@dataclass(frozen=True)
class SimulationResult:
    """Logs of a closed-loop run, in absolute units: x (steps + 1, n_x) from x0, u (steps, n_u)
    applied during each sample, y (steps, n_y) measured, set-points (steps, n_t)."""

    x: FloatArray
    u: FloatArray
    y: FloatArray
    setpoints: FloatArray
    cost: float
    """Σ_k ‖x_k − x_s,k‖²_Q + ‖u_k − u_s,k‖²_R over the samples, with the controller's own Q and R
    and (x_s, u_s) the model's steady state for the set-point (the operating point for a
    set-point at it): the index the controller's MPC minimises, measured on the plant."""
    report: ControllerReport


def simulate(controller: Controller, plant: Plant, x0: object, setpoints: object,
             steps: int) -> SimulationResult:
    """Runs `controller` on `plant` for `steps` samples from the state `x0` (absolute).

    `plant`: a discrete `LinearModel` in absolute variables (simulated exactly, y = C x), a
    `NonlinearModel` (one `step` per sample, y = its C x), or any callable `(x, u) -> x_next`,
    measured through the controller's model (y = C x). The cost's steady states are those of the
    design's linear model (exact at the operating point, approximate elsewhere for a nonlinear
    plant).
    `setpoints`: one vector of the tracked outputs (n_t,) held throughout, or one per sample
    (steps, n_t). The controller's input is applied as returned (every controller keeps it in its
    limits)."""
    design = controller.design
    nx, nt = design.model.nx, design.tracked.shape[0]
    n = positive_int("steps", steps)
    x = as_vector("x0", x0, nx)
    s = as_array("setpoints", setpoints, 1 if np.ndim(setpoints) == 1 else 2)
    s = np.tile(s, (n, 1)) if s.ndim == 1 else s
    if s.shape != (n, nt):
        raise ValueError(f"setpoints: expected shape ({nt},) or ({n}, {nt}), got {s.shape}")
    step, c = _plant_step(plant, nx, design.model.nu)
    c = design.model.c if c is None else c
    q, r = controller.tuning.weights(design)
    xs, us, ys = [x], [], []
    cost = 0.0
    targets: dict[tuple[float, ...], tuple[FloatArray, FloatArray]] = {}
    for k in range(n):
        y = c @ x
        u = controller.step(y, s[k])
        key = tuple(s[k])
        if key not in targets:
            x_t, u_t, _ = steady_state_target(design.model.a, design.model.b, design.tracked,
                                              s[k] - design.tracked @ design.x_op)
            targets[key] = (design.x_op + x_t, design.u_op + u_t)
        x_t, u_t = targets[key]
        cost += float((x - x_t) @ q @ (x - x_t) + (u - u_t) @ r @ (u - u_t))
        x = step(x, u)
        xs.append(x)
        us.append(u)
        ys.append(y)
    return SimulationResult(np.array(xs), np.array(us), np.array(ys), s, cost, controller.report())


def _plant_step(plant: Plant, nx: int, nu: int
                ) -> tuple[Callable[[FloatArray, FloatArray], FloatArray], FloatArray | None]:
    if isinstance(plant, LinearModel):
        if plant.ts_s == 0.0:
            raise ValueError("plant: expected a discrete LinearModel (ts_s > 0); discretize it first")
        if (plant.nx, plant.nu) != (nx, nu):
            raise ValueError(f"plant: expected {nx} states and {nu} inputs (the controller's), "
                             f"got {plant.nx} and {plant.nu}")
        return (lambda x, u: plant.a @ x + plant.b @ u), plant.c
    if isinstance(plant, NonlinearModel):
        if (plant.nx, plant.nu) != (nx, nu):
            raise ValueError(f"plant: expected {nx} states and {nu} inputs (the controller's), "
                             f"got {plant.nx} and {plant.nu}")
        return plant.step, plant.output_map
    if not callable(plant):
        raise TypeError(f"plant: expected a LinearModel or a callable (x, u) -> x_next, got "
                        f"{type(plant).__name__}")

    def step(x: FloatArray, u: FloatArray) -> FloatArray:
        out = np.asarray(plant(x, u), dtype=np.float64)
        if out.shape != (nx,) or not np.isfinite(out).all():
            raise ValueError(f"plant: expected the next state as {nx} finite values, got {out!r}")
        return out

    return step, None


def compare(design: object, plant: Plant, x0: object, setpoints: object, steps: int,
            tuning: object, names: Optional[Sequence[str]] = None,
            max_iterations: Optional[int] = None) -> list[dict[str, object]]:
    """Runs each controller of `names` (default: all of `CONTROLLERS` that apply: the nonlinear
    ones only on a design with a nonlinear model) on the same closed loop
    and returns one row per controller: its cost, the cost's gap to `centralized-regulation`
    (%), floats and messages per agent per sample, iterations per sample and wall time (s).
    `max_iterations` applies to the iterative schemes (their own default otherwise)."""
    from .controllers import CONTROLLERS  # the registry imports this module's users

    applicable = [n for n, cls in CONTROLLERS.items()
                  if not (cls.needs_nonlinear_model and getattr(design, "nonlinear", None) is None)]
    chosen = applicable if names is None else list(names)
    if "centralized-regulation" not in chosen:
        chosen.insert(0, "centralized-regulation")
    rows = []
    for name in chosen:
        if name not in CONTROLLERS:
            raise ValueError(f"names: expected names from {', '.join(CONTROLLERS)}, got {name!r}")
        start = time.perf_counter()
        cls = CONTROLLERS[name]
        options = {"max_iterations": max_iterations} if cls.iterative and max_iterations else {}
        controller = cls(design, tuning, **options)
        result = simulate(controller, plant, x0, setpoints, steps)
        iterations = getattr(controller, "iterations", [])
        rows.append({"controller": name, "cost": result.cost, "floats": result.report.floats,
                     "transmissions": result.report.transmissions,
                     "iterations": float(np.mean(iterations)) if iterations else 0.0,
                     "wall_s": time.perf_counter() - start})
    reference = rows[[r["controller"] for r in rows].index("centralized-regulation")]["cost"]
    for r in rows:
        r["gap_percent"] = 100.0 * (float(r["cost"]) - float(reference)) / abs(float(reference))  # type: ignore[arg-type]
    return rows


def format_table(rows: Sequence[dict[str, object]]) -> str:
    """The rows of `compare` as a text table."""
    head = f"{'controller':<24}{'cost':>12}{'gap %':>9}{'floats':>9}{'msgs':>7}{'iter.':>8}{'wall [s]':>10}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['controller']!s:<24}{r['cost']:>12.5g}{r['gap_percent']:>9.3f}{r['floats']:>9.1f}"
                     f"{r['transmissions']:>7.1f}{r['iterations']:>8.1f}{r['wall_s']:>10.3f}")
    return "\n".join(lines)
