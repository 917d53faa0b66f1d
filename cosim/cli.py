"""Command line ``softarm`` (``softarm -h`` lists the subcommands).

    softarm --version
    softarm build [NAME ...] [--out DIR] [--sections N] [--quiet] [--no-cache-fill]
    softarm cache info|clear
    softarm run SYSTEM.ssp [--ordering feedthrough|jacobi] [--step H] [--stop T] [--out DIR]
                [--threads N]
    softarm study N|all [--out DIR] [--step H] [--controllers a,b] [--seed S] [--seeds K]
                        [--quiet]
    softarm export-ssp --study N --controller C --out FILE.ssp [--sections N]
                       [--embed-parameters]
    softarm export-fmu --study N --controller C --out FILE.fmu [--sections N]
    softarm openloop [--out DIR]
    softarm bench [--json]
    softarm stability --study N --controller C [--step H] [--out DIR] [--json]
    softarm campaign SPEC.toml --out DIR [--workers N] [--scheduler ADDRESS] [--resume]

Every command that uses FMUs takes ``--fmus DIR``, prebuilt FMUs (relative to the working
directory; the folder must exist), and without it uses ./fmus, building there first what is
missing or stale (:mod:`cosim.runtime.fmudir`); ``softarm build`` writes ./fmus by default.

Exit codes: 0 done, 1 a simulation or an FMU build failed, 2 a mistake in the input (one line
on stderr naming the file, component, parameter, option, folder or value), 130 interrupted
(Ctrl-C; rows kept).

Ctrl-C at any moment, from the first line of this module on (the imports of the commands'
modules included), is a line on stderr starting with "interrupted" and exit code 130, never a
traceback: :func:`entry` (the console script and ``python -m cosim.cli``) and :func:`main`
install :mod:`cosim.runtime.interrupt`'s handler before importing anything heavy, which is why
this module imports the commands only inside :func:`main`.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from cosim.runtime import interrupt


def _run_system(args) -> int:
    """``softarm run``: checks everything (system file, times, FMUs, ``--out``) before the
    first step, then streams the rows to ``results.csv`` and writes ``run.json`` last.
    Exit codes: 0 completed, 1 an FMU failed, 2 a mistake in the input, 130 interrupted."""
    from cosim.runtime import fmudir, lanes
    from cosim.runtime.master import (
        AlgebraicLoopError,
        CoSimulationError,
        Interrupted,
        Master,
        SetupError,
        check_times,
    )
    from cosim.runtime.outputs import CsvStream, OutputError, check_folder
    from cosim.runtime.ssp import SSPError, read_system

    try:
        system, _ = read_system(args.system)
        needed = fmudir.models(system)
        # components given as files need no folder: build none for them
        fmu_dir = (fmudir.fmu_folder(args.fmus, needed, quiet=args.quiet)
                   if needed or args.fmus is not None else None)
        master = Master(system, fmu_dir or fmudir.DEFAULT, ordering=args.ordering, step=args.step,
                        rollback=args.rollback, output_interval=args.output_interval,
                        threads=args.threads)
        stop = system.stop_time if args.stop is None else args.stop
        check_times(system.start_time, stop, master.step)
        warnings = master.check()
        out = check_folder(args.out)
    except (SSPError, OutputError, fmudir.FmuFolderError, lanes.LanesUnavailable) as exc:
        return _user_error(str(exc))
    except AlgebraicLoopError as exc:
        return _user_error(f"{args.system}: {exc}; --ordering jacobi breaks it (each block "
                           "then reads the outputs of the previous step), or remove one of "
                           "these connections")
    except (ValueError, FileNotFoundError) as exc:  # the system does not match its FMUs
        return _user_error(f"{args.system}: {exc}")
    for warning in warnings:
        print(f"warning: {args.system}: {warning}", file=sys.stderr)
    manifest = {"system": str(args.system), "status": "running", "stop_time": stop,
                "step": master.step, "ordering": args.ordering, "threads": args.threads,
                "results": "results.csv"}
    _write_manifest(out / "run.json", manifest)
    stream = CsvStream(out / "results.csv")
    error, code = None, 0
    try:
        result = master.run(stop_time=stop, sink=stream, keep_rows=False)
        status = "completed"
    except Interrupted as exc:
        result, status, code = exc.result, "interrupted", 130
    except SetupError as exc:  # refused before the first step: nothing computed
        result, status, code, error = exc.result, "refused", 2, str(exc)
    except CoSimulationError as exc:
        result, status, code, error = exc.result, "failed", 1, str(exc)
    for warning in result.warnings[len(warnings):]:  # those of the run itself
        print(f"warning: {args.system}: {warning}", file=sys.stderr)
    if status == "refused" or not result.count:  # nothing computed: the last file stays
        stream.discard()
        path = None
    else:
        path = stream.commit()
    manifest |= {"status": status, "rows": result.count, "results": path and path.name,
                 "t_end": result.last_time if result.count else None, "error": error,
                 "wall_s": result.wall_time, "lanes": result.lanes}
    if stream.fallback_reason:
        print(f"warning: {stream.fallback_reason}; the {result.count} rows were saved in "
              f"{path} instead", file=sys.stderr)
        manifest["results"] = str(path)
    _write_manifest(out / "run.json", manifest)
    if status == "completed":
        print(f"{system.name}: {result.count} rows, {len(result.columns) - 1} signals, "
              f"{result.wall_time:.2f} s wall -> {path}")
    elif status == "interrupted" and path is None:
        print(f"{result.error}: no rows, {out / 'results.csv'} left as it was",
              file=sys.stderr)
    elif status == "interrupted":
        print(f"{result.error}; {result.count} rows kept in {path}", file=sys.stderr)
    elif status == "refused":
        print(f"error: {args.system}: {error}", file=sys.stderr)
    else:
        print(f"error: {error}\npartial results ({result.count} rows) kept in {path}",
              file=sys.stderr)
    return code


def _user_error(message: str) -> int:
    """A user mistake: one line on stderr, exit code 2."""
    print(f"error: {message}", file=sys.stderr)
    return 2


def _write_manifest(path: Path, data: dict) -> None:
    from cosim.runtime.outputs import write_json

    try:
        write_json(path, data)
    except OSError as exc:
        print(f"warning: could not write {path} ({exc.strerror or exc})", file=sys.stderr)


def _study_loop(args):
    """(the study's loop, the checked --out file, the FMU folder) of an export command;
    ValueError or OutputError naming a bad argument. Warns of unconnected inputs."""
    from cosim.runtime import fmudir
    from cosim.runtime.outputs import check_file
    from cosim.studies import scenarios

    system = scenarios.system(args.study, args.controller, step=args.step, seed=args.seed,
                              sigma_toward_initial=args.sigma_toward_initial or None,
                              sections=getattr(args, "sections", 1))
    out = check_file(args.out)
    fmu_dir = fmudir.fmu_folder(args.fmus, fmudir.models(system), quiet=args.quiet)
    for line in scenarios.unconnected_inputs(system):
        print(f"warning: {line}", file=sys.stderr)
    return system, out, fmu_dir


def _export(args, write, summary) -> int:
    """An export command: the study's loop (``_study_loop``), then ``write(system, fmu_dir,
    out)``; every mistake is one line and exit code 2. ``summary(system)`` ends the line
    that names the written file."""
    from cosim.runtime.outputs import OutputError

    try:
        system, out, fmu_dir = _study_loop(args)
    except (ValueError, OutputError) as exc:
        return _user_error(str(exc))
    try:
        path = write(system, fmu_dir, out)
    except ValueError as exc:  # SSPError, ContainerError, StartValueError: values refused
        return _user_error(str(exc))
    except OSError as exc:
        return _user_error(f"--out {out}: cannot write there ({exc.strerror or exc})")
    print(f"wrote {path} ({system.description}{summary(system)})")
    return 0


def _export_ssp(args) -> int:
    """``softarm export-ssp``: the study's loop as an SSP archive."""
    from cosim.runtime.ssp import write_ssp

    return _export(
        args, lambda system, fmu_dir, out: write_ssp(system, fmu_dir, out,
                                                     embed_parameters=args.embed_parameters),
        lambda system: "; parameters built into the FMUs" if args.embed_parameters else "")


