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

import math
from dataclasses import asdict, dataclass, field

import numpy as np

DEFAULT_PRE = 0.1
DEFAULT_POST = 0.5
DEFAULT_STUCK_THRESHOLD = 0.1
DEFAULT_WARMUP = 0.5
DEFAULT_LEVEL = 0.95
DEFAULT_RESAMPLES = 0  # exact: every resample (median_distribution)
MEDIAN_GAPS = 80  # order-statistic gaps enumerated for an even count's median
DEFAULT_SEED = 1
DEFAULT_MARGIN = 0.05  # "A is better than B": the ratio's interval lies above 1 + this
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
        0: the exact bootstrap distribution (every resample); else that many seeded
        resamples.
    seed : int
        Seed of the bootstrap (with ``resamples > 0``).
    margin : float
        Practical margin of a comparison: A is better than B only where the interval
        of ``median bump(B) / median bump(A)`` lies above ``1 + margin``.
    """

    pre: float = DEFAULT_PRE
    post: float = DEFAULT_POST
    stuck_threshold: float = DEFAULT_STUCK_THRESHOLD
    warmup: float = DEFAULT_WARMUP
    corner: str = "clip"
    level: float = DEFAULT_LEVEL
    resamples: int = DEFAULT_RESAMPLES
    seed: int = DEFAULT_SEED
    margin: float = DEFAULT_MARGIN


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
    cut: bool = False  # the window was cut before the reference's next corner
    # the largest |e| in the part of the full window the cut left out (the corner's
    # transient), rad/s; None where the window was not cut
    corner_bump: float | None = None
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
    merged: int = 0  # reversals left out: their window overlapped the one before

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


def _window_end(tr, corners, options):
    """``(post, corner inside, cut)``: how far after ``tr`` its window reaches (the window
    rule of the module's text)."""
    post, inside, cut = options.post, False, False
    after = corners[(corners > tr) & (corners < tr + post)]
    if len(after):
        if options.corner == "clip" and after[0] - tr >= MIN_POST:
            post, cut = float(after[0] - tr), True
        else:
            inside = True
    return post, inside, cut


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
    """Per-reversal metrics of one run (:func:`reversal_windows` without the merge count)."""
    return reversal_windows(t, v_ref, v_m, options, v_true, a_ref)[0]


def reversal_windows(t, v_ref, v_m, options=MetricOptions(), v_true=None, a_ref=None):
    """Per-reversal metrics of one run, and how many reversals were merged.

    Reversals whose window is not fully inside the run are left out. With
    ``a_ref`` the window rule applies (module docstring); with ``v_true`` the
    bumps on the true velocity are added. Reversals closer together than the window
    are merged (spec): a reversal whose window ``[t_r - pre, t_r + post]`` (``post``
    as the window rule cuts it) begins before the last kept one's ends is left out,
    the first of each cluster kept. Decision: the windows as cut, not ``pre + post``:
    on a turnaround with reversals 0.58 s apart, windows cut at the plateau to 0.37 s
    overlapped nothing, yet every other reversal (one whole direction) was dropped.

    Returns
    -------
    (list of Reversal, int)
    """
    t = np.asarray(t, float)
    v_ref = np.asarray(v_ref, float)
    v_m = np.asarray(v_m, float)
    dt = t[1] - t[0]
    e = v_ref - v_m
    e_true = None if v_true is None else v_ref - np.asarray(v_true, float)
    corners = np.zeros(0) if a_ref is None else find_corners(t, a_ref)
    out, merged, last_end = [], 0, -math.inf
    thr = options.stuck_threshold
    t0, t_end = t[0], t[-1]
    for tr, d in find_reversals(t, v_ref):
        post, inside, cut = _window_end(tr, corners, options)
        if tr - options.pre < last_end:  # its window overlaps the last kept one's
            merged += 1
            continue
        if tr - options.pre < t0 or tr + options.post > t_end:
            continue
        last_end = tr + post
        if cut:
            post -= 0.5 * dt  # the last sample before the corner
        before = corners[(corners > tr - options.pre) & (corners <= tr)]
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
            window_end=float(post), corner=inside, cut=cut)
        if cut:
            i_full = int(np.floor((tr + options.post - t0) / dt + 1e-9)) + 1
            r.corner_bump = float(np.max(np.abs(e[i1:i_full]))) if i_full > i1 else 0.0
        if e_true is not None:
            et = e_true[i0:i1]
            kt = int(np.argmax(np.abs(et)))
            r.bump_true, r.bump_signed_true = float(abs(et[kt])), float(et[kt] * sign)
        out.append(r)
    return out, merged


