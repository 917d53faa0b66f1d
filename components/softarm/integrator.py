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

``ros2_step`` works on plain floats (the observer's six states): with a handful of states,
numpy's per-call overhead would cost more than the arithmetic. The plant writes the same
formulas out for its nine states (``SoftArmModel._ros2_step``), its hottest loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
ORDER = 2


class IntegrationError(RuntimeError):
    """The step produced a non-finite state."""


def ros2_step(
    f: Callable[[Sequence[float]], Sequence[float]],
    solve: Callable[[Sequence[float]], Sequence[float]],
    y: Sequence[float],
    h: float,
    f0: Sequence[float] | None = None,
) -> list[float]:
    """One ROS2 step of size h on a state of plain floats; ``solve(v)`` returns
    (I - GAMMA h W)^-1 v; ``f0`` is f(y) when the caller has it already."""
    k1 = solve(f(y) if f0 is None else f0)
    k2 = solve([a - 2.0 * b for a, b in zip(f([a + h * b for a, b in zip(y, k1)]), k1)])
    a1, a2 = 1.5 * h, 0.5 * h
    y_new = [a + a1 * b + a2 * c for a, b, c in zip(y, k1, k2)]
    # the sum is finite exactly when every entry is (short of overflow past 1e308)
    if not math.isfinite(sum(y_new)):
        raise IntegrationError(f"non-finite state after a step of {h} s")
    return y_new


def inverse3_symmetric(a11: float, a12: float, a13: float, a22: float, a23: float,
                       a33: float) -> tuple[float, ...]:
    """Upper triangle (11, 12, 13, 22, 23, 33) of the inverse of a symmetric 3 x 3 matrix
    (adjugate / determinant): the W-matrices of the plant and the observer."""
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    if det == 0 or not math.isfinite(det):
        raise IntegrationError(f"singular iteration matrix (det = {det})")
    inv = 1.0 / det
    return (c11 * inv, c12 * inv, c13 * inv, (a11 * a33 - a13 * a13) * inv,
            (a12 * a13 - a11 * a23) * inv, (a11 * a22 - a12 * a12) * inv)


def substeps(interval: float, max_step: float) -> int:
    """Number of equal substeps of at most ``max_step`` that cover ``interval``."""
    return max(1, math.ceil(interval / max_step * (1 - 1e-12)))
