"""The one-section model's hot paths in numba's subset: compiled by ``softarm.kernels``.

Each function here is a transcription of the reference model, operation by operation and in
the same order, so that the compiled code agrees with it to rounding (tests/test_kernels.py
holds whole trajectories of every FMU to 1e-12 relative):

    _forward, _coriolis, _shape, _mass   ArmDynamics._forward, _coriolis_arc, _shape_values,
                                         _mass_lists
    _plant_rhs, _plant_w                 SoftArmModel._derivative/_w_solver (hysteresis.lane_*)
    _observer_rhs, _observer_w           HighGainObserver._derivative/_w_solver
    _inverse_dynamics                    ArmDynamics.inverse_dynamics (the control laws')
    tip_reference                        trajectory.TipPath.reference_and_tip (kinematics' IK jets),
                                         for n sections by the uniform-curvature rule

It is the first of the kernel module's files (``softarm.kernels.SOURCES``), which run in one
namespace: the n-section kinematics and dynamics (chain_*_code.py), the integrators over
both (integrator_code.py), the control laws (control_code.py) and the step path's C callbacks
(step_path_code.py) follow and use what it defines. The files are self-contained on purpose:
``softarm.kernels`` loads them under a name made of the hash of their text, so every FMU of a
process that carries the same text shares one compiled copy, and the on-disk cache is keyed
by that text alone. Every number the reference takes from elsewhere (parameters, the shape
series, the integrators' tableaux, the actuator directions) therefore comes in as an
argument array.

Errors are status codes, never exceptions: 0 is success; anything else means "redo this
call in the reference model", which then raises the reference's own error with its own
message (a state outside the model's domain, a singular matrix, the work bound) or, for a
bending angle beyond the shape series' range (STATUS_REFERENCE), simply computes it.
"""

import math

import numpy as np

# ``softarm.kernels`` puts numba's decorator factory here before the module runs; run plainly
# (no numba) the functions stay Python, which the tests use to read the code, not to time it.
_jit = globals().get("KERNEL_JIT") or (
    lambda signature=None, inline=False, refcounted=True: (lambda f: f))
# and the factory of the step path's C callbacks (``"step"`` or ``"outputs"``), and
# numba.carray; run plainly they leave the functions as they are
_cfunc = globals().get("KERNEL_CFUNC") or (lambda kind: (lambda f: f))
_carray = globals().get("KERNEL_CARRAY")

STATUS_OK = 0
STATUS_FAILED = 1  # the reference raises here (domain, singular W, non-finite, work bound)
STATUS_REFERENCE = 2  # outside what the kernels cover: the reference computes it

SQRT3 = math.sqrt(3.0)

# constants vector c (softarm.kernels.constants): offsets
L0_, R_, M_, IXX_, MG_, K_, D_, AL_, BE_, GA_, HYST_, BD_, BO_, SMAX_ = (
    0, 1, 2, 3, 4, 5, 8, 11, 14, 17, 20, 21, 22, 23)
# tableau vector tab (softarm.kernels.tableau): offsets
GW_, A21_, A31_, A32_, A41_, A42_, A43_ = 0, 1, 2, 3, 4, 5, 6
C21_, C31_, C32_, C41_, C42_, C43_ = 7, 8, 9, 10, 11, 12
M1_, E1_, G2_, TRIES_ = 13, 17, 21, 22
# W-solver workspace: the mass matrix' upper triangle, W^-1's, then per-kind coefficients
WM_, WW_, WGK_, WGN_, WGS_, WN_, WGH_, WC_, WGCG2_ = 0, 6, 12, 15, 18, 21, 24, 25, 26
WORK = 32
NC = 24  # the constants vector's length

F64 = "float64"
A1 = "float64[::1]"
A2 = "float64[:, ::1]"


