"""A controller is one file (issue 12, point 6): the registry, the wiring by signal name, the
report of unconnected inputs, and the tutorial (docs/tutorial/new-controller.md) run as
written, with real FMUs built from real scripts."""

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import control
import numpy as np
import pytest

from cosim.analysis.linear_blocks import make_block
from cosim.runtime import registry
from cosim.runtime.ssp import read_system
from cosim.runtime.system import ComponentSpec
from cosim.studies import scenarios
from softarm.registry import controller, variants

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial" / "new-controller.md"
TUTORIAL_SCRIPT = ROOT / "docs" / "tutorial" / "GravityPDController.py"
#: the tutorial controller's steady RMS tip error must stay below this (m): measured 0.154 mm;
#: study 1 has no noise, so 3x covers only the integrator's tolerance (< 0.5 % on the studies'
#: errors), and it is still a third of the kinematic law's 1.74 mm (no model at all)
GRAVITY_PD_STEADY_BOUND = 0.5e-3

#: a controller that takes h (so plant.h must be wired to it) and an input no block provides
PROBE = '''
"""Test FMU: PD+FL's law under another name, with one input that nothing in a study drives."""

import numpy as np

from softarm.blocks import ControllerBlock
from softarm.controllers import PDFLController as Law
from softarm.registry import controller


@controller("probe", hysteresis_compensation=True)
class ProbeController(ControllerBlock):
    """PD+FL with hysteresis compensation and an extra input."""

    uses_hysteresis_input = True

    def declare_gains(self):
        self.parameter("Kp", [1e4] * 3, "1/s2", "proportional gain")
        self.parameter("Kd", [200.0] * 3, "1/s", "derivative gain")
        self.boolean_parameter("hysteresis_compensation", False, "add h")
        self.input("wind", np.zeros(3), "N", "an input no block of a study provides")

    def gain_names(self):
        return ["Kp", "Kd", "hysteresis_compensation"]

    def make_controller(self):
        return Law(Kp=self.Kp.copy(), Kd=self.Kd.copy(),
                   hysteresis_compensation=self.hysteresis_compensation,
                   model_params=self.model_params(), saturation=self.saturation())
'''


def _env(**extra) -> dict:
    """The environment of a CLI subprocess: this checkout's packages first."""
    path = os.pathsep.join([str(ROOT), str(ROOT / "components")])
    return {**os.environ, "PYTHONPATH": path, **extra}


def _script(folder: Path, name: str, source: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.py"
    path.write_text(textwrap.dedent(source))
    return path


@pytest.fixture
def fmu_copy(built_fmus, tmp_path):
    """A private FMU folder holding the built-in FMUs (the user's are built into it)."""
    out = tmp_path / "fmus"
    shutil.copytree(built_fmus, out)
    return out


# ---------------------------------------------------------------------------- the registry
def test_the_builtin_controllers_are_registered_by_their_scripts():
    found = registry.controllers()
    assert {n: c.model for n, c in found.items()} == {
        "adaptive": "AdaptivePassivityController",
        "adaptive_sigma": "AdaptivePassivityController",
        "kinematic": "KinematicController",
        "pdfl": "PDFLController", "pdfl_hc": "PDFLController",
        "passivity": "PassivityController"}
    assert found["pdfl_hc"].variant.parameters == {"hysteresis_compensation": True}
    assert found["pdfl"].script == ROOT / "components" / "fmus" / "PDFLController.py"


def test_decorator_keeps_the_source_order_and_refuses_bad_names():
    @controller("first", a=1)
    @controller("second", a=2)
    class Two:
        pass

    assert [v.name for v in variants(Two)] == ["first", "second"]
    assert variants(type("Sub", (Two,), {})) == ()  # a subclass is another FMU
    with pytest.raises(ValueError, match=r"^controller name 'PD' must be lower case letters, "
                                         r"digits and '_', starting with a letter$"):
        controller("PD")
    with pytest.raises(ValueError, match="^Two registers the controller 'first' twice$"):
        controller("first")(Two)


def test_study_parameters_come_from_the_study():
    assert scenarios.controller_parameters(scenarios.study(4), "adaptive")["gamma[2]"] == 1e3
    assert scenarios.controller_parameters(scenarios.study(2), "adaptive")["gamma[2]"] == 1e5
    p = scenarios.controller_parameters(scenarios.study(4), "adaptive_sigma")
    assert (p["gamma[1]"], p["sigma[3]"], p["sigma_toward_initial"]) == (1e6, 1e3, False)


@pytest.mark.slow
def test_a_users_controller_is_wired_by_signal_name(tmp_path, monkeypatch):
    _script(tmp_path, "ProbeController", PROBE)
    monkeypatch.setenv(registry.FMU_PATH_ENV, str(tmp_path))
    assert registry.controller("probe").script == tmp_path / "ProbeController.py"
    assert scenarios.study_controllers(scenarios.study(2))[-1] == "probe"
    for number, q_source in ((1, ("plant", "q", "qd")), (4, ("observer", "q_hat", "qd_hat"))):
        system = scenarios.system(number, "probe")
        into = {c.input: (c.source, c.output) for c in system.connections
                if c.target == "controller"}
        instance, q, qd = q_source
        for i in (1, 2, 3):
            assert into.pop(f"q[{i}]") == (instance, f"{q}[{i}]")
            assert into.pop(f"qd[{i}]") == (instance, f"{qd}[{i}]")
            assert into.pop(f"h[{i}]") == ("plant", f"h[{i}]")  # no check of the FMU's name
            for ref in ("q_d", "qd_d", "qdd_d"):
                assert into.pop(f"{ref}[{i}]") == ("trajectory", f"{ref}[{i}]")
        assert into == {}  # wind is driven by nothing
        assert scenarios.unconnected_inputs(system) == [
            f"study{number}_probe: inputs of controller (ProbeController) not connected, they "
            "keep their start values: wind[1], wind[2], wind[3]"]
        plant_tau = [c for c in system.connections if c.target == "plant"]
        assert [(c.source, c.output) for c in plant_tau] == [
            ("controller", f"tau[{i}]") for i in (1, 2, 3)]
    # the built-in loops have no unconnected input
    assert scenarios.unconnected_inputs(scenarios.system(4, "pdfl_hc")) == []


@pytest.mark.slow
def test_export_ssp_builds_a_users_controller_and_warns_of_its_loose_inputs(tmp_path,
                                                                             fmu_copy):
    _script(tmp_path / "mine", "ProbeController", PROBE)
    out = tmp_path / "probe.ssp"
    # no --fmus: the default ./fmus (fmu_copy) gets the user's FMU built on demand
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "export-ssp", "--study", "3",
                           "--controller", "probe", "--out", str(out)],
                          capture_output=True, text=True, cwd=tmp_path,
                          env=_env(SOFTARM_FMU_PATH="mine"), timeout=600)
    assert done.returncode == 0, done.stderr
    assert ("warning: study3_probe: inputs of controller (ProbeController) not connected, they "
            "keep their start values: wind[1], wind[2], wind[3]") in done.stderr.splitlines()
    assert (fmu_copy / "ProbeController.fmu").is_file()
    system, _ = read_system(out)
    assert system.component("controller").parameters["hysteresis_compensation"] is True
    assert "plant.h[2] -> controller.h[2]" in {str(c) for c in system.connections}


