"""The stiff integrators in numba's subset, for every kind of system the FMUs step.

Run by ``softarm.kernels`` after kernel_code and the chain files, in their namespace:
ROS34PW2 under error control and ROS2 in fixed substeps, as ``softarm.integrator`` (operation
by operation: the compiled and reference steps agree to rounding), over the right-hand side
and W-solver of the one-section plant and observer (kernel_code) or of n sections
(chain_dynamics_code). The kind comes from the constants vector: the chain's has a header
(CH + NC n entries), the one-section one NC entries.
"""

import math

import numpy as np

PLANT, OBSERVER, CHAIN_PLANT, CHAIN_OBSERVER = 0, 1, 2, 3


@_jit(inline=True)
def _kind(one_section_kind, c):
    """The integrator's kind for a plant (0) or an observer (1) with constants c."""
    return one_section_kind if c.shape[0] == NC else one_section_kind + 2


@_jit(refcounted=False)
def _rhs(kind, x, inp, c, series, sh, with_mass, mass, out):
    if kind == PLANT:
        return _plant_rhs(x, inp, c, series, sh, with_mass, mass, out)
    if kind == OBSERVER:
        return _observer_rhs(x, inp, c, series, sh, with_mass, mass, out)
    if kind == CHAIN_PLANT:
        return _chain_plant_rhs(x, inp, c, series, sh, with_mass, mass, out)
    return _chain_observer_rhs(x, inp, c, series, sh, with_mass, mass, out)


@_jit(refcounted=False)
def _setup_w(kind, x, inp, gh, c, series, sh, wk, f0):
    """f(x) into f0 and W's solver at x into wk: the status."""
    status = _rhs(kind, x, inp, c, series, sh, True, wk, f0)
    if status != STATUS_OK:
        return status
    if kind == PLANT:
        ok = _plant_w(x, gh, c, wk)
    elif kind == OBSERVER:
        ok = _observer_w(inp, gh, c, wk)
    elif kind == CHAIN_PLANT:
        ok = _chain_plant_w(x, gh, c, wk)
    else:
        ok = _chain_observer_w(inp, gh, c, wk)
    return STATUS_OK if ok else STATUS_FAILED


@_jit(refcounted=False)
def _solve(kind, wk, r, out):
    if kind == PLANT:
        _plant_solve(wk, r, out)
    elif kind == OBSERVER:
        _observer_solve(wk, r, out)
    elif kind == CHAIN_PLANT:
        _chain_plant_solve(wk, r, out)
    else:
        _chain_observer_solve(wk, r, out)


@_jit(inline=True)
def _workspaces(kind, c):
    """(sh, wk): the right-hand side's and the W-solver's work arrays for ``kind``."""
    if kind < CHAIN_PLANT:
        return np.empty(14), np.empty(WORK)
    n = chain_sections(c)
    return np.empty(chain_work_size(n)), np.empty(chain_w_size(n))


