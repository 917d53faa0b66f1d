"""``softarm campaign SPEC.toml --out DIR [--workers N] [--scheduler ADDRESS] [--resume]``.

Exit status: 0 done (runs that failed or diverged are rows, not errors), 2 a bad spec, output
folder or scheduler address (one line on stderr, nothing run), 130 interrupted (finished runs
kept; run again with --resume).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cosim import cliargs
from cosim.runtime import interrupt


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers {text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"--workers {value} must be >= 1")
    return value


def register(sub) -> None:
    """Add the ``campaign`` subcommand to ``softarm``'s subparsers."""
    p = sub.add_parser("campaign", help="robustness campaign on Dask (issue #14)")
    p.add_argument("spec", help="campaign spec, TOML (see README, 'Campaigns')")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes of the local cluster (default: the machine's cores)")
    p.add_argument("--scheduler", default=None,
                   help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--resume", action="store_true",
                   help="run only the (draw, controller) runs missing from --out")
    cliargs.add_fmus(p, "the study's FMUs")
    p.add_argument("--log-every", type=float, default=10.0,
                   help="seconds between progress lines when stderr is not a terminal")
    p.set_defaults(func=run)


def write_outputs(out: Path, spec, metric_names: list[str], wall_s: float | None = None
                  ) -> dict[str, Path]:
    """summary.csv, sobol.csv (design "sobol"), the figures and report.md from
    DIR/runs.parquet; returns the paths by name."""
    import pyarrow.parquet as pq

    from . import figures, report, summary

    runs = pq.read_table(out / "runs.parquet").to_pandas()
    controllers = list(spec.controllers)
    paths = {}
    table = summary.summary(runs, controllers, metric_names, spec.sections)
    table.to_csv(out / "summary.csv", index=False)
    paths["summary"] = out / "summary.csv"
    sobol = None
    if spec.design == "sobol":
        sobol = summary.sobol(runs, spec)
        sobol.to_csv(out / "sobol.csv", index=False)
        paths["sobol"] = out / "sobol.csv"
        paths["sobol_figure"] = figures.sobol_bars(sobol, out)
    paths["distributions"] = figures.distributions(runs, controllers, metric_names, out)
    if summary.RANKED in metric_names:
        paths["against"] = figures.against_parameters(
            runs, controllers, [p.name for p in spec.factors], out)
    paths["report"] = report.write_report(out, spec, runs, table, sobol, wall_s)
    return paths


def run(args) -> int:
    from cosim.runtime.fmudir import FmuFolderError, fmu_folder, models  # users' FMUs too

    from .driver import SchedulerError, run_campaign
    from .runner import study_loop
    from .spec import SpecError, load_spec

    try:
        spec = load_spec(args.spec)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    loop = study_loop(spec.study, spec.controllers, spec.step, spec.stop, spec.sections)
    try:
        fmu_dir = fmu_folder(args.fmus, models(*loop.systems.values()), quiet=args.quiet,
                             sections=(spec.sections,))
        outcome = run_campaign(spec, loop, fmu_dir, out, workers=args.workers,
                               scheduler=args.scheduler, resume=args.resume,
                               log_every_s=args.log_every, quiet=args.quiet)
    except (SpecError, SchedulerError, FmuFolderError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BaseException as exc:  # Ctrl-C, or an error it caused (a library interrupted)
        if not (isinstance(exc, KeyboardInterrupt) or interrupt.requested()):
            raise
        print(f"interrupted: the finished runs are kept in {out}; run again with --resume",
              file=sys.stderr)
        return 130
    paths = write_outputs(out, spec, list(loop.metric_names), outcome.wall_s)
    runs = outcome.store.rows()
    statuses = runs.column("status").to_pylist()
    rate = (60.0 * outcome.submitted / outcome.wall_s) if outcome.submitted else 0.0
    print(f"campaign: {len(statuses)} runs ({statuses.count('ok')} ok, "
          f"{statuses.count('failed')} failed, {statuses.count('diverged')} diverged; "
          f"{outcome.submitted} run now at {rate:.1f} runs/min, {outcome.skipped} resumed) "
          f"-> {out}")
    for name in ("summary", "sobol", "report"):
        if name in paths:
            print(f"  {paths[name]}")
    return 0
