"""Shared helpers of the hostile FMU tests: real built FMUs driven through fmpy.

In process: :func:`instance` / :func:`started` give a :class:`cosim.runtime.fmu.FmuInstance`
(logging
on, messages captured), :func:`call` runs one FMI call and returns its status and the log
lines it produced, :func:`state_bytes` the serialized FMU state (to check that a refused call
changed nothing).

In a subprocess (cases that could crash the host): :func:`run_case` runs one of the
``case_*`` functions of this module as ``python fmu_cases.py NAME ARGS_JSON`` with a timeout
and returns what it printed as JSON on its last line, plus the exit code.
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
)

ROOT = Path(__file__).resolve().parents[2]
for _p in (ROOT, ROOT / "components"):  # this checkout, also in a subprocess
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from cosim.runtime.fmu import FmuInstance, load_description  # noqa: E402

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
MODELS = ("AdaptivePassivityController", "Gain", "HighGainObserver", "KinematicController",
          "PDFLController", "PassivityController", "Sensor", "SoftArmPlant",
          "TrajectoryGenerator")
STEPPING_MODELS = MODELS  # every FMU steps


def instance(fmu_dir: Path, model: str, name: str | None = None) -> FmuInstance:
    """A fresh instance of ``model`` (instantiated, logging on)."""
    return FmuInstance(Path(fmu_dir) / f"{model}.fmu", name or f"{model}_{id(object())}")


def started(fmu_dir: Path, model: str, values: dict | None = None,
            name: str | None = None) -> FmuInstance:
    """An instance set up at t = 0, ``values`` set in initialization mode, in step mode."""
    inst = instance(fmu_dir, model, name)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    if values:
        inst.set(values)
    inst.fmu.exitInitializationMode()
    return inst


def call(inst: FmuInstance, fn, *args, **kwargs) -> tuple[int, list[str]]:
    """(status, the log lines of this call) of ``fn(*args)``."""
    before = len(inst.messages)
    try:
        fn(*args, **kwargs)
        status = OK
    except FMICallException as exc:
        status = exc.status
    return status, [m for _, m in inst.messages[before:]]


def names(inst: FmuInstance, causality: str) -> list[str]:
    return [v.name for v in inst.description.modelVariables
            if v.causality == causality and v.type == "Real"]


def state_bytes(inst: FmuInstance) -> bytes:
    """The serialized FMU state (everything the instance would restore)."""
    state = inst.fmu.getFMUState()
    try:
        return bytes(inst.fmu.serializeFMUstate(state))
    finally:
        inst.fmu.freeFMUState(state)


def set_state_bytes(inst: FmuInstance, data: bytes) -> tuple[int, list[str]]:
    """Deserialize ``data`` and set it: (worst status of the two calls, log lines)."""
    before = len(inst.messages)
    status = OK
    try:
        state = inst.fmu.deSerializeFMUstate(data)
    except FMICallException as exc:
        return exc.status, [m for _, m in inst.messages[before:]]
    try:
        inst.fmu.setFMUState(state)
    except FMICallException as exc:
        status = exc.status
    finally:
        inst.fmu.freeFMUState(state)
    return status, [m for _, m in inst.messages[before:]]


def outputs(inst: FmuInstance) -> np.ndarray:
    return inst.get(names(inst, "output"))


# ---------------------------------------------------------------- subprocess cases
def run_case(case: str, *args, timeout: float = 60.0) -> tuple[int, dict | None, str]:
    """Run ``case_<case>(*args)`` in a fresh interpreter: (exit code, its JSON result or
    None, stderr). A crash shows as a negative exit code (the signal). The child's TMPDIR is
    a folder of its own, removed after it: what a case or a crash leaves there goes too."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "components")]))
    with tempfile.TemporaryDirectory(prefix="fmu_case_") as tmpdir:
        env["TMPDIR"] = tmpdir
        proc = subprocess.run([sys.executable, __file__, case, json.dumps(
            [str(a) if isinstance(a, Path) else a for a in args])], capture_output=True,
            text=True, timeout=timeout, env=env)
    lines = proc.stdout.strip().splitlines()
    result = json.loads(lines[-1]) if proc.returncode == 0 and lines else None
    return proc.returncode, result, proc.stderr


def _raw_logger(records: list):
    """A host logger that does NOT format (ctypes cannot be variadic): it sees the text."""
    def log(env, instance, status, category, message):
        records.append([status, message.decode("utf-8", "replace") if message else ""])
    return fmi2CallbackLoggerTYPE(log)


