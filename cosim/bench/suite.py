"""Benchmarks (figures, never assertions): ``softarm bench [--json] [--quick] [--scaling] [--jit]``.

Each figure is the median over repeated timing runs, taken side by side in one process:
    rhs_us                    the plant right-hand side: M, C qd, G, Bouc-Wen, the solve for qdd
    plant_step_us             one fmi2DoStep of 1 ms of the plant FMU through fmpy, at the
                              defaults (ROS34PW2 under error control), on a moving arm
    plant_step_fixed_us       the same with method = 2 (ROS2 in fixed 1 ms substeps, the
                              defaults before the error control), timed beside it
    plant_step_cost_ratio     plant_step_us / plant_step_fixed_us
    plant_steps_per_interval  internal steps (accepted, rejected) per 1 ms doStep in that run
    plant_step_direct_us      the same do_step calling the SoftArmPlant class directly
    fmi_overhead_ratio        plant_step_us / plant_step_direct_us
    plant_exchange_us         a master's whole step: setReal tau, doStep, getReal 12 outputs
    plant_exchange_direct_us  the same three calls on the class directly
with ``--jit``, the figures of ``cosim.bench.jit`` (the plant step compiled by numba),
with ``--sections N ...`` those of ``cosim.bench.sections`` (arms of several sections),
and the co-simulation figures of ``cosim.bench.fmi_cost`` (study 4's heaviest loop, its FMI
floor, its in-process twin, the solve_ivp peer, peak memory). ``--scaling`` adds the wall
time against simulated time and against the communication step, as a table and a PNG.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from fmpy.fmi2 import fmi2Real, fmi2ValueReference

from cosim import cliargs
from cosim.runtime.build import slave_class
from cosim.runtime.fmu import FmuInstance
from cosim.runtime.fmudir import fmu_folder, project_models
from softarm.integrator import METHOD_ROS2
from softarm.plant import SoftArmModel

TAU = [40.0, 5.0, 3.0]


def median_us(fn, calls: int, repeats: int) -> float:
    """Median over ``repeats`` timing runs of the mean time of one ``fn()`` call, us."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(samples)


def bench_plant(fmu_dir: Path, calls: int = 2000, repeats: int = 7) -> dict:
    """The plant figures. A "step" is one fmi2DoStep of 1 ms; an "exchange" is what the
    master does per step: set tau, doStep, get the 12 outputs (through fmpy with the
    master's preallocated ctypes buffers, or calling the class's methods directly)."""
    model = SoftArmModel()
    x = model.initial_state()
    rhs_us = median_us(lambda: model.derivative(x, TAU), calls, repeats)

    slave = slave_class("SoftArmPlant")(instance_name="bench")
    slave.enter_initialization_mode()  # the FMI calling sequence, which the class enforces
    slave.exit_initialization_mode()
    refs_in = [v.value_reference for v in slave.vars.values() if v.name.startswith("tau[")]
    refs_out = [v.value_reference for v in slave.vars.values()
                if v.causality.name == "output"]
    clock = {"t": 0.0, "k": 0}

    def direct_step():
        if clock["k"] % 10 == 0:  # as _FmpyPlant.step
            slave.set_real(refs_in, moving_tau(clock["t"]))
        slave.do_step(clock["t"], 1e-3)
        clock["t"] += 1e-3
        clock["k"] += 1

    def direct_exchange():
        slave.set_real(refs_in, moving_tau(clock["t"]))
        slave.do_step(clock["t"], 1e-3)
        clock["t"] += 1e-3
        slave.get_real(refs_out)

    direct_step_us = median_us(direct_step, calls, repeats)
    direct_exchange_us = median_us(direct_exchange, calls, repeats)

    default, fixed = (_FmpyPlant(fmu_dir / "SoftArmPlant.fmu", {}),
                      _FmpyPlant(fmu_dir / "SoftArmPlant.fmu", {"method": METHOD_ROS2}))
    step_us, fixed_us = [], []
    for _ in range(repeats):  # interleaved: both see the same machine
        step_us.append(median_us(default.step, calls, 1))
        fixed_us.append(median_us(fixed.step, calls, 1))
    step, fixed_step = statistics.median(step_us), statistics.median(fixed_us)
    steps_per_interval = default.steps_per_interval()
    exchange_us = median_us(default.exchange, calls, repeats)
    default.close()
    fixed.close()
    return {"rhs_us": rhs_us, "plant_step_us": step, "plant_step_fixed_us": fixed_step,
            "plant_step_cost_ratio": step / fixed_step,
            "plant_steps_per_interval": steps_per_interval,
            "plant_step_direct_us": direct_step_us,
            "fmi_overhead_ratio": step / direct_step_us,
            "plant_exchange_us": exchange_us, "plant_exchange_direct_us": direct_exchange_us}


def moving_tau(t: float) -> list[float]:
    """The benchmark's actuator forces (N): TAU plus a 2 Hz swing, so that the arm keeps
    moving and the error control keeps working (a constant force would settle)."""
    swing = 10.0 * math.sin(4 * math.pi * t)
    return [TAU[0] + swing, TAU[1] + 0.5 * swing, TAU[2] - 0.3 * swing]


