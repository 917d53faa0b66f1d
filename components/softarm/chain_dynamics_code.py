"""Dynamics of an arm of n sections in numba's subset (MODEL.md, "Arms of several sections").

Run by ``softarm.kernels`` in the namespace of ``kernel_code`` and ``chain_kinematics_code``
(after both): compiled by numba when it is there, run plainly otherwise; this is the only
transcription of the n-section dynamics. At n = 1 it reduces to the one-section model's
terms (kernel_code's ``_coriolis`` and the same shape integrals), and the tests hold it to
``softarm.dynamics`` to rounding.

The energy (MODEL.md): T = sum_k int_0^1 [m_k/2 |dPw_k/dt|^2 + Ixx_k/2 T2(dRw_k/dt^T dRw_k/dt)]
dxi, U = sum_k m_k g0 int_0^1 z(Pw_k) dxi. In its own base frame, moving with velocity V,
angular velocity W (base axes), section k's kinetic energy is a quadratic form in
nu = (V, W, sdot) whose coefficients depend on s = (L, b) only (b = (u, w), S = |b|^2):

    T = m/2 |V|^2 + m V.(W x Pbar) + m V.(B sdot) + W^T Theta W / 2 + W.(E sdot)
        + sdot^T M_s sdot / 2

with the first moment Pbar = int P dxi = L (c1 b, u0), B = dPbar/ds, the rotational
inertia about the base Theta = m (tr(Sigma) I - Sigma) + Ixx (I + int t t^T) (Sigma =
int P P^T, t the backbone's tangent), the coupling E sdot = m int P x Pdot + Ixx int (w +
t (t . w)) (w the slices' angular velocity relative to the base) and the one-section M_s.
By the rotational symmetry of the arc each is a few scalar shape integrals of S times
vectors built from b and J b (J the quarter turn (x, y) -> (-y, x)):

    Pbar  = L (c1 b, u0)
    Theta = [[ta I + tb b b^T, tc b], [tc b^T, td]]
            ta = m L^2 e0 + Ixx, tb = -m L^2 av + Ixx s3, tc = -m L^2 s2 + Ixx (u0 - S s2),
            td = m L^2 S av + Ixx (2 - 2 S c1 + S^2 av),         s3 = e0 - S av
    E sdot = ea J bd + eb (b . bd) J b + ec (J b . bd) b + ed (J b . bd) e_z
            ea = m L^2 s2 + Ixx u0, eb = Ixx nu3 - 2 m L^2 chi, ec = -Ixx s2,
            ed = av (m L^2 + Ixx S)

with the integrals over xi of kernels at z = xi^2 S (' = d/dz, av and e0, u0 as in
``dynamics.SHAPE_INTEGRANDS``): c1 = int xi^2 cosc2, s2 = int xi^3 cosc2 sinc1,
chi = int xi^5 (cosc2 sinc1' - cosc2' sinc1), nu3 = int xi^3 sinc3 (``sections``'
COUPLING_INTEGRANDS). The Euler-Poincare (Hamel) equations of this Lagrangian give the
wrench the base must apply and the generalized force on s:

    F_lin = m (A + alpha x Pbar + W x (W x Pbar) + 2 W x Pbar' + Pbar'')
    F_ang = m Pbar x A + Theta alpha + Theta' W + W x Theta W + E sddot + E' sdot + W x E sdot
    Q     = M_s sddot + C_s sdot + m B^T A + E^T alpha
            + [W . (E' e_j) - W . (dE/ds_j sdot)]_j - [W^T (dTheta/ds_j) W / 2]_j

(' = d/dt along sdot; A, alpha the base's acceleration and angular acceleration, gravity in
A; the term in dB/ds cancels because B is a gradient). A section's base is the tip of the
one below: the wrench F_{k+1} it takes from the section above adds R F_lin' and
R F_ang' + P x R F_lin' to its own wrench and (R^T JP)^T F_lin' + (R^T Jw)^T F_ang' to its
Q (virtual power through the tip's Jacobians). That is recursive Newton-Euler over the
sections (``_chain_bias``: C(q, qd) qd + G, and inverse dynamics), and the composite-body
algorithm gives M (``_chain_mass``): O(n^2) with 6 x 6 and 6 x 3 blocks, no quadrature.
"""

import math

import numpy as np


# ------------------------------------------------------------------------------- sizes
@_jit(inline=True)
def _matrix_offset(n):
    """Where M (arc coordinates, 3n x 3n row-major) starts in the work array; after it the
    6 x 3 wrenches that _chain_mass carries down the chain."""
    return n * (SEC_WIDTH + SHAPE_ROWS)


@_jit(inline=True)
def chain_work_size(n):
    """Length of the work array of the chain's dynamics."""
    N = 3 * n
    return _matrix_offset(n) + N * N + 18


@_jit(inline=True)
def chain_w_size(n):
    """Length of the W-solver workspace of the chain's plant and observer: M (N x N, actuator
    coordinates), W's LDL^T factor (N x N), four coefficients per actuator, the step."""
    N = 3 * n
    return 2 * N * N + 4 * N + 4


# ------------------------------------------------------------------ section coefficients
@_jit(inline=True)
def _theta(L, S, m, ixx, w, so):
    """(ta, tb, tc, td) of Theta and their L- and S-derivatives (module doc)."""
    e0, av, u0, c1, s2 = w[so + H_E0], w[so + H_AV], w[so + H_U0], w[so + H_C1], w[so + H_S2]
    e0p, avp, u0p = w[so + H_E0P], w[so + H_AVP], w[so + H_U0P]
    c1p, s2p = w[so + H_C1P], w[so + H_S2P]
    mL2 = m * L * L
    s3 = e0 - S * av
    s3p = e0p - av - S * avp
    ta = mL2 * e0 + ixx
    tb = -mL2 * av + ixx * s3
    tc = -mL2 * s2 + ixx * (u0 - S * s2)
    td = mL2 * S * av + ixx * (2.0 - 2.0 * S * c1 + S * S * av)
    mL = 2.0 * m * L
    ta_L, tb_L, tc_L, td_L = mL * e0, -mL * av, -mL * s2, mL * S * av
    ta_S = mL2 * e0p
    tb_S = -mL2 * avp + ixx * s3p
    tc_S = -mL2 * s2p + ixx * (u0p - s2 - S * s2p)
    td_S = mL2 * (av + S * avp) + ixx * (-2.0 * c1 - 2.0 * S * c1p + 2.0 * S * av
                                         + S * S * avp)
    return ta, tb, tc, td, ta_L, tb_L, tc_L, td_L, ta_S, tb_S, tc_S, td_S


@_jit(inline=True)
def _eta(L, S, m, ixx, w, so):
    """(ea, eb, ec, ed) of E and their L- and S-derivatives (module doc; ec_L = 0)."""
    av, u0, s2, chi, nu3 = w[so + H_AV], w[so + H_U0], w[so + H_S2], w[so + H_CHI], \
        w[so + H_NU3]
    avp, u0p, s2p = w[so + H_AVP], w[so + H_U0P], w[so + H_S2P]
    chip, nu3p = w[so + H_CHIP], w[so + H_NU3P]
    mL2 = m * L * L
    mL = 2.0 * m * L
    ea = mL2 * s2 + ixx * u0
    eb = ixx * nu3 - 2.0 * mL2 * chi
    ec = -ixx * s2
    ed = av * (mL2 + ixx * S)
    ea_L, eb_L, ed_L = mL * s2, -2.0 * mL * chi, mL * av
    ea_S = mL2 * s2p + ixx * u0p
    eb_S = ixx * nu3p - 2.0 * mL2 * chip
    ec_S = -ixx * s2p
    ed_S = avp * (mL2 + ixx * S) + av * ixx
    return ea, eb, ec, ed, ea_L, eb_L, ed_L, ea_S, eb_S, ec_S, ed_S


