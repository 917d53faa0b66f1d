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
from .kernels import arm_geometry, atanc_series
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


class PathEvaluator:
    """``TipPath.reference_and_tip`` of one arm (L0, r in m) as one array (12,): q_d (m),
    qd_d (m/s), qdd_d (m/s^2), tip_d (m). With ``kernels`` (``softarm.kernels.load()``) the
    compiled ``tip_reference`` computes it; without, or for a call it declines (a tip at or
    below the base, where the reference raises its ValueError), the reference does."""

    def __init__(self, path: TipPath, L0: float, r: float, kernels=None) -> None:
        self.path, self.L0, self.r, self.kernels = path, float(L0), float(r), kernels
        if kernels is not None:
            self._path = np.array([1.0 if path.mode == HOLD else 0.0, path.radius, path.rate,
                                   *path.centre, *path.hold_tip], dtype=float)
            self._arm, self._atanc = arm_geometry(L0, r), atanc_series()

    def evaluate(self, t: float) -> np.ndarray:
        """q_d, qd_d, qdd_d and tip_d at time t (s), concatenated."""
        out = np.empty(12)
        if self.kernels is not None and not self.kernels.tip_reference(
                float(t), self._path, self._arm, self._atanc, out):
            return out
        ref, tip = self.path.reference_and_tip(t, self.L0, self.r)
        out[0:3], out[3:6], out[6:9], out[9:12] = ref.q_d, ref.qd_d, ref.qdd_d, tip
        return out
