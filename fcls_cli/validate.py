"""The one validation layer for values that do not come through a :class:`~fcls_cli.schema.Param`.

Command-line numbers (``--v-min``, ``--zeta``, ``--pre``, ``--period``, ``--assume``,
...) and the size of the work a command is asked for are checked here, before any
work starts: finite, in range, of the right type, the option or key named in the
message (exit 2).

Memory: a command's peak memory is estimated up front from the samples it will hold
(:func:`simulation_estimate`, :func:`compensate_estimate`) and refused with exit 2
and the estimate above the limit: ``FCLS_MEMORY_LIMIT`` (bytes, or with a K, M, G
suffix; default 8G, below the memory of the machines the tool is used on and far
above any run of the thesis: a 20-s run needs about 5 MB).
"""

from __future__ import annotations

import math
import os
import re

from fcls_cli.errors import UsageError

MEMORY_ENV = "FCLS_MEMORY_LIMIT"
DEFAULT_MEMORY_LIMIT = 8 << 30
# Bytes a simulation holds per sample: 11 logged signals, the compensator traces and
# the work arrays of the loop, measured (0.8 GB per simulated hour at 1 kHz) and rounded up.
BYTES_PER_SAMPLE = 256
MIN_SAMPLES = 2
# Runs longer than this (about 33 minutes at 1 kHz) are streamed to their log in chunks.
STREAM_SAMPLES = 2_000_000
STREAM_CHUNK = 200_000
SAMPLES_ENV = "FCLS_MAX_SAMPLES"
DEFAULT_MAX_SAMPLES = 10**9
POINTS_ENV = "FCLS_MAX_POINTS"
DEFAULT_MAX_POINTS = 10**6  # issue #14's robust study (7 x 100 x 1000 + baselines): 0.8 M
_SUFFIX = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def number(name, value, low=None, high=None, strict_low=False, strict_high=False,
           integer=False):
    """Check one numeric value named ``name``; return it (float, or int with ``integer``)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"{name}: must be a number, got {_show(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise UsageError(f"{name}: must be a finite number, got {value!r}")
    if integer and isinstance(value, float):
        if not value.is_integer():
            raise UsageError(f"{name}: must be an integer, got {value!r}")
        value = int(value)
    if low is not None and (value <= low if strict_low else value < low):
        raise UsageError(f"{name}: must be {'>' if strict_low else '>='} {low:g}, "
                         f"got {value:g}")
    if high is not None and (value >= high if strict_high else value > high):
        raise UsageError(f"{name}: must be {'<' if strict_high else '<='} {high:g}, "
                         f"got {value:g}")
    return value


def optional_number(name, value, **bounds):
    """:func:`number` unless ``value`` is None."""
    return None if value is None else number(name, value, **bounds)


def _show(value, limit=200):
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def assumptions(items):
    """``--assume KEY=VALUE`` strings: a key, and a finite number > 0; return them."""
    seen = set()
    values = {}
    for item in items:
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise UsageError(f"--assume {_show(item)}: expected KEY=VALUE")
        if key in seen:
            raise UsageError(f"--assume {key}: given twice")
        seen.add(key)
        try:
            x = float(value)
        except ValueError:
            raise UsageError(f"--assume {key}: {_show(value.strip())} is not a number") from None
        number(f"--assume {key}", x, low=0.0, strict_low=True)
        values[key] = x
    # a pair of assumed levels that is not physical is refused too (a plant with Fs < Fc
    # would be written as given)
    for fs, fc in (("Fs", "Fc"), ("Fs_pos", "Fc_pos"), ("Fs_neg", "Fc_neg")):
        if fs in values and fc in values and values[fs] < values[fc]:
            raise UsageError(f"--assume {fs}={values[fs]:g} is below --assume {fc}="
                             f"{values[fc]:g}: need Fs >= Fc")
    return list(items)


_EMPTY = {"name": "{option}: the name is empty",
          "value": "{option}: the value is empty",
          "file": "{option}: the file name is empty",
          "dir": "{option}: the directory name is empty",
          "input": "an input file name is empty ({option})"}


def nonempty(*options):
    """Refuse an empty value of an option that takes a name, a value or a path.

    ``--reference ''`` or ``--params ''`` would otherwise read as the option not given
    (the default), and an empty path as the current directory.

    Parameters
    ----------
    *options : tuple
        ``(option, value, kind)``: ``value`` None (not given), a string or path, or a
        sequence of them (a repeatable option or an argument taking several);
        ``kind`` one of ``name``, ``value`` (blank counts as empty), ``file``,
        ``dir`` or ``input`` (only ``""`` is empty: a blank is a valid file name).

    Raises
    ------
    UsageError
        Naming the option (exit 2).
    """
    for option, value, kind in options:
        if value is None:
            continue
        items = (value,) if isinstance(value, str | bytes | os.PathLike) else value
        for item in items:
            text = os.fsdecode(item) if isinstance(item, bytes) else os.fspath(item)
            if (text.strip() if kind in ("name", "value") else text) == "":
                raise UsageError(_EMPTY[kind].format(option=option))


def memory_limit():
    """The memory limit in bytes (``FCLS_MEMORY_LIMIT``, default 8 GiB)."""
    text = os.environ.get(MEMORY_ENV, "").strip()
    if not text:
        return DEFAULT_MEMORY_LIMIT
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?", text, re.IGNORECASE)
    if not m:
        raise UsageError(f"{MEMORY_ENV}={_show(text)}: expected bytes, or a number with "
                         "K, M, G or T")
    return int(float(m.group(1)) * _SUFFIX[m.group(2).upper()])


def _size(nbytes):
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes / 1e3:.3g} kB"


def check_memory(nbytes, what):
    """Refuse (exit 2, with the estimate) work estimated above :func:`memory_limit`."""
    limit = memory_limit()
    if not nbytes <= limit:
        shown = _size(nbytes) if math.isfinite(nbytes) else "unbounded"
        raise UsageError(f"{what} would need about {shown} of memory, above the limit of "
                         f"{_size(limit)} ({MEMORY_ENV} sets it)")


def run_samples(duration, rate, what="the run"):
    """Samples of a run of ``duration`` s at ``rate`` Hz (checked: at least 2, finite)."""
    n = duration * rate
    if not math.isfinite(n):
        raise UsageError(f"{what}: run.duration x run.sample_rate_hz is not finite")
    if round(n) < MIN_SAMPLES:
        raise UsageError(f"{what}: run.duration = {duration:g} s at {rate:g} Hz is "
                         f"{round(n)} sample(s); need at least {MIN_SAMPLES}")
    return int(round(n))


def streams(cfg):
    """Whether a simulation of ``cfg`` is long enough to be streamed (over
    ``STREAM_SAMPLES`` samples; its reference must allow it, :func:`fcls_cli.loop.can_stream`)."""
    return cfg["run"]["duration"] * cfg["run"]["sample_rate_hz"] > STREAM_SAMPLES


EPOCH_ENV = "SOURCE_DATE_EPOCH"
MAX_EPOCH = 253402300799  # 9999-12-31T23:59:59Z, the last time an ISO 8601 stamp holds


def source_date_epoch():
    """``SOURCE_DATE_EPOCH`` (the reproducible-builds convention: every timestamp the tool
    writes is this time) as whole seconds since 1970, or None where it is unset or
    empty; anything else is refused (exit 2) before any work, never ignored."""
    text = os.environ.get(EPOCH_ENV, "").strip()
    if not text:
        return None
    if not (text.isascii() and text.isdigit()) or int(text) > MAX_EPOCH:
        raise UsageError(f"{EPOCH_ENV}={_show(text)}: expected whole seconds since "
                         f"1970-01-01 UTC, from 0 to {MAX_EPOCH}")
    return int(text)


def max_samples():
    """The run-length limit in samples (``FCLS_MAX_SAMPLES``, default 10**9)."""
    text = os.environ.get(SAMPLES_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_SAMPLES
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= MIN_SAMPLES):
        raise UsageError(f"{SAMPLES_ENV}={_show(text)}: expected a number of samples >= 2")
    return int(value)


def max_points():
    """A sweep's size limit in points (``FCLS_MAX_POINTS``, default 10**6)."""
    text = os.environ.get(POINTS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_POINTS
    if not (text.isascii() and text.isdigit()) or int(text) < 1:
        raise UsageError(f"{POINTS_ENV}={_show(text)}: expected a whole number of points >= 1")
    return int(text)


def simulation_estimate(cfg):
    """``(samples, bytes)`` a simulation of ``cfg`` will hold; checked against the limits.

    A streamed run (long, with a generated reference) holds one chunk at a time, so its
    memory does not grow with its length; every run is limited to :func:`max_samples`.
    """
    from fcls_cli.loop import STREAMED_REFERENCES

    run = cfg["run"]
    n = run_samples(run["duration"], run["sample_rate_hz"])
    limit = max_samples()
    if n > limit:
        raise UsageError(f"a run of {n if n < 10**15 else float(n):.4g} samples "
                         f"({run['duration']:g} s at {run['sample_rate_hz']:g} Hz) is above "
                         f"the run-length limit of {limit:.4g} samples ({SAMPLES_ENV} sets it)")
    streamed = streams(cfg) and cfg["reference"]["name"] in STREAMED_REFERENCES
    nbytes = float(min(n, STREAM_CHUNK) if streamed else n) * BYTES_PER_SAMPLE
    count = f"{n:,}" if n < 10**15 else f"{float(n):.3g}"
    check_memory(nbytes, f"a run of {count} samples ({run['duration']:g} s at "
                         f"{run['sample_rate_hz']:g} Hz)")
    return n, nbytes


def compensate_estimate(n_log, train_samples):
    """Bytes ``compensate`` will hold: the log, one replay at a time, the training run."""
    nbytes = float(n_log) * BYTES_PER_SAMPLE * 2 + float(train_samples) * BYTES_PER_SAMPLE
    check_memory(nbytes, f"compensate over {n_log:,} logged samples"
                 + (f" with {train_samples:,.0f} training samples" if train_samples else ""))
    return nbytes


def identify_options(v_min, forgetting, zeta, assumed):
    """The numeric options of ``identify``."""
    number("--v-min", v_min, low=0.0, strict_low=True)
    number("--forgetting", forgetting, low=0.0, high=1.0, strict_low=True)
    if zeta is not None:
        number("--zeta", zeta, low=0.0, strict_low=True)
    assumptions(assumed)


MAX_RESAMPLES = 10**6


def report_options(pre, post, stuck_threshold, warmup, ci_level=0.95, resamples=2000):
    """The numeric options of ``report``."""
    number("--pre", pre, low=0.0)
    number("--post", post, low=0.0, strict_low=True)
    number("--stuck-threshold", stuck_threshold, low=0.0)
    number("--warmup", warmup, low=0.0, high=1.0, strict_high=True)
    number("--ci-level", ci_level, low=0.0, high=1.0, strict_low=True, strict_high=True)
    # at most MAX_RESAMPLES: each holds every reversal's index (8 bytes each) at once;
    # the default (0, the exact distribution) needs no resampling at all
    number("--resamples", resamples, low=100, high=MAX_RESAMPLES, integer=True)


def compensate_options(train_periods, period, run):
    """The numeric options of ``compensate``."""
    optional_number("--train-periods", train_periods, low=0, integer=True)
    optional_number("--period", period, low=0.0, strict_low=True)
    optional_number("--run", run, low=1, integer=True)


# Bytes one worker process of a sweep holds: the interpreter with numpy, numba and the
# compiled loop (about 90 MB measured) and one point's run, rounded up.
WORKER_BYTES = 128 << 20


def sweep_workers(workers=None, scheduler=None):
    """``--workers N`` / ``--scheduler local:N``: N >= 1, and N worker processes within
    the memory limit (10**8 workers would start processes until the machine stops)."""
    if workers is not None and scheduler:
        raise UsageError("--workers and --scheduler: give one (Dask's workers are its own)")
    n, what = workers, "--workers"
    if scheduler:
        m = re.fullmatch(r"local:(\d+)", scheduler.strip())
        n, what = (int(m.group(1)), f"--scheduler {scheduler.strip()}") if m else (None, "")
    if n is None:
        return
    number(what, n, low=1, integer=True)
    check_memory(float(n) * WORKER_BYTES, f"{what}: {n:,} worker processes (about "
                 f"{WORKER_BYTES >> 20} MB each)")


# Bytes an import holds per byte of its input files (text parsed into float64
# columns and the log written from them; measured at about 4).
IMPORT_BYTES_PER_BYTE = 6


def import_estimate(paths):
    """Bytes ``import`` will hold for ``paths`` (from their sizes); checked against the limit."""
    total = 0
    for p in paths:
        try:
            total += os.stat(p).st_size
        except OSError:
            continue  # the reader names it
    nbytes = float(total) * IMPORT_BYTES_PER_BYTE
    check_memory(nbytes, f"importing {len(paths)} file(s) of {_size(total)}")
    return nbytes
