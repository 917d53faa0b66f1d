"""The paper's controllers (Sec. III), in actuator space, sharing one base and one model.

Symbols (all 3-vectors or diagonal 3 x 3 gains for one section, 3n and 3n x 3n for n
sections; SI units):
    q_d, qd_d, qdd_d   desired actuator lengths (m) and their rates (m/s, m/s^2)
    q, qd              measured or estimated lengths and rates
    q_tilde = q - q_d  tracking error (m)
    M, C, G, K_hat, D_hat   the controller's own model (``ArmDynamics`` of its parameters,
                       which may differ from the plant's: parametric uncertainty)
    tau                actuator force (N), saturated to [tau_min, tau_max] (actuators push only)

Laws:
    kinematic         tau = K_kin (q_d - q)                                       (paper Eq. 10)
    PD + FL           tau = M (qdd_d - Kd qd_tilde - Kp q_tilde) + C qd + D_hat qd + K_hat q + G
                      [+ h with hysteresis compensation, Eq. 19]               (paper Eq. 11)
    passivity         v = qd_d - Lambda q_tilde, a = qdd_d - Lambda qd_tilde, r = qd - v
                      tau = M a + C(q, qd) v + G + K_hat q + D_hat v - K_G r       (paper Eq. 13)
    adaptive          the passivity law with theta_hat = [K_hat; D_hat] adapted:
                      tau = M a + C v + G + Y theta_hat - K_G r,  Y = [diag(q), diag(v)]
                      theta_hat' = -gamma Y^T r - sigma (theta_hat - theta_leak)   (Eqs. 15-17, 20)
                      with theta_leak = 0 (the paper's sigma-modification) or theta_0 (leak
                      toward the initial estimate), MODEL.md.

Passivity is the adaptive law with gamma = sigma = 0, so the law is written once.
Assumptions: M, C, G of the controller's model are those of the plant's structure
(constant-curvature Lagrangian); only K and D are uncertain (paper Sec. IV-B).
Reference: M. W. Spong, S. Hutchinson, M. Vidyasagar, Robot Modeling and Control, 2006, Ch. 8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .bounds import BOUNDS
from .dynamics import ArmDynamics
from .kernels import constants, series
from .kernels import plain as plain_kernels
from .parameters import ArmParameters
from .sections import ChainDynamics, SectionedArm

#: Sigma-modification variants (MODEL.md): leak toward 0 (paper) or toward theta_0.
SIGMA_TO_ZERO = "zero"
SIGMA_TO_INITIAL = "initial"


@dataclass(frozen=True)
class Reference:
    """Desired actuator trajectory at one instant: q_d (m), qd_d (m/s), qdd_d (m/s^2)."""

    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray


@dataclass(frozen=True)
class Saturation:
    """Elementwise bounds of the actuator force, N: ``actuators`` of them (3n), a scalar
    bound applying to all."""

    tau_min: np.ndarray | float = 0.0
    tau_max: np.ndarray | float = 500.0
    actuators: int = 3

    def __post_init__(self) -> None:
        for name in ("tau_min", "tau_max"):
            value = np.array(np.broadcast_to(np.asarray(getattr(self, name), float),
                                             (self.actuators,)))
            object.__setattr__(self, name, value)

    def problems(self) -> list[str]:
        """Messages naming each invalid bound (empty when valid)."""
        found = []
        for name in ("tau_min", "tau_max"):
            for i, v in enumerate(getattr(self, name)):
                if not math.isfinite(v):
                    found.append(f"{name}[{i + 1}] = {v} is not finite")
        for i, (lo, hi) in enumerate(zip(self.tau_min, self.tau_max)):
            if lo > hi:
                found.append(f"tau_min[{i + 1}] = {lo} > tau_max[{i + 1}] = {hi}")
        return found

    def apply(self, tau: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(tau, self.tau_min), self.tau_max)


class Controller:
    """Base: a static law ``raw_force`` plus saturation, and optional internal state.

    Subclasses implement ``raw_force(ref, q, qd, h)``; stateful ones also ``state``,
    ``set_state`` and ``advance``. ``model`` is the controller's own dynamics: of one
    section (``ArmDynamics`` of ArmParameters) or of n (``ChainDynamics`` of a SectionedArm,
    3n actuators; every law is written for any number of actuators, ``self.size``).
    With ``kernels`` (``softarm.kernels.load()``), laws that have a compiled form
    (``_compiled_force``) use it; a call the kernels decline runs the reference here.
    """

    def __init__(self, model_params: ArmParameters | SectionedArm | None = None,
                 saturation: Saturation | None = None, kernels=None) -> None:
        model_params = model_params or ArmParameters()
        if isinstance(model_params, SectionedArm):
            self.model = ChainDynamics(model_params, kernels if kernels is not None else
                                       plain_kernels())
            self.size = 3 * model_params.n
            chain = True
        else:
            self.model = ArmDynamics(model_params)
            self.size = 3
            chain = False
        self.saturation = saturation or Saturation(actuators=self.size)
        if self.saturation.actuators != self.size:
            raise ValueError(f"the saturation bounds {self.saturation.actuators} actuators, "
                             f"the model has {self.size}")
        problems = self.saturation.problems()
        if problems:
            raise ValueError(problems[0])
        self.kernels = kernels
        if kernels is not None:  # the kernels' arguments, built once
            if chain:
                self._constants, self._series = self.model.constants, self.model.series
            else:
                self._constants = constants(self.model.params, self.model)
                self._series = series()
            self._bounds = np.concatenate([self.saturation.tau_min, self.saturation.tau_max])

    def force(self, ref: Reference, q, qd, h=None) -> np.ndarray:
        """Saturated actuator force (N)."""
        if self.kernels is not None:
            tau = self._compiled_force(ref, _array(q), _array(qd), h)
            if tau is not None:
                return tau
        return self.saturation.apply(self.raw_force(ref, np.asarray(q, float),
                                                    np.asarray(qd, float), h))

    def _compiled_force(self, ref: Reference, q: np.ndarray, qd: np.ndarray, h
                        ) -> np.ndarray | None:
        """``force`` by the kernels, or None (no compiled form, or declined)."""
        return None

    def raw_force(self, ref: Reference, q, qd, h) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def step_kernels(self, kernels) -> tuple | None:
        """(step, outputs, field order) of kernel_code's C callbacks for this law in an FMU's
        compiled step path (softarm/fastpath.py), or None: the law has no compiled form."""
        return None

    def kernel_constants(self) -> dict:
        """The constant fields of those callbacks (kernel_code's *_FIELDS), by name."""
        return {}

    # stateless by default
    def state(self) -> np.ndarray:
        return np.zeros(0)

    def set_state(self, state) -> None:
        pass

    def advance(self, ref: Reference, q, qd, interval: float, h=None) -> None:
        """Integrate internal state over ``interval`` s with the inputs held (ZOH)."""


def _array(values) -> np.ndarray:
    """values as the contiguous float array the kernels take (no copy when it is one)."""
    return np.ascontiguousarray(values, dtype=float)


def _gain(name: str, value, size: int = 3) -> np.ndarray:
    """A gain per actuator (``size`` of them; a scalar applies to all), checked against
    its range in ``softarm.bounds``."""
    value = np.array(np.broadcast_to(np.asarray(value, float), (size,)))
    BOUNDS[name].check(name, value)
    return value


class KinematicController(Controller):
    """tau = K_kin (q_d - q). K_kin (N/m) defaults to 1e5 (MODEL.md): stiff enough that the
    static error K/(K + K_kin) is below 2 %, which is what a kinematic scheme relies on."""

    def __init__(self, K_kin=1e5, **kwargs) -> None:
        super().__init__(**kwargs)
        self.K_kin = _gain("K_kin", K_kin, self.size)

    def raw_force(self, ref, q, qd, h):
        return self.K_kin * (ref.q_d - q)

    def step_kernels(self, kernels):
        if type(self).raw_force is not KinematicController.raw_force:
            return None  # a subclass's own law: only its Python knows it
        return kernels.static_step, kernels.kinematic_outputs, kernels.KINEMATIC_FIELDS

    def kernel_constants(self):
        return {"gains": self.K_kin, "bounds": self._bounds}


class PDFLController(Controller):
    """PD + feedback linearisation; with ``hysteresis_compensation`` it adds the measured h."""

    def __init__(self, Kp=1e4, Kd=200.0, hysteresis_compensation: bool = False,
                 **kwargs) -> None:
        super().__init__(**kwargs)
        self.Kp, self.Kd = _gain("Kp", Kp, self.size), _gain("Kd", Kd, self.size)
        self.hysteresis_compensation = bool(hysteresis_compensation)
        self._gains = np.concatenate([self.Kp, self.Kd, [float(self.hysteresis_compensation)]])

    def raw_force(self, ref, q, qd, h):
        p = self.model.params
        q_tilde, qd_tilde = q - ref.q_d, qd - ref.qd_d
        a = ref.qdd_d - self.Kd * qd_tilde - self.Kp * q_tilde
        # M a + C qd + G: the forward dynamics' own terms, evaluated once
        tau = (np.array(self.model.inverse_dynamics(q.tolist(), qd.tolist(), None, a.tolist()))
               + p.D * qd + p.K * q) if self.size == 3 else (
            self.model.inverse_dynamics(q, qd, None, a) + p.D * qd + p.K * q)
        if self.hysteresis_compensation:
            tau = tau + np.asarray(h, float)
        return tau

    def step_kernels(self, kernels):
        return kernels.static_step, kernels.pdfl_outputs, kernels.PDFL_FIELDS

    def kernel_constants(self):
        return {"gains": self._gains, "bounds": self._bounds, "c": self._constants,
                "series": self._series}

    def _compiled_force(self, ref, q, qd, h):
        h = _array(h) if self.hysteresis_compensation else np.zeros(self.size)
        out = np.empty(self.size)
        status = self.kernels.pdfl_force(_array(ref.q_d), _array(ref.qd_d), _array(ref.qdd_d),
                                         q, qd, h, self._gains, self._bounds, self._constants,
                                         self._series, out)
        return None if status else out


class AdaptivePassivityController(Controller):
    """Passivity-based control with adapted theta_hat = [K_hat; D_hat] (see module doc).

    Args:
        Lambda (1/s), K_G (N s/m): the paper's gains.
        gamma: adaptation gain multiplying Y^T r (MODEL.md reads the paper's Gamma^-1 = 1e5,
            "smaller" 1e3 and "bigger" 1e6 all as this factor); 0 freezes theta_hat.
        sigma (1/s): sigma-modification constant; ``sigma_mode`` "zero" leaks toward 0 (the
            paper), "initial" toward the initial estimate theta_0.
        theta_0: initial estimates; default the model's K and D.
    """

    def __init__(self, Lambda=100.0, K_G=10.0, gamma=1e5, sigma=0.0,
                 sigma_mode: str = SIGMA_TO_ZERO, theta_0=None, **kwargs) -> None:
        super().__init__(**kwargs)
        N = self.size
        self.Lambda, self.K_G = _gain("Lambda", Lambda, N), _gain("K_G", K_G, N)
        self.gamma = _gain("gamma", gamma, N)
        self.sigma = _gain("sigma", sigma, N)
        if sigma_mode not in (SIGMA_TO_ZERO, SIGMA_TO_INITIAL):
            raise ValueError(f"sigma_mode = {sigma_mode!r} must be 'zero' or 'initial'")
        self.sigma_mode = sigma_mode
        p = self.model.params
        theta_0 = np.concatenate([p.K, p.D]) if theta_0 is None else np.asarray(theta_0, float)
        if theta_0.shape != (2 * N,) or not np.all(np.isfinite(theta_0)):
            raise ValueError(f"theta_0 = {theta_0} must be {2 * N} finite numbers")
        self.theta_0 = theta_0.copy()
        self.theta_hat = theta_0.copy()
        self._leak_cache: tuple = (None, None, None, None, None)
        self._force_gains = np.concatenate([self.Lambda, self.K_G])
        self._adapt_gains = np.concatenate([self.Lambda, self.gamma])

    def errors(self, ref: Reference, q, qd):
        """(v, a, r): reference velocity (m/s), its rate (m/s^2), filtered error r (m/s)."""
        q_tilde, qd_tilde = q - ref.q_d, qd - ref.qd_d
        v = ref.qd_d - self.Lambda * q_tilde
        a = ref.qdd_d - self.Lambda * qd_tilde
        return v, a, qd - v

    def raw_force(self, ref, q, qd, h):
        v, a, r = self.errors(ref, q, qd)
        N = self.size
        K_hat, D_hat = self.theta_hat[:N], self.theta_hat[N:]
        if N == 3:
            inverse = np.array(self.model.inverse_dynamics(q.tolist(), qd.tolist(), v.tolist(),
                                                           a.tolist()))
        else:
            inverse = self.model.inverse_dynamics(q, qd, v, a)
        return inverse + K_hat * q + D_hat * v - self.K_G * r

    def step_kernels(self, kernels):
        advance = type(self).advance
        if advance not in (Controller.advance, AdaptivePassivityController.advance):
            return None  # a subclass's own adaptation: only its Python knows it
        static = advance is Controller.advance  # the passivity law: no adaptation
        return (kernels.static_step if static else kernels.adaptive_step,
                kernels.passivity_outputs, kernels.PASSIVITY_FIELDS)

    def kernel_constants(self):
        """With ``leak`` = (the step h the leak factors are for, decay, gain, sigma
        theta_leak), once ``_leak_factors`` computed them for the current sigma."""
        key, _, decay, gain, leak = self._leak_cache
        if key is None or key[1] != self.sigma.tobytes():
            factors = np.zeros(1 + 6 * self.size)
            factors[0] = -1.0  # no step has this length: the first step runs in Python
        else:
            factors = np.concatenate([[key[0]], decay, gain, leak])
        return {"gains": self._force_gains, "bounds": self._bounds, "c": self._constants,
                "series": self._series, "adapt": self._adapt_gains, "leak": factors}

    def _compiled_force(self, ref, q, qd, h):
        out = np.empty(self.size)
        status = self.kernels.passivity_force(
            _array(ref.q_d), _array(ref.qd_d), _array(ref.qdd_d), q, qd, self.theta_hat,
            self._force_gains, self._bounds, self._constants, self._series, out)
        return None if status else out

    def state(self) -> np.ndarray:
        return self.theta_hat.copy()

    def set_state(self, state) -> None:
        self.theta_hat = np.array(state, float)

    def advance(self, ref, q, qd, interval, h=None) -> None:
        """Exact solution of the adaptation ODE with Y and r held over the interval:
        theta' = -gamma Y^T r - sigma (theta - theta_leak) is linear with constant forcing."""
        if self.kernels is not None:
            _, decay, gain = self._leak_factors(interval)
            theta = self.theta_hat.copy()  # a new array, as below: state() copies are kept
            self.kernels.adaptive_advance(theta, _array(ref.q_d), _array(ref.qd_d), _array(q),
                                          _array(qd), self._adapt_gains, decay, gain,
                                          self._leak_cache[4])
            self.theta_hat = theta
            return
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        v, _, r = self.errors(ref, q, qd)
        drive = -np.concatenate([self.gamma * q * r, self.gamma * v * r])  # -gamma Y^T r
        sigma, decay, gain = self._leak_factors(interval)
        leak = self.theta_0 if self.sigma_mode == SIGMA_TO_INITIAL else 0.0
        self.theta_hat = decay * self.theta_hat + gain * (drive + sigma * leak)

    def _leak_factors(self, interval: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sigma, e^{-sigma h}, (1 - e^{-sigma h}) / sigma) per estimate; the last tends to
        h as sigma -> 0. Kept while h and sigma stay the same (the master's step is constant),
        with the kernels' leak term sigma theta_leak (``_leak_cache[4]``)."""
        key = (interval, self.sigma.tobytes())
        if self._leak_cache[0] != key:
            sigma = np.concatenate([self.sigma, self.sigma])
            decay = np.exp(-sigma * interval)
            gain = np.array([-math.expm1(-s * interval) / s if s * interval > 1e-12 else interval
                             for s in sigma.tolist()])
            leak = sigma * (self.theta_0 if self.sigma_mode == SIGMA_TO_INITIAL else 0.0)
            self._leak_cache = (key, sigma, decay, gain, np.ascontiguousarray(leak))
        return self._leak_cache[1:4]


class PassivityController(AdaptivePassivityController):
    """The passivity law: the adaptive law with the estimates frozen at the model's K, D."""

    def __init__(self, Lambda=100.0, K_G=10.0, **kwargs) -> None:
        super().__init__(Lambda=Lambda, K_G=K_G, gamma=0.0, sigma=0.0, **kwargs)

    # gamma = sigma = 0: the adaptation's exact flow is the identity, so skip its arithmetic
    advance = Controller.advance
