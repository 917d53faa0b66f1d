"""BlockSlave + build pipeline, exercised through fmpy's low-level FMI 2.0 API on the Gain demo."""

import sys
from pathlib import Path

import numpy as np
import pytest
from fmi_testing import DISCARD, ERROR, OK, TEST_FMU_SCRIPTS, Slave, status_of
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.runtime.build import BuildError, build_all, bundled_names, rewrite_imports

ROOT = Path(__file__).resolve().parents[1]
U, Y, INTEGRAL = ([f"{n}[{i}]" for i in (1, 2, 3)] for n in ("u", "y", "integral"))

FAULTY = '''
from softarm.fmi import BlockSlave


class Faulty(BlockSlave):
    """Hooks that raise unexpected exceptions."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.input("x", 1.0, "1", "input")
        self.output("y", 0.0, "1", "1/x", depends_on=["x"])
        self.parameter("fail_at", 0.5, "s", "step raises at t >= fail_at")

    def compute_outputs(self):
        self.y = 1.0 / self.x

    def step(self, t, h):
        if t >= self.fail_at:
            raise RuntimeError("boom")
'''


@pytest.fixture(scope="session")
def extra_fmus(tmp_path_factory):
    """Gain2 (a renamed copy of Gain) and Faulty, built from a script folder of their own."""
    scripts = tmp_path_factory.mktemp("scripts")
    gain = (TEST_FMU_SCRIPTS / "Gain.py").read_text()
    (scripts / "Gain2.py").write_text(gain.replace("class Gain(", "class Gain2("))
    (scripts / "Faulty.py").write_text(FAULTY)
    out = tmp_path_factory.mktemp("extra_fmus")
    build_all(out, script_dir=scripts, verbose=False)
    return out


@pytest.fixture
def gain(built_fmus):
    s = Slave(built_fmus / "Gain.fmu")
    yield s
    s.close()


# ---------------------------------------------------------------- model description


def test_validate_fmu_reports_no_problem(built_fmus):
    assert validate_fmu(str(built_fmus / "Gain.fmu")) == []


def test_model_structure_lists_exact_dependencies(built_fmus):
    md = read_model_description(str(built_fmus / "Gain.fmu"))
    outputs = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    assert outputs == {**{f"y[{i}]": [f"u[{i}]"] for i in (1, 2, 3)},
                       **{f"integral[{i}]": [] for i in (1, 2, 3)}}
    initial = {u.variable.name: sorted(d.name for d in u.dependencies)
               for u in md.initialUnknowns}
    assert initial == {**{f"y[{i}]": ["k", f"u[{i}]"] for i in (1, 2, 3)},
                       **{f"integral[{i}]": [f"integral0[{i}]"] for i in (1, 2, 3)}}
    variables = {v.name: v for v in md.modelVariables}
    assert variables["u[2]"].unit == "m" and variables["integral[1]"].unit == "m.s"
    assert variables["hold"].type == "Boolean" and variables["seed"].type == "Integer"
    assert all(v.description for v in md.modelVariables)
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


def test_each_fmu_binary_is_the_status_shim(built_fmus):
    import zipfile

    with zipfile.ZipFile(built_fmus / "Gain.fmu") as z:
        names = z.namelist()
        shim = z.read("binaries/linux64/Gain.so")
        caches = {n for n in names if "__pycache__" in n}
        flags = {int.from_bytes(z.read(n)[4:8], "little") for n in caches}
    assert "binaries/linux64/libpythonfmu-export.so" in names
    assert b"softarm_report_status" in shim and b"softarm_fast_attach" in shim
    # every module of the resources has its bytecode beside it, checked against the
    # source's hash (PEP 552), not against the extracted file's new modification time
    sources = [n.rpartition("/") for n in names if n.startswith("resources/")
               and n.endswith(".py")]
    tag = sys.implementation.cache_tag
    assert caches == {f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc"
                      for folder, _, file in sources}
    assert flags == {0b11}
    module, package = bundled_names(TEST_FMU_SCRIPTS / "Gain.py",
                                    ROOT / "components" / "softarm")
    assert f"resources/{package}/fmi.py" in names and f"resources/{module}.py" in names
    assert module.startswith("Gain_") and package == f"softarm_{module}"


# ---------------------------------------------------------------- feedthrough


