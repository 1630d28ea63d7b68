"""The ``fcls`` program's entry point, light enough to take a signal from the start.

Importing the command line (click, numpy, h5py, numba) takes most of a second; a Ctrl-C
then raised KeyboardInterrupt inside an import (a traceback), and a SIGTERM or SIGHUP
ended the process by the signal (status 143, 129). Here the interrupting signals are
routed before anything heavy is imported: until the command installs its own handlers
(:func:`fcls_cli.interrupt.install`), a signal ends the process with "Aborted!" and
status 1, as an interrupted command does; nothing has been written yet. SIGHUP and
SIGQUIT stay ignored where the process started with them ignored (``nohup``).
"""

import os
import signal

_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
_KEEP_IGNORED = ("SIGHUP", "SIGQUIT")


def _early(signum, frame):
    try:
        os.write(2, b"Aborted!\n")
    except OSError:  # a closed or full stderr: end all the same
        pass
    os._exit(1)


def route_signals():
    """Route the interrupting signals to the early handler (see the module's text)."""
    for name in _SIGNALS:
        sig = getattr(signal, name, None)
        if sig is None:
            continue
        if name in _KEEP_IGNORED and signal.getsignal(sig) == signal.SIG_IGN:
            continue
        signal.signal(sig, _early)


def entry():
    """The ``fcls`` program: signals routed, then :func:`fcls_cli.cli.entry`."""
    route_signals()
    from fcls_cli.cli import entry as run

    run()
