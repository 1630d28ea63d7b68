"""``fcls import``: rig exports (delimited text, MATLAB .mat) -> logs.

Each log signal comes from one column (by header name or 0-based index; for a
``.mat`` file a variable, or ``VAR:INDEX`` for a column of a matrix), converted to
SI at the motor shaft by ``SI = gain * (raw - offset)``, the form of the rig's
sensor settings (thesis Appendix B: position gain 0.000757545, offset 22610; tacho
gain -4.226288, offset -0.0022; force gain 200, offset -0.243). The calibration,
the column map and the source files' SHA-256 are recorded in the log's config.
``v_ref``, ``u_fb`` and ``u_comp`` may be absent: ``identify`` needs ``t, u, x_m,
v_m``; ``compensate`` and ``report`` need ``v_ref`` as well.

The rig description (``[sensors]``, ``[plant]``, ``[controller]``, ``[run]`` in the
mapping, ``--set SECTION.KEY=VALUE``) is validated against the run configuration's
schema (:data:`fcls_cli.config.SECTIONS`) and recorded as stated: those sections of
the log's config hold only the stated keys (never a preset's default), and
``config["rig"]`` lists what was stated and which sensor, plant and controller keys
were not (``unknown``).

Several files make one log of several runs (``/runs``, see :class:`fcls_cli.log.Log`),
or, with a directory as output, one log per file. Every input is read and validated
before anything is written; the logs are written all or nothing.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fcls_cli import __version__, outputs, validate
from fcls_cli import config as cfgmod
from fcls_cli import log as logmod
from fcls_cli.errors import DataError, UsageError
from fcls_cli.log import SIGNAL_UNITS, Log
from fcls_cli.references import EXPERIMENTS
from fcls_cli.schema import by_name, unknown_key_error
from fcls_cli.schema import shown as _repr

IMPORTABLE = ("t", "x_m", "v_m", "u", "v_ref", "u_fb", "u_comp", "x_ref", "a_ref", "force")
NEEDED = ("x_m", "v_m", "u")
# Sections of the run configuration a rig import may state (mapping tables, --set).
RIG_SECTIONS = ("sensors", "plant", "controller", "run")
# Plant keys listed as unknown when not stated (the LuGre model and the motor).
PLANT_KEYS = ("J", "Km", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2")
MAPPING_SECTIONS = ("columns", "calibration", "import", *RIG_SECTIONS)
IMPORT_KEYS = ("rate_hz", "delimiter")
DEFAULT_RATE_HZ = 1000.0
MIN_RATE_HZ = 50.0  # a time column slower than this is a unit error unless the rate is stated
JITTER = 0.01  # tolerated sample-interval deviation of a t column (fraction of the median)
GAP = 1.5  # an interval this many median intervals or more is a gap
RATE_TOL = 1e-3  # stated rate vs t, and the runs of one log among themselves (relative)
_KEEP_T = 1e-7  # keep the logged t (else a uniform grid) if this uniform (relative)


# ---------------------------------------------------------------- options, mapping


def _column_ref(value, where):
    """A column reference: int index (also from a digit string) or a name."""
    if isinstance(value, bool):
        raise UsageError(f"{where}: {value!r} is not a column name or 0-based index")
    if isinstance(value, int):
        if value < 0:
            raise UsageError(f"{where}: column index {value} is negative")
        return value
    if isinstance(value, str):
        text = value.strip()
        if text.isdigit():
            return int(text)
        if text:
            return text
    raise UsageError(f"{where}: {value!r} is not a column name or 0-based index")


def parse_columns(text):
    """``t,x_m,v_m,u`` -> {signal: column index}; ``x_m=pos,u=3`` -> names or indexes."""
    out = {}
    for i, item in enumerate(p.strip() for p in text.split(",")):
        if not item:
            continue
        sig, eq, col = item.partition("=")
        sig = sig.strip()
        if sig in out:
            raise UsageError(f"--columns: signal {outputs.shown(sig)} given twice")
        out[sig] = _column_ref(col if eq else i, f"--columns {sig}")
    return out


def parse_calibration(items):
    """``SIGNAL=GAIN,OFFSET`` strings -> {signal: (gain, offset)}."""
    out = {}
    for item in items:
        sig, eq, rest = item.partition("=")
        parts = rest.split(",")
        if not eq or len(parts) != 2:
            raise UsageError(f"--calibration {item!r}: expected SIGNAL=GAIN,OFFSET")
        try:
            gain, offset = float(parts[0]), float(parts[1])
        except ValueError:
            raise UsageError(f"--calibration {item!r}: GAIN and OFFSET must be numbers") from None
        if not (math.isfinite(gain) and math.isfinite(offset)):
            raise UsageError(f"--calibration {item!r}: GAIN and OFFSET must be finite")
        if sig.strip() in out:
            raise UsageError(f"--calibration: signal {outputs.shown(sig.strip())} given twice")
        out[sig.strip()] = (gain, offset)
    return out


def parse_sets(items):
    """``SECTION.KEY=VALUE`` strings -> {section: {key: raw value}} (rig sections only)."""
    out = {}
    for item in items:
        lhs, eq, value = item.partition("=")
        section, dot, key = lhs.strip().partition(".")
        if not eq or not dot or not key.strip():
            raise UsageError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        if section not in RIG_SECTIONS:
            raise UsageError(f"--set {item!r}: unknown section [{section}]; fcls import "
                             f"states the rig's {', '.join(RIG_SECTIONS)}")
        out.setdefault(section, {})[key.strip()] = value
    return out


def rig_values(section, values, where, typed=False):
    """Validate raw rig values of one section with the run configuration's schema
    (``typed``: from the mapping's TOML, where a string is no number)."""
    params = cfgmod.SECTIONS[section]
    schema = by_name(params)
    out = {}
    for key, raw in values.items():
        if key not in schema:
            raise UsageError(f"{where}: {unknown_key_error(section, key, params)}")
        label = f"{where}: {section}.{key}"
        value = schema[key].parse(raw, label, typed=typed)
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"{label}: must be finite, got {value!r}")
        out[key] = value
    return out


