"""The compiled step path's C callbacks in numba's subset (softarm/fastpath.py).

Run by ``softarm.kernels`` last, in the namespace of every other kernel file: the FMUs'
doStep and output refresh on one instance's workspace, through the same kernels the Python
blocks run, for one section or n (each field's length says which).
"""

import math

import numpy as np

# C callbacks the FMU binary's shim calls for fmi2DoStep and for the output refresh of
# fmi2GetReal (cosim/runtime/fmi_shim.c, softarm/fastpath.py): step(t, h, ws) and
# outputs(ws) -> status, on one instance's workspace ws. ws[0] is the time, ws[1] the stale
# flag, ws[2] the length of ws; field k (in the order of the block's *_FIELDS) starts at
# ws[4 + 2 k] and has ws[5 + 2 k] values. Each does what the FMU's step or compute_outputs
# does, through the same kernels, so either path gives the same floats; a status other
# than 0 hands the call to the FMU's Python, with ws put back as it was.
PLANT_FIELDS = ("tau", "q", "qd", "h", "tip", "h_next", "counts", "stats", "settings", "c",
                "series", "tab", "tip_series")
OBSERVER_FIELDS = ("y", "tau", "h", "q_hat", "qd_hat", "x_hat", "inp", "h_next", "counts",
                   "stats", "settings", "c", "series", "tab")
TRAJECTORY_FIELDS = ("q_d", "qd_d", "qdd_d", "tip_d", "time", "path", "arm", "atanc")
SENSOR_FIELDS = ("q", "y", "noise", "index", "block")
PDFL_FIELDS = ("q_d", "qd_d", "qdd_d", "q", "qd", "h", "tau", "gains", "bounds", "c",
               "series")
PASSIVITY_FIELDS = ("q_d", "qd_d", "qdd_d", "q", "qd", "tau", "theta_hat", "theta", "gains",
                    "bounds", "c", "series", "adapt", "leak")
KINEMATIC_FIELDS = ("q_d", "q", "tau", "gains", "bounds")
SERIES_COLUMNS = 26  # the shape series' terms, one section's or the chain's (kernels.series)
SERIES_ROWS = 15  # the one section's series: 15 rows of SERIES_COLUMNS terms
ATANC_ROWS = 3


@_jit(inline=True)
def _ws(p):
    return _carray(p, (int(p[2]),))


@_jit(inline=True)
def _f(a, k):
    """Field k of the workspace a (a view)."""
    o = int(a[4 + 2 * k])
    return a[o:o + int(a[5 + 2 * k])]


