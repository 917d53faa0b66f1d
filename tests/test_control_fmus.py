"""The control-side FMUs through fmpy: contract, feedthrough, robustness, state, reproducibility."""

from pathlib import Path

import numpy as np
import pytest
from fmi_testing import ERROR, Slave, status_of
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.runtime.master import Master
from cosim.runtime.system import ComponentSpec, SystemSpec, connect, vector
from softarm.controllers import (
    AdaptivePassivityController,
    KinematicController,
    PassivityController,
    PDFLController,
    Reference,
)
from softarm.parameters import ArmParameters
from softarm.trajectory import TipPath

FMUS = ["SoftArmPlant", "TrajectoryGenerator", "KinematicController", "PDFLController",
        "PassivityController", "AdaptivePassivityController", "HighGainObserver", "Sensor"]
CONTROLLERS = ["KinematicController", "PDFLController", "PassivityController",
               "AdaptivePassivityController"]
PATH = TipPath()
P = ArmParameters()


def inputs_for(t=0.37, q_offset=(0.002, -0.001, 0.003), qd=(0.05, -0.02, 0.01)):
    ref = PATH.reference(t, P.L0, P.r)
    q = ref.q_d + np.array(q_offset)
    return ref, q, np.array(qd)


def set_controller_inputs(s, ref, q, qd, h=None):
    values = {}
    for name, arr in (("q_d", ref.q_d), ("qd_d", ref.qd_d), ("qdd_d", ref.qdd_d), ("q", q),
                      ("qd", qd)):
        values |= dict(zip(vector(name), arr))
    if h is not None:
        values |= dict(zip(vector("h"), h))
    s.set(values)


@pytest.mark.parametrize("name", FMUS)
@pytest.mark.slow
def test_every_fmu_validates_with_units_and_descriptions(built_fmus, name):
    path = str(built_fmus / f"{name}.fmu")
    assert validate_fmu(path) == []
    md = read_model_description(path)
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real" and v.causality in ("input", "output"):
            assert v.unit, v.name
    assert md.coSimulation.canGetAndSetFMUstate


def dependencies(built_fmus, name):
    md = read_model_description(str(built_fmus / f"{name}.fmu"))
    return {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}


def test_model_structure_declares_exact_feedthrough(built_fmus):
    kin = dependencies(built_fmus, "KinematicController")
    assert kin == {f"tau[{i}]": sorted([f"q_d[{i}]", f"q[{i}]"]) for i in (1, 2, 3)}
    pdfl = dependencies(built_fmus, "PDFLController")
    full = [*vector("q_d"), *vector("qd_d"), *vector("qdd_d"), *vector("q"), *vector("qd")]
    assert pdfl == {f"tau[{i}]": sorted(full + [f"h[{i}]"]) for i in (1, 2, 3)}
    passivity = dependencies(built_fmus, "PassivityController")
    assert passivity == {f"tau[{i}]": sorted(full) for i in (1, 2, 3)}
    adaptive = dependencies(built_fmus, "AdaptivePassivityController")
    assert all(adaptive[f"theta_hat[{i}]"] == [] for i in range(1, 7))
    assert all(adaptive[f"tau[{i}]"] == sorted(full) for i in (1, 2, 3))
    assert dependencies(built_fmus, "Sensor") == {f"y[{i}]": [f"q[{i}]"] for i in (1, 2, 3)}
    for name in ("HighGainObserver", "TrajectoryGenerator", "SoftArmPlant"):
        assert all(d == [] for d in dependencies(built_fmus, name).values()), name


