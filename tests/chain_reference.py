"""An independent derivation of the n-section arm's dynamics, for the tests only.

Straight from MODEL.md's definitions, sharing nothing with the kernels but the one-section
backbone of ``softarm.kinematics`` (itself tested against the paper's lambda-form): the
world pose of every slice by chaining the sections' backbones, the kinetic energy as
Gauss-Legendre quadrature over the slices with the velocity Jacobians by complex step,
M as that energy's Hessian in qd, C from the Christoffel symbols of M (dM/dq by a
fourth-order central difference), G = dU/dq by complex step of the potential.
"""

from __future__ import annotations

import numpy as np

from softarm.dynamics import gauss_legendre
from softarm.kinematics import backbone
from softarm.sections import SectionedArm

COMPLEX_STEP = 1e-30


def world_poses(q, arm: SectionedArm, xi) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(Rw_k (len(xi), 3, 3), Pw_k (len(xi), 3))] of every section (complex q allowed)."""
    q = np.asarray(q)
    dtype = np.result_type(q, float)
    base_r, base_p = np.eye(3, dtype=dtype), np.zeros(3, dtype=dtype)
    poses = []
    for k, p in enumerate(arm.sections):
        qk = q[3 * k:3 * k + 3]
        R, P = backbone(qk, xi, p.L0, p.r)
        poses.append((base_r @ R, base_p + P @ base_r.T))
        R1, P1 = backbone(qk, 1.0, p.L0, p.r)
        base_p = base_p + base_r @ P1[0]
        base_r = base_r @ R1[0]
    return poses


def tip(q, arm: SectionedArm) -> np.ndarray:
    return world_poses(q, arm, np.array([1.0]))[-1][1][0]


def jacobians(q, arm: SectionedArm, xi) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(dRw_k/dq (3n, len(xi), 3, 3), dPw_k/dq (3n, len(xi), 3))] by complex step."""
    q = np.asarray(q, float)
    N = q.size
    out = [(np.empty((N, xi.size, 3, 3)), np.empty((N, xi.size, 3))) for _ in arm.sections]
    for j in range(N):
        dq = np.zeros(N, complex)
        dq[j] = 1j * COMPLEX_STEP
        for k, (R, P) in enumerate(world_poses(q + dq, arm, xi)):
            out[k][0][j] = R.imag / COMPLEX_STEP
            out[k][1][j] = P.imag / COMPLEX_STEP
    return out


def mass_matrix(q, arm: SectionedArm, nodes: int = 24) -> np.ndarray:
    """M_jl = sum_k int m_k dPw/dq_j . dPw/dq_l + Ixx_k T2(dRw/dq_j^T dRw/dq_l) dxi: the
    Hessian in qd of MODEL.md's kinetic energy."""
    xi, weight = gauss_legendre(nodes)
    M = 0.0
    for p, (dR, dP) in zip(arm.sections, jacobians(q, arm, xi)):
        translational = np.einsum("n,jna,lna->jl", weight, dP, dP)
        rr = np.einsum("jnab,lnac->jlnbc", dR, dR)
        rotational = np.einsum("n,jln->jl", weight, rr[..., 0, 0] + rr[..., 1, 1])
        M = M + p.m * translational + p.Ixx * rotational
    return M


def potential(q, arm: SectionedArm, nodes: int = 24):
    """U = sum_k m_k g0 int z(Pw_k) dxi (g0 = -g), complex q allowed."""
    xi, weight = gauss_legendre(nodes)
    return sum(-p.g * p.m * (weight @ P[:, 2]) for p, (_, P) in
               zip(arm.sections, world_poses(q, arm, xi)))


def gravity(q, arm: SectionedArm) -> np.ndarray:
    q = np.asarray(q, float)
    G = np.empty(q.size)
    for j in range(q.size):
        dq = np.zeros(q.size, complex)
        dq[j] = 1j * COMPLEX_STEP
        G[j] = potential(q + dq, arm).imag / COMPLEX_STEP
    return G


def mass_derivatives(q, arm: SectionedArm, step: float = 2e-5) -> np.ndarray:
    """dM/dq_i (3n, 3n, 3n) by the fourth-order central difference."""
    q = np.asarray(q, float)
    out = []
    for i in range(q.size):
        e = np.zeros(q.size)
        e[i] = step
        out.append((-mass_matrix(q + 2 * e, arm) + 8 * mass_matrix(q + e, arm)
                    - 8 * mass_matrix(q - e, arm) + mass_matrix(q - 2 * e, arm)) / (12 * step))
    return np.array(out)


def coriolis_matrix(q, qd, arm: SectionedArm, dM=None) -> np.ndarray:
    """C[k, j] = sum_i Gamma_ijk qd_i, Gamma_ijk = (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k)/2."""
    dM = mass_derivatives(q, arm) if dM is None else dM
    qd = np.asarray(qd, float)
    return 0.5 * (np.einsum("ikj,i->kj", dM, qd) + np.einsum("jki,i->kj", dM, qd)
                  - np.einsum("kij,i->kj", dM, qd))
