"""Broken system files (.ssd and .ssp): each refused with one line naming the culprit, before
anything is instantiated; the parts of an archive that the .ssd does not reference are never
extracted, and nothing is left in the temporary folder (issue 10, classes 3, 10 and 17)."""

from __future__ import annotations

import re
import zipfile

import pytest
from host_cases import (
    child_env,
    loop_archive,
    loop_ssd,
    read_csv,
    scratch_folders,
    softarm,
    without_binaries,
    write_archive,
)

from cosim.runtime import scratch
from cosim.runtime.master import AlgebraicLoopError, Master
from cosim.runtime.ssp import SSPError, read_system, ssd_xml
from cosim.runtime.system import ComponentSpec, SystemSpec, connect

SEED = '<ssv:Parameter name="seed">\n                    <ssv:Integer value="1" />'
HYST = '<ssv:Parameter name="hysteresis">\n                    <ssv:Boolean value="true" />'
G1 = '<ssv:Parameter name="g1">\n                    <ssv:Real value="1000.0" />'
TAU1 = ('<ssd:Connection startElement="controller" startConnector="tau[1]" '
        'endElement="plant" endConnector="tau[1]" />')
STOP = 'stopTime="10.0"'
STEP = 'stepSize="0.001"'

# (id, text replaced, replacement, the error message after "<file>: ")
SSD_CASES = [
    ("duplicate-name", 'name="observer" type=', 'name="sensor" type=',
     "two components are named 'sensor'"),
    ("two-drivers", TAU1, TAU1 + TAU1.replace('startElement="controller"',
                                               'startElement="trajectory"')
     .replace('startConnector="tau[1]"', 'startConnector="q_d[1]"'),
     "system 'study4_adaptive_sigma': input plant.tau[1] is driven by two connections "
     "(controller.tau[1] -> plant.tau[1]; trajectory.q_d[1] -> plant.tau[1])"),
    ("same-connection-twice", TAU1, TAU1 + TAU1,
     "system 'study4_adaptive_sigma': input plant.tau[1] is driven by two connections "
     "(controller.tau[1] -> plant.tau[1]; controller.tau[1] -> plant.tau[1])"),
    ("integer-text-2.7", SEED, SEED.replace('value="1"', 'value="2.7"'),
     "parameter sensor.seed = '2.7' is not a valid Integer value"),
    ("integer-text-word", SEED, SEED.replace('value="1"', 'value="one"'),
     "parameter sensor.seed = 'one' is not a valid Integer value"),
    ("boolean-text-0.5", HYST, HYST.replace('value="true"', 'value="0.5"'),
     "parameter plant.hysteresis = '0.5' is not a valid Boolean value"),
    ("boolean-text-yes", HYST, HYST.replace('value="true"', 'value="yes"'),
     "parameter plant.hysteresis = 'yes' is not a valid Boolean value"),
    ("real-text-word", G1, G1.replace('value="1000.0"', 'value="fast"'),
     "parameter observer.g1 = 'fast' is not a valid Real value"),
    ("real-text-empty", G1, G1.replace('value="1000.0"', 'value=""'),
     "parameter observer.g1 = '' is not a valid Real value"),
    ("real-no-value", G1, G1.replace('value="1000.0"', ''),
     "parameter observer.g1: the Real value has no 'value' attribute"),
    ("parameter-twice", G1, G1 + '</ssv:Parameter>' + G1,
     "parameter observer.g1 is given twice"),
    ("stop-word", STOP, 'stopTime="ten"', "DefaultExperiment stopTime = 'ten' is not a number"),
    ("stop-inf", STOP, 'stopTime="inf"', "DefaultExperiment stopTime = 'inf' must be a "
     "finite number"),
    ("stop-nan", STOP, 'stopTime="nan"', "DefaultExperiment stopTime = 'nan' must be a "
     "finite number"),
    ("start-word", 'startTime="0.0"', 'startTime="soon"',
     "DefaultExperiment startTime = 'soon' is not a number"),
    ("step-word", STEP, 'stepSize="tiny"', "Master annotation stepSize = 'tiny' is not a number"),
    ("step-zero", STEP, 'stepSize="0"', "the communication step 0.0 must be > 0"),
    ("step-negative", STEP, 'stepSize="-0.001"', "the communication step -0.001 must be > 0"),
    ("no-source", 'source="', 'nosource="', "component 'trajectory' has no source (the FMU "
     "it instantiates)"),
    ("no-name", 'name="trajectory" type=', 'type=', "a component has no name"),
    ("sub-system", '<ssd:Elements>', '<ssd:Elements><ssd:System name="inner" />',
     "element {http://ssp-standard.org/SSP1/SystemStructureDescription}System (sub-systems "
     "are not supported)"),
    ("not-xml", '</ssd:SystemStructureDescription>', '', None),
]


