"""Shared fixtures: the project's FMUs, built once per test session into a temporary folder."""

import pytest
from fmi_testing import TEST_FMU_SCRIPTS

from cosim.runtime.build import build_all


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """Folder holding ``<Name>.fmu`` for every project FMU script (components/fmus) and every
    test FMU (tests/test_fmus: Gain)."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out, verbose=False)
    build_all(out, script_dir=TEST_FMU_SCRIPTS, verbose=False)
    return out


@pytest.fixture(scope="session")
def built_fmus_2s(tmp_path_factory):
    """Folder holding the two-section family ``<Name>_2s.fmu`` of every project FMU script."""
    out = tmp_path_factory.mktemp("fmus_2s")
    build_all(out, verbose=False, sections=2)
    return out
