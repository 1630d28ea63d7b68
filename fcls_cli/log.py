"""The HDF5 log (spec ``log-format.md``): writer and validating reader.

The only module that knows HDF5. Every write goes to a temporary file in the
target directory that is renamed into place when complete, so an interrupted
run never leaves a truncated log under the final name.
"""

from __future__ import annotations

import copy
import datetime as _dt
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from fcls_cli import interrupt, outputs
from fcls_cli.errors import DataError, UsageError

FORMAT = "fcls-log"
FORMAT_VERSION = 1
SOURCES = ("simulation", "rig", "replay")

# Known signal names and their units (spec log-format.md).
SIGNAL_UNITS = {
    "t": "s", "v_ref": "rad/s", "x_m": "rad", "v_m": "rad/s", "u": "V", "u_fb": "V",
    "u_comp": "V", "x_ref": "rad", "a_ref": "rad/s^2", "force": "N", "x": "rad",
    "v": "rad/s", "z": "rad", "friction": "N m",
}
# Units any other dataset may carry.
KNOWN_UNITS = {"s", "rad", "rad/s", "rad/s^2", "V", "A", "N", "N m", "N m/rad", "N m s/rad",
               "kg m^2", "N m/V", "V s/rad", "V/rad", "V/(N m)", "1", "", "count", "Hz"}
REQUIRED = ("t", "x_m", "v_m", "u")
# Required unless the log is a rig import, which may lack what the rig did not record.
REQUIRED_UNLESS_RIG = ("v_ref", "u_fb", "u_comp")
CHUNK = 1 << 20
_COMPRESS = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


@dataclass
class Log:
    """One run's log in memory.

    Attributes
    ----------
    attrs : dict
        Root attributes (``source``, ``sample_rate_hz``, ``title``, ``compensator``,
        ``config`` as JSON text, ``parent``, ...).
    signals, units : dict
        ``/signals`` datasets (name -> 1-D float64 array) and their units.
    traces, trace_units : dict
        ``/compensator`` estimate traces, same length as the signals.
    state : dict
        ``/compensator/state``: what a compensator needs to continue (weights).
    events : list of dict
        ``{"t": s, "reason": str}`` for safeguard trips and divergence.
    analysis, analysis_units : dict
        ``/analysis``: small derived arrays of any length (for example the reversal
        bump per reference period), each with units.
    config : dict or None
        The parsed configuration.
    path : Path or None
        Where the log was read from.
    runs : list of (int, int) or None
        ``/runs``: the log holds several runs of one experiment (for example one rig
        export per file), run ``i`` being samples ``start:stop`` (half-open, contiguous,
        covering ``[0, n)``); ``t`` is continuous and uniform across them. ``None``: one
        run. Use :meth:`run_slices` or :meth:`split_runs` rather than this directly.
    run_files : list of dict or None
        For ``runs``: where each run came from, ``{"file", "sha256", "t0"}`` (``t0``:
        the run's own first sample time before it was shifted to follow the previous run).
    run_index : int or None
        Set on the logs :meth:`split_runs` returns: the run's 0-based index in its log
        (to name it "FILE run 2": ``run_index + 1``).
    """

    attrs: dict
    signals: dict
    units: dict
    traces: dict = field(default_factory=dict)
    trace_units: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    config: dict | None = None
    path: Path | None = None
    analysis: dict = field(default_factory=dict)
    analysis_units: dict = field(default_factory=dict)
    runs: list | None = None
    run_files: list | None = None
    run_index: int | None = None

    @property
    def n(self):
        """Number of samples."""
        return len(self.signals["t"])

    @property
    def duration(self):
        """Run length in s (``N / sample_rate_hz``)."""
        return self.n / float(self.attrs["sample_rate_hz"])

    def run_slices(self):
        """The runs as a list of ``slice`` of the samples (one slice for a one-run log)."""
        if not self.runs:
            return [slice(0, self.n)]
        return [slice(int(a), int(b)) for a, b in self.runs]

    def split_runs(self):
        """One :class:`Log` per run: signals, traces and events of that run only.

        Each has ``runs = None``, ``run_index`` set, the same ``attrs``, ``config``
        (copies) and ``path``. Whole-log items (``state``, ``analysis``) are not
        carried over: they describe the log, not one run.
        """
        t = self.signals["t"]
        slices = self.run_slices()
        out = []
        for i, s in enumerate(slices):
            lo = -math.inf if i == 0 else float(t[s.start])
            hi = math.inf if i == len(slices) - 1 else float(t[s.stop])
            out.append(Log(
                attrs=dict(self.attrs), signals={k: v[s] for k, v in self.signals.items()},
                units=dict(self.units), traces={k: v[s] for k, v in self.traces.items()},
                trace_units=dict(self.trace_units),
                events=[dict(e) for e in self.events if lo <= e["t"] < hi],
                config=copy.deepcopy(self.config), path=self.path, run_index=i))
        return out

    def to_hdf5(self, path, created_utc=None):
        """Write the log atomically to ``path`` (see :func:`write_log`)."""
        write_log(self, path, created_utc=created_utc)

    def require(self, names, purpose):
        """Raise DataError naming the first missing signal that ``purpose`` needs."""
        for name in names:
            if name not in self.signals:
                where = self.path if self.path is not None else "log"
                raise DataError(f"{where}: no signal {name!r} (needed {purpose})")


