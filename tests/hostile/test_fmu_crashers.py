"""Hostile inputs that could crash the host, each in its own process (issue #10.1, 2, 4, 5).

Format strings in what reaches the host's logger, resource locations pythonfmu mis-decodes,
FMU state bytes of every malformed kind (including a pickle that would run a command) and
a huge step. Each asserts the exit code (no signal), the exact FMI status and message, and,
where a call is refused, that the FMU state did not change.
"""

from __future__ import annotations

import functools
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from fmu_cases import DISCARD, ERROR, OK, run_case, started, state_bytes

from softarm import fmustate

pytestmark = pytest.mark.slow  # each case in a fresh interpreter

# ---------------------------------------------------------------- 1: format strings

HOSTILE_NAMES = ["plant%n%n%n%n", "p%d.%d.%d.%d", "%s%s%s%s%s", "%999999999d", "100%",
                 "%%n", "%1$n", "a\u00e9%x%p"]


@pytest.mark.parametrize("name", HOSTILE_NAMES)
def test_instance_name_reaches_a_formatting_logger_as_text(built_fmus, name):
    code, result, err = run_case("instance_name", built_fmus, "SoftArmPlant", name)
    assert code == 0, err
    assert result["status"] == ERROR
    assert result["lines"] == ["fmi2SetReal: tau[1] = nan is not finite"]
    assert result["log"][0].startswith(f"SoftArmPlant '{name}': module ")


@pytest.mark.parametrize("name", HOSTILE_NAMES[:4])
def test_instance_name_reaches_a_raw_logger_escaped(built_fmus, name):
    """A host logger that does not format sees every '%' doubled, never a crash."""
    code, result, err = run_case("instance_name_raw_logger", built_fmus, "Gain", name)
    assert code == 0, err
    (status, text), = result["log"]
    assert status == OK
    assert text.startswith(f"Gain '{name.replace('%', '%%')}': module ")


# ---------------------------------------------------------------- 4: resource locations

FOLDERS = ["a+b", "caf\u00e9 \u00fc", "x%2By", "p%q", "sp ace", "%41%42", "\u4e2d\u6587+%"]


@pytest.mark.parametrize("form", ["uri", "raw", "single", "localhost", "path"])
@pytest.mark.parametrize("folder", FOLDERS)
def test_fmu_loads_from_any_resource_location(built_fmus, tmp_path, folder, form):
    where = tmp_path / folder / "unzip"
    code, result, err = run_case("resource_location", built_fmus, "Sensor", where, form)
    assert code == 0, err
    assert result["instantiated"], result["log"]
    # the FMU ran its own bundled script, found in the folder given (not a mangled one)
    module = result["module"].replace("%%", "%")
    assert Path(module).parent == where / "resources"
    assert Path(module).name.startswith("Sensor_")


def test_missing_resource_folder_fails_instantiation_clearly(built_fmus, tmp_path):
    code, result, err = run_case("resource_location", built_fmus, "Sensor",
                                 tmp_path / "a+b", "missing")
    assert code == 0, err
    assert not result["instantiated"]
    missing = (tmp_path / "a+b" / "no such folder").as_uri()
    assert result["log"] == [[ERROR, (
        f"fmi2Instantiate: fmuResourceLocation '{missing}' is not a folder holding the FMU's "
        f"resources (no slavemodule.txt in '{tmp_path / 'a+b' / 'no such folder'}')"
    ).replace("%", "%%")]]


def test_folder_pythonfmu_would_mangle_is_refused_clearly(built_fmus, tmp_path):
    code, result, err = run_case("resource_location", built_fmus, "Sensor",
                                 tmp_path / "a%20b", "raw")
    assert code == 0, err
    assert not result["instantiated"]
    assert result["log"] == [[ERROR, (
        f"fmi2Instantiate: pythonfmu cannot load an FMU from '{tmp_path / 'a%20b' / 'resources'}'"
        " (the path contains '%20' or 'file://'): extract it elsewhere").replace("%", "%%")]]


# ---------------------------------------------------------------- 2: FMU state bytes

REFUSED = "fmi2SetFMUstate: state refused, nothing changed: "
# bytes that are not a state of the FMU are refused where they are met (issue #21.9)
REFUSED_BYTES = "fmi2DeSerializeFMUstate: state refused, no FMU state made: "


class _RunsACommand:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


@functools.cache
def _valid_bytes(built_fmus, model) -> bytes:
    inst = started(built_fmus, model, name=f"valid_{model}")
    try:
        inst.fmu.doStep(0.0, 1e-3)
        return state_bytes(inst)
    finally:
        inst.close()


def _valid_state(built_fmus, model) -> fmustate.FmuState:
    """A real state of ``model`` after one step (taken in this process: it cannot crash)."""
    return fmustate.decode(_valid_bytes(built_fmus, model))