def median_distribution(values):
    """The exact bootstrap distribution of the median of ``values``: ``(support,
    probabilities)``, the support sorted and distinct.

    Every resample of ``n`` values drawn with replacement, in closed form (no Monte
    Carlo): with the values sorted, ``S_k`` (the draws among the ``k`` smallest) is
    binomial ``(n, k/n)``. For odd ``n`` the median is the ``(n+1)/2``-th order
    statistic ``x_k`` of the resample, ``P(median <= x_k) = P(S_k >= (n+1)/2)``. For
    even ``n`` (``m = n/2``) it is ``(x_i + x_j)/2`` with ``x_i``, ``x_j`` the ``m``-th
    and ``m+1``-th order statistics: ``j = i`` with probability ``P(S_{i-1} < m,
    S_i > m)``, and ``j > i`` with ``P(S_{i-1} < m, S_i = m)`` times the chance that the
    other ``n - m`` draws leave ``x_{i+1} .. x_{j-1}`` out and hit ``x_j`` (gaps up to
    ``MEDIAN_GAPS``; longer ones have probability below 1e-16 of the run's).
    """
    from scipy.stats import binom

    x = np.sort(np.asarray(values, float))
    n = len(x)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    k = np.arange(n + 1)
    if n % 2:
        cdf = binom.sf((n + 1) // 2 - 1, n, k[1:] / n)  # P(S_k >= (n+1)/2), k = 1..n
        prob = np.diff(np.r_[0.0, cdf])
        support = x
    else:
        m = n // 2
        i = np.arange(1, n + 1)
        left = (n - i) / (n - i + 1.0)  # P(a draw outside x_1..x_{i-1} also misses x_i)
        miss = left ** (n - m)
        p_prev_le = binom.cdf(m - 1, n, (i - 1) / n)  # P(S_{i-1} <= m-1)
        p_prev_eq = binom.pmf(m, n, (i - 1) / n)  # P(S_{i-1} = m)
        same = p_prev_le - binom.cdf(m, n, i / n) + p_prev_eq * miss
        at = binom.pmf(m, n, i / n) - p_prev_eq * miss  # P(S_{i-1} < m, S_i = m)
        gaps = np.arange(1, min(n - 1, MEDIAN_GAPS) + 1)
        ii = i[:, None]
        jj = ii + gaps[None, :]
        ok = jj <= n
        rest = np.where(ok, n - ii, 1).astype(float)
        hit = (np.clip(n - jj + 1, 0, None) / rest) ** (n - m) - (
            np.clip(n - jj, 0, None) / rest) ** (n - m)
        pair = np.where(ok, at[:, None] * hit, 0.0)
        xj = x[np.clip(jj, 1, n) - 1]
        support = np.r_[x, (0.5 * (x[ii - 1] + xj))[ok]]
        prob = np.r_[same, pair[ok]]
    prob = np.clip(prob, 0.0, None)
    order = np.argsort(support, kind="stable")
    support, prob = support[order], prob[order]
    distinct, start = np.unique(support, return_index=True)
    prob = np.add.reduceat(prob, start)
    return distinct, prob / prob.sum()


def _inverse_cdf(support, prob, q):
    """The smallest support value whose cumulative probability reaches ``q``."""
    cdf = np.cumsum(prob)
    return float(support[min(len(support) - 1, int(np.searchsorted(cdf, q - 1e-12)))])


def _ratio_quantile(a, pa, b, pb, q):
    """The ``q`` quantile of ``A / B`` for independent discrete ``A`` and ``B`` (a zero
    ``B`` counts as ``inf``), by bisection on its distribution function."""
    cdf_a = np.cumsum(pa)
    pos = b > 0.0
    b, pb = b[pos], pb[pos]
    if pb.sum() < q - 1e-12:  # the quantile is infinite
        return float("inf")

    def cdf(r):
        k = np.searchsorted(a, r * b, side="right")
        return float(np.sum(pb * np.where(k > 0, cdf_a[np.clip(k - 1, 0, None)], 0.0)))

    lo_r = (a[0] / b[-1]) if a[0] > 0 else 0.0
    hi_r = a[-1] / b[0]
    if cdf(lo_r) >= q - 1e-12:
        return float(lo_r)
    for _ in range(200):  # relative precision far below the digits shown
        mid = 0.5 * (lo_r + hi_r) if lo_r <= 0 else math.sqrt(lo_r * hi_r)
        if cdf(mid) >= q - 1e-12:
            hi_r = mid
        else:
            lo_r = mid
        if hi_r - lo_r <= 1e-13 * hi_r:
            break
    return float(hi_r)


def _quantile_pair(samples, level):
    """The central ``level`` interval of ``samples``; a quantile that falls on or next to
    an infinite sample (a ratio over a zero median) is infinite, never NaN.

    numpy interpolates ``inf - inf`` to NaN, so the infinite samples are stood in for by
    the largest float and a quantile beyond the finite samples' range is mapped back.
    """
    s = np.asarray(samples, float)
    inf = np.isinf(s)
    if inf.any():
        fin = s[~inf]
        top = float(fin.max()) if fin.size else 0.0
        bottom = float(fin.min()) if fin.size else 0.0
        s = np.where(inf, np.copysign(np.finfo(float).max, s), s)
    lo, hi = np.percentile(s, [50.0 * (1.0 - level), 50.0 * (1.0 + level)])
    if inf.any():
        lo, hi = (math.inf if q > top else -math.inf if q < bottom else q for q in (lo, hi))
    return float(lo), float(hi)


def bootstrap_median_ci(values, level=DEFAULT_LEVEL, resamples=DEFAULT_RESAMPLES,
                        seed=DEFAULT_SEED):
    """Percentile-bootstrap interval of the median of ``values``: ``(lo, hi)``.

    ``resamples = 0`` (the default): the exact bootstrap distribution of the median
    (:func:`median_distribution`, every resample), its ``(1 - level)/2`` and ``(1 +
    level)/2`` quantiles (the smallest medians whose cumulative probability reaches
    them); no seed, nothing random. ``resamples > 0``: that many resamples of
    ``len(values)`` values drawn with replacement (``numpy.random.default_rng(seed)``),
    the resampled medians' quantiles. None for no values.
    """
    a = np.asarray(values, float)
    if not len(a):
        return None
    if not resamples:
        support, prob = median_distribution(a)
        return (_inverse_cdf(support, prob, 0.5 * (1.0 - level)),
                _inverse_cdf(support, prob, 0.5 * (1.0 + level)))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(resamples, len(a)))
    return _quantile_pair(np.median(a[idx], axis=1), level)


