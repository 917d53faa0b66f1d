"""Build the project's FMUs: ``components/fmus/<Name>.py`` -> ``fmus/<Name>.fmu``.

Each script holds exactly one exported ``Fmi2Slave`` subclass named like the file (pythonfmu
exports the class with the deepest inheritance, so keep helper subclasses out of the scripts).

Per FMU the build
  1. stages a copy of the script as ``<Name>_<hash>.py`` and of ``components/softarm``
     renamed ``softarm_<Name>_<hash>``, ``<hash>`` a hash of the sources (pythonfmu imports
     bundled code by module name, so two FMUs, or two builds of one FMU, bundling modules of
     the same name would share the first one's copy in a process); the script's
     ``from softarm...`` / ``import softarm...`` statements are rewritten to the new name;
  2. runs pythonfmu's builder (with ``canGetAndSetFMUstate`` / ``canSerializeFMUstate``); the
     modelDescription (units, ModelStructure with dependencies and InitialUnknowns) comes from
     ``BlockSlave.to_xml``, so nothing in it needs rewriting afterwards;
  3. on Linux, swaps in the status shim (``fmi_shim.c``, compiled with ``cc`` once per build)
     as ``binaries/linux64/<Name>.so`` and keeps pythonfmu's library next to it, so the FMU
     can return fmi2Error without going fatal; without a C compiler the FMU is built without
     it (errors are then only logged) and a warning is printed;
  4. checks the result with ``fmpy.validate_fmu`` and fails on any problem.

``softarm build`` then fills the per-user cache of the FMUs' numba kernels
(``prefill_kernel_cache``; ``--no-cache-fill`` skips it), so no FMU process compiles them.

The build runs in-process; it removes what it imported (the script and package modules) from
``sys.modules`` so the FMUs can later be loaded in the same process.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path

PACKAGE = "softarm"
SHIM_SOURCE = Path(__file__).with_name("fmi_shim.c")
REAL_LIBRARY = "libpythonfmu-export.so"
FMU_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
#: softarm.kernels.DISABLE_ENV: set while pythonfmu instantiates the slave for its
#: modelDescription, so start values come from the reference model whether or not numba is
#: installed (the same bytes either way), and building compiles nothing
KERNELS_OFF_ENV = "SOFTARM_NO_NUMBA"


class BuildError(RuntimeError):
    pass


def project_root() -> Path:
    """The checkout holding ``components/``: next to this package, else above the cwd."""
    candidates = [Path(__file__).resolve().parents[2], *Path.cwd().resolve().parents]
    candidates.insert(1, Path.cwd().resolve())
    for root in candidates:
        if (root / "components" / "fmus").is_dir() and (root / "components" / PACKAGE).is_dir():
            return root
    raise BuildError("components/fmus not found: run from a checkout of softarm-cosim "
                     "(installed with 'pip install -e .')")


def rewrite_imports(source: str, new_name: str, old_name: str = PACKAGE) -> str:
    """Make ``source`` import package ``old_name`` as ``new_name`` (absolute imports only)."""
    tree = ast.parse(source)
    edits = []

    def renamed(module: str) -> str:
        return new_name + module[len(old_name):]

    def is_pkg(module: str | None) -> bool:
        return module is not None and (module == old_name or module.startswith(old_name + "."))

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and is_pkg(node.module):
            new = ast.ImportFrom(module=renamed(node.module), names=node.names, level=0)
        elif isinstance(node, ast.Import) and any(is_pkg(a.name) for a in node.names):
            names = []
            for a in node.names:
                if not is_pkg(a.name):
                    names.append(a)
                elif a.asname is not None:
                    names.append(ast.alias(renamed(a.name), a.asname))
                elif a.name == old_name:
                    names.append(ast.alias(new_name, old_name))
                else:
                    raise BuildError(f"line {node.lineno}: 'import {a.name}' cannot be renamed;"
                                     f" write 'from {a.name.rpartition('.')[0]} import "
                                     f"{a.name.rpartition('.')[2]}' instead")
            new = ast.Import(names=names)
        else:
            continue
        edits.append((node, ast.unparse(new)))

    lines = source.splitlines(keepends=True)
    offsets = [0]
    for line in lines:
        offsets.append(offsets[-1] + len(line.encode()))
    data = source.encode()
    for node, text in sorted(edits, key=lambda e: (e[0].lineno, e[0].col_offset), reverse=True):
        start = offsets[node.lineno - 1] + node.col_offset
        end = offsets[node.end_lineno - 1] + node.end_col_offset
        data = data[:start] + text.encode() + data[end:]
    return data.decode()


def c_compiler() -> str | None:
    """The C compiler: $CC, else cc or gcc on the PATH; None when there is none."""
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def linux64() -> bool:
    """The platform of the FMUs' Linux binaries (binaries/linux64)."""
    return sys.platform.startswith("linux") and sys.maxsize > 2**32


