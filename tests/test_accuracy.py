"""Accuracy of the error-controlled integration (issue #11, MODEL.md "Accurate means").

Whole trajectories of the real plant and observer FMUs (through fmpy, 1 ms communication
steps, inputs held over each step) against the same equations integrated by Radau at
rtol 1e-10 over every communication interval: the max over time of the error, not a final
state. Then the order of the method: fixed ROS34PW2 steps converge at order 3, and under
error control the error falls with the tolerance as the controller's exponent says.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmi_testing import Slave
from scipy.integrate import solve_ivp

from softarm.integrator import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    GAMMA_W,
    ORDER_W,
    IntegrationError,
    advance_adaptive,
    ros34pw2_step,
)
from softarm.kinematics import tip_position
from softarm.observer import HighGainObserver
from softarm.parameters import ArmParameters
from softarm.plant import SoftArmModel

pytestmark = pytest.mark.slow  # whole trajectories against Radau at rtol 1e-10

H = 1e-3  # s, the studies' communication step
TAU = [f"tau[{i}]" for i in (1, 2, 3)]
Q = [f"q[{i}]" for i in (1, 2, 3)]
STATE = [f"{n}[{i}]" for n in ("q", "qd", "h") for i in (1, 2, 3)]
TIP = [f"tip[{i}]" for i in (1, 2, 3)]
L0, R = 0.15, 0.0125

# Open-loop torque profiles, N, as functions of the communication point t_k (held over it)
PROFILES = {
    "step": lambda t: [40.0, 5.0, 3.0],
    "sinusoid": lambda t: [50 + 30 * math.sin(12 * t), 40 + 25 * math.sin(12 * t + 2.1),
                           45 + 20 * math.sin(12 * t + 4.2)],
    "ramp": lambda t: [10 + 120 * t, 20 + 60 * t, 30.0],
    # from the straight arm (q = 0), pushed equally (it stays straight) and then bent
    "straight": lambda t: [30.0, 30.0, 30.0] if t < 0.3 else [30.0, 36.0, 30.0],
}


def zoh_reference(derivative, x0, inputs, steps: int, H: float = H) -> np.ndarray:
    """States at t_1..t_steps of x' = derivative(x, *inputs(t_k)) with the inputs held over
    each interval, Radau at rtol 1e-10, atol 1e-12 restarted at every communication point."""
    x, out = np.asarray(x0, float), []
    for k in range(steps):
        held = inputs(k * H)
        x = solve_ivp(lambda t, y, held=held: derivative(y, *held), (0, H), x, method="Radau",
                      rtol=1e-10, atol=1e-12).y[:, -1]
        out.append(x)
    return np.array(out)


def run_plant_fmu(fmu, profile, steps: int, params: dict, H: float = H
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(states, tips) at t_1..t_steps of the plant FMU under ``profile``."""
    plant = Slave(fmu)
    try:
        plant.set(params)
        plant.fmu.exitInitializationMode()
        states, tips = [], []
        for k in range(steps):
            plant.set(dict(zip(TAU, profile(k * H))))
            plant.fmu.doStep(k * H, H)
            states.append(plant.get(STATE))
            tips.append(plant.get(TIP))
        return np.array(states), np.array(tips)
    finally:
        plant.close()


def plant_errors(fmu, name: str, hysteresis: bool, steps: int, H: float = H, **settings):
    """max over time of |q - q_ref| and |tip - tip_ref| (m) for one profile, at
    communication steps of H seconds."""
    params = {"hysteresis": hysteresis} | settings
    model = SoftArmModel(ArmParameters(hysteresis=hysteresis))
    x0 = model.initial_state()
    if name == "straight":
        x0[:3] = 0.0
        params |= {f"q0[{i}]": 0.0 for i in (1, 2, 3)}
    profile = PROFILES[name]
    ref = zoh_reference(lambda x, *tau: model.derivative(x, tau), x0,
                        lambda t: (*profile(t),), steps, H)
    states, tips = run_plant_fmu(fmu, profile, steps, params, H)
    tip_ref = np.array([tip_position(q, L0, R) for q in ref[:, :3]])
    return (np.abs(states[:, :3] - ref[:, :3]).max(),
            np.linalg.norm(tips - tip_ref, axis=1).max())


