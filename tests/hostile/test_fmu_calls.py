"""Hostile inputs, step sizes, parameters and calling sequences on every real FMU (in process:
none of these can crash the host any more than the FMU's own refusal; issue #10.8, 9, 11, 12).

Each asserts the exact status and log line and that the refused call changed nothing (the
serialized FMU state, or the continuation compared with an untouched instance).
"""

from __future__ import annotations

import math
import re
import shutil
import sys

import numpy as np
import pytest
from fmi_testing import TEST_FMU_SCRIPTS
from fmu_cases import (
    DISCARD,
    ERROR,
    MODELS,
    OK,
    call,
    instance,
    names,
    outputs,
    started,
    state_bytes,
)

SEQ = "calling sequence"
FMI_SM = "(FMI 2.0 co-simulation state machine); nothing changed"



def _started(built_fmus, closing, model, values=None):
    inst = started(built_fmus, model, values)
    closing.append(inst)
    return inst


# ---------------------------------------------------------------- step sizes (9)

@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.slow
def test_step_size_not_positive_and_finite_is_a_calling_sequence_error(built_fmus, closing,
                                                                      model, h):
    inst = _started(built_fmus, closing, model)
    inst.fmu.doStep(0.0, 1e-3)
    before = state_bytes(inst)
    status, lines = call(inst, inst.fmu.doStep, 1e-3, h)
    assert status == ERROR
    assert lines == [f"fmi2DoStep: {SEQ}: communicationStepSize = {h!r} must be a finite "
                     "number > 0; nothing changed"]
    assert state_bytes(inst) == before
    assert call(inst, inst.fmu.doStep, 1e-3, 1e-3)[0] == OK  # goes on from where it was


@pytest.mark.parametrize("t, shown", [(0.5, "0.5"), (-1e-3, "-0.001"), (1.0001e-3, None)])
@pytest.mark.parametrize("model", MODELS)
def test_step_not_starting_where_the_last_one_ended_is_refused(built_fmus, closing, model, t,
                                                               shown):
    inst = _started(built_fmus, closing, model)
    inst.fmu.doStep(0.0, 1e-3)
    before = state_bytes(inst)
    status, lines = call(inst, inst.fmu.doStep, t, 1e-3)
    assert status == ERROR
    assert lines == [f"fmi2DoStep: {SEQ}: expected currentCommunicationPoint = 0.001 (the end "
                     f"of the previous step) but was {shown or f'{t:.17g}'}; nothing changed"]
    assert state_bytes(inst) == before


@pytest.mark.parametrize("model", MODELS)
def test_step_at_a_non_finite_time_is_refused(built_fmus, closing, model):
    inst = _started(built_fmus, closing, model)
    before = state_bytes(inst)
    status, lines = call(inst, inst.fmu.doStep, math.nan, 1e-3)
    assert status == ERROR
    assert lines == [f"fmi2DoStep: {SEQ}: currentCommunicationPoint = nan is not finite; "
                     "nothing changed"]
    assert state_bytes(inst) == before


def test_step_times_rounded_differently_by_the_host_are_accepted(built_fmus, closing):
    """t_k = k h (libcosim, the master) after steps that ended at (k-1) h + h."""
    inst = _started(built_fmus, closing, "SoftArmPlant")
    for k in range(10):
        assert call(inst, inst.fmu.doStep, k * 0.1, 0.1)[0] == OK


# ---------------------------------------------------------------- calling sequence (9 x 8)

def _fresh(built_fmus, closing, model):
    inst = instance(built_fmus, model)
    closing.append(inst)
    return inst


def _writable(inst) -> str:
    return (names(inst, "input") or names(inst, "parameter"))[0]