@pytest.fixture(scope="module")
def base_ssd(built_fmus):
    return loop_ssd(built_fmus)


@pytest.mark.parametrize("case", SSD_CASES, ids=[c[0] for c in SSD_CASES])
def test_broken_ssd_is_refused_naming_the_culprit(case, base_ssd, tmp_path):
    name, old, new, message = case
    assert old in base_ssd, name
    path = tmp_path / "loop.ssd"
    path.write_text(base_ssd.replace(old, new, 1))
    with pytest.raises(SSPError) as info:
        read_system(path)
    if message is None:
        assert str(info.value).startswith(f"{path}: not valid XML: ")
    else:
        assert str(info.value) == f"{path}: {message}"


# refused by the master's check (the model descriptions know the types), before instantiating
TYPE_CASES = [
    ("seed-real-2.7", SEED, SEED.replace('<ssv:Integer value="1" />', '<ssv:Real value="2.7" />'),
     "parameter sensor.seed = 2.7 is not an integer (the parameter is Integer)"),
    ("seed-boolean", SEED, SEED.replace('<ssv:Integer value="1" />',
                                        '<ssv:Boolean value="true" />'),
     "parameter sensor.seed = True is not an integer (the parameter is Integer)"),
    ("hysteresis-real-0.5", HYST, HYST.replace('<ssv:Boolean value="true" />',
                                               '<ssv:Real value="0.5" />'),
     "parameter plant.hysteresis = 0.5 is not a Boolean (true or false)"),
    ("hysteresis-integer-1", HYST, HYST.replace('<ssv:Boolean value="true" />',
                                                '<ssv:Integer value="1" />'),
     "parameter plant.hysteresis = 1 is not a Boolean (true or false)"),
    ("g1-boolean", G1, G1.replace('<ssv:Real value="1000.0" />', '<ssv:Boolean value="true" />'),
     "parameter observer.g1 = True is not a number (the parameter is Real)"),
    ("unknown-parameter", '<ssv:Parameter name="g1">', '<ssv:Parameter name="g9">',
     "component 'observer': HighGainObserver.fmu has no variable 'g9'"),
    ("parameter-is-output", '<ssv:Parameter name="g1">', '<ssv:Parameter name="q_hat[1]">',
     "parameter observer.q_hat[1]: HighGainObserver.fmu declares it continuous output, "
     "which cannot be set"),
    ("unknown-output", TAU1, TAU1.replace('startConnector="tau[1]"', 'startConnector="tau[9]"'),
     "connection controller.tau[9] -> plant.tau[1]: tau[9] is not a Real output of controller"),
    ("unknown-input", TAU1, TAU1.replace('endConnector="tau[1]"', 'endConnector="force"'),
     "connection controller.tau[1] -> plant.force: force is not a Real input of plant"),
    ("input-as-source", TAU1, TAU1.replace('startConnector="tau[1]"',
                                           'startConnector="q[1]"'),
     "connection controller.q[1] -> plant.tau[1]: q[1] is not a Real output of controller"),
    ("unknown-component", TAU1, TAU1.replace('endElement="plant"', 'endElement="arm"'),
     "connection controller.tau[1] -> arm.tau[1]: system 'study4_adaptive_sigma' has no "
     "component 'arm'"),
]


