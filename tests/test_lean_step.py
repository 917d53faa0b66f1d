"""The lean per-step path of BlockSlave (issue 13): request plans for fmi2GetReal/SetReal and
the blocks' own step_snapshot/step_restore/step_non_finite hooks give what the general code
gives, value for value and message for message."""

import math

import numpy as np
import pytest
from fmi_testing import ERROR, Slave, status_of

from cosim.bench.fmi_cost import DirectLoop, heaviest_system
from softarm.fmustate import FmuState, encode, freeze, non_finite

U, Y = ([f"{n}[{i}]" for i in (1, 2, 3)] for n in ("u", "y"))


@pytest.fixture
def gain(built_fmus):
    s = Slave(built_fmus / "Gain.fmu")
    s.set({"k": 0.5, "u[1]": 1.0, "u[2]": -2.0, "u[3]": 0.5})
    s.fmu.exitInitializationMode()
    yield s
    s.close()


def test_get_requests_of_any_shape_give_the_elements(gain):
    """Whole vectors in order take the plan; reversed, partial and mixed requests the
    general path: every one reads the same values."""
    y = gain.get(Y).tolist()
    assert y == [0.5, -1.0, 0.25]
    assert gain.get(["y[3]", "y[1]"]).tolist() == [y[2], y[0]]
    assert gain.get(["y[2]", "y[3]"]).tolist() == y[1:]
    assert gain.get(["k", *Y, "u[2]"]).tolist() == [0.5, *y, -2.0]
    assert gain.get([*Y, *Y]).tolist() == y + y  # a repeated request is served from its plan


def test_a_non_finite_value_in_a_batch_is_named_and_the_rest_applied(gain):
    """The one-sum test of a batch fails: the general path names the value, refuses it and
    sets the others, as element by element."""
    assert status_of(gain.set, {"u[1]": 4.0, "u[2]": math.nan, "u[3]": 2.0}) == ERROR
    assert "fmi2SetReal: u[2] = nan is not finite" in gain.log_text(ERROR)
    assert gain.get(U).tolist() == [4.0, -2.0, 2.0]
    gain.set({"u[1]": 1e308, "u[2]": 1e308, "u[3]": 1e308})  # the sum overflows; all finite
    assert gain.get(U).tolist() == [1e308] * 3
    assert gain.get(Y).tolist() == [5e307] * 3


def _encoded(slave) -> bytes:
    return encode(FmuState("m", "g", {"internal": freeze(slave.internal_state())}))


def _poisoned(state):
    """``state`` with its first float (or first element of its first float array) nan."""
    if isinstance(state, float):
        return math.nan, True
    if isinstance(state, np.ndarray) and state.size:
        out = state.copy()
        out.flat[0] = math.nan
        return out, True
    if isinstance(state, dict):
        out, done = dict(state), False
        for k, v in state.items():
            out[k], done = _poisoned(v) if not done else (v, True)
        return out, done
    return state, False


@pytest.fixture(scope="module")
def study4_slaves(built_fmus):
    system = heaviest_system()
    loop = DirectLoop(system, built_fmus)
    loop.run(0.02, system.step)  # mid-run state: the observer, sensor and law have moved
    return {name: slave for name, (slave, _) in loop.slaves.items()}


@pytest.mark.parametrize("name", ["plant", "observer", "sensor", "controller", "trajectory"])
def test_step_hooks_restore_and_check_what_internal_state_holds(study4_slaves, name):
    slave = study4_slaves[name]
    before = _encoded(slave)
    snapshot = slave.step_snapshot()
    slave.step(slave._time, 1e-3)  # the hook alone: the state moves, the base class is idle
    moved = _encoded(slave)
    slave.step_restore(snapshot)
    assert _encoded(slave) == before
    if name != "plant":  # the plant's internal state is h_next, which may stay at its cap
        assert moved != before
    assert slave.step_non_finite() is None
    poisoned, found = _poisoned(slave.internal_state())
    assert found
    slave.restore_internal_state(poisoned)
    expected = non_finite(slave.internal_state(), "internal")
    assert expected is not None and "nan" in expected
    assert slave.step_non_finite() == expected
    slave.step_restore(snapshot)
    assert _encoded(slave) == before