# ------------------------------------------------------------------------ dynamics
@_jit(inline=True)
def _shape(S, series, out):
    """The 7 shape integrals and their 7 S-derivatives at S (the series path), by Horner's
    rule per row. A 15th row of ``series`` (``softarm.kernels.series``) bounds each
    column's coefficients: the terms from the first k where that bound times S**k is below
    1e-20 and falls at least twofold per term are left out (their sum is below 2e-20, and
    the smallest value at S = 0 is 3e-4), which at the studies' bending halves the work."""
    terms = series.shape[1]
    n = terms
    if series.shape[0] > 14:
        power = 1.0
        for k in range(terms - 1):
            if series[14, k] * power < 1e-20 and S * series[14, k + 1] < 0.5 * series[14, k]:
                n = k
                break
            power *= S
    # seven independent Horner chains at a time: one chain's latency would dominate
    for i in (0, 7):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = 0.0
        for k in range(n - 1, -1, -1):
            a0 = a0 * S + series[i, k]
            a1 = a1 * S + series[i + 1, k]
            a2 = a2 * S + series[i + 2, k]
            a3 = a3 * S + series[i + 3, k]
            a4 = a4 * S + series[i + 4, k]
            a5 = a5 * S + series[i + 5, k]
            a6 = a6 * S + series[i + 6, k]
        out[i], out[i + 1], out[i + 2], out[i + 3] = a0, a1, a2, a3
        out[i + 4], out[i + 5], out[i + 6] = a4, a5, a6


@_jit(inline=True)
def _coriolis(L, u, w, Ld, ud, wd, sh, so, m, ixx):
    """n = C_s(s, sdot) sdot in arc coordinates (ArmDynamics._coriolis_arc), the shape
    values at sh[so:so+14], mass m and slice inertia ixx (also chain_dynamics_code's)."""
    d0, av, cv = sh[so + 1], sh[so + 2], sh[so + 3]
    e0p, d0p, avp, cvp = sh[so + 7], sh[so + 8], sh[so + 9], sh[so + 10]
    awp, cwp, cw = sh[so + 11], sh[so + 12], sh[so + 5]
    mL = m * L
    mL2 = mL * L
    d, cc = mL * d0, mL2 * cv + ixx * cw
    e_p, d_p = m * e0p, mL * d0p
    a_p, c_p = mL2 * avp + ixx * awp, mL2 * cvp + ixx * cwp
    beta = u * ud + w * wd
    v2 = ud * ud + wd * wd
    n_L = 2 * e_p * beta * Ld + 2 * d_p * beta * beta + (d - mL * av) * v2 \
        - mL * cv * beta * beta
    along_b = (m * d0 - e_p) * Ld * Ld + 2 * mL * cv * Ld * beta \
        + c_p * beta * beta + (cc - a_p) * v2
    along_bd = 2 * mL * av * Ld + 2 * a_p * beta
    return n_L, along_b * u + along_bd * ud, along_b * w + along_bd * wd


@_jit(inline=True)
def _mass(e, d, a, cc, u, w, c, out):
    """M's upper triangle (11, 12, 13, 22, 23, 33) into out[0:6]."""
    inv3r = 1.0 / (3.0 * c[R_])
    g1 = -2.0 * u * inv3r
    g2 = (u - SQRT3 * w) * inv3r
    g3 = (u + SQRT3 * w) * inv3r
    base, d3 = e / 9.0, d / 3.0
    diag, off = base + a * c[BD_], base + a * c[BO_]
    out[0] = diag + 2.0 * d3 * g1 + cc * g1 * g1
    out[3] = diag + 2.0 * d3 * g2 + cc * g2 * g2
    out[5] = diag + 2.0 * d3 * g3 + cc * g3 * g3
    out[1] = off + d3 * (g1 + g2) + cc * g1 * g2
    out[2] = off + d3 * (g1 + g3) + cc * g1 * g3
    out[4] = off + d3 * (g2 + g3) + cc * g2 * g3