@pytest.mark.parametrize("case", TYPE_CASES, ids=[c[0] for c in TYPE_CASES])
def test_wrong_type_or_name_is_refused_before_instantiation(case, base_ssd, built_fmus,
                                                            tmp_path):
    name, old, new, message = case
    assert old in base_ssd, name
    path = tmp_path / "loop.ssd"
    path.write_text(base_ssd.replace(old, new, 1))
    try:
        system, _ = read_system(path)
    except SSPError as exc:  # a connection to a missing component: the reader knows
        assert str(exc) == f"{path}: {message}"
        return
    with pytest.raises(ValueError) as info:
        Master(system, built_fmus).check()
    assert str(info.value) == message


def test_integral_real_for_an_integer_is_accepted(base_ssd, built_fmus, tmp_path):
    """2.0 for seed loses nothing: accepted, like the Integer 2."""
    path = tmp_path / "loop.ssd"
    path.write_text(base_ssd.replace(SEED, SEED.replace('<ssv:Integer value="1" />',
                                                        '<ssv:Real value="2.0" />')))
    system, _ = read_system(path)
    assert Master(system, built_fmus).check() == []


# -- archives --------------------------------------------------------------------------
def _plant(built_fmus):
    return built_fmus / "SoftArmPlant.fmu"


ARCHIVE_CASES = [
    ("corrupt-fmu", {"resources/SoftArmPlant.fmu": b"this is not a zip"},
     r"component 'plant': .*/resources/SoftArmPlant.fmu: not a valid FMU \(.*\)"),
    ("truncated-fmu", "truncated",
     r"component 'plant': .*/resources/SoftArmPlant.fmu: not a valid FMU \(.*\)"),
    ("fmu-without-binaries", "nobinaries",
     r"component 'plant': SoftArmPlant.fmu has no binary for linux64 "
     r"\(binaries/linux64/SoftArmPlant.so\)"),
]


@pytest.mark.parametrize("case", ARCHIVE_CASES, ids=[c[0] for c in ARCHIVE_CASES])
@pytest.mark.slow
def test_bad_fmu_inside_an_ssp_is_a_one_line_error_exit_2(case, built_fmus, tmp_path):
    name, replace, pattern = case
    if replace == "truncated":
        replace = {"resources/SoftArmPlant.fmu": _plant(built_fmus).read_bytes()[:5000]}
    elif replace == "nobinaries":
        replace = {"resources/SoftArmPlant.fmu": without_binaries(_plant(built_fmus))}
    ssp = loop_archive(tmp_path / "loop.ssp", built_fmus, replace=replace)
    cli = softarm("run", ssp, "--stop", "0.01", "--out", tmp_path / "out")
    assert cli.returncode == 2, cli.stderr
    lines = cli.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in cli.stderr, cli.stderr
    assert re.fullmatch(f"error: {re.escape(str(ssp))}: {pattern}", lines[0]), lines[0]


ARCHIVE_LAYOUT_CASES = [
    ("source-outside", '"resources/SoftArmPlant.fmu"', '"../SoftArmPlant.fmu"',
     "component 'plant': member '../SoftArmPlant.fmu' would be extracted outside its folder"),
    ("source-absolute", '"resources/SoftArmPlant.fmu"', '"/etc/SoftArmPlant.fmu"',
     "component 'plant': member '/etc/SoftArmPlant.fmu' would be extracted outside its folder"),
    ("source-missing", '"resources/SoftArmPlant.fmu"', '"resources/Arm.fmu"',
     "component 'plant': source 'resources/Arm.fmu' is not in the archive"),
]


@pytest.mark.parametrize("case", ARCHIVE_LAYOUT_CASES, ids=[c[0] for c in ARCHIVE_LAYOUT_CASES])
def test_archive_sources_stay_inside_the_archive(case, built_fmus, tmp_path):
    name, old, new, message = case
    good = loop_archive(tmp_path / "good.ssp", built_fmus)
    with zipfile.ZipFile(good) as z:
        ssd = z.read("SystemStructure.ssd").decode()
        members = {n: z.read(n) for n in z.namelist() if n != "SystemStructure.ssd"}
    assert old in ssd
    path = write_archive(tmp_path / "bad.ssp", ssd.replace(old, new), members)
    with pytest.raises(SSPError) as info:
        read_system(path)
    assert str(info.value) == f"{path}: SystemStructure.ssd: {message}"


