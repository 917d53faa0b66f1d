"""Kinematics of an arm of n sections in numba's subset (MODEL.md, "Arms of several sections").

Run by ``softarm.kernels`` in the namespace of ``kernel_code`` (after it, before
``chain_dynamics_code``): compiled by numba when it is there, run plainly otherwise (the
n-section model has no other transcription). Names from kernel_code used here: ``_jit``,
``SQRT3``, the constants' length ``NC`` and offsets (``L0_``, ``R_``, ...), the status codes.

Sections k = 0 .. n-1 from the base (MODEL.md numbers them 1 .. n). Section k is the
one-section arc of ``kinematics`` in its own base frame, with arc coordinates
s_k = (L, u, w) of q_k = q[3k:3k+3]; its base frame is section k-1's tip frame:

    Rw_k(xi) = Rw_{k-1}(1) R_k(xi),    Pw_k(xi) = Pw_{k-1}(1) + Rw_{k-1}(1) P_k(xi).

Every pose is written with the smooth kernels of ``smooth`` (sinc1, cosc2, sinc3 of
S = u^2 + w^2 = phi^2), so the straight section is an ordinary point.

Velocities and accelerations are carried from section to section as the base frame's
(V, W, A, alpha): the velocity of its origin and its angular velocity, the acceleration of
its origin and its angular acceleration, all in the base frame's own axes. With the tip
pose (R, P) of section k, the tip Jacobians JP = dP/ds and Jw (the tip's angular velocity
in the section's base axes per sdot) and the velocity products cP = d^2P/ds^2 [sdot, sdot]
and cw = d(Jw)/dt sdot, the next base frame has

    V' = R^T (V + W x P + JP sdot)
    W' = R^T (W + Jw sdot)
    A' = R^T (A + alpha x P + W x (W x P) + 2 W x (JP sdot) + JP sddot + cP)
    alpha' = R^T (alpha + W x (Jw sdot) + Jw sddot + cw)

(the world acceleration of a point moving in a moving frame, in the new frame's axes).
Gravity enters as the base's fictitious upward acceleration A_0 = -g e_z (MODEL.md's
g = -9.81 is the z component of gravity), as in recursive Newton-Euler.

Layout. Everything per evaluation lives in one flat work array (no views: numba pays for
each): per section a row of SEC_WIDTH values at ``k * SEC_WIDTH`` (offsets S*_ below), then
per section its shape values (SHAPE_ROWS, offsets H_*) at ``shape_offset(n, k)``, then the
dynamics' matrices (chain_dynamics_code). The hot functions read a row's values into locals
once and write their results once: between a store into the work array and a later load
LLVM must assume they may alias, so values kept in registers are what makes the arithmetic
fast.
"""

import math

import numpy as np

# the chain's constants vector cc: a header of CH values (n, g the z component of gravity
# (m/s^2), two reserved zeros), then one block of kernel_code's NC values per section, in
# the one-section layout (L0_, R_, M_, ..., SMAX_)
CH = 4
G_ = 1

# one section's row of the work array
SL_, SU_, SW_, SLD_, SUD_, SWD_, SS_ = 0, 1, 2, 3, 4, 5, 6  # s, sdot, S = u^2 + w^2
SR_ = 7  # tip rotation R (row-major 3 x 3)
SP_ = 16  # tip position P (3)
SJP_ = 19  # dP/ds (row-major 3 x 3: rows x y z, columns L u w)
SJW_ = 28  # tip angular velocity per (udot, wdot) (row-major 3 x 2)
SCP_ = 34  # d^2P/ds^2 [sdot, sdot] (3)
SCW_ = 37  # d(Jw)/dt sdot (3)
SV_, SOM_, SA_, SAL_ = 40, 43, 46, 49  # V, W, A, alpha of the section's base frame
SQ_ = 52  # the generalized force on s (3; chain_dynamics_code)
SF_ = 55  # the wrench at the base: force (3), moment about the base origin (3)
SST_ = 61  # St = [R^T JP; R^T Jw] (row-major 6 x 3): the next base's (A, alpha) per sddot
SEC_WIDTH = 80

