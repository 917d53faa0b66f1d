"""High-gain observer of the actuator rates (paper Sec. V-A; Khalil, Nonlinear Systems).

With y the measured q and Theta0 the observer's nominal model of qdd,

    q_hat'  = qd_hat + g1 (y - q_hat)
    qd_hat' = Theta0(q_hat, qd_hat, tau [, h]) + g2 (y - q_hat)

Theta0 = M0^-1 (tau - C0 qd_hat - D0 qd_hat - K0 q_hat - G0 [- h]) uses the observer's own
parameters (the nominal, possibly wrong model) and, in study 4's ideal case, the measured
hysteresis force h. With g1 = 2/eps, g2 = 1/eps^2 the estimation error of an exact model
obeys e'' + g1 e' + g2 e = 0: a double pole at -1/eps (MODEL.md defaults: eps = 2 ms on the
uncertain model, 10 ms for the exact one). Gains obey g2 >> g1 >> 1 for small eps.

The observer state is integrated by ROS2 (as the plant) with W = the stiff part of its
Jacobian, so gains of a few thousand 1/s stay stable at millisecond steps.
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import ArmDynamics
from .integrator import GAMMA, ros2_step, substeps
from .parameters import ArmParameters

DEFAULT_EPS = 2e-3


def gains_from_eps(eps: float) -> tuple[float, float]:
    """(g1, g2) = (2/eps, 1/eps^2): the error poles at a double -1/eps."""
    if not (math.isfinite(eps) and eps > 0):
        raise ValueError(f"eps = {eps} must be a finite number > 0")
    return 2.0 / eps, 1.0 / eps**2


class HighGainObserver:
    """Args: model_params (nominal model), g1 (1/s), g2 (1/s^2), use_hysteresis (subtract
    the measured h in Theta0), max_step (s, ROS2 substep), q0 and qd0 initial estimates."""

    def __init__(self, model_params: ArmParameters | None = None, g1: float | None = None,
                 g2: float | None = None, use_hysteresis: bool = False,
                 max_step: float = 1e-3, q0=None, qd0=None) -> None:
        default_g1, default_g2 = gains_from_eps(DEFAULT_EPS)
        self.g1 = default_g1 if g1 is None else float(g1)
        self.g2 = default_g2 if g2 is None else float(g2)
        for name in ("g1", "g2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v} must be a finite number > 0")
        if not (math.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step = {max_step} must be a finite number > 0")
        self.model = ArmDynamics(model_params or ArmParameters(hysteresis=False))
        self.use_hysteresis = bool(use_hysteresis)
        self.max_step = max_step
        q0 = np.zeros(3) if q0 is None else np.asarray(q0, float)
        qd0 = np.zeros(3) if qd0 is None else np.asarray(qd0, float)
        self.x_hat = np.concatenate([q0, qd0])

    @property
    def q_hat(self) -> np.ndarray:
        return self.x_hat[:3].copy()

    @property
    def qd_hat(self) -> np.ndarray:
        return self.x_hat[3:].copy()

    def derivative(self, x_hat, y, tau, h=None) -> np.ndarray:
        """d x_hat / dt for measurement y (m), force tau (N) and hysteresis force h (N)."""
        q, qd = x_hat[:3], x_hat[3:]
        p = self.model.params
        force = np.asarray(tau, float) - p.D * qd - p.K * q
        if self.use_hysteresis:
            force = force - np.asarray(h, float)
        innovation = np.asarray(y, float) - q
        qdd = self.model.accelerations(q, qd, force)
        return np.concatenate([qd + self.g1 * innovation, qdd + self.g2 * innovation])

    def _w_solver(self, x_hat, step: float):
        gh = GAMMA * step
        M = self.model.mass_matrix(x_hat[:3])
        p = self.model.params
        c = 1.0 / (1.0 + gh * self.g1)
        stiffness = self.g2 * M + np.diag(p.K)
        W = M + gh * np.diag(p.D) + gh * gh * c * stiffness
        W_inv = np.linalg.inv(W)

        def solve(r):
            rq, rv = r[:3], r[3:]
            kv = W_inv @ (M @ rv - gh * c * (stiffness @ rq))
            return np.concatenate([c * (rq + gh * kv), kv])

        return solve

    def advance(self, y, tau, interval: float, h=None) -> None:
        """Integrate the estimate over ``interval`` s with y, tau, h held (ZOH)."""
        n = substeps(interval, self.max_step)
        step = interval / n

        def f(x):
            return self.derivative(x, y, tau, h)

        x = self.x_hat
        for _ in range(n):
            x = ros2_step(f, self._w_solver(x, step), x, step)
        self.x_hat = x

    def state(self) -> np.ndarray:
        return self.x_hat.copy()

    def set_state(self, state) -> None:
        self.x_hat = np.array(state, float)
