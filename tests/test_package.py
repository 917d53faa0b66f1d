"""The installed package, as a new user gets it (issue #12, point 3).

Builds a wheel from a copy of the sources, installs it (not editable) into a fresh venv
without the system's site-packages (the editable install of the checkout lives there), and
from an empty folder runs ``softarm build --out fmus``, a short study, ``stability``,
``export-ssp`` and ``run``, checking their outputs against the checkout's own code and
that nothing was written outside the folder. Slow (about a minute; the venv's dependencies
come from pip's indexes and cache): one module, marked ``package``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the test extra's tomli
    import tomli as tomllib

from cosim.runtime.build import fmu_scripts
from cosim.runtime.system import vector

# a fresh venv from pip's indexes and its own HOME and TMPDIR: alone on the machine
pytestmark = [pytest.mark.package, pytest.mark.slow, pytest.mark.serial]

ROOT = Path(__file__).resolve().parents[1]
#: what a wheel is built from (the rest of the checkout is not part of the package)
SOURCES = ["pyproject.toml", "README.md", "components", "cosim"]
INSTALL_TIMEOUT = 600  # s: pip may have to fetch dependencies missing from its cache
COMMAND_TIMEOUT = 300  # s


def _check(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, f"{result.args}:\n{result.stdout}\n{result.stderr}"
    return result


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A fresh venv with the wheel of this checkout installed in it; returns its bin/."""
    base = tmp_path_factory.mktemp("package")
    src = base / "src"
    src.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns(
                "__pycache__", "*.pyc", "*.egg-info", "build"))
        else:
            shutil.copy2(path, src / name)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    _check(subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                           "-w", str(base / "wheel"), str(src)], capture_output=True,
                          text=True, env=env, timeout=INSTALL_TIMEOUT))
    wheel, = (base / "wheel").glob("softarm_cosim-*.whl")
    _check(subprocess.run([sys.executable, "-m", "venv", str(base / "venv")],
                          capture_output=True, text=True, timeout=INSTALL_TIMEOUT))
    bin_dir = base / "venv" / "bin"
    _check(subprocess.run([str(bin_dir / "python"), "-m", "pip", "install", "-q", str(wheel)],
                          capture_output=True, text=True, env=env, timeout=INSTALL_TIMEOUT))
    return bin_dir


