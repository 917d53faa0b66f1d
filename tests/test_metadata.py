"""Issue #12 point 4: the FMUs' metadata to the Reference-FMUs convention.

DefaultExperiment, BaseUnits, descriptions, min/max equal to the enforced bounds (and a value
outside refused with the bound's message by the FMU and by the plain law), tunable gains that
act from the next communication point on, and two validators clean on every FMU.
"""

import math
import shutil
import subprocess

import numpy as np
import pytest
from fmi_testing import ERROR, Slave, status_of
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.runtime.build import fmu_scripts, fmu_sources
from softarm.bounds import BOUNDS, SMALLEST_POSITIVE
from softarm.controllers import (
    AdaptivePassivityController,
    KinematicController,
    PDFLController,
    Reference,
    Saturation,
)
from softarm.observer import HighGainObserver
from softarm.parameters import ArmParameters
from softarm.plant import check_integration_settings
from softarm.sensor import NoisySensor
from softarm.units import base_unit

FMUS = [p.stem for p in fmu_scripts(fmu_sources()[0])]
PROJECT_FMUS = [n for n in FMUS if n != "Gain"]  # Gain: the infrastructure's test FMU
CONTROLLERS = {"KinematicController": ["K_kin"], "PDFLController": ["Kp", "Kd"],
               "PassivityController": ["Lambda", "K_G"],
               "AdaptivePassivityController": ["Lambda", "K_G", "gamma", "sigma"]}
#: FMU variables whose bound is another name's (the controller's model of K and D)
BOUND_OF = {"K_hat": "K", "D_hat": "D"}


def _base(name: str) -> str:
    return name.partition("[")[0]


def _bound(name: str):
    base = _base(name)
    return BOUNDS.get(BOUND_OF.get(base, base))


def _xml_range(v):
    """(min, max) of a model variable as numbers (None when absent)."""
    cast = int if v.type == "Integer" else float
    return tuple(None if x is None else cast(x) for x in (v.min, v.max))


@pytest.fixture(scope="module")
def descriptions(built_fmus):
    return {n: read_model_description(str(built_fmus / f"{n}.fmu")) for n in FMUS}


@pytest.mark.parametrize("name", FMUS)
def test_every_fmu_has_the_default_experiment(descriptions, name):
    md = descriptions[name]
    ex = md.defaultExperiment
    assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (0.0, 10.0, 1e-3)
    rtol = next((v for v in md.modelVariables if v.name == "rtol"), None)
    if rtol is None:
        assert ex.tolerance is None
    else:  # a block that integrates: its own default tolerance
        assert float(ex.tolerance) == float(rtol.start) == 1e-3


@pytest.mark.parametrize("name", FMUS)
def test_every_unit_has_its_base_unit_and_every_variable_a_description(descriptions, name):
    md = descriptions[name]
    defined = {u.name: u for u in md.unitDefinitions}
    used = {v.unit for v in md.modelVariables if v.unit}
    assert used == set(defined)
    for unit in defined.values():
        assert unit.baseUnit is not None, unit.name
        expected = base_unit(unit.name)
        for attr in ("kg", "m", "s", "rad"):
            assert getattr(unit.baseUnit, attr) == int(expected.get(attr, 0)), unit.name
        assert unit.baseUnit.factor == 1.0
    for v in md.modelVariables:
        assert v.description and v.description.strip(), v.name


def test_base_units_of_the_units_in_use():
    assert base_unit("N") == {"kg": "1", "m": "1", "s": "-2", "factor": "1"}
    assert base_unit("N.s/m") == {"kg": "1", "s": "-1", "factor": "1"}
    assert base_unit("kg.m2") == {"kg": "1", "m": "2", "factor": "1"}
    assert base_unit("1/s2") == {"s": "-2", "factor": "1"}
    assert base_unit("rad/s") == {"rad": "1", "s": "-1", "factor": "1"}
    assert base_unit("1") == {"factor": "1"}
    with pytest.raises(ValueError, match=r"^unit 'N.furlong': 'furlong' is not one of"):
        base_unit("N.furlong")


@pytest.mark.parametrize("name", FMUS)
def test_xml_min_max_are_exactly_the_enforced_bounds(descriptions, name):
    """Every variable with a bound in softarm.bounds declares it, and nothing else does."""
    bounded = 0
    for v in descriptions[name].modelVariables:
        bound = _bound(v.name) if v.causality == "parameter" else None
        if name == "Gain" or bound is None:  # Gain keeps its own checks (test FMU)
            assert _xml_range(v) == (None, None), v.name
            continue
        assert _xml_range(v) == (bound.min, bound.max), v.name
        bounded += 1
    if name in CONTROLLERS or name in ("SoftArmPlant", "HighGainObserver"):
        assert bounded >= 9  # the model's K, D, m, L0, r, Ixx at least


