"""One FMI 2.0 co-simulation instance loaded through fmpy's low-level API, with its log.

The master and the tests talk to FMUs through this class only: value references are resolved
once by name, and reads and writes are batched (one fmi2GetReal / fmi2SetReal per call), since
each FMI call costs microseconds.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from fmpy import calloc, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

from cosim.runtime import interrupt, scratch

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
STATUS_NAMES = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")

_UNZIPPED: dict[str, tuple[object, str]] = {}

# fmpy's logger proxy keeps ONE process-wide Python callback (the last one registered), so
# every instance gets the same dispatcher, which routes each message by its instance name.
_LOG_TARGETS: dict[str, FmuInstance] = {}
_ORPHAN_MESSAGES: list[tuple[str, int, str]] = []


def _dispatch(env, instance, status, category, message):
    name = instance.decode(errors="replace") if instance else ""
    text = message.decode(errors="replace") if message else ""
    target = _LOG_TARGETS.get(name)
    if target is not None:
        target.messages.append((status, text))
    else:
        _ORPHAN_MESSAGES.append((name, status, text))


_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)


def read_description(fmu_path: str | Path):
    """The modelDescription of an FMU file (fmpy's reader); ValueError
    (scratch.ArchiveError) naming the file when it is not an FMU."""
    try:
        return read_model_description(str(fmu_path))
    except Exception as exc:  # fmpy raises bare Exceptions, zipfile and lxml errors
        raise scratch.ArchiveError(f"{fmu_path}: not a valid FMU ({exc})") from None


def load_description(fmu_path: str | Path):
    """(modelDescription, unzip directory) of an FMU, extracted once per process into a
    scratch folder (bounded, removed at exit: :mod:`cosim.runtime.scratch`); an FMU already
    extracted
    (a folder, e.g. a campaign worker's copy) is used in place. FileNotFoundError or
    ValueError (scratch.ArchiveError) name the file and what is wrong with it."""
    key = str(Path(fmu_path).resolve())
    if key not in _UNZIPPED and Path(key).is_dir():
        _UNZIPPED[key] = (read_model_description(key), key)
    if key not in _UNZIPPED:
        if not Path(key).is_file():
            raise FileNotFoundError(f"FMU not found: {key} (build the FMUs with 'softarm build')")
        md = read_description(key)
        folder = scratch.make_dir("softarm_fmu_")
        try:
            scratch.extract(key, folder, _members_for_this_platform(key))
        except scratch.ArchiveError:
            scratch.remove(folder)
            raise
        _UNZIPPED[key] = (md, str(folder))
    return _UNZIPPED[key]


def _members_for_this_platform(fmu: str) -> list[str] | None:
    """The members of ``fmu`` this process loads: all but the binaries of other platforms
    (an FMU carries win64 and linux64 ones; extracting both costs a third more), or None
    (all) when the archive cannot be listed (extract then reports why)."""
    import zipfile

    from fmpy import platform

    try:
        with zipfile.ZipFile(fmu) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError):
        return None
    own = f"binaries/{platform}/"
    return [n for n in names if not n.startswith("binaries/") or n.startswith(own)
            or n.count("/") < 2]


class FmuInstance:
    """An instantiated co-simulation FMU.

    Args:
        fmu_path: the ``.fmu`` file.
        instance_name: the instance's name (used in logs and error messages).
        logging: instantiate with loggingOn (pythonfmu drops every message otherwise).

    Messages are kept per instance name: give live instances distinct names.
    """

    def __init__(self, fmu_path: str | Path, instance_name: str = "instance",
                 logging: bool = True) -> None:
        self.path = Path(fmu_path)
        self.name = instance_name
        self.description, self.unzipdir = load_description(fmu_path)
        md = self.description
        self.variables = {v.name: v for v in md.modelVariables}
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        _LOG_TARGETS[instance_name] = self
        # the callbacks must live as long as the instance
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(self._callbacks))
        self._closed = True
        # Ctrl-C deferred while the FMU's Python instantiates (a KeyboardInterrupt raised in
        # there fails the instantiation, and was seen to crash it); raised once it is done,
        # unless an enclosing deferral (the master's) acts on it
        with interrupt.deferred():
            before = interrupt.arrivals()
            self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self.unzipdir,
                                 modelIdentifier=md.coSimulation.modelIdentifier,
                                 instanceName=instance_name)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging)
            self._closed = False
            interrupted = interrupt.arrivals() > before
        if interrupted and not interrupt.deferring():
            self.close()
            raise KeyboardInterrupt

    # -- variables ---------------------------------------------------------------------
    def refs(self, names: Iterable[str]) -> list[int]:
        """Value references of variables by name (ValueError names the missing one)."""
        out = []
        for n in names:
            if n not in self.vr:
                raise ValueError(f"{self.name}: the FMU {self.path.name} has no variable {n!r}")
            out.append(self.vr[n])
        return out

    def set(self, values: dict) -> None:
        """Set variables by name; bools go to setBoolean, ints to setInteger, others Real."""
        groups: dict[str, tuple[list[int], list]] = {"Real": ([], []), "Integer": ([], []),
                                                     "Boolean": ([], [])}
        for name, value in values.items():
            kind = self.variables[name].type if name in self.variables else None
            if kind is None:
                raise ValueError(f"{self.name}: the FMU {self.path.name} has no variable "
                                 f"{name!r}")
            refs, vals = groups["Real" if kind not in groups else kind]
            refs.append(self.vr[name])
            vals.append(value)
        if groups["Real"][0]:
            self.fmu.setReal(groups["Real"][0], [float(v) for v in groups["Real"][1]])
        if groups["Integer"][0]:
            self.fmu.setInteger(groups["Integer"][0], [int(v) for v in groups["Integer"][1]])
        if groups["Boolean"][0]:
            self.fmu.setBoolean(groups["Boolean"][0], [bool(v) for v in groups["Boolean"][1]])

    def get(self, names: Sequence[str]) -> np.ndarray:
        """Real values by name, one fmi2GetReal call."""
        return np.array(self.fmu.getReal(self.refs(names)))

    # -- log -----------------------------------------------------------------------------
    def log_text(self, status: int | None = None) -> str:
        """The captured log lines, optionally only those with the given status."""
        return "\n".join(m for s, m in self.messages if status is None or s == status)

    # -- lifecycle -------------------------------------------------------------------------
    def close(self) -> None:
        """Terminate (when possible) and free the instance; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if _LOG_TARGETS.get(self.name) is self:
            del _LOG_TARGETS[self.name]
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()


__all__ = ["FmuInstance", "FMICallException", "load_description", "read_description",
           "STATUS_NAMES", "OK", "WARNING", "DISCARD", "ERROR", "FATAL"]
