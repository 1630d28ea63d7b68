"""fcls_cli.metrics, exactly: hand-computed windows and brute-force bootstrap references.

Each value here is worked out by hand from a constructed signal, or by enumerating
every resample (``n ** n`` of them for ``n`` values), independent of the module's closed
forms (`make mutation`).
"""

import itertools
import math
from collections import Counter

import numpy as np
import pytest

from fcls_cli import metrics
from fcls_cli.metrics import (
    MetricOptions,
    bootstrap_median_ci,
    bootstrap_ratio_ci,
    evaluated_values,
    find_corners,
    find_reversals,
    median_bump,
    median_distribution,
    reduction_factor,
    reversal_metrics,
    reversal_windows,
    run_metrics,
    signals_median_bump,
    summarise,
)

DT = 0.01


def brute_median(values):
    """Every resample with replacement, equally likely: median -> probability."""
    n = len(values)
    c = Counter()
    for idx in itertools.product(range(n), repeat=n):
        c[float(np.median([values[i] for i in idx]))] += 1
    total = n ** n
    keys = sorted(c)
    return np.array(keys), np.array([c[k] / total for k in keys])


def brute_quantile(support, prob, q):
    cum = 0.0
    for s, p in zip(support, prob, strict=True):
        cum += p
        if cum >= q - 1e-12:
            return s
    return support[-1]


@pytest.mark.parametrize("values", [
    [3.0], [2.0, 5.0], [1.0, 4.0, 2.0], [1.0, 2.0, 3.0, 10.0], [4.0, 1.0, 1.0, 7.0],
    [0.5, 0.1, 0.9, 0.3, 0.7], [1.0, 2.0, 2.0, 3.0, 5.0, 8.0],
])
def test_median_distribution_is_every_resample(values):
    support, prob = median_distribution(values)
    ref_s, ref_p = brute_median(values)
    assert support == pytest.approx(ref_s, abs=0, rel=1e-15)
    assert prob == pytest.approx(ref_p, rel=1e-9, abs=1e-15)
    assert np.sum(prob) == pytest.approx(1.0, rel=1e-15)
    assert support.dtype == np.float64 and prob.dtype == np.float64


def test_median_distribution_empty():
    s, p = median_distribution([])
    assert len(s) == 0 and len(p) == 0


@pytest.mark.parametrize("values,level", [
    ([1.0, 4.0, 2.0, 8.0, 3.0], 0.9), ([1.0, 2.0, 3.0, 10.0], 0.5), ([2.0, 9.0], 0.95),
    ([1.0, 2.0, 2.0, 3.0, 5.0, 8.0], 0.8),
])
def test_exact_median_interval_against_every_resample(values, level):
    s, p = brute_median(values)
    lo = brute_quantile(s, p, 0.5 * (1 - level))
    hi = brute_quantile(s, p, 0.5 * (1 + level))
    assert bootstrap_median_ci(values, level) == (lo, hi)


def test_median_interval_by_seeded_resamples_and_none():
    v = np.array([1.0, 4.0, 2.0, 8.0, 3.0, 6.0])
    rng = np.random.default_rng(7)
    meds = [np.median(v[rng.integers(0, 6, size=6)]) for _ in range(500)]
    # numpy draws a (500, 6) block row by row: the same stream as 500 draws of 6
    want = tuple(np.percentile(meds, [5.0, 95.0]))
    assert bootstrap_median_ci(v, 0.9, resamples=500, seed=7) == pytest.approx(want, rel=1e-15)
    assert bootstrap_median_ci([], 0.9) is None
    assert bootstrap_median_ci([], 0.9, resamples=10) is None
    assert bootstrap_median_ci(v, 0.5, resamples=3, seed=8) != bootstrap_median_ci(
        v, 0.5, resamples=3, seed=7)


def brute_ratio_quantile(a, b, q):
    sa, pa = brute_median(a)
    sb, pb = brute_median(b)
    pairs = sorted((x / y if y > 0 else math.inf, px * py)
                   for x, px in zip(sa, pa, strict=True) for y, py in zip(sb, pb, strict=True))
    cum = 0.0
    for r, p in pairs:
        cum += p
        if cum >= q - 1e-12:
            return r
    return pairs[-1][0]