def _recording_logger(records: list):
    """As :func:`_raw_logger`, recording (status, category, text)."""
    def log(env, instance, status, category, message):
        records.append((status, category.decode() if category else None,
                        message.decode("utf-8", "replace") if message else ""))
    return fmi2CallbackLoggerTYPE(log)


class LowLevel:
    """The FMU ``fmu`` instantiated through fmpy's low-level API with ``guid`` (default: its
    own) and ``logging_on``, and a host logger that records ``(status, category, text)``
    without formatting (a '%' arrives doubled); from ``unzip`` if given (a folder the test
    extracted it to), else from fmpy's whole extraction. ``instantiated`` is False when
    fmi2Instantiate returned NULL."""

    def __init__(self, fmu: Path, guid: str | None = None, logging_on: bool = False,
                 name: str = "low", unzip: Path | None = None) -> None:
        self.description, extracted = load_description(fmu)
        unzip = str(unzip) if unzip is not None else extracted
        md = self.description
        self.records: list[tuple[int, str | None, str]] = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = _recording_logger(self.records)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=md.guid if guid is None else guid, unzipDirectory=unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=name)
        try:
            self.fmu.instantiate(callbacks=self.callbacks, loggingOn=logging_on)
            self.instantiated = True
        except Exception:  # fmpy: "Failed to instantiate model"
            self.instantiated = False

    def close(self) -> None:
        if self.instantiated:
            try:
                self.fmu.terminate()
            except FMICallException:
                pass
            self.fmu.freeInstance()
        else:
            self.fmu.freeLibrary()
        self.instantiated = False


def case_instance_name(fmu_dir: str, model: str, name: str) -> dict:
    """Instantiate with ``name`` (logging on, fmpy's formatting logger proxy), run a short
    session that logs (setup, a refused non-finite input) and report the log."""
    inst = instance(Path(fmu_dir), model, name)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    first_input = names(inst, "input")[:1] or names(inst, "parameter")[:1]
    status, lines = call(inst, inst.fmu.setReal, inst.refs(first_input), [float("nan")])
    inst.fmu.exitInitializationMode()
    log = [m for _, m in inst.messages]
    inst.close()
    return {"status": status, "lines": lines, "log": log}


def case_instance_name_raw_logger(fmu_dir: str, model: str, name: str) -> dict:
    """As case_instance_name, with a host logger that does not format (no logger proxy)."""
    md = read_model_description(str(Path(fmu_dir) / f"{model}.fmu"))
    unzip = extract(str(Path(fmu_dir) / f"{model}.fmu"))
    records: list = []
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _raw_logger(records)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=model,
                    instanceName=name)
    fmu.instantiate(callbacks=callbacks, loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.terminate()
    fmu.freeInstance()
    return {"log": records}


def case_resource_location(fmu_dir: str, model: str, folder: str, form: str) -> dict:
    """Extract ``model`` into ``folder`` and instantiate it with the resource location
    written as ``form`` (uri: pathlib's percent-encoded file URI; raw: ``file://`` + the
    path unencoded; single: ``file:/`` + encoded path; localhost: ``file://localhost/``...;
    path: the plain path; missing: a folder that does not exist), then step once."""
    from urllib.parse import quote

    fmu_file = Path(fmu_dir) / f"{model}.fmu"
    md = read_model_description(str(fmu_file))
    Path(folder).mkdir(parents=True, exist_ok=True)
    extract(str(fmu_file), unzipdir=folder)
    resources = Path(folder, "resources")
    if form == "missing":
        resources = Path(folder, "no such folder")
    location = {"uri": lambda p: p.as_uri(), "raw": lambda p: "file://" + str(p),
                "single": lambda p: "file:" + quote(str(p)),
                "localhost": lambda p: "file://localhost" + quote(str(p)),
                "path": str, "missing": lambda p: p.as_uri()}[form](resources)
    records: list = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=model,
                    instanceName="located")
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _raw_logger(records)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu.callbacks = callbacks
    component = fmu.fmi2Instantiate(b"located", 1, md.guid.encode(), location.encode(),
                                    ctypes.byref(callbacks), 0, 1)
    result = {"instantiated": bool(component), "log": records, "location": location}
    if component:
        fmu.component = component
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 1e-3)
        result["module"] = next((m.split(": module ")[1].split(", package ")[0]
                                 for _, m in records if ": module " in m), "")
        fmu.terminate()
        fmu.freeInstance()
    return result


