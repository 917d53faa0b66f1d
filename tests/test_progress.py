"""Progress of long work (issue #12, point 8): tqdm on a terminal, lines in a log, --quiet."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.runtime.progress import Progress

ROOT = Path(__file__).resolve().parents[1]
#: the checkout's code first in the child (the editable install may point elsewhere)
CHILD_ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "components")]))
TIMEOUT = 300  # s


def test_a_log_gets_whole_lines_at_most_every_interval():
    """Not a terminal: each redraw is a line (no carriage returns), the first and the last
    always, those in between at most one per ``every_s``."""
    log = io.StringIO()
    with Progress(4, "building 4 FMUs", "FMUs", stream=log, every_s=3600.0) as bar:
        for _ in range(4):
            bar.update()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 2
    assert lines[0].startswith("building 4 FMUs:   0%|") and "0/4 FMUs" in lines[0]
    assert lines[1].startswith("building 4 FMUs: 100%|") and "4/4 FMUs" in lines[1]

    every = io.StringIO()
    with Progress(3, "steps", "steps", stream=every, every_s=0.0) as bar:
        for _ in range(3):
            bar.update()
    counts = [re.search(r"(\d)/3", ln).group(1) for ln in every.getvalue().splitlines()]
    assert counts == sorted(counts) and sorted(set(counts)) == ["0", "1", "2", "3"]


def test_quiet_shows_nothing_and_notes_still_print(capsys):
    log = io.StringIO()
    with Progress(2.0, "study 1", "s simulated", quiet=True, stream=log) as bar:
        bar.reach(1.0)
        bar.note("built x.fmu")
        bar.reach(2.0)
    assert log.getvalue() == ""
    assert capsys.readouterr().out == "built x.fmu\n"


def _study(tmp_path: Path, built_fmus: Path, *args: str) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "study", "1", "--stop", "0.3", "--fmus",
         str(built_fmus), "--out", str(tmp_path / "out"), "--no-report", *args],
        capture_output=True, text=True, timeout=TIMEOUT, env=CHILD_ENV, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    return result


@pytest.mark.slow
def test_a_study_logs_its_progress_in_simulated_seconds(tmp_path, built_fmus):
    """Two runs in two worker processes (their simulated times summed through shared
    memory), stderr a pipe: progress lines from 0 to 100 % of 0.6 s simulated."""
    result = _study(tmp_path, built_fmus, "--controllers", "pdfl,passivity", "--jobs", "2")
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("study 1:")]
    assert lines[0].startswith("study 1:   0%|") and " 0/0.6 s simulated" in lines[0]
    assert lines[-1].startswith("study 1: 100%|") and " 0.6/0.6 s simulated" in lines[-1]
    assert "\r" not in result.stderr


@pytest.mark.slow
def test_a_quiet_study_prints_no_progress(tmp_path, built_fmus):
    result = _study(tmp_path, built_fmus, "--controllers", "pdfl", "--quiet")
    assert result.stderr == ""
    assert "study 1 pdfl" in result.stdout
