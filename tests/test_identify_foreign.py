"""``fcls identify`` on logs that fcls did not write (issue #11).

The logs come from ``tests.foreign``: its own integrator (checked against Radau in
``test_foreign.py``), its own experiments and controllers (a PI velocity loop, a position
PID acting directly on u, ramps released at a set travel), its own sensors (gain error,
offset, quantisation, encoder differences with delay), exported as CSV in raw units with
a mapping and imported with ``fcls import``. Tolerances are the measured error plus a
stated margin (the measured value is in each comment).
"""

import math
import tomllib

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.identify import pool, recognise, sensors
from fcls_cli.identify.pipeline import IdentifyResult, physical_filter
from fcls_cli.identify.steps import Estimate
from tests import foreign as F


def _import_set(tmp_path, rig, stated=True, runs=None, seed=0, joined=False):
    """Write a foreign set, import it (one log per file, or one log per experiment)."""
    recs = F.rig_set_for(tmp_path / "csv", rig, seed=seed, stated=stated,
                         runs_per_experiment=runs)
    logs = []
    by_exp = {}
    for csv, mp, label, _ in recs:
        by_exp.setdefault(label, []).append((csv, mp))
    for label, items in by_exp.items():
        if joined:  # several files as runs of one log (the mapping of the first)
            out = tmp_path / f"{label}.h5"
            r = CliRunner().invoke(main, ["import", *[str(c) for c, _ in items], "--mapping",
                                          str(items[0][1]), "-o", str(out)])
            assert r.exit_code == 0, r.output
            logs.append(str(out))
            continue
        for csv, mp in items:
            out = tmp_path / f"{csv.stem}.h5"
            r = CliRunner().invoke(main, ["import", str(csv), "--mapping", str(mp), "-o",
                                          str(out)])
            assert r.exit_code == 0, r.output
            logs.append(str(out))
    return logs


def _identify(tmp_path, logs, *extra):
    out = tmp_path / "p.toml"
    r = CliRunner().invoke(main, ["identify", *logs, "-o", str(out), *extra])
    assert r.exit_code == 0, r.output
    return tomllib.loads(out.read_text()), r.output


def _err(doc, key, truth):
    return doc["plant"][key] / truth - 1.0


# ------------------------------------------------------------------ stages, fast
def test_random_effects_against_the_formula():
    """DerSimonian-Laird by hand on three runs (independent arithmetic)."""
    v, s = [1.0, 1.2, 0.9], [0.05, 0.05, 0.1]
    w = [1 / x ** 2 for x in s]
    mw = sum(a * b for a, b in zip(w, v, strict=True)) / sum(w)
    q = sum(a * (b - mw) ** 2 for a, b in zip(w, v, strict=True))
    c = sum(w) - sum(a * a for a in w) / sum(w)
    tau2 = max(0.0, (q - 2) / c)
    ws = [1 / (x ** 2 + tau2) for x in s]
    mean = sum(a * b for a, b in zip(ws, v, strict=True)) / sum(ws)
    got, se, tau = pool.random_effects(v, s)
    assert got == pytest.approx(mean, rel=1e-12)
    assert se == pytest.approx(1 / math.sqrt(sum(ws)), rel=1e-12)
    assert tau == pytest.approx(math.sqrt(tau2), rel=1e-12)
    assert se > 0.05 / math.sqrt(3)  # the between-run spread is in it


def test_outlier_run_is_reported_not_averaged():
    runs = [pool.RunValue(f"r{i}", 1.0 + 0.01 * i, 0.01) for i in range(5)]
    runs.append(pool.RunValue("bad", 2.0, 0.01))
    p = pool.pool(runs)
    assert [o[0] for o in p.outliers] == ["bad"]
    assert p.value == pytest.approx(1.02, abs=0.01)
    assert p.holdout_z is not None and "held-out" in p.summary()


