"""fmpy helpers shared by the FMU tests: an instance that starts in initialization mode, the
folder of the test FMU scripts, a master run on either step path with every instance's log,
and the clean-up of FMU code imported into the test process."""

import re
import sys
from pathlib import Path

import pytest

from cosim.runtime import master as master_module
from cosim.runtime.fmu import DISCARD, ERROR, FATAL, OK, WARNING, FMICallException, FmuInstance
from cosim.runtime.master import FEEDTHROUGH, Master, Result
from cosim.runtime.system import SystemSpec
from softarm.fastpath import DISABLE_ENV

__all__ = ["Slave", "status_of", "TEST_FMU_SCRIPTS", "OK", "WARNING", "DISCARD", "ERROR",
           "FATAL", "SERVED", "Logged", "run_on_path", "forget_imported_fmu_code"]

#: the test FMUs' scripts (Gain): built by the tests only, never into the user's fmus/
TEST_FMU_SCRIPTS = Path(__file__).resolve().parent / "test_fmus"


class Slave(FmuInstance):
    """An FMU instance with logging on, set up at t = 0 and in initialization mode."""

    def __init__(self, fmu_file, name="instance"):
        super().__init__(fmu_file, name)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()


def status_of(call, *args):
    """The FMI status of a call that must fail."""
    with pytest.raises(FMICallException) as info:
        call(*args)
    return info.value.status


#: the line an FMU logs at fmi2Terminate when its binary served stepping calls
SERVED = re.compile(r"compiled step path: (\d+) calls served by the binary, (\d+) by Python")


class Logged(FmuInstance):
    """The master's instances, keeping each one's log from its fmi2Terminate on."""

    logs: dict[str, str] = {}

    def close(self) -> None:
        if not self._closed:
            self.fmu.terminate()
            Logged.logs[self.name] = self.log_text()
        super().close()


def run_on_path(system: SystemSpec, fmus: Path, monkeypatch, python: bool) -> Result:
    """The master's run of ``system`` with the compiled step path (python=False) or without
    it (SOFTARM_NO_STEP_PATH=1); every instance's log is in ``Logged.logs`` afterwards."""
    with monkeypatch.context() as m:
        if python:
            m.setenv(DISABLE_ENV, "1")
        else:
            m.delenv(DISABLE_ENV, raising=False)
        m.setattr(master_module, "FmuInstance", Logged)
        Logged.logs = {}
        return Master(system, fmus, ordering=FEEDTHROUGH, progress=False, logging=True).run()


def forget_imported_fmu_code():
    """A fixture body: the FMUs run in this interpreter (fmpy, libcosim, Ecos) import their
    bundled code by module name from their resources folder; afterwards, drop what these runs
    imported and put on sys.path, so that later tests load their FMUs' own copies."""
    modules, path = set(sys.modules), list(sys.path)
    yield
    for name in set(sys.modules) - modules:
        if "/resources/" in (getattr(sys.modules[name], "__file__", None) or ""):
            del sys.modules[name]
    sys.path[:] = [p for p in sys.path if p in path or not p.endswith("/resources")]
