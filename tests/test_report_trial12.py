"""Issue 12, third review (the reviewer's trial on held-out scenarios, /tmp/trial12):
learning that diverges during the evaluation, a training stopped by the safeguard, the
saturation over the evaluated part, marked factors on the console, duplicate labels'
colours and the figures' smaller items."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli import log as logmod
from fcls_cli.cli import main
from fcls_cli.errors import DataError
from fcls_cli.health import HealthThresholds, bump_trend, run_health
from fcls_cli.loop import simulate
from fcls_cli.replay import _early_stop, compensate, parse_variant
from fcls_cli.report import make_report
from tests.conftest import make_config

STAMP = "2000-01-01T00:00:00+00:00"
DT = 1e-3
# the reviewer's S2: spreeuwers1999, turnaround 15/2/0.3, K = 0.2, heating drift +20 %
S2 = ("run.duration=40", "reference.v_max=15", "reference.margin=2", "reference.plateau=0.3",
      "disturbances.drift=heating", "disturbances.drift_amount=0.2",
      "sensors.tacho_noise=0.02", "controller.K=0.2")


@pytest.fixture(scope="module")
def s2(tmp_path_factory):
    """S2 replayed through lfffc at learning rates 0.5 and 1 (early-stopped in training)
    and fixed; and at 3 without early stopping (training stopped by the safeguard)."""
    d = tmp_path_factory.mktemp("s2")
    cfg = make_config(*S2, preset="spreeuwers1999", reference="turnaround")
    cfg["seed"] = 3
    simulate(cfg).to_hdf5(d / "s2.h5", created_utc=STAMP)
    out = compensate(d / "s2.h5", d / "rep", [parse_variant(s) for s in (
        "lr05=lfffc:learning_rate=0.5", "lr1=lfffc:learning_rate=1", "fixed")],
        train_periods=30)
    out += compensate(d / "s2.h5", d / "rep3", [parse_variant("lr3=lfffc:learning_rate=3")],
                      train_periods=30, early_stop=False)
    return d, {o.label: o for o in out}


# --- P1: divergence during the evaluation --------------------------------------------

def test_bump_trend_on_constructed_reversals():
    t = np.arange(20.0, 40.0, 0.8)
    steady = 0.5 + 0.05 * (-1.0) ** np.arange(len(t))  # the two directions alternate
    rising = np.linspace(0.9, 2.9, len(t))  # lr1's evaluated bumps
    assert abs(bump_trend(t, steady)[0]) < 0.05
    rel, rise, med = bump_trend(t, rising)
    assert rise == pytest.approx(2.0, rel=1e-6) and rel == pytest.approx(2.0 / 1.9, rel=1e-6)
    assert bump_trend(t[:5], rising[:5]) is None  # too few reversals to say
    sig = {"t": np.arange(0, 40, DT)}
    sig["v_ref"] = 10 * np.sin(sig["t"])
    sig["v_m"] = sig["v_ref"]
    adapting = {"theta1": np.full(len(sig["t"]), 2.0)}  # a compensator with an estimate
    checks = {c.name: c for c in run_health(sig, adapting, {}, 20.0, reversals=(t, rising))}
    assert checks["bump trend"].failed and "rises by 2 rad/s" in checks["bump trend"].text
    assert not any(c.failed for c in run_health(sig, adapting, {}, 20.0,
                                                reversals=(t, steady)))
    # a fixed compensator (no estimates, no training) is not judged: its bump follows the
    # plant and the reference (make demo's rig replay: fixed rises 65 %)
    assert "bump trend" not in {c.name for c in run_health(sig, {}, {}, 20.0,
                                                           reversals=(t, rising))}
    assert HealthThresholds().bump_trend == 0.4


def test_an_early_stopped_network_is_evaluated_without_learning(s2, tmp_path):
    """S2 lr05 and lr1 (reviewer's P1): early-stopped in training (their learning curves
    ended 1.35 and 5.2 x above the minimum). They used to go on learning in the evaluation
    from the kept weights and diverge there (flagged by the bump trend; a held-out lfffc
    on a triangle repeated its training's divergence, +54 % per period, under the trend's
    limit). An early-stopped network is now evaluated with its learning off: the kept
    weights are what is measured, and longer training cannot make the evaluation worse.

    Measured (session 16): factors 2.89 and 2.70, bump trends +9.4 % and +8.8 %, fixed 2.90;
    none is called better than another.
    """
    d, out = s2
    for label, periods in (("lr05", 18), ("lr1", 8)):
        stop = out[label].training["early_stop"]
        assert stop["periods"] == periods, (label, stop)
        log = logmod.read_log(d / "rep" / f"{label}.h5")
        assert json.loads(log.attrs["config"])["compensator"]["learning_rate"] == 0.0
    rep = make_report([d / "rep"], tmp_path / "r.html", json_path=tmp_path / "r.json")
    (sc,) = rep.scenarios
    by = {e.label: e for e in sc.entries}
    for label, factor in (("lr05", 2.89), ("lr1", 2.70)):
        trend = next(c for c in by[label].health if c.name == "bump trend")
        assert not trend.failed and trend.value < 0.2, (label, trend.text)  # measured 0.09
        assert not by[label].flagged and by[label].factor_marks == []
        assert by[label].factor == pytest.approx(factor, rel=0.05), label
    assert "indistinguishable from lr05, lr1" in sc.ranking[0], sc.ranking
    assert "not learning in the evaluation" in (tmp_path / "r.html").read_text()


def test_an_early_stop_to_the_untrained_network_is_not_run(s2):
    """lr3 with early stopping: its training stops at the safeguard in period 6 and its
    best period is the first, so the untrained network would be evaluated, without
    learning: nothing to evaluate, said (exit 1 when asked for by name)."""
    d, _ = s2
    with pytest.raises(DataError, match=r"lr3 cannot run: early stopping kept the untrained "
                                        r"network \(the training stopped at t = [0-9.]+ s "
                                        r"\(period 6: safeguard"):
        compensate(d / "s2.h5", d / "rep3es", [parse_variant("lr3=lfffc:learning_rate=3")],
                   train_periods=30)


# --- P2: a training stopped by the safeguard -------------------------------------------

def test_early_stop_may_fall_back_to_the_untrained_network():
    times = np.arange(1, 31) * 2.0 - 1.0  # period centres, period 2 s
    rising = np.linspace(0.5, 5.0, 30)  # worst from the first period on: untrained best
    assert _early_stop({"train_period_bump": rising, "train_period_t": times}, 2.0, 30)[0] == 0
    # a training stopped after 3 periods (too short to smooth): its raw minimum, or period
    # 0 where it completed none
    short = {"train_period_bump": np.array([0.4, 0.9, 3.0]), "train_period_t": times[:3]}
    assert _early_stop(short, 2.0, 30, stopped=True)[0] == 0
    assert _early_stop(short, 2.0, 30, stopped=False) is None
    assert _early_stop({}, 2.0, 30, stopped=True)[0] == 0


def test_a_training_stopped_by_the_safeguard_is_reported_and_flagged(s2, tmp_path):
    d, out = s2
    lr3 = out["lr3"].training  # --no-early-stop: it learns on after the stop
    assert lr3["stopped"]["reason"].startswith("safeguard") and lr3["stopped"]["period"] >= 1
    assert "early_stop" not in lr3
    rep = make_report([d / "rep3"], tmp_path / "r.html")
    by = {e.label: e for e in rep.scenarios[0].entries}
    stop = next(c for c in by["lr3"].health if c.name == "training stopped")
    assert stop.failed and f"(period {lr3['stopped']['period']} of 30)" in stop.text
    html = (tmp_path / "r.html").read_text()
    t = f"{lr3['stopped']['t']:.3f}"
    assert f"training of 30 periods stopped at t = {t} s" in html
    assert "trained 30 periods" not in html.split("lr3")[1].split("</tr>")[0]
    r = CliRunner().invoke(main, ["report", str(d / "rep3"), "-o", str(tmp_path / "c.html")])
    assert r.exit_code == 0, r.output
    assert f"training stopped at t = {t} s" in r.output


# --- P3: saturation over the evaluated part ----------------------------------------------

def test_saturation_is_judged_over_the_evaluated_part():
    """late/z48: 4.95 % of the run but 9.9 % of the evaluated half passed the check."""
    t = np.arange(0, 40, DT)
    v_ref = 10 * np.sin(t)
    sig = {"t": t, "v_ref": v_ref, "v_m": v_ref, "u": np.where(t > 38.0, 4.8, 0.0)}
    (sat,) = [c for c in run_health(sig, {}, {}, 20.0) if c.name == "saturation"]
    assert sat.value == pytest.approx(0.1, abs=1e-3) and sat.failed
    assert "10.0 % of the evaluated part (5.0 % of the whole run" in sat.text


# --- P4: marked factors on the console ---------------------------------------------------

def test_console_factors_carry_their_marks(tmp_path):
    """compensate and report print [flagged] after a flagged run's factor, and [baseline
    flagged] after every factor against a flagged baseline (the stick that never moved)."""
    cfg = make_config("run.duration=8", "controller.K=1e-4", "controller.anti_windup=0.001")
    simulate(cfg).to_hdf5(tmp_path / "still.h5", created_utc=STAMP)
    r = CliRunner().invoke(main, ["compensate", str(tmp_path / "still.h5"), "-o",
                                  str(tmp_path / "rep"), "--compensator", "fixed",
                                  "--compensator", "lugre4"])
    assert r.exit_code == 0, r.output
    lines = {ln.split()[0]: ln for ln in r.output.splitlines() if ln.strip()}
    assert "[baseline flagged]" in lines["fixed"] and "[flagged]" in lines["none"]
    r = CliRunner().invoke(main, ["report", str(tmp_path / "rep"), "-o",
                                  str(tmp_path / "r.html")])
    assert r.exit_code == 0, r.output
    fixed = next(ln for ln in r.output.splitlines() if "] fixed" in ln)
    assert "[baseline flagged]" in fixed


# --- P5: duplicate labels; the figures' smaller items --------------------------------

@pytest.fixture(scope="module")
def dup_logs(tmp_path_factory):
    """The same label three times (coulomb at three gains), none twice, and a run
    stopped by the safeguard (fixed at 50 x the plant's Fc, as the reviewer's
    coulomb-hi)."""
    d = tmp_path_factory.mktemp("dup")
    for sub, k in (("a", None), ("b", 0.003), ("c", 0.006)):
        (d / sub).mkdir()
        sets = ("run.duration=8",) + ((f"compensator.k={k}",) if k else ())
        simulate(make_config(*sets, compensator="coulomb")).to_hdf5(
            d / sub / "coulomb.h5", created_utc=STAMP)
    for sub in ("a", "b"):
        simulate(make_config("run.duration=8")).to_hdf5(d / sub / "none.h5",
                                                         created_utc=STAMP)
    simulate(make_config("run.duration=8", "compensator.Fc=0.05", compensator="fixed"),
             label="fixed-hi").to_hdf5(d / "a" / "fixed-hi.h5", created_utc=STAMP)
    return d


def test_duplicate_labels_get_their_own_colours_and_line_styles(dup_logs, tmp_path):
    from fcls_cli.report.data import COMPENSATOR_COLORS

    d = dup_logs
    rep = make_report([d / "a" / "none.h5", d / "a" / "coulomb.h5", d / "b" / "coulomb.h5",
                       d / "c" / "coulomb.h5", d / "b" / "none.h5"], tmp_path / "r.html")
    entries = rep.scenarios[0].entries
    coulomb = [e for e in entries if e.compensator == "coulomb"]
    nones = [e for e in entries if e.compensator == "none"]
    assert len({e.label for e in coulomb}) == 3  # the legend names each
    assert coulomb[0].color == COMPENSATOR_COLORS["coulomb"] and coulomb[0].linestyle == "-"
    assert len({e.color for e in entries}) == len(entries)  # no two runs share a colour
    assert len({str(e.linestyle) for e in coulomb}) == 3
    assert nones[0].color == COMPENSATOR_COLORS["none"] and nones[1].color != nones[0].color


def test_stopped_runs_are_named_under_the_factor_chart(dup_logs, monkeypatch):
    from fcls_cli.report import figures

    named = {}
    real = figures._note

    def spy(fig, runs, what="drawn in their own panels"):
        named.setdefault(what, []).extend(e.label for e in runs)
        return real(fig, runs, what)

    monkeypatch.setattr(figures, "_note", spy)
    rep = make_report([dup_logs / "a"], dup_logs / "stopped.html")
    by = {e.label: e for e in rep.scenarios[0].entries}
    assert by["fixed-hi"].diverged and by["fixed-hi"].factor is None
    assert "fixed-hi" in named["no factor drawn"]


def test_flagged_panel_titles_stay_inside_the_figure():
    import matplotlib.pyplot as plt

    from fcls_cli.health import Check
    from fcls_cli.report.data import RunEntry
    from fcls_cli.report.figures import _flag_title

    e = RunEntry("lugre4-zero", "lugre4", "adaptive", "x.h5", "", "", "", "", 0, 0.0, [],
                 None, {}, [], {})
    e.health = [Check("saturation", 1.0, 0.05, True, "actuator saturated 100 % of the "
                      "evaluated part " + "and a long reason " * 12)] * 3
    fig, ax = plt.subplots(figsize=(8, 2))
    _flag_title(ax, e)
    fig.canvas.draw()
    title = ax.get_title(loc="left")
    box = ax._left_title.get_window_extent()
    assert title.count("\n") == 2 and "see the health table" in title
    assert box.x0 >= 0 and box.x1 <= fig.bbox.x1
    plt.close(fig)


def test_figures_dir_is_created_as_a_planned_output(dup_logs, tmp_path):
    figs = tmp_path / "figs"
    r = CliRunner().invoke(main, ["report", str(dup_logs / "a"), "-o", str(tmp_path / "r.html"),
                                  "--figures", str(figs)])
    assert r.exit_code == 0, r.output
    assert (figs / "scenario1-zoom.png").is_file()
    # where the writing fails the directory it created is removed again
    from fcls_cli import outputs

    gone = tmp_path / "gone"
    with pytest.raises(RuntimeError), outputs.Transaction() as tx:
        tx.make_dir(gone)
        tx.stage_bytes(gone / "a.png", b"x")
        raise RuntimeError("the report failed")
    assert not gone.exists()


def test_bump_trend_allows_for_the_plants_stated_drift():
    """Under a stated drift the limit grows by the friction's own change over the same
    reversals (an adaptive compensator lags a drifting plant: `make thesis`'s rig-like
    lugre1 rises +44 % under its heating drift). A ramp of +30 % over 100 s, reversals
    from 20 to 39.2 s: the level goes 1.060 -> 1.118, +5.2 % of the last."""
    t = np.arange(20.0, 40.0, 0.8)
    bumps = np.linspace(0.35, 0.55, len(t))  # +44 % of the median
    sig = {"t": np.arange(0, 40, DT)}
    sig["v_ref"] = 10 * np.sin(sig["t"])
    sig["v_m"] = sig["v_ref"]
    adapting = {"theta1": np.full(len(sig["t"]), 2.0)}
    plain = {c.name: c for c in run_health(sig, adapting, {}, 20.0, reversals=(t, bumps))}
    assert plain["bump trend"].failed
    drift = {"drift": "ramp", "drift_amount": 0.3, "drift_tau": 100.0}
    checks = {c.name: c for c in run_health(sig, adapting, {}, 20.0, reversals=(t, bumps),
                                            disturbances=drift, duration=40.0)}
    trend = checks["bump trend"]
    lo, hi = 1 + 0.3 * t.min() / 100, 1 + 0.3 * t.max() / 100  # the ramp's levels
    assert trend.threshold == pytest.approx(0.4 + (hi - lo) / hi, rel=1e-9)
    assert not trend.failed and "for the plant's drift" in trend.text
