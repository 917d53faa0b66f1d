"""The paper's studies: run every controller's closed loop, compute the metrics, draw the figures.

``softarm study N [--out DIR] [--step H] [--controllers a,b]`` writes into DIR:
    study<N>_<controller>.csv   every recorded signal (time, instance.variable, ..., tip_error)
    metrics.csv                 one row per controller (columns below; appended per study)
    study<N>_tracking.png       tip x, y, z against the target
    study<N>_path3d.png         3-D tip paths
    study<N>_effort.png         actuator forces
    study<N>_error.png          time-varying L2 tip error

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
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from softarm.controllers import Saturation

from . import scenarios
from .build import ensure_built
from .master import CoSimulationError, Master, Result
from .system import SystemSpec, vector

METRIC_COLUMNS = ["study", "controller", "rms_transient_m", "rms_steady_m", "max_abs_tau_N",
                  "saturated_fraction", "chattering_N", "wall_s"]
TRANSIENT_END = 2.0  # s
#: the controllers' force bounds (the saturated fraction counts samples at them)
DEFAULT_BOUNDS = Saturation()
#: where ``softarm study`` puts the sigma-toward-initial variant of study 4
VARIANT_DIR = "variant_sigma_toward_initial"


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


def metrics(number: int, controller: str, result: Result,
            bounds: Saturation = DEFAULT_BOUNDS) -> Metrics:
    """The metrics.csv row of one run; ``result`` carries the ``tip_error`` column that
    ``run_one`` appends."""
    t, error, tau = np.hsplit(result.table(["time", "tip_error", *vector("controller.tau")]),
                              [1, 2])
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


def run_one(number: int, controller: str, fmu_dir: str, step: float, stop: float | None,
            out: str | None, seed: int = 1,
            sigma_toward_initial: bool | None = None) -> tuple[Metrics, Result]:
    """Run one closed loop (feedthrough ordering); writes its CSV when ``out`` is given.

    On failure the partial CSV is written too and CoSimulationError re-raised.
    """
    system = scenarios.system(number, controller, step=step, seed=seed,
                              sigma_toward_initial=sigma_toward_initial)
    path = Path(out) / f"study{number}_{controller}.csv" if out else None
    try:
        result = simulate(system, fmu_dir, stop)
    except CoSimulationError as exc:
        if path is not None:
            exc.result.to_csv(path)
        raise
    if path is not None:
        result.to_csv(path)
    return metrics(number, controller, result), result


def simulate(system: SystemSpec, fmu_dir: str | Path, stop: float | None) -> Result:
    """Run a study's loop (feedthrough ordering, stop time in s or the system's) and append
    the ``tip_error`` column (m) that :func:`metrics` reads; CoSimulationError on failure."""
    result = Master(system, fmu_dir, progress=False).run(stop_time=stop)
    error = tip_error(result)
    result.columns.append("tip_error")
    for row, e in zip(result.rows, error.tolist()):
        row.append(e)
    return result


def _worker(args):
    number, controller, fmu_dir, step, stop, out, variant = args
    try:
        m, result = run_one(number, controller, fmu_dir, step, stop, out,
                            sigma_toward_initial=variant)
    except CoSimulationError as exc:
        return controller, None, None, str(exc)
    columns = ["time", *vector("plant.tip"), *vector("trajectory.tip_d"),
               *vector("controller.tau"), "tip_error"]
    return controller, m, (columns, result.table(columns)), None


def run_study(number: int, out: str | Path, step: float = 1e-3,
              controllers: list[str] | None = None, fmu_dir: str | Path = "fmus",
              stop: float | None = None, jobs: int | None = None,
              verbose: bool = True, sigma_toward_initial: bool | None = None) -> list[Metrics]:
    """Run the study's controllers (in parallel processes), write CSVs, metrics and figures."""
    s = scenarios.study(number)
    chosen = list(controllers) if controllers else list(s.controllers)
    for c in chosen:
        scenarios.check_controller(s, c)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fmu_dir = ensure_built(fmu_dir)
    jobs = jobs or min(len(chosen), os.cpu_count() or 1)
    tasks = [(number, c, str(fmu_dir), step, stop, str(out), sigma_toward_initial)
             for c in chosen]
    start = time.perf_counter()
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            outcomes = list(pool.map(_worker, tasks))
    else:
        outcomes = [_worker(t) for t in tasks]
    rows, traces, failures = [], {}, []
    for controller, m, trace, error in outcomes:
        if error:
            failures.append(f"{controller}: {error}")
            continue
        rows.append(m)
        traces[controller] = trace
        if verbose:
            print(f"study {number} {controller:<15} rms steady {1e3 * m.rms_steady_m:8.3f} mm"
                  f"  transient {1e3 * m.rms_transient_m:7.2f} mm  max|tau| "
                  f"{m.max_abs_tau_N:6.1f} N  wall {m.wall_s:5.1f} s")
    write_metrics(out / "metrics.csv", rows)
    if traces:
        from .figures import study_figures

        study_figures(number, s.title, traces, out)
    if verbose:
        print(f"study {number}: {len(rows)} controllers in {time.perf_counter() - start:.1f} s "
              f"wall; results in {out}")
    for failure in failures:
        print(f"study {number} failed: {failure}", file=sys.stderr)
    if failures:
        raise CoSimulationError("; ".join(failures), Result(["time"]))
    return rows


