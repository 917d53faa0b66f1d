"""What a JIT would buy: the plant's ROS2 step compiled by numba, against the Python model.

``softarm bench --jit`` (needs the ``jit`` extra: numba). Issue #6 asks, where a speed target
cannot be met with the core dependencies, for the dependency that would meet it *with its
measured gain*. This module measures it on the hottest kernel of the loop, the plant step
(which is also #2's ``plant_step`` target):

    jit_rhs_us            the right-hand side (M, C qd, G, Bouc-Wen, qdd) compiled, called
                          from Python (numba's dispatch included)
    jit_plant_step_us     one 1 ms ROS2 step of the plant compiled, called from Python
    jit_rhs_gain          rhs_us (Python model) / jit_rhs_us, measured side by side
    jit_plant_step_gain   SoftArmModel._ros2_step / jit_plant_step_us, side by side
    jit_compile_s         first-call compilation time of the kernels (paid per process, and
                          per FMU load unless the FMU's extraction folder is kept)
    jit_max_rel_error     largest difference of the compiled steps from
                          ``SoftArmModel._ros2_step`` over a 1 s trajectory of 1 ms steps,
                          each state component relative to its range over the trajectory
                          (the benchmark refuses to report a gain above 1e-12)

The kernels below are the plant's formulas written once more in numba's subset (arrays, no
Python objects): ``ArmDynamics._forward``/``_coriolis_arc``/``_mass_lists``,
``SoftArmModel._derivative``/``_w_solver``/``_ros2_step``, ``hysteresis.lane_*``. The copy
lives here, not in the model: it is a measurement, checked against the model on every run and
in ``tests/test_bench_tools.py``. Only the series path of the shape integrals (phi <= 4 rad)
is ported; the studies stay far inside it.
"""

from __future__ import annotations

import time

import numpy as np

from cosim.bench.suite import TAU, median_us
from softarm.integrator import GAMMA
from softarm.kinematics import SQRT3
from softarm.plant import SoftArmModel

#: the constants vector of the compiled kernels: (name, length) in order
_LAYOUT = (("L0", 1), ("r", 1), ("m", 1), ("Ixx", 1), ("mg", 1), ("K", 3), ("D", 3),
           ("alpha_h", 3), ("beta_h", 3), ("gamma_h", 3), ("hysteresis", 1), ("bend_diag", 1),
           ("bend_off", 1))
_OFFSET = dict(zip([n for n, _ in _LAYOUT], np.cumsum([0] + [k for _, k in _LAYOUT]).tolist()))
_L0, _R, _M, _IXX, _MG, _K, _D, _AL, _BE, _GA, _HYST, _BD, _BO = _OFFSET.values()


def constants(model: SoftArmModel) -> np.ndarray:
    """The model's parameters as one float vector for the compiled kernels (``_LAYOUT``)."""
    d, p = model.dynamics, model.params
    values = {"L0": d._L0, "r": d._r, "m": d._m, "Ixx": d._ixx, "mg": d._mg, "K": p.K,
              "D": p.D, "alpha_h": p.alpha_h, "beta_h": p.beta_h, "gamma_h": p.gamma_h,
              "hysteresis": 1.0 if p.hysteresis else 0.0, "bend_diag": d._bend_diag,
              "bend_off": d._bend_off}
    vector = np.concatenate([np.broadcast_to(np.asarray(values[n], float), (k,))
                             for n, k in _LAYOUT])
    return vector


