"""The soft arm plant as a first-order system, x = (q, qd, h), stepped by a Rosenbrock-W method.

    q'  = qd
    qd' = M(q)^-1 (tau - C(q, qd) qd - D qd - K q - G(q) - H)      (paper Eq. 9)
    h'  = Bouc-Wen rate (hysteresis), or 0 when hysteresis is off

``SoftArmModel.advance`` integrates over one communication interval with tau held
constant (zero-order hold): by default with ROS34PW2 under error control (``rtol``,
``atol``, steps of at most ``max_step``), or with ``method=METHOD_ROS2`` in equal ROS2
substeps of at most ``max_step`` seconds (see ``integrator``).
The W-matrix is the stiff part of the Jacobian at the start of each step:
the elastic, damping and hysteresis couplings with the mass matrix frozen
(d qd'/dq ~ -M^-1 K, d qd'/dqd ~ -M^-1 D, and the Bouc-Wen slopes). The Coriolis and
gravity derivatives are left out; ROS2 keeps second order for any W.

The state and every intermediate are plain Python floats: with three actuators, numpy's
per-call overhead (about 1 us here) would cost more than the arithmetic. The hot path also
unpacks lists into named locals instead of slicing and zipping them, which costs several
times less in CPython.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .bounds import BOUNDS
from .dynamics import SERIES_MAX_PHI, ArmDynamics
from .hysteresis import lane_rate, lane_slopes
from .integrator import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    GAMMA,
    GAMMA_W,
    MAX_TRIES_PER_CALL,
    METHOD_ROS2,
    METHOD_ROS34PW2,
    METHODS,
    IntegrationError,
    advance_adaptive,
    inverse3_symmetric,
    ros34pw2_step,
    substeps,
)
from .kernels import constants, series, tableau
from .kernels import plain as plain_kernels
from .kinematics import inverse_kinematics, tip_position
from .parameters import INITIAL_TIP, ArmParameters
from .sections import ChainDynamics, SectionedArm, outside_model

#: Default largest internal step (s): the cap of the error-controlled steps, and ROS2's
#: substep (one per 1 ms communication step).
DEFAULT_MAX_STEP = 1e-3


class PlantStateError(RuntimeError):
    """The plant reached a state the model cannot represent (e.g. arc length <= 0)."""


class Advanced(NamedTuple):
    """Result of one communication interval: the state, the step-size controller's proposal
    for the next interval (s; ``max_step`` for ROS2) and the internal steps taken."""

    y: list[float]
    h_next: float
    accepted: int
    rejected: int


def check_integration_settings(method: int, rtol: float, atol: float, max_step: float) -> None:
    """ValueError naming the first invalid integration parameter (the FMUs' messages)."""
    if method not in METHODS:  # also refuses 1.5, which the range of bounds.METHOD holds
        raise ValueError(BOUNDS["method"].message("method", method))
    for name, value in (("max_step", max_step), ("rtol", rtol), ("atol", atol)):
        BOUNDS[name].check(name, value)


class SoftArmModel:
    """The plant model with fixed parameters; stateless (the state x is passed in).

    Args:
        params: physical parameters (defaults: the paper's).
        max_step: largest internal step, s (ROS2: the substep, global error O(max_step^2)).
        method: ``integrator.METHOD_ROS34PW2`` (default, error-controlled) or ``METHOD_ROS2``.
        rtol: relative tolerance of the local error per step (ROS34PW2), dimensionless.
        atol: absolute tolerance of the local error per step, in each state's own unit
            (m for q, m/s for qd, N for h).
        kernels: ``softarm.kernels.load()``'s compiled module (None: this pure-Python
            reference); ``advance_floats`` then runs compiled and agrees to rounding.
    """

    def __init__(self, params: ArmParameters | None = None,
                 max_step: float = DEFAULT_MAX_STEP, method: int = METHOD_ROS34PW2,
                 rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                 kernels=None) -> None:
        check_integration_settings(method, rtol, atol, max_step)
        self.params = params or ArmParameters()
        self.dynamics = ArmDynamics(self.params)
        self.max_step, self.method, self.rtol, self.atol = max_step, method, rtol, atol
        p = self.params
        self._K, self._D = p.K.tolist(), p.D.tolist()
        self._bw = (p.alpha_h.tolist(), p.beta_h.tolist(), p.gamma_h.tolist())
        self._hysteresis = bool(p.hysteresis)
        self.kernels = kernels
        if kernels is not None:  # the kernels' arguments, built once
            self._args = (float(max_step), int(method), constants(p, self.dynamics), series(),
                          tableau())
            self._y, self._tau, self._stats = np.empty(9), np.empty(3), np.empty(3)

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
        q1, q2, q3, v1, v2, v3, h1, h2, h3 = x
        t1, t2, t3 = tau
        (K1, K2, K3), (D1, D2, D3) = self._K, self._D
        # the generalized force that ArmDynamics.forward balances: tau - D qd - K q - H
        f1 = t1 - D1 * v1 - K1 * q1
        f2 = t2 - D2 * v2 - K2 * q2
        f3 = t3 - D3 * v3 - K3 * q3
        if self._hysteresis:
            f1, f2, f3 = f1 - h1, f2 - h2, f3 - h3
            (al1, al2, al3), (be1, be2, be3), (ga1, ga2, ga3) = self._bw
            hr1 = lane_rate(v1, h1, al1, be1, ga1)
            hr2 = lane_rate(v2, h2, al2, be2, ga2)
            hr3 = lane_rate(v3, h3, al3, be3, ga3)
        else:
            hr1 = hr2 = hr3 = 0.0
        try:
            qdd1, qdd2, qdd3, M = self.dynamics._forward(q1, q2, q3, v1, v2, v3, f1, f2, f3,
                                                         with_mass)
        except ValueError as exc:
            raise PlantStateError(str(exc)) from None
        return [v1, v2, v3, qdd1, qdd2, qdd3, hr1, hr2, hr3], M

    def _w_solver(self, x, gh: float, M):
        """v -> (I - gh W)^-1 v on lists (gh = the method's gamma times the step), for the
        stiff part W of the Jacobian at x (see module doc); M is the mass matrix at x as
        nested lists.

        With kq = rq + gh kv and kh = (rh + gh s_qd kv) / den (den = 1 - gh s_h), the
        velocity block is (M + gh D + gh^2 K + gh^2 s_qd / den) kv = M rv - gh K rq - gh rh / den.
        Without hysteresis s_qd = s_h = 0, so kh = rh (which is then 0).
        """
        (m11, m12, m13), (_, m22, m23), (_, _, m33) = M
        (K1, K2, K3), (D1, D2, D3) = self._K, self._D
        if self._hysteresis:
            _, _, _, v1, v2, v3, h1, h2, h3 = x
            (al1, al2, al3), (be1, be2, be3), (ga1, ga2, ga3) = self._bw
            s1, sh1 = lane_slopes(v1, h1, al1, be1, ga1)
            s2, sh2 = lane_slopes(v2, h2, al2, be2, ga2)
            s3, sh3 = lane_slopes(v3, h3, al3, be3, ga3)
            # Only the damping part of dh'/dh: den = 1 - gh*slope stays >= 1; n = 1/den.
            n1 = 1.0 / (1.0 - gh * sh1) if sh1 < 0.0 else 1.0
            n2 = 1.0 / (1.0 - gh * sh2) if sh2 < 0.0 else 1.0
            n3 = 1.0 / (1.0 - gh * sh3) if sh3 < 0.0 else 1.0
        else:
            n1 = n2 = n3 = 1.0
            s1 = s2 = s3 = 0.0
        gh2 = gh * gh
        w11, w12, w13, w22, w23, w33 = inverse3_symmetric(
            m11 + gh * D1 + gh2 * (K1 + s1 * n1), m12, m13,
            m22 + gh * D2 + gh2 * (K2 + s2 * n2), m23,
            m33 + gh * D3 + gh2 * (K3 + s3 * n3))
        gk1, gk2, gk3 = gh * K1, gh * K2, gh * K3
        gn1, gn2, gn3 = gh * n1, gh * n2, gh * n3
        gs1, gs2, gs3 = gn1 * s1, gn2 * s2, gn3 * s3

        def solve(r):
            rq1, rq2, rq3, rv1, rv2, rv3, rh1, rh2, rh3 = r
            b1 = m11 * rv1 + m12 * rv2 + m13 * rv3 - gk1 * rq1 - gn1 * rh1
            b2 = m12 * rv1 + m22 * rv2 + m23 * rv3 - gk2 * rq2 - gn2 * rh2
            b3 = m13 * rv1 + m23 * rv2 + m33 * rv3 - gk3 * rq3 - gn3 * rh3
            kv1 = w11 * b1 + w12 * b2 + w13 * b3
            kv2 = w12 * b1 + w22 * b2 + w23 * b3
            kv3 = w13 * b1 + w23 * b2 + w33 * b3
            return [rq1 + gh * kv1, rq2 + gh * kv2, rq3 + gh * kv3, kv1, kv2, kv3,
                    n1 * rh1 + gs1 * kv1, n2 * rh2 + gs2 * kv2, n3 * rh3 + gs3 * kv3]

        return solve

    def advance(self, x, tau, interval: float) -> np.ndarray:
        """State after ``interval`` seconds with tau (N) held constant, the step-size
        controller starting afresh at ``max_step``.

        Raises PlantStateError when the state leaves the model's domain and
        IntegrationError when the integrator fails (non-finite state, work bound).
        """
        tau = tau.tolist() if isinstance(tau, np.ndarray) else [float(t) for t in tau]
        return np.array(self.advance_floats(np.asarray(x, float).tolist(), tau, interval).y)

    def advance_floats(self, y: list[float], tau: list[float], interval: float,
                       h_start: float = math.inf) -> Advanced:
        """``advance`` on plain floats, the FMU's hot path: the state (9 floats) after
        ``interval`` s under tau (3 floats, N), with the first try at ``h_start`` s (the
        previous interval's ``h_next``; capped at ``max_step``).

        With ``kernels`` (``softarm.kernels.load()``) the compiled ``plant_advance`` does it;
        a call it declines (kernel_code's status codes) is redone here, which raises the
        reference's own error or computes what the kernels do not cover."""
        if self.kernels is not None:
            done = self._advance_compiled(y, tau, interval, h_start)
            if done is not None:
                return done
        return self._advance_reference(y, tau, interval, h_start)

    def advance_array(self, x: np.ndarray, tau: np.ndarray, interval: float,
                      h_start: float = math.inf) -> tuple[float, int, int]:
        """``advance_floats`` in place, the FMU's hot path: the state array ``x`` (9 floats:
        q m, qd m/s, h N) becomes the state after ``interval`` s under ``tau`` (3 floats, N);
        returns (h_next s, accepted, rejected). ``x`` changes only on success: an exception
        (PlantStateError, IntegrationError) leaves it as it was. With the kernels the arrays
        are copied array to array (no lists), which gives the same floats."""
        if self.kernels is not None:
            max_step, method, c, shape_series, tab = self._args
            state, stats = self._y, self._stats
            state[:], self._tau[:] = x, tau
            if not self.kernels.plant_advance(state, self._tau, float(interval),
                                              float(h_start), float(self.rtol),
                                              float(self.atol), max_step, method, c,
                                              shape_series, tab, stats):
                x[:] = state
                h_next, accepted, rejected = stats.tolist()
                return h_next, int(accepted), int(rejected)
        done = self._advance_reference(x.tolist(), tau.tolist(), interval, h_start)
        x[:] = done.y
        return done.h_next, done.accepted, done.rejected

    def _advance_reference(self, y: list[float], tau: list[float], interval: float,
                           h_start: float) -> Advanced:
        """``advance_floats`` by the pure-Python reference (also what the kernels decline)."""
        if self.method == METHOD_ROS2:
            return Advanced(self.advance_at_cap(y, tau, interval), self.max_step,
                            substeps(interval, self.max_step), 0)
        y, h_next, accepted, rejected = advance_adaptive(
            lambda x, h: self._ros34pw2_step(x, tau, h), y, interval, h_start, self.rtol,
            self.atol, self.max_step)
        return Advanced(y, h_next, accepted, rejected)

    def _advance_compiled(self, y, tau, interval: float, h_start: float) -> Advanced | None:
        max_step, method, c, shape_series, tab = self._args
        state, stats = self._y, self._stats
        state[:], self._tau[:] = y, tau
        status = self.kernels.plant_advance(state, self._tau, float(interval), float(h_start),
                                            float(self.rtol), float(self.atol), max_step,
                                            method, c, shape_series, tab, stats)
        if status:
            return None
        h_next, accepted, rejected = stats.tolist()
        return Advanced(state.tolist(), h_next, int(accepted), int(rejected))

    def advance_at_cap(self, y: list[float], tau: list[float], interval: float) -> list[float]:
        """The method's steps at its cap: ``interval`` in equal steps of at most ``max_step``.

        This is ROS2's fixed-step map, and the error-controlled method's map wherever its
        error estimate is negligible (at and near an equilibrium its steps grow to the cap):
        the one-step map that the stability analysis linearises.
        """
        n = substeps(interval, self.max_step)
        step = interval / n
        one_step = self._ros2_step if self.method == METHOD_ROS2 else (
            lambda x, tau, h: self._ros34pw2_step(x, tau, h)[0])
        for _ in range(n):
            y = one_step(y, tau, step)
        return y

    def _ros34pw2_step(self, y: list[float], tau: list[float], h: float):
        """One ROS34PW2 step of size h: (y_new, err) (``integrator.ros34pw2_step``)."""
        f0, M = self._derivative(y, tau, True)  # stage 1 shares the shape integrals with W
        return ros34pw2_step(lambda x: self._derivative(x, tau)[0],
                             self._w_solver(y, GAMMA_W * h, M), y, h, f0)

    def _ros2_step(self, y: list[float], tau: list[float], h: float) -> list[float]:
        """One ROS2 step of size h: ``integrator.ros2_step``'s formulas on the nine floats,

            k1 = solve(f(y)),  k2 = solve(f(y + h k1) - 2 k1),  y + 1.5 h k1 + 0.5 h k2.
        """
        f0, M = self._derivative(y, tau, True)  # stage 1 shares the shape integrals with W
        solve = self._w_solver(y, GAMMA * h, M)
        k1 = solve(f0)
        k2 = solve(_axpy(-2.0, k1, self._derivative(_axpy(h, k1, y), tau)[0]))
        y_new = _axpy(0.5 * h, k2, _axpy(1.5 * h, k1, y))
        # the sum is finite exactly when every entry is (short of overflow past 1e308)
        if not math.isfinite(sum(y_new)):
            raise IntegrationError(f"non-finite state after a step of {h} s")
        return y_new


class SectionedArmModel:
    """The plant of an arm of n sections (MODEL.md, "Arms of several sections"):
    x = (q, qd, h), 9n states, stepped like ``SoftArmModel`` (the same integrators, W the
    same stiff part of the Jacobian for 3n actuators) by the chain kernels
    (``softarm.sections``), compiled or, without numba, run plainly: the n-section model has
    one transcription. Its stateless interface is SoftArmModel's.

    Args:
        arm: the sections' parameters.
        max_step: largest internal step, s (as ``SoftArmModel``).
        method: ``integrator.METHOD_ROS34PW2`` (default) or ``METHOD_ROS2``.
        rtol: relative tolerance of the local error per step, dimensionless.
        atol: absolute tolerance of the local error per step, in each state's own unit.
        kernels: ``softarm.kernels.load()``'s compiled module, or None: ``kernels.plain()``
            runs (``kernels`` stays None, so the FMU attaches no compiled step path).
    """

    def __init__(self, arm: SectionedArm, max_step: float = DEFAULT_MAX_STEP,
                 method: int = METHOD_ROS34PW2, rtol: float = DEFAULT_RTOL,
                 atol: float = DEFAULT_ATOL, kernels=None) -> None:
        check_integration_settings(method, rtol, atol, max_step)
        self.arm = self.params = arm
        self.max_step, self.method, self.rtol, self.atol = max_step, method, rtol, atol
        self.kernels = kernels
        self._module = kernels if kernels is not None else plain_kernels()
        self.dynamics = ChainDynamics(arm, self._module)
        self.size = 3 * arm.n
        self._args = (float(max_step), int(method), self.dynamics.constants,
                      self.dynamics.series, tableau())
        self._y, self._tau, self._stats = np.empty(9 * arm.n), np.empty(self.size), np.empty(3)

    def initial_state(self, q0=None, qd0=None, h0=None) -> np.ndarray:
        """x0 = (q0, qd0, h0); q0 defaults to rest at the scaled initial tip (MODEL.md)."""
        N = self.size
        q0 = self.arm.initial_q() if q0 is None else q0
        qd0 = np.zeros(N) if qd0 is None else qd0
        h0 = np.zeros(N) if h0 is None else h0
        return np.concatenate([np.asarray(q0, float), np.asarray(qd0, float),
                               np.asarray(h0, float)])

    def tip(self, x) -> np.ndarray:
        """Tip position (m) of state x (the tip of section n)."""
        return self.dynamics.tip(np.asarray(x[:self.size], float))

    def derivative(self, x, tau) -> np.ndarray:
        """dx/dt for state x (9n,) under actuator forces tau (3n,), N."""
        x = np.ascontiguousarray(x, dtype=float)
        out = np.empty(x.size)
        n = self.arm.n
        status = self._module._rhs(self._module.CHAIN_PLANT, x,
                                   np.ascontiguousarray(tau, dtype=float),
                                   self.dynamics.constants, self.dynamics.series,
                                   np.empty(int(self._module.chain_work_size(n))), False,
                                   np.empty(int(self._module.chain_w_size(n))), out)
        if status:
            raise PlantStateError(outside_model(self.arm, x[:self.size]))
        return out

    def advance(self, x, tau, interval: float) -> np.ndarray:
        """State after ``interval`` s with tau (N) held constant (the step-size controller
        starting at ``max_step``)."""
        x = np.array(x, dtype=float)
        self.advance_array(x, np.asarray(tau, float), interval)
        return x

    def advance_array(self, x: np.ndarray, tau: np.ndarray, interval: float,
                      h_start: float = math.inf) -> tuple[float, int, int]:
        """SoftArmModel.advance_array: ``x`` (9n) becomes the state after ``interval`` s
        under ``tau`` (3n, N); (h_next s, accepted, rejected). ``x`` changes only on
        success: PlantStateError or IntegrationError leave it as it was."""
        max_step, method, c, shape_series, tab = self._args
        state, stats = self._y, self._stats
        state[:], self._tau[:] = x, tau
        if not self._module.plant_advance(state, self._tau, float(interval), float(h_start),
                                          float(self.rtol), float(self.atol), max_step,
                                          method, c, shape_series, tab, stats):
            x[:] = state
            h_next, accepted, rejected = stats.tolist()
            return h_next, int(accepted), int(rejected)
        raise self._failure(state, stats, interval)

    def _failure(self, state: np.ndarray, stats: np.ndarray, interval: float) -> Exception:
        """The error of a step the kernels could not take (``state`` where they stopped)."""
        if not all_finite(state.tolist()):
            return IntegrationError(f"non-finite state in a step of {interval} s")
        outside = outside_model(self.arm, state[:self.size], strict=True)
        if outside:
            return PlantStateError(outside)
        if self.method == METHOD_ROS2:
            return IntegrationError(f"a ROS2 substep of {interval} s left the model's domain "
                                    "(a section's arc length or bending) or diverged")
        t, accepted, rejected = stats.tolist()
        limit = MAX_TRIES_PER_CALL + 20 * substeps(interval, self.max_step)
        if accepted + rejected >= limit:
            return IntegrationError(f"more than {limit} internal steps in one call of "
                                    f"{interval} s (the work bound per step)")
        return IntegrationError(f"step size below 1e-14 s at {t:.9g} s into a call of "
                                f"{interval} s: {self._approaching_edge(state)}")

    def _approaching_edge(self, state: np.ndarray) -> str:
        """Which edge of the model's domain the state at a failed step runs into: the
        section whose arc length is nearest to 0 while shrinking (rate < 0), or whose
        bending angle is nearest the series' limit."""
        N = self.size
        worst, why = math.inf, ""
        for k, p in enumerate(self.arm.sections):
            q, qd = state[3 * k:3 * k + 3], state[N + 3 * k:N + 3 * k + 3]
            L, Ld = p.L0 + q.sum() / 3.0, qd.sum() / 3.0
            if Ld < 0 and L / -Ld < worst:
                worst = L / -Ld
                why = (f"section {k + 1}'s arc length L = {L:.3g} m shrinks at {-Ld:.3g} m/s "
                       "(the model needs L > 0)")
        return why or ("the trial states leave the model's domain (a section's bending beyond "
                       f"{SERIES_MAX_PHI:g} rad) or the arm diverges")


def _axpy(a: float, x: list[float], y: list[float]) -> list[float]:
    """a x + y for the nine-element state, written out: here a list comprehension over zip
    costs four times as much as the arithmetic."""
    x1, x2, x3, x4, x5, x6, x7, x8, x9 = x
    y1, y2, y3, y4, y5, y6, y7, y8, y9 = y
    return [a * x1 + y1, a * x2 + y2, a * x3 + y3, a * x4 + y4, a * x5 + y5,
            a * x6 + y6, a * x7 + y7, a * x8 + y8, a * x9 + y9]


def all_finite(values: list[float]) -> bool:
    """True when every value is finite (their sum is, short of overflow past 1e308)."""
    return math.isfinite(sum(values))


__all__ = ["SoftArmModel", "SectionedArmModel", "PlantStateError", "IntegrationError",
           "DEFAULT_MAX_STEP", "Advanced", "check_integration_settings"]
