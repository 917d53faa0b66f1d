"""User mistakes on the command line: one line naming the option and the value, exit code 2,
and nothing simulated (issue 10, classes 16 and 17). Argument checks cannot crash, so they
run in process through ``cosim.cli.main``; the output checks that simulate run in a child."""

from __future__ import annotations

import os
import shutil
import signal
import zipfile
from pathlib import Path

import pytest
from host_cases import (
    finish,
    loop_archive,
    read_csv,
    size,
    softarm,
    start,
    wait_for,
    write_archive,
)

from cosim.cli import main


@pytest.fixture(scope="module")
def ssp(built_fmus, tmp_path_factory):
    return loop_archive(tmp_path_factory.mktemp("cli") / "loop.ssp", built_fmus)


def _refusal(argv, capsys) -> str:
    """The one stderr line of a refused command (exit code 2 asserted)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refusals
        code = exc.code
    captured = capsys.readouterr()
    assert code == 2, captured.err
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


def _options(command: str, defaults: dict, extra: list[str]) -> list:
    """``[command, --option, value, ...]``: the defaults with ``extra``'s options replacing
    or added (an option takes the values up to the next option)."""
    options = dict(defaults)
    key = None
    for item in extra:
        if item.startswith("--"):
            key = item
            options[key] = []
        else:
            options[key] = [*options[key], item]
    argv = [command]
    for option, values in options.items():
        argv += [option, *(values if isinstance(values, list) else [values])]
    return argv


def _arg(command: str, option: str, text: str) -> str:
    return (f"softarm {command}: error: argument {option}: {text} "
            f"(see softarm {command} -h)")


RUN_CASES = [
    (["--stop", "inf"], _arg("run", "--stop", "'inf' must be a finite number")),
    (["--stop", "nan"], _arg("run", "--stop", "'nan' must be a finite number")),
    (["--stop", "-inf"], _arg("run", "--stop", "'-inf' must be a finite number")),
    (["--stop", "ten"], _arg("run", "--stop", "'ten' is not a number")),
    (["--step", "0"], _arg("run", "--step", "'0' must be > 0")),
    (["--step", "-1e-3"], _arg("run", "--step", "'-1e-3' must be > 0")),
    (["--step=-.5E2"], _arg("run", "--step", "'-.5E2' must be > 0")),
    (["--step", "inf"], _arg("run", "--step", "'inf' must be a finite number")),
    (["--step", "nan"], _arg("run", "--step", "'nan' must be a finite number")),
    (["--step", "1ms"], _arg("run", "--step", "'1ms' is not a number")),
    (["--output-interval", "0"], _arg("run", "--output-interval", "'0' must be >= 1")),
    (["--output-interval", "2.5"], _arg("run", "--output-interval", "'2.5' is not an integer")),
    (["--ordering", "random"], _arg("run", "--ordering", "invalid choice: 'random' "
                                    "(choose from 'feedthrough', 'jacobi')")),
    (["--stop", "-1"], "error: {ssp}: stop time -1.0 must be after the start time 0.0"),
    (["--stop", "0"], "error: {ssp}: stop time 0.0 must be after the start time 0.0"),
    (["--stop", "1e300", "--step", "1e-300"], "error: {ssp}: stop time 1e+300 is more than 2^53 "
     "steps of 1e-300 s after the start time 0.0: the times would repeat"),
]


@pytest.mark.parametrize("extra,message", RUN_CASES, ids=[" ".join(c[0]) for c in RUN_CASES])
def test_run_refuses_bad_numbers(extra, message, ssp, tmp_path, capsys):
    out = tmp_path / "out"
    assert _refusal(["run", ssp, *extra, "--out", out], capsys) == message.format(ssp=ssp)
    assert not out.exists()  # refused before anything was written


def test_run_refuses_an_unwritable_out_before_simulating(ssp, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert _refusal(["run", ssp, "--out", blocker / "out"], capsys) == (
        f"error: --out {blocker / 'out'}: cannot write there (Not a directory)")
    assert _refusal(["run", ssp, "--out", blocker], capsys) == (
        f"error: --out {blocker}: is a file, not a folder")


STUDY_CASES = [
    (["1", "--step", "0"], _arg("study", "--step", "'0' must be > 0")),
    (["4", "--step", "0"], _arg("study", "--step", "'0' must be > 0")),  # the variant too
    (["all", "--step", "-1"], _arg("study", "--step", "'-1' must be > 0")),
    (["1", "--step", "nan"], _arg("study", "--step", "'nan' must be a finite number")),
    (["1", "--stop", "inf"], _arg("study", "--stop", "'inf' must be a finite number")),
    (["1", "--stop", "-1"], _arg("study", "--stop", "'-1' must be > 0")),
    (["1", "--stop", "x"], _arg("study", "--stop", "'x' is not a number")),
    (["1", "--jobs", "0"], _arg("study", "--jobs", "'0' must be >= 1")),
    (["1", "--jobs", "two"], _arg("study", "--jobs", "'two' is not an integer")),
    (["4", "--seeds", "0"], _arg("study", "--seeds", "'0' must be >= 1")),
    (["all", "--seeds", "-2"], _arg("study", "--seeds", "'-2' must be >= 1")),
    (["4", "--seeds", "2.5"], _arg("study", "--seeds", "'2.5' is not an integer")),
    (["4", "--seed", "-1"], _arg("study", "--seed", "'-1' must be >= 0")),
    (["1", "--seed", "1.5"], _arg("study", "--seed", "'1.5' is not an integer")),
    (["4", "--seed", "2147483648"], _arg("study", "--seed", "'2147483648' must be <= "
                                         "2147483647")),
    (["4", "--seed", "2147483640", "--seeds", "10"], "error: seeds 2147483640 to 2147483649: "
     "2147483649 is beyond 2147483647, the largest seed (the sensor's seed is an FMI Integer)"),
    (["5"], "error: study 5 does not exist: choose one of [1, 2, 3, 4]"),
    (["one"], "error: study must be 1-4 or 'all', not 'one'"),
    (["1", "--controllers", "pdfl,foo"], "error: study 1 has no controller 'foo': choose one "
     "of kinematic, pdfl, passivity"),
    (["all", "--controllers", "foo"], "error: no study has the controller 'foo'"),
    (["4", "--step", "1e-300", "--stop", "1e300"], "error: stop time 1e+300 is more than "
     "2^53 steps of 1e-300 s after the start time 0.0: the times would repeat"),
]


@pytest.mark.parametrize("extra,message", STUDY_CASES, ids=[" ".join(c[0]) for c in STUDY_CASES])
def test_study_refuses_bad_arguments_before_any_run(extra, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert _refusal(["study", *extra, "--out", out], capsys) == message
    assert not (out / "metrics.csv").exists() and not (out / "runs.json").exists()


def test_study_refuses_an_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert _refusal(["study", "1", "--out", blocker], capsys) == (
        f"error: --out {blocker}: is a file, not a folder")


EXPORT_CASES = [
    (["--seed", "-1"], _arg("export-ssp", "--seed", "'-1' must be >= 0")),
    (["--seed", "1.5"], _arg("export-ssp", "--seed", "'1.5' is not an integer")),
    (["--seed", "4294967301"], _arg("export-ssp", "--seed", "'4294967301' must be <= "
                                    "2147483647")),
    (["--step", "0"], _arg("export-ssp", "--step", "'0' must be > 0")),
    (["--step", "inf"], _arg("export-ssp", "--step", "'inf' must be a finite number")),
    (["--study", "0"], _arg("export-ssp", "--study", "'0' must be >= 1")),
    (["--sections", "0"], _arg("export-ssp", "--sections", "'0' must be >= 1")),
    (["--sections", "2.5"], _arg("export-ssp", "--sections", "'2.5' is not an integer")),
    (["--study", "9"], "error: study 9 does not exist: choose one of [1, 2, 3, 4]"),
    (["--controller", "pid"], "error: study 4 has no controller 'pid': choose one of pdfl_hc, "
     "pdfl, passivity, adaptive, adaptive_sigma"),
]


@pytest.mark.parametrize("extra,message", EXPORT_CASES,
                         ids=[" ".join(c[0]) for c in EXPORT_CASES])
def test_export_ssp_refuses_bad_arguments(extra, message, tmp_path, capsys):
    argv = _options("export-ssp", {"--study": "4", "--controller": "adaptive_sigma",
                                   "--out": tmp_path / "x.ssp"}, extra)
    assert _refusal(argv, capsys) == message
    assert not (tmp_path / "x.ssp").exists()


@pytest.mark.parametrize("where", ["under-a-file", "a-folder", "missing-parent-of-file"])
def test_export_ssp_refuses_an_unwritable_out(where, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    target, message = {
        "under-a-file": (blocker / "x.ssp",
                         f"--out {blocker / 'x.ssp'}: folder {blocker}: is a file, not a "
                         "folder"),
        "a-folder": (tmp_path, f"--out {tmp_path}: is a folder, not a file"),
        "missing-parent-of-file": (blocker / "sub" / "x.ssp",
                                   f"--out {blocker / 'sub' / 'x.ssp'}: folder "
                                   f"{blocker / 'sub'}: cannot write there (Not a directory)"),
    }[where]
    argv = ["export-ssp", "--study", "1", "--controller", "pdfl", "--out", target]
    assert _refusal(argv, capsys) == f"error: {message}"


OPENLOOP_CASES = [
    (["--stop", "-1"], _arg("openloop", "--stop", "'-1' must be > 0")),
    (["--stop", "0"], _arg("openloop", "--stop", "'0' must be > 0")),
    (["--stop", "inf"], _arg("openloop", "--stop", "'inf' must be a finite number")),
    (["--stop", "two"], _arg("openloop", "--stop", "'two' is not a number")),
]


@pytest.mark.parametrize("extra,message", OPENLOOP_CASES,
                         ids=[" ".join(c[0]) for c in OPENLOOP_CASES])
def test_openloop_refuses_bad_arguments(extra, message, tmp_path, capsys):
    assert _refusal(["openloop", *extra, "--out", tmp_path / "o"], capsys) == message


def test_openloop_refuses_an_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert _refusal(["openloop", "--out", blocker], capsys) == (
        f"error: --out {blocker}: is a file, not a folder")


STABILITY_CASES = [
    (["--step", "-1"], _arg("stability", "--step", "'-1' must be > 0")),
    (["--step", "0"], _arg("stability", "--step", "'0' must be > 0")),
    (["--step", "inf"], _arg("stability", "--step", "'inf' must be a finite number")),
    (["--tip", "nan", "0", "0.2"], _arg("stability", "--tip", "'nan' must be a finite number")),
    (["--study", "x"], "error: --study 'x' must be 1-4 or 'all'"),
    (["--study", "9"], "error: study 9 does not exist: choose one of [1, 2, 3, 4]"),
    (["--controller", "pid"], "error: study 1 has no controller 'pid': choose one of "
     "kinematic, pdfl, passivity"),
    (["--h-star", "1,a,3"], "error: --h-star '1,a,3': 'a' is not a number"),
    (["--h-star", "1,2"],
     "error: --h-star '1,2': give path, zero or 3 forces h1,h2,... (one per actuator)"),
    (["--hysteresis", "up"], _arg("stability", "--hysteresis", "invalid choice: 'up' (choose "
                                  "from 'loading', 'unloading', 'frozen')")),
]


@pytest.mark.parametrize("extra,message", STABILITY_CASES,
                         ids=[" ".join(c[0]) for c in STABILITY_CASES])
def test_stability_refuses_bad_arguments(extra, message, tmp_path, capsys):
    argv = _options("stability", {"--study": "1", "--controller": "pdfl",
                                  "--out": tmp_path / "s"}, extra)
    assert _refusal(argv, capsys) == message


@pytest.mark.slow
def test_run_keeps_the_rows_when_the_out_folder_vanishes(built_fmus, tmp_path):
    """--out removed while the run streams into it: the rows are saved in the temporary
    folder instead, and the run says where (in a child: it simulates)."""
    ssp = loop_archive(tmp_path / "loop.ssp", built_fmus)
    out = tmp_path / "out"
    proc = start("run", ssp, "--stop", "1e6", "--out", out)
    part = out / "results.csv.part"
    wait_for(lambda: size(part) > 50_000, proc, what="rows streamed")
    shutil.rmtree(out)
    proc.send_signal(signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, err
    lines = err.strip().splitlines()
    assert lines[0].startswith(f"warning: could not write {out / 'results.csv'} (No such file "
                               "or directory); the ")
    rescued = lines[0].split(" rows were saved in ")[1].split(" instead")[0]
    n = int(lines[0].split("; the ")[1].split(" rows")[0])
    header, rows = read_csv(Path(rescued))
    assert header[0] == "time" and len(rows) == n > 0
    assert lines[-1] == f"interrupted at t = {float(rows[-1][0]):.9g} s; {n} rows kept in {rescued}"
    os.unlink(rescued)


@pytest.mark.slow
def test_run_cli_reports_an_fmu_refusing_its_parameters_in_one_line(built_fmus, tmp_path):
    """Kp[1] = -1 is refused by the FMU during initialization: a user mistake (exit 2, one
    line with the FMU's last error line), no results file."""
    ssp = loop_archive(tmp_path / "loop.ssp", built_fmus)
    with zipfile.ZipFile(ssp) as z:
        members = {n: z.read(n) for n in z.namelist()}
    ssd = members.pop("SystemStructure.ssd").decode()
    binding = ('<ssd:Component name="controller" type="application/x-fmu-sharedlibrary" '
               'source="resources/PDFLController.fmu">')
    assert binding in ssd
    ssd = ssd.replace('<ssv:Parameter name="hysteresis_compensation">',
                      '<ssv:Parameter name="Kp[1]"><ssv:Real value="-1.0" /></ssv:Parameter>'
                      '<ssv:Parameter name="hysteresis_compensation">')
    bad = write_archive(tmp_path / "bad.ssp", ssd, members)
    cli = softarm("run", bad, "--stop", "0.01", "--out", tmp_path / "out")
    assert cli.returncode == 2, cli.stderr
    lines = cli.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"error: {bad}: controller (PDFLController.fmu) returned fmi2Error from "), cli.stderr
    assert not (tmp_path / "out" / "results.csv").exists()