SEQUENCES = {
    # name: (calls made first, the refused call, phase text in the message)
    "doStep before initialization": (
        [], lambda i: i.fmu.doStep(0.0, 1e-3), "fmi2DoStep",
        "before fmi2EnterInitializationMode"),
    "doStep in initialization mode": (
        ["setup", "enter"], lambda i: i.fmu.doStep(0.0, 1e-3), "fmi2DoStep",
        "in initialization mode"),
    "getReal before initialization mode": (
        ["setup"], lambda i: i.get(names(i, "output")[:1]), "fmi2GetReal",
        "before fmi2EnterInitializationMode"),
    "exitInitializationMode before enter": (
        ["setup"], lambda i: i.fmu.exitInitializationMode(), "fmi2ExitInitializationMode",
        "before fmi2EnterInitializationMode"),
    "enterInitializationMode twice": (
        ["setup", "enter"], lambda i: i.fmu.enterInitializationMode(),
        "fmi2EnterInitializationMode", "in initialization mode"),
    "exitInitializationMode twice": (
        ["setup", "enter", "exit"], lambda i: i.fmu.exitInitializationMode(),
        "fmi2ExitInitializationMode", "after fmi2ExitInitializationMode"),
    "setupExperiment in step mode": (
        ["setup", "enter", "exit"], lambda i: i.fmu.setupExperiment(startTime=5.0),
        "fmi2SetupExperiment", "after fmi2ExitInitializationMode"),
    "setupExperiment in initialization mode": (
        ["setup", "enter"], lambda i: i.fmu.setupExperiment(startTime=5.0),
        "fmi2SetupExperiment", "in initialization mode"),
    "doStep after terminate": (
        ["setup", "enter", "exit", "step", "terminate"], lambda i: i.fmu.doStep(1e-3, 1e-3),
        "fmi2DoStep", "after fmi2Terminate"),
    "setReal after terminate": (
        ["setup", "enter", "exit", "terminate"], lambda i: i.set({_writable(i): 1.0}),
        "fmi2SetReal", "after fmi2Terminate"),
    "terminate twice": (
        ["setup", "enter", "exit", "terminate"], lambda i: i.fmu.terminate(), "fmi2Terminate",
        "after fmi2Terminate"),
}
STEPS = {"setup": lambda i: i.fmu.setupExperiment(startTime=0.0),
         "enter": lambda i: i.fmu.enterInitializationMode(),
         "exit": lambda i: i.fmu.exitInitializationMode(),
         "step": lambda i: i.fmu.doStep(0.0, 1e-3),
         "terminate": lambda i: i.fmu.terminate()}


def _continue(inst, done):
    """Finish the normal sequence from where ``done`` left off; the outputs after one step."""
    for name in ("setup", "enter", "exit", "step"):
        if name not in done:
            STEPS[name](inst)
    return outputs(inst)


@pytest.mark.parametrize("sequence", list(SEQUENCES))
@pytest.mark.parametrize("model", MODELS)
def test_call_out_of_sequence_is_refused_and_changes_nothing(built_fmus, closing, model,
                                                             sequence):
    first, bad, fmi_call, phase = SEQUENCES[sequence]
    inst = _fresh(built_fmus, closing, model)
    for name in first:
        STEPS[name](inst)
    seen = outputs(inst) if "terminate" in first else None
    status, lines = call(inst, bad, inst)
    assert status == ERROR
    assert lines == [f"{fmi_call}: {SEQ}: not allowed {phase} {FMI_SM}"]
    if seen is not None:
        np.testing.assert_array_equal(outputs(inst), seen)
    else:  # the continuation is the one of an instance that never saw the call
        np.testing.assert_array_equal(_continue(inst, first),
                                      _continue(_fresh(built_fmus, closing, model), []))


# ---------------------------------------------------------------- setupExperiment values

@pytest.mark.parametrize("kwargs, text", [
    ({"startTime": math.nan}, "startTime = nan is not finite"),
    ({"startTime": math.inf}, "startTime = inf is not finite"),
    ({"startTime": 0.0, "stopTime": math.nan}, "stopTime = nan is not finite"),
    ({"startTime": 1.0, "stopTime": 0.5}, "stopTime = 0.5 < startTime = 1.0"),
    ({"startTime": 0.0, "tolerance": math.nan}, "tolerance = nan is not finite"),
])
@pytest.mark.parametrize("model", ["TrajectoryGenerator", "SoftArmPlant"])
def test_setup_experiment_with_bad_times_is_refused(built_fmus, closing, model, kwargs, text):
    inst = _fresh(built_fmus, closing, model)
    status, lines = call(inst, inst.fmu.setupExperiment, **kwargs)
    assert status == ERROR and lines == [f"fmi2SetupExperiment: {text}; nothing changed"]
    # the instance is still at its defaults (start time 0)
    np.testing.assert_array_equal(_continue(inst, []),
                                  _continue(_fresh(built_fmus, closing, model), []))


# ---------------------------------------------------------------- non-finite results (8, 12)

@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("model", ["PDFLController", "PassivityController",
                                   "AdaptivePassivityController"])
