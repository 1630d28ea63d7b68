"""Issue 12: run health, bootstrap intervals, the window rule, true-velocity bumps and the
report's smaller items (order, labels, colours, provenance, cells)."""

import csv
import itertools
import math
import random
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.health import HealthThresholds, estimate_change, learning_upturn, run_health
from fcls_cli.loop import simulate
from fcls_cli.metrics import (
    MetricOptions,
    bootstrap_median_ci,
    bootstrap_ratio_ci,
    find_corners,
    median_distribution,
    reversal_metrics,
    run_metrics,
)
from fcls_cli.replay import compensate, parse_variant
from fcls_cli.report import make_report
from fcls_cli.report.data import COMPENSATOR_COLORS, build_report, expand_inputs, rank
from tests.conftest import make_config

STAMP = "2000-01-01T00:00:00+00:00"
DT = 1e-3


def write(cfg, path, label=None):
    simulate(cfg, label=label).to_hdf5(path, created_utc=STAMP)


# --- run health -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def health_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("health")
    write(make_config("run.duration=8"), d / "none.h5")
    write(make_config("run.duration=8", compensator="coulomb"), d / "coulomb.h5")
    write(make_config("run.duration=8", compensator="lugre4"), d / "lugre4.h5")
    return d


def test_a_stick_that_never_moves_is_flagged(tmp_path):
    # a PI whose integrator clip (and P part) stay below Fs/Km: the stick never breaks away
    write(make_config("run.duration=8", "controller.K=1e-4", "controller.anti_windup=0.001"),
          tmp_path / "still.h5", label="still")
    rep = make_report([tmp_path / "still.h5"], tmp_path / "r.html")
    (e,) = rep.scenarios[0].entries
    assert e.flagged and any("never moved" in f for f in e.flags)
    assert "the stick never moved" in (tmp_path / "r.html").read_text()


@pytest.mark.parametrize("sensor", ["sensors.tacho_offset=1.5", "sensors.tacho_noise=0.4"])
def test_a_still_stick_is_flagged_whatever_the_tacho_reads(tmp_path, sensor):
    """The true velocity decides where the log has it: a tacho's offset or noise of 7.5 to
    8.5 % of max |v_ref| (measured) is not motion."""
    write(make_config("run.duration=8", "controller.K=1e-4", "controller.anti_windup=0.001",
                      sensor), tmp_path / "still.h5", label="still")
    rep = make_report([tmp_path / "still.h5"], tmp_path / "r.html")
    (e,) = rep.scenarios[0].entries
    assert e.flagged and any("never moved: max |v|" in f for f in e.flags), e.flags


def test_lugre4_on_fcls2001_is_flagged_and_kept_out(health_logs, tmp_path):
    rep = make_report([health_logs], tmp_path / "r.html", csv_path=tmp_path / "r.csv",
                      generated_utc=STAMP)
    (sc,) = rep.scenarios
    by = {e.label: e for e in sc.entries}
    lugre4 = by["lugre4"]
    assert lugre4.flagged
    sat = next(c for c in lugre4.health if c.name == "saturation")
    assert sat.failed and sat.value > 0.9  # the issue: ±4.8 V for 99.9 % of the run
    assert any("u_comp outside" in f for f in lugre4.flags)
    assert not by["none"].flagged and not by["coulomb"].flagged
    assert [c.name for c in by["none"].health if c.failed] == []
    # flagged runs are named with the reason, marked in the tables and out of "best"
    html = (tmp_path / "r.html").read_text()
    assert "Flagged runs" in html and "lugre4</strong>: actuator saturated" in html
    assert html.count("[flagged]") >= 2
    assert all("lugre4" not in line for line in sc.ranking)
    assert sc.ranking and sc.ranking[0].startswith("coulomb")
    rows = {r["label"]: r for r in csv.DictReader((tmp_path / "r.csv").open())}
    assert "actuator saturated" in rows["lugre4"]["flagged"] and rows["none"]["flagged"] == ""
    assert [label for label, _ in sc.flagged] == ["lugre4"]


