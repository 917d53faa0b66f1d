"""Shared fixtures: the project's FMUs, built once per test run into a folder every worker
of the run shares (the first worker to need them builds, under a file lock). The rules of a
parallel run (serial tests, the run's own TMPDIR, checked empty at the end) are
tests/suite_rules.py's. The FMU families for arms of several sections (issue #19)
are built likewise, each once per run on first use."""

from __future__ import annotations

import fcntl
import shutil
from pathlib import Path

import pytest
import pythonfmu  # noqa: F401 - see below
from fmi_testing import TEST_FMU_SCRIPTS
from suite_rules import (  # noqa: F401 - the rules' hooks, found here by pytest
    flock,
    pytest_configure,
    pytest_runtest_protocol,
    pytest_sessionfinish,
    pytest_terminal_summary,
    worker,
)

from cosim.runtime.build import build_all

# pythonfmu is imported above from its installation, before any test loads an FMU: the first
# FMU loaded in a process would otherwise make the FMU's bundled copy (without the builder's
# binaries) the process's pythonfmu, and a later test's in-process build fail. Each process
# used to import it by building the FMUs itself; under xdist one worker builds for all.


def _shared_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder of this test run that every worker sees: the workers' common basetemp."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if worker() else base


def _built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build) -> Path:
    """``build(folder)`` run once per test run into the shared folder ``name``: the first
    worker to need it builds under a file lock, the others wait and reuse it."""
    shared = _shared_dir(tmp_path_factory)
    out = shared / name
    with flock(shared / f"{name}.lock", fcntl.LOCK_EX):
        if not (shared / f"{name}.built").is_file():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            build(out)
            (shared / f"{name}.built").write_text("")
    return out


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder holding ``<Name>.fmu`` for every project FMU script (components/fmus) and every
    test FMU (tests/test_fmus: Gain), built once per run whatever the number of workers."""

    def build(out: Path) -> None:
        build_all(out, verbose=False)
        build_all(out, script_dir=TEST_FMU_SCRIPTS, verbose=False)

    return _built_once(tmp_path_factory, "fmus", build)


def _family(tmp_path_factory: pytest.TempPathFactory, sections: int,
            general: bool = False) -> Path:
    name = f"fmus_{sections}s" + ("_general" if general else "")
    return _built_once(tmp_path_factory, name, lambda out: build_all(
        out, verbose=False, sections=sections, general=general))


# Each family depends on built_fmus, so a build (which imports pythonfmu from the
# environment, with its binaries) comes before any FMU is loaded in the session.
@pytest.fixture(scope="session")
def fmus_2s(built_fmus, tmp_path_factory) -> Path:
    """Folder holding ``<Name>_2s.fmu`` for every project FMU script (``softarm build
    --sections 2``)."""
    return _family(tmp_path_factory, 2)


@pytest.fixture(scope="session")
def built_fmus_2s(fmus_2s: Path) -> Path:
    """The two-section family (``fmus_2s``), under the name the stability and campaign tests
    use."""
    return fmus_2s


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


@pytest.fixture
def closing():
    """Instances made in a test (append them), closed after it."""
    made = []
    yield made
    for inst in made:
        inst.close()
