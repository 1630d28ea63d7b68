"""Interruption that cannot be lost.

A signal handler's exception can be swallowed when it fires inside a finaliser or
a weakref callback (Python prints "Exception ignored" and carries on). So the
handlers also set a flag, and the library calls :func:`check` at safe points
(between simulation chunks, replays, logs, and before an output is renamed into
place): an interrupted run always stops, and never leaves an output.
"""

from __future__ import annotations

import signal

_requested = False


def check():
    """Raise KeyboardInterrupt if SIGINT or SIGTERM has arrived."""
    if _requested:
        raise KeyboardInterrupt


def _handler(signum, frame):
    global _requested
    _requested = True
    raise KeyboardInterrupt


def install():
    """Route SIGINT and SIGTERM through the flag (the command line calls this)."""
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
