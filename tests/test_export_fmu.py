"""Issue #12 point 5: the closed loop as one FMU, and SSPs with the parameters built in.

``softarm export-fmu`` writes a study's loop as one co-simulation FMU (fmpy's container);
it runs in fmpy's ``simulate_fmu``, libcosim and Ecos and reproduces ``softarm run`` of the
same loop. ``softarm export-ssp --embed-parameters`` gives hosts that ignore ParameterSets
(fmpy's ``simulate_ssp``) FMUs that carry the study's values.
"""

import csv
import shutil
import subprocess
import zipfile
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from fmi_testing import ERROR, Slave, status_of
from fmpy import read_model_description, simulate_fmu
from fmpy.ssp.simulation import simulate_ssp
from fmpy.validation import validate_fmu

from cosim.cli import main
from cosim.crosstool import hosts
from cosim.runtime.container import ContainerError, container_configuration
from cosim.runtime.master import Master
from cosim.runtime.ssp import read_system, write_ssp
from cosim.runtime.startvalues import StartValueError, with_start_values
from cosim.runtime.system import ComponentSpec, SystemSpec, vector
from cosim.studies import scenarios

#: the contract of the issue: at least these outputs, named like the results columns
CONTRACT = [f"plant.{v}" for n in ("q", "qd", "h", "tip") for v in vector(n)] + vector(
    "controller.tau")
POSITIONS = [c for c in CONTRACT if c.startswith(("plant.q[", "plant.tip["))]


def _loop(study, controller, fmus, sections=1) -> list[str]:
    """The export commands' loop arguments."""
    return ["--study", str(study), "--controller", controller, "--sections", str(sections),
            "--fmus", str(fmus)]


def _export(tmp_path, built_fmus, study, controller, name="loop.fmu", sections=1):
    out = tmp_path / name
    code = main(["export-fmu", *_loop(study, controller, built_fmus, sections), "--out",
                 str(out)])
    assert code == 0
    return out


def _softarm_run(tmp_path, built_fmus, study, controller, stop, sections=1):
    """``softarm run`` of the loop's SSP: results.csv as {column: array}."""
    ssp = tmp_path / f"s{study}{controller}.ssp"
    assert main(["export-ssp", *_loop(study, controller, built_fmus, sections), "--out",
                 str(ssp)]) == 0
    out = tmp_path / f"run{study}{controller}"
    assert main(["run", str(ssp), "--stop", str(stop), "--out", str(out)]) == 0
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, i] for i, name in enumerate(rows[0])}


def _worst(reference: dict, other, columns) -> tuple[float, str]:
    return max((float(np.max(np.abs(reference[c] - other[c]))), c) for c in columns)


