"""High-gain observer of the actuator rates (paper Sec. V-A; Khalil, Nonlinear Systems).

With y the measured q and Theta0 the observer's nominal model of qdd,

    q_hat'  = qd_hat + g1 (y - q_hat)
    qd_hat' = Theta0(q_hat, qd_hat, tau [, h]) + g2 (y - q_hat)

Theta0 = M0^-1 (tau - C0 qd_hat - D0 qd_hat - K0 q_hat - G0 [- h]) uses the observer's own
parameters (the nominal, possibly wrong model) and, in study 4's ideal case, the measured
hysteresis force h. With g1 = 2/eps, g2 = 1/eps^2 the estimation error of an exact model
obeys e'' + g1 e' + g2 e = 0: a double pole at -1/eps (MODEL.md defaults: eps = 2 ms on the
uncertain model, 10 ms for the exact one). Gains obey g2 >> g1 >> 1 for small eps.

The observer state is integrated as the plant's (ROS34PW2 under error control by default,
or ROS2 in fixed substeps; see ``integrator``) with W = the stiff part of its Jacobian, so
gains of a few thousand 1/s stay stable at millisecond steps. As in the plant,
the six states are plain floats and Theta0 is ``ArmDynamics._forward``: numpy's per-call
overhead would cost more than the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

from .bounds import BOUNDS
from .dynamics import ArmDynamics
from .integrator import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    GAMMA,
    GAMMA_W,
    METHOD_ROS2,
    METHOD_ROS34PW2,
    advance_adaptive,
    inverse3_symmetric,
    ros2_step,
    ros34pw2_step,
    substeps,
)
from .kernels import constants, series, tableau
from .kernels import plain as plain_kernels
from .parameters import ArmParameters
from .plant import PlantStateError, check_integration_settings
from .sections import ChainDynamics, SectionedArm, outside_model

DEFAULT_EPS = 2e-3


def gains_from_eps(eps: float) -> tuple[float, float]:
    """(g1, g2) = (2/eps, 1/eps^2): the error poles at a double -1/eps."""
    if not (math.isfinite(eps) and eps > 0):
        raise ValueError(f"eps = {eps} must be a finite number > 0")
    return 2.0 / eps, 1.0 / eps**2


def _floats(values) -> list[float]:
    return values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]


class HighGainObserver:
    """Args: model_params (nominal model), g1 (1/s), g2 (1/s^2), use_hysteresis (subtract
    the measured h in Theta0), q0 and qd0 initial estimates, and the integration settings
    as the plant's (``SoftArmModel``): max_step (s), method, rtol (1), atol (m, m/s), and
    ``kernels`` (the compiled module, or None for this reference).

    The estimate ``x_hat`` and the step-size controller's proposal ``h_next`` (s) are the
    observer's state."""

    def __init__(self, model_params: ArmParameters | None = None, g1: float | None = None,
                 g2: float | None = None, use_hysteresis: bool = False,
                 max_step: float = 1e-3, q0=None, qd0=None, method: int = METHOD_ROS34PW2,
                 rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                 kernels=None) -> None:
        self._settings(g1, g2, use_hysteresis, max_step, method, rtol, atol, q0, qd0, 3)
        self.model = ArmDynamics(model_params or ArmParameters(hysteresis=False))
        p = self.model.params
        self._K, self._D = p.K.tolist(), p.D.tolist()
        self.kernels = kernels
        if kernels is not None:  # the kernels' arguments, built once; inputs: see advance
            self._args = (float(max_step), int(method), constants(p, self.model), series(),
                          tableau())
            self._inputs = np.zeros(12)
            self._inputs[9:] = self.g1, self.g2, 1.0 if self.use_hysteresis else 0.0
            self._x, self._stats = np.empty(6), np.empty(3)

    def _settings(self, g1, g2, use_hysteresis, max_step, method, rtol, atol, q0, qd0,
                  actuators: int) -> None:
        """The gains (checked), the integration settings (checked) and the initial
        estimate of ``actuators`` actuators: what every observer sets up alike."""
        default_g1, default_g2 = gains_from_eps(DEFAULT_EPS)
        self.g1 = default_g1 if g1 is None else float(g1)
        self.g2 = default_g2 if g2 is None else float(g2)
        for name in ("g1", "g2"):
            BOUNDS[name].check(name, getattr(self, name))
        check_integration_settings(method, rtol, atol, max_step)
        self.use_hysteresis = bool(use_hysteresis)
        self.max_step, self.method, self.rtol, self.atol = max_step, method, rtol, atol
        self.h_next = max_step
        self.steps_accepted = self.steps_rejected = 0  # diagnostics (not part of the state)
        q0 = np.zeros(actuators) if q0 is None else np.asarray(q0, float)
        qd0 = np.zeros(actuators) if qd0 is None else np.asarray(qd0, float)
        self.x_hat = np.concatenate([q0, qd0])

    @property
    def q_hat(self) -> np.ndarray:
        return self.x_hat[:3].copy()

    @property
    def qd_hat(self) -> np.ndarray:
        return self.x_hat[3:].copy()

    def derivative(self, x_hat, y, tau, h=None) -> list[float]:
        """d x_hat / dt for measurement y (m), force tau (N) and hysteresis force h (N)."""
        return self._derivative(_floats(x_hat), _floats(y), _floats(tau),
                                None if h is None else _floats(h))[0]

    def _derivative(self, x, y, tau, h, with_mass: bool = False):
        """``derivative`` on plain floats, and the mass matrix (nested lists) if asked."""
        q1, q2, q3, v1, v2, v3 = x
        (K1, K2, K3), (D1, D2, D3) = self._K, self._D
        f1 = tau[0] - D1 * v1 - K1 * q1
        f2 = tau[1] - D2 * v2 - K2 * q2
        f3 = tau[2] - D3 * v3 - K3 * q3
        if self.use_hysteresis:
            f1, f2, f3 = f1 - h[0], f2 - h[1], f3 - h[2]
        e1, e2, e3 = y[0] - q1, y[1] - q2, y[2] - q3
        try:
            qdd1, qdd2, qdd3, M = self.model._forward(q1, q2, q3, v1, v2, v3, f1, f2, f3,
                                                      with_mass)
        except ValueError as exc:  # the estimate left the model's domain (L <= 0)
            raise PlantStateError(str(exc)) from None
        g1, g2 = self.g1, self.g2
        return [v1 + g1 * e1, v2 + g1 * e2, v3 + g1 * e3,
                qdd1 + g2 * e1, qdd2 + g2 * e2, qdd3 + g2 * e3], M

    def _w_solver(self, gh: float, M):
        """v -> (I - gh W)^-1 v for the stiff part W of the Jacobian (gh = the method's
        gamma times the step),
        W = [[-g1 I, I], [-(g2 I + M^-1 K), -M^-1 D]] (the Coriolis and gravity
        derivatives left out). Eliminating kq = c (rq + gh kv), c = 1 / (1 + gh g1), leaves

            ((1 + gh^2 c g2) M + gh D + gh^2 c K) kv = M (rv - gh c g2 rq) - gh c K rq;

        M is the mass matrix at the start of the step, nested lists."""
        c = 1.0 / (1.0 + gh * self.g1)
        gc = gh * c
        gcg2 = gc * self.g2
        scale = 1.0 + gh * gcg2
        (m11, m12, m13), (_, m22, m23), (_, _, m33) = M
        (K1, K2, K3), (D1, D2, D3) = self._K, self._D
        w11, w12, w13, w22, w23, w33 = inverse3_symmetric(
            scale * m11 + gh * D1 + gh * gc * K1, scale * m12, scale * m13,
            scale * m22 + gh * D2 + gh * gc * K2, scale * m23,
            scale * m33 + gh * D3 + gh * gc * K3)
        gk1, gk2, gk3 = gc * K1, gc * K2, gc * K3

        def solve(r):
            rq1, rq2, rq3, rv1, rv2, rv3 = r
            p1, p2, p3 = rv1 - gcg2 * rq1, rv2 - gcg2 * rq2, rv3 - gcg2 * rq3
            b1 = m11 * p1 + m12 * p2 + m13 * p3 - gk1 * rq1
            b2 = m12 * p1 + m22 * p2 + m23 * p3 - gk2 * rq2
            b3 = m13 * p1 + m23 * p2 + m33 * p3 - gk3 * rq3
            kv1 = w11 * b1 + w12 * b2 + w13 * b3
            kv2 = w12 * b1 + w22 * b2 + w23 * b3
            kv3 = w13 * b1 + w23 * b2 + w33 * b3
            return [c * (rq1 + gh * kv1), c * (rq2 + gh * kv2), c * (rq3 + gh * kv3),
                    kv1, kv2, kv3]

        return solve

    def advance(self, y, tau, interval: float, h=None) -> None:
        """Integrate the estimate over ``interval`` s with y, tau, h held (ZOH); with
        ``kernels``, compiled (a call they decline is redone here, as in the plant)."""
        if self.kernels is not None and self._advance_compiled(y, tau, interval, h):
            return
        y, tau = _floats(y), _floats(tau)
        h = _floats(h) if self.use_hysteresis else None

        def f(x):
            return self._derivative(x, y, tau, h)[0]

        x = self.x_hat.tolist()
        if self.method == METHOD_ROS2:
            n = substeps(interval, self.max_step)
            step = interval / n
            for _ in range(n):
                f0, M = self._derivative(x, y, tau, h, True)  # stage 1 shares M with W
                x = ros2_step(f, self._w_solver(GAMMA * step, M), x, step, f0)
            accepted, rejected = n, 0
        else:
            def step(x, dt):
                f0, M = self._derivative(x, y, tau, h, True)
                return ros34pw2_step(f, self._w_solver(GAMMA_W * dt, M), x, dt, f0)

            x, self.h_next, accepted, rejected = advance_adaptive(
                step, x, interval, self.h_next, self.rtol, self.atol, self.max_step)
        self.x_hat = np.array(x)
        self.steps_accepted += accepted
        self.steps_rejected += rejected

    def _advance_compiled(self, y, tau, interval: float, h) -> bool:
        max_step, method, c, shape_series, tab = self._args
        inputs, x, stats = self._inputs, self._x, self._stats
        inputs[0:3], inputs[3:6] = y, tau
        if self.use_hysteresis:
            inputs[6:9] = h
        x[:] = self.x_hat
        status = self.kernels.observer_advance(x, inputs, float(interval), float(self.h_next),
                                               float(self.rtol), float(self.atol), max_step,
                                               method, c, shape_series, tab, stats)
        if status:
            return False
        self.x_hat = x.copy()
        if method != METHOD_ROS2:
            self.h_next = float(stats[0])
        self.steps_accepted += int(stats[1])
        self.steps_rejected += int(stats[2])
        return True

    def state(self) -> np.ndarray:
        """The estimate x_hat = (q_hat, qd_hat) (m, m/s)."""
        return self.x_hat.copy()

    def set_state(self, state, h_next: float | None = None) -> None:
        """Restore x_hat and, when given, the step-size controller's proposal (s)."""
        self.x_hat = np.array(state, float)
        if h_next is not None:
            self.h_next = float(h_next)


