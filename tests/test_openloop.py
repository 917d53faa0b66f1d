"""``softarm openloop`` through the real plant FMU: the CSV holds every communication point
of the run, the figure a thinned copy, and the run holds one row at a time, so that its
memory does not grow with ``--stop``."""

import csv
import tracemalloc

import numpy as np
import pytest

from cosim.cli import main
from cosim.studies import openloop


def _run(built_fmus, out, stop: float) -> None:
    assert main(["openloop", "--stop", str(stop), "--fmus", str(built_fmus), "--out",
                 str(out)]) == 0


def test_the_csv_holds_every_row_of_the_run(built_fmus, tmp_path, capsys):
    _run(built_fmus, tmp_path, 0.3)
    with open(tmp_path / "openloop.csv", newline="") as f:
        table = list(csv.reader(f))
    names, expected = openloop.simulate(built_fmus, stop=0.3)
    assert table[0] == names and len(table) == 1 + 301
    np.testing.assert_array_equal(np.array(table[1:], float), expected)  # repr round-trips
    assert (tmp_path / "openloop.png").stat().st_size > 0


@pytest.mark.slow  # 220 s of simulated time through the FMU
def test_a_long_run_holds_one_row_at_a_time(built_fmus, tmp_path, monkeypatch, capsys):
    """Python's peak allocation over a 200 s run against a 20 s one, the figure kept to 100
    rows: within 8 MB (measured 2.77 MB against 2.79 MB; the code before, which held every
    row, 141 MB against 14.5 MB)."""
    monkeypatch.setattr(openloop, "PLOT_ROWS", 100, raising=False)
    _run(built_fmus, tmp_path / "warm", 0.05)  # first-use imports and caches, not counted
    peaks = {}
    for stop in (20.0, 200.0):
        tracemalloc.start()
        _run(built_fmus, tmp_path / str(stop), stop)
        peaks[stop] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    with open(tmp_path / "200.0" / "openloop.csv", newline="") as f:
        assert sum(1 for _ in f) == 1 + 200_001
    assert peaks[200.0] - peaks[20.0] < 8e6, peaks