@_jit(inline=True)
def _theta_times(ta, tb, tc, td, u, v, x0, x1, x2):
    """Theta x."""
    bx = u * x0 + v * x1
    return (ta * x0 + (tb * bx + tc * x2) * u, ta * x1 + (tb * bx + tc * x2) * v,
            tc * bx + td * x2)


@_jit(inline=True)
def _eta_times(ea, eb, ec, ed, u, v, xu, xw):
    """E x for the arc-coordinate vector x = (xL, xu, xw) (E's L-column is zero)."""
    bx = u * xu + v * xw
    jbx = u * xw - v * xu  # J b . x_b = b x x_b
    return (-ea * xw - eb * bx * v + ec * jbx * u, ea * xu + eb * bx * u + ec * jbx * v,
            ed * jbx)


@_jit(inline=True)
def _eta_t_times(ea, eb, ec, ed, u, v, a0, a1, a2):
    """E^T a as (u, w) components (its L component is zero)."""
    jba = u * a1 - v * a0  # J b . a_h
    ba = u * a0 + v * a1
    return (ea * a1 + eb * jba * u - ec * ba * v - ed * a2 * v,
            -ea * a0 + eb * jba * v + ec * ba * u + ed * a2 * u)


@_jit(inline=True)
def _section_local(L, m, ixx, w, so):
    """(e, d, a, cc): the blocks of the one-section M_s (dynamics.ArcInertia)."""
    mL = m * L
    return (m * w[so + H_E0], mL * w[so + H_D0], mL * L * w[so + H_AV] + ixx * w[so + H_AW],
            mL * L * w[so + H_CV] + ixx * w[so + H_CW])


# --------------------------------------------------------------------- one section's terms
@_jit(inline=True)
def _section_forces(w, ro, so, m, ixx, sdd0, sdd1, sdd2, with_velocity, base):
    """The section's own generalized force Q (its row's SQ_) and, unless ``base``, its own
    wrench at the base (SF_), for its base's (V, W, A, alpha) in its row and sddot; the
    velocity terms only ``with_velocity`` (module doc)."""
    L, u, v, S = w[ro + SL_], w[ro + SU_], w[ro + SW_], w[ro + SS_]
    Ld, ud, wd = w[ro + SLD_], w[ro + SUD_], w[ro + SWD_]
    e, d, a, cc = _section_local(L, m, ixx, w, so)
    # M_s sddot + C_s sdot (the one-section terms)
    b_a = u * sdd1 + v * sdd2
    along = d * sdd0 + cc * b_a
    qL = e * sdd0 + d * b_a
    qu = along * u + a * sdd1
    qw = along * v + a * sdd2
    if with_velocity:
        nL, nu, nw = _coriolis(L, u, v, Ld, ud, wd, w, so, m, ixx)
        qL, qu, qw = qL + nL, qu + nu, qw + nw
    # m B^T A (B = dPbar/ds, Pbar = L (c1 b, u0)): at the base only gravity's A_z
    A0, A1, A2 = w[ro + SA_], w[ro + SA_ + 1], w[ro + SA_ + 2]
    c1, c1p, u0, u0p = w[so + H_C1], w[so + H_C1P], w[so + H_U0], w[so + H_U0P]
    if base:
        qL += m * u0 * A2
        grav = 2.0 * m * L * u0p * A2
        w[ro + SQ_], w[ro + SQ_ + 1], w[ro + SQ_ + 2] = qL, qu + grav * u, qw + grav * v
        return
    bA = u * A0 + v * A1
    qL += m * (c1 * bA + u0 * A2)
    along = 2.0 * m * L * (c1p * bA + u0p * A2)
    qu += m * L * c1 * A0 + along * u
    qw += m * L * c1 * A1 + along * v
    al0, al1, al2 = w[ro + SAL_], w[ro + SAL_ + 1], w[ro + SAL_ + 2]
    ta, tb, tc, td, ta_L, tb_L, tc_L, td_L, ta_S, tb_S, tc_S, td_S = _theta(L, S, m, ixx, w, so)
    ea, eb, ec, ed, ea_L, eb_L, ed_L, ea_S, eb_S, ec_S, ed_S = _eta(L, S, m, ixx, w, so)
    # E^T alpha
    xu, xw = _eta_t_times(ea, eb, ec, ed, u, v, al0, al1, al2)
    qu += xu
    qw += xw
    # the wrench from the accelerations: m (A + alpha x Pbar + B sddot), m Pbar x A +
    # Theta alpha + E sddot
    p0, p1, p2 = L * c1 * u, L * c1 * v, L * u0
    y0, y1, y2 = _cross(al0, al1, al2, p0, p1, p2)
    bs0, bs1, bs2 = _arc_point_rate(L, u, v, sdd0, sdd1, sdd2, c1, c1p, u0, u0p)
    f0, f1, f2 = A0 + y0 + bs0, A1 + y1 + bs1, A2 + y2 + bs2
    z0, z1, z2 = _cross(p0, p1, p2, A0, A1, A2)
    t0, t1, t2 = _theta_times(ta, tb, tc, td, u, v, al0, al1, al2)
    h0, h1, h2 = _eta_times(ea, eb, ec, ed, u, v, sdd1, sdd2)
    n0, n1, n2 = m * z0 + t0 + h0, m * z1 + t1 + h1, m * z2 + t2 + h2
    if with_velocity:
        W0, W1, W2 = w[ro + SOM_], w[ro + SOM_ + 1], w[ro + SOM_ + 2]
        beta = u * ud + v * wd
        gam = u * wd - v * ud
        v2 = ud * ud + wd * wd
        # linear: W x (W x Pbar) + 2 W x Pbar' + Pbar''
        x0, x1, x2 = _cross(W0, W1, W2, p0, p1, p2)
        x0, x1, x2 = _cross(W0, W1, W2, x0, x1, x2)
        pv0, pv1, pv2 = _arc_point_rate(L, u, v, Ld, ud, wd, c1, c1p, u0, u0p)
        k0, k1, k2 = _cross(W0, W1, W2, pv0, pv1, pv2)
        pa0, pa1, pa2 = _arc_point_curvature(L, u, v, Ld, ud, wd, c1, c1p, w[so + H_C1PP], u0,
                                             u0p, w[so + H_U0PP])
        f0 += x0 + 2.0 * k0 + pa0
        f1 += x1 + 2.0 * k1 + pa1
        f2 += x2 + 2.0 * k2 + pa2
        # angular: Theta' W + W x Theta W + E' sdot + W x E sdot
        tda = ta_L * Ld + 2.0 * ta_S * beta
        tdb = tb_L * Ld + 2.0 * tb_S * beta
        tdc = tc_L * Ld + 2.0 * tc_S * beta
        tdd = td_L * Ld + 2.0 * td_S * beta
        bW = u * W0 + v * W1
        bdW = ud * W0 + wd * W1
        g0 = tda * W0 + tdb * bW * u + tb * (bdW * u + bW * ud) + tdc * W2 * u + tc * W2 * ud
        g1 = tda * W1 + tdb * bW * v + tb * (bdW * v + bW * wd) + tdc * W2 * v + tc * W2 * wd
        g2 = tdc * bW + tc * bdW + tdd * W2
        tw0, tw1, tw2 = _theta_times(ta, tb, tc, td, u, v, W0, W1, W2)
        x0, x1, x2 = _cross(W0, W1, W2, tw0, tw1, tw2)
        eda = ea_L * Ld + 2.0 * ea_S * beta
        edb = eb_L * Ld + 2.0 * eb_S * beta
        edc = 2.0 * ec_S * beta
        edd = ed_L * Ld + 2.0 * ed_S * beta
        # E' sdot = d/dt (E) sdot: (ea' J bd + (eb' beta + eb v2) J b + eb beta J bd
        #           + ec' gam b + ec gam bd, ed' gam)
        jbd0, jbd1 = -wd, ud
        jb0, jb1 = -v, u
        ee0 = eda * jbd0 + (edb * beta + eb * v2) * jb0 + eb * beta * jbd0 + edc * gam * u \
            + ec * gam * ud
        ee1 = eda * jbd1 + (edb * beta + eb * v2) * jb1 + eb * beta * jbd1 + edc * gam * v \
            + ec * gam * wd
        ee2 = edd * gam
        es0, es1, es2 = _eta_times(ea, eb, ec, ed, u, v, ud, wd)
        y0, y1, y2 = _cross(W0, W1, W2, es0, es1, es2)
        n0 += g0 + x0 + ee0 + y0
        n1 += g1 + x1 + ee1 + y1
        n2 += g2 + x2 + ee2 + y2
        # Q: the curl of E, [W . (E' e_j) - W . (dE/ds_j sdot)]_j, and -W^T dTheta/ds W / 2
        Wh2 = W0 * W0 + W1 * W1
        jbW = u * W1 - v * W0  # J b . W_h
        jbdW = ud * W1 - wd * W0  # J bd . W_h
        jW0, jW1 = -W1, W0  # J W_h
        qL -= W0 * (ea_L * jbd0 + eb_L * beta * jb0) + W1 * (ea_L * jbd1 + eb_L * beta * jb1) \
            + W2 * ed_L * gam
        cb = -2.0 * ea_S * jbdW + eb_L * Ld * jbW + eb * jbdW - 2.0 * ec_S * gam * bW \
            - 2.0 * ed_S * gam * W2
        cjb = edc * bW + ec * bdW + edd * W2
        cjbd = 2.0 * ec * bW + 2.0 * ed * W2
        cjw = -eda + eb * beta
        qu += cb * u + cjb * jb0 + cjbd * jbd0 + cjw * jW0 - ec * gam * W0
        qw += cb * v + cjb * jb1 + cjbd * jbd1 + cjw * jW1 - ec * gam * W1
        quad = ta_S * Wh2 + tb_S * bW * bW + 2.0 * tc_S * W2 * bW + td_S * W2 * W2
        qL -= 0.5 * (ta_L * Wh2 + tb_L * bW * bW + 2.0 * tc_L * W2 * bW + td_L * W2 * W2)
        qu -= quad * u + (tb * bW + tc * W2) * W0
        qw -= quad * v + (tb * bW + tc * W2) * W1
    w[ro + SQ_], w[ro + SQ_ + 1], w[ro + SQ_ + 2] = qL, qu, qw
    w[ro + SF_], w[ro + SF_ + 1], w[ro + SF_ + 2] = m * f0, m * f1, m * f2
    w[ro + SF_ + 3], w[ro + SF_ + 4], w[ro + SF_ + 5] = n0, n1, n2


