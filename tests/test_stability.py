"""Linear stability analysis (cosim.analysis.stability, cosim.analysis.linear_blocks): the analytic
poles, the
sampled-data step limit against the real co-simulation, and the FMU-level linearisation; arms
of two and three sections (MODEL.md's measurements of the open-loop plant, the issue's pair)."""

import json
import math
import re

import control
import numpy as np
import pytest
import scipy.linalg

from cosim.analysis import stability
from cosim.analysis.linear_blocks import (
    FROZEN,
    LOADING,
    UNLOADING,
    branch_rate,
    name_map,
    pc_name,
)
from cosim.analysis.stability import (
    INTEGRATOR,
    ORDERINGS,
    analyse,
    analyse_ssp,
    analyse_system,
    analysis_system,
    channel_loop,
    channel_margins,
    pc_connections,
    plant_at_rest,
    zoh,
)
from cosim.analysis.stability_checks import fmu_check, hold_run_system, run_check
from cosim.analysis.stability_report import margin_row
from cosim.cli import main
from cosim.runtime.master import Master
from cosim.runtime.ssp import write_ssp
from cosim.studies import scenarios
from softarm.controllers import KinematicController, Reference
from softarm.dynamics import ArmDynamics
from softarm.hysteresis import bouc_wen_rate
from softarm.integrator import METHOD_ROS2
from softarm.parameters import ArmParameters
from softarm.plant import SoftArmModel
from softarm.sections import ChainDynamics, SectionedArm

PAIRS = [(n, c) for n in sorted(scenarios.STUDIES) for c in scenarios.STUDIES[n].controllers]


@pytest.fixture(scope="module")
def study1():
    return {c: analyse(1, c) for c in ("kinematic", "pdfl", "passivity")}


def block(a, name):
    return next(b for b in a.blocks if b.name == name)


# ---------------------------------------------------------------------------- one source
@pytest.mark.slow
def test_signal_names_map_one_to_one():
    assert pc_name("q[1]") == "q_1"
    assert pc_name("theta_hat[6]") == "theta_hat_6"
    assert pc_name("hold") == "hold"
    with pytest.raises(ValueError, match="both map"):
        name_map(["q[1]", "q_1"], "test")
    for n, c in PAIRS:
        system = scenarios.system(n, c)
        specs = pc_connections(system)
        assert len(specs) == len(system.connections)
        assert len({tuple(s) for s in specs}) == len(specs)