@pytest.mark.parametrize("name, law", [
    ("KinematicController", KinematicController()),
    ("PDFLController", PDFLController()),
    ("PassivityController", PassivityController()),
    ("AdaptivePassivityController", AdaptivePassivityController()),
])
def test_tau_follows_the_inputs_at_the_same_instant(built_fmus, name, law):
    """Outputs are up to date right after setting inputs, in and after initialization mode."""
    s = Slave(built_fmus / f"{name}.fmu")
    ref, q, qd = inputs_for()
    set_controller_inputs(s, ref, q, qd, h=np.zeros(3) if name == "PDFLController" else None)
    np.testing.assert_array_equal(s.get(vector("tau")), law.force(ref, q, qd, np.zeros(3)))
    s.fmu.exitInitializationMode()
    ref2, q2, qd2 = inputs_for(t=1.2, q_offset=(-0.001, 0.0, 0.002), qd=(0.0, 0.1, -0.05))
    set_controller_inputs(s, ref2, q2, qd2)
    np.testing.assert_array_equal(s.get(vector("tau")), law.force(ref2, q2, qd2, np.zeros(3)))
    s.close()


def test_pdfl_hysteresis_compensation_adds_h(built_fmus):
    s = Slave(built_fmus / "PDFLController.fmu")
    s.set({"hysteresis_compensation": True, "tau_max[1]": 1e6, "tau_max[2]": 1e6,
           "tau_max[3]": 1e6})
    s.fmu.exitInitializationMode()
    ref, q, qd = inputs_for()
    set_controller_inputs(s, ref, q, qd, h=np.zeros(3))
    base = s.get(vector("tau"))
    set_controller_inputs(s, ref, q, qd, h=np.array([1.5, -0.5, 2.0]))
    np.testing.assert_allclose(s.get(vector("tau")) - base, [1.5, -0.5, 2.0], atol=1e-12)
    s.close()


def test_saturation_is_exact_in_the_fmu(built_fmus):
    s = Slave(built_fmus / "KinematicController.fmu")
    s.set({"tau_min[1]": 1.0, "tau_max[1]": 2.0, "tau_min[2]": -3.0, "tau_max[2]": 3.0})
    s.fmu.exitInitializationMode()
    for offset in (-1.0, 1e-6, 1.0):
        ref = Reference(np.full(3, offset), np.zeros(3), np.zeros(3))
        set_controller_inputs(s, ref, np.zeros(3), np.zeros(3))
        tau = s.get(vector("tau"))
        assert 1.0 <= tau[0] <= 2.0 and -3.0 <= tau[1] <= 3.0 and 0.0 <= tau[2] <= 500.0
    assert tau[0] == 2.0 and tau[1] == 3.0 and tau[2] == 500.0
    s.close()


@pytest.mark.parametrize("name, variable", [
    ("PDFLController", "q[2]"), ("PassivityController", "qd_d[1]"),
    ("AdaptivePassivityController", "qdd_d[3]"), ("KinematicController", "q_d[1]"),
    ("HighGainObserver", "y[2]"), ("Sensor", "q[3]"),
])
def test_non_finite_inputs_are_errors_naming_the_variable(built_fmus, name, variable):
    s = Slave(built_fmus / f"{name}.fmu")
    s.fmu.exitInitializationMode()
    assert status_of(s.fmu.setReal, [s.vr[variable]], [float("nan")]) == ERROR
    assert f"{variable} = nan is not finite" in s.log_text(ERROR)
    s.fmu.doStep(0.0, 1e-3)  # the instance goes on
    s.close()


@pytest.mark.parametrize("name", ["PDFLController", "PassivityController",
                                  "AdaptivePassivityController"])