def _check_rig(rig):
    """The physical checks that a partial description allows."""
    plant, ctrl = rig.get("plant", {}), rig.get("controller", {})
    for suffix in ("", "_pos", "_neg"):
        fc, fs = plant.get(f"Fc{suffix}"), plant.get(f"Fs{suffix}")
        if fc is not None and fs is not None and fs < fc:
            raise UsageError(f"plant.Fs{suffix} = {fs:g} is below plant.Fc{suffix} = {fc:g}: "
                             "need Fs >= Fc")
    if "u_min" in ctrl and "u_max" in ctrl and not ctrl["u_min"] < ctrl["u_max"]:
        raise UsageError(f"controller.u_min ({ctrl['u_min']:g}) must be below "
                         f"controller.u_max ({ctrl['u_max']:g})")


@dataclass
class Mapping:
    """A parsed, validated mapping file (all empty for none)."""

    columns: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    rig: dict = field(default_factory=dict)
    path: Path | None = None


def _read_mapping_doc(path):
    from fcls_cli.inputs import read_bytes

    path = Path(path)
    data = read_bytes(path, UsageError, what="mapping")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start}); a mapping is a TOML "
                         "file") from None
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise UsageError(f"{path}: nested too deeply to read as TOML") from None
    except tomllib.TOMLDecodeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise UsageError(f"{path}: not valid TOML ({first})") from None


def _number(value, where):
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"{where}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise UsageError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _delimiter(value, where):
    """``[import] delimiter``: one character that cannot be part of a number or a line
    end (the text reader splits on exactly one character)."""
    if not isinstance(value, str) or not value:
        raise UsageError(f"{where}: must be a non-empty string, got {_repr(value)}")
    if len(value) != 1:
        raise UsageError(f"{where}: must be one character, got {_repr(value)} "
                         f"({len(value)} characters)")
    if value in "\r\n#" or value in "0123456789.+-eE":
        raise UsageError(f"{where}: {value!r} cannot be a delimiter (a line end, the comment "
                         "mark # or a character of a number)")
    return value