def _outside(bound, integer: bool) -> list:
    """The values just outside each side of ``bound``."""
    values = []
    if bound.min is not None:
        values.append(int(bound.min) - 1 if integer else math.nextafter(bound.min, -math.inf))
    if bound.max is not None:
        values.append(int(bound.max) + 1 if integer else math.nextafter(bound.max, math.inf))
    return values


def _law_refusal(base: str, label: str, value) -> str:
    """The message of the plain Python law refusing ``value`` for its parameter ``base``."""
    element = label.endswith("]")
    vec = [value, 1.0, 1.0] if element else value
    makers = {
        "m": lambda: ArmParameters(m=value), "L0": lambda: ArmParameters(L0=value),
        "r": lambda: ArmParameters(r=value), "Ixx": lambda: ArmParameters(Ixx=value),
        "K": lambda: ArmParameters(K=vec), "D": lambda: ArmParameters(D=vec),
        "Kp": lambda: PDFLController(Kp=vec), "Kd": lambda: PDFLController(Kd=vec),
        "K_kin": lambda: KinematicController(K_kin=vec),
        "Lambda": lambda: AdaptivePassivityController(Lambda=vec),
        "K_G": lambda: AdaptivePassivityController(K_G=vec),
        "gamma": lambda: AdaptivePassivityController(gamma=vec),
        "sigma": lambda: AdaptivePassivityController(sigma=vec),
        "g1": lambda: HighGainObserver(g1=value), "g2": lambda: HighGainObserver(g2=value),
        "method": lambda: check_integration_settings(value, 1e-3, 1e-6, 1e-3),
        "rtol": lambda: check_integration_settings(1, value, 1e-6, 1e-3),
        "atol": lambda: check_integration_settings(1, 1e-3, value, 1e-3),
        "max_step": lambda: check_integration_settings(1, 1e-3, 1e-6, value),
        "noise_std": lambda: NoisySensor(std=value),
        "seed": lambda: NoisySensor(seed=value),
    }
    with pytest.raises(ValueError) as info:
        makers[base]()
    return str(info.value)


def test_a_value_outside_a_bound_is_refused_with_the_bounds_message(built_fmus, descriptions):
    """For every bounded parameter (scalars, and the first element of vectors) and each side:
    exitInitializationMode refuses the value just outside with ``bound.message``, and the
    plain law refuses it with the same text."""
    checked = 0
    for name in PROJECT_FMUS:
        for v in descriptions[name].modelVariables:
            bound = _bound(v.name) if v.causality == "parameter" else None
            if bound is None or v.name.endswith(("[2]", "[3]")):
                continue
            for value in _outside(bound, v.type == "Integer"):
                s = Slave(built_fmus / f"{name}.fmu", name=f"bound-{name}-{v.name}")
                s.set({v.name: value})
                assert status_of(s.fmu.exitInitializationMode) == ERROR
                expected = bound.message(v.name, value)
                assert (f"fmi2ExitInitializationMode: invalid parameters: {expected}"
                        in s.log_text(ERROR)), (name, v.name, s.log_text())
                s.close()
                base = BOUND_OF.get(_base(v.name), _base(v.name))
                label = base + ("[1]" if v.name.endswith("[1]") else "")
                assert _law_refusal(base, label, value) == bound.message(label, value)
                checked += 1
    assert checked >= 60
    # the strict "> 0" is exact: 0 is refused (above), the smallest positive double is not
    assert BOUNDS["Kp"].contains(SMALLEST_POSITIVE) and not BOUNDS["Kp"].contains(0.0)


def test_every_start_value_is_inside_its_range(descriptions):
    for name in PROJECT_FMUS:
        for v in descriptions[name].modelVariables:
            lo, hi = _xml_range(v)
            if v.start is not None and v.type in ("Real", "Integer"):
                start = float(v.start)
                assert (lo is None or start >= lo) and (hi is None or start <= hi), v.name


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_controller_gains_and_saturation_are_tunable_parameters(descriptions, name):
    tunable = {_base(v.name) for v in descriptions[name].modelVariables
               if v.variability == "tunable"}
    assert tunable == {*CONTROLLERS[name], "tau_min", "tau_max"}
    for v in descriptions[name].modelVariables:
        if _base(v.name) in tunable:
            assert v.causality == "parameter" and v.initial == "exact"


_Q = np.array([0.01, -0.005, 0.002])
_IN = {"q_d": _Q, "qd_d": np.array([0.1, 0.0, -0.1]), "qdd_d": np.zeros(3),
       "q": _Q + np.array([0.002, -0.001, 0.0]), "qd": np.array([0.05, 0.02, -0.03])}


