"""Checked command-line arguments: every user mistake is one line naming the value, exit 2.

Numbers are parsed by :func:`number` (argparse ``type=``), which refuses what no run can
use: ``--stop inf``, ``--step 0``, ``--seed -1``, ``--seed 2147483648`` (beyond an FMI
Integer), ``--seeds 0``, non-numeric text. :class:`Parser` makes
argparse's own errors (unknown option, missing argument, a refused value) one line
``softarm <command>: error: argument --stop: ...`` with exit code 2, instead of usage text.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from cosim.runtime.build import sections_argument
from cosim.runtime.master import INTEGER_MAX

#: What argparse should read as a negative number, not an option: its own pattern misses
#: exponents and inf/nan, so ``--step -1e-3`` ended in "expected one argument".
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|nan)$", re.I)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2); its subparsers are Parsers too."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message} (see {self.prog} -h)", file=sys.stderr)
        raise SystemExit(2)


def number(kind: type = float, *, minimum: float | None = None, above: float | None = None,
           maximum: float | None = None,
           finite: bool = True) -> Callable[[str], float | int]:
    """An argparse ``type`` for a number: ``kind`` (float or int), finite unless
    ``finite=False``, at least ``minimum`` and/or strictly above ``above``, at most
    ``maximum``."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if finite and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} must be a finite number")
        if above is not None and not value > above:
            raise argparse.ArgumentTypeError(f"{text!r} must be > {above:g}")
        if minimum is not None and not value >= minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {minimum:g}")
        if maximum is not None and not value <= maximum:
            raise argparse.ArgumentTypeError(f"{text!r} must be <= {maximum}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in some messages
    return parse


#: The common kinds: a time or step (s) > 0, a stop time (finite), a count >= 1, a seed
#: 0 .. 2**31 - 1 (the noise seed is the Sensor's FMI Integer parameter ``seed``).
positive = number(float, above=0.0)
finite = number(float)
count = number(int, minimum=1)
seed = number(int, minimum=0, maximum=INTEGER_MAX)
sections = sections_argument  # 1 .. MAX_SECTIONS (cosim.runtime.build)


def add_sections(parser: argparse.ArgumentParser) -> None:
    """``--sections N``: the arm's number of sections (default 1, the paper's arm), whose
    FMU family (``SoftArmPlant_<N>s``, ...) the command builds or uses."""
    parser.add_argument("--sections", type=sections, default=1, metavar="N",
                        help="sections of the arm (default 1: the paper's one-section arm; "
                             "N > 1 uses the FMU family <Name>_<N>s, signals 3N wide)")


def add_fmus(parser: argparse.ArgumentParser, needed: str = "the FMUs it runs") -> None:
    """``--fmus DIR`` (resolved by :func:`cosim.runtime.fmudir.fmu_folder`) and ``--quiet``
    (no progress bars on stderr) for a command that uses FMUs."""
    parser.add_argument("--fmus", default=None, metavar="DIR",
                        help=f"folder of prebuilt FMUs holding {needed} (relative to the "
                             "working directory; default: ./fmus, where missing or stale "
                             "FMUs are built first)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars on stderr")


def fmus_or_exit(args: argparse.Namespace, needed: Iterable[str], sections: int = 1) -> Path:
    """The FMU folder of ``args.fmus`` (:func:`cosim.runtime.fmudir.fmu_folder`; the
    family for ``sections`` built on demand) for a ``python -m`` tool's main: a missing
    folder or FMU ends it with one line and exit code 2, a failed build with one line and
    exit code 1 (as ``softarm`` does)."""
    from cosim.runtime.build import BuildError, one_line
    from cosim.runtime.fmudir import FmuFolderError, fmu_folder

    try:
        return fmu_folder(args.fmus, needed, quiet=args.quiet, sections=(sections,))
    except FmuFolderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except BuildError as exc:
        print(f"error: building the FMUs failed: {one_line(exc)}", file=sys.stderr)
        raise SystemExit(1) from None


__all__ = ["Parser", "number", "positive", "finite", "count", "seed", "sections", "add_fmus",
           "add_sections", "fmus_or_exit"]
