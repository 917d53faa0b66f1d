"""The rules of the suite as a daily tool (issue 21, tests/suite_rules.py), each shown on a
small pytest run of its own in a subprocess: a run that leaves something in TMPDIR fails,
naming it, and removes it; a clean run passes and leaves TMPDIR as it found it; a serial test
never overlaps another test of a parallel run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a pytest run of its own per test

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent

LEAKY = '''
import tempfile


def test_clean():
    pass


def test_leaves_a_folder():
    tempfile.mkdtemp(prefix="left_behind_")
'''

CLEAN = '''
import subprocess, sys, tempfile


def test_makes_and_removes_a_folder():
    with tempfile.TemporaryDirectory(prefix="removed_"):
        pass


def test_a_child_cleans_up():
    subprocess.run([sys.executable, "-c", "import tempfile, shutil; "
                    "shutil.rmtree(tempfile.mkdtemp())"], check=True)
'''

# two modules (--dist loadfile puts each on its own worker): each test records when its body
# ran; the serial one must overlap none of the others
TIMED = '''
import json, os, time
from pathlib import Path

import pytest


def record(name, seconds):
    start = time.time()
    time.sleep(seconds)
    Path(os.environ["TIMES"], name).write_text(json.dumps([start, time.time()]))
'''
SERIAL_MODULE = TIMED + '''

@pytest.mark.serial
def test_alone():
    record("alone", 1.0)
'''
SHARED_MODULE = TIMED + '''

@pytest.mark.parametrize("k", range(6))
def test_shared(k):
    record(f"shared{k}", 0.3)
'''


def run_pytest(folder: Path, tmp_path: Path, *args: str, **env: str
               ) -> tuple[subprocess.CompletedProcess, Path]:
    """``pytest -p suite_rules`` on ``folder`` with an empty TMPDIR of its own (returned)
    and pytest's basetemp elsewhere, outside this run's own rules."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    clean = {k: v for k, v in os.environ.items()
             if k not in ("SOFTARM_TEST_RUN", "PYTEST_XDIST_WORKER", "PYTEST_ADDOPTS")
             and not k.startswith("PYTEST_XDIST")}
    clean |= {"TMPDIR": str(tmpdir), "PYTHONPATH": os.pathsep.join(
        [str(TESTS), str(ROOT), str(ROOT / "components")]), **env}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "suite_rules", "-p", "no:cacheprovider",
         "-q", "--basetemp", str(tmp_path / "base"), "-o", "markers=serial", *args,
         str(folder)], capture_output=True, text=True, cwd=folder, env=clean, timeout=300)
    return proc, tmpdir


def write(folder: Path, **modules: str) -> Path:
    folder.mkdir()
    for name, text in modules.items():
        (folder / f"{name}.py").write_text(text)
    return folder


@pytest.mark.parametrize("workers", ["0", "2"])
def test_a_run_that_leaves_something_in_tmpdir_fails_naming_it(workers, tmp_path):
    proc, tmpdir = run_pytest(write(tmp_path / "suite", test_leaky=LEAKY), tmp_path,
                              "-n", workers)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "2 passed" in proc.stdout
    line = next(x for x in proc.stdout.splitlines() if x.startswith("the run's TMPDIR"))
    assert line.startswith("the run's TMPDIR was not empty at its end (1 entries; removed "
                           "now): left_behind_"), proc.stdout
    assert list(tmpdir.iterdir()) == []  # the run's folder and what was left in it: gone


@pytest.mark.parametrize("workers", ["0", "2"])
def test_a_clean_run_passes_and_leaves_tmpdir_as_it_was(workers, tmp_path):
    proc, tmpdir = run_pytest(write(tmp_path / "suite", test_clean=CLEAN), tmp_path,
                              "-n", workers)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "2 passed" in proc.stdout and "left in TMPDIR" not in proc.stdout
    assert list(tmpdir.iterdir()) == []


def test_a_serial_test_overlaps_no_other_test(tmp_path):
    times = tmp_path / "times"
    times.mkdir()
    proc, _ = run_pytest(write(tmp_path / "suite", test_serial=SERIAL_MODULE,
                               test_shared=SHARED_MODULE), tmp_path,
                         "-n", "2", "--dist", "loadfile", TIMES=str(times))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    spans = {p.name: json.loads(p.read_text()) for p in times.iterdir()}
    assert len(spans) == 7
    start, end = spans.pop("alone")
    for name, (s, e) in spans.items():
        assert e <= start or s >= end, (name, (s, e), (start, end))
