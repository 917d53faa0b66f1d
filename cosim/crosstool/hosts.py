"""Run one SSP file in other co-simulation tools, for the cross-tool check.

Each ``run_*`` function runs an ``.ssp`` archive (as written by :func:`cosim.runtime.ssp.write_ssp`)
for ``steps`` communication steps of size ``h`` from the start time 0 and returns a
:class:`Trajectory`: the outputs of the requested variables (default: the plant's ``q``,
``qd``, ``h`` and ``tip``) at every communication point the tool reports, indexed by the
number of steps taken (``k = 0`` is the state after initialization).

The tools all step Jacobi-style: every FMU steps from ``t_k`` with the inputs its sources
output at ``t_k``; the trajectories of the states are the same in all of them, and so are
state outputs (all of the plant's: ``q``, ``qd``, ``h``, ``tip`` have no direct feedthrough).
Sample ``k`` holds the outputs at ``t_k = k h`` (after initialization for ``k = 0``). Where
the tools differ:

- time: the master computes ``t_k = t0 + k h``, libcosim counts integer nanoseconds, Ecos
  accumulates ``t += h`` (so its labels, and the times its FMUs get, can differ from
  ``k h`` in the last bits);
- when direct-feedthrough outputs are read: the master (``jacobi``) and libcosim read every
  output right after the FMU's step, so a feedthrough output at ``t_k`` reflects the inputs
  of ``t_{k-1}`` held during that step (the value its consumers use next). Ecos, after
  transferring the new outputs, sets the inputs again and re-reads all outputs, so its
  feedthrough outputs at ``t_k`` reflect the inputs of ``t_k``: what the master and libcosim
  report at ``t_{k+1}`` (for ``k >= 1``). That re-read never reaches another FMU, so the
  dynamics are unchanged (tests/test_cross_tool.py checks both facts).

Tools
    ``run_master``    the project's master (fmpy), ``ordering="jacobi"`` by default;
    ``run_libcosim``  libcosim through libcosimpy, in process;
    ``run_ecospy``    Ecos through ecospy, in process;
    ``run_ecos_cli``  Ecos's ``ecos`` command-line simulator, a C++ host without Python of its
                      own, in a subprocess (see :func:`ecos_command`).

``python -m cosim.crosstool.hosts ecos ARGS...`` runs the ``ecos`` binary shipped in the ecospy
wheel with the environment the project's FMUs need (see :func:`ecos_environment`), e.g.::

    python -m cosim.crosstool.hosts ecos simulate --path sys.ssp --stepSize 0.001 --stopTime 0.2 \\
        --parameterSet parameters
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import math
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.runtime import scratch
from cosim.runtime.build import BuildError, c_compiler, compile_cached, user_cache
from cosim.runtime.ssp import PARAMETER_SET
from cosim.runtime.system import vector

#: What the cross-tool check compares: the plant's state outputs and tip position.
DEFAULT_VARIABLES: tuple[str, ...] = tuple(
    f"plant.{v}" for name in ("q", "qd", "h", "tip") for v in vector(name))

NANOSECOND = 1e-9


class CrossToolError(RuntimeError):
    """A tool could not run the system, with the reason (and its output, where there is)."""


@dataclass
class Trajectory:
    """Samples of ``columns`` (``instance.variable``) reported by ``tool``.

    ``steps[j]`` is the number of communication steps taken before sample ``j`` (0: after
    initialization), ``time[j]`` the time label the tool gives it, ``values[j]`` the outputs.
    ``host_output``: the same samples as the tool's own result file has them, where that
    differs (the ecos CLI's CSV, rounded to 6 decimals).
    """

    tool: str
    steps: np.ndarray
    time: np.ndarray
    columns: list[str]
    values: np.ndarray
    host_output: Trajectory | None = None  # as the tool's own result file has it, if it differs

    def signal(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise KeyError(f"{self.tool}: no recorded signal {name!r}")
        return self.values[:, self.columns.index(name)]

    def __len__(self) -> int:
        return len(self.steps)


@dataclass
class Comparison:
    """Agreement of two trajectories at their common samples (equal step numbers)."""

    reference: str
    tool: str
    samples: int
    max_abs: float  # largest |difference| over common samples and columns
    worst: str  # column and step of the largest difference
    max_time_label: float  # largest |time label difference| at common samples (s)

    def __str__(self) -> str:
        return (f"{self.tool} vs {self.reference}: {self.samples} common samples, max |diff| "
                f"{self.max_abs:.3g} ({self.worst}), time labels within "
                f"{self.max_time_label:.3g} s")


def compare(reference: Trajectory, other: Trajectory) -> Comparison:
    """Largest absolute difference of the common columns at every common sample."""
    common, ia, ib = np.intersect1d(reference.steps, other.steps, return_indices=True)
    if len(common) == 0:
        raise CrossToolError(f"{reference.tool} and {other.tool} have no common sample")
    columns = [c for c in reference.columns if c in other.columns]
    if not columns:
        raise CrossToolError(f"{reference.tool} and {other.tool} have no common column")
    a = reference.values[ia][:, [reference.columns.index(c) for c in columns]]
    b = other.values[ib][:, [other.columns.index(c) for c in columns]]
    diff = np.abs(a - b)
    diff[np.isnan(a) != np.isnan(b)] = np.inf
    diff = np.nan_to_num(diff, nan=0.0)
    j, c = np.unravel_index(int(np.argmax(diff)), diff.shape)
    return Comparison(reference.tool, other.tool, len(common), float(diff[j, c]),
                      f"{columns[c]} at step {int(common[j])}",
                      float(np.max(np.abs(reference.time[ia] - other.time[ib]))))


def _split(variables: Sequence[str]) -> list[tuple[str, str]]:
    out = []
    for v in variables:
        instance, dot, name = v.partition(".")
        if not dot or not name:
            raise ValueError(f"variable {v!r} must be 'instance.variable'")
        out.append((instance, name))
    return out


def _check_steps(steps: int, h: float) -> None:
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps = {steps} must be a positive integer")
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"h = {h} must be a finite number > 0")


def _ssp_path(ssp: str | os.PathLike) -> Path:
    path = Path(ssp).resolve()
    if not path.is_file() or not zipfile.is_zipfile(path):
        raise CrossToolError(f"{path}: not an .ssp archive")
    return path


# -- the project's master ------------------------------------------------------------------
def run_master(ssp: str | os.PathLike, steps: int, h: float,
               variables: Sequence[str] = DEFAULT_VARIABLES, ordering: str = "jacobi"
               ) -> Trajectory:
    """The project's master (:class:`cosim.runtime.master.Master`) on the SSP, read back with
    :func:`cosim.runtime.ssp.read_system`.

    Time: communication points ``t_k = t0 + k h`` computed (never accumulated), passed to
    fmi2DoStep; row ``k`` is labelled ``t_k`` and holds the outputs read after the step that
    ends at ``t_k`` (row 0: after initialization).
    """
    from cosim.runtime.master import Master
    from cosim.runtime.ssp import read_system

    _check_steps(steps, h)
    system, base = read_system(_ssp_path(ssp))
    try:
        result = Master(system, fmu_dir=base, ordering=ordering, step=h,
                        progress=False).run(stop_time=system.start_time + steps * h)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    data = result.data
    columns = list(variables)
    idx = []
    for v in columns:
        if v not in result.columns:
            raise KeyError(f"master: no recorded signal {v!r}")
        idx.append(result.columns.index(v))
    return Trajectory(f"master ({ordering})", np.arange(len(data)), data[:, 0], columns,
                      data[:, idx])


# -- libcosim ------------------------------------------------------------------------------
def run_libcosim(ssp: str | os.PathLike, steps: int, h: float,
                 variables: Sequence[str] = DEFAULT_VARIABLES) -> Trajectory:
    """libcosim (libcosimpy's ``CosimExecution.from_ssp_file``), in process.

    libcosim applies each component's first ParameterSet itself. Time is integer
    nanoseconds: the step is ``round(h / 1 ns)`` ns and communication point ``k`` is exactly
    ``k * step_ns`` ns (passed to fmi2DoStep as that many ns in seconds). Samples come from a
    time-series observer, read through libcosimc directly because libcosimpy's wrapper drops
    the sample of step number 0: sample ``k`` (step number ``k``, labelled ``k * step_ns``)
    holds the outputs read after the step that ends there, sample 0 those after
    initialization. A last-value observer supplies the final sample should the time series
    lack it.
    """
    from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32

    from libcosimpy._internal import libcosimc, wrap_function
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    _check_steps(steps, h)
    path = _ssp_path(ssp)
    step_ns = round(h / NANOSECOND)
    if step_ns <= 0 or abs(step_ns * NANOSECOND - h) > 1e-9 * h:
        raise ValueError(f"h = {h} s is not a whole number of nanoseconds (libcosim's unit)")
    log_output_level(CosimLogLevel.ERROR)
    try:
        execution = CosimExecution.from_ssp_file(str(path), step_size=step_ns)
    except AssertionError as exc:
        raise CrossToolError(f"libcosim could not load {path}: {exc}") from None
    slaves = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs: list[tuple[int, int]] = []
    for instance, name in _split(variables):
        if instance not in slaves:
            raise CrossToolError(f"libcosim: no instance {instance!r} in {path.name}")
        index = slaves[instance]
        by_name = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        if name not in by_name:
            raise CrossToolError(f"libcosim: {instance} has no variable {name!r}")
        refs.append((index, by_name[name]))
    last = CosimObserver.create_last_value()
    series = CosimObserver.create_time_series()
    execution.add_observer(last)
    execution.add_observer(series)
    for index, ref in refs:
        series.start_time_series(index, ref, CosimVariableType.REAL)
    if not execution.step(steps):
        raise CrossToolError(f"libcosim: stepping failed: {_libcosim_error()}")
    n = steps + 1
    get_samples = wrap_function(
        lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
        argtypes=[POINTER(CosimObserver), c_int, c_uint32, c_int64, c_size_t,
                  c_double * n, c_int64 * n, c_int64 * n],
        restype=c_int64)
    values = np.full((n, len(refs)), np.nan)
    step_numbers = np.arange(n)
    time_ns = step_numbers * step_ns
    for c, (index, ref) in enumerate(refs):
        vals, nums, times = (c_double * n)(), (c_int64 * n)(), (c_int64 * n)()
        got = get_samples(series.ptr(), index, ref, 0, n, vals, nums, times)
        if got < 0:
            raise CrossToolError(f"libcosim: no samples: {_libcosim_error()}")
        for j in range(got):
            if not 0 <= nums[j] < n or times[j] != nums[j] * step_ns:
                raise CrossToolError(f"libcosim: sample {j} is step {nums[j]} at "
                                     f"{times[j]} ns, expected {nums[j] * step_ns} ns")
            values[nums[j], c] = vals[j]
    if np.isnan(values[-1]).any():
        values[-1] = [last.last_real_values(i, [r])[0] for i, r in refs]
    if execution.status().current_time != steps * step_ns:
        raise CrossToolError(f"libcosim: ended at {execution.status().current_time} ns, "
                             f"expected {steps * step_ns} ns")
    return Trajectory("libcosim", step_numbers, time_ns * NANOSECOND, list(variables), values)


def _libcosim_error() -> str:
    from libcosimpy._internal import get_last_error_message

    try:
        return get_last_error_message()
    except Exception:  # best effort: the message only
        return "(no message)"


# -- Ecos in process -----------------------------------------------------------------------
def run_ecospy(ssp: str | os.PathLike, steps: int, h: float,
               variables: Sequence[str] = DEFAULT_VARIABLES,
               parameter_set: str | None = PARAMETER_SET) -> Trajectory:
    """Ecos through ecospy (``EcosSimulation(ssp_path=..., step_size=h)``), in process.

    Ecos applies a parameter set only when named: ``init(parameter_set=...)`` with the name
    the project's writer gives every component's set (``cosim.runtime.ssp.PARAMETER_SET``). Time is
    a
    double accumulated as ``t += h`` by Ecos (so ``t_k`` can differ from ``k h`` in the last
    bits, and that accumulated value is what the FMUs get as currentCommunicationPoint);
    sample ``k`` is read with ``get_real`` after the ``k``-th ``step()`` (after ``init`` for
    ``k = 0``) and labelled with ``get_time()``.
    """
    _check_steps(steps, h)
    path = _ssp_path(ssp)
    names = [f"{i}::{n}" for i, n in _split(variables)]
    # Ecos extracts the SSP and its FMUs into TMPDIR (ecos_ssp_*) and never removes them
    with _tmpdir_of_own("softarm_ecospy_"):
        return _run_ecospy(path, steps, names, list(variables), parameter_set, h)


@contextlib.contextmanager
def _tmpdir_of_own(prefix: str) -> Iterator[Path]:
    """TMPDIR pointed at a new scratch folder while inside (for a host library that extracts
    into TMPDIR and leaves it there); then restored, the folder removed."""
    folder = scratch.make_dir(prefix)
    before = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(folder)
    try:
        yield folder
    finally:
        if before is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = before
        scratch.remove(folder)


def _run_ecospy(path: Path, steps: int, names: list[str], variables: list[str],
                parameter_set: str | None, h: float) -> Trajectory:
    from ecospy import EcosLib, EcosSimulation

    try:
        sim = EcosSimulation(ssp_path=str(path), step_size=h)
    except Exception as exc:  # ecospy raises bare Exception with Ecos's message
        raise CrossToolError(f"Ecos could not load {path}: {exc}") from None
    try:
        if not sim.init(parameter_set=parameter_set):
            raise CrossToolError(f"Ecos: init failed: {EcosLib.get_last_error()}")

        def sample():
            try:
                return [sim.get_real(n) for n in names]
            except Exception as exc:
                raise CrossToolError(f"Ecos: {exc}") from None

        rows, times = [sample()], [sim.get_time()]
        for _ in range(steps):
            sim.step()
            rows.append(sample())
            times.append(sim.get_time())
        sim.terminate()
    finally:
        sim.free()
    return Trajectory("ecospy", np.arange(steps + 1), np.array(times), variables,
                      np.array(rows, dtype=float))


# -- the ecos command-line simulator -----------------------------------------------------
def ecos_binary() -> Path:
    """The ``ecos`` executable of the installed ecospy wheel, made runnable.

    The wheel ships it as ``ecospy/binaries/ecos`` without the execute bit; if it lacks it, a
    copy with the bit set is kept in a per-user cache folder (the installed file is not
    modified).
    """
    try:
        import ecospy
    except ImportError as exc:
        raise CrossToolError(f"ecospy is not installed ({exc}): pip install ecospy") from None
    binary = Path(ecospy.__file__).resolve().parent / "binaries" / "ecos"
    if not binary.is_file():
        raise CrossToolError(f"the ecospy wheel has no ecos binary at {binary}")
    if os.access(binary, os.X_OK):
        return binary
    name = f"ecos-{binary.stat().st_size}-{int(binary.stat().st_mtime)}"
    caches = [user_cache(), Path(tempfile.gettempdir()) / f"softarm-cosim-{os.getuid()}"]
    for cache in caches:
        copy = cache / name
        if copy.is_file() and os.access(copy, os.X_OK):
            return copy
        try:
            cache.mkdir(parents=True, exist_ok=True)
            tmp = cache / f"{name}.{os.getpid()}.tmp"
            shutil.copyfile(binary, tmp)
            tmp.chmod(tmp.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
            tmp.replace(copy)
            return copy
        except OSError:
            continue
    raise CrossToolError(f"{binary} is not executable and no cache folder is writable "
                         f"({', '.join(map(str, caches))})")


def ecos_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for running the project's FMUs in a C/C++ host such as ``ecos``.

    libpython: the FMU binary (the status shim, cosim/runtime/fmi_shim.c) loads
    ``libpython3.X.so.1.0`` by name when the host has no Python, else the file that
    ``SOFTARM_LIBPYTHON`` names. So that this interpreter's library is the one found (not
    another installation's of the same version, e.g. Debian's in /usr/lib), its folder is
    put in front of ``LD_LIBRARY_PATH`` and, unless set, ``SOFTARM_LIBPYTHON`` names it.
    Packages: the embedded interpreter starts from the base installation, not a virtual
    environment, so this environment's site-packages (where numpy and scipy live) are put in
    front of ``PYTHONPATH``.
    """
    env = dict(os.environ if base is None else base)
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and soname:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, [libdir,
                                                               env.get("LD_LIBRARY_PATH")]))
        env.setdefault("SOFTARM_LIBPYTHON", str(Path(libdir) / soname))
    paths = []
    for key in ("purelib", "platlib"):
        p = sysconfig.get_path(key)
        if p and p not in paths:
            paths.append(p)
    if env.get("PYTHONPATH"):
        paths.append(env["PYTHONPATH"])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    return env