def encode_config(cfg):
    """A configuration as canonical JSON (sorted keys; non-finite floats as "inf" etc.)."""
    def clean(obj):
        if isinstance(obj, dict):
            return {k: clean(v) for k, v in obj.items()}
        if isinstance(obj, float) and not math.isfinite(obj):
            return repr(obj)
        return obj

    return json.dumps(clean(cfg), sort_keys=True)


def decode_config(text):
    """Parse :func:`encode_config` output (``json.JSONDecodeError`` if it is not JSON)."""
    def restore(obj):
        if isinstance(obj, dict):
            return {k: restore(v) for k, v in obj.items()}
        if obj in ("inf", "-inf", "nan"):
            return float(obj)
        return obj

    return restore(json.loads(text))


def utc_now():
    """Current time as ISO 8601 UTC, to the second (``SOURCE_DATE_EPOCH`` if set).

    With ``SOURCE_DATE_EPOCH`` (the reproducible-builds convention) every timestamp the
    tool writes is that time, so the same command gives byte-identical files.
    """
    from fcls_cli.validate import source_date_epoch

    epoch = source_date_epoch()  # checked by the command line before any work
    if epoch is not None:
        return _dt.datetime.fromtimestamp(epoch, _dt.UTC).isoformat()
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def sha256(path):
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_output(path, force):
    """Check one output before any work (see :func:`fcls_cli.outputs.check_output`)."""
    outputs.check_output(path, force)


def write_files_atomically(files, dirs=()):
    """Write ``{path: text or bytes}`` all or nothing (:func:`fcls_cli.outputs.write_files`).

    Each file goes to a temporary name beside its target, flushed and fsynced; only
    when every one is complete are they put in place. On any exception (interruption
    included) the temporary files are removed and no target is touched.
    """
    outputs.write_files(files, dirs=dirs)


def _dataset(group, name, data, units):
    data = np.ascontiguousarray(data, dtype=np.float64)
    opts = dict(_COMPRESS)
    if data.size >= 1024:
        opts["chunks"] = (min(len(data), 65536),) + data.shape[1:]
    else:
        opts = {}
    ds = group.create_dataset(name, data=data, track_times=False, **opts)
    ds.attrs["units"] = units
    return ds


def write_log(log, path, created_utc=None, force=None):
    """Write ``log`` to ``path`` via a temporary file renamed when complete.

    Parameters
    ----------
    log : Log
    path : path-like
    created_utc : str, optional
        Timestamp to record (default: now). Everything else is a function of
        the log's content, so equal logs give equal files but for this.
    """
    _check_writable(log, path)
    with outputs.Transaction(force) as tx:
        tx.stage(path, lambda fh: _write_h5(log, fh, created_utc, path))
        tx.commit()


def write_log_staged(tx, log, path, created_utc=None):
    """Stage ``log`` for ``path`` in the :class:`fcls_cli.outputs.Transaction` ``tx``."""
    _check_writable(log, path)
    return tx.stage(path, lambda fh: _write_h5(log, fh, created_utc, path))


