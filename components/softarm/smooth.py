"""Smooth kernels of the constant-curvature arc, written as entire functions of z = a**2.

Every trigonometric quotient that the arc geometry needs (sin a / a, (1 - cos a) / a**2, ...)
is an even, entire function of the angle a, hence an entire function of z = a**2. Writing them
in z makes the straight arm (a = 0) an ordinary point: no code path divides by the bending
angle (MODEL.md, "Geometry and coordinates").

Each kernel is evaluated by its Taylor series for |z| < 4, where the closed form loses digits
to cancellation, and by the closed form elsewhere. Both branches accept complex arguments so
that tests can differentiate the geometry by complex step. The scalar ``sinc1_cosc2`` (the
tip's hot path) uses closed forms without cancellation instead, and the series only near 0.

Kernels (a = sqrt(z)):

    sinc1(z) = sin(a) / a                     = 1 - z/6 + ...
    cosc2(z) = (1 - cos a) / a**2             = 1/2 - z/24 + ...
    sinc3(z) = (a - sin a) / a**3             = 1/6 - z/120 + ...
    cosc4(z) = (cos a - 1 + a**2/2) / a**4    = 1/24 - z/720 + ...

Their z-derivatives follow from identities that keep the straight arm regular:

    d sinc1/dz = (sinc3 - cosc2) / 2,     d cosc2/dz = cosc4 - sinc3 / 2.
"""

from __future__ import annotations

import math
from math import factorial

import numpy as np

#: Taylor terms used below |z| = 4: 4**n / (2n+1)! < 1e-18 for n = 13.
_SERIES_TERMS = 14
_SERIES_LIMIT = 4.0


def taylor_coefficients(kernel: str, terms: int) -> np.ndarray:
    """Taylor coefficients c_n of a kernel in z, so that kernel(z) = sum c_n z**n.

    kernel: one of "sinc1", "cosc2", "sinc3", "cosc4".
    """
    offset = {"sinc1": 1, "cosc2": 2, "sinc3": 3, "cosc4": 4}[kernel]
    n = np.arange(terms)
    # sin a / a = sum (-1)^n a^(2n) / (2n+1)!; the others are the same series shifted.
    return np.array([(-1.0) ** k / factorial(2 * k + offset) for k in n])


_COEFFS = {
    name: taylor_coefficients(name, _SERIES_TERMS)[::-1].copy()
    for name in ("sinc1", "cosc2", "sinc3", "cosc4")
}


#: Below this z the scalar path uses the series (six terms: z**6/13! < 1e-22 there).
_SCALAR_SERIES_LIMIT = 1e-2
_SCALAR_SINC1 = taylor_coefficients("sinc1", 6)[::-1].tolist()
_SCALAR_COSC2 = taylor_coefficients("cosc2", 6)[::-1].tolist()


def sinc1_cosc2(z: float) -> tuple[float, float]:
    """sinc1(z) and cosc2(z) for one real z >= 0 in plain floats (the tip's hot path).

    Away from the straight arm this uses closed forms that lose no digits at any angle:
    sin(a)/a, and (1 - cos a)/a**2 = (sin(a/2) / (a/2))**2 / 2, which has no cancellation.
    The series takes over only near z = 0, where a -> 0 would divide zero by zero.
    """
    if z < _SCALAR_SERIES_LIMIT:
        s = c = 0.0
        for a, b in zip(_SCALAR_SINC1, _SCALAR_COSC2):
            s = s * z + a
            c = c * z + b
        return s, c
    a = math.sqrt(z)
    half = 0.5 * a
    sinc_half = math.sin(half) / half
    return math.sin(a) / a, 0.5 * sinc_half * sinc_half


def _series(name: str, z: np.ndarray) -> np.ndarray:
    return np.polyval(_COEFFS[name], z)


def _split(z):
    """Series mask and a safe argument for the closed form (never 0 where the series is used)."""
    z = np.asarray(z)
    small = np.abs(z) < _SERIES_LIMIT
    z_closed = np.where(small, 1.0, z)
    return z, small, z_closed


def sinc1(z):
    """sin(a)/a with a = sqrt(z); smooth through z = 0."""
    z, small, zc = _split(z)
    a = np.sqrt(zc)
    return np.where(small, _series("sinc1", z), np.sin(a) / a)


def cosc2(z):
    """(1 - cos a)/a**2 with a = sqrt(z); smooth through z = 0."""
    z, small, zc = _split(z)
    return np.where(small, _series("cosc2", z), (1.0 - np.cos(np.sqrt(zc))) / zc)


def sinc3(z):
    """(a - sin a)/a**3 with a = sqrt(z); smooth through z = 0."""
    z, small, zc = _split(z)
    a = np.sqrt(zc)
    return np.where(small, _series("sinc3", z), (a - np.sin(a)) / (a * zc))


def cosc4(z):
    """(cos a - 1 + a**2/2)/a**4 with a = sqrt(z); smooth through z = 0."""
    z, small, zc = _split(z)
    return np.where(small, _series("cosc4", z), (np.cos(np.sqrt(zc)) - 1.0 + 0.5 * zc) / zc**2)


def dsinc1(z):
    """d sinc1 / dz."""
    return 0.5 * (sinc3(z) - cosc2(z))


def dcosc2(z):
    """d cosc2 / dz."""
    return cosc4(z) - 0.5 * sinc3(z)


_ATANC_POWERS = np.arange(40.0)
_ATANC_SERIES = np.zeros((3, 40))
_ATANC_SERIES[0] = (-1.0) ** _ATANC_POWERS / (2 * _ATANC_POWERS + 1)
_ATANC_SERIES[1, :-1] = (_ATANC_SERIES[0] * _ATANC_POWERS)[1:]
_ATANC_SERIES[2, :-2] = (_ATANC_SERIES[0] * _ATANC_POWERS * (_ATANC_POWERS - 1))[2:]


def atanc(tau):
    """atan(t)/t with t = sqrt(tau), tau >= 0, and its first two tau-derivatives.

    Used by the inverse kinematics, where tau = (rho/z)**2 of the tip. Returns (A, A', A'').
    The series (radius of convergence 1) is used for tau < 0.25; the closed forms
    A' = (1/(1+tau) - A)/(2 tau) and A'' = -(1/(1+tau)**2 + 3 A')/(2 tau) beyond.
    """
    if tau < 0.25:
        # rows: the series of A, A', A'' (each shifted to the power of tau it multiplies)
        value, d1, d2 = (_ATANC_SERIES @ np.power(tau, _ATANC_POWERS)).tolist()
        return value, d1, d2
    t = math.sqrt(tau)
    value = math.atan(t) / t
    d1 = (1.0 / (1.0 + tau) - value) / (2.0 * tau)
    d2 = -(1.0 / (1.0 + tau) ** 2 + 3.0 * d1) / (2.0 * tau)
    return value, d1, d2
