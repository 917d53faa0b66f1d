"""Property-based hostile tests of every real FMU (hypothesis, through fmpy).

Random finite and non-finite inputs, parameters and step sizes, and a ``hypothesis.stateful``
machine of random FMI call sequences, asserting: the host never crashes (the FMU never goes
fatal), no fmi2OK with a non-finite output, a refused call leaves the serialized FMU state
unchanged, and save/restore continues bit-identically. Settings are modest and derandomized
so that CI runs the same examples every time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmu_cases import DISCARD, ERROR, MODELS, OK, call, instance, names, started, state_bytes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, precondition, rule

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
ALLOWED = {OK, DISCARD, ERROR}  # never fmi2Fatal: pythonfmu destroys the instance then

hostile_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 1e200, -1e200, 5e-324, math.nan, math.inf]),
    st.floats(-2.0, 2.0),
)
# finite random steps stay short (a 10 s step of the plant is 1e4 internal steps: allowed, but
# seconds of work); the hostile ones are the specials
step_sizes = st.one_of(st.sampled_from([1e-3, 1e-3, 5e-4, 0.0, -0.0, -1e-3, math.nan, math.inf,
                                        -math.inf, 1e6, 1e300, 1e-300, 5e-324]),
                       st.floats(-0.02, 0.02))


def _finite_or_refused(inst, where):
    """Read every output: fmi2OK only with finite values."""
    status, _ = call(inst, inst.get, names(inst, "output"))
    assert status in ALLOWED, where
    if status == OK:
        values = inst.get(names(inst, "output"))
        assert np.all(np.isfinite(values)), (where, values)
    return status


@pytest.mark.parametrize("model", MODELS)
@settings(max_examples=20, **SETTINGS)
@given(data=st.data())
@pytest.mark.slow
def test_random_inputs_and_steps(built_fmus, model, data):
    inst = started(built_fmus, model)
    try:
        inputs = names(inst, "input")
        values = {n: data.draw(hostile_floats, label=n) for n in inputs}
        before = state_bytes(inst)
        status, _ = call(inst, inst.set, values)
        assert status in ALLOWED
        if any(not math.isfinite(v) for v in values.values()):
            assert status == ERROR  # a non-finite input is always refused
        _finite_or_refused(inst, "after the inputs")
        h = data.draw(step_sizes, label="h")
        before = state_bytes(inst)
        status, _ = call(inst, inst.fmu.doStep, 0.0, h)
        assert status in ALLOWED
        if status != OK:
            assert state_bytes(inst) == before  # a refused step changes nothing
        _finite_or_refused(inst, f"after doStep(0, {h!r}) -> {status}")
    finally:
        inst.close()


@pytest.mark.parametrize("model", MODELS)
@settings(max_examples=20, **SETTINGS)
@given(data=st.data())
@pytest.mark.slow
def test_random_parameters(built_fmus, model, data):
    inst = instance(built_fmus, model)
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        params = names(inst, "parameter")
        chosen = data.draw(st.lists(st.sampled_from(params), max_size=4, unique=True))
        for name in chosen:
            assert call(inst, inst.set, {name: data.draw(hostile_floats, label=name)})[0] \
                in ALLOWED
        status, _ = call(inst, inst.fmu.exitInitializationMode)
        assert status in ALLOWED
        _finite_or_refused(inst, "after exitInitializationMode")
        assert call(inst, inst.fmu.doStep, 0.0, 1e-3)[0] in ALLOWED
        _finite_or_refused(inst, "after one step")
    finally:
        inst.close()


class FmiCalls(RuleBasedStateMachine):
    """Random FMI call sequences on one started instance of ``model``."""

    model = ""
    fmu_dir = None

    @initialize()
    def start(self):
        self.inst = started(self.fmu_dir, self.model)
        self.t = 0.0
        self.saved: tuple[bytes, float] | None = None
        self.inputs = names(self.inst, "input")

    def teardown(self):
        if hasattr(self, "inst"):
            self.inst.close()

    def _refused_changes_nothing(self, fn, *args):
        before = state_bytes(self.inst)
        status, _ = call(self.inst, fn, *args)
        assert status in ALLOWED
        if status != OK:
            assert state_bytes(self.inst) == before
        return status

    @precondition(lambda self: self.inputs)
    @rule(data=st.data(), value=hostile_floats)
    def set_input(self, data, value):
        name = data.draw(st.sampled_from(self.inputs))
        self._refused_changes_nothing(self.inst.set, {name: value})

    @rule(h=step_sizes, late=st.sampled_from([0.0, 0.0, 0.0, 0.5, -1e-3, math.nan]))
    def step(self, h, late):
        """doStep at the expected time, or late by a fraction of max(1 s, |t|)."""
        t = self.t + late * max(1.0, abs(self.t))
        status = self._refused_changes_nothing(self.inst.fmu.doStep, t, h)
        if status == OK:
            assert late == 0.0
            self.t += h

    @rule()
    def read(self):
        _finite_or_refused(self.inst, f"at t = {self.t}")

    @rule()
    def save(self):
        self.saved = (state_bytes(self.inst), self.t)

    @precondition(lambda self: self.saved is not None)
    @rule()
    def restore_and_replay(self):
        data, t = self.saved

        def replay():
            state = self.inst.fmu.deSerializeFMUstate(data)
            self.inst.fmu.setFMUState(state)
            self.inst.fmu.freeFMUState(state)
            runs, tk = [], t
            for _ in range(3):
                status, _ = call(self.inst, self.inst.fmu.doStep, tk, 1e-3)
                tk += 1e-3 if status == OK else 0.0
                got = call(self.inst, self.inst.get, names(self.inst, "output"))[0]
                runs.append((status, got, state_bytes(self.inst)))
            return runs, tk

        first, t_end = replay()
        second, _ = replay()
        assert first == second  # bit-identical continuation, statuses included
        self.t = t_end


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.slow
def test_random_fmi_call_sequences(built_fmus, model):
    machine = type(f"FmiCalls_{model}", (FmiCalls,), {"model": model, "fmu_dir": built_fmus})
    machine.TestCase.settings = settings(max_examples=10, stateful_step_count=15, **SETTINGS)
    machine.TestCase().runTest()
