"""Run a campaign on Dask: check the spec against the FMUs, submit one task per missing
(draw, controller), store each row as it finishes, report progress.

``workers=N`` starts a ``LocalCluster`` of N single-threaded worker processes (default: the
machine's cores), their folders in a scratch folder of this process (removed after them)
unless ``local_directory`` names one; ``scheduler="tcp://host:8786"`` uses an existing
cluster instead. A worker
that dies has its running task rerun elsewhere by Dask (``distributed.scheduler.
allowed-failures``, 3 by default); a task that kills workers more often than that is recorded
as failed with Dask's message.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from fmpy import read_model_description

from cosim.runtime import interrupt, scratch

from . import design
from .runner import (
    DIVERGED,
    FAILED,
    FmuShipment,
    Loop,
    Task,
    by_model_name,
    fmu_blobs,
    run_id,
    run_on_worker,
)
from .spec import CampaignSpec, SpecError, check_against, declared_range, resolve
from .store import Store, schema

SPEC_RECORD = "spec.json"
LOG = "campaign.log"


def check_parameters(spec: CampaignSpec, loop: Loop, fmu_dir: str | Path
                     ) -> dict[str, tuple[str, tuple[str, ...]]]:
    """Check every spec parameter against the model description of its instance's FMU in
    every controller's system; returns name -> (instance, FMI variable names). SpecError
    (one line) on an unknown instance or variable, a non-parameter, a type clash, or a
    distribution that falls outside a declared range with a probability above
    :data:`~cosim.campaign.spec.OUTSIDE_PROBABILITY_MAX`."""
    return _checked(spec, loop, fmu_dir)[0]


def _checked(spec: CampaignSpec, loop: Loop, fmu_dir: str | Path):
    """(:func:`check_parameters`'s targets, the limits of :func:`~cosim.campaign.spec.
    outside_range` per controller: name -> [(FMU.variable, min, max), ...])."""
    descriptions: dict[str, dict] = {}
    targets: dict[str, tuple[str, tuple[str, ...]]] = {}
    limits: dict[str, dict[str, list[tuple[str, float, float]]]] = {}
    for controller, system in loop.systems.items():
        names = [c.name for c in system.components]
        for p in spec.parameters:
            if p.instance not in names:
                raise SpecError(f"{spec.source}: parameter {p.name!r}: the loop of "
                                f"{loop.label} (controller {controller!r}) has no instance "
                                f"{p.instance!r}; its instances: {', '.join(names)}")
            fmu = system.component(p.instance).fmu
            path = system.fmu_path(system.component(p.instance), fmu_dir)
            if fmu not in descriptions:
                if not path.is_file():
                    raise SpecError(f"{spec.source}: parameter {p.name!r}: FMU {path} not found "
                                    "(build the FMUs with 'softarm build')")
                md = read_model_description(str(path))
                descriptions[fmu] = {v.name: v for v in md.modelVariables}
            variables = descriptions[fmu]
            check_against(spec, p, variables, Path(fmu).stem, controller)
            found = (p.instance, tuple(v.name for v in resolve(p, variables)))
            if targets.setdefault(p.name, found) != found:
                raise SpecError(f"{spec.source}: parameter {p.name!r} names different "
                                f"variables for different controllers: {targets[p.name]} "
                                f"and {found}")
            limits.setdefault(controller, {})[p.name] = [
                (f"{Path(fmu).stem}.{v.name}", *declared_range(v)) for v in resolve(p, variables)]
    return targets, limits


def tasks(spec: CampaignSpec) -> list[Task]:
    """One task per (draw, controller), draw-major: every controller gets the same draw."""
    return [Task(run_id(i, c), i, c, values)
            for i, values in enumerate(design.draws(spec)) for c in spec.controllers]


def fingerprint(spec: CampaignSpec) -> dict:
    """What decides the rows (the spec without its file name), for ``--resume``."""
    record = asdict(spec)
    record.pop("source")
    return json.loads(json.dumps(record))


def _check_resume(spec: CampaignSpec, store: Store, resume: bool) -> None:
    record = store.out / SPEC_RECORD
    if store.has_results() and not resume:
        raise SpecError(f"{store.out} already holds campaign results: add --resume to "
                        "complete them, or choose another --out")
    if resume and record.is_file():  # (written by run_campaign once everything is checked)
        saved = json.loads(record.read_text())
        saved.setdefault("sections", 1)  # recorded before campaigns had sections: one
        if saved != fingerprint(spec):
            changed = sorted(k for k in saved.keys() | fingerprint(spec).keys()
                             if saved.get(k) != fingerprint(spec).get(k))
            raise SpecError(f"{spec.source}: --resume with a spec that differs from the one "
                            f"{store.out} was run with (keys: {', '.join(changed)})")


class ProgressLog:
    """A line ``done/total, failed, diverged, rate`` every ``every_s`` seconds (and at the end)
    into ``DIR/campaign.log``, echoed to ``echo`` unless on a terminal."""

    def __init__(self, path: Path, total: int, echo: Callable[[str], None] | None,
                 every_s: float = 10.0, tty: bool = False) -> None:
        self.path, self.total, self.echo, self.every_s = path, total, echo, every_s
        self.tty = tty  # on a terminal Dask's progress bar replaces the periodic lines
        self.done = self.failed = self.diverged = 0
        self.start = self.last = time.monotonic()

    def line(self, text: str, always: bool = False) -> None:
        """Log ``text``; echo it when not on a terminal, or ``always`` (e.g. the dashboard)."""
        with open(self.path, "a") as f:
            f.write(time.strftime("%Y-%m-%dT%H:%M:%S ") + text + "\n")
        if self.echo is not None and (always or not self.tty):
            self.echo(text)

    def update(self, row: dict) -> None:
        self.done += 1
        self.failed += row["status"] == FAILED
        self.diverged += row["status"] == DIVERGED
        now = time.monotonic()
        if now - self.last >= self.every_s or self.done == self.total:
            self.last = now
            rate = 60.0 * self.done / max(now - self.start, 1e-9)
            self.line(f"campaign: {self.done}/{self.total} runs, {self.failed} failed, "
                      f"{self.diverged} diverged, {rate:.1f} runs/min")


@dataclass
class Outcome:
    store: Store
    submitted: int
    skipped: int
    wall_s: float


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_campaign(spec: CampaignSpec, loop: Loop, fmu_dir: str | Path, out: str | Path,
                 workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, log_every_s: float = 10.0,
                 tty: bool | None = None, local_directory: str | None = None,
                 quiet: bool = False) -> Outcome:
    """Run what is missing of the campaign into ``out``; returns the store and counts.
    ``quiet``: no progress on stderr (``campaign.log`` still gets every line).

    Everything that can be refused is checked before anything is written: the spec against
    the FMUs, ``out`` against ``resume``, the scheduler's address (SpecError, SchedulerError).
    """
    targets, limits = _checked(spec, loop, fmu_dir)
    out = Path(out)
    factors = [(p.name, p.dist == "integers") for p in spec.factors]
    store = Store(out, schema(factors, list(loop.metric_names)), list(spec.controllers))
    _check_resume(spec, store, resume)
    everything = tasks(spec)
    done = store.done()
    todo = [t for t in everything if t.run_id not in done]
    tty = sys.stderr.isatty() if tty is None else tty
    start = time.perf_counter()
    client = cluster = own = None
    try:
        if todo and scheduler is None and local_directory is None:
            # the local workers' folders in a scratch folder of this process, removed after
            # them (Dask's default, TMPDIR/dask-scratch-space, stays behind)
            own = scratch.make_dir("softarm_dask_")
            local_directory = str(own)
        if todo:
            client, cluster = _client(workers, scheduler, local_directory)
        out.mkdir(parents=True, exist_ok=True)
        (out / SPEC_RECORD).write_text(json.dumps(fingerprint(spec), indent=1) + "\n")
        progress = ProgressLog(out / LOG, len(todo), None if quiet else _stderr, log_every_s,
                               tty)
        if todo:
            progress.line(f"campaign {spec.source}: {len(todo)} runs to do "
                          f"({len(everything) - len(todo)} already in {out})", always=True)
            _submit(client, todo, spec, loop, targets, fmu_blobs(loop, fmu_dir), store,
                    progress, tty and not quiet, limits)
    finally:
        if interrupt.requested():  # closing interrupted workers: Dask's warnings say nothing
            logging.getLogger("distributed").setLevel(logging.ERROR)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        if own is not None and not interrupt.requested():
            scratch.remove(own)
        # after a Ctrl-C, workers of a cluster stopped while starting may still be coming up
        # and purging each other's folders in it (Dask logs "Failed to remove" as an ERROR
        # when the folder went first): the exit clean-up removes it, after multiprocessing
        # has ended them (scratch.make_dir)
        if out.is_dir():  # also on an interrupt: every finished run in runs.parquet
            store.combine()
    return Outcome(store, len(todo), len(everything) - len(todo),
                   time.perf_counter() - start)


class SchedulerError(ConnectionError):
    """The ``--scheduler`` address does not answer."""


def _client(workers: int | None, scheduler: str | None, local_directory: str | None):
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
    import dask

    cluster = None
    # the scheduler's workspace too (its lock files) where the workers' folders go
    folder = {"temporary-directory": local_directory} if local_directory else {}
    try:
        # the workers never see a terminal's Ctrl-C (each printed a traceback): this process
        # gets it and closes the cluster
        with interrupt.sparing_children(), dask.config.set(folder):
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, processes=True,
                                   dashboard_address=":0", local_directory=local_directory)
        return Client(cluster), cluster
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise


def _submit(client, todo: list[Task], spec: CampaignSpec, loop: Loop, targets: dict,
            blobs: dict[str, bytes], store: Store, progress: ProgressLog, tty: bool,
            limits: dict | None = None) -> None:
    """Submit one task per run, store each row as its task finishes; ``limits``: the
    declared ranges per controller (a draw outside is a failed run, not simulated)."""
    from distributed import as_completed

    progress.line(f"dashboard: {client.dashboard_link}", always=True)
    shipment = FmuShipment(blobs)
    client.register_plugin(shipment, name=shipment.name)
    tag = design_tag(spec)
    loop = by_model_name(loop)
    futures = [client.submit(run_on_worker, t, loop, targets, spec.fixed, shipment.name,
                             (limits or {}).get(t.controller),
                             key=f"softarm-run-{tag}-{t.run_id}", pure=False)
               for t in todo]
    by_key = {f.key: t for f, t in zip(futures, todo)}
    if tty:
        from distributed import progress as bar

        threading.Thread(target=bar, args=(futures,), kwargs={"notebook": False},
                         daemon=True).start()
    for future in as_completed(futures):
        task = by_key[future.key]
        if future.status == "finished":
            row = future.result()
        else:  # the task itself raised or killed its workers: record, carry on
            exc = future.exception()
            row = {"run_id": task.run_id, "draw": task.draw, "controller": task.controller,
                   "status": FAILED, "error": f"{type(exc).__name__}: {exc}",
                   **task.values, "worker": None}
        store.append(row)
        progress.update(row)
        future.release()
    client.unregister_worker_plugin(shipment.name)  # its teardown removes the FMUs


def design_tag(spec: CampaignSpec) -> str:
    """A short hash of the spec's fingerprint: keeps Dask keys of two campaigns apart."""
    import hashlib

    return hashlib.sha256(json.dumps(fingerprint(spec), sort_keys=True).encode()).hexdigest()[:8]
