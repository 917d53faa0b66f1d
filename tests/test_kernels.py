"""The compiled kernels (softarm.kernels, issue #13) against the pure-Python reference.

Every FMU that has kernels (plant, observer, PD+FL, passivity, adaptive, trajectory) is
replayed through fmpy twice, compiled and with the kernels disabled (``SOFTARM_NO_NUMBA=1``,
the reference model), on the inputs it received in a closed loop of the studies; whole
output trajectories agree to 1e-12 relative (max over time of each signal, relative to its
range). Closed loops run through the master agree as well, except where the loop itself
amplifies rounding: study 4's adaptive_sigma loop (gamma 1e6) grows any difference of the
last bit about tenfold every 0.1 s after 0.5 s (1e-13 at 0.5 s, 2e-12 at 0.6 s, 2e-10 at
1 s, 2e-6 at 2 s, measured), as a change of summation order in the reference would; there,
the replays are the statement about the FMUs. The fallback is shown
in subprocesses where numba cannot be imported (a ``sys.meta_path`` finder in a
sitecustomize), and by the environment variable: the FMUs log once that they run
uncompiled, and their results are those of the compiled kernels. At the model level, the
calls the kernels decline (a bending angle beyond the shape series, a state outside the
model's domain) are the reference's, errors and messages included.
"""

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cosim.runtime.master import Master
from cosim.studies import scenarios
from softarm import kernels
from softarm.controllers import (
    AdaptivePassivityController,
    PassivityController,
    PDFLController,
    Reference,
)
from softarm.integrator import METHOD_ROS2, METHOD_ROS34PW2
from softarm.observer import HighGainObserver
from softarm.parameters import ArmParameters
from softarm.plant import PlantStateError, SoftArmModel
from softarm.trajectory import HOLD, PathEvaluator, TipPath

BOUND = 1e-12
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compiled():
    module, why = kernels.load()
    assert module is not None, f"the kernels do not compile here: {why}"
    return module


