"""The model of an arm of n sections (issue #19; MODEL.md, "Arms of several sections").

The chain kernels (softarm/chain_*_code.py, run plainly and compiled) against an independent
derivation (tests/chain_reference.py: quadrature of the chained energy, velocity Jacobians
by complex step, Christoffel symbols of that M): M, C qd, G, the inverse dynamics and the
tip, for 2 and 3 sections, equal and unequal, bent, straight and within 1e-9 of straight.
Then the structure (M symmetric positive definite, dM/dt - 2C skew-symmetric), energy
conservation over a whole trajectory, n = 1 against the one-section model to rounding,
the uniform-curvature rule and the refusals.
"""

import dis
import math
from pathlib import Path

import chain_reference as ref
import numpy as np
import pytest

from softarm import kernels
from softarm.dynamics import ArmDynamics
from softarm.integrator import IntegrationError
from softarm.kinematics import (
    inverse_kinematics_rates,
    inverse_kinematics_sections,
    tip_position,
)
from softarm.parameters import ArmParameters
from softarm.plant import SectionedArmModel
from softarm.sections import ChainDynamics, SectionedArm, outside_model

UNEQUAL = SectionedArm((ArmParameters(m=0.13, L0=0.15, r=0.0125),
                        ArmParameters(m=0.09, L0=0.12, r=0.010, Ixx=3e-6, K=[1500, 1600, 1700]),
                        ArmParameters(m=0.05, L0=0.10, r=0.008)))
ARMS = {"2 equal": SectionedArm.uniform(2), "3 equal": SectionedArm.uniform(3),
        "3 unequal": UNEQUAL}


@pytest.fixture(scope="module", params=["plain", "compiled"])
def module(request):
    """The chain kernels run plainly (the model without numba) and compiled."""
    if request.param == "plain":
        return kernels.plain()
    compiled, why = kernels.load()
    assert compiled is not None, why
    return compiled


def states(n: int, seed: int = 3):
    """(label, q, qd) of an arm of n sections: bent (bending up to ~1.2 rad per section),
    straight, and within 1e-9 m of straight."""
    rng = np.random.default_rng(seed)
    N = 3 * n
    yield "bent", rng.uniform(-0.02, 0.02, N), rng.uniform(-0.3, 0.3, N)
    yield "straight", np.zeros(N), rng.uniform(-0.3, 0.3, N)
    yield "near straight", np.full(N, 0.004) + 1e-9 * rng.standard_normal(N), \
        rng.uniform(-0.3, 0.3, N)


def relative(a, b) -> float:
    return float(np.abs(np.asarray(a) - b).max() / np.abs(b).max())


@pytest.mark.slow  # the reference's finite differences: seconds per state
@pytest.mark.parametrize("name", list(ARMS))
def test_terms_match_the_independent_derivation(module, name):
    arm = ARMS[name]
    dyn = ChainDynamics(arm, module)
    rng = np.random.default_rng(11)
    for label, q, qd in states(arm.n):
        M, bias, G, _, _ = dyn.terms(q, qd)
        M_ref = ref.mass_matrix(q, arm)
        dM = ref.mass_derivatives(q, arm)
        C_ref = ref.coriolis_matrix(q, qd, arm, dM)
        G_ref = ref.gravity(q, arm)
        v, a = rng.uniform(-0.3, 0.3, q.size), rng.uniform(-5, 5, q.size)
        errors = {
            "M": relative(M, M_ref),
            "G": relative(G, G_ref),
            # the finite-difference dM/dq of the reference limits these two to ~1e-12
            "C qd": relative(bias, C_ref @ qd),
            "M a + C v + G": relative(dyn.inverse_dynamics(q, qd, v, a),
                                      M_ref @ a + C_ref @ v + G_ref),
            "U": abs(dyn.potential_energy(q) - ref.potential(q, arm)) / abs(
                ref.potential(q, arm)),
            "tip": float(np.abs(dyn.tip(q) - ref.tip(q, arm)).max()) / arm.length,
        }
        bounds = {"M": 1e-14, "G": 1e-14, "C qd": 1e-10, "M a + C v + G": 1e-10, "U": 1e-14,
                  "tip": 1e-15}
        print(name, label, {k: f"{v:.1e}" for k, v in errors.items()})
        for term, error in errors.items():
            assert error <= bounds[term], (name, label, term, error)


