"""The controllers, observer, trajectory and sensor as plain Python, closed around the plant
model (the FMU-level tests are in test_control_fmus.py)."""

import numpy as np
import pytest

from softarm.controllers import (
    AdaptivePassivityController,
    KinematicController,
    PassivityController,
    PDFLController,
    Reference,
    Saturation,
)
from softarm.kinematics import tip_position
from softarm.observer import HighGainObserver, gains_from_eps
from softarm.parameters import ArmParameters
from softarm.plant import SoftArmModel
from softarm.sensor import NoisySensor
from softarm.trajectory import HOLD, TipPath

EXACT = ArmParameters(hysteresis=False)
UNCERTAIN = ArmParameters(K=1020.0, D=77.0, hysteresis=False)
WIDE = Saturation(tau_min=-1e6, tau_max=1e6)
PATH = TipPath()


def closed_loop(controller, plant, T, h, path=PATH, observer=None, sensor=None):
    """Sample-and-hold loop; returns times, states, forces and estimates (if any)."""
    p = plant.params
    x = plant.initial_state()
    times, states, forces, thetas = [0.0], [x], [], [controller.state()]
    for k in range(int(round(T / h))):
        t = k * h
        ref = path.reference(t, p.L0, p.r)
        if sensor is None:
            q_meas = x[:3]
        else:
            q_meas = sensor.measure(x[:3])
        tau = controller.force(ref, q_meas, x[3:6], x[6:])
        controller.advance(ref, q_meas, x[3:6], h, x[6:])
        if sensor is not None:
            sensor.advance()
        x = plant.advance(x, tau, h)
        times.append(t + h)
        states.append(x)
        forces.append(tau)
        thetas.append(controller.state())
    return np.array(times), np.array(states), np.array(forces), np.array(thetas)


def reference_q(path, times, L0, r):
    return np.array([path.reference(t, L0, r).q_d for t in times])


def pdfl_departure(h):
    """Largest |e(t) - e_designed(t)| / |e(0)| over 60 ms of PD+FL on the exact model,
    sampled every h with zero-order hold; e_designed solves e'' + Kd e' + Kp e = 0,
    Kp = w^2, Kd = 2w: e(t) = (e0 + (e0' + w e0) t) exp(-w t)."""
    plant = SoftArmModel(EXACT, max_step=h)
    controller = PDFLController(model_params=EXACT, saturation=WIDE)
    times, states, _, _ = closed_loop(controller, plant, T=0.06, h=h)
    e = states[:, :3] - reference_q(PATH, times, EXACT.L0, EXACT.r)
    e0 = e[0]
    ed0 = states[0, 3:6] - PATH.reference(0.0, EXACT.L0, EXACT.r).qd_d
    w = 100.0
    t = times[:, None]
    designed = (e0 + (ed0 + w * e0) * t) * np.exp(-w * t)
    return np.abs(e - designed).max() / np.abs(e0).max()


def test_pdfl_gives_the_designed_error_dynamics_at_a_small_step():
    """The loop converges to the designed linear error dynamics as the step shrinks
    (first order in the step: the held D qd(t_k) against the plant's D qd(t))."""
    coarse, fine = pdfl_departure(5e-5), pdfl_departure(2.5e-5)
    assert fine < 0.015
    assert 1.8 < coarse / fine < 2.4


def test_pdfl_under_1ms_sampling_departs_from_the_designed_dynamics():
    """Documents the zero-order-hold effect (PITFALLS): at the paper's 1 kHz the error
    departs from e'' + Kd e' + Kp e = 0 by about a quarter of the initial error."""
    at_1ms, at_half = pdfl_departure(1e-3), pdfl_departure(5e-4)
    assert 0.2 < at_1ms < 0.35
    assert at_half < 0.8 * at_1ms


def test_passivity_filtered_error_decays_as_the_theory_says():
    """Exact model: M r' + C r = -(K_G + D) r, so V = r^T M r / 2 has
    V' = -r^T (K_G + D) r <= -2 lambda_min V, and q_tilde' = -Lambda q_tilde + r."""
    plant = SoftArmModel(EXACT, max_step=5e-5)
    controller = PassivityController(model_params=EXACT, saturation=WIDE)
    h = 5e-5
    times, states, _, _ = closed_loop(controller, plant, T=0.05, h=h)
    dyn = plant.dynamics
    V, rates = [], []
    for t, x in zip(times, states):
        ref = PATH.reference(t, EXACT.L0, EXACT.r)
        _, _, r = controller.errors(ref, x[:3], x[3:6])
        M = dyn.mass_matrix(x[:3])
        V.append(0.5 * r @ M @ r)
        rates.append(np.linalg.eigvals(np.linalg.solve(M, np.diag(EXACT.D + 10.0))).real.min())
    V = np.array(V)
    assert np.all(np.diff(V) <= 1e-9 * V[0])
    # V decays at least at the rate 2 min eig(M^-1 (K_G + D)) (in the worst case over the run)
    bound = V[0] * np.exp(-2 * min(rates) * times)
    assert np.all(V <= bound * (1 + 1e-2) + 1e-12)
    q_tilde = states[:, :3] - reference_q(PATH, times, EXACT.L0, EXACT.r)
    assert np.abs(q_tilde[-1]).max() < 0.05 * np.abs(q_tilde[0]).max()


