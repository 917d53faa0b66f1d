"""Exit soak: launch many processes that load and free FMUs, and count the ones that abort
at exit (issue 10, point 7: "corrupted double-linked list" at process exit).

    python -m cosim.crosstool.exit_soak --fmus fmus --runs 40 [--settings
    host,host-noproxy,numba,ecos]
                              [--outputs pipe,file]

Settings (each launch is its own process):
  ``host``          a Python host using fmpy's ``FMU2Slave`` with fmpy's logger proxy: every FMU
                    of ``--fmus`` is instantiated (loggingOn), initialized, read (every Real),
                    stepped 3 times, terminated and freed; then the process exits;
  ``host-noproxy``  the same host with a plain ctypes logger (no fmpy logger proxy);
  ``numba``         the same host (with the proxy) on a tiny FMU whose outputs come from a numba
                    ``@njit`` kernel, built by the soak with the project's build;
  ``ecos``          the ``ecos`` command-line simulator (a C++ host that embeds Python through
                    the FMUs) on study 4's closed loop written as an SSP.
Outputs: ``pipe`` (the child's stdout and stderr are pipes, as in ``subprocess.run(...,
capture_output=True)``) or ``file`` (both go to a regular file).

What the exit corruption hits depends on the heap layout (see cosim/runtime/fmi_shim.c), so launch
``k`` of a setting puts its FMUs (extracted, or the SSP) under a folder whose name is ``k``
characters longer than launch 0's: the sweep covers ``--runs`` path lengths.

A launch *aborts* when it ends with SIGABRT (-6 / 134) or its output holds one of glibc's heap
messages (``corrupted``, ``double free``, ``free():``, ``malloc():``); any other non-zero
exit is a *failure* (counted, with its message). The command exits with 1 if any launch
aborted or failed.

    python -m cosim.crosstool.exit_soak --fmus fmus --valgrind

runs instead the Python host on the first FMU (one is enough: the fault is in every FMU's
copy of pythonfmu's library) and the ecos CLI on study 4, once each under valgrind's memcheck,
and lists the invalid accesses whose innermost frame is in an FMU binary. That check is
deterministic where the soak is statistical: before the fix in cosim/runtime/fmi_shim.c every exit
reads and writes freed memory in ``finalizePythonInterpreter``, whether or not that write
then aborts the process.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

SETTINGS = ("host", "host-noproxy", "numba", "ecos")
OUTPUTS = ("pipe", "file")
HEAP_MESSAGES = ("corrupted", "double free", "free():", "malloc():")
VALGRIND_ERRORS = ("Invalid read", "Invalid write", "Invalid free", "Mismatched free")
HOST_STEPS, HOST_STEP = 3, 1e-3  # what the Python host does with each FMU (s)
ECOS_STEPS, ECOS_STEP = 20, 1e-3  # the ecos CLI's run (it needs >= 10 steps)
NUMBA_MODEL = "NumbaGain"
NUMBA_SCRIPT = '''\
"""Soak FMU: y = k*u computed by a numba @njit kernel."""

import numpy as np
from numba import njit

from softarm.fmi import BlockSlave


@njit(cache=False)
def _scaled(k, u):
    return k * u


class NumbaGain(BlockSlave):
    """y = k*u through a numba kernel (compiled at the first read)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter("k", 2.0, "1", "gain")
        self.input("u", np.ones(3), "1", "input")
        self.output("y", np.zeros(3), "1", "k*u", depends_on=["u[i]", "k"])

    def compute_outputs(self):
        self.y[:] = _scaled(self.k, self.u)

    def step(self, t, h):
        pass