@_jit(inline=True)
def _forward(q1, q2, q3, v1, v2, v3, f1, f2, f3, c, series, sh, with_mass, mass):
    """(status, qdd1, qdd2, qdd3); M's upper triangle into mass[0:6] if with_mass."""
    r, m = c[R_], c[M_]
    L = c[L0_] + (q1 + q2 + q3) / 3.0
    u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
    w = SQRT3 * (q3 - q2) / (3.0 * r)
    Ld = (v1 + v2 + v3) / 3.0
    ud = (v2 + v3 - 2.0 * v1) / (3.0 * r)
    wd = SQRT3 * (v3 - v2) / (3.0 * r)
    if not L > 0:
        return STATUS_FAILED, 0.0, 0.0, 0.0
    S = u * u + w * w
    if not S <= c[SMAX_]:
        return STATUS_REFERENCE, 0.0, 0.0, 0.0
    _shape(S, series, sh)
    e0, d0, av, cv, aw, cw, u0, u0_p = sh[0], sh[1], sh[2], sh[3], sh[4], sh[5], sh[6], sh[13]
    mL = m * L
    e, d = m * e0, mL * d0
    a, cc = mL * L * av + c[IXX_] * aw, mL * L * cv + c[IXX_] * cw
    n_L, n_u, n_w = _coriolis(L, u, w, Ld, ud, wd, sh, 0, c[M_], c[IXX_])
    mg = c[MG_]
    grav_b = 2.0 * mg * L * u0_p
    r_L = f1 + f2 + f3 - n_L + mg * u0
    r_u = r * (0.5 * (f2 + f3) - f1) - n_u + grav_b * u
    r_w = r * SQRT3 / 2 * (f3 - f2) - n_w + grav_b * w
    r_b = u * r_u + w * r_w
    a_cS = a + cc * S
    det = e * a_cS - d * d * S
    Ldd = (a_cS * r_L - d * r_b) / det
    b_bdd = (e * r_b - d * S * r_L) / det
    along = d * Ldd + cc * b_bdd
    udd = (r_u - along * u) / a
    wdd = (r_w - along * w) / a
    if with_mass:
        _mass(e, d, a, cc, u, w, c, mass)
    return (STATUS_OK, Ldd - r * udd, Ldd + r * (0.5 * udd - SQRT3 / 2 * wdd),
            Ldd + r * (0.5 * udd + SQRT3 / 2 * wdd))


@_jit(inline=True)
def _inverse3(a11, a12, a13, a22, a23, a33, out):
    """integrator.inverse3_symmetric into out[0:6]; False when singular."""
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    if det == 0 or not math.isfinite(det):
        return False
    inv = 1.0 / det
    out[0], out[1], out[2] = c11 * inv, c12 * inv, c13 * inv
    out[3] = (a11 * a33 - a13 * a13) * inv
    out[4] = (a12 * a13 - a11 * a23) * inv
    out[5] = (a11 * a22 - a12 * a12) * inv
    return True


# ------------------------------------------------------------------------ the plant
@_jit(inline=True)
def _lane_rate(v, h, al, be, ga):
    return v * (al - ga * abs(h)) - be * abs(v) * h


@_jit(inline=True)
def _plant_rhs(x, inp, c, series, sh, with_mass, mass, out):
    """SoftArmModel._derivative: dx/dt into out (inp = tau); returns the status."""
    q1, q2, q3, v1, v2, v3, h1, h2, h3 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    f1 = inp[0] - c[D_] * v1 - c[K_] * q1
    f2 = inp[1] - c[D_ + 1] * v2 - c[K_ + 1] * q2
    f3 = inp[2] - c[D_ + 2] * v3 - c[K_ + 2] * q3
    if c[HYST_] != 0.0:
        f1, f2, f3 = f1 - h1, f2 - h2, f3 - h3
        hr1 = _lane_rate(v1, h1, c[AL_], c[BE_], c[GA_])
        hr2 = _lane_rate(v2, h2, c[AL_ + 1], c[BE_ + 1], c[GA_ + 1])
        hr3 = _lane_rate(v3, h3, c[AL_ + 2], c[BE_ + 2], c[GA_ + 2])
    else:
        hr1 = hr2 = hr3 = 0.0
    status, a1, a2, a3 = _forward(q1, q2, q3, v1, v2, v3, f1, f2, f3, c, series, sh,
                                  with_mass, mass)
    out[0], out[1], out[2], out[3], out[4], out[5] = v1, v2, v3, a1, a2, a3
    out[6], out[7], out[8] = hr1, hr2, hr3
    return status