class User:
    """Runs ``softarm`` from the venv in ``cwd``, with its own HOME and TMPDIR."""

    def __init__(self, bin_dir: Path, base: Path) -> None:
        self.bin_dir = bin_dir
        self.cwd, self.home, self.tmp = base / "work", base / "home", base / "tmp"
        for folder in (self.cwd, self.home, self.tmp):
            folder.mkdir()
        # the user's own HOME, so XDG_CACHE_HOME (the kernel cache) must not point elsewhere
        self.env = {k: v for k, v in os.environ.items()
                    if k not in ("PYTHONPATH", "XDG_CACHE_HOME")}
        self.env |= {"HOME": str(self.home), "TMPDIR": str(self.tmp),
                     "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}

    def __call__(self, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
        result = subprocess.run([str(self.bin_dir / "softarm"), *args], cwd=cwd or self.cwd,
                                env=self.env, capture_output=True, text=True,
                                timeout=COMMAND_TIMEOUT, stdin=subprocess.DEVNULL)
        assert "Traceback" not in result.stderr, result.stderr
        return result

    def python(self, code: str) -> str:
        return _check(subprocess.run([str(self.bin_dir / "python"), "-c", code], cwd=self.cwd,
                                     env=self.env, capture_output=True, text=True,
                                     timeout=COMMAND_TIMEOUT)).stdout.strip()


def _columns(path: Path, names: list[str]) -> np.ndarray:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    index = [rows[0].index(n) for n in names]
    return np.array([[float(r[i]) for i in index] for r in rows[1:]])


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def test_the_installed_package_works_from_an_empty_folder(venv, tmp_path, built_fmus):
    user = User(venv, tmp_path)
    work = user.cwd
    root_before = set(os.listdir("/"))

    # the package, not the checkout, and its version from the package metadata
    assert user.python("import cosim, softarm; print(cosim.__file__); print(softarm.__file__)"
                       ).splitlines() == [
        str(venv.parent / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
            / "site-packages" / p / "__init__.py") for p in ("cosim", "softarm")]
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert _check(user("--version")).stdout.strip() == f"softarm {version}"

    # build: every project FMU, no test FMU; progress lines on a non-terminal stderr
    built = _check(user("build", "--out", "fmus"))
    project = sorted(s.stem for s in fmu_scripts(ROOT / "components" / "fmus"))
    assert "Gain" not in project
    assert sorted(p.stem for p in (work / "fmus").glob("*.fmu")) == project
    progress = built.stderr.splitlines()
    assert progress[0].startswith(f"building {len(project)} FMUs:   0%|")
    assert progress[-1].startswith(f"building {len(project)} FMUs: 100%|")
    assert f"{len(project)}/{len(project)} FMUs" in progress[-1] and "\r" not in built.stderr

    # a prebuilt folder that is not there: one line, exit 2, nothing created
    missing = user("study", "1", "--stop", "0.1", "--fmus", "no_such_folder")
    assert missing.returncode == 2
    assert missing.stderr == (f"error: --fmus no_such_folder: {work / 'no_such_folder'} does "
                              "not exist; build the FMUs there with 'softarm build --out "
                              "no_such_folder'\n")
    assert not (work / "no_such_folder").exists()
    at_root = "/softarm_test_no_such_fmus"
    assert user("export-ssp", "--study", "1", "--controller", "pdfl", "--out", "x.ssp",
                "--fmus", at_root).returncode == 2
    assert not Path(at_root).exists() and not (work / "x.ssp").exists()

    # a short study with the prebuilt FMUs: the same loop as the checkout computes
    study = _check(user("study", "1", "--stop", "1", "--controllers", "pdfl", "--fmus", "fmus",
                        "--out", "out"))
    lines = [ln for ln in study.stderr.splitlines() if ln.startswith("study 1:")]
    assert lines[0].startswith("study 1:   0%|") and lines[-1].startswith("study 1: 100%|")
    metrics, = csv.DictReader(open(work / "out" / "metrics.csv", newline=""))
    assert (metrics["study"], metrics["controller"]) == ("1", "pdfl")
    assert np.isfinite(float(metrics["rms_transient_m"]))
    q = vector("plant.q")
    installed = _columns(work / "out" / "study1_pdfl.csv", ["time", *q])
    from cosim.studies.paper import run_one

    _, checkout = run_one(1, "pdfl", str(built_fmus), 1e-3, 1.0, None)
    assert installed.shape == (1001, 4)
    np.testing.assert_allclose(installed, checkout.table(["time", *q]), rtol=0, atol=1e-9)

    # the stability analysis: the checkout's poles
    stability = _check(user("stability", "--study", "1", "--controller", "pdfl", "--json",
                            "--no-plots", "--out", "stability"))
    summary = json.loads(stability.stdout)
    from cosim.analysis.stability import analyse

    expected = analyse(1, "pdfl").summary(1e-3)
    assert summary["stable"] is expected["stable"] is True
    np.testing.assert_allclose(summary["poles"], expected["poles"], rtol=1e-9, atol=1e-9)
    assert (work / "stability" / "study1_pdfl.json").is_file()

    # export-ssp, then run it: the study's trajectory again
    _check(user("export-ssp", "--study", "1", "--controller", "pdfl", "--out", "loop.ssp",
                "--fmus", "fmus"))
    with zipfile.ZipFile(work / "loop.ssp") as z:
        members = set(z.namelist())
    assert "SystemStructure.ssd" in members
    assert {f"resources/{m}.fmu" for m in ("SoftArmPlant", "PDFLController",
                                           "TrajectoryGenerator")} <= members
    run = _check(user("run", "loop.ssp", "--stop", "0.5", "--out", "run"))
    assert json.loads((work / "run" / "run.json").read_text())["status"] == "completed"
    ran = _columns(work / "run" / "results.csv", ["time", *q])
    assert ran.shape == (501, 4)
    np.testing.assert_allclose(ran, installed[:501], rtol=0, atol=1e-12)
    assert run.stdout.startswith("study1_pdfl: 501 rows")
    # on two threads (the lanes' C source is part of the package): the same rows
    _check(user("run", "loop.ssp", "--stop", "0.5", "--out", "run2", "--threads", "2"))
    assert json.loads((work / "run2" / "run.json").read_text())["threads"] == 2
    assert ((work / "run2" / "results.csv").read_text()
            == (work / "run" / "results.csv").read_text())

    # without --fmus: ./fmus of the working directory, built on demand (quietly here)
    fresh = work / "fresh"
    fresh.mkdir()
    on_demand = _check(user("export-ssp", "--study", "1", "--controller", "pdfl", "--out",
                            "loop.ssp", "--quiet", cwd=fresh))
    assert on_demand.stderr == (f"building {len(project)} FMUs into {fresh / 'fmus'} "
                                "(no --fmus given)\n")
    assert sorted(p.stem for p in (fresh / "fmus").glob("*.fmu")) == project
    again = _check(user("export-ssp", "--study", "1", "--controller", "pdfl", "--out",
                        "loop2.ssp", cwd=fresh))
    assert again.stderr == ""  # up to date: nothing rebuilt

    # nothing outside the folder: not at the root, not in TMPDIR, in HOME only matplotlib's
    # own font cache (written by matplotlib on its first import, not by the package) and the
    # FMUs' compiled-kernel cache, the one per-user folder the package writes (#13, README)
    assert set(os.listdir("/")) == root_before
    assert _files(user.home / ".cache" / "softarm-cosim" / "numba")  # filled by the build
    assert _files(user.tmp) == set()
    assert {f for f in _files(user.home) if "matplotlib" not in f
            and not f.startswith(".cache/softarm-cosim")} <= {".cache", ".config"}
