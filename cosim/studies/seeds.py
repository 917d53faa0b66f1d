"""Noise seeds as a study setting (issue #22): the runs of a study over seeds and their spread.

``softarm study N --seed S`` sets the start value of the sensor's ``seed`` (the loops with
noise: :func:`cosim.studies.scenarios.noise_seeded`, in the paper's studies only study 4);
``--seeds K`` also runs every such controller at the seeds S+1 .. S+K-1
(:func:`cosim.studies.paper.run_study`) and writes, beside the single-seed outputs of seed S:

    metrics_seeds.csv            one row per (study, controller, seed) for the seeds S .. S+K-1:
                                 metrics.csv's columns and ``seed`` (:data:`SEED_COLUMNS`)
    metrics_seeds_summary.json   per study: the seeds, per controller and metric of
                                 :data:`NOISE_METRICS` n, mean, sd, min, max, and per claim
                                 the seeds on which it holds (cosim.studies.report)

A loop without noise runs once whatever K: the seed has no effect on it. ``softarm study
all`` runs over :data:`ALL_SEEDS` seeds unless ``--seeds`` says otherwise.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path

from cosim.runtime.master import INTEGER_MAX
from cosim.studies.paper import METRIC_COLUMNS, merge_rows, read_metrics, row_order

SEEDS_FILE = "metrics_seeds.csv"
SUMMARY_FILE = "metrics_seeds_summary.json"
#: metrics.csv's columns with the seed after the controller (the key is study, controller, seed)
SEED_COLUMNS = [*METRIC_COLUMNS[:2], "seed", *METRIC_COLUMNS[2:]]
#: the metrics that the noise drives (every result of a run; ``wall_s`` is the machine's)
NOISE_METRICS = [c for c in METRIC_COLUMNS[2:] if c != "wall_s"]
#: how each metric is shown: (unit, factor from the column's SI unit, decimals)
DISPLAY = {"rms_transient_m": ("mm", 1e3, 4), "rms_steady_m": ("mm", 1e3, 4),
           "max_abs_tau_N": ("N", 1.0, 3), "saturated_fraction": ("%", 100.0, 2),
           "chattering_N": ("N", 1.0, 3)}
#: the seeds ``softarm study all`` runs study 4 over by default
ALL_SEEDS = 10


def seed_list(first: int, count: int) -> list[int]:
    """The seeds first, first+1, ..., first+count-1; ValueError naming the values when
    ``count`` < 1 or a seed leaves 0 .. 2**31 - 1 (the sensor's seed is an FMI Integer)."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"seeds = {count!r} must be an integer >= 1")
    if isinstance(first, bool) or not isinstance(first, int) or not 0 <= first <= INTEGER_MAX:
        raise ValueError(f"seed = {first!r} must be an integer from 0 to {INTEGER_MAX}")
    last = first + count - 1
    if last > INTEGER_MAX:
        raise ValueError(f"seeds {first} to {last}: {last} is beyond {INTEGER_MAX}, the largest"
                         " seed (the sensor's seed is an FMI Integer)")
    return list(range(first, last + 1))


def seeds_text(seeds: list[int]) -> str:
    """``"the 10 seeds 1-10"`` for consecutive seeds, ``"the 3 seeds 1, 4, 7"``,
    ``"the seed 5"``."""
    if len(seeds) == 1:
        return f"the seed {seeds[0]}"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"the {len(seeds)} seeds {seeds[0]}-{seeds[-1]}"
    return f"the {len(seeds)} seeds " + ", ".join(map(str, seeds))


def write_seed_metrics(out: Path, rows: list[dict], drop: list[tuple[int, str]] = ()) -> None:
    """Merge ``rows`` (dicts with :data:`SEED_COLUMNS`) into ``out/metrics_seeds.csv``: rows
    of the same (study, controller, seed) are replaced, every row of the (study, controller)
    pairs in ``drop`` removed; a file left without rows is deleted (K = 1 leaves none)."""
    merge_rows(Path(out) / SEEDS_FILE, SEED_COLUMNS, rows,
               key=lambda r: (int(r["study"]), r["controller"], int(r["seed"])),
               drop=lambda r: (int(r["study"]), r["controller"]) in set(drop),
               remove_empty=True)


def read_seed_metrics(out: Path) -> list[dict]:
    """The rows of ``out/metrics_seeds.csv`` ([] when there is none)."""
    path = Path(out) / SEEDS_FILE
    return read_metrics(path) if path.is_file() else []


def _stats(values: list[float]) -> dict:
    """n, mean, sample sd (None for one value), min, max; by :mod:`statistics` (exact sums:
    equal values have sd 0, not numpy's rounding of their mean, 7e-14 N on 451 N)."""
    return {"n": len(values), "mean": statistics.fmean(values),
            "sd": statistics.stdev(values) if len(values) > 1 else None,
            "min": min(values), "max": max(values)}


def spread(rows: list[dict], number: int) -> dict:
    """Study ``number``'s spread over the seeds of ``rows`` (metrics_seeds.csv's):
    ``{"seeds": [...], "controllers": {controller: {metric: {n, mean, sd, min, max}}}}`` for
    each metric of :data:`NOISE_METRICS`, in the column's unit; ``sd`` is the sample standard
    deviation (n - 1; None for one seed). Controllers in the study's order."""
    mine = [r for r in rows if int(r["study"]) == number]
    controllers: dict[str, list[dict]] = {}
    for r in sorted(mine, key=lambda r: (row_order(r), int(r["seed"]))):
        controllers.setdefault(r["controller"], []).append(r)
    return {"seeds": sorted({int(r["seed"]) for r in mine}),
            "controllers": {c: {m: _stats([float(r[m]) for r in rs]) for m in NOISE_METRICS}
                            for c, rs in controllers.items()}}


def _number(x: float | None, decimals: int) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{decimals}f}"


def spread_rows(summary: dict) -> list[list[str]]:
    """The spread table's rows (controller, metric with its unit, mean, sd, min, max), the
    numbers in :data:`DISPLAY` units and decimals: one table for stdout and the claims
    report."""
    rows = []
    for controller, metrics in summary["controllers"].items():
        for metric, st in metrics.items():
            unit, factor, decimals = DISPLAY[metric]
            rows.append([controller, f"{metric} ({unit})",
                         *(_number(None if st[k] is None else factor * st[k], decimals)
                           for k in ("mean", "sd", "min", "max"))])
    return rows


SPREAD_HEADER = ["controller", "metric", "mean", "sd", "min", "max"]


def spread_text(number: int, summary: dict) -> str:
    """The spread table of study ``number`` as aligned text (``softarm study``'s stdout)."""
    rows = [SPREAD_HEADER, *spread_rows(summary)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(SPREAD_HEADER))]
    lines = [f"study {number} over {seeds_text(summary['seeds'])}: mean, sample standard "
             "deviation (n - 1), min, max"]
    for r in rows:
        lines.append("  " + "  ".join(v.ljust(w) if i < 2 else v.rjust(w)
                                      for i, (v, w) in enumerate(zip(r, widths))))
    return "\n".join(lines)


__all__ = ["SEEDS_FILE", "SUMMARY_FILE", "SEED_COLUMNS", "NOISE_METRICS", "ALL_SEEDS",
           "seed_list", "seeds_text", "write_seed_metrics", "read_seed_metrics", "spread",
           "spread_rows", "spread_text"]