'''


@dataclass
class Launch:
    """One finished process: its exit status (negative: killed by that signal) and output."""

    returncode: int
    output: str

    @property
    def aborted(self) -> bool:
        return (self.returncode in (-signal.SIGABRT, 128 + signal.SIGABRT)
                or any(m in self.output for m in HEAP_MESSAGES))

    @property
    def failed(self) -> bool:
        return self.returncode != 0 and not self.aborted


@dataclass
class SoakResult:
    """The launches of one setting and output mode."""

    setting: str
    output: str
    launches: list[Launch] = field(default_factory=list)

    @property
    def aborts(self) -> int:
        return sum(x.aborted for x in self.launches)

    @property
    def failures(self) -> int:
        return sum(x.failed for x in self.launches)

    def line(self) -> str:
        """``host/file: 3 of 40 launches aborted, 0 failed`` plus the first bad output."""
        text = (f"{self.setting}/{self.output}: {self.aborts} of {len(self.launches)} launches "
                f"aborted, {self.failures} failed")
        bad = next((x for x in self.launches if x.aborted or x.failed), None)
        if bad is not None:
            tail = bad.output.strip().splitlines()[-1:] or [""]
            text += f" (first: exit {bad.returncode}: {tail[0][:200]})"
        return text


def launch(cmd: Sequence[str], output: str, cwd: Path, env: dict[str, str] | None = None,
           timeout: float = 300.0) -> Launch:
    """Run ``cmd`` with stdout and stderr to a pipe or to a regular file (``output``)."""
    if output not in OUTPUTS:
        raise ValueError(f"output = {output!r}: expected one of {', '.join(OUTPUTS)}")
    try:
        if output == "pipe":
            proc = subprocess.run(list(cmd), cwd=cwd, env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, timeout=timeout)
            return Launch(proc.returncode, proc.stdout.decode(errors="replace"))
        log = cwd / "output.txt"
        with open(log, "wb") as f:
            proc = subprocess.run(list(cmd), cwd=cwd, env=env, stdout=f,
                                  stderr=subprocess.STDOUT, timeout=timeout)
        return Launch(proc.returncode, log.read_text(errors="replace"))
    except subprocess.TimeoutExpired:
        return Launch(-signal.SIGKILL, f"timed out after {timeout} s: {' '.join(cmd)}")


def padded_folder(root: Path, k: int) -> Path:
    """``root/d``, ``root/dx``, ``root/dxx``, ...: a new folder whose path is k longer."""
    folder = root / ("d" + "x" * k)
    folder.mkdir(parents=True)
    return folder


def fmu_files(fmu_dir: Path) -> list[Path]:
    files = sorted(Path(fmu_dir).glob("*.fmu"))
    if not files:
        raise FileNotFoundError(f"no .fmu file in {fmu_dir} (build them with 'softarm build')")
    return files


def child_environment() -> dict[str, str]:
    """This environment with the project's root first on PYTHONPATH, so that the child's
    ``python -m cosim.crosstool.exit_soak`` is this module."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    return env


def host_command(fmus: Sequence[Path], extract_root: Path, proxy: bool) -> list[str]:
    """The child Python host's command line (see :func:`run_host`)."""
    cmd = [sys.executable, "-m", "cosim.crosstool.exit_soak", "--child-host", str(extract_root)]
    return cmd + ([] if proxy else ["--no-proxy"]) + [str(f) for f in fmus]


def run_host(fmus: Sequence[str], extract_root: str, proxy: bool) -> None:
    """The child: load, use and free every FMU through fmpy, one after the other (each
    extracted into ``extract_root/<model>``), then return (the process then exits)."""
    import ctypes

    from fmpy import calloc, extract, free, read_model_description
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    messages: list[str] = []

    def logger(env, instance, status, category, message):
        messages.append(message.decode(errors="replace") if message else "")

    log = fmi2CallbackLoggerTYPE(logger)
    callbacks_alive = []  # the host owns the callbacks until the instance is freed
    for path in fmus:
        md = read_model_description(path)
        model = md.coSimulation.modelIdentifier
        unzipdir = extract(path, unzipdir=os.path.join(extract_root, model))
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = log
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        if proxy:
            addLoggerProxy(ctypes.byref(callbacks))
        callbacks_alive.append(callbacks)
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=model,
                        instanceName=model)
        fmu.instantiate(callbacks=callbacks, loggingOn=True)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        reals = [v.valueReference for v in md.modelVariables if v.type == "Real"]
        for k in range(HOST_STEPS):
            fmu.getReal(reals)
            fmu.doStep(k * HOST_STEP, HOST_STEP)
        fmu.terminate()
        fmu.freeInstance()
    print(f"host: {len(fmus)} FMUs loaded, stepped and freed; {len(messages)} log messages")


def memory_errors_in_fmu_code(valgrind_log: str) -> list[str]:
    """The memcheck error records of ``valgrind_log`` (invalid read, write or free) whose
    innermost frame is in an FMU binary (``.../binaries/<platform>/``: pythonfmu's library or
    the status shim), each as its text without the ``==pid==`` prefixes."""
    records: list[list[str]] = [[]]
    for line in valgrind_log.splitlines():
        body = line.split("== ", 1)[1] if line.startswith("==") and "== " in line else line
        if body.strip():
            records[-1].append(body)
        elif records[-1]:
            records.append([])
    errors = []
    for record in records:
        if not record or not record[0].startswith(VALGRIND_ERRORS):
            continue
        top = next((f for f in record[1:] if f.lstrip().startswith("at ")), "")
        if "/binaries/" in top:
            errors.append("\n".join(record))
    return errors


def under_valgrind(cmd: Sequence[str], env: dict[str, str], work: Path,
                   timeout: float = 1800.0) -> tuple[Launch, list[str]]:
    """One launch of ``cmd`` under valgrind's memcheck, with ``PYTHONMALLOC=malloc`` so that
    Python's own allocations are checked too; returns the launch and
    :func:`memory_errors_in_fmu_code` of valgrind's log (kept as ``work/valgrind.txt``)."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        raise FileNotFoundError("valgrind is not installed (Debian: apt-get install valgrind)")
    work.mkdir(parents=True, exist_ok=True)
    log = work / "valgrind.txt"
    env = {**env, "PYTHONMALLOC": "malloc"}
    result = launch([valgrind, "--num-callers=30", f"--log-file={log}", *cmd], "pipe", work,
                    env, timeout)
    return result, memory_errors_in_fmu_code(log.read_text(errors="replace"))


def valgrind_host(fmus: Sequence[Path], work: Path, proxy: bool = True) -> tuple[Launch,
                                                                                 list[str]]:
    """The Python host (:func:`run_host`) on ``fmus`` under :func:`under_valgrind`, with
    the FMUs' kernels off (``SOFTARM_NO_NUMBA=1``): under valgrind, loading numba's LLVM
    takes many minutes, and what happens at exit is the shim's and pythonfmu's doing (the
    compiled step path, which needs the kernels, then stays off too)."""
    return under_valgrind(host_command(fmus, work / "extracted", proxy),
                          {**child_environment(), "SOFTARM_NO_NUMBA": "1"}, work)


def valgrind_ecos(ssp: Path, work: Path) -> tuple[Launch, list[str]]:
    """The ecos CLI on ``ssp`` (:data:`ECOS_STEPS` steps) under :func:`under_valgrind`."""
    from cosim.crosstool.hosts import ecos_command, ecos_environment

    work.mkdir(parents=True, exist_ok=True)
    env = {**ecos_environment(), "TMPDIR": str(work)}  # what ecos extracts stays in work
    return under_valgrind(ecos_command(ssp, ECOS_STEPS, ECOS_STEP), env, work)


def build_numba_fmu(out_dir: Path) -> Path:
    """Build the soak's numba FMU (:data:`NUMBA_SCRIPT`) into ``out_dir`` with the project's
    build (status shim included); returns the .fmu."""
    from cosim.runtime.build import build_all

    with tempfile.TemporaryDirectory(prefix="soak_script_") as tmp:
        (Path(tmp) / f"{NUMBA_MODEL}.py").write_text(NUMBA_SCRIPT)
        return build_all(out_dir, script_dir=tmp, verbose=False)[0]


def write_study4_ssp(fmu_dir: Path, path: Path) -> Path:
    """Study 4's closed loop (adaptive controller with sigma modification, sensor and
    observer) as an SSP holding the FMUs of ``fmu_dir``."""
    from cosim.runtime.ssp import write_ssp
    from cosim.studies.scenarios import system

    spec = system(4, "adaptive_sigma", step=ECOS_STEP)
    spec.stop_time = ECOS_STEPS * ECOS_STEP
    return write_ssp(spec, fmu_dir, path)


def soak_hosts(fmus: Sequence[Path], setting: str, output: str, runs: int,
               work: Path) -> SoakResult:
    """``runs`` launches of the Python host on ``fmus``, launch k extracting under a path
    k characters longer."""
    result = SoakResult(setting, output)
    env = child_environment()
    for k in range(runs):
        folder = padded_folder(work / f"{setting}-{output}", k)
        cmd = host_command(fmus, folder, proxy=setting != "host-noproxy")
        result.launches.append(launch(cmd, output, folder, env))
        shutil.rmtree(folder, ignore_errors=True)
    return result


def soak_ecos(ssp: Path, output: str, runs: int, work: Path) -> SoakResult:
    """``runs`` launches of the ecos CLI on copies of ``ssp``, launch k at a path k
    characters longer."""
    from cosim.crosstool.hosts import ecos_command, ecos_environment

    result = SoakResult("ecos", output)
    base = ecos_environment()
    for k in range(runs):
        folder = padded_folder(work / f"ecos-{output}", k)
        copy = shutil.copyfile(ssp, folder / ssp.name)
        # ecos extracts the SSP and its FMUs under $TMPDIR and leaves the SSP's folder there:
        # the launch's own folder, removed below (its FMUs' paths then grow with k too)
        env = {**base, "TMPDIR": str(folder)}
        result.launches.append(launch(ecos_command(copy, ECOS_STEPS, ECOS_STEP), output,
                                      folder, env))
        shutil.rmtree(folder, ignore_errors=True)
    return result


def soak(fmu_dir: Path, runs: int, settings: Sequence[str] = SETTINGS,
         outputs: Sequence[str] = OUTPUTS, work: Path | None = None) -> list[SoakResult]:
    """Every setting x output mode, ``runs`` launches each; the work folder (default: a
    temporary one) is removed afterwards."""
    bad = [s for s in settings if s not in SETTINGS]
    if bad:
        raise ValueError(f"setting {bad[0]!r}: expected one of {', '.join(SETTINGS)}")
    fmus = fmu_files(fmu_dir)
    with tempfile.TemporaryDirectory(prefix="exit_soak_", dir=work) as tmp:
        root = Path(tmp)
        results = []
        for setting in settings:
            if setting == "numba":
                targets = [build_numba_fmu(root / "numba_fmu")]
            elif setting == "ecos":
                ssp = write_study4_ssp(Path(fmu_dir), root / "ssp" / "study4_adaptive_sigma.ssp")
            for output in outputs:
                if setting == "ecos":
                    results.append(soak_ecos(ssp, output, runs, root))
                else:
                    results.append(soak_hosts(targets if setting == "numba" else fmus,
                                              setting, output, runs, root))
        return results


def _csv(text: str, allowed: Sequence[str], what: str) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    for item in items:
        if item not in allowed:
            raise argparse.ArgumentTypeError(f"{what} {item!r}: expected one of "
                                             f"{', '.join(allowed)}")
    return items


def _valgrind_main(fmu_dir: Path) -> int:
    """``--valgrind``: the Python host on the first FMU, then the ecos CLI on study 4."""
    from cosim.crosstool.hosts import CrossToolError

    failed = False
    try:
        fmu = fmu_files(fmu_dir)[0]
        with tempfile.TemporaryDirectory(prefix="exit_valgrind_") as tmp:
            runs = [(f"the Python host with {fmu.name}", valgrind_host([fmu], Path(tmp) / "host"))]
            try:
                ssp = write_study4_ssp(fmu_dir, Path(tmp) / "ssp" / "study4.ssp")
                runs.append(("the ecos CLI on study 4", valgrind_ecos(ssp, Path(tmp) / "ecos")))
            except CrossToolError as exc:
                print(f"ecos CLI skipped: {exc}")
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for what, (result, errors) in runs:
        for error in errors:
            print(error, end="\n\n")
        print(f"valgrind, {what}: exit {result.returncode}, {len(errors)} invalid accesses "
              "in FMU code")
        failed = failed or bool(errors) or result.returncode != 0
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", type=Path, default=Path("fmus"),
                        help="folder of built FMUs (default: fmus)")
    parser.add_argument("--runs", type=int, default=40,
                        help="launches per setting and output mode (default: 40)")
    parser.add_argument("--settings", type=lambda s: _csv(s, SETTINGS, "setting"),
                        default=list(SETTINGS), help="comma-separated: " + ",".join(SETTINGS))
    parser.add_argument("--outputs", type=lambda s: _csv(s, OUTPUTS, "output"),
                        default=list(OUTPUTS), help="comma-separated: " + ",".join(OUTPUTS))
    parser.add_argument("--valgrind", action="store_true",
                        help="instead: the Python host on the first FMU and the ecos CLI on "
                        "study 4, once each under valgrind")
    parser.add_argument("--child-host", metavar="EXTRACT_ROOT", help=argparse.SUPPRESS)
    parser.add_argument("--no-proxy", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("child_fmus", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child_host:
        run_host(args.child_fmus, args.child_host, proxy=not args.no_proxy)
        return 0
    if args.runs < 1:
        parser.error(f"--runs {args.runs}: must be >= 1")
    if args.valgrind:
        return _valgrind_main(args.fmus)
    try:
        results = soak(args.fmus, args.runs, args.settings, args.outputs)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for r in results:
        print(r.line())
    return 1 if any(r.aborts or r.failures for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
