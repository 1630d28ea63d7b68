"""Report data: plain objects built from logs (no HTML, no plotting).

Logs are read one at a time and reduced to a :class:`RunEntry` (metrics,
estimates, provenance) and a :class:`PlotData` (decimated arrays), so a report
over long logs holds only one log's signals at a time.

Logs are grouped into scenarios: same reference samples, plant (with sensors
and disturbances) and PI settings. Logs that differ are never compared: they go
to separate scenarios, each saying what differs.
"""

from __future__ import annotations

import json
import math
import re
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np

from fcls_cli import __version__, interrupt
from fcls_cli import log as logmod
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import SECTIONS
from fcls_cli.errors import DataError, UsageError
from fcls_cli.health import HealthThresholds, failures, run_health
from fcls_cli.metrics import (
    CI_MIN_VALUES,
    MetricOptions,
    bootstrap_ratio_ci,
    evaluated_values,
    run_metrics,
)
from fcls_cli.replay import _generator

ENVELOPE_BINS = 1500
SCATTER_POINTS = 4000
TRACE_POINTS = 3000
REFERENCE_HEAD = 5000  # samples of v_ref that identify a reference
ZOOM_CANDIDATES = 8  # reversal windows kept per log for the zoom figure
NEAR_ZERO = 4.0  # rad/s: the compensation figure's low-velocity panel
# controller keys that define the PI loop (comp_rate is how a compensator is evaluated)
PI_KEYS = ("K", "tau_I", "anti_windup", "tame_I", "u_min", "u_max", "delay", "Kx")
# fixed colours: one per compensator, the same in every report; a variant (a label that
# is not a compensator's name) gets one of VARIANT_COLORS by a hash of its label
COMPENSATOR_COLORS = {
    "none": "#222222", "fixed": "#8c564b", "coulomb": "#1f77b4", "lugre1": "#2ca02c",
    "lugre4": "#d62728", "lugre4_robust": "#9467bd", "lfffc": "#ff7f0e", "lfffc2": "#e377c2",
}
VARIANT_COLORS = ("#17becf", "#bcbd22", "#aec7e8", "#ff9896", "#637939", "#b5cf6b",
                  "#bd9e39", "#fdae6b", "#969696", "#1b9e77", "#e7298a", "#e6ab02",
                  "#fc8d62")
# Decision: each at least 30 (CIE76 Delta E, Lab) from every compensator's own colour and
# 18 from each other, lightness at most 80 (a line on white); the earlier palette had
# #3182bd 4.6 from coulomb's and #8c6d31 27 from fixed's (a reviewer could not tell them
# apart). tests/test_report_data.py::test_variant_colours_are_far_from_the_compensators
DUPLICATE_STYLES = ("--", "-.", (0, (1, 1)), (0, (5, 1, 1, 1, 1, 1)))
PLANT_KEYS = ("J", "Km", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Fc_pos", "Fc_neg",
              "Fs_pos", "Fs_neg", "vs_pos", "vs_neg", "sigma2_pos", "sigma2_neg", "model")


@dataclass
class PlotData:
    """Decimated arrays of one run for the figures."""

    windows: dict = field(default_factory=dict)  # reversal t -> (t - t_r, v_ref, v_m)
    zoom_t: np.ndarray | None = None  # the scenario's chosen reversal, time relative to it
    zoom_v_ref: np.ndarray | None = None
    zoom_v_m: np.ndarray | None = None
    env_t: np.ndarray | None = None  # error envelope over the whole run
    env_lo: np.ndarray | None = None
    env_hi: np.ndarray | None = None
    comp_v: np.ndarray | None = None  # compensation against velocity
    comp_u: np.ndarray | None = None
    near_v: np.ndarray | None = None  # the same for |v_ref| < NEAR_ZERO only
    near_u: np.ndarray | None = None
    traces: dict = field(default_factory=dict)  # name -> (t, values, units)
    period_t: np.ndarray | None = None
    period_bump: np.ndarray | None = None
    train_bump: np.ndarray | None = None
    # per direction: (time from the reversal, median, q25, q75) of the error over the
    # evaluated reversals, each in the full window [-pre, +post]
    rev_env: dict = field(default_factory=dict)


