"""Arms of several sections (MODEL.md, "Arms of several sections"): their parameters, the
arguments of the n-section kernels, and the model's terms.

The physics is written once, in numba's subset: ``chain_kinematics_code.py`` (chaining the
sections' poses, carrying velocities and accelerations up the arm) and
``chain_dynamics_code.py`` (each section's energy as shape integrals, recursive Newton-Euler
for C qd + G, the composite-body algorithm for M, the plant's and observer's right-hand
sides). ``softarm.kernels`` compiles them with numba, or runs them plainly without it; this
module turns parameters into their arguments and offers the terms as numpy arrays
(``ChainDynamics``, in the spirit of jsrm's ``dynamical_matrices``).

Sections are numbered k = 1 .. n from the base in the docs and FMU variables (``L0[k]``),
0 .. n-1 in code; q = [q_1; ...; q_n] with q_k = (l_k1, l_k2, l_k3) (m).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from . import kernels, smooth
from .dynamics import _SERIES_KEPT, SERIES_MAX_PHI, SHAPE_INTEGRANDS, ArmDynamics
from .kinematics import inverse_kinematics_sections
from .parameters import INITIAL_TIP, ArmParameters

#: the paper's arm length (m): the task of n sections is the paper's scaled by
#: sum L0_k / PAPER_LENGTH (MODEL.md)
PAPER_LENGTH = 0.15

#: The shape integrals that couple a section to the one it stands on (chain_dynamics_code's
#: module doc), as dynamics.SHAPE_INTEGRANDS: (coefficient, power of xi, power of S, kernels)
COUPLING_INTEGRANDS: dict[str, list[tuple[float, int, int, tuple[str, ...]]]] = {
    # the first moment int P dxi = L (c1 b, u0)
    "c1": [(1, 2, 0, ("cosc2",))],
    # int P_h P_z dxi = L^2 s2 b; also int t_h t_z
    "s2": [(1, 3, 0, ("cosc2", "sinc1"))],
    # int P x Pdot dxi: int xi^5 (cosc2 sinc1' - cosc2' sinc1)
    "chi": [(1, 5, 0, ("cosc2", "dsinc1")), (-1, 5, 0, ("dcosc2", "sinc1"))],
    # the slices' mean angular velocity relative to the base
    "nu3": [(1, 3, 0, ("sinc3",))],
}
#: the tip kernels (chain_kinematics_code's H_SINC1 ... H_COSC2PP): kernel, derivative order
TIP_KERNELS = (("sinc1", 0), ("cosc2", 0), ("sinc3", 0), ("sinc1", 1), ("cosc2", 1),
               ("sinc3", 1), ("sinc1", 2), ("cosc2", 2))


@dataclass(frozen=True)
class SectionedArm:
    """The parameters of an arm of n sections, section 1 at the base.

    Each section is an :class:`ArmParameters` (its own L0, r, m, Ixx, K, D and Bouc-Wen
    constants per actuator); gravity ``g`` and whether hysteresis acts are the arm's, so
    the sections must agree on them.
    """

    sections: tuple[ArmParameters, ...]

    def __post_init__(self) -> None:
        sections = tuple(self.sections)
        if not sections:
            raise ValueError("an arm needs at least one section")
        object.__setattr__(self, "sections", sections)
        first = sections[0]
        for k, p in enumerate(sections[1:], start=2):
            if p.g != first.g:
                raise ValueError(f"section {k}: g = {p.g} differs from section 1's {first.g} "
                                 "(gravity is the arm's)")
            if p.hysteresis != first.hysteresis:
                raise ValueError(f"section {k}: hysteresis = {p.hysteresis} differs from "
                                 f"section 1's {first.hysteresis}")

    @classmethod
    def uniform(cls, n: int, **parameters) -> SectionedArm:
        """n equal sections, each ``ArmParameters(**parameters)`` (default: the paper's)."""
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"sections = {n!r} must be an integer >= 1")
        return cls((ArmParameters(**parameters),) * n)

    @property
    def n(self) -> int:
        return len(self.sections)

    def per_section(self, name: str) -> np.ndarray:
        """A per-section parameter (L0, r, m, Ixx) as an array of n."""
        return np.array([getattr(p, name) for p in self.sections], dtype=float)

    def per_actuator(self, name: str) -> np.ndarray:
        """A per-actuator parameter (K, D, alpha_h, beta_h, gamma_h) as an array of 3n."""
        return np.concatenate([getattr(p, name) for p in self.sections])

    @property
    def g(self) -> float:
        return self.sections[0].g

    @property
    def hysteresis(self) -> bool:
        return bool(self.sections[0].hysteresis)

    @property
    def length(self) -> float:
        """The unextended length sum_k L0_k (m)."""
        return float(sum(p.L0 for p in self.sections))

    @property
    def K(self) -> np.ndarray:
        """Stiffness per actuator (3n), N/m."""
        return self.per_actuator("K")

    @property
    def D(self) -> np.ndarray:
        """Damping per actuator (3n), N s/m."""
        return self.per_actuator("D")

    @property
    def task_scale(self) -> float:
        """lambda = sum_k L0_k / 0.15 m: the paper's task scaled to this arm (MODEL.md)."""
        return self.length / PAPER_LENGTH

    def initial_tip(self) -> np.ndarray:
        """The paper's initial tip scaled by ``task_scale`` (m)."""
        return self.task_scale * np.asarray(INITIAL_TIP)

    def initial_q(self) -> np.ndarray:
        """q0 (3n, m): at rest with the tip at ``initial_tip``, by the uniform-curvature
        rule (kinematics.inverse_kinematics_sections)."""
        zero = np.zeros(3)
        return inverse_kinematics_sections(self.initial_tip(), zero, zero,
                                           self.per_section("L0"), self.per_section("r"))[0]


