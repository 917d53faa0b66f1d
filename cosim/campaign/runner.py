"""One campaign run = one full co-simulation of the real FMUs through
:class:`cosim.runtime.master.Master`,
and the Dask side of it: the FMUs shipped to workers, the task that runs on them.

Statuses of a run (the ``status`` column):
    ok        the master reached the stop time and every metric is within its bound;
    diverged  the master stopped because an FMU discarded a step (fmi2Discard: a state the model
              cannot represent, e.g. arc length <= 0 or a non-finite integration), or a
              recorded output is not finite, or a metric is beyond the loop's divergence bound
              (:data:`DIVERGENCE_BOUNDS`: a tracking RMS above 1 m on a 0.15 m arm means the
              state left the physical range);
    failed    anything else (an FMU error such as a parameter refused at
              exitInitializationMode, a worker lost more often than Dask allows, a drawn
              value outside a declared range, which is not simulated, ...).
The ``error`` column holds the message whenever the status is not ok; metrics are NaN for
runs without a complete result.
"""

from __future__ import annotations

import hashlib
import io
import math
import shutil
import threading
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np
from distributed import WorkerPlugin, get_worker

from cosim.runtime.master import CoSimulationError, Master, Result
from cosim.runtime.system import ComponentSpec, SystemSpec, vector
from cosim.studies import paper as studies
from cosim.studies import scenarios
from softarm.controllers import Saturation

from .spec import outside_range

OK, FAILED, DIVERGED = "ok", "failed", "diverged"
STUDY_METRICS = tuple(studies.METRIC_COLUMNS[2:])  # the metrics columns of ``softarm study``
#: a study run whose tracking error RMS (m) exceeds these bounds is "diverged"
DIVERGENCE_BOUNDS = {"rms_transient_m": 1.0, "rms_steady_m": 1.0}
#: metrics that differ between identical runs (timings): left out of reproducibility checks
TIMING_METRICS = ("wall_s",)


@dataclass(frozen=True)
class Task:
    """One (draw, controller) run with the drawn values of the spec's factors."""

    run_id: str
    draw: int
    controller: str
    values: dict[str, float | int]


def run_id(draw: int, controller: str) -> str:
    """``"000042-pdfl"``: sorts by draw, unique per (draw, controller)."""
    return f"{draw:06d}-{controller}"


def run_master(system: SystemSpec, fmu_dir: str | Path, stop: float | None) -> Result:
    """The master's run of ``system`` (feedthrough ordering), stop time in s."""
    return Master(system, fmu_dir, progress=False).run(stop_time=stop)


@dataclass(frozen=True)
class Loop:
    """What a campaign simulates: a system per controller, the horizon (s, None = the
    system's), how to run one system and how to turn its result into metrics.

    ``simulate(system, fmu_dir, stop) -> Result`` and ``evaluate(system, result) -> dict``
    must be importable top-level functions (or partials of them): they travel to workers.
    """

    label: str
    systems: dict[str, SystemSpec]
    metric_names: tuple[str, ...]
    evaluate: Callable[[SystemSpec, Result], dict]
    simulate: Callable[[SystemSpec, str | Path, float | None], Result] = run_master
    stop: float | None = None
    bounds: dict[str, float] = field(default_factory=dict)


def study_metrics(number: int, system: SystemSpec, result: Result) -> dict[str, float]:
    """The ``softarm study`` metrics of one run (``cosim.studies.paper.metrics``), the saturated
    fraction counted at the controller's own bounds as set in ``system``."""
    params = system.component("controller").parameters
    N = plant_actuators(system)
    default = Saturation(actuators=N)
    bounds = Saturation(
        tau_min=[params.get(n, d) for n, d in zip(vector("tau_min", N), default.tau_min)],
        tau_max=[params.get(n, d) for n, d in zip(vector("tau_max", N), default.tau_max)],
        actuators=N)
    m = studies.metrics(number, system.name, result, bounds)
    return {name: getattr(m, name) for name in STUDY_METRICS}