@_jit(inline=True)
def _series_field(a, k):
    """Field k as a shape series: the one section's (15 rows of 26 terms) or the chain's
    (26 terms of 33 values, sections.chain_series)."""
    o = int(a[4 + 2 * k])
    n = int(a[5 + 2 * k])
    if n == SERIES_ROWS * SERIES_COLUMNS:
        return a[o:o + n].reshape((SERIES_ROWS, SERIES_COLUMNS))
    return a[o:o + n].reshape((SERIES_COLUMNS, n // SERIES_COLUMNS))


@_jit(inline=True)
def _f2(a, k, rows):
    """Field k as a matrix of ``rows`` rows."""
    o = int(a[4 + 2 * k])
    n = int(a[5 + 2 * k])
    return a[o:o + n].reshape((rows, n // rows))


@_cfunc("step")
def plant_step(t, h, p):
    """SoftArmPlant.step: x = (q, qd, h), three adjacent fields of N = 3n, advanced over h."""
    a = _ws(p)
    o = int(a[4 + 2 * 1])
    N = int(a[5 + 2 * 1])
    if int(a[4 + 2 * 2]) != o + N or int(a[4 + 2 * 3]) != o + 2 * N:
        return STATUS_REFERENCE
    x = a[o:o + 3 * N]
    h_next, counts, stats, settings = _f(a, 5), _f(a, 6), _f(a, 7), _f(a, 8)
    status = plant_advance(x, _f(a, 0), h, h_next[0], settings[0], settings[1], settings[2],
                           int(settings[3]), _f(a, 9), _series_field(a, 10), _f(a, 11),
                           stats)
    if status != STATUS_OK:
        return status
    h_next[0] = stats[0]
    counts[0] += stats[1]
    counts[1] += stats[2]
    return STATUS_OK


@_cfunc("outputs")
def plant_outputs(p):
    """SoftArmPlant.compute_outputs: tip = kinematics.tip_position(q, L0, r); tip_series =
    (L0, r, series limit, k, smooth._SCALAR_SINC1[k], smooth._SCALAR_COSC2[k]); for n
    sections chain_tip."""
    a = _ws(p)
    q, tip, ts = _f(a, 1), _f(a, 4), _f(a, 12)
    c = _f(a, 9)
    if c.shape[0] != NC:
        return chain_tip(q, c, tip)
    L0, r = ts[0], ts[1]
    q1, q2, q3 = q[0], q[1], q[2]
    L = L0 + (q1 + q2 + q3) / 3.0
    u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
    w = SQRT3 * (q3 - q2) / (3.0 * r)
    z = u * u + w * w
    if z < ts[2]:  # smooth.sinc1_cosc2
        n = int(ts[3])
        s1 = c2 = 0.0
        for k in range(n):
            s1 = s1 * z + ts[4 + k]
            c2 = c2 * z + ts[4 + n + k]
    else:
        root = math.sqrt(z)
        half = 0.5 * root
        sinc_half = math.sin(half) / half
        s1, c2 = math.sin(root) / root, 0.5 * sinc_half * sinc_half
    tip[0], tip[1], tip[2] = L * c2 * u, L * c2 * w, L * s1
    return STATUS_OK


@_cfunc("step")
def observer_step(t, h, p):
    """HighGainObserver.step: x_hat advanced over h with inp = (y, tau, h if used, g1, g2,
    use_hysteresis)."""
    a = _ws(p)
    y, tau, hy, x, inp = _f(a, 0), _f(a, 1), _f(a, 2), _f(a, 5), _f(a, 6)
    h_next, counts, stats, settings = _f(a, 7), _f(a, 8), _f(a, 9), _f(a, 10)
    N = y.shape[0]
    for i in range(N):
        inp[i] = y[i]
        inp[N + i] = tau[i]
    if inp[3 * N + 2] != 0.0:
        for i in range(N):
            inp[2 * N + i] = hy[i]
    method = int(settings[3])
    status = observer_advance(x, inp, h, h_next[0], settings[0], settings[1], settings[2],
                              method, _f(a, 11), _series_field(a, 12), _f(a, 13), stats)
    if status != STATUS_OK:
        return status
    if method != 2:
        h_next[0] = stats[0]
    counts[0] += stats[1]
    counts[1] += stats[2]
    return STATUS_OK


@_cfunc("outputs")
def observer_outputs(p):
    """HighGainObserver.compute_outputs: q_hat, qd_hat from x_hat."""
    a = _ws(p)
    q_hat, qd_hat, x = _f(a, 3), _f(a, 4), _f(a, 5)
    N = q_hat.shape[0]
    for i in range(N):
        q_hat[i] = x[i]
        qd_hat[i] = x[N + i]
    return STATUS_OK


@_cfunc("step")
def trajectory_step(t, h, p):
    """TrajectoryGenerator.step: time = t + h."""
    a = _ws(p)
    _f(a, 4)[0] = t + h
    return STATUS_OK


@_cfunc("outputs")
def trajectory_outputs(p):
    """TrajectoryGenerator.compute_outputs: tip_reference at the block's time."""
    a = _ws(p)
    N = int(a[5])  # q_d's length
    out = np.empty(3 * N + 3)
    status = tip_reference(_f(a, 4)[0], _f(a, 5), _f(a, 6), _f2(a, 7, ATANC_ROWS), out)
    if status != STATUS_OK:
        return status
    for k in range(4):
        field = _f(a, k)
        for i in range(field.shape[0]):
            field[i] = out[N * k + i]
    return STATUS_OK


@_cfunc("step")
def sensor_step(t, h, p):
    """Sensor.step: the next noise sample, from the block of samples drawn ahead (row
    ``index``); at the end of the block the FMU's Python draws the next one."""
    a = _ws(p)
    noise, index, block = _f(a, 2), _f(a, 3), _f(a, 4)
    N = noise.shape[0]
    k = int(index[0])
    if N * (k + 1) > block.size:
        return STATUS_REFERENCE
    for i in range(N):
        noise[i] = block[N * k + i]
    index[0] = k + 1
    return STATUS_OK


@_cfunc("outputs")
def sensor_outputs(p):
    """Sensor.compute_outputs: y = q + noise."""
    a = _ws(p)
    q, y, noise = _f(a, 0), _f(a, 1), _f(a, 2)
    for i in range(q.shape[0]):
        y[i] = q[i] + noise[i]
    return STATUS_OK


@_cfunc("step")
def static_step(t, h, p):
    """The step of a block without state (a static control law): nothing to do."""
    return STATUS_OK


@_cfunc("outputs")
def kinematic_outputs(p):
    """KinematicController's tau: K_kin (q_d - q), saturated (Saturation.apply)."""
    a = _ws(p)
    q_d, q, gains, bounds = _f(a, 0), _f(a, 1), _f(a, 3), _f(a, 4)
    N = q.shape[0]
    tau = np.empty(N)
    for i in range(N):
        tau[i] = gains[i] * (q_d[i] - q[i])
    _saturate(tau, bounds[0:N], bounds[N:2 * N], _f(a, 2))
    return STATUS_OK


@_cfunc("outputs")
def pdfl_outputs(p):
    """PDFLController's tau (pdfl_force); h is the input, or zeros without compensation."""
    a = _ws(p)
    return pdfl_force(_f(a, 0), _f(a, 1), _f(a, 2), _f(a, 3), _f(a, 4), _f(a, 5), _f(a, 7),
                      _f(a, 8), _f(a, 9), _series_field(a, 10), _f(a, 6))


@_cfunc("outputs")
def passivity_outputs(p):
    """The (adaptive) passivity controller's tau (passivity_force) and theta_hat = theta."""
    a = _ws(p)
    theta, theta_hat = _f(a, 7), _f(a, 6)
    status = passivity_force(_f(a, 0), _f(a, 1), _f(a, 2), _f(a, 3), _f(a, 4), theta,
                             _f(a, 8), _f(a, 9), _f(a, 10), _series_field(a, 11), _f(a, 5))
    if status != STATUS_OK:
        return status
    for i in range(theta_hat.size):
        theta_hat[i] = theta[i]
    return STATUS_OK


@_cfunc("step")
def adaptive_step(t, h, p):
    """AdaptivePassivityController.advance: theta over h, with the leak factors of
    ``leak`` = (h they are for, decay[2N], gain[2N], sigma theta_leak[2N]); another h goes
    to the FMU's Python, which computes them."""
    a = _ws(p)
    leak = _f(a, 13)
    if leak[0] != h:
        return STATUS_REFERENCE
    E = _f(a, 7).shape[0]  # 2N estimates
    adaptive_advance(_f(a, 7), _f(a, 0), _f(a, 1), _f(a, 3), _f(a, 4), _f(a, 12),
                     leak[1:1 + E], leak[1 + E:1 + 2 * E], leak[1 + 2 * E:1 + 3 * E])
    return STATUS_OK