def chain_constants(arm: SectionedArm) -> np.ndarray:
    """The chain kernels' constants: (n, g, 0, 0), then each section's one-section
    constants (``kernels.constants``)."""
    blocks = [kernels.constants(p, ArmDynamics(p)) for p in arm.sections]
    return np.concatenate([[float(arm.n), float(arm.g), 0.0, 0.0], *blocks])


@functools.cache
def chain_series() -> np.ndarray:
    """The chain kernels' series matrix (26 x 33, read-only), by powers of S: entry [k, i]
    is the coefficient of S**k in row i of chain_kinematics_code's H_* layout (32 rows),
    entry [k, 32] the largest magnitude of those (the truncation bound). Stored this way
    the rows' Horner chains at one power are contiguous: the kernels vectorize over them."""
    from .dynamics import _shape_series

    terms = _SERIES_KEPT
    values = _shape_series(integrands=SHAPE_INTEGRANDS)[:, :terms]
    coupling = _shape_series(integrands=COUPLING_INTEGRANDS)[:, :terms]
    c1, s2, chi, nu3 = coupling
    u0 = values[list(SHAPE_INTEGRANDS).index("u0")]
    rows = [*values, *(_derivative(v) for v in values), c1, _derivative(c1), s2, chi, nu3,
            _derivative(s2), _derivative(chi), _derivative(nu3), _derivative(c1, 2),
            _derivative(u0, 2)]
    for name, order in TIP_KERNELS:
        rows.append(_derivative(smooth.taylor_coefficients(name, terms + 2), order)[:terms])
    matrix = np.array(rows)
    matrix = np.ascontiguousarray(np.vstack([matrix, np.abs(matrix).max(axis=0)]).T)
    matrix.flags.writeable = False
    return matrix


def _derivative(coefficients: np.ndarray, order: int = 1) -> np.ndarray:
    """The coefficients of the ``order``-th derivative of a polynomial (same length)."""
    c = np.array(coefficients, dtype=float)
    for _ in range(order):
        c = np.append(c[1:] * np.arange(1, c.size), 0.0)
    return c