@pytest.mark.parametrize("num,den,level", [
    ([4.0, 6.0, 5.0], [1.0, 2.0, 1.5], 0.9),
    ([4.0, 6.0, 5.0, 9.0], [1.0, 2.0], 0.5),
    ([1.0, 2.0, 3.0], [0.0, 1.0, 2.0], 0.9),  # a zero median of den: infinite ratios
    ([0.0, 1.0, 3.0], [2.0, 4.0, 3.0], 0.8),  # a zero median of num: ratio 0
])
def test_exact_ratio_interval_against_every_resample(num, den, level):
    lo, hi = bootstrap_ratio_ci(num, den, level)
    want_lo = brute_ratio_quantile(num, den, 0.5 * (1 - level))
    want_hi = brute_ratio_quantile(num, den, 0.5 * (1 + level))
    for got, want in ((lo, want_lo), (hi, want_hi)):
        if math.isinf(want):
            assert got == math.inf
        else:
            # the exact answer is an atom of the ratio distribution; bisection lands on it
            assert got == pytest.approx(want, rel=1e-11, abs=1e-300)


def test_ratio_interval_infinite_when_den_is_mostly_zero_and_none():
    assert bootstrap_ratio_ci([1.0, 2.0, 3.0], [0.0, 0.0, 1.0], 0.9)[1] == math.inf
    lo, hi = bootstrap_ratio_ci([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], 0.9)
    assert lo == math.inf and hi == math.inf
    assert bootstrap_ratio_ci([], [1.0], 0.9) is None
    assert bootstrap_ratio_ci([1.0], [], 0.9) is None
    assert bootstrap_ratio_ci([], [1.0], 0.9, resamples=5) is None


def test_ratio_interval_by_seeded_resamples():
    a = np.array([4.0, 6.0, 5.0, 9.0])
    b = np.array([1.0, 2.0, 0.5])
    rng = np.random.default_rng(3)
    ma = np.median(a[rng.integers(0, 4, size=(300, 4))], axis=1)
    mb = np.median(b[rng.integers(0, 3, size=(300, 3))], axis=1)
    r = [x / y if y > 0 else math.inf for x, y in zip(ma, mb, strict=True)]
    want = tuple(np.percentile(r, [10.0, 90.0]))
    got = bootstrap_ratio_ci(a, b, 0.8, resamples=300, seed=3)
    assert got[0] == pytest.approx(want[0], rel=1e-15)
    assert got[1] == pytest.approx(want[1], rel=1e-15)


def test_find_reversals_exact():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    v = np.array([-1.0, 3.0, 2.0, 0.0, 0.0, -2.0, -1.0])
    # -1 -> 3 between t=0 and 1: t = 0 + 1 * (-1) / (-1 - 3) = 0.25, upwards
    # 2 -> (0, 0) -> -2: exact zeros at t = 3, 4: the middle, 3.5, downwards
    assert find_reversals(t, v) == [(0.25, "+"), (3.5, "-")]
    assert find_reversals(t, [0.0, 0.0, 1.0, 0, 0, 0, 0]) == []
    assert find_reversals(t, [1.0, 0, 0, 0, 0, 0, 2.0]) == []
    # a single exact zero sample between: the middle of the run of zeros is that sample
    assert find_reversals([0.0, 1.0, 2.0], [1.0, 0.0, -3.0]) == [(1.0, "-")]
    assert find_reversals([0.0, 2.0], [-3.0, 1.0]) == [(1.5, "+")]
    assert find_reversals([10.0, 12.0], [3.0, -1.0]) == [(11.5, "-")]


def _square(t, times):
    """A reference whose sign flips at ``times`` (from -1), and its acceleration: a jump
    of a_ref (a corner) ``0.25`` s after each flip."""
    v = -np.ones_like(t)
    a = np.zeros_like(t)
    for k, tr in enumerate(times):
        v[t >= tr] = 1.0 if k % 2 == 0 else -1.0
        a[(t >= tr + 0.25) & (t < tr + 0.25 + 1e-3)] = 1.0
    return v, a


def test_merge_by_the_windows_as_cut():
    """Reversals merge only where their windows, as the corner rule cuts them, overlap
    (the first of each cluster kept): with no corner the window is pre + post = 0.6 s;
    with a corner 0.25 s after each reversal it is 0.1 + 0.25 s."""
    t = np.round(np.arange(0.0, 4.0, 1e-3), 9)
    v, a = _square(t, [1.0, 1.45, 1.65, 2.5])
    # no corners: 1.45's window starts at 1.35, before 1.0's ends (1.5): merged; 1.65
    # (compared with the last kept, 1.0) starts at 1.55: kept, ends 2.15; 2.5 kept
    revs, merged = reversal_windows(t, v, v)
    assert [r.t for r in revs] == pytest.approx([1.0, 1.65, 2.5], abs=2e-3)
    assert merged == 1
    # cut at the corners: 1.0's window ends at 1.25, so 1.45 is kept (its end 1.70);
    # 1.65 starts at 1.55, inside it: merged
    revs, merged = reversal_windows(t, v, v, a_ref=a)
    assert [r.t for r in revs] == pytest.approx([1.0, 1.45, 2.5], abs=2e-3)
    assert merged == 1 and all(r.cut for r in revs)
    assert reversal_windows(t, np.ones_like(t), np.ones_like(t)) == ([], 0)