def test_health_checks_on_constructed_signals():
    t = np.arange(0, 10, DT)
    v_ref = 20 * np.sin(t)
    sig = {"t": t, "v_ref": v_ref, "v_m": v_ref.copy(), "u": np.zeros_like(t),
           "u_comp": np.zeros_like(t)}
    ctrl = {"u_min": -4.8, "u_max": 4.8}
    assert not any(c.failed for c in run_health(sig, {}, ctrl, 5.0))
    sig["u"] = np.where(t >= 9.5, 4.8, 0.0)  # saturated 10 % of the evaluated part
    (sat,) = [c for c in run_health(sig, {}, ctrl, 5.0) if c.name == "saturation"]
    assert sat.value == pytest.approx(0.1, abs=1e-3) and sat.failed
    sig["u"] = np.where(t < 1.0, 4.8, 0.0)  # in the warm-up only: not judged
    (sat,) = [c for c in run_health(sig, {}, ctrl, 5.0) if c.name == "saturation"]
    assert sat.value == 0.0 and not sat.failed and "10.0 % of the whole run" in sat.text
    sig["u"] = np.zeros_like(t)
    # u_comp beyond the actuator: judged over the evaluated part, as saturation is
    sig["u_comp"] = np.where(t < 1.0, 9.0, 0.0)  # a compensator still adapting: warm-up
    (br,) = [c for c in run_health(sig, {}, ctrl, 5.0) if c.name == "beyond_range"]
    assert br.value == 0.0 and not br.failed and "10.0 % of the whole run" in br.text
    sig["u_comp"] = np.where(t >= 9.0, -6.0, 0.0)  # 20 % of the evaluated part
    (br,) = [c for c in run_health(sig, {}, ctrl, 5.0) if c.name == "beyond_range"]
    assert br.value == pytest.approx(0.2, abs=1e-3) and br.failed and "peak 6 V" in br.text
    sig["u_comp"] = np.zeros_like(t)
    # an estimate that ramps through the evaluation has not converged; a settled one has
    ramp, settled = 1.0 + np.exp(0.5 * t), 2.0 + np.exp(-t)
    checks = run_health(sig, {"a_hat": ramp, "b_hat": settled}, ctrl, 5.0)
    trend = {c.name: c for c in checks}
    assert trend["estimate a_hat"].failed and not trend["estimate b_hat"].failed
    grow = run_health(sig, {"theta1": 1e-3 * np.exp(t)}, ctrl, 5.0)
    assert any(c.name == "growth theta1" and c.failed for c in grow)
    # a learning curve that bottoms out and rises again
    curve = np.r_[np.linspace(1.0, 0.1, 50), np.linspace(0.1, 0.5, 50)]
    assert 4.0 < learning_upturn(curve)[0] <= 5.0  # 0.5 / 0.1, smoothed at the end
    assert learning_upturn(np.linspace(1.0, 0.1, 100))[0] == 1.0
    lc = [c for c in run_health(sig, {}, ctrl, 5.0, train_curve=curve)
          if c.name == "learning curve"]
    assert lc[0].failed
    sig["v_m"] = 0.01 * np.ones_like(t)
    assert [c.name for c in run_health(sig, {}, ctrl, 5.0) if c.failed] == ["moved"]
    assert HealthThresholds().saturation == 0.05


CONVERGENCE_T = np.arange(0.0, 40.0, DT)
CONVERGENCE_PERIOD = 2.6  # the turnaround's, margin 4
CONSTRUCTED = {  # name -> (trace, converged?)
    "converged": (2.0 + np.exp(-CONVERGENCE_T / 2.0), True),
    # 1.4 -> 1.8 over the evaluation: 5.6 % over its last quarter (the old rule passed it)
    "drifting linearly": (1.0 + 0.02 * CONVERGENCE_T, False),
    # coulomb-all on the reviewer's heating plant: +34 % over the evaluation, 3 % last quarter
    "still rising exponentially": (1.0 - np.exp(-CONVERGENCE_T / 15.0), False),
    # lugre4 from theta = 0: 22 % over the last quarter, under the old 25 %
    "growing exponentially": (1e-3 * np.exp(CONVERGENCE_T / 20.0), False),
    # a periodic steady state: the old straight line over 1.9 periods read 37 %
    "oscillating periodically": (1.0 + 0.5 * np.sin(2 * np.pi * CONVERGENCE_T
                                                    / CONVERGENCE_PERIOD), True),
    # a relay law's estimate: up during each half period, back at each reversal
    "sawtooth with the reference": (1.0 + 0.4 * ((2 * CONVERGENCE_T / CONVERGENCE_PERIOD) % 1)
                                    + np.exp(-CONVERGENCE_T / 3.0), True),
}


@pytest.mark.parametrize("name", list(CONSTRUCTED))
def test_convergence_on_constructed_estimate_traces(name):
    """The estimate's change over the evaluated part (means over its first and its last
    whole reference period) relative to its final value, against the stated 10 %."""
    y, converged = CONSTRUCTED[name]
    t = CONVERGENCE_T
    sig = {"t": t, "v_ref": 20 * np.sin(t), "v_m": 20 * np.sin(t)}
    (check,) = [c for c in run_health(sig, {"a_hat": y}, {}, 20.0,
                                      period=CONVERGENCE_PERIOD)
                if c.name == "estimate a_hat"]
    assert check.threshold == HealthThresholds().trend == 0.10
    assert check.failed is (not converged), (name, check.text)
    ch = estimate_change(t, y, 20.0, CONVERGENCE_PERIOD)
    assert "7 whole reference periods of 2.6 s" in ch.blocks  # 20 s = 7.7 periods
    if converged:
        assert ch.relative < 0.01
    else:
        # the 7 whole periods end with the run: the first starts at 40 - 7 * 2.6 s
        i0, i1 = np.searchsorted(t, [40.0 - 7 * CONVERGENCE_PERIOD, 40.0 - CONVERGENCE_PERIOD])
        mean_first = np.mean(y[i0:i0 + int(round(CONVERGENCE_PERIOD / DT))])
        assert ch.relative == pytest.approx(abs(np.mean(y[i1:]) - mean_first)
                                            / abs(np.mean(y[i1:])), rel=0.05)


