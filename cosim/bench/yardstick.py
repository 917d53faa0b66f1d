"""The yardstick of ``softarm bench``: study 4's heaviest loop compiled whole, in process.

The same loop as the co-simulation (``cosim.bench.fmi_cost.HEAVIEST``: trajectory, adaptive
passivity with sigma modification, plant, sensor, high-gain observer), each block advanced by
the FMUs' own numba kernels (``softarm.kernels``) with the arguments the FMU classes build
from the study's parameters, and the exchange of the feedthrough ordering, inside one
``numba.njit`` loop: no FMI, no Python per step. It is what the physics costs once nothing
else does, the limit that ``cosim_over_yardstick`` compares the co-simulation with.

Per communication point t_k (the master's feedthrough plan for this loop): the reference
q_d, qd_d, qdd_d (trajectory); y = q + noise_k (sensor, the generator's draws precomputed);
tau from the observer's estimates (controller); then every block steps from t_k over h with
those values held: plant, observer (y, tau, the plant's h), adaptation (theta_hat).
``tests/test_bench_tools.py`` checks that it reproduces the co-simulation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.bench.fmi_cost import in_process_slave
from cosim.studies import scenarios

#: the loop it compiles (the co-simulation benchmark's heaviest)
STUDY, CONTROLLER = 4, "adaptive_sigma"


class YardstickError(RuntimeError):
    """The kernels declined a call the yardstick cannot hand to the reference."""


@dataclass
class LoopArguments:
    """Everything the compiled loop takes, built by the FMU classes themselves."""

    kernels: object
    step: float
    plant: tuple  # (state, (max_step, method, c, series, tab), (rtol, atol, h_next))
    observer: tuple  # (state, inputs, (max_step, method, c, series, tab), (rtol, atol, h_next))
    controller: tuple  # (theta, force_gains, bounds, constants, series, adapt_gains,
    #                    decay, gain, leak)
    trajectory: tuple  # (path, arm, atanc_series)
    noise_std: np.ndarray
    seed: int


def _slaves(system, fmu_dir: Path) -> dict:
    """The system's FMU classes, instantiated in process with its parameter values and
    initialised (the FMI calling sequence), by component name."""
    slaves = {}
    for comp in system.components:
        slave, _, _ = in_process_slave(comp, system.fmu_path(comp, fmu_dir))
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        slaves[comp.name] = slave
    return slaves


def loop_arguments(fmu_dir: Path, step: float = 1e-3) -> LoopArguments:
    """The compiled loop's arguments for study 4's heaviest loop at ``step`` (s); ImportError
    when the FMUs' classes run uncompiled here (no numba)."""
    system = scenarios.system(STUDY, CONTROLLER, step=step)
    slaves = _slaves(system, fmu_dir)
    plant, obs = slaves["plant"].model, slaves["observer"].observer
    law, path = slaves["controller"].controller, slaves["trajectory"].evaluator
    if plant.kernels is None:
        raise ImportError("the FMUs run uncompiled here (numba is not importable)")
    _, decay, gain = law._leak_factors(step)
    sensor = slaves["sensor"]
    return LoopArguments(
        kernels=plant.kernels, step=step,
        plant=(slaves["plant"]._x.copy(), plant._args,
               np.array([plant.rtol, plant.atol, slaves["plant"]._h_next])),
        observer=(obs.x_hat.copy(), obs._inputs.copy(), obs._args,
                  np.array([obs.rtol, obs.atol, obs.h_next])),
        controller=(law.theta_hat.copy(), law._force_gains, law._bounds, law._constants,
                    law._series, law._adapt_gains, decay, gain, law._leak_cache[4]),
        trajectory=(path._path, path._arm, path._atanc),
        noise_std=np.array(sensor.noise_std, dtype=float), seed=int(sensor.seed))


def noise(std: np.ndarray, seed: int, samples: int) -> np.ndarray:
    """The sensor's draws, (samples, 3): the sample held over step k is row k."""
    from softarm.sensor import NoisySensor

    sensor = NoisySensor(std, seed)
    rows = np.empty((samples, 3))
    for k in range(samples):
        rows[k] = sensor.noise
        sensor.advance()
    return rows