def departure(a, b) -> float:
    """max over signals of max_t |a - b| / max_t |a| (a signal that stays 0 uses 1)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape and np.isfinite(a).all() and np.isfinite(b).all()
    scale = np.abs(a).max(axis=0)
    scale[scale == 0] = 1.0
    return float((np.abs(a - b).max(axis=0) / scale).max())


# ------------------------------------------------------------------ through the FMUs
LOOPS = [  # (study, controller, integration settings): every compiled FMU, both methods
    (4, "pdfl_hc", {}),  # the observer with the measured h, PD+FL with compensation
    (1, "passivity", {}),
    (2, "pdfl", {}),  # no hysteresis in the plant
    (3, "adaptive", {"method": METHOD_ROS2}),
]


def run_loop(fmu_dir, number, controller, settings, stop=0.6):
    system = scenarios.with_integration(scenarios.system(number, controller), **settings)
    result = Master(system, fmu_dir=fmu_dir).run(stop_time=stop)
    assert result.error is None, result.error
    return result.columns, result.data


@pytest.mark.parametrize("number, controller, settings", LOOPS)
@pytest.mark.slow
def test_closed_loops_agree_with_the_reference(built_fmus, compiled, monkeypatch, number,
                                               controller, settings):
    columns, fast = run_loop(built_fmus, number, controller, settings)
    monkeypatch.setenv(kernels.DISABLE_ENV, "1")
    ref_columns, reference = run_loop(built_fmus, number, controller, settings)
    assert columns == ref_columns and len(fast) == 601
    worst = departure(reference, fast)
    print(f"study {number} {controller} {settings}: {worst:.3g} relative, "
          f"{len(columns) - 1} signals")
    assert worst <= BOUND


def replay(fmu_dir, system, comp, columns, rows):
    """One component's recorded outputs when fed, step by step, the inputs it got in the
    loop (its sources' recorded outputs at each communication point)."""
    from cosim.runtime.fmu import FmuInstance

    sources = [(c.input, columns.index(f"{c.source}.{c.output}")) for c in system.connections
               if c.target == comp.name]
    outputs = [c.split(".", 1)[1] for c in columns if c.startswith(comp.name + ".")]
    inst = FmuInstance(system.fmu_path(comp, fmu_dir), "replay_" + comp.name)
    try:
        inst.fmu.setupExperiment(startTime=rows[0][0])
        inst.fmu.enterInitializationMode()
        inst.set(comp.parameters | {name: rows[0][i] for name, i in sources})
        inst.fmu.exitInitializationMode()
        out = []
        for k, row in enumerate(rows):
            inst.set({name: row[i] for name, i in sources})
            out.append(inst.get(outputs))
            if k + 1 < len(rows):
                inst.fmu.doStep(row[0], rows[k + 1][0] - row[0])
        return np.array(out)
    finally:
        inst.close()


REPLAYED = {"trajectory", "controller", "plant", "observer"}


@pytest.mark.parametrize("controller", ["adaptive_sigma", "pdfl_hc", "passivity"])
@pytest.mark.slow
def test_every_fmu_replayed_on_study4_inputs_agrees(built_fmus, compiled, monkeypatch,
                                                    controller):
    """Each compiled FMU against the reference on identical inputs: those of study 4's loop
    (1 s; passivity's controller sees study 4's signals too)."""
    system = scenarios.system(4, controller)
    monkeypatch.setenv(kernels.DISABLE_ENV, "1")
    result = Master(system, fmu_dir=built_fmus).run(stop_time=1.0)
    assert result.error is None
    columns, rows = result.columns, result.rows
    for comp in system.components:
        if comp.name not in REPLAYED:
            continue
        monkeypatch.setenv(kernels.DISABLE_ENV, "1")
        reference = replay(built_fmus, system, comp, columns, rows)
        monkeypatch.delenv(kernels.DISABLE_ENV)
        fast = replay(built_fmus, system, comp, columns, rows)
        worst = departure(reference, fast)
        print(f"{controller}: {comp.name} ({comp.fmu}) {worst:.3g} relative over "
              f"{len(rows)} points")
        assert worst <= BOUND, comp.name


# ------------------------------------------------------------------ the fallback
BLOCKER = '''
import sys


class BlockNumba:
    """numba cannot be imported in this process (the FMU's host without numba)."""

    def find_spec(self, name, path=None, target=None):
        if name == "numba" or name.startswith("numba."):
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)")
        return None


sys.meta_path.insert(0, BlockNumba())
'''

SCRIPT = '''
import json, sys
from cosim.runtime.fmu import FmuInstance
from cosim.runtime.master import Master
from cosim.studies import scenarios

fmu_dir, out = sys.argv[1], sys.argv[2]
logs = {}
for name in ("SoftArmPlant", "HighGainObserver", "PDFLController", "PassivityController",
             "AdaptivePassivityController", "TrajectoryGenerator"):
    inst = FmuInstance(f"{fmu_dir}/{name}.fmu", "single_" + name)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    for k in range(3):
        inst.fmu.doStep(k * 1e-3, 1e-3)
    logs[name] = [m for s, m in inst.messages if "running uncompiled" in m]
    inst.close()
result = Master(scenarios.system(4, "pdfl_hc"), fmu_dir=fmu_dir).run(stop_time=0.6)
json.dump({"numba": "numba" in sys.modules, "logs": logs, "columns": result.columns,
           "rows": result.rows, "error": result.error}, open(out, "w"))
'''


def run_host(tmp_path, fmu_dir, name, env_extra, blocker: bool):
    folder = tmp_path / name
    folder.mkdir()
    (folder / "host.py").write_text(textwrap.dedent(SCRIPT))
    path = [str(ROOT), str(ROOT / "components")]
    if blocker:
        (folder / "sitecustomize.py").write_text(BLOCKER)
        path.insert(0, str(folder))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path), **env_extra}
    env.pop(kernels.DISABLE_ENV, None) if kernels.DISABLE_ENV not in env_extra else None
    out = folder / "out.json"
    proc = subprocess.run([sys.executable, str(folder / "host.py"), str(fmu_dir), str(out)],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


@pytest.mark.slow
def test_without_numba_the_fmus_say_so_once_and_agree(built_fmus, compiled, tmp_path):
    blocked = run_host(tmp_path, built_fmus, "blocked", {}, blocker=True)
    disabled = run_host(tmp_path, built_fmus, "disabled", {kernels.DISABLE_ENV: "1"}, False)
    fast = run_host(tmp_path, built_fmus, "compiled", {}, blocker=False)
    assert not blocked["numba"] and fast["numba"]
    for name, lines in blocked["logs"].items():
        assert len(lines) == 1, (name, lines)
        assert lines[0] == (f"{name} 'single_{name}': running uncompiled, the pure-Python "
                            "reference model: numba is not importable (ModuleNotFoundError: "
                            "No module named 'numba' (blocked by the test))")
    for name, lines in disabled["logs"].items():
        assert lines == [f"{name} 'single_{name}': running uncompiled, the pure-Python "
                         f"reference model: {kernels.DISABLE_ENV}=1 is set"]
    assert all(lines == [] for lines in fast["logs"].values())
    for run in (blocked, disabled, fast):
        assert run["error"] is None and len(run["rows"]) == 601
    assert blocked["rows"] == disabled["rows"]  # both are the reference, bit for bit
    worst = departure(blocked["rows"], fast["rows"])
    print(f"study 4 pdfl_hc, 0.6 s, numba blocked vs compiled: {worst:.3g} relative")
    assert 0 < worst <= BOUND


# ------------------------------------------------------------------ the models
def tau_profile(k: int) -> list[float]:
    return [20 + 10 * math.sin(7e-3 * k), 5.0 + 30.0 * (k % 200 > 100), 12.0 + 0.01 * k]


@pytest.mark.parametrize("method", [METHOD_ROS34PW2, METHOD_ROS2])
@pytest.mark.parametrize("hysteresis", [True, False])
def test_plant_kernel_is_the_model(compiled, method, hysteresis):
    params = ArmParameters(hysteresis=hysteresis)
    ref, fast = SoftArmModel(params, method=method), SoftArmModel(params, method=method,
                                                                   kernels=compiled)
    ya = yb = ref.initial_state().tolist()
    ha = hb = math.inf
    rows_a, rows_b = [], []
    for k in range(600):
        a, b = ref.advance_floats(ya, tau_profile(k), 1e-3, ha), fast.advance_floats(
            yb, tau_profile(k), 1e-3, hb)
        assert (a.accepted, a.rejected) == (b.accepted, b.rejected)
        (ya, ha), (yb, hb) = (a.y, a.h_next), (b.y, b.h_next)
        rows_a.append([*ya, ha])
        rows_b.append([*yb, hb])
    rows_a, rows_b = np.array(rows_a), np.array(rows_b)
    print(f"plant: state {departure(rows_a[:, :9], rows_b[:, :9]):.3g}, "
          f"h_next {departure(rows_a[:, 9:], rows_b[:, 9:]):.3g}")
    assert departure(rows_a[:, :9], rows_b[:, :9]) <= BOUND
    # the step-size proposal comes from the error estimate, a difference of nearly equal
    # stage sums: its rounding is relatively larger than the state's, and harmless
    assert departure(rows_a[:, 9:], rows_b[:, 9:]) <= 1e-9


@pytest.mark.parametrize("method", [METHOD_ROS34PW2, METHOD_ROS2])
@pytest.mark.parametrize("use_hysteresis", [True, False])
def test_observer_kernel_is_the_observer(compiled, method, use_hysteresis):
    q0 = SoftArmModel().initial_state()[:3]
    make = [lambda k=k: HighGainObserver(method=method, use_hysteresis=use_hysteresis, q0=q0,
                                         kernels=k) for k in (None, compiled)]
    ref, fast = make[0](), make[1]()
    rows_a, rows_b = [], []
    for k in range(600):
        y = q0 + [1e-3 * math.sin(1e-2 * k), 0.0, 1e-4 * (k % 100 > 50)]
        tau, h = tau_profile(k), [1.0, -2.0, 0.5 * math.cos(3e-3 * k)]
        ref.advance(y, tau, 1e-3, h)
        fast.advance(y, tau, 1e-3, h)
        rows_a.append([*ref.state(), ref.h_next])
        rows_b.append([*fast.state(), fast.h_next])
    assert (ref.steps_accepted, ref.steps_rejected) == (fast.steps_accepted,
                                                        fast.steps_rejected)
    rows_a, rows_b = np.array(rows_a), np.array(rows_b)
    print(f"observer: state {departure(rows_a[:, :6], rows_b[:, :6]):.3g}, "
          f"h_next {departure(rows_a[:, 6:], rows_b[:, 6:]):.3g}")
    assert departure(rows_a[:, :6], rows_b[:, :6]) <= BOUND
    assert departure(rows_a[:, 6:], rows_b[:, 6:]) <= 1e-9  # as in the plant


LAWS = {
    "pdfl": lambda **kw: PDFLController(**kw),
    "pdfl_hc": lambda **kw: PDFLController(hysteresis_compensation=True, **kw),
    "passivity": lambda **kw: PassivityController(**kw),
    "adaptive": lambda **kw: AdaptivePassivityController(**kw),
    "adaptive_sigma": lambda **kw: AdaptivePassivityController(sigma=2.0, sigma_mode="initial",
                                                               **kw),
}


@pytest.mark.parametrize("law", LAWS)
def test_control_law_kernels_are_the_laws(compiled, law):
    """Forces (saturated: the profile reaches the bounds) and adapted estimates."""
    path = PathEvaluator(TipPath(), 0.15, 0.0125)
    ref, fast = LAWS[law](), LAWS[law](kernels=compiled)
    rows_a, rows_b, saturated = [], [], 0
    for k in range(1500):
        v = path.evaluate(1e-3 * k)
        reference = Reference(v[0:3].copy(), v[3:6].copy(), v[6:9].copy())
        q = v[0:3] + 3e-2 * np.array([math.sin(1e-2 * k), 0.3, -math.cos(3e-3 * k)])
        qd = v[3:6] + 1e-2 * np.array([0.1, math.sin(1e-2 * k), 0.0])
        h = np.array([0.5, -1.0, math.sin(1e-3 * k)])
        ta, tb = ref.force(reference, q, qd, h), fast.force(reference, q, qd, h)
        saturated += int(np.count_nonzero((ta == 0.0) | (ta == 500.0)))
        ref.advance(reference, q, qd, 1e-3, h)
        fast.advance(reference, q, qd, 1e-3, h)
        rows_a.append(np.concatenate([ta, ref.state()]))
        rows_b.append(np.concatenate([tb, fast.state()]))
    assert 0 < saturated < 3 * 1500  # bounds and interior both
    assert departure(rows_a, rows_b) <= BOUND


@pytest.mark.parametrize("path", [TipPath(), TipPath(mode=HOLD), TipPath(radius=0.02, rate=9.0)])
def test_trajectory_kernel_is_the_path(compiled, path):
    ref, fast = PathEvaluator(path, 0.15, 0.0125), PathEvaluator(path, 0.15, 0.0125, compiled)
    times = np.arange(3000) * 1e-3
    assert departure([ref.evaluate(t) for t in times], [fast.evaluate(t) for t in times]
                     ) <= BOUND


def test_declined_calls_are_the_references(compiled):
    """Bent beyond the series' 4 rad, the plant kernel declines and the reference computes
    the call (bit for bit); out of the model's domain, the reference raises its own error;
    a tip below the base raises the trajectory's ValueError."""
    ref, fast = SoftArmModel(), SoftArmModel(kernels=compiled)
    r = ref.params.r
    bent = [-0.05 - 3.6 * r, -0.05 + 3.6 * r, -0.05, 0, 0, 0, 0, 0, 0]  # phi = 4.16 rad
    assert fast.advance_floats(bent, [0.0] * 3, 1e-3) == ref.advance_floats(bent, [0.0] * 3,
                                                                            1e-3)
    crushed = [-0.2, -0.2, -0.2, 0, 0, 0, 0, 0, 0]  # L = -0.05 m
    with pytest.raises(PlantStateError) as expected:
        ref.advance_floats(crushed, [0.0] * 3, 1e-3)
    with pytest.raises(PlantStateError) as got:
        fast.advance_floats(crushed, [0.0] * 3, 1e-3)
    assert str(got.value) == str(expected.value)
    assert str(got.value).startswith("arc length L = -0.05") and str(got.value).endswith(
        " m must be > 0")
    below = PathEvaluator(TipPath(mode=HOLD, hold_tip=(0.1, 0.0, -0.01)), 0.15, 0.0125,
                          compiled)
    with pytest.raises(ValueError, match=r"^tip z = -0.01 m must be > 0"):
        below.evaluate(0.0)
