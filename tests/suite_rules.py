"""The suite's rules, a pytest plugin (tests/conftest.py imports its hooks; ``-p suite_rules``
loads it elsewhere, as tests/test_suite_rules.py does):

- ``@pytest.mark.serial``: under pytest-xdist the test runs alone on the machine. Every test
  (its fixtures' set-up and tear-down included) holds a lock that the run's workers share; a
  serial test holds it exclusively, and a turnstile keeps others from starting while it waits.
- TMPDIR: every process of the run gets a TMPDIR of its own (a fresh folder in the real one;
  pytest's tmp_path folders stay in pytest's usual place). Whatever is left in it when the run
  ends is listed and fails the run (exit status 1), then removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

#: the run's own folder: ``tmp/`` is every process's TMPDIR, ``locks/`` the machine lock
RUN_ENV = "SOFTARM_TEST_RUN"
#: how long the end of the run waits for exiting processes to remove their scratch folders
SETTLE_S = 10.0


def worker() -> bool:
    return "PYTEST_XDIST_WORKER" in os.environ


@contextlib.contextmanager
def flock(path: Path, mode: int) -> Iterator[None]:
    with open(path, "a+") as f:
        fcntl.flock(f, mode)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.hookimpl(trylast=True)
def pytest_configure(config: pytest.Config) -> None:
    """In the run's first process (the controller, or the only one without xdist): pin
    pytest's basetemp in the real TMPDIR, then make the run's folder and point TMPDIR at its
    ``tmp/`` for this process and every process started after (the workers included)."""
    if worker() or RUN_ENV in os.environ:
        return
    config._tmp_path_factory.getbasetemp()  # before TMPDIR moves
    run = Path(tempfile.mkdtemp(prefix="softarm-tests-"))
    (run / "tmp").mkdir()
    (run / "locks").mkdir()
    config.stash[_RUN_KEY] = run
    os.environ[RUN_ENV] = str(run)
    os.environ["TMPDIR"] = str(run / "tmp")
    tempfile.tempdir = None  # gettempdir() caches its first answer


_RUN_KEY = pytest.StashKey[Path]()


def _leftovers(folder: Path) -> list[str]:
    """What is in ``folder`` once exiting processes had SETTLE_S to clean up."""
    deadline = time.monotonic() + SETTLE_S
    while True:
        left = sorted(p.name for p in folder.iterdir())
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.2)


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """The run's TMPDIR must be empty at the end: list what is left, fail the run.

    A worker removes its own scratch folders (the FMUs it extracted, kept for its life) here,
    at its session's end, rather than at its exit: xdist gives an exiting worker 10 s before
    it kills it, and a worker killed runs no exit handler. (The 10 and 16 FMU extractions
    that failed some full runs came from elsewhere: the convergence tool's pool workers,
    which left through os._exit without removing theirs; tests/test_study_convergence.py.)"""
    from cosim.runtime import scratch

    scratch.remove_all()  # this process's own, before the controller looks (its exit would)
    run = session.config.stash.get(_RUN_KEY, None)
    if run is None:
        return
    left = _leftovers(run / "tmp")
    shutil.rmtree(run, ignore_errors=True)
    if left:
        session.config.stash[_LEFT_KEY] = left
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


_LEFT_KEY = pytest.StashKey[list]()


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    left = config.stash.get(_LEFT_KEY, None)
    if left:
        terminalreporter.section("left in TMPDIR", sep="=", red=True, bold=True)
        terminalreporter.line(f"the run's TMPDIR was not empty at its end ({len(left)} "
                              f"entries; removed now): {', '.join(left)}")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem):
    """Under xdist, a serial test excludes every other test of the run while it (with its
    fixtures) runs; the others share the machine."""
    run = os.environ.get(RUN_ENV)
    if not worker() or run is None:
        return (yield)
    locks = Path(run) / "locks"
    serial = item.get_closest_marker("serial") is not None
    machine = open(locks / "machine", "a+")
    # a serial test waits for the machine inside the turnstile: no other test starts meanwhile
    with flock(locks / "turnstile", fcntl.LOCK_EX):
        fcntl.flock(machine, fcntl.LOCK_EX if serial else fcntl.LOCK_SH)
    try:
        return (yield)
    finally:
        fcntl.flock(machine, fcntl.LOCK_UN)
        machine.close()


__all__ = ["pytest_configure", "pytest_sessionfinish", "pytest_terminal_summary",
           "pytest_runtest_protocol", "flock", "worker"]