@pytest.mark.parametrize("step", [1e-4, 1e-3, 1e-2])
@pytest.mark.slow
def test_zoh_through_python_control_gives_the_matrix_exponential(study1, step):
    """``zoh`` (python-control's ``sample``) gives the A and B of the hand-written ZOH it
    replaced, exp([[A, B], [0, 0]] h), to 1e-12, on every block of the loop (the plant, the
    trajectory generator, the controller without states); C, D and the names are kept."""
    a = study1["pdfl"]
    for name, lin in a.block_linear.items():
        n, m = lin.nstates, lin.ninputs
        E = scipy.linalg.expm(np.block([[lin.A, lin.B], [np.zeros((m, n + m))]]) * step)
        d = zoh(lin, step)
        np.testing.assert_allclose(d.A, E[:n, :n], rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(d.B, E[:n, n:], rtol=0, atol=1e-12, err_msg=name)
        assert np.array_equal(d.C, lin.C) and np.array_equal(d.D, lin.D)
        assert (d.dt, d.name, d.state_labels, d.input_labels, d.output_labels) == (
            step, lin.name, lin.state_labels, lin.input_labels, lin.output_labels)
    assert sorted(b.nstates for b in a.block_linear.values())[0] == 0  # a static block too
    plant = a.block_linear[a.plant]  # a map far from the identity: the check can fail
    assert np.abs(zoh(plant, step).A - np.eye(plant.nstates)).max() > 1e3 * 1e-12


@pytest.mark.slow
def test_interconnect_wiring_is_the_systems_connections(study1):
    a = study1["kinematic"]
    # one entry of interconnect's connection map per system connection, nothing else
    assert np.count_nonzero(a.closed_loop.connect_map) == len(a.system.connections)
    a4 = analyse(4, "passivity")
    assert np.count_nonzero(a4.closed_loop.connect_map) == len(a4.system.connections)


def test_blocks_run_the_model_code(study1):
    a = study1["kinematic"]
    rng = np.random.default_rng(3)
    x = np.concatenate([a.q_star + 1e-3 * rng.standard_normal(3), rng.standard_normal(3)])
    tau = a.tau_star + rng.standard_normal(3)
    plant = block(a, "plant").system
    model = SoftArmModel(ArmParameters(hysteresis=False))
    assert np.allclose(plant._rhs(0.0, x, tau), model.derivative(np.r_[x, 0, 0, 0], tau)[:6],
                       rtol=1e-14, atol=0)
    ctrl = block(a, "controller")
    u = np.zeros(len(ctrl.inputs))
    ref = a.block_inputs["controller"][:9]
    u[:9], u[9:12], u[12:15] = ref, x[:3], x[3:]
    law = KinematicController(K_kin=1e5)
    expected = law.force(Reference(ref[:3], ref[3:6], ref[6:9]), x[:3], x[3:])
    assert np.allclose(ctrl.system._out(0.0, [], u), expected, rtol=1e-14)


@pytest.mark.parametrize("sigma", [0.0, 10.0])
def test_adaptive_rate_is_the_adaptation_law(sigma):
    """theta_hat' recovered from the FMU step equals -gamma Y^T r - sigma theta (re-typed here
    only, as an independent check)."""
    system = analysis_system(2, "adaptive")
    system.component("controller").parameters.update({f"sigma[{i}]": sigma for i in (1, 2, 3)})
    a = analyse_system(system)
    b = block(a, "controller")
    law = b.slave.controller
    rng = np.random.default_rng(1)
    u = a.block_inputs["controller"] + 1e-3 * rng.standard_normal(len(b.inputs))
    theta = a.block_states["controller"] + 10 * rng.standard_normal(6)
    rate = b.system._rhs(0.0, theta, u)
    q, qd = u[9:12], u[12:15]
    v, _, r = law.errors(Reference(u[:3], u[3:6], u[6:9]), q, qd)
    expected = -1e5 * np.r_[q * r, v * r] - sigma * theta
    assert np.allclose(rate, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


@pytest.mark.slow
def test_closed_loop_linearisation_equals_interconnected_block_linearisations():
    for n, c in [(1, "pdfl"), (4, "adaptive")]:
        a = analyse(n, c)
        lin = control.interconnect(list(a.block_linear.values()),
                                   connections=pc_connections(a.system), inplist=[],
                                   outlist=[], check_unused=False)
        # same state order (interconnect orders by block); PD+FL's Jordan blocks make the
        # matrices, not the eigenvalues, the well-conditioned thing to compare
        scale = np.abs(a.linear.A).max()
        assert np.allclose(lin.A, a.linear.A, rtol=0, atol=1e-7 * scale)
        # and the fast closed-loop assembly used by the step scans is the interconnect one
        for o in ORDERINGS:
            A1 = a.closed_matrix(2e-3, o)
            A2 = a.discrete_loop(2e-3, o).A
            assert np.allclose(np.sort_complex(np.linalg.eigvals(A1)),
                               np.sort_complex(np.linalg.eigvals(A2)), atol=1e-10)


@pytest.mark.slow
def test_ssp_gives_the_same_loop(built_fmus, tmp_path):
    system = scenarios.system(4, "pdfl")
    path = write_ssp(system, built_fmus, tmp_path / "s4.ssp")
    a = analyse_ssp(path)
    b = analyse(4, "pdfl")
    assert np.allclose(a.poles(), b.poles(), rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------- theory
@pytest.mark.parametrize("omega", [100.0, 40.0])
def test_pdfl_exact_model_double_root(omega):
    """Exact model: the error dynamics are q~'' + Kd q~' + Kp q~ = 0 per actuator, a double
    root at -omega for Kp = omega^2, Kd = 2 omega (six poles; Jordan blocks, so the computed
    roots scatter by ~sqrt(rounding))."""
    system = analysis_system(1, "pdfl")
    params = system.component("controller").parameters
    params.update({f"Kp[{i}]": omega**2 for i in (1, 2, 3)})
    params.update({f"Kd[{i}]": 2 * omega for i in (1, 2, 3)})
    a = analyse_system(system)
    poles = a.poles()
    assert poles.size == 6 and a.neutral_count == 0
    assert np.max(np.abs(poles + omega)) < 1e-3 * omega
    # characteristic polynomial of each actuator: (s + omega)^2 -> trace and determinant
    assert np.isclose(np.sum(poles).real, -6 * omega, rtol=1e-9)
    assert np.isclose(np.prod(poles).real, omega**6, rtol=1e-6)


def test_passivity_exact_model_poles(study1):
    """Exact model: M r' + (D + K_G) r = 0 and q~' = -Lambda q~ + r: poles at -Lambda (x3)
    and the roots of det(M s + D + K_G) = 0, M at the set-point."""
    a = study1["passivity"]
    M = ArmDynamics(ArmParameters(hysteresis=False)).mass_matrix(a.q_star)
    roots = np.linalg.eigvals(-np.linalg.solve(M, np.eye(3) * (110.0 + 10.0)))
    expected = np.sort_complex(np.r_[[-100.0] * 3, roots].astype(complex))
    poles = a.poles()
    assert a.neutral_count == 0 and poles.size == 6
    assert np.allclose(poles, expected, rtol=1e-7, atol=1e-6)


def test_adaptive_parameter_states_near_zero_without_sigma_left_with_it():
    system = analysis_system(2, "adaptive")
    a = analyse_system(system)
    poles = a.poles()
    assert poles.size == 12
    small = poles[np.abs(poles) < 5.0]
    assert small.size == 6  # the six estimates: K_hat near zero, D_hat exactly zero
    assert np.sum(np.abs(poles) < 1e-6) == 3 and a.neutral_count == 3
    assert np.all(small.real <= 1e-6)
    sigma = 10.0
    system.component("controller").parameters.update({f"sigma[{i}]": sigma for i in (1, 2, 3)})
    b = analyse_system(system)
    p = b.poles()
    assert b.neutral_count == 0 and b.is_stable()
    assert np.max(p.real) < -0.99 * sigma  # all moved into the left half plane, past -sigma
    assert np.sum(np.isclose(p, -sigma, atol=1e-6)) == 3  # D_hat decays at exactly -sigma


@pytest.mark.slow
def test_hysteresis_branches_and_frozen():
    qd, h = [0.2, -0.1, 0.3], [1.0, 2.0, -0.5]
    bw = ([23.705] * 3, [1.7267] * 3, [-42.593] * 3)
    exact = bouc_wen_rate(qd, h, *bw)
    load = branch_rate(qd, h, *bw, LOADING)
    unload = branch_rate(qd, h, *bw, UNLOADING)
    for i in range(3):  # each branch is the model's own rate where it applies
        assert math.isclose(exact[i], load[i] if qd[i] * h[i] > 0 else unload[i], rel_tol=1e-14)
    rows = {}
    for mode in (LOADING, UNLOADING, FROZEN):
        a = analyse(3, "passivity", hysteresis=mode)
        assert len(block(a, "plant").states) == (6 if mode == FROZEN else 9)
        assert a.neutral_count == (0 if mode == FROZEN else 3)  # h - s q is conserved
        assert a.is_stable() and np.all(a.h_star > 0)
        rows[mode] = margin_row(a, mode)
    # at the operating point the Bouc-Wen slope adds 2-12 % of K: margins move by < 2 %
    for key in ("pm", "delay", "hmax_ft", "hmax_jac"):
        assert math.isclose(rows[LOADING][key], rows[FROZEN][key], rel_tol=0.02)
    # at h* = 0 both branches have the slope alpha: one linear model
    a0 = analyse(3, "passivity", h_star="zero")
    a1 = analyse(3, "passivity", h_star="zero", hysteresis=UNLOADING)
    assert np.allclose(a0.poles(), a1.poles(), atol=1e-9)


@pytest.mark.parametrize("pair", PAIRS, ids=[f"{n}-{c}" for n, c in PAIRS])
@pytest.mark.slow
def test_every_pair_has_an_operating_point_and_margins(pair):
    a = analyse(*pair)
    assert np.all(np.isfinite(a.q_star)) and np.all(a.tau_star >= 0)
    assert a.is_stable()
    d = a.disk_margin()
    assert 0 < d["alpha"] <= 2.0 + 1e-6
    margins = a.margins()
    assert len(margins) == 3 and all(m.gain_margin > 1 for m in margins)


# ---------------------------------------------------------------------------- sampled data
def _steps(a, h, ordering, plant_map):
    rho = a.spectral_radius(h, ordering, plant_map)
    return int(min(2500, max(200, 5.0 / abs(math.log(rho))))), rho


@pytest.mark.parametrize("controller, plant_map, margin",
                         [("kinematic", INTEGRATOR, 0.10), ("passivity", "zoh", 0.05),
                          ("pdfl", "zoh", 0.05)])
@pytest.mark.slow
def test_max_step_prediction_against_the_real_cosimulation(built_fmus, study1, controller,
                                                           plant_map, margin):
    """Just below the predicted largest stable step the real co-simulation converges, just
    above it diverges, for both orderings (kinematic: the plant's own integrator map, which
    matters for its fast loop; the exact-ZOH prediction is within 10 % of it)."""
    a = study1[controller]
    for ordering in ORDERINGS:
        h_pred = a.max_stable_step(ordering, plant_map=plant_map)
        h_zoh = a.max_stable_step(ordering)
        assert 0 < h_pred < 0.1 and math.isclose(h_pred, h_zoh, rel_tol=0.10)
        for factor, should_converge in ((1 - margin, True), (1 + margin, False)):
            h = factor * h_pred
            steps, rho = _steps(a, h, ordering, plant_map)
            run = run_check(a, h, ordering, built_fmus, steps=steps)
            assert run.converged == should_converge, (ordering, h, rho, run)
            assert run.diverged != should_converge
            if not run.decayed and run.final_error < 1e-4:  # linear, above rounding: the rate
                assert abs(run.observed_rho - rho) < 0.01, (ordering, h, rho, run)


@pytest.mark.slow
def test_study4_sigma_modification_is_unstable_at_the_studys_step(built_fmus):
    """The loop with observer, hysteresis and fast adaptation (gamma = 1e6, sigma = 1e3): the
    analysis says the 1 ms step of study 4 is too long (limit ~0.38 ms); the real
    co-simulation agrees, and converges at 0.3 ms."""
    a = analyse(4, "adaptive_sigma")
    assert a.is_stable() and a.max_stable_step("feedthrough") < 0.5e-3
    assert a.spectral_radius(1e-3, "feedthrough") > 1.2
    fast = run_check(a, 0.3e-3, "feedthrough", built_fmus, steps=400)
    slow = run_check(a, 1e-3, "feedthrough", built_fmus, steps=300)
    assert fast.converged and slow.diverged
    assert abs(fast.observed_rho - a.spectral_radius(0.3e-3, "feedthrough")) < 0.01


def test_jacobi_halves_the_kinematic_step_limit(study1):
    a = study1["kinematic"]
    ft, jac = a.max_stable_step("feedthrough"), a.max_stable_step("jacobi")
    assert jac < 0.5 * ft
    assert a.spectral_radius(1e-3, "feedthrough") < 1 < a.spectral_radius(1e-3, "jacobi")


# ---------------------------------------------------------------------------- FMU level
def test_fmu_linearisation_agrees_with_the_model(built_fmus, study1):
    """The plant FMU's one-step map (finite differences through FMU state save/restore)
    against the ZOH of the model-level linearisation, at h = 1 ms.

    Tolerance: the ZOH map is exact; near the operating point the FMU's error-controlled
    ROS34PW2 (third order) runs at its cap, one step per 1 ms by default
    (``SoftArmModel.advance_at_cap``). Then the slow eigenvalues agree to 2e-3 and the stiff
    axial mode (e^{-7.3} ~ 7e-4 exact) is damped to ~0.13; with 16 internal steps the maps
    agree to 1e-4 (relative, per row block), and the difference falls with the cube of the
    internal step. The fixed ROS2 (method 2) falls with its square."""
    a = study1["kinematic"]
    h = 1e-3
    default = fmu_check(a, h, built_fmus)
    slow = np.abs(default["eig_model"]) > 0.5
    assert np.all(np.abs(default["eig_fmu"][slow] - default["eig_model"][slow]) < 2e-3)
    assert default["max_eig_difference"] < 0.15
    fine4 = fmu_check(a, h, built_fmus, max_step=h / 4)
    fine16 = fmu_check(a, h, built_fmus, max_step=h / 16)
    assert fine16["relative_difference"] < 1e-4, fine16["relative_difference"]
    ratio = fine4["relative_difference"] / fine16["relative_difference"]
    assert ratio > 30, ratio  # ~64: third order
    ros2 = [fmu_check(a, h, built_fmus, max_step=h / n, method=METHOD_ROS2)["relative_difference"]
            for n in (4, 16)]
    assert 8 < ros2[0] / ros2[1] < 30, ros2  # ~16: second order


# ---------------------------------------------------------------------------- command line
@pytest.mark.slow
def test_cli_json(capsys, tmp_path):
    assert main(["stability", "--study", "1", "--controller", "kinematic", "--json",
                 "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["operating_point_q"]) == 3
    assert all(len(p) == 2 for p in out["poles"]) and len(out["poles"]) == 6
    for ch in ("tau[1]", "tau[2]", "tau[3]"):
        assert set(out["margins"][ch]) >= {"gain_margin", "phase_margin_deg", "delay_margin_s"}
    assert 0 < out["disk_margin"]["alpha"] < 2
    assert set(out["max_stable_step_s"]) == {"feedthrough", "jacobi"}
    assert out["max_stable_step_s"]["jacobi"] < out["max_stable_step_s"]["feedthrough"]
    for kind in ("bode", "nyquist", "poles"):
        assert (tmp_path / f"study1_kinematic_{kind}.png").stat().st_size > 1000


@pytest.mark.slow
def test_cli_table_and_errors(capsys, tmp_path):
    assert main(["stability", "--study", "3", "--controller", "pdfl_hc", "--no-plots",
                 "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    for phrase in ("operating point", "disk margin", "max stable step", "loading", "frozen"):
        assert phrase in text
    assert main(["stability", "--study", "1", "--controller", "adaptive"]) == 2
    assert "no controller" in capsys.readouterr().err


# ---------------------------------------------------------------------------- n sections
#: MODEL.md, "Arms of several sections", measured on an independent implementation (the
#: numbers as printed there; the tolerances below are half a unit of their last digit)
MODEL_3S_UNSTABLE_POLES = (1.25, 2.83)  # 1/s, the open-loop plant at the scaled start
MODEL_3S_NEGATIVE_STIFFNESS = (-839.0, -263.0)  # N/m, eigenvalues of K + dG/dq there
MODEL_2S_FASTEST = -2.1e4  # 1/s


@pytest.fixture(scope="module")
def two_sections():
    """The issue's pair: study 2, adaptive passivity, an arm of two sections."""
    return analyse(2, "adaptive", sections=2)


def test_three_sections_sag_at_the_scaled_start_as_model_md_measured():
    """The open-loop plant of three default sections at rest at the scaled start (held by
    its static force), linearised by the analysis' plant block (the FMU's slave class):
    two unstable real poles and two negative eigenvalues of K + dG/dq, MODEL.md's numbers
    to half a unit of their last printed digit (measured here: +1.2457, +2.8288 1/s and
    -839.48, -262.75 N/m). Hysteresis off and frozen (at h0 = 0) give one linear model."""
    rest = plant_at_rest(3)
    assert rest.linear.nstates == 18 and rest.actuators == 9
    np.testing.assert_allclose(rest.block.system.dynamics(0.0, rest.x, rest.tau), 0.0,
                               atol=1e-9)  # the static force holds the arm
    poles = rest.poles()
    unstable = np.sort(poles[poles.real > 0])
    assert unstable.size == 2 and np.all(np.abs(unstable.imag) < 1e-9)
    np.testing.assert_allclose(unstable.real, MODEL_3S_UNSTABLE_POLES, rtol=0, atol=0.005)
    S = rest.static_stiffness()
    assert np.abs(S - S.T).max() < 1e-6 * np.abs(S).max()  # a Hessian (plus diagonal K)
    ev = np.linalg.eigvalsh((S + S.T) / 2)
    assert np.sum(ev < 0) == 2
    np.testing.assert_allclose(ev[:2], MODEL_3S_NEGATIVE_STIFFNESS, rtol=0, atol=0.5)
    # the same stiffness from the chain's own gravity, differentiated here
    arm = SectionedArm.uniform(3, hysteresis=False)
    chain, q0, d = ChainDynamics(arm), rest.x[:9], 1e-7
    dG = np.column_stack([(chain.gravity(q0 + d * e) - chain.gravity(q0 - d * e)) / (2 * d)
                          for e in np.eye(9)])
    np.testing.assert_allclose(S, np.diag(arm.K) + dG, rtol=0, atol=1e-5 * np.abs(S).max())
    frozen = plant_at_rest(3, parameters={"hysteresis": True}, hysteresis=FROZEN)
    assert frozen.linear.nstates == 18
    np.testing.assert_allclose(np.sort_complex(frozen.poles()), np.sort_complex(poles),
                               rtol=1e-9, atol=1e-9)


def test_two_sections_are_stiffer_and_stable_at_their_start():
    """Two default sections at the scaled start: every open-loop pole stable (the slowest
    at -3.6 1/s), K + dG/dq positive definite, the fastest (axial) mode at about
    -2.1e4 1/s as MODEL.md says (measured -2.133e4; tolerance half a unit of its last
    digit), stiffer than the one section's -8.83e3 1/s (PITFALLS: about -9e3)."""
    one, two = plant_at_rest(1), plant_at_rest(2)
    assert one.linear.nstates == 6 and two.linear.nstates == 12
    assert math.isclose(one.poles()[0].real, -8.83e3, rel_tol=1e-3)
    fastest = two.poles()[0]
    assert abs(fastest.imag) < 1e-9 and abs(fastest.real - MODEL_2S_FASTEST) <= 0.05e4
    assert np.all(two.poles().real < -3.0)
    assert np.all(np.linalg.eigvalsh(two.static_stiffness()) > 900.0)  # measured 978 N/m


def test_two_section_loop_is_sized_by_the_family(two_sections):
    a = two_sections
    assert (a.sections, a.actuators) == (2, 6)
    assert {b.name: (b.fmu, len(b.states)) for b in a.blocks} == {
        "trajectory": ("TrajectoryGenerator_2s", 0),
        "controller": ("AdaptivePassivityController_2s", 12),  # K_hat[1..6], D_hat[1..6]
        "plant": ("SoftArmPlant_2s", 12)}  # q, qd of six actuators (no hysteresis)
    assert a.loop.ninputs == a.loop.noutputs == 6 and len(a.margins()) == 6
    # the held tip: the paper's circle at t = 0 scaled by the arm's length (0.3 / 0.15 m),
    # reached exactly (adaptation ends with r = 0), both equal sections bent alike
    tip = a._hold_tip()
    assert tip == pytest.approx([0.0, 0.2, 0.294], abs=1e-12)
    model = block(a, "plant").slave.model
    np.testing.assert_allclose(model.tip(np.r_[a.q_star, np.zeros(12)]), tip, atol=1e-9)
    np.testing.assert_allclose(a.q_star[:3], a.q_star[3:], rtol=1e-9)
    poles = a.poles()
    assert poles.size == 24 and a.neutral_count == 6  # D_hat at rest: neutral
    assert np.sum(np.abs(poles) < 1e-6) == 6 and a.is_stable()


def test_two_section_numbers(two_sections):
    """The issue's pair at two sections, numbers measured here (the step limits are
    bisections to 1e-3; the rest are eigenvalues and margins of one linearisation):
    fastest pole -2.282e4 1/s (the one section's loop: -9.17e3), slowest -1.212 1/s,
    largest stable step 19.88 ms (feedthrough) and 9.988 ms (jacobi) against 20.39 and
    12.11 ms at one section."""
    a = two_sections
    stable = np.sort_complex(a.stable_poles())
    assert math.isclose(stable[0].real, -2.282e4, rel_tol=1e-3)
    assert math.isclose(stable.real.max(), -1.212, rel_tol=1e-3)
    assert math.isclose(a.max_stable_step("feedthrough"), 19.88e-3, rel_tol=2e-3)
    assert math.isclose(a.max_stable_step("jacobi"), 9.988e-3, rel_tol=2e-3)
    for m in a.margins():
        assert m.gain_margin == math.inf and 95 < m.phase_margin_deg < 112, m
    d = a.disk_margin()
    assert d["alpha"] == pytest.approx(2.0, abs=1e-6)  # sigma_max(S) <= 1: the largest


def test_passivity_exact_model_poles_two_sections():
    """Exact model, two sections: M r' + (D + K_G) r = 0 and q~' = -Lambda q~ + r, so the 12
    poles are -Lambda (x6) and the roots of det(M s + D + K_G) = 0 with the chain's M at the
    set-point (ChainDynamics, not the analysis' blocks)."""
    a = analyse(1, "passivity", sections=2)
    arm = SectionedArm.uniform(2, hysteresis=False)
    M = ChainDynamics(arm).mass_matrix(a.q_star)
    roots = np.linalg.eigvals(-np.linalg.solve(M, np.eye(6) * (110.0 + 10.0)))
    expected = np.sort_complex(np.r_[[-100.0] * 6, roots].astype(complex))
    assert a.neutral_count == 0 and a.poles().size == 12
    np.testing.assert_allclose(a.poles(), expected, rtol=1e-7, atol=1e-6)


def test_margins_fall_back_to_the_frequency_response_where_the_polynomials_fail():
    """Study 4's adaptive_sigma at two sections (a 42-state loop per channel): python-
    control's polynomial margins overflow, the frequency-response method finds them; on a
    one-section loop both methods agree (to 1e-5)."""
    a = analyse(4, "adaptive_sigma", sections=2)
    L = a.loop
    with pytest.raises(ValueError, match="polynomial margin method fails"):
        channel_margins(L, 0, method="poly")
    m = channel_margins(L, 0)
    assert m.method == "frd" and 0 < m.phase_margin_deg < 180 and m.gain_margin > 1
    one = analyse(1, "kinematic").loop
    for i in range(3):
        p, f = channel_margins(one, i, "poly"), channel_margins(one, i, "frd")
        assert p.method == "poly" and f.method == "frd"
        for key in ("phase_margin_deg", "crossover_rad_s", "stability_margin"):
            assert math.isclose(getattr(p, key), getattr(f, key), rel_tol=1e-5), key


def test_sampled_margins_cross_where_the_response_says(study1):
    """Each reported gain crossover of the sampled loops has |L(e^{jwh})| = 1 (the
    polynomial method's did not: study 2's adaptive, jacobi, 1 ms, reported PM 22 deg at
    783 rad/s, where |L| = 0.14; a 200000-point scan of the response crosses once, at
    77.45 rad/s with phase -75.87 deg)."""
    a = analyse(2, "adaptive")
    for ordering in ORDERINGS:
        L = a.loop_transfer(1e-3, ordering)
        for m in a.margins(1e-3, ordering):
            Li = channel_loop(L, m.channel - 1)
            gain = abs(complex(Li(np.exp(1j * m.crossover_rad_s * 1e-3))))
            assert abs(gain - 1.0) < 1e-3, (ordering, m)
    m = a.margins(1e-3, "jacobi")[0]
    assert math.isclose(m.crossover_rad_s, 77.45, rel_tol=1e-3)
    assert math.isclose(m.phase_margin_deg, 180 - 75.87, rel_tol=1e-3)


def test_two_section_step_limit_against_the_real_cosimulation(built_fmus_2s):
    """Study 1's passivity loop at two sections: just below the predicted largest stable
    step the real co-simulation of the two-section FMUs converges, just above it diverges
    (feedthrough; the prediction's margin as for one section)."""
    a = analyse(1, "passivity", sections=2)
    h_pred = a.max_stable_step("feedthrough")
    assert 0.01 < h_pred < 0.03
    for factor, should_converge in ((0.95, True), (1.05, False)):
        h = factor * h_pred
        steps, rho = _steps(a, h, "feedthrough", "zoh")
        run = run_check(a, h, "feedthrough", built_fmus_2s, steps=steps)
        assert run.converged == should_converge, (h, rho, run)


@pytest.mark.slow  # the quick subset stays under 2 minutes
def test_cli_two_sections(capsys, tmp_path):
    """The issue's "done when": poles, margins and the largest stable step printed."""
    assert main(["stability", "--study", "2", "--controller", "adaptive", "--sections", "2",
                 "--no-plots", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "Study 2, controller adaptive, 2 sections: hold tip [0.0, 0.2, 0.294] m" in text
    for phrase in ("SoftArmPlant_2s", "closed-loop poles", "tau[6]", "MIMO disk margin",
                   "max stable step", "19.88 ms"):
        assert phrase in text, phrase
    out = json.loads((tmp_path / "study2_adaptive_2s.json").read_text())
    assert out["sections"] == 2 and len(out["operating_point_q"]) == 6
    assert len(out["poles"]) == 24 and out["neutral_poles"] == 6
    assert set(out["margins"]) == {f"tau[{i}]" for i in range(1, 7)}
    assert out["max_stable_step_s"]["jacobi"] < out["max_stable_step_s"]["feedthrough"]
    assert main(["stability", "--study", "2", "--controller", "adaptive", "--sections", "2",
                 "--h-star", "1,2,3", "--out", str(tmp_path)]) == 2
    assert "give path, zero or 6 forces" in capsys.readouterr().err


@pytest.mark.slow
def test_three_section_operating_point_is_where_the_real_loop_rests(fmus_3s):
    """Study 2's PD+FL at three sections: Levenberg-Marquardt from the first guess stalls at
    a residual of 8.94; the loop followed for MARCH_S from that guess comes near its
    equilibrium, and the search converges there. That point is the real co-simulation's:
    the FMU loop started 1e-5 m away from it, at 1 ms (a tenth of the predicted limit), comes
    back to it to rounding (measured 2.6e-14 m after 0.8 s), at the rate of the slowest
    pole (-21.4 1/s; measured 22.4 between 0.3 and 0.5 s)."""
    a = analyse(2, "pdfl", sections=3)
    assert a.is_stable() and 5e-3 < a.max_stable_step("feedthrough") < 20e-3
    result = Master(hold_run_system(a, 1e-5), fmus_3s, progress=False).run(stop_time=0.8)
    away = np.abs(result.signal("plant", "q", 9) - a.q_star).max(axis=1)
    assert away[0] > 5e-6 and away[-1] < 1e-13  # it started away, and came back
    slowest = -max(p.real for p in a.poles())
    rate = math.log(away[300] / away[500]) / 0.2
    assert abs(rate / slowest - 1) < 0.1, (rate, slowest)


@pytest.mark.slow
def test_cli_goes_on_past_a_loop_without_operating_point(capsys, tmp_path, monkeypatch):
    """Without the march (MARCH_S ~ 0) study 2's PD+FL at three sections has no operating
    point: that loop's error is one line naming it, its JSON file says why, the study's other
    two loops are analysed and written, and the exit code is 1 (before: a traceback, and the
    loops after it lost)."""
    monkeypatch.setattr(stability, "MARCH_S", 1e-12)
    code = main(["stability", "--study", "2", "--controller", "all", "--sections", "3",
                 "--no-plots", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 1
    err = captured.err.splitlines()
    assert len(err) == 2, err
    assert re.fullmatch(r"error: study 2, pdfl: study2_pdfl_3s: no operating point found \(from "
                        r"the guess: largest residual 8\.94; .+; from the loop after 1e-12 s: "
                        r"largest residual 8\.94; .+\)", err[0]), err[0]
    assert err[1] == ("error: 1 of 3 loops not analysed (study2_pdfl_3s); their JSON files "
                      "hold the reason")
    failed = json.loads((tmp_path / "study2_pdfl_3s.json").read_text())
    assert failed == {"study": 2, "controller": "pdfl", "sections": 3,
                      "error": err[0].removeprefix("error: study 2, pdfl: ")}
    for c in ("passivity", "adaptive"):
        out = json.loads((tmp_path / f"study2_{c}_3s.json").read_text())
        assert out["stable"] and len(out["operating_point_q"]) == 9
        assert f"Study 2, controller {c}, 3 sections" in captured.out