@_jit(inline=True)
def _add_child_wrench(w, ro, co):
    """The wrench F' that the section above (row at w[co:]) applies at this section's tip,
    in the tip's axes: added to this section's wrench at its base (R f', R n' + P x R f'),
    and its virtual power through the tip Jacobians, St^T F', to Q."""
    F0, F1, F2 = w[co + SF_], w[co + SF_ + 1], w[co + SF_ + 2]
    F3, F4, F5 = w[co + SF_ + 3], w[co + SF_ + 4], w[co + SF_ + 5]
    T = ro + SST_
    q0 = w[T] * F0 + w[T + 3] * F1 + w[T + 6] * F2 + w[T + 9] * F3 + w[T + 12] * F4 + \
        w[T + 15] * F5
    q1 = w[T + 1] * F0 + w[T + 4] * F1 + w[T + 7] * F2 + w[T + 10] * F3 + w[T + 13] * F4 + \
        w[T + 16] * F5
    q2 = w[T + 2] * F0 + w[T + 5] * F1 + w[T + 8] * F2 + w[T + 11] * F3 + w[T + 14] * F4 + \
        w[T + 17] * F5
    R = _load9(w, ro + SR_)
    f0, f1, f2 = _mat(R, F0, F1, F2)
    m0, m1, m2 = _mat(R, F3, F4, F5)
    x0, x1, x2 = _cross(w[ro + SP_], w[ro + SP_ + 1], w[ro + SP_ + 2], f0, f1, f2)
    w[ro + SQ_] += q0
    w[ro + SQ_ + 1] += q1
    w[ro + SQ_ + 2] += q2
    w[ro + SF_] += f0
    w[ro + SF_ + 1] += f1
    w[ro + SF_ + 2] += f2
    w[ro + SF_ + 3] += m0 + x0
    w[ro + SF_ + 4] += m1 + x1
    w[ro + SF_ + 5] += m2 + x2


# ------------------------------------------------------------------------ the chain
@_jit(refcounted=False)
def _chain_setup(q, cc, series, w):
    """Arc coordinates, shape values and tip poses of every section into w; False outside
    the model (a section's L <= 0, or its bending beyond the series' 4 rad)."""
    n = chain_sections(cc)
    ok = True
    for k in range(n):
        ro, so = k * SEC_WIDTH, shape_offset(n, k)
        if not _section_arc(k, q, cc, w, ro):
            # no return inside a loop: numba would then count references to every array
            # argument (atomic operations at each call)
            ok = False
            break
        # every row (the vectorized loop does all 32 as fast as the 16 to 24 a section
        # needs: the top one no tip, the base one no coupling, n = 1 neither)
        _series_rows(w[ro + SS_], series, w, so)
        if k < n - 1:
            _section_tip(w, ro, so)
    return ok


@_jit(refcounted=False)
def _chain_rates(qd, qo, cc, w):
    """Every section's sdot from qd (3n, at qd[qo:]) and its tip's velocity products."""
    n = chain_sections(cc)
    for k in range(n):
        _section_rates(k, qd, qo, cc, w, k * SEC_WIDTH, shape_offset(n, k), k < n - 1)


@_jit(refcounted=False)
def _chain_forces(cc, w, sdd, so, with_velocity, g):
    """Recursive Newton-Euler: the generalized forces on s (arc coordinates) into each
    section's SQ_ for the sections' sddot (3n, arc coordinates, at sdd[so:]) at the rates
    in w, with gravity g (m/s^2; 0: none). ``with_velocity`` False skips the velocity terms
    (the rates in w must then be zero)."""
    n = chain_sections(cc)
    _ground(w, 0, g)
    for k in range(n - 1):
        j = so + 3 * k
        _propagate(w, k * SEC_WIDTH, (k + 1) * SEC_WIDTH, sdd[j], sdd[j + 1], sdd[j + 2])
    for k in range(n - 1, -1, -1):
        o = CH + NC * k
        j = so + 3 * k
        ro = k * SEC_WIDTH
        _section_forces(w, ro, shape_offset(n, k), cc[o + M_], cc[o + IXX_], sdd[j],
                        sdd[j + 1], sdd[j + 2], with_velocity, k == 0)
        if k < n - 1:
            _add_child_wrench(w, ro, ro + SEC_WIDTH)


