"""FMI 2.0 co-simulation adapter: :class:`BlockSlave`, the base class of every project FMU.

This is the only module of the package that imports pythonfmu. An FMU script subclasses
:class:`BlockSlave`, declares its variables in ``__init__`` and implements a few hooks::

    class Gain(BlockSlave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.parameter("k", 2.0, "1", "gain")
            self.input("u", np.zeros(3), "m", "input")                  # u[1] u[2] u[3]
            self.output("y", np.zeros(3), "m", "k*u", depends_on=["u[i]", "k"])

        def validate_parameters(self):          # at exitInitializationMode
            if not self.k > 0:
                raise ValueError(f"k = {self.k:g} must be > 0")

        def compute_outputs(self):              # outputs from inputs, parameters, state
            self.y[:] = self.k * self.u

        def step(self, t, h):                   # advance the state from t to t + h
            ...

Variables
    ``parameter``/``input``/``output`` declare Real variables; a vector (``size=n`` or an
    array value) is exposed as ``name[1]`` .. ``name[n]`` and backed by ONE float numpy array
    ``self.name`` (update it in place or reassign it, both work). ``boolean_parameter`` and
    ``integer_parameter`` declare Boolean / Integer parameters. Parameters are ``fixed``
    (settable until exitInitializationMode) unless ``tunable=True``: a tunable parameter may
    be set between steps; the next get* or doStep validates the parameters again and calls
    the ``tune()`` hook, so the new value acts from that communication point on.

Metadata (Reference-FMUs convention)
    Every variable needs a description (the build fails without one). ``bound=`` (a
    ``softarm.bounds.Bound``) gives a Real or Integer parameter its range: it is written as
    ``min``/``max`` in the modelDescription and checked, with the bound's message, before
    ``validate_parameters`` runs, so the XML and the refusal cannot disagree. Every unit gets
    a ``BaseUnit`` (``softarm.units``); every FMU a DefaultExperiment (0 to 10 s in steps of
    1 ms; a block that integrates adds its default ``rtol`` as the tolerance). The Real
    start values are written exactly (repr), and an instance starts its parameters and
    inputs from the start values of its own modelDescription.xml: the code's defaults, unless
    the XML was rewritten (cosim.runtime.startvalues); a start it cannot take is refused at
    exitInitializationMode like an invalid parameter.

Outputs and direct feedthrough
    ``output(..., depends_on=None)``: a state-like output, ``initial="exact"``, start = value,
    no direct feedthrough. ``depends_on=[names]``: ``initial="calculated"``; each name is an
    input or a parameter: ``"u"`` (all elements of u), ``"u[i]"`` (the element with the same
    index as the output element) or ``"u[2]"``. Inputs listed become the ``<Outputs>``
    dependencies; inputs and parameters listed become the ``<InitialUnknowns>`` dependencies.
    Any set* call marks the outputs stale, and so does a step; the next get* call first runs
    ``compute_outputs()`` (in initialization mode preceded by ``initialize()`` when the
    parameters validate). Outputs are therefore valid in initialization mode too. A state
    output initialised from a parameter (q from q0) declares ``depends_on=["q0[i]"]`` and is
    set in ``initialize()``. ``compute_outputs`` must not change the state.

Errors (never an exception out of an FMI entry point: pythonfmu turns those into fmi2Fatal)
    - non-finite Real set -> fmi2Error, log ``"tau[2] = nan is not finite"``, value refused;
    - ``validate_parameters`` raising at exitInitializationMode (or at the first doStep after a
      tunable parameter changed) -> fmi2Error with its message; doStep then keeps failing;
    - ``step`` raising :class:`StepRejected` -> fmi2Discard, log with time and reason (the step
      must not have changed the state: compute into locals, assign at the end);
    - any other exception in a hook -> fmi2Error, log with time, type and message.
    pythonfmu itself can only return fmi2OK, fmi2Discard (do_step returned False) or fmi2Fatal.
    fmi2Error needs the status shim that the project's build puts in the FMU binary: the slave
    reports the status to it with ctypes (see cosim/runtime/fmi_shim.c; linux64 and
    win64). Without the shim (an FMU built without a compiler for its platform, or the class
    used directly) errors are only logged; doStep still returns fmi2Discard.
    With the shim every line of status fmi2Warning or worse reaches the host's logger
    whatever loggingOn and fmi2SetDebugLogging say (fmi2OK lines only with logging on);
    without it pythonfmu shows nothing unless the host instantiated with loggingOn. The worst
    status of the last failing call is also kept in ``self.last_error = (status, message)``.

FMI calling sequence (FMI 2.0 co-simulation state machine, as the Modelica Reference-FMUs)
    A call the state machine does not allow in the current phase (instantiated,
    initialization mode, step mode, terminated) returns fmi2Error with ``calling sequence``
    in the message and changes nothing: doStep before fmi2ExitInitializationMode, a second
    fmi2ExitInitializationMode, get* before fmi2EnterInitializationMode, set* after
    fmi2Terminate, ... ``fmi2DoStep`` also needs a finite step size h > 0, a current
    communication point equal to the end of the previous step (the start time at first) and,
    when fmi2SetupExperiment defined a stopTime, an end t + h not after it (both within
    ``TIME_TOLERANCE``).

Never fmi2OK with a non-finite value
    After ``compute_outputs`` every Real output is checked: a non-finite one gives fmi2Error
    naming it and the largest of the inputs and parameters it depends on, and the outputs
    keep their previous values. After ``step`` the outputs and ``internal_state()`` are
    checked: a non-finite value rejects the step (fmi2Discard, naming it and the largest
    inputs and parameters) and restores the state from before the step (the hooks
    ``step_snapshot``/``step_restore``/``step_non_finite`` do this for ``internal_state()``;
    a block may override them with cheap copies of its own state). So do an
    ``ArithmeticError`` (OverflowError, ZeroDivisionError) in ``step`` (fmi2Discard, so a
    master can retry with a smaller step) and any other exception (fmi2Error).

Work per doStep
    A block with a ``max_step`` parameter integrates in substeps of at most ``max_step``; a
    doStep needing more than ``max_substeps`` (class attribute, default 1e4) of them is
    rejected up front with fmi2Discard naming the limit (``substeps(h)`` is the hook).

The compiled step path (softarm/fastpath.py)
    A block whose ``fast_plan(kernels)`` returns a plan (numba C callbacks doing what
    ``step`` and ``compute_outputs`` do, and the fields they read) gets, at
    exitInitializationMode, a workspace that the status shim steps without Python: fmi2SetReal
    of inputs, fmi2GetReal of inputs and outputs, fmi2DoStep. Everything else, and every call a
    callback declines, runs this class as described here; the shim hands the state over
    before (``StepPath.pull``) and takes it back after (``StepPath.push``, which arms the path
    only while stepping with parameters that validated). Not with ``SOFTARM_NO_STEP_PATH=1``,
    without kernels, without the shim, or for a block that overrides ``substeps``.

FMU state (no pickle: see softarm/fmustate.py)
    fmi2GetFMUstate copies every declared variable, ``internal_state()`` (a dict of floats,
    ints, bools, strs, float arrays, lists/tuples and dicts of those; copied by ``freeze``)
    and the base class's own state (time, outputs stale) into an ``FmuState`` carrying the
    model name and GUID. fmi2SetFMUstate first checks the identity and compares the
    candidate with a snapshot of the instance (same keys, types and shapes; finite floats);
    only then is anything applied (arrays in place, ``restore_internal_state(copy)``), and if
    ``restore_internal_state`` still raises, the snapshot is put back. Anything refused gives
    fmi2Error and leaves the state unchanged. Serialization is the typed JSON of fmustate;
    fmi2DeSerializeFMUstate already refuses bytes that are not a state of this FMU (the same
    checks; pythonfmu runs it on the class, which finds the slave through the shim's
    ``softarm_calling_instance``). A state the host hands back to fmi2GetFMUstate or
    fmi2DeSerializeFMUstate for re-use (FMI 2.0) is refilled in place, so the host keeps its
    pointer (the shim's ``softarm_reusable_state``).
"""