@_jit(inline=True)
def _plant_w(x, gh, c, wk):
    """SoftArmModel._w_solver's set-up at x (M already in wk[WM_:]); False when singular."""
    for i in range(3):
        n, s = 1.0, 0.0
        if c[HYST_] != 0.0:
            v, h = x[3 + i], x[6 + i]
            al, be, ga = c[AL_ + i], c[BE_ + i], c[GA_ + i]
            qh = v * h
            k = ga + be if qh > 0 else ga - be if qh < 0 else ga
            s = al - k * abs(h)
            slope = -v * k if h > 0 else v * k if h < 0 else 0.0
            n = 1.0 / (1.0 - gh * slope) if slope < 0.0 else 1.0
        wk[WN_ + i], wk[WGS_ + i] = n, s  # s until the coefficients below
    gh2 = gh * gh
    n1, n2, n3 = wk[WN_], wk[WN_ + 1], wk[WN_ + 2]
    s1, s2, s3 = wk[WGS_], wk[WGS_ + 1], wk[WGS_ + 2]
    ok = _inverse3(wk[WM_] + gh * c[D_] + gh2 * (c[K_] + s1 * n1), wk[WM_ + 1], wk[WM_ + 2],
                   wk[WM_ + 3] + gh * c[D_ + 1] + gh2 * (c[K_ + 1] + s2 * n2), wk[WM_ + 4],
                   wk[WM_ + 5] + gh * c[D_ + 2] + gh2 * (c[K_ + 2] + s3 * n3), wk[WW_:WW_ + 6])
    for i in range(3):
        wk[WGK_ + i] = gh * c[K_ + i]
        wk[WGN_ + i] = gh * wk[WN_ + i]
        wk[WGS_ + i] = wk[WGN_ + i] * wk[WGS_ + i]
    wk[WGH_] = gh
    return ok


@_jit(inline=True)
def _plant_solve(wk, r, out):
    m11, m12, m13, m22, m23, m33 = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5]
    w11, w12, w13, w22, w23, w33 = wk[6], wk[7], wk[8], wk[9], wk[10], wk[11]
    gh = wk[WGH_]
    rq1, rq2, rq3, rv1, rv2, rv3, rh1, rh2, rh3 = r[0], r[1], r[2], r[3], r[4], r[5], r[6], \
        r[7], r[8]
    b1 = m11 * rv1 + m12 * rv2 + m13 * rv3 - wk[WGK_] * rq1 - wk[WGN_] * rh1
    b2 = m12 * rv1 + m22 * rv2 + m23 * rv3 - wk[WGK_ + 1] * rq2 - wk[WGN_ + 1] * rh2
    b3 = m13 * rv1 + m23 * rv2 + m33 * rv3 - wk[WGK_ + 2] * rq3 - wk[WGN_ + 2] * rh3
    kv1 = w11 * b1 + w12 * b2 + w13 * b3
    kv2 = w12 * b1 + w22 * b2 + w23 * b3
    kv3 = w13 * b1 + w23 * b2 + w33 * b3
    out[0], out[1], out[2] = rq1 + gh * kv1, rq2 + gh * kv2, rq3 + gh * kv3
    out[3], out[4], out[5] = kv1, kv2, kv3
    out[6] = wk[WN_] * rh1 + wk[WGS_] * kv1
    out[7] = wk[WN_ + 1] * rh2 + wk[WGS_ + 1] * kv2
    out[8] = wk[WN_ + 2] * rh3 + wk[WGS_ + 2] * kv3