@_jit(inline=True)
def _section_inertia(w, ro, so, m, ixx):
    """The section's own inertia at its base at fixed shape (force and moment per (A,
    alpha): [[m I, -[h]x], [[h]x, Theta]]): its first moment h = m Pbar and the upper
    triangle (00, 01, 02, 11, 12, 22) of Theta (its mass is m)."""
    L, u, v, S = w[ro + SL_], w[ro + SU_], w[ro + SW_], w[ro + SS_]
    c1 = w[so + H_C1]
    p0, p1, p2 = L * c1 * u, L * c1 * v, L * w[so + H_U0]
    ta, tb, tc, td = _theta(L, S, m, ixx, w, so)[:4]
    return (m * p0, m * p1, m * p2, ta + tb * u * u, tb * u * v, tc * u, ta + tb * v * v,
            tc * v, td)


@_jit(inline=True)
def _section_coupling(w, ro, so, m, ixx, F):
    """U = [m B; E] (6 x 3 row-major at w[F:]): the wrench at the base per the section's
    own sddot."""
    L, u, v, S = w[ro + SL_], w[ro + SU_], w[ro + SW_], w[ro + SS_]
    c1, c1p, u0, u0p = w[so + H_C1], w[so + H_C1P], w[so + H_U0], w[so + H_U0P]
    w[F], w[F + 3], w[F + 6] = m * c1 * u, m * c1 * v, m * u0
    b0, b1, b2 = _arc_point_rate(L, u, v, 0.0, 1.0, 0.0, c1, c1p, u0, u0p)
    w[F + 1], w[F + 4], w[F + 7] = m * b0, m * b1, m * b2
    b0, b1, b2 = _arc_point_rate(L, u, v, 0.0, 0.0, 1.0, c1, c1p, u0, u0p)
    w[F + 2], w[F + 5], w[F + 8] = m * b0, m * b1, m * b2
    ea, eb, ec, ed = _eta(L, S, m, ixx, w, so)[:4]
    w[F + 9] = w[F + 12] = w[F + 15] = 0.0
    e0, e1, e2 = _eta_times(ea, eb, ec, ed, u, v, 1.0, 0.0)
    w[F + 10], w[F + 13], w[F + 16] = e0, e1, e2
    e0, e1, e2 = _eta_times(ea, eb, ec, ed, u, v, 0.0, 1.0)
    w[F + 11], w[F + 14], w[F + 17] = e0, e1, e2


@_jit(inline=True)
def _wrenches_to_base(w, ro, F):
    """The three wrenches at w[F:] (6 x 3 row-major, in the tip's axes, about the tip)
    moved to the base, in place: force R f, moment R n + P x R f."""
    R = _load9(w, ro + SR_)
    P0, P1, P2 = w[ro + SP_], w[ro + SP_ + 1], w[ro + SP_ + 2]
    for col in range(3):
        f0, f1, f2 = _mat(R, w[F + col], w[F + 3 + col], w[F + 6 + col])
        m0, m1, m2 = _mat(R, w[F + 9 + col], w[F + 12 + col], w[F + 15 + col])
        x0, x1, x2 = _cross(P0, P1, P2, f0, f1, f2)
        w[F + col], w[F + 3 + col], w[F + 6 + col] = f0, f1, f2
        w[F + 9 + col], w[F + 12 + col], w[F + 15 + col] = m0 + x0, m1 + x1, m2 + x2


@_jit(inline=True)
def _tip_power(w, ro, F, M, mo, N):
    """St^T F (3 x 3) into M[mo:] (rows N apart): the virtual power of the three wrenches
    at w[F:] (6 x 3, in the section's tip axes) through its tip Jacobians St (whose
    moment rows have a zero L column)."""
    T = ro + SST_
    for col in range(3):
        F0, F1, F2 = w[F + col], w[F + 3 + col], w[F + 6 + col]
        F3, F4, F5 = w[F + 9 + col], w[F + 12 + col], w[F + 15 + col]
        M[mo + col] = w[T] * F0 + w[T + 3] * F1 + w[T + 6] * F2
        M[mo + N + col] = w[T + 1] * F0 + w[T + 4] * F1 + w[T + 7] * F2 + \
            w[T + 10] * F3 + w[T + 13] * F4 + w[T + 16] * F5
        M[mo + 2 * N + col] = w[T + 2] * F0 + w[T + 5] * F1 + w[T + 8] * F2 + \
            w[T + 11] * F3 + w[T + 14] * F4 + w[T + 17] * F5


@_jit(inline=True)
def _body_to_base(R, P0, P1, P2, mc, h0, h1, h2, T00, T01, T02, T11, T12, T22):
    """A rigid body's first moment h and rotational inertia T (upper triangle) about the
    tip, in its axes, seen about the base origin in the base's axes (mass mc): the points
    r' = P + R r give h' = g + mc P and T' = R T R^T + mc (|P|^2 I - P P^T)
    + 2 (P . g) I - P g^T - g P^T, g = R h (the 6 x 6 X^T I X of the spatial inertia
    [[mc I, -[h]x], [[h]x, T]], whose structure a rigid motion keeps)."""
    g0, g1, g2 = _mat(R, h0, h1, h2)
    # T R^T's columns are T times R's rows; R T R^T = R (T R^T), upper triangle
    x00, x10, x20 = _theta_sym(T00, T01, T02, T11, T12, T22, R[0], R[1], R[2])
    x01, x11, x21 = _theta_sym(T00, T01, T02, T11, T12, T22, R[3], R[4], R[5])
    x02, x12, x22 = _theta_sym(T00, T01, T02, T11, T12, T22, R[6], R[7], R[8])
    pp = P0 * P0 + P1 * P1 + P2 * P2
    pg = 2.0 * (P0 * g0 + P1 * g1 + P2 * g2)
    return (g0 + mc * P0, g1 + mc * P1, g2 + mc * P2,
            R[0] * x00 + R[1] * x10 + R[2] * x20 + mc * (pp - P0 * P0) + pg - 2.0 * P0 * g0,
            R[0] * x01 + R[1] * x11 + R[2] * x21 - mc * P0 * P1 - (P0 * g1 + g0 * P1),
            R[0] * x02 + R[1] * x12 + R[2] * x22 - mc * P0 * P2 - (P0 * g2 + g0 * P2),
            R[3] * x01 + R[4] * x11 + R[5] * x21 + mc * (pp - P1 * P1) + pg - 2.0 * P1 * g1,
            R[3] * x02 + R[4] * x12 + R[5] * x22 - mc * P1 * P2 - (P1 * g2 + g1 * P2),
            R[6] * x02 + R[7] * x12 + R[8] * x22 + mc * (pp - P2 * P2) + pg - 2.0 * P2 * g2)


@_jit(inline=True)
def _theta_sym(T00, T01, T02, T11, T12, T22, x0, x1, x2):
    """T x for the symmetric 3 x 3 matrix T (upper triangle)."""
    return (T00 * x0 + T01 * x1 + T02 * x2, T01 * x0 + T11 * x1 + T12 * x2,
            T02 * x0 + T12 * x1 + T22 * x2)


