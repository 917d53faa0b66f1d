"""The control laws' compiled entry points in numba's subset, for any number of actuators.

Run by ``softarm.kernels`` after kernel_code and the chain files, in their namespace:
``controllers``' PD+FL, passivity and adaptation laws on N = 3n actuators, over the
one-section inverse dynamics (kernel_code._inverse_dynamics) or the chain's
(chain_dynamics_code.chain_inverse_dynamics), told apart by the constants vector.
"""

import numpy as np


@_jit(inline=True)
def _saturate(tau, lo, hi, out):
    """np.minimum(np.maximum(tau, lo), hi) (NaN passes through, as in numpy)."""
    for i in range(tau.shape[0]):
        x = tau[i]
        if x == x:
            x = lo[i] if x < lo[i] else x
            x = hi[i] if x > hi[i] else x
        out[i] = x


@_jit(inline=True)
def _actuator_constant(c, offset, i):
    """Actuator i's entry of a per-actuator constant (K_, D_, ...) in the one-section
    constants or the chain's (chain_kinematics_code: CH, then NC per section)."""
    if c.shape[0] == NC:
        return c[offset + i]
    return c[CH + NC * (i // 3) + offset + i % 3]


@_jit(inline=True)
def _law_dynamics(q, qd, v, a, with_v, c, series, tau):
    """M a + C(q, qd) v + G into tau: the one-section kernel, or the chain's."""
    if c.shape[0] == NC:
        return _inverse_dynamics(q, qd, v, a, with_v, c, series, np.empty(14), tau)
    work = np.empty(chain_work_size(chain_sections(c)))
    return chain_inverse_dynamics(q, qd, v, a, with_v, c, series, work, tau)


_FORCE = "int64(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], " \
    "float64[::1], float64[::1], float64[::1], float64[::1], float64[:, ::1], float64[::1])"


@_jit(_FORCE)
def pdfl_force(q_d, qd_d, qdd_d, q, qd, h, gains, sat, c, series, out):
    """PDFLController.force for N = 3n actuators: gains = (Kp[N], Kd[N],
    hysteresis_compensation), sat = (tau_min[N], tau_max[N]); the saturated tau into out."""
    N = q.shape[0]
    a = np.empty(N)
    tau = np.empty(N)
    for i in range(N):
        a[i] = qdd_d[i] - gains[N + i] * (qd[i] - qd_d[i]) - gains[i] * (q[i] - q_d[i])
    status = _law_dynamics(q, qd, qd, a, False, c, series, tau)
    if status != STATUS_OK:
        return status
    for i in range(N):
        tau[i] = tau[i] + _actuator_constant(c, D_, i) * qd[i] + \
            _actuator_constant(c, K_, i) * q[i]
        if gains[2 * N] != 0.0:
            tau[i] = tau[i] + h[i]
    _saturate(tau, sat[0:N], sat[N:2 * N], out)
    return STATUS_OK


@_jit(_FORCE)
def passivity_force(q_d, qd_d, qdd_d, q, qd, theta, gains, sat, c, series, out):
    """AdaptivePassivityController.force for N actuators: gains = (Lambda[N], K_G[N]),
    theta = theta_hat (2N)."""
    N = q.shape[0]
    v = np.empty(N)
    a = np.empty(N)
    tau = np.empty(N)
    for i in range(N):
        v[i] = qd_d[i] - gains[i] * (q[i] - q_d[i])
        a[i] = qdd_d[i] - gains[i] * (qd[i] - qd_d[i])
    status = _law_dynamics(q, qd, v, a, True, c, series, tau)
    if status != STATUS_OK:
        return status
    for i in range(N):
        tau[i] = tau[i] + theta[i] * q[i] + theta[N + i] * v[i] - gains[N + i] * (qd[i] - v[i])
    _saturate(tau, sat[0:N], sat[N:2 * N], out)
    return STATUS_OK


@_jit("void(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
      "float64[::1], float64[::1], float64[::1], float64[::1])")
def adaptive_advance(theta, q_d, qd_d, q, qd, gains, decay, gain, leak):
    """AdaptivePassivityController.advance for N actuators, theta (2N) updated in place:
    gains = (Lambda[N], gamma[N]); decay, gain and leak (sigma theta_leak) per estimate
    (``_leak_factors``)."""
    N = q.shape[0]
    drive = np.empty(2 * N)
    for i in range(N):
        v = qd_d[i] - gains[i] * (q[i] - q_d[i])
        r = qd[i] - v
        drive[i] = -(gains[N + i] * q[i] * r)
        drive[N + i] = -(gains[N + i] * v * r)
    for i in range(2 * N):
        theta[i] = decay[i] * theta[i] + gain[i] * (drive[i] + leak[i])
