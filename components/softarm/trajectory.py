"""Desired tip path and its actuator-space image (paper Eq. 18, MODEL.md "Task and trajectory").

Circle mode: tip_d(t) = centre + (R sin(w t), R cos(w t), 0), the paper's R = 0.1 m,
w = 3 rad/s, centre (0, 0, 0.147) m. Hold mode: tip_d(t) = a fixed point (regulation).
q_d, qd_d, qdd_d come from the exact constant-curvature inverse kinematics, differentiated
exactly (``kinematics.inverse_kinematics_rates``). For an arm of n sections the tip has
3 coordinates and the arm 3n actuators: a redundancy rule resolves it (``RULES``); the
default, and so far the only one, is MODEL.md's uniform-curvature rule
(``kinematics.inverse_kinematics_sections``), in closed form with exact derivatives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .controllers import Reference
from .kernels import arm_geometry, atanc_series
from .kinematics import (
    REDUNDANCY_RULES,
    UNIFORM_CURVATURE,
    inverse_kinematics_rates,
    inverse_kinematics_sections,
)

CIRCLE = "circle"
HOLD = "hold"

#: the redundancy rules for n sections (the FMU's ``redundancy`` parameter)
RULES = REDUNDANCY_RULES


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
    """``TipPath.reference_and_tip`` of an arm as one array (9n + 3,): q_d (m), qd_d (m/s),
    qdd_d (m/s^2) (3n each), tip_d (m). L0, r: the sections' lengths and radii (m; a number
    for one section); ``rule``: the redundancy rule for n > 1 (``RULES``). With ``kernels``
    (``softarm.kernels.load()``) the compiled ``tip_reference`` computes it; without, or for
    a call it declines (a tip at or below the base, where the reference raises its
    ValueError), the reference does."""

    def __init__(self, path: TipPath, L0, r, kernels=None,
                 rule: int = UNIFORM_CURVATURE) -> None:
        if rule not in RULES:
            raise ValueError(f"redundancy = {rule!r} is not a rule: " + "; ".join(
                f"{k} = {v}" for k, v in RULES.items()))
        self.path, self.kernels, self.rule = path, kernels, rule
        self.L0 = np.atleast_1d(np.asarray(L0, float)).copy()
        self.r = np.atleast_1d(np.asarray(r, float)).copy()
        self.size = 3 * self.L0.size
        if kernels is not None:
            self._path = np.array([1.0 if path.mode == HOLD else 0.0, path.radius, path.rate,
                                   *path.centre, *path.hold_tip], dtype=float)
            self._arm, self._atanc = arm_geometry(self.L0, self.r), atanc_series()

    def evaluate(self, t: float) -> np.ndarray:
        """q_d, qd_d, qdd_d and tip_d at time t (s), concatenated."""
        N = self.size
        out = np.empty(3 * N + 3)
        if self.kernels is not None and not self.kernels.tip_reference(
                float(t), self._path, self._arm, self._atanc, out):
            return out
        if N == 3:
            ref, tip = self.path.reference_and_tip(t, float(self.L0[0]), float(self.r[0]))
            q_d, qd_d, qdd_d = ref.q_d, ref.qd_d, ref.qdd_d
        else:
            tip, rate, accel = self.path._tip_floats(t)
            q_d, qd_d, qdd_d = inverse_kinematics_sections(tip, rate, accel, self.L0, self.r)
        out[0:N], out[N:2 * N], out[2 * N:3 * N], out[3 * N:] = q_d, qd_d, qdd_d, tip
        return out