@_jit(refcounted=False)
def _chain_mass(cc, w):
    """M in arc coordinates (3n x 3n) into w at _matrix_offset, its diagonal blocks whole
    and the blocks above them (the rest is not written), by the composite-body algorithm:
    from the top down, the sections above the current base are a rigid body while the
    shapes are held, of mass mc, first moment h and rotational inertia T about the base
    (its spatial inertia I = [[mc I, -[h]x], [[h]x, T]]; ten numbers, kept in locals);
    M_kk = M_s,k + St_k^T I St_k, and the wrench at section k's base per its sddot,
    U_k + X_k^T I St_k, carried down the chain gives the blocks M_ik (i < k) through the
    tips' Jacobians St_i."""
    n = chain_sections(cc)
    N = 3 * n
    MS = _matrix_offset(n)
    F = MS + N * N
    mc = h0 = h1 = h2 = 0.0
    T00 = T01 = T02 = T11 = T12 = T22 = 0.0
    for k in range(n - 1, -1, -1):
        o = CH + NC * k
        m, ixx = cc[o + M_], cc[o + IXX_]
        ro, so = k * SEC_WIDTH, shape_offset(n, k)
        e, d, a, c_ = _section_local(w[ro + SL_], m, ixx, w, so)
        u, v = w[ro + SU_], w[ro + SW_]
        m00, m01, m02 = e, d * u, d * v
        m11, m12, m22 = a + c_ * u * u, c_ * u * v, a + c_ * v * v
        top = k == n - 1
        if k > 0:  # the wrench at this section's base per its own sddot, U ...
            _section_coupling(w, ro, so, m, ixx, F)
        if not top:
            # G = I St, column by column (St's columns (a, b): force and moment rows; b is
            # zero in column L): force mc a + b x h, moment h x a + T b
            t = ro + SST_
            a00, a01, a02 = w[t], w[t + 1], w[t + 2]
            a10, a11, a12 = w[t + 3], w[t + 4], w[t + 5]
            a20, a21, a22 = w[t + 6], w[t + 7], w[t + 8]
            b01, b02 = w[t + 10], w[t + 11]
            b11, b12 = w[t + 13], w[t + 14]
            b21, b22 = w[t + 16], w[t + 17]
            gf00, gf10, gf20 = mc * a00, mc * a10, mc * a20
            gm00, gm10, gm20 = _cross(h0, h1, h2, a00, a10, a20)
            x0, x1, x2 = _cross(b01, b11, b21, h0, h1, h2)
            gf01, gf11, gf21 = mc * a01 + x0, mc * a11 + x1, mc * a21 + x2
            y0, y1, y2 = _cross(h0, h1, h2, a01, a11, a21)
            z0, z1, z2 = _theta_sym(T00, T01, T02, T11, T12, T22, b01, b11, b21)
            gm01, gm11, gm21 = y0 + z0, y1 + z1, y2 + z2
            x0, x1, x2 = _cross(b02, b12, b22, h0, h1, h2)
            gf02, gf12, gf22 = mc * a02 + x0, mc * a12 + x1, mc * a22 + x2
            y0, y1, y2 = _cross(h0, h1, h2, a02, a12, a22)
            z0, z1, z2 = _theta_sym(T00, T01, T02, T11, T12, T22, b02, b12, b22)
            gm02, gm12, gm22 = y0 + z0, y1 + z1, y2 + z2
            # M_kk += St^T G (upper triangle)
            m00 += a00 * gf00 + a10 * gf10 + a20 * gf20
            m01 += a00 * gf01 + a10 * gf11 + a20 * gf21
            m02 += a00 * gf02 + a10 * gf12 + a20 * gf22
            m11 += a01 * gf01 + a11 * gf11 + a21 * gf21 + b01 * gm01 + b11 * gm11 + b21 * gm21
            m12 += a01 * gf02 + a11 * gf12 + a21 * gf22 + b01 * gm02 + b11 * gm12 + b21 * gm22
            m22 += a02 * gf02 + a12 * gf12 + a22 * gf22 + b02 * gm02 + b12 * gm12 + b22 * gm22
            if k > 0:  # ... + X^T G: the sections above move with this one's shape
                R = _load9(w, ro + SR_)
                P0, P1, P2 = w[ro + SP_], w[ro + SP_ + 1], w[ro + SP_ + 2]
                _add_to_base(w, F, 0, R, P0, P1, P2, gf00, gf10, gf20, gm00, gm10, gm20)
                _add_to_base(w, F, 1, R, P0, P1, P2, gf01, gf11, gf21, gm01, gm11, gm21)
                _add_to_base(w, F, 2, R, P0, P1, P2, gf02, gf12, gf22, gm02, gm12, gm22)
        r0 = MS + 3 * k * N + 3 * k
        w[r0], w[r0 + 1], w[r0 + 2] = m00, m01, m02
        w[r0 + N], w[r0 + N + 1], w[r0 + N + 2] = m01, m11, m12
        w[r0 + 2 * N], w[r0 + 2 * N + 1], w[r0 + 2 * N + 2] = m02, m12, m22
        if k == 0:
            break
        # down the chain: M_ik = St_i^T F, F = X_i^T F
        for i in range(k - 1, -1, -1):
            below = i * SEC_WIDTH
            _tip_power(w, below, F, w, MS + 3 * i * N + 3 * k, N)
            if i > 0:
                _wrenches_to_base(w, below, F)
        # the composite inertia from this section up, at its base
        if not top:
            R = _load9(w, ro + SR_)
            h0, h1, h2, T00, T01, T02, T11, T12, T22 = _body_to_base(
                R, w[ro + SP_], w[ro + SP_ + 1], w[ro + SP_ + 2], mc, h0, h1, h2, T00, T01,
                T02, T11, T12, T22)
        s0, s1, s2, s00, s01, s02, s11, s12, s22 = _section_inertia(w, ro, so, m, ixx)
        mc += m
        h0, h1, h2 = h0 + s0, h1 + s1, h2 + s2
        T00, T01, T02 = T00 + s00, T01 + s01, T02 + s02
        T11, T12, T22 = T11 + s11, T12 + s12, T22 + s22


@_jit(inline=True)
def _add_to_base(w, F, col, R, P0, P1, P2, f0, f1, f2, n0, n1, n2):
    """Adds the wrench (f, n) (tip axes, about the tip) moved to the base (R f,
    R n + P x R f) to column ``col`` of the 6 x 3 wrenches at w[F:]."""
    g0, g1, g2 = _mat(R, f0, f1, f2)
    m0, m1, m2 = _mat(R, n0, n1, n2)
    x0, x1, x2 = _cross(P0, P1, P2, g0, g1, g2)
    w[F + col] += g0
    w[F + 3 + col] += g1
    w[F + 6 + col] += g2
    w[F + 9 + col] += m0 + x0
    w[F + 12 + col] += m1 + x1
    w[F + 15 + col] += m2 + x2


# ---------------------------------------------------------------- linear algebra
# The matrices are N x N row-major (N = 3n) at an offset in a flat array, handled in 3 x 3
# blocks (a section's coordinates): the loops run over sections and each block's
# arithmetic is straight-line code on locals. Loops over the N = 6 or 9 entries spend their
# time in loop control and address arithmetic, not in the few flops each does.
@_jit(inline=True)
def _pivot_ok(d):
    return d > 0.0 and d < 1e300


