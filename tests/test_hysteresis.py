"""Bouc-Wen: hysteresis loops, rate independence, the paper's parameters' growth."""

import numpy as np
from scipy.integrate import solve_ivp

from softarm.hysteresis import bouc_wen_rate, bouc_wen_slopes
from softarm.parameters import ArmParameters

P = ArmParameters()
ALPHA, BETA, GAMMA = P.alpha_h[:1], P.beta_h[:1], P.gamma_h[:1]
AMPLITUDE = 0.02  # m


def loop(omega, periods=2, samples=400):
    """h(t) under q = A sin(omega t), sampled at the same phases for every omega."""
    def rhs(t, h):
        qd = AMPLITUDE * omega * np.cos(omega * t)
        return bouc_wen_rate([qd], h, ALPHA, BETA, GAMMA)

    period = 2 * np.pi / omega
    phase = np.linspace(0, periods, samples)
    sol = solve_ivp(rhs, (0, periods * period), [0.0], t_eval=phase * period,
                    rtol=1e-11, atol=1e-13, max_step=period / 200)
    return AMPLITUDE * np.sin(2 * np.pi * phase), sol.y[0]


def test_loop_does_not_depend_on_the_rate():
    q_slow, h_slow = loop(omega=1.0)
    q_fast, h_fast = loop(omega=50.0)
    np.testing.assert_allclose(q_slow, q_fast, atol=1e-15)
    np.testing.assert_allclose(h_slow, h_fast, rtol=1e-7, atol=1e-9)


def test_loading_and_unloading_branches_differ():
    q, h = loop(omega=3.0, periods=2, samples=801)
    second = slice(400, 801)  # the second period, on the settled loop
    q2, h2 = q[second], h[second]
    rising = np.gradient(q2) > 0
    at_zero = np.abs(q2) < 2e-4
    h_up = h2[rising & at_zero].mean()
    h_down = h2[~rising & at_zero].mean()
    # With the paper's beta << |gamma| the loop is thin, but at q = 0 the branches differ by
    # ~1.7 % of the peak force: four orders above the integration tolerance.
    assert abs(h_up - h_down) > 5e-3 * np.abs(h2).max()
    # and the loop dissipates energy: the work of h around one cycle is positive
    work = np.trapezoid(h2, q2)
    assert work > 1e-6


def test_h_grows_exponentially_on_loading_with_the_papers_values():
    """beta + gamma < 0: dh/dq = alpha - (beta + gamma) |h| on loading, so h grows as
    (alpha/k)(exp(k q) - 1) with k = -(beta + gamma) (MODEL.md)."""
    k = -(BETA[0] + GAMMA[0])
    assert k > 0
    sol_t = solve_ivp(lambda t, h: bouc_wen_rate([1.0], h, ALPHA, BETA, GAMMA), (0, 0.05), [0.0],
                      rtol=1e-12, atol=1e-14)
    exact = ALPHA[0] / k * np.expm1(k * 0.05)
    np.testing.assert_allclose(sol_t.y[0, -1], exact, rtol=1e-9)


def test_slopes_equal_derivatives_away_from_switching():
    qd, h = [0.3, -0.2, 0.1], [2.0, 1.5, -0.7]
    alpha, beta, gamma = P.alpha_h, P.beta_h, P.gamma_h
    d_qd, d_h = bouc_wen_slopes(qd, h, alpha, beta, gamma)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-7
        fd_qd = (np.array(bouc_wen_rate(np.add(qd, e), h, alpha, beta, gamma))
                 - bouc_wen_rate(np.subtract(qd, e), h, alpha, beta, gamma)) / 2e-7
        fd_h = (np.array(bouc_wen_rate(qd, np.add(h, e), alpha, beta, gamma))
                - bouc_wen_rate(qd, np.subtract(h, e), alpha, beta, gamma)) / 2e-7
        assert abs(fd_qd[i] - d_qd[i]) < 1e-6 and abs(fd_h[i] - d_h[i]) < 1e-6


def test_no_motion_no_hysteresis_change():
    assert bouc_wen_rate([0.0] * 3, [5.0, -3.0, 0.0], P.alpha_h, P.beta_h, P.gamma_h) == [0.0] * 3