@pytest.mark.parametrize("n", [2, 3])
def test_mass_matrix_is_symmetric_positive_definite(module, n):
    dyn = ChainDynamics(SectionedArm.uniform(n), module)
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(-0.03, 0.03, 3 * n)
        M = dyn.mass_matrix(q)
        assert np.abs(M - M.T).max() <= 1e-15 * np.abs(M).max()
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("n", [2, 3])
def test_mdot_minus_2c_is_skew_symmetric(module, n):
    """dM/dt - 2C with C(q, qd) the chain's own Christoffel form (columns C e_j from its
    inverse dynamics: M 0 + C(q, qd) e_j + G) and dM/dt by a fourth-order difference of its
    own M along qd."""
    dyn = ChainDynamics(SectionedArm.uniform(n), module)
    N = 3 * n
    rng = np.random.default_rng(9)
    q, qd = rng.uniform(-0.02, 0.02, N), rng.uniform(-0.3, 0.3, N)
    G = dyn.gravity(q)
    C = np.column_stack([dyn.inverse_dynamics(q, qd, e, np.zeros(N)) - G for e in np.eye(N)])
    h = 1e-5
    Mdot = (-dyn.mass_matrix(q + 2 * h * qd) + 8 * dyn.mass_matrix(q + h * qd)
            - 8 * dyn.mass_matrix(q - h * qd) + dyn.mass_matrix(q - 2 * h * qd)) / (12 * h)
    S = Mdot - 2 * C
    scale = np.abs(Mdot).max()
    print(n, "symmetric part", np.abs(S + S.T).max() / scale, "qd^T S qd", qd @ S @ qd)
    assert np.abs(S + S.T).max() <= 1e-8 * scale
    assert abs(qd @ S @ qd) <= 1e-8 * scale * (qd @ qd)
    assert np.abs(C @ qd - dyn.coriolis_force(q, qd)).max() <= 1e-12 * np.abs(C @ qd).max()


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 3])
def test_energy_is_conserved_without_damping_hysteresis_and_forces(n):
    """D = 0, H = 0, tau = 0 from a bent, moving start: T + U + q^T K q / 2 stays at its
    start over 0.5 s (integrated at rtol 1e-10; measured: 5.5e-10 of E0 for n = 2, 4.6e-10
    for n = 3). The opposite sign of G, or a missing Coriolis term, breaks this by orders of
    magnitude."""
    compiled, why = kernels.load()
    assert compiled is not None, why
    arm = SectionedArm.uniform(n, D=0.0, hysteresis=False)
    model = SectionedArmModel(arm, rtol=1e-10, atol=1e-13, max_step=1e-4, kernels=compiled)
    rng = np.random.default_rng(7)
    N = 3 * n
    x = model.initial_state(rng.uniform(-0.01, 0.01, N), rng.uniform(-0.2, 0.2, N))
    dyn = model.dynamics

    def energy(state):
        q, qd = state[:N], state[N:2 * N]
        return dyn.kinetic_energy(q, qd) + dyn.potential_energy(q) + 0.5 * q @ (arm.K * q)

    E0 = energy(x)
    assert dyn.kinetic_energy(x[:N], x[N:2 * N]) > 0.02 * E0  # it moves
    worst, h_next = 0.0, 1e-4
    for _ in range(500):
        h_next, _, _ = model.advance_array(x, np.zeros(N), 1e-3, h_next)
        worst = max(worst, abs(energy(x) - E0) / E0)
    print(n, f"max |E - E0| / E0 = {worst:.2e}")
    assert worst <= 1e-8


