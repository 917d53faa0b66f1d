"""Issue 12, points 1 and 2: FMU binaries that travel (no build-machine path, libpython found at
run time, a clear error when Python, its version or numpy is missing) and the win64 shim.

The C/C++ host is the ``ecos`` CLI (ecospy's wheel); the Python host without numpy is a fresh
``venv --without-pip`` with only fmpy's pure-Python modules on its path. Windows cannot be run
here: the win64 DLL is checked for its exports and imports only (README, "Platforms and host
requirements").
"""

from __future__ import annotations

import csv
import os
import platform
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import fmpy
import pytest
from fmi_testing import TEST_FMU_SCRIPTS

from cosim.runtime.build import (
    HOST_FILE,
    build_all,
    c_compiler,
    imported_packages,
    linux64,
    mingw_compiler,
)

ROOT = Path(__file__).resolve().parents[1]
VERSION = "{}.{}".format(*sys.version_info[:2])
SHARED = bool(sysconfig.get_config_var("Py_ENABLE_SHARED"))
LIBPYTHON = Path(sysconfig.get_config_var("LIBDIR") or "/") / (
    sysconfig.get_config_var("INSTSONAME") or "?")
NUMPY = __import__("numpy").__version__


def mapped_libpython() -> str:
    """The libpython file this process mapped, as the dynamic loader named it (what dladdr
    reports: /lib/... for a Debian python found through ld.so.cache, not LIBDIR)."""
    maps = Path("/proc/self/maps")
    for line in maps.read_text().splitlines() if maps.is_file() else []:
        if line.endswith("/" + LIBPYTHON.name):
            return line.split(maxsplit=5)[5]
    return str(LIBPYTHON)

needs_shim = pytest.mark.skipif(not linux64() or c_compiler() is None,
                                reason="the status shim is built for linux64 with cc")
needs_mingw = pytest.mark.skipif(mingw_compiler() is None or shutil.which(
    "x86_64-w64-mingw32-objdump") is None, reason="mingw-w64 is not installed (Debian: "
    "apt-get install gcc-mingw-w64-x86-64)")

#: every function of the FMI 2.0 co-simulation API (fmi2Functions.h)
FMI2_CS_FUNCTIONS = {
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate",
    "fmi2FreeInstance", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset", "fmi2GetReal",
    "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal", "fmi2SetInteger",
    "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate",
    "fmi2DeSerializeFMUstate", "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives",
    "fmi2GetRealOutputDerivatives", "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus",
    "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus", "fmi2GetStringStatus",
}