@_jit(inline=True)
def _ldl_factor(A, o, N):
    """A = L D L^T in place for the N x N row-major matrix at A[o:] (its upper triangle
    read; the strict lower triangle then holds L, the diagonal 1/D), symmetric positive
    definite; False when a pivot is not positive and finite. Right-looking, by 3 x 3
    blocks: a block column's three pivots, its blocks of L below, their update of the
    trailing upper triangle."""
    n = N // 3
    ok = True
    for bj in range(n):
        jj = o + 3 * bj * (N + 1)  # the diagonal block
        a00, a01, a02 = A[jj], A[jj + 1], A[jj + 2]
        a11, a12, a22 = A[jj + N + 1], A[jj + N + 2], A[jj + 2 * N + 2]
        d0 = a00
        i0 = 1.0 / d0
        l10, l20 = a01 * i0, a02 * i0
        d1 = a11 - l10 * a01
        i1 = 1.0 / d1
        w21 = a12 - l20 * a01  # l21 d1
        l21 = w21 * i1
        d2 = a22 - l20 * a02 - l21 * w21
        i2 = 1.0 / d2
        if not (_pivot_ok(d0) and _pivot_ok(d1) and _pivot_ok(d2)):
            ok = False  # no return inside the loop (see _chain_setup)
        A[jj], A[jj + N + 1], A[jj + 2 * N + 2] = i0, i1, i2
        A[jj + N], A[jj + 2 * N], A[jj + 2 * N + 1] = l10, l20, l21
        for bi in range(bj + 1, n):
            # block (J, I) holds A_IJ^T; row c of W = L_IJ D_J solves L_JJ W[c]^T =
            # A_IJ[c]^T: it replaces column c there (the update below reads it), and
            # L_IJ = W D_J^-1 goes to block (I, J)
            ji = o + 3 * bj * N + 3 * bi
            ij = o + 3 * bi * N + 3 * bj
            for c in range(3):
                w0 = A[ji + c]
                w1 = A[ji + N + c] - l10 * w0
                w2 = A[ji + 2 * N + c] - l20 * w0 - l21 * w1
                A[ji + N + c], A[ji + 2 * N + c] = w1, w2
                A[ij + c * N], A[ij + c * N + 1], A[ij + c * N + 2] = w0 * i0, w1 * i1, w2 * i2
        for bi in range(bj + 1, n):  # A_IK -= L_IJ W_KJ^T for K >= I (the upper blocks)
            ij = o + 3 * bi * N + 3 * bj
            L0, L1, L2 = A[ij], A[ij + 1], A[ij + 2]
            L3, L4, L5 = A[ij + N], A[ij + N + 1], A[ij + N + 2]
            L6, L7, L8 = A[ij + 2 * N], A[ij + 2 * N + 1], A[ij + 2 * N + 2]
            for bk in range(bi, n):
                jk = o + 3 * bj * N + 3 * bk  # W_KJ^T
                ik = o + 3 * bi * N + 3 * bk
                for c in range(3):  # (a diagonal block's lower part is written, never read)
                    x0, x1, x2 = A[jk + c], A[jk + N + c], A[jk + 2 * N + c]
                    A[ik + c] -= L0 * x0 + L1 * x1 + L2 * x2
                    A[ik + N + c] -= L3 * x0 + L4 * x1 + L5 * x2
                    A[ik + 2 * N + c] -= L6 * x0 + L7 * x1 + L8 * x2
    return ok


@_jit(inline=True)
def _ldl_solve(A, o, N, b, bo):
    """b[bo:bo+N] <- A^-1 b with A's L D L^T (_ldl_factor) at A[o:], by 3 x 3 blocks."""
    n = N // 3
    for bi in range(n):  # y = L^-1 b
        ii = o + 3 * bi * (N + 1)
        i = bo + 3 * bi
        y0, y1, y2 = b[i], b[i + 1], b[i + 2]
        for bj in range(bi):
            ij = o + 3 * bi * N + 3 * bj
            j = bo + 3 * bj
            x0, x1, x2 = b[j], b[j + 1], b[j + 2]
            y0 -= A[ij] * x0 + A[ij + 1] * x1 + A[ij + 2] * x2
            y1 -= A[ij + N] * x0 + A[ij + N + 1] * x1 + A[ij + N + 2] * x2
            y2 -= A[ij + 2 * N] * x0 + A[ij + 2 * N + 1] * x1 + A[ij + 2 * N + 2] * x2
        y1 -= A[ii + N] * y0
        y2 -= A[ii + 2 * N] * y0 + A[ii + 2 * N + 1] * y1
        b[i], b[i + 1], b[i + 2] = y0, y1, y2
    for bi in range(n - 1, -1, -1):  # x = L^-T D^-1 y
        ii = o + 3 * bi * (N + 1)
        i = bo + 3 * bi
        y0, y1, y2 = b[i] * A[ii], b[i + 1] * A[ii + N + 1], b[i + 2] * A[ii + 2 * N + 2]
        for bj in range(bi + 1, n):
            ji = o + 3 * bj * N + 3 * bi
            j = bo + 3 * bj
            x0, x1, x2 = b[j], b[j + 1], b[j + 2]
            y0 -= A[ji] * x0 + A[ji + N] * x1 + A[ji + 2 * N] * x2
            y1 -= A[ji + 1] * x0 + A[ji + N + 1] * x1 + A[ji + 2 * N + 1] * x2
            y2 -= A[ji + 2] * x0 + A[ji + N + 2] * x1 + A[ji + 2 * N + 2] * x2
        y1 -= A[ii + 2 * N + 1] * y2
        y0 -= A[ii + N] * y1 + A[ii + 2 * N] * y2
        b[i], b[i + 1], b[i + 2] = y0, y1, y2


@_jit(inline=True)
def _sym_times(A, o, N, x, xo, out, oo):
    """out[oo:oo+N] = A x[xo:xo+N] for the N x N matrix at A[o:] (whole), by 3 x 3
    blocks."""
    n = N // 3
    for bi in range(n):
        y0 = y1 = y2 = 0.0
        for bj in range(n):
            ij = o + 3 * bi * N + 3 * bj
            j = xo + 3 * bj
            x0, x1, x2 = x[j], x[j + 1], x[j + 2]
            y0 += A[ij] * x0 + A[ij + 1] * x1 + A[ij + 2] * x2
            y1 += A[ij + N] * x0 + A[ij + N + 1] * x1 + A[ij + N + 2] * x2
            y2 += A[ij + 2 * N] * x0 + A[ij + 2 * N + 1] * x1 + A[ij + 2 * N + 2] * x2
        i = oo + 3 * bi
        out[i], out[i + 1], out[i + 2] = y0, y1, y2


@_jit(inline=True)
def _to_actuators(cc, w, Mq, mo):
    """Mq[mo:] = A^T M_s A (actuator coordinates, N x N row-major, whole and exactly
    symmetric), M_s's diagonal and upper blocks at w's matrix offset, A = blockdiag(A_k)
    (kinematics.actuator_to_arc(r_k)): with A_k's columns a_j = (1/3, d_j/(3r),
    e_j sqrt3/(3r)), d = (-2, 1, 1), e = (0, -1, 1)."""
    n = chain_sections(cc)
    N = 3 * n
    MS = _matrix_offset(n)
    for bi in range(n):
        ri = 1.0 / (3.0 * cc[CH + NC * bi + R_])
        for bj in range(bi, n):
            rj = 1.0 / (3.0 * cc[CH + NC * bj + R_])
            r = MS + 3 * bi * N + 3 * bj
            # (M_s,ij A_j) row by row, then A_i^T (.) column by column
            x0, x1, x2 = w[r] / 3.0, w[r + 1] * rj, w[r + 2] * SQRT3 * rj
            b00, b01, b02 = x0 - 2.0 * x1, x0 + x1 - x2, x0 + x1 + x2
            x0, x1, x2 = w[r + N] / 3.0, w[r + N + 1] * rj, w[r + N + 2] * SQRT3 * rj
            b10, b11, b12 = x0 - 2.0 * x1, x0 + x1 - x2, x0 + x1 + x2
            x0, x1, x2 = w[r + 2 * N] / 3.0, w[r + 2 * N + 1] * rj, \
                w[r + 2 * N + 2] * SQRT3 * rj
            b20, b21, b22 = x0 - 2.0 * x1, x0 + x1 - x2, x0 + x1 + x2
            x0, x1, x2 = b00 / 3.0, b10 * ri, b20 * SQRT3 * ri
            c00, c10, c20 = x0 - 2.0 * x1, x0 + x1 - x2, x0 + x1 + x2
            x0, x1, x2 = b01 / 3.0, b11 * ri, b21 * SQRT3 * ri
            c01, c11, c21 = x0 - 2.0 * x1, x0 + x1 - x2, x0 + x1 + x2
            x0, x1, x2 = b02 / 3.0, b12 * ri, b22 * SQRT3 * ri
            c02, c12, c22 = x0 - 2.0 * x1, x0 + x1 - x2, x0 + x1 + x2
            t = mo + 3 * bi * N + 3 * bj
            Mq[t], Mq[t + 1], Mq[t + 2] = c00, c01, c02
            t = mo + 3 * bj * N + 3 * bi  # and the block's transpose below the diagonal
            if bi == bj:  # (the diagonal block: its upper triangle mirrored)
                c10, c20, c21 = c01, c02, c12
            Mq[t], Mq[t + N], Mq[t + 2 * N] = c00, c01, c02
            Mq[t + 1], Mq[t + N + 1], Mq[t + 2 * N + 1] = c10, c11, c12
            Mq[t + 2], Mq[t + N + 2], Mq[t + 2 * N + 2] = c20, c21, c22
            t = mo + 3 * bi * N + 3 * bj
            Mq[t + N], Mq[t + N + 1], Mq[t + N + 2] = c10, c11, c12
            Mq[t + 2 * N], Mq[t + 2 * N + 1], Mq[t + 2 * N + 2] = c20, c21, c22