def final_values(columns: tuple[str, ...], system: SystemSpec, result: Result
                 ) -> dict[str, float]:
    """Metrics = the recorded signals ``columns`` (``instance.variable``) at the stop time:
    for loops that are not a study's (e.g. a function evaluated by an FMU)."""
    return {c: float(result.column(c)[-1]) for c in columns}


def plant_actuators(system: SystemSpec) -> int:
    """The number of actuators of a study loop's plant (3 per section): its connected
    ``tau`` inputs."""
    return sum(1 for c in system.connections
               if c.target == "plant" and c.input.startswith("tau["))


def study_loop(number: int, controllers: tuple[str, ...], step: float = 1e-3,
               stop: float | None = None, sections: int = 1) -> Loop:
    """The loop of study ``number`` (``cosim.studies.scenarios``) for each controller, for an
    arm of ``sections`` (the FMU family ``<Name>_<n>s``)."""
    systems = {c: scenarios.system(number, c, step=step, sections=sections)
               for c in controllers}
    label = f"study {number}" + ("" if sections == 1 else f", {sections} sections")
    return Loop(label, systems, STUDY_METRICS, partial(study_metrics, number),
                simulate=studies.simulate, stop=stop, bounds=dict(DIVERGENCE_BOUNDS))


def with_values(system: SystemSpec, values: dict, targets: dict[str, tuple[str, tuple[str, ...]]]
                ) -> SystemSpec:
    """A copy of ``system`` with the drawn ``values`` set; ``targets[name]`` is the
    (instance, FMI variable names) a spec name sets (``check_parameters``)."""
    overrides: dict[str, dict] = {}
    for name, value in values.items():
        instance, variables = targets[name]
        overrides.setdefault(instance, {}).update(dict.fromkeys(variables, value))
    components = [replace(c, parameters={**c.parameters, **overrides.get(c.name, {})})
                  if c.name in overrides else ComponentSpec(c.name, c.fmu, dict(c.parameters))
                  for c in system.components]
    return replace(system, components=components)


def _not_finite(result: Result) -> str | None:
    data = result.data
    bad = ~np.isfinite(data)
    if not bad.any():
        return None
    row, col = np.argwhere(bad)[0]
    return (f"{result.columns[col]} = {data[row, col]} is not finite at "
            f"t = {data[row, 0]:.9g} s")


def evaluate_run(task: Task, loop: Loop, targets: dict, fmu_dir: str | Path,
                 fixed: dict | None = None, limits: dict | None = None) -> dict:
    """The runs.parquet row of one run (without the worker): never raises for a failing
    run, which becomes a row with its status and message. ``limits``: the declared ranges
    of the drawn parameters (:func:`~cosim.campaign.spec.outside_range`); a draw outside
    them is a failed run, not simulated."""
    row = {"run_id": task.run_id, "draw": task.draw, "controller": task.controller,
           "status": OK, "error": None, **task.values,
           **dict.fromkeys(loop.metric_names, math.nan)}
    outside = outside_range(task.values, limits or {})
    if outside is not None:
        row["status"], row["error"] = FAILED, outside
        return row
    system = with_values(loop.systems[task.controller], {**(fixed or {}), **task.values},
                         targets)
    try:
        result = loop.simulate(system, fmu_dir, loop.stop)
    except CoSimulationError as exc:
        row["status"] = DIVERGED if " returned fmi2Discard from fmi2DoStep" in str(exc) else FAILED
        row["error"] = str(exc)
        return row
    except Exception as exc:  # one run's failure must not stop the campaign
        row["status"], row["error"] = FAILED, f"{type(exc).__name__}: {exc}"
        return row
    try:
        row.update(loop.evaluate(system, result))
    except Exception as exc:  # as above
        row["status"], row["error"] = FAILED, f"metrics: {type(exc).__name__}: {exc}"
        return row
    reason = _not_finite(result)
    if reason is None:
        beyond = [f"{k} = {row[k]:.6g} > {b:g}" for k, b in loop.bounds.items()
                  if row[k] > b]
        reason = ("beyond the divergence bound: " + ", ".join(beyond)) if beyond else None
    if reason is not None:
        row["status"], row["error"] = DIVERGED, reason
    return row