def test_sensor_inference_on_foreign_sensors():
    """Resolution, encoder differences with delay, tacho delay and noise, from signals."""
    rng = np.random.default_rng(3)
    t = np.arange(6000) * 1e-3
    x = 0.3 * np.sin(2 * np.pi * 0.7 * t) + 0.05 * np.sin(2 * np.pi * 3.1 * t)
    v = np.gradient(x, 1e-3)
    q = 1.32e-5
    s = F.Sensors(encoder_resolution=q, velocity_source="encoder_difference",
                  difference_samples=3, velocity_delay=2)
    counts, vm = F.sense(x, v, s, phase=0.3, count_offset=1234)
    xm = counts * q
    assert sensors.infer_resolution(xm) == pytest.approx(q, rel=1e-9)
    assert sensors.infer_difference(xm, vm, 1e-3, q) == (3, 2)
    s2 = F.Sensors(encoder_resolution=q, tacho_noise=0.05, velocity_delay=3)
    counts, vm = F.sense(x, v, s2, noise=rng.standard_normal(len(t)), phase=0.6)
    xm = counts * q
    ve = sensors.encoder_velocity(xm, 1e-3)
    assert sensors.infer_delay(vm, ve) == 3
    assert sensors.infer_noise(vm, ve, 3, q, 1e-3) == pytest.approx(0.05, rel=0.1)
    assert sensors.infer_difference(xm, vm, 1e-3, q) is None


def test_tacho_noise_not_inflated_by_gain_error_on_fast_sliding():
    """A tacho 1.5 % fast with an offset, on sliding up to 20 rad/s: its noise is what is
    left about a line, not about the encoder velocity (which the gain error alone puts
    0.3 rad/s off). Before: 0.105 for a true 0.03 on a foreign gross-sliding log
    (session-6 trial: 4.4 times); measured now 0.0304 (seed 4)."""
    rng = np.random.default_rng(4)
    t = np.arange(8000) * 1e-3
    v = 20.0 * np.sin(2 * np.pi * 0.25 * t) ** 3
    x = np.cumsum(v) * 1e-3
    q = 2e-5
    xm = np.round(x / q) * q
    vm = 1.015 * v + 0.02 + 0.03 * rng.standard_normal(len(t))
    ve = sensors.encoder_velocity(xm, 1e-3)
    assert sensors.infer_noise(vm, ve, 0, q, 1e-3) == pytest.approx(0.03, rel=0.1)


def test_fit_warnings_name_the_logs_the_plant_does_not_explain():
    from fcls_cli.identify.pipeline import POOR_FIT, fit_warnings

    fit = {"a.h5": {"nrmse_v": 0.2, "nrmse_x": 0.05, "experiment": "exp_torque"},
           "b.h5": {"nrmse_v": 0.4, "nrmse_x": 57.0, "experiment": "torque_ramps"},
           "c.h5": {"nrmse_v": "diverged", "nrmse_x": "diverged", "experiment": "presliding"},
           "d.h5": {"nrmse_v": POOR_FIT, "experiment": "cosine_position"},
           "e.h5": {"skipped": "J not identified"},
           "f.h5": {"nrmse_v": 5.6, "nrmse_x": 0.3, "experiment": "torque_ramps"},  # noise
           "g.h5": {"nrmse_v": 1.5, "nrmse_x": 0.3, "experiment": "exp_torque"},
           "h.h5": {"nrmse_v": 1.5, "experiment": "cosine_position"}}  # closed loop: v
    out = fit_warnings(fit)
    assert len(out) == 4, out
    assert "b.h5 (torque_ramps)" in out[0] and "nrmse_x 57" in out[0] and "nrmse_v" not in out[0]
    assert "c.h5" in out[1] and "nrmse_x diverged" in out[1] and "nrmse_v" not in out[1]
    assert "g.h5" in out[2] and "nrmse_v 1.5" in out[2] and "nrmse_x" not in out[2]
    assert "h.h5" in out[3] and "nrmse_v 1.5" in out[3]
    many = {f"r{i}.h5": {"nrmse_v": 9.0, "nrmse_x": 2.0 + i, "experiment": "presliding",
                         "stand_ins": "not identified, stood in: Fs = Fc"} for i in range(12)}
    (line,) = fit_warnings(many)  # twelve runs of one experiment: one line
    assert line.startswith("[fit] 12 presliding logs (r0.h5, ...)") and "2 to 13" in line
    assert "not [plant] as written" in line and "Fs = Fc" in line
    # ramps: the position after a breakaway is that sensitive (the true plant with its
    # friction 1.5 % off: NRMSE up to 8.2, held-out trial 18): warned from 50 only
    ramps = {f"r{i}.h5": {"nrmse_v": 9.0, "nrmse_x": v, "experiment": "torque_ramps"}
             for i, v in enumerate((1.5, 8.2, 26.0, 49.9))}
    assert fit_warnings(ramps) == []
    (line,) = fit_warnings({"r.h5": {"nrmse_x": 57.0, "experiment": "torque_ramps"}})
    assert "above 50 on ramps" in line