from __future__ import annotations

import ctypes
import inspect
import math
import os
import sys
import traceback
import weakref
from itertools import chain
from operator import attrgetter
from typing import Any

import numpy as np
from pythonfmu import (
    Boolean,
    DefaultExperiment,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
)
from pythonfmu.enums import Fmi2Status

from . import fastpath, kernels
from .bounds import Bound
from .fmustate import (
    FmuState,
    StateFormatError,
    article,
    check_like,
    decode,
    encode,
    freeze,
    non_finite,
)
from .units import base_unit

__all__ = ["BlockSlave", "StepRejected", "Fmi2Status", "DefaultExperiment", "all_finite"]

OK, DISCARD, ERROR = Fmi2Status.ok, Fmi2Status.discard, Fmi2Status.error
_NO_REPORTER = object()
_SHIM_FUNCTIONS: dict[tuple, Any] = {}  # (binary path, name) -> a shim's ctypes function or None
_LIBRARIES: list[ctypes.CDLL] = []  # never unloaded, so the functions above stay valid
# the shim's key of each live instance (its fmi2Component) -> the slave: pythonfmu runs
# fmi2DeSerializeFMUstate on the class, which finds the slave it is for by the key
_SLAVES: dict[int, weakref.ref] = {}


class StepRejected(Exception):
    """Raised by :meth:`BlockSlave.step` to reject a step: doStep returns fmi2Discard."""


# Phases of the FMI 2.0 co-simulation state machine, and where each call is allowed
# (the masks of the Modelica Reference-FMUs, fmi2Functions.c).
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = range(4)
_PHASE_TEXT = ("before fmi2EnterInitializationMode", "in initialization mode",
               "after fmi2ExitInitializationMode", "after fmi2Terminate")
_GETTERS = frozenset({INITIALIZATION, STEPPING, TERMINATED})
_SETTERS = frozenset({INSTANTIATED, INITIALIZATION, STEPPING})
_ALLOWED = {
    "fmi2SetupExperiment": frozenset({INSTANTIATED}),
    "fmi2EnterInitializationMode": frozenset({INSTANTIATED}),
    "fmi2ExitInitializationMode": frozenset({INITIALIZATION}),
    "fmi2DoStep": frozenset({STEPPING}),
    "fmi2Terminate": frozenset({INITIALIZATION, STEPPING}),
    **{f"fmi2Get{t}": _GETTERS for t in ("Real", "Integer", "Boolean", "String")},
    **{f"fmi2Set{t}": _SETTERS for t in ("Real", "Integer", "Boolean", "String")},
}
#: every FMU's DefaultExperiment (s): the studies' horizon and communication step
DEFAULT_START, DEFAULT_STOP, DEFAULT_STEP = 0.0, 10.0, 1e-3
_INF = math.inf
TIME_TOLERANCE = 1e-12  # relative to max(1 s, |t|): hosts round t_k = t0 + k h differently


class _NonFinite(Exception):
    """A hook produced a non-finite value (the message names it)."""


class _BadState:
    """What fmi2DeSerializeFMUstate made of bytes that are not a valid state: the reason,
    reported by fmi2SetFMUstate (a static method cannot log)."""

    __slots__ = ("reason", "data")

    def __init__(self, reason: str, data: bytes) -> None:
        self.reason, self.data = reason, data


def _fmt(value) -> str:
    if isinstance(value, np.ndarray):
        return "[" + ", ".join(f"{v:.6g}" for v in value.tolist()) + "]"
    return f"{value:.6g}" if isinstance(value, float) else repr(value)


def all_finite(values: list) -> bool:
    """True when every float of ``values`` is finite (False may also mean that their sum
    overflows: callers then look at each value). A sum is finite only if every term is (nan
    and inf propagate, inf - inf is nan), and summing a short list costs a fraction of a
    per-element test."""
    total = sum(values)
    return total - total == 0.0


def _step_where(t: float, h: float) -> str:
    """The start of a doStep message: ``fmi2DoStep: t = 0.25, h = 0.001``."""
    return f"fmi2DoStep: t = {t:.9g}, h = {h:.3g}"


def _exact(value: float) -> str:
    """The shortest text that reads back as exactly ``value`` (repr), without a trailing
    ``.0`` (``0``, ``1700``, ``0.1``, ``5e-324``), as pythonfmu writes whole numbers."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _set_range(element, bound: Bound) -> None:
    """``min``/``max`` of a Real or Integer element from ``bound`` (exact)."""
    for attribute, value in (("min", bound.min), ("max", bound.max)):
        if value is not None:
            element.set(attribute, _exact(value) if element.tag == "Real"
                        else str(int(value)))


def _model_description(resources: str | None) -> tuple[str, dict[str, tuple[str, str]]]:
    """The GUID in the modelDescription.xml next to ``resources`` and the start values of
    its parameters and inputs, ``name -> (type, text)`` ("" and {} when there is none)."""
    if not resources:
        return "", {}
    try:
        from xml.etree.ElementTree import parse

        root = parse(os.path.join(os.path.dirname(resources), "modelDescription.xml")).getroot()
    except (OSError, SyntaxError):
        return "", {}
    starts = {}
    for sv in root.iter("ScalarVariable"):
        if sv.get("causality") in ("parameter", "input") and len(sv) and "start" in sv[0].attrib:
            starts[sv.get("name")] = (sv[0].tag, sv[0].get("start"))
    return root.get("guid") or "", starts


_BOOLEAN_TEXT = {"true": True, "1": True, "false": False, "0": False}


def _parse_start(type_: str, text: str):
    """A start value of the modelDescription as a Python value; ValueError when it is not
    one of ``type_``."""
    if type_ == "Real":
        return float(text)
    if type_ == "Integer":
        return int(text)
    if text not in _BOOLEAN_TEXT:
        raise ValueError(f"{text!r} is not a Boolean (true, false, 1, 0)")
    return _BOOLEAN_TEXT[text]


def _binary_path(resources: str, model_identifier: str) -> str:
    bits = "64" if sys.maxsize > 2**32 else "32"
    if sys.platform.startswith("win"):
        platform, ext = "win" + bits, ".dll"
    elif sys.platform == "darwin":
        platform, ext = "darwin" + bits, ".dylib"
    else:
        platform, ext = "linux" + bits, ".so"
    return os.path.join(os.path.dirname(resources), "binaries", platform, model_identifier + ext)


def _shim_function(resources: str | None, model_identifier: str, name: str, argtypes,
                   restype):
    """The function ``name`` of this FMU's binary (the status shim), or None."""
    if not resources:
        return None
    path = _binary_path(resources, model_identifier)
    fn = _SHIM_FUNCTIONS.get((path, name), _NO_REPORTER)
    if fn is _NO_REPORTER:
        try:
            lib = ctypes.CDLL(path)  # same handle as the host's; our reference keeps it loaded
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = argtypes, restype
            _LIBRARIES.append(lib)
        except (OSError, AttributeError):
            fn = None
        _SHIM_FUNCTIONS[(path, name)] = fn
    return fn


def _status_reporter(resources: str | None, model_identifier: str):
    """The shim's ``softarm_report_status`` of this FMU's binary, or None."""
    return _shim_function(resources, model_identifier, "softarm_report_status", [ctypes.c_int],
                          None)


def _calling_instance(resources: str | None, model_identifier: str):
    """The shim's ``softarm_calling_instance`` of this FMU's binary, or None."""
    return _shim_function(resources, model_identifier, "softarm_calling_instance", [],
                          ctypes.c_void_p)


