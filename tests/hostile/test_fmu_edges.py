"""Outside hosts and edge moments on the real FMUs (issue #21, the FMU side).

A wrong GUID at fmi2Instantiate (3), every warning and error logged whatever loggingOn says
(4), an FMU state handed back to fmi2GetFMUstate re-used in place (5), fmi2DoStep past a
defined stopTime and bytes that are not a state of the FMU refused where they are met (9),
and refusals that name the variable, the value and the rule (8). Each asserts the exact
status and log line.
"""

from __future__ import annotations

import ctypes
import math
import re
import zipfile

import numpy as np
import pytest
from fmpy.fmi2 import fmi2FMUstate
from fmu_cases import (
    DISCARD,
    ERROR,
    MODELS,
    OK,
    LowLevel,
    call,
    instance,
    names,
    outputs,
    run_case,
    started,
    state_bytes,
)
from host_cases import softarm, write_archive

from cosim.runtime.fmu import FmuInstance, load_description
from cosim.runtime.ssp import ssd_xml
from cosim.runtime.startvalues import with_start_values
from cosim.studies import scenarios
from softarm import fmustate
from softarm.fastpath import DISABLE_ENV

WRONG = "{00000000-0000-0000-0000-000000000000}"



def _guid(fmu) -> str:
    return load_description(fmu)[0].guid


def _wrong_guid_line(given: str, own: str, source: str = "modelDescription.xml") -> str:
    return (f"fmi2Instantiate: wrong GUID: the host passed fmuGUID '{given}', this FMU's GUID "
            f"is '{own}' ({source}); nothing instantiated")


# ---------------------------------------------------------------- 3: wrong GUID

@pytest.mark.parametrize("model", MODELS)
def test_a_wrong_guid_is_refused_naming_both(built_fmus, closing, model):
    fmu = built_fmus / f"{model}.fmu"
    host = LowLevel(fmu, guid=WRONG, name=f"wrong_guid_{model}")  # loggingOn = False
    closing.append(host)
    assert not host.instantiated
    assert host.records == [(ERROR, "logStatusError", _wrong_guid_line(WRONG, _guid(fmu)))]


def test_an_empty_guid_is_refused(built_fmus, closing):
    fmu = built_fmus / "Gain.fmu"
    host = LowLevel(fmu, guid="", name="empty_guid")
    closing.append(host)
    assert not host.instantiated
    assert host.records == [(ERROR, "logStatusError", _wrong_guid_line("", _guid(fmu)))]


def test_a_copy_with_embedded_parameters_is_refused_the_original_guid(built_fmus, tmp_path,
                                                                       closing):
    """export-ssp --embed-parameters writes copies with GUIDs of their own
    (startvalues.with_start_values); each instantiates with its own GUID only."""
    original = built_fmus / "Sensor.fmu"
    copy = with_start_values(original, {"noise_std": 0.0}, tmp_path / "Sensor.fmu")
    old, new = _guid(original), _guid(copy)
    assert old != new
    refused = LowLevel(copy, guid=old, name="copy_old_guid")
    closing.append(refused)
    assert not refused.instantiated
    assert refused.records == [(ERROR, "logStatusError", _wrong_guid_line(old, new))]
    # and the original refuses the copy's
    other = LowLevel(original, guid=new, name="original_new_guid")
    closing.append(other)
    assert not other.instantiated
    assert other.records == [(ERROR, "logStatusError", _wrong_guid_line(new, old))]
    accepted = LowLevel(copy, name="copy_own_guid")
    closing.append(accepted)
    assert accepted.instantiated and accepted.records == []
    accepted.fmu.setupExperiment(startTime=0.0)
    accepted.fmu.enterInitializationMode()
    accepted.fmu.exitInitializationMode()
    accepted.fmu.doStep(0.0, 1e-3)
    # noise_std = 0 from the copy's own start values: y = q = 0
    assert accepted.fmu.getReal([0, 1, 2]) == [0.0, 0.0, 0.0]


