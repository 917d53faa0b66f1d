"""``--fmus DIR`` and the default ./fmus (issue #12, point 3): relative to the working
directory, never created, a missing FMU named; build failures as one line."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fmi_testing import TEST_FMU_SCRIPTS

from cosim.cli import main
from cosim.runtime.build import fmu_scripts, fmu_sources
from cosim.runtime.ssp import write_ssp
from cosim.studies import convergence, scenarios

ROOT = Path(__file__).resolve().parents[1]
PROJECT = sorted(s.stem for s in fmu_scripts(fmu_sources()[0]))

COMMANDS = {
    "study": ["study", "1", "--stop", "0.1", "--out", "out"],
    "run": ["run", "loop.ssp", "--stop", "0.1", "--out", "out"],
    "export-ssp": ["export-ssp", "--study", "1", "--controller", "pdfl", "--out", "x.ssp"],
    "openloop": ["openloop", "--stop", "0.1", "--out", "out"],
    "stability": ["stability", "--study", "1", "--controller", "pdfl", "--no-plots", "--out",
                  "out"],
    "bench": ["bench", "--quick"],
    "campaign": ["campaign", str(ROOT / "campaigns" / "study2_robustness.toml"), "--out", "c"],
}


def _missing(folder: Path, name: str) -> str:
    return (f"error: --fmus {name}: {folder / name} does not exist; build the FMUs there with "
            f"'softarm build --out {name}'\n")


@pytest.fixture
def cwd(tmp_path, monkeypatch, built_fmus):
    """An empty working directory holding only a study-1 SSP archive (for ``run``)."""
    write_ssp(scenarios.system(1, "pdfl"), built_fmus, tmp_path / "loop.ssp")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_missing_fmus_folder_is_one_line_and_exit_2_and_is_not_created(cwd, capsys,
                                                                        command):
    if command == "campaign":
        pytest.importorskip("distributed")
    assert main([*COMMANDS[command], "--fmus", "no_fmus"]) == 2
    assert capsys.readouterr().err == _missing(cwd, "no_fmus")
    assert not (cwd / "no_fmus").exists() and not (cwd / "fmus").exists()


def test_the_convergence_tool_too(cwd, capsys):
    with pytest.raises(SystemExit) as info:
        convergence.main(["--fmus", "no_fmus", "--stop", "0.1"])
    assert info.value.code == 2
    assert capsys.readouterr().err == _missing(cwd, "no_fmus")
    assert not (cwd / "no_fmus").exists()


@pytest.mark.slow
def test_relative_fmus_is_taken_from_the_working_directory(cwd, capsys, built_fmus):
    (cwd / "mine").mkdir()
    for name in ("SoftArmPlant", "PDFLController", "TrajectoryGenerator"):
        shutil.copy2(built_fmus / f"{name}.fmu", cwd / "mine")
    assert main([*COMMANDS["export-ssp"], "--fmus", "mine"]) == 0
    assert (cwd / "x.ssp").is_file()
    # a loop needing an FMU the folder lacks: named, exit 2, nothing built there
    assert main(["export-ssp", "--study", "4", "--controller", "pdfl", "--out", "y.ssp",
                 "--fmus", "mine"]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: --fmus mine: no Sensor.fmu, HighGainObserver.fmu in {cwd / 'mine'};"
                   " build the FMUs there with 'softarm build --out mine'\n")
    assert sorted(p.name for p in (cwd / "mine").iterdir()) == [
        "PDFLController.fmu", "SoftArmPlant.fmu", "TrajectoryGenerator.fmu"]
    (cwd / "file").write_text("")
    assert main([*COMMANDS["export-ssp"], "--fmus", "file"]) == 2
    assert capsys.readouterr().err.startswith(f"error: --fmus file: {cwd / 'file'} is not a "
                                              "folder;")


@pytest.mark.slow
def test_without_fmus_the_default_folder_is_built_in_the_working_directory(cwd, capsys):
    assert main([*COMMANDS["export-ssp"], "--quiet"]) == 0
    assert capsys.readouterr().err == (f"building {len(PROJECT)} FMUs into {cwd / 'fmus'} "
                                       "(no --fmus given)\n")
    assert sorted(p.stem for p in (cwd / "fmus").glob("*.fmu")) == PROJECT  # no Gain
    assert main([*COMMANDS["export-ssp"]]) == 0  # up to date: not rebuilt
    assert capsys.readouterr().err == ""


def test_build_failures_are_one_line(cwd, capsys, monkeypatch):
    """A compiler that fails (the shim cannot be built): exit 1 and one line, from
    ``softarm build`` and from a command building ./fmus on demand; an unknown name: 2."""
    monkeypatch.setenv("CC", "false")
    assert main(["build", "--out", "built", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: compiling fmi_shim.c failed") and err.count("\n") == 1
    assert main([*COMMANDS["export-ssp"], "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("building ")
    assert err[1].startswith("error: building the FMUs failed: compiling fmi_shim.c failed")
    assert len(err) == 2 and not (cwd / "x.ssp").exists()
    monkeypatch.delenv("CC")
    assert main(["build", "NoSuchFmu", "Gain"]) == 2
    assert capsys.readouterr().err == (
        f"error: no FMU script ['NoSuchFmu', 'Gain'] in {fmu_sources()[0]} (known: "
        f"{', '.join(PROJECT)})\n")
    assert (TEST_FMU_SCRIPTS / "Gain.py").is_file()  # the test FMU lives with the tests


def test_version_comes_from_the_package_metadata(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"softarm {version('softarm-cosim')}\n"