BENCH_CASES = [
    (["--calls", "0"], _arg("bench", "--calls", "'0' must be >= 1")),
    (["--repeats", "0"], _arg("bench", "--repeats", "'0' must be >= 1")),
    (["--repeats", "2.5"], _arg("bench", "--repeats", "'2.5' is not an integer")),
]


@pytest.mark.parametrize("extra,message", BENCH_CASES, ids=[" ".join(c[0]) for c in BENCH_CASES])
def test_bench_refuses_bad_counts(extra, message, capsys):
    assert _refusal(["bench", *extra], capsys) == message


@pytest.mark.parametrize("argv,message", [
    (["run"], "softarm run: error: the following arguments are required: system "
     "(see softarm run -h)"),
    (["launch"], "softarm: error: argument command: invalid choice: 'launch' (choose from "
     "'build', 'run', 'study', 'export-ssp', 'openloop', 'stability', 'bench'"),
    (["run", "x.ssp", "--speed", "2"], "softarm: error: unrecognized arguments: --speed 2 "
     "(see softarm -h)"),
], ids=["missing-system", "unknown-command", "unknown-option"])
def test_argparse_mistakes_are_one_line(argv, message, capsys):
    # the command list is compared up to 'bench': other subcommands may follow it
    line = _refusal(argv, capsys)
    assert line == message if argv != ["launch"] else line.startswith(message)


