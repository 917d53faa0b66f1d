"""Benchmark figures of arms of several sections (``softarm bench --sections N ...``; #19).

    plant_rhs_us_<n>s            one plant right-hand side of the n-section model (the chain
                                 kernels: M, C qd + G, Bouc-Wen, the solve), n = 1 .. 4, CPU
    plant_rhs_us_special         the same of the one-section special code (kernel_code)
    plant_step_us_<n>s           one 1 ms plant step (ROS34PW2 at the defaults) of the
                                 n-section model on a moving arm, CPU, and its tries per step
    plant_step_us_special        the same of the one-section special code
    general_over_special_*_1s    the general code at n = 1 over the special code
    study4_rtf_<N>s              study 4's heaviest loop (adaptive + sigma, observer, noisy
                                 sensor; five FMUs, 10 s at 1 ms) for N sections through the
                                 FMUs and the master, instantiation included, wall (as
                                 study4_rtf); with its CPU figures and, from a replay of the
                                 plant and the observer alone on the loop's recorded inputs,
                                 where a step goes: each block's CPU us per 1 ms step and its
                                 integrator tries per step (N = 1: today's FMUs, without
                                 the replay, which is of the chain model)
    study4_rtf_<N>s_threads2     the same loop with the master's steps on two threads
                                 (``Master(threads=2)``, bit-identical rows, checked), runs
                                 interleaved with the serial ones; its CPU figures count
                                 both threads; study4_lanes_<N>s_threads2 the lanes formed

The kernel figures are CPU time (``time.thread_time``) of compiled loops, medians over
``repeats``; quote ratios from one run.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from cosim.runtime.master import FEEDTHROUGH, Master
from cosim.studies import scenarios
from softarm import kernels
from softarm.parameters import ArmParameters
from softarm.plant import SectionedArmModel, SoftArmModel
from softarm.sections import SectionedArm

HEAVIEST = (4, "adaptive_sigma")
THREADS = 2  # the threaded runs' (``Master(threads=...)``): the machine's two cores
KERNEL_SECTIONS = (1, 2, 3, 4)


def _cpu_median(fn, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.thread_time()
        fn()
        samples.append(time.thread_time() - start)
    return statistics.median(samples)


def _moving_tau(t: float, actuators: int) -> np.ndarray:
    """Forces that keep the arm moving (N): the one-section bench's, per section."""
    phase = np.arange(actuators) * 2.1
    return 40.0 + 30.0 * np.sin(20.0 * t + phase)


def kernel_figures(repeats: int = 5, reps: int = 20000, steps: int = 400) -> dict:
    """plant_rhs_us_<n>s, plant_step_us_<n>s (and tries) for n = 1 .. 4 and the special
    code's; the kernels compiled (ImportError without numba)."""
    module, why = kernels.load()
    if module is None:
        raise ImportError(why)
    figures: dict = {}

    def time_model(model, x0, actuators, label):
        x = np.array(x0, float)
        tau = np.ascontiguousarray(_moving_tau(0.0, actuators))
        rhs_kind = module.CHAIN_PLANT if isinstance(model, SectionedArmModel) else module.PLANT
        max_step, method, c, series, tab = model._args
        module.rhs_loop(rhs_kind, x, tau, c, series, 10)
        rhs = _cpu_median(lambda: module.rhs_loop(rhs_kind, x, tau, c, series, reps),
                          repeats) / reps
        counts = [0, 0]

        def run_steps():
            y, h_next = np.array(x0, float), 1e-3
            for k in range(steps):
                h_next, a, r = model.advance_array(y, _moving_tau(k * 1e-3, actuators), 1e-3,
                                                   h_next)
                counts[0] += a
                counts[1] += r

        run_steps()
        counts[:] = [0, 0]
        step = _cpu_median(run_steps, repeats) / steps
        figures[f"plant_rhs_us_{label}"] = rhs * 1e6
        figures[f"plant_step_us_{label}"] = step * 1e6
        figures[f"plant_tries_per_step_{label}"] = (counts[0] + counts[1]) / (steps * repeats)

    special = SoftArmModel(ArmParameters(), kernels=module)
    x = special.initial_state()
    x[3:6] = 0.05
    time_model(special, x, 3, "special")
    for n in KERNEL_SECTIONS:
        model = SectionedArmModel(SectionedArm.uniform(n), kernels=module)
        x = model.initial_state()
        x[3 * n:6 * n] = 0.05
        time_model(model, x, 3 * n, f"{n}s")
    for kind in ("rhs", "step"):
        figures[f"general_over_special_{kind}_1s"] = (
            figures[f"plant_{kind}_us_1s"] / figures[f"plant_{kind}_us_special"])
    return figures


