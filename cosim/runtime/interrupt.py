"""Ctrl-C (SIGINT) in a softarm process: recorded, never lost, never raised inside an FMU.

The FMUs' Python runs in this interpreter (pythonfmu), so a KeyboardInterrupt raised while an
FMU's code runs becomes that FMU's failure: a failed ``fmi2Instantiate``, or fmi2Fatal from
any other call. Hence three pieces:

- :func:`handling` (softarm's entry point, before it imports anything heavy): from then on
  every SIGINT is recorded (:func:`requested`) and raised as KeyboardInterrupt in the main
  thread, which the entry point reports as "interrupted", exit code 130. A library that
  swallows the exception (a bare ``except:`` around an import) cannot lose the request:
  :func:`check` raises it again.
- :func:`deferred` (the master, around everything that calls into FMUs): the first SIGINT is
  only recorded, and the master acts on it at its next check between two FMU calls; a second
  one raises at once, so nothing becomes unstoppable. An FMU call that fails while an
  interrupt is recorded is an interruption, not a failure of the FMU.
- :func:`sparing_children` (around starting worker processes, e.g. a Dask LocalCluster): the
  processes started from the calling thread, or from threads it creates meanwhile, have
  SIGINT blocked for their whole life, so a terminal's Ctrl-C (sent to the whole process
  group) reaches only the softarm process, which stops its workers itself; without it each
  worker printed its own KeyboardInterrupt traceback.

Handlers are Python's, so all of this acts in the main thread only; an ignored SIGINT (a
background job of a non-interactive shell) stays ignored.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class _State:
    count = 0  # SIGINTs received since the handler was installed
    depth = 0  # nesting of deferred()


def _handle(signum, frame) -> None:
    _State.count += 1
    if _State.depth and _State.count == 1:
        return  # deferred: the master stops at its next check
    raise KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def requested() -> bool:
    """Whether a SIGINT arrived since the handler was installed."""
    return _State.count > 0


def arrivals() -> int:
    """How many SIGINTs the handler has seen (to tell whether one came during a call)."""
    return _State.count


def deferring() -> bool:
    """Whether a :func:`deferred` block encloses the caller (it will act on a SIGINT)."""
    return _State.depth > 0


def check() -> None:
    """Raise KeyboardInterrupt if a SIGINT was recorded (and perhaps swallowed since)."""
    if _State.count:
        raise KeyboardInterrupt


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """Record every SIGINT and raise it as KeyboardInterrupt, from here on (the previous
    handler is restored at the end, unless another one was installed meanwhile). Does nothing
    outside the main thread, when SIGINT is ignored, or when the handler is installed
    already."""
    previous = signal.getsignal(signal.SIGINT)
    if not _main_thread() or previous in (signal.SIG_IGN, _handle):
        yield
        return
    _State.count = _State.depth = 0
    signal.signal(signal.SIGINT, _handle)
    try:
        yield
    finally:
        if signal.getsignal(signal.SIGINT) is _handle:
            signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """While inside, the first SIGINT is only recorded (:func:`requested`); the next ones
    raise. Outside softarm's entry point (library use) this replaces Python's default handler
    for the duration; any other handler, or an ignored SIGINT, is left alone."""
    if not _main_thread():
        yield
        return
    current = signal.getsignal(signal.SIGINT)
    with contextlib.ExitStack() as stack:
        if current is signal.default_int_handler:
            stack.enter_context(handling())
        elif current is not _handle:
            yield
            return
        _State.depth += 1
        try:
            yield
        finally:
            _State.depth -= 1


@contextlib.contextmanager
def sparing_children() -> Iterator[None]:
    """SIGINT blocked in the calling thread while inside: child processes started from it,
    or from threads created meanwhile (which inherit the mask and keep it), inherit the
    block across exec and never receive a terminal's Ctrl-C. A SIGINT for this process
    still arrives: in another thread's handler call now, or when the block ends."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - Windows
        yield
        return
    # multiprocessing starts its resource tracker with the first spawned process and then
    # unblocks SIGINT in the starting thread (SIG_UNBLOCK, not a restore): start it first
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


__all__ = ["requested", "arrivals", "deferring", "check", "handling", "deferred",
           "sparing_children"]
