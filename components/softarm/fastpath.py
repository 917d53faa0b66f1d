"""The compiled step path: an FMU's stepping calls served by its binary, without Python.

With compiled kernels, an FMU whose block offers a plan (``BlockSlave.fast_plan``) attaches
a :class:`StepPath` to its instance in the status shim (cosim/runtime/fmi_shim.c). While it
is armed, the shim serves ``fmi2SetReal`` of inputs, ``fmi2GetReal`` of inputs and outputs
and ``fmi2DoStep`` itself, by numba C callbacks over the same kernels the Python block
runs (kernel_code's ``*_step`` and ``*_outputs``), on a workspace array ``ws``:

    ws[0]  the time where the next step starts (s)     ws[1]  1 while the outputs are stale
    ws[2]  len(ws)                                      ws[3]  the number of fields
    ws[4 + 2 k], ws[5 + 2 k]  offset and length of field k, in the order the kernels expect
    then the fields: the state (inputs, outputs, the block's own state), then constants

Every other call, and any call a callback declines, runs the FMU's Python as before: the
shim first calls :meth:`StepPath.pull` (ws -> the slave's attributes) if the shim changed
ws, and afterwards :meth:`StepPath.push` (the slave -> ws), which re-arms the path when the
slave is stepping with valid parameters. So the slave reports every error itself, and a run
gives the same floats whichever path served each call (tests/test_fast_path.py).

``SOFTARM_NO_STEP_PATH=1`` keeps every call in Python (the kernels still run).
"""

from __future__ import annotations

import ctypes
import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: set to 1 to serve every call through the FMU's Python
DISABLE_ENV = "SOFTARM_NO_STEP_PATH"
VERSION = 2  # SOFTARM_FAST_VERSION of the shim
HEADER = 4

_CALLBACK = ctypes.CFUNCTYPE(None)


class _Context(ctypes.Structure):
    """The shim's ``softarm_fast`` (same fields, same order)."""

    _fields_ = [("version", ctypes.c_int), ("armed", ctypes.c_int), ("c_ahead", ctypes.c_int),
                ("n_vr", ctypes.c_int), ("n_mutable", ctypes.c_int), ("reserved", ctypes.c_int),
                ("ws", ctypes.c_void_p), ("snapshot", ctypes.c_void_p),
                ("set_slot", ctypes.c_void_p), ("get_slot", ctypes.c_void_p),
                ("step", ctypes.c_void_p), ("outputs", ctypes.c_void_p),
                ("pull", _CALLBACK), ("push", _CALLBACK),
                ("max_h", ctypes.c_double), ("time_tolerance", ctypes.c_double),
                ("calls_fast", ctypes.c_double), ("calls_python", ctypes.c_double),
                ("stop_limit", ctypes.c_double)]


@dataclass
class Plan:
    """What a block gives the step path.

    step, outputs: the C callbacks (numba cfuncs; ``outputs`` None when the block has no
    outputs to compute); order: the field names in the order the callbacks read them.
    A field named like a Real input or output of the block is that variable; the others
    come from ``state()`` (the block's own state, restored with the rest when a call
    declines) and ``constants()``, both ``{name: array}``, called at every push, and go
    back to the block through ``unpack(views)`` at every pull (``views``: name -> view
    into ws of each state field).
    """

    step: object
    outputs: object | None
    order: tuple[str, ...]
    state: Callable[[], dict]
    constants: Callable[[], dict]
    unpack: Callable[[dict], None]
    max_h: float = math.inf  # set by BlockSlave from max_step and max_substeps


def layout(order: tuple[str, ...], sizes: dict[str, int], constants: set[str]
           ) -> tuple[np.ndarray, dict[str, int], int]:
    """The workspace of fields ``sizes`` (name -> length; ``order`` first, in the kernels'
    order, then the others): (ws with its header filled and zero fields, offsets by name,
    n_mutable = the length of the header and the fields not in ``constants``, which come
    last)."""
    names = list(order) + [n for n in sizes if n not in order]
    mutable = [n for n in names if n not in constants]
    offset = HEADER + 2 * len(order)
    offsets: dict[str, int] = {}
    for name in mutable + [n for n in names if n in constants]:
        offsets[name] = offset
        offset += sizes[name]
    ws = np.zeros(offset)
    ws[2], ws[3] = offset, len(order)
    for k, name in enumerate(order):
        ws[HEADER + 2 * k], ws[HEADER + 2 * k + 1] = offsets[name], sizes[name]
    return ws, offsets, HEADER + 2 * len(order) + sum(sizes[n] for n in mutable)


