"""The studies' numbers do not depend on the integration tolerances (issue #11).

Every (study, controller) cell runs through the real FMUs and master on a shortened horizon
(3 s: the steady window is t >= 2 s) at the default tolerances and at both tightened tenfold;
each steady RMS tracking error moves by less than 0.5 %. The full 10 s table is
``python -m cosim.studies.convergence`` (closing note of #11).
"""

import math
import shutil
import tempfile

import pytest

from cosim.studies import convergence

pytestmark = pytest.mark.slow  # studies at two tolerances

STOP = 3.0  # s


@pytest.fixture(scope="module")
def cells(built_fmus):
    results = convergence.run(str(built_fmus), [1, 2, 3, 4], STOP,
                              ["default", "tight", "ros2_fixed_1ms"], workers=2)
    return {(r.study, r.controller, r.setting): r.rms_steady_m for r in results}


@pytest.mark.parametrize("number, controller", convergence.cells([1, 2, 3, 4]))
def test_steady_rms_is_converged_at_the_default_tolerances(cells, number, controller):
    default, tight = cells[number, controller, "default"], cells[number, controller, "tight"]
    assert abs(default / tight - 1) < convergence.TOLERANCE_CHANGE, (default, tight)


def test_the_old_fixed_step_was_not_converged(cells):
    """The bound discriminates: the fixed 1 ms ROS2 step of before moved study 1's PD+FL and
    passivity errors by more than 10 % (the issue measured -13 % and -21 %)."""
    for controller in ("pdfl", "passivity"):
        fixed, tight = cells[1, controller, "ros2_fixed_1ms"], cells[1, controller, "tight"]
        assert abs(fixed / tight - 1) > 0.10, (controller, fixed, tight)


@pytest.fixture(scope="module")
def two_section_cells(fmus_2s):
    """The same check on an arm of two sections (issue #19: the 10 s table at the defaults
    moved no steady RMS by more than 0.30 %)."""
    results = convergence.run(str(fmus_2s), [1, 2, 3, 4], STOP, ["default", "tight"], workers=2,
                              sections=2)
    return {(r.study, r.controller, r.setting): r.rms_steady_m for r in results}


@pytest.mark.parametrize("number, controller", convergence.cells([1, 2, 3, 4]))
def test_two_section_steady_rms_is_converged_at_the_default_tolerances(
        two_section_cells, number, controller):
    default = two_section_cells[number, controller, "default"]
    tight = two_section_cells[number, controller, "tight"]
    assert abs(default / tight - 1) < convergence.TOLERANCE_CHANGE, (default, tight)


def test_the_pool_workers_remove_their_fmu_extractions(built_fmus, tmp_path, monkeypatch):
    """The convergence tool's worker processes extract the FMUs they run (a copy of the
    folder here, so that none is extracted in this process yet, whose extractions the forked
    workers would reuse) and leave through os._exit, which skips the exit hook: they remove
    them at their exit. (Before, 2 workers left one folder per FMU they had run: the
    suite's TMPDIR rule failed full runs now and then, 10 and 16 folders, depending on
    whether a test in the same worker process had extracted those FMUs before the pool
    forked.)"""
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for name in ("SoftArmPlant", "TrajectoryGenerator", "KinematicController",
                 "PDFLController", "PassivityController"):
        shutil.copy2(built_fmus / f"{name}.fmu", fmus)
    scratch_dir = tmp_path / "tmp"
    scratch_dir.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch_dir))
    monkeypatch.setattr(tempfile, "tempdir", None)  # gettempdir() caches its first answer
    results = convergence.run(str(fmus), [1], 2.05, ["default"], workers=2)
    assert [r.controller for r in results] == ["kinematic", "pdfl", "passivity"]
    assert all(math.isfinite(r.rms_steady_m) for r in results)
    assert sorted(p.name for p in scratch_dir.iterdir()) == []