def _edited(state: fmustate.FmuState, edit) -> bytes:
    payload = fmustate.freeze(state.payload)
    edit(payload)
    return fmustate.encode(fmustate.FmuState(state.model, state.guid, payload, state.version))


def _json_edit(state: fmustate.FmuState, edit) -> bytes:
    body = json.loads(fmustate.encode(state)[len(fmustate.MAGIC):])
    edit(body)
    return fmustate.MAGIC + json.dumps(body).encode()


def _set(built_fmus, model, data: bytes, marker=""):
    code, result, err = run_case("set_state", built_fmus, model, data.hex(), marker)
    assert code == 0, err
    return result


def _assert_refused(result, reason):
    assert result["status"] == ERROR
    assert result["lines"] == [REFUSED_BYTES + reason]
    assert result["unchanged"]
    assert result["step_after"] == OK  # the instance goes on


def test_pickled_state_is_never_unpickled(built_fmus, tmp_path):
    marker = tmp_path / "pwned"
    data = pickle.dumps(_RunsACommand(marker))
    result = _set(built_fmus, "Gain", data, str(marker))
    assert not result["marker"]
    _assert_refused(result, "the bytes are not a valid FMU state: not a softarm-fmu-state "
                            f"(the first bytes are {data[:16]!r})")


@pytest.mark.parametrize("data, reason", [
    (b"", "not a softarm-fmu-state (the first bytes are b'')"),
    (b"garbage\x00\xff", "not a softarm-fmu-state (the first bytes are b'garbage\\x00\\xff')"),
    (fmustate.MAGIC + b"{", "softarm-fmu-state is not valid JSON: Expecting property name "
                            "enclosed in double quotes: line 1 column 2 (char 1)"),
    (fmustate.MAGIC + b"\xff\xfe", "softarm-fmu-state is not valid JSON: 'utf-8' codec can't "
                                   "decode byte 0xff in position 0: invalid start byte"),
    (fmustate.MAGIC + b"[]", "not a softarm-fmu-state"),
    (fmustate.MAGIC + b'{"format": "softarm-fmu-state", "version": 2}',
     "format version 2 is not supported (this FMU reads version 1)"),
    (fmustate.MAGIC + b'{"format": "softarm-fmu-state", "version": 1, "model": 1, "guid": ""}',
     "model and guid must be strings"),
    (fmustate.MAGIC + b'{"format": "softarm-fmu-state", "version": 1, "model": "Gain", '
                      b'"guid": "", "payload": NaN}', "NaN is not a finite number"),
    (fmustate.MAGIC + b'{"format": "softarm-fmu-state", "version": 1, "model": "Gain", '
                      b'"guid": "", "payload": ' + b'{"l": [' * 40 + b']}' * 40 + b'}',
     "state" + "[0]" * 33 + ": nested deeper than 32 levels"),
])
def test_malformed_bytes_are_refused(built_fmus, data, reason):
    _assert_refused(_set(built_fmus, "Gain", data),
                    f"the bytes are not a valid FMU state: {reason}")


def test_truncated_state_is_refused(built_fmus):
    data = fmustate.encode(_valid_state(built_fmus, "SoftArmPlant"))
    result = _set(built_fmus, "SoftArmPlant", data[:-7])
    assert result["lines"][0].startswith(REFUSED_BYTES + "the bytes are not a valid FMU state: "
                                         "softarm-fmu-state is not valid JSON: ")
    _assert_refused(result, result["lines"][0][len(REFUSED_BYTES):])


@pytest.mark.parametrize("source, target", [("Sensor", "Gain"),
                                            ("SoftArmPlant", "HighGainObserver"),
                                            ("PDFLController", "PassivityController")])
def test_state_of_another_model_is_refused(built_fmus, source, target):
    code, result, err = run_case("state_of", built_fmus, source, target)
    assert code == 0, err
    _assert_refused(result, f"it is a state of the model {source!r}, this FMU is {target!r}")


def test_state_of_another_build_is_refused(built_fmus):
    state = _valid_state(built_fmus, "Gain")
    other = fmustate.encode(fmustate.FmuState(state.model, "{another-build}", state.payload))
    _assert_refused(_set(built_fmus, "Gain", other),
                    f"it is a state of the build with GUID '{{another-build}}', this FMU's "
                    f"GUID is {state.guid!r}")


def _set_at(path, value):
    def edit(payload):
        node = payload
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


def _delete(path):
    def edit(payload):
        node = payload
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return edit