def test_huge_inputs_never_give_ok_with_a_nan_force(built_fmus, closing, model, sign):
    inst = _started(built_fmus, closing, model)
    outputs(inst)
    v = sign * 1e308
    inst.set({n: v for n in names(inst, "input")})
    before = state_bytes(inst)  # holds the outputs, computed from the old inputs
    status, lines = call(inst, inst.get, ["tau[1]"])
    big = f"[{v:.6g}, {v:.6g}, {v:.6g}]"
    assert status == ERROR
    if sign < 0:  # q = -1e308 leaves no arc length: the model refuses q before any force
        assert len(lines) == 1 and re.fullmatch(
            re.escape(f"fmi2GetReal: ValueError: q = {[v] * 3}: arc length L = -inf m must "
                      "be > 0 (") + r"blocks\.py:\d+ in compute_outputs\)", lines[0]), lines
    else:
        assert lines == [f"fmi2GetReal: tau[1] = nan is not finite (largest of what it depends "
                         f"on: q_d = {big}, qd_d = {big}, qdd_d = {big}, q = {big}); outputs "
                         "kept at their previous values"]
    assert state_bytes(inst) == before


def test_adaptive_step_that_would_make_the_estimates_infinite_is_discarded(built_fmus,
                                                                          closing):
    inst = _started(built_fmus, closing, "AdaptivePassivityController")
    theta = inst.get([f"theta_hat[{i}]" for i in range(1, 7)])
    before = state_bytes(inst)
    inst.set({"q_d[1]": 1e200})
    status, lines = call(inst, inst.fmu.doStep, 0.0, 1e-3)
    assert status == DISCARD
    assert lines == ["fmi2DoStep: t = 0, h = 0.001: step rejected: the new state is not finite: "
                     "internal.controller[3] = inf (largest inputs and parameters: q_d = [1e+200,"
                     " 0, 0], gamma = [100000, 100000, 100000], K_hat = [1700, 1700, 1700], "
                     "tau_max = [500, 500, 500]); state unchanged"]
    inst.set({"q_d[1]": 0.0})
    assert state_bytes(inst) != before  # the input changed ...
    np.testing.assert_array_equal(inst.get([f"theta_hat[{i}]" for i in range(1, 7)]), theta)
    assert call(inst, inst.fmu.doStep, 0.0, 1e-3)[0] == OK  # ... the estimates did not


@pytest.mark.parametrize("method", [1, 2])
def test_plant_overflow_at_1e9_newton_is_a_discard_not_an_error(built_fmus, closing, method):
    """README: a state the model cannot represent is fmi2Discard, so --rollback can act.
    The fixed ROS2 step (method 2) overflows; the error-controlled default resolves the
    violent transient in ever smaller steps until the work bound discards the step."""
    inst = _started(built_fmus, closing, "SoftArmPlant", {"method": method})
    inst.set({f"tau[{i}]": 1e9 for i in (1, 2, 3)})
    t, status = 0.0, OK
    while status == OK and t < 0.05:
        before = state_bytes(inst)
        status, lines = call(inst, inst.fmu.doStep, t, 1e-3)
        t += 1e-3 if status == OK else 0.0
    assert status == DISCARD
    line, = lines
    assert line.startswith(f"fmi2DoStep: t = {t:.9g}, h = 0.001: step rejected: ")
    if method == 1:
        assert line.endswith(": step rejected: more than 1020 internal steps in one call of "
                             "0.001 s (the work bound per step); state unchanged"), line
    assert ("OverflowError" in line or "ZeroDivisionError" in line or "not finite" in line
            or method == 1)
    assert line.endswith("; state unchanged")
    assert state_bytes(inst) == before


def test_sensor_noise_that_overflows_is_refused_naming_the_parameter(built_fmus, closing):
    inst = instance(built_fmus, "Sensor")
    closing.append(inst)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set({"noise_std": 1e308, "seed": 3})
    status, lines = call(inst, inst.fmu.exitInitializationMode)
    assert status == ERROR
    # the Integer seed is not a candidate cause; the Real ones are named, largest first
    assert lines == ["fmi2ExitInitializationMode: y[1] = inf is not finite (largest of what "
                     "it depends on: noise_std = 1e+308, q = [0, 0, 0]); outputs kept at their "
                     "previous values"]
    assert call(inst, inst.get, ["y[1]"])[0] == ERROR  # never an OK with y = inf