def _set_inputs(s):
    s.set({f"{k}[{i + 1}]": float(x) for k, v in _IN.items() for i, x in enumerate(v)})


def test_retuning_a_gain_mid_run_changes_the_law_from_that_step_on(built_fmus):
    """PD+FL's Kp[1] set to 4e4 after step 5: tau equals the plain law with Kp = 1e4 before
    and with Kp = 4e4 from that communication point on (same inputs throughout)."""
    s = Slave(built_fmus / "PDFLController.fmu", name="retune-pdfl")
    _set_inputs(s)
    s.fmu.exitInitializationMode()
    ref = Reference(_IN["q_d"], _IN["qd_d"], _IN["qdd_d"])
    old = PDFLController().force(ref, _IN["q"], _IN["qd"], np.zeros(3))
    new = PDFLController(Kp=[4e4, 1e4, 1e4]).force(ref, _IN["q"], _IN["qd"], np.zeros(3))
    assert abs(new[0] - old[0]) > 1.0  # the retune is visible in tau[1]
    names = ["tau[1]", "tau[2]", "tau[3]"]
    h = 1e-3
    for k in range(10):
        if k == 5:
            s.set({"Kp[1]": 4e4})
        np.testing.assert_allclose(s.get(names), old if k < 5 else new, rtol=1e-13, atol=0)
        s.fmu.doStep(k * h, h)
    # an invalid retune is refused at the next doStep, naming it; nothing steps
    s.set({"Kp[1]": -1.0})
    assert status_of(s.fmu.doStep, 10 * h, h) == ERROR
    assert ("fmi2DoStep: t = 0.01: invalid parameters: Kp[1] = -1.0 must be a finite number > 0"
            in s.log_text(ERROR))
    s.set({"Kp[1]": 1e4})  # a valid value again: the law is the old one
    s.fmu.doStep(10 * h, h)
    np.testing.assert_allclose(s.get(names), old, rtol=1e-13, atol=0)
    s.close()


def test_retuning_the_adaptation_gain_keeps_the_estimates(built_fmus):
    """The adaptive law's gamma changed after 20 steps: theta_hat continues from where it
    was, now adapting at the new rate, as the plain law does with the same change."""
    s = Slave(built_fmus / "AdaptivePassivityController.fmu", name="retune-adaptive")
    _set_inputs(s)
    s.fmu.exitInitializationMode()
    ref = Reference(_IN["q_d"], _IN["qd_d"], _IN["qdd_d"])
    law = AdaptivePassivityController()
    theta = [f"theta_hat[{i}]" for i in range(1, 7)]
    h = 1e-3
    for k in range(40):
        if k == 20:
            s.set({"gamma[1]": 1e6, "gamma[2]": 1e6, "gamma[3]": 1e6, "tau_max[2]": 20.0})
            state = law.state()
            law = AdaptivePassivityController(
                gamma=1e6, saturation=Saturation(tau_max=[500.0, 20.0, 500.0]))
            law.set_state(state)
        np.testing.assert_allclose(s.get(theta), law.state(), rtol=1e-12, atol=0)
        np.testing.assert_allclose(s.get(["tau[1]", "tau[2]", "tau[3]"]),
                                   law.force(ref, _IN["q"], _IN["qd"]), rtol=1e-12, atol=0)
        s.fmu.doStep(k * h, h)
        law.advance(ref, _IN["q"], _IN["qd"], h)
    assert s.get(["tau[2]"])[0] <= 20.0
    s.close()


def test_fixed_parameters_stay_fixed_after_initialization(built_fmus):
    s = Slave(built_fmus / "PDFLController.fmu", name="fixed-pdfl")
    s.fmu.exitInitializationMode()
    assert status_of(s.fmu.setReal, [s.vr["K_hat[1]"]], [1.0]) == ERROR
    assert "K_hat[1] cannot be changed after initialization" in s.log_text(ERROR)
    s.close()


@pytest.mark.parametrize("name", FMUS)
def test_fmpy_validate_is_clean(built_fmus, name):
    assert validate_fmu(str(built_fmus / f"{name}.fmu")) == []


@pytest.mark.parametrize("name", FMUS)
@pytest.mark.slow
def test_fmu_manipulation_toolbox_check_is_clean(built_fmus, name):
    tool = shutil.which("fmutool") or pytest.fail("fmutool not found: pip install -e '.[test]'")
    done = subprocess.run([tool, "-input", str(built_fmus / f"{name}.fmu"), "-check"],
                          capture_output=True, text=True, timeout=120)
    text = done.stdout + done.stderr
    assert done.returncode == 0, text
    assert "This FMU seems to be compliant with FMI-2.0." in text
    assert "No semantic error against the FMI-2 standard." in text
    assert "ERROR" not in text

