"""Build the project's FMUs: ``components/fmus/<Name>.py`` -> ``fmus/<Name>.fmu``.

The scripts and the model package come from the checkout's ``components/`` or, installed from
a wheel, from the copies the wheel carries (:func:`fmu_sources`); relative output folders are
taken relative to the working directory.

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
  3. swaps in the status shim (``fmi_shim.c``) as ``binaries/linux64/<Name>.so`` (compiled
     with ``cc``) and ``binaries/win64/<Name>.dll`` (cross-compiled with mingw-w64's
     ``x86_64-w64-mingw32-gcc``), each once per build, and keeps pythonfmu's library next to
     it, so the FMU can return fmi2Error without going fatal; without a compiler for a
     platform the FMU keeps pythonfmu's stock binary there (errors are then only logged), a
     warning is printed and the FMU's description says so;
  4. records what the FMU needs of its host (``resources/softarm_host.txt``: the CPython
     minor version of the build, the packages the FMU's code imports), read by the shim at
     run time to find libpython and check the imports, and states it in the FMU's
     description (see :func:`host_requirements`); no path of the build machine goes into
     the FMU;
  5. checks the result with ``fmpy.validate_fmu`` and fails on any problem.

``softarm build`` then fills the per-user cache of the FMUs' numba kernels
(``prefill_kernel_cache``; ``--no-cache-fill`` skips it), so no FMU process compiles them.

The build runs in-process; it removes what it imported (the script and package modules) from
``sys.modules`` so the FMUs can later be loaded in the same process.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import html
import importlib
import importlib.util
import json
import marshal
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cosim.runtime import interrupt, scratch

PACKAGE = "softarm"
SHIM_SOURCE = Path(__file__).with_name("fmi_shim.c")
REAL_LIBRARY = "libpythonfmu-export.so"
WIN64_REAL_LIBRARY = "pythonfmu-export.dll"
MINGW_CC = "x86_64-w64-mingw32-gcc"
HOST_FILE = "softarm_host.txt"  # read by fmi_shim.c (HOST_FILE there)
FMU_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
#: softarm.kernels.DISABLE_ENV: set while pythonfmu instantiates the slave for its
#: modelDescription, so start values come from the reference model whether or not numba is
#: installed (the same bytes either way), and building compiles nothing
KERNELS_OFF_ENV = "SOFTARM_NO_NUMBA"


class BuildError(RuntimeError):
    pass


class UnknownFmu(BuildError):
    """An FMU name with no script (a mistake in the input, not a failed build)."""


#: where a wheel installs ``components/fmus`` (pyproject's package-dir maps it; the
#: checkout's ``components/`` stays the one source of the scripts)
INSTALLED_SCRIPTS = "fmu_scripts"


def fmu_sources() -> tuple[Path, Path]:
    """(script folder, model package folder) the FMUs are built from.

    From a checkout (or an editable install) ``components/fmus`` and ``components/softarm``
    beside this package; from a wheel the copies installed with it, ``cosim/fmu_scripts``
    and the ``softarm`` package. Never a folder found from the working directory: the
    command works the same from any folder."""
    root = Path(__file__).resolve().parents[2]
    scripts, package = root / "components" / "fmus", root / "components" / PACKAGE
    if scripts.is_dir() and package.is_dir():
        return scripts, package
    installed = Path(__file__).resolve().parents[1] / INSTALLED_SCRIPTS
    spec = importlib.util.find_spec(PACKAGE)
    if installed.is_dir() and spec is not None and spec.submodule_search_locations:
        return installed, Path(next(iter(spec.submodule_search_locations)))
    raise BuildError(f"the FMU scripts are missing: neither {scripts} nor {installed} "
                     "exists (reinstall softarm-cosim)")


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


def user_cache() -> Path:
    """The project's per-user cache folder (``$XDG_CACHE_HOME/softarm-cosim``, else
    ``~/.cache/softarm-cosim``); softarm.kernels keeps its numba cache in ``numba/`` under
    the same folder (it computes it itself: the FMUs' code cannot import this package)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "softarm-cosim"


def compile_cached(source: Path, target: Path, cc: str, flags: Iterable[str] = ()) -> Path:
    """``target``, :func:`compile_library` of ``source``, compiled only when it is not there
    yet: under a name of this process's, then renamed, so that processes compiling at once
    never load a half-written library. BuildError or OSError when it cannot be."""
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f".{target.stem}-{os.getpid()}{target.suffix}")
    try:
        compile_library(source, partial, cc, flags)
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)
    return target


