"""Outside hosts and edge moments on the real FMUs (issue #21, the FMU side).

A wrong GUID at fmi2Instantiate (3), every warning and error logged whatever loggingOn says
(4), an FMU state handed back to fmi2GetFMUstate re-used in place (5), fmi2DoStep past a
defined stopTime and bytes that are not a state of the FMU refused where they are met (9),
and refusals that name the variable, the value and the rule (8). Each asserts the exact
status and log line.
"""

from __future__ import annotations

import pytest
from fmu_cases import (
    ERROR,
    MODELS,
    LowLevel,
)

from cosim.runtime.fmu import load_description
from cosim.runtime.startvalues import with_start_values

WRONG = "{00000000-0000-0000-0000-000000000000}"


@pytest.fixture
def closing():
    """Instances made in a test, closed after it."""
    made = []
    yield made
    for inst in made:
        inst.close()


def _guid(fmu) -> str:
    return load_description(fmu)[0].guid


def _wrong_guid_line(given: str, own: str) -> str:
    return (f"fmi2Instantiate: wrong GUID: the host passed fmuGUID '{given}', this FMU's "
            f"modelDescription.xml has guid '{own}'; nothing instantiated")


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
