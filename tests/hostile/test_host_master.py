"""The master's own guards, in process (they cannot crash): the lazy time grid, the value
checks of parameters, stopping on request with every row, and streaming beside (or instead
of) the in-memory rows (issue 10, classes 6, 10, 13 and 14)."""

from __future__ import annotations

import csv
import itertools
import math

import pytest

from cosim.runtime.master import Interrupted, Master, check_value, time_grid
from cosim.runtime.outputs import CsvStream
from cosim.studies import scenarios


def _old_grid(t0, stop, step):
    """The list the master built before the grid became lazy (the reference)."""
    n_full = math.floor((stop - t0) / step * (1 + 1e-12))
    times = [t0 + k * step for k in range(n_full + 1)]
    if stop - times[-1] > 1e-9 * step:
        times.append(stop)
    else:
        times[-1] = stop if n_full > 0 else times[-1]
    return times


@pytest.mark.parametrize("t0,stop,step", [(0.0, 1.0, 1e-3), (0.0, 0.0105, 1e-3),
                                          (0.5, 2.0, 0.1), (0.0, 1e-4, 1e-3),
                                          (-1.0, 1.0, 0.3), (0.0, 10.0, 1e-3)])
def test_lazy_grid_is_the_same_grid(t0, stop, step):
    assert list(time_grid(t0, stop, step)) == _old_grid(t0, stop, step)


def test_grid_to_1e9_s_yields_at_once():
    grid = time_grid(0.0, 1e9, 1e-3)
    assert list(itertools.islice(grid, 3)) == [0.0, 1e-3, 2e-3]


@pytest.mark.parametrize("type_,value,message", [
    ("Integer", 2.7, "p = 2.7 is not an integer (the parameter is Integer)"),
    ("Integer", True, "p = True is not an integer (the parameter is Integer)"),
    ("Integer", "3", "p = '3' is not an integer (the parameter is Integer)"),
    ("Integer", math.nan, "p = nan is not an integer (the parameter is Integer)"),
    ("Integer", 2**31, "p = 2147483648 is outside the range of an FMI Integer "
     "(-2147483648 to 2147483647)"),
    ("Integer", 2**32 + 5, "p = 4294967301 is outside the range of an FMI Integer "
     "(-2147483648 to 2147483647)"),
    ("Integer", -2.0**31 - 1, "p = -2147483649.0 is outside the range of an FMI Integer "
     "(-2147483648 to 2147483647)"),
    ("Boolean", 0.5, "p = 0.5 is not a Boolean (true or false)"),
    ("Boolean", 1, "p = 1 is not a Boolean (true or false)"),
    ("Real", False, "p = False is not a number (the parameter is Real)"),
    ("Real", "1.0", "p = '1.0' is not a number (the parameter is Real)"),
    ("String", "x", "p: String parameters cannot be set by the master"),
])
def test_parameter_values_must_fit_their_type(type_, value, message):
    with pytest.raises(ValueError) as info:
        check_value("p", type_, value)
    assert str(info.value) == message


@pytest.mark.parametrize("type_,value", [("Integer", 2), ("Integer", 2.0), ("Integer", 2**31 - 1),
                                         ("Integer", -2**31), ("Boolean", True),
                                         ("Real", 3), ("Real", 1e-3)])
def test_lossless_values_are_accepted(type_, value):
    check_value("p", type_, value)


def test_stop_request_keeps_every_row_and_streams_the_same_rows(built_fmus, tmp_path):
    """Stopped once 26 rows are out (the request is polled before every step, and between
    the FMU calls of the set-up): Interrupted at t = 25 ms with 26 rows, in memory and in the
    streamed CSV alike; without keep_rows the memory holds none and the file all."""
    system = scenarios.system(1, "pdfl")
    stream = CsvStream(tmp_path / "r.csv")
    with pytest.raises(Interrupted) as info:
        Master(system, built_fmus, progress=False).run(
            sink=stream, stop_requested=lambda: stream.rows >= 26)
    result = info.value.result
    assert str(info.value) == "interrupted at t = 0.025 s"
    assert (result.count, len(result.rows), result.last_time) == (26, 26, 0.025)
    path = stream.commit()
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == result.columns
    assert [[float(x) for x in r] for r in rows[1:]] == result.rows
    streamed = CsvStream(tmp_path / "s.csv")
    lean = Master(system, built_fmus, progress=False).run(stop_time=0.025, sink=streamed,
                                                          keep_rows=False)
    assert (lean.count, lean.rows) == (26, [])
    with open(streamed.commit(), newline="") as f:
        assert [[float(x) for x in r] for r in list(csv.reader(f))[1:]] == result.rows
