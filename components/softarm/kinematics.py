"""Constant-curvature kinematics of the three-actuator section (paper Eqs. 1-3, MODEL.md).

Coordinates
    q = [l1, l2, l3]: actuator length changes (m); actuator i sits at angle 120 (i-1) degrees
    around the backbone, actuator 1 on +x.
    s = [L, u, w]: arc coordinates, an affine map of q (``s = s0 + A q``):
        L = L0 + (l1 + l2 + l3)/3                 arc length (m)
        u = (l2 + l3 - 2 l1)/(3 r)                bending vector b = (u, w) (rad),
        w = sqrt(3) (l3 - l2)/(3 r)               phi = |b|, theta = atan2(w, u).
    Conversely l_i = (L - L0) - r b . d_i with d_i the unit direction of actuator i.

Backbone at xi in [0, 1] (MODEL.md): R(xi) is the rotation by xi*phi about (-sin theta,
cos theta, 0), i.e. the rotation vector psi = xi (-w, u, 0); with z = xi**2 phi**2,

    R = I + sinc1(z) [psi]x + cosc2(z) [psi]x^2        (Rodrigues)
    P = L [xi**2 cosc2(z) u, xi**2 cosc2(z) w, xi sinc1(z)]

which equals the paper's lambda-form (lambda = L/phi) away from the straight arm and is
smooth through it. All functions here are vectorised over xi and accept complex q (tests
differentiate them by complex step).
"""

from __future__ import annotations

import math

import numpy as np

from .smooth import atanc, cosc2, dcosc2, dsinc1, sinc1, sinc1_cosc2, sinc3

SQRT3 = math.sqrt(3.0)

#: Unit directions of the actuators in the base plane.
ACTUATOR_DIRECTIONS = np.array([[1.0, 0.0], [-0.5, SQRT3 / 2], [-0.5, -SQRT3 / 2]])


def actuator_to_arc(r: float) -> np.ndarray:
    """The constant matrix A with ds = A dq (rows: L, u, w; columns: l1, l2, l3)."""
    return np.array(
        [
            [1 / 3, 1 / 3, 1 / 3],
            [-2 / (3 * r), 1 / (3 * r), 1 / (3 * r)],
            [0.0, -SQRT3 / (3 * r), SQRT3 / (3 * r)],
        ]
    )


def arc_to_actuator(r: float) -> np.ndarray:
    """The inverse of :func:`actuator_to_arc`: dq = A^-1 ds, l_i = dL - r b . d_i."""
    return np.column_stack([np.ones(3), -r * ACTUATOR_DIRECTIONS])


def arc_coordinates(q, L0: float, r: float) -> np.ndarray:
    """s = [L, u, w] (m, rad, rad) of actuator lengths q (m)."""
    q = np.asarray(q)
    return np.array([L0, 0.0, 0.0]) + actuator_to_arc(r) @ q


def actuator_lengths(s, L0: float, r: float) -> np.ndarray:
    """q (m) of arc coordinates s = [L, u, w]."""
    s = np.asarray(s)
    return arc_to_actuator(r) @ (s - np.array([L0, 0.0, 0.0]))


def bending(q, L0: float, r: float) -> tuple[float, float, float]:
    """The paper's configuration (lambda, phi, theta): radius of curvature (m, inf when
    straight), bending angle (rad), bending plane angle (rad, 0 when straight)."""
    L, u, w = np.real(arc_coordinates(q, L0, r))
    phi = math.hypot(u, w)
    radius = L / phi if phi > 0 else math.inf
    return radius, phi, math.atan2(w, u)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]x for an array of vectors v (..., 3) -> (..., 3, 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3), dtype=v.dtype)
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _rotation_vector(s: np.ndarray, xi: np.ndarray) -> np.ndarray:
    _, u, w = s
    zero = np.zeros_like(xi * u)
    return np.stack([-xi * w, xi * u, zero], axis=-1)