def test_archive_without_ssd_and_not_a_zip(tmp_path):
    path = tmp_path / "empty.ssp"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("readme.txt", "no system here")
    with pytest.raises(SSPError, match=r"^.*empty.ssp: no SystemStructure.ssd in the archive$"):
        read_system(path)


def test_only_referenced_members_are_extracted(built_fmus, tmp_path):
    """A 64 MiB unused member (a few kB compressed) and a member named '../evil' are
    never written; only the .ssd's FMUs are, and the folder goes at scratch clean-up."""
    ssp = loop_archive(tmp_path / "loop.ssp", built_fmus,
                       extra={"unused/zeros.bin": bytes(64 * 2**20), "../evil": b"x"})
    system, base = read_system(ssp)
    extracted = sorted(str(p.relative_to(base)) for p in base.rglob("*") if p.is_file())
    assert extracted == ["resources/PDFLController.fmu", "resources/SoftArmPlant.fmu",
                         "resources/TrajectoryGenerator.fmu"]
    scratch.remove(base)
    assert not base.exists()


def test_extraction_is_bounded_by_what_is_written_not_what_the_zip_claims(tmp_path):
    archive = tmp_path / "bomb.zip"
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("a.bin", bytes(3000))
    with pytest.raises(scratch.ArchiveError) as info:
        scratch.extract(archive, tmp_path / "dest", limit=2000)
    assert str(info.value) == f"{archive}: extracting a.bin exceeds the limit of 2000 bytes"


@pytest.mark.slow
def test_undriven_input_is_warned_about(built_fmus, tmp_path):
    """plant.tau[2] without its connection: the run goes on (exit 0), with one warning."""
    ssd = loop_ssd(built_fmus, 1, "pdfl")
    con = ('<ssd:Connection startElement="controller" startConnector="tau[2]" '
           'endElement="plant" endConnector="tau[2]" />')
    assert con in ssd
    path = tmp_path / "loop.ssd"
    path.write_text(ssd.replace(con, ""))
    cli = softarm("run", path, "--stop", "0.01", "--out", tmp_path / "out")
    assert cli.returncode == 0, cli.stderr
    assert cli.stderr.strip() == (f"warning: {path}: input plant.tau[2] is not connected: it "
                                  "keeps its start value 0")


