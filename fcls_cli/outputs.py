"""The one output layer: every file the tool writes goes through here.

Before any work: :func:`plan` resolves and checks the outputs of one command (each a
regular file or absent, never a device node, directory or other special file, even
with ``--force``; a dangling symlink counts as existing; never an input; never two
outputs on one path; the directory exists and is writable; the temporary name fits
the file system's name limit).

Then a :class:`Transaction` writes each output to ``.NAME.PID.tmp`` beside it
(flushed and fsynced), and :meth:`Transaction.commit` puts them under their final
names all or nothing: without ``--force`` by a hard link that fails if the name
exists (a concurrent writer loses cleanly), with ``--force`` by a rename. A full disk
or an I/O error (also inside an HDF5 write) is one line, exit 1, with every target as
it was and no temporary file left. The command line defers the commits
(:func:`defer_commits`) until its summary is written to standard output and flushed:
a standard output that cannot be written leaves no output either. Temporary files of
dead processes (the same pattern, the PID not running) in an output directory are
removed by the next run that writes there, which says so on stderr.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import fnmatch
import os
import re
import shutil
import signal
import stat
from dataclasses import dataclass, field
from pathlib import Path

from fcls_cli import interrupt
from fcls_cli.errors import FclsError, UsageError

TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.(?:tmp|part|old)$")
_MAX_SHOWN = 200
# characters that would break a one-line message or drive the terminal: C0/C1 controls
# (newline, carriage return, escape, ...), DEL and the Unicode line/paragraph separators
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\u0085]")
_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


class OutputError(FclsError):
    """Writing an output failed (full disk, I/O error): exit status 1."""

    exit_code = 1


def _escape(match):
    c = match.group()
    return _ESCAPES.get(c) or (f"\\x{ord(c):02x}" if ord(c) < 0x100 else f"\\u{ord(c):04x}")


def escaped(text):
    """``text`` with control characters written as escapes (``\\n``, ``\\x1b``), so it
    is one line and cannot move the terminal's cursor."""
    return _CONTROL.sub(_escape, text)


def _cut(text, limit):
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def shown(value, limit=_MAX_SHOWN):
    """A file name (or any value) for a message: cut to ``limit`` characters, undecodable
    bytes as ``\\xNN``, and a name holding control characters (a newline, an escape)
    quoted with them escaped, so a message stays one line that no name can forge."""
    text = os.fsdecode(value) if isinstance(value, bytes) else str(value)
    text = text.encode("utf-8", "backslashreplace").decode("utf-8")
    if _CONTROL.search(text):
        text = "'" + escaped(text.replace("\\", "\\\\").replace("'", "\\'")) + "'"
    return _cut(text, limit)


def oneline(message, limit=400):
    """A whole message as one line (control characters escaped), cut to ``limit``."""
    text = str(message).encode("utf-8", "backslashreplace").decode("utf-8")
    return _cut(escaped(text), limit)