def _forget_slave(key: int):
    """The weakref callback that removes ``key`` when its slave goes (unless the key has a
    new slave by then: fmi2Reset, or a freed instance's address used again)."""
    def forget(ref: weakref.ref) -> None:
        if _SLAVES.get(key) is ref:
            del _SLAVES[key]
    return forget


def _calling_slave() -> BlockSlave | None:
    """The slave whose FMI call a shim of this package's FMUs is running on this thread
    (each binary has its own thread-local key; only the one in a call has one), or None."""
    for (_, name), fn in list(_SHIM_FUNCTIONS.items()):
        if name == "softarm_calling_instance" and fn is not None:
            key = fn()
            if key:
                ref = _SLAVES.get(key)
                return ref() if ref is not None else None
    return None


def _describe(exc: BaseException) -> str:
    """``Type: message (file.py:line in func)``, at the innermost frame of the FMU's own code."""
    where = ""
    frames = traceback.extract_tb(exc.__traceback__)
    own = [f for f in frames if f.filename.endswith(".py")
           and "site-packages" not in f.filename and "dist-packages" not in f.filename]
    if own or frames:
        f = (own or frames)[-1]
        where = f" ({os.path.basename(f.filename)}:{f.lineno} in {f.name})"
    return f"{type(exc).__name__}: {exc}{where}"


_tolist = np.ndarray.tolist
_chain = chain.from_iterable


class _OutputGroup:
    """Output attributes read together before and after every step and refresh: one
    ``attrgetter`` call fetches them all, and when all are arrays ``map`` lists them
    without a Python-level loop (~0.5 us instead of ~1 us for four vectors)."""

    __slots__ = ("attrs", "fetch", "arrays")

    def __init__(self, attrs: list[str], sizes: dict[str, int | None]) -> None:
        self.attrs = attrs
        if len(attrs) == 1:
            name = attrs[0]
            self.fetch = lambda obj: (getattr(obj, name),)
        else:
            self.fetch = attrgetter(*attrs) if attrs else (lambda obj: ())
        self.arrays = all(sizes[a] is not None for a in attrs)

    def save(self, obj) -> list:
        """The values (lists for arrays), in the order of ``attrs``."""
        values = self.fetch(obj)
        if self.arrays:
            try:
                return list(map(_tolist, values))
            except TypeError:
                pass  # an attribute rebound to something else than an array
        return [v.tolist() if isinstance(v, np.ndarray) else v for v in values]

    def finite(self, obj) -> bool:
        """True when every value is finite; False may be an overflowing sum (all_finite)."""
        try:
            if self.arrays:
                total = sum(_chain(map(_tolist, self.fetch(obj))))
            else:
                total = 0.0
                for v in self.fetch(obj):
                    total += sum(v.tolist()) if type(v) is np.ndarray else v
        except TypeError:
            return False  # e.g. a 2-D array: the caller looks at each value
        return total - total == 0.0


class _Var:
    """Book-keeping of one FMI scalar: backing attribute, element index (-1 = scalar)."""

    __slots__ = ("name", "attr", "index", "type", "causality", "unit", "depends_on", "fmi",
                 "bound")

    def __init__(self, name, attr, index, type_, causality, unit, depends_on, bound=None):
        self.name, self.attr, self.index, self.type = name, attr, index, type_
        self.causality, self.unit, self.depends_on = causality, unit, depends_on
        self.bound: Bound | None = bound
        self.fmi = None  # the pythonfmu ScalarVariable


class _BlockType(type(Fmi2Slave)):
    """Runs ``BlockSlave._finish_declarations`` after a block's own ``__init__``: the
    constant ``sections`` is then the last variable, so it moves no value reference of the
    block's own variables (a one-section FMU's are those of the FMUs before it existed)."""

    def __call__(cls, *args, **kwargs):
        block = super().__call__(*args, **kwargs)
        block._finish_declarations()
        return block