def test_a_host_that_extracts_no_model_description_is_checked_against_the_build(
        built_fmus, tmp_path, closing):
    """fmpy's simulate_fmu extracts resources/ and binaries/ only: the GUID the build
    recorded in resources/softarm_host.txt (a copy's, its own) is the check then."""
    original = built_fmus / "Sensor.fmu"
    copy = with_start_values(original, {"noise_std": 0.0}, tmp_path / "Sensor.fmu")
    record = "the build's record in resources/softarm_host.txt"
    for k, fmu in enumerate((original, copy)):
        folder = tmp_path / f"unzip{k}"
        with zipfile.ZipFile(fmu) as z:
            z.extractall(folder, [n for n in z.namelist()
                                  if n.startswith(("resources/", "binaries/"))])
        assert not (folder / "modelDescription.xml").exists()
        refused = LowLevel(fmu, guid=WRONG, unzip=folder, name=f"no_xml_wrong_{k}")
        closing.append(refused)
        assert not refused.instantiated
        assert refused.records == [(ERROR, "logStatusError",
                                    _wrong_guid_line(WRONG, _guid(fmu), record))]
        accepted = LowLevel(fmu, unzip=folder, name=f"no_xml_own_{k}")
        closing.append(accepted)
        assert accepted.instantiated and accepted.records == []


# ---------------------------------------------------------------- 4: errors with loggingOn off

def _quiet(built_fmus, closing, model, name):
    """An instance made with loggingOn = fmi2False (fmpy's default, CoFmuPy's only)."""
    inst = FmuInstance(built_fmus / f"{model}.fmu", name, logging=False)
    closing.append(inst)
    return inst


def _vr(inst, name):
    return inst.refs([name])[0]


def test_errors_reach_the_logger_with_logging_off_and_ok_lines_do_not(built_fmus, closing):
    inst = _quiet(built_fmus, closing, "SoftArmPlant", "quiet_plant")
    inst.fmu.setupExperiment(startTime=0.0)  # logs which module it runs at fmi2OK: not shown
    inst.fmu.enterInitializationMode()
    hysteresis = _vr(inst, "hysteresis")
    assert call(inst, inst.fmu.setReal, [hysteresis], [1.0]) == (ERROR, [
        f"fmi2SetReal: hysteresis (value reference {hysteresis}) is a Boolean, not a Real: "
        "the value 1.0 is not set (use fmi2SetBoolean)"])
    assert call(inst, inst.set, {"tau[1]": math.nan}) == (ERROR, [
        "fmi2SetReal: tau[1] = nan is not finite"])
    inst.set({"m": -1.0})
    assert call(inst, inst.fmu.exitInitializationMode) == (ERROR, [
        "fmi2ExitInitializationMode: invalid parameters: m = -1.0 must be > 0"])
    assert [s for s, _ in inst.messages] == [ERROR, ERROR, ERROR]  # nothing at fmi2OK


def test_a_discard_reaches_the_logger_with_logging_off(built_fmus, closing):
    inst = _quiet(built_fmus, closing, "SoftArmPlant", "quiet_discard")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    status, lines = call(inst, inst.fmu.doStep, 0.0, 1e6)
    assert status == DISCARD
    assert lines == ["fmi2DoStep: t = 0, h = 1e+06: step rejected: it needs 1e+09 internal "
                     "steps (h / max_step, max_step = 0.001 s), more than the limit of 10000 "
                     "per fmi2DoStep; use communication steps of at most 10 s"]