def ecos_command(ssp: str | os.PathLike, steps: int, h: float,
                 parameter_set: str | None = PARAMETER_SET) -> list[str]:
    """The ``ecos simulate`` command line that runs ``steps`` steps of ``h`` (CSV output).

    ``--stopTime`` is set half a step past ``steps * h`` so that Ecos's accumulated time
    (``while t < stop: step``) takes exactly ``steps`` steps.
    """
    _check_steps(steps, h)
    cmd = [str(ecos_binary()), "simulate", "--path", str(Path(ssp).resolve()),
           "--stepSize", repr(float(h)), "--stopTime", repr((steps + 0.5) * h),
           "--noParallel", "--logLevel", "warn"]
    if parameter_set:
        cmd += ["--parameterSet", parameter_set]
    return cmd


TRACE_SOURCE = Path(__file__).with_name("fmi_trace.c")


def _trace_library(out_dir: Path) -> Path:
    """The FMI call tracer (fmi_trace.c) compiled where LD_PRELOAD can name it: ld.so splits
    LD_PRELOAD at spaces and colons and has no escape, so a folder with either in its path
    (``out_dir`` under a TMPDIR such as ``/tmp/a b``) would silently preload nothing. The
    library then goes to the per-user cache, under a name keyed by its source."""
    cc = c_compiler()
    if cc is None:
        raise CrossToolError("no C compiler (cc) to build the FMI call tracer")
    folders = [out_dir, user_cache(), Path("/tmp") / f"softarm-cosim-{os.getuid()}"]
    folder = next((f for f in folders if not any(c in str(f) for c in " \t\n:")), None)
    if folder is None:
        raise CrossToolError(f"no folder for the FMI call tracer without a space or colon in "
                             f"its path (LD_PRELOAD cannot carry one): {folders}")
    digest = hashlib.sha256(TRACE_SOURCE.read_bytes()).hexdigest()[:12]
    try:
        return compile_cached(TRACE_SOURCE, folder / f"fmi_trace-{digest}.so", cc)
    except (BuildError, OSError) as exc:
        raise CrossToolError(str(exc)) from None