def _name_max(directory):
    try:
        return os.pathconf(directory, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def final_path(path):
    """Where an output is written: a symlink to an existing file is followed (the file is
    replaced, the link kept), anything else is the name itself."""
    path = Path(path)
    if os.path.islink(path) and os.path.exists(path):
        return Path(os.path.realpath(path))
    return path


def tmp_path(path):
    """The temporary name beside ``path``: ``.NAME.PID.tmp``."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _parent(path):
    return path.parent if str(path.parent) else Path(".")


def describe_mode(mode):
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a named pipe"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _os_reason(exc):
    return exc.strerror or type(exc).__name__


def _check_directory(parent, for_path):
    try:
        st = os.stat(parent)
    except FileNotFoundError:
        raise UsageError(f"{shown(for_path)}: output directory {shown(parent)} does not "
                         "exist") from None
    except OSError as exc:
        raise UsageError(f"{shown(for_path)}: output directory {shown(parent)}: "
                         f"{_os_reason(exc)}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise UsageError(f"{shown(for_path)}: {shown(parent)} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{shown(for_path)}: output directory {shown(parent)} is not "
                         "writable")


def _lstat(path, name):
    """``os.lstat(path)``, None where nothing is there; any other failure a one-line
    UsageError naming ``name``."""
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise UsageError(f"{shown(name)}: {_os_reason(exc)}") from None


def check_output(path, force):
    """Check one output file before any work; return it as a Path.

    Raises UsageError (exit 2, one line) for: a name ending in a separator, a missing
    or unwritable directory, an existing special file (device, directory, pipe,
    socket; even with ``force``), an existing name (a dangling symlink included)
    without ``force``, a name too long for its temporary file.
    """
    text = os.fspath(path)
    if not text:
        raise UsageError("an output name is empty")
    if text.endswith(("/", os.sep)) or Path(text).name in ("", ".", ".."):
        raise UsageError(f"{shown(text)}: names a directory; give a file name")
    path = Path(text)
    parent = _parent(path)
    lst = _lstat(path, path)
    if lst is not None:
        if stat.S_ISLNK(lst.st_mode):
            try:
                target = os.stat(path)
            except OSError:
                target = None  # dangling: exists as a name
            if target is not None and not stat.S_ISREG(target.st_mode):
                raise UsageError(f"{shown(path)}: is {describe_mode(target.st_mode)}, not a "
                                 "regular file; not overwritten")
            if target is not None:  # written through the link: check where it points
                parent = _parent(final_path(path))
        elif not stat.S_ISREG(lst.st_mode):
            raise UsageError(f"{shown(path)}: is {describe_mode(lst.st_mode)}, not a "
                             "regular file; not overwritten")
        if not force:
            raise UsageError(f"{shown(path)}: exists; use --force to overwrite")
    _check_directory(parent, path)
    check_name_length(final_path(path), parent)
    return path


def check_name_length(path, directory):
    """Refuse a name whose temporary name would not fit ``directory``'s name limit."""
    limit = _name_max(directory)
    if len(os.fsencode(tmp_path(path).name)) > limit:
        raise UsageError(f"{shown(path)}: the file name is too long (its temporary name "
                         f".NAME.PID.tmp must fit the file system's {limit} bytes)")


def check_output_dir(path, may_create=True):
    """Check a directory that outputs go into (existing, or absent with a writable parent);
    an empty name is refused (it is not the current directory)."""
    text = os.fspath(path)
    if not text:
        raise UsageError("an output directory name is empty")
    path = Path(text)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise UsageError(f"{shown(path)}: {_os_reason(exc)}") from None
    if st is None:
        if os.path.lexists(path):
            raise UsageError(f"{shown(path)}: is a dangling symlink, not a directory")
        if not may_create:
            raise UsageError(f"{shown(path)}: no such directory")
        _check_directory(_parent(Path(text.rstrip("/") or "/")), path)
        return path
    if not stat.S_ISDIR(st.st_mode):
        raise UsageError(f"{shown(path)}: exists and is not a directory")
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{shown(path)}: directory is not writable")
    return path


def check_pattern_free(directory, pattern, force, what, inputs=()):
    """Before work: the existing ``pattern`` files of ``directory`` an output may replace.

    For outputs whose names are known only after the work (the report's figures):
    without ``force`` any existing one is refused; with ``force`` each must be a regular
    file (or a symlink to one) and none may be an input (compared as :func:`plan` does).
    """
    if directory is None or not Path(directory).is_dir():
        return
    found = sorted(Path(directory).glob(pattern))
    if found and not force:
        raise UsageError(f"{shown(found[0])}: exists ({what}); use --force to overwrite")
    ins = expand_inputs(inputs)
    for path in found:
        check_output(path, True)
        for src in ins:
            if _same(src, path) or _key(src) == _key(path):
                raise UsageError(f"{shown(path)}: is also an input ({what} would replace "
                                 "it); not overwritten")


def check_not_in_pattern(paths, directory, pattern, what):
    """Before work: refuse an output named like one the command writes later into
    ``directory`` (``pattern``): the later one would take its place."""
    if directory is None:
        return
    for p in paths:
        if p and fnmatch.fnmatchcase(Path(p).name, pattern) and \
                _key(_parent(Path(p))) == _key(directory):
            raise UsageError(f"{shown(p)}: is named like {what} ({pattern}); give another "
                             "name")


def _key(path):
    return os.path.normcase(os.path.realpath(path))


def _same(a, b):
    if _key(a) == _key(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def expand_inputs(inputs, pattern="*.h5"):
    """Input paths, a directory standing for its ``pattern`` files."""
    out = []
    for p in inputs:
        if p is None or p == "":
            continue
        p = Path(p)
        if p.is_dir():
            with contextlib.suppress(OSError):
                out.extend(sorted(p.glob(pattern)))
        else:
            out.append(p)
    return out


@dataclass
class Plan:
    """The checked outputs of one command (see :func:`plan`)."""

    targets: list
    force: bool
    removed: list = field(default_factory=list)


def plan(outputs, inputs=(), force=False, dirs=(), may_create_dirs=True):
    """Check every output of one command before any work; return a :class:`Plan`.

    Parameters
    ----------
    outputs : iterable of path-like or None
        The output files (``None`` entries are ignored).
    inputs : iterable of path-like or None
        Every file the command reads (a directory: its ``*.h5``); no output may be one.
    force : bool
        ``--force``: existing regular files may be replaced.
    dirs : iterable of path-like or None
        Directories outputs go into (checked, and also compared with the inputs).
    """
    targets = []
    for d in dirs:
        if d is not None and os.fspath(d) == "":
            raise UsageError("an output directory name is empty")
        if d is not None:
            check_output_dir(d, may_create_dirs)
    for out in outputs:
        if out is None:  # an option not given (an empty name given is refused)
            continue
        path = check_output(out, force)
        for prev in targets:
            if _same(prev, path):
                raise UsageError(f"{shown(path)}: given as two outputs of one command "
                                 f"({shown(prev)})")
        targets.append(path)
    ins = expand_inputs(inputs)
    for path in targets:
        for src in ins:
            if os.path.lexists(path) and _same(src, path) or _key(src) == _key(path):
                raise UsageError(f"{shown(path)}: is also an input; not overwritten")
    result = Plan(targets, bool(force))
    seen = set()
    for path in targets:
        parent = _key(_parent(path))
        if parent not in seen:
            seen.add(parent)
            result.removed += remove_stale(_parent(path), keep=ins)
    for d in dirs:
        if d is not None and Path(d).is_dir() and _key(d) not in seen:
            seen.add(_key(d))
            result.removed += remove_stale(Path(d), keep=ins)
    session = _SESSION.get()
    if session is not None:
        session.removed += result.removed
        session.inputs += [p for p in ins if p not in session.inputs]
    return result


def _pid_alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    except OSError:
        return True
    return True


def remove_stale(directory, keep=()):
    """Remove ``.NAME.PID.tmp`` / ``.part`` files of dead processes in ``directory``.

    Only regular files of this user are touched, and never one of ``keep`` (the
    command's inputs: a file named like a stale temporary file may be what the user
    asked to read). Returns the paths removed.
    """
    kept = set()
    for src in keep:
        with contextlib.suppress(OSError):
            st = os.stat(src)
            kept.add((st.st_dev, st.st_ino))
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        m = TMP_RE.match(entry.name)
        if not m:
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid():
            continue
        if (st.st_dev, st.st_ino) in kept:
            continue
        pid = int(m.group("pid"))
        if pid <= 0 or _pid_alive(pid):
            continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


class Session:
    """What one command's outputs did that the user should hear (stale files removed)."""

    def __init__(self, note=None):
        self.note = note
        self.removed = []
        self.inputs = []  # every input of the command's plans: no commit may replace one

    def messages(self):
        """One line per stale temporary file removed."""
        return [f"removed the stale temporary file {shown(p)} (its process has ended)"
                for p in self.removed]


_SESSION: contextvars.ContextVar[Session | None] = contextvars.ContextVar(
    "fcls_output_session", default=None)
_FORCE: contextvars.ContextVar[bool | None] = contextvars.ContextVar(
    "fcls_output_force", default=None)


@contextlib.contextmanager
def session(force=None, note=None):
    """One command's output session: ``force`` as given on its command line.

    Within it every commit is exclusive (a hard link) unless ``force``; on success the
    removed stale files are reported through ``note``.
    """
    s = Session(note)
    token = _SESSION.set(s)
    ftoken = _FORCE.set(force)
    try:
        yield s
    finally:
        _SESSION.reset(token)
        _FORCE.reset(ftoken)
    if note is not None:
        for line in s.messages():
            note(line)


class _GuardedFile:
    """A binary file for h5py that never lets an OSError (or a closed file's ValueError)
    into HDF5.

    The first failing write (full disk, I/O error) is remembered; from then on writes
    are accepted and dropped, so the HDF5 library finishes and closes normally (an
    exception inside its callbacks ends in "Exception ignored" reports and can crash
    it). :meth:`raise_if_failed` raises the remembered error afterwards.
    """

    def __init__(self, fh):
        self._fh = fh
        self.error = None
        self._pos = 0
        self._size = 0

    def _fail(self, exc):
        """Remember the first failure as an OSError (a closed file's ValueError too:
        the file was closed under HDF5, by an interruption)."""
        if not isinstance(exc, OSError):
            exc = OSError(errno.EBADF, f"the file was closed ({exc})")
        self.error = exc

    def write(self, data):
        n = len(memoryview(data).cast("B"))
        if self.error is None:
            try:
                self._fh.seek(self._pos)
                self._fh.write(data)
            except (OSError, ValueError) as exc:  # ValueError: closed (interrupted)
                self._fail(exc)
        self._pos += n
        self._size = max(self._size, self._pos)
        return n

    def read(self, n=-1):
        if self.error is not None:
            size = max(0, (self._size - self._pos) if n < 0 else min(n, self._size - self._pos))
            self._pos += size
            return b"\0" * size
        try:
            self._fh.seek(self._pos)
            data = self._fh.read(n)
        except (OSError, ValueError) as exc:  # ValueError: closed (interrupted)
            self._fail(exc)
            return b""
        self._pos += len(data)
        return data

    def readinto(self, buf):
        data = self.read(len(memoryview(buf).cast("B")))
        memoryview(buf).cast("B")[:len(data)] = data
        return len(data)

    def seek(self, offset, whence=0):
        if whence == 0:
            self._pos = offset
        elif whence == 1:
            self._pos += offset
        else:
            self._pos = self._size + offset
        return self._pos

    def tell(self):
        return self._pos

    def truncate(self, size=None):
        size = self._pos if size is None else size
        if self.error is None:
            try:
                self._fh.truncate(size)
            except (OSError, ValueError) as exc:  # ValueError: closed (interrupted)
                self._fail(exc)
        self._size = size
        return size

    def flush(self):
        if self.error is None:
            try:
                self._fh.flush()
            except (OSError, ValueError) as exc:  # ValueError: closed (interrupted)
                self._fail(exc)

    def seekable(self):
        return True

    def readable(self):
        return True

    def writable(self):
        return True

    @property
    def closed(self):
        return self._fh.closed


def _fsync_dir(directory):
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _commit_one(tmp, path, exclusive):
    """Put ``tmp`` under ``path``; return True if ``path`` is a new name we made."""
    if exclusive:
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise UsageError(f"{shown(path)}: was created meanwhile (by another process?); "
                             "not overwritten (use --force to overwrite)") from None
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EMLINK, errno.EXDEV,
                                 errno.ENOSYS, errno.EACCES):
                raise
            # no hard links here: an exclusive placeholder, then the rename over it
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                raise UsageError(f"{shown(path)}: was created meanwhile (by another "
                                 "process?); not overwritten (use --force to overwrite)"
                                 ) from None
            os.close(fd)
            try:
                os.replace(tmp, path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(path)  # the placeholder is ours
                raise
            return True
        os.unlink(tmp)
        return True
    with contextlib.suppress(FileNotFoundError):
        st = os.lstat(path)
        if not (stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode)):
            raise UsageError(f"{shown(path)}: is {describe_mode(st.st_mode)}, not a regular "
                             "file; not overwritten")
    os.replace(tmp, path)
    return False


def backup_path(path):
    """Where an output being replaced is kept until its command's commit is complete:
    ``.NAME.PID.old``."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.old")


def _backup(path):
    """Keep the file at ``path`` under :func:`backup_path` (a hard link: no copy, and
    ``path`` stays in place); return the backup's path."""
    bak = backup_path(path)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(bak)  # left by an earlier process of the same PID
    try:
        os.link(path, bak, follow_symlinks=False)
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EMLINK, errno.EXDEV,
                             errno.ENOSYS, errno.EACCES):
            raise
        if os.path.islink(path):  # no hard links here: a copy
            os.symlink(os.readlink(path), bak)
        else:
            shutil.copy2(path, bak)
    return bak