def test_convergence_compares_whole_periods():
    """A periodic steady state whose evaluated part is not a whole number of periods
    (20 s of 2.6-s periods) is not flagged, wherever the run ends in its period."""
    for end in (40.0, 40.7, 41.3, 41.9):
        t = np.arange(0.0, end, DT)
        y = 1.0 + 0.5 * np.sign(np.sin(2 * np.pi * t / CONVERGENCE_PERIOD))
        ch = estimate_change(t, y, end / 2, CONVERGENCE_PERIOD)
        assert ch.relative < 0.01, (end, ch)
    # without a known period the blocks are a tenth of the evaluated part each
    ch = estimate_change(CONVERGENCE_T, 1.0 + 0.02 * CONVERGENCE_T, 20.0)
    assert "no reference period" in ch.blocks and ch.relative > 0.1


def test_convergence_allows_the_plants_stated_drift():
    """An estimate that follows a stated friction drift is not unconverged: the limit
    grows by the friction's own relative change over the same periods."""
    t = CONVERGENCE_T
    sig = {"t": t, "v_ref": 20 * np.sin(t), "v_m": 20 * np.sin(t)}
    drift = {"drift": "ramp", "drift_amount": 0.4, "drift_tau": 0.0}
    follows = 0.02 * (1.0 + 0.4 * t / 40.0)  # Fc's level, +40 % over the run
    (c,) = [c for c in run_health(sig, {"a_hat": follows}, {}, 20.0, period=2.6,
                                  disturbances=drift, duration=40.0) if c.name == "estimate a_hat"]
    assert not c.failed and "for the plant's drift" in c.text
    assert c.threshold == pytest.approx(0.10 + c.value, rel=1e-6)  # it changed as the plant
    (c,) = [c for c in run_health(sig, {"a_hat": follows}, {}, 20.0, period=2.6)
            if c.name == "estimate a_hat"]
    assert c.failed and c.value > 0.10  # without the drift stated: not converged


def test_lugre4_from_zero_is_not_converged(tmp_path):
    """The reviewer's lugre4 from theta = 0 (spreeuwers1999, the thesis's 'from 0'): its
    estimates still rise by about 20 % between the first and the last whole period of the
    evaluation; the old rule (25 % over the last quarter) passed them."""
    write(make_config("run.duration=20", "compensator.theta1_init=0",
                      "compensator.theta2_init=0", "compensator.theta3_init=0",
                      "compensator.theta4_init=0", preset="spreeuwers1999",
                      compensator="lugre4"), tmp_path / "zero.h5", label="lugre4-zero")
    rep = make_report([tmp_path / "zero.h5"], tmp_path / "r.html")
    (e,) = rep.scenarios[0].entries
    assert any(f.startswith("estimate theta") and "of its final value" in f
               for f in e.flags), e.flags


# --- statistics -------------------------------------------------------------------------

def compositions(n, parts):
    """Every tuple of ``parts`` counts >= 0 that sum to ``n`` (stars and bars)."""
    for bars in itertools.combinations(range(n + parts - 1), parts - 1):
        edges = (-1, *bars, n + parts - 1)
        yield tuple(edges[i + 1] - edges[i] - 1 for i in range(parts))


def resample_median_counts(values):
    """How many of the n^n ordered resamples have each median, one multiset at a time.

    A resample that takes ``values[i]`` c_i times is one of n! / prod(c_i!) orderings
    (the multinomial coefficient), so the n^n enumeration reduces to the C(2n-1, n)
    multisets: 1716 for n = 7 instead of 823,543 rows.
    """
    n = len(values)
    counts = {}
    for c in compositions(n, n):
        med = float(np.median(np.repeat(np.asarray(values), c)))
        ways = math.factorial(n) // math.prod(math.factorial(k) for k in c)
        counts[med] = counts.get(med, 0) + ways
    return counts


def exact_median_quantiles(values, level):
    """The bootstrap distribution of the median, enumerated over every resample.

    Returns the sorted list's elements at the interval's two ranks and the counts of
    each median among the n^n resamples (``resample_median_counts``).
    """
    counts = resample_median_counts(values)
    total = len(values) ** len(values)

    def at_rank(r):  # the r-th (0-based) element of the sorted list of all n^n medians
        seen = 0
        for med in sorted(counts):
            seen += counts[med]
            if r < seen:
                return med
        raise AssertionError(r)

    lo = at_rank(int(np.floor(0.5 * (1 - level) * (total - 1))))
    hi = at_rank(int(np.ceil(0.5 * (1 + level) * (total - 1))))
    return lo, hi, counts


def test_median_interval_against_every_resample():
    values = [0.31, 0.12, 0.55, 0.27, 0.40]
    lo, hi = bootstrap_median_ci(values, level=0.9, resamples=20000, seed=3)
    ex_lo, ex_hi, meds = exact_median_quantiles(values, 0.9)
    # an odd resample's median is a data value: the Monte-Carlo quantiles land on the
    # exact ones, or next to them where the exact quantile sits on a step
    srt = sorted(values)
    assert abs(srt.index(lo) - srt.index(ex_lo)) <= 1 and abs(srt.index(hi) - srt.index(ex_hi)) <= 1
    total = sum(meds.values())
    below = sum(c for m, c in meds.items() if m < lo) / total
    above = sum(c for m, c in meds.items() if m > hi) / total
    assert below <= 0.05 + 0.01 and above <= 0.05 + 0.01


