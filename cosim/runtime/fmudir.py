"""Where a command finds its FMUs: ``--fmus DIR``, or the default folder ``./fmus``.

- ``--fmus DIR`` names prebuilt FMUs. A relative DIR is taken relative to the working
  directory. The folder must exist and hold every FMU the command needs (else
  :class:`FmuFolderError`, a mistake in the input: exit code 2). It is only read: never
  created, never rebuilt.
- Without ``--fmus`` a command uses ``fmus`` in the working directory, the folder that
  ``softarm build`` writes by default. It builds there, first, whatever FMU is missing or
  older than its sources, and says so on stderr. A failed build is a
  :class:`~cosim.runtime.build.BuildError` (exit code 1).

The default is a folder of the working directory, not a per-user cache, so that a command
writes nothing outside the folder it runs in.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from pathlib import Path

from cosim.runtime import build, registry
from cosim.runtime.system import SystemSpec

#: the FMU folder of a command given no ``--fmus`` (relative to the working directory)
DEFAULT = "fmus"


class FmuFolderError(ValueError):
    """``--fmus`` names no folder, or a folder without an FMU the command needs."""


def models(*systems: SystemSpec) -> list[str]:
    """The FMU model names the systems' components refer to (those not given as a file)."""
    return list(dict.fromkeys(c.fmu for s in systems for c in s.components
                              if Path(c.fmu).suffix != ".fmu"))


def project_models(sections: int = 1) -> list[str]:
    """Every FMU the project builds in the family for ``sections`` (its FMU scripts' names,
    ``<Name>_<n>s`` for n > 1)."""
    return [build.family_name(s.stem, sections)
            for s in build.fmu_scripts(build.fmu_sources()[0])]


def fmu_folder(value: str | os.PathLike | None, needed: Iterable[str] = (),
               quiet: bool = False, sections: Iterable[int] = (1,)) -> Path:
    """The folder of FMUs for ``--fmus value`` (None: the default, where the families for
    ``sections`` and for the ``needed`` models (``SoftArmPlant_2s``: two sections) are
    built on demand), as an absolute path; FmuFolderError when ``value`` is no folder or
    lacks one of ``needed`` (model names, ``<name>.fmu``)."""
    if value is None:
        folder = Path(DEFAULT).absolute()
        needed = list(needed)
        families = [*sections, *(build.family_of(Path(m).stem)[1] for m in needed)]
        for n in dict.fromkeys(families):
            stale = build.stale_scripts(folder, registry.user_scripts(), n)  # users' too
            if stale:
                family = "" if n == 1 else f" for {n} sections"
                print(f"building {len(stale)} FMUs{family} into {folder} (no --fmus given)",
                      file=sys.stderr, flush=True)
                build.build_scripts(folder, stale, quiet=quiet, sections=n)
        return folder
    folder = Path(value).expanduser().absolute()
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise FmuFolderError(f"--fmus {value}: {folder} {what}; build the FMUs there with "
                             f"'softarm build --out {value}'")
    missing = [f"{m}.fmu" for m in dict.fromkeys(needed) if not (folder / f"{m}.fmu").is_file()]
    if missing:
        families = sorted({build.family_of(Path(m).stem)[1] for m in missing})
        how = " and ".join(f"'softarm build --out {value}"
                           + ("" if n == 1 else f" --sections {n}") + "'" for n in families)
        raise FmuFolderError(f"--fmus {value}: no {', '.join(missing)} in {folder}; build "
                             f"the FMUs there with {how}")
    return folder


__all__ = ["DEFAULT", "FmuFolderError", "fmu_folder", "models", "project_models"]
