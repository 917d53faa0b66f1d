"""Open-loop run of the plant FMU: ``softarm openloop [--out DIR] [--sections N]``.

The arm starts at rest at the paper's initial tip (for N sections, scaled to the arm's
length) and receives a staircase of actuator forces (N), each section the one-section
staircase; the FMU is stepped through fmpy at 1 ms. Writes ``openloop.csv`` (time, tau, q,
qd, h, tip) and ``openloop.png``. MODEL.md: three default sections are statically unstable
under gravity at their start, so that arm sags away from it open loop (the physics of the
defaults, not a failure).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from cosim import cliargs
from cosim.runtime.build import family_name
from cosim.runtime.fmu import FmuInstance
from cosim.runtime.fmudir import fmu_folder
from cosim.runtime.outputs import OutputError, check_folder, save_figure, write_atomic


def signals(sections: int = 1) -> tuple[list[str], list[str]]:
    """(the forces' names, the recorded outputs' names) of the plant of ``sections``."""
    N = 3 * sections
    actuators = [f"{n}[{i}]" for n in ("q", "qd", "h") for i in range(1, N + 1)]
    return [f"tau[{i}]" for i in range(1, N + 1)], actuators + ["tip[1]", "tip[2]", "tip[3]"]


SIGNALS = signals()[1]
TAU = signals()[0]
STEP = 1e-3  # s, the communication step


def force_profile(t: float) -> list[float]:
    """Staircase of forces (N): hold the start, push actuator 1, then 2, then release."""
    base = [48.0, 1.5, 0.8]
    if t >= 0.5:
        base[0] += 30.0
    if t >= 1.0:
        base[1] += 40.0
    if t >= 1.5:
        base = [20.0, 20.0, 20.0]
    return base


#: the most rows the figure draws (a long run is thinned to every k-th row for it; the CSV
#: keeps every row)
PLOT_ROWS = 20_000


def columns(sections: int = 1) -> list[str]:
    """The CSV's columns: time, then ``plant.<signal>`` for the forces and the outputs."""
    tau_names, outputs = signals(sections)
    return ["time", *[f"plant.{n}" for n in tau_names + outputs]]


def steps(stop: float, step: float = STEP) -> int:
    """The communication steps of a run to ``stop`` s (it has one row more)."""
    return int(round(stop / step))


def rows(fmu_dir: Path, stop: float = 2.0, step: float = STEP,
         sections: int = 1) -> Iterator[list[float]]:
    """One row (``columns``) per communication point from 0 to ``stop`` s, the plant FMU
    stepped as the rows are read: a run of any length holds one row at a time."""
    tau_names, outputs = signals(sections)
    plant = FmuInstance(fmu_dir / f"{family_name('SoftArmPlant', sections)}.fmu", "plant")
    try:
        plant.fmu.setupExperiment(startTime=0.0, stopTime=stop)
        plant.fmu.enterInitializationMode()
        plant.fmu.exitInitializationMode()
        tau_refs, out_refs = plant.refs(tau_names), plant.refs(outputs)
        n = steps(stop, step)
        for k in range(n + 1):
            t = k * step
            tau = force_profile(t) * sections
            plant.fmu.setReal(tau_refs, tau)
            yield [t, *tau, *plant.fmu.getReal(out_refs)]
            if k < n:
                plant.fmu.doStep(t, step)
    finally:
        plant.close()


def simulate(fmu_dir: Path, stop: float = 2.0, step: float = STEP,
             sections: int = 1) -> tuple[list[str], np.ndarray]:
    """(columns, every row as an array): ``rows`` collected, for a run that fits in memory."""
    return columns(sections), np.array(list(rows(fmu_dir, stop, step, sections)))


def plot(columns: list[str], data: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    t = data[:, 0]
    N = sum(1 for c in columns if c.startswith("plant.tau["))
    for i in range(1, N + 1):
        axes[0].plot(t, data[:, columns.index(f"plant.tau[{i}]")], label=f"tau[{i}]")
        axes[1].plot(t, 1e3 * data[:, columns.index(f"plant.q[{i}]")], label=f"q[{i}]")
    for i in (1, 2, 3):
        axes[2].plot(t, 1e3 * data[:, columns.index(f"plant.tip[{i}]")],
                     label=f"tip[{i}] ({'xyz'[i - 1]})")
    for ax, label in zip(axes, ("force (N)", "actuator length change (mm)", "tip (mm)")):
        ax.set_ylabel(label)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    arm = "" if N == 3 else f", {N // 3} sections"
    fig.suptitle(f"SoftArmPlant FMU, open loop (fmpy, 1 ms steps{arm})")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def run(args) -> int:
    """``softarm openloop``; exit 2 with one line for an unwritable ``--out``."""
    try:
        out = check_folder(args.out)
    except OutputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    model = family_name("SoftArmPlant", args.sections)
    fmu_dir = fmu_folder(args.fmus, [model], quiet=args.quiet, sections=(args.sections,))
    names = columns(args.sections)
    every = max(1, math.ceil((steps(args.stop) + 1) / PLOT_ROWS))
    drawn = []

    def write(f):  # streamed: the CSV holds every row, memory the figure's thinned ones
        writer = csv.writer(f)
        writer.writerow(names)
        for k, row in enumerate(rows(fmu_dir, stop=args.stop, step=STEP,
                                     sections=args.sections)):
            writer.writerow(row)
            if k % every == 0:
                drawn.append(row)

    write_atomic(out / "openloop.csv", write)
    plot(names, np.array(drawn), out / "openloop.png")
    print(f"wrote {out / 'openloop.csv'} and {out / 'openloop.png'}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out", help="output folder (default: out)")
    cliargs.add_fmus(parser, "SoftArmPlant.fmu (SoftArmPlant_<N>s.fmu with --sections N)")
    cliargs.add_sections(parser)
    parser.add_argument("--stop", type=cliargs.positive, default=2.0, help="stop time, s")