def study4_figures(fmu_dir: Path, sections: int, stop: float = 10.0, repeats: int = 3,
                   replay_stop: float = 2.0, profile: bool = True) -> dict:
    """study4_rtf_<N>s, serial and on two threads, their CPU figures and (``profile``) the
    per-block figures (module doc)."""
    system = scenarios.system(*HEAVIEST, sections=sections)
    system.stop_time = stop
    steps = int(round(stop / system.step))
    runs: dict[int, list] = {1: [], THREADS: []}
    for _ in range(repeats):  # interleaved, so that a noisy moment hits both alike
        for threads, done in runs.items():
            done.append(Master(system, fmu_dir, ordering=FEEDTHROUGH, progress=False,
                               logging=False, threads=threads).run())
    if not np.array_equal(runs[1][0].data, runs[THREADS][0].data):
        raise RuntimeError(f"threads = {THREADS} departs from the serial run: a bug")
    label = f"{sections}s"
    figures = {}
    for threads, done in runs.items():
        wall = statistics.median(r.wall_time for r in done)
        cpu = statistics.median(r.loop_cpu_time for r in done)
        key = label if threads == 1 else f"{label}_threads{threads}"
        figures |= {f"study4_rtf_{key}": stop / wall, f"study4_wall_s_{key}": wall,
                    f"study4_cpu_us_per_step_{key}": cpu / steps * 1e6,
                    f"study4_cpu_rtf_{key}": stop / cpu}
    figures[f"study4_lanes_{label}_threads{THREADS}"] = " | ".join(
        ",".join(lane) for lane in runs[THREADS][-1].lanes)
    return figures | (block_profile(fmu_dir, sections, replay_stop) if profile else {})


def block_profile(fmu_dir: Path, sections: int, stop: float) -> dict:
    """Where a 1 ms step of study 4's loop goes: the plant and the observer replayed alone
    on the inputs they received in the loop (the same calls the FMUs got: the replay gives
    the FMU's own state, checked), CPU us per step and integrator tries per step."""
    from softarm.observer import SectionedObserver, gains_from_eps

    module, _ = kernels.load()
    system = scenarios.system(*HEAVIEST, sections=sections)
    result = Master(system, fmu_dir, progress=False, logging=False).run(stop_time=stop)
    N = 3 * sections
    tau, y, h = (result.signal(i, v, N) for i, v in (("controller", "tau"), ("sensor", "y"),
                                                      ("plant", "h")))
    q_fmu = result.signal("plant", "q", N)
    plant = SectionedArmModel(SectionedArm.uniform(sections), kernels=module)
    x = plant.initial_state()
    nominal = SectionedArm.uniform(sections, K=scenarios.UNCERTAIN_K, D=scenarios.UNCERTAIN_D,
                                   hysteresis=False)
    observer = SectionedObserver(nominal, *gains_from_eps(scenarios.OBSERVER_EPS), q0=x[:N],
                                 kernels=module)
    steps = len(tau) - 1
    tries = [0, 0]
    start = time.thread_time()
    h_next = 1e-3
    for k in range(steps):
        h_next, a, r = plant.advance_array(x, tau[k], 1e-3, h_next)
        tries[0] += a
        tries[1] += r
    plant_cpu = time.thread_time() - start
    if np.abs(x[:N] - q_fmu[-1]).max() != 0.0:
        raise RuntimeError("the plant's replay departs from its FMU's run: the profile "
                           "would not be the loop's")
    start = time.thread_time()
    for k in range(steps):
        observer.advance(y[k], tau[k], 1e-3, h[k])
    observer_cpu = time.thread_time() - start
    label = f"{sections}s"
    return {
        f"study4_plant_cpu_us_per_step_{label}": plant_cpu / steps * 1e6,
        f"study4_plant_tries_per_step_{label}": (tries[0] + tries[1]) / steps,
        f"study4_plant_rejected_per_step_{label}": tries[1] / steps,
        f"study4_observer_cpu_us_per_step_{label}": observer_cpu / steps * 1e6,
        f"study4_observer_tries_per_step_{label}": (
            observer.steps_accepted + observer.steps_rejected) / steps,
        f"study4_observer_rejected_per_step_{label}": observer.steps_rejected / steps,
    }


__all__ = ["kernel_figures", "study4_figures", "block_profile", "KERNEL_SECTIONS"]