@pytest.mark.parametrize("model", [EXACT, UNCERTAIN], ids=["exact", "uncertain"])
def test_adaptive_lyapunov_function_does_not_increase(model):
    """Exact model, and K, D wrong (1020/77 against 1700/110):
    V = r^T M r / 2 + |theta_tilde|^2/(2 gamma)
    has V' = -r^T (K_G + D) r <= 0 along the continuous loop; at a small step it never rises.
    (r's own mode is ~8e3 1/s, so "small" means h = 10 us here.)"""
    plant = SoftArmModel(EXACT, max_step=1e-5)
    gamma = 1e5
    controller = AdaptivePassivityController(model_params=model, gamma=gamma,
                                             saturation=WIDE)
    times, states, _, thetas = closed_loop(controller, plant, T=0.01, h=1e-5)
    theta_true = np.concatenate([EXACT.K, EXACT.D])
    V = []
    for t, x, theta in zip(times, states, thetas):
        ref = PATH.reference(t, EXACT.L0, EXACT.r)
        _, _, r = controller.errors(ref, x[:3], x[3:6])
        V.append(0.5 * r @ plant.dynamics.mass_matrix(x[:3]) @ r
                 + 0.5 * np.sum((theta - theta_true) ** 2) / gamma)
    V = np.array(V)
    assert V[-1] < 0.8 * V[0]  # the r part decays; the theta part (|theta_tilde|^2/2gamma) stays
    assert np.diff(V).max() <= 0.0
    assert np.abs(thetas[-1] - thetas[0]).max() > 1.0  # the estimates did move


@pytest.mark.slow
def test_adaptive_tracks_better_than_passivity_under_uncertainty():
    plant = SoftArmModel(EXACT)
    errors = {}
    for name, controller in {
        "passivity": PassivityController(model_params=UNCERTAIN),
        "adaptive": AdaptivePassivityController(model_params=UNCERTAIN),
    }.items():
        times, states, _, _ = closed_loop(controller, plant, T=3.0, h=1e-3)
        tips = np.array([plant.tip(x) for x in states])
        targets = np.array([PATH.tip(t)[0] for t in times])
        late = times >= 2.0
        errors[name] = np.sqrt(np.mean(np.sum((tips - targets)[late] ** 2, axis=1)))
    assert errors["adaptive"] < 0.6 * errors["passivity"]


