"""The report's data layer (``fcls_cli.report.data``) on logs written here, not simulated.

Each log is made directly: a sine reference ``v_ref = A sin(w t)`` (reversals every 1 s)
and a measured velocity that lags it by a planted bump after each reversal, of a height
drawn per reversal (seeded). So the bumps, their medians and the factors are known
before the report computes them, and no numba kernel runs: these tests are fast enough
for ``make mutation`` to run them once per mutant of ``report/data.py``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import zlib

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli import log as logmod
from fcls_cli.cli import main
from fcls_cli.config import ConfigBuilder
from fcls_cli.errors import DataError, UsageError
from fcls_cli.metrics import MetricOptions, bootstrap_ratio_ci, evaluated_values, run_metrics
from fcls_cli.report import data

RATE = 1000.0
DURATION = 12.0
AMPLITUDE = 20.0  # rad/s
OMEGA = math.pi  # rad/s: period 2 s, reversals at t = 1, 2, ..., 11 s
RISE = 0.02  # s: the planted bump peaks this long after its reversal


def base_config(**sets):
    """A complete fcls config (the fcls2001 preset, a sine of period 2 s)."""
    b = ConfigBuilder("fcls2001")
    b.set(f"run.duration={DURATION:g}")
    b.set(f"reference.amplitude={AMPLITUDE:g}")
    b.set(f"reference.omega={OMEGA!r}")
    for k, v in sets.items():
        b.set(f"{k.replace('__', '.')}={v}")
    return b.build()


def planted(seed, scale, n=11):
    """Bump heights per reversal (rad/s): ``scale`` x uniform(0.8, 1.2), seeded."""
    return scale * np.random.default_rng(seed).uniform(0.8, 1.2, n)


def build_log(bumps, *, compensator="none", label=None, cfg=None, u_scale=0.5,
              traces=None, events=(), attrs=None, true_factor=None, duration=DURATION,
              amplitude=AMPLITUDE, t0=0.0, lag=0.0, analysis=None, name="log.h5"):
    """The log :func:`make_log` writes, in memory. ``t0``: the first sample's time (the
    reference and the bumps start there); ``lag``: the reference (and the bumps) are
    that much later, so that its reversals fall at ``t0 + k + lag``."""
    n = int(round(duration * RATE))
    t = t0 + np.arange(n) / RATE
    tau = t - t0 - lag
    v_ref = amplitude * np.sin(OMEGA * tau)
    e = np.zeros(n)
    for k, b in enumerate(bumps, start=1):
        d = 1.0 if k % 2 == 0 else -1.0  # sin(pi t) turns negative at odd t
        s = tau - k
        on = (s >= 0) & (s < 0.9)
        e[on] += d * b * (s[on] / RISE) * np.exp(1.0 - s[on] / RISE)
    v_m = v_ref - e
    cfg = dict(cfg or base_config())
    cfg["compensator"] = {"name": compensator}
    signals = {"t": t, "v_ref": v_ref, "x_ref": -AMPLITUDE / OMEGA * np.cos(OMEGA * tau),
               "a_ref": AMPLITUDE * OMEGA * np.cos(OMEGA * tau), "v_m": v_m,
               "x_m": np.cumsum(v_m) / RATE, "u": u_scale * np.sin(OMEGA * tau),
               "u_comp": 0.1 * u_scale * np.sign(v_ref)}
    signals["u_fb"] = signals["u"] - signals["u_comp"]
    units = {"t": "s", "v_ref": "rad/s", "x_ref": "rad", "a_ref": "rad/s^2", "v_m": "rad/s",
             "x_m": "rad", "u": "V", "u_comp": "V", "u_fb": "V"}
    if true_factor is not None:
        signals["v"] = v_ref - true_factor * e
        units["v"] = "rad/s"
    att = {"source": "simulation", "sample_rate_hz": RATE, "compensator": compensator,
           "title": f"test log {name}", "config": logmod.encode_config(cfg)}
    if label:
        att["label"] = label
    att.update(attrs or {})
    tr = {k: np.asarray(v, float) for k, v in (traces or {}).items()}
    an = {k: np.asarray(v, float) for k, v in (analysis or {}).items()}
    return logmod.Log(attrs=att, signals=signals, units=units, traces=tr,
                      trace_units=dict.fromkeys(tr, "V"), events=list(events), config=cfg,
                      analysis=an, analysis_units=dict.fromkeys(an, "1"))


def make_log(path, bumps, **kw):
    """Write a log whose error after reversal k (at t = k s) peaks at ``bumps[k-1]``.

    ``e = v_ref - v_m = d b_k (s/RISE) exp(1 - s/RISE)`` for ``s = t - k >= 0`` (``d``
    the reversal's direction: + where v_ref turns positive), so the largest ``|e|``
    in the window is ``b_k`` at ``s = RISE`` (a sample). ``true_factor``: the true
    velocity's error is that fraction of the measured one (else no ``v``). The keywords
    are :func:`build_log`'s.
    """
    log = build_log(bumps, name=path.name, **kw)
    log.to_hdf5(path, created_utc="2026-01-01T00:00:00+00:00")
    return path


def evaluated(bumps, warmup=0.5):
    """The planted bumps of the reversals the metrics evaluate (after the warm-up;
    every reversal's window lies inside the run here but the last one's)."""
    t_warm = warmup * DURATION
    return np.array([b for k, b in enumerate(bumps, start=1) if k >= t_warm
                     and k + 0.5 <= DURATION])


def direction_of(k):
    return "+" if k % 2 == 0 else "-"


BASE = planted(1, 2.0)
GOOD = planted(2, 0.1)
CLOSE = planted(3, 0.105)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("report_data")
    paths = {
        "none": make_log(d / "none.h5", BASE, true_factor=0.5),
        "coulomb": make_log(d / "coulomb.h5", GOOD, compensator="coulomb", true_factor=0.25),
        "lugre1": make_log(d / "lugre1.h5", CLOSE, compensator="lugre1", true_factor=0.25,
                           traces={"theta1": np.minimum(np.linspace(0.0, 12.0,
                                                                 int(DURATION * RATE)), 3.0)}),
    }
    return d, paths


@pytest.fixture
def report(logs):
    # function-scoped on purpose: ``make mutation`` credits a mutated function only to the
    # tests that call it, and a module-scoped report would be built (and so credited) in
    # the first test that asks for it only (0.15 s a test)
    d, p = logs
    return data.build_report([p["none"], p["coulomb"], p["lugre1"]], command="fcls report x",
                             generated_utc="2026-01-01T00:00:00+00:00")


def test_planted_bumps_are_what_the_metrics_measure(report):
    sc = report.scenarios[0]
    base = sc.entries[0]
    assert base.label == "none"
    got = [r["bump"] for r in base.metrics["reversals"] if not r["warmup"]]
    np.testing.assert_allclose(got, evaluated(BASE), rtol=1e-12)
    assert [r["t"] for r in base.metrics["reversals"] if not r["warmup"]] == \
        pytest.approx([6.0, 7.0, 8.0, 9.0, 10.0, 11.0][:len(got)], abs=1e-9)


def test_factor_is_the_ratio_of_median_bumps_with_its_interval(report):
    sc = report.scenarios[0]
    by = {e.label: e for e in sc.entries}
    b, g = evaluated(BASE), evaluated(GOOD)
    assert by["coulomb"].factor == pytest.approx(np.median(b) / np.median(g), rel=1e-12)
    assert by["none"].factor == pytest.approx(1.0, rel=1e-12)
    opt = MetricOptions()
    ci = bootstrap_ratio_ci(list(b), list(g), opt.level, opt.resamples, opt.seed)
    assert by["coulomb"].factor_ci == pytest.approx(ci, rel=1e-12)
    assert ci[0] < by["coulomb"].factor < ci[1]


def test_factor_per_direction_and_on_the_true_velocity(report):
    sc = report.scenarios[0]
    by = {e.label: e for e in sc.entries}
    ks = [k for k in range(1, 12) if k >= 6 and k + 0.5 <= DURATION]
    opt = MetricOptions()
    for d in ("+", "-"):
        b = [BASE[k - 1] for k in ks if direction_of(k) == d]
        g = [GOOD[k - 1] for k in ks if direction_of(k) == d]
        f, lo, hi = by["coulomb"].factor_dir[d]
        assert f == pytest.approx(np.median(b) / np.median(g), rel=1e-12)
        assert (lo, hi) == pytest.approx(
            bootstrap_ratio_ci(b, g, opt.level, opt.resamples, opt.seed), rel=1e-12)
    # the true velocity's errors are 0.5 and 0.25 of the measured ones
    assert by["coulomb"].factor_true == pytest.approx(
        0.5 * np.median(evaluated(BASE)) / (0.25 * np.median(evaluated(GOOD))), rel=1e-9)
    assert sc.has_true
    ci = bootstrap_ratio_ci(list(0.5 * evaluated(BASE)), list(0.25 * evaluated(GOOD)),
                            opt.level, opt.resamples, opt.seed)
    assert by["coulomb"].factor_true_ci == pytest.approx(ci, rel=1e-9)
    assert ci[0] < by["coulomb"].factor_true < ci[1]


def test_csv_rows_take_each_column_from_its_own_statistic(report):
    rows = data.to_csv_rows(report)
    assert [r["label"] for r in rows] == ["none", "coulomb", "lugre1"]
    assert set(rows[0]) == set(data.CSV_COLUMNS)
    for r, e in zip(rows, report.scenarios[0].entries, strict=True):
        s, bd = e.metrics["summary"], e.metrics["by_direction"]
        assert r["scenario"] == 1 and r["compensator"] == e.compensator
        assert r["median_bump"] == s["bump"]["median"]
        assert r["bump_q25"] == s["bump"]["q25"] and r["bump_q75"] == s["bump"]["q75"]
        assert r["bump_q25"] < r["median_bump"] < r["bump_q75"]
        assert r["bump_ci_lo"] == s["bump"]["ci_lo"] and r["bump_ci_hi"] == s["bump"]["ci_hi"]
        assert r["bump_pos"] == bd["+"]["bump"]["median"]
        assert r["bump_neg"] == bd["-"]["bump"]["median"]
        assert r["bump_pos"] != r["bump_neg"]
        for d, name in (("+", "pos"), ("-", "neg")):  # the true velocity's, per direction
            t = bd[d]["bump_true"]
            assert (r[f"bump_true_{name}"], r[f"bump_true_{name}_ci_lo"],
                    r[f"bump_true_{name}_ci_hi"]) == (t["median"], t["ci_lo"], t["ci_hi"])
            assert t["ci_lo"] <= t["median"] <= t["ci_hi"]
        assert r["bump_true_pos"] != r["bump_true_neg"]
        assert r["bump_signed"] == s["bump_signed"]["median"]
        assert r["stuck_time"] == s["stuck_time"]["median"]
        assert r["overshoot"] == s["overshoot"]["median"]
        assert r["rms_error"] == e.metrics["rms_error"] > 0
        assert r["high_velocity_rms"] == e.metrics["high_velocity_rms"]
        assert r["bump_true"] == s["bump_true"]["median"]
        assert r["factor"] == e.factor and r["factor_true"] == e.factor_true
        assert (r["factor_ci_lo"], r["factor_ci_hi"]) == tuple(e.factor_ci)
        assert r["factor_pos"] == e.factor_dir["+"][0]
        assert r["factor_neg"] == e.factor_dir["-"][0]
        assert r["factor_pos"] != r["factor_neg"] or e.label == "none"
        assert r["stopped"] == "" and r["flagged"] == "" and r["factor_marks"] == ""
        assert r["windows_cut"] == 0 and r["corner_inside"] == 0
        assert r["corner_bump"] == s["corner_bump"]["median"] if s.get("corner_bump") else True
        assert r["path"] == e.path
        assert (r["factor_true_ci_lo"], r["factor_true_ci_hi"]) == tuple(e.factor_true_ci)
        assert r["bump_true_ci_lo"] == s["bump_true"]["ci_lo"]
        assert r["bump_true_ci_hi"] == s["bump_true"]["ci_hi"]
        for d, name in (("+", "pos"), ("-", "neg")):
            assert r[f"bump_{name}_ci_lo"] == bd[d]["bump"]["ci_lo"]
            assert r[f"bump_{name}_ci_hi"] == bd[d]["bump"]["ci_hi"]
            assert r[f"factor_{name}_ci_lo"] == e.factor_dir[d][1]
            assert r[f"factor_{name}_ci_hi"] == e.factor_dir[d][2]
            assert r[f"bump_{name}_ci_lo"] < r[f"bump_{name}_ci_hi"]


def test_json_holds_the_runs_and_replaces_non_finite_numbers(report):
    j = data.to_json(report)
    json.dumps(j, allow_nan=False)  # strict JSON
    assert j["command"] == "fcls report x" and j["title"] == "Reversal-bump comparison"
    assert [i["path"] for i in j["inputs"]] == [e.path for e in report.scenarios[0].entries]
    sc = j["scenarios"][0]
    assert sc["index"] == 1 and sc["baseline"] == "none" and sc["flagged"] == {}
    run = {r["label"]: r for r in sc["runs"]}
    e = {x.label: x for x in report.scenarios[0].entries}
    for label in ("none", "coulomb", "lugre1"):
        assert run[label]["factor"] == e[label].factor
        assert run[label]["factor_ci"] == list(e[label].factor_ci)
        assert run[label]["factor_true"] == e[label].factor_true
        assert run[label]["factor_true_ci"] == list(e[label].factor_true_ci)
        assert run[label]["factor_by_direction"] == {d: list(v)
                                                     for d, v in e[label].factor_dir.items()}
        assert run[label]["summary"] == e[label].metrics["summary"]
        assert run[label]["by_direction"] == e[label].metrics["by_direction"]
        assert run[label]["reversals"] == e[label].metrics["reversals"]
        assert run[label]["sha256"] == logmod.sha256(e[label].path)
        assert run[label]["family"] == e[label].family
        assert run[label]["stopped"] is None and run[label]["flagged"] == []
    assert run["lugre1"]["estimates"] == {"theta1": 3.0}
    assert run["coulomb"]["estimates"] == {}
    assert j["options"]["post"] == MetricOptions().post
    assert j["health_thresholds"]["saturation"] == data.HealthThresholds().saturation
    assert j["window"] == data.windows_used(
        [r for x in report.scenarios[0].entries for r in x.metrics["reversals"]
         if not r["warmup"]], MetricOptions())
    bad = data.Report(title="t", scenarios=[], inputs=[], version="v", command="c",
                      generated_utc="g", options=MetricOptions(),
                      window={"a": math.nan, "b": [math.inf, 1.0], "c": {"d": -math.inf}})
    assert data.to_json(bad)["window"] == {"a": None, "b": [None, 1.0], "c": {"d": None}}


def test_ranking_says_better_only_where_the_interval_does(report, logs):
    sc = report.scenarios[0]
    # coulomb and lugre1 differ by 5 % in scale: indistinguishable; both beat none
    assert len(sc.ranking) == 1
    text = sc.ranking[0]
    assert text.startswith("coulomb has the smallest median bump")
    assert "indistinguishable from lugre1" in text and "none" not in text.split("from")[1]
    assert "95 % interval" in text and "above 1.05" in text and "5 % practical margin" in text
    by = {e.label: e for e in sc.entries}
    opt = MetricOptions()
    assert data.better(by["coulomb"], by["none"], opt)
    assert not data.better(by["none"], by["coulomb"], opt)
    assert not data.better(by["coulomb"], by["lugre1"], opt)
    only = data.rank([by["coulomb"], by["none"]], opt)
    assert only == ["coulomb has the smallest median bump of the runs that passed the "
                    "health checks, better than every other (the 95 % interval of the ratio "
                    "of median bumps lies above 1.05, the 5 % practical margin)"]
    assert data.rank([by["coulomb"]], opt) == []


def test_every_run_is_healthy_and_described(report):
    sc = report.scenarios[0]
    assert sc.healthy == sc.entries and sc.flagged == [] and not sc.has_corners
    desc = dict(sc.description)
    assert desc["reference"] == f"sine (amplitude = 20, omega = {OMEGA:g})"
    assert desc["duration"] == "12 s at 1000 Hz"
    assert desc["plant"].startswith("lugre: J = 7.8911e-06, Km = 0.16, Fc = 0.0020388")
    assert "; " not in desc["plant"]  # no per-direction values
    assert desc["PI"].startswith("K = 0.005, tau_I = 0.01")
    assert desc["rig effects"] == "none (ideal sensors)"
    assert sc.notes == [] and report.notes == []
    assert sc.window == {"pre": 0.1, "end_min": 0.5, "end_max": 0.5, "cut": 0,
                         "n": 3 * len(evaluated(BASE))}
    e = sc.entries[2]
    assert e.compensator == "lugre1" and e.family != "?"
    assert e.samples == 12000 and e.duration == 12.0 and e.title == "test log lugre1.h5"
    assert e.color == data.COMPENSATOR_COLORS["lugre1"]
    assert sc.entries[0].color == data.COMPENSATOR_COLORS["none"]


def test_plot_data_is_decimated_from_the_log(report):
    e = report.scenarios[0].entries[0]
    p = e.plot
    assert len(p.env_t) == data.ENVELOPE_BINS
    per = 12000 // data.ENVELOPE_BINS
    assert p.env_t[1] - p.env_t[0] == pytest.approx(per / RATE)
    assert np.all(p.env_lo <= p.env_hi)
    assert p.env_hi.max() == pytest.approx(max(BASE[k - 1] for k in range(2, 12, 2)), rel=1e-9)
    assert len(p.comp_v) == len(p.comp_u) == math.ceil(12000 / (12000 // data.SCATTER_POINTS))
    assert np.all(np.abs(p.near_v) < data.NEAR_ZERO)
    # the zoom: the baseline's last evaluated reversal, a window of -pre .. +post
    assert report.scenarios[0].zoom_reversal == pytest.approx(11.0)
    assert p.zoom_t[0] == pytest.approx(-0.1) and p.zoom_t[-1] == pytest.approx(0.5, abs=2e-3)
    assert p.windows == {}
    assert set(p.rev_env) == {"+", "-"}
    t_, med, q25, q75 = p.rev_env["+"]
    assert len(t_) == 601 and t_[0] == pytest.approx(-0.1)
    k = int(round(0.1 * RATE + RISE * RATE))
    ks = [k_ for k_ in range(6, 12) if direction_of(k_) == "+" and k_ + 0.5 <= DURATION]
    assert med[k] == pytest.approx(np.median([BASE[j - 1] for j in ks]), rel=1e-9)
    assert q25[k] <= med[k] <= q75[k]
    lug = report.scenarios[0].entries[2].plot
    tt, vv, unit = lug.traces["theta1"]
    assert unit == "V" and vv[-1] <= 3.0 and len(vv) == math.ceil(12000 / (12000 // 3000))


def test_reversal_envelope_matches_percentiles_of_the_windows():
    t = np.arange(4000) / RATE
    e = np.sin(7.0 * t) + 0.1 * t
    from fcls_cli.metrics import Reversal

    revs = [Reversal(t=tr, direction=d, bump=0, bump_signed=0, stuck_time=0, overshoot=0,
                     rms=0, warmup=w) for tr, d, w in
            ((0.5, "+", True), (1.0, "+", False), (1.7, "-", False), (2.2, "+", False),
             (3.0, "-", False), (3.95, "+", False), (0.05, "-", False))]
    opt = MetricOptions(pre=0.1, post=0.2)
    env = data.reversal_envelope(t, e, revs, opt)
    rows = {"+": [e[900:1201], e[2100:2401]], "-": [-e[1600:1901], -e[2900:3201]]}
    for d, r in rows.items():
        tau, med, q25, q75 = env[d]
        np.testing.assert_allclose(tau, np.arange(-100, 201) / RATE)
        np.testing.assert_allclose(med, np.median(np.vstack(r), axis=0))
        np.testing.assert_allclose(q25, np.percentile(np.vstack(r), 25, axis=0))
        np.testing.assert_allclose(q75, np.percentile(np.vstack(r), 75, axis=0))
    assert data.reversal_envelope(t[:1], e[:1], revs, opt) == {}
    only_warm = data.reversal_envelope(t, e, revs[:1], opt)
    assert only_warm == {}


def test_decimate_envelope_and_thin():
    t = np.arange(10) * 1.0
    y = np.array([3, 1, 4, 1, 5, 9, 2, 6, 5, 3], float)
    tt, lo, hi = data._decimate_envelope(t, y, bins=5)
    assert tt is t and lo is y and hi is y  # n <= 2 bins: as it is
    tt, lo, hi = data._decimate_envelope(t, y, bins=4)
    np.testing.assert_array_equal(tt, [0, 2, 4, 6])
    np.testing.assert_array_equal(lo, [1, 1, 5, 2])
    np.testing.assert_array_equal(hi, [3, 4, 9, 6])
    tt, lo, hi = data._decimate_envelope(np.arange(11.0), np.arange(11.0), bins=5)
    np.testing.assert_array_equal(tt, [0, 2, 4, 6, 8])
    np.testing.assert_array_equal(hi, [1, 3, 5, 7, 9])
    assert data._thin(10, 3) == slice(None, None, 3)
    assert data._thin(2, 3) == slice(None, None, 1)


def test_inputs_in_the_order_given_and_directories_in_natural_order(tmp_path):
    for name in ("g10.h5", "g3.h5", "g1.h5", "g100.h5", "a.txt"):
        (tmp_path / name).write_text("")
    got = data.expand_inputs([tmp_path / "z.h5", tmp_path, tmp_path / "b.h5"])
    assert [p.name for p in got] == ["z.h5", "g1.h5", "g3.h5", "g10.h5", "g100.h5", "b.h5"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"empty: directory holds no logs \(\*\.h5\)"):
        data.expand_inputs([tmp_path / "empty"])
    with pytest.raises(DataError, match="^no logs given$"):
        data.expand_inputs([])
    assert data.natural_key("run2.h5") == (["run", 2, ""], ".h5")
    assert sorted(["r10.h5", "r9.h5", "q.h5"], key=data.natural_key) == ["q.h5", "r9.h5",
                                                                           "r10.h5"]


def test_baseline_missing_and_several_scenarios(logs, tmp_path):
    d, p = logs
    other = make_log(tmp_path / "other.h5", BASE, compensator="coulomb",
                     cfg=base_config(plant__Fc_pos=0.0022, sensors__tacho_noise=0.01))
    rep = data.build_report([p["none"], other], baseline="nosuch")
    assert len(rep.scenarios) == 2
    assert rep.notes == ["The logs form 2 scenarios that differ in reference, plant or PI "
                         "settings; runs are compared only within a scenario."]
    s1, s2 = rep.scenarios
    assert s1.differs == [] and s2.index == 2
    assert s2.differs == ["plant.Fc_pos: 0.0022 here, None in scenario 1",
                          "sensors.tacho_noise: 0.01 here, 0.0 in scenario 1"]
    for sc in rep.scenarios:
        assert sc.notes == ["baseline 'nosuch' is not among this scenario's logs: reduction "
                            "factors are omitted"]
        assert all(e.factor is None and e.factor_ci is None for e in sc.entries)

    desc = dict(s2.description)
    assert desc["plant"].endswith("; Fc_pos = 0.0022")
    assert desc["rig effects"] == "tacho_noise = 0.01"
    # another reference: its own scenario, saying so first
    moved = make_log(tmp_path / "moved.h5", BASE, amplitude=10.0)
    rep = data.build_report([p["none"], moved])
    assert [sc.differs for sc in rep.scenarios] == [[], ["reference: other v_ref samples"]]


def test_a_named_baseline_that_no_log_has_is_a_usage_error(logs, tmp_path):
    # a misspelt --baseline: exit 2 with the labels, not a report without factors; the
    # default baseline ("none") missing is a report of compensators only (the note above)
    d, p = logs
    with pytest.raises(UsageError, match=r"^--baseline 'nosuch': no log has that label or "
                                         r"compensator \(labels: none, coulomb\)$"):
        data.build_report([p["none"], p["coulomb"]], baseline="nosuch", baseline_given=True)
    rep = data.build_report([p["coulomb"]], baseline="coulomb", baseline_given=True)
    assert rep.scenarios[0].entries[0].label == "coulomb"
    rep = data.build_report([p["coulomb"]], baseline="none", baseline_given=False)
    assert rep.scenarios[0].notes[0].startswith("baseline 'none' is not among")
    r = CliRunner().invoke(main, ["report", str(p["none"]), "-o", str(tmp_path / "r.html"),
                                  "--baseline", "nosuch"])
    assert r.exit_code == 2 and "--baseline 'nosuch': no log has that label" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "r.html").exists()


def test_baseline_by_compensator_name_and_sorted_first(logs, tmp_path):
    d, p = logs
    named = make_log(tmp_path / "base.h5", BASE, label="PI only")
    rep = data.build_report([p["coulomb"], named], baseline="none")
    sc = rep.scenarios[0]
    assert [e.label for e in sc.entries] == ["PI only", "coulomb"]
    assert sc.entries[1].factor == pytest.approx(np.median(evaluated(BASE))
                                                 / np.median(evaluated(GOOD)), rel=1e-12)
    rep = data.build_report([p["coulomb"], named], baseline="PI only")
    assert rep.scenarios[0].entries[0].label == "PI only"
    assert rep.scenarios[0].entries[0].color == data.VARIANT_COLORS[
        zlib.crc32(b"PI only") % len(data.VARIANT_COLORS)]


def test_a_stopped_run_has_no_factor_and_says_where(logs, tmp_path):
    d, p = logs
    stopped = make_log(tmp_path / "stop.h5", GOOD, compensator="coulomb",
                       events=[{"t": 7.25, "reason": "v_limit"}, {"t": 8.0, "reason": "x"}])
    rep = data.build_report([p["none"], stopped])
    e = rep.scenarios[0].entries[1]
    assert e.diverged == "stopped at t = 7.250 s (v_limit)"
    assert e.factor is None and e.factor_dir == {} and e.factor_true is None
    assert e.flagged and data.to_csv_rows(rep)[1]["stopped"] == e.diverged
    assert e.factor_marks == []
    assert e.shown_label == "coulomb [flagged]"
    # a stopped baseline: the note says its factors mean nothing
    rep = data.build_report([make_log(tmp_path / "sb.h5", BASE,
                                      events=[{"t": 11.9, "reason": "v_limit"}]),
                             p["coulomb"]])
    assert "the baseline run stopped early: factors are not meaningful" in \
        rep.scenarios[0].notes


def test_a_flagged_baseline_marks_every_factor(logs, tmp_path):
    d, p = logs
    saturated = make_log(tmp_path / "sat.h5", BASE, u_scale=100.0)  # |u| > 4.8 V mostly
    rep = data.build_report([saturated, p["coulomb"]])
    sc = rep.scenarios[0]
    base, e = sc.entries
    assert base.flagged and not e.flagged
    assert sc.baseline_flags == base.flags and sc.baseline_flags
    assert e.factor_marks == ["baseline flagged"]
    assert base.factor_marks == ["flagged"]
    assert sc.notes[0].startswith(f"the baseline run none is flagged ({base.flags[0]}")
    assert sc.notes[0].endswith("is marked [baseline flagged]")
    assert sc.ranking == [] and sc.healthy == [e]
    assert dict(sc.flagged) == {"none": base.flags}
    row = data.to_csv_rows(rep)[0]
    assert row["flagged"] == "; ".join(base.flags) and row["factor_marks"] == "flagged"
    assert data.to_json(rep)["scenarios"][0]["baseline_flagged"] == base.flags
    cells = base.health_cells
    assert cells["saturation"][1] is True and cells["saturation"][0] > 0.5
    assert cells["moved"] is not None


def test_repeated_labels_say_which_is_which(logs, tmp_path):
    d, p = logs
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = make_log(tmp_path / "a" / "r.h5", GOOD, compensator="coulomb")
    b = make_log(tmp_path / "b" / "r.h5", GOOD, compensator="coulomb")
    rep = data.build_report([p["none"], a, b])
    labels = [e.label for e in rep.scenarios[0].entries]
    assert labels == ["none", "coulomb (a/r.h5)", "coulomb (b/r.h5)"]
    e1, e2 = rep.scenarios[0].entries[1:]
    assert e1.color == data.COMPENSATOR_COLORS["coulomb"] and e1.linestyle == "-"
    assert e2.color not in (e1.color, data.COMPENSATOR_COLORS["none"])
    assert e2.color in data.VARIANT_COLORS and e2.linestyle == data.DUPLICATE_STYLES[0]
    # the same file twice: numbered
    rep = data.build_report([p["none"], p["coulomb"], p["coulomb"], p["coulomb"]])
    labels = [e.label for e in rep.scenarios[0].entries]
    assert labels[0] == "none" and labels[1].startswith("coulomb (")
    assert labels[2] == labels[1] + " #2" and labels[3] == labels[1] + " #3"
    styles = [e.linestyle for e in rep.scenarios[0].entries]
    assert styles == ["-", "-", data.DUPLICATE_STYLES[0], data.DUPLICATE_STYLES[1]]


def test_repeated_labels_named_by_the_compensator_keys_that_differ():
    e = [data.RunEntry(label="lfffc", compensator="lfffc", family="learning", path=f"/x/{i}.h5",
                       sha256="", source="", title="", created_utc="", samples=0, duration=0,
                       events=[], training=None, metrics={}, estimates=[],
                       config={"compensator": {"name": "lfffc", "gain": g, "n": 3}})
         for i, g in enumerate((0.1, 0.2, 0.1))]
    data._unique_labels(e)
    assert [x.label for x in e] == ["lfffc (gain = 0.1, 0.h5)", "lfffc (gain = 0.2, 1.h5)",
                                    "lfffc (gain = 0.1, 2.h5)"]
    e2 = e[:2]
    for x, g in zip(e2, (True, False), strict=True):
        x.label = "v"
        x.config = {"compensator": {"name": "v", "on": g}}
    data._unique_labels(e2)
    assert [x.label for x in e2] == ["v (on = true)", "v (on = false)"]
    # replays of one compensator trained for different lengths or under the drift: said
    e3 = [data.RunEntry(label="lfffc", compensator="lfffc", family="learning",
                        path=f"/x/tp{n}/lfffc.h5", sha256="", source="", title="",
                        created_utc="", samples=0, duration=0, events=[],
                        training={"train_periods": n, **({"drift": d} if d else {})},
                        metrics={}, estimates=[], config={"compensator": {"name": "lfffc"}})
          for n, d in ((150, None), (300, "without the drift: the plant as at the start"),
                       (300, "under the evaluation's drift (ramp, +0.3 with time constant "
                             "60 s from the start of training)"))]
    data._unique_labels(e3)
    assert [x.label for x in e3] == [
        "lfffc (trained 150 periods, trained without drift)",
        "lfffc (trained 300 periods, trained without drift)",
        "lfffc (trained 300 periods, trained under the drift)"]
    # --train-drift start and same on a drifting plant (the reviewer's S2): both record a
    # drift, in other words; told apart by it, not by their paths
    for x, d in zip(e3[1:], ("without the drift: the plant as at the start",
                             "under the evaluation's drift (ramp)"), strict=True):
        x.label = "lf"
        x.training = {"train_periods": 150, "drift": d}
    data._unique_labels(e3[1:])
    assert [x.label for x in e3[1:]] == ["lf (trained without drift)",
                                         "lf (trained under the drift)"]
    # early-stopped (evaluated with learning_rate 0) against trained to the end: the
    # early stop says which, not "learning_rate = 0"
    for x, stop, rate in zip(e3[1:], ({}, {"periods": 91, "learning_rate": 0.1}),
                             (0.1, 0.0), strict=True):
        x.label = "lf"
        x.training = {"train_periods": 300, **({"early_stop": stop} if stop else {})}
        x.config = {"compensator": {"name": "lfffc", "learning_rate": rate}}
    data._unique_labels(e3[1:])
    assert [x.label for x in e3[1:]] == ["lf (not early-stopped)",
                                         "lf (early-stopped at period 91, not learning)"]


def test_replay_provenance_lines():
    def log(replay, parent):
        return logmod.Log(attrs={"parent": json.dumps(parent)} if parent else {}, signals={},
                          units={}, config={"replay": replay} if replay is not None else {})
    assert data.replay_provenance(log(None, {"path": "p"})) == (None, None, {})
    assert data.replay_provenance(log({"x": 1}, None)) == (None, None, {})
    line, assumed, not_run = data.replay_provenance(log(
        {"parent": {"source": "rig", "run": 2, "runs": 3,
                    "run_file": {"file": "r2.csv"}},
         "params": {"path": "params.toml", "sha256": "abc"},
         "assumed": {"controller.K": 0.005, "controller.delay": True,
                     "sensors.tacho_noise": 0.0},
         "not_run": {"lfffc": "no period", 3: 4}},
        {"path": "rig.h5", "sha256": "def"}))
    assert line == ("replay of rig log rig.h5 (run 2 of 3, imported from r2.csv, sha256 def) "
                    "on the plant identified in params.toml (sha256 abc)")
    assert assumed == ("not stated by the rig log, assumed: controller.K = 0.005, "
                       "controller.delay = true; sensors ideal: tacho_noise")
    assert not_run == {"lfffc": "no period", "3": "4"}
    from fcls_cli.config import SECTIONS
    every = {f"sensors.{p.name}": 0 for p in SECTIONS["sensors"]}
    every.update({f"disturbances.{p.name}": 0 for p in SECTIONS["disturbances"]})
    line, assumed, _ = data.replay_provenance(log(
        {"parent": {"path": "q.h5"}, "open_loop": True, "assumed": every}, {"note": 1}))
    assert line == "open-loop estimation on a log q.h5 (sha256 unknown)"
    assert assumed == ("not stated by the a log, assumed: sensors: none stated, all ideal; "
                       "disturbances: none stated, none simulated")
    line, assumed, _ = data.replay_provenance(log({"parent": {"run": None, "runs": 1}},
                                                  {"path": "s.h5", "sha256": "1"}))
    assert line == "replay of a log s.h5 (sha256 1) on the plant the log was simulated with"
    assert assumed is None
    line, _, _ = data.replay_provenance(log({"parent": "x"}, {"path": "s.h5"}))
    assert line == "replay of a log s.h5 (sha256 unknown) on the plant the log was simulated " \
                   "with"
    line, _, _ = data.replay_provenance(logmod.Log(attrs={"parent": "{"}, signals={}, units={},
                                                   config={"replay": {"parent": {"run": 1}}}))
    assert line == "replay of a log ? (run 1 of 1, sha256 unknown) on the plant the log " \
                   "was simulated with"


def test_reference_period_from_the_replay_the_generator_or_the_reversals():
    from fcls_cli.metrics import Reversal

    def log(cfg):
        return logmod.Log(attrs={"sample_rate_hz": RATE}, signals={}, units={}, config=cfg)
    assert data.reference_period(log({"replay": {"period": {"s": 2.5}}})) == \
        (2.5, "recorded by the replay")
    for bad in (0.0, -1.0, True, "2"):
        assert data.reference_period(log({"replay": {"period": {"s": bad}}}))[0] != bad or \
            bad is True
    got = data.reference_period(log(base_config()))
    assert got[0] == pytest.approx(2.0) and got[1] == "the sine generator"
    revs = [Reversal(t=t, direction="+", bump=0, bump_signed=0, stuck_time=0, overshoot=0,
                     rms=0) for t in (1.0, 2.5, 4.0, 5.0)]
    assert data.reference_period(log({}), revs) == (3.0, "the reversals' spacing")
    assert data.reference_period(log({}), revs[:2]) == (None, "")


def test_small_helpers():
    assert data._value(True) == "true" and data._value(False) == "false"
    assert data._value(0.5) == "0.5" and data._value(3) == "3" and data._value("a") == "a"
    assert data._unit("1") == "" and data._unit(None) == "" and data._unit("") == ""
    assert data._unit("V") == "V"
    assert data._sha("ab") == "sha256 ab" and data._sha("") == "sha256 unknown"
    assert data._diff({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 3}, "d": 4}) == [
        "b.c: 3 here, 2 in scenario 1", "d: 4 here, None in scenario 1"]
    assert data.same_reference(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0]))
    assert not data.same_reference(np.array([1.0, 2.0]), np.array([1.0, 2.5]))
    assert not data.same_reference(np.array([]), np.array([1.0]))
    assert data.windows_used([], MetricOptions(pre=0.2, post=0.4)) == {
        "pre": 0.2, "end_min": 0.4, "end_max": 0.4, "cut": 0, "n": 0}
    assert data.windows_used([{"window_end": 0.3, "cut": True}, {"window_end": 0.45}],
                             MetricOptions()) == {"pre": 0.1, "end_min": 0.3,
                                                  "end_max": 0.45, "cut": 1, "n": 2}


def test_run_entry_texts():
    e = data.RunEntry(label="l", compensator="lfffc", family="learning", path="p", sha256="",
                      source="", title="", created_utc="", samples=0, duration=0, events=[],
                      training={"train_periods": 150}, metrics={
                          "summary": {"bump": {"median": 2.0}},
                          "by_direction": {"+": {"bump": {"median": 1.0}}, "-": {}}},
                      estimates=[], config={})
    assert e.trained_text == "trained 150 periods"
    e.training = {"train_periods": 150, "stopped": {"t": 12.5, "period": 4, "reason": "r"}}
    assert e.trained_text == "training of 150 periods stopped at t = 12.500 s (period 4: r)"
    e.training = None
    assert e.trained_text == "trained 0 periods"
    assert e.stat("bump") == 2.0 and e.stat("bump", direction="+") == 1.0
    assert e.stat("bump", direction="-") is None and e.stat("rms") is None
    assert e.stat("bump", "q25") is None
    assert not e.flagged and e.shown_label == "l" and e.diverged is None
    assert set(e.health_cells) == {"saturation", "beyond_range", "estimate trend",
                                   "estimate growth", "learning curve", "bump trend", "moved"}
    assert all(v is None for v in e.health_cells.values())
    C = data.failures.__globals__["Check"]
    e.health = [C("estimate theta1", 0.3, 0.1, True, "theta1 trend"),
                C("estimate theta2", 0.5, 0.1, False, "theta2 ok"),
                C("growth theta1", 2.0, 100.0, False, "g"), C("other", 1.0, 1.0, True, "o")]
    cells = e.health_cells
    assert cells["estimate trend"] == (0.3, True)  # a failed one outranks a larger value
    assert cells["estimate growth"] == (2.0, False)
    assert e.flags == ["theta1 trend", "o"] and e.shown_label == "l [flagged]"


def entry(label):
    return data.RunEntry(label=label, compensator="coulomb", family="static", path=label,
                         sha256="", source="", title="", created_utc="", samples=0,
                         duration=0, events=[], training=None, metrics={}, estimates=[],
                         config={})


def hash_colour(label):
    return data.VARIANT_COLORS[zlib.crc32(label.encode("utf-8")) % len(data.VARIANT_COLORS)]


def test_labels_whose_colours_collide_are_drawn_apart():
    # g3 and g33 hash to one colour (a reviewer saw g3 and g10 alike under the earlier
    # palette): the first keeps it
    assert hash_colour("g3") == hash_colour("g33")
    es = [entry(x) for x in ("none", "g3", "g33", "coulomb", "g3")]
    data._assign_colors(es)
    c = [e.color for e in es]
    assert c[0] == data.COMPENSATOR_COLORS["none"] and c[3] == data.COMPENSATOR_COLORS["coulomb"]
    assert c[1] == hash_colour("g3")
    n = len(data.VARIANT_COLORS)
    start = zlib.crc32(b"g33") % n
    assert c[2] == data.VARIANT_COLORS[(start + 1) % n] != c[1]  # the next free one
    assert c[4] not in c[:4] and es[4].linestyle == data.DUPLICATE_STYLES[0]  # a repeat
    alone = [entry("g33")]
    data._assign_colors(alone)
    assert alone[0].color == hash_colour("g33")  # without g3: its own colour


def corner_log(path, before, compensator="none"):
    """A log whose a_ref jumps 0.05 s before the reversals in ``before`` (inside their
    pre-window: the corner stays in the window)."""
    make_log(path, BASE, compensator=compensator)
    with h5py.File(path, "r+") as f:
        t = f["signals/t"][:]
        a = f["signals/a_ref"][:]
        for k in before:
            a[t >= k - 0.05] += 40.0 * (-1) ** k  # a jump of about a third of max |a_ref|
        f["signals/a_ref"][...] = a
    return path


def test_the_corner_note_counts_the_reversals(tmp_path):
    ks = [k for k in range(6, 12) if k + 0.5 <= DURATION]
    rep = data.build_report([corner_log(tmp_path / "none.h5", ks),
                             corner_log(tmp_path / "c.h5", ks[:2], "coulomb")])
    sc = rep.scenarios[0]
    assert [e.corners for e in sc.entries] == [len(ks), 2]
    assert ("a corner of the reference (a jump of a_ref) falls inside the window of "
            f"evaluated reversals (none: all {len(ks)}; coulomb: 2 of {len(ks)}): their "
            "bump may be the corner transient's") in sc.notes
    assert sc.has_corners


def test_replays_in_their_commands_order(tmp_path):
    for i, name in enumerate(("none", "zeta", "alpha")):
        cfg = base_config()
        cfg["replay"] = {"order": i}
        make_log(tmp_path / f"{name}.h5", BASE, cfg=cfg)
    make_log(tmp_path / "g10.h5", BASE)
    make_log(tmp_path / "g9.h5", BASE)
    cfg = base_config()
    cfg["replay"] = {"order": True}  # not an order
    make_log(tmp_path / "b.h5", BASE, cfg=cfg)
    (tmp_path / "broken.h5").write_bytes(b"not hdf5")
    assert [p.stem for p in data.expand_inputs([tmp_path])] == [
        "none", "zeta", "alpha", "b", "broken", "g9", "g10"]
    assert data.replay_order(tmp_path / "zeta.h5") == 1
    assert data.replay_order(tmp_path / "b.h5") is None
    assert data.replay_order(tmp_path / "broken.h5") is None
    assert data.replay_order(tmp_path) is None


def test_saturation_of_a_run_with_no_evaluated_part_says_so():
    from fcls_cli.health import run_health

    t = np.arange(100) / RATE
    sig = {"t": t, "v_ref": np.ones(100), "v_m": np.ones(100), "u": np.full(100, 5.0),
           "u_comp": np.zeros(100)}
    sat, beyond = run_health(sig, {}, {}, t_eval=1.0)[:2]  # stopped before the warm-up ended
    assert sat.name == "saturation" and sat.failed and sat.value == 1.0
    assert sat.text.startswith("actuator saturated 100.0 % of the run (it has no evaluated "
                               "part) (100.0 % of the whole run")
    assert beyond.text.startswith("u_comp outside [-4.8, 4.8] V 0.0 % of the run (it has no "
                                  "evaluated part)")
    sat = run_health(sig, {}, {}, t_eval=0.05)[0]
    assert sat.text.startswith("actuator saturated 100.0 % of the evaluated part")


def test_an_interval_end_over_a_zero_median_is_shown_unbounded():
    """A factor's interval whose upper end is infinite (the compensated median bump is 0
    in some resamples) reads ``[2.51, ∞]``, not ``[2.51, —]`` (missing) or NaN."""
    from fcls_cli.report.render import fmt_ci

    assert fmt_ci((2.5095527, math.inf)) == "[2.51, ∞]"
    assert fmt_ci((1.0, 2.0)) == "[1, 2]"
    assert fmt_ci(None) == ""


def test_merged_reversals_are_counted_and_said(tmp_path):
    """Windows longer than the half-period (reversals 1 s apart, pre + post = 1.2 s)
    overlap: every other reversal is merged into the one before (spec), which leaves
    one direction only; the scenario says how many and which direction is left."""
    path = make_log(tmp_path / "none.h5", BASE)
    rep = data.build_report([path], options=MetricOptions(pre=0.1, post=1.1))
    sc = rep.scenarios[0]
    e = sc.entries[0]
    kept = [r for r in e.metrics["reversals"]]
    assert [round(r["t"]) for r in kept] == [1, 3, 5, 7, 9]  # 11: its window ends past 12 s
    assert e.metrics["merged"] == 5
    dirs = {r["direction"] for r in kept if not r["warmup"]}
    (d,) = dirs
    assert (f"reversals closer together than their windows were merged, the first of each "
            f"cluster kept (none: 5 left out, so only its {d} reversals are evaluated): the "
            "window is longer than the reference's half-period; shorten it (--pre, --post) "
            "to evaluate every reversal") in sc.notes
    # with the default window (0.6 s) nothing merges and nothing is said
    sc0 = data.build_report([path]).scenarios[0]
    assert sc0.entries[0].metrics["merged"] == 0
    assert not any("merged" in n for n in sc0.notes)


def test_few_reversals_and_no_healthy_run_are_said(tmp_path, logs):
    """A run with fewer than 5 evaluated reversals has coarse intervals (said); a scenario
    whose runs are all flagged names no best compensator (said)."""
    short = make_log(tmp_path / "none.h5", BASE[:7], duration=7.0)
    sc = data.build_report([short, make_log(tmp_path / "c.h5", 0.5 * BASE[:7],
                                            compensator="coulomb", duration=7.0)]).scenarios[0]
    n = int(sc.entries[0].stat("bump", "n"))
    assert 0 < n < data.FEW_REVERSALS
    assert any(note.startswith(f"fewer than {data.FEW_REVERSALS} evaluated reversals "
                               f"(none: {n}; coulomb: {n})") for note in sc.notes), sc.notes
    _, p = logs
    full = data.build_report([p["none"], p["coulomb"]]).scenarios[0]
    assert not any("fewer than" in note for note in full.notes)
    assert not any("no compensator is called best" in note for note in full.notes)
    flagged = data.build_report([make_log(tmp_path / f"{c}.h5", BASE, u_scale=100.0,
                                          compensator=c) for c in ("none", "fixed")])
    sc = flagged.scenarios[0]
    assert all(e.flagged for e in sc.entries) and sc.ranking == []
    assert ("every run is flagged or has no evaluated reversal: no compensator is called "
            "best") in sc.notes


def _lab(hex_colour):
    """CIE Lab (D65) of ``#rrggbb`` (sRGB), computed here from the standard's formulas."""
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)]) / 255.0
    lin = np.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                  [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16.0 / 116.0)
    return np.array([116.0 * f[1] - 16.0, 500.0 * (f[0] - f[1]), 200.0 * (f[1] - f[2])])


