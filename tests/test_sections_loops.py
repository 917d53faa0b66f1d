"""Issue #19 points 3 and 4: the families in closed loops and the trajectory for N sections.

- the compiled step path: every 2-section study loop (and two 3-section ones) gives the
  same floats with the binaries serving the stepping calls as with
  ``SOFTARM_NO_STEP_PATH=1``, and the binaries did serve them;
- the controller registry: the tutorial's ``GravityPDController`` (docs/tutorial, unchanged)
  builds for 2 sections and tracks the scaled path in the 2-section study-1 loop;
- the trajectory family: ``tip_d`` is the scaled paper path and the chained tip of ``q_d``;
  ``qd_d`` and ``qdd_d`` are the time derivatives of ``q_d``; the general code at one
  section gives today's trajectory bit for bit.

Real FMUs through fmpy (the master or one instance).
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fmi_testing import SERVED, Logged, run_on_path

from cosim.runtime import registry
from cosim.runtime.build import build_all
from cosim.runtime.fmu import FmuInstance
from cosim.runtime.master import Master
from cosim.studies import scenarios
from cosim.studies.paper import tip_error
from softarm import kernels
from softarm.sections import ChainDynamics, SectionedArm
from softarm.trajectory import TipPath

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL_SCRIPT = ROOT / "docs" / "tutorial" / "GravityPDController.py"


# ------------------------------------------------------------------ the compiled step path
def _step_path_cases():
    for study in (1, 2, 3, 4):
        for name in scenarios.study(study).controllers:
            yield 2, study, name
    yield 3, 1, "pdfl"
    yield 3, 4, "adaptive_sigma"


@pytest.mark.skipif(kernels.load()[0] is None,
                    reason="no compiled kernels (numba), so no step path")
@pytest.mark.parametrize(("sections", "study", "controller"), list(_step_path_cases()))
def test_the_section_loops_are_bit_identical_on_both_paths(family, monkeypatch, sections,
                                                          study, controller):
    """1.5 s of the loop (past the sensor's first block of 1024 samples drawn ahead): every
    block's binary served at least 1500 calls and Python under 5 % of them; the whole
    trajectories of both paths are equal."""
    system = scenarios.system(study, controller, sections=sections)
    system.stop_time = 1.5
    compiled = run_on_path(system, family(sections), monkeypatch, python=False)
    served = {name: SERVED.findall(log) for name, log in Logged.logs.items()}
    python = run_on_path(system, family(sections), monkeypatch, python=True)
    assert not any(SERVED.search(log) for log in Logged.logs.values())
    assert {name for name, found in served.items() if found} == {
        c.name for c in system.components}
    for name, found in served.items():
        fast, slow = map(int, found[-1])
        assert fast >= 1500 and slow < 0.05 * fast, (name, fast, slow)
    assert compiled.error is None and python.error is None
    signals = len(python.columns) - 1
    assert compiled.data.shape == python.data.shape == (1501, signals + 1)
    assert sum(c.startswith("plant.q[") for c in python.columns) == 3 * sections
    difference = np.abs(compiled.data - python.data).max()
    print(f"{sections} sections, study {study} {controller}: max |compiled - python| = "
          f"{difference} over {signals} signals")
    assert difference == 0.0


# ------------------------------------------------------------------ a user's controller
#: steady RMS tip error (2 <= t <= 10 s) of the tutorial's controller in the 2-section
#: study-1 loop: measured 6.00 mm (the path's radius is 0.2 m). The law has no inertial
#: feed-forward, so the error is the lag of the moving reference: Kp x 4 gives 1.50 mm. No
#: noise: the figure moves only with the integrator's tolerance (< 0.5 %), 25 % margin.
GRAVITY_PD_2S_STEADY_BOUND = 7.5e-3
#: its tip error at rest on a held point after 8 s: measured 5.3e-12 m, falling
#: exponentially (0.38 mm at 2 s, 1.2e-6 m at 4 s): K q + G(q) of the 2-section model holds
#: the arm exactly (an error of 5e-6 N in G would leave 1e-9 m against Kp = 5e3 N/m)
GRAVITY_PD_2S_HOLD_BOUND = 1e-9


@pytest.fixture(scope="module")
def tutorial_fmus(fmus_2s, tmp_path_factory) -> Path:
    """The 2-section family and the tutorial's controller built for 2 sections, as it is."""
    out = tmp_path_factory.mktemp("tutorial_2s")
    for fmu in fmus_2s.glob("*.fmu"):
        shutil.copy(fmu, out)
    build_all(out, names=["GravityPDController"], script_dir=TUTORIAL_SCRIPT.parent,
              sections=2, verbose=False)
    return out


@pytest.mark.slow  # the quick subset stays under 2 minutes
def test_the_tutorial_controller_builds_for_two_sections_and_tracks(tutorial_fmus,
                                                                    monkeypatch):
    monkeypatch.setenv(registry.FMU_PATH_ENV, str(TUTORIAL_SCRIPT))
    fmu = tutorial_fmus / "GravityPDController_2s.fmu"
    inst = FmuInstance(fmu, "tutorial_2s")
    names = [v.name for v in inst.description.modelVariables]
    starts = {v.name: v.start for v in inst.description.modelVariables}
    inst.close()
    # its gains, declared for three actuators, are per actuator for both sections
    assert [n for n in names if n.startswith("Kp[")] == [f"Kp[{i}]" for i in range(1, 7)]
    assert {starts[f"Kp[{i}]"] for i in range(1, 7)} == {"5000"}
    assert [n for n in names if n.startswith("m[")] == ["m[1]", "m[2]"]
    assert [n for n in names if n.startswith("tau[")] == [f"tau[{i}]" for i in range(1, 7)]

    system = scenarios.system(1, "gravity_pd", sections=2)
    assert system.component("controller").fmu == "GravityPDController_2s"
    result = Master(system, tutorial_fmus, progress=False).run()
    assert result.error is None and len(result.rows) == 10001
    error, t = tip_error(result), result.table(["time"])[:, 0]
    steady = float(np.sqrt(np.mean(error[t >= 2.0] ** 2)))
    print(f"gravity_pd, 2 sections, study 1: steady RMS tip error {steady * 1e3:.3f} mm")
    assert steady < GRAVITY_PD_2S_STEADY_BOUND
    # it follows the scaled circle (radius 0.2 m): the tip is within 1 cm all steady long
    assert error[t >= 2.0].max() < 0.01

    hold = replace(system, components=[
        replace(c, parameters=c.parameters | {"hold": True}) if c.name == "trajectory" else c
        for c in system.components])
    held = Master(hold, tutorial_fmus, progress=False).run(stop_time=8.0)
    assert held.error is None
    final = float(tip_error(held)[-1])
    print(f"gravity_pd, 2 sections, held point: tip error {final:.3g} m after 8 s")
    assert final < GRAVITY_PD_2S_HOLD_BOUND


# ------------------------------------------------------------------ the trajectory family
def _trajectory(path: Path, steps: int, h: float) -> dict[str, np.ndarray]:
    """Every output of a TrajectoryGenerator FMU at t = 0, h, ..., steps h."""
    inst = FmuInstance(path, f"trajectory_{path.stem}_{h}")
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        outputs = [v.name for v in inst.description.modelVariables if v.causality == "output"]
        rows = []
        for k in range(steps + 1):
            rows.append(inst.get(outputs))
            if k < steps:
                inst.fmu.doStep(k * h, h)
    finally:
        inst.close()
    data = np.array(rows)
    by: dict[str, list[int]] = {}
    for j, name in enumerate(outputs):
        by.setdefault(name.partition("[")[0], []).append(j)
    return {base: data[:, cols] for base, cols in by.items()}


PERIOD_STEPS = 2100  # one turn of the circle (2 pi / 3 s) and a little more, at 1 ms
#: central differences of q_d at h = 1 ms against qd_d, and of qd_d against qdd_d,
#: relative to each signal's largest magnitude: the truncation error h^2 |x'''| / 6 of a
#: signal of angular rate 3 rad/s is about 1.5e-6 of it (measured: see the print)
DIFFERENCE_TOLERANCE = 1e-5


@pytest.mark.parametrize("sections", (2, 3))
def test_the_trajectory_is_the_chained_tip_of_its_q_d(family, sections):
    arm = SectionedArm.uniform(sections)
    out = _trajectory(family(sections) / f"TrajectoryGenerator_{sections}s.fmu",
                      PERIOD_STEPS, 1e-3)
    q_d, qd_d, qdd_d, tip_d = out["q_d"], out["qd_d"], out["qdd_d"], out["tip_d"]
    assert q_d.shape == (PERIOD_STEPS + 1, 3 * sections)
    # tip_d is the paper's path scaled by lambda = N L0 / 0.15
    t = np.arange(PERIOD_STEPS + 1) * 1e-3
    path, scale = TipPath(), arm.task_scale
    paper = np.column_stack([scale * path.radius * np.sin(path.rate * t),
                             scale * path.radius * np.cos(path.rate * t),
                             np.full_like(t, scale * path.centre[2])])
    assert np.abs(tip_d - paper).max() <= 1e-15
    # ... and the tip of the chained sections at q_d (forward kinematics, independent of the
    # closed-form inverse the trajectory evaluates)
    chain = ChainDynamics(arm)
    tips = np.array([chain.tip(q) for q in q_d])
    worst = np.abs(tips - tip_d).max()
    print(f"{sections} sections: max |tip(q_d) - tip_d| = {worst:.3g} m")
    assert worst <= 1e-12
    # uniform curvature, equal sections: every section takes the same lengths
    for k in range(1, sections):
        np.testing.assert_array_equal(q_d[:, 3 * k:3 * k + 3], q_d[:, 0:3])
    # the derivatives are those of q_d in time
    h = 1e-3
    for name, x, dx in (("qd_d", q_d, qd_d), ("qdd_d", qd_d, qdd_d)):
        central = (x[2:] - x[:-2]) / (2 * h)
        relative = np.abs(central - dx[1:-1]).max() / np.abs(dx).max()
        print(f"{sections} sections: central differences vs {name}: {relative:.3g} relative")
        assert relative <= DIFFERENCE_TOLERANCE, name
    # at half the step the error of the central difference is a quarter (second order):
    # so qd_d is the derivative of q_d, not an approximation of it (first 0.2 s)
    fine = _trajectory(family(sections) / f"TrajectoryGenerator_{sections}s.fmu", 400,
                       h / 2)
    k = np.arange(1, 200)
    coarse_error = np.abs((q_d[k + 1] - q_d[k - 1]) / (2 * h) - qd_d[k]).max()
    fine_error = np.abs((fine["q_d"][2 * k + 1] - fine["q_d"][2 * k - 1]) / h
                        - fine["qd_d"][2 * k]).max()
    ratio = coarse_error / fine_error
    print(f"{sections} sections: central-difference error at h / at h/2 = {ratio:.4f}")
    assert 3.9 < ratio < 4.1


def test_the_general_trajectory_at_one_section_is_todays_bit_for_bit(built_fmus, fmus_1s):
    today = _trajectory(built_fmus / "TrajectoryGenerator.fmu", PERIOD_STEPS, 1e-3)
    general = _trajectory(fmus_1s / "TrajectoryGenerator_1s.fmu", PERIOD_STEPS, 1e-3)
    assert list(general) == list(today)
    for name in today:
        assert np.array_equal(general[name], today[name]), name
    assert np.ptp(today["q_d"]) > 0.01  # it moves