def test_a_measured_q_without_arc_length_is_an_error_naming_q(built_fmus, name):
    """q = -0.3 m on each actuator: L = L0 - 0.3 = -0.1 m, an arm the model cannot represent.
    A law that evaluates M, C and G there gives fmi2Error naming q and L, at the read of tau
    in initialization mode and after a step (the compiled path declines, the reference
    refuses), never a force (before: 0 N from PD+FL, 500 N from the passivity laws). As the
    n-section FMUs do (tests/test_sections_fmus.py); the kinematic law uses no model."""
    crushed = [-0.3, -0.3, -0.3]
    L = P.L0 + sum(crushed) / 3.0
    assert L < 0
    line = f"q = {crushed}: arc length L = {L} m must be > 0 ("
    s = Slave(built_fmus / f"{name}.fmu", name="crushed")
    try:
        ref, q, qd = inputs_for()
        set_controller_inputs(s, ref, np.array(crushed), qd)
        assert status_of(s.fmu.getReal, [s.vr["tau[1]"]]) == ERROR
        assert line in s.log_text(ERROR)
        set_controller_inputs(s, ref, q, qd)
        s.fmu.exitInitializationMode()
        s.fmu.doStep(0.0, 1e-3)
        good = s.get(vector("tau"))
        assert np.all(np.isfinite(good))
        set_controller_inputs(s, ref, np.array(crushed), qd)
        before = s.log_text(ERROR).count(line)
        assert status_of(s.fmu.getReal, [s.vr["tau[1]"]]) == ERROR
        assert s.log_text(ERROR).count(line) == before + 1
    finally:
        s.close()


@pytest.mark.parametrize("name, values, message", [
    ("PDFLController", {"Kp[1]": -1.0}, "Kp[1] = -1.0 must be a finite number > 0"),
    ("PDFLController", {"tau_min[2]": 10.0, "tau_max[2]": 5.0},
     "tau_min[2] = 10.0 > tau_max[2] = 5.0"),
    ("PassivityController", {"Lambda[3]": 0.0}, "Lambda[3] = 0.0 must be a finite number > 0"),
    ("PassivityController", {"K_G[1]": -10.0}, "K_G[1] = -10.0 must be a finite number > 0"),
    ("AdaptivePassivityController", {"gamma[2]": -1.0},
     "gamma[2] = -1.0 must be a finite number >= 0"),
    ("AdaptivePassivityController", {"m": 0.0}, "m = 0.0 must be > 0"),
    ("KinematicController", {"K_kin[1]": 0.0}, "K_kin[1] = 0.0 must be a finite number > 0"),
    ("HighGainObserver", {"g1": 0.0}, "g1 = 0.0 must be a finite number > 0"),
    ("HighGainObserver", {"D[2]": -1.0}, "D[2] = -1.0 must be >= 0"),
    ("Sensor", {"noise_std": -1e-4}, "noise_std = -0.0001 must be a finite number >= 0"),
    ("TrajectoryGenerator", {"centre[3]": -0.2}, "tip z = -0.2 m must be > 0"),
])
def test_bad_parameters_are_refused_with_their_name_and_value(built_fmus, name, values, message):
    s = Slave(built_fmus / f"{name}.fmu", name="bad")
    s.set(values)
    assert status_of(s.fmu.exitInitializationMode) == ERROR
    assert message in s.log_text(ERROR)
    s.close()


def test_trajectory_outputs_match_differentiation_of_themselves(built_fmus):
    s = Slave(built_fmus / "TrajectoryGenerator.fmu")
    s.fmu.exitInitializationMode()
    h = 1e-3
    rows = []
    for k in range(400):
        rows.append(s.get(vector("q_d") + vector("qd_d") + vector("qdd_d") + vector("tip_d")))
        s.fmu.doStep(k * h, h)
    rows = np.array(rows)
    q, qd, qdd, tip = rows[:, :3], rows[:, 3:6], rows[:, 6:9], rows[:, 9:]
    fd = (q[:-4] - 8 * q[1:-3] + 8 * q[3:-1] - q[4:]) / (12 * h)  # 4th order, centred at k+2
    np.testing.assert_allclose(qd[2:-2], fd, rtol=0, atol=1e-10)
    fdd = (qd[:-4] - 8 * qd[1:-3] + 8 * qd[3:-1] - qd[4:]) / (12 * h)
    np.testing.assert_allclose(qdd[2:-2], fdd, rtol=0, atol=1e-8)
    t = h * np.arange(400)
    np.testing.assert_allclose(tip, np.column_stack([0.1 * np.sin(3 * t), 0.1 * np.cos(3 * t),
                                                     np.full_like(t, 0.147)]), atol=1e-15)
    s.close()