class _FmpyPlant:
    """The plant FMU through fmpy with the master's preallocated ctypes buffers."""

    def __init__(self, path: Path, parameters: dict) -> None:
        self.inst = FmuInstance(path, "bench", logging=False)
        fmu = self.fmu = self.inst.fmu
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        self.inst.set(parameters)
        fmu.exitInitializationMode()
        self.tau_refs = (fmi2ValueReference * 3)(*self.inst.refs(["tau[1]", "tau[2]",
                                                                   "tau[3]"]))
        outputs = [v.name for v in self.inst.description.modelVariables
                   if v.causality == "output"]
        self.out_refs = (fmi2ValueReference * len(outputs))(*self.inst.refs(outputs))
        self.out_values = (fmi2Real * len(outputs))()
        self.t, self.steps = 0.0, 0

    def step(self) -> None:
        fmu = self.fmu
        if self.steps % 10 == 0:  # forces change every 10 ms, as a slow controller's would
            fmu.fmi2SetReal(fmu.component, self.tau_refs, 3, (fmi2Real * 3)(*moving_tau(self.t)))
        fmu.fmi2DoStep(fmu.component, self.t, 1e-3, 1)
        self.t += 1e-3
        self.steps += 1

    def exchange(self) -> None:
        fmu = self.fmu
        fmu.fmi2SetReal(fmu.component, self.tau_refs, 3, (fmi2Real * 3)(*moving_tau(self.t)))
        fmu.fmi2DoStep(fmu.component, self.t, 1e-3, 1)
        self.t += 1e-3
        fmu.fmi2GetReal(fmu.component, self.out_refs, len(self.out_refs), self.out_values)

    def steps_per_interval(self) -> float:
        """Internal steps per doStep so far, from a state-free replay of this run on the
        class (the FMU's counters are not FMI variables)."""
        slave = slave_class("SoftArmPlant")(instance_name="count")
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()  # the FMI calling sequence, which the class enforces
        slave.exit_initialization_mode()
        refs = [v.value_reference for v in slave.vars.values() if v.name.startswith("tau[")]
        for k in range(self.steps):
            if k % 10 == 0:
                slave.set_real(refs, moving_tau(k * 1e-3))
            slave.do_step(k * 1e-3, 1e-3)
        return (slave.steps_accepted + slave.steps_rejected) / max(1, self.steps)

    def close(self) -> None:
        self.inst.close()


def machine() -> str:
    import os

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, numpy {np.__version__}")


def run(args) -> int:
    from cosim.bench.fmi_cost import bench_cosim, plot_scaling, scaling
    from cosim.bench.jit import bench_jit, numba_available

    if args.jit and not numba_available():  # before anything is measured
        print("softarm bench --jit: numba is not installed; install the jit extra: "
              "python3 -m pip install -e '.[jit]'", file=sys.stderr)
        return 2
    families = sorted(set(args.sections or ()) - {1})
    needed = [m for n in (1, *families) for m in project_models(n)]
    fmu_dir = fmu_folder(args.fmus, needed, quiet=args.quiet, sections=(1, *families))
    figures = bench_plant(fmu_dir, calls=args.calls, repeats=args.repeats)
    if args.jit:
        figures |= bench_jit(calls=args.calls, repeats=args.repeats)
    stop = 2.0 if args.quick else 10.0
    figures |= bench_cosim(fmu_dir, stop=stop, repeats=1 if args.quick else 5,
                           peer_horizon=0.2 if args.quick else 1.0)
    if args.sections:
        from cosim.bench.sections import kernel_figures, study4_figures

        figures |= kernel_figures(repeats=1 if args.quick else 5)
        # one section through today's FMUs: serial and threaded, beside study4_rtf (its
        # profile replays the chain model, which is not those FMUs' code)
        figures |= study4_figures(fmu_dir, 1, stop=stop, repeats=1 if args.quick else 3,
                                  profile=False)
        for n in families:
            figures |= study4_figures(fmu_dir, n, stop=stop, repeats=1 if args.quick else 3,
                                      replay_stop=0.5 if args.quick else 2.0)
    extra = {}
    if args.scaling:
        extra = scaling(fmu_dir)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        extra["png"] = str(plot_scaling(extra, out / "bench_scaling.png"))
    if args.json:
        print(json.dumps({**figures, **extra, "machine": machine()}, indent=2))
        return 0
    print(f"machine: {machine()}")
    print(f"{'figure':<34}{'value':>14}")
    for key, value in figures.items():
        text = ("-" if value is None else value if isinstance(value, str)
                else f"{value:>14.4g}")
        print(f"{key:<34}{text:>14}")
    if extra:
        print("\nwall time (s) against simulated time, 1 ms step:")
        for T, w in extra["wall_s_by_simulated_s"].items():
            print(f"  {T:6.1f} s simulated  {w:8.2f} s wall  ({w / T:.3f} s per s)")
        print("wall time per simulated second against the communication step (1 s runs):")
        for h, w in extra["wall_s_per_simulated_s_by_step"].items():
            print(f"  {1e3 * h:6.2f} ms  {w:8.2f} s")
        print(f"plot: {extra['png']}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    cliargs.add_fmus(parser, "every project FMU")
    parser.add_argument("--calls", type=cliargs.count, default=2000,
                        help="calls per timing run")
    parser.add_argument("--repeats", type=cliargs.count, default=7,
                        help="timing runs (median taken)")
    parser.add_argument("--quick", action="store_true",
                        help="2 s co-simulations and one repeat (a rough look)")
    parser.add_argument("--scaling", action="store_true",
                        help="also time the loop against simulated time and the step")
    parser.add_argument("--out", default="out", help="folder for the scaling PNG")
    parser.add_argument("--sections", type=cliargs.sections, nargs="+", metavar="N",
                        help="also the figures of arms of N sections (cosim.bench.sections): "
                             "study 4's loop for each N > 1 and the n-section kernels' costs "
                             "for n = 1 .. 4")
    parser.add_argument("--jit", action="store_true",
                        help="also time the plant step compiled by numba (the jit extra), "
                             "checked against the model")