class BlockSlave(Fmi2Slave, metaclass=_BlockType):
    """Base class of the project's FMUs; see the module docstring for the full contract.

    ``sections`` (class attribute, default 1): the number of sections of the arm the block
    serves; its per-actuator signals have ``actuators`` = 3 sections values. A family for
    n sections subclasses each block with ``sections = n`` (cosim.runtime.build); every FMU
    has the constant Integer ``sections``.

    Hooks for subclasses (all optional except ``step``):
      - ``validate_parameters()``: raise ``ValueError("m = -1 must be > 0")`` for bad values;
      - ``initialize()``: derive the state from parameters / start values (idempotent; run
        at exitInitializationMode and before outputs are read in initialization mode);
      - ``compute_outputs()``: update the outputs from inputs, parameters and state;
      - ``step(t, h)``: advance the state over [t, t + h]; raise StepRejected to reject;
      - ``internal_state() -> dict`` / ``restore_internal_state(d)``: non-variable state.
    """

    #: the number of sections of the arm (a family for n sections sets it: cosim.runtime.build)
    sections: int = 1
    #: run the n-section model even at one section (the family ``<Name>_1s``: how the tests
    #: and the benchmark hold the general code to the one-section code)
    general_model: bool = False

    @property
    def actuators(self) -> int:
        """The number of actuators, 3 per section: the length of every per-actuator signal."""
        return 3 * self.sections

    @property
    def chained(self) -> bool:
        """Whether the block runs the n-section model (softarm.sections)."""
        return self.sections > 1 or self.general_model

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        doc = inspect.getdoc(type(self))  # a family's subclass inherits its block's
        if self.description is None and doc:
            self.description = doc.strip().splitlines()[0]
        if self.sections != 1 and self.description:
            self.description = f"{self.description.rstrip('.')} ({self.sections} sections)"
        self._decl: list[_Var] = []  # index = value reference
        self._attrs: dict[str, int | None] = {}  # backing attribute -> size (None: scalar)
        self._get: dict[str, dict[int, tuple[str, int]]] = {
            "Real": {}, "Integer": {}, "Boolean": {}}
        # vr -> (attr, index, name, mode); mode 0: always settable, 1: tunable parameter,
        # 2: only until exitInitializationMode. Calculated outputs are not settable.
        self._set: dict[str, dict[int, tuple[str, int, str, int]]] = {
            "Real": {}, "Integer": {}, "Boolean": {}}
        self._dirty = True  # outputs stale: compute_outputs() before the next get
        self._phase = INSTANTIATED
        self._time = 0.0  # s, where the next doStep must start
        # the FMU starts from the start values of its own modelDescription.xml: they equal
        # the code's defaults unless the XML was rewritten (softarm export-ssp
        # --embed-parameters), so hosts that only read the XML see what runs
        self._guid, self._xml_starts = _model_description(self.resources)
        self._start_problems: list[str] = []  # reported as invalid parameters
        self._outputs: tuple[_OutputGroup, _OutputGroup] | None = None  # _output_group
        self._check_params = False  # validate parameters before the next step
        self._params_invalid = False
        self.start_time = 0.0
        self.stop_time: float | None = None
        self._stop_limit = _INF  # the latest end of a step: stopTime and the tolerance
        self.last_error: tuple[Fmi2Status, str] | None = None
        self.default_experiment = DefaultExperiment(DEFAULT_START, DEFAULT_STOP, DEFAULT_STEP)
        self._kernels: Any = _NO_REPORTER  # not looked up yet (see compiled_kernels)
        # value references of a get/set request -> how to serve it (see get_real, set_real)
        self._get_plans: dict[tuple, tuple] = {}
        self._set_plans: dict[tuple, tuple] = {}
        self.step_path: fastpath.StepPath | None = None  # see fast_plan
        # pythonfmu runs the constructor inside the shim's fmi2Instantiate (and fmi2Reset):
        # its key for this instance, by which the class finds it (_fmu_state_from_bytes)
        calling = _calling_instance(self.resources, self.modelName)
        key = calling() if calling is not None else None
        if key:
            _SLAVES[key] = weakref.ref(self, _forget_slave(key))

    #: the most internal substeps one doStep may take (see ``substeps``)
    max_substeps: int = 10_000

    @property
    def _initialized(self) -> bool:
        return self._phase >= STEPPING

    def compiled_kernels(self):
        """``softarm.kernels.load()``'s compiled module, or None. The first call of an
        instance that gets None logs, once, that it runs the pure-Python reference model
        and why (results agree with the compiled ones to rounding: tests/test_kernels.py)."""
        if self._kernels is _NO_REPORTER:
            self._kernels, why = kernels.load()
            if self._kernels is None:
                self._log(f"{self.modelName} '{self.instance_name}': running uncompiled, the "
                          f"pure-Python reference model: {why}", Fmi2Status.warning)
        return self._kernels

    # ------------------------------------------------------------------ declarations
    def parameter(self, name, value, unit="", description="", size=None, *, tunable=False,
                  bound: Bound | None = None):
        """Real parameter (vector if ``size`` is given or ``value`` is an array); ``bound``:
        its range, written as min/max and checked (module doc)."""
        if isinstance(value, bool):
            raise TypeError(f"{name}: use boolean_parameter() for a Boolean parameter")
        var = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
        self._declare("Real", name, value, unit, description, size, Fmi2Causality.parameter,
                      var, Fmi2Initial.exact, 1 if tunable else 2, bound=bound)

    def boolean_parameter(self, name, value, description="", *, tunable=False):
        var = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
        self._declare("Boolean", name, bool(value), "", description, None,
                      Fmi2Causality.parameter, var, Fmi2Initial.exact, 1 if tunable else 2)

    def integer_parameter(self, name, value, description="", *, tunable=False,
                          bound: Bound | None = None):
        var = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
        self._declare("Integer", name, int(value), "", description, None,
                      Fmi2Causality.parameter, var, Fmi2Initial.exact, 1 if tunable else 2,
                      bound=bound)

    def input(self, name, value, unit="", description="", size=None):
        """Continuous Real input (vector if ``size`` is given or ``value`` is an array)."""
        self._declare("Real", name, value, unit, description, size, Fmi2Causality.input,
                      Fmi2Variability.continuous, None, 0)

    def output(self, name, value, unit="", description="", size=None, depends_on=None):
        """Continuous Real output; ``depends_on`` (see module doc) makes it calculated."""
        if depends_on is None:
            initial, mode = Fmi2Initial.exact, 2
        else:
            initial, mode = Fmi2Initial.calculated, None
            depends_on = [depends_on] if isinstance(depends_on, str) else list(depends_on)
        self._declare("Real", name, value, unit, description, size, Fmi2Causality.output,
                      Fmi2Variability.continuous, initial, mode, depends_on)

    def _finish_declarations(self) -> None:
        """Declarations after the block's own (see _BlockType): the constant ``sections``."""
        self._declare("Integer", "sections", self.sections, "",
                      "number of sections of the arm, three actuators each (a constant of this "
                      "FMU)", None, Fmi2Causality.local, Fmi2Variability.constant,
                      Fmi2Initial.exact, None, class_attribute=True)

    def _declare(self, type_, name, value, unit, description, size, causality, variability,
                 initial, mode, depends_on=None, bound=None, class_attribute=False):
        clash = hasattr(self, name) and not (class_attribute and name not in vars(self))
        if not name.isidentifier() or name in self._attrs or clash:
            raise ValueError(f"variable name {name!r} is invalid, declared twice or clashes "
                             "with an attribute of the slave")
        if not description:
            raise ValueError(f"variable {name!r} has no description")
        if bound is not None:
            bound.check(name, value)  # the default itself must be inside its range
        if type_ == "Real":
            if size is None and np.ndim(value) > 0:
                size = len(value)
            if size is None:
                value = float(value)
            else:
                value = np.array(np.broadcast_to(np.asarray(value, dtype=float), (size,)))
        value = self._xml_start(type_, name, value, size)
        setattr(self, name, value)
        self._attrs[name] = size
        cls = {"Real": Real, "Integer": Integer, "Boolean": Boolean}[type_]
        for index in range(-1, 0) if size is None else range(size):
            fmi_name = name if index < 0 else f"{name}[{index + 1}]"
            v = _Var(fmi_name, name, index, type_, causality, unit, depends_on, bound)
            v.fmi = cls(fmi_name, causality=causality, description=description or None,
                        variability=variability, initial=initial,
                        getter=self._getter(name, index), setter=self._setter(name, index))
            self.register_variable(v.fmi)
            vr = v.fmi.value_reference
            assert vr == len(self._decl)
            self._decl.append(v)
            self._get[type_][vr] = (name, index)
            if mode is not None:
                self._set[type_][vr] = (name, index, fmi_name, mode)

    def _xml_start(self, type_, name, value, size):
        """``value`` with the elements the modelDescription.xml gives another start."""
        names = [name] if size is None else [f"{name}[{i + 1}]" for i in range(size)]
        if not any(n in self._xml_starts for n in names):
            return value
        for i, n in enumerate(names):
            if n not in self._xml_starts:
                continue
            xml_type, text = self._xml_starts[n]
            try:
                if xml_type != type_:
                    raise ValueError(f"it is declared {xml_type}, the FMU's {n} is {type_}")
                start = _parse_start(type_, text)
            except ValueError as exc:
                self._start_problems.append(f"modelDescription.xml: start of {n} = {text!r} "
                                            f"is refused: {exc}")
                continue
            if size is None:
                value = start
            else:
                value[i] = start
        return value

    def _getter(self, attr, index):
        if index < 0:
            return lambda: getattr(self, attr)
        return lambda: getattr(self, attr)[index]

    def _setter(self, attr, index):
        if index < 0:
            return lambda value: setattr(self, attr, value)
        return lambda value: getattr(self, attr).__setitem__(index, value)

    # ------------------------------------------------------------------ hooks
    def validate_parameters(self) -> None:
        """Raise ValueError (message like ``"m = -1 must be > 0"``) for invalid parameters."""

    def initialize(self) -> None:
        """Derive the internal state from parameters / start values; must be idempotent.

        Called at exitInitializationMode once the parameters are valid, and in
        initialization mode before outputs are computed (when the parameters validate).
        """

    def compute_outputs(self) -> None:
        """Update the outputs from inputs, parameters and state (no state change)."""

    def tune(self) -> None:
        """A tunable parameter changed between steps and the parameters validate: make the
        new values act (e.g. rebuild the law, keeping its state)."""

    def step(self, t: float, h: float) -> None:
        """Advance the state from t to t + h. Raise StepRejected to reject the step."""
        raise NotImplementedError

    def internal_state(self) -> dict:
        """State kept outside the declared variables: a dict of the types fmustate supports
        (floats, ints, bools, strs, float arrays, lists/tuples/dicts of them)."""
        return {}

    def restore_internal_state(self, state: dict) -> None:
        """Restore what :meth:`internal_state` returned (a private copy, already checked to
        have the same structure, types and shapes as the instance's own)."""

    # Per-step hooks: the base class saves the internal state before every doStep and checks
    # it after. The defaults go through internal_state() and fmustate (generic, ~1-7 us per
    # step with nested dicts); a block overrides the three with cheap copies of its own state
    # when that matters. They must agree with internal_state(): step_restore(step_snapshot())
    # puts back exactly what restore_internal_state(freeze(internal_state())) would.
    def step_snapshot(self) -> Any:
        """A private copy of what a step may change outside the state outputs, taken before
        the step; an exception here refuses the step with nothing changed."""
        return freeze(self.internal_state(), "internal")

    def step_restore(self, snapshot: Any) -> None:
        """Put back what :meth:`step_snapshot` returned (the step failed)."""
        self.restore_internal_state(snapshot)

    def step_non_finite(self) -> str | None:
        """``"internal.x_hat[2] = nan"`` for the first non-finite value of the internal state
        after a step, else None (the text of :func:`fmustate.non_finite`)."""
        return non_finite(self.internal_state(), "internal")

    def substeps(self, h: float) -> float:
        """The number of internal steps a doStep of ``h`` s takes: ``h / max_step`` for a
        block with a ``max_step`` parameter, else 1."""
        max_step = getattr(self, "max_step", None) if "max_step" in self._attrs else None
        if isinstance(max_step, float) and max_step > 0:
            return h / max_step
        return 1.0

    def fast_plan(self, kernels) -> fastpath.Plan | None:
        """The compiled step path of this block (softarm/fastpath.py), or None (default):
        the C callbacks of ``kernels`` that do what ``step`` and ``compute_outputs`` do, and
        the fields they read. Asked once, at fmi2ExitInitializationMode."""
        return None

    # ------------------------------------------------------------------ the step path
    def _step_path_allowed(self) -> bool:
        """The shim may serve calls: stepping, with parameters that validated."""
        return (self._phase == STEPPING and not self._check_params
                and not self._params_invalid)

    def _attach_step_path(self) -> None:
        """Build and attach the step path when the block, its kernels and the shim allow."""
        if self.step_path is not None or fastpath.disabled():
            return
        kernels_module = self.compiled_kernels()
        attach = _shim_function(self.resources, self.modelName, "softarm_fast_attach",
                                [ctypes.c_void_p], ctypes.c_int)
        if kernels_module is None or attach is None or \
                type(self).substeps is not BlockSlave.substeps:
            return
        try:
            plan = self.fast_plan(kernels_module)
            if plan is None:
                return
            max_step = getattr(self, "max_step", None) if "max_step" in self._attrs else None
            if isinstance(max_step, float) and max_step > 0:
                # a little under the limit: steps at the limit take the Python path, which
                # decides them exactly as before
                plan.max_h = self.max_substeps * max_step * (1 - 1e-12)
            io = (Fmi2Causality.input, Fmi2Causality.output)
            variables = {v.attr: self._attrs[v.attr] for v in self._decl
                         if v.type == "Real" and v.causality in io}
            settable = {vr: e[:2] for vr, e in self._set["Real"].items() if e[3] == 0}
            gettable = {vr: e for vr, e in self._get["Real"].items() if e[0] in variables}
            path = fastpath.StepPath(self, plan, variables, settable, gettable,
                                     len(self._decl), TIME_TOLERANCE, self._stop_limit)
        except Exception as exc:
            self._log(f"{self.modelName} '{self.instance_name}': no compiled step path: "
                      f"{_describe(exc)}", Fmi2Status.warning)
            return
        if attach(ctypes.addressof(path.context)):
            self.step_path = path

    # ------------------------------------------------------------------ errors
    def _fail(self, status: Fmi2Status, message: str) -> None:
        """Log ``message`` and make the current FMI call return ``status``."""
        self.last_error = (status, message)
        self._log(message, status)
        report = _status_reporter(self.resources, self.modelName)
        if report is not None:
            report(int(status))

    def _log(self, message: str, status: Fmi2Status = OK) -> None:
        """Log ``message`` as plain text. The host's logger takes it as a printf format:
        the status shim escapes every '%' of everything pythonfmu logs; without the shim
        (no C compiler, or the class used directly) escape here."""
        if _status_reporter(self.resources, self.modelName) is None:
            message = message.replace("%", "%%")
        self.log(message, status)

    def _refused(self, call: str) -> bool:
        """True (and fmi2Error) when the FMI state machine does not allow ``call`` now."""
        if self._phase in _ALLOWED[call]:
            return False
        self._fail(ERROR, f"{call}: calling sequence: not allowed {_PHASE_TEXT[self._phase]}"
                          f" (FMI 2.0 co-simulation state machine); nothing changed")
        return True

    def _check_bounds(self) -> None:
        """ValueError with the bound's message for the first parameter outside its range."""
        for v in self._decl:
            if v.bound is not None:
                value = getattr(self, v.attr)
                v.bound.check(v.name, value if v.index < 0 else value[v.index])

    def _validate(self) -> None:
        if self._start_problems:
            raise ValueError(self._start_problems[0])
        self._check_bounds()
        self.validate_parameters()

    def _parameter_problem(self) -> str | None:
        """The refusal of the first invalid parameter (the bound's or the law's message),
        or None when they validate."""
        try:
            self._validate()
        except Exception as exc:
            return str(exc) if isinstance(exc, ValueError) else _describe(exc)
        return None

    def _check_parameters(self, where: str) -> bool:
        problem = self._parameter_problem()
        if problem is not None:
            self._params_invalid = self._check_params = True
            self._fail(ERROR, f"{where}: invalid parameters: {problem}")
            return False
        self._params_invalid = self._check_params = False
        return True

    def _retune(self, where: str) -> bool:
        """Validate the parameters after a tunable one changed, then ``tune()``."""
        if not self._check_parameters(where):
            return False
        try:
            self.tune()
        except Exception as exc:
            self._check_params = True
            self._fail(ERROR, f"{where}: {_describe(exc)}")
            return False
        return True

    def _output_group(self, state_only: bool = False) -> _OutputGroup:
        """The Real outputs' attributes; with ``state_only`` those without declared
        dependencies (state outputs, the ones a step may change)."""
        if self._outputs is None:
            outs = [v for v in self._decl if v.causality == Fmi2Causality.output]
            self._outputs = (
                _OutputGroup(list(dict.fromkeys(v.attr for v in outs)), self._attrs),
                _OutputGroup(list(dict.fromkeys(v.attr for v in outs if v.depends_on is None)),
                             self._attrs))
        return self._outputs[1 if state_only else 0]

    def _largest(self, attrs, count: int = 4) -> str:
        """``name = value`` of the ``count`` Real variables among ``attrs`` with the largest
        magnitude (non-finite first): the likely cause of a non-finite result."""
        scored = []
        for attr in dict.fromkeys(attrs):
            value = getattr(self, attr)
            if isinstance(value, np.ndarray) and value.size:
                values = value.tolist()
            elif isinstance(value, float):
                values = [value]
            else:
                continue
            size = max(abs(v) if math.isfinite(v) else math.inf for v in values)
            scored.append((-size, attr, value))
        scored.sort(key=lambda s: s[0])
        return ", ".join(f"{a} = {_fmt(v)}" for _, a, v in scored[:count])

    def _inputs_and_parameters(self) -> list[str]:
        return [v.attr for v in self._decl
                if v.causality in (Fmi2Causality.input, Fmi2Causality.parameter)]

    def _non_finite_output(self, state_only: bool = False) -> str | None:
        """``"tau[2] = nan"`` for the first non-finite Real output, else None."""
        group = self._outputs[1 if state_only else 0] if self._outputs else \
            self._output_group(state_only)
        if group.finite(self):  # runs after every step and refresh: the quick test first
            return None
        for attr in group.attrs:
            value = getattr(self, attr)
            if isinstance(value, np.ndarray):
                values = value.tolist()
                if not all(map(math.isfinite, values)):
                    i = next(i for i, v in enumerate(values) if not math.isfinite(v))
                    return f"{attr}[{i + 1}] = {values[i]!r}"
            elif not math.isfinite(value):
                return f"{attr} = {value!r}"
        return None

    def _causes(self, output: str) -> str:
        """The inputs and parameters an output element (``tau[2]``) depends on, largest
        first; all inputs and parameters when it declares none."""
        attr = output.partition("[")[0].partition(" ")[0]
        deps: list[str] = []
        for v in self._decl:
            if v.attr == attr and v.depends_on:
                deps.extend(d.partition("[")[0] for d in v.depends_on)
        return self._largest(deps or self._inputs_and_parameters())

    def _restore_outputs(self, saved: tuple[list[str], list]) -> None:
        """Put back ``(attrs, values)`` as an _OutputGroup saved them."""
        for attr, value in zip(*saved):
            current = getattr(self, attr)
            if isinstance(current, np.ndarray) and isinstance(value, list):
                current[:] = value
            else:
                setattr(self, attr, np.array(value) if isinstance(value, list) else value)

    # ------------------------------------------------------------------ FMI entry points
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._refused("fmi2SetupExperiment"):
            return
        for name, value in (("startTime", start_time), ("stopTime", stop_time),
                            ("tolerance", tolerance)):
            if value is not None and not math.isfinite(value):
                self._fail(ERROR, f"fmi2SetupExperiment: {name} = {value!r} is not finite; "
                                  "nothing changed")
                return
        if stop_time is not None and stop_time < start_time:
            self._fail(ERROR, f"fmi2SetupExperiment: stopTime = {stop_time!r} < startTime = "
                              f"{start_time!r}; nothing changed")
            return
        self.start_time, self.stop_time = start_time, stop_time
        self._stop_limit = (_INF if stop_time is None
                            else stop_time + TIME_TOLERANCE * max(1.0, abs(stop_time)))
        self._time = start_time
        module = sys.modules.get(type(self).__module__)
        package = sys.modules.get(__name__.rpartition(".")[0])
        native = _status_reporter(self.resources, self.modelName) is not None
        self._log(f"{self.modelName} '{self.instance_name}': module "
                  f"{getattr(module, '__file__', '?')}, package "
                  f"{getattr(package, '__name__', '?')} at {getattr(package, '__file__', '?')}, "
                  f"status shim: {'yes' if native else 'no'}")

    def enter_initialization_mode(self):
        if not self._refused("fmi2EnterInitializationMode"):
            self._phase = INITIALIZATION

    def exit_initialization_mode(self):
        if self._refused("fmi2ExitInitializationMode"):
            return
        self._phase = STEPPING
        self._time = self.start_time
        self._dirty = True
        if self._check_parameters("fmi2ExitInitializationMode"):
            try:
                self.initialize()
            except Exception as exc:
                self._fail(ERROR, f"fmi2ExitInitializationMode: {_describe(exc)}")
                return
            self._refresh("fmi2ExitInitializationMode")
            self._attach_step_path()

    def _step_arguments(self, t: float, h: float) -> str | None:
        """Why (t, h) is not a valid next step, or None."""
        if not math.isfinite(t):
            return f"currentCommunicationPoint = {t!r} is not finite"
        if not (math.isfinite(h) and h > 0):
            return f"communicationStepSize = {h!r} must be a finite number > 0"
        if abs(t - self._time) > TIME_TOLERANCE * max(1.0, abs(t)):
            return (f"expected currentCommunicationPoint = {self._time:.17g} (the end of the "
                    f"previous step) but was {t:.17g}")
        if t + h > self._stop_limit:  # FMI 2.0: no step past a stopTime the host defined
            return (f"the step from t = {t!r} of h = {h!r} s would end at {t + h!r}, after "
                    f"stopTime = {self.stop_time!r} (fmi2SetupExperiment)")
        return None

    def do_step(self, current_time, step_size):
        t, h = current_time, step_size
        # the success path tests the common case first (stepping, finite t at the end of the
        # previous step, 0 < h < inf: false for nan) and builds no message; anything else
        # takes the checks that name what is wrong (_step_arguments)
        if (self._phase != STEPPING or not (0.0 < h < _INF and -_INF < t < _INF)
                or (t != self._time and abs(t - self._time) > TIME_TOLERANCE * max(1.0, abs(t)))
                or t + h > self._stop_limit):
            if self._refused("fmi2DoStep"):
                return False
            problem = self._step_arguments(t, h)
            if problem is not None:
                self._fail(ERROR, f"fmi2DoStep: calling sequence: {problem}; nothing changed")
                return False
        if self._check_params and not self._retune(f"fmi2DoStep: t = {t:.9g}"):
            return False
        n = self.substeps(h)
        if n > self.max_substeps:
            where = _step_where(t, h)
            max_step = getattr(self, "max_step", None)
            how = (f" (h / max_step, max_step = {max_step:g} s)" if isinstance(max_step, float)
                   else "")
            use = (f"; use communication steps of at most {self.max_substeps * max_step:g} s"
                   if isinstance(max_step, float) else "")
            self._fail(DISCARD, f"{where}: step rejected: it needs {n:.3g} internal steps"
                                f"{how}, more than the limit of {self.max_substeps} per "
                                f"fmi2DoStep{use}")
            return False
        # only state outputs and internal_state() may change in a step (module doc); most
        # blocks have no state outputs
        states = self._outputs[1] if self._outputs else self._output_group(True)
        try:
            outputs = (states.attrs, states.save(self)) if states.attrs else None
            internal = self.step_snapshot()
        except Exception as exc:  # e.g. internal_state() holds a type fmustate refuses
            self._fail(ERROR, f"{_step_where(t, h)}: cannot save the state before the step: "
                              f"{_describe(exc)}; nothing changed")
            return False
        try:
            self.step(t, h)
            bad = (None if outputs is None or states.finite(self)
                   else self._non_finite_output(True)) or self.step_non_finite()
            if bad:
                raise _NonFinite(f"the new state is not finite: {bad} (largest inputs and "
                                 f"parameters: {self._largest(self._inputs_and_parameters())})")
        except Exception as exc:
            where = _step_where(t, h)
            if outputs is not None:
                self._restore_outputs(outputs)
            self.step_restore(internal)
            if isinstance(exc, StepRejected | _NonFinite | ArithmeticError):
                why = str(exc) if isinstance(exc, StepRejected | _NonFinite) else _describe(exc)
                self._fail(DISCARD, f"{where}: step rejected: {why}; state unchanged")
            else:
                self._fail(ERROR, f"{where}: {_describe(exc)}; state unchanged")
            return False
        self._time = t + h
        self._dirty = True
        return True

    def terminate(self):
        if not self._refused("fmi2Terminate"):
            self._phase = TERMINATED
            if self.step_path is not None:
                fast, python = self.step_path.calls
                failure = self.step_path.failure
                self._log(f"{self.modelName} '{self.instance_name}': compiled step path: "
                          f"{fast} calls served by the binary, {python} by Python"
                          + (f"; it stopped: {failure}" if failure else ""),
                          Fmi2Status.warning if failure else OK)

    def get_real(self, vrs):
        if self._phase == INSTANTIATED:  # the only phase that refuses fmi2GetReal
            self._refused("fmi2GetReal")
            return [math.nan] * len(vrs)
        if self._dirty:
            self._refresh("fmi2GetReal")
        # a master asks for the same value references at every step: a plan per request
        # reads each vector with one tolist(); anything unusual takes the general path
        plan = self._get_plans.get(key := tuple(vrs))
        if plan is None:
            plan = self._get_plan(key)
        if plan:
            out: list = []
            try:
                for attr, n in plan:
                    value = getattr(self, attr)
                    if n < 0:
                        out.append(float(value))
                    elif value.shape == (n,):
                        out += value.tolist()
                    else:
                        break
                else:
                    return out
            except Exception:
                pass  # the general path below reports it
        return self._get_real(vrs)

    def _get_plan(self, key: tuple) -> tuple:
        """``((attr, n), ...)``: read ``attr`` whole (``n`` elements) or as a scalar (-1), in
        the order of ``key``; () when ``key`` is not whole vectors and scalars in order (or
        names an unknown value reference), which the general path then serves."""
        table, plan, k = self._get["Real"], [], 0
        while k < len(key):
            entry = table.get(key[k])
            if entry is None:
                plan = []
                break
            attr, index = entry
            size = self._attrs[attr]
            if index < 0:
                plan.append((attr, -1))
                k += 1
                continue
            if index != 0 or [table.get(vr) for vr in key[k:k + size]] != [
                    (attr, i) for i in range(size)]:
                plan = []
                break
            plan.append((attr, size))
            k += size
        if len(self._get_plans) >= 64:  # a host asking for ever new lists: bound the cache
            self._get_plans.clear()
        self._get_plans[key] = plan = tuple(plan)
        return plan

    def _get_real(self, vrs):
        """fmi2GetReal element by element (what a plan cannot serve, and its errors)."""
        try:
            table = self._get["Real"]
            out = []
            for vr in vrs:
                attr, i = table[vr]
                out.append(float(getattr(self, attr) if i < 0 else getattr(self, attr)[i]))
            return out
        except Exception as exc:
            self._get_failed("Real", vrs, exc)
            return [math.nan] * len(vrs)

    def set_real(self, vrs, values):
        if self._phase == TERMINATED:  # the only phase that refuses fmi2SetReal
            self._refused("fmi2SetReal")
            return
        # the common call sets inputs only, all finite: a plan per request, one finiteness
        # test of all values; a non-finite value or a parameter take the general path (which
        # names the value and applies the rest, as before)
        plan = self._set_plans.get(key := tuple(vrs))
        if plan is None:
            plan = self._set_plan(key)
        if plan:
            try:
                if len(values) != len(plan) or not all_finite(values):
                    raise _NonFinite  # the general path names it (or finds it finite)
                for (attr, i), value in zip(plan, values):
                    if i < 0:
                        setattr(self, attr, value)
                    else:
                        getattr(self, attr)[i] = value
            except Exception:
                pass  # the general path repeats it and reports what failed
            else:
                self._dirty = True
                return
        self._set_real(vrs, values)

    def _set_plan(self, key: tuple) -> tuple:
        """``((attr, index), ...)`` when every value reference of ``key`` is an input (mode
        0: settable in every phase without checks), else ()."""
        table, plan = self._set["Real"], []
        for vr in key:
            entry = table.get(vr)
            if entry is None or entry[3] != 0:
                plan = []
                break
            plan.append(entry[:2])
        if len(self._set_plans) >= 64:
            self._set_plans.clear()
        self._set_plans[key] = plan = tuple(plan)
        return plan

    def _set_real(self, vrs, values):
        """fmi2SetReal element by element (parameters, non-finite values, errors)."""
        try:
            table = self._set["Real"]
            for vr, value in zip(vrs, values):
                attr, i, name, mode = table[vr]
                if not math.isfinite(value):
                    self._fail(ERROR, f"fmi2SetReal: {name} = {value!r} is not finite")
                    continue
                if mode and self._initialized and not self._may_set(mode, name, "Real"):
                    continue
                if i < 0:
                    setattr(self, attr, value)
                else:
                    getattr(self, attr)[i] = value
                self._dirty = True  # only when something changed: a refused call changes nothing
        except Exception as exc:
            self._set_failed("Real", vrs, exc, values)

    def _refresh(self, where: str) -> None:
        """Bring the outputs up to date; on failure (an exception, or a non-finite output)
        they keep their previous values and the call returns fmi2Error.

        In initialization mode, ``initialize()`` runs first, so that state outputs derived
        from parameters are valid before exitInitializationMode; parameters that do not
        validate give fmi2Error naming the first (outputs of them would mean nothing).
        """
        if self._check_params and self._phase >= STEPPING and not self._retune(where):
            return  # outputs keep their values; the error names the parameter
        if self._phase < STEPPING:
            problem = self._parameter_problem()
            if problem is not None:
                self._fail(ERROR, f"{where}: invalid parameters: {problem}")
                return
        group = self._outputs[0] if self._outputs else self._output_group()
        saved = group.attrs, group.save(self)
        try:
            if self._phase < STEPPING:
                self.initialize()
            self.compute_outputs()
            bad = None if group.finite(self) else self._non_finite_output()
            if bad:
                raise _NonFinite(f"{bad} is not finite (largest of what it depends on: "
                                 f"{self._causes(bad)}); outputs kept at their previous values")
            self._dirty = False
        except Exception as exc:
            self._restore_outputs(saved)
            self._fail(ERROR, f"{where}: {exc if isinstance(exc, _NonFinite) else _describe(exc)}")

    def get_integer(self, vrs):
        return self._get_other("Integer", int, vrs)

    def get_boolean(self, vrs):
        return self._get_other("Boolean", bool, vrs)

    def set_integer(self, vrs, values):
        self._set_other("Integer", int, vrs, values)

    def set_boolean(self, vrs, values):
        self._set_other("Boolean", bool, vrs, values)

    def get_string(self, vrs):
        self._fail(ERROR, "fmi2GetString: this FMU has no String variables")
        return [""] * len(vrs)

    def set_string(self, vrs, values):
        self._fail(ERROR, "fmi2SetString: this FMU has no String variables")

    def _get_other(self, type_, cast, vrs):
        if self._refused(f"fmi2Get{type_}"):
            return [cast(0)] * len(vrs)
        try:
            table = self._get[type_]
            return [cast(getattr(self, table[vr][0])) for vr in vrs]
        except Exception as exc:
            self._get_failed(type_, vrs, exc)
            return [cast(0)] * len(vrs)

    def _set_other(self, type_, cast, vrs, values):
        if self._refused(f"fmi2Set{type_}"):
            return
        try:
            table = self._set[type_]
            for vr, value in zip(vrs, values):
                attr, _, name, mode = table[vr]
                if self._initialized and not self._may_set(mode, name, type_):
                    continue
                setattr(self, attr, cast(value))
                self._dirty = True
        except Exception as exc:
            self._set_failed(type_, vrs, exc, values)

    def _may_set(self, mode, name, type_):
        if mode == 2:
            self._fail(ERROR, f"fmi2Set{type_}: {name} cannot be changed after initialization")
            return False
        self._check_params = True  # tunable parameter changed: validate before next step
        return True

    def _which(self, type_, vrs, table, values=None) -> str:
        """Why the first value reference of ``vrs`` not in ``table`` cannot be got (or set,
        with ``values``): the variable, the value and the rule."""
        for k, vr in enumerate(vrs):
            if vr not in table:
                value = "" if values is None else f": the value {values[k]!r} is not set"
                if not 0 <= vr < len(self._decl):
                    return f"no variable has value reference {vr}{value}"
                v = self._decl[vr]
                if v.type != type_:
                    use = f"fmi2{'Get' if values is None else 'Set'}{v.type}"
                    return (f"{v.name} (value reference {vr}) is {article(v.type)}, not "
                            f"{article(type_)}{value} (use {use})")
                return f"{v.name} is a calculated output and cannot be set{value}"
        return ""

    def _get_failed(self, type_, vrs, exc):
        why = self._which(type_, vrs, self._get[type_]) if isinstance(exc, KeyError) else ""
        self._fail(ERROR, f"fmi2Get{type_}: {why or _describe(exc)}")

    def _set_failed(self, type_, vrs, exc, values=None):
        why = (self._which(type_, vrs, self._set[type_], values) if isinstance(exc, KeyError)
               else "")
        self._fail(ERROR, f"fmi2Set{type_}: {why or _describe(exc)}")

    # ------------------------------------------------------------------ FMU state
    def _payload(self) -> dict:
        """A private copy of everything an FMU state holds (see fmustate)."""
        return {"variables": freeze({a: getattr(self, a) for a in self._attrs}, "variables"),
                "internal": freeze(self.internal_state(), "internal"),
                "base": {"time": float(self._time), "outputs_stale": bool(self._dirty)}}

    def _apply(self, payload: dict) -> None:
        for attr, value in payload["variables"].items():
            current = getattr(self, attr)
            if isinstance(current, np.ndarray):
                current[...] = value  # in place: views into it (the plant's x) stay valid
            else:
                setattr(self, attr, value)
        self.restore_internal_state(payload["internal"])
        self._time = payload["base"]["time"]
        self._dirty = payload["base"]["outputs_stale"]

    def _reusable_state(self) -> FmuState | None:
        """During fmi2GetFMUstate and fmi2DeSerializeFMUstate, the state the host handed back
        for re-use (the shim knows it is a live state of this instance: its pointer is the
        Python object pythonfmu handed out), else None."""
        fn = _shim_function(self.resources, self.modelName, "softarm_reusable_state", [],
                            ctypes.c_void_p)
        address = fn() if fn is not None else None
        if not address:
            return None
        state = ctypes.cast(address, ctypes.py_object).value
        return state if isinstance(state, FmuState) else None

    def _get_fmu_state(self):
        try:
            payload = self._payload()
        except Exception as exc:
            self._fail(ERROR, f"fmi2GetFMUstate: {_describe(exc)}")
            return _BadState(f"fmi2GetFMUstate failed: {exc}", b"")
        state = self._reusable_state()
        if state is None:
            return FmuState(model=self.modelName, guid=self._guid, payload=payload)
        state.refill(self.modelName, self._guid, payload)  # FMI 2.0: the same pointer back
        return state

    def _state_problem(self, state) -> tuple[str | None, dict | None]:
        """(why ``state`` is not a state this instance can take, None) or (None, a snapshot
        of the instance's payload): the identity, then the structure (check_like)."""
        try:
            if isinstance(state, _BadState):
                raise StateFormatError(state.reason)
            if not isinstance(state, FmuState):
                raise StateFormatError(f"not an FMU state of this FMU "
                                       f"({article(type(state).__name__)})")
            if state.model != self.modelName:
                raise StateFormatError(f"it is a state of the model {state.model!r}, this FMU "
                                       f"is {self.modelName!r}")
            if state.guid != self._guid:
                raise StateFormatError(f"it is a state of the build with GUID {state.guid!r}, "
                                       f"this FMU's GUID is {self._guid!r}")
            current = self._payload()
            check_like(state.payload, current)
        except StateFormatError as exc:
            return str(exc), None
        except Exception as exc:
            return _describe(exc), None
        return None, current

    def _set_fmu_state(self, state):
        where = "fmi2SetFMUstate: state refused, nothing changed"
        problem, current = self._state_problem(state)
        if problem is None:
            try:
                candidate = freeze(state.payload)  # the instance gets its own copy
            except Exception as exc:
                problem = _describe(exc)
        if problem is not None:
            self._fail(ERROR, f"{where}: {problem}")
            return
        try:
            self._apply(candidate)
        except Exception as exc:  # restore_internal_state refused a value: put back the snapshot
            self._apply(current)
            self._fail(ERROR, f"{where}: {_describe(exc)}")
            return
        self._check_params = self._initialized  # restored parameters: validate before stepping

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        # pythonfmu calls this on the class (no instance to log to) and turns an exception
        # into fmi2Fatal: never raise. A refused state serializes as the bytes it came from.
        try:
            return encode(state) if isinstance(state, FmuState) else bytes(state.data)
        except Exception:
            return b""

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        # pythonfmu calls this on the class and turns an exception into fmi2Fatal: never
        # raise. With the shim, the class finds the slave being called: bytes that are not a
        # state of it are refused here (fmi2Error, logged; the shim hands the host no
        # state), and a state the host handed back for re-use is refilled. Without it, bytes
        # that are not a valid state give a _BadState, which fmi2SetFMUstate refuses.
        data = bytes(state)
        try:
            decoded = decode(data)
        except StateFormatError as exc:
            decoded = _BadState(f"the bytes are not a valid FMU state: {exc}", data)
        except Exception as exc:
            decoded = _BadState(f"the bytes are not a valid FMU state: {_describe(exc)}", data)
        try:
            slave = _calling_slave()
            if slave is None:
                return decoded
            problem, _ = slave._state_problem(decoded)
            if problem is not None:
                slave._fail(ERROR, f"fmi2DeSerializeFMUstate: state refused, no FMU state "
                                   f"made: {problem}")
                return decoded
            reused = slave._reusable_state()
            if reused is None:
                return decoded
            reused.refill(decoded.model, decoded.guid, decoded.payload)
            return reused
        except Exception:  # the checks above catch their own; never fmi2Fatal
            return decoded

    # ------------------------------------------------------------------ model description
    def to_xml(self, model_options: dict[str, str] | None = None):
        """pythonfmu's modelDescription plus units and a complete ModelStructure."""
        from xml.etree.ElementTree import Element, SubElement

        # pythonfmu reads the start values through get_real/...: as in initialization mode
        phase, self._phase = self._phase, INITIALIZATION
        try:
            root = super().to_xml(model_options or {})
        finally:
            self._phase = phase
        units = sorted({v.unit for v in self._decl if v.type == "Real" and v.unit})
        for v, sv in zip(self._decl, root.find("ModelVariables")):
            assert sv.get("name") == v.name
            if v.type == "Real" and v.unit:
                sv.find("Real").set("unit", v.unit)
            if v.type == "Real" and sv.find("Real").get("start") is not None:
                # pythonfmu writes 16 digits; the FMU starts from these values (see
                # _xml_start): write them exactly (repr round-trips every double)
                value = getattr(self, v.attr)
                sv.find("Real").set("start", _exact(value if v.index < 0
                                                    else value[v.index]))
            if v.bound is not None:
                _set_range(sv.find(v.type), v.bound)
        if units:
            defs = Element("UnitDefinitions")
            for unit in units:
                SubElement(SubElement(defs, "Unit", name=unit), "BaseUnit", base_unit(unit))
            root.insert(list(root).index(root.find("CoSimulation")) + 1, defs)

        structure = root.find("ModelStructure")
        structure.clear()
        outputs = [v for v in self._decl if v.causality == Fmi2Causality.output]
        if outputs:
            node = SubElement(structure, "Outputs")
            for v in outputs:
                inputs, _ = self._dependencies(v)
                SubElement(node, "Unknown", index=str(self._vr(v) + 1),
                           dependencies=" ".join(str(vr + 1) for vr in inputs))
        calculated = [v for v in outputs if v.depends_on is not None]
        if calculated:
            node = SubElement(structure, "InitialUnknowns")
            for v in calculated:
                inputs, params = self._dependencies(v)
                deps = sorted(inputs + params)
                SubElement(node, "Unknown", index=str(self._vr(v) + 1),
                           dependencies=" ".join(str(vr + 1) for vr in deps))
        return root

    def _vr(self, v: _Var) -> int:
        return v.fmi.value_reference

    def _dependencies(self, out: _Var) -> tuple[list[int], list[int]]:
        """Value references of the inputs and of the parameters an output depends on."""
        inputs, params = [], []
        for spec in out.depends_on or []:
            base, _, index = spec.partition("[")
            if base not in self._attrs:
                raise ValueError(f"{out.name}: depends_on names unknown variable {base!r}")
            elements = [v for v in self._decl if v.attr == base]
            if index == "i]":
                if out.index < 0 or len(elements) == 1:
                    pass  # scalar output or scalar dependency: the whole variable
                elif len(elements) != self._attrs[out.attr]:
                    raise ValueError(f"{out.name}: '{spec}' needs equal sizes")
                else:
                    elements = [elements[out.index]]
            elif index:
                elements = [v for v in elements if v.name == spec]
                if not elements:
                    raise ValueError(f"{out.name}: depends_on names unknown element {spec!r}")
            for v in elements:
                if v.causality == Fmi2Causality.input:
                    inputs.append(self._vr(v))
                elif v.causality == Fmi2Causality.parameter:
                    params.append(self._vr(v))
                else:
                    raise ValueError(f"{out.name}: may depend on inputs and parameters only, "
                                     f"not on {v.name}")
        return sorted(set(inputs)), sorted(set(params))
