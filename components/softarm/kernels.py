"""The compiled kernels of the FMUs (numba), their on-disk cache, and the arrays they take.

``load()`` compiles ``kernel_code.py`` with numba, or loads it from the cache, and returns
the compiled module; the models (``SoftArmModel``, ``HighGainObserver``, the control laws,
``TipPath``) take it as their ``kernels`` argument and otherwise run the pure-Python
reference, which is also what they fall back to for any call the kernels decline (see
kernel_code's status codes). Without numba (not installed, or ``SOFTARM_NO_NUMBA=1``),
``load()`` returns None and the reason, and the FMUs log once that they run uncompiled.

The cache survives FMU extraction. numba's own cache keys on the source file's path and
modification time, both new at every extraction, so each process would compile again
(seconds). Here the key is the content: the compiled module is named
``softarm_kernels_<hash>``, the hash of kernel_code.py's text, numba's version and Python's,
and its cache lives in ``cache_root()/<hash>`` (``$XDG_CACHE_HOME/softarm-cosim/numba``,
default ``~/.cache/softarm-cosim/numba``), found by a cache locator registered with numba
that answers for these modules only and stamps them with the hash. Every FMU of a process
carrying the same text shares one loaded copy (sys.modules). numba writes its index and data
files to a temporary name and renames them, so concurrent first compiles in several
processes are safe (tests/test_kernel_cache.py runs three on an empty folder).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import smooth
from .dynamics import SERIES_MAX_PHI, _series_matrix
from .integrator import _A, _C, _E, _M, GAMMA, GAMMA_W, MAX_TRIES_PER_CALL
from .kinematics import ACTUATOR_DIRECTIONS

#: set to 1 to run the reference model even where numba is importable
DISABLE_ENV = "SOFTARM_NO_NUMBA"
#: the kernel module's source files, run in this order in one namespace (each uses what the
#: files before it define): the one-section model, the n-section kinematics and dynamics,
#: the integrators over both, the control laws, the step path's C callbacks
SOURCES = tuple(Path(__file__).with_name(name) for name in (
    "kernel_code.py", "chain_kinematics_code.py", "chain_dynamics_code.py",
    "integrator_code.py", "control_code.py", "step_path_code.py"))
SOURCE = SOURCES[0]
# read once, at import: a host may delete the folder it extracted an FMU to while the package
# stays imported (libcosim does), and the cache key must not need the files again
_SOURCE_TEXTS = tuple(path.read_bytes() for path in SOURCES)
_SOURCE_BYTES = b"\0".join(_SOURCE_TEXTS)
MODULE_PREFIX = "softarm_kernels_"
PLAIN_PREFIX = "softarm_plain_kernels_"


def cache_root() -> Path:
    """The per-user folder holding one cache folder per kernel version."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "softarm-cosim" / "numba"


def _numba_version() -> str:
    import numba

    return numba.__version__


def source_hash(numba_version: str) -> str:
    """The cache key: the kernel files' text, numba's and Python's versions (16 hex digits)."""
    digest = hashlib.sha256(_SOURCE_BYTES)
    digest.update(f"\0numba {numba_version}\0python {sys.implementation.cache_tag}".encode())
    return digest.hexdigest()[:16]


def _register_locator() -> None:
    """Put a locator for ``softarm_kernels_*`` modules first in numba's list (once per
    process, whichever FMU's copy of this module comes first)."""
    from numba.core.caching import CacheImpl, _CacheLocator

    if any(getattr(c, "softarm_kernels", False) for c in CacheImpl._locator_classes):
        return

    class ContentLocator(_CacheLocator):
        """Cache path and freshness stamp from the module's content hash, not its file."""

        softarm_kernels = True

        def __init__(self, py_func, folder: str, stamp: str) -> None:
            self._folder, self._stamp = folder, stamp
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self) -> str:
            return self._folder

        def get_source_stamp(self) -> str:
            return self._stamp

        def get_disambiguator(self) -> str:
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            module = sys.modules.get(getattr(py_func, "__module__", "") or "")
            folder = getattr(module, "KERNEL_CACHE_DIR", None)
            if not getattr(module, "__name__", "").startswith(MODULE_PREFIX) or not folder:
                return None
            return cls(py_func, folder, module.KERNEL_HASH)

    CacheImpl._locator_classes.insert(0, ContentLocator)


