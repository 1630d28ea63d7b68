"""Every compensator against the thesis's simulation results (results.md), seeded.

Scenario unless stated: fcls2001, sine A = 20 rad/s, w = 1 rad/s, PI of Appendix A.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fcls_cli.compensators import COMPENSATORS
from fcls_cli.compensators.adaptive import lugre_model_step
from fcls_cli.loop import simulate
from fcls_cli.metrics import run_metrics
from fcls_cli.model import friction
from tests.conftest import make_config


def run(name, *sets, preset="fcls2001", duration=40.0, reference=None):
    cfg = make_config(f"run.duration={duration}", *sets, preset=preset, compensator=name,
                      reference=reference)
    r = simulate(cfg)
    s = r.signals
    return r, run_metrics(s["t"], s["v_ref"], s["v_m"], period=None)


def bump(rm):
    return rm.summary["bump"]["median"]


@pytest.fixture(scope="module")
def baseline():
    return bump(run("none")[1])


@pytest.fixture(scope="module")
def spreeuwers_baseline():
    return bump(run("none", preset="spreeuwers1999", duration=20.0)[1])


def test_coulomb_relay_converges_from_every_initial_value():
    # results.md: a_hat converges from several initial values to about 0.018 V
    finals = []
    for a0 in (0.0, 0.007, 0.014, 0.021):
        r, _ = run("coulomb", f"compensator.a_init={a0}")
        finals.append(r.traces["a_hat"][-1])
    finals = np.array(finals)
    assert np.ptp(finals) < 1e-9 * finals.mean()  # one value (measured spread 5e-13)
    assert finals.mean() == pytest.approx(0.018, rel=0.15)  # thesis
    assert finals.mean() == pytest.approx(0.019939, rel=0.01)  # measured, margin 1 %


def test_coulomb_relay_overcompensates(baseline):
    r, rm = run("coulomb")
    # the bump becomes an overcompensated bump of about the same size (Figure 3-7)
    assert rm.summary["bump_signed"]["median"] < 0
    # measured: signed median -1.03 rad/s, bump / baseline 0.82; bound 0.82 -+ 5 %
    # (was 0.5 to 1.2)
    assert bump(rm) / baseline == pytest.approx(0.82, rel=0.05)


def test_coulomb_limited_update(baseline):
    r, rm = run("coulomb", "compensator.margin=4", "compensator.tanh_gain=1000")
    a_hat = r.traces["a_hat"][-1]
    assert a_hat == pytest.approx(0.0137, rel=0.10)  # thesis: 0.0137 V (2.192e-3 N m)
    assert a_hat == pytest.approx(0.013589, rel=0.01)  # measured 0.013589 V, margin 1 %
    # thesis: factor 6; measured 8.19, bound measured - 10 % (was >= 5.0)
    assert baseline / bump(rm) >= 7.4


def test_tanh_gain_sweep_goes_from_sticking_to_overcompensation():
    signed = []
    for gain in (1, 3, 10, 100, 1000):
        _, rm = run("coulomb", "compensator.margin=4", f"compensator.tanh_gain={gain}")
        signed.append(rm.summary["bump_signed"]["median"])
    assert signed[0] > 0 and signed[-1] < 0  # lagging (stuck) -> leading (swung away)
    changes = np.count_nonzero(np.diff(np.sign(signed)))
    assert changes == 1  # one transition, as the thesis found by hand


def test_lugre1_exact_removes_the_bump(baseline):
    r, rm = run("lugre1")
    assert not r.events
    assert baseline / bump(rm) >= 38.0  # measured 42.7, bound - 10 % (was >= 20)


def test_lugre1_naive_diverges_and_is_reported():
    r, rm = run("lugre1", "compensator.integration=naive")
    assert r.events and r.events[0]["reason"].startswith(("diverged", "safeguard"))
    # measured: the velocity safeguard at t = 0.010 s (the 11th sample); bound 0.02 s
    assert r.events[0]["reason"] == "safeguard: velocity limit"
    assert r.events[0]["t"] <= 0.02 and r.duration <= 0.021
    assert all(np.all(np.isfinite(x)) for x in r.signals.values())
    assert all(np.all(np.isfinite(x)) for x in r.traces.values())


def test_lugre1_adapts_to_a_plant_with_more_friction(baseline):
    # the plant's Fc and Fs 20 % above the compensator's nominal values
    nominal = make_config()["plant"]
    r, rm = run("lugre1", f"plant.Fc={1.2 * nominal['Fc']}", f"plant.Fs={1.2 * nominal['Fs']}",
                f"compensator.Fc={nominal['Fc']}", f"compensator.Fs={nominal['Fs']}",
                duration=60.0)
    base = bump(run("none", f"plant.Fc={1.2 * nominal['Fc']}",
                    f"plant.Fs={1.2 * nominal['Fs']}", duration=60.0)[1])
    # a_hat grew towards 1.2/Km: measured 1.174/Km (was > 1.1/Km)
    assert 1.15 / nominal["Km"] < r.traces["a_hat"][-1] < 1.2 / nominal["Km"]
    assert base / bump(rm) >= 13.9  # measured 15.4, bound - 10 % (was >= 10)


def test_lugre1_internal_model_follows_the_continuous_lugre():
    # The exact update reproduces the continuous model's friction (thesis Figures 2-6, 2-7):
    # drive it with v = 20 sin(t) and compare with Radau on the same model, v continuous.
    pl = make_config()["plant"]
    p = friction.pack(pl)
    dt = 1e-3
    t = np.arange(0, 7.0, dt)
    v = 20 * np.sin(t)
    z, F = 0.0, np.zeros(len(t))
    for k in range(len(t)):
        F[k], z = lugre_model_step(p, z, v[k], dt, False, 1)
    s0, s1 = pl["sigma0"], pl["sigma1"]

    def g(w):
        return pl["Fc"] + (pl["Fs"] - pl["Fc"]) * math.exp(-((w / pl["vs"]) ** 2))

    def rhs(tt, y):
        w = 20 * math.sin(tt)
        return [w - s0 * abs(w) * y[0] / g(w)]

    sol = solve_ivp(rhs, (0, t[-1]), [0.0], method="Radau", rtol=1e-10, atol=1e-14, t_eval=t,
                    max_step=1e-3)
    zr = sol.y[0]
    Fr = np.array([s0 * zz + s1 * (w - s0 * abs(w) * zz / g(w)) + pl["sigma2"] * w
                   for zz, w in zip(zr, v, strict=True)])
    # 10 ms or more from a reversal the two agree to 1 % of Fs
    away = np.abs(v) > 0.2
    assert np.max(np.abs(F[away] - Fr[away])) < 0.01 * pl["Fs"]
    # through the reversal at t = pi the update is exact for v held over each sample:
    # Radau restarted at every sample with v held agrees to 1e-6 of Fs
    k0 = int(3.0 / dt)
    zk, zs = 0.0, []
    for k in range(k0):
        _, zk = lugre_model_step(p, zk, v[k], dt, False, 1)
    zr_held = zk
    for k in range(k0, k0 + 300):
        zs.append(zr_held)
        w = v[k]
        sol_k = solve_ivp(lambda tt, y, w=w: [w - s0 * abs(w) * y[0] / g(w)], (0, dt),
                          [zr_held], method="Radau", rtol=1e-12, atol=1e-16)
        zr_held = sol_k.y[0, -1]
    zs = np.array(zs)
    Fh = np.array([s0 * zz + s1 * (w - s0 * abs(w) * zz / g(w)) + pl["sigma2"] * w
                   for zz, w in zip(zs, v[k0:k0 + 300], strict=True)])
    assert np.max(np.abs(F[k0:k0 + 300] - Fh)) < 1e-6 * pl["Fs"]
    # and at speed it sits on the Stribeck curve
    high = np.abs(v) > 1.0
    np.testing.assert_allclose(F[high], friction.steady_state(v[high], pl), rtol=1e-3)
    # the naive forward Euler at 1 kHz does not (thesis Figure 4-19)
    z, bad = 0.0, False
    for k in range(200):
        Fk, z = lugre_model_step(p, z, v[k] + 5.0, dt, True, 1)
        bad |= not math.isfinite(Fk) or abs(Fk) > 100 * pl["Fs"]
    assert bad


def test_lugre4_published_on_spreeuwers(spreeuwers_baseline):
    # As published, sampled at the loop's 1 kHz: the (s1+s2) v feed-forward and the
    # sampled relay saturate the actuator and the bump grows (docs/lugre4.md).
    r1, rm1 = run("lugre4", preset="spreeuwers1999", duration=20.0)
    assert np.max(np.abs(r1.signals["u"])) == pytest.approx(4.8)
    f1 = spreeuwers_baseline / bump(rm1)
    # evaluated at 20 kHz inside the 1 kHz PI, the law comes close to the continuous one
    r20, rm20 = run("lugre4", "controller.comp_rate=20", preset="spreeuwers1999",
                    duration=20.0)
    f20 = spreeuwers_baseline / bump(rm20)
    assert not r1.events and not r20.events  # measured: neither stops
    # measured f1 = 0.290, f20 = 5.61; bounds measured -+ 10 % (was f1 < 1, f20 > 3)
    assert f1 == pytest.approx(0.290, rel=0.10) and f20 == pytest.approx(5.61, rel=0.10)


def test_lugre4_from_zero_settles_elsewhere(spreeuwers_baseline):
    # results.md: from theta = 0 the parameters settle elsewhere; the error stays small
    zeros = [f"compensator.theta{i}_init=0" for i in range(1, 5)]
    r, rm = run("lugre4", *zeros, preset="spreeuwers1999", duration=20.0)
    assert not r.events
    theta = np.array([r.traces[f"theta{i}"][-1] for i in range(1, 5)])
    assert np.all(np.isfinite(theta)) and np.any(theta != 0)
    # measured bump / baseline 0.9925 (it neither helps nor harms); bound 0.98 to 1.0
    # (was <= 1.05: 5 % worse than no compensator passed)
    assert 0.98 <= bump(rm) / spreeuwers_baseline <= 1.0


@pytest.mark.parametrize("sets, factor", [
    ((), 1.44),  # measured factors
    (("sensors.encoder_resolution=1.32e-5", "sensors.tacho_noise=0.05"), 1.31),
])
def test_lugre4_robust_never_diverges(sets, factor, spreeuwers_baseline):
    r, rm = run("lugre4_robust", *sets, preset="spreeuwers1999", duration=20.0)
    assert not r.events
    theta = np.array([r.traces[f"theta{i}"] for i in range(1, 5)])
    assert np.all(np.isfinite(theta))
    # measured factor 1.44 ideal, 1.31 rig-like; bound measured -+ 5 % (was: factor > 1)
    assert spreeuwers_baseline / bump(rm) == pytest.approx(factor, rel=0.05)


def test_fixed_with_the_true_model_removes_most_of_the_bump(baseline):
    assert baseline / bump(run("fixed")[1]) > 32  # measured 36.2, bound - 10 % (was > 10)


def test_every_compensator_runs_through_simulate():
    for name in COMPENSATORS:
        r, rm = run(name, duration=8.0)
        assert r.attrs["compensator"] == name
        assert not r.events, (name, r.events)  # measured: none stops in 8 s
        assert set(r.traces) == {n for n, _ in COMPENSATORS[name].trace}
        assert all(len(v) == r.n for v in r.traces.values())
        assert r.config["compensator"]["name"] == name


def test_every_trace_unit_is_a_known_log_unit():
    from fcls_cli.log import KNOWN_UNITS

    for comp in COMPENSATORS.values():
        for name, units in comp.trace:
            assert units in KNOWN_UNITS, (comp.name, name, units)


def test_compensator_state_round_trip(tmp_path):
    r, _ = run("lfffc", duration=20.0)
    w = r.state["weights"]
    assert np.any(w != 0)
    path = tmp_path / "l.h5"
    r.to_hdf5(path)
    from fcls_cli.log import read_log

    back = read_log(path)
    np.testing.assert_array_equal(back.state["weights"], w)
    r2 = simulate(make_config("run.duration=6.3", compensator="lfffc"), comp_state=back.state)
    assert r2.traces["w_rms"][0] == pytest.approx(np.sqrt(np.mean(w ** 2)))


def test_same_seed_same_numbers():
    sets = ("sensors.tacho_noise=0.05", "sensors.encoder_resolution=1.32e-5")
    a = run("coulomb", *sets, duration=10.0)[0]
    b = run("coulomb", *sets, duration=10.0)[0]
    np.testing.assert_array_equal(a.signals["v_m"], b.signals["v_m"])
    np.testing.assert_array_equal(a.traces["a_hat"], b.traces["a_hat"])
