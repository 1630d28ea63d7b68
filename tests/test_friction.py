"""Friction models: closed forms, the LuGre invariant, and the stick-slip benchmark."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fcls_cli.config import default_config
from fcls_cli.model import friction
from fcls_cli.model.plant import builtin_load, open_loop
from fcls_cli.model.reference import lugre_rhs


def plant(**kw):
    p = dict(default_config()["plant"])
    p.update(kw)
    return p


def drive(pl, u, dt=1e-3, load=None, with_projections=False):
    """Open-loop run from rest; returns (x, v, z) arrays (and the projection count)."""
    p = friction.pack(pl)
    out = np.zeros((len(u), 3))
    lp = np.zeros(7) if load is None else load
    st = np.zeros(4)
    open_loop(p, np.asarray(u, float), dt, builtin_load, lp, st, out)
    if with_projections:
        return out[:, 0], out[:, 1], out[:, 2], st[3]
    return out[:, 0], out[:, 1], out[:, 2]


def test_steady_state_formula():
    pl = plant()
    v = np.array([-20.0, -0.01, 0.005, 0.0095633, 1.0, 20.0])
    g = pl["Fc"] + (pl["Fs"] - pl["Fc"]) * np.exp(-((np.abs(v) / pl["vs"]) ** 2))
    expected = g * np.sign(v) + pl["sigma2"] * v
    np.testing.assert_allclose(friction.steady_state(v, pl), expected, rtol=1e-14)


@pytest.mark.parametrize("torque", [3.0e-3, 4.0e-3, -3.5e-3])
def test_lugre_settles_on_the_stribeck_curve(torque):
    # Constant torque above breakaway: the stick slides at the v where F_ss(v) = torque,
    # and the bristle settles at z_ss = g(v) sgn(v) / sigma0 (closed form).
    pl = plant()
    u = np.full(3000, torque / pl["Km"])
    x, v, z = drive(pl, u)
    v_end = v[-1]
    s = math.copysign(1.0, torque)
    v_ss = brentq(lambda w: friction.steady_state(np.array([w]), pl)[0] - torque,
                  s * 1e-3, s * 100.0)
    assert v_end == pytest.approx(v_ss, rel=1e-6)
    g = pl["Fc"] + (pl["Fs"] - pl["Fc"]) * math.exp(-((v_ss / pl["vs"]) ** 2))
    assert z[-1] == pytest.approx(s * g / pl["sigma0"], rel=1e-6)


@pytest.mark.parametrize("model", ["coulomb", "coulomb_viscous", "static", "stribeck"])
def test_static_models_stick_below_breakaway_and_slide_above(model):
    pl = plant(model=model)
    fs = pl["Fs"] if model in ("static", "stribeck") else pl["Fc"]
    _, v, _ = drive(pl, np.full(500, 0.95 * fs / pl["Km"]))
    assert np.all(v == 0.0)  # stiction: the friction balances the applied torque
    torque = 3.0e-3
    _, v, _ = drive(pl, np.full(4000, torque / pl["Km"]))
    ss = friction.steady_state(np.array([v[-1]]), pl)[0]
    if model == "coulomb":
        assert v[-1] > 0 and np.all(np.diff(v[1:]) >= 0)  # no viscous term: accelerates
    else:
        assert ss == pytest.approx(torque, rel=1e-6)


def test_per_direction_levels():
    pl = plant(Fc_pos=2.0e-3, Fc_neg=2.4e-3, Fs_pos=2.5e-3, Fs_neg=2.9e-3)
    assert friction.steady_state(np.array([10.0]), pl)[0] == pytest.approx(
        2.0e-3 + pl["sigma2"] * 10.0)
    assert friction.steady_state(np.array([-10.0]), pl)[0] == pytest.approx(
        -2.4e-3 - pl["sigma2"] * 10.0, rel=1e-9)


params = st.fixed_dictionaries({
    "J": st.floats(1e-6, 1e-3),
    "Fc": st.floats(1e-3, 1e-1),
    "ratio": st.floats(1.0, 2.0),
    "vs": st.floats(1e-3, 1e-1),
    "sigma0": st.floats(10.0, 1e5),
    "zeta": st.floats(0.05, 3.0),
    "sigma2": st.floats(0.0, 1e-2),
    "substeps": st.sampled_from([1, 3, 20]),
})


@given(params, st.lists(st.floats(-4.0, 4.0), min_size=1, max_size=12),
       st.integers(5, 60))
def test_bristle_bound_holds(pp, levels, hold):
    """|z| <= Fs/sigma0 for all time when it holds at the start (Canudas de Wit 1995)."""
    pl = plant(J=pp["J"], Fc=pp["Fc"], Fs=pp["Fc"] * pp["ratio"], vs=pp["vs"],
               sigma0=pp["sigma0"], sigma2=pp["sigma2"], substeps=pp["substeps"],
               sigma1=2 * pp["zeta"] * math.sqrt(pp["sigma0"] * pp["J"]))
    fs = pl["Fs"]
    u = np.repeat(np.array(levels) * fs / pl["Km"], hold)  # torque steps of up to 4 Fs
    x, v, z = drive(pl, u)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(x))
    assert np.max(np.abs(z)) <= fs / pl["sigma0"] * (1 + 1e-12)


@pytest.mark.parametrize("J, Fc, ratio, vs, sigma0, zeta, sigma2, substeps, level, n", [
    # Fs = Fc, no viscous friction, 4 Fs applied: z_ss lies on the bound while the stick
    # accelerates to 4000 rad/s (the case where step refinement and the distance form act)
    (2.6e-6, 0.0625, 1.0, 0.0625, 49.0, 3.0, 0.0, 1, 4.0, 55),
    (1e-4, 0.01, 1.5, 1e-3, 1e5, 1.0, 1e-4, 20, 3.0, 30),
    (1e-3, 0.1, 2.0, 0.1, 10.0, 0.2, 1e-2, 20, 1.5, 200),
])
def test_extreme_parameters_against_radau(J, Fc, ratio, vs, sigma0, zeta, sigma2, substeps,
                                          level, n):
    pl = plant(J=J, Fc=Fc, Fs=Fc * ratio, vs=vs, sigma0=sigma0, sigma2=sigma2,
               substeps=substeps, sigma1=2 * zeta * math.sqrt(sigma0 * J))
    torque = level * pl["Fs"]
    x, v, z, _ = drive(pl, np.full(n, torque / pl["Km"]), with_projections=True)
    rhs, jac = lugre_rhs(pl, lambda t, xx, vv: torque)
    t = np.arange(n) * 1e-3
    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0, 0.0], method="Radau", rtol=1e-10,
                    atol=[1e-14, 1e-12, 1e-16], jac=jac, t_eval=t)
    assert sol.success
    assert np.max(np.abs(v - sol.y[1])) <= 0.01 * np.max(np.abs(sol.y[1]))


# Stick-slip benchmark of Canudas de Wit et al. (1995) as in Do, Ferri & Bauchau (2007):
# unit mass, spring 2 N/m whose end moves at 0.1 m/s.
STICK_SLIP = dict(J=1.0, Km=1.0, Fc=1.0, Fs=1.5, vs=1e-3, sigma0=1e5, sigma1=math.sqrt(1e5),
                  sigma2=0.4)


def _slip_onsets(t, v, level=0.05):
    idx = np.flatnonzero((v[:-1] < level) & (v[1:] >= level))
    return t[idx]


def test_stick_slip_benchmark():
    pl = plant(**STICK_SLIP)
    dt, n = 1e-3, 40000
    load = np.zeros(7)
    load[1], load[3] = 2.0, 0.1  # tau_d = k (x - 0.1 t)
    _, v, _ = drive(pl, np.zeros(n), dt, load)
    t = np.arange(n) * dt
    assert v.max() == pytest.approx(0.3705, rel=0.01)  # Do, Ferri & Bauchau (2007)
    rhs, jac = lugre_rhs(pl, lambda tt, x, vv: -2.0 * (x - 0.1 * tt))
    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0, 0.0], method="Radau", rtol=1e-10,
                    atol=[1e-12, 1e-12, 1e-14], jac=jac, t_eval=t)
    assert sol.success
    periods = np.diff(_slip_onsets(t, v))[1:]  # steady cycles (skip the first)
    periods_ref = np.diff(_slip_onsets(t, sol.y[1]))[1:]
    assert len(periods) >= 2 and len(periods) == len(periods_ref)
    np.testing.assert_allclose(periods, periods_ref, rtol=2e-3)
    assert np.ptp(periods) < 0.01 * periods.mean()  # a steady limit cycle
    assert v.max() == pytest.approx(sol.y[1].max(), rel=2e-3)
