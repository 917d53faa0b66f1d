"""The soft arm plant as a first-order system, x = (q, qd, h), stepped by ROS2.

    q'  = qd
    qd' = M(q)^-1 (tau - C(q, qd) qd - D qd - K q - G(q) - H)      (paper Eq. 9)
    h'  = Bouc-Wen rate (hysteresis), or 0 when hysteresis is off

``SoftArmModel.advance`` integrates over one communication interval with tau held
constant (zero-order hold), in equal ROS2 substeps of at most ``max_step`` seconds.
The W-matrix of ROS2 is the stiff part of the Jacobian at the start of each substep:
the elastic, damping and hysteresis couplings with the mass matrix frozen
(d qd'/dq ~ -M^-1 K, d qd'/dqd ~ -M^-1 D, and the Bouc-Wen slopes). The Coriolis and
gravity derivatives are left out; ROS2 keeps second order for any W.

The state and every intermediate are plain Python floats: with three actuators, numpy's
per-call overhead would cost more than the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import ArmDynamics
from .hysteresis import bouc_wen_rate, bouc_wen_slopes
from .integrator import GAMMA, IntegrationError, ros2_step, substeps
from .kinematics import inverse_kinematics, tip_position
from .parameters import INITIAL_TIP, ArmParameters

#: Default largest internal step (s): one substep per 1 ms communication step.
DEFAULT_MAX_STEP = 1e-3


class PlantStateError(RuntimeError):
    """The plant reached a state the model cannot represent (e.g. arc length <= 0)."""


class SoftArmModel:
    """The plant model with fixed parameters; stateless (the state x is passed in).

    Args:
        params: physical parameters (defaults: the paper's).
        max_step: largest internal ROS2 step, s; the accuracy knob (global error O(max_step^2)).
    """

    def __init__(self, params: ArmParameters | None = None,
                 max_step: float = DEFAULT_MAX_STEP) -> None:
        if not (math.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step = {max_step} must be a finite number > 0")
        self.params = params or ArmParameters()
        self.dynamics = ArmDynamics(self.params)
        self.max_step = max_step
        p = self.params
        self._K, self._D = p.K.tolist(), p.D.tolist()
        self._bw = (p.alpha_h.tolist(), p.beta_h.tolist(), p.gamma_h.tolist())

    # -- state helpers ---------------------------------------------------------------
    def initial_state(self, q0=None, qd0=None, h0=None) -> np.ndarray:
        """x0 = (q0, qd0, h0); q0 defaults to rest at the paper's initial tip (MODEL.md)."""
        p = self.params
        q0 = inverse_kinematics(INITIAL_TIP, p.L0, p.r) if q0 is None else q0
        qd0 = np.zeros(3) if qd0 is None else qd0
        h0 = np.zeros(3) if h0 is None else h0
        return np.concatenate([np.asarray(q0, float), np.asarray(qd0, float),
                               np.asarray(h0, float)])

    def tip(self, x) -> np.ndarray:
        """Tip position (m) of state x."""
        return tip_position(np.asarray(x[:3], float), self.params.L0, self.params.r)

    # -- right-hand side ----------------------------------------------------------------
    def derivative(self, x, tau) -> list[float]:
        """dx/dt for state x (9,) under actuator forces tau (3,), N."""
        return self._derivative(x, tau)[0]

    def _derivative(self, x, tau, with_mass: bool = False):
        if isinstance(x, np.ndarray):
            x = x.tolist()
        q, qd, h = x[0:3], x[3:6], x[6:9]
        force = [t - d * v - k * x for t, d, v, k, x in zip(tau, self._D, qd, self._K, q)]
        if self.params.hysteresis:
            force = [f - hi for f, hi in zip(force, h)]
            h_rate = bouc_wen_rate(qd, h, *self._bw)
        else:
            h_rate = [0.0, 0.0, 0.0]
        try:
            qdd, M = self.dynamics.forward(q, qd, force, with_mass)
        except ValueError as exc:
            raise PlantStateError(str(exc)) from None
        return [*qd, *qdd, *h_rate], M

    def _w_solver(self, x, step: float, M):
        """(I - GAMMA step W)^-1 for the stiff part W of the Jacobian at x (see module doc);
        M is the mass matrix at x as nested lists."""
        gh = GAMMA * step
        qd, h = x[3:6], x[6:9]
        K, D = self._K, self._D
        hysteresis = self.params.hysteresis
        if hysteresis:
            slope_qd, slope_h = bouc_wen_slopes(qd, h, *self._bw)
            # Only the damping part of dh'/dh: 1 - gh*slope stays >= 1.
            den = [1.0 - gh * min(s, 0.0) for s in slope_h]
            coupling = [gh * gh * s / d for s, d in zip(slope_qd, den)]
        else:
            coupling = [0.0] * 3
        W = [row[:] for row in M]
        for i in range(3):
            W[i][i] += gh * D[i] + gh * gh * K[i] + coupling[i]
        W_inv = _inverse3(W)

        def solve(r):
            rq0, rq1, rq2, rv0, rv1, rv2, rh0, rh1, rh2 = r.tolist()
            rhs = [m0 * rv0 + m1 * rv1 + m2 * rv2 for m0, m1, m2 in M]
            rhs = [b - gh * k * rq for b, k, rq in zip(rhs, K, (rq0, rq1, rq2))]
            if hysteresis:
                rhs = [b - gh * rh / d for b, rh, d in zip(rhs, (rh0, rh1, rh2), den)]
            kv = [w0 * rhs[0] + w1 * rhs[1] + w2 * rhs[2] for w0, w1, w2 in W_inv]
            kq = [rq0 + gh * kv[0], rq1 + gh * kv[1], rq2 + gh * kv[2]]
            if hysteresis:
                kh = [(rh + gh * s * v) / d
                      for rh, s, v, d in zip((rh0, rh1, rh2), slope_qd, kv, den)]
            else:
                kh = [0.0, 0.0, 0.0]
            return np.array(kq + kv + kh)

        return solve

    def advance(self, x, tau, interval: float) -> np.ndarray:
        """State after ``interval`` seconds with tau (N) held constant.

        Raises PlantStateError when the state leaves the model's domain and
        IntegrationError when the integrator produces a non-finite state.
        """
        tau = [float(t) for t in tau]
        n = substeps(interval, self.max_step)
        step = interval / n
        y = np.asarray(x, float)

        def f(state):
            return np.array(self._derivative(state, tau)[0])

        for _ in range(n):
            listed = y.tolist()
            f0, M = self._derivative(listed, tau, with_mass=True)
            y = ros2_step(f, self._w_solver(listed, step, M), y, step, f0=np.array(f0))
        return y


def _inverse3(a):
    """Inverse of a 3 x 3 matrix given as nested lists (adjugate / determinant)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0 or not math.isfinite(det):
        raise IntegrationError(f"singular iteration matrix (det = {det})")
    inv = 1.0 / det
    return [
        [c00 * inv, (a02 * a21 - a01 * a22) * inv, (a01 * a12 - a02 * a11) * inv],
        [c01 * inv, (a00 * a22 - a02 * a20) * inv, (a02 * a10 - a00 * a12) * inv],
        [c02 * inv, (a01 * a20 - a00 * a21) * inv, (a00 * a11 - a01 * a10) * inv],
    ]


__all__ = ["SoftArmModel", "PlantStateError", "IntegrationError", "DEFAULT_MAX_STEP"]