def test_find_corners_exact():
    t = np.arange(6.0)
    a = np.array([0.0, 0.0, 10.0, 10.0, 9.6, 9.0])
    # jumps 10 (> 0.5) at 1->2, 0.6 at 4->5 (> 0.5), 0.4 at 3->4 (not)
    assert list(find_corners(t, a)) == [2.0, 5.0]
    assert list(find_corners(t, [0.0, 0.0, 10.0, 10.0, 9.5, 9.5])) == [2.0]  # 0.5: not more
    assert list(find_corners(t, -a)) == [2.0, 5.0]
    assert len(find_corners(t, np.zeros(6))) == 0
    assert len(find_corners([0.0], [5.0])) == 0
    assert len(find_corners(t[:2], [0.0, np.inf])) == 0
    assert len(find_corners(t[:2], [0.0, np.nan])) == 0


def window_case():
    """v_ref = t - 1 on t = 0 .. 2 s (DT = 0.01): one upward reversal at t = 1."""
    t = np.round(np.arange(0, 201) * DT, 10)
    v_ref = t - 1.0
    return t, v_ref


def test_reversal_metrics_window_by_hand():
    t, v_ref = window_case()
    v_m = v_ref.copy()
    v_m[(t >= 1.0) & (t < 1.1 - 1e-9)] = 0.0  # stuck 1.00 .. 1.09
    v_m[(t >= 1.2 - 1e-9) & (t < 1.25 - 1e-9)] += 0.5  # leads by 0.5 for 5 samples
    v_m[90] = 0.2  # before the reversal, inside the window: e = -0.1 - 0.2 = -0.3
    o = MetricOptions(pre=0.1, post=0.5, stuck_threshold=0.035)
    (r,) = reversal_metrics(t, v_ref, v_m, o)
    assert r.t == 1.0 and r.direction == "+"
    e = v_ref - v_m
    win = e[90:151]  # t = 0.90 .. 1.50 inclusive
    assert r.bump == pytest.approx(0.5) and r.bump_signed == pytest.approx(-0.5)
    assert r.overshoot == pytest.approx(0.5)
    assert r.rms == pytest.approx(math.sqrt(np.mean(win ** 2)), rel=1e-12)
    # stuck: |v_m| < 0.035 and |v_ref| > 0.035: t = 1.04 .. 1.09 (6 samples)
    assert r.stuck_time == pytest.approx(6 * DT, rel=1e-9)
    assert r.window_end == 0.5 and not r.corner and not r.cut and r.corner_bump is None
    assert r.bump_true is None and r.bump_signed_true is None
    # the true velocity: bumps of v_ref - v_true
    v_true = v_ref.copy()
    v_true[95] -= 0.7  # lags by 0.7 before an upward reversal: e_s = +0.7
    (r,) = reversal_metrics(t, v_ref, v_m, o, v_true=v_true)
    assert r.bump_true == pytest.approx(0.7) and r.bump_signed_true == pytest.approx(0.7)
    # downward: signs flip
    (r,) = reversal_metrics(t, -v_ref, -v_m, o, v_true=-v_true)
    assert r.direction == "-"
    assert r.bump_signed == pytest.approx(-0.5) and r.bump_signed_true == pytest.approx(0.7)
    assert r.overshoot == pytest.approx(0.5)


def test_reversal_metrics_lagging_has_no_overshoot_and_edges():
    t, v_ref = window_case()
    v_m = v_ref.copy()
    v_m[100:110] = 0.0
    o = MetricOptions(pre=0.1, post=0.5, stuck_threshold=0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, o)
    assert r.bump == pytest.approx(0.09) and r.bump_signed == pytest.approx(0.09)
    assert r.overshoot == 0.0 and r.stuck_time == 0.0
    # the window must lie inside the run: exactly at the ends is inside
    assert len(reversal_metrics(t, v_ref, v_m, MetricOptions(pre=1.0, post=1.0))) == 1
    assert reversal_metrics(t, v_ref, v_m, MetricOptions(pre=1.01, post=0.5)) == []
    assert reversal_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=1.01)) == []
    # the window's first and last samples count (a bump on each edge)
    for i, val in ((90, 0.8), (150, 0.9)):
        vm = v_ref.copy()
        vm[i] -= val
        (r,) = reversal_metrics(t, v_ref, vm, MetricOptions(pre=0.1, post=0.5))
        assert r.bump == pytest.approx(val)
        vm[i - 1 if i == 90 else i + 1] -= 5.0  # just outside: not seen
        (r,) = reversal_metrics(t, v_ref, vm, MetricOptions(pre=0.1, post=0.5))
        assert r.bump == pytest.approx(val)