def backbone(q, xi, L0: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Orientation R(xi) (N, 3, 3) and position P(xi) (N, 3) (m) along the backbone."""
    xi = np.atleast_1d(np.asarray(xi, float))
    s = arc_coordinates(q, L0, r)
    L, u, w = s
    z = xi**2 * (u * u + w * w)
    k = _skew(_rotation_vector(s, xi))
    R = np.eye(3) + sinc1(z)[:, None, None] * k + cosc2(z)[:, None, None] * (k @ k)
    horizontal = L * xi**2 * cosc2(z)
    P = np.stack([horizontal * u, horizontal * w, L * xi * sinc1(z)], axis=-1)
    return R, P


def backbone_jacobians(q, xi, L0: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    """dP/dq (N, 3, 3) [node, coordinate, j] and dR/dq (N, 3, 3, 3) [node, j, row, col].

    dP/ds is differentiated by hand; dR/ds_j = R [Omega_j]x with the body angular
    velocity Omega_j = Jr(psi) dpsi/ds_j and the right Jacobian
    Jr = I - cosc2 [psi]x + sinc3 [psi]x^2 of SO(3).
    """
    xi = np.atleast_1d(np.asarray(xi, float))
    A = actuator_to_arc(r)
    s = arc_coordinates(q, L0, r)
    L, u, w = s
    b = np.array([u, w])
    z = xi**2 * (u * u + w * w)
    c2, s1, dc2, ds1 = cosc2(z), sinc1(z), dcosc2(z), dsinc1(z)
    n = xi.size
    dP_ds = np.zeros((n, 3, 3), dtype=np.result_type(z, float))
    dP_ds[:, :2, 0] = (xi**2 * c2)[:, None] * b
    dP_ds[:, 2, 0] = xi * s1
    for j in range(2):
        e_j = np.eye(2)[j]
        dP_ds[:, :2, 1 + j] = L * xi[:, None] ** 2 * (
            c2[:, None] * e_j + (2 * xi**2 * dc2 * b[j])[:, None] * b
        )
        dP_ds[:, 2, 1 + j] = L * 2 * xi**3 * ds1 * b[j]
    dP_dq = dP_ds @ A

    R, _ = backbone(q, xi, L0, r)
    k = _skew(_rotation_vector(s, xi))
    jr = np.eye(3) - cosc2(z)[:, None, None] * k + sinc3(z)[:, None, None] * (k @ k)
    dpsi_ds = np.zeros((n, 3, 3))  # [node, component, s_j]
    dpsi_ds[:, 1, 1] = xi
    dpsi_ds[:, 0, 2] = -xi
    omega_ds = jr @ dpsi_ds  # [node, component, s_j]
    omega_dq = omega_ds @ A  # [node, component, q_j]
    dR_dq = R[:, None] @ _skew(np.moveaxis(omega_dq, 2, 1))
    return dP_dq, dR_dq


def tip_position(q, L0: float, r: float) -> np.ndarray:
    """Tip position P(1) (m); real q takes a scalar fast path, complex q the backbone."""
    if isinstance(q, np.ndarray) and q.dtype == np.float64:
        q1, q2, q3 = q.tolist()  # the common case first: np.iscomplexobj alone costs ~1 us
    elif np.iscomplexobj(q):
        return backbone(q, 1.0, L0, r)[1][0]
    else:
        q1, q2, q3 = np.asarray(q, float).tolist()
    L = L0 + (q1 + q2 + q3) / 3.0
    u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
    w = SQRT3 * (q3 - q2) / (3.0 * r)
    s1, c2 = sinc1_cosc2(u * u + w * w)
    return np.array([L * c2 * u, L * c2 * w, L * s1])


def tip_jacobian(q, L0: float, r: float) -> np.ndarray:
    """d tip / dq (3 x 3, dimensionless)."""
    return backbone_jacobians(q, 1.0, L0, r)[0][0]


# ----------------------------------------------------------------------------------------
# Inverse kinematics
# ----------------------------------------------------------------------------------------
#
# The arc from the base, tangent to +z, through tip (x, y, z) with rho = |(x, y)| has
# tan(phi/2) = rho/z. With tau = (rho/z)**2 and A(tau) = atan(sqrt tau)/sqrt tau,
#     L = (rho**2 + z**2)/z * A(tau),     b = (u, w) = 2 (x, y)/z * A(tau),
# both smooth through the straight arm (A(0) = 1). Valid for z > 0 (phi < pi).


class _Jet:
    """A value with its first two time derivatives, for exact differentiation of the IK."""

    __slots__ = ("v", "d1", "d2")

    def __init__(self, v: float, d1: float = 0.0, d2: float = 0.0) -> None:
        self.v, self.d1, self.d2 = v, d1, d2

    def __add__(self, o):
        if type(o) is not _Jet:
            return _Jet(self.v + o, self.d1, self.d2)
        return _Jet(self.v + o.v, self.d1 + o.d1, self.d2 + o.d2)

    __radd__ = __add__

    def __mul__(self, o):
        if type(o) is not _Jet:  # a constant
            return _Jet(self.v * o, self.d1 * o, self.d2 * o)
        return _Jet(
            self.v * o.v,
            self.d1 * o.v + self.v * o.d1,
            self.d2 * o.v + 2 * self.d1 * o.d1 + self.v * o.d2,
        )

    __rmul__ = __mul__

    def reciprocal(self):
        inv = 1.0 / self.v
        return _Jet(inv, -self.d1 * inv**2, (2 * self.d1**2 * inv - self.d2) * inv**2)

    def __truediv__(self, o):
        o = o if isinstance(o, _Jet) else _Jet(o)
        return self * o.reciprocal()

    def apply(self, f: float, df: float, d2f: float):
        """Chain rule for a scalar function with value f, f', f'' at self.v."""
        return _Jet(f, df * self.d1, d2f * self.d1**2 + df * self.d2)


def _arc_of_tip(x: _Jet, y: _Jet, z: _Jet) -> tuple[_Jet, _Jet, _Jet]:
    if not z.v > 0:
        raise ValueError(
            f"tip z = {z.v} m must be > 0: the constant-curvature inverse kinematics "
            "covers bending angles below pi only"
        )
    rho2 = x * x + y * y
    inv_z = z.reciprocal()
    tau = rho2 * inv_z * inv_z
    a = tau.apply(*atanc(tau.v))
    L = (rho2 + z * z) * inv_z * a
    scale = 2.0 * inv_z * a
    return L, x * scale, y * scale


def inverse_kinematics_rates(tip, tip_rate, tip_accel, L0: float, r: float):
    """Exact q, dq/dt, d2q/dt2 (m, m/s, m/s^2) of a tip path with the given position (m),
    velocity (m/s) and acceleration (m/s^2) at one instant."""
    jets = [_Jet(float(p), float(v), float(a)) for p, v, a in zip(tip, tip_rate, tip_accel)]
    L, u, w = _arc_of_tip(*jets)
    return (np.array(_lengths(L.v - L0, u.v, w.v, r)), np.array(_lengths(L.d1, u.d1, w.d1, r)),
            np.array(_lengths(L.d2, u.d2, w.d2, r)))


_DIRECTIONS = tuple(tuple(d) for d in ACTUATOR_DIRECTIONS.tolist())


def _lengths(dL: float, u: float, w: float, r: float) -> list[float]:
    """l_i = dL - r b . d_i on plain floats (``actuator_lengths`` without the matrix)."""
    return [dL - r * (u * dx + w * dy) for dx, dy in _DIRECTIONS]


#: the redundancy rules of an arm of n sections (the trajectory's ``redundancy``): number ->
#: what it does. A new rule adds an entry here and its branch in
#: ``trajectory.PathEvaluator`` and kernel_code.tip_reference.
UNIFORM_CURVATURE = 1
REDUNDANCY_RULES = {UNIFORM_CURVATURE: "uniform curvature: the arm is one constant-curvature "
                    "arc, each section takes the share L0_k / sum L0 of its length and bending "
                    "(MODEL.md)"}


def inverse_kinematics_sections(tip, tip_rate, tip_accel, L0, r
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, dq/dt, d2q/dt2 (3n each; m, m/s, m/s^2) of an arm of n sections (L0, r: one per
    section, m) whose tip follows the given position, velocity and acceleration, by the
    uniform-curvature rule (MODEL.md, "Arms of several sections"): all sections bend in
    one plane with one curvature and one elongation ratio L_k / L0_k, so the arm is one
    arc of length sum L_k from the base, tangent to +z, through the tip. The one-section
    inverse kinematics on the whole arc gives (L, b); section k takes the share
    L0_k / sum L0 of both, exactly (so its derivatives are the arc's, scaled). At n = 1
    this is ``inverse_kinematics_rates`` (the share is exactly 1)."""
    L0, r = np.atleast_1d(np.asarray(L0, float)), np.atleast_1d(np.asarray(r, float))
    jets = [_Jet(float(p), float(v), float(a)) for p, v, a in zip(tip, tip_rate, tip_accel)]
    L, u, w = _arc_of_tip(*jets)
    total = 0.0
    for length in L0.tolist():
        total += length
    q, qd, qdd = [], [], []
    for L0_k, r_k in zip(L0.tolist(), r.tolist()):
        share = L0_k / total
        q += _lengths(L.v * share - L0_k, u.v * share, w.v * share, r_k)
        qd += _lengths(L.d1 * share, u.d1 * share, w.d1 * share, r_k)
        qdd += _lengths(L.d2 * share, u.d2 * share, w.d2 * share, r_k)
    return np.array(q), np.array(qd), np.array(qdd)


def inverse_kinematics(tip, L0: float, r: float) -> np.ndarray:
    """Actuator lengths q (m) that put the tip at ``tip`` (m), z > 0."""
    return inverse_kinematics_rates(tip, np.zeros(3), np.zeros(3), L0, r)[0]


def inverse_kinematics_jacobian(tip, L0: float, r: float) -> np.ndarray:
    """dq/dtip (3 x 3), exact: each column is the IK rate of a unit tip velocity."""
    return np.column_stack(
        [inverse_kinematics_rates(tip, e, np.zeros(3), L0, r)[1] for e in np.eye(3)]
    )
