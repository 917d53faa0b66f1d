"""Cross-tool proof: one SSP, written by cosim.runtime.ssp, run unchanged in the project's master
(Jacobi), in libcosim (libcosimpy) and Ecos (ecospy) in process, and in the ``ecos``
command-line simulator (a C++ host); the plant trajectories agree to 1e-9 at every sample.

How each tool maps time is in cosim/crosstool/hosts.py; the conventions these tests pin down:
sample k holds the outputs at t_k = k h (after initialization for k = 0) in every tool;
state outputs agree everywhere; Ecos reports direct-feedthrough outputs one step ahead.
"""

import shutil
import sysconfig
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmi_testing import forget_imported_fmu_code
from fmpy.ssp.ssd import read_ssd

from cosim.crosstool import hosts as crosstool
from cosim.runtime.build import c_compiler
from cosim.runtime.ssp import NS, PARAMETER_SET, read_system, write_ssp
from cosim.runtime.system import ComponentSpec, SystemSpec, connect, vector
from cosim.studies import scenarios

H = 1e-3
STEPS = 300  # 0.3 s
TOLERANCE = 1e-9
SYSTEMS = {"study1_pdfl": (1, "pdfl"), "study4_adaptive_sigma": (4, "adaptive_sigma")}
TOOLS = ("libcosim", "ecospy", "ecos_cli")


def require(tool):
    """Skip (with the reason) only where a tool cannot be had on this machine."""
    if tool == "libcosim":
        pytest.importorskip("libcosimpy", reason="libcosimpy missing: pip install -e .[crosstool]")
    else:
        pytest.importorskip("ecospy", reason="ecospy missing: pip install -e .[crosstool]")
    if tool == "ecos_cli":
        if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
            pytest.skip("this Python has no shared libpython: pythonfmu FMUs cannot run in a "
                        "C++ host such as the ecos CLI")
        if c_compiler() is None:
            pytest.skip("no C compiler: the FMUs lack the status shim that loads libpython in "
                        "a C++ host, and the FMI call tracer cannot be built")


def run(tool, ssp, steps, h, variables=crosstool.DEFAULT_VARIABLES):
    require(tool)
    return getattr(crosstool, f"run_{tool}")(ssp, steps, h, variables)


@pytest.fixture(scope="module", autouse=True)
def forget_fmu_modules():
    """What the FMUs run in this interpreter imported from their resources, dropped after."""
    yield from forget_imported_fmu_code()