def test_reversal_metrics_corner_rules():
    t, v_ref = window_case()
    v_m = v_ref.copy()
    v_m[140] -= 0.6  # the corner's transient, after the corner at t = 1.3
    v_m[120] -= 0.2
    a = np.where(t < 1.3 - 1e-9, 1.0, 0.0)  # a_ref jumps at t = 1.3
    o = MetricOptions(pre=0.1, post=0.5)
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a)
    assert r.cut and not r.corner
    assert r.window_end == pytest.approx(0.3 - 0.5 * DT)
    assert r.bump == pytest.approx(0.2)
    assert r.corner_bump == pytest.approx(0.6)
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.5, corner="keep"),
                            a_ref=a)
    assert r.corner and not r.cut and r.window_end == 0.5 and r.bump == pytest.approx(0.6)
    assert r.corner_bump is None
    # a corner closer than MIN_POST after the reversal: full window, marked
    a2 = np.where(t < 1.03 - 1e-9, 1.0, 0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a2)
    assert r.corner and not r.cut and r.bump == pytest.approx(0.6)
    # exactly MIN_POST after: cut there
    a3 = np.where(t < 1.05 - 1e-9, 1.0, 0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a3)
    assert r.cut and r.window_end == pytest.approx(0.05 - 0.5 * DT)
    # a corner in the pre-window marks it; exactly at tr + post is outside
    a4 = np.where(t < 0.95 - 1e-9, 1.0, 0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a4)
    assert r.corner and not r.cut
    a5 = np.where(t < 1.5 - 1e-9, 1.0, 0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a5)
    assert not r.corner and not r.cut
    a6 = np.where(t < 0.9 - 1e-9, 1.0, 0.0)  # at tr - pre: outside
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a6)
    assert not r.corner
    a7 = np.where(t < 1.0 - 1e-9, 1.0, 0.0)  # at tr itself: before, inside
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a7)
    assert r.corner and not r.cut
    # a cut just before the window's end: the left-out part is the last sample (e = 0)
    a8 = np.where(t < 1.5 - 1e-9, 1.0, 0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.505), a_ref=a8)
    assert r.cut and r.corner_bump == 0.0


def test_summaries_and_evaluated_values():
    R = metrics.Reversal
    revs = [R(1.0, "+", 0.2, 0.2, 0.01, 0.0, 0.1), R(2.0, "-", 0.4, -0.4, 0.0, 0.4, 0.2),
            R(3.0, "+", 0.9, 0.9, 0.03, 0.0, 0.3, bump_true=0.5)]
    s = summarise(revs)
    assert s["bump"] == pytest.approx(
        {"median": 0.4, "min": 0.2, "max": 0.9, "q25": 0.3, "q75": 0.65, "n": 3}, rel=1e-14)
    assert s["bump"]["n"] == 3 and type(s["bump"]["n"]) is int
    assert s["bump_true"] == {"median": 0.5, "min": 0.5, "max": 0.5, "q25": 0.5, "q75": 0.5,
                              "n": 1}
    assert s["corner_bump"] is None
    assert set(s) == set(metrics.METRIC_NAMES)
    o = MetricOptions(level=0.5)
    s = summarise(revs, o)
    assert (s["bump"]["ci_lo"], s["bump"]["ci_hi"]) == bootstrap_median_ci([0.2, 0.4, 0.9], 0.5)
    assert "ci_lo" in s["bump_signed"] and "ci_lo" in s["bump_true"]
    assert "ci_lo" not in s["rms"] and "ci_lo" not in s["stuck_time"]
    d = {"reversals": [{"warmup": True, "direction": "+", "bump": 1.0},
                       {"warmup": False, "direction": "+", "bump": 2.0},
                       {"warmup": False, "direction": "-", "bump": 3.0},
                       {"warmup": False, "direction": "-", "bump": None}]}
    assert evaluated_values(d) == [2.0, 3.0]
    assert evaluated_values(d, direction="-") == [3.0]
    assert evaluated_values(d, "bump", "+") == [2.0]
    assert evaluated_values({"reversals": [{"warmup": False, "direction": "+"}]}) == []


