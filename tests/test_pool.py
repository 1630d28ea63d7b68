"""fcls_cli.identify.pool against a plain-Python DerSimonian-Laird reference (`make mutation`).

The reference follows DerSimonian & Laird (1986) term by term in loops, independent of
the module's vectorised form; outliers and the held-out check are checked on cases whose
answer is known by construction.
"""

import math
import statistics

import pytest

from fcls_cli.identify import pool
from fcls_cli.identify.pool import Pooled, RunValue, find_outliers, random_effects


def dl_reference(values, ses):
    """DerSimonian-Laird: fixed-effect weights, Q, C, tau^2, random-effects mean and se."""
    w = [1.0 / s ** 2 for s in ses]
    sw = sum(w)
    mean_fe = sum(wi * vi for wi, vi in zip(w, values, strict=True)) / sw
    q = sum(wi * (vi - mean_fe) ** 2 for wi, vi in zip(w, values, strict=True))
    c = sw - sum(wi * wi for wi in w) / sw
    tau2 = max(0.0, (q - (len(values) - 1)) / c)
    ws = [1.0 / (s ** 2 + tau2) for s in ses]
    mean = sum(wi * vi for wi, vi in zip(ws, values, strict=True)) / sum(ws)
    return mean, 1.0 / math.sqrt(sum(ws)), math.sqrt(tau2)


@pytest.mark.parametrize("values,ses", [
    ([1.0, 1.1, 0.95, 1.3], [0.02, 0.05, 0.03, 0.04]),  # spread beyond the se: tau > 0
    ([2.0, 2.001, 1.999], [0.1, 0.2, 0.15]),  # within the se: tau = 0
    ([5.0, 7.0], [1.0, 0.5]),
    ([5.0, 7.0, 6.5], [1.0, 2.0, 1.5]),  # C = 0.95: below 1, above 0
])
def test_random_effects_matches_the_reference(values, ses):
    got = random_effects(values, ses)
    ref = dl_reference(values, ses)
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-15)


def test_random_effects_tau_is_positive_or_zero_as_the_case_is():
    _, _, tau = random_effects([1.0, 1.1, 0.95, 1.3], [0.02, 0.05, 0.03, 0.04])
    assert tau > 0.1
    m, se, tau = random_effects([2.0, 2.001, 1.999], [0.1, 0.2, 0.15])
    assert tau == 0.0
    w = [1 / 0.01, 1 / 0.04, 1 / 0.0225]
    assert m == pytest.approx((2.0 * w[0] + 2.001 * w[1] + 1.999 * w[2]) / sum(w), rel=1e-14)
    assert se == pytest.approx(1 / math.sqrt(sum(w)), rel=1e-14)


def test_random_effects_one_run_and_missing_se():
    assert random_effects([3.0], [0.2]) == (3.0, 0.2, 0.0)
    assert random_effects([3.0], [None]) == (3.0, None, 0.0)
    assert random_effects([3.0], [0.0]) == (3.0, None, 0.0)
    assert random_effects([3.0], [math.inf]) == (3.0, None, 0.0)
    assert random_effects([3.0], [-1.0]) == (3.0, None, 0.0)
    v = [1.0, 2.0, 4.0]
    sd = statistics.stdev(v)
    for ses in ([None, 0.1, 0.1], [0.1, 0.0, 0.1], [0.1, 0.1, math.nan]):
        m, se, tau = random_effects(v, ses)
        assert m == pytest.approx(7.0 / 3.0, rel=1e-14)
        assert se == pytest.approx(sd / math.sqrt(3), rel=1e-14)
        assert tau == pytest.approx(sd, rel=1e-14)