def load():
    """(the compiled kernel module, "") or (None, why the reference model runs instead).

    The first call in a process compiles or loads from the cache (module doc); later calls,
    from any FMU carrying the same kernel text, return the same module."""
    if os.environ.get(DISABLE_ENV, "") not in ("", "0"):
        return None, f"{DISABLE_ENV}={os.environ[DISABLE_ENV]} is set"
    try:
        version = _numba_version()
    except Exception as exc:  # ImportError, or a broken installation
        return None, f"numba is not importable ({type(exc).__name__}: {exc})"
    key = source_hash(version)
    name = MODULE_PREFIX + key
    module = sys.modules.get(name)
    if module is not None:
        return module, ""
    try:
        import numba

        _register_locator()
        folder = _writable_folder(cache_root() / key)
        module = _new_module(name)
        module.KERNEL_HASH, module.KERNEL_CACHE_DIR = key, folder or ""

        typed, callbacks = [], []  # compiled once every source has run (see below)

        def jit(signature=None, inline=False, refcounted=True):
            # without a writable cache folder: compiled for this process only
            options = {"cache": bool(folder), "error_model": "numpy", "nogil": True}
            if inline:  # a leaf: inlined where it is called (numba's IR), so LLVM optimises
                # across the call and drops the reference counting of its array arguments
                options["inline"] = "always"
            if not refcounted:  # a hot function that allocates nothing and keeps no array
                # past its call: compiled without numba's runtime (NRT), whose atomic
                # reference counts of every array argument and view (where numba's pruning
                # of them fails: a return or break in a loop, several exits) cost more than
                # the arithmetic of the chain's small functions; an allocation there is a
                # compile error
                options["_nrt"] = False
            if signature is None:
                return numba.njit(**options)

            def typed_entry(function):
                dispatcher = numba.njit(**options)(function)
                typed.append((dispatcher, signature))
                return dispatcher

            return typed_entry

        def cfunc(kind):
            # the compiled step path's C callbacks (kernel_code's *_step, *_outputs)
            ws = numba.types.CPointer(numba.types.float64)
            signature = (numba.types.int32(numba.types.float64, numba.types.float64, ws)
                         if kind == "step" else numba.types.int32(ws))

            def callback(function):
                callbacks.append((function, signature))
                return function

            return callback

        module.KERNEL_JIT, module.KERNEL_CFUNC, module.KERNEL_CARRAY = jit, cfunc, numba.carray
        module.COMPILED = True
        sys.modules[name] = module  # the locator looks the module up by name
        _run_sources(module)
        # An entry point with a signature, or a C callback, compiles where it is declared in
        # numba: before the later files define what it calls. So both compile here, after
        # every source; a typed entry point then takes only its signature's types, as numba's
        # njit(signature) does.
        for dispatcher, signature in typed:
            dispatcher.compile(signature)
            dispatcher.disable_compile()
        for function, signature in callbacks:
            setattr(module, function.__name__, numba.cfunc(
                signature, cache=bool(folder), error_model="numpy")(function))
    except Exception as exc:  # a numba that cannot compile them: the reference runs
        sys.modules.pop(name, None)
        return None, f"compiling the kernels failed ({type(exc).__name__}: {exc})"
    return module, ""


def plain():
    """The kernel module run plainly (no numba; its functions are ordinary Python): the
    n-section model's only form without numba, slow but the same arithmetic. Shared by the
    FMUs of a process that carry the same text."""
    name = PLAIN_PREFIX + hashlib.sha256(_SOURCE_BYTES).hexdigest()[:16]
    module = sys.modules.get(name)
    if module is None:
        module = _new_module(name)
        module.COMPILED = False
        sys.modules[name] = module
        try:
            _run_sources(module)
        except BaseException:
            sys.modules.pop(name, None)
            raise
    return module


def load_or_plain():
    """(``load()``'s compiled module, or ``plain()`` without numba; why it is not compiled)."""
    module, why = load()
    return (module, "") if module is not None else (plain(), why)


def _new_module(name: str):
    import types

    module = types.ModuleType(name, "softarm's kernels (kernel_code.py and the chain files)")
    module.__file__ = str(SOURCE)
    return module


def _run_sources(module) -> None:
    """Run the kernel files, in order, in ``module``'s namespace (from their text as read
    at import, under their own file names)."""
    for path, text in zip(SOURCES, _SOURCE_TEXTS):
        exec(compile(text, str(path), "exec", dont_inherit=True), module.__dict__)