@pytest.mark.parametrize("q, qd", [
    ([0.01, -0.005, 0.02], [0.1, -0.2, 0.3]),
    ([0.0, 0.0, 0.0], [0.1, 0.2, -0.3]),
    ([-0.02, 0.03, 0.01], [0.0, 0.0, 0.0]),
    (np.full(3, 0.004) + 1e-9 * np.array([1.0, -2.0, 0.5]), [0.3, -0.1, 0.2]),
])
def test_one_section_is_the_one_section_model(module, q, qd):
    """At n = 1 the chain is softarm.dynamics to rounding (M, C qd, G, the inverse dynamics,
    the tip, the forward dynamics)."""
    p = ArmParameters()
    one, chain = ArmDynamics(p), ChainDynamics(SectionedArm((p,)), module)
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    M, bias, G, _, _ = chain.terms(q, qd)
    assert relative(M, one.mass_matrix(q)) <= 1e-15
    assert np.abs(bias - one.coriolis_force(q, qd)).max() <= 1e-15 * max(
        1.0, np.abs(one.coriolis_force(q, qd)).max())
    assert relative(G, one.gravity(q)) <= 1e-15
    v, a = np.array([0.2, -0.1, 0.05]), np.array([3.0, -1.0, 2.0])
    assert relative(chain.inverse_dynamics(q, qd, v, a),
                    np.array(one.inverse_dynamics(q.tolist(), qd.tolist(), v.tolist(),
                                                  a.tolist()))) <= 1e-14
    assert np.array_equal(chain.tip(q), tip_position(q, p.L0, p.r))  # the same floats
    plant = SectionedArmModel(SectionedArm((p,)), kernels=module if module.COMPILED else None)
    x, tau = np.concatenate([q, qd, [1.0, -2.0, 0.5]]), np.array([20.0, 5.0, 40.0])
    from softarm.plant import SoftArmModel

    assert relative(plant.derivative(x, tau), SoftArmModel(p).derivative(x, tau)) <= 1e-14


def test_kernel_files_use_only_names_defined_before_them():
    """The kernel files run in one namespace in kernels.SOURCES' order (ruff cannot see
    that): every global name a file reads is defined by it or a file before it, or is a
    builtin."""
    import builtins

    defined = set(dir(builtins)) | {"__name__", "__file__", "KERNEL_JIT", "KERNEL_CFUNC",
                                    "KERNEL_CARRAY", "KERNEL_HASH", "KERNEL_CACHE_DIR",
                                    "COMPILED"}
    for path in kernels.SOURCES:
        code = compile(path.read_text(), str(path), "exec")
        here = set()
        for obj in _code_objects(code):
            for ins in dis.get_instructions(obj):
                if ins.opname in ("STORE_NAME", "STORE_GLOBAL", "IMPORT_NAME"):
                    here.add(ins.argval.partition(".")[0])
        here |= {name for name in code.co_names if name in here}
        used = set()
        for obj in _code_objects(code):
            for ins in dis.get_instructions(obj):
                if ins.opname in ("LOAD_GLOBAL", "LOAD_NAME"):
                    used.add(ins.argval)
        missing = used - defined - here
        assert not missing, f"{Path(path).name} reads {sorted(missing)}, defined by no file " \
            "before it"
        defined |= here


def _code_objects(code):
    yield code
    for const in code.co_consts:
        if hasattr(const, "co_code"):
            yield from _code_objects(const)