class ChainDynamics:
    """The terms of ``M qdd + C qd + D qd + K q + G + H = tau`` for an arm of n sections.

    Methods take q (m) and qd (m/s) of length 3n and return SI values (M in kg, forces in
    N, energies in J). ``kernels``: a module of ``softarm.kernels`` (compiled or plain;
    default ``load_or_plain()``).
    """

    def __init__(self, arm: SectionedArm, kernels_module=None) -> None:
        self.arm = self.params = arm
        self.kernels = kernels_module or kernels.load_or_plain()[0]
        self.constants = chain_constants(arm)
        self.series = np.array(chain_series())  # writable: the kernels take float64[:, ::1]
        N = 3 * arm.n
        self.size = N
        self._work = np.empty(int(self.kernels.chain_work_size(arm.n)))

    def _vector(self, x, name: str) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.size,):
            raise ValueError(f"{name} has shape {x.shape}, expected ({self.size},) for "
                             f"{self.arm.n} sections")
        return x

    def _check(self, status: int, q) -> None:
        if status:
            raise ValueError(outside_model(self.arm, q))

    def terms(self, q, qd) -> tuple[np.ndarray, ...]:
        """(M, C qd, G, K, D) at (q, qd)."""
        q, qd = self._vector(q, "q"), self._vector(qd, "qd")
        N = self.size
        M, bias, G = np.empty(N * N), np.empty(N), np.empty(N)
        self._check(self.kernels.chain_terms(q, qd, self.constants, self.series, self._work,
                                             M, bias, G), q)
        return (M.reshape(N, N), bias, G, np.diag(self.arm.per_actuator("K")),
                np.diag(self.arm.per_actuator("D")))

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) (kg), symmetric positive definite."""
        return self.terms(q, np.zeros(self.size))[0]

    def coriolis_force(self, q, qd) -> np.ndarray:
        """C(q, qd) qd (N)."""
        return self.terms(q, qd)[1]

    def gravity(self, q) -> np.ndarray:
        """G(q) = dU/dq (N)."""
        return self.terms(q, np.zeros(self.size))[2]

    def inverse_dynamics(self, q, qd, v, a) -> np.ndarray:
        """M(q) a + C(q, qd) v + G(q) (N); v None means qd."""
        q, qd, a = self._vector(q, "q"), self._vector(qd, "qd"), self._vector(a, "a")
        with_v = v is not None
        v = self._vector(v, "v") if with_v else qd
        out = np.empty(self.size)
        self._check(self.kernels.chain_inverse_dynamics(q, qd, v, a, with_v, self.constants,
                                                        self.series, self._work, out), q)
        return out

    def potential_energy(self, q) -> float:
        """Gravitational potential U (J); the elastic q^T K q / 2 comes on top."""
        q = self._vector(q, "q")
        U = float(self.kernels.chain_potential(q, self.constants, self.series))
        if math.isnan(U):
            raise ValueError(outside_model(self.arm, q))
        return U

    def kinetic_energy(self, q, qd) -> float:
        """T = qd^T M qd / 2 (J)."""
        qd = self._vector(qd, "qd")
        return 0.5 * float(qd @ self.mass_matrix(q) @ qd)

    def tip(self, q) -> np.ndarray:
        """The tip of section n (m)."""
        q = self._vector(q, "q")
        out = np.empty(3)
        self._check(self.kernels.chain_tip(q, self.constants, out), q)
        return out

    def backbone(self, q, xi) -> tuple[np.ndarray, np.ndarray]:
        """World positions (n, len(xi), 3) (m) and rotations (n, len(xi), 3, 3) of the slices
        ``xi`` (in [0, 1]) of every section."""
        q = self._vector(q, "q")
        xi = np.ascontiguousarray(np.atleast_1d(xi), dtype=float)
        positions = np.empty((self.arm.n, xi.size, 3))
        rotations = np.empty((self.arm.n, xi.size, 9))
        self._check(self.kernels.chain_backbone(q, self.constants, xi, positions, rotations), q)
        return positions, rotations.reshape(self.arm.n, xi.size, 3, 3)


def outside_model(arm: SectionedArm, q, strict: bool = False) -> str:
    """Why the kernels refuse q: the first section whose arc length is not positive or
    whose bending angle is beyond the model's range (the shape series' 4 rad); when both
    hold, "" if ``strict``, else that the mass matrix is not positive definite."""
    q = np.asarray(q, float)
    for k, p in enumerate(arm.sections):
        l1, l2, l3 = q[3 * k:3 * k + 3]
        L = p.L0 + (l1 + l2 + l3) / 3.0
        u = (l2 + l3 - 2.0 * l1) / (3.0 * p.r)
        w = math.sqrt(3.0) * (l3 - l2) / (3.0 * p.r)
        if not L > 0:
            return f"section {k + 1}: arc length L = {L} m must be > 0"
        phi = math.hypot(u, w)
        if not phi <= SERIES_MAX_PHI:
            return (f"section {k + 1}: bending angle phi = {phi:.6g} rad beyond the model's "
                    f"{SERIES_MAX_PHI:g} rad")
    return "" if strict else "the mass matrix is not positive definite (outside the model)"


__all__ = ["SectionedArm", "ChainDynamics", "chain_constants", "chain_series", "outside_model",
           "COUPLING_INTEGRANDS"]