def test_variant_colours_are_far_from_the_compensators():
    """A variant's colour is never mistaken for a compensator's (Delta E >= 30) nor for
    another variant's (>= 18), and is dark enough for a line on white (L <= 80): a
    reviewer could not tell #3182bd (a variant's) from coulomb's #1f77b4 (Delta E 4.6)."""
    own = [_lab(c) for c in data.COMPENSATOR_COLORS.values()]
    var = [_lab(c) for c in data.VARIANT_COLORS]
    assert len(set(data.VARIANT_COLORS)) == len(data.VARIANT_COLORS) >= 12
    for c, lab in zip(data.VARIANT_COLORS, var, strict=True):
        assert min(np.linalg.norm(lab - o) for o in own) >= 30.0, c
        assert lab[0] <= 80.0, c
    for i, j in itertools.combinations(range(len(var)), 2):
        assert np.linalg.norm(var[i] - var[j]) >= 18.0, (data.VARIANT_COLORS[i],
                                                          data.VARIANT_COLORS[j])
    assert _lab("#ffffff")[0] == pytest.approx(100.0, abs=0.01)  # the formulas' white


def test_each_flagged_run_has_its_own_signed_bump_axis(tmp_path, monkeypatch):
    """The signed-bump chart: the healthy runs on one axis, each flagged run on its own
    (two flagged runs had shared one, so the larger flattened the other)."""
    from fcls_cli.report import figures

    paths = [make_log(tmp_path / "none.h5", BASE),
             make_log(tmp_path / "fixed.h5", 3.0 * BASE, compensator="fixed", u_scale=100.0),
             make_log(tmp_path / "lugre4.h5", 30.0 * BASE, compensator="lugre4",
                      u_scale=100.0)]
    sc = data.build_report(paths).scenarios[0]
    assert [e.flagged for e in sc.entries] == [False, True, True]
    seen = {}
    monkeypatch.setattr(figures, "_uri", lambda fig: seen.setdefault("fig", fig) and "uri")
    figures.signed_bumps(sc)
    axes = seen["fig"].axes
    runs = [sorted({a.get_gid() for a in ax.lines if a.get_gid()}) for ax in axes]
    assert [ax.get_gid() for ax in axes] == ["shared", "flagged", "flagged"]
    assert runs == [["none"], ["fixed"], ["lugre4"]]
    lims = [ax.get_xlim()[1] for ax in axes]
    assert lims[1] < lims[2] / 5  # fixed on its own scale, not lugre4's