def test_run_metrics_warmup_period_and_errors():
    t = np.round(np.arange(0, 1001) * DT, 10)  # 0 .. 10 s
    v_ref = np.sin(np.pi * t)  # reversals at 1, 2, ..., 9 s
    v_m = v_ref.copy()
    for k in range(1, 10):
        v_m[100 * k + 3] -= 0.01 * k * (1 if k % 2 else -1)  # bump 0.01 k after reversal k
    o = MetricOptions(pre=0.1, post=0.4, warmup=0.5)
    rm = run_metrics(t, v_ref, v_m, o)
    assert [round(r.t, 6) for r in rm.reversals] == [float(k) for k in range(1, 10)]
    assert [r.warmup for r in rm.reversals] == [True] * 4 + [False] * 5
    assert rm.summary["bump"]["median"] == pytest.approx(0.07)
    assert rm.summary["bump"]["n"] == 5
    assert rm.by_direction["+"]["bump"]["n"] == 2 and rm.by_direction["-"]["bump"]["n"] == 3
    assert rm.by_direction["+"]["bump"]["median"] == pytest.approx(0.07)
    assert rm.by_direction["-"]["bump"]["median"] == pytest.approx(0.07)
    assert rm.by_direction["-"]["bump"]["max"] == pytest.approx(0.09)
    assert [r.direction for r in rm.reversals][:2] == ["-", "+"]
    assert median_bump(rm) == pytest.approx(0.07)
    # the period is twice the median spacing (2 s): groups [0,2), [2,4), ...
    assert [p["period"] for p in rm.per_period] == [0, 1, 2, 3, 4]
    assert [p["t"] for p in rm.per_period] == [1.0, 3.0, 5.0, 7.0, 9.0]
    assert [p["bump"] for p in rm.per_period] == pytest.approx([0.01, 0.03, 0.05, 0.07, 0.09])
    rm = run_metrics(t, v_ref, v_m, o, period=5.0)
    assert [p["bump"] for p in rm.per_period] == pytest.approx([0.04, 0.09])
    assert [p["t"] for p in rm.per_period] == [2.5, 7.5]
    # the planned duration sets the warm-up instant
    rm = run_metrics(t, v_ref, v_m, o, duration=4.0)
    assert [r.warmup for r in rm.reversals] == [True] + [False] * 8
    rm = run_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.4, warmup=1.0))
    assert [r.warmup for r in rm.reversals] == [True] * 8 + [False]
    rm = run_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.4, warmup=0.0))
    assert not any(r.warmup for r in rm.reversals)
    e = v_ref - v_m
    assert rm.rms_error == pytest.approx(math.sqrt(np.mean(e * e)), rel=1e-12)
    high = np.abs(v_ref) > 0.5
    assert rm.high_velocity_rms == pytest.approx(math.sqrt(np.mean(e[high] ** 2)), rel=1e-12)
    assert rm.high_velocity_rms != rm.rms_error
    d = rm.to_dict()
    assert d["reversals"][0]["bump"] == rm.reversals[0].bump and d["per_period"] == rm.per_period


def test_run_metrics_few_or_no_reversals():
    t = np.round(np.arange(0, 301) * DT, 10)
    v_ref = t - 1.5
    rm = run_metrics(t, v_ref, v_ref)
    assert len(rm.reversals) == 1 and not rm.reversals[0].warmup  # the last is evaluated
    assert rm.per_period == []  # fewer than three reversals: no period
    rm = run_metrics(t, v_ref, v_ref, period=1.0)
    assert rm.per_period == [{"period": 1, "t": 1.5, "bump": 0.0}]
    rm = run_metrics(t, np.ones_like(t), np.zeros_like(t))
    assert rm.reversals == [] and rm.per_period == [] and median_bump(rm) is None
    assert rm.rms_error == 1.0 and rm.high_velocity_rms == 1.0
    rm = run_metrics(t, np.zeros_like(t), np.zeros_like(t))
    assert rm.high_velocity_rms == 0.0


def test_signals_median_bump_uses_the_corner_rule():
    t, v_ref = window_case()
    v_m = v_ref.copy()
    v_m[140] -= 0.6
    v_m[120] -= 0.2
    a = np.where(t < 1.3 - 1e-9, 1.0, 0.0)
    sig = {"t": t, "v_ref": v_ref, "v_m": v_m}
    o = MetricOptions(pre=0.1, post=0.5)
    assert signals_median_bump(sig, o) == pytest.approx(0.6)
    assert signals_median_bump({**sig, "a_ref": a}, o) == pytest.approx(0.2)


