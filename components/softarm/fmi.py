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
    (settable until exitInitializationMode) unless ``tunable=True``.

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
    reports the status to it with ctypes (see cosim/fmi_shim.c). Without the shim (Windows, or
    using the class directly) errors are only logged; doStep still returns fmi2Discard.
    Log lines appear only if the master instantiates with loggingOn. The worst status of the
    last failing call is also kept in ``self.last_error = (status, message)``.

FMU state
    fmi2GetFMUstate pickles every declared variable plus ``internal_state()`` (a dict of
    picklable objects; pickling copies it, no deep copy needed); fmi2SetFMUstate restores them
    (arrays in place) and calls ``restore_internal_state(d)``. Serialization is that pickle.
"""

from __future__ import annotations

import ctypes
import math
import os
import pickle
import sys
import traceback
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

__all__ = ["BlockSlave", "StepRejected", "Fmi2Status", "DefaultExperiment"]

OK, DISCARD, ERROR = Fmi2Status.ok, Fmi2Status.discard, Fmi2Status.error
_NO_REPORTER = object()
_REPORTERS: dict[str, Any] = {}  # binary path -> ctypes function softarm_report_status or None
_LIBRARIES: list[ctypes.CDLL] = []  # never unloaded, so the functions above stay valid


class StepRejected(Exception):
    """Raised by :meth:`BlockSlave.step` to reject a step: doStep returns fmi2Discard."""


def _binary_path(resources: str, model_identifier: str) -> str:
    bits = "64" if sys.maxsize > 2**32 else "32"
    if sys.platform.startswith("win"):
        platform, ext = "win" + bits, ".dll"
    elif sys.platform == "darwin":
        platform, ext = "darwin" + bits, ".dylib"
    else:
        platform, ext = "linux" + bits, ".so"
    return os.path.join(os.path.dirname(resources), "binaries", platform, model_identifier + ext)


def _status_reporter(resources: str | None, model_identifier: str):
    """The shim's ``softarm_report_status`` of this FMU's binary, or None."""
    if not resources:
        return None
    path = _binary_path(resources, model_identifier)
    fn = _REPORTERS.get(path, _NO_REPORTER)
    if fn is _NO_REPORTER:
        try:
            lib = ctypes.CDLL(path)  # same handle as the host's; our reference keeps it loaded
            fn = lib.softarm_report_status
            fn.argtypes, fn.restype = [ctypes.c_int], None
            _LIBRARIES.append(lib)
        except (OSError, AttributeError):
            fn = None
        _REPORTERS[path] = fn
    return fn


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


class _Var:
    """Book-keeping of one FMI scalar: backing attribute, element index (-1 = scalar)."""

    __slots__ = ("name", "attr", "index", "type", "causality", "unit", "depends_on", "fmi")

    def __init__(self, name, attr, index, type_, causality, unit, depends_on):
        self.name, self.attr, self.index, self.type = name, attr, index, type_
        self.causality, self.unit, self.depends_on = causality, unit, depends_on
        self.fmi = None  # the pythonfmu ScalarVariable


class BlockSlave(Fmi2Slave):
    """Base class of the project's FMUs; see the module docstring for the full contract.

    Hooks for subclasses (all optional except ``step``):
      - ``validate_parameters()``: raise ``ValueError("m = -1 must be > 0")`` for bad values;
      - ``initialize()``: derive the state from parameters / start values (idempotent; run
        at exitInitializationMode and before outputs are read in initialization mode);
      - ``compute_outputs()``: update the outputs from inputs, parameters and state;
      - ``step(t, h)``: advance the state over [t, t + h]; raise StepRejected to reject;
      - ``internal_state() -> dict`` / ``restore_internal_state(d)``: non-variable state.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if self.description is None and type(self).__doc__:
            self.description = type(self).__doc__.strip().splitlines()[0]
        self._decl: list[_Var] = []  # index = value reference
        self._attrs: dict[str, int | None] = {}  # backing attribute -> size (None: scalar)
        self._get: dict[str, dict[int, tuple[str, int]]] = {
            "Real": {}, "Integer": {}, "Boolean": {}}
        # vr -> (attr, index, name, mode); mode 0: always settable, 1: tunable parameter,
        # 2: only until exitInitializationMode. Calculated outputs are not settable.
        self._set: dict[str, dict[int, tuple[str, int, str, int]]] = {
            "Real": {}, "Integer": {}, "Boolean": {}}
        self._dirty = True  # outputs stale: compute_outputs() before the next get
        self._initialized = False
        self._check_params = False  # validate parameters before the next step
        self._params_invalid = False
        self.start_time = 0.0
        self.stop_time: float | None = None
        self.last_error: tuple[Fmi2Status, str] | None = None

    # ------------------------------------------------------------------ declarations
    def parameter(self, name, value, unit="", description="", size=None, *, tunable=False):
        """Real parameter (vector if ``size`` is given or ``value`` is an array)."""
        if isinstance(value, bool):
            raise TypeError(f"{name}: use boolean_parameter() for a Boolean parameter")
        var = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
        self._declare("Real", name, value, unit, description, size, Fmi2Causality.parameter,
                      var, Fmi2Initial.exact, 1 if tunable else 2)

    def boolean_parameter(self, name, value, description="", *, tunable=False):
        var = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
        self._declare("Boolean", name, bool(value), "", description, None,
                      Fmi2Causality.parameter, var, Fmi2Initial.exact, 1 if tunable else 2)

    def integer_parameter(self, name, value, description="", *, tunable=False):
        var = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
        self._declare("Integer", name, int(value), "", description, None,
                      Fmi2Causality.parameter, var, Fmi2Initial.exact, 1 if tunable else 2)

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

    def _declare(self, type_, name, value, unit, description, size, causality, variability,
                 initial, mode, depends_on=None):
        if not name.isidentifier() or name in self._attrs or hasattr(self, name):
            raise ValueError(f"variable name {name!r} is invalid, declared twice or clashes "
                             "with an attribute of the slave")
        if type_ == "Real":
            if size is None and np.ndim(value) > 0:
                size = len(value)
            if size is None:
                value = float(value)
            else:
                value = np.array(np.broadcast_to(np.asarray(value, dtype=float), (size,)))
        setattr(self, name, value)
        self._attrs[name] = size
        cls = {"Real": Real, "Integer": Integer, "Boolean": Boolean}[type_]
        for index in range(-1, 0) if size is None else range(size):
            fmi_name = name if index < 0 else f"{name}[{index + 1}]"
            v = _Var(fmi_name, name, index, type_, causality, unit, depends_on)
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

    def step(self, t: float, h: float) -> None:
        """Advance the state from t to t + h. Raise StepRejected to reject the step."""
        raise NotImplementedError

    def internal_state(self) -> dict:
        """State kept outside the declared variables (arrays, RNG, ...), picklable."""
        return {}

    def restore_internal_state(self, state: dict) -> None:
        """Restore what :meth:`internal_state` returned (a private copy)."""

    # ------------------------------------------------------------------ errors
    def _fail(self, status: Fmi2Status, message: str) -> None:
        """Log ``message`` and make the current FMI call return ``status``."""
        self.last_error = (status, message)
        self.log(message, status)
        report = _status_reporter(self.resources, self.modelName)
        if report is not None:
            report(int(status))

    def _check_parameters(self, where: str) -> bool:
        try:
            self.validate_parameters()
        except Exception as exc:
            self._params_invalid = self._check_params = True
            text = str(exc) if isinstance(exc, ValueError) else _describe(exc)
            self._fail(ERROR, f"{where}: invalid parameters: {text}")
            return False
        self._params_invalid = self._check_params = False
        return True

    # ------------------------------------------------------------------ FMI entry points
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.start_time, self.stop_time = start_time, stop_time
        module = sys.modules.get(type(self).__module__)
        package = sys.modules.get(__name__.rpartition(".")[0])
        native = _status_reporter(self.resources, self.modelName) is not None
        self.log(f"{self.modelName} '{self.instance_name}': module "
                 f"{getattr(module, '__file__', '?')}, package {getattr(package, '__name__', '?')}"
                 f" at {getattr(package, '__file__', '?')}, status shim: "
                 f"{'yes' if native else 'no'}", OK)

    def enter_initialization_mode(self):
        pass

    def exit_initialization_mode(self):
        self._initialized = True
        self._dirty = True
        if self._check_parameters("fmi2ExitInitializationMode"):
            try:
                self.initialize()
            except Exception as exc:
                self._fail(ERROR, f"fmi2ExitInitializationMode: {_describe(exc)}")

    def do_step(self, current_time, step_size):
        if self._check_params and not self._check_parameters(f"fmi2DoStep: t = "
                                                             f"{current_time:.9g}"):
            return False
        try:
            self.step(current_time, step_size)
        except StepRejected as exc:
            self._fail(DISCARD, f"fmi2DoStep: t = {current_time:.9g}, h = {step_size:.3g}: "
                                f"step rejected: {exc}")
            return False
        except Exception as exc:
            self._fail(ERROR, f"fmi2DoStep: t = {current_time:.9g}, h = {step_size:.3g}: "
                              f"{_describe(exc)}")
            return False
        self._dirty = True
        return True

    def terminate(self):
        pass

    def get_real(self, vrs):
        if self._dirty:
            self._refresh()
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
            self._dirty = True
        except Exception as exc:
            self._set_failed("Real", vrs, exc)

    def _refresh(self):
        """Bring the outputs up to date; on failure they keep their last values (fmi2Error).

        In initialization mode, ``initialize()`` runs first (if the parameters validate), so
        that state outputs derived from parameters are valid before exitInitializationMode.
        """
        try:
            if not self._initialized:
                try:
                    self.validate_parameters()
                except Exception:
                    pass  # reported at exitInitializationMode
                else:
                    self.initialize()
            self.compute_outputs()
            self._dirty = False
        except Exception as exc:
            self._fail(ERROR, f"fmi2GetReal: {_describe(exc)}")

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
        try:
            table = self._get[type_]
            return [cast(getattr(self, table[vr][0])) for vr in vrs]
        except Exception as exc:
            self._get_failed(type_, vrs, exc)
            return [cast(0)] * len(vrs)

    def _set_other(self, type_, cast, vrs, values):
        try:
            table = self._set[type_]
            for vr, value in zip(vrs, values):
                attr, _, name, mode = table[vr]
                if self._initialized and not self._may_set(mode, name, type_):
                    continue
                setattr(self, attr, cast(value))
            self._dirty = True
        except Exception as exc:
            self._set_failed(type_, vrs, exc)

    def _may_set(self, mode, name, type_):
        if mode == 2:
            self._fail(ERROR, f"fmi2Set{type_}: {name} cannot be changed after initialization")
            return False
        self._check_params = True  # tunable parameter changed: validate before next step
        return True

    def _which(self, type_, vrs, table) -> str:
        for vr in vrs:
            if vr not in table:
                if not 0 <= vr < len(self._decl):
                    return f"no variable has value reference {vr}"
                v = self._decl[vr]
                if v.type != type_:
                    return f"{v.name} (value reference {vr}) is a {v.type}, not a {type_}"
                return f"{v.name} is a calculated output and cannot be set"
        return ""

    def _get_failed(self, type_, vrs, exc):
        why = self._which(type_, vrs, self._get[type_]) if isinstance(exc, KeyError) else ""
        self._fail(ERROR, f"fmi2Get{type_}: {why or _describe(exc)}")

    def _set_failed(self, type_, vrs, exc):
        why = self._which(type_, vrs, self._set[type_]) if isinstance(exc, KeyError) else ""
        self._fail(ERROR, f"fmi2Set{type_}: {why or _describe(exc)}")

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self):
        try:
            values = {attr: getattr(self, attr) for attr in self._attrs}
            snapshot = (values, self.internal_state(), self._dirty)
            return pickle.dumps(snapshot, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            self._fail(ERROR, f"fmi2GetFMUstate: {_describe(exc)}")
            return b""

    def _set_fmu_state(self, state):
        try:
            values, internal, dirty = pickle.loads(state)
            for attr, value in values.items():
                current = getattr(self, attr)
                if isinstance(current, np.ndarray) and current.shape == np.shape(value):
                    current[...] = value
                else:
                    setattr(self, attr, value)
            self.restore_internal_state(internal)
            self._dirty = dirty
            self._check_params = self._initialized
        except Exception as exc:
            self._fail(ERROR, f"fmi2SetFMUstate: {_describe(exc)}")

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return state  # already a pickle

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        return bytes(state)

    # ------------------------------------------------------------------ model description
    def to_xml(self, model_options: dict[str, str] | None = None):
        """pythonfmu's modelDescription plus units and a complete ModelStructure."""
        from xml.etree.ElementTree import Element, SubElement

        root = super().to_xml(model_options or {})
        units = sorted({v.unit for v in self._decl if v.type == "Real" and v.unit})
        for v, sv in zip(self._decl, root.find("ModelVariables")):
            assert sv.get("name") == v.name
            if v.type == "Real" and v.unit:
                sv.find("Real").set("unit", v.unit)
        if units:
            defs = Element("UnitDefinitions")
            for unit in units:
                SubElement(defs, "Unit", name=unit)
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
