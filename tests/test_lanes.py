"""The master's steps on several threads (``Master(threads=N)``, cosim/runtime/lanes.py):
the rows of the serial loop bit for bit, through the real FMUs on both of their step paths;
failures, interruptions and refusals as the serial loop gives them; the lanes' own rules."""

import ctypes
import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest
from test_master import CHILD_ENV, integrator_loop

from cosim.runtime import lanes
from cosim.runtime.lanes import Lanes, LanesUnavailable, partition
from cosim.runtime.master import CoSimulationError, Interrupted, Master
from cosim.runtime.ssp import write_ssp
from cosim.studies import scenarios


def _os_threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _study4(sections: int, stop: float):
    system = scenarios.system(4, "adaptive_sigma", sections=sections)
    system.stop_time = stop
    return system


def test_partition_puts_the_longest_first_on_the_least_loaded_lane():
    # study 4's loop at two sections: trajectory, controller, plant, sensor, observer (us)
    assert partition([1.7, 2.2, 74.5, 1.6, 70.8], 2) == [[2, 3], [0, 1, 4]]  # 76.1 | 74.7
    assert partition([1.0, 1.0, 1.0, 1.0], 2) == [[0, 2], [1, 3]]
    assert partition([5.0, 1.0, 4.0, 2.0], 3) == [[0], [2], [1, 3]]
    assert partition([3.0, 1.0], 4) == [[0], [1]]  # no empty lanes
    assert partition([3.0, 1.0], 10**15) == [[0], [1]]  # and no room made for them
    assert partition([3.0, 1.0], 1) == [[0, 1]]
    with pytest.raises(ValueError, match=r"^lanes = 0 must be >= 1$"):
        partition([1.0], 0)


_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                         ctypes.c_int)


def test_a_failing_block_ends_its_lanes_step_and_the_other_lanes_step_on():
    """lanes.c's rules with do-step functions of a test's own: each block records (its id,
    t, h, the thread) and returns its status; lane 0 runs on the calling thread."""
    calls = []
    status_of = {1: 0, 2: 3, 3: 0, 4: 1, 5: 0}  # block 2 fails (fmi2Error), 4 warns

    @_STEP
    def do_step(component, t, h, no_set_prior):
        calls.append((component, t, h, no_set_prior, threading.get_ident()))
        return status_of[component]

    caller = threading.get_ident()
    with Lanes([[(do_step, 1), (do_step, 2), (do_step, 3)], [(do_step, 4), (do_step, 5)]]) as ln:
        worst, statuses = ln.step(0.25, 1e-3)
        assert (worst, list(statuses)) == (3, [0, 3, -1, 1, 0])
        by_block = {c[0]: c for c in calls}
        assert sorted(by_block) == [1, 2, 4, 5]  # 3 follows the failure in its lane
        assert all(c[1:4] == (0.25, 1e-3, 1) for c in calls)
        assert by_block[1][4] == by_block[2][4] == caller
        assert by_block[4][4] == by_block[5][4] != caller
        calls.clear()
        status_of[2] = 0
        worst, statuses = ln.step(0.5, 2e-3)
        assert (worst, list(statuses)) == (1, [0, 0, 0, 1, 0])
        assert sorted(c[0] for c in calls) == [1, 2, 3, 4, 5]
        assert ln.worker_cpu_time() > 0.0


def test_the_workers_end_with_the_lanes():
    @_STEP
    def do_step(component, t, h, no_set_prior):
        return 0

    before = _os_threads()
    ln = Lanes([[(do_step, 1)], [(do_step, 2)], [(do_step, 3)]])
    assert _os_threads() == before + 2
    ln.step(0.0, 1e-3)
    ln.close()
    assert _os_threads() == before
    ln.close()  # twice is harmless


@pytest.mark.parametrize("sections", [1, 2])
def test_two_threads_give_the_serial_rows_bit_for_bit(sections, family, built_fmus):
    """Study 4's heaviest loop (five FMUs, the compiled step path): 150 steps, the lanes
    formed after 20."""
    fmu_dir = built_fmus if sections == 1 else family(sections)
    system = _study4(sections, 0.15)
    serial = Master(system, fmu_dir, logging=False).run()
    threaded = Master(system, fmu_dir, logging=False, threads=2).run()
    assert len(serial.rows) == 151
    np.testing.assert_array_equal(threaded.data, serial.data)
    assert threaded.columns == serial.columns
    assert sorted(sum(threaded.lanes, [])) == sorted(c.name for c in system.components)
    assert len(threaded.lanes) == 2
    assert serial.lanes == []


def test_two_threads_on_the_fmus_python_path(built_fmus, monkeypatch):
    """With the compiled step path off every fmi2DoStep runs the FMU's Python: pythonfmu takes
    the GIL from the worker thread; the rows are still the serial loop's."""
    monkeypatch.setenv("SOFTARM_NO_STEP_PATH", "1")
    system = _study4(1, 0.05)
    serial = Master(system, built_fmus, logging=False).run()
    threaded = Master(system, built_fmus, logging=False, threads=2).run()
    np.testing.assert_array_equal(threaded.data, serial.data)
    assert len(threaded.lanes) == 2


