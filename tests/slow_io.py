"""Run ``fcls`` with its temporary-file writes or its final renames slowed (test-only).

``python tests/slow_io.py ARGS...`` is ``fcls ARGS...`` with, from the environment:

- ``FCLS_TEST_WRITE_DELAY=S``: every write of a temporary output (``.NAME.PID.tmp``,
  through ``Path.write_text``/``write_bytes`` or an ``h5py.File`` opened for writing)
  pauses S seconds half-way (text: after the first half is on disk; HDF5: before the file
  is closed, so it is not yet a valid file), first creating ``DIR/writing`` when
  ``FCLS_TEST_WRITE_MARK=DIR`` is set, so that a test can signal inside the pause.
  Outputs whose write is too short to be signalled reliably (the report's HTML,
  identify's TOML) stay on disk, half-written, long enough for a test to signal.
- ``FCLS_TEST_RENAME_DELAY=S`` with ``FCLS_TEST_RENAME_MARK=DIR``: every rename onto a
  final name (a target not starting with ".") first creates ``DIR/renaming`` and pauses
  S seconds, then renames (``FCLS_TEST_RENAME_AFTER=1``: renames first, then creates the
  mark and pauses, so a signal lands just after the first final rename).

Nothing of ``fcls_cli`` is changed: the hooks wrap ``os.replace``, ``pathlib.Path`` and
``h5py.File`` in this process only, so only the timing differs from a plain run.
"""

import os
import pathlib
import sys
import time

WRITE_DELAY = float(os.environ.get("FCLS_TEST_WRITE_DELAY", "0"))
WRITE_MARK = os.environ.get("FCLS_TEST_WRITE_MARK")
RENAME_DELAY = float(os.environ.get("FCLS_TEST_RENAME_DELAY", "0"))
RENAME_MARK = os.environ.get("FCLS_TEST_RENAME_MARK")
RENAME_AFTER = os.environ.get("FCLS_TEST_RENAME_AFTER") == "1"


def _is_temp(path):
    name = os.path.basename(os.fspath(path))
    return name.startswith(".") and name.endswith(".tmp")


def _pause_writing():
    if WRITE_MARK:
        pathlib.Path(WRITE_MARK, "writing").touch()
    time.sleep(WRITE_DELAY)


def install():
    if WRITE_DELAY > 0:
        import h5py

        write_text, write_bytes = pathlib.Path.write_text, pathlib.Path.write_bytes

        def slow_write(self, data, *args, original=None, **kwargs):
            if not _is_temp(self):
                return original(self, data, *args, **kwargs)
            half = len(data) // 2
            original(self, data[:half], *args, **kwargs)
            _pause_writing()
            return original(self, data, *args, **kwargs)

        pathlib.Path.write_text = lambda self, data, *a, **k: slow_write(
            self, data, *a, original=write_text, **k)
        pathlib.Path.write_bytes = lambda self, data, *a, **k: slow_write(
            self, data, *a, original=write_bytes, **k)

        exit_ = h5py.File.__exit__

        def slow_exit(self, *exc):
            if exc[0] is None and self.mode == "r+" and _is_temp(self.filename):
                try:
                    _pause_writing()
                except BaseException as err:  # the signal: close as the with-block would
                    exit_(self, type(err), err, err.__traceback__)
                    raise
            return exit_(self, *exc)

        h5py.File.__exit__ = slow_exit

    if RENAME_DELAY > 0 and RENAME_MARK:
        replace = os.replace

        def slow_replace(src, dst, *args, **kwargs):
            final = not os.path.basename(os.fspath(dst)).startswith(".")
            if final and not RENAME_AFTER:
                pathlib.Path(RENAME_MARK, "renaming").touch()
                time.sleep(RENAME_DELAY)
            out = replace(src, dst, *args, **kwargs)
            if final and RENAME_AFTER:
                pathlib.Path(RENAME_MARK, "renaming").touch()
                time.sleep(RENAME_DELAY)
            return out

        os.replace = slow_replace
    _install_output_layer()


def _install_output_layer():
    """The same pauses in :mod:`fcls_cli.outputs` (every output is staged by
    ``Transaction.stage`` and put in place by ``_commit_one``: a hard link or a rename)."""
    from fcls_cli import outputs

    if WRITE_DELAY > 0:
        stage = outputs.Transaction.stage

        def slow_stage(self, path, write):
            def paused(fh):
                write(fh)
                fh.flush()
                _pause_writing()  # the temporary file is on disk, the target untouched

            return stage(self, path, paused)

        outputs.Transaction.stage = slow_stage
    if RENAME_DELAY > 0 and RENAME_MARK:
        commit_one = outputs._commit_one

        def slow_commit_one(tmp, path, exclusive):
            if not RENAME_AFTER:
                pathlib.Path(RENAME_MARK, "renaming").touch()
                time.sleep(RENAME_DELAY)
            out = commit_one(tmp, path, exclusive)
            if RENAME_AFTER:
                pathlib.Path(RENAME_MARK, "renaming").touch()
                time.sleep(RENAME_DELAY)
            return out

        outputs._commit_one = slow_commit_one


if __name__ == "__main__":
    sys.path.pop(0)  # this directory, not the package's
    install()
    from fcls_cli.cli import main

    main(args=sys.argv[1:], prog_name="fcls")