def write_logs(logs, created_utc=None, verify=True, force=None, dirs=()):
    """Write several logs all or nothing; return them as read back (when ``verify``).

    Parameters
    ----------
    logs : dict
        ``{path: Log}``.
    created_utc : str, optional
    verify : bool
        Read every temporary file back with :func:`read_log` before any is renamed
        into place, so a log the reader would refuse is never written.
    force : bool, optional
        ``--force`` (see :class:`fcls_cli.outputs.Transaction`): without it a target
        is created exclusively.
    dirs : iterable of path-like
        Planned output directories, created for the logs and removed again unless
        they are put in place.

    Each log goes to a temporary name beside its target; only when every one is
    complete (and verified) are they renamed. On any exception (interruption
    included) the temporary files are removed and no target is touched.
    """
    back = {}
    with outputs.Transaction(force) as tx:
        for d in dirs:
            tx.make_dir(d)
        for path, log in logs.items():
            path = Path(path)
            _check_writable(log, path)
            tmp = tx.stage(path, lambda fh, log=log, path=path: _write_h5(log, fh, created_utc,
                                                                          path))
            if verify:
                try:
                    got = read_log(tmp)
                except DataError as exc:
                    raise DataError(str(exc).replace(str(tmp), str(path), 1)) from None
                got.path = path
                back[path] = got
        tx.commit()
    return back


def _check_writable(log, path):
    if log.n < 2:
        why = f" ({log.events[0]['reason']} at t = {log.events[0]['t']:g} s)" if log.events \
            else ""
        raise DataError(f"{outputs.shown(path)}: the run holds {log.n} sample(s){why}; a log "
                        "needs at least 2; nothing written")
    for key in ("title", "label", "config", "parent"):
        if "\x00" in str(log.attrs.get(key, "")):
            raise UsageError(f"{path}: the {key} contains a NUL character, which HDF5 cannot store")
    if log.runs is not None:
        check_runs(log.runs, log.n, log.run_files, path)


def check_runs(runs, n, files, where):
    """Validate a run table (``[(start, stop), ...]``) for ``n`` samples; return it as tuples.

    Raises DataError (one line naming ``where``) unless the runs are non-empty,
    contiguous, half-open and cover ``[0, n)``, and ``files`` (if given) has one entry
    ``{"file": str, "sha256": str, "t0": number}`` per run.
    """
    runs = [(int(a), int(b)) for a, b in runs]
    if not runs:
        raise DataError(f"{where}: /runs holds no run")
    if runs[0][0] != 0:
        raise DataError(f"{where}: /runs starts at sample {runs[0][0]}, not 0")
    for i, (a, b) in enumerate(runs):
        if not a < b:
            raise DataError(f"{where}: /runs run {i + 1} is empty or reversed ({a}:{b})")
        if i and a != runs[i - 1][1]:
            raise DataError(f"{where}: /runs run {i + 1} starts at sample {a}, run {i} "
                            f"stops at {runs[i - 1][1]}: runs must be contiguous")
    if runs[-1][1] != n:
        raise DataError(f"{where}: /runs ends at sample {runs[-1][1]}, the log has {n}")
    if files is not None:
        if not isinstance(files, list) or len(files) != len(runs):
            raise DataError(f"{where}: /runs files must be a list of {len(runs)} entries")
        for i, entry in enumerate(files):
            ok = (isinstance(entry, dict) and isinstance(entry.get("file"), str)
                  and isinstance(entry.get("sha256"), str)
                  and isinstance(entry.get("t0"), int | float)
                  and not isinstance(entry.get("t0"), bool) and math.isfinite(entry["t0"]))
            if not ok:
                raise DataError(f"{where}: /runs files entry {i + 1} must be "
                                '{"file": text, "sha256": text, "t0": number}')
    return runs


def _write_h5(log, fh, created_utc, target):
    """Write ``log`` as HDF5 into the open binary file ``fh`` (a temporary file).

    The bytes go through a guard (:func:`fcls_cli.outputs.guarded`): a full disk or an
    I/O error never reaches the HDF5 library; it is raised once, after the file is
    closed, as an OutputError naming ``target``.
    """
    guard = outputs.guarded(fh)
    try:
        with interrupt.deferred(), h5py.File(guard, "w", track_order=True) as f:
            _fill_h5(f, log, created_utc)  # a signal here is raised after the file is closed
    except Exception:  # after a failed write HDF5 may fail in its own way: report the cause
        if guard.error is None:
            raise
    if guard.error is not None:
        raise outputs.OutputError(f"{outputs.shown(target)}: cannot write "
                                  f"({guard.error.strerror or guard.error}); nothing written")


