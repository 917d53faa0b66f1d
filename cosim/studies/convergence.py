"""Do the studies' numbers depend on the integration tolerances? (MODEL.md: "Accurate means")

For each (study, controller) cell the steady RMS tracking error is computed by the real
co-simulation (the FMUs through ``cosim.runtime.master``) at several integration settings of the
plant
and observer FMUs (``scenarios.with_integration``): the old fixed ROS2 step, the defaults, and
both tolerances tightened tenfold. A cell is converged when tightening moves its steady RMS by
less than ``TOLERANCE_CHANGE`` (0.5 %).

    python -m cosim.studies.convergence [--fmus DIR] [--stop T] [--studies 1,2,3,4]
                                        [--sections N] [--json]

``--sections N``: the studies on an arm of N sections (the FMU family ``<Name>_<N>s``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np

from cosim import cliargs
from cosim.runtime import scratch
from cosim.runtime.fmudir import project_models
from cosim.runtime.master import Master
from cosim.studies import scenarios
from cosim.studies.paper import TRANSIENT_END, tip_error
from softarm.integrator import DEFAULT_ATOL, DEFAULT_RTOL, METHOD_ROS2

#: Largest relative change of a steady RMS under tenfold tighter tolerances (issue #11).
TOLERANCE_CHANGE = 0.005

SETTINGS = {
    "ros2_fixed_1ms": {"method": METHOD_ROS2, "max_step": 1e-3},  # the defaults before #11
    "default": {},
    "tight": {"rtol": DEFAULT_RTOL / 10, "atol": DEFAULT_ATOL / 10},
}


@dataclass(frozen=True)
class Cell:
    study: int
    controller: str
    setting: str
    rms_steady_m: float
    cpu_s: float
    sections: int = 1


def steady_rms(number: int, controller: str, fmu_dir: str, stop: float | None = None,
               sections: int = 1, **settings: float | int) -> tuple[float, float]:
    """(steady RMS tip error (m) of one study cell of an arm of ``sections`` under the
    integration ``settings``, CPU seconds); the steady window starts at
    ``studies.TRANSIENT_END``."""
    system = scenarios.with_integration(scenarios.system(number, controller,
                                                         sections=sections), **settings)
    start = time.process_time()
    result = Master(system, fmu_dir, progress=False).run(stop_time=stop)
    t = result.table(["time"])[:, 0]
    error = tip_error(result)[t >= TRANSIENT_END]
    return float(np.sqrt(np.mean(error**2))), time.process_time() - start


def parse_setting(text: str) -> dict[str, float | int]:
    """A named setting of ``SETTINGS``, or ``key=value;key=value`` (``rtol=1e-4;atol=1e-7``)."""
    if text in SETTINGS:
        return SETTINGS[text]
    try:
        pairs = dict(item.split("=") for item in text.split(";"))
        return {k: int(v) if k == "method" else float(v) for k, v in pairs.items()}
    except ValueError:
        raise ValueError(f"setting {text!r} is neither one of {sorted(SETTINGS)} nor "
                         "key=value;key=value") from None


def _cell(args) -> Cell:
    number, controller, setting, fmu_dir, stop, sections = args
    rms, cpu = steady_rms(number, controller, fmu_dir, stop, sections,
                          **parse_setting(setting))
    return Cell(number, controller, setting, rms, cpu, sections)


def cells(studies: Iterable[int]) -> list[tuple[int, str]]:
    return [(n, c) for n in studies for c in scenarios.study(n).controllers]


def run(fmu_dir: str, studies: Iterable[int], stop: float | None, settings: Iterable[str],
        workers: int = 2, sections: int = 1) -> list[Cell]:
    jobs = [(n, c, s, fmu_dir, stop, sections) for n, c in cells(studies) for s in settings]
    # the workers leave through os._exit, which skips the exit hook that removes their FMU
    # extractions: they remove them at their exit instead, as softarm study's do
    with ProcessPoolExecutor(workers, initializer=scratch.remove_at_worker_exit) as pool:
        return list(pool.map(_cell, jobs))


def table(results: list[Cell]) -> str:
    """Markdown table: one row per cell, the steady RMS per setting and the change of the
    default under tightening."""
    by = {(r.study, r.controller, r.setting): r for r in results}
    names = list(dict.fromkeys(r.setting for r in results))
    lines = ["| study | controller | " + " | ".join(f"{n} (mm)" for n in names)
             + " | default vs tight | fixed vs tight |",
             "|---|---|" + "---|" * (len(names) + 2)]
    for n, c in dict.fromkeys((r.study, r.controller) for r in results):
        row = [by[n, c, s].rms_steady_m for s in names]
        changes = [_change(by.get((n, c, s)), by.get((n, c, "tight")))
                   for s in ("default", "ros2_fixed_1ms")]
        lines.append(f"| {n} | {c} | " + " | ".join(f"{v * 1e3:.4f}" for v in row)
                     + f" | {changes[0]} | {changes[1]} |")
    return "\n".join(lines)


def _change(cell: Cell | None, tight: Cell | None) -> str:
    if tight is None or cell is None:
        return "-"
    return f"{(cell.rms_steady_m / tight.rms_steady_m - 1) * 100:+.2f} %"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.studies.convergence",
                                     description=__doc__)
    cliargs.add_fmus(parser, "every project FMU")
    cliargs.add_sections(parser)
    parser.add_argument("--stop", type=float, default=None, help="horizon, s (study's: 10)")
    parser.add_argument("--studies", default="1,2,3,4")
    parser.add_argument("--settings", default=",".join(SETTINGS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with contextlib.redirect_stdout(sys.stderr):  # build messages stay out of --json
        fmu_dir = str(cliargs.fmus_or_exit(args, project_models(args.sections),
                                           sections=args.sections))
    results = run(fmu_dir, [int(s) for s in args.studies.split(",")], args.stop,
                  args.settings.split(","), args.workers, args.sections)
    if args.json:
        json.dump([asdict(r) for r in results], sys.stdout, indent=1)
    else:
        print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