def test_a_narrow_log_axis_becomes_linear():
    """A diverged run's bump per period at 60.4 to 60.5 rad/s on a log axis showed no
    tick label (held-out reviewer): a log axis whose data span less than a factor 3 is
    drawn linear with plain numbers; a wide one stays logarithmic."""
    import matplotlib.pyplot as plt

    from fcls_cli.report import figures

    fig, (narrow, wide) = plt.subplots(1, 2)
    narrow.plot([1, 2, 3], [60.4, 60.45, 60.5])
    wide.plot([1, 2, 3], [0.1, 1.0, 10.0])
    for ax in (narrow, wide):
        ax.set_yscale("log")
        figures._linear_if_narrow(ax)
    assert narrow.get_yscale() == "linear" and wide.get_yscale() == "log"
    fig.canvas.draw()
    labels = [t.get_text() for t in narrow.get_yticklabels() if t.get_text()]
    assert labels and all("e" not in t and "10^" not in t for t in labels), labels
    plt.close(fig)


# --- the scenario's description (_describe), on hand-made logs -----------------------------

class _FakeLog:
    """What :func:`data._describe` reads of a log: config, attrs, duration."""

    def __init__(self, config, attrs=None, duration=20.0):
        self.config = config
        self.attrs = {"sample_rate_hz": 1000.0, **(attrs or {})}
        self.duration = duration


