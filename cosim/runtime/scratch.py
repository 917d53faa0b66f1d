"""Temporary folders of one process, and bounded extraction of zip archives into them.

Every folder a command extracts into (the members of an ``.ssp``, each FMU's contents) comes
from :func:`make_dir` and is removed when the process that made it exits: normally, on an
error or on Ctrl-C (``atexit``), and in a worker process of a pool once
:func:`remove_at_worker_exit` is called in its initializer (``multiprocessing`` workers leave
through ``os._exit``, which skips ``atexit``). A forked child never removes its parent's
folders: each folder is owned by the process id that made it.

Archives are extracted member by member with a size limit on what is written, which is
counted while writing (the sizes in a zip's directory are not trusted), and with every member
name checked to stay inside the destination folder.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

#: Largest number of bytes one archive may expand to (an FMU of this project is ~0.2 MB).
MAX_EXTRACTED_BYTES = 512 * 2**20
#: Largest SystemStructure.ssd that is read (bytes).
MAX_SSD_BYTES = 16 * 2**20

_CHUNK = 2**20
_OWNED: list[tuple[int, Path]] = []  # (owner pid, folder): the process's scratch folders


class ArchiveError(ValueError):
    """An archive that cannot be extracted safely (bad member name, too large, not a zip)."""


def make_dir(prefix: str) -> Path:
    """A new temporary folder, removed when this process exits."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    _OWNED.append((os.getpid(), path))
    return path


def remove(path: Path) -> None:
    """Remove one scratch folder now (it is forgotten by the exit clean-up)."""
    shutil.rmtree(path, ignore_errors=True)
    _OWNED[:] = [(pid, p) for pid, p in _OWNED if p != path]


def remove_all() -> None:
    """Remove every scratch folder this process made."""
    pid = os.getpid()
    for owner, path in list(_OWNED):
        if owner == pid:
            shutil.rmtree(path, ignore_errors=True)
    _OWNED[:] = [(owner, p) for owner, p in _OWNED if owner != pid]


def remove_at_worker_exit() -> None:
    """In a ``multiprocessing`` worker's initializer: clean up when the worker exits."""
    from multiprocessing import util

    util.Finalize(None, remove_all, exitpriority=0)


atexit.register(remove_all)


def member_path(name: str, where: str) -> PurePosixPath:
    """A zip member name as a relative path inside the archive; ArchiveError for names that
    are absolute, contain a drive, backslashes or ``..``."""
    p = PurePosixPath(name)
    if (not name or "\\" in name or ":" in name or p.is_absolute()
            or any(part == ".." for part in p.parts)):
        raise ArchiveError(f"{where}: member {name!r} would be extracted outside its folder")
    return p


def read_member(archive: zipfile.ZipFile, name: str, where: str,
                limit: int = MAX_SSD_BYTES) -> bytes:
    """The bytes of one member, refused when it expands beyond ``limit`` bytes."""
    with archive.open(name) as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ArchiveError(f"{where}: {name} expands beyond the limit of {limit} bytes")
    return data


def extract(archive_path: str | Path, dest: Path, members: Iterable[str] | None = None,
            limit: int = MAX_EXTRACTED_BYTES) -> Path:
    """Extract ``members`` (default: all) of a zip file into ``dest``, writing at most
    ``limit`` bytes in total; returns ``dest``. ArchiveError names the archive and member."""
    where = str(archive_path)
    try:
        archive = zipfile.ZipFile(archive_path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError(f"{where}: not a valid zip archive ({exc})") from None
    written = 0
    with archive:
        names = archive.namelist() if members is None else list(members)
        known = set(archive.namelist())
        for name in names:
            if name not in known:
                raise ArchiveError(f"{where}: no member {name!r} in the archive")
            rel = member_path(name, where)
            target = dest.joinpath(*rel.parts)
            if name.endswith("/"):
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with archive.open(name) as src, open(target, "wb") as out:
                    while chunk := src.read(_CHUNK):
                        written += len(chunk)
                        if written > limit:
                            raise ArchiveError(f"{where}: extracting {name} exceeds the limit "
                                               f"of {limit} bytes")
                        out.write(chunk)
            except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError,
                    NotImplementedError) as exc:
                raise ArchiveError(f"{where}: member {name} is corrupt ({exc})") from None
            except RuntimeError as exc:  # encrypted member
                raise ArchiveError(f"{where}: member {name} cannot be read ({exc})") from None
    return dest


__all__ = ["make_dir", "remove", "remove_all", "remove_at_worker_exit", "extract",
           "read_member", "member_path", "ArchiveError", "MAX_EXTRACTED_BYTES",
           "MAX_SSD_BYTES"]
