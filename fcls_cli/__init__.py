"""fcls: friction compensation analysis for the Fokker Control Loading System stick."""

import hashlib
import os
import sys
from pathlib import Path

__version__ = "0.1.0"


def _numba_cache_dir():
    """A numba cache directory keyed by the package's source.

    numba invalidates a cached function only when its *own* file changes, but the
    compiled loop inlines functions from other modules; keying the whole cache on a
    digest of every source file makes a stale kernel impossible.
    """
    h = hashlib.sha256(__version__.encode())
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        h.update(path.relative_to(Path(__file__).parent).as_posix().encode())
        h.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fcls"
    return str(base / f"numba-{h.hexdigest()[:16]}")


if "FCLS_NUMBA_CACHE_DIR" not in os.environ:
    os.environ["FCLS_NUMBA_CACHE_DIR"] = _numba_cache_dir()
os.environ["NUMBA_CACHE_DIR"] = os.environ["FCLS_NUMBA_CACHE_DIR"]
if "numba" in sys.modules:  # numba imported first: set its live configuration too
    sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