def test_describe_a_simulation_line_by_line():
    """Every line, written out by hand from the config: the generator with its numbers,
    the plant's first eight keys then the per-direction ones, the PI keys in their order,
    and only the sensor and disturbance values that differ from ideal."""
    cfg = {
        "reference": {"name": "turnaround", "a": 50.0, "v_max": 20, "label": "x"},
        "plant": {"model": "lugre", "J": 7.9e-6, "Km": 0.1, "Fc": 0.002, "Fs": 0.0026,
                  "vs": 0.02, "sigma0": 400.0, "sigma1": 0.05, "sigma2": 4e-5,
                  "Fc_pos": 0.0021, "Fc_neg": None, "Fs_neg": 0.0025, "substeps": 20},
        "controller": {"tau_I": 0.02, "K": 0.01, "u_max": 4.8, "other": 1},
        "sensors": {"encoder_resolution": 1.3e-5, "tacho_gain": 1.0, "tacho_noise": 0.05,
                    "velocity_source": "encoder", "difference_samples": 1, "flag": True,
                    "velocity_delay": 0, "unlisted": 0.0},
        "disturbances": {"load_torque": 0.0, "ripple_amplitude": 1e-4, "drift": "heating",
                         "ripple_frequency": 3},
    }
    got = data._describe(_FakeLog(cfg, duration=12.5))
    assert got == [
        ("reference", "turnaround (a = 50, v_max = 20, label = x)"),
        ("duration", "12.5 s at 1000 Hz"),
        ("plant", "lugre: J = 7.9e-06, Km = 0.1, Fc = 0.002, Fs = 0.0026, vs = 0.02, "
                  "sigma0 = 400, sigma1 = 0.05, sigma2 = 4e-05; Fc_pos = 0.0021, "
                  "Fs_neg = 0.0025"),
        ("PI", "K = 0.01, tau_I = 0.02, u_max = 4.8"),
        ("rig effects", "encoder_resolution = 1.3e-05, tacho_noise = 0.05, "
                        "velocity_source = encoder, flag = true, ripple_amplitude = 0.0001, "
                        "ripple_frequency = 3, drift = heating"),
    ]