@_jit(refcounted=False)
def _ros34pw2(kind, y, inp, h, c, series, tab, sh, wk, ws, y_new, err):
    """One ROS34PW2 step (integrator.ros34pw2_step) into y_new, err: the status.
    ws holds 6 rows of len(y): u1..u4, a stage state and a right-hand side."""
    n = y.shape[0]
    u1, u2, u3, u4, xs, fs = ws[0, :n], ws[1, :n], ws[2, :n], ws[3, :n], ws[4, :n], ws[5, :n]
    gh = tab[GW_] * h
    status = _setup_w(kind, y, inp, gh, c, series, sh, wk, fs)
    if status != STATUS_OK:
        return status
    c21, c31, c32 = tab[C21_] / h, tab[C31_] / h, tab[C32_] / h
    c41, c42, c43 = tab[C41_] / h, tab[C42_] / h, tab[C43_] / h
    a21, a31, a32, a41, a42, a43 = tab[A21_], tab[A31_], tab[A32_], tab[A41_], tab[A42_], \
        tab[A43_]
    _solve(kind, wk, fs, u1)
    for i in range(n):
        u1[i] = gh * u1[i]
        xs[i] = y[i] + a21 * u1[i]
    status = _rhs(kind, xs, inp, c, series, sh, False, wk, fs)
    if status != STATUS_OK:
        return status
    for i in range(n):
        fs[i] = fs[i] + c21 * u1[i]
    _solve(kind, wk, fs, u2)
    for i in range(n):
        u2[i] = gh * u2[i]
        xs[i] = y[i] + a31 * u1[i] + a32 * u2[i]
    status = _rhs(kind, xs, inp, c, series, sh, False, wk, fs)
    if status != STATUS_OK:
        return status
    for i in range(n):
        fs[i] = fs[i] + c31 * u1[i] + c32 * u2[i]
    _solve(kind, wk, fs, u3)
    for i in range(n):
        u3[i] = gh * u3[i]
        xs[i] = y[i] + a41 * u1[i] + a42 * u2[i] + a43 * u3[i]
    status = _rhs(kind, xs, inp, c, series, sh, False, wk, fs)
    if status != STATUS_OK:
        return status
    for i in range(n):
        fs[i] = fs[i] + c41 * u1[i] + c42 * u2[i] + c43 * u3[i]
    _solve(kind, wk, fs, u4)
    m1, m2, m3, m4 = tab[M1_], tab[M1_ + 1], tab[M1_ + 2], tab[M1_ + 3]
    e1, e2, e3, e4 = tab[E1_], tab[E1_ + 1], tab[E1_ + 2], tab[E1_ + 3]
    for i in range(n):
        u4[i] = gh * u4[i]
        y_new[i] = y[i] + m1 * u1[i] + m2 * u2[i] + m3 * u3[i] + m4 * u4[i]
        err[i] = e1 * u1[i] + e2 * u2[i] + e3 * u3[i] + e4 * u4[i]
    return STATUS_OK


@_jit(inline=True)
def _error_norm(err, y, y_new, rtol, atol):
    n = err.shape[0]
    total = 0.0
    for i in range(n):
        total += (err[i] / (atol + rtol * max(abs(y[i]), abs(y_new[i])))) ** 2
    value = math.sqrt(total / n)
    s = 0.0
    for i in range(n):
        s += y_new[i]
    return value if math.isfinite(value) and math.isfinite(s) else math.inf


@_jit(inline=True)
def _substeps(interval, max_step):
    return max(1, math.ceil(interval / max_step * (1 - 1e-12)))


@_jit()
def _adaptive(kind, y, inp, interval, h_start, rtol, atol, max_step, c, series, tab, stats):
    """integrator.advance_adaptive over one interval, y updated in place on success;
    stats = (h_next, accepted, rejected). Any way the reference raises is STATUS_FAILED
    (stats then (the time reached in the interval, accepted, rejected); y is advanced to
    that time)."""
    n = y.shape[0]
    sh, wk = _workspaces(kind, c)
    ws = np.empty((6, n))
    y_new = np.empty(n)
    err = np.empty(n)
    max_steps = int(tab[TRIES_]) + 20 * _substeps(interval, max_step)
    t, h_prop = 0.0, min(h_start, max_step)
    h_next = -1.0
    accepted = rejected = 0
    while True:
        remaining = interval - t
        if remaining <= 1e-12 * interval:
            stats[0] = h_prop if h_next < 0.0 else h_next
            stats[1], stats[2] = accepted, rejected
            return STATUS_OK
        if accepted + rejected >= max_steps:
            stats[0], stats[1], stats[2] = t, accepted, rejected
            return STATUS_FAILED
        h = remaining / math.ceil(remaining / h_prop * (1 - 1e-12))
        status = _ros34pw2(kind, y, inp, h, c, series, tab, sh, wk, ws, y_new, err)
        if status == STATUS_REFERENCE:
            return status
        norm = _error_norm(err, y, y_new, rtol, atol) if status == STATUS_OK else math.inf
        if norm <= 1.0:
            t = interval if h >= remaining * (1 - 1e-12) else t + h
            for i in range(n):
                y[i] = y_new[i]
            accepted += 1
            factor = 5.0 if norm == 0.0 else min(5.0, max(0.2, 0.9 * norm ** (-1.0 / 3.0)))
            h_prop = min(max_step, h * factor)
            if h_next < 0.0:
                h_next = h_prop
        else:
            rejected += 1
            factor = 0.25 if norm == math.inf else max(0.2, 0.9 * norm ** (-1.0 / 3.0))
            h_prop = h * min(factor, 0.9)
            if h_prop < 1e-14:  # stats: where it stopped, for the chain's message
                stats[0], stats[1], stats[2] = t, accepted, rejected
                return STATUS_FAILED