@dataclass
class RunEntry:
    """One log in a scenario: what the summary table and provenance show."""

    label: str
    compensator: str
    family: str
    path: str
    sha256: str
    source: str
    title: str
    created_utc: str
    samples: int
    duration: float
    events: list
    training: dict | None
    metrics: dict
    estimates: list  # (name, final value, units)
    config: dict
    factor: float | None = None
    plot: PlotData = field(default_factory=PlotData, repr=False)
    replay_of: str | None = None  # "replay of rig log FILE (run N) on the plant ..."
    assumed: str | None = None  # what a rig log's replay assumed
    not_run: dict = field(default_factory=dict)  # label -> reason (from the replay record)
    health: list = field(default_factory=list)  # Check objects (fcls_cli.health)
    factor_ci: tuple | None = None  # bootstrap interval of the factor
    factor_true: float | None = None  # the factor on the true velocity's bumps
    factor_true_ci: tuple | None = None  # ... and its bootstrap interval
    factor_dir: dict = field(default_factory=dict)  # "+"/"-" -> (factor, lo, hi)
    color: str = "#000000"
    linestyle: str = "-"  # a repeated label's runs differ in line style as well
    corners: int = 0  # evaluated reversals whose window holds a reference corner
    cuts: int = 0  # evaluated reversals whose window was cut before the next corner
    # why this run's factors are no result: "flagged" (the run) and/or "baseline flagged"
    factor_marks: list = field(default_factory=list)

    @property
    def flags(self):
        """Why the run is flagged (failed health checks), one text each."""
        return failures(self.health)

    @property
    def flagged(self):
        """Whether the run failed a health check (or stopped)."""
        return bool(self.flags)

    @property
    def health_cells(self):
        """The health table's cells: column -> ``(value, failed)`` or None.

        ``estimate trend`` and ``estimate growth`` are the worst over the run's
        estimates; values are fractions (saturation, beyond range, trend) or ratios.
        """
        cols = {"saturation": None, "beyond_range": None, "estimate trend": None,
                "estimate growth": None, "learning curve": None, "bump trend": None,
                "moved": None}
        for c in self.health:
            col = ("estimate trend" if c.name.startswith("estimate ") else
                   "estimate growth" if c.name.startswith("growth ") else c.name)
            if col not in cols:
                continue
            old = cols[col]
            if old is None or (c.failed, c.value) > (old[1], old[0]):
                cols[col] = (c.value, c.failed)
        return cols

    @property
    def trained_text(self):
        """``trained N periods``, or where the training stopped (the safeguard)."""
        tr = self.training or {}
        n = tr.get("train_periods", 0)
        halted = tr.get("stopped")
        if isinstance(halted, dict):
            return (f"training of {n} periods stopped at t = {halted.get('t', 0.0):.3f} s "
                    f"(period {halted.get('period')}: {halted.get('reason')})")
        return f"trained {n} periods"

    @property
    def shown_label(self):
        """The label as the figures show it: flagged runs say so."""
        return f"{self.label} [flagged]" if self.flagged else self.label

    @property
    def diverged(self):
        """``"diverged at t = ... s: reason"`` or None."""
        if not self.events:
            return None
        ev = self.events[0]
        return f"stopped at t = {ev['t']:.3f} s ({ev['reason']})"

    def stat(self, metric, key="median", direction=None):
        """A summary statistic of a metric, or None."""
        src = self.metrics["by_direction"][direction] if direction else self.metrics["summary"]
        s = src.get(metric)
        return None if s is None else s.get(key)


@dataclass
class Scenario:
    """A set of comparable runs."""

    index: int
    key: dict
    description: list  # (label, text) rows
    entries: list
    baseline: str
    notes: list = field(default_factory=list)
    differs: list = field(default_factory=list)  # why this is not compared with scenario 1
    figures: dict = field(default_factory=dict)  # name -> data URI (filled by figures)
    # name -> {"shared": labels, "flagged": labels, "own": labels}: which runs each kind
    # of axes shows (filled by figures); flagged runs are never on "shared" axes
    figure_runs: dict = field(default_factory=dict)
    baseline_flags: list = field(default_factory=list)  # why the baseline is flagged
    zoom_reversal: float | None = None
    thesis: dict = field(default_factory=dict)
    replays: list = field(default_factory=list)  # what the runs replay, one line each
    not_run: dict = field(default_factory=dict)  # label -> why it was not run
    ranking: list = field(default_factory=list)  # "A is better than B" statements
    has_true: bool = False  # some run has bumps on the true velocity
    # the windows actually used over the evaluated reversals: pre, the shortest and the
    # longest end after the reversal, s, and how many of how many were cut at a corner
    window: dict = field(default_factory=dict)

    @property
    def has_corners(self):
        """Some evaluated window was cut at, or holds, a reference corner."""
        return any(e.cuts or e.corners for e in self.entries)

    @property
    def flagged(self):
        """``(label, reasons)`` of every flagged run."""
        return [(e.label, e.flags) for e in self.entries if e.flagged]

    @property
    def healthy(self):
        """The runs that passed every health check."""
        return [e for e in self.entries if not e.flagged]


@dataclass
class Report:
    """Everything the template shows."""

    title: str
    scenarios: list
    inputs: list  # (path, sha256)
    version: str
    command: str
    generated_utc: str
    options: MetricOptions
    notes: list = field(default_factory=list)
    thresholds: HealthThresholds = field(default_factory=HealthThresholds)
    window: dict = field(default_factory=dict)  # Scenario.window over every scenario


def natural_key(path):
    """Sort key that orders ``g1, g3, g10, g100`` (numbers in names by value)."""
    p = Path(path)
    return ([int(part) if part.isdigit() else part for part in re.split(r"(\d+)", p.stem)],
            p.suffix)


def replay_order(path):
    """A replay log's place in its ``fcls compensate`` command (``config["replay"]
    ["order"]``), or None (another log, or one that cannot be read: reading it later
    says why)."""
    try:
        if not Path(path).is_file():  # a FIFO or device named *.h5: never opened here
            return None
        with h5py.File(path, "r") as f:
            cfg = json.loads(f.attrs["config"])
        order = cfg["replay"]["order"]
    except Exception:  # noqa: BLE001 - only an ordering hint
        return None
    return order if isinstance(order, int) and not isinstance(order, bool) else None


def expand_inputs(paths):
    """Files in the order given; a directory means every ``*.h5`` in it: replays of one
    ``fcls compensate`` in the order of its command (``--compensator`` as given, the
    baseline first), other logs after them in natural order (``g1, g3, g10``)."""
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            logs = sorted(p.glob("*.h5"), key=lambda q: (
                (0, o) if (o := replay_order(q)) is not None else (1, 0), natural_key(q)))
            if not logs:
                raise DataError(f"{p}: directory holds no logs (*.h5)")
            out += logs
        else:
            out.append(p)
    if not out:
        raise DataError("no logs given")
    return out


def _decimate_envelope(t, y, bins=ENVELOPE_BINS):
    n = len(y)
    if n <= 2 * bins:
        return t, y, y
    per = n // bins
    m = per * bins
    yy = y[:m].reshape(bins, per)
    return t[:m].reshape(bins, per)[:, 0], yy.min(axis=1), yy.max(axis=1)


