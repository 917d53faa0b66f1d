"""Progress of long work (builds, studies) on stderr, through tqdm.

On a terminal it is tqdm's bar, redrawn in place with ``\\r``. Anywhere else (a CI log, a
file, a pipe) ``\\r`` updates would pile up on one line that nobody sees until the end, so
each update becomes a line of its own, at most one every ``every_s`` seconds (and the first
and the last always). ``quiet`` shows nothing.
"""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm

#: seconds between progress lines when stderr is not a terminal
EVERY_S = 5.0


class _Lines:
    """A file for tqdm that writes each of its ``\\r`` redraws as one line."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.last = ""

    def write(self, text: str) -> None:
        line = text.replace("\r", "").rstrip()
        # tqdm's clears and trailing newline carry no text; its close redraws the last line
        if line and line != self.last:
            self.stream.write(line + "\n")
            self.last = line

    def flush(self) -> None:
        self.stream.flush()


class Progress:
    """Progress through ``total`` units of work (``unit``: "FMUs", "s simulated", ...)."""

    def __init__(self, total: float, desc: str, unit: str, quiet: bool = False,
                 stream: TextIO | None = None, every_s: float = EVERY_S) -> None:
        stream = sys.stderr if stream is None else stream
        self.tty = _isatty(stream)
        counts = isinstance(total, int)
        numbers = "{n}/{total}" if counts else "{n:.3g}/{total:.3g}"
        self.bar = tqdm(total=total, desc=desc, unit=unit, disable=quiet, leave=True,
                        file=stream if self.tty else _Lines(stream),
                        mininterval=0.1 if self.tty else every_s,
                        ascii=not self.tty, dynamic_ncols=self.tty,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| " + numbers
                        + " {unit} [{elapsed}<{remaining}]",
                        ncols=None if self.tty else 80)

    @property
    def done(self) -> float:
        """The units done so far."""
        return self.bar.n

    def update(self, n: float = 1) -> None:
        """``n`` more units done."""
        self.bar.update(n)

    def reach(self, done: float) -> None:
        """``done`` units done in all (never moves back)."""
        if done > self.done:
            self.bar.update(done - self.done)

    def note(self, text: str, file: TextIO | None = None) -> None:
        """Print ``text`` (stdout by default) without breaking the bar on a terminal."""
        file = sys.stdout if file is None else file
        if self.tty and not self.bar.disable:
            self.bar.write(text, file=file)
        else:
            print(text, file=file, flush=True)

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a closed or stand-in stream
        return False


__all__ = ["Progress", "EVERY_S"]
