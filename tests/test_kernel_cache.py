"""The kernels' on-disk cache (softarm.kernels, issue #13 point 2).

Compiled once per machine and kernel version, found again by every new process whatever
folder its FMUs were extracted to; three processes compiling at once into an empty folder
agree and leave a valid cache; ``softarm build`` pre-fills it and ``softarm cache`` shows and
clears it. Each process here gets its own XDG_CACHE_HOME (never the user's cache). Times
are printed, never asserted.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cosim.runtime import build
from softarm import kernels

pytestmark = pytest.mark.slow  # numba compiles from an empty cache

ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = ("plant_advance", "observer_advance", "pdfl_force", "passivity_force",
                "adaptive_advance", "tip_reference")

# Loads the kernels, runs the plant model on them, reports numba's cache statistics.
PROBE = '''
import json, sys, time
start = time.perf_counter()
from softarm import kernels
from softarm.plant import SoftArmModel
module, why = kernels.load()
seconds = time.perf_counter() - start
model = SoftArmModel(kernels=module)
y, h = model.initial_state().tolist(), float("inf")
for k in range(50):
    y, h, _, _ = model.advance_floats(y, [30.0, 10.0 + k, 5.0], 1e-3, h)
stats = {name: getattr(module, name).stats for name in ENTRY_POINTS}
print(json.dumps({"why": why, "seconds": seconds, "y": y, "file": module.__file__,
                  "hits": sum(sum(s.cache_hits.values()) for s in stats.values()),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats.values())}))
'''.replace("ENTRY_POINTS", repr(ENTRY_POINTS))

# Five FMUs of study 4 instantiated and initialised in a fresh process (a fresh extraction).
STARTUP = '''
import json, sys, time
start = time.perf_counter()
from cosim.runtime.fmu import FmuInstance
imported = time.perf_counter()
instances = []
for name in ("TrajectoryGenerator", "AdaptivePassivityController", "SoftArmPlant", "Sensor",
             "HighGainObserver"):
    inst = FmuInstance(f"{sys.argv[1]}/{name}.fmu", name)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    instances.append(inst)
done = time.perf_counter()
module = next(m for n, m in sys.modules.items() if n.startswith("softarm_kernels_"))
stats = [getattr(module, name).stats for name in ENTRY_POINTS]
print(json.dumps({"import_s": imported - start, "five_fmus_s": done - imported,
                  "file": module.__file__, "logs": [m for i in instances for _, m in i.messages
                                                     if "uncompiled" in m],
                  "hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats)}))
'''.replace("ENTRY_POINTS", repr(ENTRY_POINTS))


def environment(cache_home: Path) -> dict:
    env = {**os.environ, "XDG_CACHE_HOME": str(cache_home),
           "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "components")])}
    env.pop(kernels.DISABLE_ENV, None)
    return env


def start(code: str, cache_home: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), *args],
                            env=environment(cache_home), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def warm_cache(tmp_path_factory):
    """An XDG_CACHE_HOME filled by three processes compiling at once into an empty folder,
    with their reports."""
    home = tmp_path_factory.mktemp("xdg")
    procs = [start(PROBE, home) for _ in range(3)]
    return home, [finish(p) for p in procs]


def test_three_first_compiles_at_once_agree_and_leave_a_valid_cache(warm_cache):
    home, first = warm_cache
    assert all(r["why"] == "" for r in first)
    assert first[0]["y"] == first[1]["y"] == first[2]["y"]  # the same machine code
    print("first compiles (s):", [round(r["seconds"], 1) for r in first])
    again = finish(start(PROBE, home))
    assert again["misses"] == 0 and again["hits"] == len(ENTRY_POINTS)
    assert again["y"] == first[0]["y"]
    print(f"warm load in a new process: {again['seconds']:.2f} s (softarm.kernels import "
          f"and load, numba's own start-up included)")
    info = kernels_info(home)
    assert [(f["hash"], f["current"]) for f in info["folders"]] == [(info["current"], True)]


def kernels_info(home: Path) -> dict:
    code = "import json; from softarm import kernels; print(json.dumps(kernels.cache_info()))"
    return finish(start(code, home))


def test_the_cache_survives_extraction(warm_cache, built_fmus):
    """Two new processes extract the FMUs to two fresh folders: the kernels' source files
    differ in path and mtime, and both load from the cache (no compile). Prints the start-up
    time of five FMUs."""
    home, _ = warm_cache
    runs = [finish(start(STARTUP, home, str(built_fmus))) for _ in range(2)]
    assert runs[0]["file"] != runs[1]["file"]  # each in its own extraction folder
    for run in runs:
        assert Path(run["file"]).name == "kernel_code.py" and "softarm_fmu_" in run["file"]
        assert run["misses"] == 0 and run["hits"] == len(ENTRY_POINTS)
        assert run["logs"] == []
        print(f"new process, warm cache: imports {run['import_s']:.2f} s, five study-4 FMUs "
              f"instantiated and initialised in {run['five_fmus_s']:.2f} s")


def test_an_fmus_deleted_extraction_folder_does_not_break_its_loaded_kernels(tmp_path):
    """A host may delete the folder it extracted an FMU to while the FMU's package stays
    imported (libcosim does, and the master's next instance of that FMU then reuses the
    package): loading the kernels must not read kernel_code.py again."""
    import importlib.util
    import shutil

    loaded = kernels.load()  # as the host's first instance of the FMU did
    copy = tmp_path / "softarm_copy"
    shutil.copytree(Path(kernels.__file__).parent, copy)
    spec = importlib.util.spec_from_file_location("softarm_copy", copy / "__init__.py",
                                                  submodule_search_locations=[str(copy)])
    package = importlib.util.module_from_spec(spec)
    sys.modules["softarm_copy"] = package
    try:
        spec.loader.exec_module(package)
        import softarm_copy.kernels as copied  # noqa: PLC0415 (the copy, imported by path)

        shutil.rmtree(copy)
        module, why = copied.load()
        assert (module, why) == loaded  # the same compiled module, no error
    finally:
        for name in [n for n in sys.modules if n.startswith("softarm_copy")]:
            del sys.modules[name]


def test_without_a_writable_cache_folder_the_kernels_compile_for_the_process(tmp_path):
    """XDG_CACHE_HOME a file: nothing can be cached, the kernels still compile (no cache
    file anywhere) and fill_cache says why."""
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    code = ("import json; from softarm import kernels; r = kernels.fill_cache(); "
            "m, _ = kernels.load(); print(json.dumps([r, m.KERNEL_CACHE_DIR]))")
    filled, folder = finish(start(code, blocker))
    assert filled["compiled"] and filled["folder"] == "" == folder
    assert filled["reason"] == (f"{blocker}/softarm-cosim/numba is not writable: compiled "
                                "for this process only")


def test_the_key_is_the_text_and_numbas_version():
    key = kernels.source_hash("0.68.1")
    assert len(key) == 16 and int(key, 16) >= 0
    assert key == kernels.source_hash("0.68.1") != kernels.source_hash("0.69.0")


def test_build_prefills_and_cache_clears(warm_cache, tmp_path):
    """``prefill_kernel_cache`` (what ``softarm build`` calls) finds the warm cache; the
    build itself never compiles (``--no-cache-fill`` leaves an empty cache empty); ``softarm
    cache info`` lists the versions and ``softarm cache clear`` removes them."""
    assert build.KERNELS_OFF_ENV == kernels.DISABLE_ENV
    home, _ = warm_cache
    env_before = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(home)
    try:
        filled = build.prefill_kernel_cache()
    finally:
        if env_before is None:
            os.environ.pop("XDG_CACHE_HOME")
        else:
            os.environ["XDG_CACHE_HOME"] = env_before
    assert filled["compiled"] and Path(filled["folder"]).parent == home / "softarm-cosim/numba"
    print(f"prefill with a warm cache: {filled['seconds']:.2f} s")

    empty = tmp_path / "empty"
    cli = [sys.executable, "-m", "cosim.cli"]
    built = subprocess.run([*cli, "build", "Sensor", "-o", str(tmp_path / "fmus"),
                            "--no-cache-fill", "--quiet"], env=environment(empty),
                           capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr
    assert built.stdout.startswith(f"built {tmp_path / 'fmus' / 'Sensor.fmu'} (status shim")
    assert not (empty / "softarm-cosim").exists()

    other = tmp_path / "other"
    (other / "softarm-cosim" / "numba" / "0123456789abcdef").mkdir(parents=True)
    (other / "softarm-cosim" / "numba" / "0123456789abcdef" / "x.nbi").write_bytes(b"1234")
    root = other / "softarm-cosim" / "numba"
    info = subprocess.run([*cli, "cache", "info"], env=environment(other),
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0
    lines = info.stdout.splitlines()
    assert lines[0] == f"kernel cache: {root}"
    assert lines[1] == f"this installation's kernels: {kernels.source_hash(_numba())}"
    assert lines[2:] == ["  0123456789abcdef  1 files  0.0 MB"]
    cleared = subprocess.run([*cli, "cache", "clear"], env=environment(other),
                             capture_output=True, text=True, timeout=60)
    assert cleared.stdout == f"removed 1 cached kernel version(s) from {root}\n"
    assert list(root.iterdir()) == []
    info = subprocess.run([*cli, "cache", "info"], env=environment(other),
                          capture_output=True, text=True, timeout=60)
    assert info.stdout.splitlines()[2:] == ["  (empty)"]


def _numba() -> str:
    import numba

    return numba.__version__