def test_reduction_factor_exact():
    assert reduction_factor(1.0, 0.25) == 4.0
    assert reduction_factor(0.0, 0.5) == 0.0
    assert reduction_factor(1.0, None) is None
    assert reduction_factor(1.0, -1.0) is None


@pytest.mark.parametrize("num,den,level", [
    ([0.0, 1.0, 3.0], [0.0, 2.0, 4.0], 0.8),  # zeros in both: 0/0 counts as infinite
    ([2.0, 3.5, 5.0], [0.1, 0.3, 0.2, 0.5], 0.9),  # den below 1
    ([0.0011, 0.0013, 0.0012], [1.1, 0.9, 1.3], 0.6),  # ratios ~1e-3
    ([1.7, 2.9, 0.4, 3.3, 2.2], [0.7, 1.9, 1.1, 0.3], 0.5),
    ([0.0, 0.001, 0.002], [1.0, 1.1, 1.2], 0.9),  # bisection from 0 to a small quantile
    ([0.0, 0.001, 0.002], [1.0, 1.1, 1.2], 0.5),
])
def test_exact_ratio_interval_more_cases(num, den, level):
    test_exact_ratio_interval_against_every_resample(num, den, level)


def test_ratio_quantile_at_an_atom_whose_probability_is_q():
    # den = [1]: the ratio is median(num): {1: 1/4, 1.5: 1/2, 2: 1/4}
    lo, hi = bootstrap_ratio_ci([1.0, 2.0], [1.0], 0.5)
    assert lo == 1.0  # the smallest ratio already reaches q: returned as it is
    assert hi == pytest.approx(1.5, rel=1e-12)  # bisection to the atom, not the next one
    # P(median(den) > 0) = 3/4 for den = [0, 1]: the 0.75 quantile is still finite
    lo, hi = bootstrap_ratio_ci([1.0], [0.0, 1.0], 0.5)
    assert lo == pytest.approx(1.0, rel=1e-12) and hi == pytest.approx(2.0, rel=1e-12)


def test_resampled_intervals_on_continuous_values():
    rng0 = np.random.default_rng(11)
    a = rng0.uniform(1.0, 2.0, 15)
    b = np.r_[rng0.uniform(0.5, 1.0, 12), 0.0, 0.0, 0.0]
    rng = np.random.default_rng(5)
    meds = np.median(a[rng.integers(0, 15, size=(400, 15))], axis=1)
    want = tuple(np.percentile(meds, [5.0, 95.0]))
    assert bootstrap_median_ci(a, 0.9, resamples=400, seed=5) == want
    rng = np.random.default_rng(5)
    ma = np.median(a[rng.integers(0, 15, size=(400, 15))], axis=1)
    mb = np.median(b[rng.integers(0, 15, size=(400, 15))], axis=1)
    r = np.array([x / y if y > 0 else np.inf for x, y in zip(ma, mb, strict=True)])
    np.testing.assert_equal(bootstrap_ratio_ci(a, b, 0.6, resamples=400, seed=5),
                            tuple(np.percentile(r, [20.0, 80.0])))
    bz = np.r_[b[:7], np.zeros(8)]  # median(den) is mostly 0: the upper quantile infinite
    rng = np.random.default_rng(5)
    ma = np.median(a[rng.integers(0, 15, size=(400, 15))], axis=1)
    mb = np.median(bz[rng.integers(0, 15, size=(400, 15))], axis=1)
    assert (mb == 0).sum() > 200
    r = np.array([x / y if y > 0 else np.inf for x, y in zip(ma, mb, strict=True)])
    got = bootstrap_ratio_ci(a, bz, 0.2, resamples=400, seed=5)

    def linear_quantile(x, q):  # numpy's default rule, written out; inf next to inf is inf
        x = np.sort(x)
        pos = q / 100.0 * (len(x) - 1)
        k = int(np.floor(pos))
        f = pos - k
        if f == 0.0 or x[k] == x[min(k + 1, len(x) - 1)]:
            return float(x[k])
        return float(x[k] + f * (x[k + 1] - x[k]))

    want = (linear_quantile(r, 40.0), linear_quantile(r, 60.0))
    assert want[1] == np.inf  # the upper end over a zero median: infinite, not NaN
    assert got == want


def test_find_corners_two_samples():
    assert list(find_corners([0.0, 1.0], [0.0, 10.0])) == [1.0]