@pytest.mark.parametrize("plant, needle", [
    ({}, "give --assume vs=VALUE"),
    ({"vs": 0.01}, "give a presliding log or --assume sigma0=VALUE"),
])
def test_peak_caveat_names_what_is_missing(plant, needle):
    """Fs still the ramps' peak bound: the caveat says what the refinement lacked, and
    never asks for --assume vs when vs is known (session-6 trial, --assume vs)."""
    from fcls_cli.identify import steps
    from fcls_cli.identify.pipeline import peak_caveat

    r = IdentifyResult()
    r.estimates = {k: Estimate(k, 3e-3, 1e-5, "N m", "s", caveat=steps.FS_PEAK_CAVEAT)
                   for k in ("Fs", "Fs_pos")}
    r.assumed.update(plant)
    peak_caveat(r, have_sigma0=False)
    for k in ("Fs", "Fs_pos"):
        assert r.estimates[k].caveat.startswith(steps.FS_PEAK_BOUND)
        assert needle in r.estimates[k].caveat
        assert ("--assume vs" in r.estimates[k].caveat) == ("vs" not in plant)


def test_pooled_directions_say_how_they_were_decided():
    """A run's own "one value for both directions" is not quoted for the pool, whose
    paired comparison decides; the pooled source says it is the first run's detail."""
    from fcls_cli.identify.pipeline import Experiment, pool_runs
    from fcls_cli.identify.steps import StepResult

    results = []
    for i, level in enumerate((1.0, 1.02, 0.98, 1.01)):
        rows = [(0.0, 1.0, 3.3e-3 * level, 0.1), (1.0, -1.0, 3.0e-3 * level, 1.1)]
        est = {"Fs": Estimate("Fs", 3.15e-3 * level, 2e-4, "N m",
                              f"step 2: run{i} (torque_ramps), 2 ramps; one value for both "
                              "directions (v > 0: 0.0033, v < 0: 0.003 N m: a difference)")}
        e = Experiment("torque_ramps", f"run{i}", None, None, None, None, None, 1e-5)
        results.append((e, StepResult(2, "Fs", "ran", estimates=est,
                                      diagnostics={"ramps": rows, "band": 1e-4})))
    out = pool_runs(2, "Fs", results)
    assert "Fs_pos" in out.estimates and "Fs_neg" in out.estimates
    for k in ("Fs", "Fs_pos", "Fs_neg"):
        src = out.estimates[k].source
        assert "one value for both directions" not in src, src
        assert src.startswith("pooled over 4 runs") and "the first run's: step 2: run0" in src
    assert "compared run by run over 4 runs" in out.estimates["Fs_pos"].source


@pytest.mark.parametrize("experiment", F.EXPERIMENTS)
def test_experiments_recognised_from_signals(experiment):
    """Each foreign profile is taken as its role's experiment, from u, v and x_m alone."""
    run = F.rig_runs(F.RIG_LIKE, experiment, n_runs=1, seed=1)[0]
    v = np.gradient(run.x_m, 1e-3)
    from scipy.ndimage import uniform_filter1d

    name, why = recognise.recognise(run.u_logged, uniform_filter1d(v, 20), run.x_m, 1e-3,
                                    run.sensors.encoder_resolution)
    assert name == F.LABELS[experiment], why


