"""Where the FMU scripts are, and which of them are controllers (``softarm.registry``).

An FMU script is a file ``<Model>.py`` holding the class ``<Model>`` (see
:mod:`cosim.runtime.build`). The scripts are looked up, in this order:

1. the built-in ones, ``components/fmus/*.py``;
2. the folders (or single ``.py`` files) in the environment variable ``SOFTARM_FMU_PATH``,
   separated by ``os.pathsep`` (``:`` on Linux), relative to the working directory;
3. the entry points of the group ``softarm.controllers`` of installed distributions, each
   naming an FMU class (``package.module:Model``), whose module file is the script.

A controller is a script whose class carries ``@softarm.registry.controller(...)``
registrations; each registration is one controller name. Two scripts of one model name, or
two registrations of one controller name, are a ValueError naming both sources.
Nothing is kept between calls except the imported classes (``build.script_class``), so a
changed ``SOFTARM_FMU_PATH`` takes effect at the next call.
"""

from __future__ import annotations

import inspect
import os
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from cosim.runtime import build
from softarm.registry import ControllerVariant, variants

FMU_PATH_ENV = "SOFTARM_FMU_PATH"
ENTRY_POINT_GROUP = "softarm.controllers"


@dataclass(frozen=True)
class RegisteredController:
    """A controller name and where it comes from.

    Attributes:
        name: the controller name.
        model: the FMU model name (``<model>.fmu``).
        script: the FMU script it is built from.
        variant: its registration (fixed and study parameters).
    """

    name: str
    model: str
    script: Path
    variant: ControllerVariant


def _path_scripts(value: str) -> list[Path]:
    """The scripts named by one ``SOFTARM_FMU_PATH`` value (ValueError for a missing entry)."""
    scripts = []
    for entry in filter(None, value.split(os.pathsep)):
        path = Path(entry).resolve()
        if path.is_dir():
            scripts += build.fmu_scripts(path)
        elif path.is_file() and path.suffix == ".py":
            scripts.append(path)
        else:
            raise ValueError(f"{FMU_PATH_ENV} entry {entry!r} is neither a folder nor a .py "
                             "file")
    return scripts


def _entry_point_scripts() -> list[Path]:
    """The scripts of the ``softarm.controllers`` entry points (the FMU classes' files)."""
    scripts = []
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = ep.load()
        except Exception as exc:  # a broken plug-in must name itself, not end the listing
            raise ValueError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) "
                             f"cannot be loaded: {type(exc).__name__}: {exc}") from exc
        path = Path(inspect.getfile(cls)).resolve()
        if not isinstance(cls, type) or path.stem != cls.__name__:
            raise ValueError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) must "
                             f"name an FMU class defined in a file named like it, not {path}")
        scripts.append(path)
    return scripts


def user_scripts() -> list[Path]:
    """The FMU scripts outside ``components/fmus`` (``SOFTARM_FMU_PATH``, entry points)."""
    return list(dict.fromkeys([*_path_scripts(os.environ.get(FMU_PATH_ENV, "")),
                               *_entry_point_scripts()]))


def scripts() -> dict[str, Path]:
    """FMU model name -> script, built-in ones first; ValueError on a repeated model name."""
    builtin = build.fmu_scripts(build.fmu_sources()[0])
    found: dict[str, Path] = {}
    for path in [*builtin, *user_scripts()]:
        if path.stem in found and found[path.stem] != path:
            raise ValueError(f"two FMU scripts for the model {path.stem!r}: "
                             f"{found[path.stem]} and {path}")
        found[path.stem] = path
    return found


def model_name(fmu: str) -> str:
    """The FMU model name of a component's ``fmu`` (``SoftArmPlant`` for
    ``fmus/SoftArmPlant.fmu`` and for ``SoftArmPlant``)."""
    return Path(fmu).stem if fmu.endswith(".fmu") else fmu


def block_name(fmu: str) -> str:
    """The block a component's ``fmu`` is, whatever its family (``SoftArmPlant`` for
    ``fmus/SoftArmPlant_2s.fmu``, ``SoftArmPlant_2s`` and ``SoftArmPlant``)."""
    return build.family_of(model_name(fmu))[0]


def load(path: Path) -> type:
    """The FMU class of the script ``path``; ValueError naming the file when a user's script
    cannot be imported (a syntax error, a missing module, no class named like the file)."""
    try:
        return build.script_class(path)
    except Exception as exc:  # anything the script raises: name the file, keep one line
        detail = " ".join(str(exc).split())
        raise ValueError(f"{path} cannot be imported: {type(exc).__name__}: {detail}") from exc


def slave_class(model: str) -> type:
    """The FMU class of ``model``, wherever its script is; a family's model
    (``SoftArmPlant_2s``) is its block's class for that many sections."""
    found = scripts()
    if model not in found:
        block, sections, general = build.family_of(model)
        if general and block in found:
            return build.family_class(load(found[block]), sections, general)
        raise FileNotFoundError(f"no FMU script for the FMU model {model!r} (in "
                                f"components/fmus, {FMU_PATH_ENV} or the "
                                f"{ENTRY_POINT_GROUP} entry points)")
    return load(found[model])


def controllers() -> dict[str, RegisteredController]:
    """Controller name -> registration, in the order of the scripts and their decorators."""
    found: dict[str, RegisteredController] = {}
    for model, path in scripts().items():
        for variant in variants(load(path)):
            if variant.name in found:
                raise ValueError(f"the controller {variant.name!r} is registered twice: by "
                                 f"{found[variant.name].script} and by {path}")
            found[variant.name] = RegisteredController(variant.name, model, path, variant)
    return found


def controller(name: str) -> RegisteredController:
    """The registration of ``name``; ValueError naming the registered ones."""
    found = controllers()
    if name not in found:
        raise ValueError(f"no controller {name!r} is registered: choose one of "
                         f"{', '.join(found)}")
    return found[name]


def ensure_built(out_dir: str | os.PathLike = "fmus") -> Path:
    """``build.ensure_built`` of the built-in FMUs and the users' (``user_scripts``)."""
    return build.ensure_built(out_dir, extra_scripts=user_scripts())


__all__ = ["FMU_PATH_ENV", "ENTRY_POINT_GROUP", "RegisteredController", "model_name",
           "block_name", "load",
           "scripts",
           "user_scripts", "slave_class", "controllers", "controller", "ensure_built"]
