"""Issue #19 point 5: the two-section study-2 loop as SSP gives the same plant trajectory in
the project's master, libcosim and Ecos (in process and its C++ CLI) as the one-section loop
does today (tests/test_cross_tool.py: 1e-9 at every sample, t_0 .. t_N).

The SSP is written by ``softarm export-ssp --study 2 --controller C --sections N`` from the
family's FMUs; every tool reads the plant's q, qd, h (3N each) and tip. A three-section loop
runs through the same tools too.
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_testing import forget_imported_fmu_code
from test_cross_tool import STEPS, TOOLS, H, assert_agrees, run

from cosim import cli
from cosim.crosstool import hosts as crosstool
from cosim.runtime.ssp import read_system
from cosim.runtime.system import vector
from cosim.studies import scenarios

#: (sections, study-2 controller): the loops exported and run in every tool
LOOPS = [(2, "passivity"), (2, "adaptive"), (3, "passivity")]


def plant_variables(sections: int) -> list[str]:
    """The plant's state outputs and tip: q, qd, h (3N each) and tip (3)."""
    return [f"plant.{v}" for name in ("q", "qd", "h") for v in vector(name, 3 * sections)] + [
        f"plant.{v}" for v in vector("tip")]


@pytest.fixture(scope="module", autouse=True)
def forget_fmu_modules():
    """What the FMUs run in this interpreter imported from their resources, dropped after."""
    yield from forget_imported_fmu_code()


@pytest.fixture(scope="module")
def ssp_files(family, tmp_path_factory) -> dict[tuple[int, str], Path]:
    """The loops exported by ``softarm export-ssp ... --sections N`` (0.3 s, 1 ms)."""
    out = tmp_path_factory.mktemp("ssp_sections")
    files = {}
    for sections, controller in LOOPS:
        path = out / f"study2_{controller}_{sections}s.ssp"
        code = cli.main(["export-ssp", "--study", "2", "--controller", controller,
                         "--sections", str(sections), "--fmus", str(family(sections)),
                         "--step", str(H), "--out", str(path)])
        assert code == 0 and path.is_file()
        files[sections, controller] = path
    return files


@pytest.fixture(scope="module")
def family(request):
    # module scope (the session fixtures behind it are built once)
    def get(sections: int) -> Path:
        return request.getfixturevalue(f"fmus_{sections}s")

    return get


@pytest.fixture(scope="module")
def master_runs(ssp_files):
    cache: dict = {}

    def get(key):
        if key not in cache:
            cache[key] = crosstool.run_master(ssp_files[key], STEPS, H,
                                              plant_variables(key[0]))
        return cache[key]

    return get


@pytest.mark.parametrize(("sections", "controller"), LOOPS)
def test_the_exported_loop_is_the_families(ssp_files, sections, controller):
    """The archive holds the family's FMUs and the loop of ``scenarios.system(...,
    sections=N)``: 3N-wide connections, the study's parameters."""
    path = ssp_files[sections, controller]
    with zipfile.ZipFile(path) as z:
        fmus = sorted(n for n in z.namelist() if n.endswith(".fmu"))
    assert fmus == sorted(f"resources/{m}_{sections}s.fmu" for m in (
        "TrajectoryGenerator", {"passivity": "PassivityController",
                                "adaptive": "AdaptivePassivityController"}[controller],
        "SoftArmPlant"))
    system = scenarios.system(2, controller, sections=sections)
    back, base = read_system(path)
    shutil.rmtree(base)
    assert back.connections == system.connections
    assert [(c.name, c.parameters) for c in back.components] == [
        (c.name, c.parameters) for c in system.components]
    into_plant = [c for c in back.connections if c.target == "plant"]
    assert [c.input for c in into_plant] == vector("tau", 3 * sections)
    assert back.component("controller").parameters[f"K_hat[{3 * sections}]"] == \
        scenarios.UNCERTAIN_K


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize(("sections", "controller"), LOOPS)
def test_the_plant_trajectory_agrees_with_the_master(ssp_files, master_runs, sections,
                                                     controller, tool):
    variables = plant_variables(sections)
    other = run(tool, ssp_files[sections, controller], STEPS, H, variables)
    reference = master_runs((sections, controller))
    assert other.columns == variables
    result = assert_agrees(reference, other, tool)
    print(f"{sections} sections, study 2 {controller}: {result}")
    # the arm moves, section 2's actuators too
    assert np.ptp(reference.signal(f"plant.q[{3 * sections}]")) > 1e-4