def test_outputs_follow_inputs_without_a_step(gain):
    assert np.all(gain.get(Y) == 0.0)  # from start values, in initialization mode
    gain.set({"k": 3.0, "u[1]": 1.0, "u[2]": -2.0, "u[3]": 0.5})
    assert gain.get(Y).tolist() == [3.0, -6.0, 1.5]  # still in initialization mode
    gain.set({"integral0[2]": 1.0})  # a state set from a parameter, also valid before exit
    assert gain.get(INTEGRAL).tolist() == [0.0, 1.0, 0.0]
    gain.fmu.exitInitializationMode()
    gain.set({"u[2]": 4.0})
    assert gain.get(Y).tolist() == [3.0, 12.0, 1.5]  # no doStep in between
    gain.fmu.doStep(0.0, 0.5)
    assert gain.get(INTEGRAL).tolist() == [0.5, 3.0, 0.25]


# ---------------------------------------------------------------- errors


def test_nan_input_gives_error_and_names_the_variable(built_fmus):
    s = Slave(built_fmus / "Gain.fmu")
    s.fmu.exitInitializationMode()
    s.set({"u[2]": 1.0})
    assert status_of(s.set, {"u[2]": float("nan")}) == ERROR
    assert "u[2] = nan is not finite" in s.log_text(ERROR)
    assert status_of(s.set, {"u[3]": float("-inf")}) == ERROR
    assert "u[3] = -inf is not finite" in s.log_text(ERROR)
    assert s.get(U).tolist() == [0.0, 1.0, 0.0]  # refused values are not stored
    s.fmu.doStep(0.0, 0.1)  # the instance is still usable
    s.close()  # and terminates / frees cleanly
    again = Slave(built_fmus / "Gain.fmu", "again")
    again.fmu.exitInitializationMode()
    again.set({"u[1]": 2.0})
    assert again.get(Y)[0] == 4.0
    again.close()


def test_infinite_parameter_is_refused(gain):
    assert status_of(gain.set, {"k": float("inf")}) == ERROR
    assert "k = inf is not finite" in gain.log_text(ERROR)
    gain.fmu.exitInitializationMode()  # k kept its valid value


def test_invalid_parameter_is_refused_at_exit_initialization(built_fmus):
    s = Slave(built_fmus / "Gain.fmu")
    s.set({"k": -1.0})
    assert status_of(s.fmu.exitInitializationMode) == ERROR
    assert "k = -1 must be > 0" in s.log_text(ERROR)
    assert status_of(s.fmu.doStep, 0.0, 0.1) == ERROR  # no stepping with bad parameters
    s.close()
    again = Slave(built_fmus / "Gain.fmu", "again")
    again.fmu.exitInitializationMode()
    again.fmu.doStep(0.0, 0.1)
    again.close()


def test_fixed_parameter_cannot_change_after_initialization(gain):
    gain.fmu.exitInitializationMode()
    assert status_of(gain.set, {"k": 5.0}) == ERROR
    assert "k cannot be changed after initialization" in gain.log_text(ERROR)
    assert status_of(gain.set, {"hold": True}) == ERROR
    assert status_of(gain.set, {"y[1]": 1.0}) == ERROR
    assert "y[1] is a calculated output and cannot be set" in gain.log_text(ERROR)


def test_exception_in_initialize_gives_error(gain):
    gain.set({"seed": -1})  # numpy refuses negative seeds
    assert status_of(gain.fmu.exitInitializationMode) == ERROR
    assert "ValueError" in gain.log_text(ERROR) and "Gain_" in gain.log_text(ERROR)


def test_step_rejected_gives_discard_with_time_and_reason(gain):
    gain.fmu.exitInitializationMode()
    gain.set({"u[1]": 1.0})
    gain.fmu.doStep(0.0, 0.25)
    gain.set({"u[2]": 5e3})
    assert status_of(gain.fmu.doStep, 0.25, 0.25) == DISCARD
    text = gain.log_text(DISCARD)
    assert "t = 0.25" in text and "|u| = 5000 exceeds u_max = 1000" in text
    assert gain.get(INTEGRAL).tolist() == [0.25, 0.0, 0.0]  # state untouched
    gain.set({"u[2]": 1.0})
    gain.fmu.doStep(0.25, 0.25)  # the master may retry