def _export_fmu(args) -> int:
    """``softarm export-fmu``: the study's loop as one co-simulation FMU (issue #12.5)."""
    from cosim.runtime.container import write_container

    return _export(args, write_container,
                   lambda system: f"; one FMU, outputs named instance.variable, step "
                                  f"{system.step:g} s")


def _loop_arguments(p) -> None:
    """The options that name a study's loop (export-ssp, export-fmu)."""
    from cosim import cliargs
    from softarm.sensor import DEFAULT_SEED

    p.add_argument("--study", type=cliargs.count, required=True)
    p.add_argument("--controller", required=True)
    p.add_argument("--step", type=cliargs.positive, default=1e-3)
    p.add_argument("--seed", type=cliargs.seed, default=DEFAULT_SEED,
                   help=f"noise seed (study 4), >= 0 (default {DEFAULT_SEED})")
    p.add_argument("--sigma-toward-initial", action="store_true",
                   help="variant: sigma modification leaks toward the initial estimates")
    cliargs.add_fmus(p, "the loop's FMUs")


def _cache(args) -> int:
    """``softarm cache info|clear``: the per-user cache of the FMUs' compiled kernels
    (softarm.kernels)."""
    from softarm import kernels

    if args.action == "clear":
        removed = kernels.clear_cache()
        print(f"removed {removed} cached kernel version(s) from {kernels.cache_root()}")
        return 0
    info = kernels.cache_info()
    current = info["current"] or "none (numba is not importable: the FMUs run uncompiled)"
    print(f"kernel cache: {info['root']}\nthis installation's kernels: {current}")
    for folder in info["folders"]:
        mark = "  <- current" if folder["current"] else ""
        print(f"  {folder['hash']}  {folder['files']} files  "
              f"{folder['bytes'] / 1e6:.1f} MB{mark}")
    if not info["folders"]:
        print("  (empty)")
    return 0


