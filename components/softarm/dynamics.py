"""Lagrangian dynamics of the section: ``M qdd + C qd + D qd + K q + G + H = tau`` (paper Eq. 4).

The paper's terms (MODEL.md, "Dynamics"):

    M[j,k] = m int (dP/dq_j).(dP/dq_k) dxi + Ixx int T2((dR/dq_j)^T dR/dq_k) dxi
    C[k,j] = sum_i Gamma_ijk(M) qd_i,  Gamma_ijk = (dM[k,j]/dq_i + dM[k,i]/dq_j - dM[i,j]/dq_k)/2
    G = dU/dq,  U = -m g int P_z dxi   (g = -9.81 is the z component of gravity)

How they are computed. The geometry depends on q only through the arc coordinates
s = (L, b) = s0 + A q (see kinematics), and it is symmetric under rotations about z and
mirror images in vertical planes. Hence, in arc coordinates,

    M_s = [[e, d b^T], [d b, a I + c b b^T]],   U = -m g L u0(S),    S = |b|^2 = phi^2,
    e = m e0(S), d = m L d0(S), a = m L^2 av(S) + Ixx aw(S), c = m L^2 cv(S) + Ixx cw(S),

with seven scalar "shape integrals" over xi of products of the smooth kernels of
``smooth`` (their integrands are listed in ``SHAPE_INTEGRANDS``). M = A^T M_s A,
C = A^T C_s A and G = A^T G_s follow by the tensor rule of a linear change of coordinates.

The shape integrals are entire functions of S. ``shape_integrals_quadrature`` evaluates them
by Gauss-Legendre quadrature (the reference: converges to machine precision with about 12
nodes over the workspace, see tests). The fast path integrates their Taylor series in S
term by term (int_0^1 xi^p dxi = 1/(p+1) exactly) and evaluates the seven polynomials and
their seven derivatives with ONE matrix-vector product against the powers of S; it is used
up to phi = 4 rad, where it agrees with quadrature to ~1e-15 relative, and quadrature takes
over beyond.

The forward dynamics then needs no 3x3 matrix algebra: the Coriolis vector follows from the
Lagrangian in closed form, and M_s has a 2x2-plus-scalar structure that is inverted by hand.
``_forward`` is the hot path of the plant and the observer (two calls per integration
step), ``inverse_dynamics`` that of the control laws: they work on plain Python floats,
because with three coordinates numpy's per-call overhead (about 1 us here) costs far more
than the arithmetic. The matrix-valued methods above them are the readable reference that
the tests hold them to.
"""

from __future__ import annotations

import functools

import numpy as np

from . import smooth
from .kinematics import SQRT3, actuator_to_arc, backbone_jacobians
from .parameters import ArmParameters

# Each shape integral: sum of coefficient * S**k * int_0^1 xi**p * (product of kernels at
# z = xi**2 S) dxi. Kernel names as in ``smooth``; d-prefixed names are z-derivatives.
SHAPE_INTEGRANDS: dict[str, list[tuple[float, int, int, tuple[str, ...]]]] = {
    # |dP/dL|^2 = |p|^2 with P = L p
    "e0": [(1, 4, 1, ("cosc2", "cosc2")), (1, 2, 0, ("sinc1", "sinc1"))],
    # p . (dp/db bdot) = d0 (b . bdot)
    "d0": [(1, 4, 0, ("cosc2", "cosc2")), (2, 6, 1, ("cosc2", "dcosc2")),
           (2, 4, 0, ("sinc1", "dsinc1"))],
    # |dp/db bdot|^2 = av |bdot|^2 + cv (b . bdot)^2
    "av": [(1, 4, 0, ("cosc2", "cosc2"))],
    "cv": [(4, 6, 0, ("cosc2", "dcosc2")), (4, 8, 1, ("dcosc2", "dcosc2")),
           (4, 6, 0, ("dsinc1", "dsinc1"))],
    # Omega_x^2 + Omega_y^2 + 2 Omega_z^2 = aw |bdot|^2 + cw (b . bdot)^2
    "aw": [(1, 2, 0, ("sinc1", "sinc1")), (2, 4, 1, ("cosc2", "cosc2"))],
    "cw": [(1, 4, 0, ("sinc3",)), (1, 4, 0, ("sinc3", "sinc1")), (-2, 4, 0, ("cosc2", "cosc2"))],
    # P_z = L u0-integrand
    "u0": [(1, 1, 0, ("sinc1",))],
}
SHAPE_NAMES = tuple(SHAPE_INTEGRANDS)

