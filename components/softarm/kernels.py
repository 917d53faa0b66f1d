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
import importlib.util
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
SOURCE = Path(__file__).with_name("kernel_code.py")
# read once, at import: a host may delete the folder it extracted an FMU to while the package
# stays imported (libcosim does), and the cache key must not need the file again
_SOURCE_BYTES = SOURCE.read_bytes()
MODULE_PREFIX = "softarm_kernels_"


def cache_root() -> Path:
    """The per-user folder holding one cache folder per kernel version."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "softarm-cosim" / "numba"


def _numba_version() -> str:
    import numba

    return numba.__version__


def source_hash(numba_version: str) -> str:
    """The cache key: kernel_code.py's text, numba's and Python's versions (16 hex digits)."""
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
        spec = importlib.util.spec_from_file_location(name, SOURCE)
        module = importlib.util.module_from_spec(spec)
        module.KERNEL_HASH, module.KERNEL_CACHE_DIR = key, folder or ""

        def jit(signature=None, inline=False):
            # without a writable cache folder: compiled for this process only
            options = {"cache": bool(folder), "error_model": "numpy", "nogil": True}
            if inline:  # a leaf: inlined where it is called (numba's IR), so LLVM optimises
                # across the call and drops the reference counting of its array arguments
                options["inline"] = "always"
            if signature is None:
                return numba.njit(**options)
            return numba.njit(signature, **options)

        def cfunc(kind):
            # the compiled step path's C callbacks (kernel_code's *_step, *_outputs)
            ws = numba.types.CPointer(numba.types.float64)
            signature = (numba.types.int32(numba.types.float64, numba.types.float64, ws)
                         if kind == "step" else numba.types.int32(ws))
            return numba.cfunc(signature, cache=bool(folder), error_model="numpy")

        module.KERNEL_JIT, module.KERNEL_CFUNC, module.KERNEL_CARRAY = jit, cfunc, numba.carray
        sys.modules[name] = module  # the locator looks the module up by name
        spec.loader.exec_module(module)
    except Exception as exc:  # a numba that cannot compile them: the reference runs
        sys.modules.pop(name, None)
        return None, f"compiling the kernels failed ({type(exc).__name__}: {exc})"
    return module, ""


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


def arm_geometry(L0: float, r: float) -> np.ndarray:
    """(L0, r, the actuator directions' six components) for ``tip_reference``."""
    return np.array([L0, r, *ACTUATOR_DIRECTIONS.ravel().tolist()], dtype=float)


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