def case_set_state(fmu_dir: str, model: str, data_hex: str, marker: str = "") -> dict:
    """Start ``model``, step it twice, then deserialize and set the bytes ``data_hex``:
    report the status, the log lines, whether the state changed and whether ``marker``
    (a file a malicious state would create) exists."""
    inst = started(Path(fmu_dir), model)
    inst.fmu.doStep(0.0, 1e-3)
    inst.fmu.doStep(1e-3, 1e-3)
    before = state_bytes(inst)
    status, lines = set_state_bytes(inst, bytes.fromhex(data_hex))
    after = state_bytes(inst)
    ok_after = call(inst, inst.fmu.doStep, 2e-3, 1e-3)[0]
    inst.close()
    return {"status": status, "lines": lines, "unchanged": before == after,
            "step_after": ok_after, "marker": bool(marker) and Path(marker).exists()}


def case_state_of(fmu_dir: str, source: str, target: str) -> dict:
    """The serialized state of a started ``source`` set into a started ``target``."""
    data = state_bytes(started(Path(fmu_dir), source, name="source"))
    return case_set_state(fmu_dir, target, data.hex())


def case_huge_step(fmu_dir: str, model: str, h: float) -> dict:
    inst = started(Path(fmu_dir), model)
    before = state_bytes(inst)
    status, lines = call(inst, inst.fmu.doStep, 0.0, h)
    return {"status": status, "lines": lines, "unchanged": state_bytes(inst) == before}


def _rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise KeyError("VmRSS")


def case_state_reuse(fmu_dir: str, model: str, calls: int) -> dict:
    """Start ``model`` and step it, then ``calls`` times fmi2GetFMUstate into the same
    FMUstate variable (the host hands back the state it got before: FMI 2.0's re-use) and
    fmi2SetFMUstate of it. Reports whether every call returned the first pointer, how many
    pointers there were, and the growth of the resident memory over the loop (after a
    warm-up of a tenth of it)."""
    inst = started(Path(fmu_dir), model)
    inst.fmu.doStep(0.0, 1e-3)
    fmu, component = inst.fmu, inst.fmu.component
    state = fmi2FMUstate()
    fmu.fmi2GetFMUstate(component, ctypes.byref(state))
    first, seen = state.value, set()

    def loop(n: int) -> None:
        for _ in range(n):
            fmu.fmi2GetFMUstate(component, ctypes.byref(state))
            seen.add(state.value)
            fmu.fmi2SetFMUstate(component, state)

    loop(calls // 10)
    before = _rss_kb()
    loop(calls)
    growth = _rss_kb() - before
    fmu.freeFMUstate(state)
    inst.close()
    return {"same_pointer": seen == {first}, "pointers": len(seen), "growth_kb": growth}


def case_deserialize(fmu_dir: str, model: str, data_hex: str) -> dict:
    """Start ``model``, step it, fmi2DeSerializeFMUstate the bytes ``data_hex`` (status, log
    lines, whether a state came back), then hand fmi2SetFMUstate what came back, as a host
    that ignores the status would (status, log lines), and check that the instance is
    unchanged and steps on."""
    inst = started(Path(fmu_dir), model)
    inst.fmu.doStep(0.0, 1e-3)
    before = state_bytes(inst)
    data = bytes.fromhex(data_hex)
    state = fmi2FMUstate()
    buffer = ctypes.create_string_buffer(data, size=len(data))
    status, lines = call(inst, inst.fmu.fmi2DeSerializeFMUstate, inst.fmu.component, buffer,
                         len(data), ctypes.byref(state))
    made = state.value is not None
    set_status, set_lines = call(inst, inst.fmu.setFMUstate, state)
    unchanged = state_bytes(inst) == before
    step_after = call(inst, inst.fmu.doStep, 1e-3, 1e-3)[0]
    if made:
        inst.fmu.freeFMUstate(state)
    inst.close()
    return {"status": status, "lines": lines, "made": made, "set_status": set_status,
            "set_lines": set_lines, "unchanged": unchanged, "step_after": step_after}


if __name__ == "__main__":
    result = globals()[f"case_{sys.argv[1]}"](*json.loads(sys.argv[2]))
    print(json.dumps(result))