def test_non_physical_values_are_not_written():
    r = IdentifyResult()
    r.estimates = {"J": Estimate("J", 1e-5, 1e-7, "kg m^2", "s"),
                   "Fc": Estimate("Fc", 2e-3, 1e-5, "N m", "s"),
                   "Fc_neg": Estimate("Fc_neg", -1e-4, 1e-5, "N m", "s"),
                   "Fs": Estimate("Fs", 1.5e-3, 1e-5, "N m", "s"),
                   "sigma1": Estimate("sigma1", -0.01, None, "N m s/rad", "s")}
    physical_filter(r)
    assert set(r.plant()) == {"J", "Fc"}
    assert set(r.not_identified) == {"Fc_neg", "Fs", "sigma1"}
    assert all("physical check" in r.not_identified[k] for k in r.not_identified)
    assert len(r.warnings) == 3


def test_fit_plant_stands_in_for_what_was_not_identified():
    from fcls_cli.identify.pipeline import fit_plant

    r = IdentifyResult()
    r.estimates = {k: Estimate(k, v, None, "", "s") for k, v in (
        ("Km", 0.2), ("J", 1e-5), ("Fc", 2e-3), ("Fc_pos", 1.9e-3), ("Fc_neg", 2.1e-3),
        ("sigma2", 1e-4), ("Fs", 2.5e-3))}
    p, said = fit_plant(r)
    assert p["Fs"] == p["Fc"] and p["Fs_pos"] == 1.9e-3 and p["Fs_neg"] == 2.1e-3
    assert p["sigma0"] == pytest.approx(2e-3 / 1e-5)
    assert p["sigma1"] == pytest.approx(2 * math.sqrt(200 * 1e-5) - 1e-4)
    assert "vs not identified" in said and "sigma0 = 200" in said and "damping rule" in said
    del r.estimates["J"]
    reason, said = fit_plant(r)
    assert isinstance(reason, str) and reason.startswith("J not identified") and said == ""


def test_step4_counts_on_the_encoder_grid():
    """5 counts of 2e-5 rad whose float span is 9.99999e-5 rad are 5 counts, not fewer."""
    from fcls_cli.identify import steps

    res = 2e-5
    t = np.arange(4000) * 1e-3
    counts = np.round(2.5 + 2.5 * np.sin(2 * np.pi * 0.5 * t))  # 0..5 counts
    x = counts * res + 0.0123  # an offset: the span comes out as 9.99999999999994e-05
    assert float(np.ptp(x)) < 5 * res  # the case: below 5 counts in floating point
    u = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    r = steps.step4(t, u, x, np.zeros_like(t), 0.2, 1e-5, res, Fs=4e-3)
    assert r.estimates["sigma0"].identified, r.estimates["sigma0"].reason


def quasi_static_presliding(sigma0, Fs, res, amplitude, periods=5, rate=1000.0, phase=0.37):
    """A torque triangle wave of growing amplitude on a LuGre stick held in presliding,
    its position through an encoder of ``res`` rad (``floor(x/res + phase)`` counts).

    Written here from the quasi-static presliding law alone (no simulator): with
    ``sigma0 z = F`` and ``dz/dx = 1 - sigma0 z sgn(dx)/Fs``, a change ``dF`` moves the
    stick by ``dx = dF / (sigma0 (1 - F sgn(dF)/Fs))``, integrated on a grid 50 x finer
    than the samples. Returns ``t, u (Km = 1), x_m``."""
    n = int(periods * rate) * 50
    s = np.arange(n) / (rate * 50)
    grow = np.linspace(0.2, 1.0, n)
    F = amplitude * Fs * grow * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * s))  # triangle
    dF = np.diff(F, prepend=F[0])
    dx = dF / (sigma0 * (1.0 - F * np.sign(dF) / Fs))
    x = np.cumsum(dx)
    t, u, xs = s[::50], F[::50], x[::50]
    return t, u, res * np.floor(xs / res + phase)