# ------------------------------------------------------------------------ the observer
@_jit(inline=True)
def _observer_rhs(x, inp, c, series, sh, with_mass, mass, out):
    """HighGainObserver._derivative (inp = y, tau, h, (g1, g2, use_h))."""
    q1, q2, q3, v1, v2, v3 = x[0], x[1], x[2], x[3], x[4], x[5]
    f1 = inp[3] - c[D_] * v1 - c[K_] * q1
    f2 = inp[4] - c[D_ + 1] * v2 - c[K_ + 1] * q2
    f3 = inp[5] - c[D_ + 2] * v3 - c[K_ + 2] * q3
    if inp[11] != 0.0:
        f1, f2, f3 = f1 - inp[6], f2 - inp[7], f3 - inp[8]
    e1, e2, e3 = inp[0] - q1, inp[1] - q2, inp[2] - q3
    status, a1, a2, a3 = _forward(q1, q2, q3, v1, v2, v3, f1, f2, f3, c, series, sh,
                                  with_mass, mass)
    g1, g2 = inp[9], inp[10]
    out[0], out[1], out[2] = v1 + g1 * e1, v2 + g1 * e2, v3 + g1 * e3
    out[3], out[4], out[5] = a1 + g2 * e1, a2 + g2 * e2, a3 + g2 * e3
    return status


@_jit(inline=True)
def _observer_w(inp, gh, c, wk):
    cc = 1.0 / (1.0 + gh * inp[9])
    gc = gh * cc
    gcg2 = gc * inp[10]
    scale = 1.0 + gh * gcg2
    ok = _inverse3(scale * wk[WM_] + gh * c[D_] + gh * gc * c[K_], scale * wk[WM_ + 1],
                   scale * wk[WM_ + 2],
                   scale * wk[WM_ + 3] + gh * c[D_ + 1] + gh * gc * c[K_ + 1],
                   scale * wk[WM_ + 4],
                   scale * wk[WM_ + 5] + gh * c[D_ + 2] + gh * gc * c[K_ + 2], wk[WW_:WW_ + 6])
    for i in range(3):
        wk[WGK_ + i] = gc * c[K_ + i]
    wk[WGH_], wk[WC_], wk[WGCG2_] = gh, cc, gcg2
    return ok


@_jit(inline=True)
def _observer_solve(wk, r, out):
    m11, m12, m13, m22, m23, m33 = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5]
    w11, w12, w13, w22, w23, w33 = wk[6], wk[7], wk[8], wk[9], wk[10], wk[11]
    gh, cc, gcg2 = wk[WGH_], wk[WC_], wk[WGCG2_]
    rq1, rq2, rq3, rv1, rv2, rv3 = r[0], r[1], r[2], r[3], r[4], r[5]
    p1, p2, p3 = rv1 - gcg2 * rq1, rv2 - gcg2 * rq2, rv3 - gcg2 * rq3
    b1 = m11 * p1 + m12 * p2 + m13 * p3 - wk[WGK_] * rq1
    b2 = m12 * p1 + m22 * p2 + m23 * p3 - wk[WGK_ + 1] * rq2
    b3 = m13 * p1 + m23 * p2 + m33 * p3 - wk[WGK_ + 2] * rq3
    kv1 = w11 * b1 + w12 * b2 + w13 * b3
    kv2 = w12 * b1 + w22 * b2 + w23 * b3
    kv3 = w13 * b1 + w23 * b2 + w33 * b3
    out[0], out[1], out[2] = cc * (rq1 + gh * kv1), cc * (rq2 + gh * kv2), cc * (rq3 + gh * kv3)
    out[3], out[4], out[5] = kv1, kv2, kv3


# ------------------------------------------------------------------------ the laws' dynamics
@_jit(inline=True)
def _arc_rate(x1, x2, x3, c):
    r = c[R_]
    L = c[L0_] + (x1 + x2 + x3) / 3.0
    return L - c[L0_], (x2 + x3 - 2.0 * x1) / (3.0 * r), SQRT3 * (x3 - x2) / (3.0 * r)