COMMANDS = {
    "run": lambda ssp, out: ["run", ssp, "--stop", "0.05", "--out", out],
    "run-refused": lambda ssp, out: ["run", ssp, "--stop", "-1", "--out", out],
    "run-bad-parameter": "bad",
    "export-ssp": lambda ssp, out: ["export-ssp", "--study", "1", "--controller", "pdfl",
                                    "--out", out / "x.ssp"],
    "study": lambda ssp, out: ["study", "1", "--controllers", "pdfl", "--stop", "0.05",
                               "--out", out, "--no-report"],
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.slow
def test_no_temporary_folder_is_left_behind(command, built_fmus, tmp_path):
    """Each command with its own empty TMPDIR: empty again when it has ended."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    ssp = loop_archive(tmp_path / "loop.ssp", built_fmus)
    out = tmp_path / "out"
    if command == "run-bad-parameter":
        with zipfile.ZipFile(ssp) as z:
            members = {n: z.read(n) for n in z.namelist()}
        ssd = members.pop("SystemStructure.ssd").decode().replace(
            '<ssv:Boolean value="false" />', '<ssv:Real value="0.5" />', 1)
        ssp = write_archive(tmp_path / "bad.ssp", ssd, members)
        args = ["run", ssp, "--stop", "0.05", "--out", out]
    else:
        args = COMMANDS[command](ssp, out)
    args += ["--fmus", built_fmus]
    cli = softarm(*args, env=child_env(TMPDIR=str(tmpdir)))
    expected = {"run": 0, "run-refused": 2, "run-bad-parameter": 2, "export-ssp": 0,
                "study": 0}[command]
    assert cli.returncode == expected, cli.stderr
    assert scratch_folders(tmpdir) == []
    if command == "run":
        header, rows = read_csv(out / "results.csv")
        assert len(rows) == 51 and header[0] == "time"


# -- algebraic loops (issue 21.2) --------------------------------------------------------
def _gain_system(names, links):
    """Gains (``C`` with k = -1, which its FMU refuses at initialisation) whose y feeds the
    next one's u along ``links``: a cycle of direct feedthrough (y = k u)."""
    components = [ComponentSpec(n, "Gain", {"k": -1.0} if n == "C" else {})
                  for n in names]
    return SystemSpec("gains", components,
                      [c for a, b in links for c in connect(a, "y", b, "u")],
                      stop_time=0.1, step=0.01)


def _loop_connections(links):
    return "; ".join(f"{a}.y[{i}] -> {b}.u[{i}]" for a, b in links for i in (1, 2, 3))


@pytest.mark.slow
def test_algebraic_loop_in_a_system_file_is_one_line_exit_2_before_instantiation(
        built_fmus, tmp_path):
    """Two Gains feeding each other's u: one line naming the blocks and every connection of
    the cycle and what breaks it, exit 2; refused before any FMU is instantiated (C's k = -1
    would fail its initialisation), so --out is not even created and TMPDIR stays empty;
    --ordering jacobi runs it (and then meets the refused k)."""
    links = [("B", "C"), ("C", "B")]
    path = tmp_path / "gains.ssd"
    path.write_text(ssd_xml(_gain_system(["B", "C"], links), built_fmus,
                            source_prefix=f"{built_fmus}/"))
    tmpdir, out = tmp_path / "tmp", tmp_path / "out"
    tmpdir.mkdir()
    cli = softarm("run", path, "--out", out, env=child_env(TMPDIR=str(tmpdir)))
    assert (cli.returncode, cli.stdout) == (2, ""), cli.stderr
    assert cli.stderr == (
        f"error: {path}: algebraic loop through direct-feedthrough blocks B -> C -> B: each "
        "output depends on an input at the same instant (connections: "
        f"{_loop_connections(links)}); --ordering jacobi breaks it (each block then reads "
        "the outputs of the previous step), or remove one of these connections\n")
    assert not out.exists() and scratch_folders(tmpdir) == []
    jacobi = softarm("run", path, "--ordering", "jacobi", "--out", out,
                     env=child_env(TMPDIR=str(tmpdir)))
    assert jacobi.returncode == 2 and "k = -1 must be > 0" in jacobi.stderr, jacobi.stderr


@pytest.mark.parametrize("names, links, cycle", [
    (["A", "B", "C"], [("A", "B"), ("B", "C"), ("C", "A")], ("A", "B", "C", "A")),
    (["A", "B", "C"], [("C", "B"), ("B", "A"), ("A", "C")], ("A", "C", "B", "A")),
    (["B"], [("B", "B")], ("B", "B")),
], ids=["three-blocks", "three-blocks-reversed", "one-block-feeding-itself"])
def test_algebraic_loop_names_the_cycle_in_the_direction_of_the_data(names, links, cycle,
                                                                    built_fmus):
    """Master.check() finds the cycle from the model descriptions (nothing instantiated):
    the blocks in the order the data flows, every connection of the cycle."""
    master = Master(_gain_system(names, links), built_fmus)
    with pytest.raises(AlgebraicLoopError) as info:
        master.check()
    ordered = [(a, b) for a, b in zip(cycle, cycle[1:])]
    assert str(info.value) == (
        f"algebraic loop through direct-feedthrough blocks {' -> '.join(cycle)}: each output "
        f"depends on an input at the same instant (connections: {_loop_connections(ordered)})")
    assert info.value.components == cycle and len(info.value.connections) == 3 * len(links)
    assert Master(master.system, built_fmus, ordering="jacobi").check() == []
