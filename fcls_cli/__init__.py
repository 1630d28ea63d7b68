"""fcls: friction compensation analysis for the Fokker Control Loading System stick."""

import hashlib
import os
import re
import shutil
import stat
import sys
import tempfile
from pathlib import Path

__version__ = "0.1.0"


CACHE_NOTE = None  # why the compile cache is not where it would be (shown with -v)
CACHE_KEEP_DAYS = 30  # a digest's compile cache unused this long is removed (another source's)


def _source_digest():
    h = hashlib.sha256(__version__.encode())
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        h.update(path.relative_to(Path(__file__).parent).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _numba_cache_dir():
    """A numba cache directory keyed by the package's source.

    numba invalidates a cached function only when its *own* file changes, but the
    compiled loop inlines functions from other modules; keying the whole cache on a
    digest of every source file makes a stale kernel impossible.
    """
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fcls"
    return str(base / f"numba-{_source_digest()}")


def _writable_dir(path):
    """Whether ``path`` is (or can be made) a directory this process can write in."""
    try:
        os.makedirs(path, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".probe-")
        os.close(fd)
        os.unlink(probe)
        return True
    except (OSError, ValueError):
        return False


def _private_dir(path):
    """``path`` as a directory of this user only (mode 0700, not a symlink), or None:
    a compile cache is loaded as code, so a directory others can write is not used."""
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o022:
        return None
    return path if _writable_dir(path) else None


def choose_cache_dir(preferred):
    """``preferred`` if it is writable, else a private directory under the system's
    temporary directory (the same digest-keyed name), else a fresh temporary directory
    (nothing cached across runs); sets :data:`CACHE_NOTE` when it falls back.

    Without a writable cache directory numba refuses to compile a ``cache=True``
    function at all ("cannot cache function ...: no locator available"), so an
    unwritable ``$HOME`` (a service account, a read-only home) must not be where it
    looks."""
    global CACHE_NOTE
    if _writable_dir(preferred):
        return preferred
    fallback = os.path.join(tempfile.gettempdir(), f"fcls-{os.geteuid()}",
                            os.path.basename(preferred.rstrip("/")) or "numba")
    chosen = _private_dir(fallback)
    if chosen is None:
        try:
            chosen = tempfile.mkdtemp(prefix="fcls-numba-")
        except OSError:
            chosen = preferred  # nothing writable at all: numba's own in-tree locator
    CACHE_NOTE = f"the compile cache {preferred} is not writable; using {chosen}"
    return chosen


def prune_stale_caches(current, days=CACHE_KEEP_DAYS, now=None):
    """Remove the other sources' compile caches beside ``current`` unused for ``days``.

    Each source digest (each install, each edit of a checkout) has its own
    ``numba-<digest>`` directory, and nothing else would ever remove the old ones.
    ``current`` is touched, so a cache in use stays; only directories named
    ``numba-`` and 16 hexadecimal digits, not symbolic links, are candidates; a cache
    is rebuilt on demand, so removing one costs a compile. Returns the removed paths.
    """
    import time

    now = time.time() if now is None else now
    current = Path(current)
    try:
        os.utime(current)
        entries = list(os.scandir(current.parent))
    except OSError:
        return []
    removed = []
    for entry in entries:
        if entry.path == str(current) or not re.fullmatch(r"numba-[0-9a-f]{16}", entry.name):
            continue
        try:
            if not entry.is_dir(follow_symlinks=False):
                continue
            if now - entry.stat(follow_symlinks=False).st_mtime < days * 86400.0:
                continue
        except OSError:
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        removed.append(entry.path)
    return removed


_DEFAULT_CACHE = "FCLS_NUMBA_CACHE_DIR" not in os.environ
if _DEFAULT_CACHE:
    os.environ["FCLS_NUMBA_CACHE_DIR"] = _numba_cache_dir()
os.environ["NUMBA_CACHE_DIR"] = choose_cache_dir(os.environ["FCLS_NUMBA_CACHE_DIR"])
if _DEFAULT_CACHE and os.environ["NUMBA_CACHE_DIR"] == os.environ["FCLS_NUMBA_CACHE_DIR"]:
    prune_stale_caches(os.environ["NUMBA_CACHE_DIR"])  # the default place only
if "numba" in sys.modules:  # numba imported first: set its live configuration too
    sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