class LogStream:
    """Write one log in chunks (memory flat in run length): a context manager.

    ``append`` adds samples to every signal and trace; ``finish`` records the events
    and the compensator state. The bytes go through the output layer's guard, like
    :func:`write_log`: a full disk or an I/O error is raised as an OutputError naming
    ``target`` when the stream is closed.
    """

    def __init__(self, fh, target, attrs, units, trace_units, created_utc=None):
        self.target = target
        self.n = 0
        self._guard = outputs.guarded(fh)
        self._f = h5py.File(self._guard, "w", track_order=True)
        f = self._f
        f.attrs["fcls_format"] = FORMAT
        f.attrs["fcls_format_version"] = FORMAT_VERSION
        f.attrs["created_utc"] = created_utc or utc_now()
        for key in ("source", "producer", "title", "compensator", "label", "config"):
            if key in attrs:
                f.attrs[key] = str(attrs[key])
        f.attrs["sample_rate_hz"] = float(attrs["sample_rate_hz"])
        self._sets = {}
        for group, names in (("signals", units), ("compensator", trace_units)):
            g = f.create_group(group, track_order=True)
            for name, unit in names.items():
                ds = g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=np.float64,
                                      chunks=(65536,), track_times=False, **_COMPRESS)
                ds.attrs["units"] = unit
                self._sets[(group, name)] = ds

    def append(self, signals, traces):
        """Add the next samples (``{name: 1-D array}``, equal lengths)."""
        if self._guard.error is not None:  # the disk is full: stop the run now
            raise OSError(self._guard.error.errno, self._guard.error.strerror)
        m = len(signals["t"])
        with interrupt.deferred():  # never a KeyboardInterrupt inside HDF5's callbacks
            for (group, name), ds in self._sets.items():
                data = (signals if group == "signals" else traces)[name]
                ds.resize((self.n + m,))
                ds[self.n:self.n + m] = np.asarray(data, dtype=np.float64)
        self.n += m

    def finish(self, events, state):
        """Record the run's events and the compensator's final state."""
        if state:
            st = self._f["compensator"].create_group("state", track_order=True)
            for name, data in state.items():
                st.create_dataset(name, data=np.atleast_1d(np.asarray(data, np.float64)),
                                  track_times=False)
        ev = self._f.create_group("events", track_order=True)
        if events:
            ds = ev.create_dataset("t", data=np.array([e["t"] for e in events]),
                                   track_times=False)
            ds.attrs["units"] = "s"
            ev.create_dataset("reason", data=[e["reason"] for e in events],
                              dtype=h5py.string_dtype(), track_times=False)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:
            with interrupt.deferred():
                self._f.close()
        except OSError:
            if self._guard.error is None and exc[0] is None:
                raise
        if self._guard.error is not None and (exc[0] is None
                                              or not issubclass(exc[0], KeyboardInterrupt)):
            raise outputs.OutputError(f"{outputs.shown(self.target)}: cannot write "
                                      f"({self._guard.error.strerror or self._guard.error}); "
                                      "nothing written")
        return False


def _fill_h5(f, log, created_utc):
    f.attrs["fcls_format"] = FORMAT
    f.attrs["fcls_format_version"] = FORMAT_VERSION
    f.attrs["created_utc"] = created_utc or utc_now()
    for key in ("source", "producer", "title", "compensator", "label", "config",
                "parent", "training"):
        if key in log.attrs:
            f.attrs[key] = str(log.attrs[key])
    f.attrs["sample_rate_hz"] = float(log.attrs["sample_rate_hz"])
    sig = f.create_group("signals", track_order=True)
    for name, data in log.signals.items():
        _dataset(sig, name, data, log.units.get(name, SIGNAL_UNITS.get(name, "")))
    comp = f.create_group("compensator", track_order=True)
    for name, data in log.traces.items():
        _dataset(comp, name, data, log.trace_units.get(name, ""))
    if log.state:
        st = comp.create_group("state", track_order=True)
        for name, data in log.state.items():
            arr = np.atleast_1d(np.asarray(data, dtype=np.float64))
            st.create_dataset(name, data=arr, track_times=False)
    if log.analysis:
        an = f.create_group("analysis", track_order=True)
        for name, data in log.analysis.items():
            ds = an.create_dataset(name, data=np.asarray(data, dtype=np.float64),
                                   track_times=False)
            ds.attrs["units"] = log.analysis_units.get(name, "")
    ev = f.create_group("events", track_order=True)
    if log.events:
        ds = ev.create_dataset("t", data=np.array([e["t"] for e in log.events]),
                               track_times=False)
        ds.attrs["units"] = "s"
        ev.create_dataset("reason", data=[e["reason"] for e in log.events],
                          dtype=h5py.string_dtype(), track_times=False)
    if log.runs is not None:
        rg = f.create_group("runs", track_order=True)
        rg.create_dataset("start", data=np.array([a for a, _ in log.runs], np.int64),
                          track_times=False)
        rg.create_dataset("stop", data=np.array([b for _, b in log.runs], np.int64),
                          track_times=False)
        if log.run_files is not None:
            rg.attrs["files"] = json.dumps(log.run_files, sort_keys=True)