def _kernels(njit):
    """The compiled kernels (numba's ``njit`` passed in, so importing this module does not
    need numba)."""

    @njit(cache=False)
    def shape_values(S, series):
        terms = series.shape[1]
        out = np.zeros(series.shape[0])
        power = 1.0
        for k in range(terms):
            for i in range(series.shape[0]):
                out[i] += series[i, k] * power
            power *= S
        return out

    @njit(cache=False)
    def derivative(y, tau, c, series, mass):
        """dy/dt into a new array; the mass matrix M into ``mass`` (3 x 3)."""
        q1, q2, q3, v1, v2, v3 = y[0], y[1], y[2], y[3], y[4], y[5]
        f = np.empty(3)
        hr = np.zeros(3)
        for i in range(3):
            f[i] = tau[i] - c[_D + i] * y[3 + i] - c[_K + i] * y[i]
            if c[_HYST] != 0.0:
                f[i] -= y[6 + i]
                v, h = y[3 + i], y[6 + i]
                hr[i] = v * (c[_AL + i] - c[_GA + i] * abs(h)) - c[_BE + i] * abs(v) * h
        r, m, ixx, mg = c[_R], c[_M], c[_IXX], c[_MG]
        L = c[_L0] + (q1 + q2 + q3) / 3.0
        u = (q2 + q3 - 2.0 * q1) / (3.0 * r)
        w = SQRT3 * (q3 - q2) / (3.0 * r)
        Ld = (v1 + v2 + v3) / 3.0
        ud = (v2 + v3 - 2.0 * v1) / (3.0 * r)
        wd = SQRT3 * (v3 - v2) / (3.0 * r)
        S = u * u + w * w
        sh = shape_values(S, series)
        e0, d0, av, cv, aw, cw, u0 = sh[0], sh[1], sh[2], sh[3], sh[4], sh[5], sh[6]
        e0p, d0p, avp, cvp, awp, cwp, u0_p = sh[7], sh[8], sh[9], sh[10], sh[11], sh[12], sh[13]
        mL = m * L
        mL2 = mL * L
        e, d = m * e0, mL * d0
        a, cc = mL2 * av + ixx * aw, mL2 * cv + ixx * cw
        # Coriolis vector (ArmDynamics._coriolis_arc)
        e_p, d_p = m * e0p, mL * d0p
        a_p, c_p = mL2 * avp + ixx * awp, mL2 * cvp + ixx * cwp
        beta = u * ud + w * wd
        bd2 = ud * ud + wd * wd  # |bdot|^2 (v2 in _coriolis_arc)
        n_L = 2 * e_p * beta * Ld + 2 * d_p * beta * beta + (d - mL * av) * bd2 \
            - mL * cv * beta * beta
        along_b = (m * d0 - e_p) * Ld * Ld + 2 * mL * cv * Ld * beta \
            + c_p * beta * beta + (cc - a_p) * bd2
        along_bd = 2 * mL * av * Ld + 2 * a_p * beta
        n_u = along_b * u + along_bd * ud
        n_w = along_b * w + along_bd * wd
        # ArmDynamics._forward
        grav_b = 2.0 * mg * L * u0_p
        r_L = f[0] + f[1] + f[2] - n_L + mg * u0
        r_u = r * (0.5 * (f[1] + f[2]) - f[0]) - n_u + grav_b * u
        r_w = r * SQRT3 / 2 * (f[2] - f[1]) - n_w + grav_b * w
        r_b = u * r_u + w * r_w
        a_cS = a + cc * S
        det = e * a_cS - d * d * S
        Ldd = (a_cS * r_L - d * r_b) / det
        b_bdd = (e * r_b - d * S * r_L) / det
        along = d * Ldd + cc * b_bdd
        udd = (r_u - along * u) / a
        wdd = (r_w - along * w) / a
        # ArmDynamics._mass_lists
        inv3r = 1.0 / (3.0 * r)
        g = np.array([-2.0 * u * inv3r, (u - SQRT3 * w) * inv3r, (u + SQRT3 * w) * inv3r])
        base, d3 = e / 9.0, d / 3.0
        for j in range(3):
            for k in range(3):
                bend = c[_BD] if j == k else c[_BO]
                mass[j, k] = base + a * bend + d3 * (g[j] + g[k]) + cc * g[j] * g[k]
        out = np.empty(9)
        out[0], out[1], out[2] = v1, v2, v3
        out[3] = Ldd - r * udd
        out[4] = Ldd + r * (0.5 * udd - SQRT3 / 2 * wdd)
        out[5] = Ldd + r * (0.5 * udd + SQRT3 / 2 * wdd)
        out[6], out[7], out[8] = hr[0], hr[1], hr[2]
        return out

    @njit(cache=False)
    def solve(rhs, mass, w_inv, n, s, gh, c):
        """(I - GAMMA h W)^-1 rhs (SoftArmModel._w_solver's solve)."""
        kv = np.zeros(3)
        b = np.empty(3)
        for j in range(3):
            b[j] = -gh * c[_K + j] * rhs[j] - gh * n[j] * rhs[6 + j]
            for k in range(3):
                b[j] += mass[j, k] * rhs[3 + k]
        for j in range(3):
            for k in range(3):
                kv[j] += w_inv[j, k] * b[k]
        out = np.empty(9)
        for j in range(3):
            out[j] = rhs[j] + gh * kv[j]
            out[3 + j] = kv[j]
            out[6 + j] = n[j] * rhs[6 + j] + gh * n[j] * s[j] * kv[j]
        return out

    @njit(cache=False)
    def ros2_step(y, tau, h, c, series):
        mass = np.empty((3, 3))
        f0 = derivative(y, tau, c, series, mass)
        gh = GAMMA * h
        n = np.ones(3)
        s = np.zeros(3)
        if c[_HYST] != 0.0:
            for i in range(3):
                v, hi = y[3 + i], y[6 + i]
                al, be, ga = c[_AL + i], c[_BE + i], c[_GA + i]
                qh = v * hi
                kk = ga + be if qh > 0 else (ga - be if qh < 0 else ga)
                s[i] = al - kk * abs(hi)
                sh = -v * kk if hi > 0 else (v * kk if hi < 0 else 0.0)
                if sh < 0.0:
                    n[i] = 1.0 / (1.0 - gh * sh)
        W = mass.copy()
        for i in range(3):
            W[i, i] += gh * c[_D + i] + gh * gh * (c[_K + i] + s[i] * n[i])
        w_inv = np.linalg.inv(W)
        k1 = solve(f0, mass, w_inv, n, s, gh, c)
        f1 = derivative(y + h * k1, tau, c, series, np.empty((3, 3)))
        k2 = solve(f1 - 2.0 * k1, mass, w_inv, n, s, gh, c)
        return y + (1.5 * h) * k1 + (0.5 * h) * k2

    return derivative, ros2_step