class StepPath:
    """One instance's workspace and shim context (see the module doc).

    slave: the BlockSlave; plan: its :class:`Plan`; variables: ``{attr: size or None}`` of
    its Real inputs and outputs; settable, gettable: ``{vr: (attr, index)}`` of the values
    the shim may set and get (index -1: a scalar); n_vr: the number of value references;
    time_tolerance: as the slave's doStep; stop_limit: the latest end of a step the shim
    serves (the slave's stopTime with its tolerance; the slave refuses later ones).
    """

    def __init__(self, slave, plan: Plan, variables: dict, settable: dict, gettable: dict,
                 n_vr: int, time_tolerance: float, stop_limit: float = math.inf) -> None:
        self.slave, self.plan, self.variables = slave, plan, variables
        state, constants = plan.state(), plan.constants()
        clash = set(variables) & (set(state) | set(constants))
        if clash:
            raise ValueError(f"step path fields {sorted(clash)} are variables of the block and "
                             "also in its state or constants")
        sizes = {}
        for name in plan.order:
            if name not in variables and name not in state and name not in constants:
                raise ValueError(f"step path field {name!r} is neither a variable nor in the "
                                 "block's state or constants")
            sizes[name] = (np.size(state[name]) if name in state else
                           np.size(constants[name]) if name in constants else 0)
        # every Real input and output gets a field (those the callbacks do not read after
        # theirs), so that the shim sets and gets every one of them
        for name, size in variables.items():
            sizes[name] = 1 if size is None else size
        self.ws, self.offsets, self.n_mutable = layout(plan.order, sizes, set(constants))
        self.views = {n: self.ws[self.offsets[n]:self.offsets[n] + sizes[n]] for n in sizes}
        self._var_fields = list(variables)
        self._state_fields = [n for n in plan.order if n not in variables and n not in constants]
        self._snapshot = np.zeros(self.n_mutable)
        self._set_slot = np.full(n_vr, -1, dtype=np.intc)
        self._get_slot = np.full(n_vr, -1, dtype=np.intc)
        for table, slots in ((settable, self._set_slot), (gettable, self._get_slot)):
            for vr, (attr, index) in table.items():
                slots[vr] = self.offsets[attr] + max(index, 0)
        self._pull_cb, self._push_cb = _CALLBACK(self.pull), _CALLBACK(self.push)
        c = self.context = _Context()
        c.version, c.n_vr, c.n_mutable = VERSION, n_vr, self.n_mutable
        c.ws, c.snapshot = self.ws.ctypes.data, self._snapshot.ctypes.data
        c.set_slot, c.get_slot = self._set_slot.ctypes.data, self._get_slot.ctypes.data
        c.step = plan.step.address
        c.outputs = plan.outputs.address if plan.outputs is not None else None
        c.pull, c.push = self._pull_cb, self._push_cb
        c.max_h, c.time_tolerance, c.stop_limit = plan.max_h, time_tolerance, stop_limit
        self.failure: str | None = None  # why a push or pull failed (then off for good)

    # ------------------------------------------------------------------ shim callbacks
    def push(self) -> None:
        """The slave's state into ws; armed when the slave may be stepped (callback: never
        raises, a failure disarms the path and is kept in ``failure``)."""
        try:
            # after a failed pull the slave may have missed state: the path stays off
            armed = self.failure is None and self.slave._step_path_allowed()
            ws, slave, views = self.ws, self.slave, self.views
            ws[0] = slave._time
            ws[1] = 1.0 if slave._dirty else 0.0
            for name in self._var_fields:
                views[name][:] = getattr(slave, name)
            if armed:
                state, constants = self.plan.state(), self.plan.constants()
                for name in self._state_fields:
                    views[name][:] = np.ravel(state[name])
                for name, value in constants.items():
                    if name in views:
                        views[name][:] = np.ravel(value)
            self.context.armed = int(armed)
        except Exception as exc:  # noqa: BLE001 - a C callback must not raise
            self.context.armed = 0
            self.failure = f"push: {type(exc).__name__}: {exc}"

    def pull(self) -> None:
        """ws into the slave (callback: never raises)."""
        try:
            ws, slave, views = self.ws, self.slave, self.views
            slave._time = float(ws[0])
            slave._dirty = bool(ws[1] != 0.0)
            for name in self._var_fields:
                if self.variables[name] is None:
                    setattr(slave, name, float(views[name][0]))
                else:
                    getattr(slave, name)[:] = views[name]
            self.plan.unpack({n: views[n] for n in self._state_fields})
        except Exception as exc:  # noqa: BLE001
            self.context.armed = 0
            self.failure = f"pull: {type(exc).__name__}: {exc}"

    @property
    def calls(self) -> tuple[int, int]:
        """(calls the shim served, calls that ran the slave's Python) so far."""
        return int(self.context.calls_fast), int(self.context.calls_python)


def disabled() -> bool:
    """True when ``SOFTARM_NO_STEP_PATH`` asks for every call through Python."""
    return os.environ.get(DISABLE_ENV, "") not in ("", "0")


__all__ = ["Plan", "StepPath", "layout", "disabled", "DISABLE_ENV"]