def _attr_str(f, key, path, required=True):
    if key not in f.attrs:
        if required:
            raise DataError(f"{path}: attribute {key!r} missing")
        return None
    value = f.attrs[key]
    if isinstance(value, bytes):
        try:
            value = value.decode("utf-8")
        except UnicodeDecodeError:
            raise DataError(f"{path}: attribute {key!r} is not UTF-8 text") from None
    if not isinstance(value, str):
        raise DataError(f"{path}: attribute {key!r} must be text, got {type(value).__name__}")
    return value


def _read_1d(ds, path, label, n=None):
    if not isinstance(ds, h5py.Dataset):
        raise DataError(f"{path}: {label} is not a dataset")
    if ds.ndim != 1:
        raise DataError(f"{path}: {label} must be 1-D, has shape {ds.shape}")
    if ds.dtype.kind not in "fiu":
        raise DataError(f"{path}: {label} must be numeric, has dtype {ds.dtype}")
    if n is not None and ds.shape[0] != n:
        raise DataError(f"{path}: {label} has {ds.shape[0]} samples, t has {n}")
    out = np.empty(ds.shape[0], dtype=np.float64)
    for i in range(0, ds.shape[0], CHUNK):
        block = ds[i:i + CHUNK]
        out[i:i + len(block)] = block
    if not np.all(np.isfinite(out)):
        bad = int(np.flatnonzero(~np.isfinite(out))[0])
        raise DataError(f"{path}: {label} has a non-finite value at sample {bad}")
    return out


def _units(ds, path, label, expected=None):
    units = ds.attrs.get("units")
    if units is None:
        raise DataError(f"{path}: {label} has no 'units' attribute")
    if isinstance(units, bytes):
        units = units.decode("utf-8", "replace")
    if not isinstance(units, str):
        raise DataError(f"{path}: {label} 'units' attribute must be text")
    if expected is not None and units != expected:
        raise DataError(f"{path}: {label} has units {units!r}, expected {expected!r}")
    if expected is None and units not in KNOWN_UNITS:
        raise DataError(f"{path}: {label} has unknown units {units!r}")
    return units


def declared_bytes(path):
    """Bytes the datasets of ``path``'s /signals and /compensator declare (their shapes
    times 8, from the metadata alone), or None if it cannot tell (:func:`read_log` says
    why). A small compressed file can declare billions of samples."""
    try:
        with h5py.File(path, "r") as f:
            total = 0
            for group in ("signals", "compensator"):
                g = f.get(group)
                if isinstance(g, h5py.Group):
                    total += sum(int(ds.size) * 8 for ds in g.values()
                                 if isinstance(ds, h5py.Dataset))
            return total
    except Exception:  # any damage: the validating reader reports it
        return None


def check_declared_size(path):
    """Refuse (exit 2, with the estimate) a log whose declared size exceeds the memory
    limit, before any of it is read (:func:`fcls_cli.validate.check_memory`)."""
    from fcls_cli import validate

    nbytes = declared_bytes(path)
    if nbytes:
        validate.check_memory(float(nbytes), f"{path}: reading its signals (as declared)")


def sample_count(path):
    """The number of samples of the log at ``path`` from its metadata (no data read),
    or None if it cannot tell (:func:`read_log` then says why)."""
    try:
        with h5py.File(path, "r") as f:
            ds = f["signals"]["t"]
            return int(ds.shape[0]) if isinstance(ds, h5py.Dataset) and ds.ndim == 1 else None
    except Exception:  # any damage: the validating reader reports it
        return None