def binaries(fmu: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(fmu) as z:
        return {n: z.read(n) for n in z.namelist() if n.startswith("binaries/")}


def build_paths(*more: Path) -> list[str]:
    """Paths of this machine that no FMU binary may hold."""
    paths = {str(ROOT), sys.prefix, sys.base_prefix, sys.exec_prefix,
             str(Path(sys.executable).resolve().parent), *map(str, more)}
    if SHARED:
        paths |= {str(LIBPYTHON), str(LIBPYTHON.parent)}
    return sorted(p for p in paths if len(p) > 1)


def with_python_version(fmu: Path, target: Path, version: str) -> Path:
    """A copy of ``fmu`` whose recorded Python version is ``version`` (as if built by it)."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == f"resources/{HOST_FILE}":
                data = data.replace(f"python {VERSION}\n".encode(), f"python {version}\n".encode())
            dst.writestr(item, data)
    return target


# ---------------------------------------------------------------- what the build records

def test_imported_packages_are_the_module_level_third_party_imports(tmp_path):
    (tmp_path / "a.py").write_text(textwrap.dedent("""
        import os, numpy as np
        from scipy.linalg import solve
        from . import sibling
        from softarm_x import y
        import pythonfmu

        def later():
            import numba  # optional, on demand
    """))
    assert imported_packages([tmp_path / "a.py"], own={"softarm_x"}) == ("numpy", "scipy")


def test_every_fmu_records_and_states_its_host_requirements(built_fmus):
    def binary(platform: str, shim: bool) -> str:
        return f"{platform} (status shim)" if shim else (
            f"{platform} (pythonfmu's stock binary without the status shim: errors are only "
            "logged, never returned as fmi2Error)")

    linux = binary("linux64", c_compiler() is not None)
    win64 = binary("win64", mingw_compiler() is not None)
    for fmu in sorted(built_fmus.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as z:
            host = z.read(f"resources/{HOST_FILE}").decode()
        md = fmpy.read_model_description(str(fmu))
        # and the GUID, for hosts that extract no modelDescription.xml (fmi_shim.c)
        assert host.splitlines()[1:] == [f"python {VERSION}", "module numpy",
                                         f"guid {md.guid}"], fmu.name
        description = md.description
        assert description.endswith(
            f". Host requirements: CPython {VERSION} with numpy (built with numpy {NUMPY}); "
            f"binaries: {linux}, {win64}; no darwin64."), (fmu.name, description)


@needs_shim
def test_no_build_machine_path_is_in_any_fmu_binary(built_fmus):
    readelf = shutil.which("readelf")
    for fmu in sorted(built_fmus.glob("*.fmu")):
        for name, data in binaries(fmu).items():
            for path in build_paths(built_fmus):
                assert path.encode() not in data, (fmu.name, name, path)
            if readelf is None or not name.endswith(".so"):
                continue
            target = built_fmus.parent / f"scan_{fmu.stem}_{Path(name).name}"
            target.write_bytes(data)
            dynamic = subprocess.run([readelf, "-d", str(target)], capture_output=True,
                                     text=True, check=True).stdout
            target.unlink()
            needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dynamic)
            assert not re.search(r"\((RPATH|RUNPATH)\)", dynamic), (name, dynamic)
            assert not [n for n in needed if "python" in n], (name, needed)
            if name == f"binaries/linux64/{fmu.stem}.so":  # the shim: only the C library and loader
                assert set(needed) <= {"libc.so.6", "libdl.so.2", "libpthread.so.0",
                                     "ld-linux-x86-64.so.2"}, needed


# ---------------------------------------------------------------- the ecos CLI (C++ host)

@pytest.fixture(scope="module")
def moved_fmu(tmp_path_factory):
    """Gain.fmu built in a folder that is then deleted, copied to a folder of its own."""
    build = tmp_path_factory.mktemp("build_here")
    built, = build_all(build, names=["Gain"], script_dir=TEST_FMU_SCRIPTS, verbose=False)
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    fmu = Path(shutil.copy(built, elsewhere / "Gain.fmu"))
    shutil.rmtree(build)
    return fmu


def run_ecos(fmu: Path, env_changes: dict[str, str]) -> tuple[subprocess.CompletedProcess,
                                                             list[dict[str, str]]]:
    """``ecos simulate`` of ``fmu`` for 20 steps of 10 ms in its folder; (process, CSV rows)."""
    hosts = pytest.importorskip("cosim.crosstool.hosts")
    pytest.importorskip("ecospy", reason="ecospy missing: pip install -e .[crosstool]")
    env = {**hosts.ecos_environment(), "TMPDIR": str(fmu.parent), **env_changes}
    cmd = [str(hosts.ecos_binary()), "simulate", "--path", str(fmu), "--stepSize", "0.01",
           "--stopTime", "0.2", "--noParallel", "--logLevel", "warn"]
    proc = subprocess.run(cmd, cwd=fmu.parent, env=env, capture_output=True, text=True,
                          timeout=300)
    # Ecos itself marks the extracted binary executable with an unquoted shell `chmod`, which
    # fails (harmlessly: the file keeps its mode) when the path has a space: its own lines,
    # not the FMU's, so they are left out of what the tests compare
    proc.stderr = "".join(line for line in proc.stderr.splitlines(keepends=True)
                          if not line.startswith("chmod: cannot access"))
    table = fmu.with_suffix(".csv")
    rows = []
    if table.is_file():
        with table.open() as f:
            rows = [{k.strip(): v.strip() for k, v in r.items()}
                    for r in csv.DictReader(f, skipinitialspace=True)]
    return proc, rows


@needs_shim
@pytest.mark.skipif(not SHARED, reason="this Python has no shared libpython for a C++ host")
@pytest.mark.slow
def test_ecos_cli_runs_the_moved_fmu(moved_fmu):
    proc, rows = run_ecos(moved_fmu, {})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "fmi2Instantiate" not in proc.stderr
    assert len(rows) == 20  # Ecos accumulates t += h: 0 to 0.19 s
    assert {r["instance::k[REAL]"] for r in rows} == {"2.000000"}  # the parameter's start
    assert {r["instance::u_max[REAL]"] for r in rows} == {"1000.000000"}


def refused(fmu: Path, tried: str, needs: str = "3.99") -> str:
    return (f"FMU instance '{fmu}': fmi2Instantiate: no usable Python for this FMU, which needs "
            f"CPython {needs} with numpy. Tried: the host process (no Python loaded); "
            f"libpython{needs}.so.1.0 by name (libpython{needs}.so.1.0: cannot open shared "
            f"object file: No such file or directory); {tried}. Install that Python's shared "
            "library, put its folder on LD_LIBRARY_PATH or set SOFTARM_LIBPYTHON to the path "
            f"of libpython{needs}.so.1.0\n")


def assert_no_values(rows: list[dict[str, str]]) -> None:
    """Every Real the host read is NaN (no instance), never a silent 0."""
    reals = [v for r in rows for k, v in r.items() if k.endswith("[REAL]")]
    assert reals and {v.lstrip("-") for v in reals} == {"nan"}


@needs_shim
@pytest.mark.slow
def test_ecos_cli_without_a_findable_libpython_fails_clearly(moved_fmu):
    """The FMU's Python (3.99 here: no such library anywhere) is not in the host, not found by
    soname, and SOFTARM_LIBPYTHON names a missing file."""
    fmu = with_python_version(moved_fmu, moved_fmu.with_name("Gain399.fmu"), "3.99")
    missing = moved_fmu.parent / "no such dir" / "libpython3.99.so"
    proc, rows = run_ecos(fmu, {"SOFTARM_LIBPYTHON": str(missing), "LD_LIBRARY_PATH": ""})
    assert proc.stderr == refused(fmu, f"SOFTARM_LIBPYTHON={missing} ({missing}: cannot open "
                                       "shared object file: No such file or directory)")
    assert_no_values(rows)
    proc, rows = run_ecos(fmu, {"SOFTARM_LIBPYTHON": "", "LD_LIBRARY_PATH": ""})
    assert proc.stderr == refused(fmu, "SOFTARM_LIBPYTHON (not set)")
    assert_no_values(rows)


@needs_shim
@pytest.mark.skipif(not SHARED, reason="this Python has no shared libpython")
@pytest.mark.slow
def test_ecos_cli_with_another_python_version_fails_clearly(moved_fmu):
    fmu = with_python_version(moved_fmu, moved_fmu.with_name("Gain398.fmu"), "3.98")
    proc, rows = run_ecos(fmu, {"SOFTARM_LIBPYTHON": str(LIBPYTHON)})
    assert proc.stderr == refused(
        fmu, f"SOFTARM_LIBPYTHON={LIBPYTHON} (is Python {platform.python_version()}, not 3.98)",
        needs="3.98")
    assert_no_values(rows)


@needs_shim
@pytest.mark.skipif(not SHARED, reason="this Python has no shared libpython for a C++ host")
@pytest.mark.slow
def test_ecos_cli_with_a_python_that_cannot_start_fails_clearly(moved_fmu):
    """CPython's own initialization fails (no standard library under PYTHONHOME): before, its
    Py_FatalError aborted the host."""
    proc, rows = run_ecos(moved_fmu, {"PYTHONHOME": str(moved_fmu.parent / "no python here")})
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.endswith(  # after CPython's own report of its path configuration
        f"FMU instance '{moved_fmu}': fmi2Instantiate: Python {platform.python_version()} at "
        f"{LIBPYTHON} (found by name) could not start: init_fs_encoding: failed to get the "
        "Python codec of the filesystem encoding\n")
    assert_no_values(rows)


# ---------------------------------------------------------------- a Python host without numpy

# A Python host of its own (fmpy itself needs numpy): the FMI calls through ctypes.
CTYPES_HOST = """
import ctypes, re, sys, tempfile, zipfile
from pathlib import Path
try:
    import numpy
    print("numpy is importable")
except ImportError:
    pass
unzip = Path(tempfile.mkdtemp())
zipfile.ZipFile(sys.argv[1]).extractall(unzip)
guid = re.search(r'guid="([^"]+)"', (unzip / "modelDescription.xml").read_text()).group(1)
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p)
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.c_void_p),
                ("freeMemory", ctypes.c_void_p), ("stepFinished", ctypes.c_void_p),
                ("componentEnvironment", ctypes.c_void_p)]
