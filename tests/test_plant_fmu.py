"""The SoftArmPlant FMU through fmpy: contract, agreement with the model, state, robustness."""

import numpy as np
import pytest
from fmi_testing import DISCARD, ERROR, Slave, status_of
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from softarm import kernels
from softarm.kinematics import tip_position
from softarm.parameters import INITIAL_TIP, ArmParameters
from softarm.plant import SoftArmModel

TAU = ["tau[1]", "tau[2]", "tau[3]"]
STATE = [f"{n}[{i}]" for n in ("q", "qd", "h") for i in (1, 2, 3)]
TIP = ["tip[1]", "tip[2]", "tip[3]"]


@pytest.fixture
def plant(built_fmus):
    s = Slave(built_fmus / "SoftArmPlant.fmu")
    yield s
    s.close()


def test_validates_clean_and_declares_the_contract(built_fmus):
    path = str(built_fmus / "SoftArmPlant.fmu")
    assert validate_fmu(path) == []
    md = read_model_description(path)
    variables = {v.name: v for v in md.modelVariables}
    for name in TAU:
        assert variables[name].causality == "input" and variables[name].unit == "N"
    for name, unit in [("q", "m"), ("qd", "m/s"), ("h", "N"), ("tip", "m")]:
        for i in (1, 2, 3):
            v = variables[f"{name}[{i}]"]
            assert v.causality == "output" and v.unit == unit
    params = {"K[1]": 1700, "D[3]": 110, "m": 0.13, "L0": 0.15, "r": 0.0125, "g": -9.81,
              "alpha_h": 23.705, "beta_h": 1.7267, "gamma_h": -42.593,
              "Ixx": 0.13 * 0.0125**2 / 4, "qd0[2]": 0.0}
    for name, value in params.items():
        assert variables[name].causality == "parameter"
        assert float(variables[name].start) == pytest.approx(value, rel=1e-15)
    assert variables["hysteresis"].type == "Boolean" and variables["hysteresis"].start == "true"
    assert all(v.description for v in md.modelVariables)
    # the plant has no direct feedthrough: no output depends on tau
    assert all(not u.dependencies for u in md.outputs)
    assert md.coSimulation.canGetAndSetFMUstate


def test_initial_outputs_are_the_papers_start_during_initialization(plant):
    """Outputs are valid in initialization mode, before exitInitializationMode."""
    np.testing.assert_allclose(plant.get(TIP), INITIAL_TIP, atol=1e-15)
    plant.fmu.exitInitializationMode()
    np.testing.assert_allclose(plant.get(TIP), INITIAL_TIP, atol=1e-15)
    np.testing.assert_array_equal(plant.get(STATE[3:]), 0.0)


def test_fmu_reproduces_the_plain_model(plant):
    """Bit for bit, with the kernels the FMU runs (compiled, or the reference without numba;
    tests/test_kernels.py holds the two to each other)."""
    plant.fmu.exitInitializationMode()
    model = SoftArmModel(kernels=kernels.load()[0])
    x, h_next = model.initial_state().tolist(), model.max_step
    h = 1e-3
    for k in range(200):
        tau = [40 + 10 * np.sin(30 * k * h), 5.0, 3.0 + k * 0.05]
        plant.set(dict(zip(TAU, tau)))
        plant.fmu.doStep(k * h, h)
        x, h_next, _, _ = model.advance_floats(x, tau, h, h_next)  # the controller carried on
    np.testing.assert_array_equal(plant.get(STATE), x)
    np.testing.assert_array_equal(plant.get(TIP), tip_position(x[:3], 0.15, 0.0125))


def test_state_save_and_restore_reproduces_a_step_exactly(plant):
    plant.fmu.exitInitializationMode()
    h = 1e-3
    for k in range(20):
        plant.set(dict(zip(TAU, [60.0, 0.0, 10.0])))
        plant.fmu.doStep(k * h, h)
    saved = plant.fmu.getFMUState()
    plant.set(dict(zip(TAU, [10.0, 80.0, 5.0])))
    plant.fmu.doStep(20 * h, h)
    first = plant.get(STATE + TIP)
    plant.fmu.doStep(21 * h, h)  # move on, then roll back
    plant.fmu.setFMUState(saved)
    plant.set(dict(zip(TAU, [10.0, 80.0, 5.0])))
    plant.fmu.doStep(20 * h, h)
    assert plant.get(STATE + TIP).tobytes() == first.tobytes()
    plant.fmu.freeFMUState(saved)


def test_serialized_state_restores_into_another_instance(built_fmus):
    a, b = (Slave(built_fmus / "SoftArmPlant.fmu", name=n) for n in "ab")
    for s in (a, b):
        s.fmu.exitInitializationMode()
    for k in range(30):
        a.set(dict(zip(TAU, [60.0, 0.0, 10.0])))
        a.fmu.doStep(k * 1e-3, 1e-3)
    blob = a.fmu.serializeFMUState(a.fmu.getFMUState())
    b.fmu.setFMUState(b.fmu.deserializeFMUState(blob))
    for s in (a, b):
        s.set(dict(zip(TAU, [1.0, 2.0, 3.0])))
        s.fmu.doStep(0.03, 1e-3)
    assert a.get(STATE + TIP).tobytes() == b.get(STATE + TIP).tobytes()
    a.close()
    b.close()