def test_run_metrics_warmup_instant_from_the_first_sample_and_v_true():
    t = np.round(10.0 + np.arange(0, 1001) * DT, 10)  # 10 .. 20 s
    v_ref = np.sin(np.pi * (t - 0.998))  # reversals at 10.998, 11.998, ...
    v_m = v_ref.copy()
    rm = run_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.4))
    ts = [r.t for r in rm.reversals]
    assert ts == pytest.approx([10.998 + k for k in range(9)], abs=1e-6)
    # warm-up: before 10 + 0.5 * (20 - 10) = 15 s; 14.998 is one
    assert [r.warmup for r in rm.reversals] == [True] * 5 + [False] * 4
    v_true = v_ref - 0.25 * np.cos(np.pi * (t - 0.998))
    rm = run_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.4), v_true=v_true)
    assert all(r.bump_true == pytest.approx(0.25, rel=1e-3) for r in rm.reversals)
    assert rm.summary["bump_true"]["n"] == 4


def test_run_metrics_intervals_and_the_high_velocity_threshold():
    t = np.round(np.arange(0, 1001) * DT, 10)
    v_ref = np.sin(np.pi * t)
    v_m = v_ref.copy()
    for k in range(1, 10):
        v_m[100 * k + 3] -= 0.01 * k * (1 if k % 2 else -1)
    o = MetricOptions(pre=0.1, post=0.4, warmup=0.0, level=0.5)
    rm = run_metrics(t, v_ref, v_m, o)
    bumps = [r.bump for r in rm.reversals]
    assert (rm.summary["bump"]["ci_lo"], rm.summary["bump"]["ci_hi"]) == \
        bootstrap_median_ci(bumps, 0.5)
    plus = [r.bump for r in rm.reversals if r.direction == "+"]
    assert (rm.by_direction["+"]["bump"]["ci_lo"], rm.by_direction["+"]["bump"]["ci_hi"]) == \
        bootstrap_median_ci(plus, 0.5)
    # |v_ref| exactly half its maximum is not "high"
    t5 = np.arange(5.0)
    rm = run_metrics(t5, [2.0, 1.0, 1.0, 1.0, 2.0], [2.0, 0.0, 0.0, 0.0, 2.0])
    assert rm.high_velocity_rms == 0.0 and rm.rms_error == pytest.approx(math.sqrt(0.6))


def test_signals_median_bump_passes_the_options():
    t, v_ref = window_case()
    v_m = v_ref.copy()
    v_m[140] -= 0.6
    v_m[120] -= 0.2
    sig = {"t": t, "v_ref": v_ref, "v_m": v_m}
    assert signals_median_bump(sig, MetricOptions(pre=0.1, post=0.3)) == pytest.approx(0.2)
    assert signals_median_bump(sig) == pytest.approx(0.6)


def test_exact_interval_at_atoms_whose_cumulative_probability_is_q():
    # median of a resample of [1, 2]: 1 (1/4), 1.5 (1/2), 2 (1/4); q = 0.25 and 0.75
    assert bootstrap_median_ci([1.0, 2.0], 0.5) == (1.0, 1.5)


def test_stats_pass_the_resampling_options():
    R = metrics.Reversal
    vals = [0.13, 0.71, 0.42, 0.25, 0.93, 0.58, 0.36, 0.67]
    revs = [R(float(i), "+", v, v, 0.0, 0.0, 0.1) for i, v in enumerate(vals)]
    o = MetricOptions(level=0.8, resamples=50, seed=3)
    s = summarise(revs, o)
    assert (s["bump"]["ci_lo"], s["bump"]["ci_hi"]) == bootstrap_median_ci(vals, 0.8, 50, 3)
    assert (s["bump"]["ci_lo"], s["bump"]["ci_hi"]) != bootstrap_median_ci(vals, 0.8, 50, 1)
    assert (s["bump"]["ci_lo"], s["bump"]["ci_hi"]) != bootstrap_median_ci(vals, 0.8)


def test_reversals_merged_and_early_ones_skipped():
    t = np.round(np.arange(0, 301) * DT, 10)  # 0 .. 3 s
    # sign changes at 0.05 (window not inside the run), 1.0, 1.05, 1.1 (chatter) and 2.0
    v_ref = np.where(t < 0.05, -1.0, 1.0)
    v_ref = np.where((t >= 1.0) & (t < 1.05), -1.0, v_ref)
    v_ref = np.where((t >= 1.1) & (t < 2.0), -1.0, v_ref)
    v_ref = v_ref + 0.0
    revs = reversal_metrics(t, v_ref, v_ref, MetricOptions(pre=0.1, post=0.4))
    assert [round(r.t, 3) for r in revs] == [0.995, 1.995]
    assert [r.direction for r in revs] == ["-", "+"]