def _parser():
    """softarm's argument parser (this imports every command's module)."""
    from cosim import cliargs
    from cosim.bench import suite as bench
    from cosim.runtime import build
    from cosim.studies import openloop
    from cosim.studies import paper as studies

    parser = cliargs.Parser(prog="softarm", description="softarm-cosim tools")
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build the FMUs (default: into ./fmus)")
    build.add_arguments(p)
    p.set_defaults(func=build.run)

    p = sub.add_parser("run", help="run one SSP system with the fmpy master")
    p.add_argument("system", help=".ssp archive or .ssd file")
    p.add_argument("--ordering", choices=["feedthrough", "jacobi"], default="feedthrough")
    p.add_argument("--step", type=cliargs.positive, default=None, help="communication step, s")
    p.add_argument("--stop", type=cliargs.finite, default=None, help="stop time, s")
    p.add_argument("--out", default="out", help="output folder for results.csv")
    p.add_argument("--rollback", action="store_true",
                   help="redo discarded steps in smaller substeps (FMU state)")
    cliargs.add_fmus(p, "the components named by model")
    p.add_argument("--output-interval", type=cliargs.count, default=1, metavar="K",
                   help="record every K-th communication step (and the last); the rows are "
                        "those of K = 1 (default 1)")
    p.add_argument("--threads", type=cliargs.count, default=1, metavar="N",
                   help="step the FMUs of a communication point on N threads at once, the "
                        "work balanced from their measured step costs; the rows are those of "
                        "N = 1 (default 1; needs a C compiler once; not with --rollback)")
    p.set_defaults(func=_run_system)

    p = sub.add_parser("study", help="run one of the paper's studies (1-4) or all")
    studies.add_arguments(p)
    p.set_defaults(func=studies.run)

    p = sub.add_parser("export-ssp", help="write the SSP system file of a study's loop")
    _loop_arguments(p)
    cliargs.add_sections(p)
    p.add_argument("--out", required=True, help="FILE.ssp")
    p.add_argument("--embed-parameters", action="store_true",
                   help="also build the parameter values into the FMUs' start values, for "
                        "hosts that ignore ParameterSets")
    p.set_defaults(func=_export_ssp)

    p = sub.add_parser("openloop", help="run the plant FMU open loop; CSV and plot")
    openloop.add_arguments(p)
    p.set_defaults(func=openloop.run)

    p = sub.add_parser("stability", help="linear stability analysis of a study's closed loop")
    from cosim.analysis import stability_report

    stability_report.add_arguments(p)
    p.set_defaults(func=stability_report.run)

    p = sub.add_parser("bench", help="benchmark the model and the FMUs (prints figures)")
    bench.add_arguments(p)
    p.set_defaults(func=bench.run)

    # issue 12: the loop as one FMU (after bench: the order of the older commands is kept)
    p = sub.add_parser("export-fmu", help="write a study's loop as one co-simulation FMU")
    _loop_arguments(p)
    cliargs.add_sections(p)
    p.add_argument("--out", required=True, help="FILE.fmu")
    p.set_defaults(func=_export_fmu)
    p = sub.add_parser("cache", help="show or clear the FMUs' compiled-kernel cache")
    p.add_argument("action", choices=["info", "clear"])
    p.set_defaults(func=_cache)

    # issue 14: robustness campaigns on Dask (registered by its own package)
    from .campaign.cli import register as register_campaign

    register_campaign(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``softarm ARGV`` in this process; its exit code. Ctrl-C anywhere inside (building
    the parser imports the commands' modules) is one line "interrupted ..." and 130; an error
    that escapes a command while an interrupt is recorded (an FMU's Python interrupted
    outside the master) is the interruption too."""
    with interrupt.handling():
        command = None
        try:
            parser = _parser()
            interrupt.check()  # recorded while importing, perhaps swallowed by a library
            args = parser.parse_args(argv)
            command = args.command
            return _dispatch(args)
        except KeyboardInterrupt:
            pass
        except Exception:
            if not interrupt.requested():
                raise
        # a command that has more to say (run, study, campaign, build) says it itself
        print("interrupted at start-up: nothing was done" if command is None
              else f"interrupted (softarm {command})", file=sys.stderr)
        return 130


#: the optional extras (pyproject's optional-dependencies) by the modules they bring
EXTRA_OF_MODULE = {"distributed": "campaign", "dask": "campaign", "SALib": "campaign",
                   "pandas": "campaign", "pyarrow": "campaign", "libcosimpy": "crosstool",
                   "ecospy": "crosstool", "mkdocs": "docs"}


def _dispatch(args) -> int:
    """The command's function, with the errors every command shares as one line."""
    from cosim.runtime import build, fmudir, scratch

    try:
        return args.func(args)
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF_MODULE.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        return _user_error(f"softarm {args.command} needs the module '{exc.name}', which comes "
                           f"with the '{extra}' extra: python3 -m pip install "
                           f"'softarm-cosim[{extra}]' (or -e \".[{extra}]\" in a checkout)")
    except (fmudir.FmuFolderError, scratch.ArchiveError) as exc:  # a command that does not
        return _user_error(str(exc))  # catch it itself (a file in --fmus that is not an FMU)
    except build.UnknownFmu as exc:
        return _user_error(str(exc))
    except build.BuildError as exc:  # building the default ./fmus on demand failed
        if interrupt.requested():
            raise KeyboardInterrupt from None
        print(f"error: building the FMUs failed: {build.one_line(exc)}", file=sys.stderr)
        return 1


def version() -> str:
    """The installed distribution's version (package metadata), else the checkout's."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("softarm-cosim")
    except PackageNotFoundError:  # a plain checkout on PYTHONPATH, not installed
        return "unknown (not installed)"


def entry() -> None:
    """The ``softarm`` program (its console script, ``python -m cosim.cli``): :func:`main`
    under the interrupt handler from the first line on, then exit with its code. Once main has
    returned the outcome is decided: a later Ctrl-C (the interpreter's exit: atexit clean-ups,
    worker pools) is ignored rather than shown as a traceback."""
    with interrupt.handling():
        try:
            code = main()
        except KeyboardInterrupt:  # a second Ctrl-C while main reported the first
            code = 130
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    # CPython remembers a KeyboardInterrupt that escaped an exec() of a string (the code that
    # dataclasses and namedtuple generate while modules import, in the FMUs' Python too) even
    # when it was caught afterwards, and then ends ``python -m`` by SIGINT (exit -2) instead
    # of with this code; an exec that completes clears the mark
    exec("pass")
    sys.exit(code)


if __name__ == "__main__":
    entry()
