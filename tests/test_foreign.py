"""The foreign-log generator (``tests/foreign.py``): integrator, experiments, export.

``tests.foreign`` must not depend on fcls (it is the independent truth fcls's
identification is tested against); only the optional smoke check at the end imports
``fcls_cli``.
"""

import ast
import dataclasses
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.signal import lfilter

try:
    from tests import foreign as fg
except ModuleNotFoundError:  # plain `pytest`, not `python -m pytest`: put the repo root on
    # the path (one module name, ``tests.foreign``, also for numba's on-disk cache)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests import foreign as fg

RIG, SERVO = fg.RIG_LIKE, fg.SERVO


def radau_per_sample(truth, u, x0, v0, z0):
    """Reference: Radau (rtol 1e-9) restarted at every sample with u held."""
    T = truth

    def rhs(_t, y, uk):
        _, v, z = y
        fc, fs = (T.Fc_neg, T.Fs_neg) if v < 0 else (T.Fc_pos, T.Fs_pos)
        g = fc + (fs - fc) * math.exp(-((v / T.vs) ** 2))
        dz = v - T.sigma0 * abs(v) * z / g                    # LuGre bristle equation
        F = T.sigma0 * z + T.sigma1 * dz + T.sigma2 * v
        return [v, (T.Km * uk - F) / T.J, dz]

    y = np.array([x0, v0, z0], float)
    out = [y.copy()]
    for uk in u[:-1]:
        sol = solve_ivp(rhs, (0.0, fg.DT), y, method="Radau", rtol=1e-9,
                        atol=[1e-12, 1e-10, 1e-14], args=(float(uk),))
        y = sol.y[:, -1]
        out.append(y.copy())
    return np.array(out)


# ---------------------------------------------------------------- the integrator
def test_module_is_independent_of_fcls():
    tree = ast.parse(Path(fg.__file__).read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        assert not any(n.split(".")[0] == "fcls_cli" for n in names), names


@pytest.mark.parametrize("case", ["rig_stick_slip", "servo_presliding"])
def test_integrator_matches_radau(case):
    """Worst |v - v_radau| below 1 % of the velocity range over 200 samples (0.2 s).

    Measured (300 samples, default sub-steps): 1.2e-4 of the range for the stick-slip
    window, 4e-4 for SERVO's presliding.

    Also |x - x_radau| below 10 % of one encoder count and |z - z_radau| sigma0 below
    1 % of Fs. The stick-slip window (RIG_LIKE low-velocity run) contains three slips
    of up to 13 vs; a slip's onset is the hardest part (the error peaks there).
    """
    if case == "rig_stick_slip":
        rig = RIG
        run = fg.low_velocity(rig.truth, rig.sensors, np.random.default_rng(2))
        k0 = 1000
    else:
        rig = SERVO
        run = fg.presliding(rig.truth, rig.sensors, np.random.default_rng(3))
        k0 = 4000
    T, sl = rig.truth, slice(k0, k0 + 200)
    u = run.u[sl]
    ref = radau_per_sample(T, u, run.x[k0], run.v[k0], run.z[k0])
    x, v, z, _ = fg.simulate_open_loop(T, u, run.x[k0], run.v[k0], run.z[k0])
    vrange = np.ptp(ref[:, 1])
    assert vrange > 0
    if case == "rig_stick_slip":
        assert fg.stick_slip_events(ref[:, 1], 0.3 * T.vs, 3 * T.vs) >= 2
    assert np.max(np.abs(v - ref[:, 1])) < 0.01 * vrange
    assert np.max(np.abs(x - ref[:, 0])) < 0.1 * rig.sensors.encoder_resolution
    assert np.max(np.abs(z - ref[:, 2])) * T.sigma0 < 0.01 * T.Fs_max
    # the same trajectory as the closed-loop run produced
    assert np.max(np.abs(v - run.v[sl])) < 1e-9 * max(vrange, 1.0)


@settings(max_examples=30)
@given(levels=st.lists(st.floats(-20.0, 20.0), min_size=2, max_size=12),
       hold=st.integers(1, 40), servo=st.booleans(), nsub=st.sampled_from([1, 5, 20]))
def test_bristle_bound_on_random_torques(levels, hold, servo, nsub):
    """|z| <= max(Fs)/sigma0 for any torque history from rest (levels in units of Fs)."""
    T = (SERVO if servo else RIG).truth
    u = np.repeat(np.asarray(levels) * T.Fs_max / T.Km, hold)
    x, v, z, F = fg.simulate_open_loop(T, u, nsub=nsub)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(z))
    assert np.max(np.abs(z)) <= T.Fs_max / T.sigma0 * (1 + 1e-12)