def test_describe_ideal_sensors_and_an_empty_config():
    ideal = {"reference": {"name": "sine"}, "plant": {"model": "coulomb", "Fc": 0.002},
             "sensors": {"tacho_gain": 1.0, "velocity_source": "tacho"},
             "disturbances": {"drift": "none", "load_torque": 0}}
    got = dict(data._describe(_FakeLog(ideal, {"sample_rate_hz": 20000})))
    assert got == {"reference": "sine ()", "duration": "20 s at 20000 Hz",
                   "plant": "coulomb: Fc = 0.002", "PI": "",
                   "rig effects": "none (ideal sensors)"}
    empty = dict(data._describe(_FakeLog(None)))
    assert empty == {"reference": "? ()", "duration": "20 s at 1000 Hz", "plant": "?: ",
                     "PI": "", "rig effects": "none (ideal sensors)"}


@pytest.mark.parametrize("parent, made, want", [
    (json.dumps({"path": "rig.h5", "sha256": "ab"}),
     {"name": "turnaround", "a": 50.0}, "replayed from rig.h5, made with turnaround (a = 50)"),
    (json.dumps({"sha256": "ab"}), None, "replayed from a log"),  # no path in it
    ("not json", {"a": 1.0}, "replayed from a log"),  # a generator without a name
    (json.dumps(["rig.h5"]), {"name": "sine"}, "replayed from a log, made with sine ()"),
    (None, {"name": "sine", "w": 2}, "replayed from a log, made with sine (w = 2)"),
])
def test_describe_a_replay_names_its_parent_and_generator(parent, made, want):
    cfg = {"reference": {"name": "log", "path": "x.h5"},
           "replay": {"parent": {"reference": made}} if made is not None else {}}
    attrs = {"parent": parent} if parent is not None else {}
    got = dict(data._describe(_FakeLog(cfg, attrs)))
    assert got["reference"] == want


def test_scenario_key_by_hand():
    """The key two logs must share to be compared: the planned duration (else the log's),
    the sample rate, every plant key and every PI key (None where absent), sensors and
    disturbances as logged."""
    cfg = {"run": {"duration": 30.0}, "plant": {"J": 1e-5, "Fc": 0.002, "extra": 1},
           "controller": {"K": 0.01, "tau_I": 0.02, "other": 3},
           "sensors": {"tacho_noise": 0.05}, "disturbances": {"drift": "heating"}}
    key = data.scenario_key(_FakeLog(cfg, {"sample_rate_hz": 2000}, duration=12.0))
    assert key == {
        "reference": {"duration": 30.0, "sample_rate_hz": 2000.0},
        "plant": {k: {"J": 1e-5, "Fc": 0.002}.get(k) for k in data.PLANT_KEYS},
        "controller": {k: {"K": 0.01, "tau_I": 0.02}.get(k) for k in data.PI_KEYS},
        "sensors": {"tacho_noise": 0.05}, "disturbances": {"drift": "heating"},
    }
    assert list(key["plant"]) == list(data.PLANT_KEYS)
    assert list(key["controller"]) == list(data.PI_KEYS)
    assert isinstance(key["reference"]["sample_rate_hz"], float)
    bare = data.scenario_key(_FakeLog(None, duration=12.0))
    assert bare == {"reference": {"duration": 12.0, "sample_rate_hz": 1000.0},
                    "plant": dict.fromkeys(data.PLANT_KEYS),
                    "controller": dict.fromkeys(data.PI_KEYS),
                    "sensors": {}, "disturbances": {}}
    # no planned duration in [run]: the log's own
    assert data.scenario_key(_FakeLog({"run": {}}, duration=7.0))["reference"]["duration"] == 7.0


def test_json_fields_name_by_name(report):
    """Every key of the JSON, and each run's value against its entry's attribute: a
    renamed key or a field filled from the wrong attribute shows."""
    j = data.to_json(report)
    assert set(j) == {"title", "version", "command", "options", "health_thresholds",
                      "window", "inputs", "scenarios"}
    assert j["version"] == report.version
    assert j["inputs"] == [{"path": p, "sha256": h} for p, h in report.inputs]
    sc, rsc = j["scenarios"][0], report.scenarios[0]
    assert set(sc) == {"index", "description", "differs", "baseline", "notes", "replays",
                       "not_run", "ranking", "window", "baseline_flagged", "flagged", "runs"}
    assert sc["description"] == dict(rsc.description) and sc["differs"] == rsc.differs
    assert sc["notes"] == rsc.notes and sc["replays"] == rsc.replays
    assert sc["not_run"] == rsc.not_run and sc["window"] == rsc.window
    assert sc["ranking"] == [list(x) if isinstance(x, tuple) else x for x in rsc.ranking]
    assert len(sc["runs"]) == len(rsc.entries)
    for r, e in zip(sc["runs"], rsc.entries, strict=True):
        assert set(r) == {
            "label", "compensator", "family", "path", "sha256", "factor", "factor_ci",
            "factor_true", "factor_true_ci", "factor_by_direction", "flagged", "health",
            "factor_marks", "windows_cut", "corner_inside", "stopped", "training",
            "replay_of", "estimates", "summary", "by_direction", "rms_error",
            "high_velocity_rms", "reversals"}
        assert (r["label"], r["compensator"], r["path"]) == (e.label, e.compensator, e.path)
        assert r["health"] == [dataclasses.asdict(c) for c in e.health] and r["health"]
        assert r["factor_marks"] == e.factor_marks and r["windows_cut"] == e.cuts
        assert r["corner_inside"] == e.corners and r["training"] == e.training
        assert r["replay_of"] == e.replay_of
        assert r["rms_error"] == e.metrics["rms_error"]
        assert r["high_velocity_rms"] == e.metrics["high_velocity_rms"]
        if e.factor_ci is None:
            assert r["factor_ci"] is None


