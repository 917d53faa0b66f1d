"""The compiled step path (softarm/fastpath.py, the shim's softarm_fast): the FMUs' stepping
calls served by their binaries give the same floats as the FMUs' Python, every error still
comes from the Python slave with its own message, and FMU states taken on either path
restore on the other. Real FMUs through fmpy; the Python path is the same build with
SOFTARM_NO_STEP_PATH=1 (the kernels run in both)."""

import math

import numpy as np
import pytest
from fmi_testing import ERROR, SERVED, Logged, run_on_path, status_of

from cosim.runtime.fmu import FmuInstance
from cosim.studies import scenarios
from softarm import kernels
from softarm.fastpath import DISABLE_ENV, Plan, StepPath, layout

pytestmark = pytest.mark.skipif(kernels.load()[0] is None,
                                reason="no compiled kernels (numba), so no step path")

def test_the_workspace_holds_the_header_then_the_state_then_the_constants():
    # kernels' order a, c, b; x is a variable no callback reads; c is a constant
    ws, offsets, n_mutable = layout(("a", "c", "b"), {"a": 2, "c": 3, "b": 1, "x": 2}, {"c"})
    start = 4 + 2 * 3  # time, stale flag, length, field count; offset and length per field
    assert offsets == {"a": start, "b": start + 2, "x": start + 3, "c": start + 5}
    assert n_mutable == start + 5 and len(ws) == start + 8
    assert ws[:4].tolist() == [0.0, 0.0, len(ws), 3]
    assert ws[4:start].tolist() == [start, 2, start + 5, 3, start + 2, 1]


class _Slave:
    """The attributes of a BlockSlave that a StepPath reads and writes."""

    def __init__(self):
        self._time, self._dirty, self.u, self.y = 0.25, True, np.array([1.0, 2.0]), 3.0

    def _step_path_allowed(self):
        return True


def test_a_failed_pull_turns_the_path_off_for_good():
    # the shim's callbacks never raise: a failure is kept, and the path stays off, since the
    # slave may have missed state that only the workspace had
    slave, broken = _Slave(), []

    def unpack(views):
        if broken:
            raise RuntimeError("lost")

    callback = type("Callback", (), {"address": 0})()
    path = StepPath(slave, Plan(callback, None, ("u", "s"), lambda: {"s": [7.0]}, dict, unpack),
                    {"u": 2, "y": None}, {0: ("u", 0), 1: ("u", 1)}, {2: ("y", -1)}, 3, 1e-12)
    path.push()
    assert path.context.armed == 1 and path.views["s"].tolist() == [7.0]
    path.ws[0], path.views["u"][:], path.views["y"][0] = 0.5, [4.0, 5.0], 6.0
    path.pull()
    assert (slave._time, slave.u.tolist(), slave.y) == (0.5, [4.0, 5.0], 6.0)
    broken.append(True)
    path.pull()
    assert path.context.armed == 0 and path.failure == "pull: RuntimeError: lost"
    path.push()
    assert path.context.armed == 0


def _cases():
    for study in (1, 2, 3, 4):
        for name in scenarios.study(study).controllers:
            yield study, name


@pytest.mark.parametrize(("study", "controller"), list(_cases()))
@pytest.mark.slow
def test_every_study_loop_is_bit_identical_on_both_paths(built_fmus, monkeypatch, study,
                                                        controller):
    # 1.5 s: past the sensor's first block of 1024 samples drawn ahead
    system = scenarios.system(study, controller)
    system.stop_time = 1.5
    compiled = run_on_path(system, built_fmus, monkeypatch, python=False)
    served = {name: SERVED.findall(log) for name, log in Logged.logs.items()}
    python = run_on_path(system, built_fmus, monkeypatch, python=True)
    assert not any(SERVED.search(log) for log in Logged.logs.values())
    # every block stepped in its binary
    assert {name for name, found in served.items() if found} == {
        c.name for c in system.components}
    for name, found in served.items():
        if found:
            fast, slow = map(int, found[-1])
            assert fast >= 1500 and slow < 0.05 * fast, (name, fast, slow)
    assert compiled.error is None and python.error is None
    assert compiled.data.shape == python.data.shape == (1501, len(python.columns))
    difference = np.abs(compiled.data - python.data).max()  # whole trajectories
    assert difference == 0.0, f"max |compiled - python| = {difference}"


def _plant(built_fmus, name="plant"):
    inst = FmuInstance(built_fmus / "SoftArmPlant.fmu", name)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    return inst


def _tau(k: int) -> list[float]:
    return [40.0 + 30.0 * math.sin(0.01 * k), 45.0, 50.0 - 20.0 * math.cos(0.013 * k)]


def _drive(inst, start: int, steps: int, h: float = 1e-3) -> np.ndarray:
    """Steps start .. start+steps-1 under _tau; the outputs after each, (steps, 12)."""
    tau = inst.refs([f"tau[{i}]" for i in (1, 2, 3)])
    out = inst.refs([f"{n}[{i}]" for n in ("q", "qd", "h", "tip") for i in (1, 2, 3)])
    rows = []
    for k in range(start, start + steps):
        inst.fmu.setReal(tau, _tau(k))
        inst.fmu.doStep(k * h, h)
        rows.append(inst.fmu.getReal(out))
    return np.array(rows)