@pytest.fixture(scope="module")
def ssp_files(built_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("ssp")
    files = {}
    for name, (number, controller) in SYSTEMS.items():
        system = scenarios.system(number, controller, step=H)
        system.stop_time = STEPS * H
        files[name] = write_ssp(system, built_fmus, out / f"{name}.ssp")
    return files


@pytest.fixture(scope="module")
def master_runs(ssp_files):
    """The project's master in Jacobi mode, once per system."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = crosstool.run_master(ssp_files[name], STEPS, H)
        return cache[name]

    return get


@pytest.mark.parametrize("name", SYSTEMS)
def test_the_ssd_is_what_every_tool_accepts(ssp_files, name):
    path = ssp_files[name]
    ssd = read_ssd(str(path))  # fmpy: schema-validated
    system = scenarios.system(*SYSTEMS[name])
    assert [c.name for c in ssd.system.elements] == [c.name for c in system.components]
    assert len(ssd.system.connections) == len(system.connections)
    with zipfile.ZipFile(path) as z:
        text = z.read("SystemStructure.ssd").decode()
        names = set(z.namelist())
    # libcosim reads the XML with literal prefixes and wants a type in every connector
    assert "<ssd:SystemStructureDescription " in text and "<ssd:Component " in text
    assert "<ssv:ParameterSet " in text and "<ssc:Real />" in text
    root = ET.fromstring(text)
    assert root.get("version") == "1.0"  # Ecos
    for connector in root.iterfind(".//ssd:Connector", NS):
        types = [child.tag.split("}")[1] for child in connector]
        assert len(types) == 1 and types[0] in ("Real", "Integer", "Boolean"), connector.attrib
    for component in root.iterfind(".//ssd:Component", NS):
        assert component.get("source") in names
        sets = component.findall(".//ssv:ParameterSet", NS)
        assert [s.get("name") for s in sets] in ([], [PARAMETER_SET])  # one name for Ecos
    fixed = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                      "osp:FixedStepAlgorithm", NS)
    assert float(fixed.get("baseStepSize")) == H  # libcosim's step annotation
    back, base = read_system(path)  # the project's own reader
    shutil.rmtree(base)
    assert back.step == H and back.stop_time == STEPS * H
    assert [(c.name, c.parameters) for c in back.components] == [
        (c.name, c.parameters) for c in system.components]
    assert back.connections == system.connections


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.slow
def test_the_plant_trajectory_agrees_with_the_master(ssp_files, master_runs, name, tool):
    other = run(tool, ssp_files[name], STEPS, H)
    reference = master_runs(name)
    result = assert_agrees(reference, other, tool)
    print(result)
    assert np.ptp(reference.signal("plant.q[3]")) > 1e-3  # the arm does move


def assert_agrees(reference, other, tool: str):
    """Another tool's trace against the master's (STEPS steps of H): every sample, finite,
    within TOLERANCE over the whole trajectory, labelled t_k = k h; for the ecos CLI its CSV
    holds exactly the values it read. Returns the comparison."""
    result = crosstool.compare(reference, other)
    assert result.samples == STEPS + 1  # every sample, t_0 .. t_N
    assert np.all(np.isfinite(other.values))
    assert result.max_abs <= TOLERANCE, str(result)
    # sample k is labelled t_k = k h in every tool (Ecos accumulates: last bits may differ)
    np.testing.assert_allclose(other.time, np.arange(STEPS + 1) * H, rtol=0, atol=1e-12)
    if tool == "ecos_cli":
        # the trace is what ecos read; its CSV holds exactly those values, printed "%f"
        csv = other.host_output
        assert csv is not None and np.array_equal(csv.steps, other.steps)
        printed = np.vectorize(lambda x: float(f"{x:f}"))(other.values)
        np.testing.assert_array_equal(csv.values, printed)
        assert crosstool.compare(reference, csv).max_abs <= 5e-7 + 1e-12
    return result


def test_the_check_tells_the_orderings_apart(ssp_files, master_runs):
    """1e-9 is a real test: the two orderings of the same master differ by far more."""
    feedthrough = crosstool.run_master(ssp_files["study1_pdfl"], STEPS, H,
                                       ordering="feedthrough")
    assert crosstool.compare(master_runs("study1_pdfl"), feedthrough).max_abs > 1e-6


X0 = np.array([1.0, -2.0, 0.5])
CHAIN_VARIABLES = [f"{i}.{v}" for i, n in (("A", "integral"), ("A", "y"), ("B", "y"),
                                           ("C", "y")) for v in vector(n)]


@pytest.fixture(scope="module")
def gain_chain(built_fmus, tmp_path_factory):
    """Three instances of one FMU: A integrates C's output (state output, no feedthrough),
    B = 2 A.integral and C = 0.5 B.y have direct feedthrough: x' = x."""
    system = SystemSpec(
        "chain",
        [ComponentSpec("A", "Gain", dict(zip(vector("integral0"), X0))),
         ComponentSpec("B", "Gain", {"k": 2.0}), ComponentSpec("C", "Gain", {"k": 0.5})],
        connect("A", "integral", "B", "u") + connect("B", "y", "C", "u")
        + connect("C", "y", "A", "u"), stop_time=0.2, step=0.01)
    path = write_ssp(system, built_fmus, tmp_path_factory.mktemp("chain") / "chain.ssp")
    return path, crosstool.run_master(path, 20, 0.01, CHAIN_VARIABLES)


def test_jacobi_initialization_propagates_through_feedthrough_chains(gain_chain):
    """Like libcosim, the master iterates in initialization mode: C.y(t_0) = 0.5 * 2 * x_0
    two feedthrough hops from A, where a single initial exchange leaves 0."""
    _, master = gain_chain
    for block, gain in (("B", 2.0), ("C", 1.0)):
        np.testing.assert_array_equal(
            [master.signal(f"{block}.y[{i}]")[0] for i in (1, 2, 3)], gain * X0)


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.slow
def test_time_mapping_of_state_and_feedthrough_outputs(gain_chain, tool):
    """libcosim samples every output as the master does. Ecos agrees on state outputs, and
    reports a feedthrough output at t_k with the inputs of t_k: the master's value at t_{k+1}
    (the ecos CLI case also checks the trace's instance matching: one FMU, three instances)."""
    path, master = gain_chain
    other = run(tool, path, 20, 0.01, CHAIN_VARIABLES)
    assert crosstool.compare(master, other).samples == 21
    state = [f"A.integral[{i}]" for i in (1, 2, 3)]
    feedthrough = [c for c in CHAIN_VARIABLES if c not in state]
    for c in state:
        np.testing.assert_allclose(other.signal(c), master.signal(c), rtol=0, atol=1e-15)
    for c in feedthrough:
        ours, theirs = master.signal(c), other.signal(c)
        if tool == "libcosim":
            np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-15)
        else:
            assert theirs[0] == pytest.approx(ours[0], abs=1e-15)
            np.testing.assert_allclose(theirs[1:-1], ours[2:], rtol=0, atol=1e-15)
            assert np.abs(theirs[1:] - ours[1:]).max() > 1e-3  # so they do differ