@pytest.mark.parametrize("res, counts", [(1.5e-5, 7), (1e-6, 115)])
def test_step4_sigma0_where_the_encoder_quantises_and_lags(res, counts):
    """Presliding of a few encoder counts (a held-out rig's: 7 to 8): the deflection from
    the encoder carries the quantisation and a lag of up to a count at each reversal.
    As the regressor (F fitted on z) that error attenuated sigma0 (here -13.8 % at 7
    counts); as the regressand (z on F) it does not. Measured: -1.6 % at 7 counts, +0.3 %
    at 115 (bound 2.5 %)."""
    from fcls_cli.identify import steps

    sigma0, Fs = 45.0, 2.9e-3
    t, u, x = quasi_static_presliding(sigma0, Fs, res, 0.75)
    assert abs(np.ptp(x) / res - counts) <= 1
    r = steps.step4(t, u, x, None, 1.0, 1e-5, res, Fs=Fs, rng=np.random.default_rng(3))
    est = r.estimates["sigma0"]
    assert est.value == pytest.approx(sigma0, rel=0.025)
    # the old way round, for the record: the attenuation this test guards against
    dxm = np.diff(x, prepend=x[0])
    z = np.cumsum(np.clip(1.0 - u * np.sign(dxm) / Fs, 0.0, None) * dxm)
    old = np.linalg.lstsq(np.column_stack([z, np.ones_like(z)]), u, rcond=None)[0][0]
    if counts < 10:
        assert old < 0.95 * sigma0


def test_km_missing_and_experiment_count_are_usage_errors(tmp_path):
    run = F.rig_runs(F.RIG_LIKE, "gross_sliding", n_runs=1, seed=2)[0]
    csv, mp = tmp_path / "g.csv", tmp_path / "g.toml"
    F.export(run, csv, mp, stated_sensors=True, nominal_km=None)
    text = mp.read_text().replace("Km =", "# Km =")
    mp.write_text(text)
    log = tmp_path / "g.h5"
    assert CliRunner().invoke(main, ["import", str(csv), "--mapping", str(mp), "-o",
                                     str(log)]).exit_code == 0
    r = CliRunner().invoke(main, ["identify", str(log), "-o", str(tmp_path / "p.toml")])
    assert r.exit_code == 2 and "--assume Km=" in r.output
    r = CliRunner().invoke(main, ["identify", str(log), str(log), "--experiment", "exp_torque",
                                  "--experiment", "torque_ramps", "--experiment", "presliding",
                                  "-o", str(tmp_path / "p.toml")])
    assert r.exit_code == 2 and "once per log" in r.output
    r = CliRunner().invoke(main, ["identify", str(log), "--experiment", "exp_torqe", "-o",
                                  str(tmp_path / "p.toml")])
    assert r.exit_code == 2 and "exp_torque" in r.output


