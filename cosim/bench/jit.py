"""What a JIT would buy: the plant's ROS2 step compiled by numba, against the Python model.

``softarm bench --jit`` (needs the ``jit`` extra: numba). Issue #6 asks, where a speed target
cannot be met with the core dependencies, for the dependency that would meet it *with its
measured gain*. This module measures it on the hottest kernel of the loop, the plant step
(which is also #2's ``plant_step`` target):

    jit_rhs_us            the right-hand side (M, C qd, G, Bouc-Wen, qdd) compiled, called
                          from Python (numba's dispatch included)
    jit_plant_step_us     one 1 ms ROS2 step of the plant compiled, called from Python
    jit_rhs_gain          rhs_us (Python model) / jit_rhs_us, measured side by side
    jit_plant_step_gain   SoftArmModel._ros2_step / jit_plant_step_us, side by side
    jit_compile_s         time to get the kernels in this process: a load from the per-user
                          cache once compiled (softarm.kernels), the compile the first time
    jit_max_rel_error     largest difference of the compiled steps from
                          ``SoftArmModel._ros2_step`` over a 1 s trajectory of 1 ms steps,
                          each state component relative to its range over the trajectory
                          (the benchmark refuses to report a gain above 1e-12)

The kernels are the FMUs' own (``softarm.kernels``: the plant's formulas in numba's subset,
``kernel_code.py``), checked against the model on every run and in
``tests/test_bench_tools.py``; ``ros2_step`` is ``plant_advance`` over one step with the
method set to ROS2, called through a small Python wrapper.
"""

from __future__ import annotations

import time

import numpy as np

from cosim.bench.suite import TAU, median_us
from softarm.kernels import K_OFFSET, model_constants, plant_rhs_and_ros2_step
from softarm.plant import SoftArmModel

# The kernels live with the model (softarm.kernels, kernel_code.py), compiled and cached
# there; this module only times them.
_K = K_OFFSET
constants = model_constants


def compiled_kernels():
    """(derivative, ros2_step) compiled by numba; ImportError without numba."""
    return plant_rhs_and_ros2_step()


def _inputs(model: SoftArmModel, tau):
    """(constants, series, tau as floats, tau as an array, initial state) of the kernels."""
    tau_list = [float(t) for t in tau]
    return (constants(model), model.dynamics._series, tau_list, np.array(tau_list),
            model.initial_state())


def departure(ros2_step, model: SoftArmModel, tau=TAU, steps: int = 1000,
              h: float = 1e-3) -> float:
    """Largest difference of ``ros2_step``'s trajectory from ``model._ros2_step``'s over
    ``steps`` steps of h from the model's initial state, each state component relative to
    its range over the trajectory (velocities and hysteresis forces cross zero)."""
    c, series, tau_list, tau_array, y0 = _inputs(model, tau)
    y_py, y_jit, py_rows, jit_rows = y0.tolist(), y0.copy(), [], []
    for _ in range(steps):
        y_py = model._ros2_step(y_py, tau_list, h)
        y_jit = ros2_step(y_jit, tau_array, h, c, series)
        py_rows.append(y_py)
        jit_rows.append(y_jit)
    py_rows, jit_rows = np.array(py_rows), np.array(jit_rows)
    scale = np.abs(py_rows).max(axis=0)
    scale[scale == 0] = 1.0  # hysteresis off: h stays 0 in both
    return float((np.abs(jit_rows - py_rows).max(axis=0) / scale).max())


def bench_jit(calls: int = 2000, repeats: int = 7, tau=TAU) -> dict:
    """The JIT figures (module doc). Raises ImportError without numba and RuntimeError when
    the compiled step departs from the model by more than 1e-12."""
    import numba

    model = SoftArmModel()
    c, series, tau_list, tau_array, y0 = _inputs(model, tau)
    start = time.perf_counter()
    derivative, ros2_step = compiled_kernels()
    ros2_step(y0, tau_array, 1e-3, c, series)
    derivative(y0, tau_array, c, series, np.empty((3, 3)))
    compile_s = time.perf_counter() - start
    worst = departure(ros2_step, model, tau)
    if not worst <= 1e-12:
        raise RuntimeError(f"the compiled plant step departs from SoftArmModel by {worst:.3g} "
                           "relative: its gain would not be the model's")

    x_list = y0.tolist()
    mass = np.empty((3, 3))
    rhs_py = median_us(lambda: model._derivative(x_list, tau_list), calls, repeats)
    rhs_jit = median_us(lambda: derivative(y0, tau_array, c, series, mass), calls, repeats)
    step_py = median_us(lambda: model._ros2_step(x_list, tau_list, 1e-3), calls, repeats)
    step_jit = median_us(lambda: ros2_step(y0, tau_array, 1e-3, c, series), calls, repeats)
    return {
        "jit_numba_version": numba.__version__,
        "jit_rhs_us": rhs_jit,
        "jit_rhs_gain": rhs_py / rhs_jit,
        "jit_plant_step_us": step_jit,
        "jit_plant_step_python_us": step_py,
        "jit_plant_step_gain": step_py / step_jit,
        "jit_compile_s": compile_s,
        "jit_max_rel_error": worst,
    }


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True
