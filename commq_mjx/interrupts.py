"""Ctrl-C and SIGTERM in a command: heard while XLA compiles or waits, reported in one line by
`cli.run_command` (exit status 130, or 143), the run folder left whole.

Host-side only (no JAX work here)."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from typing import Callable, TypeVar

T = TypeVar("T")

INTERRUPTED = 130  # the exit status of a command stopped by SIGINT (128 + 2)
TERMINATED = 143  # ... by SIGTERM (128 + 15)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # both stop a command the same way


class Interrupted(RuntimeError):
    """Ctrl-C (or SIGTERM) stopped a command; the message (one line) says what was kept and how
    to go on."""


_REQUEST = threading.Event()
_HEARD = [signal.SIGINT]  # the stop signal last heard (a KeyboardInterrupt raised in code counts as Ctrl-C)
_DEPTH = [0]
_DEFERRED = [0]  # > 0: a stop signal is recorded, not raised (`deferred`)


def _on_stop_signal(signum, frame):
    _HEARD[0] = signum
    _REQUEST.set()
    if not _DEFERRED[0]:
        raise KeyboardInterrupt


@contextlib.contextmanager
def deferred():
    """Within it a stop signal is recorded (`check_interrupt` raises it later) but not raised:
    for the clean-up of a stopped command, which a second Ctrl-C (or the first one, arriving
    there) would otherwise cut short, leaving half of what it was removing."""
    _DEFERRED[0] += 1
    try:
        yield
    finally:
        _DEFERRED[0] -= 1


def interruption() -> str:
    """How the command was stopped, for its one line: 'Ctrl-C' or 'SIGTERM'."""
    return "Ctrl-C" if _HEARD[0] == signal.SIGINT else signal.Signals(_HEARD[0]).name


def interrupted_status() -> int:
    return TERMINATED if _HEARD[0] == signal.SIGTERM else INTERRUPTED


@contextlib.contextmanager
def interruptible():
    """Within it, Ctrl-C (and SIGTERM, which a scheduler or `timeout` sends and which would
    otherwise kill the process with its run folder half written) is recorded before
    KeyboardInterrupt is raised: while XLA compiles it calls back into Python (its gc callback),
    and an exception raised there is printed and dropped, so the request must outlive the
    exception (`check_interrupt`). Outside the main thread signals cannot be handled, and the
    default handlers stay."""
    outer = _DEPTH[0] == 0
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if outer:
        _REQUEST.clear()
        _HEARD[0] = signal.SIGINT
        previous = [signal.signal(s, _on_stop_signal) for s in STOP_SIGNALS], sys.unraisablehook
        sys.unraisablehook = _quiet_interrupts(previous[1])
    _DEPTH[0] += 1
    try:
        yield
    finally:
        _DEPTH[0] -= 1
        if outer:
            for s, handler in zip(STOP_SIGNALS, previous[0]):
                signal.signal(s, handler)
            sys.unraisablehook = previous[1]
            _REQUEST.clear()


def call_interruptibly(fn: Callable[..., T], *args, **kwargs) -> T:
    """fn(*args, **kwargs) run in a helper thread while this one waits where Ctrl-C is heard.
    JAX polls for signals in some of its waits but not all: handing a result to numpy
    (device_get, np.asarray) can block in native code, where no handler runs, until the programs
    queued ahead of it end (the CPU runs one at a time: minutes behind a large run's chunk,
    forever behind one that deadlocked). A compilation's callbacks into Python run in the helper
    too, where no handler raises, so none swallows the interrupt. After Ctrl-C the helper is
    left to the process's end. Outside `interruptible` (or off the main thread) fn simply runs
    here."""
    if _DEPTH[0] == 0 or threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    done, out = threading.Event(), {}

    def work():
        try:
            out["value"] = fn(*args, **kwargs)
        except BaseException as e:  # raised again in the caller
            out["error"] = e
        finally:
            done.set()

    threading.Thread(target=work, name="commq-call", daemon=True).start()
    while not done.wait(0.25):  # timed: a signal that another thread took is handled at the next turn
        check_interrupt()  # and one whose exception a callback swallowed
    if "error" in out:
        raise out["error"]
    return out["value"]


def _quiet_interrupts(hook):
    """The "Exception ignored in ..." report of a KeyboardInterrupt that a callback swallowed is
    dropped: the request is recorded, and the command reports it in its own line."""

    def quiet(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            _REQUEST.set()
        else:
            hook(unraisable)

    return quiet


def check_interrupt() -> None:
    """Raises KeyboardInterrupt if Ctrl-C was pressed, even when its exception was swallowed."""
    if _REQUEST.is_set():
        raise KeyboardInterrupt