@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
def test_the_bristle_clip_never_acts_in_the_experiments(rig):
    for exp in rig.experiments:
        run = fg.rig_runs(rig, exp, 1)[0]
        assert np.max(np.abs(run.z)) * run.truth.sigma0 < 0.999 * run.truth.Fs_max, exp


@pytest.mark.parametrize("v_over_vs", [-50.0, -3.0, -1.0, -0.3, 0.3, 1.0, 2.0, 10.0, 500.0])
def test_steady_state_is_the_stribeck_curve(v_over_vs):
    """Velocity held (a huge inertia), F settles on g(v) sgn(v) + sigma2 v."""
    T = dataclasses.replace(RIG.truth, J=1e3)
    v0 = v_over_vs * T.vs
    u = np.full(600, float(T.stribeck(v0)) / T.Km)
    _, v, _, F = fg.simulate_open_loop(T, u, v0=v0, nsub=20)
    assert abs(v[-1] - v0) < 1e-4 * abs(v0)             # held (the z transient moves it a bit)
    assert F[-1] == pytest.approx(float(T.stribeck(v[-1])), rel=1e-6)


@pytest.mark.parametrize("v_ref", [-20.0, -1.0, 0.05, 5.0])
def test_velocity_loop_steady_state_on_the_stribeck_curve(v_ref):
    """Closed loop at constant velocity (above the stick-slip range): F = F_ss(v) = Km u."""
    T = SERVO.truth
    run = fg.constant_velocity(T, v_ref)
    tail = slice(-200, None)
    assert np.allclose(run.v[tail], v_ref, rtol=1e-9)
    assert np.allclose(run.F[tail], T.stribeck(v_ref), rtol=1e-9)
    assert np.allclose(T.Km * run.u[tail], T.stribeck(v_ref), rtol=1e-6)


def test_a_12_s_log_is_fast():
    T = SERVO.truth
    u = 0.03 * np.sin(3.0 * np.arange(12000) * fg.DT)
    fg.simulate_open_loop(T, u[:10])                  # compiled / loaded from cache
    t0 = time.perf_counter()
    fg.simulate_open_loop(T, u)
    assert time.perf_counter() - t0 < 2.0             # about 0.3 s on one free core


