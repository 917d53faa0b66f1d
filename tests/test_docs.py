"""The documentation site (issue 12, point 7): ``mkdocs build --strict`` on real built FMUs and
a real study output, the generated FMU reference, and the pages' runnable examples."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description

from cosim.docsite.fmu_reference import COLUMNS, cell, fmu_section, reference_page
from cosim.runtime.build import fmu_scripts
from cosim.studies.paper import run_study

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the test extra brings tomli
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _env(**extra) -> dict:
    path = os.pathsep.join([str(ROOT), str(ROOT / "components")])
    return {**os.environ, "PYTHONPATH": path, "NO_MKDOCS_2_WARNING": "1", **extra}


@pytest.fixture(scope="module")
def study_out(built_fmus, tmp_path_factory):
    """A real ``softarm study`` output (study 1, PD+FL, 2.5 s: past the 2 s transient)."""
    out = tmp_path_factory.mktemp("study")
    run_study(1, out, controllers=["pdfl"], fmu_dir=built_fmus, stop=2.5, jobs=1,
              verbose=False)
    return out


@pytest.fixture(scope="module")
def site(built_fmus, study_out, tmp_path_factory):
    site = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(ROOT / "mkdocs.yml"), "-d", str(site)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600,
                          env=_env(SOFTARM_DOCS_FMUS=str(built_fmus),
                                   SOFTARM_DOCS_STUDIES=str(study_out)))
    assert done.returncode == 0, done.stderr
    return site


@pytest.mark.slow
def test_the_site_builds_strict_with_every_page(site):
    nav = re.findall(r":\s*([\w/-]+)\.md$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert len(nav) == len(set(nav)) == 13 and "sections" in nav
    for page in nav:
        html = site / ("index.html" if page == "index" else f"{page}/index.html")
        assert html.is_file(), page
    assert not (site / "hooks.py").exists()


@pytest.mark.slow
def test_the_fmu_reference_is_generated_from_the_built_fmus(site, built_fmus):
    html = (site / "fmus" / "index.html").read_text()
    models = [s.stem for s in fmu_scripts(ROOT / "components" / "fmus")]
    for model in models:
        md = read_model_description(str(built_fmus / f"{model}.fmu"))
        assert f'id="{model.lower()}"' in html
        for v in md.modelVariables:
            assert f"<code>{v.name}</code>" in html, (model, v.name)
    assert html.count("<table>") == len(models)


def test_an_fmu_section_has_one_row_per_variable(built_fmus):
    fmu = built_fmus / "SoftArmPlant.fmu"
    md = read_model_description(str(fmu))
    lines = fmu_section(fmu).splitlines()
    header = lines.index("| " + " | ".join(COLUMNS) + " |")
    rows = lines[header + 2:]
    assert len(rows) == len(md.modelVariables)
    tau1 = next(r for r in rows if r.startswith("| `tau[1]` |"))
    assert tau1.split(" | ")[1:5] == ["input", "continuous", "Real", "N"]
    (binaries,) = [line for line in lines if line.startswith("- binaries: ")]
    assert "linux64" in binaries.split(": ")[1].split(", ")
    assert cell("a | b\n c") == "a \\| b c" and cell(None) == ""
    with pytest.raises(FileNotFoundError, match=r"^no Nothing.fmu in "):
        reference_page(built_fmus, ["Nothing"])


@pytest.mark.slow
def test_the_studies_page_shows_the_figures_of_the_given_output(site, study_out):
    html = (site / "studies" / "index.html").read_text()
    for kind in ("tracking", "path3d", "effort", "error", "backbone"):
        assert (site / "figures" / f"study1_{kind}.png").read_bytes() == \
            (study_out / f"study1_{kind}.png").read_bytes()
        assert f'src="../figures/study1_{kind}.png"' in html


def test_the_readme_sections_the_pages_include_exist():
    readme = (ROOT / "README.md").read_text()
    included = set()
    for page in DOCS.rglob("*.md"):
        included |= set(re.findall(r'--8<-- "README.md:(\w+)"', page.read_text()))
    assert included >= {"quickstart", "model", "master", "studies", "stability", "performance"}
    for name in included:
        assert f"<!-- --8<-- [start:{name}] -->" in readme
        assert f"<!-- --8<-- [end:{name}] -->" in readme
    assert "## Documentation" in readme and "mkdocs build --strict" in readme


@pytest.mark.slow
def test_the_fmpy_example_runs_as_written(built_fmus, tmp_path):
    """docs/examples/plant_fmpy.py (on the hosts page), from a folder with fmus/: the arm
    settles where the springs carry the push less the weight share."""
    (tmp_path / "fmus").symlink_to(built_fmus)
    done = subprocess.run([sys.executable, str(DOCS / "examples" / "plant_fmpy.py")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=_env())
    assert done.returncode == 0, done.stderr
    q = (60.0 - 0.13 * 9.81 / 6) / 1700
    assert done.stdout.splitlines() == [f"q(1 s) = {[round(q, 5)] * 3} m",
                                        f"expected (tau - m g0/6) / K = {q:.5f} m"]
    assert '--8<-- "docs/examples/plant_fmpy.py"' in (DOCS / "hosts.md").read_text()


def test_the_docs_dependencies_are_in_the_docs_and_test_extras():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    for extra in ("docs", "test"):
        names = {re.split(r"[<>=\[;]", d)[0] for d in extras[extra]}
        assert {"mkdocs", "mkdocs-material", "mkdocstrings"} <= names, extra


@pytest.mark.slow
def test_the_master_example_runs_as_written(built_fmus, tmp_path):
    """The Python block of docs/master.md, from a folder with fmus/: study 1's PD+FL loop
    for 1 s writes an SSP, reads it back and follows the circle (0.029 mm measured)."""
    (tmp_path / "fmus").symlink_to(built_fmus)
    (block,) = re.findall(r"```python\n(.*?)```", (DOCS / "master.md").read_text(), re.S)
    done = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env=_env())
    assert done.returncode == 0, done.stderr
    rows, error = re.fullmatch(r"(\d+) rows; tip error at 1 s: ([\d.]+) mm\n",
                               done.stdout).groups()
    assert int(rows) == 1001 and float(error) < 0.1
    assert (tmp_path / "loop.ssp").is_file()