@pytest.mark.slow
def test_the_loop_fmu_declares_the_contract_and_validates(tmp_path, built_fmus):
    path = _export(tmp_path, built_fmus, 1, "pdfl")
    md = read_model_description(str(path))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    assert md.modelExchange is None
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert set(CONTRACT) <= outputs
    # every results column of softarm run is an output of the one FMU, and nothing else
    system = scenarios.system(1, "pdfl")
    columns = Master(system, built_fmus, progress=False).run(stop_time=1e-3).columns[1:]
    assert outputs == set(columns)
    starts = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
    assert starts["plant.hysteresis"] == "false"  # study 1: no hysteresis, built in
    assert starts["controller.hysteresis_compensation"] == "false"
    ex = md.defaultExperiment
    assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (0.0, 10.0, 1e-3)
    assert validate_fmu(str(path)) == []
    check = subprocess.run([shutil.which("fmutool"), "-input", str(path), "-check"],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "No semantic error" in check.stdout + check.stderr


@pytest.mark.slow
def test_simulate_fmu_reproduces_softarm_run_over_the_whole_trajectory(tmp_path, built_fmus):
    """Study 1, PD+FL, the DefaultExperiment's 10 s: every contract output at every
    communication point."""
    ref = _softarm_run(tmp_path, built_fmus, 1, "pdfl", 10.0)
    path = _export(tmp_path, built_fmus, 1, "pdfl")
    # stop time from the DefaultExperiment (10 s); fmpy's default output grid is coarser
    res = simulate_fmu(str(path), step_size=1e-3, output_interval=1e-3, output=CONTRACT)
    assert len(res) == len(ref["time"]) == 10001
    assert np.max(np.abs(res["time"] - ref["time"])) < 1e-12
    worst, where = _worst(ref, res, POSITIONS)
    assert worst <= 1e-9, where
    assert _worst(ref, res, CONTRACT)[0] <= 1e-6  # forces (N) and rates too
    assert np.ptp(ref["plant.tip[1]"]) > 0.1  # the arm did follow the circle


@pytest.mark.parametrize("study, controller", [(2, "adaptive"), (4, "adaptive_sigma")])
@pytest.mark.slow
def test_stateful_loops_match_softarm_run_in_simulate_fmu(tmp_path, built_fmus, study,
                                                          controller):
    """The adaptive estimates, the observer and the noisy sensor: the container exchanges in
    the feedthrough order, so their states see the same inputs as in softarm run."""
    ref = _softarm_run(tmp_path, built_fmus, study, controller, 1.0)
    path = _export(tmp_path, built_fmus, study, controller)
    columns = [c for c in ref if c != "time"]
    res = simulate_fmu(str(path), stop_time=1.0, step_size=1e-3, output_interval=1e-3,
                       output=columns)
    assert len(res) == len(ref["time"])
    assert _worst(ref, res, POSITIONS)[0] <= 1e-9
    scale = {c: max(1.0, float(np.max(np.abs(ref[c])))) for c in columns}
    assert max(np.max(np.abs(ref[c] - res[c])) / scale[c] for c in columns) < 1e-12


@pytest.mark.parametrize("run", [hosts.run_libcosim, hosts.run_ecospy])
@pytest.mark.slow
def test_the_loop_fmu_runs_in_libcosim_and_ecos(tmp_path, built_fmus, run):
    """Each host runs the one FMU alone (an SSP of one component, no parameter set)."""
    path = _export(tmp_path, built_fmus, 2, "adaptive")
    alone = SystemSpec("loop", [ComponentSpec("loop", str(path))], [])
    ssp = write_ssp(alone, built_fmus, tmp_path / "alone.ssp")
    steps, h = 500, 1e-3
    ref = _softarm_run(tmp_path, built_fmus, 2, "adaptive", steps * h)
    got = run(ssp, steps, h, variables=[f"loop.{c}" for c in CONTRACT])

    def reference(columns):
        return hosts.Trajectory("softarm run", np.arange(steps + 1), ref["time"],
                                [f"loop.{c}" for c in columns],
                                np.column_stack([ref[c] for c in columns]))

    positions = hosts.compare(reference(POSITIONS), got)
    assert positions.samples == steps + 1
    assert positions.max_abs <= 1e-9, str(positions)
    assert hosts.compare(reference(CONTRACT), got).max_abs <= 1e-6


def test_a_loop_that_does_not_match_its_fmus_is_refused_by_name(built_fmus):
    system = scenarios.system(1, "pdfl")
    bad = replace(system, components=[replace(c, parameters={"Kq[1]": 1.0})
                                      if c.name == "controller" else c
                                      for c in system.components])
    with pytest.raises(ContainerError, match=r"^component controller: PDFLController.fmu "
                                             r"has no variable 'Kq\[1\]'$"):
        container_configuration(bad, built_fmus)
    wrong = replace(system, components=[replace(c, parameters={"hysteresis": 0.5})
                                        if c.name == "plant" else c
                                        for c in system.components])
    with pytest.raises(StartValueError, match=r"^plant.hysteresis is a Boolean, not 0.5$"):
        container_configuration(wrong, built_fmus)


def test_export_fmu_refuses_a_bad_controller_and_keeps_nothing(tmp_path, built_fmus, capsys):
    out = tmp_path / "x.fmu"
    code = main(["export-fmu", "--study", "1", "--controller", "nope", "--out", str(out),
                 "--fmus", str(built_fmus)])
    assert code == 2 and not out.exists()
    assert capsys.readouterr().err.strip() == (
        "error: study 1 has no controller 'nope': choose one of kinematic, pdfl, passivity")


# -- export-ssp --embed-parameters -------------------------------------------------------
def _plant_q(result) -> np.ndarray:
    return np.column_stack([result[c] for c in vector("plant.q")])


@pytest.mark.slow
def test_simulate_ssp_runs_the_studys_loop_from_the_embedded_parameters(tmp_path, built_fmus):
    """fmpy's simulate_ssp ignores ParameterBindings: on the plain SSP it runs the plant with
    hysteresis (its default) and is > 1 mm off within 0.3 s; on the embedded SSP it runs
    exactly what it runs when handed the study's values by hand (its parameter_set)."""
    system = scenarios.system(1, "pdfl")
    plain = tmp_path / "plain.ssp"
    embedded = tmp_path / "embedded.ssp"
    assert main(["export-ssp", "--study", "1", "--controller", "pdfl", "--out", str(plain),
                 "--fmus", str(built_fmus)]) == 0
    assert main(["export-ssp", "--study", "1", "--controller", "pdfl", "--out", str(embedded),
                 "--embed-parameters", "--fmus", str(built_fmus)]) == 0
    by_hand = {f"{c.name}.{k}": v for c in system.components for k, v in c.parameters.items()}
    assert by_hand["plant.hysteresis"] is False
    # simulate_ssp's parameter_set: an object with .parameters, each with .name and .value
    # (as its SSV reader returns them)
    told = simulate_ssp(str(plain), stop_time=0.3, step_size=1e-3, parameter_set=SimpleNamespace(
        parameters=[SimpleNamespace(name=k, value=v) for k, v in by_hand.items()]))
    ignored = simulate_ssp(str(plain), stop_time=0.3, step_size=1e-3)
    built_in = simulate_ssp(str(embedded), stop_time=0.3, step_size=1e-3)
    assert np.max(np.abs(_plant_q(ignored) - _plant_q(told))) > 1e-3
    assert np.array_equal(_plant_q(built_in), _plant_q(told))
    assert np.max(np.abs(built_in["plant.h[1]"])) == 0.0  # no hysteresis force


@pytest.mark.slow
def test_the_embedded_fmus_alone_reproduce_softarm_run(tmp_path, built_fmus):
    """The master given the embedded SSP's FMUs and connections but none of its parameter
    values (a host that ignores ParameterSets) computes exactly softarm run's loop."""
    system = scenarios.system(4, "adaptive_sigma")
    path = write_ssp(system, built_fmus, tmp_path / "e.ssp", embed_parameters=True)
    back, base = read_system(path)
    try:
        bare = replace(back, components=[replace(c, parameters={}) for c in back.components])
        got = Master(bare, base, progress=False).run(stop_time=0.3)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    ref = Master(system, built_fmus, progress=False).run(stop_time=0.3)
    assert got.columns == ref.columns
    assert np.array_equal(got.data, ref.data)
    plain = write_ssp(system, built_fmus, tmp_path / "p.ssp")
    back, base = read_system(plain)
    try:
        bare = replace(back, components=[replace(c, parameters={}) for c in back.components])
        other = Master(bare, base, progress=False).run(stop_time=0.3)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    q = [ref.columns.index(c) for c in vector("plant.q")]
    assert np.max(np.abs(other.data[:, q] - ref.data[:, q])) > 1e-3  # without: another loop


def test_a_copy_starts_from_its_start_values_and_gets_its_own_guid(tmp_path, built_fmus):
    src = built_fmus / "SoftArmPlant.fmu"
    copy = with_start_values(src, {"m": 0.2, "K[2]": 1500.0, "hysteresis": False,
                                   "method": 2}, tmp_path / "SoftArmPlant.fmu")
    md, original = (read_model_description(str(p)) for p in (copy, src))
    assert md.guid != original.guid
    s = Slave(copy, name="copy")  # nothing set by the host
    assert s.get(["m", "K[1]", "K[2]"]).tolist() == [0.2, 1700.0, 1500.0]
    assert s.fmu.getBoolean([s.vr["hysteresis"]]) == [False]
    assert s.fmu.getInteger([s.vr["method"]]) == [2]
    s.close()
    for values, message in [
        ({"mass": 1.0}, "SoftArmPlant.fmu: no variable 'mass'"),
        ({"q[1]": 0.0}, "SoftArmPlant.fmu: q[1] is output, not a parameter"),
        ({"method": 1.5}, "SoftArmPlant.fmu: method is an Integer, not 1.5"),
        ({"K[1]": True}, "SoftArmPlant.fmu: K[1] is a Real, not the Boolean True"),
    ]:
        with pytest.raises(StartValueError) as info:
            with_start_values(src, values, tmp_path / "bad.fmu")
        assert str(info.value) == message


def _edited_copy(src, out, name, old, new):
    """A copy of the FMU ``src`` whose modelDescription has ``old`` replaced by ``new`` in
    the declaration of variable ``name`` (an edit by hand)."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(out, "w") as dst:
        for info in z.infolist():
            data = z.read(info.filename)
            if info.filename == "modelDescription.xml":
                head, mark, tail = data.decode().partition(f'name="{name}"')
                declaration, end, rest = tail.partition("</ScalarVariable>")
                assert old in declaration
                data = (head + mark + declaration.replace(old, new) + end + rest).encode()
            dst.writestr(info, data)
    return out


@pytest.mark.parametrize("name, old, new, message", [
    ("method", '<Integer start="1"', '<Real start="1.5"',
     "modelDescription.xml: start of method = '1.5' is refused: it is declared Real, the "
     "FMU's method is Integer"),
    ("L0", 'start="0.15"', 'start="INF"', "L0 = inf must be > 0"),
])
def test_a_start_value_the_fmu_cannot_take_is_an_invalid_parameter(tmp_path, built_fmus, name,
                                                                   old, new, message):
    """A modelDescription edited by hand: refused at exitInitializationMode naming the
    variable and the value, never a crash."""
    bad = _edited_copy(built_fmus / "SoftArmPlant.fmu", tmp_path / "SoftArmPlant.fmu", name,
                       old, new)
    s = Slave(bad, name=f"bad-start-{name}")
    assert status_of(s.fmu.exitInitializationMode) == ERROR
    assert f"fmi2ExitInitializationMode: invalid parameters: {message}" in s.log_text(ERROR)
    s.close()


def test_a_two_section_loop_as_one_fmu_reproduces_softarm_run(tmp_path, fmus_2s):
    """export-fmu --sections 2 (issue #20.1): the study-2 passivity loop of the 2-section
    family as one FMU, in fmpy's simulate_fmu, against softarm run of the same loop's SSP:
    every plant position (6 q's and the tip) over the whole 0.5 s."""
    ref = _softarm_run(tmp_path, fmus_2s, 2, "passivity", 0.5, sections=2)
    fmu = _export(tmp_path, fmus_2s, 2, "passivity", "loop2.fmu", sections=2)
    positions = [f"plant.{v}" for v in vector("q", 6) + vector("tip")]
    res = simulate_fmu(str(fmu), stop_time=0.5, step_size=1e-3, output_interval=1e-3,
                       output=positions)
    assert len(res) == len(ref["time"]) == 501
    worst, where = _worst(ref, res, positions)
    assert worst <= 1e-9, where
    assert np.ptp(ref["plant.q[6]"]) > 1e-4  # section 2 moves