@pytest.mark.parametrize("parameter, value, text", [
    ("rate", 1e200, "qdd_d[1] = nan"),
    ("radius", 1e308, "q_d[1] = nan"),
    ("centre[3]", 1e308, "q_d[1] = "),
])
def test_trajectory_parameters_giving_a_non_finite_path_are_refused(built_fmus, closing,
                                                                    parameter, value, text):
    inst = instance(built_fmus, "TrajectoryGenerator")
    closing.append(inst)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set({parameter: value})
    status, lines = call(inst, inst.fmu.exitInitializationMode)
    assert status == ERROR
    line, = lines
    assert line.startswith("fmi2ExitInitializationMode: invalid parameters: ")
    assert text in line and f"{value}" in line
    assert call(inst, inst.fmu.doStep, 0.0, 1e-3)[0] == ERROR  # and it does not step


# ---------------------------------------------------------------- 11: two builds, one process

@pytest.mark.slow
def test_two_builds_of_one_fmu_each_run_their_own_code(built_fmus, tmp_path, closing):
    """A second build of Gain whose law differs (y = 3 k u) loaded next to the first one."""
    from cosim.runtime.build import build_all

    scripts = tmp_path / "scripts"
    scripts.mkdir()
    source = (TEST_FMU_SCRIPTS / "Gain.py").read_text()
    changed = source.replace("np.multiply(self.k, self.u, out=self.y)",
                             "np.multiply(3 * self.k, self.u, out=self.y)")
    assert changed != source
    (scripts / "Gain.py").write_text(changed)
    out = tmp_path / "second"
    build_all(out, script_dir=scripts, verbose=False)
    first = _started(built_fmus, closing, "Gain")
    second = _started(out, closing, "Gain")
    for inst in (first, second):
        inst.set({"u[1]": 1.0})
    assert first.get(["y[1]"])[0] == 2.0
    assert second.get(["y[1]"])[0] == 6.0
    modules = {m for m in sys.modules if m.startswith("Gain_")}
    assert len(modules) >= 2


@pytest.mark.slow
def test_state_of_one_build_is_refused_by_the_other(built_fmus, tmp_path, closing):
    out = tmp_path / "copy"
    out.mkdir()
    from cosim.runtime.build import build_all

    build_all(out, names=["Gain"], script_dir=TEST_FMU_SCRIPTS, verbose=False)  # a new GUID
    a, b = _started(built_fmus, closing, "Gain"), _started(out, closing, "Gain")
    before = state_bytes(b)
    state = a.fmu.getFMUState()
    status, lines = call(b, b.fmu.setFMUState, state)
    a.fmu.freeFMUState(state)
    assert status == ERROR
    assert lines[0].startswith("fmi2SetFMUstate: state refused, nothing changed: it is a state "
                               "of the build with GUID ")
    assert state_bytes(b) == before
    shutil.rmtree(out)


# ---------------------------------------------------------------- non-finite inputs (held)

@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("model", [m for m in MODELS if m != "TrajectoryGenerator"])
def test_non_finite_input_is_refused_with_its_name(built_fmus, closing, model, value):
    inst = _started(built_fmus, closing, model)
    before = state_bytes(inst)
    name = names(inst, "input")[-1]
    status, lines = call(inst, inst.set, {name: value})
    assert status == ERROR and lines == [f"fmi2SetReal: {name} = {value!r} is not finite"]
    assert state_bytes(inst) == before


# ---------------------------------------------------------------- FMU state round trip

@pytest.mark.parametrize("model", MODELS)
def test_save_restore_and_serialization_continue_bit_identically(built_fmus, closing, model):
    inst = _started(built_fmus, closing, model)
    inputs = names(inst, "input")

    def run(k0, n):
        rows = []
        for k in range(k0, k0 + n):
            inst.set({x: 0.01 * math.sin(k + j) for j, x in enumerate(inputs)})
            inst.fmu.doStep(k * 1e-3, 1e-3)
            rows.append(outputs(inst))
        return np.array(rows)

    run(0, 3)
    data = state_bytes(inst)
    first = run(3, 5)
    state = inst.fmu.deSerializeFMUstate(data)
    inst.fmu.setFMUState(state)
    inst.fmu.freeFMUState(state)
    assert np.array_equal(run(3, 5), first)
    assert state_bytes(inst) != data  # it moved on again
