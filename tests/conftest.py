"""Shared fixtures: the project's FMUs, built once per test session into a temporary folder;
the FMU families for arms of several sections (issue #19), likewise."""

from pathlib import Path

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


def _family(tmp_path_factory, sections: int, general: bool = False) -> Path:
    out = tmp_path_factory.mktemp(f"fmus_{sections}s" + ("_general" if general else ""))
    build_all(out, verbose=False, sections=sections, general=general)
    return out


# Each family depends on built_fmus, so a build (which imports pythonfmu from the
# environment, with its binaries) comes before any FMU is loaded in the session.
@pytest.fixture(scope="session")
def fmus_2s(built_fmus, tmp_path_factory) -> Path:
    """Folder holding ``<Name>_2s.fmu`` for every project FMU script (``softarm build
    --sections 2``)."""
    return _family(tmp_path_factory, 2)


@pytest.fixture(scope="session")
def fmus_3s(built_fmus, tmp_path_factory) -> Path:
    """Folder holding ``<Name>_3s.fmu`` for every project FMU script."""
    return _family(tmp_path_factory, 3)


@pytest.fixture(scope="session")
def fmus_1s(built_fmus, tmp_path_factory) -> Path:
    """Folder holding ``<Name>_1s.fmu``: the general n-section code at one section
    (``build_all(sections=1, general=True)``), to hold against today's FMUs."""
    return _family(tmp_path_factory, 1, general=True)


@pytest.fixture
def family(request):
    """``family(n)``: the folder of the family for n sections (1: the general code at one
    section), built on first use."""

    def get(sections: int) -> Path:
        return request.getfixturevalue(f"fmus_{sections}s")

    return get