class SectionedObserver(HighGainObserver):
    """The high-gain observer of an arm of n sections: the same law and integrators on
    3n actuators, Theta0 the chain's forward dynamics (``softarm.sections``) of the nominal
    arm ``model_params`` (a SectionedArm). The kernels run compiled, or plainly without
    numba (``kernels`` then stays None: no compiled step path)."""

    def __init__(self, model_params: SectionedArm, g1: float | None = None,
                 g2: float | None = None, use_hysteresis: bool = False,
                 max_step: float = 1e-3, q0=None, qd0=None, method: int = METHOD_ROS34PW2,
                 rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                 kernels=None) -> None:
        N = 3 * model_params.n
        self._settings(g1, g2, use_hysteresis, max_step, method, rtol, atol, q0, qd0, N)
        self.arm = model_params
        self.kernels = kernels
        self._module = kernels if kernels is not None else plain_kernels()
        self.model = ChainDynamics(model_params, self._module)
        self._args = (float(max_step), int(method), self.model.constants, self.model.series,
                      tableau())
        self._inputs = np.zeros(3 * N + 3)
        self._inputs[3 * N:] = self.g1, self.g2, 1.0 if self.use_hysteresis else 0.0
        self._x, self._stats = np.empty(2 * N), np.empty(3)

    def derivative(self, x_hat, y, tau, h=None) -> np.ndarray:
        """d x_hat / dt for measurement y (m), force tau (N) and hysteresis force h (N)."""
        N = self.model.size
        inputs = self._inputs.copy()
        inputs[0:N], inputs[N:2 * N] = y, tau
        if self.use_hysteresis:
            inputs[2 * N:3 * N] = h
        out = np.empty(2 * N)
        m = self._module
        status = m._rhs(m.CHAIN_OBSERVER, np.ascontiguousarray(x_hat, dtype=float), inputs,
                        self.model.constants, self.model.series,
                        np.empty(int(m.chain_work_size(self.arm.n))), False,
                        np.empty(int(m.chain_w_size(self.arm.n))), out)
        if status:
            raise PlantStateError(outside_model(self.arm, x_hat[:N]))
        return out

    def advance(self, y, tau, interval: float, h=None) -> None:
        """Integrate the estimate over ``interval`` s with y, tau, h held (ZOH)."""
        max_step, method, c, shape_series, tab = self._args
        inputs, x, stats = self._inputs, self._x, self._stats
        N = self.model.size
        inputs[0:N], inputs[N:2 * N] = y, tau
        if self.use_hysteresis:
            inputs[2 * N:3 * N] = h
        x[:] = self.x_hat
        if self._module.observer_advance(x, inputs, float(interval), float(self.h_next),
                                         float(self.rtol), float(self.atol), max_step, method,
                                         c, shape_series, tab, stats):
            outside = outside_model(self.arm, x[:N], strict=True)
            raise PlantStateError(outside or f"the observer's step of {interval} s failed "
                                  "(its estimate diverged or left the model's domain)")
        self.x_hat = x.copy()
        if method != METHOD_ROS2:
            self.h_next = float(stats[0])
        self.steps_accepted += int(stats[1])
        self.steps_rejected += int(stats[2])