@_jit()
def _inverse_dynamics(q, qd, v, a, with_v, c, series, sh, out):
    """ArmDynamics.inverse_dynamics: M a + C(q, qd) v + G into out (v = qd unless with_v)."""
    q1, q2, q3 = q[0], q[1], q[2]
    r = c[R_]
    L = c[L0_] + (q1 + q2 + q3) / 3.0
    u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
    w = SQRT3 * (q3 - q2) / (3.0 * r)
    if not L > 0:
        return STATUS_FAILED
    S = u * u + w * w
    if not S <= c[SMAX_]:
        return STATUS_REFERENCE
    _shape(S, series, sh)
    e0, d0, av, cv, aw, cw, u0, u0_p = sh[0], sh[1], sh[2], sh[3], sh[4], sh[5], sh[6], sh[13]
    m, mg = c[M_], c[MG_]
    mL = m * L
    e, d = m * e0, mL * d0
    a_, cc = mL * L * av + c[IXX_] * aw, mL * L * cv + c[IXX_] * cw
    aL, au, aw_ = _arc_rate(a[0], a[1], a[2], c)
    b_a = u * au + w * aw_
    along = d * aL + cc * b_a
    xL, xu, xw = _arc_rate(qd[0], qd[1], qd[2], c)
    if not with_v:
        n_L, n_u, n_w = _coriolis(L, u, w, xL, xu, xw, sh, 0, c[M_], c[IXX_])
    else:
        yL, yu, yw = _arc_rate(v[0], v[1], v[2], c)
        nL_p, nu_p, nw_p = _coriolis(L, u, w, xL + yL, xu + yu, xw + yw, sh, 0, c[M_],
                                     c[IXX_])
        nL_m, nu_m, nw_m = _coriolis(L, u, w, xL - yL, xu - yu, xw - yw, sh, 0, c[M_],
                                     c[IXX_])
        n_L, n_u, n_w = 0.25 * (nL_p - nL_m), 0.25 * (nu_p - nu_m), 0.25 * (nw_p - nw_m)
    grav_b = -2.0 * mg * L * u0_p
    f_L = e * aL + d * b_a + n_L - mg * u0
    f_u = along * u + a_ * au + n_u + grav_b * u
    f_w = along * w + a_ * aw_ + n_w + grav_b * w
    base, bend, cross = f_L / 3.0, f_u / (3.0 * r), SQRT3 * f_w / (3.0 * r)
    out[0], out[1], out[2] = base - 2.0 * bend, base + bend - cross, base + bend + cross
    return STATUS_OK


# ------------------------------------------------------------------------ trajectory
@_jit(inline=True)
def _jmul(a0, a1, a2, b0, b1, b2):
    return a0 * b0, a1 * b0 + a0 * b1, a2 * b0 + 2 * a1 * b1 + a0 * b2


@_jit(inline=True)
def _jscale(a0, a1, a2, k):
    return a0 * k, a1 * k, a2 * k


@_jit(inline=True)
def _jrecip(a0, a1, a2):
    inv = 1.0 / a0
    return inv, -a1 * inv ** 2, (2 * a1 ** 2 * inv - a2) * inv ** 2


@_jit(inline=True)
def _atanc(tau, atanc_series):
    if tau < 0.25:
        terms = atanc_series.shape[1]
        v0 = v1 = v2 = 0.0
        power = 1.0
        for k in range(terms):
            v0 += atanc_series[0, k] * power
            v1 += atanc_series[1, k] * power
            v2 += atanc_series[2, k] * power
            power *= tau
        return v0, v1, v2
    t = math.sqrt(tau)
    value = math.atan(t) / t
    d1 = (1.0 / (1.0 + tau) - value) / (2.0 * tau)
    d2 = -(1.0 / (1.0 + tau) ** 2 + 3.0 * d1) / (2.0 * tau)
    return value, d1, d2


