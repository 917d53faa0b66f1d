"""Dynamics: the paper's definitions by quadrature, Lagrangian structure, energy, gravity."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from softarm import kinematics as kin
from softarm.dynamics import (
    SERIES_MAX_PHI,
    ArmDynamics,
    gauss_legendre,
    gravity_quadrature,
    mass_matrix_quadrature,
    shape_integrals_quadrature,
)
from softarm.parameters import INITIAL_TIP, ArmParameters
from softarm.plant import SoftArmModel

P = ArmParameters()
DYN = ArmDynamics(P)
rng = np.random.default_rng(7)
#: Workspace samples: the paper's circle, its initial point, random bends, the straight arm.
WORKSPACE = (
    [kin.inverse_kinematics([0.1 * np.sin(a), 0.1 * np.cos(a), 0.147], P.L0, P.r)
     for a in np.linspace(0, 2 * np.pi, 7)]
    + [kin.inverse_kinematics(INITIAL_TIP, P.L0, P.r), np.zeros(3), np.full(3, -0.02)]
    + [rng.uniform(-0.02, 0.03, 3) for _ in range(8)]
)


def potential_reference(q, nodes=24):
    """U = -m g int P_z dxi by quadrature of the backbone (complex-safe)."""
    xi, weight = gauss_legendre(nodes)
    _, Pm = kin.backbone(q, xi, P.L0, P.r)
    return -P.m * P.g * (weight @ Pm[:, 2])


def test_quadrature_converges_to_machine_precision():
    """Gauss-Legendre error of every shape integral vs nodes: at round-off (< 1e-14
    relative; some integrands cancel) by 12 nodes, and shrinking exponentially before."""
    for phi in (0.0, 1.2, 1.5, 3.0):
        exact = shape_integrals_quadrature(phi**2, nodes=64)
        errors = [np.max(np.abs(shape_integrals_quadrature(phi**2, n) - exact) / np.abs(exact))
                  for n in (2, 4, 6, 8, 12)]
        assert errors[0] > 1e-6 or phi == 0.0  # two nodes are not enough when bent
        assert errors[-1] < 1e-14
        assert all(b <= a * 1.01 + 1e-14 for a, b in zip(errors, errors[1:]))  # monotone


@pytest.mark.parametrize("phi", [0.0, 1e-9, 0.5, 1.49, 2.5, SERIES_MAX_PHI])
def test_series_path_equals_quadrature(phi):
    values, slopes = DYN.shape_integrals(phi**2)
    reference = shape_integrals_quadrature(phi**2, nodes=48)
    np.testing.assert_allclose(values, reference, rtol=5e-14, atol=1e-16)
    step = 1e-30
    slope_reference = shape_integrals_quadrature(phi**2 + 1j * step, nodes=48).imag / step
    np.testing.assert_allclose(slopes, slope_reference, rtol=5e-13, atol=1e-15)


def test_beyond_the_series_range_quadrature_takes_over():
    S = (SERIES_MAX_PHI + 0.5) ** 2
    values, _ = DYN.shape_integrals(S)
    np.testing.assert_allclose(values, shape_integrals_quadrature(S, 64), rtol=5e-14)


@pytest.mark.parametrize("q", WORKSPACE)
def test_mass_matrix_equals_the_papers_definition(q):
    np.testing.assert_allclose(DYN.mass_matrix(q), mass_matrix_quadrature(q, P, 24),
                               rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("q", WORKSPACE)
def test_mass_matrix_is_symmetric_positive_definite(q):
    M = DYN.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15 * np.abs(M).max())
    assert np.linalg.eigvalsh(M).min() > 1e-4  # kg; the smallest is the bending inertia


@pytest.mark.parametrize("q", WORKSPACE[::3])
def test_mass_matrix_derivatives_equal_complex_step(q):
    dM = DYN.mass_matrix_derivatives(q)
    for i in range(3):
        step = np.zeros(3, complex)
        step[i] = 1e-30j
        np.testing.assert_allclose(dM[i], mass_matrix_quadrature(q + step, P, 24).imag / 1e-30,
                                   rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("q", WORKSPACE)
def test_mdot_minus_2c_is_skew_symmetric(q):
    qd = rng.normal(0, 0.5, 3)
    N = np.einsum("iab,i->ab", DYN.mass_matrix_derivatives(q), qd) - 2 * DYN.coriolis_matrix(q, qd)
    assert np.abs(N).max() > 1e-3  # not trivially zero
    np.testing.assert_allclose(N + N.T, 0, atol=1e-13 * np.abs(N).max())


@pytest.mark.parametrize("q", WORKSPACE)
def test_coriolis_force_is_c_times_qd(q):
    qd = rng.normal(0, 0.5, 3)
    np.testing.assert_allclose(DYN.coriolis_force(q, qd), DYN.coriolis_matrix(q, qd) @ qd,
                               rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("q", WORKSPACE[::2])
def test_inverse_dynamics_is_m_a_plus_c_v_plus_g(q):
    """The control laws' fast path against the paper's matrices (Christoffel C, quadrature
    of M's definition), for an independent v and a (C(q, qd) v by polarisation), and for
    v = qd (PD+FL's C qd)."""
    qd, v, a = rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3), rng.normal(0, 5, 3)
    M, C = mass_matrix_quadrature(q, P), DYN.coriolis_matrix(q, qd)
    for velocity in (v, qd):
        expected = M @ a + C @ velocity + DYN.gravity(q)
        got = DYN.inverse_dynamics(list(q), list(qd), list(velocity), list(a))
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("q", WORKSPACE)
def test_gravity_is_the_gradient_of_the_potential(q):
    """G = dU/dq (MODEL.md's sign), by complex step of U computed from the backbone."""
    grad = [potential_reference(q + 1e-30j * e).imag / 1e-30 for e in np.eye(3)]
    np.testing.assert_allclose(DYN.gravity(q), grad, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(DYN.gravity(q), gravity_quadrature(q, P), rtol=1e-13, atol=1e-15)
    assert DYN.potential_energy(q) == pytest.approx(potential_reference(q), rel=1e-14)


def test_gravity_pulls_down():
    """Extending all actuators equally raises the tip: G is then a positive (restoring) force."""
    G = DYN.gravity(np.zeros(3))
    np.testing.assert_allclose(G, P.m * 9.81 * 0.5 / 3, rtol=1e-14)  # U = m g0 L/2


@pytest.mark.parametrize("q", WORKSPACE[:4])
def test_forward_dynamics_solves_the_equation_of_motion(q):
    qd = rng.normal(0, 0.5, 3)
    force = rng.normal(0, 10, 3)
    M, C, G, _, _ = DYN.terms(q, qd)
    np.testing.assert_allclose(M @ DYN.accelerations(q, qd, force) + C @ qd + G, force,
                               rtol=1e-12, atol=1e-12)


def test_dynamics_are_continuous_through_the_straight_arm():
    """M, G, C qd and qdd within 1e-9 of the straight arm: no jump and no NaN."""
    qd = np.array([0.2, -0.1, 0.05])
    force = np.array([1.0, 2.0, 3.0])

    def values(q):
        return np.concatenate([DYN.mass_matrix(q).ravel(), DYN.gravity(q),
                               DYN.coriolis_force(q, qd), DYN.accelerations(q, qd, force),
                               DYN.mass_matrix_derivatives(q).ravel()])

    at_straight = values(np.zeros(3))
    assert np.all(np.isfinite(at_straight))
    for direction in ([1, 0, 0], [0, -1, 1], [0.3, 0.2, -0.5]):
        near = values(1e-9 * np.array(direction, float))
        assert np.abs(near - at_straight).max() <= 1e-9 * 1e4 * np.abs(at_straight).max()


@pytest.mark.slow
def test_energy_is_conserved_without_damping_and_hysteresis():
    """D = 0, H = 0, tau = 0: T + U + q^T K q / 2 drifts by < 1e-8 (relative) over 2 s."""
    model = SoftArmModel(ArmParameters(D=0.0, hysteresis=False))
    dyn = model.dynamics
    K = model.params.K
    x0 = model.initial_state(qd0=[0.3, -0.2, 0.1])

    def energy(x):
        q, qd = x[:3], x[3:6]
        return dyn.kinetic_energy(q, qd) + dyn.potential_energy(q) + 0.5 * q @ (K * q)

    sol = solve_ivp(lambda t, x: model.derivative(x, [0.0, 0.0, 0.0]), (0, 2.0), x0,
                    method="DOP853", rtol=1e-13, atol=1e-15, dense_output=False)
    assert sol.success
    e = np.array([energy(x) for x in sol.y.T[:: max(1, sol.y.shape[1] // 400)]])
    drift = np.abs(e - e[0]).max() / abs(e[0])
    assert drift < 1e-8
    # and the energy is really exchanged: the kinetic part swings by a sizable fraction
    kinetic = np.array([dyn.kinetic_energy(x[:3], x[3:6]) for x in sol.y.T[::50]])
    assert kinetic.max() > 1e-3 * abs(e[0])


def test_energy_with_the_opposite_gravity_sign_is_not_conserved():
    """The energy test decides the gravity sign (MODEL.md): flipping G in the dynamics breaks it."""
    model = SoftArmModel(ArmParameters(D=0.0, hysteresis=False))
    dyn, K = model.dynamics, model.params.K
    x0 = model.initial_state()

    def flipped(t, x):
        q, qd = x[:3], x[3:6]
        force = -K * q + 2 * dyn.gravity(q)  # the model subtracts G; this adds it instead
        return np.concatenate([qd, dyn.accelerations(q, qd, force)])

    x0 = x0[:6]

    def energy(x):
        return (dyn.kinetic_energy(x[:3], x[3:6]) + dyn.potential_energy(x[:3])
                + 0.5 * x[:3] @ (K * x[:3]))

    sol = solve_ivp(flipped, (0, 0.5), x0, method="DOP853", rtol=1e-12, atol=1e-14)
    e = np.array([energy(x) for x in sol.y.T])
    assert np.abs(e - e[0]).max() / abs(e[0]) > 1e-4