def test_log_health_reads_the_planned_duration_true_velocity_and_training(tmp_path):
    """log_health's metrics are run_metrics of the log's own signals: the true velocity
    where the log has one, a_ref, and the planned duration of [run] (a run stopped at
    8 s of a planned 12 s); the training attribute is parsed, and a damaged one or a log
    without v_ref is a DataError naming the file."""
    cfg = base_config()
    path = make_log(tmp_path / "stopped.h5", BASE[:7], cfg=cfg, true_factor=0.5,
                    duration=8.0, attrs={"training": json.dumps({"periods": 5})})
    log = logmod.read_log(path)
    health, rm, training = data.log_health(log)
    s = log.signals
    want = run_metrics(s["t"], s["v_ref"], s["v_m"], MetricOptions(), v_true=s["v"],
                       a_ref=s["a_ref"], duration=DURATION)
    assert rm.summary == want.summary and rm.summary["bump_true"] is not None
    assert [r.bump_true for r in rm.reversals] == [r.bump_true for r in want.reversals]
    assert [r.warmup for r in rm.reversals] == [r.warmup for r in want.reversals]
    # the planned 12 s, not the 8 s logged, sets the warm-up (half of 12 s: 6 s)
    assert [r.t for r in rm.reversals if r.warmup] == pytest.approx([1.0, 2, 3, 4, 5])
    assert training == {"periods": 5}
    assert {c.name for c in health} >= {"saturation"}
    assert health == data.log_health(log, MetricOptions(), data.HealthThresholds())[0]
    unplanned = logmod.read_log(make_log(tmp_path / "free.h5", BASE[:7], duration=8.0,
                                         cfg={k: v for k, v in cfg.items() if k != "run"}))
    _, rm2, tr2 = data.log_health(unplanned)
    assert [r.t for r in rm2.reversals if r.warmup] == pytest.approx([1.0, 2, 3])  # 4 of 8 s
    assert tr2 is None and rm2.summary["bump_true"] is None
    log.attrs["training"] = "{not json"
    with pytest.raises(DataError, match=r"^x\.h5: attribute 'training' is not JSON$"):
        data.log_health(log, path="x.h5")
    with pytest.raises(DataError, match="stopped.h5: attribute 'training'"):
        data.log_health(log)
    del log.signals["v_ref"]
    with pytest.raises(DataError, match="v_ref.*for the reversal analysis"):
        data.log_health(log)


def colours_by_the_rule(labels):
    """The colour rule of :func:`data._assign_colors`' docstring, written again: a
    compensator's own colour; a variant's hash colour unless another label has it, then
    the next free one from its hash (its hash colour when none is free); a label's
    repeats each the next colour from hash + k that no run has, with a line style."""
    pal, comp = data.VARIANT_COLORS, data.COMPENSATOR_COLORS
    colours, styles, owner = {}, {}, {}
    for i, lab in enumerate(labels):
        if lab in comp:
            colours[i] = comp[lab]
            owner.setdefault(comp[lab], lab)
    for i, lab in enumerate(labels):
        if lab in comp:
            continue
        h = zlib.crc32(lab.encode()) % len(pal)
        owned = [c for c, who in owner.items() if who == lab]
        if owned:
            colours[i] = owned[0]
        else:
            free = [pal[(h + j) % len(pal)] for j in range(len(pal))
                    if pal[(h + j) % len(pal)] not in owner]
            colours[i] = free[0] if free else pal[h]
        owner.setdefault(colours[i], lab)
    used = [colours[i] for i in range(len(labels))]
    count = {}
    for i, lab in enumerate(labels):
        count[lab] = count.get(lab, 0) + 1
        k = count[lab] - 1
        if k == 0:
            continue
        h = zlib.crc32(lab.encode()) + k
        order = [pal[(h + j) % len(pal)] for j in range(len(pal))]
        colours[i] = next((c for c in order if c not in used), order[0])
        used.append(colours[i])
        styles[i] = data.DUPLICATE_STYLES[(k - 1) % len(data.DUPLICATE_STYLES)]
    return [colours[i] for i in range(len(labels))], styles


@pytest.mark.parametrize("labels", [
    ["none", "g3", "g33", "coulomb", "g3"],
    ["lfffc", "lfffc", "lfffc", "lfffc", "lfffc", "lfffc"],  # a compensator repeated
    ["a", "b", "a", "none", "a", "c"],
    [f"v{i}" for i in range(16)] + ["v3", "v3"],  # more variants than colours
    ["none", "coulomb", "lugre1", "lugre4", "lugre4_robust", "lfffc", "lfffc2", "fixed"],
])
def test_colours_follow_the_rule(labels):
    es = [entry(x) for x in labels]
    data._assign_colors(es)
    colours, styles = colours_by_the_rule(labels)
    assert [e.color for e in es] == colours
    for i, e in enumerate(es):
        assert e.linestyle == styles.get(i, entry("x").linestyle), (i, labels[i])


def test_replay_provenance_more_cases():
    """The cases the first test leaves open: two runs without a run number, the sha256
    from config["replay"] where the parent attribute has none, signals.* assumed, a
    disturbance key and two sensor keys named in order, an empty assumed dict."""
    def log(replay, parent):
        return logmod.Log(attrs={"parent": json.dumps(parent)}, signals={}, units={},
                          config={"replay": replay})
    line, assumed, not_run = data.replay_provenance(log(
        {"parent": {"source": "rig", "runs": 2, "sha256": "cfg", "path": "other.h5"},
         "assumed": {"signals.u": "V", "sensors.tacho_noise": 0.0,
                     "sensors.encoder_resolution.x": 1.0, "disturbances.ripple_amplitude": 0,
                     "plant.Km": 0.1}, "not_run": "nothing"},
        {"path": "rig.h5"}))
    assert line == ("replay of rig log rig.h5 (run 1 of 2, sha256 cfg) on the plant the log "
                    "was simulated with")
    assert assumed == ("not stated by the rig log, assumed: signals.u = V; sensors ideal: "
                       "tacho_noise, encoder_resolution.x; disturbances none: "
                       "ripple_amplitude")
    assert not_run == {}
    line, assumed, _ = data.replay_provenance(log({"parent": {"runs": 2, "run": 2},
                                                   "assumed": {}}, {"sha256": "p"}))
    assert line == "replay of a log ? (run 2 of 2, sha256 p) on the plant the log was " \
                   "simulated with"
    assert assumed is None


def test_zoom_on_the_baselines_last_evaluated_reversal():
    """_choose_zoom: the baseline's (by label or compensator) last evaluated reversal,
    rounded to 1e-6 s as the windows are keyed; runs that reached it get its window, the
    rest none, and every run's windows are dropped. No evaluated reversal: no zoom."""
    from types import SimpleNamespace

    def run(label, comp, times, warm=()):
        e = entry(label)
        e.compensator = comp
        e.metrics = {"reversals": [{"t": t, "warmup": t in warm} for t in times]}
        e.plot = data.PlotData()
        e.plot.windows = {round(t, 6): (f"t{t}", f"r{label}", f"m{label}") for t in times}
        return e

    a = run("a", "coulomb", [1.0, 2.0, 3.0000004], warm=(1.0,))
    b = run("base", "none", [1.0, 2.0, 3.0000001, 4.0], warm=(1.0, 4.0))  # 4.0 in warm-up
    c = run("c", "lugre1", [1.0, 2.0])  # stopped before 3 s
    sc = SimpleNamespace(entries=[a, b, c], zoom_reversal=None)
    data._choose_zoom(sc, "none")  # by compensator
    assert sc.zoom_reversal == 3.0000001
    assert (a.plot.zoom_t, a.plot.zoom_v_ref, a.plot.zoom_v_m) == ("t3.0000004", "ra", "ma")
    assert (b.plot.zoom_t, b.plot.zoom_v_m) == ("t3.0000001", "mbase")
    assert c.plot.zoom_t is None
    assert a.plot.windows == {} and b.plot.windows == {} and c.plot.windows == {}
    a2, c2 = run("a", "coulomb", [1.0, 2.0]), run("c", "lugre1", [1.0, 2.0, 5.0])
    sc2 = SimpleNamespace(entries=[a2, c2], zoom_reversal=None)
    data._choose_zoom(sc2, "c")  # by label
    assert sc2.zoom_reversal == 5.0 and c2.plot.zoom_t == "t5.0" and a2.plot.zoom_t is None
    d = run("d", "none", [1.0], warm=(1.0,))
    sc3 = SimpleNamespace(entries=[d], zoom_reversal=None)
    data._choose_zoom(sc3, "absent")  # the first run stands in; nothing evaluated
    assert sc3.zoom_reversal is None and d.plot.windows == {1.0: ("t1.0", "rd", "md")}


# --- log_health and entry_from_log on logs made in memory, every argument by hand ----------

CURVE = [10.0, 8.0, 6.0, 5.0, 4.0, 3.0, 2.5, 2.0, 1.8, 1.7, 1.9, 2.4, 3.0, 3.9, 5.0, 6.5]


def rich_log(cfg=None, training=None, curve=CURVE, t0=0.25, attrs=None, **kw):
    """A learning run's log: reversals at ``t0 + k`` (t0 > 0: the time axis does not
    start at 0), an estimate that rises 5 % of its start per second, a training curve
    and a training record; the sine generator's period is 2 s."""
    an = {} if curve is None else {"train_period_bump": curve}
    attrs = dict(attrs or {}, **({} if training is None else {"training": json.dumps(training)}))
    n = int(round(kw.get("duration", DURATION) * RATE))
    return build_log(BASE, cfg=cfg, t0=t0, true_factor=0.5, analysis=an, attrs=attrs,
                     traces={"theta1": 1.0 + 0.05 * np.arange(n) / RATE}, **kw)