def test_run_of_a_missing_system_file(tmp_path, capsys):
    assert _refusal(["run", tmp_path / "nope.ssp"], capsys) == (
        f"error: system file not found: {tmp_path / 'nope.ssp'}")


def test_a_command_whose_extra_is_not_installed_names_the_extra(monkeypatch, tmp_path, capsys):
    """Without Dask (the campaign extra), softarm campaign said ModuleNotFoundError in a
    traceback; now one line, exit 2, nothing written."""
    import sys

    for name in ("distributed", "cosim.campaign.driver", "cosim.campaign.runner"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    out = tmp_path / "out"
    spec = Path(__file__).resolve().parents[2] / "campaigns" / "study2_two_sections.toml"
    assert _refusal(["campaign", spec, "--out", out], capsys) == (
        "error: softarm campaign needs the module 'distributed', which comes with the "
        "'campaign' extra: python3 -m pip install 'softarm-cosim[campaign]' (or -e "
        "\".[campaign]\" in a checkout)")
    assert not out.exists()


@pytest.fixture(scope="module")
def corrupt_plant(built_fmus, tmp_path_factory) -> Path:
    """A copy of the FMU folder whose SoftArmPlant.fmu is seven bytes of text."""
    folder = tmp_path_factory.mktemp("corrupt").resolve() / "fmus"
    shutil.copytree(built_fmus, folder)
    (folder / "SoftArmPlant.fmu").write_bytes(b"garbage")
    return folder


@pytest.mark.parametrize("argv", [
    ["openloop", "--stop", "0.01", "--out", "{tmp}/o"],
    ["export-ssp", "--study", "4", "--controller", "pdfl", "--out", "{tmp}/loop.ssp"],
    ["export-fmu", "--study", "4", "--controller", "pdfl", "--out", "{tmp}/loop.fmu"],
    ["stability", "--study", "1", "--controller", "pdfl", "--fmu-check", "--no-plots",
     "--out", "{tmp}/s"],
    ["bench", "--quick", "--quiet"],
], ids=lambda argv: argv[0])
def test_a_file_in_fmus_that_is_not_an_fmu_is_one_line(corrupt_plant, argv, tmp_path, capsys):
    """Every command that reads --fmus names the file and fmpy's reason, exit code 2 (before:
    openloop, export-ssp, stability --fmu-check and bench ended in a traceback)."""
    argv = [str(a).format(tmp=tmp_path) for a in argv] + ["--fmus", corrupt_plant]
    assert _refusal(argv, capsys) == (f"error: {corrupt_plant / 'SoftArmPlant.fmu'}: not a "
                                      "valid FMU (File is not a zip file)")


HUGE = "99999999999"  # a mistyped section count


@pytest.mark.parametrize("argv", [
    ["build", "--sections", HUGE, "--out", "{tmp}/f"],
    ["study", "2", "--sections", HUGE, "--out", "{tmp}/s"],
    ["stability", "--study", "1", "--controller", "pdfl", "--sections", HUGE, "--out", "{tmp}/s"],
    ["openloop", "--sections", HUGE, "--out", "{tmp}/o"],
    ["export-ssp", "--study", "1", "--controller", "pdfl", "--sections", HUGE,
     "--out", "{tmp}/l.ssp"],
    ["export-fmu", "--study", "1", "--controller", "pdfl", "--sections", HUGE,
     "--out", "{tmp}/l.fmu"],
    ["bench", "--quick", "--sections", "2", HUGE],
], ids=lambda argv: argv[0])
def test_a_section_count_beyond_the_bound_is_refused_by_every_command(argv, tmp_path, capsys):
    """A section count beyond MAX_SECTIONS = 100 (the 100-section family builds and steps) is
    refused by name before anything allocates (before: terabytes asked for, and a traceback
    from build, openloop and bench)."""
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert _refusal(argv, capsys) == _arg(argv[0], "--sections", f"'{HUGE}' must be <= 100")
    assert not any(tmp_path.iterdir())  # nothing written


def test_the_section_bound_is_checked_by_the_python_api_too():
    from cosim.runtime.build import MAX_SECTIONS
    from cosim.studies import scenarios

    assert MAX_SECTIONS == 100
    with pytest.raises(ValueError, match=r"^sections = 101 must be an integer from 1 to 100$"):
        scenarios.system(1, "pdfl", sections=101)
