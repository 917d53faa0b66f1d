"""The steps of one communication point on several threads (``Master(threads=N)``).

Within a communication step every FMU's fmi2DoStep depends only on its own state and on the
inputs set before it (FMI 2.0 co-simulation), so the master may run the steps of different
instances at once, as libcosim's fixed-step algorithm does with its worker threads. The
results are those of the serial loop, bit for bit: the same calls with the same values
reach every instance, only the order between instances differs.

The calls go to a small C library (``lanes.c``) so that no Python runs between them: a
thread that calls through ctypes releases the GIL, and an FMU whose step is compiled (this
project's plant and observer) then runs truly in parallel; an FMU that runs Python in its
step takes the GIL itself (pythonfmu does), which is correct but gains nothing. The library
is compiled with the C compiler of ``softarm build`` (``$CC``, cc or gcc) on first use, into
``$XDG_CACHE_HOME/softarm-cosim/lanes/<hash>/`` (a process-private folder when that is not
writable).

Which block goes to which lane comes from measurement: :func:`partition` balances the
blocks' step costs measured over the first steps (longest first onto the least loaded lane),
so a partition never changes a result, only the speed.
"""

from __future__ import annotations

import ctypes
import hashlib
import platform
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from cosim.runtime import scratch
from cosim.runtime.build import BuildError, c_compiler, compile_cached, user_cache

SOURCE = Path(__file__).with_name("lanes.c")
#: The serial steps over which each block's step cost is measured before lanes are formed.
CALIBRATION_STEPS = 20


class LanesUnavailable(RuntimeError):
    """Threads were asked for but the lanes' library cannot be had (no C compiler, a failed
    compilation, no threads): the message says which."""


def partition(costs: Sequence[float], lanes: int) -> list[list[int]]:
    """Block indices per lane, balancing the sum of ``costs`` (any unit) over ``lanes``
    lanes: longest first, each onto the lane with the least so far (ties: the lowest lane);
    blocks keep their given order within a lane. Lane 0 is the one with the largest load
    (the caller's thread: it has no wake-up to wait for). Empty lanes are dropped."""
    if lanes < 1:
        raise ValueError(f"lanes = {lanes} must be >= 1")
    lanes = min(lanes, max(1, len(costs)))  # more lanes than blocks would stay empty
    loads = [0.0] * lanes
    members: list[list[int]] = [[] for _ in range(lanes)]
    for i in sorted(range(len(costs)), key=lambda i: (-costs[i], i)):
        k = min(range(lanes), key=lambda k: (loads[k], k))
        loads[k] += costs[i]
        members[k].append(i)
    order = sorted(range(lanes), key=lambda k: (-loads[k], k))
    return [sorted(members[k]) for k in order if members[k]]


def _cache_folder() -> Path:
    """The cache folder of this source on this platform (a home shared by machines of two
    architectures keeps one library for each)."""
    key = SOURCE.read_bytes() + f"\0{sys.platform} {platform.machine()}".encode()
    return user_cache() / "lanes" / hashlib.sha256(key).hexdigest()[:16]


def library_path() -> Path:
    """The compiled lanes library, compiled now if it is not in the cache; LanesUnavailable
    when it cannot be."""
    target = _cache_folder() / "liblanes.so"
    if target.is_file():
        return target
    cc = c_compiler()
    if cc is None:
        raise LanesUnavailable("threads > 1 needs a C compiler to build the master's lanes "
                               "($CC, cc or gcc): none found")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tempfile.NamedTemporaryFile(dir=target.parent, prefix=".probe-").close()
    except OSError:  # the cache is not writable: a library for this process alone
        target = scratch.make_dir("softarm_lanes_") / "liblanes.so"
    try:
        return compile_cached(SOURCE, target, cc, ["-fvisibility=hidden"])
    except BuildError as exc:
        raise LanesUnavailable(f"threads > 1: {exc}") from None
    except OSError as exc:  # $CC names no program, or the folder went away
        raise LanesUnavailable(f"threads > 1: compiling {SOURCE.name} with {cc!r} failed: "
                               f"{exc}") from None


_DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                            ctypes.c_int)


def load() -> ctypes.CDLL:
    """The lanes library, compiled first if needed (:func:`library_path`) and loaded;
    LanesUnavailable when it cannot be."""
    path = library_path()
    try:
        lib = ctypes.CDLL(str(path))  # CDLL: the GIL is released during each call
    except OSError as exc:  # e.g. a library of another machine in a shared cache
        raise LanesUnavailable(f"threads > 1: {path} cannot be loaded ({exc}); remove it to "
                               "have it compiled again") from None
    lib.lanes_new.restype = ctypes.c_void_p
    lib.lanes_new.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_int),
                              ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_void_p)]
    lib.lanes_worker_cpu_s.restype = ctypes.c_double
    lib.lanes_worker_cpu_s.argtypes = [ctypes.c_void_p]
    lib.lanes_free.restype = None
    lib.lanes_free.argtypes = [ctypes.c_void_p]
    return lib


class Lanes:
    """fmi2DoStep of several instances at once: ``groups`` lists, per lane, the
    ``(fmi2DoStep function, fmi2Component)`` pairs of its blocks (lane 0 runs on the calling
    thread). :meth:`step` returns the statuses in the groups' order, flattened (-1: not
    stepped, an earlier block of its lane failed). Close it (or use ``with``) to stop the
    workers."""

    def __init__(self, groups: Sequence[Sequence[tuple]]) -> None:
        self._lib = load()
        pairs = [pair for group in groups for pair in group]
        sizes = (ctypes.c_int * len(groups))(*(len(g) for g in groups))
        fns = (ctypes.c_void_p * len(pairs))(
            *(ctypes.cast(fn, ctypes.c_void_p).value for fn, _ in pairs))
        components = (ctypes.c_void_p * len(pairs))(*(c.value if isinstance(
            c, ctypes.c_void_p) else c for _, c in pairs))
        self._handle = self._lib.lanes_new(len(groups), sizes, fns, components)
        if not self._handle:
            raise LanesUnavailable(f"threads > 1: {len(groups) - 1} worker thread(s) could "
                                   "not be started")
        self._pairs = pairs  # the functions must outlive the lanes (ctypes callbacks do not
        # keep themselves alive)
        self._statuses = (ctypes.c_int * len(pairs))()
        # called once per communication step: without argtypes, on arguments that are
        # ctypes objects already, as the master calls the FMUs (cosim.runtime.master._Block)
        self._step = self._lib["lanes_step"]
        self._step.restype = ctypes.c_int
        self._handle_arg = ctypes.c_void_p(self._handle)

    def step(self, t: float, h: float):
        """One fmi2DoStep(t, h, fmi2True) of every block: (highest status, statuses)."""
        worst = self._step(self._handle_arg, ctypes.c_double(t), ctypes.c_double(h),
                           self._statuses)
        return worst, self._statuses

    def worker_cpu_time(self) -> float:
        """The workers' thread CPU time so far (s), their waiting spins included."""
        return self._lib.lanes_worker_cpu_s(self._handle) if self._handle else 0.0

    def close(self) -> None:
        if self._handle:
            self._lib.lanes_free(self._handle)
            self._handle = None

    def __enter__(self) -> Lanes:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Lanes", "LanesUnavailable", "partition", "library_path", "load",
           "CALIBRATION_STEPS"]
