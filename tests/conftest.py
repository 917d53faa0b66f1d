"""Shared fixtures: the project's FMUs, built once per test run into a folder every worker
of the run shares (the first worker to need them builds, under a file lock). The rules of a
parallel run (serial tests, the run's own TMPDIR, checked empty at the end) are
tests/suite_rules.py's."""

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


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder holding ``<Name>.fmu`` for every project FMU script (components/fmus) and every
    test FMU (tests/test_fmus: Gain), built once per run whatever the number of workers."""
    shared = _shared_dir(tmp_path_factory)
    out = shared / "fmus"
    with flock(shared / "fmus.lock", fcntl.LOCK_EX):
        if not (shared / "fmus.built").is_file():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            build_all(out, verbose=False)
            build_all(out, script_dir=TEST_FMU_SCRIPTS, verbose=False)
            (shared / "fmus.built").write_text("")
    return out


@pytest.fixture(scope="session")
def built_fmus_2s(tmp_path_factory):
    """Folder holding the two-section family ``<Name>_2s.fmu`` of every project FMU script."""
    out = tmp_path_factory.mktemp("fmus_2s")
    build_all(out, verbose=False, sections=2)
    return out