def compile_library(source: Path, target: Path, cc: str, flags: Iterable[str] = ()) -> Path:
    """``cc -shared -fPIC -O2 flags -o target source -ldl -pthread``; BuildError with the
    compiler's messages when it fails."""
    # every C source includes fmi2_types.h, which lives beside the shim
    result = subprocess.run([cc, "-shared", "-fPIC", "-O2", f"-I{SHIM_SOURCE.parent}", *flags,
                             "-o", str(target), str(source), "-ldl", "-pthread"],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"compiling {source.name} failed:\n{result.stderr}")
    return target


def compile_shim(out_dir: Path) -> Path | None:
    """Compile the status shim for this platform; None where unsupported or no compiler."""
    if not linux64():
        return None
    cc = c_compiler()
    if cc is None:
        print("warning: no C compiler: FMUs are built without the status shim "
              "(fmi2Error is then only logged)", file=sys.stderr)
        return None
    flags = ["-fvisibility=hidden", f"-DREAL_LIBRARY=\"{REAL_LIBRARY}\""]
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if libdir and soname and (Path(libdir) / soname).exists():
        flags.append(f"-DSOFTARM_LIBPYTHON=\"{Path(libdir) / soname}\"")
    return compile_library(SHIM_SOURCE, out_dir / "shim.so", cc, flags)


def _install_shim(fmu: Path, name: str, shim: Path) -> None:
    """Rewrite ``fmu`` with ``shim`` as the Linux binary, pythonfmu's library beside it."""
    binary = f"binaries/linux64/{name}.so"
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        names = src.namelist()
        if binary not in names:
            raise BuildError(f"{fmu}: no {binary}")
        for item in src.infolist():
            data = src.read(item)
            if item.filename == binary:
                dst.writestr(f"binaries/linux64/{REAL_LIBRARY}", data)
                data = shim.read_bytes()
            dst.writestr(item, data)
    tmp.replace(fmu)


def _forget_modules(*names: str) -> None:
    for mod in list(sys.modules):
        if any(mod == n or mod.startswith(n + ".") for n in names):
            del sys.modules[mod]