def test_set_debug_logging_switches_ok_lines_only(built_fmus, closing):
    inst = FmuInstance(built_fmus / "SoftArmPlant.fmu", "debug_switch", logging=True)
    closing.append(inst)
    inst.fmu.setDebugLogging(False, [])
    inst.fmu.setupExperiment(startTime=0.0)  # its fmi2OK line: not shown
    inst.fmu.enterInitializationMode()
    assert call(inst, inst.set, {"tau[1]": math.inf}) == (ERROR, [
        "fmi2SetReal: tau[1] = inf is not finite"])
    # categories: pythonfmu files fmi2OK lines under "logAll"; errors come whatever is asked
    inst.fmu.setDebugLogging(True, ["logStatusError"])
    inst.fmu.reset()
    inst.fmu.setupExperiment(startTime=0.0)
    assert [s for s, _ in inst.messages] == [ERROR]
    inst.fmu.setDebugLogging(True, ["logAll"])
    inst.fmu.reset()
    inst.fmu.setupExperiment(startTime=0.0)
    assert [s for s, _ in inst.messages] == [ERROR, OK]
    assert inst.messages[1][1].startswith("SoftArmPlant 'debug_switch': module ")


def test_an_error_on_the_compiled_step_path_is_logged_with_logging_off(built_fmus, closing,
                                                                       monkeypatch):
    """The binary serves fmi2SetReal/DoStep/GetReal while armed; a call it declines goes to
    the slave, whose error must still reach the host."""
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    inst = _quiet(built_fmus, closing, "SoftArmPlant", "quiet_fast")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    tau, out = inst.refs(["tau[1]", "tau[2]", "tau[3]"]), inst.refs(names(inst, "output"))
    for k in range(10):
        inst.fmu.setReal(tau, [5.0, 6.0, 7.0])
        inst.fmu.doStep(k * 1e-3, 1e-3)
        inst.fmu.getReal(out)
    assert call(inst, inst.fmu.setReal, tau[1:2], [math.nan]) == (ERROR, [
        "fmi2SetReal: tau[2] = nan is not finite"])
    assert call(inst, inst.fmu.doStep, 0.5, 1e-3) == (ERROR, [
        "fmi2DoStep: calling sequence: expected currentCommunicationPoint = "
        f"{9 * 1e-3 + 1e-3:.17g} (the end of the previous step) but was 0.5; nothing "
        "changed"])
    inst.fmu.setDebugLogging(True, [])  # to see the step path's count at fmi2Terminate
    inst.fmu.terminate()
    fast, python = map(int, re.search(r"compiled step path: (\d+) calls served by the binary, "
                                      r"(\d+) by Python", inst.log_text()).groups())
    assert fast == 30 and python <= 6, (fast, python)


# ---------------------------------------------------------------- 5: FMU state re-use

def test_a_state_handed_back_is_reused_in_place_and_holds_the_new_state(built_fmus, closing):
    inst = started(built_fmus, "SoftArmPlant", name="reuse_plant")
    closing.append(inst)
    fmu, component = inst.fmu, inst.fmu.component
    inst.set({"tau[1]": 20.0})
    fmu.doStep(0.0, 1e-3)
    state = fmi2FMUstate()
    fmu.fmi2GetFMUstate(component, ctypes.byref(state))
    first = state.value
    for k in range(1, 4):
        fmu.doStep(k * 1e-3, 1e-3)
    fmu.fmi2GetFMUstate(component, ctypes.byref(state))  # FMI 2.0: re-use, same pointer
    assert state.value == first
    at_4ms = state_bytes(inst)
    expected = [outputs(inst)]
    for k in range(4, 8):
        fmu.doStep(k * 1e-3, 1e-3)
        expected.append(outputs(inst))
    fmu.setFMUstate(state)  # the state of 4 ms, not the one of 1 ms the pointer first held
    assert state_bytes(inst) == at_4ms
    again = [outputs(inst)]
    for k in range(4, 8):
        fmu.doStep(k * 1e-3, 1e-3)
        again.append(outputs(inst))
    np.testing.assert_array_equal(again, expected)
    fmu.freeFMUstate(state)