PAYLOAD_CASES = [
    ("SoftArmPlant", _set_at(["variables", "q"], np.zeros(2)),
     "state.variables.q has shape (2,), this FMU's has (3,)"),
    ("SoftArmPlant", _set_at(["variables", "m"], 1), "state.variables.m is an int, this FMU's "
                                                     "is a float"),
    ("SoftArmPlant", _set_at(["variables", "hysteresis"], 1.0),
     "state.variables.hysteresis is a float, this FMU's is a bool"),
    ("SoftArmPlant", _set_at(["variables", "K"], [1.0, 2.0, 3.0]),
     "state.variables.K is a list, this FMU's is a float array"),
    ("Sensor", _set_at(["variables", "seed"], True), "state.variables.seed is a bool, this "
                                                     "FMU's is an int"),
    ("Gain", _set_at(["variables", "own_method"], 1.0),
     "state.variables has keys ['h_max', 'hold', 'integral', 'integral0', 'k', 'noise', "
     "'own_method', 'sections', 'seed', 'u', 'u_max', 'y'], this FMU's has ['h_max', 'hold', "
     "'integral', 'integral0', 'k', 'noise', 'sections', 'seed', 'u', 'u_max', 'y'] (unknown "
     "['own_method'])"),
    ("Gain", _delete(["internal", "rng"]),
     "state.internal has keys [], this FMU's has ['rng'] (missing ['rng'])"),
    ("AdaptivePassivityController", _set_at(["internal", "controller"],
                                            np.zeros(2)),
     "state.internal.controller has shape (2,), this FMU's has (6,)"),
    ("TrajectoryGenerator", _set_at(["internal", "time"], "0"),
     "state.internal.time is a str, this FMU's is a float"),
    ("Sensor", _set_at(["internal", "sensor", "rng", "state"], 5),
     "state.internal.sensor.rng.state is an int, this FMU's is a dict"),
]


@pytest.mark.parametrize("model, edit, reason", PAYLOAD_CASES)
def test_state_not_like_the_instance_is_refused_whole(built_fmus, model, edit, reason):
    result = _set(built_fmus, model, _edited(_valid_state(built_fmus, model), edit))
    _assert_refused(result, reason)


@pytest.mark.parametrize("model, path, token, reason", [
    ("Gain", ["variables", "k"], b"1e400", "state.variables.k = inf is not finite"),
    ("TrajectoryGenerator", ["base", "time"], b"-1e400", "state.base.time = -inf is not finite"),
    ("HighGainObserver", ["internal", "x_hat", 0], b"1e999",
     "state.internal.x_hat[0] = inf is not finite"),
    ("SoftArmPlant", ["variables", "q", 2], b"-2e308", "state.variables.q[2] = -inf is not finite"),
])
def test_infinite_number_in_the_bytes_is_refused(built_fmus, model, path, token, reason):
    """JSON has no infinity, but a number beyond the float range parses as one."""
    def edit(body):
        node = body["payload"]
        for key in path:
            node = node["d"][key] if isinstance(key, str) else node
        if isinstance(path[-1], int):
            node["v"][path[-1]] = "__INF__"
        else:
            node["f"] = "__INF__"
    data = _json_edit(_valid_state(built_fmus, model), edit).replace(b'"__INF__"', token)
    _assert_refused(_set(built_fmus, model, data), reason)


@pytest.mark.parametrize("value, reason", [
    (2**200, "fmi2SetFMUstate: state refused, nothing changed: OverflowError: Python int too "
             "large to convert to C long"),
    ("MT19937", None),
])
def test_state_the_model_refuses_after_the_checks_is_rolled_back(built_fmus, value, reason):
    """restore_internal_state may still refuse a value (numpy's generator does): the
    snapshot is put back, so nothing changes."""
    path = (["internal", "sensor", "rng", "state", "state"] if isinstance(value, int)
            else ["internal", "sensor", "rng", "bit_generator"])
    result = _set(built_fmus, "Sensor", _edited(_valid_state(built_fmus, "Sensor"),
                                                _set_at(path, value)))
    assert result["status"] == ERROR and result["unchanged"] and result["step_after"] == OK
    text, = result["lines"]
    if reason is None:
        assert text.startswith(REFUSED + "ValueError: state must be for a PCG64 RNG (")
    else:
        assert text.startswith(reason + " (")


def test_valid_state_round_trips_bit_identically_in_a_fresh_process(built_fmus):
    data = fmustate.encode(_valid_state(built_fmus, "AdaptivePassivityController"))
    result = _set(built_fmus, "AdaptivePassivityController", data)
    assert result["status"] == OK and result["lines"] == []


# ---------------------------------------------------------------- 5: work per doStep

@pytest.mark.parametrize("model, h, steps", [("SoftArmPlant", 1e6, "1e+09"),
                                             ("HighGainObserver", 1e6, "1e+09"),
                                             ("SoftArmPlant", 10.001, "1e+04")])
def test_huge_step_is_discarded_naming_the_limit(built_fmus, model, h, steps):
    code, result, err = run_case("huge_step", built_fmus, model, h, timeout=30)
    assert code == 0, err
    assert result["status"] == DISCARD and result["unchanged"]
    assert result["lines"] == [
        f"fmi2DoStep: t = 0, h = {h:.3g}: step rejected: it needs {steps} internal steps "
        "(h / max_step, max_step = 0.001 s), more than the limit of 10000 per fmi2DoStep; "
        "use communication steps of at most 10 s"]