def source_hash(script: Path, package_dir: Path) -> str:
    """12 hex digits of the SHA-256 of the script and every file of the package."""
    digest = hashlib.sha256(script.read_bytes())
    for path in sorted(package_dir.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
            digest.update(str(path.relative_to(package_dir)).encode() + b"\0")
            digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def bundled_names(script: Path, package_dir: Path) -> tuple[str, str]:
    """(script module, bundled package) names of the FMU built from ``script``:
    ``<Name>_<hash>`` and ``softarm_<Name>_<hash>``, the hash of the sources. pythonfmu
    imports both by name, and Python keeps the first module of a name for the whole process,
    so two builds from different sources must not share a name (else the second FMU loaded
    would run the first one's code); builds from the same sources may."""
    tag = f"{script.stem}_{source_hash(script, package_dir)}"
    return tag, f"{PACKAGE}_{tag}"


def build_fmu(script: Path, out_dir: Path, package_dir: Path, shim: Path | None) -> Path:
    """Build one FMU from ``script``; returns the .fmu path."""
    import pythonfmu
    from pythonfmu import FmuBuilder

    if not FmuBuilder.has_binary():
        raise BuildError(f"pythonfmu was imported from {pythonfmu.__file__}, which has no "
                         "binaries (an FMU's bundled copy?): build before loading FMUs, or in "
                         "another process")
    name = script.stem
    module, bundled = bundled_names(script, package_dir)
    with tempfile.TemporaryDirectory(prefix=f"build_{name}_") as tmp:
        stage = Path(tmp)
        staged_script = stage / f"{module}.py"
        staged_script.write_text(rewrite_imports(script.read_text(), bundled))
        shutil.copytree(package_dir, stage / bundled,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        _forget_modules(name, bundled)
        path_before = list(sys.path)
        dont_write = sys.dont_write_bytecode
        sys.dont_write_bytecode = True
        importlib.invalidate_caches()
        kernels_env = os.environ.get(KERNELS_OFF_ENV)
        os.environ[KERNELS_OFF_ENV] = "1"
        try:
            fmu = FmuBuilder.build_FMU(staged_script, dest=out_dir,
                                       project_files=[stage / bundled], **FMU_OPTIONS)
        finally:
            sys.path[:] = path_before
            sys.dont_write_bytecode = dont_write
            _forget_modules(module, bundled)
            if kernels_env is None:
                os.environ.pop(KERNELS_OFF_ENV, None)
            else:
                os.environ[KERNELS_OFF_ENV] = kernels_env
    fmu = Path(fmu)
    if fmu.name != f"{name}.fmu":
        raise BuildError(f"{script}: model name {fmu.stem!r} differs from the file name")
    if shim is not None:
        _install_shim(fmu, name, shim)
    return fmu


def fmu_scripts(script_dir: Path) -> list[Path]:
    return sorted(p for p in script_dir.glob("*.py") if not p.name.startswith("_"))


def build_all(out_dir: str | os.PathLike = "fmus", names: Iterable[str] | None = None,
              script_dir: str | os.PathLike | None = None,
              package_dir: str | os.PathLike | None = None, validate: bool = True,
              verbose: bool = True) -> list[Path]:
    """Build FMUs; returns the paths of the built .fmu files.

    out_dir      destination; a relative path is taken relative to the project root
    names        FMU names (script stems) to build; default: every script in script_dir
    script_dir   default ``components/fmus``; package_dir default ``components/softarm``
    validate     run fmpy.validate_fmu on each FMU and raise BuildError on problems
    """
    root = None
    if script_dir is None or package_dir is None or not Path(out_dir).is_absolute():
        root = project_root()
    script_dir = Path(script_dir) if script_dir is not None else root / "components" / "fmus"
    package_dir = Path(package_dir) if package_dir is not None else root / "components" / PACKAGE
    out = Path(out_dir) if Path(out_dir).is_absolute() else root / out_dir
    out.mkdir(parents=True, exist_ok=True)

    scripts = fmu_scripts(script_dir)
    if names is not None:
        wanted = list(names)
        by_name = {s.stem: s for s in scripts}
        missing = [n for n in wanted if n not in by_name]
        if missing:
            raise BuildError(f"no FMU script {missing} in {script_dir}")
        scripts = [by_name[n] for n in wanted]

    built = []
    with tempfile.TemporaryDirectory(prefix="fmi_shim_") as tmp:
        shim = compile_shim(Path(tmp))
        for script in scripts:
            fmu = build_fmu(script.resolve(), out, package_dir.resolve(), shim)
            if validate:
                from fmpy.validation import validate_fmu

                problems = validate_fmu(str(fmu))
                if problems:
                    raise BuildError(f"{fmu}: " + "; ".join(problems))
            if verbose:
                print(f"built {fmu}" + (" (status shim)" if shim else ""))
            built.append(fmu)
    return built


@functools.cache
def slave_class(model: str) -> type:
    """The exported Fmi2Slave class of ``components/fmus/<model>.py`` (the FMU's own
    script), imported in-process once: for running the blocks without FMI (benchmarks, the
    linear analysis)."""
    path = project_root() / "components" / "fmus" / f"{model}.py"
    if not path.is_file():
        raise FileNotFoundError(f"no FMU script {path} for the FMU model {model!r}")
    module_name = f"_softarm_script_{model}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return getattr(module, model)


def ensure_built(out_dir: str | os.PathLike = "fmus") -> Path:
    """Build the FMUs into ``out_dir`` unless every one is newer than all of its sources
    (the scripts, the shared package and the shim); returns the folder."""
    root = project_root()
    out = Path(out_dir) if Path(out_dir).is_absolute() else root / out_dir
    script_dir, package_dir = root / "components" / "fmus", root / "components" / PACKAGE
    newest_shared = max(p.stat().st_mtime for p in [*package_dir.glob("*.py"), SHIM_SOURCE])
    stale = [s.stem for s in fmu_scripts(script_dir)
             if not (out / f"{s.stem}.fmu").is_file()
             or (out / f"{s.stem}.fmu").stat().st_mtime < max(newest_shared, s.stat().st_mtime)]
    if stale:
        build_all(out, names=stale)
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


def add_arguments(parser) -> None:
    parser.add_argument("names", nargs="*", help="FMU names (default: all)")
    parser.add_argument("-o", "--out-dir", default=None,
                        help="output folder (default: fmus/ in the project root)")
    parser.add_argument("--no-validate", action="store_true", help="skip fmpy.validate_fmu")
    parser.add_argument("--no-cache-fill", action="store_true",
                        help="do not compile the FMUs' numba kernels into the per-user cache "
                             "now (the first FMU to need them compiles them instead)")


def prefill_kernel_cache(package_dir: str | os.PathLike | None = None) -> dict:
    """Compile the kernels of ``package_dir`` (default components/softarm) into the per-user
    cache (``softarm.kernels.fill_cache``), in a fresh process: the FMUs carry the same
    kernel text, so every process that loads them afterwards finds it compiled. Returns
    fill_cache's dict; {"compiled": False, "reason": ...} when that process fails."""
    package = Path(package_dir) if package_dir else project_root() / "components" / PACKAGE
    code = (f"import json, sys; sys.path.insert(0, {str(package.parent)!r}); "
            f"from {package.name} import kernels; print(json.dumps(kernels.fill_cache()))")
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=900)
        if proc.returncode == 0:
            return json.loads(proc.stdout.strip().splitlines()[-1])
        why = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
    except (OSError, subprocess.TimeoutExpired, ValueError, IndexError) as exc:
        why = f"{type(exc).__name__}: {exc}"
    return {"compiled": False, "seconds": 0.0, "folder": "", "reason": why}


def run(args) -> int:
    out = Path(args.out_dir).resolve() if args.out_dir else "fmus"
    try:
        build_all(out, names=args.names or None, validate=not args.no_validate)
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if not args.no_cache_fill:
        filled = prefill_kernel_cache()
        if filled["compiled"] and filled["folder"]:
            print(f"kernel cache: ready in {filled['seconds']:.1f} s -> {filled['folder']}")
        elif filled["compiled"]:
            print(f"warning: kernel cache not filled: {filled['reason']}", file=sys.stderr)
        else:
            print(f"warning: kernel cache not filled, the FMUs will run uncompiled: "
                  f"{filled['reason']}", file=sys.stderr)
    return 0