def compiled_kernels():
    """(derivative, ros2_step) compiled by numba; ImportError without numba."""
    import numba

    return _kernels(numba.njit)


def _inputs(model: SoftArmModel, tau):
    """(constants, series, tau as floats, tau as an array, initial state) of the kernels."""
    tau_list = [float(t) for t in tau]
    return (constants(model), model.dynamics._series, tau_list, np.array(tau_list),
            model.initial_state())


def departure(ros2_step, model: SoftArmModel, tau=TAU, steps: int = 1000,
              h: float = 1e-3) -> float:
    """Largest difference of ``ros2_step``'s trajectory from ``model._ros2_step``'s over
    ``steps`` steps of h from the model's initial state, each state component relative to
    its range over the trajectory (velocities and hysteresis forces cross zero)."""
    c, series, tau_list, tau_array, y0 = _inputs(model, tau)
    y_py, y_jit, py_rows, jit_rows = y0.tolist(), y0.copy(), [], []
    for _ in range(steps):
        y_py = model._ros2_step(y_py, tau_list, h)
        y_jit = ros2_step(y_jit, tau_array, h, c, series)
        py_rows.append(y_py)
        jit_rows.append(y_jit)
    py_rows, jit_rows = np.array(py_rows), np.array(jit_rows)
    scale = np.abs(py_rows).max(axis=0)
    scale[scale == 0] = 1.0  # hysteresis off: h stays 0 in both
    return float((np.abs(jit_rows - py_rows).max(axis=0) / scale).max())


def bench_jit(calls: int = 2000, repeats: int = 7, tau=TAU) -> dict:
    """The JIT figures (module doc). Raises ImportError without numba and RuntimeError when
    the compiled step departs from the model by more than 1e-12."""
    import numba

    model = SoftArmModel()
    c, series, tau_list, tau_array, y0 = _inputs(model, tau)
    start = time.perf_counter()
    derivative, ros2_step = compiled_kernels()
    ros2_step(y0, tau_array, 1e-3, c, series)
    derivative(y0, tau_array, c, series, np.empty((3, 3)))
    compile_s = time.perf_counter() - start
    worst = departure(ros2_step, model, tau)
    if not worst <= 1e-12:
        raise RuntimeError(f"the compiled plant step departs from SoftArmModel by {worst:.3g} "
                           "relative: its gain would not be the model's")

    x_list = y0.tolist()
    mass = np.empty((3, 3))
    rhs_py = median_us(lambda: model._derivative(x_list, tau_list), calls, repeats)
    rhs_jit = median_us(lambda: derivative(y0, tau_array, c, series, mass), calls, repeats)
    step_py = median_us(lambda: model._ros2_step(x_list, tau_list, 1e-3), calls, repeats)
    step_jit = median_us(lambda: ros2_step(y0, tau_array, 1e-3, c, series), calls, repeats)
    return {
        "jit_numba_version": numba.__version__,
        "jit_rhs_us": rhs_jit,
        "jit_rhs_gain": rhs_py / rhs_jit,
        "jit_plant_step_us": step_jit,
        "jit_plant_step_python_us": step_py,
        "jit_plant_step_gain": step_py / step_jit,
        "jit_compile_s": compile_s,
        "jit_max_rel_error": worst,
    }


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True