def test_ratio_interval_against_a_plain_resampling_loop():
    gen = random.Random(7)
    base = [1.0 + 0.2 * gen.random() for _ in range(15)]
    comp = [0.2 + 0.1 * gen.random() for _ in range(12)]
    lo, hi = bootstrap_ratio_ci(base, comp, level=0.95, resamples=4000, seed=11)
    ratios = []
    for _ in range(4000):
        a = sorted(gen.choice(base) for _ in base)
        b = sorted(gen.choice(comp) for _ in comp)
        ma = a[len(a) // 2]
        mb = 0.5 * (b[len(b) // 2 - 1] + b[len(b) // 2])
        ratios.append(ma / mb)
    ratios.sort()
    ref_lo, ref_hi = ratios[int(0.025 * 4000)], ratios[int(0.975 * 4000) - 1]
    spread = ref_hi - ref_lo
    assert lo == pytest.approx(ref_lo, abs=0.1 * spread)
    assert hi == pytest.approx(ref_hi, abs=0.1 * spread)
    # seeded: the same interval every time
    assert bootstrap_ratio_ci(base, comp, 0.95, 4000, 11) == (lo, hi)


class _Run:
    def __init__(self, label, bumps):
        self.label, self.diverged = label, None
        self.metrics = {"reversals": [{"bump": b, "warmup": False, "direction": "+"}
                                      for b in bumps],
                        "summary": {"bump": {"median": float(np.median(bumps))}}}

    def stat(self, metric):
        return self.metrics["summary"][metric]["median"]


def test_better_only_where_the_intervals_say_so():
    opts = MetricOptions()
    clear = rank([_Run("a", [0.10, 0.11, 0.09, 0.10, 0.12]),
                  _Run("b", [0.50, 0.52, 0.49, 0.51, 0.55])], opts)
    assert "better than every other" in clear[0]
    close = rank([_Run("a", [0.10, 0.30, 0.09, 0.20, 0.12]),
                  _Run("b", [0.11, 0.29, 0.10, 0.21, 0.13])], opts)
    assert "indistinguishable from b" in close[0]


def test_better_needs_the_practical_margin():
    """The reviewer's case: an interval of the ratio with its lower end just above 1
    (1.005 here) is no "better"; the rule and its 5 % margin are stated."""
    a = np.linspace(0.10, 0.13, 31)
    lo, _ = bootstrap_ratio_ci(a * 1.07, a)
    assert 1.0 < lo < 1.05
    runs = [_Run("a", list(a)), _Run("b", list(a * 1.07))]
    (line,) = rank(runs, MetricOptions())
    assert "indistinguishable from b" in line and "above 1.05, the 5 % practical margin" in line
    (line,) = rank([_Run("a", list(a)), _Run("b", list(a * 1.3))], MetricOptions())
    assert "better than every other" in line
    # the margin is an option: at 0 the old rule (above 1) says better
    assert "better than every other" in rank(runs, MetricOptions(margin=0.0))[0]


# the reviewer's rig-like heating run (/tmp/review12 rep3): bumps of the evaluated reversals
REVIEW_NONE = [2.0709, 2.0483, 2.0925, 2.1027, 2.0584, 2.1051, 2.0786, 2.086, 2.0722, 2.1319,
               2.1403, 2.107, 2.0911, 2.0633, 2.1679]
REVIEW_COULOMB_ALL = [0.8835, 0.9389, 0.7535, 0.7588, 0.6236, 0.6305, 0.5753, 0.5003, 0.516,
                      0.4993, 0.4607, 0.3988, 0.4048, 0.3731, 0.3962]


def test_interval_endpoints_do_not_move_between_seeds():
    """At the default (the exact bootstrap distribution) an interval is the same for every
    seed; 2000 (the old default) or even 200,000 seeded resamples moved coulomb-all's
    lower end by 17 % between seeds (2.78 to 3.29), because the median's bootstrap
    distribution has a step there."""
    opts = MetricOptions()
    assert opts.resamples == 0
    exact = {bootstrap_ratio_ci(REVIEW_NONE, REVIEW_COULOMB_ALL, opts.level, opts.resamples,
                                seed) for seed in range(1, 6)}
    assert len(exact) == 1
    (lo, hi), = exact
    old = np.array([bootstrap_ratio_ci(REVIEW_NONE, REVIEW_COULOMB_ALL, 0.95, 2000, seed)
                    for seed in range(1, 9)])
    assert np.ptp(old[:, 0]) / lo > 0.1  # what the reviewer saw
    # the exact ends are the limits the resampling converges to: each is one of the
    # resampled quantiles of a long run, to the digits shown
    many = [bootstrap_ratio_ci(REVIEW_NONE, REVIEW_COULOMB_ALL, 0.95, 200_000, seed)
            for seed in (1, 2, 3)]
    assert any(abs(m[0] - lo) < 0.002 * lo for m in many)
    assert all(abs(m[1] - hi) < 0.02 * hi for m in many)
    for values in (REVIEW_COULOMB_ALL, REVIEW_COULOMB_ALL[:14]):  # odd and even counts
        assert len({bootstrap_median_ci(values, 0.95, 0, seed) for seed in (1, 2, 3)}) == 1


@pytest.mark.parametrize("values", [[1.0, 2.0, 2.0, 3.0, 7.0, 9.0], [0.3, 0.1, 0.5, 0.2],
                                    [5.0, 1.0, 1.0, 4.0, 4.0, 2.0, 8.0]])
def test_exact_median_distribution_against_every_resample(values):
    """Even and odd counts, with ties: the closed form is the enumeration of all n^n."""
    n = len(values)
    counts = resample_median_counts(values)
    assert sum(counts.values()) == n ** n
    if n <= 6:  # the multiset count against the plain enumeration of every resample
        idx = np.array(list(itertools.product(range(n), repeat=n)))
        meds, freq = np.unique(np.median(np.asarray(values)[idx], axis=1), return_counts=True)
        assert {float(m): int(c) for m, c in zip(meds, freq, strict=True)} == counts
    support, prob = median_distribution(values)
    assert list(support) == pytest.approx(sorted(counts))
    assert list(prob) == pytest.approx([counts[k] / n ** n for k in sorted(counts)], abs=1e-12)
    lo, hi, _ = exact_median_quantiles(values, 0.9)
    assert bootstrap_median_ci(values, 0.9) == (lo, hi)


# --- the window rule and the true velocity -----------------------------------------------

def turnaround_like(corner_transient=0.5, reversal_bump=0.1):
    """v_ref crosses zero at t = 1 with a = 50, then a plateau from t = 1.4 (a corner).

    v_m lags by ``reversal_bump`` just after the reversal and by
    ``corner_transient`` just after the corner.
    """
    t = np.arange(0, 3, DT)
    a_ref = np.where(t < 1.4 - 1e-9, 50.0, 0.0)
    v_ref = np.where(t < 1.4 - 1e-9, 50.0 * (t - 1.0), 20.0)
    v_m = v_ref.copy()
    v_m[(t > 1.02) & (t < 1.05)] -= reversal_bump
    v_m[(t > 1.42) & (t < 1.45)] += corner_transient
    return t, v_ref, v_m, a_ref


def test_window_ends_before_the_next_corner():
    t, v_ref, v_m, a_ref = turnaround_like()
    assert find_corners(t, a_ref) == pytest.approx([1.4], abs=DT)
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(), a_ref=a_ref)
    assert r.bump == pytest.approx(0.1) and not r.corner
    assert r.window_end == pytest.approx(0.4, abs=DT)
    (k,) = reversal_metrics(t, v_ref, v_m, MetricOptions(corner="keep"), a_ref=a_ref)
    assert k.bump == pytest.approx(0.5) and k.corner  # the corner, and the report says so
    (n,) = reversal_metrics(t, v_ref, v_m)  # no a_ref: no corner looked for
    assert n.bump == pytest.approx(0.5) and not n.corner


def test_bumps_on_the_true_velocity():
    t, v_ref, v_m, a_ref = turnaround_like()
    v_true = v_ref.copy()
    v_true[(t > 1.02) & (t < 1.05)] -= 0.3
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(), v_true=v_true, a_ref=a_ref)
    assert r.bump == pytest.approx(0.1) and r.bump_true == pytest.approx(0.3)
    assert r.bump_signed_true == pytest.approx(0.3)  # lagging on an upward reversal


def test_warmup_of_a_stopped_run_uses_the_planned_duration():
    t = np.arange(0, 20, DT)
    v_ref = 20 * np.sin(t)
    full = run_metrics(t, v_ref, v_ref, duration=40.0)
    assert all(r.warmup for r in full.reversals[:-1])  # 40 s planned: all of 0..20 is warm-up
    assert sum(not r.warmup for r in run_metrics(t, v_ref, v_ref).reversals) > 1


def test_turnaround_run_reports_the_corner_rule(tmp_path):
    cfg = make_config("run.duration=8", reference="turnaround")
    write(cfg, tmp_path / "none.h5")
    write(make_config("run.duration=8", reference="turnaround", compensator="lugre1"),
          tmp_path / "lugre1.h5")
    rep = make_report([tmp_path], tmp_path / "r.html")
    lugre1 = next(e for e in rep.scenarios[0].entries if e.label == "lugre1")
    ends = [r["window_end"] for r in lugre1.metrics["reversals"]]
    assert max(ends) < 0.5  # clipped before the plateau
    html = (tmp_path / "r.html").read_text()
    assert "ends before the reference's next corner" in html
    assert "bump, true v" in html  # simulation logs carry the true velocity
    keep = make_report([tmp_path], tmp_path / "k.html", options=MetricOptions(corner="keep"))
    assert all(e.corners for e in keep.scenarios[0].entries)
    assert "falls inside the window of evaluated reversals" in " ".join(keep.scenarios[0].notes)
    r = CliRunner().invoke(main, ["report", str(tmp_path), "-o", str(tmp_path / "c.html"),
                                  "--corner", "keep", "--ci-level", "0.9", "--seed", "4"])
    assert r.exit_code == 0, r.output
    html = (tmp_path / "c.html").read_text()
    assert "corners: keep, 90 % intervals (exact bootstrap), comparisons by a 5 % margin" in html
    assert "every resample with replacement, enumerated in closed form" in html
    assert "90 % CI" in html and "is not shortened at the reference" in html
    r = CliRunner().invoke(main, ["report", str(tmp_path), "-o", str(tmp_path / "s.html"),
                                  "--resamples", "2000", "--seed", "4"])
    assert r.exit_code == 0, r.output
    assert "90 % intervals" not in (html := (tmp_path / "s.html").read_text())
    assert "95 % intervals (2000 resamples, seed 4)" in html
    r = CliRunner().invoke(main, ["report", str(tmp_path), "-o", str(tmp_path / "d.html"),
                                  "--ci-level", "1.5"])
    assert r.exit_code == 2 and "--ci-level" in r.output


# --- the smaller items ------------------------------------------------------------------

def test_rows_in_natural_order_and_labels_that_say_which_is_which(tmp_path):
    d = tmp_path / "g"
    d.mkdir()
    for name in ("g1", "g10", "g100", "g3"):
        (d / f"{name}.h5").write_bytes(b"")
    assert [p.stem for p in expand_inputs([d])] == ["g1", "g3", "g10", "g100"]
    assert [p.name for p in expand_inputs([d / "g3.h5", d / "g1.h5"])] == ["g3.h5", "g1.h5"]
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        write(make_config("run.duration=6"), tmp_path / sub / "none.h5")
    write(make_config("run.duration=6", "compensator.tanh_gain=10", compensator="coulomb"),
          tmp_path / "a" / "c.h5", label="coulomb")
    write(make_config("run.duration=6", "compensator.tanh_gain=1000", compensator="coulomb"),
          tmp_path / "b" / "c.h5", label="coulomb")
    rep = make_report([tmp_path / "a", tmp_path / "b"], tmp_path / "r.html")
    labels = [e.label for e in rep.scenarios[0].entries]
    assert "coulomb (tanh_gain = 10)" in labels and "coulomb (tanh_gain = 1000)" in labels
    assert "none (a/none.h5)" in labels and "none (b/none.h5)" in labels


def test_colours_fixed_per_compensator(health_logs, tmp_path):
    # the colours are the data layer's (no figures needed to see them)
    one = build_report([health_logs])
    two = build_report([health_logs / "lugre4.h5", health_logs / "none.h5"])
    c1 = {e.label: e.color for e in one.scenarios[0].entries}
    c2 = {e.label: e.color for e in two.scenarios[0].entries}
    assert c1["lugre4"] == c2["lugre4"] == COMPENSATOR_COLORS["lugre4"]
    assert len(set(c1.values())) == len(c1)


def test_a_variant_keeps_its_colour_whatever_else_is_in_the_report(tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
    write(make_config("run.duration=6"), tmp_path / "a" / "none.h5")
    write(make_config("run.duration=6", "compensator.tanh_gain=6", compensator="coulomb"),
          tmp_path / "a" / "t6.h5", label="coulomb-t6")
    write(make_config("run.duration=6", "compensator.tanh_gain=9", compensator="coulomb"),
          tmp_path / "b" / "t9.h5", label="coulomb-t9")
    one = build_report([tmp_path / "a"])
    two = build_report([tmp_path / "a" / "t6.h5", tmp_path / "b", tmp_path / "a" / "none.h5"])
    c1 = {e.label: e.color for e in one.scenarios[0].entries}
    c2 = {e.label: e.color for e in two.scenarios[0].entries}
    assert c1["coulomb-t6"] == c2["coulomb-t6"] and c1["none"] == c2["none"]


def test_cells_units_and_quoted_command(health_logs, tmp_path, monkeypatch):
    out = tmp_path / "r.html"
    monkeypatch.setattr(sys, "argv", ["fcls", "report", str(health_logs), "--title", "a b",
                                      "-o", str(out)])
    r = CliRunner().invoke(main, sys.argv[1:])
    assert r.exit_code == 0, r.output
    assert "flagged: actuator saturated" in r.output
    html = out.read_text()
    assert shlex.join(sys.argv).replace("'", "&#39;") in html
    assert "—–—" not in html
    assert " 1<br>" not in html  # a dimensionless estimate prints no unit "1"


def test_lugre1_k0_and_replay_records_the_preset(tmp_path):
    assert parse_variant("lugre1:k=0").overrides == {"k": "0"}
    write(make_config("run.duration=4", preset="spreeuwers1999"), tmp_path / "s.h5")
    out = compensate(tmp_path / "s.h5", tmp_path / "rep",
                     [parse_variant("off=lugre1:k=0")])
    from fcls_cli.log import read_log
    log = read_log(Path(out[0].path).parent / "off.h5")
    assert log.config["preset"] == "spreeuwers1999"
    assert log.config["compensator"]["k"] == 0.0
    a = log.traces["a_hat"]
    assert np.all(a == a[0])  # adaptation off: a_hat never moves


def test_learning_trains_on_the_plant_as_evaluated(tmp_path):
    from fcls_cli.replay import training_drift

    cfg = make_config("run.duration=20", "disturbances.drift=ramp",
                      "disturbances.drift_amount=0.3")
    start = {"disturbances": dict(cfg["disturbances"])}
    assert "start of the evaluation" in training_drift(start, 20.0, "start")
    assert start["disturbances"]["drift"] == "none"
    same = {"disturbances": dict(cfg["disturbances"])}
    assert "evaluation's drift" in training_drift(same, 20.0, "same")
    assert same["disturbances"]["drift"] == "ramp" and same["disturbances"]["drift_tau"] == 20.0
    assert training_drift({"disturbances": {"drift": "none"}}, 20.0, "start") is None
    write(cfg, tmp_path / "drift.h5")
    out = compensate(tmp_path / "drift.h5", tmp_path / "rep", [parse_variant("lfffc")],
                     train_periods=2)
    lf = next(o for o in out if o.label == "lfffc")
    assert lf.training["drift"].startswith("without the drift")
    html = tmp_path / "r.html"
    rep = make_report([tmp_path / "rep"], html)
    assert "without the drift" in html.read_text()
    figs = rep.scenarios[0].figures
    assert {"signed", "envelope", "factors", "zoom"} <= set(figs)
    with pytest.raises(Exception, match="train-drift"):
        compensate(tmp_path / "drift.h5", tmp_path / "rep2", [parse_variant("lfffc")],
                   train_periods=2, train_drift="later")


@pytest.fixture(scope="module")
def diverging(tmp_path_factory):
    """lfffc on spreeuwers1999/turnaround: the learning curve bottoms out, then rises."""
    d = tmp_path_factory.mktemp("diverging")
    write(make_config("run.duration=20", preset="spreeuwers1999", reference="turnaround"),
          d / "sp.h5")
    return d


# slow: 680 training periods (about 30 s on 2 cores); the early-stopping rule itself is
# checked fast in test_report_trial12.py (test_early_stop_may_fall_back_...)
@pytest.mark.slow
def test_lfffc_early_stopping_keeps_longer_training_within_tolerance(diverging):
    from fcls_cli.replay import STOP_TOLERANCE

    d = diverging
    short = compensate(d / "sp.h5", d / "short", [parse_variant("lfffc")], train_periods=80)
    long = compensate(d / "sp.h5", d / "long", [parse_variant("lfffc")], train_periods=300)
    raw = compensate(d / "sp.h5", d / "raw", [parse_variant("lfffc")], train_periods=300,
                     early_stop=False)
    bump = {name: next(o for o in out if o.label == "lfffc").median_bump
            for name, out in (("short", short), ("long", long), ("raw", raw))}
    lf = next(o for o in long if o.label == "lfffc")
    assert lf.training["early_stop"]["periods"] < 300
    assert lf.training["early_stop"]["end_ratio"] > STOP_TOLERANCE
    assert bump["raw"] > 5 * bump["short"]  # the divergence the issue reports
    assert bump["long"] <= 1.25 * bump["short"]  # longer training no longer makes it worse
    # the diverged training is flagged by the report; the early-stopped one is not
    rep = make_report([d / "raw" / "none.h5", d / "raw" / "lfffc.h5", d / "long" / "lfffc.h5"],
                      d / "r.html")
    by = {e.label: e for e in rep.scenarios[0].entries}
    assert any("learning curve ends" in f for f in by["lfffc (not early-stopped)"].flags)
    stopped = by[f"lfffc (early-stopped at period {lf.training['early_stop']['periods']}, "
                 "not learning)"]  # measured: period 91
    assert not stopped.flagged
    assert "early stopping" in (d / "r.html").read_text()


# --- the reviewer's trial (issue 12, second review) ---------------------------------------

def test_factors_against_a_flagged_baseline_are_marked(health_logs, tmp_path):
    """With a flagged baseline (lugre4 here) every factor cell says so, and why, in the
    HTML, the CSV and the JSON; the baseline's own factors are marked as a flagged run's."""
    rep = make_report([health_logs], tmp_path / "r.html", csv_path=tmp_path / "r.csv",
                      json_path=tmp_path / "r.json", baseline="lugre4")
    (sc,) = rep.scenarios
    assert sc.baseline_flags and "actuator saturated" in sc.baseline_flags[0]
    by = {e.label: e for e in sc.entries}
    assert by["coulomb"].factor is not None and by["coulomb"].factor_marks == ["baseline flagged"]
    assert by["lugre4"].factor_marks == ["flagged"]
    html = (tmp_path / "r.html").read_text()
    # factor, factor + (8 s: one evaluated reversal, to +) and on the true velocity, for
    # none and coulomb
    assert html.count('class="mark">[baseline flagged]') == 2 * 3
    assert "so a factor against it compares with a run that is no result" in html
    rows = {r["label"]: r for r in csv.DictReader((tmp_path / "r.csv").open())}
    assert rows["coulomb"]["factor_marks"] == "baseline flagged"
    assert rows["none"]["factor_marks"] == "baseline flagged"
    import json
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["scenarios"][0]["baseline_flagged"] == sc.baseline_flags
    # with a healthy baseline only the flagged run's factors are marked
    ok = make_report([health_logs], tmp_path / "o.html")
    marks = {e.label: e.factor_marks for e in ok.scenarios[0].entries}
    assert marks == {"none": [], "coulomb": [], "lugre4": ["flagged"]}
    assert 'class="mark">[baseline flagged]' not in (tmp_path / "o.html").read_text()


def test_flagged_runs_never_share_axes(health_logs, tmp_path):
    """In every figure the flagged run (lugre4, u_comp ~100 V) is on its own axes or not
    drawn, never on the axes the healthy runs share."""
    rep = make_report([health_logs], tmp_path / "r.html")
    (sc,) = rep.scenarios
    assert {"factors", "signed", "zoom", "envelope", "error", "compensation",
            "estimates"} <= set(sc.figure_runs)
    for name, runs in sc.figure_runs.items():
        assert "lugre4" not in runs["shared"], name
        if name != "factors":  # a flagged factor is no result: named under the chart
            assert "lugre4" in runs["flagged"] + runs["own"], (name, runs)
        assert "coulomb" in runs["shared"] + runs["own"], (name, runs)
    assert sc.figure_runs["zoom"]["shared"] == ["coulomb", "none"]
    assert sc.figure_runs["envelope"]["flagged"] == ["lugre4"]


def test_the_window_used_and_the_corners_are_shown(tmp_path):
    """A turnaround's windows are cut at the plateau: the top text gives the window used,
    not the window set, and the table counts the cut windows with the corner's error."""
    for comp in ("none", "coulomb"):
        write(make_config("run.duration=8", reference="turnaround",
                          compensator=None if comp == "none" else comp), tmp_path / f"{comp}.h5")
    rep = make_report([tmp_path], tmp_path / "r.html", csv_path=tmp_path / "r.csv")
    (sc,) = rep.scenarios
    w = rep.window
    assert w["cut"] == w["n"] > 0 and w["end_max"] < 0.45  # plateau 0.4 s after the crossing
    html = (tmp_path / "r.html").read_text()
    top = html.split("<h2", 1)[0]
    assert "+0.5 s]" not in top.split("the window set is")[0]
    assert f"[−0.1 s, +{w['end_max']:.3g} s] as used: {w['cut']} of {w['n']} evaluated " \
           "windows were cut" in top
    assert f"Window used: [−0.1 s, +{sc.window['end_max']:.3g} s]" in html
    none = next(e for e in sc.entries if e.label == "none")
    n = none.metrics["summary"]["bump"]["n"]
    assert none.cuts == n and f"cut before it: {n} of {n}" in html
    assert "error after the cut" in html and none.stat("corner_bump") > 0
    rows = {r["label"]: r for r in csv.DictReader((tmp_path / "r.csv").open())}
    assert int(rows["none"]["windows_cut"]) == n and float(rows["none"]["corner_bump"]) > 0
    keep = make_report([tmp_path], tmp_path / "k.html", options=MetricOptions(corner="keep"))
    html = (tmp_path / "k.html").read_text()
    assert keep.window["end_min"] == keep.window["end_max"] == 0.5
    assert "inside the window: " in html and "[−0.1 s, +0.5 s] as used." in html


def test_corner_bump_is_the_error_the_cut_leaves_out():
    t, v_ref, v_m, a_ref = turnaround_like(corner_transient=0.5, reversal_bump=0.1)
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(), a_ref=a_ref)
    assert r.cut and not r.corner and r.bump == pytest.approx(0.1)
    assert r.corner_bump == pytest.approx(0.5)
    (k,) = reversal_metrics(t, v_ref, v_m, MetricOptions(corner="keep"), a_ref=a_ref)
    assert not k.cut and k.corner and k.corner_bump is None


def test_json_of_a_drifting_plant(tmp_path):
    """A stated drift widens the convergence limit; its checks are plain JSON (a numpy
    bool from the drift's level made --json an internal error)."""
    import json

    write(make_config("run.duration=8", "disturbances.drift=heating",
                      "disturbances.drift_amount=0.3", compensator="coulomb"),
          tmp_path / "coulomb.h5")
    make_report([tmp_path / "coulomb.h5"], tmp_path / "r.html", json_path=tmp_path / "r.json")
    (run,) = json.loads((tmp_path / "r.json").read_text())["scenarios"][0]["runs"]
    checks = [c for c in run["health"] if c["name"] == "estimate a_hat"]
    assert checks and "for the plant's drift" in checks[0]["text"]
    assert isinstance(checks[0]["failed"], bool)


def test_summary_line_names_the_first_flag_and_counts_the_rest():
    """A diverged lugre4 on make demo's replay has 9 flags: its summary line was 1,500
    characters. The line gives the first and the count; -v gives all; the report lists
    every one."""
    from fcls_cli.cli import flag_text

    flags = ["actuator saturated 100 %", "u_comp outside [-4.8, 4.8] V", "theta1 grows"]
    assert flag_text(flags, 0) == ("actuator saturated 100 %; and 2 more (-v, or the report, "
                                   "lists them)")
    assert flag_text(flags, 1) == "; ".join(flags)
    assert flag_text(flags[:1], 0) == flags[0]


def test_a_replay_scenario_names_the_generator_of_its_log(tmp_path):
    """A report over replays of two different references said only "replayed from X.h5"
    and "reference: other v_ref samples" (held-out reviewer): each scenario now names the
    generator its log was made with."""
    for name in ("turnaround", "triangle"):
        write(make_config("run.duration=6", reference=name), tmp_path / f"{name}.h5")
        r = CliRunner().invoke(main, ["compensate", str(tmp_path / f"{name}.h5"), "-o",
                                      str(tmp_path / name), "--compensator", "coulomb"])
        assert r.exit_code == 0, r.output
    rep = build_report([tmp_path / "turnaround", tmp_path / "triangle"])
    texts = [" ".join(str(v) for _, v in sc.description) for sc in rep.scenarios]
    assert len(texts) == 2, texts
    assert any("made with turnaround (" in t for t in texts), texts
    assert any("made with triangle (" in t for t in texts), texts