def test_window_edges_with_a_start_before_zero():
    t = np.round(np.arange(-100, 101) * DT, 10)  # -1 .. 1 s, t[105] == 0.05 exactly
    v_ref = t.copy()  # exactly 0 at t = 0: the reversal instant is 0.0
    v_m = v_ref.copy()
    o = MetricOptions(pre=0.1, post=0.5)
    (r,) = reversal_metrics(t, v_ref, v_m, o)
    assert r.t == 0.0 and not r.corner and not r.cut  # no a_ref: no corner anywhere
    # a corner exactly MIN_POST (0.05) after the reversal: the window is cut there
    a = np.where(t < 0.05 - 1e-9, 1.0, 0.0)
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a)
    assert r.cut and r.window_end == pytest.approx(0.05 - 0.5 * DT)
    # corners at the reversal itself and 0.3 s later: cut at the later one, and marked
    a2 = np.where(t < 0.0 - 1e-9, 2.0, np.where(t < 0.3 - 1e-9, 1.0, 0.0))
    (r,) = reversal_metrics(t, v_ref, v_m, o, a_ref=a2)
    assert r.cut and r.corner and r.window_end == pytest.approx(0.3 - 0.5 * DT)
    # the corner's transient on the full window's last sample counts, the next does not
    vm = v_m.copy()
    vm[150] -= 0.4  # t = 0.5 = tr + post
    vm[151] -= 0.9  # outside the full window
    (r,) = reversal_metrics(t, v_ref, vm, o, a_ref=np.where(t < 0.3 - 1e-9, 1.0, 0.0))
    assert r.cut and r.corner_bump == pytest.approx(0.4)
    # without a corner the window ends at tr + post: a spike one sample later is not seen
    vm = v_m.copy()
    vm[150] -= 0.4
    vm[151] -= 0.9
    (r,) = reversal_metrics(t, v_ref, vm, o)
    assert r.bump == pytest.approx(0.4) and r.window_end == 0.5
        # stuck: |v_ref| exactly at the threshold is not "above" it
    vm = v_m.copy()
    vm[100:110] = 0.0
    thr = float(v_ref[104])
    (r,) = reversal_metrics(t, v_ref, vm, MetricOptions(pre=0.1, post=0.5, stuck_threshold=thr))
    assert r.stuck_time == pytest.approx(5 * DT, rel=1e-9)


def test_per_period_bumps_with_a_shorter_period_and_negative_times():
    t = np.round(np.arange(0, 601) * DT, 10)  # 0 .. 6 s
    v_ref = np.sin(2 * np.pi * t)  # reversals every 0.5 s: period 1 s
    v_m = v_ref.copy()
    rm = run_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.2))
    assert [p["period"] for p in rm.per_period] == [0, 1, 2, 3, 4, 5]
    assert [p["t"] for p in rm.per_period] == [0.5, 1.5, 2.5, 3.5, 4.5, 5.5]
    # exactly three reversals are enough for a period from them
    t3 = np.round(np.arange(0, 401) * DT, 10)
    v3 = np.sin(np.pi * t3)  # reversals at 1, 2, 3 s
    rm = run_metrics(t3, v3, v3, MetricOptions(pre=0.1, post=0.2))
    assert len(rm.reversals) == 3
    assert [p["period"] for p in rm.per_period] == [0, 1]  # period 2 s
    tn = np.round(np.arange(-200, 201) * DT, 10)  # -2 .. 2 s
    v = np.cos(np.pi * tn)  # reversals at -1.5, -0.5, 0.5, 1.5
    rm = run_metrics(tn, v, v, MetricOptions(pre=0.1, post=0.2), period=2.0)
    assert [p["period"] for p in rm.per_period] == [-1, 0]
    assert [p["t"] for p in rm.per_period] == [-1.0, 1.0]


@pytest.mark.parametrize("samples, level, want", [
    ([1.0, 2.0, np.inf, np.inf], 0.9, (1.15, np.inf)),  # the upper end between two infs
    ([np.inf] * 5, 0.5, (np.inf, np.inf)),
    ([1.0, 2.0, 3.0, np.inf], 0.5, (1.75, np.inf)),  # position 2.25: next to the inf
    ([1.0, 2.0, 3.0, 4.0], 0.5, (1.75, 3.25)),  # no inf: numpy's linear rule
])
def test_interval_ends_over_infinite_ratios_are_never_nan(samples, level, want):
    """A ratio over a zero median is inf; its interval end is inf, not numpy's NaN
    (``inf - inf`` in the interpolation). The wanted ends by hand: positions
    ``q (n - 1)`` = 0.15 and 2.85 of 3 (first case), 0.75 and 2.25 (the others)."""
    got = metrics._quantile_pair(np.array(samples), level)
    assert got == pytest.approx(want)
