"""The velocity-measurement keys: tacho_quantisation, velocity_source, difference_samples,
velocity_delay (issue #11). The logged v_m is checked against an independent numpy
computation from the logged true state (x, v) or encoder reading (x_m), and the PI is
checked to feed back exactly the logged v_m."""

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli import loop as L
from fcls_cli.cli import main
from fcls_cli.loop import simulate, tacho_noise
from tests.conftest import make_config

DT = 1e-3
ENC = "sensors.encoder_resolution=1e-4"


def quantise(v, q):
    return q * np.floor(v / q + 0.5) if q > 0 else v


def encoder_difference(xm, n):
    k = np.arange(len(xm))
    j = np.minimum(k, n)
    return (xm - xm[k - j]) / (np.maximum(j, 1) * DT)  # 0 at k = 0 (xm[k] - xm[k])


def delayed(v, d):
    return v if d == 0 else np.concatenate([np.full(d, v[0]), v[:-d]])[:len(v)]


def run(*sets, duration=1.5, chunk=200_000, **kw):
    cfg = make_config(f"run.duration={duration}", *sets, **kw)
    res = simulate(cfg, chunk=chunk)
    assert not res.events, res.events
    return cfg, res.signals


def pi_feedback(cfg, s):
    """u_fb recomputed from the logged v_m (velocity mode, as the kernel's PI)."""
    c = cfg["controller"]
    K, aw = c["K"], c["anti_windup"]
    ki = K * DT / c["tau_I"]
    e = s["v_ref"] - s["v_m"]
    ufb = np.empty_like(e)
    integ = 0.0
    for k in range(len(e)):
        ufb[k] = K * e[k] + integ
        integ = min(max(c["tame_I"] * integ + ki * e[k], -aw), aw)
    return ufb


# Summary numbers of the default scenario (2 s, and the rig-like sensors with comp_rate 3
# and lugre1), computed with fcls_cli/loop.py as it was before these keys existed
# (git c675296): (sum, sum of squares, last value) of each signal.
BEFORE = {
    "default": ((), {}, {
        "v_m": (28268.818400864096, 475211.2021066124, 18.20510404727305),
        "x_m": (21716.81886774819, 394475.07106206997, 28.259759159789862),
        "u": (41.78704042706903, 0.9006853365776775, 0.022462710275113526),
    }),
    "rig": (("sensors.encoder_resolution=1.32e-5", "sensors.tacho_noise=0.05",
             "sensors.tacho_filter_tau=0.002", "sensors.tacho_gain=1.02",
             "sensors.tacho_offset=0.01", "controller.comp_rate=3"), {"compensator": "lugre1"}, {
        "v_m": (28314.74553309936, 475610.3189623394, 18.14719263789655),
        "x_m": (21404.4075696, 381948.91885984736, 27.766490400000002),
        "u": (41.803850569142014, 0.8919286582239834, 0.022434135541777474),
    }),
}
EXPLICIT_DEFAULTS = ("sensors.tacho_quantisation=0", "sensors.velocity_source=tacho",
                     "sensors.difference_samples=1", "sensors.velocity_delay=0")


@pytest.mark.parametrize("name", list(BEFORE))
def test_defaults_unchanged(name):
    sets, kw, expect = BEFORE[name]
    sets = ("plant.substep_tol=0", *sets)  # the fixed sub-steps of c675296's integrator
    _, s = run(*sets, duration=2, **kw)
    for key, (total, square, last) in expect.items():
        a = s[key]
        np.testing.assert_allclose([np.sum(a), np.sum(a * a), a[-1]], [total, square, last],
                                   rtol=1e-12, err_msg=key)
    _, s2 = run(*sets, *EXPLICIT_DEFAULTS, duration=2, **kw)
    for key in s:
        assert np.array_equal(s[key], s2[key]), key


@pytest.mark.parametrize("q", [0.05, 0.5])
def test_tacho_quantisation(q):
    cfg, s = run(f"sensors.tacho_quantisation={q}", "sensors.tacho_gain=1.1",
                 "sensors.tacho_offset=0.02")
    np.testing.assert_array_equal(s["v_m"], quantise(1.1 * s["v"] + 0.02, q))
    assert len(np.unique(s["v_m"])) > 20 and not np.allclose(s["v_m"], 1.1 * s["v"] + 0.02)
    np.testing.assert_allclose(s["u_fb"], pi_feedback(cfg, s), rtol=0, atol=1e-15)


