"""The study's durable results store (a journal) and its results table.

The journal ``STUDY/journal.jsonl`` holds one JSON line per finished point (its
metrics, and a baseline's reversal bumps), appended with one ``write`` and fsynced
before the point counts as done: a point is never lost once reported done, and a line
cut by a kill (no final newline) is dropped when the journal is opened again, so the
point is simply run again. Reading keeps the first line of a point, so no point is ever
duplicated. The journal is an append store, not an output of the output layer: the
table, the HDF5 file and the report are written through :mod:`fcls_cli.outputs`.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
from pathlib import Path

import h5py
import numpy as np

from fcls_cli import outputs
from fcls_cli.errors import DataError
from fcls_cli.sweep.worker import ROW_METRICS

JOURNAL = "journal.jsonl"


class Journal:
    """Append-only, fsynced record of finished points."""

    def __init__(self, path):
        self.path = Path(path)

    def read(self):
        """``{point index: {"row": metrics, "bumps": list or None}}``; a torn last line is
        cut off the file (it is the point being written when the sweep was killed)."""
        done = {}
        if not self.path.exists():
            return done
        try:
            data = self.path.read_bytes()
        except OSError as exc:
            raise DataError(f"{self.path}: cannot read the journal ({exc.strerror})") from None
        end = data.rfind(b"\n") + 1
        if end < len(data):  # a line cut by a kill: not a finished point
            with open(self.path, "r+b") as fh:
                fh.truncate(end)
                os.fsync(fh.fileno())
        for n, line in enumerate(data[:end].splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                index = int(rec["point"])
                rec["row"]
            except (ValueError, KeyError, TypeError):
                raise DataError(f"{self.path}: line {n} is not a journal record; remove the "
                                "study directory or use --force to start over") from None
            done.setdefault(index, {"row": rec["row"], "bumps": rec.get("bumps")})
        return done

    def append(self, index, row, bumps=None):
        """Record one finished point durably (one write, then fsync)."""
        line = json.dumps({"point": index, "row": row, "bumps": bumps},
                          separators=(",", ":")) + "\n"
        data = line.encode("utf-8")
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
            try:
                if os.write(fd, data) != len(data):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:  # a full disk: the journal named, not "standard output"
            raise outputs.OutputError(f"{outputs.shown(self.path)}: cannot write "
                                      f"({exc.strerror or type(exc).__name__})") from None

    def holds_points(self):
        """Whether the journal holds a finished point (a complete line)."""
        try:
            with open(self.path, "rb") as fh:
                return b"\n" in fh.read(1 << 16)
        except OSError:
            return False

    def remove(self):
        if self.path.exists():
            self.path.unlink()


def columns(spec, points):
    """The table's columns, in order."""
    plant_keys = sorted({k for p in points for k in p.plant})
    return ["point", "group", "scenario", "plant_draw", "label", "compensator",
            *spec.swept_keys(), *[f"plant.{k}" for k in plant_keys], "seed", *ROW_METRICS,
            "command"]


def table_rows(spec, points, done, commands):
    """One dict per point (in point order) of the table's columns."""
    cols = columns(spec, points)
    rows = []
    for p in points:
        r = {"point": p.index, "group": p.group, "scenario": p.scenario,
             "plant_draw": p.plant_draw, "label": p.label, "compensator": p.compensator,
             "seed": p.seed, "command": commands[p.index]}
        for k in spec.swept_keys():
            r[k] = p.settings.get(k)
        for k, v in p.plant.items():
            r[f"plant.{k}"] = v
        r.update(done[p.index]["row"])
        rows.append({c: r.get(c) for c in cols})
    return cols, rows


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def csv_text(cols, rows):
    """The table as CSV (floats as ``repr``: exact; empty = none)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r[c]) for c in cols])
    return buf.getvalue()


def _column_array(values):
    kinds = {type(v) for v in values if v is not None}
    if kinds and kinds <= {bool}:
        return np.array([bool(v) for v in values])
    if kinds and kinds <= {int} and None not in values:
        return np.array(values, dtype=np.int64)
    if kinds and kinds <= {int, float}:
        return np.array([math.nan if v is None else float(v) for v in values])
    return np.array([_cell(v) for v in values], dtype=h5py.string_dtype())


def stage_hdf5(tx, path, cols, rows, attrs):
    """Stage the table as HDF5: ``/results/<column>`` datasets (numbers with NaN for
    none, text as UTF-8), the column order and ``attrs`` (spec, rule) as attributes."""

    def write(fh):
        with h5py.File(outputs.guarded(fh), "w") as f:
            g = f.create_group("results")
            g.attrs["columns"] = json.dumps(cols)
            for k, v in attrs.items():
                f.attrs[k] = v
            for c in cols:
                g.create_dataset(c, data=_column_array([r[c] for r in rows]))

    return tx.stage(path, write)


def read_hdf5(path):
    """``{column: array}`` of a results table written by :func:`stage_hdf5`."""
    with h5py.File(path, "r") as f:
        g = f["results"]
        cols = json.loads(g.attrs["columns"])
        return {c: g[c][()] for c in cols}