# ------------------------------------------------------------------ the workflow
@pytest.mark.slow
def test_rig_like_stated_sensors(tmp_path):
    """Rig-like sensors stated in the mapping; 3 runs of each experiment, one log each.

    Measured (seed 0, session 10; ``python -m tests.foreign_accuracy RIG_LIKE``): J +0.1 %,
    Fc_pos +2.1 %, Fc_neg +2.1 %, sigma2 +0.1 %, sigma0 +0.9 %, vs +6.4 %, se 30 % with
    sigma1's spread (-0.4 % on 228b11f, before the joint search was skipped near scale 1; open-loop
    slips with the logged torque, each started on time by its run's friction level,
    timed, the runs' Stribeck rise fitted with vs), Fs_pos +0.5 %, Fs_neg +0.4 % (matched
    to each ramp run's first breakaway moment at that vs, the median over the runs; now
    +0.2 % / +0.2 %).
    The issue's bounds: J, Fc, sigma2, Fs per direction 5 %, vs 25 %, sigma0 20 %.
    """
    t = F.RIG_LIKE.truth
    logs = _import_set(tmp_path, F.RIG_LIKE)
    doc, out = _identify(tmp_path, logs)
    for key, tol in (("J", 0.02), ("Fc_pos", 0.05), ("Fc_neg", 0.05), ("sigma2", 0.02),
                     ("sigma0", 0.2), ("Fs_pos", 0.05), ("Fs_neg", 0.05),
                     ("vs", 0.08)):  # vs: measured +6.4 %, the bound 25 %
        assert abs(_err(doc, key, getattr(t, key))) < tol, (key, _err(doc, key, getattr(t, key)))
    assert "Fs" not in doc.get("caveats", {})  # matched, not the lower bound
    assert "open loop with the logged torque" in doc["source"]["vs"]
    assert "fitted with vs, the slips' own Fc at" in doc["source"]["vs"]
    assert "taken as exp_torque" in out  # no --experiment: recognised and said so
    assert "pooled over 3 runs" in doc["source"]["J"]
    assert "J" in doc["holdout"]
    assert sorted(doc["fit"]) == sorted(logs)  # [fit] for every log, whatever its controller
    # the set's sigma1 is the damping rule's: no damping probe is lower, the rule stands
    assert doc["source"]["sigma1"].startswith("damping rule"), doc["source"]["sigma1"]
    assert "sigma1 (the damping rule's, not identified) x/÷ 2" in doc["source"]["vs"]


@pytest.mark.slow
def test_rig_like_unstated_sensors(tmp_path):
    """No [sensors] in the mapping: inferred and printed. Measured (seed 0, session 10,
    ``--unstated``): J +0.1 %, Fs_pos +0.2 %, Fs_neg +0.2 %, vs +7.0 % (+5.7 % on
    228b11f)."""
    t = F.RIG_LIKE.truth
    doc, out = _identify(tmp_path, _import_set(tmp_path, F.RIG_LIKE, stated=False))
    assert abs(_err(doc, "J", t.J)) < 0.10
    for key, tol in (("Fs_pos", 0.05), ("Fs_neg", 0.05), ("vs", 0.12)):  # vs: +7.0 %
        assert abs(_err(doc, key, getattr(t, key))) < tol, (key, _err(doc, key, getattr(t, key)))
    assert "(inferred)" in out


def _independent_servo(recs):
    """Per-run estimates by an analysis that shares no code with fcls (numpy only).

    Gross sliding: ``Km sum(u) dt = J dv + sigma2 dx + Fc dt sgn(v)`` over windows of 50
    samples where the encoder's central-difference speed exceeds 0.5 rad/s, least
    squares per direction. Breakaway: per ramp the largest ``|Km u|`` before the
    release (the lab releases the ramp when the stick moves), mean per direction.
    """
    import tomllib as tl

    out = {k: [] for k in ("J", "sigma2", "Fc_pos", "Fc_neg", "Fs_pos", "Fs_neg")}
    for csv, mp, label, _ in recs:
        km = tl.loads(mp.read_text())["plant"]["Km"]
        s = F.read_back(csv, mp)
        dt = float(np.median(np.diff(s["t"])))
        x, u = s["x_m"], s["u"]
        if label == "exp_torque":
            v = np.gradient(x, dt)
            rows, ys = [], []
            for k0 in range(0, len(x) - 51, 50):
                k1 = k0 + 50
                if np.all(np.abs(v[k0:k1 + 1]) > 0.5) and len(set(np.sign(v[k0:k1 + 1]))) == 1:
                    d = np.sign(v[k0])
                    rows.append([v[k1] - v[k0], x[k1] - x[k0], dt * 50 * (d > 0),
                                 -dt * 50 * (d < 0)])
                    ys.append(km * dt * np.sum(u[k0:k1]))
            th = np.linalg.lstsq(np.array(rows), np.array(ys), rcond=None)[0]
            for k, val in zip(("J", "sigma2", "Fc_pos", "Fc_neg"), th, strict=True):
                out[k].append(float(val))
        elif label == "torque_ramps":
            on = np.abs(u) > 1e-9
            edges = np.flatnonzero(np.diff(on.astype(int)))
            pos, neg = [], []
            for a, b in zip(edges[::2] + 1, edges[1::2] + 1, strict=False):
                seg = km * u[a:b]
                (pos if np.mean(seg) > 0 else neg).append(float(np.max(np.abs(seg))))
            out["Fs_pos"].append(float(np.mean(pos)))
            out["Fs_neg"].append(float(np.mean(neg)))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.slow