def run_ecos_cli(ssp: str | os.PathLike, steps: int, h: float,
                 variables: Sequence[str] = DEFAULT_VARIABLES,
                 parameter_set: str | None = PARAMETER_SET, trace: bool = True,
                 timeout: float = 600.0) -> Trajectory:
    """The ``ecos simulate`` command line (:func:`ecos_command`) in a subprocess.

    Time as in :func:`run_ecospy` (accumulated ``t += h``); the CLI writes a CSV row after
    initialization (iteration 0) and after every step, labelled with Ecos's time. It needs at
    least 10 steps (its progress report divides by ``steps / 10``: SIGFPE below that).

    The CSV holds ``std::to_string`` values, 6 decimals: it can show agreement to 5e-7 only.
    With ``trace=True`` (default) the values come instead from what ``ecos`` itself read from
    the FMUs: a small preloaded library (``fmi_trace.c``) logs every fmi2DoStep and
    fmi2GetReal call the host makes, at full precision. Sample ``k`` of an instance is the
    last value of each variable read after its ``k``-th fmi2DoStep(t, h) (after
    fmi2ExitInitializationMode for ``k = 0``), labelled ``t + h`` (the start time for
    ``k = 0``). Ecos names its instances by FMU path in fmi2Instantiate, in an order of its
    own, so each traced instance is identified as the component whose CSV columns are
    exactly its traced values printed like ``std::to_string`` (``"%f"``) at every sample;
    failing that is an error, so the trace is checked against the host's own output. The
    CSV trajectory is kept in the result's ``host_output``.
    """
    _check_steps(steps, h)
    if steps < 10:
        raise ValueError(f"steps = {steps}: the ecos CLI crashes (SIGFPE) on fewer than 10")
    path = _ssp_path(ssp)
    with tempfile.TemporaryDirectory(prefix="softarm_ecos_") as tmp:
        work = Path(tmp)
        env = ecos_environment()
        env["TMPDIR"] = str(work)  # ecos extracts the SSP into TMPDIR and never removes it
        trace_file = work / "fmi_trace.txt"
        if trace:
            env["LD_PRELOAD"] = " ".join(filter(None, [str(_trace_library(work)),
                                                       env.get("LD_PRELOAD", "")]))
            env["SOFTARM_FMI_TRACE"] = str(trace_file)
        cmd = ecos_command(path, steps, h, parameter_set)
        try:
            proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired:
            raise CrossToolError(f"ecos did not finish in {timeout} s: {' '.join(cmd)}") from None
        output = (proc.stdout + proc.stderr).strip()
        if proc.returncode != 0:
            raise CrossToolError(f"ecos exited with {proc.returncode}: {' '.join(cmd)}\n"
                                 f"{output[-3000:]}")
        refused = [line for line in proc.stderr.splitlines() if "fmi2Instantiate: " in line]
        if refused:  # ecos goes on without the instance and exits 0 (fmi_shim.c prints these)
            raise CrossToolError("ecos could not instantiate an FMU:\n" + "\n".join(refused))
        csv_files = sorted(work.glob("*.csv"))
        if not csv_files:
            raise CrossToolError(f"ecos wrote no CSV file: {' '.join(cmd)}\n{output[-3000:]}")
        table = _read_ecos_csv(csv_files[0])
        from_csv = table.trajectory(variables)
        if not trace:
            return from_csv
        if not trace_file.is_file():
            raise CrossToolError("the FMI call tracer wrote nothing (was it preloaded?)")
        instantiated, samples = _read_trace(trace_file)
    components, refs = _components(path)
    names = _match_instances(instantiated, samples, components, refs, table)
    ids = {name: i for i, name in names.items()}
    wanted = _split(variables)
    for instance, name in wanted:
        if (instance, name) not in refs:
            raise CrossToolError(f"ecos: {instance!r} has no Real variable {name!r}")
        if instance not in ids:
            raise CrossToolError(f"ecos trace: no samples of {instance!r}")
    n = min(len(samples[ids[i]]) for i, _ in wanted)
    values = np.array([[samples[ids[i]][k][1].get(refs[(i, v)], np.nan) for i, v in wanted]
                       for k in range(n)], dtype=float).reshape(n, len(wanted))
    times = np.array([t for t, _ in samples[ids[wanted[0][0]]][:n]])
    return Trajectory("ecos CLI", np.arange(n), times, list(variables), values,
                      host_output=from_csv)


