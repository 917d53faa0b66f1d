"""Benchmarks (figures, never assertions): ``softarm bench [--json]``.

Each figure is the median over repeated timing runs, taken side by side in one process:
    rhs_us                the plant right-hand side: M, C qd, G, Bouc-Wen and the solve for qdd
    plant_step_direct_us  one 1 ms plant step calling the SoftArmPlant class directly
    plant_step_us         the same step through fmpy (setReal tau + doStep + getReal outputs)
    fmi_overhead_ratio    plant_step_us / plant_step_direct_us
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from softarm.plant import SoftArmModel

from .build import ensure_built, project_root
from .fmu import FmuInstance

TAU = [40.0, 5.0, 3.0]


def _median_us(fn, calls: int, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(samples)


def _plant_class():
    path = project_root() / "components" / "fmus" / "SoftArmPlant.py"
    spec = importlib.util.spec_from_file_location("_bench_SoftArmPlant", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SoftArmPlant


def bench_plant(fmu_dir: Path, calls: int = 2000, repeats: int = 7) -> dict:
    model = SoftArmModel()
    x = model.initial_state()
    rhs_us = _median_us(lambda: model.derivative(x, TAU), calls, repeats)

    slave = _plant_class()(instance_name="bench")
    slave.exit_initialization_mode()
    refs_in = [slave.vars[vr].value_reference for vr in slave.vars
               if slave.vars[vr].name.startswith("tau[")]
    refs_out = [slave.vars[vr].value_reference for vr in slave.vars
                if slave.vars[vr].causality.name == "output"]
    clock = {"t": 0.0}

    def direct():
        slave.set_real(refs_in, TAU)
        slave.do_step(clock["t"], 1e-3)
        clock["t"] += 1e-3
        slave.get_real(refs_out)

    direct_us = _median_us(direct, calls, repeats)

    inst = FmuInstance(fmu_dir / "SoftArmPlant.fmu", "bench", logging=False)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    tau_refs = inst.refs(["tau[1]", "tau[2]", "tau[3]"])
    out_refs = inst.refs([v.name for v in inst.description.modelVariables
                          if v.causality == "output"])
    fclock = {"t": 0.0}

    def through_fmpy():
        inst.fmu.setReal(tau_refs, TAU)
        inst.fmu.doStep(fclock["t"], 1e-3)
        fclock["t"] += 1e-3
        inst.fmu.getReal(out_refs)

    fmpy_us = _median_us(through_fmpy, calls, repeats)
    inst.close()
    return {"rhs_us": rhs_us, "plant_step_direct_us": direct_us, "plant_step_us": fmpy_us,
            "fmi_overhead_ratio": fmpy_us / direct_us}


def machine() -> str:
    import os

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, numpy {np.__version__}")


def run(args) -> int:
    fmu_dir = ensure_built(Path(args.fmus))
    figures = bench_plant(fmu_dir, calls=args.calls, repeats=args.repeats)
    if args.json:
        print(json.dumps({**figures, "machine": machine()}, indent=2))
    else:
        print(f"machine: {machine()}")
        print(f"{'figure':<24}{'value':>12}")
        for key, value in figures.items():
            print(f"{key:<24}{value:>12.2f}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--fmus", default="fmus", help="folder of the FMUs (rebuilt if stale)")
    parser.add_argument("--calls", type=int, default=2000, help="calls per timing run")
    parser.add_argument("--repeats", type=int, default=7, help="timing runs (median taken)")