def test_trajectory_hold_mode_is_a_set_point(built_fmus):
    s = Slave(built_fmus / "TrajectoryGenerator.fmu")
    s.set({"hold": True, "tip_hold[1]": 0.05, "tip_hold[2]": -0.02, "tip_hold[3]": 0.15})
    s.fmu.exitInitializationMode()
    first = s.get(vector("q_d"))
    for k in range(5):
        s.fmu.doStep(k * 1e-3, 1e-3)
    np.testing.assert_array_equal(s.get(vector("q_d")), first)
    np.testing.assert_array_equal(s.get(vector("qd_d") + vector("qdd_d")), 0.0)
    np.testing.assert_allclose(s.get(vector("tip_d")), [0.05, -0.02, 0.15], atol=0)
    s.close()


def sensor_run(built_fmus, seed, std=1e-4, steps=50):
    s = Slave(built_fmus / "Sensor.fmu", name=f"sensor{seed}")
    s.set({"seed": seed, "noise_std": std})
    s.fmu.exitInitializationMode()
    q = np.array([0.01, 0.02, 0.03])
    out = []
    for k in range(steps):
        s.set(dict(zip(vector("q"), q)))
        out.append(s.get(vector("y")))
        s.fmu.doStep(k * 1e-3, 1e-3)
    s.close()
    return np.array(out), q


def test_sensor_same_seed_same_run_and_zero_noise_is_exact(built_fmus):
    a, q = sensor_run(built_fmus, 7)
    b, _ = sensor_run(built_fmus, 7)
    c, _ = sensor_run(built_fmus, 8)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)
    assert 0.5e-4 < np.std(a - q) < 2e-4
    exact, q = sensor_run(built_fmus, 7, std=0.0)
    assert exact.tobytes() == np.tile(q, (len(exact), 1)).tobytes()


def test_sensor_default_seed_is_the_documented_one(built_fmus):
    """The Sensor's default seed is the README's and the studies' (1), in the model
    description and in what the FMU draws when the seed is left unset."""
    from cosim.studies import scenarios
    from softarm.sensor import DEFAULT_SEED

    assert DEFAULT_SEED == 1
    md = read_model_description(str(built_fmus / "Sensor.fmu"))
    seed, = (v for v in md.modelVariables if v.name == "seed")
    assert (seed.type, seed.causality, seed.start) == ("Integer", "parameter", "1")
    sensor, = (c for c in scenarios.system(4, "adaptive_sigma").components if c.name == "sensor")
    assert sensor.parameters["seed"] == DEFAULT_SEED
    assert "| noise | 1e-4 m per actuator per 1 ms sample, seed 1 |" in (
        Path(__file__).resolve().parents[1] / "README.md").read_text()
    unset = Slave(built_fmus / "Sensor.fmu", name="unset")
    unset.fmu.exitInitializationMode()
    unset.set(dict(zip(vector("q"), [0.01, 0.02, 0.03])))
    drawn = unset.get(vector("y"))
    unset.close()
    one, _ = sensor_run(built_fmus, 1, steps=1)
    zero, _ = sensor_run(built_fmus, 0, steps=1)
    assert drawn.tobytes() == one[0].tobytes() and not np.array_equal(drawn, zero[0])


@pytest.mark.parametrize("name", ["AdaptivePassivityController", "HighGainObserver", "Sensor"])
def test_state_restore_of_stateful_blocks_is_bit_identical(built_fmus, name):
    s = Slave(built_fmus / f"{name}.fmu")
    s.fmu.exitInitializationMode()
    ref, q, qd = inputs_for()
    rng = np.random.default_rng(0)

    def drive(k):
        if name == "HighGainObserver":
            s.set(dict(zip(vector("y") + vector("tau"), [*(q + 1e-3 * rng.normal(size=3)),
                                                         40.0, 5.0, 3.0])))
        elif name == "Sensor":
            s.set(dict(zip(vector("q"), q)))
        else:
            set_controller_inputs(s, ref, q + 1e-3 * rng.normal(size=3), qd)
        s.fmu.doStep(k * 1e-3, 1e-3)

    outputs = [v.name for v in s.description.modelVariables if v.causality == "output"]
    for k in range(10):
        drive(k)
    saved = s.fmu.getFMUState()
    rng_state = rng.bit_generator.state
    for k in range(10, 15):
        drive(k)
    after = s.get(outputs)
    s.fmu.setFMUState(saved)
    rng.bit_generator.state = rng_state
    for k in range(10, 15):
        drive(k)
    assert s.get(outputs).tobytes() == after.tobytes()
    s.fmu.freeFMUState(saved)
    s.close()