@_jit()
def _ros2_steps(kind, y, inp, interval, max_step, c, series, tab, stats):
    """ROS2 in equal substeps of at most max_step (SoftArmModel.advance_at_cap /
    HighGainObserver.advance with METHOD_ROS2), y updated in place on success."""
    n = y.shape[0]
    sh, wk = _workspaces(kind, c)
    x, f, k1, k2, xs = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    steps = _substeps(interval, max_step)
    h = interval / steps
    for i in range(n):
        x[i] = y[i]
    for _ in range(steps):
        status = _setup_w(kind, x, inp, tab[G2_] * h, c, series, sh, wk, f)
        if status != STATUS_OK:
            return status
        _solve(kind, wk, f, k1)
        for i in range(n):
            xs[i] = h * k1[i] + x[i]
        status = _rhs(kind, xs, inp, c, series, sh, False, wk, f)
        if status != STATUS_OK:
            return status
        for i in range(n):
            f[i] = -2.0 * k1[i] + f[i]
        _solve(kind, wk, f, k2)
        total = 0.0
        for i in range(n):
            x[i] = 0.5 * h * k2[i] + (1.5 * h * k1[i] + x[i])
            total += x[i]
        if not math.isfinite(total):
            return STATUS_FAILED
    for i in range(n):
        y[i] = x[i]
    stats[0], stats[1], stats[2] = max_step, steps, 0
    return STATUS_OK


_ADVANCE = "int64(float64[::1], float64[::1], float64, float64, float64, float64, float64, " \
    "int64, float64[::1], float64[:, ::1], float64[::1], float64[::1])"


@_jit(_ADVANCE)
def plant_advance(y, tau, interval, h_start, rtol, atol, max_step, method, c, series, tab,
                  stats):
    """SoftArmModel.advance_floats: the plant state y (9) after ``interval`` s under tau (3);
    for n sections (chain constants c) y is 9n long and tau 3n."""
    kind = _kind(PLANT, c)
    if method == 1:
        return _adaptive(kind, y, tau, interval, h_start, rtol, atol, max_step, c, series,
                         tab, stats)
    return _ros2_steps(kind, y, tau, interval, max_step, c, series, tab, stats)


@_jit(_ADVANCE)
def observer_advance(x, inp, interval, h_start, rtol, atol, max_step, method, c, series, tab,
                     stats):
    """HighGainObserver.advance: the estimate x (6) after ``interval`` s; inp = (y, tau, h,
    g1, g2, use_hysteresis); for n sections (chain constants c) x is 6n long, inp 9n + 3."""
    kind = _kind(OBSERVER, c)
    if method == 1:
        return _adaptive(kind, x, inp, interval, h_start, rtol, atol, max_step, c, series,
                         tab, stats)
    return _ros2_steps(kind, x, inp, interval, max_step, c, series, tab, stats)


# ------------------------------------------------------------------------ softarm bench
@_jit()
def rhs_loop(kind, x, inp, c, series, reps):
    """``reps`` right-hand sides of ``kind`` at x under inp (the benchmark's per-call cost,
    ``softarm bench --sections``; compiled on first use only); the last status."""
    sh, wk = _workspaces(kind, c)
    out = np.empty(x.shape[0])
    status = STATUS_OK
    for _ in range(reps):
        status = _rhs(kind, x, inp, c, series, sh, False, wk, out)
    return status