# ------------------------------------------------------------------ uniform curvature
@pytest.mark.parametrize("arm", [SectionedArm.uniform(2), UNEQUAL], ids=["2 equal", "3 unequal"])
def test_uniform_curvature_puts_the_tip_on_the_target(arm):
    """The chained tip of q from the rule is the target, every section bends in one plane
    by its share L0_k / sum L0 of the angle, and the rates are the exact derivatives
    (against central differences along a path)."""
    dyn = ChainDynamics(arm, kernels.plain())
    L0, r = arm.per_section("L0"), arm.per_section("r")
    scale = arm.task_scale

    def path(t):
        return (scale * np.array([0.1 * math.sin(3 * t), 0.1 * math.cos(3 * t), 0.147]),
                scale * np.array([0.3 * math.cos(3 * t), -0.3 * math.sin(3 * t), 0.0]),
                scale * np.array([-0.9 * math.sin(3 * t), -0.9 * math.cos(3 * t), 0.0]))

    for t in (0.0, 0.37, 1.2):
        q, qd, qdd = inverse_kinematics_sections(*path(t), L0, r)
        assert np.abs(dyn.tip(q) - path(t)[0]).max() <= 1e-15 * arm.length * 10
        bend = []
        for k, p in enumerate(arm.sections):
            l1, l2, l3 = q[3 * k:3 * k + 3]
            u, w = (l2 + l3 - 2 * l1) / (3 * p.r), math.sqrt(3) * (l3 - l2) / (3 * p.r)
            bend.append((u, w, (p.L0 + (l1 + l2 + l3) / 3) / p.L0))
        for k, (u, w, ratio) in enumerate(bend):
            share = L0[k] / L0.sum()
            assert u / share == pytest.approx(bend[0][0] / (L0[0] / L0.sum()), rel=1e-12)
            assert w / share == pytest.approx(bend[0][1] / (L0[0] / L0.sum()), rel=1e-12)
            assert ratio == pytest.approx(bend[0][2], rel=1e-13)
        h = 1e-5
        q_p, q_m = (inverse_kinematics_sections(*path(t + s), L0, r)[0] for s in (h, -h))
        assert np.abs((q_p - q_m) / (2 * h) - qd).max() <= 1e-8 * np.abs(qd).max()
        qd_p, qd_m = (inverse_kinematics_sections(*path(t + s), L0, r)[1] for s in (h, -h))
        assert np.abs((qd_p - qd_m) / (2 * h) - qdd).max() <= 1e-7 * np.abs(qdd).max()


def test_uniform_curvature_at_one_section_is_the_one_section_inverse_kinematics():
    tip, rate, accel = [0.05, -0.07, 0.12], [0.2, 0.1, -0.05], [1.0, -2.0, 0.3]
    one = inverse_kinematics_rates(tip, rate, accel, 0.15, 0.0125)
    chain = inverse_kinematics_sections(tip, rate, accel, [0.15], [0.0125])
    for a, b in zip(one, chain):
        assert np.array_equal(a, b)  # the share is exactly 1: the same floats


# ------------------------------------------------------------------ refusals
def test_states_outside_the_model_name_the_section():
    arm = SectionedArm.uniform(2)
    q = np.zeros(6)
    q[3:6] = -0.3  # section 2: L = 0.15 - 0.3 < 0
    assert outside_model(arm, q) == "section 2: arc length L = -0.15 m must be > 0"
    q = np.zeros(6)
    q[0:3] = [0.06, -0.03, -0.03]  # section 1: u = -0.12/0.0375 = -3.2, phi = 4.8 rad
    assert outside_model(arm, q) == \
        "section 1: bending angle phi = 4.8 rad beyond the model's 4 rad"
    with pytest.raises(ValueError, match="^section 1: bending angle phi = 4.8 rad"):
        ChainDynamics(arm, kernels.plain()).mass_matrix(q)
    # section 2 pulled shut (1e4 N per actuator): the integrator says which section
    model = SectionedArmModel(arm)
    x = np.concatenate([[0, 0, 0, -0.12, -0.12, -0.12], np.zeros(12)])
    with pytest.raises(IntegrationError, match=r"^step size below 1e-14 s at 0\.000\d+ s "
                       r"into a call of 0\.001 s: section 2's arc length L = \S+ m shrinks "
                       r"at \S+ m/s \(the model needs L > 0\)$"):
        model.advance(x, np.r_[0, 0, 0, -1e4, -1e4, -1e4], 1e-3)


def test_a_sectioned_arm_refuses_sections_that_disagree():
    with pytest.raises(ValueError, match=r"^section 2: g = -9\.7 differs from section 1's "
                                         r"-9\.81 \(gravity is the arm's\)$"):
        SectionedArm((ArmParameters(), ArmParameters(g=-9.7)))
    with pytest.raises(ValueError, match="^section 3: hysteresis = False differs from "
                                         "section 1's True$"):
        SectionedArm((ArmParameters(), ArmParameters(), ArmParameters(hysteresis=False)))
    with pytest.raises(ValueError, match="^an arm needs at least one section$"):
        SectionedArm(())
    with pytest.raises(ValueError, match=r"^sections = 0 must be an integer >= 1$"):
        SectionedArm.uniform(0)