# ---------------------------------------------------------------------- sensors
@pytest.mark.parametrize("sensors", [
    fg.Sensors(encoder_resolution=2e-5, tacho_gain_error=0.03, tacho_offset=0.02,
               tacho_noise=0.05, tacho_filter_tau=0.002, tacho_quantisation=0.01,
               velocity_delay=2),
    fg.Sensors(encoder_resolution=6.3e-5, velocity_source="encoder_difference",
               difference_samples=3, velocity_delay=2),
])
def test_in_loop_sensors_equal_the_after_simulation_ones(sensors):
    run = fg.gross_sliding(RIG.truth, sensors, np.random.default_rng(5),
                           levels=(1.0, 5.0))
    counts, v_m = fg.sense(run.x, run.v, sensors, run.extra["noise"],
                           run.extra["encoder_phase"], run.count_offset)
    assert np.array_equal(counts, run.counts)
    assert np.array_equal(v_m, run.v_m)
    q = sensors.encoder_resolution
    assert np.all(np.abs(run.x_m - run.x) <= q)
    if sensors.velocity_source == "encoder_difference":
        n, d = sensors.difference_samples, sensors.velocity_delay
        c = run.counts
        expect = (c[10 - d:-d] - c[10 - d - n:-d - n]) * q / (n * fg.DT)
        assert np.allclose(run.v_m[10:], expect, rtol=0, atol=1e-9)
    else:
        # y_k = y_{k-1} + alpha (v_k - y_{k-1}), y_0 = v_0; quantised (1 + e) y + b + std n
        alpha = -math.expm1(-fg.DT / sensors.tacho_filter_tau)
        y = lfilter([alpha], [1.0, alpha - 1.0], run.v, zi=[(1.0 - alpha) * run.v[0]])[0]
        pre = ((1 + sensors.tacho_gain_error) * y + sensors.tacho_offset
               + sensors.tacho_noise * run.extra["noise"])
        step = sensors.tacho_quantisation
        pre = step * np.floor(pre / step + 0.5)
        d = sensors.velocity_delay
        diff = np.abs(run.v_m[d:] - pre[:-d])
        assert np.mean(diff < 1e-9) > 0.999 and diff.max() <= step * (1 + 1e-9)


# ------------------------------------------------------------------ experiments
@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
def test_gross_sliding_reaches_high_velocity_both_ways(rig):
    T = rig.truth
    for run in fg.rig_runs(rig, "gross_sliding", 2):
        assert 3.0 <= run.t[-1] <= 12.0
        assert run.v.max() >= 10 * T.vs and -run.v.min() >= 10 * T.vs
        assert run.v.max() > 15.0 and run.v.min() < -15.0
        assert np.abs(run.v).max() < 25.0                       # no runaway
        assert np.abs(run.u_cmd).max() < T.u_max                # never saturated
        # a 0.5 rad/s plateau is tracked (both directions)
        for sign in (1, -1):
            m = np.flatnonzero(run.v_ref == sign * 0.5)[100:]
            assert np.median(sign * run.v[m]) == pytest.approx(0.5, rel=0.1)


@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
def test_breakaway_ramps_stick_then_move(rig):
    for run in fg.rig_runs(rig, "breakaway", 2):
        T, e = run.truth, run.extra
        assert len(e["start_k"]) == 6 and np.all(e["break_k"] > e["start_k"])
        assert set(e["direction"]) == {1.0, -1.0}
        ends = list(e["start_k"][1:]) + [len(run.t)]
        for i, (k0, kb, k1) in enumerate(zip(e["start_k"], e["break_k"], ends, strict=True)):
            d = e["direction"][i]
            Fs = T.Fs_pos if d > 0 else T.Fs_neg
            ramp = slice(k0, kb)
            moving = np.flatnonzero(np.abs(run.v[k0:k1]) > T.vs)
            # stuck: no motion above vs for the first 90 % of the ramp
            assert moving[0] >= 0.9 * (kb - k0)
            # then moving in the ramp's direction, and at rest again before the next ramp
            peak = run.v[k0:k1].max() if d > 0 else -run.v[k0:k1].min()
            assert peak > 3 * T.vs
            assert np.abs(run.v[k1 - 5:k1]).max() < 1e-6
            assert np.all(d * run.u[ramp] >= 0)
            # released near the static level (LuGre breaks loose before Fs when sigma0 is
            # small: RIG_LIKE's sigma0 = 40 releases at 0.9-0.96 Fs through a 30-count band)
            assert 0.88 * Fs < T.Km * abs(e["break_u"][i]) < 1.05 * Fs


@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
def test_presliding_stays_in_presliding(rig):
    for run in fg.rig_runs(rig, "presliding", 2):
        T = run.truth
        assert np.abs(T.Km * run.u).max() < T.Fs_min
        assert np.abs(T.Km * run.u).max() > 0.5 * T.Fs_min
        assert np.ptp(run.x) < 3 * T.Fs_max / T.sigma0
        assert np.abs(run.v).max() < T.vs