def test_log_health_hands_run_health_the_logs_own_arguments():
    """log_health's checks are run_health's of the log's signals and traces, the
    [controller], the evaluated part from t0 + warm-up x the planned duration, the
    training curve up to the early stop's curve index, the generator's period, the
    [disturbances], the planned duration, the evaluated reversals' times and bumps and
    the training record, each given here by hand."""
    from fcls_cli.health import HealthThresholds, run_health

    cfg = base_config(disturbances__drift="ramp", disturbances__drift_amount=0.3)
    training = {"train_periods": 20, "early_stop": {"curve_index": 12},
                "training_events": [{"t": 7.3, "reason": "v_limit"}]}
    log = rich_log(cfg, training)
    health, rm, got = data.log_health(log)
    assert got == training
    s = log.signals
    want_rm = run_metrics(s["t"], s["v_ref"], s["v_m"], MetricOptions(), v_true=s["v"],
                          a_ref=s["a_ref"], duration=12.0)
    assert rm.to_dict() == want_rm.to_dict()
    ev = [r for r in want_rm.reversals if not r.warmup]
    assert [r.t for r in ev] == pytest.approx([6.25, 7.25, 8.25, 9.25, 10.25, 11.25])
    want = run_health(s, log.traces, cfg["controller"], 0.25 + 0.5 * 12.0,
                      np.asarray(CURVE[:13]), [], HealthThresholds(), period=2.0,
                      disturbances=cfg["disturbances"], duration=12.0,
                      reversals=([r.t for r in ev], [r.bump for r in ev]), training=training)
    assert health == want
    by = {c.name: c for c in health}
    assert list(by) == ["training stopped", "saturation", "beyond_range", "estimate theta1",
                        "growth theta1", "learning curve", "bump trend", "moved"]
    # 7.3 s of 2 s periods: the 4th; the curve's first 13 values, smoothed over 5: it ends
    # at median(1.9, 2.4, 3.0) = 2.4, its minimum median(2.5, 2, 1.8, 1.7, 1.9) = 1.9 at 9
    assert by["training stopped"].text == ("training stopped at t = 7.300 s (period 4 of "
                                           "20): v_limit")
    assert by["learning curve"].value == pytest.approx(2.4 / 1.9, rel=1e-12)
    assert by["learning curve"].text.endswith("(period 9) (limit 1.5 x)")
    # the ramp's allowance over the 12 s planned: friction 1 + 0.3 t / 12 between the
    # middles of the first and last whole periods (7.25, 11.25 s), rel. to the last
    assert by["estimate theta1"].threshold == pytest.approx(
        0.1 + 0.3 * 4.0 / 12.0 / (1.0 + 0.3 * 11.25 / 12.0), rel=1e-5)  # block middles
    assert by["moved"].text.startswith("the stick moved: max |v| is")
    with pytest.raises(DataError, match=r"^log: no signal 'v_m' \(needed for the reversal "
                                        r"analysis\)$"):
        del log.signals["v_m"]
        data.log_health(log)


@pytest.mark.parametrize("planned, length", [
    (None, 11.999),  # no planned duration: t[-1] - t[0] of the samples
    (0.0, 11.999),  # not a duration: the samples' as well
    (0.5, 0.5),  # planned shorter than logged: the planned one
    (12, 12.0),  # an int
])
def test_log_health_length_is_the_planned_duration_else_the_samples(planned, length):
    """The warm-up's end and the drift's time scale come from the planned duration
    ([run] duration > 0), else from the first to the last sample (which here do not
    start at 0); a training record without an early stop keeps the whole curve."""
    from fcls_cli.health import HealthThresholds, run_health

    cfg = base_config(disturbances__drift="ramp", disturbances__drift_amount=0.3)
    if planned is None:
        del cfg["run"]["duration"]
    else:
        cfg["run"]["duration"] = planned
    training = {"train_periods": 16, "early_stop": {"curve_index": None}}
    log = rich_log(cfg, training)
    health, rm, _ = data.log_health(log, MetricOptions(warmup=0.25), HealthThresholds(
        trend=0.2))
    s = log.signals
    want_rm = run_metrics(s["t"], s["v_ref"], s["v_m"], MetricOptions(warmup=0.25),
                          v_true=s["v"], a_ref=s["a_ref"],
                          duration=None if length == 11.999 else length)
    assert rm.to_dict() == want_rm.to_dict()
    ev = [r for r in want_rm.reversals if not r.warmup]
    want = run_health(s, log.traces, cfg["controller"], 0.25 + 0.25 * length,
                      np.asarray(CURVE), [], HealthThresholds(trend=0.2), period=2.0,
                      disturbances=cfg["disturbances"], duration=length,
                      reversals=([r.t for r in ev], [r.bump for r in ev]), training=training)
    assert health == want


def test_entry_from_log_field_by_field(tmp_path):
    """Every field of the RunEntry and its PlotData, from the log's own samples by hand:
    a learning run (lfffc, labelled) whose time axis starts at 0.25 s and whose reversals
    fall 0.5004 ms after a sample (at 0.25 + k + 0.0005004 s), so each zoom window's first
    and last samples are known exactly: 100 samples before to 500 after."""
    import hashlib

    lag = 0.0005004
    training = {"train_periods": 20, "early_stop": {"curve_index": 12}}
    log = rich_log(None, training, compensator="lfffc", label="lfffc tuned", lag=lag,
                   events=[{"t": 11.9, "reason": "v_limit"}],
                   attrs={"title": "", "source": "rig"})
    log.analysis.update(period_t=np.array([1.0, 3.0, 5.0]), period_bump=np.array([3.0, 2.0,
                                                                                    1.0]))
    log.analysis_units.update(period_t="s", period_bump="rad/s")
    log.traces["z"] = np.zeros(12000)
    log.trace_units["z"] = "1"
    s = log.signals
    j = int(np.argmin(np.abs(s["v_ref"][:500] - 4.0)))  # a sample at exactly NEAR_ZERO
    s["v_m"][j] += 4.0 - s["v_ref"][j]
    s["v_ref"][j] = 4.0
    path = tmp_path / "run.h5"
    log.to_hdf5(path, created_utc="2026-02-03T04:05:06+00:00")
    opt = MetricOptions()
    entry, (key, head), desc = data.entry_from_log(path, opt)
    back = logmod.read_log(path)
    s = back.signals
    t, v_ref, v_m, uc = s["t"], s["v_ref"], s["v_m"], s["u_comp"]
    assert (entry.label, entry.compensator, entry.family) == ("lfffc tuned", "lfffc",
                                                              "learning")
    assert entry.path == str(path) and entry.source == "rig"
    assert entry.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert entry.title == "" and entry.created_utc == "2026-02-03T04:05:06+00:00"
    assert entry.samples == 12000 and entry.duration == 12.0
    assert entry.events == [{"t": 11.9, "reason": "v_limit"}] and entry.training == training
    assert entry.config == back.config and entry.config["compensator"] == {"name": "lfffc"}
    rm = run_metrics(t, v_ref, v_m, opt, v_true=s["v"], a_ref=s["a_ref"], duration=12.0)
    assert entry.metrics == rm.to_dict()
    assert entry.health == data.log_health(back, opt)[0] and entry.flagged
    assert entry.estimates == [("theta1", 1.0 + 0.05 * 11999 / RATE, "V"), ("z", 0.0, "")]
    assert (entry.corners, entry.cuts) == (0, 0)
    assert (entry.replay_of, entry.assumed, entry.not_run) == (None, None, {})
    assert entry.factor is None and entry.color == "#000000"
    assert key == data.scenario_key(back) and np.array_equal(head, v_ref[:5000])
    assert desc == data._describe(back)
    p = entry.plot
    e = v_ref - v_m
    np.testing.assert_array_equal(p.env_t, t[::8])  # 12000 samples in 1500 bins of 8
    np.testing.assert_array_equal(p.env_lo, e.reshape(1500, 8).min(axis=1))
    np.testing.assert_array_equal(p.env_hi, e.reshape(1500, 8).max(axis=1))
    np.testing.assert_array_equal(p.comp_v, v_ref[::3])  # 12000 // 4000
    np.testing.assert_array_equal(p.comp_u, uc[::3])
    near = np.array([i for i in range(12000) if abs(v_ref[i]) < 4.0])
    assert j not in near and j - 1 in near
    np.testing.assert_array_equal(p.near_v, v_ref[near])
    np.testing.assert_array_equal(p.near_u, uc[near])
    assert list(p.traces) == ["theta1", "z"]
    tt, vv, unit = p.traces["theta1"]
    np.testing.assert_array_equal(tt, t[::4])  # 12000 // 3000
    np.testing.assert_array_equal(vv, back.traces["theta1"][::4])
    assert unit == "V" and p.traces["z"][2] == ""
    np.testing.assert_array_equal(p.period_t, [1.0, 3.0, 5.0])
    np.testing.assert_array_equal(p.period_bump, [3.0, 2.0, 1.0])
    np.testing.assert_array_equal(p.train_bump, CURVE)
    revs = [r.t for r in rm.reversals]
    assert revs == pytest.approx([0.25 + k + lag for k in range(1, 12)], abs=1e-9)
    want = data.reversal_envelope(t, e, rm.reversals, opt)
    assert set(p.rev_env) == {"+", "-"}
    for d in "+-":
        for a, b in zip(p.rev_env[d], want[d], strict=True):
            np.testing.assert_array_equal(a, b)
    # the last 8 reversals' windows, keyed by the time to the microsecond
    assert list(p.windows) == [round(0.25 + k + 0.0005, 6) for k in range(4, 12)]
    for k, r_t in zip(range(4, 12), revs[3:], strict=True):
        wt, wr, wm = p.windows[round(0.25 + k + 0.0005, 6)]
        i0, i1 = 1000 * k - 100, 1000 * k + 501
        np.testing.assert_array_equal(wt, t[i0:i1] - r_t)
        np.testing.assert_array_equal(wr, v_ref[i0:i1])
        np.testing.assert_array_equal(wm, v_m[i0:i1])
    assert p.zoom_t is None


def replay_log(path, bumps, compensator, assumed, not_run, **kw):
    """A replay of rig log rig.h5 on the plant of p.toml (config["replay"], parent)."""
    cfg = base_config()
    cfg["replay"] = {"parent": {"source": "rig", "path": "cfg.h5"},
                     "params": {"path": "p.toml", "sha256": "cd"}, "assumed": assumed,
                     "not_run": not_run}
    return make_log(path, bumps, compensator=compensator, cfg=cfg,
                    attrs={"parent": json.dumps({"path": "rig.h5", "sha256": "ab"})}, **kw)