def test_a_pointer_that_is_not_a_live_state_of_the_instance_is_not_reused(built_fmus,
                                                                          closing):
    """A freed state, or one of another instance, handed back: a new state, nothing else
    touched."""
    a = started(built_fmus, "Gain", name="reuse_a")
    b = started(built_fmus, "Gain", name="reuse_b")
    closing.extend([a, b])
    a_state = a.fmu.getFMUstate()
    a_bytes = bytes(a.fmu.serializeFMUstate(a_state))
    b.set({"u[1]": 3.0})
    b.fmu.doStep(0.0, 1e-3)
    handed = fmi2FMUstate(a_state.value)
    b.fmu.fmi2GetFMUstate(b.fmu.component, ctypes.byref(handed))
    assert handed.value != a_state.value
    assert bytes(a.fmu.serializeFMUstate(a_state)) == a_bytes  # a's state untouched
    b.fmu.freeFMUstate(handed)
    a.fmu.freeFMUstate(a_state)


def test_get_and_set_state_in_a_long_host_loop_keep_memory_flat(built_fmus):
    """Before: each fmi2GetFMUstate handed a state back leaked it (3 kB a call, 60 MB over
    this loop)."""
    code, result, err = run_case("state_reuse", built_fmus, "SoftArmPlant", 20000, timeout=300)
    assert code == 0, err
    assert result["same_pointer"] and result["pointers"] == 1, result
    assert result["growth_kb"] < 8 * 1024, result


# ---------------------------------------------------------------- 9: deserialization

DESERIALIZE_REFUSED = "fmi2DeSerializeFMUstate: state refused, no FMU state made: "
NULL_STATE = ("fmi2SetFMUstate: FMUstate is NULL (no state: was fmi2GetFMUstate or "
              "fmi2DeSerializeFMUstate refused?); nothing changed")


def _state_of(built_fmus, model) -> fmustate.FmuState:
    inst = started(built_fmus, model, name=f"state_of_{model}")
    try:
        return fmustate.decode(state_bytes(inst))
    finally:
        inst.close()


@pytest.mark.parametrize("what", ["garbage", "other model", "other build", "shape"])
def test_bytes_that_are_not_a_state_of_this_fmu_are_refused_when_deserialized(built_fmus,
                                                                              what):
    gain = _state_of(built_fmus, "Gain")
    if what == "garbage":
        data, reason = b"garbage", ("the bytes are not a valid FMU state: not a "
                                    "softarm-fmu-state (the first bytes are b'garbage')")
    elif what == "other model":
        data = fmustate.encode(_state_of(built_fmus, "Sensor"))
        reason = "it is a state of the model 'Sensor', this FMU is 'Gain'"
    elif what == "other build":
        data = fmustate.encode(fmustate.FmuState("Gain", "{another-build}", gain.payload))
        reason = (f"it is a state of the build with GUID '{{another-build}}', this FMU's GUID "
                  f"is {gain.guid!r}")
    else:
        payload = fmustate.freeze(gain.payload)
        payload["variables"]["u"] = np.zeros(2)
        data = fmustate.encode(fmustate.FmuState("Gain", gain.guid, payload))
        reason = "state.variables.u has shape (2,), this FMU's has (3,)"
    code, result, err = run_case("deserialize", built_fmus, "Gain", data.hex())
    assert code == 0, err
    assert result["status"] == ERROR and result["lines"] == [DESERIALIZE_REFUSED + reason]
    assert not result["made"]
    # a host that ignores the status and sets what came back (NULL): an error, not fatal
    assert result["set_status"] == ERROR and result["set_lines"] == [NULL_STATE]
    assert result["unchanged"] and result["step_after"] == OK


def test_a_valid_state_is_deserialized_and_set(built_fmus):
    data = fmustate.encode(_state_of(built_fmus, "Gain"))
    code, result, err = run_case("deserialize", built_fmus, "Gain", data.hex())
    assert code == 0, err
    assert (result["status"], result["lines"], result["made"]) == (OK, [], True)
    assert (result["set_status"], result["set_lines"]) == (OK, [])