def test_tacho_quantisation_after_noise_and_filter():
    tau, q = 0.003, 0.1
    cfg, s = run("sensors.tacho_noise=0.05", f"sensors.tacho_filter_tau={tau}",
                 f"sensors.tacho_quantisation={q}", "sensors.velocity_delay=2")
    vraw = s["v"] + tacho_noise(cfg, len(s["v"]))
    vf = np.empty_like(vraw)
    vf[0] = vraw[0]
    a = 1.0 - np.exp(-DT / tau)
    for k in range(1, len(vraw)):
        vf[k] = vf[k - 1] + a * (vraw[k] - vf[k - 1])
    np.testing.assert_allclose(s["v_m"], delayed(quantise(vf, q), 2), rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 4])
def test_encoder_difference(n):
    # the tacho's gain, offset, noise and filter do not apply to the encoder difference
    cfg, s = run(ENC, "sensors.velocity_source=encoder_difference",
                 f"sensors.difference_samples={n}", "sensors.tacho_gain=3",
                 "sensors.tacho_offset=1", "sensors.tacho_noise=0.5",
                 "sensors.tacho_filter_tau=0.01")
    assert np.array_equal(s["x_m"], 1e-4 * np.floor(s["x"] / 1e-4 + 0.5))
    assert s["v_m"][0] == 0.0 and np.ptp(s["v_m"]) > 10.0
    np.testing.assert_array_equal(s["v_m"], encoder_difference(s["x_m"], n))
    np.testing.assert_allclose(s["u_fb"], pi_feedback(cfg, s), rtol=0, atol=1e-15)


@pytest.mark.parametrize("d", [0, 1, 3])
def test_velocity_delay(d):
    cfg, s = run(f"sensors.velocity_delay={d}")
    np.testing.assert_array_equal(s["v_m"], delayed(s["v"], d))
    assert (d == 0) == np.array_equal(s["v_m"], s["v"])
    np.testing.assert_allclose(s["u_fb"], pi_feedback(cfg, s), rtol=0, atol=1e-15)


@pytest.mark.parametrize("n,d,q", [(1, 1, 0.0), (4, 3, 0.0), (4, 3, 0.2), (7, 0, 0.2)])
def test_combinations_closed_loop(n, d, q):
    cfg, s = run(ENC, "sensors.velocity_source=encoder_difference",
                 f"sensors.difference_samples={n}", f"sensors.velocity_delay={d}",
                 f"sensors.tacho_quantisation={q}")
    want = delayed(quantise(encoder_difference(s["x_m"], n), q), d)
    np.testing.assert_array_equal(s["v_m"], want)
    np.testing.assert_allclose(s["u_fb"], pi_feedback(cfg, s), rtol=0, atol=1e-15)