def log(env, instance, status, category, message):
    print(f"[{status}] {instance.decode()}: {message.decode()}")
callbacks = Callbacks(LOGGER(log), None, None, None, None)
fmu = ctypes.CDLL(str(unzip / "binaries" / "linux64" / "Gain.so"))
fmu.fmi2Instantiate.restype = ctypes.c_void_p
fmu.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                                ctypes.c_char_p, ctypes.POINTER(Callbacks), ctypes.c_int,
                                ctypes.c_int]
component = fmu.fmi2Instantiate(b"gain", 1, guid.encode(), (unzip / "resources").as_uri().encode(),
                                ctypes.byref(callbacks), 0, 1)
print("instantiated" if component else "fmi2Instantiate returned NULL")
"""


@needs_shim
@pytest.mark.skipif(not SHARED, reason="the expected message names the shared libpython")
@pytest.mark.slow
def test_python_host_without_numpy_gets_a_clear_error(moved_fmu, tmp_path):
    venv = tmp_path / "venv"  # a fresh venv: the standard library, no numpy
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    (tmp_path / "host.py").write_text(CTYPES_HOST)
    proc = subprocess.run([str(venv / "bin" / "python"), str(tmp_path / "host.py"),
                           str(moved_fmu)], capture_output=True, text=True, timeout=300,
                          env={"PATH": "/usr/bin:/bin", "TMPDIR": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == (
        "[3] gain: fmi2Instantiate: the FMU's Python cannot import numpy (ModuleNotFoundError: "
        f"No module named 'numpy'): this FMU needs CPython {VERSION} with numpy; it got Python "
        f"{platform.python_version()} at {mapped_libpython()} (already in the process): "
        "install what "
        "is missing in the host's Python\n"
        "fmi2Instantiate returned NULL\n")
    assert proc.stderr == ""  # a Python host: the logger is the channel


@needs_shim
@pytest.mark.skipif(not SHARED, reason="the expected message names the shared libpython")
@pytest.mark.slow
def test_python_host_of_another_version_gets_a_clear_error(moved_fmu, tmp_path):
    """(a) finds the host's own Python; of another version, nothing else is tried."""
    fmu = with_python_version(moved_fmu, tmp_path / "Gain.fmu", "3.99")
    (tmp_path / "host.py").write_text(CTYPES_HOST)
    proc = subprocess.run([sys.executable, str(tmp_path / "host.py"), str(fmu)],
                          capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, TMPDIR=str(tmp_path)))  # the host extracts there
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "numpy is importable\n" + (
        "[3] gain: fmi2Instantiate: no usable Python for this FMU, which needs CPython 3.99 "
        f"with numpy. Tried: the host process (its Python, {mapped_libpython()}, is Python "
        f"{platform.python_version()}, not 3.99: a second Python cannot be loaded into it)\n"
        "fmi2Instantiate returned NULL\n")


