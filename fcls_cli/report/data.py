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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fcls_cli import __version__, interrupt
from fcls_cli import log as logmod
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import SECTIONS
from fcls_cli.errors import DataError
from fcls_cli.metrics import MetricOptions, run_metrics

ENVELOPE_BINS = 1500
SCATTER_POINTS = 4000
TRACE_POINTS = 3000
REFERENCE_HEAD = 5000  # samples of v_ref that identify a reference
ZOOM_CANDIDATES = 8  # reversal windows kept per log for the zoom figure
NEAR_ZERO = 4.0  # rad/s: the compensation figure's low-velocity panel
# controller keys that define the PI loop (comp_rate is how a compensator is evaluated)
PI_KEYS = ("K", "tau_I", "anti_windup", "tame_I", "u_min", "u_max", "delay", "Kx")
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
        return None if s is None else s[key]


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
    zoom_reversal: float | None = None
    thesis: dict = field(default_factory=dict)
    replays: list = field(default_factory=list)  # what the runs replay, one line each
    not_run: dict = field(default_factory=dict)  # label -> why it was not run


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


def expand_inputs(paths):
    """Files as given; a directory means every ``*.h5`` in it (sorted)."""
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            logs = sorted(p.glob("*.h5"))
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
    if ref.get("name") == "log":
        parent = log.attrs.get("parent")
        ref_text = "replayed from a log"
        if parent:
            try:
                ref_text = f"replayed from {json.loads(parent)['path']}"
            except (ValueError, KeyError, TypeError):
                pass
    else:
        ref_text = ref.get("name", "?") + " (" + ", ".join(
            f"{k} = {v:g}" if isinstance(v, int | float) else f"{k} = {v}"
            for k, v in ref.items() if k != "name") + ")"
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


def entry_from_log(path, options):
    """Read one log and reduce it to a RunEntry with its PlotData."""
    log = logmod.read_log(path)
    log.require(["v_ref", "v_m"], "for the reversal analysis")
    s = log.signals
    t, v_ref, v_m = s["t"], s["v_ref"], s["v_m"]
    rm = run_metrics(t, v_ref, v_m, options)
    name = log.attrs.get("compensator") or "none"
    label = log.attrs.get("label") or name
    comp = COMPENSATORS.get(name)
    training = None
    if log.attrs.get("training"):
        try:
            training = json.loads(log.attrs["training"])
        except ValueError:
            raise DataError(f"{path}: attribute 'training' is not JSON") from None
    estimates = [(k, float(v[-1]), log.trace_units.get(k) or "") for k, v in log.traces.items()
                 if len(v)]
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
        plot.traces[k] = (t[sl].copy(), v[sl].copy(), log.trace_units.get(k) or "")
    an = log.analysis
    if "period_bump" in an:
        plot.period_t, plot.period_bump = an["period_t"], an["period_bump"]
    if "train_period_bump" in an:
        plot.train_bump = an["train_period_bump"]
    dt = t[1] - t[0]
    for r in rm.reversals[-ZOOM_CANDIDATES:]:
        i0 = max(0, int((r.t - options.pre - t[0]) / dt))
        i1 = min(len(t), int((r.t + options.post - t[0]) / dt) + 1)
        plot.windows[round(r.t, 6)] = (t[i0:i1] - r.t, v_ref[i0:i1].copy(), v_m[i0:i1].copy())
    entry = RunEntry(
        label=label, compensator=name, family=comp.family if comp else "?", path=str(path),
        sha256=logmod.sha256(path), source=log.attrs.get("source", ""),
        title=log.attrs.get("title") or "", created_utc=log.attrs.get("created_utc") or "",
        samples=log.n, duration=log.duration, events=log.events, training=training,
        metrics=rm.to_dict(), estimates=estimates, config=log.config or {}, plot=plot)
    entry.replay_of, entry.assumed, entry.not_run = replay_provenance(log)
    return entry, (scenario_key(log), reference_head(log)), _describe(log)


def build_report(paths, baseline="none", options=None, title="", command="",
                 generated_utc=None, thesis=None):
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
    """
    options = options or MetricOptions()
    files = expand_inputs(paths)
    groups = []  # (key, description, entries)
    inputs = []
    for path in files:
        interrupt.check()
        entry, key, desc = entry_from_log(path, options)
        inputs.append((str(path), entry.sha256))
        for g in groups:
            if g[0][0] == key[0] and same_reference(g[0][1], key[1]):
                g[2].append(entry)
                break
        else:
            groups.append((key, desc, [entry]))
    scenarios = []
    for i, (key, desc, entries) in enumerate(groups, start=1):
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
            if base.diverged:
                sc.notes.append("the baseline run stopped early: factors are not meaningful")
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
                  generated_utc=generated_utc or logmod.utc_now(), options=options, notes=notes)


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


def _unique_labels(entries):
    seen = {}
    for e in entries:
        if e.label in seen:
            e.label = f"{e.label} ({Path(e.path).stem}, {e.source})"
        seen[e.label] = True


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
        "options": vars(report.options) if hasattr(report.options, "__dict__") else {
            "pre": report.options.pre, "post": report.options.post,
            "stuck_threshold": report.options.stuck_threshold,
            "warmup": report.options.warmup},
        "inputs": [{"path": p, "sha256": h} for p, h in report.inputs],
        "scenarios": [{
            "index": sc.index, "description": dict(sc.description), "differs": sc.differs,
            "baseline": sc.baseline, "notes": sc.notes, "replays": sc.replays,
            "not_run": sc.not_run,
            "runs": [{
                "label": e.label, "compensator": e.compensator, "family": e.family,
                "path": e.path, "sha256": e.sha256, "factor": e.factor,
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
               "overshoot", "rms_error", "high_velocity_rms", "stopped", "path")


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
                "stopped": e.diverged or "", "path": e.path})
    return rows