@contextlib.contextmanager
def _signals_held():
    """The interrupting signals (:data:`fcls_cli.interrupt.SIGNALS`) held back (delivered
    on leaving): a rollback is not cut short."""
    sigs = set(interrupt.SIGNALS)
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, OSError, ValueError):
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _placed(tmp, path):
    """Whether ``tmp`` has been put under ``path`` (a rename or a hard link done)."""
    if not os.path.lexists(tmp):
        return True
    try:
        return os.path.samefile(tmp, path)
    except OSError:
        return False


class Transaction:
    """Stage outputs in temporary files, then commit them all or nothing.

    Use as a context manager: on leaving without :meth:`commit` (an exception, an
    interruption) every temporary file is removed and no target is touched.

    Parameters
    ----------
    force : bool or None
        ``--force``. ``None``: the enclosing :func:`session`'s; outside one, a target
        that exists at commit time is replaced and an absent one created exclusively.
    """

    def __init__(self, force=None, deferrable=True):
        self.force = _FORCE.get() if force is None else force
        self.staged = []  # (tmp, target)
        self._names = {}  # tmp -> the name as given (for messages)
        self.created_dirs = []  # planned output directories this transaction made
        self._committed = False
        self._session = _SESSION.get()  # its inputs are checked again at a deferred commit
        self._deferrable = deferrable
        self._deferred = False  # handed to the enclosing defer_commits(): it commits

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.discard()
        return False

    def discard(self):
        """Remove every staged temporary file, and before a commit every directory
        :meth:`make_dir` created (where it is empty). A commit deferred to the enclosing
        :func:`defer_commits` is left to it."""
        if self._deferred:
            return
        while self.staged:
            tmp, _ = self.staged.pop()
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if not self._committed:
            while self.created_dirs:
                with contextlib.suppress(OSError):
                    os.rmdir(self.created_dirs.pop())

    def make_dir(self, path):
        """Create a planned output directory (absent, its parent checked by :func:`plan`)
        for the files staged into it; it is removed again unless the commit completes."""
        path = Path(path)
        if path.is_dir():
            return path
        self.created_dirs.append(path)  # before it exists, as stage() does with its files
        try:
            os.mkdir(path)
        except FileExistsError:
            self.created_dirs.remove(path)
            if not path.is_dir():
                raise UsageError(f"{shown(path)}: exists and is not a directory") from None
            return path
        except OSError as exc:
            self.created_dirs.remove(path)
            raise OutputError(f"{shown(path)}: cannot create the directory "
                              f"({_os_reason(exc)})") from None
        return path

    def made_dir(self, path):
        """Count a directory the caller created for this transaction's files as one of
        :meth:`make_dir`'s: removed again (where empty) unless the commit completes."""
        self.created_dirs.append(Path(path))

    def stage(self, path, write):
        """Write one output: ``write(fileobj)`` fills a binary file; return the temp path.

        ``write`` may be handed a guarded file (see :func:`guarded`); a full disk or an
        I/O error raises :class:`OutputError` naming ``path``.
        """
        shown_as = Path(path)
        path = final_path(path)
        tmp = tmp_path(path)
        # staged before the file exists: an interruption that lands just after os.open
        # (the moment a watcher sees the file appear) still has it removed by discard()
        self.staged.append((tmp, path))
        self._names[tmp] = shown_as
        try:
            try:
                fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:  # left by an earlier process of the same PID
                os.unlink(tmp)
                fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
        except OSError as exc:
            self.staged.remove((tmp, path))
            raise OutputError(f"{shown(shown_as)}: cannot write ({_os_reason(exc)})") from None
        try:
            with os.fdopen(fd, "w+b") as fh:
                write(fh)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise OutputError(f"{shown(shown_as)}: cannot write ({_os_reason(exc)}); "
                              "nothing written") from None
        return tmp

    def stage_bytes(self, path, data):
        """Stage ``data`` (bytes or text, UTF-8) for ``path``.

        Text from a damaged log can hold undecodable bytes (as lone surrogates, the way
        Python reads them); they are written as "?", not an internal error.
        """
        if isinstance(data, str):
            data = data.encode("utf-8", "replace")

        def write(fh):
            view = memoryview(data)
            for i in range(0, len(view), 1 << 20):
                fh.write(view[i:i + (1 << 20)])

        return self.stage(path, write)

    def _exclusive(self, path):
        return not os.path.lexists(path) if self.force is None else not self.force

    def check(self):
        """Check every staged target before the first is put in place: a regular file or
        absent (absent unless ``--force``), no two on one path, none an input of the
        command (its session's plans). Outputs named only after the work (the report's
        figures) are checked here at the latest."""
        session = self._session if self._session is not None else _SESSION.get()
        ins = session.inputs if session is not None else []
        seen = []
        for tmp, path in self.staged:
            name = self._names.get(tmp, path)
            lst = _lstat(path, name)
            if lst is not None:
                if not (stat.S_ISREG(lst.st_mode) or stat.S_ISLNK(lst.st_mode)):
                    raise UsageError(f"{shown(name)}: is {describe_mode(lst.st_mode)}, not a "
                                     "regular file; not overwritten")
                if self._exclusive(path):
                    raise UsageError(f"{shown(name)}: exists (was created meanwhile?); not "
                                     "overwritten (use --force to overwrite)")
            for src in ins:
                if _key(src) == _key(path) or _key(src) == _key(name) or (
                        lst is not None and _same(src, path)):
                    raise UsageError(f"{shown(name)}: is also an input; not overwritten")
            for prev in seen:
                if _key(prev) == _key(path):
                    raise UsageError(f"{shown(name)}: given as two outputs of one command")
            seen.append(path)

    def commit(self):
        """Put every staged file under its final name, all or nothing.

        Every target is checked first (:meth:`check`). A target that is replaced is kept
        as ``.NAME.PID.old`` (a hard link) until the last rename is done; an error or an
        interruption before then puts back every file this commit replaced and removes
        every name it created. One that lands after the last rename leaves the outputs
        in place (the commit is complete) and is raised.

        Inside :func:`defer_commits` (the command line, while its summary is printed) the
        targets are checked and the files stay staged: the commit is done (checked
        again) by :meth:`DeferredCommits.commit`, or the files are removed.
        """
        interrupt.check()
        self.check()
        deferred = _DEFERRED.get()
        if deferred is not None and self._deferrable:
            self._deferred = True
            deferred.transactions.append(self)
            return
        self._place()

    def _place(self):
        steps = []  # [tmp, path, backup or None, placed]
        current = None
        try:
            for tmp, path in self.staged:
                current = self._names.get(tmp, path)
                exclusive = self._exclusive(path)
                step = [tmp, path, None, False]
                steps.append(step)
                if not exclusive and os.path.lexists(path):
                    step[2] = _backup(path)
                _commit_one(tmp, path, exclusive)
                step[3] = True
        except BaseException as exc:
            if steps and not steps[-1][3]:
                steps[-1][3] = _placed(steps[-1][0], steps[-1][1])
            if len(steps) == len(self.staged) and all(st[3] for st in steps):
                self._committed = True
                self._finish(steps)  # the last rename was done: complete
                raise
            with _signals_held():
                self._rollback(steps)
            if isinstance(exc, OSError):
                raise OutputError(f"{shown(current)}: cannot write "
                                  f"({_os_reason(exc)}); nothing written") from None
            raise
        self._committed = True
        self._finish(steps)

    def _finish(self, steps):
        with _signals_held():
            for _, _, bak, _ in steps:
                if bak is not None:
                    with contextlib.suppress(OSError):
                        os.unlink(bak)
            for parent in {_parent(p) for _, p in self.staged}:
                _fsync_dir(parent)
            self.staged = []

    def _rollback(self, steps):
        """Undo the renames of ``steps``: replaced files back, created names removed."""
        for _tmp, path, bak, placed in reversed(steps):
            with contextlib.suppress(OSError):
                if placed and bak is not None:
                    os.replace(bak, path)
                elif placed:
                    os.unlink(path)
                elif bak is not None:
                    os.unlink(bak)
        for parent in {_parent(p) for _, p in self.staged}:
            _fsync_dir(parent)