def test_presliding_span_in_counts():
    """RIG_LIKE's presliding spans several counts (sigma0 identifiable); SERVO's not."""
    rig_span = np.ptp(fg.rig_runs(RIG, "presliding", 1)[0].counts)
    servo_span = np.ptp(fg.rig_runs(SERVO, "presliding", 1)[0].counts)
    assert rig_span >= 6 and servo_span <= 1


def test_low_velocity_stick_slips():
    for run in fg.rig_runs(RIG, "low_velocity", 2):
        T = run.truth
        assert run.x_ref is not None and run.v_ref is not None
        assert np.allclose(np.gradient(run.x_ref, fg.DT)[5:-400], run.v_ref[5:-400],
                           atol=1e-4)
        assert fg.stick_slip_events(run.v, 0.3 * T.vs, 3 * T.vs) >= 20
        assert np.abs(run.v).max() < 30 * T.vs
        assert np.abs(run.x - run.x_ref).max() < 0.03
        assert np.mean(np.abs(run.v) < T.vs) > 0.2        # much of it near and below vs


def test_runs_vary_and_are_seeded():
    a = fg.make_runs(RIG.truth, "presliding", 3, seed=7, variation=0.05, sensors=RIG.sensors)
    b = fg.make_runs(RIG.truth, "presliding", 2, seed=7, variation=0.05, sensors=RIG.sensors)
    for ra, rb in zip(a, b, strict=False):
        assert np.array_equal(ra.counts, rb.counts) and np.array_equal(ra.v_m, rb.v_m)
        assert ra.truth == rb.truth
    factors = [r.extra["friction_factor"] for r in a]
    assert len(set(factors)) == 3 and all(0.8 < f < 1.2 for f in factors)
    assert len({r.count_offset for r in a}) == 3
    assert len({float(r.x[0]) for r in a}) == 3


# ----------------------------------------------------------------------- export
def _sets(tmp_path, name, seed, rig):
    return fg.rig_set(tmp_path / name, rig.truth, rig.sensors, runs_per_experiment=1,
                      seed=seed, experiments=("breakaway", "presliding"), raw=rig.raw,
                      variation=rig.variation, **rig.overrides)


@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
def test_rig_set_is_deterministic(tmp_path, rig):
    a, b, c = (_sets(tmp_path, n, s, rig) for n, s in (("a", 3), ("b", 3), ("c", 4)))
    assert [r[2:] for r in a] == [("torque_ramps", 0), ("presliding", 0)]
    for ra, rb, rc in zip(a, b, c, strict=True):
        for i in (0, 1):
            assert ra[i].read_bytes() == rb[i].read_bytes()
        assert ra[0].read_bytes() != rc[0].read_bytes()


@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
@pytest.mark.parametrize("experiment", ["low_velocity", "breakaway"])
def test_export_round_trip(tmp_path, rig, experiment):
    run = fg.make_runs(rig.truth, experiment, 1, seed=1, sensors=rig.sensors)[0]
    written = fg.export(run, tmp_path / "r.csv", tmp_path / "r.toml", raw=rig.raw)
    back = fg.read_back(tmp_path / "r.csv", tmp_path / "r.toml")
    expect = {"t": run.t, "x_m": run.x_m, "v_m": run.v_m, "u": run.u_logged}
    if run.v_ref is not None:
        expect |= {"v_ref": run.v_ref, "x_ref": run.x_ref}
    assert set(back) == set(expect) == set(written)
    for sig, val in expect.items():
        scale = max(np.abs(val).max(), 1e-300)
        assert np.allclose(back[sig], val, rtol=1e-12, atol=1e-12 * scale), sig
    doc = tomllib.loads((tmp_path / "r.toml").read_text())
    assert doc["import"]["rate_hz"] == 1000.0
    assert doc["plant"]["Km"] == rig.truth.Km
    s = doc["sensors"]
    assert s["encoder_resolution"] == rig.sensors.encoder_resolution
    assert s["velocity_source"] == rig.sensors.velocity_source
    assert s["velocity_delay"] == rig.sensors.velocity_delay
    if rig.sensors.velocity_source == "tacho":
        assert {"tacho_noise", "tacho_filter_tau", "tacho_quantisation"} <= set(s)
    else:
        assert s["difference_samples"] == rig.sensors.difference_samples
    ctrl = doc["controller"]
    assert ctrl["u_max"] == rig.truth.u_max and ctrl["u_min"] == -rig.truth.u_max
    assert ctrl["delay"] is False
    # the raw columns look raw: integer counts, time in integer ms / us
    header = (tmp_path / "r.csv").read_text().splitlines()[:2]
    assert header[0].split(rig.raw.delimiter)[0] == rig.raw.time_column
    assert header[1].split(rig.raw.delimiter)[1].lstrip("-").isdigit()
    fg.export(run, tmp_path / "n.csv", tmp_path / "n.toml", raw=rig.raw, stated_sensors=False)
    doc = tomllib.loads((tmp_path / "n.toml").read_text())
    assert "sensors" not in doc and doc["plant"]["Km"] == rig.truth.Km