@_jit("int64(float64, float64[::1], float64[::1], float64[:, ::1], float64[::1])")
def tip_reference(t, path, arm, atanc_series, out):
    """TipPath.reference_and_tip: path = (hold, radius, rate, centre[3], hold_tip[3]),
    arm = (L0_1, r_1, ..., L0_n, r_n, the actuator directions' 6 components); out = q_d,
    qd_d, qdd_d (3n each), tip_d. For n sections by the uniform-curvature rule
    (kinematics.inverse_kinematics_sections): the whole arm is one arc, each section takes
    the share L0_k / sum L0 of its length and bending (at n = 1 the share is exactly 1)."""
    if path[0] != 0.0:
        x0, y0, z0 = path[6], path[7], path[8]
        x1 = y1 = z1 = x2 = y2 = z2 = 0.0
    else:
        R, w = path[1], path[2]
        s, cs = math.sin(w * t), math.cos(w * t)
        x0, y0, z0 = path[3] + R * s, path[4] + R * cs, path[5]
        x1, y1, z1 = R * w * cs, -R * w * s, 0.0
        x2, y2, z2 = -R * w * w * s, -R * w * w * cs, 0.0
    if not z0 > 0:
        return STATUS_FAILED
    xx = _jmul(x0, x1, x2, x0, x1, x2)
    yy = _jmul(y0, y1, y2, y0, y1, y2)
    rho0, rho1, rho2_ = xx[0] + yy[0], xx[1] + yy[1], xx[2] + yy[2]
    i0, i1, i2 = _jrecip(z0, z1, z2)
    t0, t1, t2 = _jmul(rho0, rho1, rho2_, i0, i1, i2)
    t0, t1, t2 = _jmul(t0, t1, t2, i0, i1, i2)
    f, df, d2f = _atanc(t0, atanc_series)
    a0, a1, a2 = f, df * t1, d2f * t1 ** 2 + df * t2
    zz = _jmul(z0, z1, z2, z0, z1, z2)
    L = _jmul(rho0 + zz[0], rho1 + zz[1], rho2_ + zz[2], i0, i1, i2)
    L = _jmul(L[0], L[1], L[2], a0, a1, a2)
    sc = _jscale(i0, i1, i2, 2.0)
    sc = _jmul(sc[0], sc[1], sc[2], a0, a1, a2)
    u = _jmul(x0, x1, x2, sc[0], sc[1], sc[2])
    w_ = _jmul(y0, y1, y2, sc[0], sc[1], sc[2])
    n = (arm.shape[0] - 6) // 2
    N = 3 * n
    total = 0.0
    for k in range(n):
        total += arm[2 * k]
    for k in range(n):
        L0, r = arm[2 * k], arm[2 * k + 1]
        share = L0 / total
        Lk0, Lk1, Lk2 = L[0] * share, L[1] * share, L[2] * share
        u0, u1, u2 = u[0] * share, u[1] * share, u[2] * share
        w0, w1, w2 = w_[0] * share, w_[1] * share, w_[2] * share
        for i in range(3):
            dx, dy = arm[2 * n + 2 * i], arm[2 * n + 1 + 2 * i]
            out[3 * k + i] = (Lk0 - L0) - r * (u0 * dx + w0 * dy)
            out[N + 3 * k + i] = Lk1 - r * (u1 * dx + w1 * dy)
            out[2 * N + 3 * k + i] = Lk2 - r * (u2 * dx + w2 * dy)
    out[3 * N], out[3 * N + 1], out[3 * N + 2] = x0, y0, z0
    return STATUS_OK


# ------------------------------------------------------------------------ cosim.bench.jit
@_jit()
def rhs(y, tau, c, series, mass):
    """The plant's dx/dt at y (9) under tau (3), M (3 x 3) into mass; NaN where the kernels
    decline (compiled on first use only: the benchmark's, not the FMUs')."""
    sh = np.empty(14)
    wk = np.empty(WORK)
    out = np.empty(9)
    if _plant_rhs(y, tau, c, series, sh, True, wk, out) != STATUS_OK:
        out[:] = np.nan
    for j in range(3):
        for k in range(3):
            lo, hi = min(j, k), max(j, k)
            mass[j, k] = wk[lo * 3 - lo * (lo - 1) // 2 + hi - lo]
    return out
