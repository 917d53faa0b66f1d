"""ROS2: a two-stage, second-order, L-stable Rosenbrock-W method for the stiff plant.

For y' = f(y) and any matrix W (ideally the Jacobian of f, or its stiff part):

    (I - gamma h W) k1 = f(y_n)
    (I - gamma h W) k2 = f(y_n + h k1) - 2 k1
    y_{n+1} = y_n + h (3 k1 + k2) / 2,          gamma = 1 + 1/sqrt(2)

It is second order for *every* W (a W-method; Verwer, Spee, Blom, Hundsdorfer, SIAM J. Sci.
Comput. 20 (1999) 1456-1480), and L-stable when W is the Jacobian: the axial mode of the
arm (about -1e4 1/s) is damped at any step instead of exploding as with explicit RK4 above
~0.2 ms. Each step costs two evaluations of f and two solves with the same matrix, with no
Newton iteration, so its cost is fixed and its result deterministic.

``ros2_step`` works on numpy arrays (the observer uses it); the plant writes the same formulas
out on plain floats (``SoftArmModel._ros2_step``), where numpy's per-call overhead would cost
more than its nine-state arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
ORDER = 2


class IntegrationError(RuntimeError):
    """The step produced a non-finite state."""


def ros2_step(
    f: Callable[[np.ndarray], np.ndarray],
    solve: Callable[[np.ndarray], np.ndarray],
    y: np.ndarray,
    h: float,
    f0: np.ndarray | None = None,
) -> np.ndarray:
    """One ROS2 step of size h; ``solve(v)`` returns (I - GAMMA h W)^-1 v; ``f0`` is f(y)
    when the caller has it already."""
    k1 = solve(f(y) if f0 is None else f0)
    k2 = solve(f(y + h * k1) - 2.0 * k1)
    y_new = y + (1.5 * h) * k1 + (0.5 * h) * k2
    if not np.all(np.isfinite(y_new)):
        raise IntegrationError(f"non-finite state after a step of {h} s")
    return y_new


def substeps(interval: float, max_step: float) -> int:
    """Number of equal substeps of at most ``max_step`` that cover ``interval``."""
    return max(1, math.ceil(interval / max_step * (1 - 1e-12)))
