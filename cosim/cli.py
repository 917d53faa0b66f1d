"""Command line ``softarm`` (``softarm -h`` lists the subcommands).

    softarm build [NAME ...] [-o DIR]
    softarm run SYSTEM.ssp [--ordering feedthrough|jacobi] [--step H] [--stop T] [--out DIR]
    softarm study N|all [--out DIR] [--step H] [--controllers a,b]
    softarm export-ssp --study N --controller C --out FILE.ssp
    softarm openloop [--out DIR]
    softarm bench [--json]
    softarm stability --study N --controller C [--step H] [--out DIR] [--json]
    softarm campaign SPEC.toml --out DIR [--workers N] [--scheduler ADDRESS] [--resume]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import bench, build, openloop, studies


def _run_system(args) -> int:
    from .master import CoSimulationError, Master
    from .ssp import SSPError, read_system

    try:
        system, _ = read_system(args.system)
        master = Master(system, args.fmus, ordering=args.ordering, step=args.step,
                        rollback=args.rollback)
    except (SSPError, ValueError) as exc:
        print(f"error: {args.system}: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        result = master.run(stop_time=args.stop)
    except (ValueError, FileNotFoundError) as exc:  # the system does not match its FMUs
        print(f"error: {args.system}: {exc}", file=sys.stderr)
        return 2
    except CoSimulationError as exc:
        path = exc.result.to_csv(out / "results.csv")
        print(f"error: {exc}\npartial results ({len(exc.result.rows)} rows) kept in {path}",
              file=sys.stderr)
        return 1
    path = result.to_csv(out / "results.csv")
    print(f"{system.name}: {len(result.rows)} rows, {len(result.columns) - 1} signals, "
          f"{result.wall_time:.2f} s wall -> {path}")
    return 0


def _export_ssp(args) -> int:
    from . import scenarios
    from .ssp import write_ssp

    try:
        system = scenarios.system(args.study, args.controller, step=args.step, seed=args.seed,
                                  sigma_toward_initial=args.sigma_toward_initial or None)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fmu_dir = build.ensure_built(args.fmus)
    path = write_ssp(system, fmu_dir, args.out)
    print(f"wrote {path} ({system.description})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="softarm", description="softarm-cosim tools")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build FMUs from components/fmus into fmus/")
    build.add_arguments(p)
    p.set_defaults(func=build.run)

    p = sub.add_parser("run", help="run one SSP system with the fmpy master")
    p.add_argument("system", help=".ssp archive or .ssd file")
    p.add_argument("--ordering", choices=["feedthrough", "jacobi"], default="feedthrough")
    p.add_argument("--step", type=float, default=None, help="communication step, s")
    p.add_argument("--stop", type=float, default=None, help="stop time, s")
    p.add_argument("--out", default="out", help="output folder for results.csv")
    p.add_argument("--rollback", action="store_true",
                   help="redo discarded steps in smaller substeps (FMU state)")
    p.add_argument("--fmus", default="fmus", help="FMU folder for components named by model")
    p.set_defaults(func=_run_system)

    p = sub.add_parser("study", help="run one of the paper's studies (1-4) or all")
    studies.add_arguments(p)
    p.set_defaults(func=studies.run)

    p = sub.add_parser("export-ssp", help="write the SSP system file of a study's loop")
    p.add_argument("--study", type=int, required=True)
    p.add_argument("--controller", required=True)
    p.add_argument("--out", required=True, help="FILE.ssp")
    p.add_argument("--step", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=1, help="noise seed (study 4)")
    p.add_argument("--sigma-toward-initial", action="store_true",
                   help="variant: sigma modification leaks toward the initial estimates")
    p.add_argument("--fmus", default="fmus")
    p.set_defaults(func=_export_ssp)

    p = sub.add_parser("openloop", help="run the plant FMU open loop; CSV and plot")
    openloop.add_arguments(p)
    p.set_defaults(func=openloop.run)

    p = sub.add_parser("stability", help="linear stability analysis of a study's closed loop")
    from . import stability_report

    stability_report.add_arguments(p)
    p.set_defaults(func=stability_report.run)

    p = sub.add_parser("bench", help="benchmark the model and the FMUs (prints figures)")
    bench.add_arguments(p)
    p.set_defaults(func=bench.run)

    # issue 14: robustness campaigns on Dask (registered by its own package)
    from .campaign.cli import register as register_campaign

    register_campaign(sub)

    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
