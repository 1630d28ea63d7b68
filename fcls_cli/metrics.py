"""Reversal-bump metrics on arrays (spec ``metrics.md``).

A *reversal* is a sign change of ``v_ref``, located between samples by linear
interpolation. In its window ``[t_r - pre, t_r + post]`` the velocity error
``e = v_ref - v_m`` gives the per-reversal metrics. Sign convention: the
*signed* error ``e_s = e * d`` with ``d = +1`` for a negative-to-positive
reversal and ``-1`` for the other, so ``e_s > 0`` is lagging (sticking) and
``e_s < 0`` leading (overcompensation, the stick "swung away").

Warm-up rule: reversals whose instant lies in the first ``warmup`` fraction
of the run (default one half; of the run's planned duration, so a run that
stopped early keeps the same rule) are warm-up reversals, reported separately
and left out of the summary, so adaptive and learning compensators are judged
converged; if that would leave no reversal, the last one is evaluated.

Window rule (``corner = "clip"``, the default): a reversal's window ends at the
reference's next *corner* if that comes before ``t_r + post``, so that a corner
transient (for example the turnaround's plateau) is not measured as the reversal
bump. A corner is a jump of ``a_ref`` between two samples larger than
``CORNER_JUMP`` of ``max |a_ref|``. Where the corner would leave less than
``MIN_POST`` s after the reversal, the full window is kept and the reversal is
marked ``corner = True``; with ``corner = "keep"`` the window is never shortened
and every reversal whose window holds a corner is marked. Without ``a_ref`` no
corner is looked for.

Where the true velocity ``v`` is given (a simulation), ``bump_true`` and
``bump_signed_true`` are the same peaks of ``v_ref - v``.

Statistics: the median of a metric over the evaluated reversals gets a
percentile-bootstrap confidence interval (``level``, default 95 %;
``resamples`` resamples of the reversals with replacement, seeded by ``seed``);
a ratio of two medians (a reduction factor) resamples both sets independently.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

DEFAULT_PRE = 0.1
DEFAULT_POST = 0.5
DEFAULT_STUCK_THRESHOLD = 0.1
DEFAULT_WARMUP = 0.5
DEFAULT_LEVEL = 0.95
DEFAULT_RESAMPLES = 2000
DEFAULT_SEED = 1
CORNER_JUMP = 0.05  # of max |a_ref|
MIN_POST = 0.05  # s: a clipped window keeps at least this much after the reversal
CORNER_RULES = ("clip", "keep")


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
    corner : str
        ``"clip"``: end a window at the reference's next corner; ``"keep"``: keep
        the full window and mark the reversals whose window holds a corner.
    level : float
        Confidence level of the bootstrap intervals.
    resamples : int
        Bootstrap resamples.
    seed : int
        Seed of the bootstrap.
    """

    pre: float = DEFAULT_PRE
    post: float = DEFAULT_POST
    stuck_threshold: float = DEFAULT_STUCK_THRESHOLD
    warmup: float = DEFAULT_WARMUP
    corner: str = "clip"
    level: float = DEFAULT_LEVEL
    resamples: int = DEFAULT_RESAMPLES
    seed: int = DEFAULT_SEED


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
    window_end: float = 0.0  # the window's end after t_r, s (post, or up to a corner)
    corner: bool = False  # a corner of the reference lies inside the window
    bump_true: float | None = None
    bump_signed_true: float | None = None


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


def find_corners(t, a_ref):
    """Instants where ``a_ref`` jumps by more than ``CORNER_JUMP`` of ``max |a_ref|``.

    The instant is the first sample after the jump.
    """
    a = np.asarray(a_ref, float)
    t = np.asarray(t, float)
    if len(a) < 2:
        return np.zeros(0)
    scale = float(np.max(np.abs(a)))
    if not np.isfinite(scale) or scale == 0.0:
        return np.zeros(0)
    jumps = np.flatnonzero(np.abs(np.diff(a)) > CORNER_JUMP * scale)
    return t[jumps + 1]


def reversal_metrics(t, v_ref, v_m, options=MetricOptions(), v_true=None, a_ref=None):
    """Per-reversal metrics of one run.

    Reversals whose window is not fully inside the run are left out. With
    ``a_ref`` the window rule applies (module docstring); with ``v_true`` the
    bumps on the true velocity are added.
    """
    t = np.asarray(t, float)
    v_ref = np.asarray(v_ref, float)
    v_m = np.asarray(v_m, float)
    dt = t[1] - t[0]
    e = v_ref - v_m
    e_true = None if v_true is None else v_ref - np.asarray(v_true, float)
    corners = np.zeros(0) if a_ref is None else find_corners(t, a_ref)
    revs = merge_reversals(find_reversals(t, v_ref), options.pre + options.post)
    out = []
    thr = options.stuck_threshold
    t0, t_end = t[0], t[-1]
    for tr, d in revs:
        if tr - options.pre < t0 or tr + options.post > t_end:
            continue
        post, inside = options.post, False
        after = corners[(corners > tr) & (corners < tr + post)]
        before = corners[(corners > tr - options.pre) & (corners <= tr)]
        if len(after):
            if options.corner == "clip" and after[0] - tr >= MIN_POST:
                post = float(after[0] - tr) - 0.5 * dt  # the last sample before the corner
            else:
                inside = True
        inside = inside or bool(len(before))
        i0 = int(np.ceil((tr - options.pre - t0) / dt - 1e-9))
        i1 = int(np.floor((tr + post - t0) / dt + 1e-9)) + 1
        ew = e[i0:i1]
        sign = 1.0 if d == "+" else -1.0
        es = ew * sign
        k = int(np.argmax(np.abs(ew)))
        stuck = (np.abs(v_m[i0:i1]) < thr) & (np.abs(v_ref[i0:i1]) > thr)
        r = Reversal(
            t=tr, direction=d, bump=float(abs(ew[k])), bump_signed=float(es[k]),
            stuck_time=float(np.count_nonzero(stuck) * dt),
            overshoot=float(max(0.0, -es.min())), rms=float(np.sqrt(np.mean(ew * ew))),
            window_end=float(post), corner=inside)
        if e_true is not None:
            et = e_true[i0:i1]
            kt = int(np.argmax(np.abs(et)))
            r.bump_true, r.bump_signed_true = float(abs(et[kt])), float(et[kt] * sign)
        out.append(r)
    return out