def test_presliding_has_no_controller_table(tmp_path):
    run = fg.make_runs(RIG.truth, "presliding", 1, seed=1, sensors=RIG.sensors)[0]
    fg.export(run, tmp_path / "p.csv", tmp_path / "p.toml")
    doc = tomllib.loads((tmp_path / "p.toml").read_text())
    assert "controller" not in doc and "v_ref" not in doc["columns"]


def test_gross_sliding_states_fcls_pi(tmp_path):
    run = fg.make_runs(RIG.truth, "gross_sliding", 1, seed=1, sensors=RIG.sensors,
                       levels=(1.0,))[0]
    fg.export(run, tmp_path / "g.csv", tmp_path / "g.toml")
    ctrl = tomllib.loads((tmp_path / "g.toml").read_text())["controller"]
    assert ctrl["K"] == run.controller["K"]
    assert ctrl["tau_I"] == pytest.approx(run.controller["K"] / run.controller["Ki"])
    assert ctrl["anti_windup"] == 0.5


@pytest.mark.parametrize("rig", [RIG, SERVO], ids=["rig_like", "servo"])
@pytest.mark.parametrize("stated", [True, False])
def test_fcls_import_reads_the_export(tmp_path, rig, stated):
    """Smoke check: fcls's importer accepts every mapping and gives back the SI signals."""
    importers = pytest.importorskip("fcls_cli.importers")
    recs = fg.rig_set(tmp_path, rig.truth, rig.sensors, runs_per_experiment=1, seed=2,
                      stated=stated, experiments=rig.experiments, raw=rig.raw,
                      gross_sliding={"levels": (1.0,)}, low_velocity={"period": 2.0})
    for csv_path, map_path, label, _ in recs:
        back = fg.read_back(csv_path, map_path)
        log = importers.import_file(csv_path, csv_path.with_suffix(".h5"), mapping=map_path,
                                    experiment=label)
        sig = log.signals
        for name in ("x_m", "v_m", "u"):
            scale = np.abs(back[name]).max()
            assert np.allclose(sig[name], back[name], rtol=1e-12, atol=1e-12 * scale), name
        assert float(log.attrs["sample_rate_hz"]) == pytest.approx(1000.0)


def test_logged_u_options_and_actuation_delay():
    T = dataclasses.replace(SERVO.truth, act_delay=1)
    runs = {k: fg.presliding(T, dataclasses.replace(SERVO.sensors, u_log=k),
                             np.random.default_rng(0), duration=0.5)
            for k in ("applied", "saturated", "commanded")}
    a, s = runs["applied"], runs["saturated"]
    assert np.array_equal(a.u_logged[1:], s.u_logged[:-1]) and a.u_logged[0] == 0.0
    assert np.array_equal(runs["commanded"].u_logged, s.u_cmd)