@pytest.mark.slow
def test_observer_fmu_error_decays_at_the_rate_of_its_gains(built_fmus):
    """Exact model, constant y and tau of a static equilibrium: e'' + g1 e' + g2 e = 0."""
    from softarm.plant import SoftArmModel

    plant = SoftArmModel(ArmParameters(hysteresis=False))
    tau = [40.0, 5.0, 3.0]
    x = plant.initial_state()
    for _ in range(300):
        x = plant.advance(x, tau, 1e-2)
    eps = 2e-3
    s = Slave(built_fmus / "HighGainObserver.fmu")
    s.set({"g1": 2 / eps, "g2": 1 / eps**2, "max_step": 1e-5,
           **dict(zip(vector("q_hat0"), x[:3] + 1e-3)),
           **dict(zip(vector("qd_hat0"), [0.05, -0.05, 0.02]))})
    s.fmu.exitInitializationMode()
    s.set(dict(zip(vector("y") + vector("tau"), [*x[:3], *tau])))
    h, errors = 1e-4, []
    for k in range(200):
        s.fmu.doStep(k * h, h)
        errors.append(np.abs(s.get(vector("q_hat")) - x[:3]).max())
    t = h * np.arange(1, 201)
    late = t > 5 * eps
    rate = -np.polyfit(t[late], np.log(errors)[late], 1)[0]
    assert 0.7 / eps < rate < 1.1 / eps
    s.close()


def pdfl_loop(built_fmus, step, stop=0.06):
    """PD+FL FMU closing the plant FMU (exact model, no hysteresis, no saturation)."""
    wide = {**dict.fromkeys(vector("tau_min"), -1e6), **dict.fromkeys(vector("tau_max"), 1e6)}
    system = SystemSpec(
        "pdfl_check",
        [ComponentSpec("trajectory", "TrajectoryGenerator"),
         ComponentSpec("controller", "PDFLController", wide),
         ComponentSpec("plant", "SoftArmPlant", {"hysteresis": False, "max_step": step})],
        connect("trajectory", "q_d", "controller", "q_d")
        + connect("trajectory", "qd_d", "controller", "qd_d")
        + connect("trajectory", "qdd_d", "controller", "qdd_d")
        + connect("plant", "q", "controller", "q") + connect("plant", "qd", "controller", "qd")
        + connect("plant", "h", "controller", "h") + connect("controller", "tau", "plant", "tau"),
        stop_time=stop, step=step)
    result = Master(system, built_fmus).run()
    t = result.column("time")[:, None]
    e = result.signal("plant", "q", 3) - result.signal("trajectory", "q_d", 3)
    ed = result.signal("plant", "qd", 3) - result.signal("trajectory", "qd_d", 3)
    w = 100.0
    designed = (e[0] + (ed[0] + w * e[0]) * t) * np.exp(-w * t)
    return np.abs(e - designed).max() / np.abs(e[0]).max()


def test_pdfl_fmu_loop_gives_the_designed_error_dynamics(built_fmus):
    """Through the FMUs and the master: converges to e'' + Kd e' + Kp e = 0 as the step
    shrinks (first order), and departs from it by ~27 % of e(0) at 1 ms (zero-order hold)."""
    fine, finer = pdfl_loop(built_fmus, 5e-5), pdfl_loop(built_fmus, 2.5e-5)
    assert finer < 0.015 and 1.8 < fine / finer < 2.4
    assert 0.2 < pdfl_loop(built_fmus, 1e-3) < 0.35
