"""Output files that are never half-written and never lost.

- :func:`check_folder`: an output folder is created and probed for writing *before* anything
  is computed, so an unwritable ``--out`` is a one-line error, not a lost run.
- :class:`CsvStream`: rows are written to ``<name>.part`` as they are computed (memory stays
  flat with simulated time) and the file is renamed over ``<name>`` with ``os.replace``
  when the run ends (completed, failed or interrupted), so ``<name>`` is always a whole file
  of one run. When the rename is impossible (the folder vanished or became read-only), the
  rows are copied to a fresh file in the system's temporary folder and that path is returned.
- :func:`write_atomic`: small files (metrics, manifests, reports) through a temporary file in
  the same folder and ``os.replace``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path


class OutputError(ValueError):
    """An output location that cannot be written, named with the reason."""


def check_folder(folder: str | Path, what: str = "--out") -> Path:
    """Create ``folder`` if needed and prove that a file can be written in it.

    Raises OutputError ``"<what> <folder>: cannot write there (<reason>)"``.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{what} {folder}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".softarm_probe_", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise OutputError(f"{what} {folder}: cannot write there ({reason})") from None
    return folder


def check_file(path: str | Path, what: str = "--out") -> Path:
    """The folder of an output file is writable and the path is not a folder."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path}: is a folder, not a file")
    check_folder(path.parent if str(path.parent) else Path("."), what=f"{what} {path}: folder")
    return path


def write_atomic(path: str | Path, write: Callable[[io.TextIOBase], None]) -> Path:
    """Write a text file through ``write(f)`` into a temporary file beside it, then
    ``os.replace`` it over ``path``: readers see the old file or the new one, never a part."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, data: dict) -> Path:
    """``write_atomic`` of a JSON object (indented, keys in the given order)."""
    return write_atomic(path, lambda f: f.write(json.dumps(data, indent=2) + "\n"))


def read_json(path: str | Path) -> dict:
    """A JSON object written by :func:`write_json`; {} when absent or unreadable."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def save_figure(fig, path: str | Path, **savefig_args) -> Path:
    """``fig.savefig`` through a temporary file beside ``path`` and ``os.replace``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, **savefig_args)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


class CsvStream:
    """A CSV file written row by row to ``<path>.part`` and committed by renaming.

    Args:
        path: the final file.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        # w+: the rows can be read back through the open file even if the folder vanishes
        self._file = open(self.part, "w+", newline="")
        self._writer = csv.writer(self._file)
        self.rows = 0
        self.fallback_reason: str | None = None

    def header(self, columns: list[str]) -> None:
        self._writer.writerow(columns)

    def write(self, row: list[float]) -> None:
        self._writer.writerow(row)
        self.rows += 1

    def commit(self) -> Path:
        """Close and rename over the final path; returns where the rows are. When that is
        impossible they are copied to the temporary folder (``fallback_reason`` says why)."""
        if self._file.closed:
            return self.path
        try:
            self._file.flush()
            os.replace(self.part, self.path)
            self._file.close()
            return self.path
        except OSError as exc:
            self.fallback_reason = f"could not write {self.path} ({exc.strerror or exc})"
            return self._rescue()

    def discard(self) -> None:
        """Close and delete the part file (nothing was computed)."""
        if not self._file.closed:
            self._file.close()
        self.part.unlink(missing_ok=True)

    def _rescue(self) -> Path:
        self._file.seek(0)
        fd, rescue = tempfile.mkstemp(prefix=f"softarm_{self.path.stem}_", suffix=".csv")
        with os.fdopen(fd, "w", newline="") as out:
            shutil.copyfileobj(self._file, out)
        self._file.close()
        try:
            self.part.unlink(missing_ok=True)
        except OSError:
            pass
        return Path(rescue)


__all__ = ["OutputError", "check_folder", "check_file", "write_atomic", "write_json",
           "read_json", "save_figure", "CsvStream"]