def _thin(n, points):
    return slice(None, None, max(1, n // points))


def scenario_key(log):
    """What must be equal for two logs to be compared (besides the reference samples).

    The reference itself is compared sample by sample over the first
    ``REFERENCE_HEAD`` samples both logs have (:func:`same_reference`), so a run
    that stopped early still belongs to its scenario.
    """
    cfg = log.config or {}
    planned = cfg.get("run", {}).get("duration", log.duration)
    plant = {k: cfg.get("plant", {}).get(k) for k in PLANT_KEYS}
    pi = {k: cfg.get("controller", {}).get(k) for k in PI_KEYS}
    return {
        "reference": {"duration": planned, "sample_rate_hz": float(log.attrs["sample_rate_hz"])},
        "plant": plant,
        "controller": pi,
        "sensors": cfg.get("sensors", {}),
        "disturbances": cfg.get("disturbances", {}),
    }


def reference_head(log):
    """The first samples of ``v_ref`` that identify the reference."""
    return np.array(log.signals["v_ref"][:REFERENCE_HEAD])


def same_reference(a, b):
    """Equal reference samples over the length both heads have."""
    m = min(len(a), len(b))
    return m > 0 and np.array_equal(a[:m], b[:m])


def _describe(log):
    cfg = log.config or {}
    ref = cfg.get("reference", {})

    def generator(r):
        return r.get("name", "?") + " (" + ", ".join(
            f"{k} = {v:g}" if isinstance(v, int | float) else f"{k} = {v}"
            for k, v in r.items() if k != "name") + ")"

    if ref.get("name") == "log":
        parent = log.attrs.get("parent")
        ref_text = "replayed from a log"
        if parent:
            try:
                ref_text = f"replayed from {json.loads(parent)['path']}"
            except (ValueError, KeyError, TypeError):
                pass
        made = ((cfg.get("replay") or {}).get("parent") or {}).get("reference")
        if isinstance(made, dict) and made.get("name"):  # the log's own generator
            ref_text += f", made with {generator(made)}"
    else:
        ref_text = generator(ref)
    pl = cfg.get("plant", {})
    ctrl = cfg.get("controller", {})
    sens = cfg.get("sensors", {})
    dist = cfg.get("disturbances", {})
    ideal = {p.name: p.default for p in SECTIONS["sensors"]}
    rig = [f"{k} = {_value(v)}" for k, v in sens.items()
           if isinstance(v, int | float | str) and v != ideal.get(k, 0.0)]
    rig += [f"{k} = {v:g}" for k, v in dist.items()
            if isinstance(v, int | float) and v != 0.0]
    if dist.get("drift", "none") != "none":
        rig.append(f"drift = {dist['drift']}")
    per_dir = [f"{k} = {pl[k]:g}" for k in PLANT_KEYS if k.endswith(("_pos", "_neg"))
               and isinstance(pl.get(k), int | float)]
    return [
        ("reference", ref_text),
        ("duration", f"{log.duration:g} s at {float(log.attrs['sample_rate_hz']):g} Hz"),
        ("plant", f"{pl.get('model', '?')}: " + ", ".join(
            f"{k} = {pl[k]:g}" for k in PLANT_KEYS[:8] if isinstance(pl.get(k), int | float))
         + ("; " + ", ".join(per_dir) if per_dir else "")),
        ("PI", ", ".join(f"{k} = {ctrl[k]}" for k in PI_KEYS if k in ctrl)),
        ("rig effects", ", ".join(rig) or "none (ideal sensors)"),
    ]


def _sha(text):
    return f"sha256 {text}" if text else "sha256 unknown"


def replay_provenance(log):
    """``(replay line, assumed line, not run)`` of a replay log, from its ``parent``
    attribute and ``config["replay"]`` (written by ``fcls compensate``).

    The line says what was replayed on which plant, for example ``replay of rig log
    rig.h5 (run 2 of 3, sha256 ...) on the plant identified in params.toml (sha256
    ...)``. None for a log that is no replay.
    """
    rp = (log.config or {}).get("replay")
    if not isinstance(rp, dict) or not log.attrs.get("parent"):
        return None, None, {}
    try:
        parent = json.loads(log.attrs["parent"])
    except ValueError:
        parent = {}
    par = rp.get("parent") if isinstance(rp.get("parent"), dict) else {}
    source = par.get("source") or "a"
    what = "open-loop estimation on" if rp.get("open_loop") else "replay of"
    run = par.get("run")
    runs = par.get("runs") or 1
    inside = []
    if run is not None or runs > 1:
        origin = par.get("run_file") if isinstance(par.get("run_file"), dict) else {}
        inside.append(f"run {run if run is not None else 1} of {runs}"
                      + (f", imported from {origin['file']}" if origin.get("file") else ""))
    inside.append(_sha(parent.get("sha256") or par.get("sha256")))
    line = f"{what} {source} log {parent.get('path') or par.get('path', '?')} " \
           f"({', '.join(inside)})"
    params = rp.get("params")
    if isinstance(params, dict) and params.get("path"):
        line += f" on the plant identified in {params['path']} ({_sha(params.get('sha256'))})"
    elif not rp.get("open_loop"):
        line += " on the plant the log was simulated with"
    assumed = rp.get("assumed")
    text = None
    if isinstance(assumed, dict) and assumed:
        parts = []
        ctrl = [f"{k} = {_value(v)}" for k, v in assumed.items()
                if k.startswith(("controller.", "signals."))]
        if ctrl:
            parts.append(", ".join(ctrl))
        for sec, ideal, every in (("sensors", "ideal", "all ideal"),
                                  ("disturbances", "none", "none simulated")):
            keys = [k.split(".", 1)[1] for k in assumed if k.startswith(sec + ".")]
            if keys and set(keys) >= {p.name for p in SECTIONS.get(sec, ())}:
                parts.append(f"{sec}: none stated, {every}")
            elif keys:
                parts.append(f"{sec} {ideal}: {', '.join(keys)}")
        text = f"not stated by the {source} log, assumed: " + "; ".join(parts)
    not_run = rp.get("not_run") if isinstance(rp.get("not_run"), dict) else {}
    return line, text, {str(k): str(v) for k, v in not_run.items()}


def _value(v):
    if isinstance(v, bool):
        return str(v).lower()
    return f"{v:g}" if isinstance(v, int | float) else str(v)


def _diff(a, b, prefix=""):
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {vb!r} here, {va!r} in scenario 1")
    return out


def reference_period(log, reversals=()):
    """``(period in s, where it came from)`` of a log's reference, or ``(None, "")``.

    The period a replay recorded (``config["replay"]["period"]``), else a simulation's
    periodic generator's, else twice the median spacing of the reversals (at least 3).
    """
    cfg = log.config or {}
    rp = cfg.get("replay")
    if isinstance(rp, dict) and isinstance(rp.get("period"), dict):
        p = rp["period"].get("s")
        if isinstance(p, int | float) and not isinstance(p, bool) and p > 0.0:
            return float(p), "recorded by the replay"
    gen = _generator(log)
    if gen is not None:
        try:
            p = gen[0].build(gen[1], np.arange(2) / float(log.attrs["sample_rate_hz"])).period
        except Exception:  # noqa: BLE001 - a damaged config: fall back to the reversals
            p = None
        if p:
            return float(p), f"the {gen[0].name} generator"
    times = [r.t for r in reversals]
    if len(times) >= 3:
        return float(2.0 * np.median(np.diff(times))), "the reversals' spacing"
    return None, ""


def log_health(log, options=None, thresholds=None, path=None):
    """``(health checks, RunMetrics, training record)`` of one log (in memory): what
    :func:`entry_from_log` and ``fcls compensate``'s summary judge a run by."""
    options = options or MetricOptions()
    thresholds = thresholds or HealthThresholds()
    where = path or log.path
    log.require(["v_ref", "v_m"], "for the reversal analysis")
    s = log.signals
    t, v_ref, v_m = s["t"], s["v_ref"], s["v_m"]
    cfg = log.config or {}
    planned = cfg.get("run", {}).get("duration")
    planned = float(planned) if isinstance(planned, int | float) and planned > 0 else None
    rm = run_metrics(t, v_ref, v_m, options, v_true=s.get("v"), a_ref=s.get("a_ref"),
                     duration=planned)
    training = None
    if log.attrs.get("training"):
        try:
            training = json.loads(log.attrs["training"])
        except ValueError:
            raise DataError(f"{where}: attribute 'training' is not JSON") from None
    length = planned if planned is not None else (t[-1] - t[0] if len(t) else 0.0)
    curve = log.analysis.get("train_period_bump")
    stop = (training or {}).get("early_stop")
    if curve is not None and isinstance(stop, dict) and stop.get("curve_index") is not None:
        curve = curve[:int(stop["curve_index"]) + 1]  # the weights kept are those of here
    period, _ = reference_period(log, rm.reversals)
    health = run_health(s, log.traces, cfg.get("controller", {}),
                        (t[0] if len(t) else 0.0) + options.warmup * length, curve,
                        log.events, thresholds, period=period,
                        disturbances=cfg.get("disturbances"), duration=length,
                        reversals=([r.t for r in rm.reversals if not r.warmup],
                                   [r.bump for r in rm.reversals if not r.warmup]),
                        training=training)
    return health, rm, training


def entry_from_log(path, options, thresholds=None):
    """Read one log and reduce it to a RunEntry with its PlotData (``thresholds``:
    the health checks', default :class:`HealthThresholds`)."""
    log = logmod.read_log(path)
    health, rm, training = log_health(log, options, thresholds, path)
    s = log.signals
    t, v_ref, v_m = s["t"], s["v_ref"], s["v_m"]
    name = log.attrs.get("compensator") or "none"
    label = log.attrs.get("label") or name
    comp = COMPENSATORS.get(name)
    estimates = [(k, float(v[-1]), _unit(log.trace_units.get(k))) for k, v in
                 log.traces.items() if len(v)]
    plot = PlotData()
    e = v_ref - v_m
    plot.env_t, plot.env_lo, plot.env_hi = _decimate_envelope(t, e)
    if "u_comp" in s:
        sl = _thin(len(t), SCATTER_POINTS)
        plot.comp_v, plot.comp_u = v_ref[sl].copy(), s["u_comp"][sl].copy()
        near = np.flatnonzero(np.abs(v_ref) < NEAR_ZERO)
        near = near[_thin(len(near), SCATTER_POINTS)]
        plot.near_v, plot.near_u = v_ref[near], s["u_comp"][near]
    for k, v in log.traces.items():
        sl = _thin(len(v), TRACE_POINTS)
        plot.traces[k] = (t[sl].copy(), v[sl].copy(), _unit(log.trace_units.get(k)))
    an = log.analysis
    if "period_bump" in an:
        plot.period_t, plot.period_bump = an["period_t"], an["period_bump"]
    if "train_period_bump" in an:
        plot.train_bump = an["train_period_bump"]
    dt = t[1] - t[0]
    plot.rev_env = reversal_envelope(t, e, rm.reversals, options)
    for r in rm.reversals[-ZOOM_CANDIDATES:]:
        i0 = max(0, int((r.t - options.pre - t[0]) / dt))
        i1 = min(len(t), int((r.t + options.post - t[0]) / dt) + 1)
        plot.windows[round(r.t, 6)] = (t[i0:i1] - r.t, v_ref[i0:i1].copy(), v_m[i0:i1].copy())
    entry = RunEntry(
        label=label, compensator=name, family=comp.family if comp else "?", path=str(path),
        sha256=logmod.sha256(path), source=log.attrs.get("source", ""),
        title=log.attrs.get("title") or "", created_utc=log.attrs.get("created_utc") or "",
        samples=log.n, duration=log.duration, events=log.events, training=training,
        metrics=rm.to_dict(), estimates=estimates, config=log.config or {}, plot=plot,
        health=health)
    entry.corners = sum(1 for r in rm.reversals if r.corner and not r.warmup)
    entry.cuts = sum(1 for r in rm.reversals if r.cut and not r.warmup)
    entry.replay_of, entry.assumed, entry.not_run = replay_provenance(log)
    return entry, (scenario_key(log), reference_head(log)), _describe(log)


def reversal_envelope(t, e, reversals, options):
    """Median and quartiles of the signed error (``e``, times -1 for reversals to -,
    so that > 0 is lagging) across the evaluated reversals of each direction, on the
    window's sample offsets: direction -> ``(tau, median, q25, q75)``."""
    out = {}
    if len(t) < 2:
        return out
    dt = t[1] - t[0]
    n0, n1 = int(round(options.pre / dt)), int(round(options.post / dt))
    if n0 + n1 >= len(e):  # no window fits in the run (``--post`` longer than the log)
        return out
    tau = np.arange(-n0, n1 + 1) * dt
    for d in ("+", "-"):
        rows = []
        for r in reversals:
            if r.warmup or r.direction != d:
                continue
            k = int(round((r.t - t[0]) / dt))
            if k - n0 >= 0 and k + n1 < len(e):
                rows.append(e[k - n0:k + n1 + 1] * (1.0 if d == "+" else -1.0))
        if rows:
            a = np.vstack(rows)
            q25, med, q75 = np.percentile(a, [25, 50, 75], axis=0)
            out[d] = (tau, med, q25, q75)
    return out


def _unit(units):
    """A unit as printed: none for a dimensionless ``1``."""
    return "" if units in (None, "1", "") else units


def build_report(paths, baseline="none", options=None, title="", command="",
                 generated_utc=None, thesis=None, thresholds=None, baseline_given=False):
    """Read every log, group them into scenarios and compute the comparisons.

    Parameters
    ----------
    paths : sequence of path-like
        Logs or directories of logs.
    baseline : str
        Label (or compensator name) of the baseline run of each scenario.
    options : MetricOptions
    title : str
    command : str
        The command line, for provenance.
    generated_utc : str, optional
    thesis : dict, optional
        Label -> the thesis's result, shown next to the tool's.
    thresholds : HealthThresholds, optional
    baseline_given : bool
        The baseline was named by the user: one that matches no run of any scenario is a
        usage error (a misspelt label), not a report without factors.
    """
    options = options or MetricOptions()
    thresholds = thresholds or HealthThresholds()
    files = expand_inputs(paths)
    groups = []  # (key, description, entries)
    inputs = []
    for path in files:
        interrupt.check()
        entry, key, desc = entry_from_log(path, options, thresholds)
        inputs.append((str(path), entry.sha256))
        for g in groups:
            if g[0][0] == key[0] and same_reference(g[0][1], key[1]):
                g[2].append(entry)
                break
        else:
            groups.append((key, desc, [entry]))
    every = [e for _k, _d, entries in groups for e in entries]
    if baseline_given and every and not any(baseline in (e.label, e.compensator)
                                            for e in every):
        names = ", ".join(dict.fromkeys(e.label for e in every))
        raise UsageError(f"--baseline {baseline!r}: no log has that label or compensator "
                         f"(labels: {names})")
    scenarios = []
    for i, (key, desc, entries) in enumerate(groups, start=1):
        _assign_colors(entries)  # from the labels as given: the same in every report
        _unique_labels(entries)
        entries.sort(key=lambda e: 0 if baseline in (e.label, e.compensator) else 1)
        sc = Scenario(index=i, key=key[0], description=desc, entries=entries, baseline=baseline)
        for e in entries:
            for line in (e.replay_of, e.assumed):
                if line and line not in sc.replays:
                    sc.replays.append(line)
        labels = {e.label for e in entries}
        for e in entries:
            for label, reason in e.not_run.items():
                if label not in labels:
                    sc.not_run.setdefault(label, reason)
        sc.notes += [f"{label} not run: {reason}" for label, reason in sc.not_run.items()]
        _choose_zoom(sc, baseline)
        if i > 1:
            sc.differs = _diff(groups[0][0][0], key[0])
            if not same_reference(groups[0][0][1], key[1]):
                sc.differs.insert(0, "reference: other v_ref samples")
        base = next((e for e in entries if e.label == baseline), None) or next(
            (e for e in entries if e.compensator == baseline), None)
        if base is None:
            sc.notes.append(f"baseline {baseline!r} is not among this scenario's logs: "
                            "reduction factors are omitted")
        else:
            b = base.stat("bump")
            for e in entries:
                bump = e.stat("bump")
                if e.diverged or b is None or bump is None or bump <= 0.0:
                    e.factor = None
                else:
                    e.factor = b / bump
                    e.factor_ci = _ratio_ci(evaluated_values(base.metrics),
                                            evaluated_values(e.metrics), options)
                bt, et = base.stat("bump_true"), e.stat("bump_true")
                if not e.diverged and bt is not None and et:
                    e.factor_true = bt / et
                    e.factor_true_ci = _ratio_ci(evaluated_values(base.metrics, "bump_true"),
                                                 evaluated_values(e.metrics, "bump_true"),
                                                 options)
                for d in ("+", "-"):
                    bd, ed = base.stat("bump", direction=d), e.stat("bump", direction=d)
                    if not e.diverged and bd is not None and ed:
                        ci = _ratio_ci(evaluated_values(base.metrics, direction=d),
                                       evaluated_values(e.metrics, direction=d), options)
                        e.factor_dir[d] = (bd / ed, *(ci or (None, None)))
            if base.diverged:
                sc.notes.append("the baseline run stopped early: factors are not meaningful")
            if base.flagged:
                sc.baseline_flags = base.flags
                sc.notes.append(f"the baseline run {base.label} is flagged "
                                f"({'; '.join(base.flags)}): every factor compares with a "
                                "run that is no result and is marked [baseline flagged]")
            for e in entries:
                if e.factor is None and not e.factor_dir and e.factor_true is None:
                    continue
                e.factor_marks = (["flagged"] if e.flagged else []) + (
                    ["baseline flagged"] if base.flagged and e is not base else [])
        sc.ranking = rank(sc.healthy, options)
        judged = [e for e in sc.healthy if e.stat("bump") is not None and not e.diverged]
        if len(entries) > 1 and not sc.ranking and not judged:
            sc.notes.append("every run is flagged or has no evaluated reversal: no "
                            "compensator is called best")
        elif len(entries) > 1 and not sc.ranking and len(judged) == 1:
            sc.notes.append(f"only {judged[0].label} passed the health checks with evaluated "
                            "reversals: no compensator is called best")
        few = [f"{e.label}: {n}" for e in entries
               for n in [int(e.stat("bump", "n") or 0)] if 0 < n < FEW_REVERSALS]
        if few:
            sc.notes.append(f"fewer than {FEW_REVERSALS} evaluated reversals ({'; '.join(few)}): "
                            "their intervals rest on so few values that they are coarse "
                            "(each end is one of the few bumps); run longer to narrow them")
        sc.window = windows_used([r for e in entries for r in e.metrics["reversals"]
                                  if not r["warmup"]], options)
        sc.has_true = any(e.stat("bump_true") is not None for e in entries)
        corners = [f"{e.label}: {f'all {n}' if e.corners == n else f'{e.corners} of {n}'}"
                   for e in entries if e.corners
                   for n in [len(evaluated_values(e.metrics))]]
        if corners:
            sc.notes.append(
                "a corner of the reference (a jump of a_ref) falls inside the window of "
                f"evaluated reversals ({'; '.join(corners)}): their bump may be the "
                "corner transient's")
        merged = [(e, e.metrics.get("merged", 0)) for e in entries
                  if e.metrics.get("merged", 0)]
        if merged:
            parts = []
            for e, n in merged:
                dirs = {r["direction"] for r in e.metrics["reversals"] if not r["warmup"]}
                one = (f", so only its {next(iter(dirs))} reversals are evaluated"
                       if len(dirs) == 1 else "")
                parts.append(f"{e.label}: {n} left out{one}")
            sc.notes.append(
                "reversals closer together than their windows were merged, the first of "
                f"each cluster kept ({'; '.join(parts)}): the window is longer than the "
                "reference's half-period; shorten it (--pre, --post) to evaluate every "
                "reversal")
        if any(e.stat("bump") is None for e in entries):
            sc.notes.append("some runs have no complete reversal window: their metrics are "
                            "blank")
        if thesis:
            sc.thesis = {e.label: thesis[e.label] for e in entries if e.label in thesis}
        scenarios.append(sc)
    notes = []
    if len(scenarios) > 1:
        notes.append(f"The logs form {len(scenarios)} scenarios that differ in reference, plant "
                     "or PI settings; runs are compared only within a scenario.")
    return Report(title=title or "Reversal-bump comparison", scenarios=scenarios, inputs=inputs,
                  version=__version__, command=command,
                  generated_utc=generated_utc or logmod.utc_now(), options=options, notes=notes,
                  thresholds=thresholds,
                  window=windows_used([r for sc in scenarios for e in sc.entries
                                       for r in e.metrics["reversals"] if not r["warmup"]],
                                      options))


def windows_used(reversals, options):
    """The windows actually used over ``reversals`` (``Reversal`` dicts): ``{"pre",
    "end_min", "end_max", "cut", "n"}``, the ends in s after the reversal (``post``
    where there is no reversal)."""
    ends = [r["window_end"] for r in reversals]
    return {"pre": options.pre, "end_min": min(ends, default=options.post),
            "end_max": max(ends, default=options.post),
            "cut": sum(1 for r in reversals if r.get("cut")), "n": len(reversals)}


def better(a, b, options):
    """Whether run ``a`` has a smaller median bump than run ``b`` at ``options.level``
    by the practical margin: the bootstrap interval of ``median bump(b) / median
    bump(a)`` lies above ``1 + options.margin``."""
    va, vb = evaluated_values(a.metrics), evaluated_values(b.metrics)
    ci = _ratio_ci(vb, va, options)
    return ci is not None and ci[0] > 1.0 + options.margin


FEW_REVERSALS = 5  # evaluated reversals below which a run's intervals are said to be coarse


def _ratio_ci(base_values, values, options):
    """The factor's bootstrap interval, or None where a side has fewer than
    ``CI_MIN_VALUES`` values (one value resampled is itself: a zero-width interval)."""
    if min(len(base_values), len(values)) < CI_MIN_VALUES:
        return None
    return bootstrap_ratio_ci(base_values, values, options.level, options.resamples,
                              options.seed)


def rank(entries, options):
    """The "best compensator" statement over healthy ``entries``, in words.

    The run with the smallest median bump is called best only where the
    interval says it is better than each other run by the practical margin; the
    runs it is indistinguishable from are named.
    """
    runs = [e for e in entries if e.stat("bump") is not None and not e.diverged]
    if len(runs) < 2:
        return []
    runs.sort(key=lambda e: e.stat("bump"))
    best = runs[0]
    level = f"{100 * options.level:g} %"
    rule = (f"the {level} interval of the ratio of median bumps lies above "
            f"{1 + options.margin:g}, the {100 * options.margin:g} % practical margin")
    tied = [e.label for e in runs[1:] if not better(best, e, options)]
    if not tied:
        return [f"{best.label} has the smallest median bump of the runs that passed the "
                f"health checks, better than every other ({rule})"]
    return [f"{best.label} has the smallest median bump of the runs that passed the health "
            f"checks, but it is indistinguishable from {', '.join(tied)} (better only where "
            f"{rule})"]


def _assign_colors(entries):
    """Each run's fixed colour: a compensator's own (``COMPENSATOR_COLORS``), a variant's
    from its label alone (CRC-32 into ``VARIANT_COLORS``).

    Decision: a compensator's colour is fixed; a variant's is its label's hash colour,
    the same in every report, unless another label of the scenario already has that
    colour: then it takes the next of ``VARIANT_COLORS`` (from its hash) that no other
    label has, so two lines are never drawn alike (a reviewer found g3 and g10, and two
    variants of which one sticks and one overcompensates, in one colour). Labels are
    taken in the order given, so the first keeps its hash colour.
    """
    owner = {}  # colour -> the label that has it
    for e in entries:
        if e.label in COMPENSATOR_COLORS:
            e.color = COMPENSATOR_COLORS[e.label]
            owner.setdefault(e.color, e.label)
    n = len(VARIANT_COLORS)
    for e in entries:
        if e.label in COMPENSATOR_COLORS:
            continue
        start = zlib.crc32(e.label.encode("utf-8")) % n
        probe = [VARIANT_COLORS[(start + i) % n] for i in range(n)]
        mine = [c for c, lab in owner.items() if lab == e.label]
        e.color = mine[0] if mine else next(
            (c for c in probe if c not in owner), probe[0])
        owner.setdefault(e.color, e.label)
    # a label given more than once (three lfffc runs of other training lengths): the
    # first keeps its colour, each repeat takes the next colour no run of the scenario
    # has, and a line style of its own (DUPLICATE_STYLES)
    used = [e.color for e in entries]
    seen = {}
    for e in entries:
        k = seen.get(e.label, 0)
        seen[e.label] = k + 1
        if not k:
            continue
        start = zlib.crc32(e.label.encode("utf-8")) + k
        free = [VARIANT_COLORS[(start + i) % len(VARIANT_COLORS)]
                for i in range(len(VARIANT_COLORS))]
        e.color = next((c for c in free if c not in used), free[0])
        used.append(e.color)
        e.linestyle = DUPLICATE_STYLES[(k - 1) % len(DUPLICATE_STYLES)]


def _choose_zoom(sc, baseline):
    """Zoom on the baseline's last evaluated reversal; show every run that reached it."""
    ref = next((e for e in sc.entries if baseline in (e.label, e.compensator)), sc.entries[0])
    evaluated = [r["t"] for r in ref.metrics["reversals"] if not r["warmup"]]
    if not evaluated:
        return
    sc.zoom_reversal = evaluated[-1]
    key = round(evaluated[-1], 6)
    for e in sc.entries:
        w = e.plot.windows.get(key)
        if w is not None:
            e.plot.zoom_t, e.plot.zoom_v_ref, e.plot.zoom_v_m = w
        e.plot.windows = {}


def _training_key(training):
    """A replay's training options as text, for telling repeated labels apart."""
    t = training or {}
    # replay.training_drift's record: "under the evaluation's drift ..." (--train-drift
    # same) or "without the drift: ..." (start, the default), absent without a drift
    under = str(t.get("drift") or "").startswith("under")
    stop = t.get("early_stop")
    return {"periods": int(t.get("train_periods") or 0),
            "drift": "trained under the drift" if under else "trained without drift",
            "stop": (f"early-stopped at period {stop.get('periods')}, not learning"
                     if isinstance(stop, dict) else "not early-stopped")}


def _unique_labels(entries):
    """Labels that appear more than once say which is which: the compensator keys
    that differ between them, else the part of the path that does."""
    groups = {}
    for e in entries:
        groups.setdefault(e.label, []).append(e)
    for label, same in groups.items():
        if len(same) < 2:
            continue
        comps = [dict(e.config.get("compensator", {})) for e in same]
        for c, e in zip(comps, same, strict=True):  # an early stop's 0 is not a setting
            stop = (e.training or {}).get("early_stop")
            if isinstance(stop, dict) and "learning_rate" in stop:
                c["learning_rate"] = stop["learning_rate"]
        keys = sorted({k for c in comps for k in c} - {"name"})
        differ = [k for k in keys if len({json.dumps(c.get(k), sort_keys=True)
                                          for c in comps}) > 1]
        parts = [Path(e.path).resolve().parts for e in same]
        common = 0
        while all(len(p) > common + 1 for p in parts) and len({p[common] for p in parts}) == 1:
            common += 1
        # the training options of learning replays, where they differ (--train-periods,
        # --train-drift): a reviewer saw "lfffc (A_tp300/lfffc.h5)" where 300 was the point
        trains = [_training_key(e.training) for e in same]
        t_differ = [k for k in ("periods", "drift", "stop") if len({t[k] for t in trains}) > 1]

        keys_of = [tuple(f"{k}={comps[j].get(k)}" for k in differ)
                   + tuple(trains[j][k] for k in t_differ) for j in range(len(same))]
        for i, e in enumerate(same):
            what = [f"{k} = {_value(comps[i].get(k))}" for k in differ]
            if "periods" in t_differ:
                what.append(f"trained {trains[i]['periods']} periods")
            if "drift" in t_differ:
                what.append(trains[i]["drift"])
            if "stop" in t_differ:
                what.append(trains[i]["stop"])
            if not what or len(set(keys_of)) < len(same):
                what.append("/".join(parts[i][common:]))
            e.label = f"{label} ({', '.join(what)})"
    seen = {}
    for e in entries:  # the same file given twice: number the repeats
        if e.label in seen:
            seen[e.label] += 1
            e.label = f"{e.label} #{seen[e.label]}"
        else:
            seen[e.label] = 1


def to_json(report):
    """Machine-readable metrics (``--json``)."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x

    return clean({
        "title": report.title, "version": report.version, "command": report.command,
        "options": asdict(report.options), "health_thresholds": asdict(report.thresholds),
        "window": report.window,
        "inputs": [{"path": p, "sha256": h} for p, h in report.inputs],
        "scenarios": [{
            "index": sc.index, "description": dict(sc.description), "differs": sc.differs,
            "baseline": sc.baseline, "notes": sc.notes, "replays": sc.replays,
            "not_run": sc.not_run, "ranking": sc.ranking, "window": sc.window,
            "baseline_flagged": sc.baseline_flags,
            "flagged": {label: reasons for label, reasons in sc.flagged},
            "runs": [{
                "label": e.label, "compensator": e.compensator, "family": e.family,
                "path": e.path, "sha256": e.sha256, "factor": e.factor,
                "factor_ci": list(e.factor_ci) if e.factor_ci else None,
                "factor_true": e.factor_true,
                "factor_true_ci": list(e.factor_true_ci) if e.factor_true_ci else None,
                "factor_by_direction": {d: list(v) for d, v in e.factor_dir.items()},
                "flagged": e.flags, "health": [asdict(c) for c in e.health],
                "factor_marks": e.factor_marks, "windows_cut": e.cuts,
                "corner_inside": e.corners,
                "stopped": e.diverged, "training": e.training, "replay_of": e.replay_of,
                "estimates": {n: v for n, v, _ in e.estimates},
                "summary": e.metrics["summary"], "by_direction": e.metrics["by_direction"],
                "rms_error": e.metrics["rms_error"],
                "high_velocity_rms": e.metrics["high_velocity_rms"],
                "reversals": e.metrics["reversals"],
            } for e in sc.entries],
        } for sc in report.scenarios],
    })


CSV_COLUMNS = ("scenario", "label", "compensator", "family", "median_bump", "bump_q25",
               "bump_q75", "bump_pos", "bump_neg", "factor", "bump_signed", "stuck_time",
               "overshoot", "rms_error", "high_velocity_rms", "stopped", "path", "bump_ci_lo",
               "bump_ci_hi", "factor_ci_lo", "factor_ci_hi", "factor_pos", "factor_neg",
               "bump_true", "factor_true", "flagged", "factor_marks", "windows_cut",
               "corner_inside", "corner_bump", "factor_true_ci_lo", "factor_true_ci_hi",
               "bump_true_ci_lo", "bump_true_ci_hi", "bump_pos_ci_lo", "bump_pos_ci_hi",
               "bump_neg_ci_lo", "bump_neg_ci_hi", "factor_pos_ci_lo", "factor_pos_ci_hi",
               "factor_neg_ci_lo", "factor_neg_ci_hi", "bump_true_pos", "bump_true_pos_ci_lo",
               "bump_true_pos_ci_hi", "bump_true_neg", "bump_true_neg_ci_lo",
               "bump_true_neg_ci_hi")


def to_csv_rows(report):
    """One row per run (``--csv``)."""
    rows = []
    for sc in report.scenarios:
        for e in sc.entries:
            rows.append({
                "scenario": sc.index, "label": e.label, "compensator": e.compensator,
                "family": e.family, "median_bump": e.stat("bump"),
                "bump_q25": e.stat("bump", "q25"), "bump_q75": e.stat("bump", "q75"),
                "bump_pos": e.stat("bump", direction="+"),
                "bump_neg": e.stat("bump", direction="-"), "factor": e.factor,
                "bump_signed": e.stat("bump_signed"), "stuck_time": e.stat("stuck_time"),
                "overshoot": e.stat("overshoot"), "rms_error": e.metrics["rms_error"],
                "high_velocity_rms": e.metrics["high_velocity_rms"],
                "stopped": e.diverged or "", "path": e.path,
                "bump_ci_lo": e.stat("bump", "ci_lo"), "bump_ci_hi": e.stat("bump", "ci_hi"),
                "factor_ci_lo": e.factor_ci[0] if e.factor_ci else None,
                "factor_ci_hi": e.factor_ci[1] if e.factor_ci else None,
                "factor_pos": e.factor_dir["+"][0] if "+" in e.factor_dir else None,
                "factor_neg": e.factor_dir["-"][0] if "-" in e.factor_dir else None,
                "bump_true": e.stat("bump_true"), "factor_true": e.factor_true,
                "flagged": "; ".join(e.flags), "factor_marks": "; ".join(e.factor_marks),
                "windows_cut": e.cuts, "corner_inside": e.corners,
                "corner_bump": e.stat("corner_bump")})
            row = rows[-1]
            row["factor_true_ci_lo"], row["factor_true_ci_hi"] = e.factor_true_ci or (None, None)
            row["bump_true_ci_lo"] = e.stat("bump_true", "ci_lo")
            row["bump_true_ci_hi"] = e.stat("bump_true", "ci_hi")
            for d, name in (("+", "pos"), ("-", "neg")):
                row[f"bump_{name}_ci_lo"] = e.stat("bump", "ci_lo", direction=d)
                row[f"bump_{name}_ci_hi"] = e.stat("bump", "ci_hi", direction=d)
                lo_hi = e.factor_dir[d][1:] if d in e.factor_dir else (None, None)
                row[f"factor_{name}_ci_lo"], row[f"factor_{name}_ci_hi"] = lo_hi
                for part in ("median", "ci_lo", "ci_hi"):  # on the true velocity too
                    key = f"bump_true_{name}" + ("" if part == "median" else f"_{part}")
                    row[key] = e.stat("bump_true", part, direction=d)
    return rows
