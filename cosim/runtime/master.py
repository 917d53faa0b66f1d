"""The fixed-step co-simulation master, on fmpy's low-level FMI 2.0 API.

Communication points are ``t_k = t0 + k h`` (computed, never accumulated); the last step is
shortened if needed so that the run ends exactly at the stop time. Row ``k`` of the result is
labelled ``t_k`` and holds the outputs at ``t_k``: read after the step that ends there (after
initialization for ``k = 0``), which is how libcosim's observers and Ecos label samples too.

Orderings
    ``feedthrough`` (default): at every communication point the blocks are visited in the
    topological order of their direct-feedthrough dependencies (declared in each FMU's
    ModelStructure): a block's inputs are set from its sources' outputs at the same instant
    before its outputs are read. A controller therefore sees the measurement of t_k when it
    computes tau(t_k): no artificial one-step delay. A cycle of feedthrough connections is an
    algebraic loop (:class:`AlgebraicLoopError`), refused by :meth:`Master.check` from the
    model descriptions, before anything is instantiated, naming the blocks in the direction
    of the data and every connection of the cycle.
    ``jacobi``: every block reads the outputs that all blocks had after the previous step,
    as libcosim and Ecos do: at each t_k all outputs are read first, then all inputs set, then
    all blocks step. Initialization follows libcosim's fixed-step algorithm (Ecos's is
    equivalent): in initialization mode all outputs are read, then N - 1 Jacobi iterations
    (set all inputs, read all outputs) propagate the initial values through up to N - 1
    direct-feedthrough hops (N = number of blocks), the inputs are set once more, and all
    blocks leave initialization mode; the first step then starts from the outputs read after
    that. The plant trajectories then agree with libcosim and Ecos to rounding
    (tests/test_cross_tool.py, cosim/crosstool/hosts.py).

Step rejection (``rollback=True``): the FMU states are saved before each step; if any FMU
returns fmi2Discard, all are restored and the interval is redone in 2, 4, ... equal
substeps (inputs exchanged at each substep), up to ``max_halvings`` times.

Failures: any other error status stops the run with :class:`CoSimulationError`, whose
message names the instance, its FMU, the FMI call, the time and the FMU's log; its
``result`` holds every row computed up to then. Ctrl-C, or a ``stop_requested`` callback
returning True, stops it with :class:`Interrupted` ("interrupted at t = ... s", or "interrupted
before the first step" during instantiation and initialization), keeping every row too; Ctrl-C
is never raised inside an FMU's Python (:mod:`cosim.runtime.interrupt`), so it is never taken
for an FMU's failure.

Before anything is instantiated, :meth:`Master.check` refuses a system that would run
silently wrong (duplicate component names, two connections into one input, a parameter value
of the wrong type such as ``seed = 2.7`` or ``hysteresis = 0.5``, a corrupt FMU or one
without a binary for this platform), with one line naming the culprit, and lists the inputs
that nothing drives (they keep their start values) as warnings.

Stepping is lean: every FMI call of the loop goes straight to the FMU's ctypes function with
preallocated value-reference and value buffers (see ``_Block``), and with ``output_interval=k``
only every k-th point is recorded, the points between reading only connected outputs.

Results: rows are kept in memory (``Result.rows``, the in-memory API) and/or handed to a
``sink`` as they are computed (``cosim.runtime.outputs.CsvStream``: the CLI streams to disk, so its
memory stays flat with simulated time). The communication points are generated lazily.
"""

from __future__ import annotations

import csv
import ctypes
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from fmpy import platform, sharedLibraryExtension
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Real, fmi2True, fmi2ValueReference

from cosim.runtime import interrupt, lanes
from cosim.runtime.fmu import DISCARD, STATUS_NAMES, FmuInstance, load_description
from cosim.runtime.system import (
    ComponentSpec,
    Connection,
    InvalidSystem,
    SystemSpec,
    check_structure,
)

FEEDTHROUGH = "feedthrough"
JACOBI = "jacobi"


class CoSimulationError(RuntimeError):
    """The run stopped; ``result`` holds what was computed up to the failure."""

    def __init__(self, message: str, result: Result) -> None:
        super().__init__(message)
        self.result = result


class Interrupted(CoSimulationError):
    """The run was interrupted (Ctrl-C or ``stop_requested``); ``result`` keeps every row."""


class SetupError(CoSimulationError):
    """An FMU refused the set-up (instantiation, parameters, initialization) before the
    first step: a mistake in the system, not a failure of the simulation."""


class AlgebraicLoopError(InvalidSystem):
    """A cycle of direct-feedthrough connections: no order of the blocks computes the outputs
    of one instant (the ``jacobi`` ordering breaks it, each block reading the outputs of the
    previous step). ``components`` is the cycle in the direction of the data, its first
    component repeated at the end; ``connections`` are the connections that close it."""

    def __init__(self, message: str, components: tuple[str, ...] = (),
                 connections: tuple[Connection, ...] = ()) -> None:
        super().__init__(message)
        self.components, self.connections = components, connections


