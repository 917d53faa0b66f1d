"""The plant model and its integrators: order, stiff stability, equilibrium, domain errors.

The error-controlled default against whole reference trajectories: tests/test_accuracy.py."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from softarm.integrator import METHOD_ROS2, ORDER
from softarm.parameters import ArmParameters
from softarm.plant import PlantStateError, SoftArmModel

TAU = [40.0, 5.0, 3.0]  # N, a strong asymmetric push from rest


def reference(model, x0, tau, T):
    sol = solve_ivp(lambda t, x: model.derivative(x, tau), (0, T), x0, method="Radau",
                    rtol=1e-12, atol=1e-14)
    return sol.y[:, -1]


def run(model, x0, tau, T, interval):
    x = np.array(x0, float)
    for _ in range(int(round(T / interval))):
        x = model.advance(x, tau, interval)
    return x


@pytest.mark.parametrize("hysteresis", [False, True])
@pytest.mark.slow
def test_ros2_converges_at_its_documented_order(hysteresis):
    """The fixed-step method (method = 2): order 2 in the substep."""
    params = ArmParameters(hysteresis=hysteresis)
    model = SoftArmModel(params)
    x0 = model.initial_state()
    T = 0.2
    exact = reference(model, x0, TAU, T)
    steps = [4e-3, 2e-3, 1e-3, 5e-4]
    errors = [np.abs(run(SoftArmModel(params, max_step=h, method=METHOD_ROS2), x0, TAU, T,
                         4e-3)[:3] - exact[:3]).max() for h in steps]
    orders = np.diff(np.log(errors)) / np.diff(np.log(steps))
    assert np.all(orders > ORDER - 0.3), orders
    assert errors[2] < 1e-6  # m, at 1 ms substeps (strong transient from rest)


@pytest.mark.parametrize("interval", [1e-4, 1e-3, 1e-2])
@pytest.mark.slow
def test_stable_and_accurate_at_every_communication_step(interval):
    """0.1 ms to 10 ms with the default accuracy setting: bounded, and close to the reference
    (explicit RK4 diverges above ~0.2 ms on this plant)."""
    model = SoftArmModel(max_step=max(interval, 1e-3) if interval < 1e-2 else 1e-2)
    x0 = model.initial_state()
    exact = reference(model, x0, TAU, 0.5)
    x = run(model, x0, TAU, 0.5, interval)
    assert np.abs(x[:3] - exact[:3]).max() < 1e-6


def test_constant_force_reaches_the_static_equilibrium():
    """Without hysteresis the arm settles where K q + G(q) = tau."""
    model = SoftArmModel(ArmParameters(hysteresis=False))
    x = run(model, model.initial_state(), TAU, 2.0, 1e-2)
    q = x[:3]
    np.testing.assert_allclose(model.params.K * q + model.dynamics.gravity(q), TAU, atol=1e-8)
    assert np.abs(x[3:6]).max() < 1e-8


def test_hysteresis_force_shifts_the_equilibrium():
    with_h = SoftArmModel(ArmParameters(hysteresis=True))
    x = run(with_h, with_h.initial_state(), TAU, 2.0, 1e-2)
    q, h = x[:3], x[6:]
    assert np.abs(h).max() > 1e-3
    np.testing.assert_allclose(with_h.params.K * q + with_h.dynamics.gravity(q) + h, TAU,
                               atol=1e-8)


def test_zero_arc_length_is_a_plant_state_error():
    model = SoftArmModel()
    x = np.zeros(9)
    x[:3] = -0.16  # L = L0 - 0.16 < 0
    with pytest.raises(PlantStateError, match=r"arc length L = -0.01\d* m must be > 0"):
        model.advance(x, [0, 0, 0], 1e-3)


def test_max_step_must_be_positive():
    with pytest.raises(ValueError, match=r"max_step = 0.0 must be a finite number > 0"):
        SoftArmModel(max_step=0.0)


def test_invalid_parameters_are_named():
    with pytest.raises(ValueError, match=r"^m = -1.0 must be > 0$"):
        ArmParameters(m=-1.0)
    with pytest.raises(ValueError, match=r"^K\[2\] = -5.0 must be >= 0$"):
        ArmParameters(K=[1700.0, -5.0, 1700.0])
    with pytest.raises(ValueError, match=r"^L0 = nan is not finite$"):
        ArmParameters(L0=float("nan"))