class DeferredCommits:
    """The commits of one command held back until its summary is out (see
    :func:`defer_commits`)."""

    def __init__(self):
        self.transactions = []

    def commit(self):
        """Put every deferred transaction's files in place, in the order they were
        committed (each all or nothing, its targets checked again first)."""
        while self.transactions:
            tx = self.transactions[0]
            interrupt.check()
            tx.check()
            tx._place()
            self.transactions.pop(0)

    def discard(self):
        """Remove the staged files (and created directories) of every transaction not
        committed; no target is touched."""
        with _signals_held():
            while self.transactions:
                tx = self.transactions.pop()
                tx._deferred = False
                tx.discard()


_DEFERRED: contextvars.ContextVar[DeferredCommits | None] = contextvars.ContextVar(
    "fcls_deferred_commits", default=None)


@contextlib.contextmanager
def defer_commits():
    """A block whose :meth:`Transaction.commit` calls only check and keep the staged
    files; the caller commits them with the :class:`DeferredCommits` yielded (the
    command line: after its summary is written and flushed, so a standard output that
    cannot be written leaves no output). Whatever is not committed when the block ends
    (an error, an interruption) is removed, and every target is as it was."""
    deferred = DeferredCommits()
    token = _DEFERRED.set(deferred)
    try:
        yield deferred
    finally:
        _DEFERRED.reset(token)
        deferred.discard()


def guarded(fh):
    """A :class:`_GuardedFile` over ``fh`` (for h5py)."""
    return _GuardedFile(fh)


def write_files(files, force=None, dirs=(), deferrable=True):
    """Write ``{path: text or bytes}`` all or nothing (see :class:`Transaction`);
    ``dirs``: planned output directories, created for the files and removed again
    where the writing fails. ``deferrable=False``: committed at once, also inside
    :func:`defer_commits` (a file the command itself needs in place, as a sweep's
    spec.json)."""
    with Transaction(force, deferrable) as tx:
        for d in dirs:
            tx.make_dir(d)
        for path, content in files.items():
            tx.stage_bytes(path, content)
        tx.commit()
