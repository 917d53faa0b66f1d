"""Issue 10 point 7: no heap corruption at process exit.

pythonfmu 0.7's library releases its interpreter guard twice at exit, the second time in freed
memory; the status shim releases it once, before (see cosim/runtime/fmi_shim.c). The valgrind test
shows the freed-memory access is gone (deterministic); the soak shows that repeated exits of
every kind of host that aborted before (Python hosts with and without fmpy's logger proxy, a
numba FMU, the ecos CLI; output piped or to a file; a new path length per launch) never abort.
Every launch is its own process (cosim/crosstool/exit_soak.py).
"""

import shutil
import sysconfig

import pytest

from cosim.crosstool import exit_soak
from cosim.runtime.build import c_compiler, linux64

pytestmark = pytest.mark.skipif(not linux64() or c_compiler() is None,
                                reason="the fault and its guard are in the Linux status shim")

# launches per output mode (pipe, file): 2 x 22 = 44 processes, about 2 minutes on two cores
RUNS = {"host-noproxy": 8, "host": 6, "numba": 4, "ecos": 4}


@pytest.mark.parametrize("code, output, aborted, failed", [
    (-6, "", True, False),
    (134, "", True, False),
    (0, "done\ncorrupted double-linked list\n", True, False),
    (1, "free(): invalid pointer", True, False),
    (1, "Traceback (most recent call last):\nValueError: x", False, True),
    (0, "host: 9 FMUs loaded, stepped and freed; 0 log messages", False, False),
])
def test_a_launch_is_classified_by_its_status_and_glibc_messages(code, output, aborted, failed):
    launch = exit_soak.Launch(code, output)
    assert (launch.aborted, launch.failed) == (aborted, failed)


def test_memcheck_records_are_kept_only_when_fmu_code_is_innermost():
    log = "\n".join([
        "==7== Invalid read of size 8",
        "==7==    at 0x4023C6C: strncmp (strcmp-sse2.S:160)",
        "==7==    by 0x4004BEE: is_dst (dl-load.c:216)",
        "==7== ",
        "==7== Invalid read of size 4",
        "==7==    at 0xA36D865: finalizePythonInterpreter (in /tmp/x/binaries/linux64/"
        "libpythonfmu-export.so)",
        "==7==    by 0x4001129: _dl_call_fini (dl-call_fini.c:43)",
        "==7==  Address 0x7e8eb18 is 8 bytes inside a block of size 128 free'd",
        "==7== ",
        "==7== Conditional jump or move depends on uninitialised value(s)",
        "==7==    at 0xA36D000: fmi2DoStep (in /tmp/x/binaries/linux64/Sensor.so)",
        "==7== ",
    ])
    assert exit_soak.memory_errors_in_fmu_code(log) == [
        "Invalid read of size 4\n"
        "   at 0xA36D865: finalizePythonInterpreter (in /tmp/x/binaries/linux64/"
        "libpythonfmu-export.so)\n"
        "   by 0x4001129: _dl_call_fini (dl-call_fini.c:43)\n"
        " Address 0x7e8eb18 is 8 bytes inside a block of size 128 free'd"]


# both below: minutes of valgrind or of 44 launches; a soak of exits is a matter of timing,
# so it runs alone on the machine
@pytest.mark.slow
@pytest.mark.serial
def test_exit_touches_no_freed_memory_in_fmu_code(built_fmus, tmp_path):
    """Before the fix: "Invalid read of size 4 at finalizePythonInterpreter ... 8 bytes inside
    a block of size 128 free'd" in every run, abort or not."""
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed (Debian: apt-get install valgrind)")
    launch, errors = exit_soak.valgrind_host([built_fmus / "Sensor.fmu"], tmp_path)
    assert launch.returncode == 0, launch.output[-3000:]
    assert "host: 1 FMUs loaded, stepped and freed" in launch.output
    assert errors == []


@pytest.mark.slow
@pytest.mark.serial
@pytest.mark.parametrize("setting", exit_soak.SETTINGS)
def test_repeated_exits_never_abort(built_fmus, tmp_path, setting):
    if setting == "numba":
        pytest.importorskip("numba", reason="numba missing")
    if setting == "ecos":
        pytest.importorskip("ecospy", reason="ecospy missing: pip install -e .[crosstool]")
        if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
            pytest.skip("this Python has no shared libpython: no C++ host can run the FMUs")
    runs = RUNS[setting]
    results = exit_soak.soak(built_fmus, runs, [setting], work=tmp_path)
    assert [r.line() for r in results] == [
        f"{setting}/{output}: 0 of {runs} launches aborted, 0 failed"
        for output in exit_soak.OUTPUTS]