def test_a_failure_on_two_threads_is_the_serial_loops_failure(built_fmus):
    """A refuses |u| > 3 (fmi2Discard) about 3 s in, long after the lanes are formed: the
    same message and the same rows as the serial loop."""
    system = integrator_loop(0.5, 0.01, 5.0, u_max=3.0)
    failures = []
    for threads in (1, 2):
        with pytest.raises(CoSimulationError) as info:
            Master(system, built_fmus, threads=threads).run()
        failures.append(info.value)
    serial, threaded = failures
    assert str(threaded) == str(serial)
    assert str(threaded).startswith("A (Gain.fmu) returned fmi2Discard from fmi2DoStep at t = ")
    assert len(threaded.result.rows) > 200
    np.testing.assert_array_equal(threaded.result.data, serial.result.data)


def test_an_interruption_on_two_threads_keeps_the_rows_and_ends_the_workers(built_fmus):
    """Stopped (as by Ctrl-C) well after the lanes are formed: every row is kept and the
    worker thread is gone when the run returns."""
    before = _os_threads()
    polls = []  # the process's threads at each poll (set-up and before every step)

    def stop_after_100_polls() -> bool:
        polls.append(_os_threads())
        return len(polls) > 100

    with pytest.raises(Interrupted) as info:
        Master(_study4(1, 1.0), built_fmus, logging=False, threads=2).run(
            stop_requested=stop_after_100_polls)
    rows = info.value.result.rows
    assert 50 < len(rows) < 101
    assert str(info.value) == f"interrupted at t = {rows[-1][0]:.9g} s"
    assert max(polls) == before + 1  # the worker, while the lanes lived
    assert _os_threads() == before


@pytest.mark.parametrize("threads", [0, -1, True, 2.0, "2"])
def test_threads_must_be_a_count(threads, built_fmus):
    with pytest.raises(ValueError, match=rf"^threads = {threads!r} must be an integer >= 1 "
                                         r"\(1: the blocks step one after the other\)$"):
        Master(_study4(1, 0.01), built_fmus, threads=threads)


def test_without_a_compiler_threads_are_refused_before_anything_runs(built_fmus, tmp_path,
                                                                     monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # nothing compiled yet
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(LanesUnavailable) as info:
        Master(_study4(1, 0.01), built_fmus, threads=2).run()
    assert str(info.value) == (
        f"threads > 1: compiling lanes.c with '{tmp_path / 'no-such-cc'}' failed: [Errno 2] "
        f"No such file or directory: '{tmp_path / 'no-such-cc'}'")
    assert not list((tmp_path / "cache").rglob("*.so"))
    # with rollback the substeps stay serial: no lanes, nothing to compile
    result = Master(_study4(1, 0.01), built_fmus, threads=2, rollback=True).run()
    assert result.lanes == [] and len(result.rows) == 11


def test_a_library_that_does_not_load_is_refused_by_name(built_fmus, tmp_path, monkeypatch):
    """A broken file where the library should be (say, another machine's in a shared home)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    target = lanes.library_path()
    target.write_bytes(b"not a shared object")
    with pytest.raises(LanesUnavailable) as info:
        Master(_study4(1, 0.01), built_fmus, threads=2).run()
    message = str(info.value)
    assert message.startswith(f"threads > 1: {target} cannot be loaded (")
    assert message.endswith("); remove it to have it compiled again")
    target.unlink()
    assert Master(_study4(1, 0.03), built_fmus, threads=2).run().lanes  # compiled again


def test_the_library_is_compiled_once_into_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    first = lanes.library_path()
    assert first.parent.parent == tmp_path / "softarm-cosim" / "lanes"
    stamp = first.stat().st_mtime_ns
    assert lanes.library_path() == first and first.stat().st_mtime_ns == stamp
    assert [p.name for p in first.parent.iterdir()] == ["liblanes.so"]  # no leftovers


@pytest.mark.slow
def test_softarm_run_threads_writes_the_serial_rows_and_the_lanes(built_fmus, tmp_path):
    ssp = write_ssp(_study4(1, 0.1), built_fmus, tmp_path / "study4.ssp")
    texts, manifests = {}, {}
    for threads in (1, 2):
        out = tmp_path / f"out{threads}"
        cli = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(ssp), "--out",
                              str(out), "--threads", str(threads)],
                             capture_output=True, text=True, env=CHILD_ENV)
        assert cli.returncode == 0, cli.stderr
        texts[threads] = (out / "results.csv").read_text()
        manifests[threads] = json.loads((out / "run.json").read_text())
    assert texts[2] == texts[1]
    assert (manifests[1]["threads"], manifests[1]["lanes"]) == (1, [])
    assert manifests[2]["threads"] == 2
    assert sorted(sum(manifests[2]["lanes"], [])) == ["controller", "observer", "plant",
                                                      "sensor", "trajectory"]
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(ssp), "--threads", "0"],
                         capture_output=True, text=True, env=CHILD_ENV)
    assert bad.returncode == 2
    assert bad.stderr == ("softarm run: error: argument --threads: '0' must be >= 1 (see "
                          "softarm run -h)\n")