def test_build_report_field_by_field(tmp_path):
    """build_report with every argument given: the inputs (path, sha256 of the bytes) in
    the order given, the baseline sorted first, the factors and their intervals under
    the options given (a seeded bootstrap, 90 %), a perfect run (bump 0: no factor), the
    replays' lines once each, the runs not run that no log stands for, the thesis values
    of the labels present, and the report's own fields."""
    import hashlib

    from fcls_cli import __version__

    paths = [
        replay_log(tmp_path / "c.h5", GOOD, "coulomb", {"sensors.tacho_noise": 0},
                   {"lfffc": "other reason", "none": "x"}, true_factor=0.25),
        replay_log(tmp_path / "n.h5", BASE, "none", {"controller.K": 0.005},
                   {"lfffc": "no period", "fixed": "no model"}, true_factor=0.5),
        make_log(tmp_path / "p.h5", 0.0 * BASE, compensator="lugre1"),
    ]
    opt = MetricOptions(level=0.9, resamples=200, seed=5)
    th = data.HealthThresholds(saturation=0.2)
    rep = data.build_report(paths, baseline="none", options=opt, title="T", command="c x",
                            generated_utc="2026-05-06T07:08:09+00:00",
                            thesis={"coulomb": 4.5, "absent": 1.0}, thresholds=th)
    assert (rep.title, rep.command, rep.generated_utc) == ("T", "c x",
                                                          "2026-05-06T07:08:09+00:00")
    assert rep.version == __version__ and rep.options is opt and rep.thresholds is th
    assert rep.inputs == [(str(p), hashlib.sha256(p.read_bytes()).hexdigest())
                          for p in paths]
    assert rep.notes == [] and len(rep.scenarios) == 1
    sc = rep.scenarios[0]
    # every run judged by the thresholds given
    assert [[c.threshold for c in e.health if c.name == "saturation"]
            for e in sc.entries] == [[0.2]] * 3
    assert (sc.index, sc.baseline, sc.differs) == (1, "none", [])
    assert sc.key == data.scenario_key(logmod.read_log(paths[0]))
    assert [e.label for e in sc.entries] == ["none", "coulomb", "lugre1"]
    base, good, perfect = sc.entries
    # the runs in their sorted order (the baseline's first), each line once
    assert sc.replays == [
        "replay of rig log rig.h5 (sha256 ab) on the plant identified in p.toml (sha256 cd)",
        "not stated by the rig log, assumed: controller.K = 0.005",
        "not stated by the rig log, assumed: sensors ideal: tacho_noise"]
    assert sc.not_run == {"lfffc": "no period", "fixed": "no model"}  # "none" has a log
    # (the log's config has its keys sorted)
    assert sc.notes == ["fixed not run: no model", "lfffc not run: no period"]
    assert sc.thesis == {"coulomb": 4.5}
    assert sc.has_true and sc.zoom_reversal == pytest.approx(11.0)
    assert sc.window == {"pre": 0.1, "end_min": 0.5, "end_max": 0.5, "cut": 0, "n": 18}
    assert rep.window == sc.window
    b, g = evaluated_values(base.metrics), evaluated_values(good.metrics)
    assert b == pytest.approx(list(evaluated(BASE)), rel=1e-12)
    assert good.factor == np.median(b) / np.median(g)
    assert good.factor_ci == bootstrap_ratio_ci(b, g, 0.9, 200, 5)
    assert good.factor_ci != bootstrap_ratio_ci(b, g)  # the options' bootstrap, not the default
    bt = evaluated_values(base.metrics, "bump_true")
    gt = evaluated_values(good.metrics, "bump_true")
    assert good.factor_true == np.median(bt) / np.median(gt)
    assert good.factor_true_ci == bootstrap_ratio_ci(bt, gt, 0.9, 200, 5)
    for d in "+-":
        bd = evaluated_values(base.metrics, direction=d)
        gd = evaluated_values(good.metrics, direction=d)
        assert good.factor_dir[d] == (np.median(bd) / np.median(gd),
                                      *bootstrap_ratio_ci(bd, gd, 0.9, 200, 5))
    assert base.factor == 1.0 and base.factor_true == 1.0
    assert perfect.stat("bump") == 0.0 and perfect.factor is None
    assert perfect.factor_ci is None and perfect.factor_true is None
    assert perfect.factor_dir == {} and perfect.factor_marks == []
    assert [e.factor_marks for e in sc.entries] == [[], [], []]
    assert sc.ranking == [
        "lugre1 has the smallest median bump of the runs that passed the health checks, "
        "better than every other (the 90 % interval of the ratio of median bumps lies above "
        "1.05, the 5 % practical margin)"]


def test_build_report_notes_a_run_without_windows_and_the_default_time(tmp_path,
                                                                        monkeypatch):
    """A run too short for any reversal window: blank metrics (said), no factor; no run
    with a true velocity; the time is the clock's where none is given; a run with
    exactly FEW_REVERSALS evaluated reversals is not said to be coarse."""
    monkeypatch.setattr(logmod, "utc_now", lambda: "2030-01-01T00:00:00+00:00")
    rep = data.build_report([make_log(tmp_path / "none.h5", BASE[:10], duration=11.0),
                             make_log(tmp_path / "c.h5", GOOD[:1], compensator="coulomb",
                                      duration=1.05),
                             make_log(tmp_path / "l.h5", GOOD[:2], compensator="lugre1",
                                      duration=3.0)])
    assert rep.generated_utc == "2030-01-01T00:00:00+00:00"
    assert rep.title == "Reversal-bump comparison" and rep.command == ""
    assert rep.thresholds == data.HealthThresholds() and rep.options == MetricOptions()
    sc = rep.scenarios[0]
    base, short, one = sc.entries
    # reversals 6 .. 10 s: after the warm-up of the 12 s planned, windows inside the 11 s
    assert base.stat("bump", "n") == data.FEW_REVERSALS
    assert short.stat("bump") is None and short.metrics["reversals"] == []
    assert short.factor is None and short.factor_dir == {} and short.factor_true is None
    # 1 and 2 s, both in the warm-up: the last one is evaluated all the same
    assert one.stat("bump", "n") == 1
    assert one.factor == pytest.approx(base.stat("bump") / GOOD[1], rel=1e-12)
    assert base.factor == 1.0 and not sc.has_true
    assert sc.notes == [
        "fewer than 5 evaluated reversals (lugre1: 1): their intervals rest on so few values "
        "that they are coarse (each end is one of the few bumps); run longer to narrow them",
        "some runs have no complete reversal window: their metrics are blank"]
    assert sc.ranking and sc.thesis == {}
    assert sc.window == {"pre": 0.1, "end_min": 0.5, "end_max": 0.5, "cut": 0, "n": 6}


def test_a_flagged_baseline_note_in_full_and_marks_after_a_run_without_factors(tmp_path):
    """The flagged baseline's note lists every reason it failed, "; " between them; a run
    without any factor (no complete window) leaves the marks of the runs after it as
    they are; a scenario of one flagged run names no best run without saying so, one
    whose only healthy run has no evaluated reversal says so."""
    sat = make_log(tmp_path / "none.h5", BASE, u_scale=100.0)  # saturates, u_comp beyond
    rep = data.build_report([sat, make_log(tmp_path / "c.h5", GOOD[:1], compensator="coulomb",
                                           duration=1.05),
                             make_log(tmp_path / "l.h5", GOOD, compensator="lugre1")])
    sc = rep.scenarios[0]
    base, short, good = sc.entries
    assert len(base.flags) == 2 and sc.baseline_flags == base.flags
    assert sc.notes[0] == (f"the baseline run none is flagged ({base.flags[0]}; "
                           f"{base.flags[1]}): every factor compares with a run that is no "
                           "result and is marked [baseline flagged]")
    assert short.factor_marks == [] and good.factor_marks == ["baseline flagged"]
    assert base.factor_marks == ["flagged"]
    alone = data.build_report([sat]).scenarios[0]
    assert alone.ranking == [] and not any("no compensator is called best" in n
                                           for n in alone.notes)
    pair = data.build_report([sat, make_log(tmp_path / "c.h5", GOOD[:1],
                                            compensator="coulomb", duration=1.05)])
    assert ("every run is flagged or has no evaluated reversal: no compensator is called "
            "best") in pair.scenarios[0].notes
    # only the baseline healthy (the reviewer's S4): said too
    healthy = make_log(tmp_path / "h.h5", BASE)
    bad = make_log(tmp_path / "b.h5", GOOD, compensator="lugre1", u_scale=100.0)
    one = data.build_report([healthy, bad]).scenarios[0]
    assert one.ranking == [] and one.entries[1].flagged and not one.entries[0].flagged
    assert ("only none passed the health checks with evaluated reversals: no compensator is "
            "called best") in one.notes


def test_entry_from_log_with_the_options_and_thresholds_given(tmp_path):
    """entry_from_log judges the run by the options and thresholds given; counts the
    evaluated reversals whose window was cut at a corner (not the warm-up's); names an
    unknown compensator's family "?"; and a window that starts at the first sample
    (a reversal 0.1005 s after it, pre = 0.1 s) keeps that sample."""
    cfg = base_config(run__duration=8)
    log = rich_log(cfg, None, compensator="custom", lag=0.1005, duration=8.0)
    s = log.signals
    for k in (2, 5, 6):  # a jump of a_ref 0.3 s after these reversals: their windows cut
        s["a_ref"][s["t"] >= 0.25 + 0.1005 + k + 0.3] += 60.0
    path = tmp_path / "custom.h5"
    log.to_hdf5(path, created_utc="2026-01-01T00:00:00+00:00")
    opt = MetricOptions(post=0.4)
    th = data.HealthThresholds(trend=0.01)
    entry, _, _ = data.entry_from_log(path, opt, th)
    back = logmod.read_log(path)
    s = back.signals
    rm = run_metrics(s["t"], s["v_ref"], s["v_m"], opt, v_true=s["v"], a_ref=s["a_ref"],
                     duration=8.0)
    assert entry.metrics == rm.to_dict()
    # reversals at 0.3505 + k, k = 0 .. 7; the evaluated ones from 0.25 + 4 s: k = 4 .. 7
    assert [r.t for r in rm.reversals] == pytest.approx([0.3505 + k for k in range(8)],
                                                        abs=1e-9)
    assert [r.cut for r in rm.reversals] == [k in (2, 5, 6) for k in range(8)]
    assert (entry.cuts, entry.corners) == (2, 0)
    assert entry.health == data.log_health(back, opt, th)[0]
    assert entry.health != data.log_health(back, opt)[0]
    assert (entry.label, entry.compensator, entry.family) == ("custom", "custom", "?")
    first = entry.plot.windows[0.3505]  # 8 reversals: every one is a zoom candidate
    assert len(entry.plot.windows) == 8
    np.testing.assert_array_equal(first[0], s["t"][0:501] - rm.reversals[0].t)
    np.testing.assert_array_equal(first[1], s["v_ref"][0:501])


def test_log_health_period_from_the_reversals_and_the_controller_limits(tmp_path):
    """A log whose reference is no generator's (a replay of a log) takes the period
    from its reversals' spacing (2 s here); the controller's own limits (u_max = 3 V)
    and a config without [controller] (the defaults) are run_health's."""
    from fcls_cli.health import HealthThresholds, run_health

    cfg = base_config(controller__u_max=3.0)
    cfg["reference"] = {"name": "log", "path": "x.h5"}
    log = rich_log(cfg, None)
    health, rm, _ = data.log_health(log)
    s = log.signals
    times = [r.t for r in rm.reversals]
    period = 2.0 * float(np.median(np.diff(times)))
    assert period == pytest.approx(2.0, abs=1e-9)
    ev = [r for r in rm.reversals if not r.warmup]
    want = run_health(s, log.traces, cfg["controller"], 0.25 + 6.0, np.asarray(CURVE), [],
                      HealthThresholds(), period=period, disturbances=cfg["disturbances"],
                      duration=12.0, reversals=([r.t for r in ev], [r.bump for r in ev]))
    assert health == want
    assert "u_comp outside [-4.8, 3] V" in {c.name: c for c in health}["beyond_range"].text
    del cfg["controller"]
    bare = rich_log(cfg, None)
    assert data.log_health(bare)[0] == run_health(
        bare.signals, bare.traces, {}, 0.25 + 6.0, np.asarray(CURVE), [], HealthThresholds(),
        period=period, disturbances=cfg["disturbances"], duration=12.0,
        reversals=([r.t for r in ev], [r.bump for r in ev]))


def test_one_value_has_no_interval():
    """A median of one evaluated reversal (a run stopped in its warm-up, whose last
    reversal is evaluated) has no interval: resampling one value gives itself (the
    reviewer's lugre1-k20: "1.74 [1.74, 1.74]"); nor does a factor with such a side."""
    from fcls_cli.metrics import _stats

    opts = MetricOptions()
    one = _stats([1.74], opts)
    assert one["median"] == 1.74 and one["n"] == 1
    assert one["ci_lo"] is None and one["ci_hi"] is None
    two = _stats([1.0, 2.0], opts)
    assert two["ci_lo"] == 1.0 and two["ci_hi"] == 2.0  # the exact bootstrap's ends
    assert data._ratio_ci([1.0, 2.0], [1.74], opts) is None
    assert data._ratio_ci([1.74], [1.0, 2.0], opts) is None
    assert data._ratio_ci([2.0, 2.0], [1.0, 1.0], opts) == (2.0, 2.0)