def test_servo_values_plausible_and_covered(tmp_path):
    """A servo whose velocity is differenced encoder counts; 10 runs of each experiment,
    no low-velocity experiment (the issue's "real servo").

    Every value written is physically plausible, its uncertainty covers an independent
    per-run analysis of the same CSVs (the pooled value within 3 of its standard errors
    of the independent runs' mean, and the standard error not below that mean's own),
    and what the logs cannot determine (vs: no low-velocity log; sigma0: the presliding
    spans no count) is reported as not identified. Measured (seed 0): J -0.2 %, Fc
    +1.1 % both ways, sigma2 +0.0 %, Fs_pos -1.8 %, Fs_neg -1.5 % (a lower bound, said).
    """
    recs = F.rig_set_for(tmp_path / "csv", F.SERVO, seed=0)
    logs = []
    for csv, mp, _, _ in recs:
        o = tmp_path / f"{csv.stem}.h5"
        r = CliRunner().invoke(main, ["import", str(csv), "--mapping", str(mp), "-o", str(o)])
        assert r.exit_code == 0, r.output
        logs.append(str(o))
    doc, out = _identify(tmp_path, logs)
    plant, se = doc["plant"], doc["uncertainty"]
    assert plant["Fc_pos"] > 0 and plant["Fc_neg"] > 0 and plant["J"] > 0
    assert plant["Fs_pos"] >= plant["Fc_pos"] and plant["Fs_neg"] >= plant["Fc_neg"]
    assert "no low-velocity" in doc["not_identified"]["vs"]
    assert "sigma0" in doc["not_identified"] and "sigma1" in doc["not_identified"]
    assert "Fs" in doc["caveats"]  # without vs the ramps give a lower bound, said so
    assert sorted(doc["fit"]) == sorted(logs)  # [fit] for every log, with its stand-ins
    for path, f in doc["fit"].items():
        assert "vs not identified" in f["stand_ins"] and "sigma0" in f["stand_ins"], f
        if "gross_sliding" in path:
            assert f["nrmse_v"] < 0.1, (path, f)
    ind = _independent_servo(recs)
    for key, vals in ind.items():
        assert len(vals) == 10, key
        m, sem = float(np.mean(vals)), float(np.std(vals, ddof=1) / math.sqrt(len(vals)))
        assert abs(plant[key] - m) <= 3 * math.hypot(se[key], sem), (key, plant[key], m, se[key])
        assert se[key] >= 0.5 * sem, (key, se[key], sem)
    t = F.SERVO.truth
    for key, tol in (("J", 0.05), ("Fc_pos", 0.05), ("Fc_neg", 0.05), ("sigma2", 0.05),
                     ("Fs_pos", 0.05), ("Fs_neg", 0.05)):
        assert abs(_err(doc, key, getattr(t, key))) < tol, (key, _err(doc, key, getattr(t, key)))


@pytest.mark.slow
def test_assumed_vs_with_slipping_low_velocity_logs(tmp_path):
    """--assume vs with low-velocity logs that have no steady sliding (a stick that slips
    all the way): step 3 is skipped, not an error; Fs is matched at the assumed vs.
    Measured (seed 1): Fs_pos +1.4 %, Fs_neg +1.4 %."""
    t = F.RIG_LIKE.truth
    logs = _import_set(tmp_path, F.RIG_LIKE, seed=1)
    doc, out = _identify(tmp_path, logs, "--assume", f"vs={t.vs}")
    assert "step 3 skipped: vs assumed" in out
    for key in ("Fs_pos", "Fs_neg"):
        assert abs(_err(doc, key, getattr(t, key))) < 0.03, (key, _err(doc, key, getattr(t, key)))
    assert all("nrmse_x" in f for f in doc["fit"].values())