def compile_shim(out_dir: Path) -> dict[str, Path]:
    """Compile the status shim for every FMU platform there is a compiler for: ``{"linux64":
    shim.so, "win64": shim.dll}`` or part of it (nothing on a platform that is not linux64).
    Prints a warning for each platform left without it."""
    if not linux64():
        return {}
    shims = {}
    cc = c_compiler()
    if cc is None:
        print("warning: no C compiler: the FMUs' linux64 binaries are built without the status "
              "shim (fmi2Error is then only logged)", file=sys.stderr)
    else:
        flags = ["-fvisibility=hidden", f"-DREAL_LIBRARY=\"{REAL_LIBRARY}\""]
        shims["linux64"] = compile_library(SHIM_SOURCE, out_dir / "shim.so", cc, flags)
    win64 = compile_win64_shim(out_dir)
    if win64 is not None:
        shims["win64"] = win64
    return shims


def mingw_compiler() -> str | None:
    """mingw-w64's C cross compiler for win64 (Debian: gcc-mingw-w64-x86-64), or None:
    ``$MINGW_CC`` if set (empty: none, to build without), else x86_64-w64-mingw32-gcc on the
    PATH."""
    if "MINGW_CC" in os.environ:
        return os.environ["MINGW_CC"] or None
    return shutil.which(MINGW_CC)


def compile_win64_shim(out_dir: Path) -> Path | None:
    """The status shim cross-compiled for win64 (``shim.dll``; libgcc linked statically, so it
    imports only KERNEL32.dll and msvcrt.dll), or None with a warning without mingw-w64."""
    cc = mingw_compiler()
    if cc is None:
        print(f"warning: no {MINGW_CC} (Debian: apt-get install gcc-mingw-w64-x86-64): the "
              "FMUs' win64 binaries are pythonfmu's DLL without the status shim (on Windows "
              "errors are then only logged)", file=sys.stderr)
        return None
    target = out_dir / "shim.dll"
    # -s: no symbol or debug sections, which would hold the build machine's paths
    result = subprocess.run([cc, "-shared", "-O2", "-s", "-static-libgcc",
                             f"-I{SHIM_SOURCE.parent}", f"-DREAL_LIBRARY=\"{WIN64_REAL_LIBRARY}\"",
                             "-o", str(target), str(SHIM_SOURCE)], capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"cross-compiling {SHIM_SOURCE.name} for win64 failed:\n{result.stderr}")
    return target


@dataclass(frozen=True)
class HostRequirements:
    """What an FMU needs of the process that loads it."""

    python: tuple[int, int]  # the CPython (major, minor) that built it: pythonfmu's ABI
    modules: tuple[str, ...]  # top-level packages its code imports beyond the standard library
    tested: tuple[str, ...] = ()  # "numpy 1.26.4": the versions the build had

    def text(self) -> str:
        """``CPython 3.11 with numpy``"""
        major, minor = self.python
        return f"CPython {major}.{minor}" + (f" with {', '.join(self.modules)}"
                                               if self.modules else "")

    def host_file(self) -> str:
        """The contents of ``resources/softarm_host.txt``, as fmi_shim.c reads it (the build
        then adds the FMU's GUID: :func:`record_guid`)."""
        lines = ["# What this FMU needs of its host; read by its binary (the status shim).",
                 "python {}.{}".format(*self.python)]
        return "\n".join(lines + [f"module {m}" for m in self.modules]) + "\n"


def record_guid(host_file: bytes, guid: str) -> bytes:
    """``resources/softarm_host.txt`` with the line ``guid GUID`` (replacing one there is):
    the shim checks fmi2Instantiate's fmuGUID against it when the host did not extract
    modelDescription.xml (fmpy's simulate_fmu extracts resources/ and binaries/ only)."""
    lines = [line for line in host_file.decode().splitlines() if not line.startswith("guid ")]
    return "\n".join(lines + [f"guid {guid}"]).encode() + b"\n"