def read_log(path, signals=None):
    """Read and validate a log.

    Parameters
    ----------
    path : path-like
    signals : iterable of str, optional
        Load only these signals (plus ``t``); all are still validated.

    Returns
    -------
    Log

    Raises
    ------
    DataError
        With a one-line message naming the file and the item.
    """
    from fcls_cli.inputs import check_file

    path = Path(path)
    check_file(path, DataError, directory="is a directory, not a log")
    try:
        ok = h5py.is_hdf5(path)
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not ok:
        raise DataError(f"{path}: not an HDF5 file")
    check_declared_size(path)
    try:
        with h5py.File(path, "r") as f:
            return _read(f, path, signals)
    except DataError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{path}: damaged HDF5 file ({msg})") from None


def _read(f, path, wanted):
    fmt = _attr_str(f, "fcls_format", path)
    if fmt != FORMAT:
        raise DataError(f"{path}: fcls_format is {fmt!r}, expected {FORMAT!r}")
    if "fcls_format_version" not in f.attrs:
        raise DataError(f"{path}: attribute 'fcls_format_version' missing")
    version = f.attrs["fcls_format_version"]
    if not isinstance(version, int | np.integer) or int(version) != FORMAT_VERSION:
        shown = int(version) if isinstance(version, int | np.integer) else repr(version)
        raise DataError(f"{path}: fcls_format_version {shown} is not supported "
                        f"(this fcls reads version {FORMAT_VERSION})")
    attrs = {}
    for key in ("source", "created_utc", "producer", "title", "compensator", "config"):
        attrs[key] = _attr_str(f, key, path, required=key in ("source", "config"))
    for key in ("parent", "label", "training"):
        value = _attr_str(f, key, path, required=False)
        if value is not None:
            attrs[key] = value
    if attrs["source"] not in SOURCES:
        raise DataError(f"{path}: source {attrs['source']!r} is not one of {', '.join(SOURCES)}")
    rate = f.attrs.get("sample_rate_hz")
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        raise DataError(f"{path}: sample_rate_hz missing or not a number") from None
    if not (math.isfinite(rate) and rate > 0):
        raise DataError(f"{path}: sample_rate_hz must be a positive number, got {rate!r}")
    attrs["sample_rate_hz"] = rate
    try:
        config = decode_config(attrs["config"])
    except (json.JSONDecodeError, TypeError):
        raise DataError(f"{path}: config attribute is not JSON") from None
    if not isinstance(config, dict):
        raise DataError(f"{path}: config attribute must be a JSON object")
    if "signals" not in f or not isinstance(f["signals"], h5py.Group):
        raise DataError(f"{path}: group /signals missing")
    sig = f["signals"]
    required = list(REQUIRED)
    if attrs["source"] != "rig":
        required += REQUIRED_UNLESS_RIG
    for name in required:
        if name not in sig:
            raise DataError(f"{path}: /signals/{name} missing")
    t = _read_1d(sig["t"], path, "/signals/t")
    _units(sig["t"], path, "/signals/t", "s")
    n = len(t)
    if n < 2:
        raise DataError(f"{path}: /signals/t has {n} samples; need at least 2")
    dtt = np.diff(t)
    expected = 1.0 / rate
    if np.any(dtt <= 0):
        raise DataError(f"{path}: /signals/t is not increasing (sample "
                        f"{int(np.flatnonzero(dtt <= 0)[0]) + 1})")
    if np.max(np.abs(dtt - expected)) > 1e-6 * expected + 1e-9 * max(abs(t[-1]), 1.0):
        raise DataError(f"{path}: /signals/t is not uniform at 1/sample_rate_hz = {expected:g} s")
    signals, units = {"t": t}, {"t": "s"}
    for name in sig:
        if name == "t":
            continue
        ds = sig[name]
        label = f"/signals/{name}"
        if not isinstance(ds, h5py.Dataset):
            raise DataError(f"{path}: {label} is not a dataset")
        units[name] = _units(ds, path, label, SIGNAL_UNITS.get(name))
        data = _read_1d(ds, path, label, n)
        if wanted is None or name in wanted:
            signals[name] = data
    traces, trace_units, state = {}, {}, {}
    if "compensator" in f:
        comp = f["compensator"]
        if not isinstance(comp, h5py.Group):
            raise DataError(f"{path}: /compensator is not a group")
        for name in comp:
            obj = comp[name]
            if name == "state" and isinstance(obj, h5py.Group):
                for key in obj:
                    st = obj[key]
                    if not isinstance(st, h5py.Dataset) or st.dtype.kind not in "fiu":
                        raise DataError(f"{path}: /compensator/state/{key} must be numeric")
                    state[key] = np.asarray(st[()], dtype=np.float64)
                continue
            label = f"/compensator/{name}"
            trace_units[name] = _units(obj, path, label) if isinstance(obj, h5py.Dataset) \
                else None
            traces[name] = _read_1d(obj, path, label, n)
    analysis, analysis_units = {}, {}
    if "analysis" in f and isinstance(f["analysis"], h5py.Group):
        for name in f["analysis"]:
            ds = f["analysis"][name]
            if isinstance(ds, h5py.Dataset) and ds.dtype.kind in "fiu":
                analysis[name] = np.asarray(ds[()], dtype=np.float64)
                u = ds.attrs.get("units", "")
                analysis_units[name] = u.decode() if isinstance(u, bytes) else str(u)
    events = []
    if "events" in f and isinstance(f["events"], h5py.Group) and "t" in f["events"]:
        ev = f["events"]
        try:
            times = np.atleast_1d(np.asarray(ev["t"][()], dtype=float))
            reasons = [r.decode() if isinstance(r, bytes) else str(r)
                       for r in np.atleast_1d(ev["reason"][()])]
        except (KeyError, ValueError, TypeError):
            raise DataError(f"{path}: /events is malformed") from None
        events = [{"t": float(a), "reason": b} for a, b in zip(times, reasons, strict=False)]
    runs, run_files = _read_runs(f, path, n)
    return Log(attrs=attrs, signals=signals, units=units, traces=traces,
               trace_units=trace_units, state=state, events=events, config=config, path=path,
               analysis=analysis, analysis_units=analysis_units, runs=runs,
               run_files=run_files)