@pytest.mark.parametrize("hysteresis", [False, True])
@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_plant_whole_trajectory_within_1um_at_the_defaults(built_fmus, profile, hysteresis):
    q_err, tip_err = plant_errors(built_fmus / "SoftArmPlant.fmu", profile, hysteresis, 400)
    assert q_err <= 1e-6 and tip_err <= 1e-6, (q_err, tip_err)


def test_the_old_fixed_step_misses_the_bound(built_fmus):
    """The bound above is not loose: ROS2 in fixed 1 ms steps (the default before #11)
    is off by far more on the same transient."""
    q_err, tip_err = plant_errors(built_fmus / "SoftArmPlant.fmu", "sinusoid", True, 400,
                                  method=2)
    assert tip_err > 1e-5, tip_err


def test_plant_error_falls_with_the_tolerance_as_the_method_says(built_fmus):
    """Error per step controlled with an order-2 estimate: steps ~ tol^(1/3), so the global
    error of the order-3 solution falls about linearly with the tolerance (exponent
    ORDER_W / 3 = 1). Communication steps of 50 ms leave the controller free."""
    tols = [1e-2, 1e-3, 1e-4, 1e-5]
    errors = [plant_errors(built_fmus / "SoftArmPlant.fmu", "sinusoid", True, 8, H=0.05,
                           rtol=tol, atol=tol * 1e-3, max_step=0.05)[0] for tol in tols]
    slopes = np.diff(np.log(errors)) / np.diff(np.log(tols))
    assert np.all((slopes > 0.6) & (slopes < 1.4)), (errors, slopes)


def observer_errors(fmu, steps: int, **settings) -> tuple[float, float, float]:
    """The observer FMU (study 4's nominal model, eps = 2 ms) fed a moving measurement, a
    torque and a hysteresis force, against Radau on its own equations: max over time of
    |q_hat - ref| (m), |qd_hat - ref| (m/s), and max |qd_hat_ref| (m/s)."""
    law = HighGainObserver(ArmParameters(hysteresis=False))
    q0 = SoftArmModel().initial_state()[:3]

    def inputs(t):
        y = q0 + 2e-3 * np.array([math.sin(9 * t), math.cos(7 * t) - 1, math.sin(5 * t + 1)])
        return y.tolist(), [60 + 20 * math.sin(9 * t), 40.0, 50.0], [1.0, -2.0, 0.5]

    ref = zoh_reference(lambda x, y, tau, h: law.derivative(x, y, tau, h),
                        np.concatenate([q0, np.zeros(3)]), inputs, steps)
    names = [f"{n}[{i}]" for n in ("y", "tau", "h") for i in (1, 2, 3)]
    outputs = [f"{n}[{i}]" for n in ("q_hat", "qd_hat") for i in (1, 2, 3)]
    obs = Slave(fmu)
    try:
        obs.set({f"q_hat0[{i}]": q0[i - 1] for i in (1, 2, 3)} | settings)
        obs.fmu.exitInitializationMode()
        got = []
        for k in range(steps):
            obs.set(dict(zip(names, [v for part in inputs(k * H) for v in part])))
            obs.fmu.doStep(k * H, H)
            got.append(obs.get(outputs))
    finally:
        obs.close()
    got = np.array(got)
    return (np.abs(got[:, :3] - ref[:, :3]).max(), np.abs(got[:, 3:] - ref[:, 3:]).max(),
            np.abs(ref[:, 3:]).max())


def test_observer_whole_trajectory_against_its_equations(built_fmus):
    """Within 1 um in q_hat and 1 % of the rates in qd_hat at the defaults, and tenfold
    tighter tolerances make both at least five times smaller."""
    fmu = built_fmus / "HighGainObserver.fmu"
    q_err, qd_err, qd_max = observer_errors(fmu, 300)
    assert q_err <= 1e-6 and qd_err <= 1e-2 * qd_max, (q_err, qd_err, qd_max)
    q_tight, qd_tight, _ = observer_errors(fmu, 300, rtol=DEFAULT_RTOL / 10,
                                           atol=DEFAULT_ATOL / 10)
    assert q_tight < q_err / 5 and qd_tight < qd_err / 5, (q_err, q_tight, qd_err, qd_tight)