#: Bending angle up to which the series path is used, rad.
SERIES_MAX_PHI = 4.0
#: Taylor terms of each kernel product when building the series (exact coefficients).
_SERIES_TERMS = 48
#: Polynomial coefficients kept (degree + 1). Up to S = SERIES_MAX_PHI**2 = 16 the terms
#: beyond S**23 sum to less than 2e-18 of each integral's scale (sum |c_k| S^k), so 26 keeps
#: a margin; evaluating 48 terms would cost twice as much in np.power for no digit.
_SERIES_KEPT = 26


def _kernel_series(name: str, terms: int) -> np.ndarray:
    base = name.removeprefix("d")
    c = smooth.taylor_coefficients(base, terms + 1)
    if name.startswith("d"):
        return c[1:] * np.arange(1, terms + 1)
    return c[:terms]


def _shape_series(terms: int = _SERIES_TERMS, integrands=None) -> np.ndarray:
    """Coefficients (rows, terms + 2) of shape integrals as polynomials in S: by default the
    seven of ``SHAPE_INTEGRANDS``, else those of a table in its format."""
    integrands = SHAPE_INTEGRANDS if integrands is None else integrands
    out = np.zeros((len(integrands), terms + 2))
    n = np.arange(terms)
    for row, name in enumerate(integrands):
        for coef, p, k, kernels in integrands[name]:
            product = np.ones(1)
            for kernel in kernels:
                product = np.convolve(product, _kernel_series(kernel, terms))[:terms]
            out[row, k : k + terms] += coef * product / (p + 2 * n + 1)
    return out


@functools.cache
def _series_matrix() -> tuple[np.ndarray, np.ndarray]:
    """(rows: the 7 integrals' polynomial coefficients then their 7 S-derivatives, powers):
    one np.dot against S**powers evaluates all 14. Parameter-free, so built once."""
    series = _shape_series()[:, :_SERIES_KEPT]
    powers = np.arange(_SERIES_KEPT)
    derivative = np.zeros_like(series)
    derivative[:, :-1] = series[:, 1:] * powers[1:]
    matrix = np.ascontiguousarray(np.vstack([series, derivative]))
    matrix.flags.writeable = False
    return matrix, powers.astype(float)


