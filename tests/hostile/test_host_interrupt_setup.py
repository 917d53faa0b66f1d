"""Ctrl-C before the first step (issue 21.1): during the start-up imports, inside the FMUs'
fmi2Instantiate and initialization, while a campaign's cluster starts, while FMUs are built
or benchmarked. Each command runs in its own session and gets SIGINT on its whole process
group, as a terminal's Ctrl-C does (a child of a non-interactive shell's background job
ignores SIGINT and would prove nothing), at a moment found by watching the child, not by a
delay: the shared libraries mapped into it (/proc/PID/maps), its child processes, its files.

Every case: exit code 130, a last line on stderr saying what was interrupted, no traceback,
no FMU reported as failed, what was there before kept, nothing left in TMPDIR.

What no test can reach: a SIGINT during the interpreter's own start-up, before the first line
of softarm runs (site and the .pth files of the installation), is Python's (a traceback from
site.py, or the process killed by the signal): about 0.1 s here (README, "Tests")."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from host_cases import (
    CHILD_PATH,
    ROOT,
    TIMEOUT,
    child_env,
    finish,
    loop_archive,
    read_csv,
    scratch_folders,
)

pytestmark = pytest.mark.slow  # each case starts the CLI and waits for its imports

#: what no interrupted command may print
NEVER = ("Traceback", "failed to instantiate", "fmi2Fatal", "fmi2Error", "KeyboardInterrupt")
START_UP = "interrupted at start-up: nothing was done"


def launch(args, tmpdir: Path, console_script: bool = False) -> subprocess.Popen:
    """``python -m cosim.cli ARGS`` (or the console script's code) in a new session."""
    program = (["-c", "import sys; from cosim.cli import entry; sys.exit(entry())"]
               if console_script else ["-m", "cosim.cli"])
    return subprocess.Popen(
        [sys.executable, *program, *map(str, args)], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, cwd=ROOT,
        env=child_env(TMPDIR=str(tmpdir), PYTHONPATH=CHILD_PATH),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        start_new_session=True)


def family(pid: int) -> list[int]:
    """``pid`` and its descendants (from /proc/*/stat)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo += [c for c, parent in parents.items() if parent == p]
    return found


def mapped(fragment: str, anywhere: bool = False):
    """A condition: a library whose path contains ``fragment`` is mapped into the child (or
    into any of its descendants)."""
    def condition(proc: subprocess.Popen) -> bool:
        for pid in family(proc.pid) if anywhere else [proc.pid]:
            try:
                if fragment in Path(f"/proc/{pid}/maps").read_text():
                    return True
            except OSError:
                pass
        return False

    condition.__name__ = f"{fragment} mapped"
    return condition


def interrupt_when(proc: subprocess.Popen, condition, timeout: float = TIMEOUT
                   ) -> tuple[int, str, str]:
    """Poll ``condition(proc)``; when it holds, SIGINT to the child's process group; then
    (exit code, stdout, stderr). Fails if the child ends first or never gets there."""
    deadline = time.monotonic() + timeout
    while not condition(proc):
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"child exited ({proc.returncode}) before "
                                 f"{condition.__name__}: {err}")
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError(f"timed out waiting for {condition.__name__}")
        time.sleep(0.003)
    proc.family = family(proc.pid)  # type: ignore[attr-defined]
    os.killpg(proc.pid, signal.SIGINT)
    return finish(proc)


def alive(pids: list[int], wait: float = 10.0) -> list[int]:
    """Those of ``pids`` still running (not zombies) after up to ``wait`` s."""
    deadline = time.monotonic() + wait
    while True:
        running = []
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                running.append(pid)
        if not running or time.monotonic() > deadline:
            return running
        time.sleep(0.1)


def assert_interrupted(code: int, err: str, last_line: str | re.Pattern) -> None:
    assert code == 130, err
    for text in NEVER:
        assert text not in err, err
    line = err.strip().splitlines()[-1]
    if isinstance(last_line, re.Pattern):
        assert last_line.fullmatch(line), err
    else:
        assert line == last_line, err


@pytest.fixture(scope="module")
def study4_ssp(built_fmus, tmp_path_factory):
    return loop_archive(tmp_path_factory.mktemp("loops") / "loop4.ssp", built_fmus, number=4,
                        controller="adaptive_sigma")


# the moments of `softarm run`, in the order they come: the first heavy import, the last
# imports (python-control's slycot), fmi2Instantiate of the first FMU (its Python imports
# the FMU's package), the FMUs' initialization (the first exitInitializationMode imports
# numba and loads the compiled kernels)
RUN_MOMENTS = {
    "first-import": ("numpy/_core/_multiarray_umath", False),
    "last-imports": ("slycot/_wrapper", False),
    "fmi2Instantiate": ("TrajectoryGenerator.so", True),
    "initialization": ("libllvmlite.so", True),
}


@pytest.mark.parametrize("moment", list(RUN_MOMENTS))
def test_run_interrupted_before_the_first_step(moment, study4_ssp, tmp_path):
    """softarm run of study 4's loop: interrupted before it computed a row, it says so, keeps
    the previous generation's results.csv (nothing replaces it) and, once it had started the
    run, records it in run.json."""
    fragment, running = RUN_MOMENTS[moment]
    out, tmpdir = tmp_path / "out", tmp_path / "tmp"
    out.mkdir()
    tmpdir.mkdir()
    (out / "results.csv").write_text("old generation\n")
    (out / "run.json").write_text("{}\n")
    proc = launch(["run", study4_ssp, "--stop", "30", "--out", out], tmpdir)
    code, stdout, err = interrupt_when(proc, mapped(fragment))
    results = out / "results.csv"
    assert_interrupted(code, err, START_UP if not running else
                       f"interrupted before the first step: no rows, {results} left as it was")
    assert stdout == "" and results.read_text() == "old generation\n"
    manifest = json.loads((out / "run.json").read_text())
    if running:
        assert (manifest["status"], manifest["rows"], manifest["results"]) == (
            "interrupted", 0, None)
    else:
        assert manifest == {}
    assert sorted(p.name for p in out.iterdir()) == ["results.csv", "run.json"]
    assert scratch_folders(tmpdir) == []


def test_the_console_scripts_entry_point_is_guarded_too(study4_ssp, tmp_path):
    """``softarm`` itself (``from cosim.cli import entry``), interrupted in its first heavy
    import."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    proc = launch(["run", study4_ssp, "--out", tmp_path / "out"], tmpdir, console_script=True)
    code, _, err = interrupt_when(proc, mapped("numpy/_core/_multiarray_umath"))
    assert_interrupted(code, err, START_UP)
    assert not (tmp_path / "out").exists() and scratch_folders(tmpdir) == []


@pytest.mark.parametrize("jobs", [1, 2])
def test_study_interrupted_in_fmi2instantiate(jobs, built_fmus, tmp_path):
    """softarm study, the loops in this process (--jobs 1) or in pool workers (--jobs 2):
    interrupted while the first FMU instantiates, every run it started is recorded as
    interrupted with 0 rows, none as failed; metrics.csv holds no row."""
    out, tmpdir = tmp_path / "out", tmp_path / "tmp"
    tmpdir.mkdir()
    proc = launch(["study", "1", "--controllers", "pdfl,passivity", "--jobs", jobs,
                   "--stop", "30", "--out", out, "--fmus", built_fmus, "--no-report"], tmpdir)
    code, _, err = interrupt_when(proc, mapped("TrajectoryGenerator.so", anywhere=True))
    assert_interrupted(code, err, re.compile(
        rf"study 1 interrupted at t = 0 s; kept in {re.escape(str(out))}: "
        r"((pdfl|passivity) \(interrupted, 0 rows\)(, passivity \(interrupted, 0 rows\))?"
        r"|no rows)"))
    record = json.loads((out / "runs.json").read_text())
    statuses = {k: v["status"] for k, v in record["runs"].items()}
    assert set(statuses.values()) <= {"interrupted", "not run"}, statuses
    assert read_csv(out / "metrics.csv")[1] == []
    assert list(out.glob("*.part")) == [] and scratch_folders(tmpdir) == []


CAMPAIGN = """study = 2
controllers = ["pdfl", "passivity"]
stop = 3.0
samples = 6
design = "monte-carlo"
seed = 1
[parameters]
"plant.m" = { dist = "normal", mean = 0.13, std = 0.01 }
"""


def _spawned_worker(proc: subprocess.Popen) -> bool:
    """A Dask worker process is being started (multiprocessing's spawn)."""
    for pid in family(proc.pid)[1:]:
        try:
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return True
        except OSError:
            pass
    return False


_spawned_worker.__name__ = "a worker process spawned"
CAMPAIGN_MOMENTS = {"first-import": mapped("numpy/_core/_multiarray_umath"),
                    "cluster-start": _spawned_worker,
                    "runs": mapped("SoftArmPlant.so", anywhere=True)}


@pytest.mark.parametrize("moment", list(CAMPAIGN_MOMENTS))
def test_campaign_interrupted_at_start_up_cluster_start_and_runs(moment, built_fmus, tmp_path):
    """softarm campaign with a local cluster of 2 workers: interrupted while importing, while
    the workers start, or while they run: one line, no traceback from any of its processes
    (its workers never see the terminal's SIGINT), every worker gone; the runs finished
    before are in runs.parquet, each whole."""
    spec, out, tmpdir = tmp_path / "spec.toml", tmp_path / "out", tmp_path / "tmp"
    spec.write_text(CAMPAIGN)
    tmpdir.mkdir()
    proc = launch(["campaign", spec, "--out", out, "--workers", "2", "--fmus", built_fmus,
                   "--quiet"], tmpdir)
    code, _, err = interrupt_when(proc, CAMPAIGN_MOMENTS[moment])
    assert alive(proc.family[1:]) == []
    if moment == "first-import":
        assert_interrupted(code, err, START_UP)
        assert not out.exists()
        return
    assert_interrupted(code, err, re.compile(
        rf"interrupted(: the finished runs are kept in {re.escape(str(out))}; run again with "
        r"--resume| \(softarm campaign\))"))
    # nothing of the local cluster's is left in the TMPDIR, and Dask logged nothing after
    # the last line (above: its workers' folders go at exit, after the workers)
    assert sorted(p.name for p in tmpdir.iterdir()) == []
    if (out / "runs.parquet").exists():
        import pyarrow.parquet as pq

        runs = pq.read_table(out / "runs.parquet").to_pandas()
        assert set(runs["status"]) <= {"ok"} and len(runs) < 12
        assert runs["rms_steady_m"].notna().all()


def _whole_fmu(path: Path) -> None:
    """A complete FMU of the build: a zip with its model description, the status shim and
    pythonfmu's library beside it, and bytecode."""
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None
        names = set(z.namelist())
    assert {f"binaries/linux64/{path.stem}.so", "binaries/linux64/libpythonfmu-export.so",
            "modelDescription.xml"} <= names, sorted(names)
    assert any(n.endswith(".pyc") for n in names)
    assert "(status shim)" in read_model_description(str(path)).description


def test_build_interrupted_keeps_only_whole_fmus(tmp_path):
    """softarm build interrupted as soon as a file shows in --out (pythonfmu used to write
    its FMU there, before the status shim was put in, and FmuFolder took it for built):
    every FMU in --out is whole, no partial file is left, the line names those built, and
    none of the build's temporary folders (its own, pythonfmu's) stays in TMPDIR."""
    out, tmpdir = tmp_path / "fmus", tmp_path / "tmp"
    tmpdir.mkdir()
    proc = launch(["build", "--out", out, "--no-cache-fill", "--quiet"], tmpdir)

    def an_fmu_in_out(_proc) -> bool:
        return out.is_dir() and any(out.iterdir())

    an_fmu_in_out.__name__ = "a file in --out"
    code, _, err = interrupt_when(proc, an_fmu_in_out)
    fmus = sorted(out.glob("*.fmu"))
    assert_interrupted(code, err, re.compile(
        rf"interrupted: {len(fmus)} FMU\(s\) built into {re.escape(str(out))} before Ctrl-C "
        rf"\({re.escape(', '.join(p.name for p in fmus)) or 'none'}\), none half-written"))
    assert sorted(out.iterdir()) == fmus  # nothing else: no partial file
    for fmu in fmus:
        _whole_fmu(fmu)
    assert scratch_folders(tmpdir) == []


def test_bench_interrupted_while_it_times_the_plant_fmu(built_fmus, tmp_path):
    """softarm bench interrupted inside its calls of the plant FMU (through fmpy, outside the
    master): the interruption, not an FMU error; no figures printed."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    proc = launch(["bench", "--fmus", built_fmus, "--quick"], tmpdir)
    code, stdout, err = interrupt_when(proc, mapped("SoftArmPlant.so"))
    assert_interrupted(code, err, "interrupted (softarm bench)")
    assert stdout == "" and scratch_folders(tmpdir) == []