def write_metrics(path: Path, rows: list[Metrics]) -> None:
    """Merge rows into metrics.csv: rows of the same (study, controller) are replaced."""
    existing = []
    if path.is_file():
        with open(path, newline="") as f:
            existing = [r for r in csv.DictReader(f)
                        if not any(int(r["study"]) == m.study and r["controller"] == m.controller
                                   for m in rows)]
    new = [{k: v for k, v in asdict(m).items() if k in METRIC_COLUMNS} for m in rows]
    merged = sorted(existing + new, key=lambda r: (int(r["study"]), _order(r)))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        writer.writeheader()
        writer.writerows(merged)


def _order(row) -> int:
    names = list(scenarios.CONTROLLER_FMUS)
    return names.index(row["controller"]) if row["controller"] in names else len(names)


def read_metrics(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("number", help="study number 1-4, or 'all'")
    parser.add_argument("--out", default="out", help="output folder (default: out)")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step, s")
    parser.add_argument("--controllers", default=None,
                        help="comma-separated subset, e.g. pdfl,passivity")
    parser.add_argument("--stop", type=float, default=None, help="stop time, s (default 10)")
    parser.add_argument("--fmus", default="fmus", help="FMU folder (rebuilt when stale)")
    parser.add_argument("--jobs", type=int, default=None, help="parallel processes")
    parser.add_argument("--no-report", action="store_true", help="skip the claims report")
    parser.add_argument("--sigma-toward-initial", action="store_true",
                        help="variant: sigma modification leaks toward the initial estimates "
                             "instead of toward 0 (the paper's)")


def run(args) -> int:
    try:
        numbers = (sorted(scenarios.STUDIES) if args.number == "all"
                   else [_study_number(args.number)])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    controllers = args.controllers.split(",") if args.controllers else None
    status = 0
    for n in numbers:
        try:
            run_study(n, args.out, step=args.step, controllers=controllers, fmu_dir=args.fmus,
                      stop=args.stop, jobs=args.jobs,
                      sigma_toward_initial=True if args.sigma_toward_initial else None)
        except (CoSimulationError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 1
    if 4 in numbers and not args.sigma_toward_initial and (
            controllers is None or "adaptive_sigma" in controllers):
        # the documented variant of the claims report (MODEL.md: sigma toward theta_0)
        try:
            run_study(4, Path(args.out) / VARIANT_DIR, step=args.step,
                      controllers=["adaptive_sigma"], fmu_dir=args.fmus, stop=args.stop,
                      jobs=1, sigma_toward_initial=True)
        except CoSimulationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 1
    if not args.no_report and (Path(args.out) / "metrics.csv").is_file():
        from .report import write_report

        path = write_report(Path(args.out))
        print(f"claims report: {path}")
    return status


def _study_number(text: str) -> int:
    try:
        number = int(text)
    except ValueError:
        raise ValueError(f"study must be 1-4 or 'all', not {text!r}") from None
    scenarios.study(number)
    return number
