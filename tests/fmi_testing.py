"""fmpy helpers shared by the FMU tests: an instance that starts in initialization mode."""

import pytest

from cosim.runtime.fmu import DISCARD, ERROR, FATAL, OK, WARNING, FMICallException, FmuInstance

__all__ = ["Slave", "status_of", "OK", "WARNING", "DISCARD", "ERROR", "FATAL"]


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