def test_a_state_handed_back_to_deserialize_is_reused_in_place(built_fmus, closing):
    inst = started(built_fmus, "Gain", name="reuse_gain")
    closing.append(inst)
    inst.set({"u[1]": 1.0})
    inst.fmu.doStep(0.0, 1e-3)
    data = state_bytes(inst)
    state = inst.fmu.getFMUstate()
    first = state.value
    inst.fmu.doStep(1e-3, 1e-3)
    assert inst.fmu.deSerializeFMUstate(data, state).value == first  # fmpy's re-use argument
    inst.fmu.setFMUstate(state)
    assert state_bytes(inst) == data
    inst.fmu.freeFMUstate(state)


# ---------------------------------------------------------------- 9: stopTime

def _past_stop(t: float, h: float, stop: float) -> str:
    return (f"fmi2DoStep: calling sequence: the step from t = {t!r} of h = {h!r} s would end "
            f"at {t + h!r}, after stopTime = {stop!r} (fmi2SetupExperiment); nothing changed")


def _with_stop(built_fmus, closing, model, stop):
    inst = instance(built_fmus, model)
    closing.append(inst)
    inst.fmu.setupExperiment(startTime=0.0, stopTime=stop)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    return inst


@pytest.mark.parametrize("model", MODELS)
def test_a_step_past_the_stop_time_is_refused(built_fmus, closing, model):
    inst = _with_stop(built_fmus, closing, model, 0.01)
    t = 0.0
    for _ in range(10):  # t += h, as Ecos does: the last step ends 2e-18 after stopTime
        assert call(inst, inst.fmu.doStep, t, 1e-3) == (OK, [])
        t += 1e-3
    assert t > 0.01
    before = state_bytes(inst)
    assert call(inst, inst.fmu.doStep, t, 1e-3) == (ERROR, [_past_stop(t, 1e-3, 0.01)])
    assert state_bytes(inst) == before


def test_a_step_that_overshoots_the_stop_time_is_refused_on_the_compiled_path(
        built_fmus, closing, monkeypatch):
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    inst = _with_stop(built_fmus, closing, "SoftArmPlant", 0.0105)
    for k in range(10):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    before = state_bytes(inst)
    assert call(inst, inst.fmu.doStep, 0.01, 1e-3) == (ERROR, [_past_stop(0.01, 1e-3, 0.0105)])
    assert state_bytes(inst) == before
    assert call(inst, inst.fmu.doStep, 0.01, 5e-4) == (OK, [])  # up to stopTime is fine
    inst.fmu.terminate()
    # the binary served the 11 steps that end by stopTime, Python refused the other
    assert "compiled step path: 11 calls served by the binary" in inst.log_text()


# ---------------------------------------------------------------- 8: messages

def test_outputs_read_in_initialization_mode_with_an_invalid_gain_name_it(built_fmus,
                                                                         closing):
    inst = instance(built_fmus, "PDFLController")
    closing.append(inst)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set({"Kp[1]": -1.0})
    status, lines = call(inst, inst.get, ["tau[1]"])
    assert (status, lines) == (ERROR, [
        "fmi2GetReal: invalid parameters: Kp[1] = -1.0 must be a finite number > 0"])
    inst.set({"Kp[1]": 1.0})  # repaired: the outputs come
    assert call(inst, inst.get, ["tau[1]"]) == (OK, [])