def bootstrap_ratio_ci(num, den, level=DEFAULT_LEVEL, resamples=DEFAULT_RESAMPLES,
                       seed=DEFAULT_SEED):
    """Percentile-bootstrap interval of ``median(num) / median(den)``.

    Both sets are resampled independently; a resample whose ``median(den)`` is 0
    counts as ``inf``. ``resamples = 0`` (the default): the exact distribution of the
    ratio of the two exact median distributions, its quantiles; ``resamples > 0``:
    that many resamples of each (``num`` first, from one seeded generator). None
    where either set is empty.
    """
    a = np.asarray(num, float)
    b = np.asarray(den, float)
    if not len(a) or not len(b):
        return None
    if not resamples:
        sa, pa = median_distribution(a)
        sb, pb = median_distribution(b)
        return (_ratio_quantile(sa, pa, sb, pb, 0.5 * (1.0 - level)),
                _ratio_quantile(sa, pa, sb, pb, 0.5 * (1.0 + level)))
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
    if options is not None and len(a) >= CI_MIN_VALUES:
        out["ci_lo"], out["ci_hi"] = bootstrap_median_ci(a, options.level, options.resamples,
                                                         options.seed)
    elif options is not None:  # one value resampled is itself: no interval to give
        out["ci_lo"] = out["ci_hi"] = None
    return out


CI_MIN_VALUES = 2  # a median's (and a factor's) interval needs this many values


METRIC_NAMES = ("bump", "bump_signed", "stuck_time", "overshoot", "rms", "bump_true",
                "bump_signed_true", "corner_bump")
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
    revs, merged = reversal_windows(t, v_ref, v_m, options, v_true, a_ref)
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
        merged=merged,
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