@dataclass
class _EcosTable:
    """All columns of an ecos CLI CSV: ``columns[(instance, variable)]``."""

    steps: np.ndarray
    time: np.ndarray
    columns: dict[tuple[str, str], np.ndarray]
    source: Path

    def trajectory(self, variables: Sequence[str]) -> Trajectory:
        keys = _split(variables)
        missing = [f"{i}.{v}" for i, v in keys if (i, v) not in self.columns]
        if missing:
            raise CrossToolError(f"{self.source.name}: no column for {missing}")
        values = np.column_stack([self.columns[k] for k in keys])
        return Trajectory("ecos CLI (CSV)", self.steps, self.time, list(variables), values)


def _read_ecos_csv(path: Path) -> _EcosTable:
    with open(path, newline="") as f:
        reader = csv.reader(f, skipinitialspace=True)
        header = next(reader)
        rows = [r for r in reader if r]
    columns = {}
    for j, name in enumerate(header):
        instance, sep, rest = name.partition("::")
        if sep and rest.endswith("[REAL]"):  # "plant::q[1][REAL]"
            columns[(instance, rest[:-len("[REAL]")])] = np.array([float(r[j]) for r in rows])
    steps = np.array([int(r[header.index("iterations")]) for r in rows])
    time = np.array([float(r[header.index("time")]) for r in rows])
    return _EcosTable(steps, time, columns, path)