@_jit(inline=True)
def _arc_to_actuator_force(Q0, Q1, Q2, r):
    """f = A_k^T Q: actuator forces (N) of a generalized force on (L, u, w)."""
    base, bend, cross = Q0 / 3.0, Q1 / (3.0 * r), SQRT3 * Q2 / (3.0 * r)
    return base - 2.0 * bend, base + bend - cross, base + bend + cross


# ------------------------------------------------------------------- the dynamics
@_jit(refcounted=False)
def _chain_forward(x, cc, series, w, with_mass, mass, out):
    """The accelerations solving M qdd + C qd + G = f at q = x[0:N], qd = x[N:2N] (N =
    3n) for the generalized force f (tau - D qd - K q - H) in out[0:N]: qdd into
    out[N:2N]; with_mass: M in actuator coordinates into mass[0:N*N] (row-major, before
    M_s is factored). The status."""
    n = chain_sections(cc)
    N = 3 * n
    if not _chain_setup(x, cc, series, w):
        return STATUS_FAILED
    _chain_rates(x, N, cc, w)
    for i in range(N):  # out[N:2N] is the zero sddot of the bias C qd + G, then the result
        out[N + i] = 0.0
    _chain_forces(cc, w, out, N, True, cc[G_])
    _chain_mass(cc, w)
    MS = _matrix_offset(n)
    if with_mass:
        _to_actuators(cc, w, mass, 0)
    # A^-T f - C qd - G in arc coordinates, per section
    for k in range(n):
        r = cc[CH + NC * k + R_]
        j = 3 * k
        ro = k * SEC_WIDTH
        f1, f2, f3 = out[j], out[j + 1], out[j + 2]
        out[N + j] = f1 + f2 + f3 - w[ro + SQ_]
        out[N + j + 1] = r * (0.5 * (f2 + f3) - f1) - w[ro + SQ_ + 1]
        out[N + j + 2] = r * SQRT3 / 2 * (f3 - f2) - w[ro + SQ_ + 2]
    if not _ldl_factor(w, MS, N):
        return STATUS_FAILED
    _ldl_solve(w, MS, N, out, N)
    for k in range(n):  # qdd = A^-1 sdd: l_i = dL - r b . d_i
        r = cc[CH + NC * k + R_]
        j = N + 3 * k
        Ldd, udd, wdd = out[j], out[j + 1], out[j + 2]
        out[j] = Ldd - r * udd
        out[j + 1] = Ldd + r * (0.5 * udd - SQRT3 / 2 * wdd)
        out[j + 2] = Ldd + r * (0.5 * udd + SQRT3 / 2 * wdd)
    return STATUS_OK