def gauss_legendre(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    return 0.5 * (x + 1.0), 0.5 * w


_KERNELS = {
    "sinc1": smooth.sinc1, "cosc2": smooth.cosc2, "sinc3": smooth.sinc3,
    "dsinc1": smooth.dsinc1, "dcosc2": smooth.dcosc2,
}


def shape_integrals_quadrature(S, nodes: int = 16) -> np.ndarray:
    """The seven shape integrals at S = phi^2 by Gauss-Legendre quadrature (complex-safe)."""
    xi, weight = gauss_legendre(nodes)
    z = xi**2 * S
    values = {name: f(z) for name, f in _KERNELS.items()}
    out = []
    for name in SHAPE_NAMES:
        total = 0.0
        for coef, p, k, kernels in SHAPE_INTEGRANDS[name]:
            integrand = coef * S**k * xi**p * np.prod([values[kn] for kn in kernels], axis=0)
            total = total + weight @ integrand
        out.append(total)
    return np.array(out)


class ArcInertia:
    """M_s = [[e, d b^T], [d b, a I + c b b^T]] and U = -m g L u0, with S-derivatives (_p).

    A plain slotted record: it is built once per right-hand side, where a dataclass costs
    microseconds.
    """

    __slots__ = ("e", "d", "a", "c", "e_p", "d_p", "a_p", "c_p", "u0", "u0_p", "d0", "av", "cv")

    def __init__(self, L: float, S: float, m: float, ixx: float, values, slopes) -> None:
        e0, d0, av, cv, aw, cw, u0 = values
        e0p, d0p, avp, cvp, awp, cwp, u0p = slopes
        mL2 = m * L * L
        self.e, self.d = m * e0, m * L * d0
        self.a, self.c = mL2 * av + ixx * aw, mL2 * cv + ixx * cw
        self.e_p, self.d_p = m * e0p, m * L * d0p
        self.a_p, self.c_p = mL2 * avp + ixx * awp, mL2 * cvp + ixx * cwp
        self.u0, self.u0_p, self.d0, self.av, self.cv = u0, u0p, d0, av, cv


class ArmDynamics:
    """The dynamic terms of one section with fixed parameters.

    Methods take q (m) and qd (m/s) as length-3 sequences and return SI values
    (M in kg, C in kg/s, G and forces in N, energies in J).
    """

    def __init__(self, params: ArmParameters | None = None) -> None:
        self.params = params or ArmParameters()
        p = self.params
        self.A = actuator_to_arc(p.r)
        self._series, self._powers = _series_matrix()
        self._power_buffer = np.empty(self._powers.size)
        self._value_buffer = np.empty(2 * len(SHAPE_NAMES))
        self._series_max_S = SERIES_MAX_PHI**2
        # plain-float copies of the parameters for the hot path (ArmParameters is frozen)
        self._m, self._ixx, self._mg = float(p.m), float(p.Ixx), float(p.m * p.g)
        self._L0, self._r = float(p.L0), float(p.r)
        # M = A^T M_s A written out (see _mass_lists): A's bending rows give
        # A_u^T A_u + A_w^T A_w = (2 / (3 r^2)) (I - J/3), J the all-ones matrix.
        self._bend_diag = 4.0 / (9.0 * p.r * p.r)
        self._bend_off = -2.0 / (9.0 * p.r * p.r)

    # -- shape integrals -------------------------------------------------------------
    def shape_integrals(self, S: float) -> tuple[list[float], list[float]]:
        """Values and S-derivatives of the shape integrals (order of ``SHAPE_NAMES``)."""
        both = self._shape_values(S)
        return both[:7], both[7:]

    def _shape_values(self, S: float) -> list[float]:
        """The 7 shape integrals followed by their 7 S-derivatives, as one list of floats."""
        if S <= self._series_max_S:
            # Three numpy calls in all (power vector, product, conversion): their overhead,
            # not the 14 x 26 multiply-adds, is the cost.
            powers = np.power(S, self._powers, out=self._power_buffer)
            return np.dot(self._series, powers, out=self._value_buffer).tolist()
        step = 1e-30
        f = shape_integrals_quadrature(S + 1j * step, nodes=48)
        return f.real.tolist() + (f.imag / step).tolist()

    def _arc(self, q) -> tuple[float, float, float]:
        p = self.params
        q1, q2, q3 = q.tolist() if isinstance(q, np.ndarray) else q
        L = p.L0 + (q1 + q2 + q3) / 3.0
        u = (q2 + q3 - 2.0 * q1) / (3.0 * p.r)
        w = SQRT3 * (q3 - q2) / (3.0 * p.r)
        return L, u, w

    def _arc_rate(self, qd) -> tuple[float, float, float]:
        L, u, w = self._arc(qd)
        return L - self.params.L0, u, w

    def arc_inertia(self, L: float, S: float) -> ArcInertia:
        """The scalar blocks of M_s at arc length L (m) and S = phi^2."""
        values, slopes = self.shape_integrals(S)
        return ArcInertia(L, S, self.params.m, self.params.Ixx, values, slopes)

    # -- the paper's terms as matrices -----------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """M(q) (kg), symmetric positive definite."""
        L, u, w = self._arc(q)
        return self._mass_from_inertia(self.arc_inertia(L, u * u + w * w), u, w)

    def mass_matrix_derivatives(self, q) -> np.ndarray:
        """dM/dq_i (kg/m) as an array [i, row, col]."""
        L, u, w = self._arc(q)
        k = self.arc_inertia(L, u * u + w * w)
        m = self.params.m
        b = np.array([u, w])
        dMs = np.zeros((3, 3, 3))
        dMs[0, 0, 1:] = dMs[0, 1:, 0] = m * k.d0 * b
        dMs[0, 1:, 1:] = 2 * m * L * (k.av * np.eye(2) + k.cv * np.outer(b, b))
        for i in range(2):
            e_i = np.eye(2)[i]
            dMs[1 + i, 0, 0] = 2 * k.e_p * b[i]
            dMs[1 + i, 0, 1:] = dMs[1 + i, 1:, 0] = 2 * k.d_p * b[i] * b + k.d * e_i
            dMs[1 + i, 1:, 1:] = (
                2 * b[i] * (k.a_p * np.eye(2) + k.c_p * np.outer(b, b))
                + k.c * (np.outer(e_i, b) + np.outer(b, e_i))
            )
        # dM/dq_i = A^T (sum_l dM_s/ds_l A[l, i]) A
        return np.einsum("lk,lab->kab", self.A, self.A.T @ dMs @ self.A)

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """C(q, qd) (kg/s) from the Christoffel symbols of M, exactly as the paper writes them."""
        dM = self.mass_matrix_derivatives(q)
        qd = np.asarray(qd, float)
        t1 = np.einsum("ikj,i->kj", dM, qd)
        t2 = np.einsum("jki,i->kj", dM, qd)
        t3 = np.einsum("kij,i->kj", dM, qd)
        return 0.5 * (t1 + t2 - t3)

    def potential_energy(self, q) -> float:
        """Gravitational potential U (J); the elastic energy is q^T K q / 2 on top."""
        L, u, w = self._arc(q)
        (_, _, _, _, _, _, u0), _ = self.shape_integrals(u * u + w * w)
        return -self.params.m * self.params.g * L * u0

    def gravity(self, q) -> np.ndarray:
        """G(q) = dU/dq (N)."""
        L, u, w = self._arc(q)
        values, slopes = self.shape_integrals(u * u + w * w)
        mg = self.params.m * self.params.g
        G_s = -mg * np.array([values[6], 2 * L * slopes[6] * u, 2 * L * slopes[6] * w])
        return self.A.T @ G_s

    def kinetic_energy(self, q, qd) -> float:
        """T = qd^T M qd / 2 (J)."""
        qd = np.asarray(qd, float)
        return 0.5 * qd @ self.mass_matrix(q) @ qd

    def terms(self, q, qd) -> tuple[np.ndarray, ...]:
        """(M, C, G, K, D) at (q, qd), in the spirit of jsrm's ``dynamical_matrices``."""
        p = self.params
        return (self.mass_matrix(q), self.coriolis_matrix(q, qd), self.gravity(q),
                np.diag(p.K), np.diag(p.D))

    # -- fast paths --------------------------------------------------------------------
    def coriolis_force(self, q, qd) -> np.ndarray:
        """C(q, qd) qd (N), from the Lagrangian in arc coordinates (no matrices)."""
        L, u, w = self._arc(q)
        Ld, ud, wd = self._arc_rate(qd)
        n_L, n_u, n_w = self._coriolis_arc(L, u, w, Ld, ud, wd, self._shape_values(u * u + w * w))
        return self.A.T @ np.array([n_L, n_u, n_w])

    def inverse_dynamics(self, q, qd, v, a) -> list[float]:
        """M(q) a + C(q, qd) v + G(q) (N), as plain floats: the model-based part of the
        control laws (PD+FL: v = None, meaning qd; passivity: v the reference velocity),
        with one evaluation of the shape integrals instead of three matrix methods.

        In arc coordinates (module doc) M_s a_s = (e a_L + d b.a_b, d b a_L + a a_b +
        c b (b.a_b)), G_s = -m g (u0, 2 L u0' b), and C_s v_s by polarisation: the
        Christoffel symbols are symmetric in their first two indices, so C(q, x) y is a
        symmetric bilinear form and C(q, x) y = (n(x + y) - n(x - y)) / 4 with
        n(z) = C(q, z) z (``_coriolis_arc``). The actuator forces are A^T of the sum.
        Raises ValueError when L <= 0 (as the forward dynamics): a law must not compute a
        force from an arm that the model cannot represent.
        """
        q1, q2, q3 = q
        r = self._r
        L = self._L0 + (q1 + q2 + q3) / 3.0
        u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
        w = SQRT3 * (q3 - q2) / (3.0 * r)
        if not L > 0:
            raise ValueError(f"arc length L = {L} m must be > 0")
        shape = self._shape_values(u * u + w * w)
        e0, d0, av, cv, aw, cw, u0, _, _, _, _, _, _, u0_p = shape
        m, mg = self._m, self._mg
        mL = m * L
        e, d = m * e0, mL * d0
        a_, c = mL * L * av + self._ixx * aw, mL * L * cv + self._ixx * cw
        aL, au, aw_ = self._arc_rate(a)
        b_a = u * au + w * aw_
        along = d * aL + c * b_a
        xL, xu, xw = self._arc_rate(qd)
        if v is None:  # C(q, qd) qd = n(qd): one evaluation
            n_L, n_u, n_w = self._coriolis_arc(L, u, w, xL, xu, xw, shape)
        else:  # the arc rates of qd +- v, by linearity of s = s0 + A q
            yL, yu, yw = self._arc_rate(v)
            nL_p, nu_p, nw_p = self._coriolis_arc(L, u, w, xL + yL, xu + yu, xw + yw, shape)
            nL_m, nu_m, nw_m = self._coriolis_arc(L, u, w, xL - yL, xu - yu, xw - yw, shape)
            n_L, n_u, n_w = 0.25 * (nL_p - nL_m), 0.25 * (nu_p - nu_m), 0.25 * (nw_p - nw_m)
        grav_b = -2.0 * mg * L * u0_p
        f_L = e * aL + d * b_a + n_L - mg * u0
        f_u = along * u + a_ * au + n_u + grav_b * u
        f_w = along * w + a_ * aw_ + n_w + grav_b * w
        # f = A^T f_s, A's rows (1, 1, 1)/3, (-2, 1, 1)/(3 r), (0, -sqrt3, sqrt3)/(3 r)
        base, bend, cross = f_L / 3.0, f_u / (3.0 * r), SQRT3 * f_w / (3.0 * r)
        return [base - 2.0 * bend, base + bend - cross, base + bend + cross]

    def _coriolis_arc(self, L, u, w, Ld, ud, wd, shape):
        """n = C_s(s, sdot) sdot in arc coordinates from the 14 values of ``_shape_values``.

        With beta = b . bdot and v2 = |bdot|^2, the Euler-Lagrange equations of
        T = (e Ld^2 + 2 d Ld beta + a v2 + c beta^2) / 2 give n_L along L and
        along_b b + along_bd bdot in the bending plane (the _p suffix is d/dS).
        """
        m, ixx = self._m, self._ixx
        _, d0, av, cv, aw, cw, _, e0p, d0p, avp, cvp, awp, cwp, _ = shape
        mL = m * L
        mL2 = mL * L
        d, c = mL * d0, mL2 * cv + ixx * cw
        e_p, d_p = m * e0p, mL * d0p
        a_p, c_p = mL2 * avp + ixx * awp, mL2 * cvp + ixx * cwp
        beta = u * ud + w * wd
        v2 = ud * ud + wd * wd
        n_L = 2 * e_p * beta * Ld + 2 * d_p * beta * beta + (d - mL * av) * v2 \
            - mL * cv * beta * beta
        along_b = (m * d0 - e_p) * Ld * Ld + 2 * mL * cv * Ld * beta \
            + c_p * beta * beta + (c - a_p) * v2
        along_bd = 2 * mL * av * Ld + 2 * a_p * beta
        return n_L, along_b * u + along_bd * ud, along_b * w + along_bd * wd

    def accelerations(self, q, qd, force) -> np.ndarray:
        """qdd (m/s^2) solving M qdd + C qd + G = force, for a generalized force (N) that
        already holds tau - D qd - K q - H."""
        q1, q2, q3 = q.tolist() if isinstance(q, np.ndarray) else q
        v1, v2, v3 = qd.tolist() if isinstance(qd, np.ndarray) else qd
        f1, f2, f3 = force.tolist() if isinstance(force, np.ndarray) else force
        return np.array(self._forward(q1, q2, q3, v1, v2, v3, f1, f2, f3, False)[:3])

    def _forward(self, q1, q2, q3, v1, v2, v3, f1, f2, f3, with_mass):
        """The forward dynamics on nine floats (q, qd, force as in ``accelerations``):
        (qdd1, qdd2, qdd3, M or None); ``with_mass`` also returns M(q) as nested lists,
        sharing the shape integrals (the integrators need both at the start of a step).
        Raises ValueError when L <= 0."""
        r, m = self._r, self._m
        # arc coordinates s = (L, u, w) and rates, as in _arc
        L = self._L0 + (q1 + q2 + q3) / 3.0
        u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
        w = SQRT3 * (q3 - q2) / (3.0 * r)
        Ld = (v1 + v2 + v3) / 3.0
        ud = (v2 + v3 - 2.0 * v1) / (3.0 * r)
        wd = SQRT3 * (v3 - v2) / (3.0 * r)
        if not L > 0:
            raise ValueError(f"arc length L = {L} m must be > 0")
        S = u * u + w * w
        shape = self._shape_values(S)
        e0, d0, av, cv, aw, cw, u0, _, _, _, _, _, _, u0_p = shape
        # the scalar blocks of M_s (module doc; same as ArcInertia)
        mL = m * L
        e, d = m * e0, mL * d0
        a, c = mL * L * av + self._ixx * aw, mL * L * cv + self._ixx * cw
        n_L, n_u, n_w = self._coriolis_arc(L, u, w, Ld, ud, wd, shape)
        mg = self._mg
        # right-hand side in arc coordinates: A^-T force - n - G_s, G_s = -m g (u0, 2 L u0_p b)
        grav_b = 2.0 * mg * L * u0_p
        r_L = f1 + f2 + f3 - n_L + mg * u0
        r_u = r * (0.5 * (f2 + f3) - f1) - n_u + grav_b * u
        r_w = r * SQRT3 / 2 * (f3 - f2) - n_w + grav_b * w
        # M_s sdd = r_s: the components along b and across it decouple (a I + c b b^T)
        r_b = u * r_u + w * r_w
        a_cS = a + c * S
        det = e * a_cS - d * d * S
        Ldd = (a_cS * r_L - d * r_b) / det
        b_bdd = (e * r_b - d * S * r_L) / det
        along = d * Ldd + c * b_bdd
        udd = (r_u - along * u) / a
        wdd = (r_w - along * w) / a
        # qdd = A^-1 sdd: l_i = dL - r b . d_i
        return (Ldd - r * udd,
                Ldd + r * (0.5 * udd - SQRT3 / 2 * wdd),
                Ldd + r * (0.5 * udd + SQRT3 / 2 * wdd),
                self._mass_lists(e, d, a, c, u, w) if with_mass else None)

    def _mass_lists(self, e, d, a, c, u, w):
        """M = A^T M_s A as nested lists, written out: with A's rows A_L = (1, 1, 1)/3 and
        g = u A_u + w A_w (the bending row along b),

            M[j][k] = e/9 + d/3 (g_j + g_k) + a (A_u^T A_u + A_w^T A_w)[j][k] + c g_j g_k.
        """
        inv3r = 1.0 / (3.0 * self._r)
        g1 = -2.0 * u * inv3r
        g2 = (u - SQRT3 * w) * inv3r
        g3 = (u + SQRT3 * w) * inv3r
        base, d3 = e / 9.0, d / 3.0
        diag, off = base + a * self._bend_diag, base + a * self._bend_off
        m11 = diag + 2.0 * d3 * g1 + c * g1 * g1
        m22 = diag + 2.0 * d3 * g2 + c * g2 * g2
        m33 = diag + 2.0 * d3 * g3 + c * g3 * g3
        m12 = off + d3 * (g1 + g2) + c * g1 * g2
        m13 = off + d3 * (g1 + g3) + c * g1 * g3
        m23 = off + d3 * (g2 + g3) + c * g2 * g3
        return [[m11, m12, m13], [m12, m22, m23], [m13, m23, m33]]

    def _mass_from_inertia(self, k: ArcInertia, u: float, w: float) -> np.ndarray:
        return np.array(self._mass_lists(k.e, k.d, k.a, k.c, u, w))


def mass_matrix_quadrature(q, params: ArmParameters, nodes: int = 16) -> np.ndarray:
    """M(q) straight from the paper's definition by Gauss-Legendre quadrature (reference)."""
    xi, weight = gauss_legendre(nodes)
    dP, dR = backbone_jacobians(q, xi, params.L0, params.r)
    translational = np.einsum("n,nxj,nxk->jk", weight, dP, dP)
    rr = np.einsum("njab,nkac->njkbc", dR, dR)
    t2 = rr[..., 0, 0] + rr[..., 1, 1]
    return params.m * translational + params.Ixx * np.einsum("n,njk->jk", weight, t2)


def gravity_quadrature(q, params: ArmParameters, nodes: int = 16) -> np.ndarray:
    """G(q) = -m g int dP_z/dq dxi by quadrature (reference for ``ArmDynamics.gravity``)."""
    xi, weight = gauss_legendre(nodes)
    dP, _ = backbone_jacobians(q, xi, params.L0, params.r)
    return -params.m * params.g * (weight @ dP[:, 2, :])