@pytest.mark.parametrize("call_name, variable, value, text", [
    ("setInteger", "Kp[1]", 3, "is a Real, not an Integer: the value 3 is not set "
                              "(use fmi2SetReal)"),
    ("getInteger", "Kp[1]", None, "is a Real, not an Integer (use fmi2GetReal)"),
    ("setBoolean", "Kp[1]", True, "is a Real, not a Boolean: the value True is not set "
                                 "(use fmi2SetReal)"),
    ("setReal", "hysteresis_compensation", 1.0, "is a Boolean, not a Real: the value 1.0 is "
                                                "not set (use fmi2SetBoolean)"),
])
def test_a_call_of_the_wrong_type_names_the_variable_the_value_and_the_rule(
        built_fmus, closing, call_name, variable, value, text):
    inst = instance(built_fmus, "PDFLController")
    closing.append(inst)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    vr = _vr(inst, variable)
    fn = getattr(inst.fmu, call_name)
    status, lines = call(inst, fn, [vr]) if value is None else call(inst, fn, [vr], [value])
    assert (status, lines) == (ERROR, [f"fmi2{call_name[0].upper()}{call_name[1:]}: {variable} "
                                       f"(value reference {vr}) {text}"])


def test_a_wrong_type_for_a_seed_says_an_integer(built_fmus, closing):
    inst = instance(built_fmus, "Sensor")
    closing.append(inst)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    vr = _vr(inst, "seed")
    assert call(inst, inst.fmu.setReal, [vr], [2.0]) == (ERROR, [
        f"fmi2SetReal: seed (value reference {vr}) is an Integer, not a Real: the value 2.0 is "
        "not set (use fmi2SetInteger)"])


def test_state_type_mismatch_reads_an_int(built_fmus):
    state = _state_of(built_fmus, "SoftArmPlant")
    payload = fmustate.freeze(state.payload)
    payload["variables"]["m"] = 1
    with pytest.raises(fmustate.StateFormatError) as info:
        fmustate.check_like(payload, state.payload)
    assert str(info.value) == "state.variables.m is an int, this FMU's is a float"



def _edited_loop(path, fmu_dir, number, controller, old, new):
    """A study loop's .ssp (FMUs inside) with ``old`` replaced by ``new`` in its .ssd."""
    system = scenarios.system(number, controller)
    ssd = ssd_xml(system, fmu_dir)
    assert old in ssd
    return write_archive(path, ssd.replace(old, new, 1), {
        f"resources/{c.fmu}.fmu": fmu_dir / f"{c.fmu}.fmu" for c in system.components})


HOLD_COMPENSATION = ('<ssv:Parameter name="hysteresis_compensation">\n'
                     '                    <ssv:Boolean value="false" />\n'
                     '                  </ssv:Parameter>')


@pytest.mark.parametrize("number, controller, old, new, message", [
    (1, "pdfl", HOLD_COMPENSATION, HOLD_COMPENSATION + '<ssv:Parameter name="Kp[1]">'
     '<ssv:Real value="-1" /></ssv:Parameter>',
     "controller (PDFLController.fmu) returned fmi2Error from fmi2GetReal at t = 0 s: "
     "fmi2GetReal: invalid parameters: Kp[1] = -1.0 must be a finite number > 0"),
    (4, "adaptive_sigma", '<ssv:Parameter name="seed">\n                    <ssv:Integer '
     'value="1" />', '<ssv:Parameter name="seed">\n                    <ssv:Integer '
     'value="-1" />',
     "sensor (Sensor.fmu) returned fmi2Error from fmi2GetReal at t = 0 s: fmi2GetReal: "
     "invalid parameters: seed = -1 must be an integer >= 0"),
])
def test_a_parameter_refused_in_an_ssp_is_named_by_softarm_run(built_fmus, tmp_path, number,
                                                               controller, old, new, message):
    ssp = _edited_loop(tmp_path / "loop.ssp", built_fmus, number, controller, old, new)
    cli = softarm("run", ssp, "--stop", "0.01", "--out", tmp_path / "out", "--fmus",
                  built_fmus, "--quiet")
    assert cli.returncode == 2, cli.stderr
    assert cli.stderr.strip().splitlines() == [f"error: {ssp}: {message}"]