# the shape values of a section (the rows of softarm.sections.chain_series at its S;
# ' = d/dS): rows 0-13 are kernel_code._shape's
H_E0, H_D0, H_AV, H_CV, H_AW, H_CW, H_U0 = 0, 1, 2, 3, 4, 5, 6
H_E0P, H_D0P, H_AVP, H_CVP, H_AWP, H_CWP, H_U0P = 7, 8, 9, 10, 11, 12, 13
H_C1, H_C1P = 14, 15
H_S2, H_CHI, H_NU3, H_S2P, H_CHIP, H_NU3P, H_C1PP, H_U0PP = 16, 17, 18, 19, 20, 21, 22, 23
H_SINC1, H_COSC2, H_SINC3, H_SINC1P, H_COSC2P, H_SINC3P, H_SINC1PP, H_COSC2PP = (
    24, 25, 26, 27, 28, 29, 30, 31)
SHAPE_ROWS = 32
# The series (softarm.sections.chain_series) is stored by powers of S: series[k, i] is the
# coefficient of S**k in row i, and series[k, SHAPE_ROWS] the largest magnitude of those
# (the truncation bound). SERIES_TERMS powers; evaluated with the fewest of SERIES_COUNTS
# whose tail is negligible at S (_series_rows).
SERIES_TERMS = 26
SERIES_COUNTS = (12, 18, SERIES_TERMS)


#: more sections than any arm has (chain_sections)
MAX_SECTIONS = 1024


@_jit(inline=True)
def chain_sections(cc):
    """The number of sections n of a chain constants vector, clamped to 1 .. MAX_SECTIONS
    (a no-op for any arm): with n bounded LLVM proves the work array's offsets
    non-negative, which drops numba's wraparound of negative indices (a compare and a
    select in the address of every access, the bulk of the small loops' instructions)."""
    return min(max(int(cc[0]), 1), MAX_SECTIONS)


@_jit(inline=True)
def bounded_size(N):
    """An array's length N, clamped to 0 .. 9 MAX_SECTIONS (a no-op: the chain's vectors
    are at most 9n long) for the same reason as chain_sections."""
    return min(max(N, 0), 9 * MAX_SECTIONS)


@_jit(inline=True)
def shape_offset(n, k):
    """Where section k's shape values start in the work array."""
    return n * SEC_WIDTH + k * SHAPE_ROWS


# --------------------------------------------------------------------------- series
@_jit(inline=True)
def _tail_negligible(series, k, Sk, S):
    """Whether the series' terms from S**k on (Sk = S**k) may be left out: the bound of
    term k times S**k is below 1e-20 and the bounds fall at least twofold per term from
    there (kernel_code._shape's rule: their sum is below 2e-20, the smallest value at S = 0
    is 3e-4). Terms the rule would drop before k stay in: they are below rounding."""
    bound = series[k, SHAPE_ROWS]
    return bound * Sk < 1e-20 and S * series[k + 1, SHAPE_ROWS] < 0.5 * bound


@_jit(inline=True)
def _horner_rows(S, series, terms, out, o):
    """The SHAPE_ROWS rows of the series at S from its first ``terms`` powers, by Horner's
    rule, into out[o:o + SHAPE_ROWS]. ``terms`` is a constant at each call: the loop over
    the powers unrolls, and the one over the rows (contiguous in the series' layout) is a
    loop of independent Horner chains that LLVM vectorizes."""
    for i in range(SHAPE_ROWS):
        a = series[terms - 1, i]
        for k in range(terms - 2, -1, -1):
            a = a * S + series[k, i]
        out[o + i] = a


@_jit(inline=True)
def _series_rows(S, series, out, o):
    """Every row of the series at S into out[o:o + SHAPE_ROWS] (the fewest of SERIES_COUNTS
    terms whose tail is negligible: 12 up to S of about 1, the studies' bending)."""
    S2 = S * S
    S4 = S2 * S2
    S12 = S4 * S4 * S4
    if _tail_negligible(series, 12, S12, S):
        _horner_rows(S, series, 12, out, o)
    elif _tail_negligible(series, 18, S12 * S4 * S2, S):
        _horner_rows(S, series, 18, out, o)
    else:
        _horner_rows(S, series, SERIES_TERMS, out, o)