@dataclass
class Result:
    """Recorded signals: ``columns[0] == "time"``, then ``instance.variable``.

    ``rows`` holds the rows when the run kept them in memory; ``count`` and ``last_time``
    are kept either way (also when the rows went only to a sink)."""

    columns: list[str]
    rows: list[list[float]] = field(default_factory=list)
    error: str | None = None
    wall_time: float = 0.0  # s, the whole run: instantiation, initialization, stepping
    loop_time: float = 0.0  # s, the stepping loop alone (exchange, record, doStep)
    loop_cpu_time: float = 0.0  # s, CPU time of the stepping loop: the calling thread's and
    # the lanes' workers' (threads > 1)
    lanes: list[list[str]] = field(default_factory=list)  # threads > 1: instances per lane
    count: int = 0  # rows recorded
    last_time: float = math.nan  # s, time of the last recorded row
    warnings: list[str] = field(default_factory=list)
    path: Path | None = None  # the file the rows were streamed to, once it is complete

    @property
    def data(self) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.columns))

    def column(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise KeyError(f"no recorded signal {name!r}")
        return self.data[:, self.columns.index(name)]

    def table(self, names: list[str]) -> np.ndarray:
        """The (n, len(names)) array of the named columns, built in one pass."""
        missing = [n for n in names if n not in self.columns]
        if missing:
            raise KeyError(f"no recorded signal {missing[0]!r}")
        return self.data[:, [self.columns.index(n) for n in names]]

    def signal(self, instance: str, variable: str, size: int | None = None) -> np.ndarray:
        """A scalar signal, or the (n, size) array of ``variable[1..size]``."""
        if size is None:
            return self.column(f"{instance}.{variable}")
        idx = [self.columns.index(f"{instance}.{variable}[{i}]") for i in range(1, size + 1)]
        return self.data[:, idx]

    def to_csv(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.columns)
            writer.writerows(self.rows)
        return path


_WARNING = 1  # fmi2Warning: the worst status a step may return and go on


_double = ctypes.c_double
_TRUE = ctypes.c_int(fmi2True)  # fmi2Boolean


def _raw_function(library: ctypes.CDLL, name: str):
    """``library``'s function ``name`` as a new ctypes object (fmpy's own has argtypes)
    returning an int (fmi2Status); a missing function raises AttributeError."""
    function = library[name]  # a new object each time, unlike attribute access
    function.restype = ctypes.c_int
    return function


def _pointer(values: np.ndarray):
    """A ``fmi2Real *`` into a float64 array (which must outlive the pointer)."""
    return values.ctypes.data_as(ctypes.POINTER(fmi2Real))


class _CallFailed(Exception):
    """An FMI call of one instance returned an error status (raised with its context)."""

    def __init__(self, status: int, call: str, instance: FmuInstance) -> None:
        super().__init__(call)
        self.status, self.call, self.instance = status, call, instance


class _Block:
    """One instance, stepped through the raw FMI functions with preallocated buffers.

    The lean stepping path: fmpy's wrappers (a Python frame per call that formats and checks)
    are bypassed, each call goes straight to the ctypes function and its status is checked
    here, so a failure still says which call of which instance failed. Outputs are read
    straight into this block's slice of the master's bus (one float64 array holding every
    block's outputs, in the result row's order); inputs are gathered from the bus with one
    ``np.take`` into a preallocated array that fmi2SetReal reads in place.
    """

    def __init__(self, instance: FmuInstance, outputs: list[str], inputs: list[str],
                 bus: np.ndarray, offset: int, linked: set[str]) -> None:
        self.instance = instance
        self.fmu = instance.fmu
        # the three functions of the stepping loop as fresh ctypes objects of fmpy's library
        # without argtypes, called with arguments that are already ctypes objects: ctypes
        # then converts nothing, which halves the cost of a call (0.39 against 0.77 us)
        library = self.fmu.dll
        self._get_real, self._set_real, self._do_step = (
            _raw_function(library, name) for name in ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep"))
        self.component = ctypes.c_void_p(self.fmu.component)
        self.out_refs = (fmi2ValueReference * len(outputs))(*instance.refs(outputs))
        self.out_ptr = _pointer(bus[offset:offset + len(outputs)])  # this block's slice
        # the outputs that feed a connection: all that is read between recorded samples
        link = [i for i, name in enumerate(outputs) if name in linked]
        self.all_linked = len(link) == len(outputs)
        self.link_refs = (fmi2ValueReference * len(link))(*(self.out_refs[i] for i in link))
        self.link_values = np.zeros(len(link))
        self.link_ptr = _pointer(self.link_values)
        self.link_positions = np.array([offset + i for i in link], dtype=np.intp)
        self.in_refs = (fmi2ValueReference * len(inputs))(*instance.refs(inputs))
        self.in_values = np.zeros(len(inputs))
        self.in_ptr = _pointer(self.in_values)
        self.sources = np.zeros(len(inputs), dtype=np.intp)  # per input: its bus position
        self._gather = bus.take  # bound once: np.take's Python wrapper costs a microsecond
        self.n_out, self.n_in, self.n_link = len(outputs), len(inputs), len(link)
        self._n_out, self._n_in, self._n_link = (ctypes.c_size_t(n) for n in (
            self.n_out, self.n_in, self.n_link))
        self.feedthrough = True  # some output depends on an input (set by Master._wire)

    def read(self, bus: np.ndarray, linked_only: bool = False) -> None:
        """Read the outputs into the bus (``linked_only``: only those feeding connections)."""
        if not self.n_out:
            return
        if linked_only and not self.all_linked:
            if self.n_link:
                status = self._get_real(self.component, self.link_refs, self._n_link,
                                        self.link_ptr)
                if status > _WARNING:
                    raise _CallFailed(status, "fmi2GetReal", self.instance)
                bus[self.link_positions] = self.link_values
            return
        status = self._get_real(self.component, self.out_refs, self._n_out, self.out_ptr)
        if status > _WARNING:
            raise _CallFailed(status, "fmi2GetReal", self.instance)

    def write(self) -> None:
        """Set the inputs from their sources on the bus."""
        if self.n_in:
            self._gather(self.sources, out=self.in_values)
            status = self._set_real(self.component, self.in_refs, self._n_in, self.in_ptr)
            if status > _WARNING:
                raise _CallFailed(status, "fmi2SetReal", self.instance)

    def step(self, t: float, h: float) -> None:
        status = self._do_step(self.component, _double(t), _double(h), _TRUE)
        if status > _WARNING:
            raise _CallFailed(status, "fmi2DoStep", self.instance)

    def call(self, name: str, fn, *args):
        """Any other FMI call of this instance (initialization, FMU state)."""
        try:
            return fn(*args)
        except FMICallException as exc:
            raise _CallFailed(exc.status, name, self.instance) from None


class _ThreadedSteps:
    """The steps of a communication point on ``threads`` lanes (:mod:`cosim.runtime.lanes`).

    The first ``lanes.CALIBRATION_STEPS`` steps run serially, timing each block's step; the
    lanes are then formed from those costs. A failed step is reported for the first failing
    block in the system's order, as the serial loop would; the blocks of the other lanes
    have stepped by then. If the worker threads cannot be started the run goes on serially,
    with a warning."""

    def __init__(self, blocks: list[_Block], threads: int, warnings: list[str]) -> None:
        self.blocks, self.threads, self.warnings = blocks, threads, warnings
        self.costs = [0.0] * len(blocks)
        self.timed = 0
        self.lanes: lanes.Lanes | None = None
        self.order: list[int] = []  # the lanes' blocks, flattened, as indices into blocks
        self.groups: list[list[int]] = []

    def advance(self, t: float, h: float) -> None:
        if self.lanes is not None:
            worst, statuses = self.lanes.step(t, h)
            if worst > _WARNING:
                failed = {self.order[j]: statuses[j] for j in range(len(self.order))
                          if statuses[j] > _WARNING}
                first = min(failed)
                raise _CallFailed(failed[first], "fmi2DoStep", self.blocks[first].instance)
            return
        if self.timed >= lanes.CALIBRATION_STEPS:  # no lanes to be had: serial
            for block in self.blocks:
                block.step(t, h)
            return
        clock = time.perf_counter
        for i, block in enumerate(self.blocks):
            start = clock()
            block.step(t, h)
            self.costs[i] += clock() - start
        self.timed += 1
        if self.timed == lanes.CALIBRATION_STEPS:
            self._form_lanes()

    def _form_lanes(self) -> None:
        groups = lanes.partition(self.costs, self.threads)
        try:
            self.lanes = lanes.Lanes([[(self.blocks[i]._do_step, self.blocks[i].component)
                                       for i in group] for group in groups])
        except lanes.LanesUnavailable as exc:
            self.warnings.append(f"{exc}: the blocks step one after the other")
            return
        self.groups, self.order = groups, [i for group in groups for i in group]

    def names(self) -> list[list[str]]:
        """The instances of each lane (lane 0: the calling thread's); none before the lanes
        are formed."""
        return [[self.blocks[i].instance.name for i in group] for group in self.groups]

    def worker_cpu_time(self) -> float:
        return self.lanes.worker_cpu_time() if self.lanes is not None else 0.0

    def close(self) -> None:
        if self.lanes is not None:
            self.lanes.close()


def feedthrough_order(system: SystemSpec, depends: dict[str, dict[str, set[str]]]) -> list[str]:
    """Components in an order where every direct-feedthrough source comes first.

    ``depends[component][output]`` is the set of inputs the output depends on. Only
    connected outputs count; an unconnected output that depends on an input fed by a later
    block is refreshed after that input is set (see ``Master._exchange``).
    Raises AlgebraicLoopError naming the blocks and connections of a cycle.
    """
    feeding: dict[str, set[str]] = {c.name: set() for c in system.components}
    edges: dict[tuple[str, str], list[Connection]] = {}
    # Only outputs that feed other blocks matter: an unconnected output that depends on an
    # input (Gain's y when only its integral is used) cannot close a loop.
    connected = {(con.source, con.output) for con in system.connections}
    for con in system.connections:
        if any(con.input in inputs for output, inputs in depends[con.target].items()
               if (con.target, output) in connected):
            feeding[con.target].add(con.source)
            edges.setdefault((con.source, con.target), []).append(con)
    order, state = [], {}

    def visit(name, path):
        if state.get(name) == "done":
            return
        if state.get(name) == "active":
            # the path runs from each block to its sources: the data flows the other way
            cycle = tuple(reversed(path[path.index(name):] + [name]))
            links = tuple(con for a, b in zip(cycle, cycle[1:]) for con in edges[(a, b)])
            raise AlgebraicLoopError(
                "algebraic loop through direct-feedthrough blocks " + " -> ".join(cycle)
                + ": each output depends on an input at the same instant (connections: "
                + "; ".join(map(str, links)) + ")", cycle, links)
        state[name] = "active"
        for src in sorted(feeding[name]):
            visit(src, path + [name])
        state[name] = "done"
        order.append(name)

    for c in system.components:
        visit(c.name, [])
    return order


def real_interface(md) -> tuple[list[str], dict[str, set[str]]]:
    """A model description's Real outputs and, for each, the Real inputs it depends on
    (all of them when the ModelStructure lists no dependencies)."""
    real_inputs = [v.name for v in md.modelVariables
                   if v.causality == "input" and v.type == "Real"]
    depends = {}
    for u in md.outputs:
        if u.variable.type == "Real":
            depends[u.variable.name] = (set(real_inputs) if u.dependencies is None
                                        else {d.name for d in u.dependencies})
    return list(depends), depends


def exchange_plan(system: SystemSpec, depends: dict[str, dict[str, set[str]]]
                  ) -> tuple[list[str], dict[str, bool], list[tuple[str, bool]]]:
    """How the feedthrough ordering exchanges values at a communication point:
    (visiting order, feedthrough per component, the components to write after the visit
    with whether to read them again).

    The visit writes then reads each component with feedthrough (some output depends on an
    input) and only reads the others; after it, the components without feedthrough get all
    their inputs, once, and those with inputs fed by components visited later get them
    again, re-read when an (unconnected) output depends on such an input.
    """
    order = feedthrough_order(system, depends)
    position = {n: i for i, n in enumerate(order)}
    inputs: dict[str, list] = {n: [] for n in order}
    for con in system.connections:
        inputs[con.target].append(con)
    feedthrough = {n: any(depends[n].values()) for n in order}
    rewrite = []
    for name in order:
        late = {c.input for c in inputs[name] if position[c.source] > position[name]}
        if inputs[name] and not feedthrough[name]:
            rewrite.append((name, False))
        elif late:
            rewrite.append((name, any(late & used for used in depends[name].values())))
    return order, feedthrough, rewrite


def step_size(t: float, t_next: float, step: float) -> float:
    """The communication step from ``t`` to ``t_next`` (s): the nominal ``step`` for a full
    step, else ``t_next - t`` (the shortened last one).

    ``t_next - t`` of two points of the grid differs from ``step`` in the last bits, and
    differently at every k; an error-controlled integrator inside an FMU can turn such a
    difference into a different step-size decision (5e-8 m on study 1's plant after 8 s).
    With the nominal step the FMUs see the steps libcosim, Ecos and fmpy's container pass;
    their own clock (t + h) stays within rounding of the grid (``TIME_TOLERANCE`` there)."""
    h = t_next - t
    return step if abs(h - step) <= 1e-9 * step else h


def time_grid(t0: float, stop: float, step: float) -> Iterator[float]:
    """The communication points ``t_k = t0 + k h`` (s), computed, never accumulated, ending
    exactly at ``stop`` (a last shorter step when ``stop - t0`` is not a multiple of ``h``),
    generated one at a time: ``--stop 1e9`` needs no list of 1e12 points."""
    n_full = math.floor((stop - t0) / step * (1 + 1e-12))
    for k in range(n_full):
        yield t0 + k * step
    last = t0 + n_full * step
    if stop - last > 1e-9 * step:
        yield last
        yield stop
    else:
        yield stop if n_full > 0 else last


def check_times(t0: float, stop: float, step: float) -> None:
    """ValueError naming the value unless start, stop and step make a finite run."""
    for name, value in (("start time", t0), ("stop time", stop), ("step", step)):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"{name} = {value!r} must be a finite number")
    if not step > 0:
        raise ValueError(f"step = {step!r} must be a finite number > 0")
    if not stop > t0:
        raise ValueError(f"stop time {stop} must be after the start time {t0}")
    if (stop - t0) / step > 2.0**53:
        raise ValueError(f"stop time {stop} is more than 2^53 steps of {step} s after the "
                         f"start time {t0}: the times would repeat")


#: The range of an FMI 2.0 ``fmi2Integer`` (a C ``int``: ctypes wraps anything outside it
#: silently, so seed = 2**32 + 5 would run as seed 5).
INTEGER_MIN, INTEGER_MAX = -2**31, 2**31 - 1


def check_value(where: str, type_: str, value) -> None:
    """ValueError unless ``value`` is a value of the FMI type ``type_`` without loss: an
    Integer is an integer (2.0 is accepted, 2.7 is not) within :data:`INTEGER_MIN` ..
    :data:`INTEGER_MAX`, a Boolean is True or False (not 0.5, nor 1), a Real is a number
    (not a Boolean)."""
    if type_ == "Boolean":
        if not isinstance(value, bool):
            raise InvalidSystem(f"{where} = {value!r} is not a Boolean (true or false)")
    elif type_ in ("Integer", "Enumeration"):
        integral = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        if isinstance(value, bool) or not integral:
            raise InvalidSystem(f"{where} = {value!r} is not an integer (the parameter is "
                                f"{type_})")
        if not INTEGER_MIN <= value <= INTEGER_MAX:
            raise InvalidSystem(f"{where} = {value!r} is outside the range of an FMI Integer "
                                f"({INTEGER_MIN} to {INTEGER_MAX})")
    elif type_ == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InvalidSystem(f"{where} = {value!r} is not a number (the parameter is Real)")
    else:
        raise InvalidSystem(f"{where}: {type_} parameters cannot be set by the master")


def check_component(comp: ComponentSpec, md, unzipdir: str) -> None:
    """The FMU can be instantiated here (co-simulation, a binary for this platform) and
    every parameter value names a settable variable with a value of its type."""
    fmu = Path(comp.fmu).name
    if md.coSimulation is None:
        raise InvalidSystem(f"component {comp.name!r}: {fmu} is not a co-simulation FMU")
    library = (Path(unzipdir) / "binaries" / platform
               / (md.coSimulation.modelIdentifier + sharedLibraryExtension))
    if not library.is_file():
        raise InvalidSystem(f"component {comp.name!r}: {fmu} has no binary for {platform} "
                            f"(binaries/{platform}/{library.name})")
    variables = {v.name: v for v in md.modelVariables}
    for name, value in comp.parameters.items():
        v = variables.get(name)
        if v is None:
            raise InvalidSystem(f"component {comp.name!r}: {fmu} has no variable {name!r}")
        if v.causality not in ("parameter", "input") or v.variability == "constant":
            raise InvalidSystem(f"parameter {comp.name}.{name}: {fmu} declares it "
                                f"{v.variability} {v.causality}, which cannot be set")
        check_value(f"parameter {comp.name}.{name}", v.type, value)


def undriven_inputs(system: SystemSpec, descriptions: dict) -> list[str]:
    """Warnings for the inputs that no connection drives (they keep their start values)."""
    driven = {(c.target, c.input) for c in system.connections}
    notes = []
    for comp in system.components:
        for v in descriptions[comp.name].modelVariables:
            if (v.causality == "input" and (comp.name, v.name) not in driven
                    and v.name not in comp.parameters):
                notes.append(f"input {comp.name}.{v.name} is not connected: it keeps its "
                             f"start value {v.start}")
    return notes


class Master:
    """Run a :class:`SystemSpec` with fixed communication steps.

    Args:
        system: the system (e.g. from :func:`cosim.runtime.ssp.read_system` or a scenario).
        fmu_dir: folder resolving components given by FMU name.
        ordering: "feedthrough" or "jacobi".
        step: communication step (s); default the system's.
        rollback: redo discarded steps in smaller substeps through FMU state.
        progress: show a progress bar on stderr (default: when stderr is a terminal).
        logging: instantiate the FMUs with loggingOn.
        output_interval: record every k-th communication point (and the last); between
            recorded points only the outputs that feed connections are read. The FMUs see
            the same calls with the same values, so the recorded rows are those of
            ``output_interval=1`` (bit for bit).
        threads: run the steps of a communication point on this many threads
            (:mod:`cosim.runtime.lanes`; 1, the default, steps the blocks one after the
            other). The results are the serial loop's, bit for bit; the lanes are formed from
            each block's step cost over the first steps. Needs a C compiler on first use; not
            used with ``rollback`` (its substeps stay serial).
    """

    def __init__(self, system: SystemSpec, fmu_dir: str | Path = "fmus",
                 ordering: str = FEEDTHROUGH, step: float | None = None,
                 rollback: bool = False, max_halvings: int = 4,
                 progress: bool | None = None, logging: bool = True,
                 output_interval: int = 1, threads: int = 1) -> None:
        if ordering not in (FEEDTHROUGH, JACOBI):
            raise ValueError(f"ordering = {ordering!r} must be 'feedthrough' or 'jacobi'")
        self.system = system
        self.fmu_dir = Path(fmu_dir)
        self.ordering = ordering
        self.step = system.step if step is None else step
        if isinstance(self.step, bool) or not isinstance(self.step, (int, float)) or not (
                math.isfinite(self.step) and self.step > 0):
            raise ValueError(f"step = {self.step!r} must be a finite number > 0")
        self.step = float(self.step)
        if isinstance(output_interval, bool) or not isinstance(output_interval, int) or (
                output_interval < 1):
            raise ValueError(f"output interval = {output_interval!r} must be an integer >= 1 "
                             "(record every k-th step)")
        self.output_interval = output_interval
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads = {threads!r} must be an integer >= 1 (1: the blocks "
                             "step one after the other)")
        self.threads = threads
        self._threaded: _ThreadedSteps | None = None
        self.rollback = rollback
        self.max_halvings = max_halvings
        self.progress = sys.stderr.isatty() if progress is None else progress
        self.logging = logging

    def _threads_used(self) -> bool:
        """Whether the steps go on lanes (``threads > 1``; rollback's substeps stay serial)."""
        return self.threads > 1 and not self.rollback

    # -- set-up ------------------------------------------------------------------------
    def check(self) -> list[str]:
        """Refuse a system that would run silently wrong, before anything is instantiated.

        Raises InvalidSystem (a ValueError) naming the component, connection or parameter
        (AlgebraicLoopError for a cycle of direct feedthrough under the feedthrough
        ordering, from the model descriptions), FileNotFoundError for a missing FMU,
        LanesUnavailable when ``threads > 1`` cannot be had; returns the warnings (undriven
        inputs)."""
        check_structure(self.system)
        if self._threads_used():
            lanes.load()
        descriptions = {}
        for comp in self.system.components:
            path = self.system.fmu_path(comp, self.fmu_dir)
            try:
                md, unzipdir = load_description(path)
            except ValueError as exc:
                raise InvalidSystem(f"component {comp.name!r}: {exc}") from None
            check_component(replace(comp, fmu=str(path)), md, unzipdir)
            descriptions[comp.name] = md
        variables = {n: {v.name: v for v in md.modelVariables}
                     for n, md in descriptions.items()}
        for con in self.system.connections:
            out = variables[con.source].get(con.output)
            if out is None or out.causality != "output" or out.type != "Real":
                raise InvalidSystem(f"connection {con}: {con.output} is not a Real output of "
                                    f"{con.source}")
            inp = variables[con.target].get(con.input)
            if inp is None or inp.causality != "input" or inp.type != "Real":
                raise InvalidSystem(f"connection {con}: {con.input} is not a Real input of "
                                    f"{con.target}")
        if self.ordering == FEEDTHROUGH:
            feedthrough_order(self.system, {n: real_interface(md)[1]
                                            for n, md in descriptions.items()})
        return undriven_inputs(self.system, descriptions)

    def _instantiate(self, instances: dict[str, FmuInstance], stop_now: Callable[[], bool]):
        depends: dict[str, dict[str, set[str]]] = {}
        outputs: dict[str, list[str]] = {}
        for comp in self.system.components:
            try:
                inst = FmuInstance(self.system.fmu_path(comp, self.fmu_dir), comp.name,
                                   logging=self.logging)
            except Exception as exc:  # fmpy raises bare Exceptions (library, instantiate)
                if stop_now():  # a Ctrl-C inside the FMU's Python failed it: not its fault
                    raise KeyboardInterrupt from None
                raise SetupError(f"{comp.name} ({Path(comp.fmu).name}) failed to "
                                 f"instantiate: {exc}", Result(["time"])) from None
            instances[comp.name] = inst
            outputs[comp.name], depends[comp.name] = real_interface(inst.description)
            if stop_now():
                raise KeyboardInterrupt
        return depends, outputs

    def run(self, stop_time: float | None = None, start_time: float | None = None,
            sink=None, keep_rows: bool = True,
            stop_requested: Callable[[], bool] | None = None) -> Result:
        """Run from the start to the stop time (s; defaults: the system's).

        Args:
            sink: receives ``header(columns)`` once, then ``write(row)`` for every row as it
                is computed (e.g. ``cosim.runtime.outputs.CsvStream``).
            keep_rows: also keep the rows in ``Result.rows`` (the in-memory API).
            stop_requested: polled before every step and between the FMU calls of the
                set-up; True stops the run as Ctrl-C does.

        Raises ValueError (InvalidSystem) for a system or times that cannot run,
        CoSimulationError when an FMU fails (SetupError before the first step),
        Interrupted on Ctrl-C; each carries the rows computed up to then.

        Ctrl-C is deferred from the first instantiation to the last fmi2FreeInstance
        (:func:`cosim.runtime.interrupt.deferred`): never raised inside an FMU's Python, it
        stops the run at the next check between two FMU calls; an FMU call that fails after
        it (a second Ctrl-C raises at once) is reported as the interruption, not as a
        failure of the FMU.
        """
        t0 = self.system.start_time if start_time is None else start_time
        stop = self.system.stop_time if stop_time is None else stop_time
        check_times(t0, stop, self.step)
        warnings = self.check()

        wall = time.perf_counter()
        names = [c.name for c in self.system.components]
        result = Result(["time"], warnings=warnings)
        instances: dict[str, FmuInstance] = {}
        self._time = t0
        self._stepping = False

        def stop_now() -> bool:
            return interrupt.requested() or (stop_requested is not None and stop_requested())

        with interrupt.deferred():
            try:
                depends, outputs = self._instantiate(instances, stop_now)
                result.columns += [f"{n}.{o}" for n in names for o in outputs[n]]
                if sink is not None:
                    sink.header(result.columns)
                blocks, visit = self._wire(instances, depends, outputs)
                if self._threads_used() and len(blocks) > 1:
                    self._threaded = _ThreadedSteps(blocks, self.threads, result.warnings)
                self._initialize(blocks, visit, t0, stop, stop_now)
                loop_start, loop_cpu_start = time.perf_counter(), time.thread_time()
                self._stepping = True
                self._loop(blocks, visit, time_grid(t0, stop, self.step), stop, result,
                           sink, keep_rows, stop_now)
                result.loop_time = time.perf_counter() - loop_start
                result.loop_cpu_time = time.thread_time() - loop_cpu_start
                if self._threaded is not None:
                    result.loop_cpu_time += self._threaded.worker_cpu_time()
                    result.lanes = self._threaded.names()
            except (_CallFailed, SetupError, KeyboardInterrupt) as exc:
                if not (isinstance(exc, KeyboardInterrupt) or stop_now()):
                    if isinstance(exc, SetupError):
                        exc.result = result
                        raise
                    if self._stepping:
                        result.error = self._describe_failure(exc)
                        raise CoSimulationError(result.error, result) from None
                    result.error = self._describe_failure(exc, brief=True)
                    raise SetupError(result.error, result) from None
                result.error = (f"interrupted at t = {self._time:.9g} s" if result.count
                                else "interrupted before the first step")
                raise Interrupted(result.error, result) from None
            finally:
                if self._threaded is not None:  # its workers stop before the FMUs are freed
                    self._threaded.close()
                    self._threaded = None
                result.wall_time = time.perf_counter() - wall
                for inst in instances.values():
                    try:
                        inst.close()
                    except Exception:  # freeing must not hide the original error
                        pass
        return result

    def _wire(self, instances, depends, outputs):
        """The blocks (in the system's order) over one bus, with their sources, the visiting
        order, and the blocks written after the visit (``self._rewrite``, see
        ``exchange_plan``)."""
        names = [c.name for c in self.system.components]
        inputs: dict[str, list[str]] = {n: [] for n in names}
        linked: dict[str, set[str]] = {n: set() for n in names}
        for con in self.system.connections:
            if con.output not in outputs[con.source]:
                raise ValueError(f"connection {con}: {con.output} is not a Real output of "
                                 f"{con.source}")
            inputs[con.target].append(con.input)
            linked[con.source].add(con.output)
        offsets = dict(zip(names, np.cumsum([0] + [len(outputs[n]) for n in names])))
        self._bus = np.zeros(sum(len(outputs[n]) for n in names))
        blocks = [_Block(instances[n], outputs[n], inputs[n], self._bus, int(offsets[n]),
                         linked[n]) for n in names]
        index = {n: i for i, n in enumerate(names)}
        filled = dict.fromkeys(names, 0)
        for con in self.system.connections:
            blocks[index[con.target]].sources[filled[con.target]] = (
                offsets[con.source] + outputs[con.source].index(con.output))
            filled[con.target] += 1
        if self.ordering != FEEDTHROUGH:
            self._rewrite = []
            return blocks, blocks
        order, feedthrough, rewrite = exchange_plan(self.system, depends)
        for name in order:
            blocks[index[name]].feedthrough = feedthrough[name]
        self._rewrite = [(blocks[index[n]], reread) for n, reread in rewrite]
        return blocks, [blocks[index[n]] for n in order]

    def _describe_failure(self, failure: _CallFailed, brief: bool = False) -> str:
        """The failed call, instance, FMU and time, with the FMU's log (``brief``: only its
        last error line, for a refused set-up, which is one user mistake)."""
        status = (STATUS_NAMES[failure.status] if 0 <= failure.status < len(STATUS_NAMES)
                  else failure.status)
        inst, t = failure.instance, self._time
        head = (f"{inst.name} ({inst.path.name}) returned {status} from {failure.call} at "
                f"t = {t:.9g} s")
        if brief:
            errors = [m for s, m in inst.messages if s >= DISCARD] or [m for _, m in
                                                                       inst.messages]
            return head + (f": {errors[-1].splitlines()[-1]}" if errors else "")
        log = inst.log_text()
        return head + (f"; FMU log:\n{log}" if log else "; the FMU logged nothing")

    def _initialize(self, blocks, visit, t0, stop, stop_now):
        for comp, block in zip(self.system.components, blocks):
            fmu = block.fmu
            block.call("fmi2SetupExperiment", fmu.setupExperiment, None, t0, stop)
            block.call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
            if comp.parameters:
                block.call("fmi2Set (parameters)", block.instance.set, comp.parameters)
            if stop_now():
                raise KeyboardInterrupt
        # in initialization mode (outputs are valid there): feedthrough, sources first, once;
        # Jacobi as libcosim does, N exchanges (read all, write all) for N blocks
        for _ in range(len(blocks) if self.ordering == JACOBI else 1):
            self._exchange(blocks, visit)
        for block in blocks:
            block.call("fmi2ExitInitializationMode", block.fmu.exitInitializationMode)
            if stop_now():
                raise KeyboardInterrupt

    def _exchange(self, blocks, visit, record: bool = True):
        """Exchange the values of one communication point. ``record``: read every output
        (the row is recorded); else only the outputs that feed connections."""
        bus, linked_only = self._bus, not record
        if self.ordering == FEEDTHROUGH:
            for block in visit:
                if block.feedthrough:
                    block.write()
                block.read(bus, linked_only)
            # the blocks without feedthrough (e.g. the plant), and the inputs of the others
            # fed by blocks visited later
            for block, reread in self._rewrite:
                block.write()
                if reread and record:  # an unconnected output depends on that input
                    block.read(bus)
        else:
            for block in blocks:
                block.read(bus, linked_only)
            for block in blocks:
                block.write()

    def _loop(self, blocks, visit, times, stop, result, sink, keep_rows, stop_requested):
        bar = _Progress(self._time, stop) if self.progress else None
        rows, bus, every = result.rows, self._bus, self.output_interval
        t, k = next(times), 0
        while True:
            self._time = t
            t_next = next(times, None)
            record = t_next is None or k % every == 0  # every k-th point, and the last
            self._exchange(blocks, visit, record)
            if record:
                row = [t]
                row += bus.tolist()
                if keep_rows:
                    rows.append(row)
                if sink is not None:
                    sink.write(row)
                result.count += 1
                result.last_time = t
            if t_next is None:
                break
            if stop_requested():
                raise KeyboardInterrupt
            self._advance(blocks, visit, t, step_size(t, t_next, self.step))
            if bar is not None:
                bar.update(t_next)
            t, k = t_next, k + 1
        if bar is not None:
            bar.close()

    def _advance(self, blocks, visit, t, h):
        if self._threaded is not None:
            self._threaded.advance(t, h)
            return
        if not self.rollback:
            for block in blocks:
                block.step(t, h)
            return
        saved = [b.call("fmi2GetFMUstate", b.fmu.getFMUState) for b in blocks]
        try:
            for halvings in range(self.max_halvings + 1):
                pieces = 2**halvings
                try:
                    for j in range(pieces):
                        tj = t + j * h / pieces
                        self._time = tj
                        if j > 0:
                            self._exchange(blocks, visit)
                        for block in blocks:
                            block.step(tj, h / pieces)
                    return
                except _CallFailed as failure:
                    if failure.status != DISCARD or halvings == self.max_halvings:
                        raise
                    for block, state in zip(blocks, saved):
                        block.call("fmi2SetFMUstate", block.fmu.setFMUState, state)
                    for block in blocks:  # the restored outputs, for the substep exchange
                        block.read(self._bus)
                    self._time = t
        finally:
            for block, state in zip(blocks, saved):
                block.fmu.freeFMUState(state)


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, t0: float, t1: float, width: int = 40) -> None:
        self.t0, self.t1, self.width = t0, t1, width
        self.shown = -1
        self.start = time.perf_counter()

    def update(self, t: float) -> None:
        fraction = (t - self.t0) / (self.t1 - self.t0)
        percent = int(fraction * 100)
        if percent != self.shown:
            self.shown = percent
            filled = int(fraction * self.width)
            elapsed = time.perf_counter() - self.start
            sys.stderr.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {percent:3d}% "
                             f"t = {t:.3f} s, {elapsed:.1f} s wall")
            sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")
        sys.stderr.flush()


__all__ = ["Master", "Result", "CoSimulationError", "Interrupted", "SetupError",
           "AlgebraicLoopError", "feedthrough_order", "time_grid", "step_size", "check_times",
           "check_value", "INTEGER_MIN", "INTEGER_MAX", "check_component", "undriven_inputs",
           "exchange_plan", "real_interface",
           "FEEDTHROUGH", "JACOBI"]