# --------------------------------------------------------------- plant and observer
@_jit(inline=True)
def _chain_plant_rhs(x, inp, c, series, work, with_mass, mass, out):
    """The plant's dx/dt, x = (q, qd, h) (9n), inp = tau (3n) (SoftArmModel._derivative for
    n sections): the status."""
    N = bounded_size(inp.shape[0])
    for k in range(N // 3):  # the generalized force tau - D qd - K q - H, in out[0:N]
        o = CH + NC * k
        hyst = c[o + HYST_] != 0.0
        for i in range(3):
            a = 3 * k + i
            out[a] = inp[a] - c[o + D_ + i] * x[N + a] - c[o + K_ + i] * x[a]
            if hyst:
                out[a] -= x[2 * N + a]
    status = _chain_forward(x, c, series, work, with_mass, mass, out)
    for k in range(N // 3):
        o = CH + NC * k
        hyst = c[o + HYST_] != 0.0
        for i in range(3):
            a = 3 * k + i
            out[a] = x[N + a]
            out[2 * N + a] = _lane_rate(x[N + a], x[2 * N + a], c[o + AL_ + i],
                                        c[o + BE_ + i], c[o + GA_ + i]) if hyst else 0.0
    return status


@_jit(inline=True)
def _chain_plant_w(x, gh, c, wk):
    """The W-solver's set-up at x (M in wk[0:N*N] already): (M + gh D + gh^2 (K + s n))'s
    LDL^T, with the Bouc-Wen slopes as in kernel_code._plant_w; False when singular."""
    N = bounded_size(x.shape[0] // 3)
    W = N * N
    C = 2 * N * N  # gk, gn, gs, n per actuator
    gh2 = gh * gh
    for k in range(N // 3):
        o = CH + NC * k
        for i in range(3):
            a = 3 * k + i
            n_, s = 1.0, 0.0
            if c[o + HYST_] != 0.0:
                v, h = x[N + a], x[2 * N + a]
                al, be, ga = c[o + AL_ + i], c[o + BE_ + i], c[o + GA_ + i]
                qh = v * h
                kk = ga + be if qh > 0 else ga - be if qh < 0 else ga
                s = al - kk * abs(h)
                slope = -v * kk if h > 0 else v * kk if h < 0 else 0.0
                n_ = 1.0 / (1.0 - gh * slope) if slope < 0.0 else 1.0
            for j in range(a, N):
                wk[W + a * N + j] = wk[a * N + j]
            wk[W + a * N + a] += gh * c[o + D_ + i] + gh2 * (c[o + K_ + i] + s * n_)
            wk[C + a] = gh * c[o + K_ + i]
            wk[C + N + a] = gh * n_
            wk[C + 2 * N + a] = gh * n_ * s
            wk[C + 3 * N + a] = n_
    wk[C + 4 * N] = gh
    return _ldl_factor(wk, W, N)


@_jit(inline=True)
def _chain_plant_solve(wk, r, out):
    """(I - gh W)^-1 r for the chain's plant (kernel_code._plant_solve for 3n actuators)."""
    N = bounded_size(r.shape[0] // 3)
    C = 2 * N * N
    gh = wk[C + 4 * N]
    _sym_times(wk, 0, N, r, N, out, N)  # kv = W^-1 (M rv - gh K rq - gh n rh) in out[N:2N]
    for a in range(N):
        out[N + a] = out[N + a] - wk[C + a] * r[a] - wk[C + N + a] * r[2 * N + a]
    _ldl_solve(wk, N * N, N, out, N)
    for a in range(N):
        out[a] = r[a] + gh * out[N + a]
        out[2 * N + a] = wk[C + 3 * N + a] * r[2 * N + a] + wk[C + 2 * N + a] * out[N + a]


@_jit(inline=True)
def _chain_observer_rhs(x, inp, c, series, work, with_mass, mass, out):
    """The observer's dx_hat/dt, x = (q_hat, qd_hat) (6n), inp = (y, tau, h, g1, g2,
    use_hysteresis) (9n + 3) (HighGainObserver._derivative for n sections)."""
    N = bounded_size(x.shape[0] // 2)
    g1, g2, use_h = inp[3 * N], inp[3 * N + 1], inp[3 * N + 2] != 0.0
    for k in range(N // 3):  # the generalized force, in out[0:N]
        o = CH + NC * k
        for i in range(3):
            a = 3 * k + i
            out[a] = inp[N + a] - c[o + D_ + i] * x[N + a] - c[o + K_ + i] * x[a]
            if use_h:
                out[a] -= inp[2 * N + a]
    status = _chain_forward(x, c, series, work, with_mass, mass, out)
    for a in range(N):
        e = inp[a] - x[a]
        out[a] = x[N + a] + g1 * e
        out[N + a] += g2 * e
    return status


@_jit(inline=True)
def _chain_observer_w(inp, gh, c, wk):
    """kernel_code._observer_w for 3n actuators: ((1 + gh^2 c g2) M + gh D + gh^2 c K)'s
    LDL^T with c = 1 / (1 + gh g1)."""
    N = bounded_size((inp.shape[0] - 3) // 3)
    W = N * N
    C = 2 * N * N
    cc_ = 1.0 / (1.0 + gh * inp[3 * N])
    gc = gh * cc_
    gcg2 = gc * inp[3 * N + 1]
    scale = 1.0 + gh * gcg2
    for k in range(N // 3):
        o = CH + NC * k
        for i in range(3):
            a = 3 * k + i
            for j in range(a, N):
                wk[W + a * N + j] = scale * wk[a * N + j]
            wk[W + a * N + a] += gh * c[o + D_ + i] + gh * gc * c[o + K_ + i]
            wk[C + a] = gc * c[o + K_ + i]
    wk[C + 4 * N], wk[C + 4 * N + 1], wk[C + 4 * N + 2] = gh, cc_, gcg2
    return _ldl_factor(wk, W, N)


@_jit(inline=True)
def _chain_observer_solve(wk, r, out):
    """kernel_code._observer_solve for 3n actuators."""
    N = bounded_size(r.shape[0] // 2)
    C = 2 * N * N
    gh, cc_, gcg2 = wk[C + 4 * N], wk[C + 4 * N + 1], wk[C + 4 * N + 2]
    for a in range(N):  # out[0:N] as scratch until the end
        out[a] = r[N + a] - gcg2 * r[a]
    _sym_times(wk, 0, N, out, 0, out, N)
    for a in range(N):
        out[N + a] = out[N + a] - wk[C + a] * r[a]
    _ldl_solve(wk, N * N, N, out, N)
    for a in range(N):
        out[a] = cc_ * (r[a] + gh * out[N + a])


# ------------------------------------------------------------------- control laws
@_jit()
def chain_inverse_dynamics(q, qd, v, a, with_v, cc, series, work, out):
    """M(q) a + C(q, qd) v + G(q) (N, actuator forces) into out (v = qd unless with_v), as
    ArmDynamics.inverse_dynamics: C(q, x) y is the symmetric bilinear form of the
    Christoffel symbols, so C(q, qd) v = (n(qd + v) - n(qd - v)) / 4 with n(z) = C(q, z) z,
    each n one recursive Newton-Euler pass. The status."""
    n = chain_sections(cc)
    N = 3 * n
    if not _chain_setup(q, cc, series, work):
        return STATUS_FAILED
    sdd = np.empty(N)
    for k in range(n):
        sdd[3 * k], sdd[3 * k + 1], sdd[3 * k + 2] = _arc_rates(k, a, 0, cc)
    if not with_v:  # M a + C(q, qd) qd + G in one pass
        _chain_rates(qd, 0, cc, work)
        _chain_forces(cc, work, sdd, 0, True, cc[G_])
        _collect_forces(cc, work, 1.0, out, False)
        return STATUS_OK
    z = np.zeros(N)
    _chain_rates(z, 0, cc, work)
    _chain_forces(cc, work, sdd, 0, False, cc[G_])  # M a + G
    _collect_forces(cc, work, 1.0, out, False)
    for i in range(N):
        sdd[i] = 0.0
    for sign in (1.0, -1.0):
        for i in range(N):
            z[i] = qd[i] + sign * v[i]
        _chain_rates(z, 0, cc, work)
        _chain_forces(cc, work, sdd, 0, True, 0.0)
        _collect_forces(cc, work, 0.25 * sign, out, True)
    return STATUS_OK


@_jit(inline=True)
def _collect_forces(cc, w, scale, out, add):
    """out (+)= scale A^T Q: the sections' generalized forces as actuator forces."""
    n = chain_sections(cc)
    for k in range(n):
        r = cc[CH + NC * k + R_]
        ro = k * SEC_WIDTH
        f1, f2, f3 = _arc_to_actuator_force(w[ro + SQ_], w[ro + SQ_ + 1], w[ro + SQ_ + 2], r)
        j = 3 * k
        if add:
            out[j] += scale * f1
            out[j + 1] += scale * f2
            out[j + 2] += scale * f3
        else:
            out[j], out[j + 1], out[j + 2] = scale * f1, scale * f2, scale * f3


# --------------------------------------------------------- the model's terms (tests, tools)
@_jit()
def chain_terms(q, qd, cc, series, work, mass, bias, gravity):
    """M(q) (N x N, actuator coordinates, row-major) into mass, C(q, qd) qd into bias and
    G(q) into gravity (N): the paper's terms for tests and analysis tools (the hot paths
    never form them apart). The status."""
    n = chain_sections(cc)
    N = 3 * n
    if not _chain_setup(q, cc, series, work):
        return STATUS_FAILED
    z = np.zeros(N)
    _chain_rates(z, 0, cc, work)
    _chain_forces(cc, work, z, 0, False, cc[G_])
    _collect_forces(cc, work, 1.0, gravity, False)
    _chain_rates(qd, 0, cc, work)
    _chain_forces(cc, work, z, 0, True, 0.0)
    _collect_forces(cc, work, 1.0, bias, False)
    _chain_mass(cc, work)
    _to_actuators(cc, work, mass, 0)
    return STATUS_OK


@_jit()
def chain_potential(q, cc, series):
    """U(q) (J): the sections' gravitational energy sum_k m_k g0 int z(Pw_k) dxi (the
    elastic q^T K q / 2 comes on top); the first moments int P_k dxi = L_k (c1 b_k, u0)
    chained through the tips. NaN outside the model."""
    n = chain_sections(cc)
    w = np.empty(chain_work_size(n))
    if not _chain_setup(q, cc, series, w):
        return math.nan
    base = np.eye(3).ravel().copy()
    nxt = np.empty(9)
    pz = 0.0  # the base's height
    total = 0.0
    for k in range(n):
        ro, so = k * SEC_WIDTH, shape_offset(n, k)
        L, u, v = w[ro + SL_], w[ro + SU_], w[ro + SW_]
        c = CH + NC * k
        p0, p1, p2 = L * w[so + H_C1] * u, L * w[so + H_C1] * v, L * w[so + H_U0]
        z = pz + base[6] * p0 + base[7] * p1 + base[8] * p2
        total += cc[c + M_] * -cc[G_] * z
        if k < n - 1:
            pz += base[6] * w[ro + SP_] + base[7] * w[ro + SP_ + 1] + base[8] * w[ro + SP_ + 2]
            _compose(base, w[ro + SR_:ro + SR_ + 9], nxt)
            base[:] = nxt
    return total
