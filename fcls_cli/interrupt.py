"""Interruption that cannot be lost.

A signal handler's exception can be swallowed when it fires inside a finaliser or
a weakref callback (Python prints "Exception ignored" and carries on). So the
handlers also set a flag, and the library calls :func:`check` at safe points
(between simulation chunks, replays, logs, and before an output is renamed into
place): an interrupted run always stops, and never leaves an output.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys

_requested = False
_deferred = 0  # > 0 inside deferred(): a signal only sets the flag
# Signals that interrupt a command cleanly (exit 1, "Aborted!", no output, no temporary
# file): Ctrl-C, kill, a closed terminal (SIGHUP) and Ctrl-\ (SIGQUIT, which would
# otherwise end the process at once and leave its temporary file behind).
SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
                if hasattr(signal, name))
# Of these, the ones left ignored where the process starts with them ignored (``nohup``
# ignores SIGHUP; a shell ignores SIGQUIT for a background job).
_KEEP_IGNORED = {getattr(signal, name) for name in ("SIGHUP", "SIGQUIT") if hasattr(signal, name)}


def check():
    """Raise KeyboardInterrupt if one of :data:`SIGNALS` has arrived."""
    if _requested:
        raise KeyboardInterrupt


def requested():
    """True once one of :data:`SIGNALS` has arrived."""
    return _requested


def _handler(signum, frame):
    global _requested
    _requested = True
    if _deferred:  # inside HDF5's callbacks: raised at the end of deferred()
        return
    raise KeyboardInterrupt


@contextlib.contextmanager
def deferred():
    """A block in which a signal is only recorded, and raised when the block ends.

    HDF5 calls back into the Python file object it writes to; a KeyboardInterrupt raised
    in such a callback corrupts the library's state (tracebacks, then a segmentation
    fault). So every HDF5 write runs deferred; the interruption follows right after it.
    """
    global _deferred
    _deferred += 1
    try:
        yield
    finally:
        _deferred -= 1
    if not _deferred:
        check()


def install():
    """Route :data:`SIGNALS` (SIGINT, SIGTERM, SIGHUP, SIGQUIT) through the flag (the
    command line calls this); SIGHUP and SIGQUIT stay ignored where they were (``nohup``).

    Where the KeyboardInterrupt is swallowed (raised inside a finaliser or weakref
    callback), Python would print "Exception ignored ... Traceback"; the flag
    carries the interruption, so that report is silenced, and only that one.
    """
    for sig in SIGNALS:
        if sig in _KEEP_IGNORED and signal.getsignal(sig) == signal.SIG_IGN:
            continue
        signal.signal(sig, _handler)
    previous = sys.unraisablehook

    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and _requested:
            return
        previous(unraisable)

    sys.unraisablehook = hook


def hold(status=0):
    """After the command has ended with ``status``: an interrupting signal (:data:`SIGNALS`)
    now ends the process at once with that status. The outputs are complete, so there is
    nothing to undo; kept as the handler above, the signal would raise inside Python's
    exit (a traceback), and ignored, Ctrl-C could not cut a slow exit short (a Dask
    cluster closing). A signal ignored at the start (``nohup``) stays ignored.

    Python restores the default action of a signal with a Python handler during its
    shutdown (3.11: after the ``atexit`` work, before the modules are torn down); before
    this, a SIGTERM or SIGHUP in that shutdown ended the process by the signal (status
    143, 129). :func:`end` keeps the process out of that window.
    """
    code = status if isinstance(status, int) else (0 if status is None else 1)

    def finish(signum, frame):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a full or closed stream: exit all the same
                pass
        os._exit(code)

    for sig in SIGNALS:
        try:
            if signal.getsignal(sig) == signal.SIG_IGN:
                continue
            signal.signal(sig, finish)
        except (OSError, ValueError):  # not the main thread
            pass


def end(status=0):
    """End the process now with the command's ``status``, under :func:`hold`'s handler.

    Python's own exit joins the threads, runs the ``atexit`` work, then restores the
    default signal actions and tears the modules down (0.7 to 0.9 s after a ``report``
    here): a SIGTERM in that last part ended the process by the signal, status 143,
    with its outputs whole (24 of 24 tries, 5 to 300 ms after the output appeared). So
    the threads are joined and the ``atexit`` work run here, the streams flushed, and the
    process ends with ``os._exit``: nothing is left to tear down (every output is
    committed and closed by now). A text status (``sys.exit("...")``) is printed to
    stderr and ends with 1, as Python does.
    """
    import atexit
    import threading

    if isinstance(status, str):
        with contextlib.suppress(Exception):
            print(status, file=sys.stderr)
    code = status if isinstance(status, int) else (0 if status is None else 1)
    hold(code)
    for t in threading.enumerate():  # Python waits for non-daemon threads: so do we
        if t is not threading.main_thread() and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a full or closed stream: exit all the same
            stream.flush()
    os._exit(code)
