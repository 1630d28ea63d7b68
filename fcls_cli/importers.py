"""``fcls import``: rig exports (delimited text, MATLAB .mat) -> logs.

Each log signal comes from one column (by header name or 0-based index; for a
``.mat`` file a variable, or ``VAR:INDEX`` for a column of a matrix), converted to
SI at the motor shaft by ``SI = gain * (raw - offset)``, the form of the rig's
sensor settings (thesis Appendix B: position gain 0.000757545, offset 22610; tacho
gain -4.226288, offset -0.0022; force gain 200, offset -0.243). The calibration,
the column map and the source file's SHA-256 are recorded in the log's config.
``v_ref``, ``u_fb`` and ``u_comp`` may be absent: ``identify`` needs ``t, u, x_m,
v_m``; ``compensate`` and ``report`` need ``v_ref`` as well.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fcls_cli import __version__
from fcls_cli import log as logmod
from fcls_cli.config import default_config, read_toml, to_json
from fcls_cli.errors import DataError, UsageError
from fcls_cli.log import SIGNAL_UNITS, Log

IMPORTABLE = ("t", "x_m", "v_m", "u", "v_ref", "u_fb", "u_comp", "x_ref", "a_ref", "force")
NEEDED = ("x_m", "v_m", "u")


def parse_columns(text):
    """``t,x_m,v_m,u`` -> {signal: column index}; ``x_m=pos,u=3`` -> names or indexes."""
    out = {}
    for i, item in enumerate(p.strip() for p in text.split(",")):
        if not item:
            continue
        sig, eq, col = item.partition("=")
        col = col.strip() if eq else i
        if isinstance(col, str) and col.isdigit():
            col = int(col)
        out[sig.strip()] = col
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
            out[sig.strip()] = (float(parts[0]), float(parts[1]))
        except ValueError:
            raise UsageError(f"--calibration {item!r}: GAIN and OFFSET must be numbers") from None
    return out


def load_mapping(path):
    """A TOML mapping file: ``[columns]``, ``[calibration.SIGNAL]`` gain/offset, ``[import]``."""
    doc = read_toml(path)
    cols = doc.get("columns", {})
    cal = {k: (float(v.get("gain", 1.0)), float(v.get("offset", 0.0)))
           for k, v in doc.get("calibration", {}).items() if isinstance(v, dict)}
    opts = doc.get("import", {})
    return cols, cal, opts


def _read_text(path, delimiter):
    try:
        with open(path, encoding="utf-8") as fh:
            first = fh.readline()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read as text ({exc})") from None
    if delimiter is None:
        delimiter = "," if "," in first else (";" if ";" in first else None)
    tokens = first.replace(",", " ").replace(";", " ").split()
    try:
        [float(x) for x in tokens]
        header = None
    except ValueError:
        header = [h.strip() for h in (first.split(delimiter) if delimiter else first.split())]
    try:
        data = np.loadtxt(path, delimiter=delimiter, skiprows=1 if header else 0, ndmin=2,
                          dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: columns do not parse as numbers ({exc})") from None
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
    if header is None or col not in header:
        raise DataError(f"{path}: no column {col!r} for {signal} (columns: "
                        f"{', '.join(header or [])})")
    return data[:, header.index(col)]


def _read_mat(path, columns):
    from scipy.io import loadmat

    try:
        mat = loadmat(path)
    except (ValueError, OSError, NotImplementedError) as exc:
        raise DataError(f"{path}: not a readable MATLAB file ({exc})") from None
    out = {}
    for signal, col in columns.items():
        name, _, idx = str(col).partition(":")
        if name not in mat:
            raise DataError(f"{path}: no variable {name!r} for {signal}")
        arr = np.asarray(mat[name], dtype=np.float64)
        if idx:
            arr = arr[:, int(idx)] if arr.ndim == 2 else arr
        out[signal] = arr.reshape(-1)
    return out


def import_file(path, out, columns=None, calibration=None, rate=None, mapping=None,
                experiment=None, title="", force=False):
    """Import a rig export to a log; return the Log written.

    Parameters
    ----------
    path : path-like
        ``.csv``/``.txt``/``.dat`` (delimited or whitespace) or ``.mat``.
    out : path-like
    columns : dict, optional
        Signal -> column (name, index, or for .mat a variable / ``VAR:INDEX``).
    calibration : dict, optional
        Signal -> (gain, offset): ``SI = gain * (raw - offset)``.
    rate : float, optional
        Sample rate in Hz when there is no ``t`` column (default 1000).
    mapping : path-like, optional
        A TOML file with the same (overridden by the explicit arguments).
    experiment : str, optional
        The identification experiment the file holds (recorded in the config).
    """
    path = Path(path)
    logmod.check_output(out, force)
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    cols, cal, opts = ({}, {}, {}) if mapping is None else load_mapping(mapping)
    cols = {**cols, **(columns or {})}
    cal = {**cal, **(calibration or {})}
    rate = rate or opts.get("rate_hz")
    if not cols:
        raise UsageError("no column map: give --columns or --mapping")
    for sig in list(cols) + list(cal):
        if sig not in IMPORTABLE:
            raise UsageError(f"unknown signal {sig!r}; importable: {', '.join(IMPORTABLE)}")
    missing = [s for s in NEEDED if s not in cols]
    if missing:
        raise UsageError(f"the column map has no {', '.join(missing)}")
    if path.suffix.lower() == ".mat":
        raw = _read_mat(path, cols)
    else:
        header, data = _read_text(path, opts.get("delimiter"))
        raw = {s: _column(path, header, data, s, c) for s, c in cols.items()}
    lengths = {len(v) for v in raw.values()}
    if len(lengths) != 1:
        raise DataError(f"{path}: the columns have different lengths")
    signals = {}
    for sig, values in raw.items():
        gain, offset = cal.get(sig, (1.0, 0.0))
        signals[sig] = gain * (np.asarray(values, np.float64) - offset)
    n = lengths.pop()
    if n < 2:
        raise DataError(f"{path}: fewer than 2 samples")
    for sig, v in signals.items():
        if not np.all(np.isfinite(v)):
            raise DataError(f"{path}: {sig} has a non-finite value at sample "
                            f"{int(np.flatnonzero(~np.isfinite(v))[0])}")
    if "t" in signals:
        dt = np.diff(signals["t"])
        if np.any(dt <= 0):
            raise DataError(f"{path}: t is not increasing")
        rate_hz = float(1.0 / np.median(dt))
    else:
        rate_hz = float(rate or 1000.0)
        if rate_hz <= 0:
            raise UsageError("--rate must be > 0")
        signals["t"] = np.arange(n) / rate_hz
    cfg = default_config()
    cfg["run"]["sample_rate_hz"] = rate_hz
    cfg["run"]["duration"] = n / rate_hz
    cfg["reference"] = {"name": experiment or "log"}
    for key in ("plant", "compensator", "sensors"):  # unknown for a rig: not defaults
        cfg.pop(key, None)
    cfg["import"] = {"file": str(path), "sha256": logmod.sha256(path),
                     "columns": {k: str(v) for k, v in cols.items()},
                     "calibration": {k: {"gain": g, "offset": o} for k, (g, o) in cal.items()},
                     "formula": "SI = gain * (raw - offset)"}
    order = ["t"] + [s for s in IMPORTABLE if s != "t" and s in signals]
    log = Log(attrs={"source": "rig", "sample_rate_hz": rate_hz,
                     "producer": f"fcls {__version__}", "title": title,
                     "compensator": "none", "config": to_json(cfg)},
              signals={s: signals[s] for s in order}, units={s: SIGNAL_UNITS[s] for s in order},
              config=json.loads(to_json(cfg)))
    log.to_hdf5(out)
    return logmod.read_log(out)  # what was written is valid, by the reader's own rules