def _read_runs(f, path, n):
    if "runs" not in f:
        return None, None
    rg = f["runs"]
    if not isinstance(rg, h5py.Group):
        raise DataError(f"{path}: /runs is not a group")
    cols = []
    for name in ("start", "stop"):
        ds = rg.get(name)
        if not isinstance(ds, h5py.Dataset):
            raise DataError(f"{path}: /runs/{name} missing")
        if ds.ndim != 1 or ds.dtype.kind not in "iu":
            raise DataError(f"{path}: /runs/{name} must be a 1-D integer dataset, has shape "
                            f"{ds.shape} and dtype {ds.dtype}")
        cols.append(np.asarray(ds[()], dtype=np.int64))
    if len(cols[0]) != len(cols[1]):
        raise DataError(f"{path}: /runs/start has {len(cols[0])} entries, /runs/stop "
                        f"{len(cols[1])}")
    files = None
    if "files" in rg.attrs:
        text = _attr_str(rg, "files", path)
        try:
            files = json.loads(text)
        except json.JSONDecodeError:
            raise DataError(f"{path}: /runs attribute 'files' is not JSON") from None
    runs = check_runs(list(zip(cols[0].tolist(), cols[1].tolist(), strict=True)), n, files,
                      path)
    return runs, files


def summary(log):
    """Plain-data summary of a log (for ``fcls info``)."""
    rows = []
    for name, data in log.signals.items():
        rows.append({"name": name, "units": log.units.get(name, ""), "min": float(data.min()),
                     "max": float(data.max())})
    for name, data in log.traces.items():
        rows.append({"name": f"compensator/{name}", "units": log.trace_units.get(name) or "",
                     "min": float(data.min()) if len(data) else 0.0,
                     "max": float(data.max()) if len(data) else 0.0})
    return {
        "file": str(log.path) if log.path else "",
        "source": log.attrs.get("source"),
        "title": log.attrs.get("title") or "",
        "created_utc": log.attrs.get("created_utc") or "",
        "producer": log.attrs.get("producer") or "",
        "compensator": log.attrs.get("compensator") or "",
        "sample_rate_hz": log.attrs["sample_rate_hz"],
        "samples": log.n,
        "duration_s": log.duration,
        "parent": log.attrs.get("parent", ""),
        "runs": len(log.run_slices()),
        "run_table": [
            {"run": i + 1, "start": s.start, "stop": s.stop,
             **({k: log.run_files[i][k] for k in ("file", "sha256", "t0")}
                if log.run_files else {})}
            for i, s in enumerate(log.run_slices())],
        "signals": rows,
        "events": log.events,
        "config": log.config,
    }
