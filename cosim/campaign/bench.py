"""Campaign throughput: runs per minute on 1 and 2 worker processes of this machine, and the
projected wall time of a 10,000-run campaign on 1, 16 and 256 cores.

    python3 -m cosim.campaign.bench [--draws N] [--stop T] [--fmus DIR] [--json]

Each measurement is a real campaign (study 2's loop, PD+FL / passivity / adaptive, plant K,
D, m +-40 %, monte-carlo) through :func:`cosim.campaign.driver.run_campaign` on a LocalCluster
started beforehand (its start-up is reported apart). Runs are short (``--stop``, default 1 s);
the projection scales the measured seconds per run to the studies' 10 s horizon in proportion
to the number of steps, which overstates a run by its fixed set-up (instantiation of five
FMUs, a few ms), and assumes every core runs one single-threaded worker and that throughput
grows linearly with cores at the parallel efficiency measured here between 1 and 2 workers
(the tasks are independent and last ~1 s, far above Dask's ~1 ms per-task overhead, so the
scheduler is not the bottleneck at 256 workers: ~256 tasks/s). Defaults take about 1-2 min.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from cosim import cliargs
from cosim.runtime.fmudir import project_models

from .driver import run_campaign
from .runner import study_loop
from .spec import parse_spec

PROJECTED_RUNS = 10_000
PROJECTED_CORES = (1, 16, 256)
STUDY_HORIZON = 10.0  # s


def bench_spec(draws: int, stop: float, seed: int = 1):
    return parse_spec({
        "study": 2, "controllers": ["pdfl", "passivity", "adaptive"], "samples": draws,
        "design": "monte-carlo", "seed": seed, "stop": stop,
        "parameters": {"plant.K": {"dist": "uniform", "low": 1020.0, "high": 2380.0},
                       "plant.D": {"dist": "uniform", "low": 66.0, "high": 154.0},
                       "plant.m": {"dist": "uniform", "low": 0.078, "high": 0.182}}},
        source="bench")


def measure(workers: int, draws: int, stop: float, fmu_dir: Path) -> dict:
    """One campaign on a fresh LocalCluster of ``workers`` processes: runs/min and times."""
    import dask
    from distributed import Client, LocalCluster

    spec = bench_spec(draws, stop)
    loop = study_loop(spec.study, spec.controllers, spec.step, spec.stop)
    with tempfile.TemporaryDirectory(prefix="softarm_bench_") as tmp:
        start = time.perf_counter()
        # every file of Dask's in tmp: the scheduler's workspace goes to temporary-directory
        with dask.config.set({"temporary-directory": tmp}), \
                LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                             dashboard_address=":0", local_directory=tmp) as cluster, \
                Client(cluster):
            startup = time.perf_counter() - start
            outcome = run_campaign(spec, loop, fmu_dir, Path(tmp) / "out",
                                   scheduler=cluster.scheduler_address, tty=False,
                                   log_every_s=1e9)
            runs = outcome.store.rows().to_pandas()
    n = len(runs)
    return {"workers": workers, "runs": n, "stop_s": stop, "cluster_startup_s": startup,
            "campaign_s": outcome.wall_s, "runs_per_min": 60.0 * n / outcome.wall_s,
            "mean_run_wall_s": float(runs["wall_s"].mean()),
            "ok": int((runs["status"] == "ok").sum())}


def project(one: dict, two: dict) -> dict:
    """Projected wall time (s) of PROJECTED_RUNS 10-s runs per core count (module doc)."""
    seconds_per_run = 60.0 / one["runs_per_min"] * STUDY_HORIZON / one["stop_s"]
    efficiency = two["runs_per_min"] / (2 * one["runs_per_min"])
    out = {"seconds_per_10s_run_1_worker": seconds_per_run,
           "parallel_efficiency_2_workers": efficiency}
    for cores in PROJECTED_CORES:
        eff = 1.0 if cores == 1 else efficiency
        out[f"wall_s_{cores}_cores"] = PROJECTED_RUNS * seconds_per_run / (cores * eff)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=10,
                        help="plant draws per measurement (x3 controllers), default 10")
    parser.add_argument("--stop", type=float, default=1.0, help="run horizon, s (default 1)")
    cliargs.add_fmus(parser, "every project FMU")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    fmu_dir = cliargs.fmus_or_exit(args, project_models())
    results = [measure(w, args.draws, args.stop, fmu_dir) for w in (1, 2)]
    projection = project(*results)
    if args.json:
        print(json.dumps({"measured": results, "projection": projection}, indent=1))
        return 0
    for r in results:
        print(f"{r['workers']} worker(s): {r['runs']} runs of {r['stop_s']:g} s in "
              f"{r['campaign_s']:.1f} s = {r['runs_per_min']:.0f} runs/min "
              f"(cluster start-up {r['cluster_startup_s']:.1f} s apart; mean run "
              f"{r['mean_run_wall_s']:.3f} s)")
    print(f"projected {PROJECTED_RUNS} runs of {STUDY_HORIZON:g} s "
          f"({projection['seconds_per_10s_run_1_worker']:.2f} s each on one worker, parallel "
          f"efficiency {projection['parallel_efficiency_2_workers']:.2f} as measured):")
    for cores in PROJECTED_CORES:
        s = projection[f"wall_s_{cores}_cores"]
        print(f"  {cores:>3} cores: {s / 3600:7.2f} h ({s / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