# -- the Dask side -------------------------------------------------------------------------
def fmu_blobs(loop: Loop, fmu_dir: str | Path) -> dict[str, bytes]:
    """The bytes of every FMU the loop's systems use, by model name."""
    out = {}
    for system in loop.systems.values():
        for c in system.components:
            out[Path(c.fmu).stem] = system.fmu_path(c, fmu_dir).read_bytes()
    return out


def by_model_name(loop: Loop) -> Loop:
    """The loop with every component's FMU named by its model name (a path's stem), as the
    workers find them in their own folder (:class:`FmuShipment`)."""
    systems = {c: replace(s, components=[replace(k, fmu=Path(k.fmu).stem)
                                         for k in s.components])
               for c, s in loop.systems.items()}
    return replace(loop, systems=systems)


def digest(blobs: dict[str, bytes]) -> str:
    h = hashlib.sha256()
    for name in sorted(blobs):
        h.update(name.encode() + b"\0" + hashlib.sha256(blobs[name]).digest())
    return h.hexdigest()


class FmuShipment(WorkerPlugin):
    """A Dask worker plugin carrying the FMUs' bytes: each worker extracts them once into its
    own local directory (``<local_directory>/softarm-fmus/<content hash>/<Name>.fmu/``, so
    workers need no shared filesystem) and removes them at teardown. Dask sends registered
    plugins to workers that join later, including those that replace a dead one; a worker
    killed outright leaves its folder inside its own scratch directory, which Dask purges.

    ``lock`` serialises runs in one worker process: the FMUs' log routing is by instance name
    and pythonfmu shares one interpreter, so two runs in threads of one process would mix.
    """

    def __init__(self, blobs: dict[str, bytes]) -> None:
        self.blobs = blobs
        self.key = digest(blobs)[:16]
        self.name = f"softarm-fmus-{self.key}"
        self.fmu_dir: Path | None = None
        self.lock = threading.Lock()

    def __getstate__(self):
        return {"blobs": self.blobs, "key": self.key, "name": self.name}

    def __setstate__(self, state):
        self.__dict__.update(state, fmu_dir=None, lock=threading.Lock())

    def setup(self, worker) -> None:
        self.fmu_dir = extract_fmus(self.blobs, Path(worker.local_directory) / "softarm-fmus"
                                    / self.key)

    def teardown(self, worker) -> None:
        if self.fmu_dir is not None:
            shutil.rmtree(self.fmu_dir, ignore_errors=True)


def extract_fmus(blobs: dict[str, bytes], root: Path) -> Path:
    """Extract each FMU into ``root/<Name>.fmu/`` (kept if already there); returns root."""
    root.mkdir(parents=True, exist_ok=True)
    for name, data in blobs.items():
        target = root / f"{name}.fmu"
        if target.is_dir():
            continue
        staging = root / f".{name}.partial"
        shutil.rmtree(staging, ignore_errors=True)
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            z.extractall(staging)
        staging.rename(target)  # whole or absent: a half-extracted FMU is never used
    return root


def run_on_worker(task: Task, loop: Loop, targets: dict, fixed: dict, plugin: str,
                  limits: dict | None = None) -> dict:
    """The Dask task: one run on this worker's copy of the FMUs; the row names the worker."""
    worker = get_worker()
    shipment = worker.plugins[plugin]
    with shipment.lock, warnings.catch_warnings():
        # numpy's overflow warnings of a diverging plant would flood the workers' logs; the
        # run's status and message already say what happened
        warnings.simplefilter("ignore", RuntimeWarning)
        row = evaluate_run(task, loop, targets, shipment.fmu_dir, fixed, limits)
    row["worker"] = worker.address
    return row