def _served(inst) -> tuple[int, int]:
    inst.fmu.terminate()
    found = SERVED.findall(inst.log_text())
    assert found, inst.log_text()
    return tuple(map(int, found[-1]))


def test_the_binary_serves_the_stepping_calls(built_fmus, monkeypatch):
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    inst = _plant(built_fmus)
    _drive(inst, 0, 500)
    fast, python = _served(inst)
    # 3 calls per step; Python: the set-up calls and fmi2Terminate
    assert fast == 1500 and python <= 5, (fast, python)
    inst.close()


def test_no_step_path_when_disabled(built_fmus, monkeypatch):
    monkeypatch.setenv(DISABLE_ENV, "1")
    inst = _plant(built_fmus)
    _drive(inst, 0, 5)
    inst.fmu.terminate()
    assert not SERVED.search(inst.log_text())
    inst.close()


def test_a_refused_call_is_reported_by_python_and_changes_nothing(built_fmus, monkeypatch):
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    reference, inst = _plant(built_fmus, "reference"), _plant(built_fmus, "plant")
    expected = _drive(reference, 0, 40)
    first = _drive(inst, 0, 20)
    tau = inst.refs(["tau[2]"])
    assert status_of(inst.fmu.setReal, tau, [math.nan]) == ERROR
    assert "fmi2SetReal: tau[2] = nan is not finite" in inst.log_text(ERROR)
    assert status_of(inst.fmu.doStep, 0.5, 1e-3) == ERROR
    end = 19 * 1e-3 + 1e-3  # the end of step 19, as the slave computed it
    assert (f"fmi2DoStep: calling sequence: expected currentCommunicationPoint = {end:.17g} "
            "(the end of the previous step) but was 0.5") in inst.log_text(ERROR)
    rest = _drive(inst, 20, 20)
    assert np.array_equal(np.vstack([first, rest]), expected)
    fast, python = _served(inst)
    assert fast == 120 and python <= 8, (fast, python)
    for i in (inst, reference):
        i.close()


def test_fmu_states_round_trip_across_the_paths(built_fmus, monkeypatch):
    # a state taken after compiled steps restores the Python slave exactly: the same
    # continuation, also after serialization, and after steps on the other path
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    inst = _plant(built_fmus)
    _drive(inst, 0, 30)
    state = inst.fmu.getFMUstate()
    after = _drive(inst, 30, 30)
    inst.fmu.setFMUstate(state)
    assert np.array_equal(_drive(inst, 30, 30), after)
    data = inst.fmu.serializeFMUstate(state)
    _drive(inst, 60, 7)
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(data))
    assert np.array_equal(_drive(inst, 30, 30), after)
    inst.fmu.freeFMUstate(state)
    inst.close()


def test_the_sensor_noise_continues_across_its_blocks_and_states(built_fmus, monkeypatch):
    # the compiled path draws 1024 samples ahead; a state taken inside a block, and the
    # block's end, continue the generator exactly as the Python path does
    def run(python: bool) -> np.ndarray:
        if python:
            monkeypatch.setenv(DISABLE_ENV, "1")
        else:
            monkeypatch.delenv(DISABLE_ENV, raising=False)
        inst = FmuInstance(built_fmus / "Sensor.fmu", "sensor")
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        y, q = inst.refs([f"y[{i}]" for i in (1, 2, 3)]), inst.refs([f"q[{i}]" for i in (1, 2, 3)])
        rows = []
        state = None
        for k in range(1500):
            if k == 700:
                state = inst.fmu.getFMUstate()
            if k == 1100:  # back to step 700 once: the rows from there repeat
                inst.fmu.setFMUstate(state)
            t = (700 if k >= 1100 else 0) + k - (1100 if k >= 1100 else 0)
            inst.fmu.setReal(q, [0.01 * t, 0.0, -0.01 * t])
            rows.append(inst.fmu.getReal(y))
            inst.fmu.doStep(t * 1e-3, 1e-3)
        inst.close()
        return np.array(rows)

    compiled, python = run(False), run(True)
    assert np.array_equal(compiled, python)
    assert np.array_equal(compiled[1100:1500], compiled[700:1100])
    assert len({tuple(r) for r in compiled}) > 1000  # noise indeed


def test_reset_drops_the_old_slaves_path(built_fmus, monkeypatch):
    # pythonfmu's fmi2Reset builds a new slave: the new one attaches its own path, the old
    # one (collected here) is never called again
    import gc

    monkeypatch.delenv(DISABLE_ENV, raising=False)
    fresh, inst = _plant(built_fmus, "fresh"), _plant(built_fmus, "plant")
    expected = _drive(fresh, 0, 30)
    _drive(inst, 0, 45)
    inst.fmu.reset()
    gc.collect()
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.exitInitializationMode()
    assert np.array_equal(_drive(inst, 0, 30), expected)
    fast, _ = _served(inst)
    assert fast == 90  # the new slave's 30 steps, on its own path
    for i in (inst, fresh):
        i.close()