def test_ramps_of_a_joined_log_are_matched_in_every_run(tmp_path):
    """Ramp runs imported into one log (its runs' times run on: the second starts where
    the first ended) are matched by simulation in every run, not only the first.

    Before, step 2's matching indexed a run's samples by absolute time, so every run after
    the first failed ("no ramp's breakaway could be matched by simulation (left out)")
    and Fs came from the first run alone (found by the session-6 trial on logs from an
    independent simulator)."""
    t = F.RIG_LIKE.truth
    rig = F.RIG_LIKE._replace(experiments=("gross_sliding", "breakaway"))
    logs = _import_set(tmp_path, rig, joined=True)
    doc, out = _identify(tmp_path, logs, "--assume", f"vs={t.vs}", "--assume",
                         f"sigma0={t.sigma0}")
    assert "could be matched" not in out, out
    assert "pooled over 3 runs" in doc["source"]["Fs_pos"], doc["source"]["Fs_pos"]
    for key in ("Fs_pos", "Fs_neg"):  # measured: +0.46 %, +0.36 %
        assert abs(_err(doc, key, getattr(t, key))) < 0.05, (key, _err(doc, key, getattr(t, key)))


def test_the_same_log_twice_is_a_usage_error(tmp_path):
    """The same data given twice would be pooled as two independent runs (smaller
    standard errors); it is refused, exit 2, one line naming both files."""
    import shutil

    a = tmp_path / "a.h5"
    shutil.copy("sample_data/ident_exp_torque.h5", a)
    b = tmp_path / "b.h5"
    shutil.copy(a, b)
    r = CliRunner().invoke(main, ["identify", str(a), str(b), "-o", str(tmp_path / "p.toml")])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and "a.h5" in line and "b.h5" in line and "the same data" in line
    assert not (tmp_path / "p.toml").exists()


@pytest.mark.slow
def test_a_presliding_run_that_never_moved_with_sensors_unstated(tmp_path):
    """A servo's presliding within a count, sensors not stated: the run's resolution is
    the other logs' (said), sigma0 is reported as not resolvable with its bound, and the
    identification goes on (before: "the torque does not rise with the displacement",
    exit 1, for the whole identification; session-7 held-out sets P2 and P3)."""
    rig = F.SERVO._replace(experiments=("gross_sliding", "presliding"))
    logs = _import_set(tmp_path, rig, stated=False, runs=2, seed=3)
    doc, out = _identify(tmp_path, logs)
    assert "moved too little to show its resolution: 6.3e-05 rad/count" in out, out
    why = doc["not_identified"]["sigma0"]
    assert "did not move" in why and "sigma0 >=" in why and "first of 2 runs" in why, why
    assert abs(_err(doc, "J", F.SERVO.truth.J)) < 0.05


def test_a_delay_the_motion_cannot_tell_is_said_and_taken_from_the_other_logs():
    """On a log that hardly moves every tacho lag fits alike: its delay is "undetermined",
    not a finding of 0 (held-out trial 18: ramps "delay 0 (inferred)", gross sliding 1);
    a log with motion determines it."""
    from fcls_cli.identify import sensors

    rng = np.random.default_rng(5)
    t = np.arange(0.0, 4.0, 1e-3)
    v = 3.0 * np.sin(2 * np.pi * 0.7 * t)
    ve = v + 0.01 * rng.standard_normal(len(t))
    vm = np.r_[np.zeros(2), v[:-2]] + 0.01 * rng.standard_normal(len(t))  # 2 samples late
    d = sensors.infer_delay(vm, ve)
    assert d == 2 and sensors.delay_determined(vm, ve, d)
    still = 0.03 * rng.standard_normal(len(t))  # a stick at rest: the tacho is its noise
    still_enc = np.zeros(len(t))
    d0 = sensors.infer_delay(still, still_enc)
    assert d0 == 0 and not sensors.delay_determined(still, still_enc, d0)