def test_hysteresis_parameter_switches_the_force_off(built_fmus):
    results = {}
    for flag in (True, False):
        s = Slave(built_fmus / "SoftArmPlant.fmu", name=f"h{flag}")
        s.set({"hysteresis": flag})
        s.fmu.exitInitializationMode()
        for k in range(50):
            s.set(dict(zip(TAU, [80.0, 0.0, 0.0])))
            s.fmu.doStep(k * 1e-3, 1e-3)
        results[flag] = s.get(["h[1]", "q[1]"])
        s.close()
    assert abs(results[True][0]) > 1e-3 and results[False][0] == 0.0
    assert results[True][1] != results[False][1]


def test_stable_at_a_10ms_communication_step(plant):
    plant.set({"max_step": 1e-2, "hysteresis": False})
    plant.fmu.exitInitializationMode()
    for k in range(200):
        plant.set(dict(zip(TAU, [40.0, 5.0, 3.0])))
        plant.fmu.doStep(k * 1e-2, 1e-2)
    q = plant.get(STATE[:3])
    model = SoftArmModel(ArmParameters(hysteresis=False))
    np.testing.assert_allclose(model.params.K * q + model.dynamics.gravity(q), [40, 5, 3],
                               atol=1e-8)


def test_nan_force_is_an_error_naming_the_input(plant):
    plant.fmu.exitInitializationMode()
    assert status_of(plant.fmu.setReal, [plant.vr["tau[2]"]], [float("nan")]) == ERROR
    assert "tau[2] = nan is not finite" in plant.log_text(ERROR)
    assert status_of(plant.fmu.setReal, [plant.vr["tau[3]"]], [float("inf")]) == ERROR
    assert "tau[3] = inf is not finite" in plant.log_text(ERROR)
    plant.fmu.doStep(0.0, 1e-3)  # the host and the instance survive; the value was refused
    assert np.all(np.isfinite(plant.get(STATE)))


@pytest.mark.parametrize("name, value, message", [
    ("m", -1.0, "m = -1.0 must be > 0"),
    ("L0", 0.0, "L0 = 0.0 must be > 0"),
    ("r", -0.01, "r = -0.01 must be > 0"),
    ("K[2]", -5.0, "K[2] = -5.0 must be >= 0"),
    ("D[1]", -1.0, "D[1] = -1.0 must be >= 0"),
    ("max_step", 0.0, "max_step = 0.0 must be a finite number > 0"),
    ("q0[1]", -0.5, "gives arc length L = "),
])
def test_invalid_parameters_are_refused_at_initialization(built_fmus, name, value, message):
    s = Slave(built_fmus / "SoftArmPlant.fmu", name="bad")
    s.set({name: value})
    assert status_of(s.fmu.exitInitializationMode) == ERROR
    assert message in s.log_text(ERROR)
    assert status_of(s.fmu.doStep, 0.0, 1e-3) == ERROR  # no stepping on invalid parameters
    s.close()
    fresh = Slave(built_fmus / "SoftArmPlant.fmu", name="fresh")  # the host is fine
    fresh.fmu.exitInitializationMode()
    fresh.fmu.doStep(0.0, 1e-3)
    fresh.close()


def test_non_finite_parameter_is_refused_when_set(built_fmus):
    s = Slave(built_fmus / "SoftArmPlant.fmu", name="nan")
    assert status_of(s.fmu.setReal, [s.vr["g"]], [float("inf")]) == ERROR
    assert "g = inf is not finite" in s.log_text(ERROR)
    s.close()


def test_unrepresentable_state_is_discarded_with_time_and_reason(plant):
    """A pull far beyond the arm's range shortens it to L <= 0: fmi2Discard, state kept."""
    plant.fmu.exitInitializationMode()
    h = 1e-3
    t = 0.0
    before = None
    for k in range(2000):
        plant.set(dict(zip(TAU, [-2e4, -2e4, -2e4])))
        before = plant.get(STATE)
        try:
            plant.fmu.doStep(k * h, h)
        except Exception as exc:  # FMICallException
            assert exc.status == DISCARD
            t = k * h
            break
    else:
        pytest.fail("the arm never reached L <= 0")
    log = plant.log_text(DISCARD)
    assert f"t = {t:.9g}" in log and "arc length L = " in log and "must be > 0" in log
    np.testing.assert_array_equal(plant.get(STATE), before)  # the rejected step changed nothing


def test_project_fmus_load_together_with_their_own_bundled_model(built_fmus):
    """pythonfmu imports bundled code by name: each FMU must use its own renamed copy."""
    names = sorted(p.stem for p in built_fmus.glob("*.fmu"))
    assert {"SoftArmPlant", "Gain"} <= set(names)
    slaves = [Slave(built_fmus / f"{n}.fmu", name=n) for n in names]
    try:
        for n, s in zip(names, slaves):
            assert f"package softarm_{n}_" in s.log_text()
            assert f"resources/softarm_{n}_" in s.log_text().replace("\\", "/")
    finally:
        for s in slaves:
            s.close()