def test_random_effects_floor_on_tiny_se():
    # one se far below rounding is raised to 1e-9 of the largest |value|
    v, ses = [1.0, 1.0 + 1e-12, 1.0 - 1e-12], [1e-30, 1e-3, 1e-3]
    got = random_effects(v, ses)
    ref = dl_reference(v, [1e-9, 1e-3, 1e-3])
    assert got == pytest.approx(ref, rel=1e-9, abs=1e-18)
    # equal values, equal tiny se: C > 0, tau 0, mean the value
    m, se, tau = random_effects([-2.0, -2.0], [1e-20, 1e-20])
    assert m == -2.0 and tau == 0.0
    assert se == pytest.approx(2e-9 / math.sqrt(2), rel=1e-12)


def test_random_effects_one_dominant_weight_falls_back_to_the_sd():
    # C = sum(w) - sum(w^2)/sum(w) is 0 for a single finite weight in floating point
    v, ses = [1.0, 3.0], [1e-200, 1e100]
    m, se, tau = random_effects(v, ses)
    sd = statistics.stdev(v)
    assert tau == pytest.approx(sd, rel=1e-14)
    assert m == pytest.approx(dl_reference_tau(v, ses, sd * sd)[0], rel=1e-12)


def dl_reference_tau(values, ses, tau2):
    ws = [1.0 / (max(s, 1e-9 * max(abs(x) for x in values)) ** 2 + tau2) for s in ses]
    return sum(wi * vi for wi, vi in zip(ws, values, strict=True)) / sum(ws), tau2


def test_find_outliers_by_construction():
    runs = [RunValue(f"r{i}", 1.0 + 0.01 * i, 0.001) for i in range(5)]
    assert find_outliers(runs) == []
    runs.append(RunValue("bad", 2.0, 0.001))
    out = find_outliers(runs)
    assert [i for i, _ in out] == [5]
    others = [1.0, 1.01, 1.02, 1.03, 1.04]
    med = statistics.median(others)
    mad = 1.4826 * statistics.median(abs(x - med) for x in others)
    scale = math.hypot(mad, 0.001)
    assert out[0][1] == f"{(2.0 - med) / scale:.1f} robust sd from the others' median {med:.4g}"
    # fewer than three runs: never
    assert find_outliers(runs[4:]) == []
    # far in robust sd but within 2 % of the median: kept
    tight = [RunValue(f"r{i}", 1.0 + 1e-6 * i, 1e-9) for i in range(5)]
    tight.append(RunValue("near", 1.015, 1e-9))
    assert find_outliers(tight) == []
    tight[-1] = RunValue("far", 1.025, 1e-9)
    assert [i for i, _ in find_outliers(tight)] == [5]


def test_find_outliers_own_se_widens_the_scale():
    base = [RunValue(f"r{i}", 1.0 + 0.01 * i, None) for i in range(5)]
    assert [i for i, _ in find_outliers(base + [RunValue("x", 1.2, None)])] == [5]
    # a run with a se as large as its distance is not an outlier
    assert find_outliers(base + [RunValue("x", 1.2, 0.1)]) == []
    # exactly five scales away is not "more than" five (with mad 0 and own se 1)
    eq = [RunValue(f"r{i}", 10.0, None) for i in range(3)] + [RunValue("x", 15.0, 1.0)]
    assert find_outliers(eq) == []
    eq[-1] = RunValue("x", 15.0 + 1e-9, 1.0)
    assert [i for i, _ in find_outliers(eq)] == [3]


def test_find_outliers_needs_a_majority():
    # half the runs "far" from the rest: no majority to call them outliers against
    runs = [RunValue("a", 1.0, 1e-6), RunValue("b", 1.0, 1e-6), RunValue("c", 1.0, 1e-6),
            RunValue("d", 9.0, 1e-6)]
    assert [i for i, _ in find_outliers(runs)] == [3]
    runs = [RunValue("a", 1.0, 1e-6), RunValue("b", 1.0, 1e-6), RunValue("c", 1.0, 1e-6),
            RunValue("d", 9.0, 1e-6), RunValue("e", 1.0, 1e-6), RunValue("f", 9.0, 1e-6)]
    # every run is 0 mad from most others: d and f are both out, 2 of 6 <= 3
    assert [i for i, _ in find_outliers(runs)] == [3, 5]