def _signal(sig, where):
    if sig not in IMPORTABLE:
        raise UsageError(f"{where}: unknown signal {sig!r}; importable: {', '.join(IMPORTABLE)}")
    return sig


def load_mapping(path):
    """A TOML mapping file -> :class:`Mapping`, every value checked (one-line UsageError).

    Tables: ``[columns]`` (signal = column name or 0-based index, also as a digit
    string), ``[calibration.SIGNAL]`` (``gain``, ``offset``), ``[import]``
    (``rate_hz``, ``delimiter``), and the rig description ``[sensors]``, ``[plant]``,
    ``[controller]``, ``[run]`` with the keys ``fcls keys`` lists.
    """
    path = Path(path)
    doc = _read_mapping_doc(path)
    m = Mapping(path=path)
    for section, table in doc.items():
        if section not in MAPPING_SECTIONS:
            raise UsageError(f"{path}: unknown table [{section}]; valid tables: "
                             f"{', '.join(MAPPING_SECTIONS)}")
        if not isinstance(table, dict):
            raise UsageError(f"{path}: {section} must be a table ([{section}])")
    for sig, col in doc.get("columns", {}).items():
        where = f"{path}: columns.{sig}"
        m.columns[_signal(sig, where)] = _column_ref(col, where)
    for sig, entry in doc.get("calibration", {}).items():
        where = f"{path}: calibration.{sig}"
        _signal(sig, where)
        if not isinstance(entry, dict):
            raise UsageError(f"{where}: must be a table with gain and offset "
                             f"([calibration.{sig}])")
        extra = sorted(set(entry) - {"gain", "offset"})
        if extra:
            raise UsageError(f"{where}.{extra[0]}: unknown key; valid keys: gain, offset")
        m.calibration[sig] = (_number(entry.get("gain", 1.0), f"{where}.gain"),
                              _number(entry.get("offset", 0.0), f"{where}.offset"))
    opts = doc.get("import", {})
    for key, value in opts.items():
        where = f"{path}: import.{key}"
        if key not in IMPORT_KEYS:
            raise UsageError(f"{where}: unknown key; valid keys of [import]: "
                             f"{', '.join(IMPORT_KEYS)}")
        if key == "rate_hz":
            rate = _number(value, where)
            if not rate > 0:
                raise UsageError(f"{where}: must be > 0, got {rate:g}")
            m.options[key] = rate
        else:
            m.options[key] = _delimiter(value, where)
    for section in RIG_SECTIONS:
        if section in doc:
            m.rig[section] = rig_values(section, doc[section], str(path), typed=True)
    legacy = m.options.get("rate_hz")
    stated = m.rig.get("run", {}).get("sample_rate_hz")
    if legacy is not None and stated is not None and legacy != stated:
        raise UsageError(f"{path}: import.rate_hz = {legacy:g} and run.sample_rate_hz = "
                         f"{stated:g} disagree")
    if legacy is not None and stated is None:
        m.rig.setdefault("run", {})["sample_rate_hz"] = legacy
    return m


# ---------------------------------------------------------------- reading inputs


@dataclass
class _Run:
    path: Path
    signals: dict
    rate_t: float | None  # the rate t gives (None: no t column)
    t0: float
    sha256: str
    layout: tuple

    @property
    def n(self):
        return len(next(iter(self.signals.values())))


