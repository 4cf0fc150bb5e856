"""Interrupts (SIGINT, i.e. Ctrl-C, and SIGTERM) turned into one exception at safe points.

A signal can arrive at any instant, including inside an FMU's call (pythonfmu runs the
slave's Python code in this interpreter, where a ``KeyboardInterrupt`` would turn into an FMU
error) or half-way through writing a file. :func:`install` therefore replaces Python's
default handlers with one that only *records* the signal while a :func:`deferred` block runs;
the code inside it calls :func:`check` where stopping is safe (between two communication
steps, between two reference segments, ...) and then raises :class:`Interrupted`. Outside a
deferred block the signal raises :class:`Interrupted` at once, which is safe where nothing has
been written yet. The command line turns :class:`Interrupted` into exit code 130.

This module has no dependency on FMI: the physics (the monolithic reference) uses it too.
"""

from __future__ import annotations

import contextlib
import signal

from .errors import Interrupted

__all__ = ["Interrupted", "install", "deferred", "check", "pending", "reset", "settle"]

_SIGNALS = ("SIGINT", "SIGTERM")
_state = {"signal": None, "depth": 0}


def _handler(signum, frame):
    name = signal.Signals(signum).name
    if _state["signal"] is None:
        _state["signal"] = name
    if _state["depth"] == 0:
        raise Interrupted(_state["signal"])


def install() -> None:
    """Handle SIGINT and SIGTERM as described above (from the main thread, at the start of a
    command: it also forgets an earlier command's state, see :func:`reset`)."""
    reset()
    for name in _SIGNALS:
        signal.signal(getattr(signal, name), _handler)


def reset() -> None:
    """Forget a recorded signal and leave every deferred block (tests, or a long-lived worker
    between tasks)."""
    _state["signal"] = None
    _state["depth"] = 0


def settle() -> None:
    """From now on only record signals: a command has returned and its files are written, so
    an interrupt on the way out must not turn into an error message (or a traceback)."""
    _state["depth"] += 1


def pending() -> str | None:
    """The name of a signal received and not yet acted upon, or None."""
    return _state["signal"]


def check() -> None:
    """Raise :class:`Interrupted` if a signal has been received (a safe point)."""
    if _state["signal"] is not None:
        raise Interrupted(_state["signal"])


@contextlib.contextmanager
def deferred():
    """A block in which a signal is only recorded; :func:`check` acts on it.

    Blocks nest. On leaving the outermost block a recorded signal is *not* raised: the caller
    decides (a command that has just written a complete result may still exit 130).
    """
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
