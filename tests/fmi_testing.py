"""fmpy helpers shared by the FMU tests: an instance that starts in initialization mode, and
the folder of the test FMU scripts."""

from pathlib import Path

import pytest

from cosim.runtime.fmu import DISCARD, ERROR, FATAL, OK, WARNING, FMICallException, FmuInstance

__all__ = ["Slave", "status_of", "TEST_FMU_SCRIPTS", "OK", "WARNING", "DISCARD", "ERROR",
           "FATAL"]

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