# ------------------------------------------------------------------ the method itself
def _van_der_pol(mu=5.0):
    def f(y):
        return [y[1], mu * ((1 - y[0] ** 2) * y[1] - y[0])]

    def jac(y):
        return np.array([[0.0, 1.0], [mu * (-2 * y[0] * y[1] - 1), mu * (1 - y[0] ** 2)]])

    return f, jac


@pytest.mark.parametrize("w", ["exact", "wrong"])
def test_ros34pw2_is_third_order_for_any_w(w):
    """A W-method: order 3 with the exact Jacobian and with a fixed, wrong W."""
    f, jac = _van_der_pol()
    exact = solve_ivp(lambda t, y: f(y), (0, 1), [2.0, 0.0], method="DOP853", rtol=1e-13,
                      atol=1e-13).y[:, -1]
    errors = []
    for n in (40, 80, 160, 320):
        h, y = 1.0 / n, [2.0, 0.0]
        for _ in range(n):
            W = jac(y) if w == "exact" else np.array([[0.0, 1.0], [-5.0, 0.3]])
            S = np.linalg.inv(np.eye(2) - GAMMA_W * h * W)
            y, _ = ros34pw2_step(f, lambda v, S=S: list(S @ np.asarray(v)), y, h)
        errors.append(np.abs(np.array(y) - exact).max())
    orders = np.diff(np.log(errors)) / np.log(0.5)
    assert np.all(np.abs(orders - ORDER_W) < 0.3), orders


def test_ros34pw2_on_the_plant_is_third_order():
    model = SoftArmModel()
    x0 = model.initial_state().tolist()
    tau = [40.0, 5.0, 3.0]
    T = 0.02
    exact = solve_ivp(lambda t, x: model.derivative(x, tau), (0, T), x0, method="Radau",
                      rtol=1e-13, atol=1e-15).y[:3, -1]
    errors = []
    for n in (10, 20, 40):
        y = x0
        for _ in range(n):
            y = model._ros34pw2_step(y, tau, T / n)[0]
        errors.append(np.abs(np.array(y[:3]) - exact).max())
    orders = np.diff(np.log(errors)) / np.log(0.5)
    assert np.all(orders > ORDER_W - 0.4), (errors, orders)


def test_adaptive_lands_on_the_interval_and_bounds_the_work():
    model = SoftArmModel()
    x0 = model.initial_state().tolist()
    y, h_next, accepted, rejected = model.advance_floats(x0, [40.0, 5.0, 3.0], 1e-3, 1e-3)
    assert accepted >= 1 and 0 < h_next <= model.max_step
    # the same call is deterministic, and a tiny work bound is an IntegrationError naming it
    assert model.advance_floats(x0, [40.0, 5.0, 3.0], 1e-3, 1e-3).y == y
    with pytest.raises(IntegrationError, match=r"more than 3 internal steps in one call of "
                                               r"0.01 s \(the work bound per step\)"):
        advance_adaptive(lambda x, h: model._ros34pw2_step(x, [40.0, 5.0, 3.0], h), x0,
                         1e-2, 1e-3, DEFAULT_RTOL, DEFAULT_ATOL, 1e-3, max_steps=3)


def test_adaptive_rejects_a_trial_outside_the_domain_and_retries():
    """A trial stage that raises (here: the first two tries) is a rejected step, not a
    failure: the step is redone smaller and lands on the same interval."""
    model = SoftArmModel()
    x0 = model.initial_state().tolist()
    tries = []

    def step(x, h):
        tries.append(h)
        if len(tries) <= 2:
            raise ValueError("trial outside the domain")
        return model._ros34pw2_step(x, [40.0, 5.0, 3.0], h)

    y, _, accepted, rejected = advance_adaptive(step, x0, 1e-3, 1e-3, DEFAULT_RTOL,
                                                DEFAULT_ATOL, 1e-3)
    assert rejected >= 2 and tries[1] == pytest.approx(tries[0] / 4)
    ref = solve_ivp(lambda t, x: model.derivative(x, [40.0, 5.0, 3.0]), (0, 1e-3), x0,
                    method="Radau", rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.abs(np.array(y[:3]) - ref[:3]).max() < 1e-9
