"""The paper's studies: run every controller's closed loop, compute the metrics, draw the figures.

``softarm study N [--out DIR] [--step H] [--controllers a,b] [--seed S] [--seeds K]`` writes
into DIR:
    study<N>_<controller>.csv   every recorded signal (time, instance.variable, ..., tip_error)
    metrics.csv                 one row per controller (columns below; appended per study)
    study<N>_tracking.png       tip x, y, z against the target
    study<N>_path3d.png         3-D tip paths
    study<N>_effort.png         actuator forces
    study<N>_error.png          time-varying L2 tip error
    study<N>_backbone.png       the arm's backbone, every section, at t = 0, 0.25, 0.5, 1, 2, 5,
                                10 s, with the tip's path (3-D, x-z, x-y), of the controller
                                with the lowest steady RMS (:mod:`cosim.studies.pictures`)
    study<N>_<controller>.gif   that run animated: 10 frames per simulated second
    runs.json                   each run's status, generation and noise seed (null: no noise);
                                the figures' controllers, the one pictured, the drawing times
and, with ``--seeds K`` > 1 for a loop with noise, the runs over the seeds S .. S+K-1
(:mod:`cosim.studies.seeds`): metrics_seeds.csv, metrics_seeds_summary.json.

Metrics (tracking uses the true, noise-free tip, MODEL.md):
    rms_transient_m     RMS of |tip - tip_d| over 0 <= t < 2 s
    rms_steady_m        RMS of |tip - tip_d| over 2 <= t <= 10 s
    max_abs_tau_N       largest |tau_i|
    saturated_fraction  fraction of samples with at least one actuator at a force bound
    chattering_N        RMS of the force increments tau(t_k+1) - tau(t_k) over all actuators
    wall_s              wall-clock time of the co-simulation
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cosim import cliargs
from cosim.runtime import scratch
from cosim.runtime.fmudir import fmu_folder, models
from cosim.runtime.master import CoSimulationError, Interrupted, Master, Result, check_times
from cosim.runtime.outputs import CsvStream, check_folder, read_json, write_atomic, write_json
from cosim.runtime.progress import Progress
from cosim.runtime.system import SystemSpec, vector
from cosim.studies import scenarios
from softarm.controllers import Saturation
from softarm.sensor import DEFAULT_SEED

METRIC_COLUMNS = ["study", "controller", "rms_transient_m", "rms_steady_m", "max_abs_tau_N",
                  "saturated_fraction", "chattering_N", "wall_s"]
TRANSIENT_END = 2.0  # s
#: where ``softarm study`` puts the sigma-toward-initial variant of study 4
VARIANT_DIR = "variant_sigma_toward_initial"
#: the record of which runs of a study folder completed, in which generation (written last)
RUNS_FILE = "runs.json"
#: how long (s) the parent waits for interrupted workers to end their runs
STOP_GRACE_S = 60.0


@dataclass
class Metrics:
    study: int
    controller: str
    rms_transient_m: float
    rms_steady_m: float
    max_abs_tau_N: float
    saturated_fraction: float
    chattering_N: float
    wall_s: float


def tip_error(result: Result) -> np.ndarray:
    """|tip - tip_d| (m) at every sample."""
    tip, tip_d = np.hsplit(result.table([*vector("plant.tip"), *vector("trajectory.tip_d")]), 2)
    return np.linalg.norm(tip - tip_d, axis=1)


def overshoot(t: np.ndarray, tip: np.ndarray, tip_d: np.ndarray) -> float:
    """Largest excursion of the tip past the target in the direction it came from, over the
    transient (m): max over t < 2 s and x, y, z of (p_i - p_d,i) sign(p_d,i(0) - p_i(0)),
    the step-response overshoot of each coordinate (0 if the tip never passes the target)."""
    window = t < TRANSIENT_END
    approach = np.sign(tip_d[0] - tip[0])
    return float(max(0.0, ((tip - tip_d)[window] * approach).max()))


def actuators(columns: list[str]) -> int:
    """The number of actuators of a run's columns (its controller's tau[1..3n])."""
    return sum(1 for c in columns if c.startswith("controller.tau["))


def metrics(number: int, controller: str, result: Result,
            bounds: Saturation | None = None) -> Metrics:
    """The metrics.csv row of one run (of an arm of any number of sections); ``result``
    carries the ``tip_error`` column that ``run_one`` appends; ``bounds``: the force bounds
    (default: the controllers' defaults, 0 to 500 N)."""
    N = actuators(result.columns)
    bounds = bounds or Saturation(actuators=N)
    t, error, tau = np.hsplit(result.table(["time", "tip_error",
                                            *vector("controller.tau", N)]), [1, 2])
    t, error = t[:, 0], error[:, 0]
    transient, steady = t < TRANSIENT_END, t >= TRANSIENT_END
    at_bound = (tau <= bounds.tau_min + 1e-9) | (tau >= bounds.tau_max - 1e-9)

    def rms(x):
        return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")

    return Metrics(
        study=number, controller=controller,
        rms_transient_m=rms(error[transient]), rms_steady_m=rms(error[steady]),
        max_abs_tau_N=float(np.abs(tau).max()),
        saturated_fraction=float(np.mean(at_bound.any(axis=1))),
        chattering_N=rms(np.diff(tau, axis=0)),
        wall_s=result.wall_time)


def trace_columns(sections: int = 1) -> list[str]:
    """The columns a study keeps in memory per run of an arm of ``sections``: the figures'
    traces (the tip, its target, the forces, the actuator lengths of the backbone pictures)
    and the metrics."""
    N = 3 * sections
    return ["time", *vector("plant.tip"), *vector("trajectory.tip_d"),
            *vector("controller.tau", N), *vector("plant.q", N), "tip_error"]


#: The one-section arm's (the paper's) trace columns.
TRACE_COLUMNS = trace_columns()


class _StudySink:
    """Receives the master's rows as they are computed: appends ``tip_error`` (m) to each
    row (in place, so a row kept in memory has it too), streams it to the run's CSV and
    keeps the :func:`trace_columns` only, so memory grows by 11 + 6n numbers per sample, not by
    the ~100 of a row."""

    def __init__(self, stream: CsvStream | None,
                 on_time: Callable[[float], None] | None = None, sections: int = 1) -> None:
        self.stream = stream
        self.on_time = on_time  # told each row's time (s): the study's progress
        self.columns = trace_columns(sections)
        self.trace: list[list[float]] = []

    def header(self, columns: list[str]) -> None:
        names = [*columns, "tip_error"]
        self._tip = [columns.index(n) for n in vector("plant.tip")]
        self._tip_d = [columns.index(n) for n in vector("trajectory.tip_d")]
        self._keep = [names.index(n) for n in self.columns]
        if self.stream is not None:
            self.stream.header(names)

    def write(self, row: list[float]) -> None:
        row.append(math.dist([row[i] for i in self._tip], [row[i] for i in self._tip_d]))
        if self.stream is not None:
            self.stream.write(row)
        self.trace.append([row[i] for i in self._keep])
        if self.on_time is not None:
            self.on_time(row[0])


@dataclass(frozen=True)
class Task:
    """One run of a study, as a worker process receives it: the loop (study, controller,
    sigma variant, noise seed), the FMU folder, step and stop time (s), and the folder of its
    CSV, or None for a run of the seeds (metrics only: no CSV, no trace kept for figures),
    and the arm's number of sections."""

    number: int
    controller: str
    fmu_dir: str
    step: float
    stop: float | None
    out: str | None
    variant: bool | None = None
    seed: int = DEFAULT_SEED
    sections: int = 1


@dataclass
class RunOutcome:
    """What one run of a study left: its status (completed, interrupted, failed), the rows
    written, the metrics and trace of a completed run, the error of a failed one."""

    controller: str
    status: str
    seed: int | None = None
    rows: int = 0
    t_end: float | None = None
    metrics: Metrics | None = None
    trace: tuple[list[str], np.ndarray] | None = None
    error: str | None = None
    csv: str | None = None


def run_one(number: int, controller: str, fmu_dir: str, step: float, stop: float | None,
            out: str | None, seed: int = DEFAULT_SEED, sigma_toward_initial: bool | None = None,
            keep_rows: bool = True,
            stop_requested: Callable[[], bool] | None = None,
            on_time: Callable[[float], None] | None = None,
            sections: int = 1) -> tuple[Metrics, Result]:
    """Run one closed loop (feedthrough ordering) of an arm of ``sections``; streams its CSV
    into ``out`` when given (``.part`` while running, renamed when it ends: completed,
    failed or interrupted); ``seed`` is the sensor's noise seed (loops with noise);
    ``on_time`` is told the time (s) of every row as it is computed.

    Returns the metrics and the Result: every row (with ``tip_error``) when ``keep_rows``,
    else the :func:`trace_columns` only. On failure or interruption the partial CSV is kept
    and CoSimulationError (Interrupted) re-raised, with ``csv`` set to the file's path.
    """
    system = scenarios.system(number, controller, step=step, seed=seed,
                              sigma_toward_initial=sigma_toward_initial, sections=sections)
    master = Master(system, fmu_dir, progress=False)
    stream = CsvStream(Path(out) / f"study{number}_{controller}.csv") if out else None
    sink = _StudySink(stream, on_time, sections)
    try:
        result = master.run(stop_time=stop, sink=sink, keep_rows=keep_rows,
                            stop_requested=stop_requested)
    except CoSimulationError as exc:
        if stream is not None:
            exc.result.path = stream.commit() if exc.result.count else stream.discard()
        raise
    except BaseException:
        if stream is not None:
            stream.discard()
        raise
    if stream is not None:
        result.path = stream.commit()
    if keep_rows:
        result.columns.append("tip_error")
    else:
        result.columns, result.rows = list(sink.columns), sink.trace
    trace_result = Result(list(sink.columns), sink.trace, wall_time=result.wall_time)
    return metrics(number, controller, trace_result), result


def simulate(system: SystemSpec, fmu_dir: str | Path, stop: float | None) -> Result:
    """Run a study's loop (feedthrough ordering, stop time in s or the system's) and append
    the ``tip_error`` column (m) that :func:`metrics` reads; CoSimulationError on failure."""
    N = sum(1 for c in system.connections if c.target == "plant" and c.input.startswith("tau["))
    result = Master(system, fmu_dir, progress=False).run(stop_time=stop,
                                                         sink=_StudySink(None, sections=N // 3))
    result.columns.append("tip_error")  # the sink appended it to every row, as in run_one
    return result


_STOP = None  # in a pool worker: the parent's stop event (set by _init_worker)
_CLOCKS = None  # in a pool worker: the shared simulated time of every task (progress)
#: seconds between the parent's looks at the workers' simulated times
POLL_S = 0.5


def _init_worker(stop_event, clocks=None) -> None:
    """A pool worker ignores Ctrl-C (the terminal sends it to the whole process group):
    the parent asks it to stop through ``stop_event``, which the master polls between
    steps, so a worker always ends its run cleanly with every row written. It writes the
    simulated time of its run into ``clocks`` (one slot per task) for the progress bar."""
    global _STOP, _CLOCKS
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STOP = stop_event
    _CLOCKS = clocks
    scratch.remove_at_worker_exit()


def _worker(args: tuple[int, Task],
            on_time: Callable[[float], None] | None = None) -> RunOutcome:
    slot, task = args
    stop_requested = _STOP.is_set if _STOP is not None else None
    if stop_requested is not None and stop_requested():
        return RunOutcome(task.controller, "not run", task.seed)
    if on_time is None and _CLOCKS is not None:
        def on_time(t: float) -> None:
            _CLOCKS[slot] = t
    try:
        m, result = run_one(task.number, task.controller, task.fmu_dir, task.step, task.stop,
                            task.out, seed=task.seed, sigma_toward_initial=task.variant,
                            keep_rows=False, stop_requested=stop_requested, on_time=on_time,
                            sections=task.sections)
    except CoSimulationError as exc:
        path = exc.result.path
        return RunOutcome(task.controller, "interrupted" if isinstance(exc, Interrupted)
                          else "failed", task.seed, exc.result.count,
                          exc.result.last_time if exc.result.count else None,
                          error=str(exc), csv=str(path) if path else None)
    trace = (result.columns, result.table(result.columns)) if task.out is not None else None
    return RunOutcome(task.controller, "completed", task.seed, result.count, result.last_time,
                      m, trace, csv=str(result.path) if result.path else None)


def _run_tasks(tasks: list[Task], jobs: int,
               progress: Progress | None = None) -> tuple[list[RunOutcome], bool]:
    """Every task's outcome (in task order) and whether Ctrl-C interrupted them;
    ``progress`` follows the simulated time summed over the tasks (s).

    In parallel, Ctrl-C in the parent sets the workers' stop event, cancels the tasks not
    yet started and waits for the running ones to end their runs (they stop at the next
    step); a second Ctrl-C stops waiting and shuts the pool down without waiting."""
    if jobs <= 1:
        outcomes: list[RunOutcome] = []
        for slot, task in enumerate(tasks):
            on_time = None
            if progress is not None:  # this run's time on top of the runs before it
                on_time = functools.partial(lambda before, t: progress.reach(before + t),
                                            progress.done)
            try:
                outcomes.append(_worker((slot, task), on_time))
            except KeyboardInterrupt:
                break
            if outcomes[-1].status == "interrupted":
                break
        interrupted = len(outcomes) < len(tasks) or any(o.status == "interrupted"
                                                         for o in outcomes)
        return outcomes + [RunOutcome(t.controller, "not run", t.seed)
                           for t in tasks[len(outcomes):]], interrupted
    context = multiprocessing.get_context()
    stop_event = context.Event()
    clocks = context.Array("d", len(tasks), lock=False)  # one writer per slot
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                               initializer=_init_worker, initargs=(stop_event, clocks))
    futures = []
    interrupted = stuck = False
    try:
        futures = [pool.submit(_worker, (slot, t)) for slot, t in enumerate(tasks)]
        pending = futures
        while pending:
            pending = wait(futures, timeout=POLL_S).not_done
            if progress is not None:
                progress.reach(sum(clocks))
    except KeyboardInterrupt:
        interrupted = True
        stop_event.set()
        for f in futures:
            f.cancel()
        try:
            stuck = bool(wait(futures, timeout=STOP_GRACE_S).not_done)
        except KeyboardInterrupt:
            stuck = True
    finally:
        # the workers are idle once every future is done: wait for them, or the pool's exit
        # hook writes to its closed wake-up pipe (a traceback at exit); wait only when a
        # worker did not stop in time or a second Ctrl-C said not to
        pool.shutdown(wait=not stuck, cancel_futures=True)
    outcomes = []
    for task, f in zip(tasks, futures):
        if f.done() and not f.cancelled() and f.exception() is None:
            outcomes.append(f.result())
        elif f.done() and not f.cancelled():
            outcomes.append(RunOutcome(task.controller, "failed", task.seed,
                                       error=f"{type(f.exception()).__name__}:"
                                       f" {f.exception()}"))
        else:
            outcomes.append(RunOutcome(task.controller, "not run", task.seed))
    outcomes += [RunOutcome(t.controller, "not run", t.seed) for t in tasks[len(outcomes):]]
    return outcomes, interrupted or any(o.status == "interrupted" for o in outcomes)


def run_study(number: int, out: str | Path, step: float = 1e-3,
              controllers: list[str] | None = None, fmu_dir: str | Path | None = None,
              stop: float | None = None, jobs: int | None = None,
              verbose: bool = True, sigma_toward_initial: bool | None = None,
              quiet: bool = True, seed: int = DEFAULT_SEED, seeds: int = 1,
              sections: int = 1) -> list[Metrics]:
    """Run the study's controllers (in parallel processes), write CSVs, metrics and figures,
    for an arm of ``sections`` sections (the FMU family ``<Name>_<n>s``; MODEL.md: the
    study's settings per actuator, the task scaled to the arm).

    Everything is checked before the first run (controllers, step, stop time, ``jobs``, the
    seeds, a writable ``out``, the FMUs: ``fmu_dir`` as ``--fmus``, :func:`fmu_folder`).
    Unless ``quiet``, a progress bar on stderr follows the simulated time of all runs. The
    folder's record ``runs.json`` is written before the runs (the
    chosen runs "running", their old metrics rows removed) and after them, last: each run's
    status (completed, interrupted, failed, not run), rows, end time, generation and noise
    seed (None when its loop has no noise). ``metrics.csv`` only ever holds rows of runs
    completed in the generation runs.json names for them.

    ``seed`` is the sensor's noise seed of these runs. With ``seeds`` K > 1, every chosen
    controller whose loop has noise (:func:`scenarios.noise_seeded`) also runs at the seeds
    ``seed + 1 .. seed + K - 1`` (metrics only: no CSV, no figure), in the same pool of
    ``jobs`` processes, and ``metrics_seeds.csv`` gets one row per controller and seed
    ``seed .. seed + K - 1`` (seed's row is its run above), runs.json's ``seed_runs`` each
    run's status, ``metrics_seeds_summary.json`` the spread and the claims over the seeds
    (:mod:`cosim.studies.seeds`); a loop without noise runs once (the seed has no effect).
    Raises Interrupted on Ctrl-C (after recording what completed), CoSimulationError if a
    run failed, ValueError (OutputError) for a bad argument.
    """
    from cosim.studies import seeds as seeding

    s = scenarios.study(number)
    chosen = list(controllers) if controllers else list(s.controllers)
    for c in chosen:
        scenarios.check_controller(s, c)
        if verbose:
            for line in scenarios.unconnected_inputs(scenarios.system(number, c, step=step,
                                                                      sections=sections)):
                print(f"warning: {line}", file=sys.stderr)
    check_times(0.0, s.stop_time if stop is None else stop, step)
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise ValueError(f"jobs = {jobs!r} must be an integer >= 1")
    seed_range = seeding.seed_list(seed, seeds)
    out = check_folder(out)
    systems = [scenarios.system(number, c, step=step, seed=seed,
                                sigma_toward_initial=sigma_toward_initial, sections=sections)
               for c in chosen]
    fmu_dir = fmu_folder(fmu_dir, models(*systems), quiet=quiet, sections=(sections,))
    noisy = [c for c, system in zip(chosen, systems) if scenarios.noise_seeded(system)]
    over_seeds = noisy if len(seed_range) > 1 else []  # the controllers run over the seeds
    tasks = [Task(number, c, str(fmu_dir), step, stop, str(out), sigma_toward_initial, seed,
                  sections) for c in chosen]
    tasks += [Task(number, c, str(fmu_dir), step, stop, None, sigma_toward_initial, k,
                   sections) for k in seed_range[1:] for c in over_seeds]
    jobs = jobs or min(len(tasks), os.cpu_count() or 1)
    generation = f"{time.strftime('%Y-%m-%dT%H:%M:%S')}-{os.getpid()}"
    record = read_json(out / RUNS_FILE)
    record.setdefault("runs", {})
    seed_record = record.setdefault("seed_runs", {})
    keys = {c: f"study{number}_{c}" for c in chosen}
    for c, key in keys.items():
        record["runs"][key] = {"status": "running", "generation": generation,
                               "seed": seed if c in noisy else None}
        seed_record.pop(key, None)
        if c in over_seeds:
            seed_record[key] = {"generation": generation, "seeds": {
                str(k): {"status": "running"} for k in seed_range}}
    record["generation"] = generation
    record["sections"] = sections
    write_metrics(out / "metrics.csv", [], drop=[(number, c) for c in chosen])
    seeding.write_seed_metrics(out, [], drop=[(number, c) for c in chosen])
    write_json(out / RUNS_FILE, record)
    if verbose and not noisy and (len(seed_range) > 1 or seed != DEFAULT_SEED):
        print(f"study {number}: no noise in its loops, so the seed has no effect"
              + (f": each controller runs once (not over {len(seed_range)} seeds)"
                 if len(seed_range) > 1 else ""))
    elif verbose and over_seeds:
        print(f"study {number}: {len(over_seeds)} controllers over "
              f"{seeding.seeds_text(seed_range)}: {len(tasks)} runs, {jobs} processes")
    start = time.perf_counter()
    horizon = s.stop_time if stop is None else stop
    with Progress(len(tasks) * horizon, f"study {number}", "s simulated", quiet) as bar:
        outcomes, interrupted = _run_tasks(tasks, jobs, bar)
    rows, traces, failures, seed_rows = [], {}, [], []
    for task, o in zip(tasks, outcomes):
        key = keys[o.controller]
        if task.out is not None:  # the study's run of this controller
            record["runs"][key] = {"status": o.status, "generation": generation,
                                   "rows": o.rows, "t_end": o.t_end,
                                   "csv": o.csv and Path(o.csv).name, "error": o.error,
                                   "seed": seed if o.controller in noisy else None}
        if o.controller in over_seeds:
            seed_record[key]["seeds"][str(o.seed)] = {
                "status": o.status, "rows": o.rows, "t_end": o.t_end, "error": o.error}
            if o.status == "completed":
                seed_rows.append(asdict(o.metrics) | {"seed": o.seed})
        if o.status == "completed" and task.out is not None:
            rows.append(o.metrics)
            traces[o.controller] = o.trace
            if verbose:
                m = o.metrics
                print(f"study {number} {o.controller:<15} rms steady "
                      f"{1e3 * m.rms_steady_m:8.3f} mm  transient {1e3 * m.rms_transient_m:7.2f}"
                      f" mm  max|tau| {m.max_abs_tau_N:6.1f} N  wall {m.wall_s:5.1f} s")
        elif o.status == "failed":
            failures.append(f"{o.controller}"
                            + (f" (seed {o.seed})" if task.out is None else "") + f": {o.error}")
    write_metrics(out / "metrics.csv", rows)
    if over_seeds:
        seeding.write_seed_metrics(out, seed_rows)
    from cosim.studies.report import write_seed_summary

    summary = write_seed_summary(out)
    if traces and not interrupted:
        from cosim.studies.figures import study_figures, study_pictures
        from cosim.studies.pictures import pictured_controller

        drawing = time.perf_counter()
        study_figures(number, s.title, traces, out, sections)
        picturing = time.perf_counter()
        pictured, why = pictured_controller(traces), None
        try:
            study_pictures(number, s.title, traces, out, sections, pictured)
        except ValueError as exc:  # an arm outside the model: the runs and figures stand
            why = str(exc)
            (out / f"study{number}_backbone.png").unlink(missing_ok=True)
            print(f"warning: study {number}: no pictures of the arm ({pictured}): {why}",
                  file=sys.stderr)
        for c in scenarios.study_controllers(s):  # an earlier generation's animation
            if c != pictured or why:
                (out / f"study{number}_{c}.gif").unlink(missing_ok=True)
        record.setdefault("figures", {})[f"study{number}"] = {
            "generation": generation, "controllers": list(traces), "pictured": pictured,
            "figures_s": round(picturing - drawing, 3),
            "pictures_s": round(time.perf_counter() - picturing, 3), "pictures_error": why}
    write_json(out / RUNS_FILE, record)
    if interrupted:
        kept = [f"{o.controller} ({o.status}, {o.rows} rows)"
                for task, o in zip(tasks, outcomes)
                if task.out is not None and o.status != "not run"]
        t_stop = max((o.t_end for task, o in zip(tasks, outcomes)
                      if task.out is not None and o.t_end is not None), default=0.0)
        if over_seeds:
            kept.append(f"over the seeds {len(seed_rows)} of {len(over_seeds) * len(seed_range)}"
                        f" runs completed (in {seeding.SEEDS_FILE})")
        raise Interrupted(f"study {number} interrupted at t = {t_stop:.9g} s; kept in {out}: "
                          + (", ".join(kept) or "no rows"), Result(["time"]))
    if verbose and over_seeds and f"study{number}" in summary:
        from cosim.studies.report import over_seeds_lines

        print(seeding.spread_text(number, summary[f"study{number}"]))
        for line in over_seeds_lines(summary[f"study{number}"]):
            print(f"  {line}")
    if verbose:
        print(f"study {number}: {len(rows)} controllers"
              + (f", and {len(seed_rows)} rows of {seeding.SEEDS_FILE} over "
                 f"{seeding.seeds_text(seed_range)}," if over_seeds else "")
              + f" in {time.perf_counter() - start:.1f} s wall; results in {out}")
    for failure in failures:
        print(f"study {number} failed: {failure}", file=sys.stderr)
    if failures:
        raise CoSimulationError("; ".join(failures), Result(["time"]))
    return rows


def write_metrics(path: Path, rows: list[Metrics],
                  drop: list[tuple[int, str]] = ()) -> None:
    """Merge rows into metrics.csv (atomically): rows of the same (study, controller) are
    replaced, and those of the pairs in ``drop`` removed."""
    merge_rows(path, METRIC_COLUMNS,
               [{k: v for k, v in asdict(m).items() if k in METRIC_COLUMNS} for m in rows],
               key=lambda r: (int(r["study"]), r["controller"]),
               drop=lambda r: (int(r["study"]), r["controller"]) in set(drop))


def merge_rows(path: Path, columns: list[str], rows: list[dict], key: Callable[[dict], tuple],
               drop: Callable[[dict], bool], remove_empty: bool = False) -> None:
    """Merge ``rows`` into the CSV ``path`` (atomically), sorted by study, the study's order
    of its controllers (:func:`row_order`) and the rest of ``key``: a row already there is
    kept unless ``rows`` has one with its ``key`` or ``drop(row)``. With ``remove_empty`` a
    result without rows removes the file (and writes none)."""
    new_keys = {key(r) for r in rows}
    existing = []
    if path.is_file():
        with open(path, newline="") as f:
            existing = [r for r in csv.DictReader(f) if key(r) not in new_keys and not drop(r)]
    merged = sorted(existing + [{c: r[c] for c in columns} for r in rows],
                    key=lambda r: (int(r["study"]), *row_order(r), *key(r)[2:]))
    if remove_empty and not merged:
        path.unlink(missing_ok=True)
        return

    def write(f):
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(merged)

    write_atomic(path, write)


def row_order(row: dict) -> tuple[int, str]:
    """Rows of a study in the study's order of its controllers, others after by name."""
    names = scenarios.study(int(row["study"])).controllers
    c = row["controller"]
    return (names.index(c), "") if c in names else (len(names), c)


def read_metrics(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("number", help="study number 1-4, or 'all'")
    parser.add_argument("--out", default="out", help="output folder (default: out)")
    parser.add_argument("--step", type=cliargs.positive, default=1e-3,
                        help="communication step, s")
    parser.add_argument("--controllers", default=None,
                        help="comma-separated subset, e.g. pdfl,passivity")
    parser.add_argument("--stop", type=cliargs.positive, default=None,
                        help="stop time, s (default 10)")
    cliargs.add_fmus(parser, "the studies' FMUs")
    cliargs.add_sections(parser)
    parser.add_argument("--jobs", type=cliargs.count, default=None, help="parallel processes")
    parser.add_argument("--no-report", action="store_true", help="skip the claims report")
    parser.add_argument("--baseline", default=None, metavar="DIR",
                        help="with --sections N > 1: a folder of the one-section arm's runs of "
                             "the same studies to set beside (default: run them into "
                             "OUT/one_section)")
    parser.add_argument("--sigma-toward-initial", action="store_true",
                        help="variant: sigma modification leaks toward the initial estimates "
                             "instead of toward 0 (the paper's)")
    parser.add_argument("--seed", type=cliargs.seed, default=DEFAULT_SEED,
                        help="the noisy sensor's seed (study 4; the other studies have no "
                             f"noise), 0 to 2147483647 (default {DEFAULT_SEED})")
    parser.add_argument("--seeds", type=cliargs.count, default=None, metavar="K",
                        help="also run every controller of a study with noise at the seeds "
                             "SEED+1 .. SEED+K-1: metrics_seeds.csv, the spread and the claims"
                             " over the seeds (default 1; 'all': 10)")


def run(args) -> int:
    """``softarm study``: exit 0, 1 when a run failed, 2 for a mistake in the arguments
    (checked before any run, the variant's and the seeds' included), 130 on Ctrl-C.
    ``--seeds`` defaults to 1 for one study and to :data:`cosim.studies.seeds.ALL_SEEDS`
    for ``all`` (only study 4 has noise: the others run once)."""
    from cosim.studies.seeds import ALL_SEEDS, seed_list

    try:
        numbers = (sorted(scenarios.STUDIES) if args.number == "all"
                   else [_study_number(args.number)])
        controllers = args.controllers.split(",") if args.controllers else None
        for n in numbers:
            s = scenarios.study(n)
            for c in controllers or ():
                if len(numbers) == 1:
                    scenarios.check_controller(s, c)
            check_times(0.0, s.stop_time if args.stop is None else args.stop, args.step)
        if controllers and len(numbers) > 1:
            known = {c for n in numbers for c in scenarios.study_controllers(scenarios.study(n))}
            unknown = [c for c in controllers if c not in known]
            if unknown:
                raise ValueError(f"no study has the controller {unknown[0]!r}")
        if args.baseline is not None:
            if args.sections == 1:
                raise ValueError("--baseline sets one-section runs beside those of an arm of "
                                 "several sections: give --sections N > 1 with it")
            if not (Path(args.baseline) / "metrics.csv").is_file():
                raise ValueError(f"--baseline {args.baseline}: no metrics.csv there (the "
                                 "folder of a 'softarm study' run of one section)")
        seeds = args.seeds or (ALL_SEEDS if args.number == "all" else 1)
        seed_list(args.seed, seeds)
        check_folder(args.out)
        # checked (or built) once, before any run
        # the arm's family and, for the one-section runs set beside it, the paper's
        families = (args.sections,) if args.sections == 1 or args.baseline else (
            args.sections, 1)
        fmu_dir = fmu_folder(args.fmus, models(*(scenarios.system(n, c, sections=k)
                                                 for k in families for n in numbers
                                                 for c in scenarios.study(n).controllers)),
                             quiet=args.quiet, sections=families)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    status = 0
    runs = [(n, Path(args.out), [c for c in controllers
                                 if c in scenarios.study_controllers(scenarios.study(n))]
             if controllers else None, args.jobs,
             True if args.sigma_toward_initial else None, seeds, args.sections)
            for n in numbers]
    if args.sections > 1 and args.baseline is None:
        # the one-section arm's runs the report sets beside (one seed, no variant)
        from cosim.studies.report import BASELINE_DIR

        runs += [(n, Path(args.out) / BASELINE_DIR, chosen, jobs, variant, 1, 1)
                 for n, _, chosen, jobs, variant, _, _ in list(runs)]
    if 4 in numbers and not args.sigma_toward_initial and (
            controllers is None or "adaptive_sigma" in controllers):
        # the documented variant of the claims report (MODEL.md: sigma toward theta_0), at
        # the seed of the study's runs (one seed: it is compared with the run at that seed)
        runs.append((4, Path(args.out) / VARIANT_DIR, ["adaptive_sigma"], 1, True, 1,
                     args.sections))
    for n, out, chosen, jobs, variant, k, sections in runs:
        if chosen == []:
            continue
        try:
            run_study(n, out, step=args.step, controllers=chosen, fmu_dir=fmu_dir,
                      stop=args.stop, jobs=jobs, sigma_toward_initial=variant,
                      quiet=args.quiet, seed=args.seed, seeds=k, sections=sections)
        except Interrupted as exc:
            print(str(exc), file=sys.stderr)
            status = 130
            break
        except CoSimulationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 1
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if not args.no_report and (Path(args.out) / "metrics.csv").is_file():
        from cosim.studies.report import BASELINE_DIR, write_report

        if args.baseline is not None:  # the folder named: its metrics beside these
            _link_baseline(Path(args.baseline), Path(args.out) / BASELINE_DIR)
        path = write_report(Path(args.out))
        print(f"claims report: {path}")
    return status


def _link_baseline(baseline: Path, target: Path) -> None:
    """Copy the one-section metrics of ``--baseline`` where the report reads them."""
    import shutil

    target.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(baseline / "metrics.csv", target / "metrics.csv")


def _study_number(text: str) -> int:
    try:
        number = int(text)
    except ValueError:
        raise ValueError(f"study must be 1-4 or 'all', not {text!r}") from None
    scenarios.study(number)
    return number