@pytest.mark.parametrize("files,message", [
    ({"OtherPD": '''
        from softarm.blocks import ControllerBlock
        from softarm.registry import controller


        @controller("pdfl")
        class OtherPD(ControllerBlock):
            pass
        '''}, r"^the controller 'pdfl' is registered twice: by .+/components/fmus/"
              r"PDFLController.py and by .+/OtherPD.py$"),
    ({"PDFLController": "class PDFLController:\n    pass\n"},
     r"^two FMU scripts for the model 'PDFLController': .+/components/fmus/PDFLController.py "
     r"and .+/PDFLController.py$"),
])
def test_clashes_name_both_files(tmp_path, monkeypatch, files, message):
    for name, source in files.items():
        _script(tmp_path, name, source)
    monkeypatch.setenv(registry.FMU_PATH_ENV, str(tmp_path))
    with pytest.raises(ValueError, match=message):
        registry.controllers()


@pytest.mark.slow
def test_a_bad_registration_or_path_is_one_clear_line(tmp_path, monkeypatch):
    _script(tmp_path, "Typo", PROBE.replace("ProbeController", "Typo")
            .replace('"probe", hysteresis_compensation=True', '"typo", Kq=1.0'))
    monkeypatch.setenv(registry.FMU_PATH_ENV, str(tmp_path))
    with pytest.raises(ValueError, match=r"^controller 'typo' \(Typo.py\): the FMU has no "
                                         r"parameter 'Kq'$"):
        scenarios.system(1, "typo")
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "study", "1", "--controllers",
                          "pdfl", "--out", str(tmp_path / "out")], capture_output=True,
                         text=True, cwd=tmp_path, env=_env(SOFTARM_FMU_PATH="nowhere"),
                         timeout=300)
    assert (bad.returncode, bad.stderr) == (
        2, "error: SOFTARM_FMU_PATH entry 'nowhere' is neither a folder nor a .py file\n")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_broken_user_script_is_named_not_a_traceback(tmp_path):
    _script(tmp_path / "mine", "Broken", "class Broken(:\n")
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "export-ssp", "--study", "1",
                           "--controller", "pdfl", "--out", str(tmp_path / "x.ssp")],
                          capture_output=True, text=True, cwd=tmp_path,
                          env=_env(SOFTARM_FMU_PATH="mine"), timeout=300)
    assert done.returncode == 2
    assert re.fullmatch(r"error: .+/mine/Broken.py cannot be imported: SyntaxError: .*\n",
                        done.stderr), done.stderr
    assert not (tmp_path / "x.ssp").exists()