def imported_packages(sources: Iterable[Path], own: Iterable[str] = ()) -> tuple[str, ...]:
    """Top-level packages imported at module level by ``sources`` that are neither in the
    standard library nor one of ``own`` (sorted). Imports inside functions are optional
    features (loaded on demand) and are not requirements."""
    found = set()
    for path in sources:
        for node in ast.parse(path.read_text(), str(path)).body:
            if isinstance(node, ast.Import):
                found.update(a.name.partition(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.partition(".")[0])
    skip = set(sys.stdlib_module_names) | {"__future__", "pythonfmu", *own}
    return tuple(sorted(found - skip))


def host_requirements(script: Path, package_dir: Path) -> HostRequirements:
    """The host requirements of the FMU built from ``script`` and ``package_dir`` by this
    interpreter."""
    from importlib import metadata

    sources = [script, *sorted(package_dir.rglob("*.py"))]
    modules = imported_packages(sources, own={PACKAGE, package_dir.name})
    tested = []
    for m in modules:
        try:
            tested.append(f"{m} {metadata.version(m)}")
        except metadata.PackageNotFoundError:
            pass
    return HostRequirements(sys.version_info[:2], modules, tuple(tested))


def platform_notes(shims: dict[str, Path]) -> str:
    """What the FMU's binaries are, platform by platform, for its description."""
    notes = []
    for platform in ("linux64", "win64"):
        if platform in shims:
            notes.append(f"{platform} (status shim)")
        else:
            notes.append(f"{platform} (pythonfmu's stock binary without the status shim: "
                         "errors are only logged, never returned as fmi2Error)")
    return "binaries: " + ", ".join(notes) + "; no darwin64"


def describe_host(description: str, requirements: HostRequirements,
                  shims: dict[str, Path]) -> str:
    """``description`` followed by the host requirements and the binaries."""
    tested = f" (built with {', '.join(requirements.tested)})" if requirements.tested else ""
    head = description.rstrip()
    if head and not head.endswith("."):
        head += "."
    return (f"{head} Host requirements: {requirements.text()}{tested}; "
            f"{platform_notes(shims)}.").lstrip()


def _with_description(model_description: bytes, describe) -> bytes:
    """The modelDescription with its root's ``description`` replaced by
    ``describe(old description)`` (the rest of the XML byte for byte)."""
    text = model_description.decode("utf-8")
    tag = re.search(r"<fmiModelDescription\b[^>]*>", text)
    if tag is None:
        raise BuildError("modelDescription.xml has no fmiModelDescription element")
    start = tag.group(0)
    old = re.search(r'\sdescription="([^"]*)"', start)
    current = html.unescape(old.group(1)) if old else ""
    attribute = f' description="{html.escape(describe(current), quote=True)}"'
    if old:
        new = start[:old.start()] + attribute + start[old.end():]
    else:
        new = start.replace("<fmiModelDescription", "<fmiModelDescription" + attribute, 1)
    return (text[:tag.start()] + new + text[tag.end():]).encode("utf-8")


def _install_shim(fmu: Path, name: str, shims: dict[str, Path],
                  requirements: HostRequirements) -> None:
    """Rewrite ``fmu`` with the status shims as its binaries (pythonfmu's libraries renamed
    beside them), its host requirements in the description and its GUID in
    ``resources/softarm_host.txt``."""
    binaries = {f"binaries/linux64/{name}.so": ("linux64", f"binaries/linux64/{REAL_LIBRARY}"),
                f"binaries/win64/{name}.dll": ("win64",
                                               f"binaries/win64/{WIN64_REAL_LIBRARY}")}
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        names = src.namelist()
        guid = _xml_guid(src.read("modelDescription.xml"))
        for binary, (platform, _) in binaries.items():
            if platform in shims and binary not in names:
                raise BuildError(f"{fmu}: no {binary}")
        for item in src.infolist():
            data = src.read(item)
            platform, real = binaries.get(item.filename, (None, None))
            if platform in shims:
                dst.writestr(real, data)
                data = shims[platform].read_bytes()
            elif item.filename == "modelDescription.xml":
                data = _with_description(
                    data, lambda d: describe_host(d, requirements, shims))
            elif item.filename == f"resources/{HOST_FILE}":
                data = record_guid(data, guid)
            dst.writestr(item, data)
            if item.filename.startswith("resources/") and item.filename.endswith(".py"):
                dst.writestr(*_bytecode(item.filename, data))
    tmp.replace(fmu)


def _xml_guid(model_description: bytes) -> str:
    """The guid of a modelDescription.xml (BuildError without one)."""
    from xml.etree.ElementTree import fromstring

    guid = fromstring(model_description).get("guid")
    if not guid:
        raise BuildError("modelDescription.xml has no guid")
    return guid


def _bytecode(name: str, source: bytes) -> tuple[str, bytes]:
    """(zip entry, bytes) of the compiled ``name``: a hash-checked .pyc (PEP 552) beside it.
    An FMU is extracted to a fresh folder at every load, so without it each of the package's
    modules is compiled from source at every instantiation (about 25 ms per FMU); the hash,
    not the extracted files' new modification times, tells Python it is current, and a
    source that differs is compiled as before."""
    folder, _, file = name.rpartition("/")
    cached = f"__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc"
    code = compile(source, file, "exec", dont_inherit=True)
    flags = 0b11  # hash-based, checked
    header = importlib.util.MAGIC_NUMBER + flags.to_bytes(4, "little") + \
        importlib.util.source_hash(source)
    return f"{folder}/{cached}", header + marshal.dumps(code)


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


def family_name(model: str, sections: int = 1, general: bool = False) -> str:
    """The model identifier of ``model`` in the family for ``sections`` sections:
    ``SoftArmPlant`` for one, ``SoftArmPlant_2s`` for two (so the families load side by side
    in one host); ``general``: the n-section model at one section, ``SoftArmPlant_1s``."""
    return model if sections == 1 and not general else f"{model}_{sections}s"


_FAMILY = re.compile(r"^(?P<model>[A-Za-z_][A-Za-z0-9_]*?)_(?P<n>[1-9][0-9]*)s$")


def family_of(model: str) -> tuple[str, int, bool]:
    """(block model, sections, general) of a model identifier: ``("SoftArmPlant", 2, True)``
    for ``SoftArmPlant_2s``, ``("SoftArmPlant", 1, True)`` for ``SoftArmPlant_1s`` and
    ``("SoftArmPlant", 1, False)`` for ``SoftArmPlant``."""
    m = _FAMILY.match(model)
    if m is None:
        return model, 1, False
    return m.group("model"), int(m.group("n")), True


@functools.cache
def family_class(cls: type, sections: int, general: bool = False) -> type:
    """The block class ``cls`` of a family for ``sections`` sections (the class a family's
    script exports, made in-process: benchmarks, the linear analysis, the wiring)."""
    if sections == 1 and not general:
        return cls
    return type(family_name(cls.__name__, sections, general), (cls,),
                {"sections": sections, "general_model": True, "__module__": cls.__module__})


#: The most sections a family is built for (300 actuators, 900 plant states; measured: the
#: 100-section plant builds in 8 s and steps): more than any soft arm model in the
#: literature, and a bound that refuses a mistyped count by name before anything allocates
#: (1e11 sections asked for terabytes).
MAX_SECTIONS = 100


def check_sections(sections) -> int:
    """``sections`` as an int from 1 to MAX_SECTIONS, else ValueError naming it."""
    if isinstance(sections, bool) or not isinstance(sections, int) or \
            not 1 <= sections <= MAX_SECTIONS:
        raise ValueError(f"sections = {sections!r} must be an integer from 1 to "
                         f"{MAX_SECTIONS}")
    return sections


def bundled_names(script: Path, package_dir: Path, sections: int = 1,
                  general: bool = False) -> tuple[str, str]:
    """(script module, bundled package) names of the FMU built from ``script`` for
    ``sections``: ``<Name>_<hash>`` and ``softarm_<Name>_<hash>``, Name the family name, the
    hash of the sources. pythonfmu imports both by name, and Python keeps the first module of
    a name for the whole process, so two builds from different sources must not share a name
    (else the second FMU loaded would run the first one's code); builds from the same sources
    may."""
    tag = f"{family_name(script.stem, sections, general)}_{source_hash(script, package_dir)}"
    return tag, f"{PACKAGE}_{tag}"


def family_script(source: str, model: str, sections: int, general: bool = False) -> str:
    """An FMU script's text for ``sections`` sections: the script itself, then the class
    pythonfmu exports (the deepest subclass in the file): its block with ``sections`` set
    (and ``general_model``: the n-section model even at one section)."""
    if sections == 1 and not general:
        return source
    name = family_name(model, sections, general)
    return (f"{source.rstrip()}\n\n\nclass {name}({model}):\n    sections = {sections}\n"
            "    general_model = True\n")


def build_fmu(script: Path, out_dir: Path, package_dir: Path, shim: dict[str, Path],
              sections: int = 1, general: bool = False) -> Path:
    """Build one FMU from ``script`` for an arm of ``sections`` sections (``general``: the
    n-section model even at one); returns the .fmu path. ``shim``: the status shims by
    platform (:func:`compile_shim`)."""
    import pythonfmu
    from pythonfmu import FmuBuilder

    if not FmuBuilder.has_binary():
        raise BuildError(f"pythonfmu was imported from {pythonfmu.__file__}, which has no "
                         "binaries (an FMU's bundled copy?): build before loading FMUs, or in "
                         "another process")
    name = family_name(script.stem, sections, general)
    module, bundled = bundled_names(script, package_dir, sections, general)
    requirements = host_requirements(script, package_dir)
    # a scratch folder, not a TemporaryDirectory: its removal is retried at exit when a
    # Ctrl-C cuts it short, and pythonfmu's own temporary folder is made inside it
    stage = scratch.make_dir(f"build_{name}_")
    tempdir = tempfile.tempdir
    try:
        staged_script = stage / f"{module}.py"
        staged_script.write_text(rewrite_imports(
            family_script(script.read_text(), script.stem, sections, general), bundled))
        shutil.copytree(package_dir, stage / bundled,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        (stage / HOST_FILE).write_text(requirements.host_file())
        _forget_modules(name, bundled)
        path_before = list(sys.path)
        dont_write = sys.dont_write_bytecode
        sys.dont_write_bytecode = True
        importlib.invalidate_caches()
        kernels_env = os.environ.get(KERNELS_OFF_ENV)
        os.environ[KERNELS_OFF_ENV] = "1"
        tempfile.tempdir = str(stage)
        try:
            # into the staging folder: out_dir only ever sees whole, finished FMUs (renamed
            # there last), whatever interrupts the build
            fmu = FmuBuilder.build_FMU(staged_script, dest=stage / "fmu",
                                       project_files=[stage / bundled, stage / HOST_FILE],
                                       **FMU_OPTIONS)
        finally:
            tempfile.tempdir = tempdir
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
        _install_shim(fmu, name, shim, requirements)
        target = Path(out_dir) / fmu.name
        staged = Path(out_dir) / f".{fmu.name}.{os.getpid()}.part"  # same filesystem as target
        try:
            shutil.copyfile(fmu, staged)
            os.replace(staged, target)
        finally:
            staged.unlink(missing_ok=True)
    finally:
        tempfile.tempdir = tempdir
        scratch.remove(stage)
    return target


def fmu_scripts(script_dir: Path) -> list[Path]:
    return sorted(p for p in script_dir.glob("*.py") if not p.name.startswith("_"))


def build_all(out_dir: str | os.PathLike = "fmus", names: Iterable[str] | None = None,
              script_dir: str | os.PathLike | None = None,
              package_dir: str | os.PathLike | None = None, validate: bool = True,
              verbose: bool = True, quiet: bool = True, sections: int = 1,
              general: bool = False) -> list[Path]:
    """Build FMUs; returns the paths of the built .fmu files.

    out_dir      destination, created if needed; a relative path is taken relative to the
                 working directory
    names        FMU names (script stems) to build; default: every script in script_dir
    sections     the family's section count: 1, today's FMUs; n > 1, each as
                 ``<Name>_<n>s`` with its signals 3n wide (:func:`family_name`)
    general      the n-section model even at one section (``<Name>_1s``: the tests' and the
                 benchmark's view of the general code at n = 1)
    script_dir   default: the project's FMU scripts; package_dir default: its model package
                 (:func:`fmu_sources`)
    validate     run fmpy.validate_fmu on each FMU and raise BuildError on problems
    verbose      print ``built PATH`` per FMU (stdout)
    quiet        no progress bar (stderr; :mod:`cosim.runtime.progress`)
    """
    if script_dir is None or package_dir is None:
        default_scripts, default_package = fmu_sources()
        script_dir = default_scripts if script_dir is None else script_dir
        package_dir = default_package if package_dir is None else package_dir
    script_dir, package_dir = Path(script_dir), Path(package_dir)
    out = Path(out_dir).absolute()
    sections = check_sections(sections)

    scripts = fmu_scripts(script_dir)
    if names is not None:
        wanted = list(names)
        by_name = {s.stem: s for s in scripts}
        missing = [n for n in wanted if n not in by_name]
        if missing:
            raise UnknownFmu(f"no FMU script {missing} in {script_dir} (known: "
                             f"{', '.join(by_name) or 'none'})")
        scripts = [by_name[n] for n in wanted]
    out.mkdir(parents=True, exist_ok=True)

    from cosim.runtime.progress import Progress

    built = []
    family = "" if sections == 1 else f" for {sections} sections"
    shim_dir = scratch.make_dir("fmi_shim_")  # removed at exit if a Ctrl-C cuts this short
    try:
        with Progress(len(scripts), f"building {len(scripts)} FMUs{family}", "FMUs",
                      quiet) as bar:
            shim = compile_shim(shim_dir)
            for script in scripts:
                fmu = build_fmu(script.resolve(), out, package_dir.resolve(), shim, sections,
                                general)
                if validate:
                    from fmpy.validation import validate_fmu

                    problems = validate_fmu(str(fmu))
                    interrupt.check()  # fmpy's validation swallows a KeyboardInterrupt
                    if problems:
                        raise BuildError(f"{fmu}: " + "; ".join(problems))
                if verbose:
                    bar.note(f"built {fmu}"
                             + (f" (status shim: {', '.join(shim)})" if shim else ""))
                bar.update()
                built.append(fmu)
    finally:
        scratch.remove(shim_dir)
    return built


@functools.cache
def script_class(path: Path) -> type:
    """The exported Fmi2Slave class of the FMU script ``path`` (the class named like the
    file), imported in-process once: for running the blocks without FMI (benchmarks, the
    linear analysis, the controller registry)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no FMU script {path} for the FMU model {path.stem!r}")
    # one module per script file: two folders may not share a module name
    tag = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:8]
    module_name = f"_softarm_script_{path.stem}_{tag}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    if not hasattr(module, path.stem):
        raise BuildError(f"{path}: no class {path.stem!r} (the FMU class is named like the "
                         "file)")
    return getattr(module, path.stem)


def slave_class(model: str) -> type:
    """The exported Fmi2Slave class of the project's FMU script ``<model>.py``
    (:func:`fmu_sources`)."""
    return script_class(fmu_sources()[0] / f"{model}.py")


def stale_scripts(out_dir: str | os.PathLike, extra_scripts: Iterable[Path] = (),
                  sections: int = 1) -> list[Path]:
    """The FMU scripts (the project's, then ``extra_scripts``: users' controllers) whose FMU
    of the family for ``sections`` is missing in ``out_dir`` or older than one of its sources
    (the script, the shared package, the shim)."""
    out = Path(out_dir)
    script_dir, package_dir = fmu_sources()
    newest_shared = max(p.stat().st_mtime for p in [*package_dir.glob("*.py"), SHIM_SOURCE])

    def stale(script: Path) -> bool:
        fmu = out / f"{family_name(script.stem, sections)}.fmu"
        return not fmu.is_file() or fmu.stat().st_mtime < max(newest_shared,
                                                              script.stat().st_mtime)

    return [s for s in [*fmu_scripts(script_dir), *extra_scripts] if stale(s)]


def build_scripts(out_dir: str | os.PathLike, scripts: Iterable[Path],
                  quiet: bool = True, sections: int = 1) -> list[Path]:
    """Build the given FMU scripts into ``out_dir``, folder by folder, in the family for
    ``sections``; the FMUs built."""
    scripts = list(scripts)
    built = []
    for folder in dict.fromkeys(s.parent for s in scripts):
        built += build_all(out_dir, names=[s.stem for s in scripts if s.parent == folder],
                           script_dir=folder, verbose=False, quiet=quiet, sections=sections)
    return built


def ensure_built(out_dir: str | os.PathLike = "fmus", quiet: bool = True,
                 extra_scripts: Iterable[Path] = (), sections: int = 1) -> Path:
    """Build the FMUs of the family for ``sections`` into ``out_dir`` (relative: to the
    working directory) unless every one is newer than all of its sources; returns the
    folder. ``extra_scripts`` are FMU scripts outside the project's (users' controllers),
    built the same way."""
    out = Path(out_dir).absolute()
    build_scripts(out, stale_scripts(out, extra_scripts, sections), quiet, sections)
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


def add_arguments(parser) -> None:
    parser.add_argument("names", nargs="*", help="FMU names (default: all)")
    parser.add_argument("--out", "-o", "--out-dir", dest="out_dir", default="fmus",
                        help="output folder, created if needed (default: ./fmus, the folder "
                             "every other command uses when given no --fmus)")
    parser.add_argument("--sections", type=sections_argument, default=1, metavar="N",
                        help="build the family for an arm of N sections: <Name>_<N>s, "
                             "signals 3N wide (default 1: today's FMUs)")
    parser.add_argument("--no-validate", action="store_true", help="skip fmpy.validate_fmu")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--no-cache-fill", action="store_true",
                        help="do not compile the FMUs' numba kernels into the per-user cache "
                             "now (the first FMU to need them compiles them instead)")


def sections_argument(text: str) -> int:
    """argparse type of every command's ``--sections``: an integer from 1 to MAX_SECTIONS
    (cosim.cliargs' messages; here because the runtime does not depend on the CLI's
    modules, and cliargs uses this one)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    if value > MAX_SECTIONS:
        raise argparse.ArgumentTypeError(f"{text!r} must be <= {MAX_SECTIONS}")
    return value


def prefill_kernel_cache(package_dir: str | os.PathLike | None = None) -> dict:
    """Compile the kernels of ``package_dir`` (default components/softarm) into the per-user
    cache (``softarm.kernels.fill_cache``), in a fresh process: the FMUs carry the same
    kernel text, so every process that loads them afterwards finds it compiled. Returns
    fill_cache's dict; {"compiled": False, "reason": ...} when that process fails."""
    package = Path(package_dir) if package_dir else fmu_sources()[1]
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
    """``softarm build``: exit 0 built, 1 the build failed, 2 an unknown FMU name, 130
    interrupted (the FMUs built before are kept, none is half-written); the error is one
    line."""
    start = time.time()
    try:
        build_all(args.out_dir, names=args.names or None, validate=not args.no_validate,
                  quiet=args.quiet, sections=args.sections)
    except UnknownFmu as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BuildError as exc:
        from cosim.runtime import interrupt

        if interrupt.requested():  # a compiler killed by the same Ctrl-C
            return _interrupted(args.out_dir, start)
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return _interrupted(args.out_dir, start)
    if not args.no_cache_fill:
        try:
            filled = prefill_kernel_cache()
        except KeyboardInterrupt:
            return _interrupted(args.out_dir, start, " (the kernel cache was not filled)")
        if filled["compiled"] and filled["folder"]:
            print(f"kernel cache: ready in {filled['seconds']:.1f} s -> {filled['folder']}")
        elif filled["compiled"]:
            print(f"warning: kernel cache not filled: {filled['reason']}", file=sys.stderr)
        else:
            print(f"warning: kernel cache not filled, the FMUs will run uncompiled: "
                  f"{filled['reason']}", file=sys.stderr)
    return 0


def _interrupted(out_dir: str | os.PathLike, start: float, note: str = "") -> int:
    """``softarm build``'s line on Ctrl-C: the FMUs built until then (renamed into place
    whole, so none is half-written); exit code 130."""
    built = sorted(p.name for p in Path(out_dir).glob("*.fmu") if p.stat().st_mtime >= start)
    print(f"interrupted: {len(built)} FMU(s) built into {out_dir} before Ctrl-C "
          f"({', '.join(built) or 'none'}), none half-written{note}", file=sys.stderr)
    return 130


def one_line(exc: BaseException) -> str:
    """An error's message as one line (a compiler's messages joined with ' | ')."""
    return " | ".join(line.strip() for line in str(exc).splitlines() if line.strip())