def _compile(kernels):
    """The loop as one numba function over the kernels (compiled at its first call)."""
    import numba

    plant_advance, observer_advance = kernels.plant_advance, kernels.observer_advance
    passivity_force, adaptive_advance = kernels.passivity_force, kernels.adaptive_advance
    tip_reference = kernels.tip_reference

    @numba.njit(cache=False)
    def loop(steps, h, x, p_args, p_tol, xo, o_in, o_args, o_tol, theta, f_gains, bounds,
             c_ctrl, series_ctrl, a_gains, decay, gain, leak, path, arm, atanc, noise_rows,
             record):
        p_max, p_method, p_c, p_series, p_tab = p_args
        o_max, o_method, o_c, o_series, o_tab = o_args
        ref, tau = np.empty(12), np.empty(3)
        q_hat, qd_hat, stats = np.empty(3), np.empty(3), np.empty(3)
        p_next, o_next = p_tol[2], o_tol[2]
        for k in range(steps):
            t = k * h
            if tip_reference(t, path, arm, atanc, ref) != 0:
                return k
            q_d, qd_d, qdd_d = ref[0:3].copy(), ref[3:6].copy(), ref[6:9].copy()
            q_hat[:] = xo[0:3]
            qd_hat[:] = xo[3:6]
            if passivity_force(q_d, qd_d, qdd_d, q_hat, qd_hat, theta, f_gains, bounds,
                               c_ctrl, series_ctrl, tau) != 0:
                return k
            for i in range(3):
                o_in[i] = x[i] + noise_rows[k, i]  # the sensor's y at t_k
                o_in[3 + i] = tau[i]
                o_in[6 + i] = x[6 + i]  # the plant's h at t_k
                record[k, i] = x[i]
            if plant_advance(x, tau, h, p_next, p_tol[0], p_tol[1], p_max, p_method, p_c,
                             p_series, p_tab, stats) != 0:
                return k
            p_next = stats[0]
            if observer_advance(xo, o_in, h, o_next, o_tol[0], o_tol[1], o_max, o_method,
                                o_c, o_series, o_tab, stats) != 0:
                return k
            o_next = stats[0]
            adaptive_advance(theta, q_d, qd_d, q_hat, qd_hat, a_gains, decay, gain, leak)
        return steps

    return loop


def run(args: LoopArguments, stop: float) -> tuple[np.ndarray, float]:
    """(the plant's q at t_0 .. t_{n-1}, (n, 3); thread CPU time of the loop, s) over
    ``stop`` s; the first call compiles (not timed)."""
    steps = int(round(stop / args.step))
    loop = _compile(args.kernels)
    x, p_args, p_tol = args.plant
    xo, o_in, o_args, o_tol = args.observer
    rows = noise(args.noise_std, args.seed, steps)
    record = np.empty((steps, 3))

    def once(n):
        return loop(n, args.step, x.copy(), p_args, p_tol, xo.copy(), o_in.copy(), o_args,
                    o_tol, args.controller[0].copy(),
                    *args.controller[1:], *args.trajectory, rows, record)

    once(1)  # compile
    start = time.thread_time()
    done = once(steps)
    elapsed = time.thread_time() - start
    if done != steps:
        raise YardstickError(f"the kernels declined a call at step {done} (t = "
                             f"{done * args.step:g} s)")
    return record, elapsed


def loop_us_per_step(stop: float, fmu_dir: Path | None = None) -> float:
    """Thread CPU time per communication step (us) of the compiled loop over ``stop`` s."""
    from cosim.runtime.fmudir import fmu_folder

    args = loop_arguments(fmu_folder(fmu_dir, quiet=True) if fmu_dir is None else fmu_dir)
    _, elapsed = run(args, stop)
    return elapsed / round(stop / args.step) * 1e6


__all__ = ["loop_arguments", "run", "loop_us_per_step", "noise", "YardstickError"]