@pytest.mark.slow
def test_sigma_modification_keeps_the_estimates_bounded_under_noise():
    """Regulation with 1e-4 m noise: plain adaptation random-walks away, sigma stays put."""
    hold = TipPath(mode=HOLD, hold_tip=(0.0, 0.1, 0.147))
    drift = {}
    for name, sigma in (("plain", 0.0), ("sigma", 1e3)):
        plant = SoftArmModel(EXACT)
        controller = AdaptivePassivityController(model_params=EXACT, gamma=1e6, sigma=sigma,
                                                 sigma_mode="initial")
        _, _, _, thetas = closed_loop(controller, plant, T=2.0, h=1e-3, path=hold,
                                      sensor=NoisySensor(std=1e-4, seed=3))
        deviation = np.abs(thetas - thetas[0]).max(axis=1)
        drift[name] = (deviation[len(deviation) // 2], deviation[-1])
    plain_mid, plain_end = drift["plain"]
    sigma_mid, sigma_end = drift["sigma"]
    assert plain_end > 1.3 * plain_mid  # still drifting
    assert sigma_end < 0.2 * plain_end  # bounded
    assert sigma_end < 2.0 * sigma_mid + 1.0  # not growing


def test_observer_error_decays_at_the_rate_of_its_gains():
    """Exact model, no noise: e'' + g1 e' + g2 e = 0 (double pole at -1/eps)."""
    eps = 2e-3
    g1, g2 = gains_from_eps(eps)
    plant = SoftArmModel(EXACT, max_step=1e-5)
    observer = HighGainObserver(model_params=EXACT, g1=g1, g2=g2, max_step=1e-5)
    tau = np.array([40.0, 5.0, 3.0])
    # Start the plant at rest in its equilibrium under tau: a moving y held between samples
    # would floor the error at |qd| h / 2 and hide the decay.
    x = plant.initial_state()
    for _ in range(200):
        x = SoftArmModel(EXACT).advance(x, tau, 1e-2)
    observer.set_state(np.concatenate([x[:3] + 1e-3, [0.05, -0.05, 0.02]]))
    h = 1e-5
    errors = []
    for _ in range(int(0.02 / h)):
        observer.advance(x[:3], tau, h)
        x = plant.advance(x, tau, h)
        errors.append(np.abs(observer.q_hat - x[:3]).max())
    errors = np.array(errors)
    t = h * np.arange(1, errors.size + 1)
    # (a + b t) e^(-t/eps): log(err) + t/eps grows only logarithmically
    late = t > 5 * eps
    rate = -np.polyfit(t[late], np.log(errors[late]), 1)[0]
    assert 0.7 / eps < rate < 1.1 / eps
    assert errors[-1] < 1e-5 * errors[0]


def test_observer_w_solver_inverts_its_stiff_jacobian():
    """The observer's hand-eliminated solve is (I - GAMMA h W)^-1 for the W its docstring
    names, W = [[-g1 I, I], [-(g2 I + M^-1 K), -M^-1 D]], built here as a matrix."""
    from softarm.integrator import GAMMA

    observer = HighGainObserver(model_params=UNCERTAIN, g1=1e3, g2=2.5e5)
    x = np.concatenate([SoftArmModel().initial_state()[:3] + 1e-3, [0.1, -0.2, 0.05]])
    step = 1e-3
    _, M = observer._derivative(x.tolist(), x[:3].tolist(), [40.0, 5.0, 3.0], None, True)
    M = np.array(M)
    M_inv, I3 = np.linalg.inv(M), np.eye(3)
    W = np.block([[-observer.g1 * I3, I3],
                  [-(observer.g2 * I3 + M_inv @ np.diag(UNCERTAIN.K)),
                   -M_inv @ np.diag(UNCERTAIN.D)]])
    r = np.random.default_rng(7).normal(size=6)
    expected = np.linalg.solve(np.eye(6) - GAMMA * step * W, r)
    np.testing.assert_allclose(observer._w_solver(GAMMA * step, M.tolist())(r.tolist()),
                               expected, rtol=1e-10, atol=1e-14)


def test_saturation_is_respected_exactly():
    sat = Saturation(tau_min=[0.0, 1.0, 2.0], tau_max=[10.0, 11.0, 12.0])
    ctrl = KinematicController(K_kin=1e5, saturation=sat)
    ref = Reference(np.array([1.0, -1.0, 0.0]), np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(ctrl.force(ref, np.zeros(3), np.zeros(3)), [10.0, 1.0, 2.0])
    ref = Reference(np.array([1e-5, 1e-5, 1e-5]), np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(ctrl.force(ref, np.zeros(3), np.zeros(3)), [1.0, 1.0, 2.0])


@pytest.mark.parametrize("kwargs, message", [
    ({"saturation": Saturation(tau_min=5.0, tau_max=1.0)},
     r"tau_min\[1\] = 5.0 > tau_max\[1\] = 1.0"),
    ({"Kp": -1.0}, r"Kp\[1\] = -1.0 must be a finite number > 0"),
    ({"Kd": float("nan")}, r"Kd\[1\] = nan must be a finite number > 0"),
])
def test_bad_controller_parameters_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PDFLController(**kwargs)


def test_trajectory_derivatives_match_differentiation_of_its_outputs():
    p = EXACT
    h = 1e-3
    for t in (0.0, 0.4, 2.1):
        ref = PATH.reference(t, p.L0, p.r)
        q = [PATH.reference(t + k * h, p.L0, p.r).q_d for k in (-2, -1, 1, 2)]
        qd = [PATH.reference(t + k * h, p.L0, p.r).qd_d for k in (-2, -1, 1, 2)]
        fd = (q[0] - 8 * q[1] + 8 * q[2] - q[3]) / (12 * h)  # fourth order
        fdd = (qd[0] - 8 * qd[1] + 8 * qd[2] - qd[3]) / (12 * h)
        np.testing.assert_allclose(ref.qd_d, fd, atol=1e-10)
        np.testing.assert_allclose(ref.qdd_d, fdd, atol=1e-8)


def test_inverse_kinematics_reproduces_the_papers_path():
    p = EXACT
    for t in np.linspace(0, 2 * np.pi / 3, 13):
        tip = tip_position(PATH.reference(t, p.L0, p.r).q_d, p.L0, p.r)
        np.testing.assert_allclose(tip, [0.1 * np.sin(3 * t), 0.1 * np.cos(3 * t), 0.147],
                                   atol=1e-15)


def test_sensor_is_reproducible_and_exact_without_noise():
    q = np.array([0.01, 0.02, 0.03])
    a, b = NoisySensor(1e-4, seed=5), NoisySensor(1e-4, seed=5)
    for _ in range(10):
        assert a.measure(q).tobytes() == b.measure(q).tobytes()
        a.advance()
        b.advance()
    assert not np.array_equal(NoisySensor(1e-4, seed=6).measure(q), a.measure(q))
    silent = NoisySensor(0.0, seed=1)
    for _ in range(3):
        assert silent.measure(q).tobytes() == q.tobytes()
        silent.advance()
    samples = []
    noisy = NoisySensor(1e-4, seed=2)
    for _ in range(4000):
        samples.append(noisy.measure(q) - q)
        noisy.advance()
    assert np.std(samples) == pytest.approx(1e-4, rel=0.05)