def test_pool_leaves_outliers_out_and_reports_them():
    runs = [RunValue(f"r{i}", 1.0 + 0.01 * i, 0.001) for i in range(5)]
    runs.append(RunValue("bad", 2.0, 0.001))
    p = pool.pool(runs)
    kept = runs[:5]
    ref = dl_reference([r.value for r in kept], [r.se for r in kept])
    assert (p.value, p.se, p.tau) == pytest.approx(ref, rel=1e-12)
    assert p.n == 5
    assert p.between_sd == pytest.approx(statistics.stdev([r.value for r in kept]), rel=1e-14)
    assert [(lab, val) for lab, val, _ in p.outliers] == [("bad", 2.0)]
    # held-out check: the largest standardised miss of a run predicted from the others
    worst, who = 0.0, ""
    for i, r in enumerate(kept):
        rest = kept[:i] + kept[i + 1:]
        m, s, t = dl_reference([q.value for q in rest], [q.se for q in rest])
        z = abs(r.value - m) / math.sqrt(s * s + t * t + r.se * r.se)
        if z > worst:
            worst, who = z, r.label
    assert p.holdout_z == pytest.approx(worst, rel=1e-10)
    assert p.holdout_run == who == "r0"


def test_pool_small_and_degenerate():
    with pytest.raises(ValueError, match="^no run to pool$"):
        pool.pool([])
    p = pool.pool([RunValue("a", 2.0, 0.1)])
    assert (p.value, p.se, p.n, p.between_sd, p.tau) == (2.0, 0.1, 1, 0.0, 0.0)
    assert p.outliers == [] and p.holdout_z is None and p.holdout_run == ""
    p = pool.pool([RunValue("a", 2.0, 0.1), RunValue("b", 2.2, 0.1)])
    assert p.n == 2 and p.holdout_z is None
    assert p.between_sd == pytest.approx(statistics.stdev([2.0, 2.2]), rel=1e-14)
    # three equal runs without se: every scale is 0, no held-out miss
    p = pool.pool([RunValue(x, 1.0, None) for x in "abc"])
    assert p.holdout_z == 0.0 and p.holdout_run == ""
    assert (p.value, p.se, p.tau) == (1.0, 0.0, 0.0)
    # runs without se: the held-out scale uses the others' se and tau only
    runs = [RunValue("a", 1.0, None), RunValue("b", 2.0, None), RunValue("c", 4.0, None)]
    p = pool.pool(runs)
    zs = []
    for i, r in enumerate(runs):
        rest = [q.value for j, q in enumerate(runs) if j != i]
        sd = statistics.stdev(rest)
        zs.append(abs(r.value - statistics.mean(rest)) / math.sqrt((sd / math.sqrt(2)) ** 2
                                                                     + sd * sd))
    assert p.holdout_z == pytest.approx(max(zs), rel=1e-12)
    assert p.holdout_run == "abc"[zs.index(max(zs))]


def test_summary_text():
    assert Pooled(1.0, 0.1, 1, 0.0, 0.0).summary("N") == ""
    p = Pooled(1.0, 0.1, 3, 0.01234, 0.0)
    assert p.summary("Nm") == "pooled over 3 runs (random effects; between-run sd 0.0123 Nm)"
    assert p.summary() == "pooled over 3 runs (random effects; between-run sd 0.0123)"
    p.holdout_z, p.holdout_run = 2.345, "run2"
    assert p.summary("Nm") == ("pooled over 3 runs (random effects; between-run sd 0.0123 Nm)"
                               "; held-out runs: largest miss 2.3 sd (run2)")
    p.outliers = [("r9", 2.123456, "far"), ("r8", 0.5, "why")]
    assert p.summary("Nm").endswith(
        "(run2); outlier runs left out: r9 (2.123: far), r8 (0.5: why)")
    one = Pooled(1.0, 0.1, 1, 0.0, 0.0, outliers=[("r9", 2.0, "far")])
    assert one.summary() == ("pooled over 1 runs (random effects; between-run sd 0)"
                             "; outlier runs left out: r9 (2: far)")