@pytest.mark.slow
def test_unexpected_exceptions_give_error_with_time_and_message(extra_fmus):
    s = Slave(extra_fmus / "Faulty.fmu")
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 0.25)
    s.fmu.doStep(0.25, 0.25)
    assert status_of(s.fmu.doStep, 0.5, 0.25) == ERROR
    assert "t = 0.5" in s.log_text(ERROR) and "RuntimeError: boom" in s.log_text(ERROR)
    s.set({"x": 0.0})
    assert status_of(s.get, ["y"]) == ERROR  # compute_outputs raised
    assert "ZeroDivisionError" in s.log_text(ERROR)
    s.set({"x": 4.0})
    assert s.get(["y"]).tolist() == [0.25]  # recovers
    s.close()


# ---------------------------------------------------------------- FMU state


def run(slave, t0, n, h=0.01):
    rows = []
    for i in range(n):
        t = t0 + i * h
        slave.set(dict(zip(U, [np.sin(7 * t), np.cos(3 * t), t])))
        slave.fmu.doStep(t, h)
        rows.append(slave.get(Y + INTEGRAL))
    return np.array(rows)


def test_fmu_state_round_trip_is_bit_identical(built_fmus):
    s = Slave(built_fmus / "Gain.fmu")
    s.set({"noise": 0.3, "seed": 11, "k": 1.5})
    s.fmu.exitInitializationMode()
    run(s, 0.0, 5)
    state = s.fmu.getFMUstate()
    first = run(s, 0.05, 20)
    s.fmu.setFMUstate(state)
    second = run(s, 0.05, 20)
    assert np.array_equal(first, second)  # includes the noise generator's state

    blob = s.fmu.serializeFMUstate(state)
    s.fmu.setFMUstate(s.fmu.deSerializeFMUstate(blob))
    assert np.array_equal(run(s, 0.05, 20), first)

    other = Slave(built_fmus / "Gain.fmu", "other")  # another instance, same FMU
    other.fmu.exitInitializationMode()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert np.array_equal(run(other, 0.05, 20), first)

    noiseless = first[:, 3:] - np.cumsum(0.01 * np.array(
        [[np.sin(7 * t), np.cos(3 * t), t] for t in 0.05 + 0.01 * np.arange(20)]), axis=0)
    assert np.ptp(noiseless) > 1e-3  # the noise really is in the state
    s.fmu.freeFMUstate(state)
    other.close()
    s.close()


# ---------------------------------------------------------------- isolation


def test_two_fmus_use_their_own_bundled_package(built_fmus, extra_fmus):
    a = Slave(built_fmus / "Gain.fmu", "a")
    b = Slave(extra_fmus / "Gain2.fmu", "b")
    for s, name in ((a, "Gain"), (b, "Gain2")):
        resources = Path(s.unzipdir) / "resources"
        module = Path(s.unzipdir, "resources", "slavemodule.txt").read_text().strip()
        package = f"softarm_{module}"
        assert module.startswith(f"{name}_")
        assert f"package {package} at {resources / package / '__init__.py'}" in s.log_text(OK)
        assert "status shim: yes" in s.log_text(OK)
        # the FMUs run in this interpreter: look at what they imported
        cls = getattr(sys.modules[module], name)
        assert Path(sys.modules[module].__file__) == resources / f"{module}.py"
        assert cls.__mro__[1].__module__ == f"{package}.fmi"
        assert Path(sys.modules[package].__file__).is_relative_to(resources)
    a.set({"u[1]": 1.0})
    b.set({"u[1]": 1.0, "k": 5.0})
    assert a.get(Y)[0] == 2.0 and b.get(Y)[0] == 5.0
    a.close()
    b.close()


# ---------------------------------------------------------------- build helpers


def test_rewrite_imports():
    src = (
        "import os, softarm\n"
        "import softarm.fmi as f  # comment softarm\n"
        "from softarm.fmi import (\n    BlockSlave,\n    StepRejected,\n)\n"
        "from softarm import kinematics\n"
        "from softarmish import x\n"
        "text = 'softarm'\n"
    )
    assert rewrite_imports(src, "softarm_X") == (
        "import os, softarm_X as softarm\n"
        "import softarm_X.fmi as f  # comment softarm\n"
        "from softarm_X.fmi import BlockSlave, StepRejected\n"
        "from softarm_X import kinematics\n"
        "from softarmish import x\n"
        "text = 'softarm'\n"
    )
    with pytest.raises(BuildError):
        rewrite_imports("import softarm.fmi\n", "softarm_X")


def test_build_all_refuses_unknown_names(tmp_path):
    with pytest.raises(BuildError):
        build_all(tmp_path, names=["NoSuchFmu"], verbose=False)
