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

import math
from collections.abc import Sequence


def bouc_wen_rate(qd: Sequence[float], h: Sequence[float], alpha: Sequence[float],
                  beta: Sequence[float], gamma: Sequence[float]) -> list[float]:
    """dh/dt (N/s) of each actuator; plain floats because three lanes are cheaper than numpy."""
    return [
        v * (a - (b * _sign(v * hi) + c) * abs(hi))
        for v, hi, a, b, c in zip(qd, h, alpha, beta, gamma)
    ]


def bouc_wen_slopes(qd: Sequence[float], h: Sequence[float], alpha: Sequence[float],
                    beta: Sequence[float], gamma: Sequence[float]):
    """Partial derivatives of dh/dt with respect to qd and h away from the switching lines
    qd h = 0, as two lists (used as the integrator's approximate Jacobian)."""
    d_qd, d_h = [], []
    for v, hi, a, b, c in zip(qd, h, alpha, beta, gamma):
        k = b * _sign(v * hi) + c
        d_qd.append(a - k * abs(hi))
        d_h.append(-v * k * _sign(hi))
    return d_qd, d_h


def _sign(x: float) -> float:
    return math.copysign(1.0, x) if x != 0 else 0.0