def _components(ssp: Path) -> tuple[list[tuple[str, str]], dict[tuple[str, str], int]]:
    """The archive's components as (name, source) in SSD order, and the value reference of
    every Real variable by (instance, variable)."""
    from xml.etree import ElementTree as ET

    from fmpy import read_model_description

    from cosim.runtime.ssp import NS

    components, refs = [], {}
    with zipfile.ZipFile(ssp) as z, tempfile.TemporaryDirectory() as tmp:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
            name, source = comp.get("name"), comp.get("source")
            components.append((name, source))
            target = Path(tmp) / f"{len(components)}.fmu"
            target.write_bytes(z.read(source))
            for v in read_model_description(str(target)).modelVariables:
                if v.type == "Real":
                    refs[(name, v.name)] = v.valueReference
    return components, refs


Samples = list[tuple[float, dict[int, float]]]  # per sample: (time label, {vr: value})


def _read_trace(trace: Path) -> tuple[dict[int, str], dict[int, Samples]]:
    """The tracer's log (line format: see fmi_trace.c) as the instance names passed to
    fmi2Instantiate and the samples of every instance, by trace id."""
    instantiated: dict[int, str] = {}
    samples: dict[int, Samples] = {}
    with open(trace) as f:
        for line in f:
            parts = line.split(" ", 2) if line.startswith("I ") else line.split()
            if len(parts) < 3:
                continue
            kind, id_ = parts[0], int(parts[1])
            if kind == "I":
                instantiated[id_] = parts[2].rstrip("\n")
            elif kind == "X":  # fmi2ExitInitializationMode: sample 0 starts
                if int(parts[2]) > 1:
                    raise CrossToolError(f"ecos: {instantiated.get(id_)}: "
                                         f"fmi2ExitInitializationMode returned {parts[2]}")
                samples[id_] = [(math.nan, {})]
            elif kind == "S" and id_ in samples:  # fmi2DoStep t h status
                t, dt = float.fromhex(parts[2]), float.fromhex(parts[3])
                if int(parts[4]) > 1:
                    raise CrossToolError(f"ecos: {instantiated.get(id_)}: fmi2DoStep({t!r}, "
                                         f"{dt!r}) returned {parts[4]}")
                if len(samples[id_]) == 1:
                    samples[id_][0] = (t, samples[id_][0][1])  # sample 0: the start time
                samples[id_].append((t + dt, {}))
            elif kind == "G" and id_ in samples:  # fmi2GetReal vr value
                samples[id_][-1][1][int(parts[2])] = float.fromhex(parts[3])
    return instantiated, samples