def test_open_loop_and_position_loop():
    _, s = run(ENC, "sensors.velocity_source=encoder_difference", "sensors.difference_samples=4",
               "sensors.velocity_delay=2", "sensors.tacho_quantisation=0.01", duration=3,
               reference="exp_torque")
    assert np.ptp(s["x"]) > 0.01  # it moves
    want = delayed(quantise(encoder_difference(s["x_m"], 4), 0.01), 2)
    np.testing.assert_array_equal(s["v_m"], want)
    cfg, s = run("sensors.velocity_delay=3", reference="cosine_position")
    np.testing.assert_array_equal(s["v_m"], delayed(s["v"], 3))
    c = cfg["controller"]
    e = s["v_ref"] + c["Kx"] * (s["x_ref"] - s["x_m"]) - s["v_m"]
    integ = s["u_fb"] - c["K"] * e  # the I implied by the logged u_fb and v_m
    ki = c["K"] * DT / c["tau_I"]
    np.testing.assert_allclose(integ[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(integ[1:], np.clip(integ[:-1] + ki * e[:-1], -c["anti_windup"],
                                                  c["anti_windup"]), rtol=0, atol=1e-14)


def test_delay_changes_the_loop():
    _, s0 = run()
    _, s3 = run("sensors.velocity_delay=3")
    assert not np.array_equal(s0["v"], s3["v"])  # the PI reacts to the delayed v_m


def test_comp_rate_buffers_advance_once_per_sample():
    sets = (ENC, "sensors.velocity_source=encoder_difference", "sensors.difference_samples=4",
            "sensors.velocity_delay=3", "sensors.tacho_quantisation=0.05",
            "controller.comp_rate=3")
    _, s = run(*sets, compensator="lugre1")
    np.testing.assert_array_equal(
        s["v_m"], delayed(quantise(encoder_difference(s["x_m"], 4), 0.05), 3))
    _, s = run("sensors.velocity_delay=2", "controller.comp_rate=4", compensator="coulomb")
    np.testing.assert_array_equal(s["v_m"], delayed(s["v"], 2))


@pytest.mark.parametrize("sets", [
    (ENC, "sensors.velocity_source=encoder_difference", "sensors.difference_samples=4",
     "sensors.velocity_delay=3", "sensors.tacho_quantisation=0.05"),
    ("sensors.velocity_delay=5", "sensors.tacho_filter_tau=0.002", "sensors.tacho_noise=0.02",
     "controller.comp_rate=3"),
])
def test_chunk_boundaries(sets):
    _, whole = run(*sets, duration=1.0)
    for chunk in (1, 2, 7):
        _, parts = run(*sets, duration=1.0, chunk=chunk)
        for key in whole:
            assert np.array_equal(whole[key], parts[key]), (chunk, key)


def test_loop_state_fits_every_sensor_setting():
    # np.zeros(N_LOOPSTATE) (as fcls_cli/identify/shooting.py makes it) holds the largest
    # buffers; a shorter vector is refused rather than overrun
    assert L.new_loop_state().shape == (L.N_LOOPSTATE,)
    assert L.N_LOOPSTATE >= L.B_VM + 1000 and L.B_VM >= L.B_XM + 1000
    cfg = make_config("run.duration=0.01")
    sens_p = L.pack_sensors(cfg["sensors"], DT)
    assert sens_p.shape == (L.N_SENS,)
    old = {k: v for k, v in cfg["sensors"].items()
           if k in ("encoder_resolution", "tacho_gain", "tacho_offset", "tacho_noise",
                    "tacho_filter_tau")}
    assert np.array_equal(L.pack_sensors(old, DT), sens_p)  # an older config: defaults
    n = 10
    args = (L.pack_plant(cfg), L.pack_controller(cfg["controller"], DT, "velocity"), sens_p,
            np.array([0.0, np.inf, np.inf]), np.zeros((3, n)), np.zeros(n), np.zeros(0),
            L.builtin_load, L.pack_load(cfg["disturbances"]))
    comp = L.COMPENSATORS["none"](cfg["compensator"], cfg["plant"], DT, None)
    comp_p, comp_s = comp.pack()
    with pytest.raises(ValueError, match="too short"):
        L.run_loop(0, n, *args, comp.kernel, comp_p, comp_s, np.zeros((0, n)),
                   np.zeros((len(L.SIGNALS), n)), np.zeros(6), np.zeros(3))


def test_keys_lists_the_new_keys():
    r = CliRunner().invoke(main, ["keys"], catch_exceptions=False)
    assert r.exit_code == 0
    for key in ("tacho_quantisation", "velocity_source", "difference_samples",
                "velocity_delay", "encoder_difference"):
        assert key in r.output, key


@pytest.mark.parametrize("assignment,message", [
    ("sensors.velocity_source=foo", "is not one of tacho, encoder_difference"),
    ("sensors.difference_samples=0", "must be >= 1"),
    ("sensors.difference_samples=1001", "must be <= 1000"),
    ("sensors.difference_samples=2.5", "is not a valid int"),
    ("sensors.velocity_delay=-1", "must be >= 0"),
    ("sensors.velocity_delay=1001", "must be <= 1000"),
    ("sensors.tacho_quantisation=-0.1", "must be >= 0"),
])
def test_bad_values_are_usage_errors(tmp_path, assignment, message):
    out = tmp_path / "x.h5"
    r = CliRunner().invoke(main, ["simulate", "--duration", "0.1", "--set", assignment,
                                  "-o", str(out)])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not out.exists()