# --------------------------------------------------------------------------- 3-vectors
@_jit(inline=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_jit(inline=True)
def _rot(R, o, x0, x1, x2):
    """R x for the row-major 3 x 3 matrix at R[o:o+9]."""
    return (R[o] * x0 + R[o + 1] * x1 + R[o + 2] * x2,
            R[o + 3] * x0 + R[o + 4] * x1 + R[o + 5] * x2,
            R[o + 6] * x0 + R[o + 7] * x1 + R[o + 8] * x2)


@_jit(inline=True)
def _load9(w, o):
    """The nine values at w[o:o+9] (a row-major 3 x 3 matrix) as a tuple of locals."""
    return w[o], w[o + 1], w[o + 2], w[o + 3], w[o + 4], w[o + 5], w[o + 6], w[o + 7], w[o + 8]


@_jit(inline=True)
def _mat_t(R, x0, x1, x2):
    """R^T x for the row-major 3 x 3 matrix R (a tuple of nine)."""
    return (R[0] * x0 + R[3] * x1 + R[6] * x2, R[1] * x0 + R[4] * x1 + R[7] * x2,
            R[2] * x0 + R[5] * x1 + R[8] * x2)


@_jit(inline=True)
def _mat(R, x0, x1, x2):
    """R x for the row-major 3 x 3 matrix R (a tuple of nine)."""
    return (R[0] * x0 + R[1] * x1 + R[2] * x2, R[3] * x0 + R[4] * x1 + R[5] * x2,
            R[6] * x0 + R[7] * x1 + R[8] * x2)


# --------------------------------------------------------------------------- arc points
# A point of the form X = L (f(S) u, f(S) w, g(S)): the tip P(1) (f = cosc2, g = sinc1) and
# the section's first moment of position int_0^1 P dxi (f = c1, g = u0) alike.
@_jit(inline=True)
def _arc_point_rate(L, u, w, Ld, ud, wd, f, f1, g, g1):
    """dX/dt = dX/ds sdot (f1, g1: the S-derivatives)."""
    beta = u * ud + w * wd
    h = Ld * f
    k = 2.0 * L * f1 * beta
    return (h * u + L * f * ud + k * u, h * w + L * f * wd + k * w,
            Ld * g + 2.0 * L * g1 * beta)


@_jit(inline=True)
def _arc_point_curvature(L, u, w, Ld, ud, wd, f, f1, f2, g, g1, g2):
    """d^2X/ds^2 [sdot, sdot]: d^2X/dt^2 with sddot = 0 (f2, g2: second S-derivatives)."""
    beta = u * ud + w * wd
    v2 = ud * ud + wd * wd
    along_bd = 2.0 * Ld * f + 4.0 * L * f1 * beta
    along_b = 4.0 * Ld * f1 * beta + L * (4.0 * f2 * beta * beta + 2.0 * f1 * v2)
    return (along_bd * ud + along_b * u, along_bd * wd + along_b * w,
            4.0 * Ld * g1 * beta + L * (4.0 * g2 * beta * beta + 2.0 * g1 * v2))


@_jit(inline=True)
def _arc_point_jacobian(L, u, w, f, f1, g, g1):
    """dX/ds (row-major: rows x y z, columns L u w) as a tuple of nine."""
    uw = 2.0 * L * f1 * u * w
    return (f * u, L * (f + 2.0 * f1 * u * u), uw, f * w, uw, L * (f + 2.0 * f1 * w * w),
            g, 2.0 * L * g1 * u, 2.0 * L * g1 * w)


# --------------------------------------------------------------------------- sections
@_jit(inline=True)
def _section_arc(k, q, cc, w, ro):
    """s_k and S of section k into its row w[ro:]; False when L <= 0 or S beyond the
    series (phi > 4 rad): outside the model."""
    o = CH + NC * k
    r, L0 = cc[o + R_], cc[o + L0_]
    j = 3 * k
    q1, q2, q3 = q[j], q[j + 1], q[j + 2]
    L = L0 + (q1 + q2 + q3) / 3.0
    u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
    v = SQRT3 * (q3 - q2) / (3.0 * r)
    S = u * u + v * v
    w[ro + SL_], w[ro + SU_], w[ro + SW_], w[ro + SS_] = L, u, v, S
    return L > 0.0 and S <= cc[o + SMAX_]


@_jit(inline=True)
def _arc_rates(k, x, xo, cc):
    """(xL, xu, xw) = A_k x_k: the arc-coordinate image of an actuator-space vector (at
    x[xo:])."""
    r = cc[CH + NC * k + R_]
    j = xo + 3 * k
    v1, v2, v3 = x[j], x[j + 1], x[j + 2]
    return (v1 + v2 + v3) / 3.0, (v2 + v3 - 2.0 * v1) / (3.0 * r), SQRT3 * (v3 - v2) / (3.0 * r)


@_jit(inline=True)
def _section_tip(w, ro, so):
    """The tip of a section in its base frame: R, P, JP, Jw and St into its row, from the
    tip kernels' shape values at w[so:]."""
    L, u, v, S = w[ro + SL_], w[ro + SU_], w[ro + SW_], w[ro + SS_]
    s1, c2, s3 = w[so + H_SINC1], w[so + H_COSC2], w[so + H_SINC3]
    # R = I + sinc1 [psi]x + cosc2 [psi]x^2, psi = (-w, u, 0) (kinematics.backbone at xi = 1)
    R = (1.0 - c2 * u * u, -c2 * u * v, s1 * u, -c2 * u * v, 1.0 - c2 * v * v, s1 * v,
         -s1 * u, -s1 * v, 1.0 - c2 * S)
    JP = _arc_point_jacobian(L, u, v, c2, w[so + H_COSC2P], s1, w[so + H_SINC1P])
    # tip angular velocity (base axes): w_h = sinc1 J bd + sinc3 (b . bd) J b,
    # w_z = cosc2 (b x bd), J the quarter turn (x, y) -> (-y, x)
    Jw = (-s3 * u * v, -s1 - s3 * v * v, s1 + s3 * u * u, s3 * u * v, -c2 * v, c2 * u)
    o = ro + SR_
    for i in range(9):
        w[o + i] = R[i]
    w[ro + SP_], w[ro + SP_ + 1], w[ro + SP_ + 2] = L * c2 * u, L * c2 * v, L * s1
    o = ro + SJP_
    for i in range(9):
        w[o + i] = JP[i]
    o = ro + SJW_
    for i in range(6):
        w[o + i] = Jw[i]
    # St = [R^T JP; R^T Jw] (Jw's L column is zero)
    T = ro + SST_
    for c in range(3):
        a, b, d = _mat_t(R, JP[c], JP[3 + c], JP[6 + c])
        w[T + c], w[T + 3 + c], w[T + 6 + c] = a, b, d
    w[T + 9] = w[T + 12] = w[T + 15] = 0.0
    for c in range(2):
        a, b, d = _mat_t(R, Jw[c], Jw[2 + c], Jw[4 + c])
        w[T + 10 + c], w[T + 13 + c], w[T + 16 + c] = a, b, d


@_jit(inline=True)
def _section_rates(k, qd, qo, cc, w, ro, so, tip):
    """sdot_k of section k from qd (at qd[qo:]), and (``tip``) its tip's velocity products
    cP, cw."""
    Ld, ud, wd = _arc_rates(k, qd, qo, cc)
    w[ro + SLD_], w[ro + SUD_], w[ro + SWD_] = Ld, ud, wd
    if not tip:
        return
    L, u, v = w[ro + SL_], w[ro + SU_], w[ro + SW_]
    s1p, c2, c2p, s3, s3p = w[so + H_SINC1P], w[so + H_COSC2], w[so + H_COSC2P], \
        w[so + H_SINC3], w[so + H_SINC3P]
    cx, cy, cz = _arc_point_curvature(L, u, v, Ld, ud, wd, c2, c2p, w[so + H_COSC2PP],
                                      w[so + H_SINC1], s1p, w[so + H_SINC1PP])
    w[ro + SCP_], w[ro + SCP_ + 1], w[ro + SCP_ + 2] = cx, cy, cz
    beta = u * ud + v * wd
    gam = u * wd - v * ud
    v2 = ud * ud + wd * wd
    along_jbd = 2.0 * s1p * beta + s3 * beta
    along_jb = 2.0 * s3p * beta * beta + s3 * v2
    w[ro + SCW_] = -along_jbd * wd - along_jb * v
    w[ro + SCW_ + 1] = along_jbd * ud + along_jb * u
    w[ro + SCW_ + 2] = 2.0 * c2p * beta * gam


@_jit(inline=True)
def _propagate(w, ro, no, sdd0, sdd1, sdd2):
    """The next section's base frame's (V, W, A, alpha) (its row at w[no:]) from this
    section's base and tip (row at w[ro:]) and its sddot (module doc)."""
    V0, V1, V2 = w[ro + SV_], w[ro + SV_ + 1], w[ro + SV_ + 2]
    W0, W1, W2 = w[ro + SOM_], w[ro + SOM_ + 1], w[ro + SOM_ + 2]
    A0, A1, A2 = w[ro + SA_], w[ro + SA_ + 1], w[ro + SA_ + 2]
    al0, al1, al2 = w[ro + SAL_], w[ro + SAL_ + 1], w[ro + SAL_ + 2]
    P0, P1, P2 = w[ro + SP_], w[ro + SP_ + 1], w[ro + SP_ + 2]
    Ld, ud, wd = w[ro + SLD_], w[ro + SUD_], w[ro + SWD_]
    R = _load9(w, ro + SR_)
    JP = _load9(w, ro + SJP_)
    j = ro + SJW_
    Jw = (w[j], w[j + 1], w[j + 2], w[j + 3], w[j + 4], w[j + 5])
    # JP sdot and Jw sdot (the tip's velocity and angular velocity relative to the base)
    pv0 = JP[0] * Ld + JP[1] * ud + JP[2] * wd
    pv1 = JP[3] * Ld + JP[4] * ud + JP[5] * wd
    pv2 = JP[6] * Ld + JP[7] * ud + JP[8] * wd
    pa0 = JP[0] * sdd0 + JP[1] * sdd1 + JP[2] * sdd2 + w[ro + SCP_]
    pa1 = JP[3] * sdd0 + JP[4] * sdd1 + JP[5] * sdd2 + w[ro + SCP_ + 1]
    pa2 = JP[6] * sdd0 + JP[7] * sdd1 + JP[8] * sdd2 + w[ro + SCP_ + 2]
    wv0 = Jw[0] * ud + Jw[1] * wd
    wv1 = Jw[2] * ud + Jw[3] * wd
    wv2 = Jw[4] * ud + Jw[5] * wd
    wa0 = Jw[0] * sdd1 + Jw[1] * sdd2 + w[ro + SCW_]
    wa1 = Jw[2] * sdd1 + Jw[3] * sdd2 + w[ro + SCW_ + 1]
    wa2 = Jw[4] * sdd1 + Jw[5] * sdd2 + w[ro + SCW_ + 2]
    x0, x1, x2 = _cross(W0, W1, W2, P0, P1, P2)
    nV = _mat_t(R, V0 + x0 + pv0, V1 + x1 + pv1, V2 + x2 + pv2)
    nW = _mat_t(R, W0 + wv0, W1 + wv1, W2 + wv2)
    y0, y1, y2 = _cross(al0, al1, al2, P0, P1, P2)
    z0, z1, z2 = _cross(W0, W1, W2, x0, x1, x2)  # W x (W x P)
    c0, c1, c2 = _cross(W0, W1, W2, pv0, pv1, pv2)
    nA = _mat_t(R, A0 + y0 + z0 + 2.0 * c0 + pa0, A1 + y1 + z1 + 2.0 * c1 + pa1,
                A2 + y2 + z2 + 2.0 * c2 + pa2)
    d0, d1, d2 = _cross(W0, W1, W2, wv0, wv1, wv2)
    nal = _mat_t(R, al0 + d0 + wa0, al1 + d1 + wa1, al2 + d2 + wa2)
    w[no + SV_], w[no + SV_ + 1], w[no + SV_ + 2] = nV
    w[no + SOM_], w[no + SOM_ + 1], w[no + SOM_ + 2] = nW
    w[no + SA_], w[no + SA_ + 1], w[no + SA_ + 2] = nA
    w[no + SAL_], w[no + SAL_ + 1], w[no + SAL_ + 2] = nal


@_jit(inline=True)
def _ground(w, ro, g):
    """The base frame of the first section: at rest, with gravity as the fictitious upward
    acceleration -g e_z (g the z component of gravity, m/s^2)."""
    for i in range(SV_, SAL_ + 3):
        w[ro + i] = 0.0
    w[ro + SA_ + 2] = -g


# --------------------------------------------------------------------------- the chain
@_jit(inline=True)
def _sinc1_cosc2(z):
    """sinc1 and cosc2 of z >= 0 as smooth.sinc1_cosc2 computes them (the same floats):
    their Taylor series below z = 1e-2 (six terms: z**6/13! < 1e-22 there), the
    cancellation-free closed forms sin(a)/a and (sin(a/2)/(a/2))**2/2 above."""
    if z < 1e-2:
        s1 = 1.0 + z * (-1.0 / 6 + z * (1.0 / 120 + z * (-1.0 / 5040 + z * (
            1.0 / 362880 + z * (-1.0 / 39916800)))))
        c2 = 0.5 + z * (-1.0 / 24 + z * (1.0 / 720 + z * (-1.0 / 40320 + z * (
            1.0 / 3628800 + z * (-1.0 / 479001600)))))
        return s1, c2
    root = math.sqrt(z)
    half = 0.5 * root
    sinc_half = math.sin(half) / half
    return math.sin(root) / root, 0.5 * sinc_half * sinc_half


@_jit(inline=True)
def _local_pose(L, u, v, x, R, o):
    """The pose of slice x of a section in its base frame: R(x) into R[o:o+9] (row-major),
    P(x) returned (kinematics.backbone)."""
    z = x * x * (u * u + v * v)
    s1, c2 = _sinc1_cosc2(z)
    pu, pw = x * u, x * v  # psi = x (-w, u, 0)
    R[o], R[o + 1], R[o + 2] = 1.0 - c2 * pu * pu, -c2 * pu * pw, s1 * pu
    R[o + 3], R[o + 4], R[o + 5] = -c2 * pu * pw, 1.0 - c2 * pw * pw, s1 * pw
    R[o + 6], R[o + 7], R[o + 8] = -s1 * pu, -s1 * pw, 1.0 - c2 * z
    return L * x * x * c2 * u, L * x * x * c2 * v, L * x * s1


@_jit(inline=True)
def _section_shape(k, q, cc):
    """(L, u, w) of section k at q, and whether L > 0."""
    o = CH + NC * k
    r, L0 = cc[o + R_], cc[o + L0_]
    j = 3 * k
    q1, q2, q3 = q[j], q[j + 1], q[j + 2]
    L = L0 + (q1 + q2 + q3) / 3.0
    return L, (q2 + q3 - 2.0 * q1) / (3.0 * r), SQRT3 * (q3 - q2) / (3.0 * r), L > 0.0


@_jit(inline=True)
def _compose(A, B, out):
    """out = A B for row-major 3 x 3 matrices."""
    for i in range(3):
        for j in range(3):
            out[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j]


@_jit()
def chain_backbone(q, cc, xi, positions, rotations):
    """World positions (n, len(xi), 3) (m) and rotations (n, len(xi), 9) (row-major) of
    the slices xi of every section, chained through the sections' tips; the status
    (STATUS_FAILED when a section's L <= 0)."""
    n = chain_sections(cc)
    base = np.eye(3).ravel().copy()
    bp = np.zeros(3)
    local = np.empty(9)
    tip = np.empty(9)
    for k in range(n):
        L, u, v, ok = _section_shape(k, q, cc)
        if not ok:
            return STATUS_FAILED
        for i in range(xi.shape[0]):
            a0, a1, a2 = _local_pose(L, u, v, xi[i], local, 0)
            p0, p1, p2 = _rot(base, 0, a0, a1, a2)
            positions[k, i, 0], positions[k, i, 1], positions[k, i, 2] = \
                bp[0] + p0, bp[1] + p1, bp[2] + p2
            _compose(base, local, rotations[k, i])
        a0, a1, a2 = _local_pose(L, u, v, 1.0, local, 0)
        p0, p1, p2 = _rot(base, 0, a0, a1, a2)
        bp[0], bp[1], bp[2] = bp[0] + p0, bp[1] + p1, bp[2] + p2
        _compose(base, local, tip)
        base[:] = tip
    return STATUS_OK


@_jit()
def chain_tip(q, cc, out):
    """The tip Pw_n(1) (m) of the arm at q (3n) into out[0:3]; the status (STATUS_FAILED
    when a section's L <= 0). At n = 1 the same floats as kinematics.tip_position."""
    n = chain_sections(cc)
    px = py = pz = 0.0
    base = np.eye(3).ravel().copy()
    local = np.empty(9)
    nxt = np.empty(9)
    for k in range(n):
        L, u, v, ok = _section_shape(k, q, cc)
        if not ok:
            return STATUS_FAILED
        a0, a1, a2 = _local_pose(L, u, v, 1.0, local, 0)
        p0, p1, p2 = _rot(base, 0, a0, a1, a2)
        px, py, pz = px + p0, py + p1, pz + p2
        if k + 1 < n:
            _compose(base, local, nxt)
            base[:] = nxt
    out[0], out[1], out[2] = px, py, pz
    return STATUS_OK