def _writable_folder(folder: Path) -> str | None:
    """``folder`` (created) if this process can write there, else None."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return None
    return str(folder)


def fill_cache() -> dict:
    """Compile (or load) the kernels now, as ``softarm build`` does: {"compiled": bool,
    "seconds": float, "folder": str, "reason": str (why not, when not compiled or not
    cached)}."""
    start = time.perf_counter()
    module, why = load()
    folder = getattr(module, "KERNEL_CACHE_DIR", "")
    if module is not None and not folder:
        why = f"{cache_root()} is not writable: compiled for this process only"
    return {"compiled": module is not None, "seconds": time.perf_counter() - start,
            "folder": folder, "reason": why}


def cache_info() -> dict:
    """{"root", "current" (this installation's hash or None without numba), "folders": [
    {"hash", "files", "bytes", "current"}]}: what ``softarm cache info`` prints."""
    try:
        current = source_hash(_numba_version())
    except Exception:
        current = None
    root = cache_root()
    folders = []
    if root.is_dir():
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            files = [f for f in folder.rglob("*") if f.is_file()]
            folders.append({"hash": folder.name, "files": len(files),
                            "bytes": sum(f.stat().st_size for f in files),
                            "current": folder.name == current})
    return {"root": str(root), "current": current, "folders": folders}


def clear_cache() -> int:
    """Remove every cached kernel version; the number of folders removed."""
    root = cache_root()
    if not root.is_dir():
        return 0
    removed = 0
    for folder in root.iterdir():
        if folder.is_dir():
            shutil.rmtree(folder)
            removed += 1
    return removed


# --------------------------------------------------------------------------- arguments
def constants(params, dynamics) -> np.ndarray:
    """A model's parameters as kernel_code's constants vector (its ``*_`` offsets)."""
    values = [dynamics._L0, dynamics._r, dynamics._m, dynamics._ixx, dynamics._mg,
              *params.K.tolist(), *params.D.tolist(), *params.alpha_h.tolist(),
              *params.beta_h.tolist(), *params.gamma_h.tolist(),
              1.0 if params.hysteresis else 0.0, dynamics._bend_diag, dynamics._bend_off,
              SERIES_MAX_PHI**2]
    return np.array(values, dtype=float)


def tableau() -> np.ndarray:
    """The integrators' coefficients in kernel_code's layout (GW_ ... TRIES_)."""
    (_, _, _, _), (a21, _, _, _), (a31, a32, _, _), (a41, a42, a43, _) = _A
    (_, _, _, _), (c21, _, _, _), (c31, c32, _, _), (c41, c42, c43, _) = _C
    return np.array([GAMMA_W, a21, a31, a32, a41, a42, a43, c21, c31, c32, c41, c42, c43,
                     *_M, *_E, GAMMA, float(MAX_TRIES_PER_CALL)], dtype=float)


#: the shape series' terms, the one section's and the chain's alike: the step path's
#: callbacks take a series field as rows of this many, or for the chain (26 x 33,
#: sections.chain_series) as this many rows (step_path_code.SERIES_COLUMNS)
SERIES_COLUMNS = 26


def series() -> np.ndarray:
    """The shape integrals' series matrix (dynamics._series_matrix) and, as a 15th row, the
    largest magnitude in each of its columns (kernel_code._shape's truncation bound)."""
    matrix = _series_matrix()[0]
    return np.vstack([matrix, np.abs(matrix).max(axis=0)])


def atanc_series() -> np.ndarray:
    """The series of atan(t)/t and its derivatives (smooth._ATANC_SERIES)."""
    return np.ascontiguousarray(smooth._ATANC_SERIES)


def tip_series(L0: float, r: float) -> np.ndarray:
    """(L0, r, the series limit, k, sinc1's k coefficients, cosc2's) of
    ``smooth.sinc1_cosc2``: kernel_code.plant_outputs' tip_position."""
    return np.array([L0, r, smooth._SCALAR_SERIES_LIMIT, len(smooth._SCALAR_SINC1),
                     *smooth._SCALAR_SINC1, *smooth._SCALAR_COSC2], dtype=float)


def arm_geometry(L0, r) -> np.ndarray:
    """(L0_1, r_1, ..., L0_n, r_n, the actuator directions' six components) for
    ``tip_reference``: L0 and r per section (m; numbers for one section)."""
    L0, r = np.atleast_1d(np.asarray(L0, float)), np.atleast_1d(np.asarray(r, float))
    return np.array([*np.column_stack([L0, r]).ravel().tolist(),
                     *ACTUATOR_DIRECTIONS.ravel().tolist()], dtype=float)


# ---------------------------------------------------------------- cosim.bench.jit's view
#: offset of the stiffnesses K in the constants vector (kernel_code.K_)
K_OFFSET = 5


def model_constants(model) -> np.ndarray:
    """``constants`` of a SoftArmModel."""
    return constants(model.params, model.dynamics)


def plant_rhs_and_ros2_step():
    """(derivative(y, tau, c, series, mass), ros2_step(y, tau, h, c, series)) on arrays,
    compiled: the plant's right-hand side and one ROS2 step of h, with c =
    ``model_constants`` and series = ``series()`` (``softarm bench --jit``). ImportError
    when the kernels do not load (numba missing or disabled)."""
    module, why = load()
    if module is None:
        raise ImportError(why)
    tab, stats = tableau(), np.empty(3)
    writable: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # id -> (read-only, its copy)

    def ros2_step(y, tau, h, c, series):
        out = np.array(y, dtype=float)
        if not series.flags.writeable:  # dynamics' shared matrix: the signature's copy
            kept = writable.get(id(series))
            if kept is None or kept[0] is not series:
                kept = writable[id(series)] = (series, np.vstack([series, np.abs(
                    series).max(axis=0)]))
            series = kept[1]
        if module.plant_advance(out, tau, h, h, 1.0, 1.0, h, 2, c, series, tab, stats):
            out[:] = np.nan  # declined: outside the series or the model's domain
        return out

    return module.rhs, ros2_step


__all__ = ["load", "fill_cache", "cache_info", "clear_cache", "cache_root", "source_hash",
           "constants", "tableau", "series", "atanc_series", "arm_geometry", "tip_series",
           "DISABLE_ENV", "K_OFFSET", "model_constants", "plant_rhs_and_ros2_step"]
