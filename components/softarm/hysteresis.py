"""Bouc-Wen hysteresis of each pneumatic actuator (paper Sec. II-B, MODEL.md).

    hdot_i = qd_i (alpha_i - (beta_i sgn(qd_i h_i) + gamma_i) |h_i|)

h_i is the hysteresis force (N) that enters the dynamics as ``+ H``; alpha (N/m),
beta and gamma (1/m). The paper prints q_i as the leading factor; the standard model, and
this project, use qd_i, which makes the loop independent of the rate (rate-independence is
tested). With the identified values beta + gamma < 0: on loading (qd h > 0) the slope
dh/dq = alpha - (beta + gamma)|h| grows with |h|, so h grows exponentially with stroke.
That is the model as identified, not a bug.
"""

from __future__ import annotations

from collections.abc import Sequence


def bouc_wen_rate(qd: Sequence[float], h: Sequence[float], alpha: Sequence[float],
                  beta: Sequence[float], gamma: Sequence[float]) -> list[float]:
    """dh/dt (N/s) of each actuator; plain floats because three lanes are cheaper than numpy."""
    return [lane_rate(v, hi, a, b, c) for v, hi, a, b, c in zip(qd, h, alpha, beta, gamma)]


def bouc_wen_slopes(qd: Sequence[float], h: Sequence[float], alpha: Sequence[float],
                    beta: Sequence[float], gamma: Sequence[float]):
    """Partial derivatives of dh/dt with respect to qd and h away from the switching lines
    qd h = 0, as two lists (used as the integrator's approximate Jacobian); on the lines
    they take the value of sgn(0) = 0 in the module's formula."""
    slopes = [lane_slopes(v, hi, a, b, c) for v, hi, a, b, c in zip(qd, h, alpha, beta, gamma)]
    return [d_qd for d_qd, _ in slopes], [d_h for _, d_h in slopes]


# One actuator at a time, in plain floats: the plant calls these directly (three calls cost
# less than zipping five sequences), and the list functions above are built on them.

def lane_rate(qd: float, h: float, alpha: float, beta: float, gamma: float) -> float:
    """dh/dt of one actuator, in the equivalent branch-free form
    qd (alpha - gamma |h|) - beta |qd| h (since qd sgn(qd h) |h| = |qd| h)."""
    return qd * (alpha - gamma * abs(h)) - beta * abs(qd) * h


def lane_slopes(qd: float, h: float, alpha: float, beta: float,
                gamma: float) -> tuple[float, float]:
    """(d hdot/d qd, d hdot/d h) of one actuator, with sgn(0) = 0 on the switching lines."""
    qh = qd * h
    k = gamma + beta if qh > 0 else gamma - beta if qh < 0 else gamma  # beta sgn(qd h) + gamma
    return alpha - k * abs(h), (-qd * k if h > 0 else qd * k if h < 0 else 0.0)