def _read_text(path, delimiter):
    try:
        with open(path, encoding="utf-8-sig") as fh:
            first = fh.readline()
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not first.strip():
        raise DataError(f"{path}: empty file, or its first line is blank")
    if delimiter is None:
        delimiter = "," if "," in first else (";" if ";" in first else None)
    # the first line's fields as the data would be split: split on spaces, "1|2|3" is one
    # token that is not a number, and the first data row was taken as a header and lost
    tokens = [x for x in (first.split(delimiter) if delimiter else first.split())
              if x.strip()]
    try:
        [float(x) for x in tokens]
        header = None
    except ValueError:
        parts = first.split(delimiter) if delimiter else first.split()
        header = [h.strip().strip('"').strip("'").strip() for h in parts]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": checked below
            data = np.loadtxt(path, delimiter=delimiter, skiprows=1 if header else 0, ndmin=2,
                              dtype=np.float64, encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except ValueError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else "ValueError"
        raise DataError(f"{path}: columns do not parse as numbers ({msg})") from None
    if data.size == 0:
        raise DataError(f"{path}: no data rows")
    if header and len(header) != data.shape[1]:
        raise DataError(f"{path}: the header names {len(header)} columns, the data has "
                        f"{data.shape[1]}")
    return header, data


def _column(path, header, data, signal, col):
    if isinstance(col, int):
        if not 0 <= col < data.shape[1]:
            raise DataError(f"{path}: column {col} for {signal} does not exist "
                            f"({data.shape[1]} columns)")
        return data[:, col]
    if header is None:
        raise DataError(f"{path}: no header, so no column {col!r} for {signal}; give a "
                        f"0-based index ({data.shape[1]} columns)")
    if col not in header:
        raise DataError(f"{path}: no column {col!r} for {signal} (columns: "
                        f"{', '.join(header)})")
    count = header.count(col)
    if count > 1:
        raise DataError(f"{path}: the header names column {col!r} (for {signal}) {count} "
                        "times")
    return data[:, header.index(col)]


def _read_mat(path, columns):
    from scipy.io import loadmat

    if path.stat().st_size == 0:
        raise DataError(f"{path}: empty file, not a MATLAB file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mat = loadmat(path)
    except Exception as exc:  # scipy raises many types for a non-MATLAB file
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{path}: not a readable MATLAB file ({msg})") from None
    names = sorted(k for k in mat if not k.startswith("__"))
    out = {}
    for signal, col in columns.items():
        name, colon, idx = str(col).partition(":")
        if name not in mat or name.startswith("__"):
            raise DataError(f"{path}: no variable {name!r} for {signal} (variables: "
                            f"{', '.join(names) or 'none'})")
        arr = mat[name]
        label = f"{path}: variable {name!r} for {signal}"
        kind = getattr(arr, "dtype", np.dtype(object)).kind
        if kind == "c":
            raise DataError(f"{label} holds complex values")
        if kind in "USa":
            raise DataError(f"{label} holds text, not numbers")
        if kind not in "fiu" or not isinstance(arr, np.ndarray):
            raise DataError(f"{label} is not a numeric array (a cell array or struct?)")
        arr = np.asarray(arr, dtype=np.float64)
        if colon:
            if not idx.strip().isdigit():
                raise UsageError(f"{path}: column {col!r} for {signal}: expected VAR:INDEX "
                                 "with a 0-based INDEX")
            j = int(idx)
            if arr.ndim != 2 or not j < arr.shape[1]:
                raise DataError(f"{label}: has shape {arr.shape}, no column {j}")
            arr = arr[:, j]
        elif arr.ndim > 2 or (arr.ndim == 2 and min(arr.shape) > 1):
            raise DataError(f"{label} is a {' x '.join(map(str, arr.shape))} matrix; name a "
                            f"column as {name}:INDEX")
        out[signal] = arr.reshape(-1)
    return out


def _check_t(path, t):
    """Uniform, increasing, no gap (1 % jitter allowed); return the rate t gives."""
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if len(bad):
        k = int(bad[0]) + 1
        what = "repeats" if dt[k - 1] == 0 else "decreases"
        raise DataError(f"{path}: t {what} at sample {k} (t = {t[k]:.9g} s after "
                        f"{t[k - 1]:.9g} s)")
    ref = float(np.median(dt))
    dev = np.abs(dt - ref) > JITTER * ref
    if np.any(dev):
        k = int(np.flatnonzero(dev)[0]) + 1
        if dt[k - 1] >= GAP * ref:
            raise DataError(f"{path}: t has a gap of {dt[k - 1]:.6g} s before sample {k} "
                            f"(t = {t[k]:.9g} s; the sample interval is {ref:.6g} s)")
        raise DataError(f"{path}: t is not uniform at sample {k}: interval {dt[k - 1]:.6g} s, "
                        f"the median is {ref:.6g} s (more than {JITTER:.0%} jitter)")
    return float((len(t) - 1) / (t[-1] - t[0]))


def _read_run(path, cols, cal, delimiter):
    from fcls_cli.inputs import check_file

    check_file(path, DataError)
    if path.suffix.lower() == ".mat":
        raw = _read_mat(path, cols)
        layout = ("MATLAB file",)
    else:
        header, data = _read_text(path, delimiter)
        raw = {s: _column(path, header, data, s, c) for s, c in cols.items()}
        layout = ("columns " + ", ".join(header),) if header else \
            (f"{data.shape[1]} unnamed columns",)
    lengths = {s: len(v) for s, v in raw.items()}
    if len(set(lengths.values())) != 1:
        shown = ", ".join(f"{s} {n}" for s, n in lengths.items())
        raise DataError(f"{path}: the columns have different lengths ({shown})")
    signals = {}
    for sig in IMPORTABLE:
        if sig not in raw:
            continue
        gain, offset = cal.get(sig, (1.0, 0.0))
        with np.errstate(all="ignore"):
            values = gain * (np.asarray(raw[sig], np.float64) - offset)
        finite = np.isfinite(values)
        if not np.all(finite):
            k = int(np.flatnonzero(~finite)[0])
            raise DataError(f"{path}: {sig} has a non-finite value at sample {k}")
        signals[sig] = values
    n = next(iter(lengths.values()))
    if n < 2:
        raise DataError(f"{path}: {n} sample(s); need at least 2")
    rate_t, t0 = None, 0.0
    if "t" in signals:
        rate_t = _check_t(path, signals["t"])
        t0 = float(signals["t"][0])
    return _Run(path, signals, rate_t, t0, logmod.sha256(path), layout)


# ---------------------------------------------------------------- assembling logs


def _uniform_t(path, t, rate):
    """``t`` if it is uniform at ``1/rate`` to the reader's precision, else the grid.

    The grid replaces a jittery ``t`` only while it stays within half a sample interval
    of every logged time (else DataError: the rate does not describe the file).
    """
    dt = 1.0 / rate
    if np.max(np.abs(np.diff(t) - dt)) <= _KEEP_T * dt:
        return t
    grid = t[0] + np.arange(len(t)) * dt
    off = np.abs(grid - t)
    k = int(np.argmax(off))
    if off[k] > 0.5 * dt:
        raise DataError(f"{path}: t drifts from a {rate:.7g} Hz grid by {off[k]:.3g} s at "
                        f"sample {k} (more than half a sample interval)")
    return grid


def _rig_record(rig):
    stated = sorted(f"{s}.{k}" for s, values in rig.items() for k in values)
    unknown = []
    for section in ("sensors", "plant", "controller"):
        names = [p.name for p in cfgmod.SECTIONS[section]]
        if section == "plant":
            names = [k for k in PLANT_KEYS if k in names]
        unknown += [f"{section}.{k}" for k in names if k not in rig.get(section, {})]
    return {"stated": stated, "unknown": sorted(unknown)}


def _assemble(runs, rig, rate_source, cols, cal, experiment, title, mapping):
    first = runs[0]
    stated = rig.get("run", {}).get("sample_rate_hz")
    for r in runs[1:]:
        if r.layout != first.layout:
            raise DataError(f"{r.path}: its {r.layout[0]} differ from {first.path}'s "
                            f"({first.layout[0]}); the runs of one log need the same columns")
    if first.rate_t is not None:
        rate = stated if stated is not None else first.rate_t
        if stated is None and rate < MIN_RATE_HZ:
            # a time column in ms or in samples reads as 1 Hz: a loop's log at 1 kHz
            # then holds 17 minutes per second, and identify fits nonsense
            raise DataError(f"{first.path}: t gives {rate:.4g} Hz, far below a 1 kHz "
                            f"loop's (under {MIN_RATE_HZ:g} Hz): is t in ms or in samples? "
                            "state its unit ([calibration.t] gain = 0.001), or for a log "
                            "really sampled this slowly its rate (run.sample_rate_hz)")
        for r in runs:
            if stated is not None and abs(r.rate_t / stated - 1.0) > RATE_TOL:
                raise DataError(f"{r.path}: t gives {r.rate_t:.7g} Hz, the stated sample "
                                f"rate ({rate_source}) is {stated:g} Hz")
            if abs(r.rate_t / rate - 1.0) > RATE_TOL:
                raise DataError(f"{r.path}: sample rate {r.rate_t:.7g} Hz differs from "
                                f"{first.path}'s {rate:.7g} Hz; the runs of one log need "
                                "one rate")
    else:
        rate = stated if stated is not None else DEFAULT_RATE_HZ
    dt = 1.0 / rate
    ts, start, bounds = [], 0, []
    for r in runs:
        t = _uniform_t(r.path, r.signals["t"], rate) if "t" in r.signals \
            else np.arange(r.n) * dt
        if ts:
            t = t + (ts[-1][-1] + dt - t[0])
        ts.append(t)
        bounds.append((start, start + r.n))
        start += r.n
    n = start
    duration = n / rate
    said = rig.get("run", {}).get("duration")
    if said is not None:
        each = all(abs(said - r.n / rate) <= 1.5 * dt for r in runs)
        if not (abs(said - duration) <= 1.5 * dt or each):
            names = ", ".join(str(r.path) for r in runs)
            raise DataError(f"{names}: the stated run.duration = {said:g} s contradicts the "
                            f"data ({duration:g} s at {rate:g} Hz)")
    signals = {"t": np.concatenate(ts)}
    for sig in IMPORTABLE:
        if sig != "t" and sig in first.signals:
            signals[sig] = np.concatenate([r.signals[sig] for r in runs])
    files = [{"file": str(r.path), "sha256": r.sha256, "t0": r.t0} for r in runs]
    cfg = cfgmod.default_config()
    for key in ("plant", "compensator", "sensors", "controller", "preset", "seed",
                "safeguard", "disturbances"):
        cfg.pop(key, None)  # a rig's: stated or unknown, never a preset's default
    cfg["run"] = {"sample_rate_hz": rate, "duration": duration}
    for section in ("sensors", "plant", "controller"):
        cfg[section] = dict(rig.get(section, {}))  # only what was stated (maybe nothing)
    cfg["reference"] = {"name": experiment or "log"}
    cfg["rig"] = _rig_record(rig)
    cfg["import"] = {"files": files,
                     "columns": {k: str(v) for k, v in cols.items()},
                     "calibration": {k: {"gain": g, "offset": o} for k, (g, o) in cal.items()},
                     "formula": "SI = gain * (raw - offset)"}
    if len(runs) == 1:
        cfg["import"].update(file=files[0]["file"], sha256=files[0]["sha256"])
    if mapping is not None:
        cfg["import"]["mapping"] = {"file": str(mapping), "sha256": logmod.sha256(mapping)}
    text = cfgmod.to_json(cfg)
    return Log(attrs={"source": "rig", "sample_rate_hz": rate,
                      "producer": f"fcls {__version__}", "title": title,
                      "compensator": "none", "config": text},
               signals=signals, units={s: SIGNAL_UNITS[s] for s in signals},
               config=json.loads(text), runs=bounds if len(runs) > 1 else None,
               run_files=files if len(runs) > 1 else None)


def _targets(paths, out, force, inputs=()):
    """[(output path, [input indexes])]: one log of every input, or one per input.

    Checked by the output layer (:func:`fcls_cli.outputs.plan`) against ``paths`` and
    the other ``inputs`` (the mapping file).
    """
    text = os.fspath(out)
    if not text:  # Path("") is the current directory
        raise UsageError("an output name is empty")
    out = Path(out)
    if out.is_dir() or text.endswith(("/", os.sep)):
        outputs.check_output_dir(out)
        seen = {}
        targets = []
        for i, src in enumerate(paths):
            target = out / f"{src.stem}.h5"
            if target in seen:
                raise UsageError(f"{paths[seen[target]]} and {src} would both be written to "
                                 f"{target}")
            seen[target] = i
            targets.append((target, [i]))
        if out.is_dir():
            outputs.plan([t for t, _ in targets], [*paths, *inputs], force, [out])
    else:
        outputs.plan([out], [*paths, *inputs], force)
        targets = [(out, list(range(len(paths))))]
    return targets


def import_files(paths, out, columns=None, calibration=None, rate=None, mapping=None,
                 experiment=None, title="", force=False, sets=()):
    """Import rig exports into logs; return ``[(path, Log)]`` as written and read back.

    Parameters
    ----------
    paths : list of path-like
        ``.csv``/``.txt``/``.dat`` (delimited or whitespace, optional header, optional
        UTF-8 BOM) or ``.mat`` files.
    out : path-like
        One log holding every file as a run (``/runs``); or, if ``out`` is an existing
        directory or ends with ``/``, one log per file, ``out/STEM.h5``.
    columns : dict, optional
        Signal -> column (name, index, or for .mat a variable / ``VAR:INDEX``).
    calibration : dict, optional
        Signal -> (gain, offset): ``SI = gain * (raw - offset)``.
    rate : float, optional
        Sample rate in Hz (``run.sample_rate_hz``; without a ``t`` column the default
        is 1000, with one it must agree with ``t``).
    mapping : path-like, optional
        A TOML file (:func:`load_mapping`), overridden by the explicit arguments.
    experiment : str, optional
        The identification experiment the files hold (one of ``EXPERIMENTS``).
    sets : iterable of str
        ``SECTION.KEY=VALUE`` for the rig description (overrides the mapping).

    Raises
    ------
    UsageError
        Options, mapping or outputs (exit 2).
    DataError
        An input file (exit 1). Nothing is written on any error.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise UsageError("no input file")
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise UsageError(f"--rate must be a finite number > 0 (Hz), got {rate:g}")
    if experiment is not None and experiment not in EXPERIMENTS:
        raise UsageError(f"--experiment {experiment!r}: choose one of {', '.join(EXPERIMENTS)}")
    m = load_mapping(mapping) if mapping is not None else Mapping()
    cols = {**m.columns, **{_signal(k, "--columns"): v for k, v in (columns or {}).items()}}
    cal = {**m.calibration, **{_signal(k, "--calibration"): v
                               for k, v in (calibration or {}).items()}}
    if not cols:
        raise UsageError("no column map: give --columns or --mapping")
    missing = [s for s in NEEDED if s not in cols]
    if missing:
        raise UsageError(f"the column map has no {', '.join(missing)}")
    rig = {s: dict(v) for s, v in m.rig.items()}
    rate_source = f"{m.path}" if "sample_rate_hz" in rig.get("run", {}) else None
    for section, values in parse_sets(sets).items():
        rig.setdefault(section, {}).update(rig_values(section, values, "--set"))
        if "sample_rate_hz" in values:
            rate_source = "--set"
    if rate is not None:
        rig.setdefault("run", {})["sample_rate_hz"] = float(rate)
        rate_source = "--rate"
    _check_rig(rig)
    targets = _targets(paths, out, force, [mapping])
    validate.import_estimate(paths)
    delimiter = m.options.get("delimiter")
    runs = [_read_run(p, cols, cal, delimiter) for p in paths]
    logs = {target: _assemble([runs[i] for i in idx], rig, rate_source, cols, cal, experiment,
                              title, m.path)
            for target, idx in targets}
    out_dir = targets[0][0].parent if len(targets) > 1 or targets[0][0] != Path(out) else None
    created = out_dir is not None and not out_dir.exists()
    back = logmod.write_logs(logs, force=force, dirs=[out_dir] if created else [])
    return list(back.items())


def import_file(path, out, columns=None, calibration=None, rate=None, mapping=None,
                experiment=None, title="", force=False, sets=()):
    """Import one rig export to one log; return the Log written (see :func:`import_files`)."""
    return import_files([path], out, columns, calibration, rate, mapping, experiment, title,
                        force, sets)[0][1]
