"""Interruption that cannot be lost.

A signal handler's exception can be swallowed when it fires inside a finaliser or
a weakref callback (Python prints "Exception ignored" and carries on). So the
handlers also set a flag, and the library calls :func:`check` at safe points
(between simulation chunks, replays, logs, and before an output is renamed into
place): an interrupted run always stops, and never leaves an output.
"""

from __future__ import annotations

import signal
import sys

_requested = False


def check():
    """Raise KeyboardInterrupt if SIGINT or SIGTERM has arrived."""
    if _requested:
        raise KeyboardInterrupt


def requested():
    """True once SIGINT or SIGTERM has arrived."""
    return _requested


def _handler(signum, frame):
    global _requested
    _requested = True
    raise KeyboardInterrupt


def install():
    """Route SIGINT and SIGTERM through the flag (the command line calls this).

    Where the KeyboardInterrupt is swallowed (raised inside a finaliser or weakref
    callback), Python would print "Exception ignored ... Traceback"; the flag
    carries the interruption, so that report is silenced, and only that one.
    """
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    previous = sys.unraisablehook

    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and _requested:
            return
        previous(unraisable)

    sys.unraisablehook = hook
