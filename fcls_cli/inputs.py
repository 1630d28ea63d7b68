"""Input files, checked before they are read: a regular file, readable, of bounded size.

A device (``/dev/zero``), a named pipe (a reader would wait for a writer forever), a
socket or a directory is refused with a one-line message saying which it is; a file
that cannot be opened says why (``Permission denied``). Text inputs (TOML: ``--config``,
``--params``, ``--mapping``, a sweep spec) are read up to :data:`MAX_TEXT_BYTES`; a
larger one is refused rather than read whole. The error class is the caller's: a TOML
file counts as an option (exit 2), a log or an export as data (exit 1).
"""

from __future__ import annotations

import os
import stat

from fcls_cli.errors import DataError
from fcls_cli.outputs import describe_mode, shown

MAX_TEXT_BYTES = 16 << 20  # 16 MiB: a configuration is a few kB, a mapping less
_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | \
    getattr(os, "O_CLOEXEC", 0)


def _reason(exc):
    return exc.strerror or type(exc).__name__


def check_file(path, error=DataError, directory="is a directory, not a file"):
    """Refuse ``path`` unless it is an existing regular file that can be opened for
    reading (opened without blocking, so a FIFO cannot hang it); return its stat."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{shown(path)}: no such file") from None
    except OSError as exc:
        raise error(f"{shown(path)}: cannot read ({_reason(exc)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{shown(path)}: {directory}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{shown(path)}: is {describe_mode(st.st_mode)}, not a regular file")
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as exc:
        raise error(f"{shown(path)}: cannot read ({_reason(exc)})") from None
    os.close(fd)
    return st


def read_bytes(path, error=DataError, limit=MAX_TEXT_BYTES, what="file"):
    """The bytes of a regular file of at most ``limit`` bytes (see :func:`check_file`)."""
    check_file(path, error)
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as exc:
        raise error(f"{shown(path)}: cannot read ({_reason(exc)})") from None
    try:
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):  # replaced meanwhile
                raise error(f"{shown(path)}: not a regular file")
            data = fh.read(limit + 1)
    except OSError as exc:
        raise error(f"{shown(path)}: cannot read ({_reason(exc)})") from None
    if len(data) > limit:
        raise error(f"{shown(path)}: larger than {limit >> 20} MB; too large for a {what}")
    return data
