"""Stiff integrators for the plant and the observer: ROS34PW2 with error control, and ROS2.

Both are Rosenbrock-W methods: linearly implicit, with a matrix W that may be any
approximation of the Jacobian (here its stiff part: see ``plant`` and ``observer``) without
losing order, so no Newton iteration is needed and the cost of a step is fixed.

**ROS34PW2** (the default; Rang & Angermann, BIT 45 (2005) 761-787): four stages, order 3 as
a W-method, an embedded solution of order 2 for the error estimate, L-stable and stiffly
accurate. Written in Hairer & Wanner's transformed variables (Solving ODEs II, IV.7, eq.
7.25'), with S = (I - GAMMA_W h W)^-1,

    u_i = GAMMA_W h S (f(y + sum_j a_ij u_j) + sum_j (c_ij / h) u_j),   j < i
    y_new = y + sum_i m_i u_i,      err = sum_i e_i u_i  (y_new minus the embedded solution)

and :func:`advance_adaptive` controls the local error: a step is accepted when
``rms_i(err_i / (atol + rtol max(|y_i|, |y_new_i|))) <= 1``, else redone smaller; the next
step is ``0.9 err^(-1/3)`` times the last (within [0.2, 5]). Its state across calls is one
float, the proposed next step, which the FMUs keep in their FMU state.

**ROS2** (``METHOD_ROS2``; Verwer, Spee, Blom, Hundsdorfer, SIAM J. Sci. Comput. 20 (1999)
1456-1480): two stages, second order for any W, L-stable with the exact Jacobian, in fixed
substeps of at most ``max_step``; kept for the sampled-data checks of the stability analysis
(a fixed, linear one-step map) and for speed comparisons:

    (I - gamma h W) k1 = f(y_n)
    (I - gamma h W) k2 = f(y_n + h k1) - 2 k1
    y_{n+1} = y_n + h (3 k1 + k2) / 2,          gamma = 1 + 1/sqrt(2)

Everything works on plain floats: with six or nine states, numpy's per-call overhead would
cost more than the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)  # ROS2's gamma
ORDER = 2  # ROS2's order

#: ``method`` parameter values of the plant and observer FMUs.
METHOD_ROS34PW2 = 1
METHOD_ROS2 = 2
METHODS = {METHOD_ROS34PW2: "ROS34PW2, error-controlled (rtol, atol; max_step caps the step)",
           METHOD_ROS2: "ROS2, fixed substeps of at most max_step"}

#: Defaults of the error control (see the FMUs' rtol/atol): chosen so that tightening both
#: tenfold moves no study's steady RMS error by more than 0.5 % (tests/test_study_convergence.py),
#: and keeps open-loop trajectories within 1 um of a tight reference (tests/test_accuracy.py).
DEFAULT_RTOL = 1e-3
DEFAULT_ATOL = 1e-6
#: Work bound per call of :func:`advance_adaptive` (accepted + rejected tries): this many,
#: plus 20 per step at the cap (``interval / max_step``). A 1 ms call takes 1-15 tries;
#: a diverging loop would otherwise shrink its steps without end instead of being discarded.
MAX_TRIES_PER_CALL = 1000


class IntegrationError(RuntimeError):
    """The step produced a non-finite state."""


def ros2_step(
    f: Callable[[Sequence[float]], Sequence[float]],
    solve: Callable[[Sequence[float]], Sequence[float]],
    y: Sequence[float],
    h: float,
    f0: Sequence[float] | None = None,
) -> list[float]:
    """One ROS2 step of size h on a state of plain floats; ``solve(v)`` returns
    (I - GAMMA h W)^-1 v; ``f0`` is f(y) when the caller has it already."""
    k1 = solve(f(y) if f0 is None else f0)
    k2 = solve([a - 2.0 * b for a, b in zip(f([a + h * b for a, b in zip(y, k1)]), k1)])
    a1, a2 = 1.5 * h, 0.5 * h
    y_new = [a + a1 * b + a2 * c for a, b, c in zip(y, k1, k2)]
    # the sum is finite exactly when every entry is (short of overflow past 1e308)
    if not math.isfinite(sum(y_new)):
        raise IntegrationError(f"non-finite state after a step of {h} s")
    return y_new


def _ros34pw2_tableau():
    """(GAMMA_W, a, c, m, e) of ROS34PW2 in transformed variables, from the published
    coefficients alpha_ij, gamma_ij, b_i, b_hat_i (Rang & Angermann 2005):
    a = alpha Gamma^-1, c = diag(1/gamma) - Gamma^-1, m = b Gamma^-1, e = (b - b_hat) Gamma^-1.
    """
    gamma = 4.3586652150845900e-01
    alpha = [[0.0] * 4, [8.7173304301691801e-01, 0.0, 0.0, 0.0],
             [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
             [0.0, 0.0, 1.0, 0.0]]
    big_gamma = [[gamma, 0.0, 0.0, 0.0], [-8.7173304301691801e-01, gamma, 0.0, 0.0],
                 [-9.0338057013044082e-01, 5.4180672388095326e-02, gamma, 0.0],
                 [2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01,
                  gamma]]
    b = [2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00, gamma]
    b_hat = [3.7810903145819369e-01, -9.6042292212423178e-02, 5.0e-01,
             2.1793326075422950e-01]
    inv = [[0.0] * 4 for _ in range(4)]  # Gamma^-1 by forward substitution, column by column
    for col in range(4):
        for i in range(4):
            rhs = (1.0 if i == col else 0.0) - sum(big_gamma[i][k] * inv[k][col]
                                                   for k in range(i))
            inv[i][col] = rhs / big_gamma[i][i]
    a = [[sum(alpha[i][k] * inv[k][j] for k in range(4)) for j in range(4)] for i in range(4)]
    c = [[(1.0 / gamma if i == j else 0.0) - inv[i][j] for j in range(4)] for i in range(4)]
    m = [sum(b[k] * inv[k][j] for k in range(4)) for j in range(4)]
    e = [sum((b[k] - b_hat[k]) * inv[k][j] for k in range(4)) for j in range(4)]
    return gamma, a, c, m, e


GAMMA_W, _A, _C, _M, _E = _ros34pw2_tableau()
ORDER_W = 3  # ROS34PW2's order; its embedded solution has order 2


def ros34pw2_step(
    f: Callable[[Sequence[float]], Sequence[float]],
    solve: Callable[[Sequence[float]], Sequence[float]],
    y: Sequence[float],
    h: float,
    f0: Sequence[float] | None = None,
) -> tuple[list[float], list[float]]:
    """One ROS34PW2 step of size h: (y_new, err), err = y_new minus the embedded solution;
    ``solve(v)`` returns (I - GAMMA_W h W)^-1 v; ``f0`` is f(y) when the caller has it."""
    (_, _, _, _), (a21, _, _, _), (a31, a32, _, _), (a41, a42, a43, _) = _A
    (_, _, _, _), (c21, _, _, _), (c31, c32, _, _), (c41, c42, c43, _) = _C
    gh = GAMMA_W * h
    c21, c31, c32, c41, c42, c43 = (c21 / h, c31 / h, c32 / h, c41 / h, c42 / h, c43 / h)
    u1 = [gh * v for v in solve(f(y) if f0 is None else f0)]
    u2 = [gh * v for v in solve([fi + c21 * p for fi, p in zip(
        f([yi + a21 * p for yi, p in zip(y, u1)]), u1)])]
    u3 = [gh * v for v in solve([fi + c31 * p + c32 * q for fi, p, q in zip(
        f([yi + a31 * p + a32 * q for yi, p, q in zip(y, u1, u2)]), u1, u2)])]
    u4 = [gh * v for v in solve([fi + c41 * p + c42 * q + c43 * r for fi, p, q, r in zip(
        f([yi + a41 * p + a42 * q + a43 * r for yi, p, q, r in zip(y, u1, u2, u3)]),
        u1, u2, u3)])]
    m1, m2, m3, m4 = _M
    e1, e2, e3, e4 = _E
    y_new = [yi + m1 * p + m2 * q + m3 * r + m4 * s for yi, p, q, r, s in zip(y, u1, u2, u3, u4)]
    err = [e1 * p + e2 * q + e3 * r + e4 * s for p, q, r, s in zip(u1, u2, u3, u4)]
    return y_new, err


def error_norm(err: Sequence[float], y: Sequence[float], y_new: Sequence[float],
               rtol: float, atol: float) -> float:
    """RMS of err_i / (atol + rtol max(|y_i|, |y_new_i|)); <= 1 accepts a step.
    A non-finite error or state gives inf (the step is redone smaller)."""
    total = 0.0
    for e, a, b in zip(err, y, y_new):
        total += (e / (atol + rtol * max(abs(a), abs(b)))) ** 2
    value = math.sqrt(total / len(err))
    return value if math.isfinite(value) and math.isfinite(sum(y_new)) else math.inf


def advance_adaptive(
    step: Callable[[list[float], float], tuple[list[float], list[float]]],
    y: list[float],
    interval: float,
    h_start: float,
    rtol: float,
    atol: float,
    max_step: float,
    max_steps: int | None = None,
) -> tuple[list[float], float, int, int]:
    """Integrate over ``interval`` (s) with error control: (y, h_next, accepted, rejected).

    ``step(y, h)`` returns (y_new, err) (``ros34pw2_step`` on a model) and may raise for a
    trial state outside the model's domain, which counts as a rejection. Each try covers the
    rest of the interval in equal steps no longer than the proposal (no sliver at the end).

    ``h_next``, the controller's only state, is its proposal after the *first* accepted step
    of this call, for the first step of the next: each call starts where the inputs jumped
    (zero-order hold), and the step that suited the start of this interval suits the start
    of the next far better than the long steps at its smooth end (which would be rejected).
    Raises IntegrationError after ``max_steps`` tries (default: ``MAX_TRIES_PER_CALL`` plus
    20 per step at the cap) or when the step falls below 1e-14 s; a model error
    (RuntimeError) of the last try is re-raised as it is.
    """
    if max_steps is None:
        max_steps = MAX_TRIES_PER_CALL + 20 * substeps(interval, max_step)
    t, h_prop = 0.0, min(h_start, max_step)
    h_next = None
    accepted = rejected = 0
    last_exc: BaseException | None = None
    while True:
        remaining = interval - t
        if remaining <= 1e-12 * interval:
            return y, h_prop if h_next is None else h_next, accepted, rejected
        if accepted + rejected >= max_steps:
            raise IntegrationError(f"more than {max_steps} internal steps in one call of "
                                   f"{interval} s (the work bound per step)") from last_exc
        h = remaining / math.ceil(remaining / h_prop * (1 - 1e-12))
        try:
            y_new, err = step(y, h)
            norm = error_norm(err, y, y_new, rtol, atol)
        except (ArithmeticError, RuntimeError, ValueError) as exc:
            y_new, norm, last_exc = None, math.inf, exc
        if norm <= 1.0:
            t = interval if h >= remaining * (1 - 1e-12) else t + h
            y, accepted = y_new, accepted + 1
            factor = 5.0 if norm == 0.0 else min(5.0, max(0.2, 0.9 * norm ** (-1.0 / 3.0)))
            h_prop = min(max_step, h * factor)
            if h_next is None:
                h_next = h_prop
        else:
            rejected += 1
            factor = 0.25 if norm == math.inf else max(0.2, 0.9 * norm ** (-1.0 / 3.0))
            h_prop = h * min(factor, 0.9)
            if h_prop < 1e-14:
                if isinstance(last_exc, RuntimeError):  # the model's own error (L <= 0, ...)
                    raise last_exc
                why = f": {type(last_exc).__name__}: {last_exc}" if last_exc else ""
                raise IntegrationError(f"step size {h_prop:.3g} s too small at "
                                       f"{t:.9g} s into a call of {interval} s{why}"
                                       ) from last_exc


def inverse3_symmetric(a11: float, a12: float, a13: float, a22: float, a23: float,
                       a33: float) -> tuple[float, ...]:
    """Upper triangle (11, 12, 13, 22, 23, 33) of the inverse of a symmetric 3 x 3 matrix
    (adjugate / determinant): the W-matrices of the plant and the observer."""
    c11 = a22 * a33 - a23 * a23
    c12 = a13 * a23 - a12 * a33
    c13 = a12 * a23 - a13 * a22
    det = a11 * c11 + a12 * c12 + a13 * c13
    if det == 0 or not math.isfinite(det):
        raise IntegrationError(f"singular iteration matrix (det = {det})")
    inv = 1.0 / det
    return (c11 * inv, c12 * inv, c13 * inv, (a11 * a33 - a13 * a13) * inv,
            (a12 * a13 - a11 * a23) * inv, (a11 * a22 - a12 * a12) * inv)


def substeps(interval: float, max_step: float) -> int:
    """Number of equal substeps of at most ``max_step`` that cover ``interval``."""
    return max(1, math.ceil(interval / max_step * (1 - 1e-12)))