def _printed(x: float) -> float:
    """``x`` as the ecos CSV shows it (``std::to_string``: ``"%f"``), read back."""
    return float(f"{x:f}") if math.isfinite(x) else x


def _match_instances(instantiated: dict[int, str], samples: dict[int, Samples],
                     components: list[tuple[str, str]], refs: dict[tuple[str, str], int],
                     table: _EcosTable) -> dict[int, str]:
    """Trace id -> component: the component with the same FMU file whose CSV columns equal
    the traced values as printed, at every sample and for every Real variable."""
    out: dict[int, str] = {}
    taken: set[str] = set()
    for id_, passed in sorted(instantiated.items()):
        rows = samples.get(id_, [])
        candidates = [c for c, src in components if c not in taken
                      and (passed == c or Path(passed).name == Path(src).name)]
        for comp in candidates:
            ok = bool(rows)
            for (inst, var), vr in refs.items():
                if inst != comp or (inst, var) not in table.columns:
                    continue
                printed = table.columns[(inst, var)]
                n = min(len(rows), len(printed))
                traced = np.array([_printed(rows[k][1].get(vr, math.nan)) for k in range(n)])
                if not np.array_equal(traced, printed[:n], equal_nan=True):
                    ok = False
                    break
            if ok:
                out[id_] = comp
                taken.add(comp)
                break
        else:
            if samples.get(id_):
                raise CrossToolError(f"ecos: the traced instance {id_} ({passed}) matches no "
                                     f"component's CSV columns (candidates: {candidates})")
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m cosim.crosstool.hosts ecos ARGS...``: run the ecos CLI with ARGS."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] != "ecos":
        print(__doc__.split("\n\n")[-1].strip(), file=sys.stderr)
        print("usage: python -m cosim.crosstool.hosts ecos simulate --path SYSTEM.ssp "
              "--stepSize H --stopTime T [--parameterSet parameters]", file=sys.stderr)
        return 2
    cmd = [str(ecos_binary()), *argv[1:]]
    return subprocess.call(cmd, env=ecos_environment())


if __name__ == "__main__":
    sys.exit(main())