def _quantile_pair(samples, level):
    lo, hi = np.percentile(samples, [50.0 * (1.0 - level), 50.0 * (1.0 + level)])
    return float(lo), float(hi)


def bootstrap_median_ci(values, level=DEFAULT_LEVEL, resamples=DEFAULT_RESAMPLES,
                        seed=DEFAULT_SEED):
    """Percentile-bootstrap interval of the median of ``values``: ``(lo, hi)``.

    ``resamples`` resamples of ``len(values)`` values drawn with replacement
    (``numpy.random.default_rng(seed)``); the interval is the resampled medians'
    ``(1 - level)/2`` and ``(1 + level)/2`` quantiles. None for no values.
    """
    a = np.asarray(values, float)
    if not len(a):
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(resamples, len(a)))
    return _quantile_pair(np.median(a[idx], axis=1), level)


def bootstrap_ratio_ci(num, den, level=DEFAULT_LEVEL, resamples=DEFAULT_RESAMPLES,
                       seed=DEFAULT_SEED):
    """Percentile-bootstrap interval of ``median(num) / median(den)``.

    Both sets are resampled independently (``num`` first, from one seeded
    generator); resamples whose ``median(den)`` is 0 count as ``inf``. None where
    either set is empty.
    """
    a = np.asarray(num, float)
    b = np.asarray(den, float)
    if not len(a) or not len(b):
        return None
    rng = np.random.default_rng(seed)
    ma = np.median(a[rng.integers(0, len(a), size=(resamples, len(a)))], axis=1)
    mb = np.median(b[rng.integers(0, len(b), size=(resamples, len(b)))], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(mb > 0.0, ma / np.where(mb > 0.0, mb, 1.0), np.inf)
    return _quantile_pair(ratio, level)


def _stats(values, options=None):
    values = [v for v in values if v is not None]
    if not values:
        return None
    a = np.asarray(values, float)
    out = {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()),
           "q25": float(np.percentile(a, 25)), "q75": float(np.percentile(a, 75)),
           "n": int(len(a))}
    if options is not None:
        out["ci_lo"], out["ci_hi"] = bootstrap_median_ci(a, options.level, options.resamples,
                                                         options.seed)
    return out


METRIC_NAMES = ("bump", "bump_signed", "stuck_time", "overshoot", "rms", "bump_true",
                "bump_signed_true")
CI_METRICS = ("bump", "bump_signed", "bump_true")


def summarise(reversals, options=None):
    """Median and spread of every metric over ``reversals`` (a bootstrap interval of
    the median of ``CI_METRICS`` with ``options``)."""
    return {m: _stats([getattr(r, m) for r in reversals],
                      options if m in CI_METRICS else None) for m in METRIC_NAMES}


def evaluated_values(metrics, metric="bump", direction=None):
    """The values of ``metric`` over the evaluated reversals of a ``RunMetrics.to_dict()``."""
    return [r[metric] for r in metrics["reversals"] if not r["warmup"]
            and r.get(metric) is not None and (direction is None or r["direction"] == direction)]


def run_metrics(t, v_ref, v_m, options=MetricOptions(), period=None, v_true=None, a_ref=None,
                duration=None):
    """Whole-run metrics: per reversal, summaries (with the warm-up rule), errors.

    Parameters
    ----------
    t, v_ref, v_m : ndarray
    options : MetricOptions
    period : float, optional
        Reference period, s, for the bump per period (default: from the reversals).
    v_true : ndarray, optional
        The true velocity (a simulation's ``v``): adds the bumps on it.
    a_ref : ndarray, optional
        The reference acceleration: the window rule's corners.
    duration : float, optional
        The run's planned duration, s (the warm-up rule's; default: its length).
    """
    t = np.asarray(t, float)
    v_ref = np.asarray(v_ref, float)
    v_m = np.asarray(v_m, float)
    revs = reversal_metrics(t, v_ref, v_m, options, v_true, a_ref)
    if revs:
        length = t[-1] - t[0] if duration is None else float(duration)
        t_warm = t[0] + options.warmup * length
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
        summary=summarise(evaluated, options),
        by_direction={d: summarise([r for r in evaluated if r.direction == d], options)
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
    """Median bump of a run given its signals dict (``t``, ``v_ref``, ``v_m``, and
    ``a_ref`` for the window rule where present), or None."""
    return median_bump(run_metrics(signals["t"], signals["v_ref"], signals["v_m"], options,
                                   a_ref=signals.get("a_ref")))


def reduction_factor(baseline_bump, bump):
    """``bump(none) / bump(compensator)``; None where undefined."""
    if baseline_bump is None or bump is None or bump <= 0.0:
        return None
    return baseline_bump / bump