# ---------------------------------------------------------------- win64

def objdump(data: bytes, where: Path) -> str:
    where.write_bytes(data)
    return subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(where)], capture_output=True,
                          text=True, check=True).stdout


def dll_exports(dump: str) -> set[str]:
    table = dump.split("[Ordinal/Name Pointer] Table", 1)[1]
    return set(re.findall(r"^\s+\[\s*\d+\]\s+(\S+)$", table, flags=re.M))


@needs_mingw
def test_win64_binary_is_the_shim_in_front_of_pythonfmus_dll(built_fmus, tmp_path):
    for fmu in sorted(built_fmus.glob("*.fmu")):
        files = binaries(fmu)
        shim = objdump(files[f"binaries/win64/{fmu.stem}.dll"], tmp_path / "shim.dll")
        real = objdump(files["binaries/win64/pythonfmu-export.dll"], tmp_path / "real.dll")
        # the shim exports every FMI 2.0 co-simulation function, as pythonfmu's DLL does
        assert dll_exports(shim) == FMI2_CS_FUNCTIONS | {
            "softarm_report_status", "softarm_fast_attach", "softarm_calling_instance",
            "softarm_reusable_state"}
        assert FMI2_CS_FUNCTIONS <= dll_exports(real)
        # and imports only Windows' own DLLs: no python DLL, nothing by path
        assert re.findall(r"DLL Name: (\S+)", shim) == ["KERNEL32.dll", "msvcrt.dll"]
        assert "python3.dll" in re.findall(r"DLL Name: (\S+)", real)  # loaded lazily
        for path in build_paths(built_fmus):
            assert path.encode() not in files[f"binaries/win64/{fmu.stem}.dll"], path


@needs_mingw
@needs_shim
def test_win64_and_linux64_shims_carry_the_same_error_messages(built_fmus):
    files = binaries(built_fmus / "Gain.fmu")
    linux, win = files["binaries/linux64/Gain.so"], files["binaries/win64/Gain.dll"]
    for text in [b"is not a folder holding the FMU's resources", b"no usable Python for this "
                 b"FMU, which needs %s. Tried: %s", b"the FMU's Python cannot import %s (%s)",
                 b"fmi2Instantiate: instanceName is NULL", b"softarm_host.txt"]:
        assert text in linux and text in win, text
    assert b"python%d%d.dll" in win and b"libpython%d.%d.so.1.0" in linux


@pytest.mark.slow
def test_build_without_mingw_keeps_pythonfmus_dll_and_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINGW_CC", "")
    fmu, = build_all(tmp_path, names=["Gain"], script_dir=TEST_FMU_SCRIPTS, verbose=False)
    assert ("warning: no x86_64-w64-mingw32-gcc (Debian: apt-get install "
            "gcc-mingw-w64-x86-64): the FMUs' win64 binaries are pythonfmu's DLL without the "
            "status shim (on Windows errors are then only logged)") in capsys.readouterr().err
    import pythonfmu

    stock = Path(pythonfmu.__file__).parent / "resources/binaries/win64/pythonfmu-export.dll"
    assert binaries(fmu)["binaries/win64/Gain.dll"] == stock.read_bytes()
    assert "binaries/win64/pythonfmu-export.dll" not in binaries(fmu)
    assert fmpy.read_model_description(str(fmu)).description.endswith(
        "win64 (pythonfmu's stock binary without the status shim: errors are only logged, "
        "never returned as fmi2Error); no darwin64.")
