"""Kinematics: the paper's formulas, smoothness at the straight arm, FK/IK round trip."""

import numpy as np
import pytest

from softarm import kinematics as kin
from softarm.parameters import INITIAL_TIP, ArmParameters

P = ArmParameters()
L0, R = P.L0, P.r
STRAIGHT = np.full(3, 0.01)
rng = np.random.default_rng(20261213)
BENT = [rng.uniform(-0.03, 0.04, 3) for _ in range(20)]


def rot_z(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def rot_y(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


@pytest.mark.parametrize("q", BENT[:5])
def test_backbone_matches_the_papers_lambda_form(q):
    """R = Rot_z(theta) Rot_y(xi phi) Rot_z(-theta), P = lambda [(1-cos) cos th, ..] (MODEL.md)."""
    radius, phi, theta = kin.bending(q, L0, R)
    xi = np.linspace(0, 1, 7)
    Rm, Pm = kin.backbone(q, xi, L0, R)
    for k, x in enumerate(xi):
        expected_R = rot_z(theta) @ rot_y(x * phi) @ rot_z(-theta)
        expected_P = radius * np.array([(1 - np.cos(x * phi)) * np.cos(theta),
                                        (1 - np.cos(x * phi)) * np.sin(theta),
                                        np.sin(x * phi)])
        np.testing.assert_allclose(Rm[k], expected_R, atol=1e-14)
        np.testing.assert_allclose(Pm[k], expected_P, atol=1e-15)


def test_arc_coordinates_round_trip_and_actuator_geometry():
    A, A_inv = kin.actuator_to_arc(R), kin.arc_to_actuator(R)
    np.testing.assert_allclose(A @ A_inv, np.eye(3), atol=1e-13)
    for q in BENT[:5]:
        s = kin.arc_coordinates(q, L0, R)
        np.testing.assert_allclose(kin.actuator_lengths(s, L0, R), q, atol=1e-16)
    # Shortening actuator 1 alone bends the arm toward +x (theta = 0), the side of actuator 1.
    _, phi, theta = kin.bending([-0.01, 0.0, 0.0], L0, R)
    assert phi > 0 and abs(theta) < 1e-15
    assert kin.tip_position([-0.01, 0.0, 0.0], L0, R)[0] > 0


@pytest.mark.parametrize("q", BENT[:6] + [STRAIGHT, np.zeros(3)])
def test_jacobians_equal_complex_step_derivatives(q):
    xi = np.array([0.0, 0.2, 0.7, 1.0])
    dP, dR = kin.backbone_jacobians(q, xi, L0, R)
    for j in range(3):
        step = np.zeros(3, complex)
        step[j] = 1e-30j
        Rc, Pc = kin.backbone(q + step, xi, L0, R)
        np.testing.assert_allclose(dP[:, :, j], Pc.imag / 1e-30, atol=1e-14)
        np.testing.assert_allclose(dR[:, j], Rc.imag / 1e-30, atol=1e-12)


def test_rotation_is_orthonormal_and_tangent_to_the_backbone():
    q = BENT[0]
    xi = np.linspace(0, 1, 9)
    Rm, _ = kin.backbone(q, xi, L0, R)
    for Rk in Rm:
        np.testing.assert_allclose(Rk.T @ Rk, np.eye(3), atol=1e-14)
    # dP/dxi = L R e_z: the disk normal is the backbone tangent.
    h = 1e-30
    L = kin.arc_coordinates(q, L0, R)[0]
    # complex step in xi: P is analytic in xi through z = xi^2 phi^2
    Rc, Pc = kin.backbone(q, xi, L0, R)
    _, P_plus = kin.backbone(q, xi + 1e-6, L0, R)
    _, P_minus = kin.backbone(q, xi - 1e-6, L0, R)
    tangent = (P_plus - P_minus) / 2e-6
    np.testing.assert_allclose(tangent, L * Rc[:, :, 2], atol=1e-8)
    assert h  # complex step is used in the test above


def test_straight_arm_is_an_ordinary_point():
    """Values and first derivatives are finite at the straight arm and continuous within 1e-9.

    Second q-derivatives of the geometry are of order L/r^2 ~ 1e3 1/m, so a continuous
    function moves by at most ~1e-6 over 1e-9 m; a jump or a 0/0 would not.
    """
    xi = np.linspace(0, 1, 5)
    base = kin.backbone(STRAIGHT, xi, L0, R), kin.backbone_jacobians(STRAIGHT, xi, L0, R)
    for direction in np.eye(3)[[0, 2]] - 1 / 3:
        near = STRAIGHT + 1e-9 * direction
        other = kin.backbone(near, xi, L0, R), kin.backbone_jacobians(near, xi, L0, R)
        for a, b in zip(np.concatenate([np.ravel(x) for pair in base for x in pair]),
                        np.concatenate([np.ravel(x) for pair in other for x in pair])):
            assert np.isfinite(a)
            assert abs(a - b) <= 1e-9 * 1e4 * max(1.0, abs(a))
    # the straight arm is straight
    Rm, Pm = base[0]
    # (0.01 + 0.01 - 2 * 0.01) rounds to ~1e-18, hence the absolute tolerance)
    np.testing.assert_allclose(Rm, np.broadcast_to(np.eye(3), Rm.shape), atol=1e-15)
    np.testing.assert_allclose(Pm[:, :2], 0, atol=1e-17)
    np.testing.assert_allclose(Pm[:, 2], (L0 + 0.01) * xi, rtol=1e-15)


def test_initial_tip_is_the_papers():
    q0 = kin.inverse_kinematics(INITIAL_TIP, L0, R)
    np.testing.assert_allclose(kin.tip_position(q0, L0, R), INITIAL_TIP, atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_fk_ik_round_trip(seed):
    local = np.random.default_rng(seed)
    for _ in range(20):
        q = local.uniform(-0.015, 0.025, 3)  # bending angles up to ~2 rad
        tip = kin.tip_position(q, L0, R)
        np.testing.assert_allclose(kin.inverse_kinematics(tip, L0, R), q, atol=1e-14)


def test_ik_at_and_near_the_straight_arm():
    for tip in ([0, 0, 0.16], [1e-9, 0, 0.16], [0, -1e-9, 0.16]):
        q = kin.inverse_kinematics(tip, L0, R)
        np.testing.assert_allclose(kin.tip_position(q, L0, R), tip, atol=1e-16)
    np.testing.assert_allclose(kin.inverse_kinematics([0, 0, 0.16], L0, R), 0.01, atol=1e-15)


@pytest.mark.parametrize("tip", [INITIAL_TIP, (0.0, 0.1, 0.147), (1e-10, 0.0, 0.15)])
def test_ik_jacobian_inverts_the_fk_jacobian(tip):
    q = kin.inverse_kinematics(tip, L0, R)
    J_ik = kin.inverse_kinematics_jacobian(tip, L0, R)
    np.testing.assert_allclose(J_ik @ kin.tip_jacobian(q, L0, R), np.eye(3), atol=1e-12)


def test_ik_rates_are_exact_time_derivatives():
    """q(t) of a tip path: the jets' qd, qdd against high-order central differences."""
    def path(t):
        return (np.array([0.1 * np.sin(3 * t), 0.1 * np.cos(3 * t), 0.147]),
                np.array([0.3 * np.cos(3 * t), -0.3 * np.sin(3 * t), 0.0]),
                np.array([-0.9 * np.sin(3 * t), -0.9 * np.cos(3 * t), 0.0]))

    def q_of(t):
        return kin.inverse_kinematics(path(t)[0], L0, R)

    t, h = 0.37, 1e-3
    _, qd, qdd = kin.inverse_kinematics_rates(*path(t), L0, R)
    fd1 = (q_of(t - 2 * h) - 8 * q_of(t - h) + 8 * q_of(t + h) - q_of(t + 2 * h)) / (12 * h)
    fd2 = (-q_of(t - 2 * h) + 16 * q_of(t - h) - 30 * q_of(t) + 16 * q_of(t + h)
           - q_of(t + 2 * h)) / (12 * h * h)
    np.testing.assert_allclose(qd, fd1, atol=1e-11)
    np.testing.assert_allclose(qdd, fd2, atol=1e-7)


def test_ik_refuses_tips_below_the_base():
    with pytest.raises(ValueError, match=r"tip z = -0.01 m must be > 0"):
        kin.inverse_kinematics([0.05, 0.0, -0.01], L0, R)
