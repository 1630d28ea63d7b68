"""Reversal-bump metrics on arrays (spec ``metrics.md``).

A *reversal* is a sign change of ``v_ref``, located between samples by linear
interpolation. In its window ``[t_r - pre, t_r + post]`` the velocity error
``e = v_ref - v_m`` gives the per-reversal metrics. Sign convention: the
*signed* error ``e_s = e * d`` with ``d = +1`` for a negative-to-positive
reversal and ``-1`` for the other, so ``e_s > 0`` is lagging (sticking) and
``e_s < 0`` leading (overcompensation, the stick "swung away").

Warm-up rule: reversals whose instant lies in the first ``warmup`` fraction
of the run (default one half) are warm-up reversals, reported separately and
left out of the summary, so adaptive and learning compensators are judged
converged; if that would leave no reversal, the last one is evaluated.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

DEFAULT_PRE = 0.1
DEFAULT_POST = 0.5
DEFAULT_STUCK_THRESHOLD = 0.1
DEFAULT_WARMUP = 0.5


@dataclass(frozen=True)
class MetricOptions:
    """Window and thresholds of the bump analysis.

    Attributes
    ----------
    pre, post : float
        Window before and after each reversal instant, s.
    stuck_threshold : float
        ``|v_m|`` below this while ``|v_ref|`` is above it counts as stuck, rad/s.
    warmup : float
        Fraction of the run whose reversals are warm-up (0 to 1).
    """

    pre: float = DEFAULT_PRE
    post: float = DEFAULT_POST
    stuck_threshold: float = DEFAULT_STUCK_THRESHOLD
    warmup: float = DEFAULT_WARMUP


@dataclass
class Reversal:
    """Metrics of one reversal (all in rad/s or s)."""

    t: float
    direction: str
    bump: float
    bump_signed: float
    stuck_time: float
    overshoot: float
    rms: float
    warmup: bool = False


@dataclass
class RunMetrics:
    """Per-run summary of the reversal metrics."""

    reversals: list[Reversal] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    by_direction: dict = field(default_factory=dict)
    rms_error: float = 0.0
    high_velocity_rms: float = 0.0
    per_period: list = field(default_factory=list)

    def to_dict(self):
        """Plain-data form (JSON)."""
        return asdict(self)


def find_reversals(t, v_ref):
    """Instants and directions of the sign changes of ``v_ref``.

    Returns
    -------
    list of (t_r, direction)
        ``direction`` is ``"+"`` for negative-to-positive, ``"-"`` otherwise.
    """
    t = np.asarray(t, float)
    v = np.asarray(v_ref, float)
    nz = np.flatnonzero(v != 0.0)
    if len(nz) < 2:
        return []
    s = np.sign(v[nz])
    change = np.flatnonzero(s[1:] != s[:-1])
    out = []
    for c in change:
        i, j = nz[c], nz[c + 1]
        if j == i + 1:
            tr = t[i] + (t[j] - t[i]) * v[i] / (v[i] - v[j])  # linear interpolation
        else:
            tr = 0.5 * (t[i + 1] + t[j - 1])  # middle of a run of exact zeros
        out.append((float(tr), "+" if v[j] > 0 else "-"))
    return out


def merge_reversals(revs, window):
    """Merge reversals closer together than ``window`` (keep the first of each cluster)."""
    out = []
    for tr, d in revs:
        if out and tr - out[-1][0] < window:
            continue
        out.append((tr, d))
    return out


def reversal_metrics(t, v_ref, v_m, options=MetricOptions()):
    """Per-reversal metrics of one run.

    Reversals whose window is not fully inside the run are left out.
    """
    t = np.asarray(t, float)
    v_ref = np.asarray(v_ref, float)
    v_m = np.asarray(v_m, float)
    dt = t[1] - t[0]
    e = v_ref - v_m
    revs = merge_reversals(find_reversals(t, v_ref), options.pre + options.post)
    out = []
    thr = options.stuck_threshold
    t0, t_end = t[0], t[-1]
    for tr, d in revs:
        if tr - options.pre < t0 or tr + options.post > t_end:
            continue
        i0 = int(np.ceil((tr - options.pre - t0) / dt - 1e-9))
        i1 = int(np.floor((tr + options.post - t0) / dt + 1e-9)) + 1
        ew = e[i0:i1]
        sign = 1.0 if d == "+" else -1.0
        es = ew * sign
        k = int(np.argmax(np.abs(ew)))
        stuck = (np.abs(v_m[i0:i1]) < thr) & (np.abs(v_ref[i0:i1]) > thr)
        out.append(Reversal(
            t=tr, direction=d, bump=float(abs(ew[k])), bump_signed=float(es[k]),
            stuck_time=float(np.count_nonzero(stuck) * dt),
            overshoot=float(max(0.0, -es.min())), rms=float(np.sqrt(np.mean(ew * ew)))))
    return out


def _stats(values):
    if not values:
        return None
    a = np.asarray(values, float)
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()),
            "q25": float(np.percentile(a, 25)), "q75": float(np.percentile(a, 75)),
            "n": int(len(a))}


METRIC_NAMES = ("bump", "bump_signed", "stuck_time", "overshoot", "rms")


def summarise(reversals):
    """Median and spread of every metric over ``reversals``."""
    return {m: _stats([getattr(r, m) for r in reversals]) for m in METRIC_NAMES}


def run_metrics(t, v_ref, v_m, options=MetricOptions(), period=None):
    """Whole-run metrics: per reversal, summaries (with the warm-up rule), errors.

    Parameters
    ----------
    t, v_ref, v_m : ndarray
    options : MetricOptions
    period : float, optional
        Reference period, s, for the bump per period (default: from the reversals).
    """
    t = np.asarray(t, float)
    v_ref = np.asarray(v_ref, float)
    v_m = np.asarray(v_m, float)
    revs = reversal_metrics(t, v_ref, v_m, options)
    if revs:
        t_warm = t[0] + options.warmup * (t[-1] - t[0])
        for r in revs:
            r.warmup = bool(r.t < t_warm)
        if all(r.warmup for r in revs):
            revs[-1].warmup = False
    evaluated = [r for r in revs if not r.warmup]
    e = v_ref - v_m
    vmax = float(np.max(np.abs(v_ref))) if len(v_ref) else 0.0
    high = np.abs(v_ref) > 0.5 * vmax
    rm = RunMetrics(
        reversals=revs,
        summary=summarise(evaluated),
        by_direction={d: summarise([r for r in evaluated if r.direction == d])
                      for d in ("+", "-")},
        rms_error=float(np.sqrt(np.mean(e * e))) if len(e) else 0.0,
        high_velocity_rms=float(np.sqrt(np.mean(e[high] ** 2))) if np.any(high) else 0.0,
    )
    if revs:
        if period is None and len(revs) >= 3:
            period = float(2.0 * np.median(np.diff([r.t for r in revs])))
        if period:
            groups = {}
            for r in revs:
                groups.setdefault(int(r.t // period), []).append(r.bump)
            rm.per_period = [{"period": k, "t": (k + 0.5) * period, "bump": max(v)}
                             for k, v in sorted(groups.items())]
    return rm


def median_bump(rm):
    """Median bump over the evaluated reversals, or None."""
    s = rm.summary.get("bump")
    return None if s is None else s["median"]


def signals_median_bump(signals, options=MetricOptions()):
    """Median bump of a run given its signals dict (``t``, ``v_ref``, ``v_m``), or None."""
    return median_bump(run_metrics(signals["t"], signals["v_ref"], signals["v_m"], options))


def reduction_factor(baseline_bump, bump):
    """``bump(none) / bump(compensator)``; None where undefined."""
    if baseline_bump is None or bump is None or bump <= 0.0:
        return None
    return baseline_bump / bump