def test_outlier_rules_at_their_boundaries():
    # three runs are enough to call one an outlier
    runs = [RunValue("a", 1.0, 1e-6), RunValue("b", 1.0, 1e-6), RunValue("c", 9.0, 1e-6)]
    assert [i for i, _ in find_outliers(runs)] == [2]
    assert find_outliers(runs[:2]) == []
    # the relative distance is of the median's size (2 % of 100 is 2)
    near = [RunValue(f"r{i}", 100.0, 1e-9) for i in range(3)] + [RunValue("x", 101.5, 1e-9)]
    assert find_outliers(near) == []
    far = near[:3] + [RunValue("x", 102.5, 1e-9)]
    assert [i for i, _ in find_outliers(far)] == [3]
    # exactly 2 % away (0.02 * 50 == 1.0 in floating point) is not "more than" 2 %
    eq = [RunValue(f"r{i}", 50.0, 1e-9) for i in range(3)] + [RunValue("x", 51.0, 1e-9)]
    assert find_outliers(eq) == []
    # two outliers of five: a majority is left, both are reported
    runs = [RunValue(x, 1.0, 1e-6) for x in "abc"] + [RunValue("d", 9.0, 1e-6),
                                                       RunValue("e", 9.5, 1e-6)]
    assert [i for i, _ in find_outliers(runs)] == [3, 4]
    p = pool.pool(runs)
    assert p.n == 3 and [lab for lab, _, _ in p.outliers] == ["d", "e"]


def test_random_effects_floor_scales_with_small_values():
    v, ses = [1e-3, 1e-3 + 2e-11, 1e-3 - 1e-11], [1e-20, 1e-11, 1e-11]
    got = random_effects(v, ses)
    # the floor is 1e-9 of max |v| = 1e-12, not 1e-9
    assert got == pytest.approx(dl_reference(v, [1e-12, 1e-11, 1e-11]), rel=1e-9)


def test_holdout_edge_cases():
    # the others agree exactly and have no se: the held-out scale is the run's own se
    runs = [RunValue("a", 1.0, None), RunValue("b", 1.0, None), RunValue("c", 2.0, 0.5)]
    p = pool.pool(runs)
    assert p.n == 3 and p.outliers == []
    assert p.holdout_z == pytest.approx(2.0, rel=1e-14) and p.holdout_run == "c"
    # a run whose others agree exactly (scale 0) is skipped, the later runs still checked
    runs = [RunValue("d", 1.01, None)] + [RunValue(x, 1.0, None) for x in "abc"]
    p = pool.pool(runs)
    assert p.n == 4 and p.holdout_z > 0 and p.holdout_run == "a"
    # equal misses: the first run keeps it
    p = pool.pool([RunValue(x, v, None) for x, v in zip("abc", (1.0, 2.0, 3.0), strict=True)])
    assert p.holdout_run == "a"


def test_summary_of_two_runs():
    assert Pooled(1.0, 0.1, 2, 0.5, 0.0).summary("s") == (
        "pooled over 2 runs (random effects; between-run sd 0.5 s)")


def test_passivity_condition_says_whether_the_numbers_meet_it():
    from fcls_cli.identify.pipeline import checks

    p = {"sigma1": 0.06, "sigma2": 1e-4, "Fs": 2.5e-3, "Fc": 2e-3}  # 1e-4 <= 0.015: fails
    c = checks(p)
    assert c["passivity"] is False
    assert c["passivity_condition"] == "sigma2 > sigma1 (Fs - Fc) / Fc: 0.0001 <= 0.015"
    c = checks(dict(p, sigma2=0.02))
    assert c["passivity"] is True
    assert c["passivity_condition"] == "sigma2 > sigma1 (Fs - Fc) / Fc: 0.02 > 0.015"
