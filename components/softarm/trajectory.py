"""Desired tip path and its actuator-space image (paper Eq. 18, MODEL.md "Task and trajectory").

Circle mode: tip_d(t) = centre + (R sin(w t), R cos(w t), 0), the paper's R = 0.1 m,
w = 3 rad/s, centre (0, 0, 0.147) m. Hold mode: tip_d(t) = a fixed point (regulation).
q_d, qd_d, qdd_d come from the exact constant-curvature inverse kinematics, differentiated
exactly (``kinematics.inverse_kinematics_rates``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .controllers import Reference
from .kinematics import inverse_kinematics_rates

CIRCLE = "circle"
HOLD = "hold"


@dataclass(frozen=True)
class TipPath:
    """A circle in a horizontal plane, or a held point.

    Attributes: mode ("circle" or "hold"); radius (m); rate (rad/s); centre (m, 3);
    hold_tip (m, 3) for hold mode.
    """

    mode: str = CIRCLE
    radius: float = 0.1
    rate: float = 3.0
    centre: tuple[float, float, float] = (0.0, 0.0, 0.147)
    hold_tip: tuple[float, float, float] = (0.1 * math.sin(0.0), 0.1 * math.cos(0.0), 0.147)

    def __post_init__(self) -> None:
        if self.mode not in (CIRCLE, HOLD):
            raise ValueError(f"mode = {self.mode!r} must be 'circle' or 'hold'")
        for name in ("radius", "rate"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} = {getattr(self, name)} is not finite")
        for name in ("centre", "hold_tip"):
            for i, v in enumerate(getattr(self, name)):
                if not math.isfinite(v):
                    raise ValueError(f"{name}[{i + 1}] = {v} is not finite")

    def tip(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tip position (m), velocity (m/s) and acceleration (m/s^2) at time t (s)."""
        return tuple(np.array(v) for v in self._tip_floats(t))

    def _tip_floats(self, t: float) -> tuple[list[float], list[float], list[float]]:
        if self.mode == HOLD:
            return [float(v) for v in self.hold_tip], [0.0] * 3, [0.0] * 3
        R, w = self.radius, self.rate
        s, c = math.sin(w * t), math.cos(w * t)
        cx, cy, cz = self.centre
        return ([cx + R * s, cy + R * c, cz], [R * w * c, -R * w * s, 0.0],
                [-R * w * w * s, -R * w * w * c, 0.0])

    def reference(self, t: float, L0: float, r: float) -> Reference:
        """q_d, qd_d, qdd_d at time t for an arm of nominal length L0 and radius r (m)."""
        return self.reference_and_tip(t, L0, r)[0]

    def reference_and_tip(self, t: float, L0: float, r: float) -> tuple[Reference, list[float]]:
        """``reference`` and the tip position (m) it comes from, from one evaluation."""
        tip, rate, accel = self._tip_floats(t)
        return Reference(*inverse_kinematics_rates(tip, rate, accel, L0, r)), tip