def test_an_entry_point_registers_an_installed_controller(tmp_path, monkeypatch):
    site = tmp_path / "site"
    _script(site, "ProbeController", PROBE)
    info = site / "probe_plugin-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: probe-plugin\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        f"[{registry.ENTRY_POINT_GROUP}]\nprobe = ProbeController:ProbeController\n")
    monkeypatch.syspath_prepend(str(site))
    found = registry.controllers()["probe"]
    assert (found.model, found.script) == ("ProbeController", site / "ProbeController.py")
    assert registry.user_scripts() == [site / "ProbeController.py"]


# ---------------------------------------------------------------------------- stability
def test_the_linear_model_of_a_users_controller_comes_from_its_class(monkeypatch):
    monkeypatch.setenv(registry.FMU_PATH_ENV, str(TUTORIAL_SCRIPT))
    block = make_block(ComponentSpec("controller", "GravityPDController", {"Kp[1]": 7e3}))
    assert block.states == []  # a static law
    q = np.array([0.04, 0.03, 0.05])  # a bent arm: tau > 0, away from the saturation
    u = {f"{s}[{i}]": 0.0 for s in ("q_d", "qd_d", "qdd_d", "q", "qd") for i in (1, 2, 3)}
    u |= {f"q_d[{i}]": q[i - 1] for i in (1, 2, 3)} | {f"q[{i}]": q[i - 1] for i in (1, 2, 3)}
    lin = control.linearize(block.system, [], [u[n] for n in block.inputs])
    d = dict(zip(block.inputs, np.asarray(lin.D)[block.outputs.index("tau[1]")]))
    # the FMU's parameter value (Kp[1] = 7e3), its Kd = 20 and the model's D = 110 N.s/m
    assert d["q_d[1]"] == pytest.approx(7e3, rel=1e-6)
    assert d["qd[1]"] == pytest.approx(-20.0, rel=1e-6)
    assert d["qd_d[1]"] == pytest.approx(110.0 + 20.0, rel=1e-6)
    assert d["qdd_d[1]"] == 0.0 and d["q_d[2]"] == 0.0


# ---------------------------------------------------------------------------- the tutorial
def _bash_blocks(page: Path) -> list[str]:
    return re.findall(r"```bash\n(.*?)```", page.read_text(), re.S)


def _metrics_table(page: Path) -> dict[str, list[str]]:
    rows = re.findall(r"^\| (\w+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) "
                      r"\|$", page.read_text(), re.M)
    return {r[0]: list(r[1:]) for r in rows}


def test_the_tutorial_page_includes_the_file_the_tests_run():
    assert f'--8<-- "{TUTORIAL_SCRIPT.relative_to(ROOT)}"' in TUTORIAL.read_text()


@pytest.mark.slow
def test_the_tutorial_runs_as_written(tmp_path, fmu_copy):
    """The page's commands, from a folder that has the checkout's docs/ and the built-in FMUs
    in ./fmus (a private copy): the new controller is built there, runs in study 1,
    reaches the target and appears in metrics.csv with the figures the page shows."""
    (tmp_path / "docs").symlink_to(ROOT / "docs")
    env = _env()
    (block,) = _bash_blocks(TUTORIAL)
    for line in block.strip().splitlines():
        words = line.split()
        if words[0] == "export":
            key, _, value = words[1].partition("=")
            env[key] = value
            continue
        assert words[0] == "softarm", line
        # as written: tmp_path's default ./fmus is fmu_copy, where the user's FMU is built
        # on demand (a folder given with --fmus is only read)
        done = subprocess.run([sys.executable, "-m", "cosim.cli", *words[1:]],
                              capture_output=True, text=True, cwd=tmp_path, env=env,
                              timeout=900)
        assert done.returncode == 0, f"{line}\n{done.stderr}"
        assert "warning" not in done.stderr, done.stderr
    out = tmp_path / "out" / "tutorial"
    with open(out / "metrics.csv", newline="") as f:
        metrics = {r["controller"]: r for r in csv.DictReader(f)}
    assert list(metrics) == ["kinematic", "pdfl", "passivity", "gravity_pd"]
    steady = {c: float(r["rms_steady_m"]) for c, r in metrics.items()}
    assert steady["gravity_pd"] < GRAVITY_PD_STEADY_BOUND
    assert steady["pdfl"] < steady["gravity_pd"] < steady["kinematic"]
    assert float(metrics["gravity_pd"]["saturated_fraction"]) == 0.0
    # the page's table is this run's (to its printed digits)
    columns = ["rms_transient_m", "rms_steady_m", "max_abs_tau_N", "saturated_fraction",
               "chattering_N"]
    scale = [1e3, 1e3, 1.0, 1.0, 1.0]
    for c, printed in _metrics_table(TUTORIAL).items():
        for column, k, text in zip(columns, scale, printed):
            digits = len(text.partition(".")[2])
            assert abs(k * float(metrics[c][column]) - float(text)) <= 0.51 * 10**-digits, \
                (c, column, text)
    assert len(_metrics_table(TUTORIAL)) == 4
    stability = json.loads((out / "stability" / "study1_gravity_pd.json").read_text())
    assert stability["stable"] is True and stability["controller"] == "gravity_pd"
    system, _ = read_system(out / "gravity_pd.ssp")
    assert system.component("controller").fmu.endswith("GravityPDController.fmu")
