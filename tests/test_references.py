"""Independent references (issue #15, deliverable 1).

Every expected value here is computed IN THE TEST from the spec's equations
(``/work/shared/spec``: model.md, compensators.md, metrics.md, identification.md) by
closed forms, scipy / filterpy, or a second implementation written here; nothing the
expected values come from is imported from ``fcls_cli`` (the package is imported only to
run the code under test).

Planted faults (issue #15): each was planted as a one-line patch to a copy of the source,
this file run against the copy, and seen to fail a test here (pytest exit 1, not an import
error). The patches, file and text, are in ``tests/planted_faults.py``; run them all again
with ``PYTHONPATH=. python -m tests.planted_faults -j 2`` (a share of the compiled-core ones
also runs in the slow suite, ``tests/test_planted_faults.py``). Every one listed is caught;
none tried was missed (C13 was first missed only because its ``-k`` selection left out
``test_lugre4_robust_defaults``, which catches it):

friction / plant (``fcls_cli/model/friction.py``, ``plant.py``)
  F1  ``sliding_level``: ``return 1.2 * fc`` (the issue's example)
  F2  ``stribeck_g``: ``exp(-r)`` instead of ``exp(-r * r)``
  F3  ``breakaway_level``: the stiction models return ``fc`` instead of ``fs``
  F4  ``direction_params``: the negative side returns ``Fc_pos``
  F5  ``steady_state``: Coulomb gets the viscous term too
  F6  ``_slide``: viscous rate ``2 sigma2 / J``
  F7  ``friction_now`` (the logged friction): LuGre ``2 sigma2 v``
  F8  ``_lugre_linear``: ``a11 = -(sigma1 + 2 sigma2) / J``
  F9  ``friction_now``: at rest, the positive limit ``0.9 Fs``
  F10 ``friction_now``: Coulomb gets the viscous term
  D1  ``drift_scale``: the ramp goes on to twice its amount
  D2  ``drift_scale``: heating at twice the rate
  L1  ``builtin_load``: the spring's far end at half its rate
  L2  ``builtin_load``: ripple at half the frequency
compensators (``fcls_cli/compensators/*.py``)
  C1  ``fixed_kernel``: ``2 sigma2 v``
  C2  ``relay``: ``tanh(2 gain x)``
  C3  ``fp_increment``: ``|v|^(mu - 0.5)`` for ``|v|^(mu - 1)``
  C4  ``coulomb_kernel``: the limited update's margin test inverted
  C5  ``coulomb_kernel``: two directions, the positive estimate used always
  C6  ``coulomb_kernel``: on a direction change the old side's ``k |v|^mu`` not returned
  C7  ``lugre_model_step``: ``exp(-sigma0 |v| dt / (2 g))``
  C8  ``lugre_model_step``: the viscous term dropped from ``F``
  C9  ``lugre4_kernel``: ``phi0 = a_ref + lambda dx_err/dt``
  C10 ``lugre4_kernel``: the update's sign
  C11 ``lugre4_kernel``: leakage doubled
  C12 ``LuGre4Compensator.default_theta``: ``sigma1 Fc / Fs`` for theta4
  C13 ``LuGre4Compensator.pack``: default boundary ``1 dt Fs / J``
  C14 ``lfffc_kernel``: the two splines' weights swapped in the output
  C15 ``lfffc_kernel``: offline update not normalised
  C16 ``lfffc_kernel``: online update of the upper spline with ``1 - f``
  C17 ``centres``: two-distribution side region one spline short
  C18 ``coulomb_kernel``: margin ``2 margin``
  C19 ``lugre4_kernel``: boundary layer saturating at 2
Kalman / RTS (``fcls_cli/identify/steps.py``)
  K1  ``_kf_matrices``: ``var=jerk_psd`` (no ``* dt``)
  K2  ``_kf_matrices``: ``F[0, 2] = dt^2``
  K3  ``_kalman_rts``: smoother gain with ``F`` for ``F.T``
  K4  ``smooth_states``: initial acceleration variance ``1e2``
calibration (``fcls_cli/importers.py``)
  I1  ``_read_run``: ``gain * raw - offset``
metrics (``fcls_cli/metrics.py``)
  M1  ``find_reversals``: interpolation with ``v[j]`` for ``v[i]``
  M2  ``reversal_metrics``: ``bump_signed`` sign flipped
  M3  ``reversal_metrics``: window start at ``t_r - 2 pre``
  M4  ``reversal_metrics``: stuck time without the ``|v_ref| > threshold`` condition
  M5  ``reversal_metrics``: overshoot of the lagging sign
  M6  ``reduction_factor``: inverted
  M7  ``run_metrics``: warm-up up to half the stated fraction
  M8  ``run_metrics``: mean absolute error for the RMS error
  M9  ``run_metrics``: high velocity from 0.4 max|v_ref|
  M10 ``run_metrics``: per-direction summaries over both directions
  M11 ``run_metrics``: bump per period from the period's first reversal
  M12 ``_quantile_pair``: lower quantile at half the level's tail
  M13 ``_stats``: q25 from the 20th percentile
"""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import default_config
from fcls_cli.metrics import MetricOptions, reduction_factor, reversal_metrics, run_metrics
from fcls_cli.model import friction
from fcls_cli.model.plant import builtin_load, open_loop

DT = 1e-3
FCLS2001 = dict(J=7.8911e-6, Km=0.16, Fc=2.0388e-3, Fs=2.5600e-3, vs=9.5633e-3, sigma0=100.0,
                sigma1=6e-2, sigma2=8.9044e-5)  # spec model.md, Table 3-1


# ------------------------------------------------------------------ the spec's friction
def g_ref(v, fc, fs, vs):
    """Stribeck ``g(v) = Fc + (Fs - Fc) exp(-(|v|/vs)^2)`` (model.md)."""
    return fc + (fs - fc) * np.exp(-((np.abs(v) / vs) ** 2))


def side(pl, key, v):
    """The per-direction value of ``key`` for the sign of ``v`` (model.md)."""
    k = f"{key}_{'pos' if v >= 0 else 'neg'}"
    return pl[key] if pl.get(k) is None else pl[k]


def fss_ref(v, pl, model):
    """``F_ss(v)`` of each static model, written from model.md (0 at rest)."""
    out = []
    for w in np.atleast_1d(v):
        fc, fs, vs, s2 = (side(pl, k, w) for k in ("Fc", "Fs", "vs", "sigma2"))
        if w == 0:
            out.append(0.0)
        elif model == "coulomb":
            out.append(fc * math.copysign(1, w))
        elif model in ("coulomb_viscous", "static"):
            out.append(fc * math.copysign(1, w) + s2 * w)
        else:  # stribeck, lugre
            out.append(float(g_ref(w, fc, fs, vs)) * math.copysign(1, w) + s2 * w)
    return np.array(out)


def plant(**kw):
    p = dict(default_config()["plant"])
    p.update(kw)
    return p


def drive(pl, torque, n):
    """Open-loop run of the compiled plant from rest with a constant torque."""
    out = np.zeros((n, 3))
    open_loop(friction.pack(pl), np.full(n, torque / pl["Km"]), DT, builtin_load, np.zeros(7),
              np.zeros(4), out)
    return out[:, 0], out[:, 1], out[:, 2]


def test_preset_is_the_spec_table():
    pl = default_config()["plant"]
    for k, v in FCLS2001.items():
        assert pl[k] == v, k


SIDES = dict(Fc_pos=2.0e-3, Fc_neg=2.4e-3, Fs_pos=2.5e-3, Fs_neg=3.0e-3, vs_pos=0.01,
             vs_neg=0.02, sigma2_pos=8e-5, sigma2_neg=1.2e-4)


@pytest.mark.parametrize("model", ["coulomb", "coulomb_viscous", "static", "stribeck", "lugre"])
@pytest.mark.parametrize("per_direction", [False, True])
def test_steady_state_curve_is_the_spec_formula(model, per_direction):
    pl = plant(model=model, **(SIDES if per_direction else {}))
    v = np.array([-25.0, -3.0, -0.02, -0.005, 0.0, 0.004, 0.0095633, 0.1, 1.0, 20.0])
    np.testing.assert_allclose(friction.steady_state(v, pl), fss_ref(v, pl, model), rtol=1e-13,
                               atol=0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_coulomb_plant_accelerates_at_the_closed_form_rate(sign):
    # J dv/dt = T - Fc sgn(v): from rest above breakaway, v = (|T| - Fc)/J t exactly.
    pl = plant(model="coulomb", **SIDES)
    T = sign * 3.2e-3
    x, v, _ = drive(pl, T, 300)
    t = np.arange(300) * DT
    fc = side(pl, "Fc", sign)
    np.testing.assert_allclose(v, sign * (abs(T) - fc) / pl["J"] * t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(x, sign * 0.5 * (abs(T) - fc) / pl["J"] * t ** 2, rtol=1e-9,
                               atol=1e-14)


@pytest.mark.parametrize("model", ["coulomb_viscous", "static"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_viscous_plant_is_the_first_order_closed_form(model, sign):
    # J dv/dt = T - Fc sgn(v) - sigma2 v from rest: v = vinf (1 - exp(-sigma2 t / J)).
    pl = plant(model=model, **SIDES)
    T = sign * 3.5e-3
    fc, s2 = side(pl, "Fc", sign), side(pl, "sigma2", sign)
    _, v, _ = drive(pl, T, 2000)
    t = np.arange(2000) * DT
    vinf = sign * (abs(T) - fc) / s2
    np.testing.assert_allclose(v, vinf * (1 - np.exp(-s2 * t / pl["J"])), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("model,sticks", [("coulomb", False), ("coulomb_viscous", False),
                                          ("static", True), ("stribeck", True)])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_stiction_between_fc_and_fs(model, sticks, sign):
    # |T| between Fc and Fs: the models with stiction (static, Stribeck) hold the stick,
    # the others slide (model.md). Per direction: the negative side's Fc/Fs are higher.
    pl = plant(model=model, **SIDES)
    fc, fs = side(pl, "Fc", sign), side(pl, "Fs", sign)
    _, v, _ = drive(pl, sign * 0.5 * (fc + fs), 200)
    assert np.all(v == 0.0) == sticks
    _, v, _ = drive(pl, sign * 0.98 * fc, 200)  # below Fc every model sticks
    assert np.all(v == 0.0)
    _, v, _ = drive(pl, sign * 1.02 * fs, 200)  # above Fs every model slides
    assert sign * v[-1] > 0


@pytest.mark.parametrize("model", ["stribeck", "lugre"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_stribeck_and_lugre_settle_on_the_stribeck_curve(model, sign):
    # Constant torque above breakaway: v settles where the spec's F_ss(v) = T (brentq on the
    # formula written here); LuGre's bristle at z_ss = g(v) sgn(v) / sigma0.
    pl = plant(model=model, **SIDES)
    T = sign * 3.4e-3
    x, v, z = drive(pl, T, 4000)
    v_ss = brentq(lambda w: fss_ref(w, pl, model)[0] - T, sign * 1e-3, sign * 200.0,
                  xtol=1e-14)
    assert v[-1] == pytest.approx(v_ss, rel=1e-7)
    if model == "lugre":
        fc, fs, vs = (side(pl, k, sign) for k in ("Fc", "Fs", "vs"))
        assert z[-1] == pytest.approx(sign * g_ref(v_ss, fc, fs, vs) / pl["sigma0"], rel=1e-7)


def test_stribeck_plant_transient_against_radau():
    # J dv/dt = T - g(v) - sigma2 v while sliding, from rest; Radau at rtol 1e-11.
    pl = plant(model="stribeck")
    T = 2.7e-3
    n = 600
    _, v, _ = drive(pl, T, n)
    t = np.arange(n) * DT

    def rhs(_, y):
        w = max(y[0], 0.0)
        return [(T - g_ref(w, pl["Fc"], pl["Fs"], pl["vs"]) - pl["sigma2"] * w) / pl["J"]]

    sol = solve_ivp(rhs, (0, t[-1]), [0.0], method="Radau", rtol=1e-11, atol=1e-14, t_eval=t)
    # measured max |dv| 1.97e-4 rad/s at the first sample after breakaway (the level is taken
    # at the mean speed of a sub-step), 7.1e-7 over the last 0.1 s; margin x2, v up to 7.4
    assert np.max(np.abs(v - sol.y[0])) < 4e-4
    assert np.max(np.abs(v - sol.y[0])[-100:]) < 1.5e-6


def test_lugre_plant_transient_against_radau_with_per_direction_friction():
    # The LuGre ODE written from model.md, integrated by Radau restarted every sample with
    # u held, for a torque that reverses (exercises both directions' parameters).
    pl = plant(**SIDES)
    n = 300
    u = np.where(np.arange(n) < 150, 3.3e-3, -3.6e-3) / pl["Km"]
    out = np.zeros((n, 3))
    open_loop(friction.pack(pl), u, DT, builtin_load, np.zeros(7), np.zeros(4), out)
    s0, s1, J = pl["sigma0"], pl["sigma1"], pl["J"]

    def rhs(_, y, T):
        x, w, z = y
        fc, fs, vs, s2 = (side(pl, k, w if w != 0 else T) for k in ("Fc", "Fs", "vs", "sigma2"))
        zdot = w - s0 * abs(w) * z / g_ref(w, fc, fs, vs)
        return [w, (T - s0 * z - s1 * zdot - s2 * w) / J, zdot]

    y = np.zeros(3)
    ref = np.zeros((n, 3))
    for k in range(n):
        ref[k] = y
        T = pl["Km"] * u[k]
        y = solve_ivp(rhs, (0, DT), y, method="Radau", rtol=1e-10, atol=1e-15, args=(T,)).y[:, -1]
    # measured (per-direction and symmetric alike): max |dx| 2.6e-4 rad, |dv| 3.8e-3 rad/s,
    # |dz| 3.1e-7 rad, largest at the velocity reversal near sample 175 (2.8e-3 at
    # breakaway), against |v| up to 13 rad/s, |z| up to 2.4e-5 rad; bounds: measured + 60 %
    d = np.abs(out - ref)
    assert d[:, 0].max() < 4.2e-4
    assert d[:, 1].max() < 6e-3
    assert d[:, 2].max() < 5e-7


# ------------------------------------------------------------------ compensator laws
def inputs(n=600, seed_phase=0.3):
    """Constructed, deterministic kernel inputs: two reversals, a noisy-looking v_m."""
    t = np.arange(n) * DT
    w = 2 * np.pi / 0.4
    v_ref = 3.0 * np.sin(w * t + seed_phase)
    a_ref = 3.0 * w * np.cos(w * t + seed_phase)
    x_ref = -3.0 / w * np.cos(w * t + seed_phase)
    v_m = v_ref + 0.4 * np.sin(7.3 * w * t) - 0.1
    x_m = x_ref + 0.01 * np.sin(3.1 * w * t)
    u_fb = 0.6 * np.cos(2.2 * w * t) + 0.2
    return t, v_ref, x_ref, a_ref, x_m, v_m, u_fb


def run_kernel(name, n=600, plant_kw=None, period=None, **values):
    cls = COMPENSATORS[name]
    pl = {**FCLS2001, **(plant_kw or {})}
    vals = {**cls.defaults(), **values}
    comp = cls(vals, {**plant(), **pl}, DT, period)
    p, s = comp.pack()
    cols = inputs(n)
    u = np.zeros(n)
    tr = np.zeros((n, max(1, len(comp.trace))))
    row = np.zeros(tr.shape[1])
    for k in range(n):
        t, v_ref, x_ref, a_ref, x_m, v_m, u_fb = (c[k] for c in cols)
        inp = np.array([t, v_ref, x_ref, a_ref, x_m, v_m, u_fb, DT, 0.0])
        u[k] = comp.step(p, s, inp, row)
        tr[k] = row
    return u, tr, cols, comp, s


@pytest.mark.parametrize("mode", ["feedforward", "feedback"])
@pytest.mark.parametrize("per_direction", [False, True])
def test_fixed_is_the_stribeck_curve_over_km(mode, per_direction):
    kw = SIDES if per_direction else {}
    u, _, cols, _, _ = run_kernel("fixed", plant_kw=kw, mode=mode)
    v = cols[1] if mode == "feedforward" else cols[5]
    pl = {**plant(), **FCLS2001, **kw}
    np.testing.assert_allclose(u, fss_ref(v, pl, "stribeck") / FCLS2001["Km"], rtol=1e-12)


def coulomb_ref(cols, k, mu, a_init=0.0, tanh_gain=0.0, margin=0.0, two=False, viscous=False,
                k_v=0.0, c_init=0.0, v_eps=0.05, feedback=False):
    """Friedland-Park as in compensators.md, in its own state ``zc`` (not ``a_hat``).

    ``a_hat = zc - k |v|^mu``, ``dzc/dt = k mu |v|^(mu-1) b u_fb sgn(v)`` (forward Euler
    per sample, ``|v|`` guarded by ``v_eps`` in the singular factor); two directions: one
    ``zc`` per direction, each with its own ``|v|^mu`` term (zero while moving the other
    way); limited update: ``a_hat`` held (``zc`` follows ``k |v|^mu``) while
    ``|v_ref| >= margin``.
    """
    _, v_ref, _, _, _, v_m, u_fb = cols
    b = FCLS2001["Km"] / FCLS2001["J"]
    n = len(v_ref)
    zc = {+1: a_init, -1: a_init}  # |v_prev|^mu = 0 at the start
    zv = c_init
    a = {+1: a_init, -1: a_init}
    c = c_init
    out = np.zeros(n)
    for i in range(n):
        vs = v_m[i] if feedback else v_ref[i]
        s = np.tanh(tanh_gain * vs) if tanh_gain > 0 else np.sign(vs)
        use = a[-1] if (two and vs < 0) else a[+1]
        out[i] = use * s + (c * vs if viscous else 0.0)
        v = v_m[i]
        hold = margin > 0 and abs(v_ref[i]) >= margin
        grow = k * mu * max(abs(v), v_eps) ** (mu - 1) * b * u_fb[i] * np.sign(v) * DT
        if two:
            d = 1 if v > 0 else -1
            for dd in (+1, -1):
                mag = k * (max(dd * v, 0.0)) ** mu
                if hold:
                    zc[dd] = a[dd] + mag
                elif dd == d and v != 0:
                    zc[dd] += grow
                a[dd] = zc[dd] - mag
        else:
            if hold:
                zc[+1] = a[+1] + k * abs(v) ** mu
            else:
                zc[+1] += grow
            a[+1] = a[-1] = zc[+1] - k * abs(v) ** mu
        if viscous:
            if hold:
                zv = c + k_v * abs(v) ** mu
            else:
                zv += k_v * mu * max(abs(v), v_eps) ** (mu - 1) * b * u_fb[i] * np.sign(v) * DT
            c = zv - k_v * abs(v) ** mu
    return out


@pytest.mark.parametrize("opts", [
    {},
    {"tanh_gain": 4.0},
    {"tanh_gain": 1000.0, "a_init": 0.01},
    {"margin": 2.0},
    {"two_directions": True},
    {"two_directions": True, "margin": 2.0, "tanh_gain": 4.0, "a_init": 0.005},
    {"viscous": True, "k_viscous": 1e-4, "c_init": 1e-4},
    {"mode": "feedback", "mu": 0.7, "k": 5e-4},
])
def test_coulomb_law(opts):
    u, tr, cols, _, _ = run_kernel("coulomb", **opts)
    ref = coulomb_ref(cols, opts.get("k", 2e-4), opts.get("mu", 0.5), opts.get("a_init", 0.0),
                      opts.get("tanh_gain", 0.0), opts.get("margin", 0.0),
                      opts.get("two_directions", False), opts.get("viscous", False),
                      opts.get("k_viscous", 2e-5), opts.get("c_init", 0.0),
                      feedback=opts.get("mode") == "feedback")
    assert np.max(np.abs(ref)) > 1e-3  # the law did something to compare
    np.testing.assert_allclose(u, ref, rtol=1e-9, atol=1e-13)


def lugre1_ref(cols, pl, k, mu, a0, margin=0.0, naive=False, nsub=1, v_eps=0.05,
               feedback=False):
    """``u = a_hat F_LuGre(v_src)``, the internal z exact (or forward Euler), compensators.md."""
    _, v_ref, _, _, _, v_m, u_fb = cols
    s0, s1, s2 = pl["sigma0"], pl["sigma1"], pl["sigma2"]
    b = pl["Km"] / pl["J"]
    z, m, a = 0.0, a0, a0
    out = np.zeros(len(v_ref))
    for i in range(len(v_ref)):
        w = v_m[i] if feedback else v_ref[i]
        g = g_ref(w, pl["Fc"], pl["Fs"], pl["vs"])
        zdot = w - s0 * abs(w) * z / g
        out[i] = a * (s0 * z + s1 * zdot + s2 * w)
        if naive:
            for _ in range(nsub):
                z += DT / nsub * (w - s0 * abs(w) * z / g)
        else:
            zss = g * np.sign(w) / s0
            z = zss + (z - zss) * math.exp(-s0 * abs(w) * DT / g)
        v = v_m[i]
        if margin > 0 and abs(v_ref[i]) >= margin:
            m = a + k * abs(v) ** mu
        else:
            m += k * mu * max(abs(v), v_eps) ** (mu - 1) * b * u_fb[i] * np.sign(v) * DT
        a = m - k * abs(v) ** mu
    return out


@pytest.mark.parametrize("opts", [{}, {"margin": 2.0, "k": 0.5}, {"integration": "naive",
                                                                  "naive_substeps": 500},
                                  {"mode": "feedback", "a_init": 3.0}])
def test_lugre1_law(opts):
    u, _, cols, _, _ = run_kernel("lugre1", **opts)
    ref = lugre1_ref(cols, FCLS2001, opts.get("k", 0.2), 0.5, opts.get("a_init", 1 / 0.16),
                     opts.get("margin", 0.0), opts.get("integration") == "naive",
                     opts.get("naive_substeps", 1), feedback=opts.get("mode") == "feedback")
    np.testing.assert_allclose(u, ref, rtol=1e-9, atol=1e-13)
    # a_hat starts at 1/Km (compensators.md): the first output is the nominal torque in V
    assert u.std() > 1e-3


def lugre4_ref(cols, pl, theta0, gamma, lam=1.0, kd=0.0, relay_gain=1000.0, boundary=0.0,
               dead=0.0, leak=0.0, lo=None, hi=None, refv=False):
    """Panteley et al. (1998) as in compensators.md, with the robust options."""
    _, v_ref, x_ref, a_ref, x_m, v_m, _ = cols
    th = np.array(theta0, float)
    th0 = th.copy()
    G = np.diag(gamma)
    out = np.zeros(len(v_ref))
    for i in range(len(v_ref)):
        dxe = v_m[i] - v_ref[i]
        d = dxe + lam * (x_m[i] - x_ref[i])
        v = v_ref[i] if refv else v_m[i]
        if boundary > 0:
            sd = float(np.clip(d / boundary, -1, 1))
        elif relay_gain > 0:
            sd = math.tanh(relay_gain * d)
        else:
            sd = float(np.sign(d))
        phi = np.array([a_ref[i] - lam * dxe, v, -sd, -abs(v) * sd])
        out[i] = (-kd * d + phi @ th) / pl["Km"]
        if abs(d) > dead:
            th = th - DT * (G @ phi) * d - DT * leak * (th - th0)
            if lo is not None:
                th = np.clip(th, lo, hi)
    return out


def test_lugre4_law_as_published():
    pl = {**plant(), **FCLS2001}
    u, tr, cols, comp, s = run_kernel("lugre4", gamma=1e-4, Kd=1e-4)
    th0 = [pl["J"], pl["sigma1"] + pl["sigma2"], pl["Fs"], pl["sigma1"] * pl["Fs"] / pl["Fc"]]
    ref = lugre4_ref(cols, pl, th0, [1e-4] * 4, kd=1e-4)
    np.testing.assert_allclose(u, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(tr[0, :4], th0, rtol=1e-15)


def test_lugre4_law_with_every_robust_option():
    pl = {**plant(), **FCLS2001}
    th0 = [2e-5, 1e-3, 5e-3, 1e-4]
    opts = dict(gamma=2e-4, gamma2=1e-3, relay_gain=0.0, boundary=0.3, dead_zone=0.05,
                leakage=2.0, theta_bound=1.5, reference_velocity=True, **{"lambda": 3.0},
                **{f"theta{i + 1}_init": th0[i] for i in range(4)})
    u, _, cols, _, _ = run_kernel("lugre4", **opts)
    ref = lugre4_ref(cols, pl, th0, [2e-4, 1e-3, 2e-4, 2e-4], lam=3.0, relay_gain=0.0,
                     boundary=0.3, dead=0.05, leak=2.0, lo=np.zeros(4),
                     hi=1.5 * np.abs(th0), refv=True)
    np.testing.assert_allclose(u, ref, rtol=1e-9, atol=1e-12)
    # the relay as published: sgn(d) when the relay gain is 0
    u, _, cols, _, _ = run_kernel("lugre4", relay_gain=0.0, gamma=1e-5)
    th0 = [pl["J"], pl["sigma1"] + pl["sigma2"], pl["Fs"], pl["sigma1"] * pl["Fs"] / pl["Fc"]]
    np.testing.assert_allclose(u, lugre4_ref(cols, pl, th0, [1e-5] * 4, relay_gain=0.0),
                               rtol=1e-9, atol=1e-12)


def test_lugre4_robust_defaults():
    # compensators.md / the class's documented defaults: theta_init [J, sigma2, Fs, 0],
    # boundary 2 dt Fs / J, dead zone 0.05, leakage 0.01, projection [0, 3 |theta_init|],
    # v_ref in the regressor, gamma4 = 0.
    pl = {**plant(), **FCLS2001}
    u, tr, cols, _, _ = run_kernel("lugre4_robust", gamma=1e-3)
    th0 = [pl["J"], pl["sigma2"], pl["Fs"], 0.0]
    ref = lugre4_ref(cols, pl, th0, [1e-3, 1e-3, 1e-3, 0.0], boundary=2 * DT * pl["Fs"] / pl["J"],
                     dead=0.05, leak=0.01, lo=np.zeros(4), hi=3 * np.abs(th0), refv=True)
    np.testing.assert_allclose(tr[0, :4], th0, rtol=1e-15)
    np.testing.assert_allclose(u, ref, rtol=1e-9, atol=1e-12)


def hats(c, x):
    """Second-order B-splines on centres ``c`` at ``x`` (clipped to the range), from their
    definition: ``mu_i`` rises linearly from 0 at ``c[i-1]`` to 1 at ``c[i]`` and falls
    to 0 at ``c[i+1]`` (the end splines flat outside, where ``x`` is clipped)."""
    x = min(max(x, c[0]), c[-1])
    n = len(c)
    mu = np.zeros(n)
    for i in range(n):
        up = 1.0 if i == 0 else (x - c[i - 1]) / (c[i] - c[i - 1])
        down = 1.0 if i == n - 1 else (c[i + 1] - x) / (c[i + 1] - c[i])
        mu[i] = max(0.0, min(up, down))
    return mu


def test_lfffc_centres_are_appendix_b():
    c = COMPENSATORS["lfffc"]({**COMPENSATORS["lfffc"].defaults()}, plant(), DT, 1.0).centres()
    np.testing.assert_allclose(c, -30.0 + 0.12 * np.arange(501), rtol=0, atol=1e-12)
    c2 = COMPENSATORS["lfffc2"]({**COMPENSATORS["lfffc2"].defaults()}, plant(), DT,
                                1.0).centres()
    assert len(c2) == 71
    np.testing.assert_allclose(c2[10:61], -2.5 + 0.1 * np.arange(51), atol=1e-12)
    np.testing.assert_allclose(c2[61:], 2.5 + 2.75 * np.arange(1, 11), atol=1e-12)
    np.testing.assert_allclose(c2[:10], -c2[61:][::-1], atol=1e-12)


@pytest.mark.parametrize("name", ["lfffc", "lfffc2"])
def test_bspline_partition_of_unity_and_output(name):
    cls = COMPENSATORS[name]
    comp = cls({**cls.defaults(), "learning": "online"}, plant(), DT, 1.0)
    p, s = comp.pack()
    c = comp.centres()
    n = len(c)
    w = np.cos(np.arange(n) * 0.7) * 0.01  # constructed weights
    xs = np.concatenate([np.linspace(-35, 35, 701), c[:5], c[-5:], [0.0, 2.5, -2.5, 2.55]])
    for x in xs:
        mu = hats(c, x)
        assert mu.sum() == pytest.approx(1.0, abs=1e-12)  # partition of unity (the reference)
        s[:] = 0.0
        s[:n] = w
        inp = np.array([0.0, x, 0, 0, 0, 0, 0.0, DT, 0.0])  # u_fb = 0: no learning
        assert comp.step(p, s, inp, np.zeros(3)) == pytest.approx(mu @ w, abs=1e-15)


@pytest.mark.parametrize("name", ["lfffc", "lfffc2"])
@pytest.mark.parametrize("learning", ["offline", "online"])
def test_lfffc_weight_update(name, learning):
    n_samples = 600
    u, tr, cols, comp, s = run_kernel(name, n=n_samples, period=0.2, learning=learning,
                                      learning_rate=0.3)
    c = comp.centres()
    gamma = 0.3
    w = np.zeros(len(c))
    num = np.zeros(len(c))
    den = np.zeros(len(c))
    ref = np.zeros(n_samples)
    for k in range(n_samples):
        mu = hats(c, cols[1][k])
        ref[k] = mu @ w
        if learning == "online":
            w += gamma * mu * cols[6][k]
        else:
            num += mu * cols[6][k]
            den += mu
            if (k + 1) % 200 == 0:  # period 0.2 s = 200 samples
                w += gamma * np.where(den > 0, num / np.where(den > 0, den, 1), 0.0)
                num[:] = 0
                den[:] = 0
    assert np.max(np.abs(ref)) > 1e-3
    np.testing.assert_allclose(u, ref, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(s[:len(c)], w, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(tr[-1, 0], np.sqrt(np.mean(w ** 2)), rtol=1e-9)


# ------------------------------------------------------------------ Kalman / RTS
def kf_model(dt, x_var, v_var, jerk_psd):
    """State [x, v, a], constant acceleration over a sample, piecewise-white jerk of
    variance ``jerk_psd * dt`` per sample (Q = var G G^T, G = [dt^2/2, dt, 1]);
    measurements x (variance x_var, floor 1e-20) and v (v_var, floor 1e-14)."""
    F = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    G = np.array([[dt * dt / 2], [dt], [1.0]])
    Q = jerk_psd * dt * (G @ G.T)
    R = np.diag([max(x_var, 1e-20), max(v_var, 1e-14)])
    P0 = np.diag([max(x_var, 1e-12), max(v_var, 1e-6), 1e4])
    return F, Q, R, P0


def test_kalman_matrices_and_smoother_against_filterpy_on_the_tests_own_model():
    from fcls_cli.identify import steps

    dt, x_var, v_var, q = 1e-3, (1.32e-5) ** 2 / 12, 0.05 ** 2, 1e9
    F, Q, R, P0 = kf_model(dt, x_var, v_var, q)
    Fp, Qp, Rp = steps._kf_matrices(dt, x_var, v_var, q)
    np.testing.assert_allclose(Fp, F, rtol=1e-15)
    np.testing.assert_allclose(Qp, Q, rtol=1e-12)
    np.testing.assert_allclose(Rp, R, rtol=1e-15)
    # a constructed motion with a reversal, quantised encoder, deterministic "noise"
    n = 1500
    t = np.arange(n) * dt
    x = 0.3 * np.sin(2.0 * t) + 0.05 * t ** 2
    v = 0.6 * np.cos(2.0 * t) + 0.1 * t
    x_m = np.round(x / 1.32e-5) * 1.32e-5
    v_m = v + 0.05 * np.sin(977.0 * t) * np.cos(131.0 * t)
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.F, kf.Q, kf.R, kf.P = F, Q, R, P0
    kf.H = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    kf.x = np.array([x_m[0], v_m[0], 0.0])
    mu, cov, _, _ = kf.batch_filter(np.column_stack([x_m, v_m]))
    xs, _, _, _ = kf.rts_smoother(mu, cov)
    xh, vh, ah = steps.smooth_states(t, x_m, v_m, x_var, v_var, q)
    np.testing.assert_allclose(xh, xs[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(vh, xs[:, 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ah, xs[:, 2], rtol=0, atol=1e-6 * np.max(np.abs(xs[:, 2])))
    # and it estimates the motion (measured: max |v - vh| 0.040 rad/s against a 0.05 rad/s
    # tacho error; bound 0.06)
    assert np.max(np.abs(vh[50:-50] - v[50:-50])) < 0.06


# ------------------------------------------------------------------ calibration
def test_import_calibration_si_is_gain_times_raw_minus_offset(tmp_path):
    from fcls_cli.importers import import_file

    n = 300
    raw = np.column_stack([np.arange(n) / 1000.0, 22610 + np.arange(n) % 37 * 3.0,
                           np.linspace(-1, 1, n), np.sin(np.arange(n) / 9.0)])
    src = tmp_path / "rig.csv"
    src.write_text("time,position,tacho,current\n"
                   + "\n".join(",".join(f"{x:.17g}" for x in r) for r in raw) + "\n")
    cal = {"x_m": (0.000757545 * math.pi / 180, 22610.0), "v_m": (-4.226288, -0.0022),
           "u": (2.5, 0.1)}
    cols = {"t": "time", "x_m": "position", "v_m": "tacho", "u": "current"}
    log = import_file(src, tmp_path / "rig.h5", columns=cols, calibration=cal)
    for j, sig in ((1, "x_m"), (2, "v_m"), (3, "u")):
        gain, off = cal[sig]
        np.testing.assert_allclose(log.signals[sig], gain * (raw[:, j] - off), rtol=1e-15,
                                   atol=0)


# ------------------------------------------------------------------ metrics
def triangle_ref(t, t_r, slope):
    """A reference crossing zero at t_r (linear: the interpolated instant is exact)."""
    return slope * (t - t_r)


def test_reversal_instant_bump_signed_and_window():
    dt = 1e-3
    t = np.arange(0, 2.0, dt)
    t_r = 1.0003  # between samples
    v_ref = triangle_ref(t, t_r, 5.0)  # negative-to-positive: direction "+"
    v_m = v_ref.copy()
    # a lagging bump (v_m below v_ref after a + reversal) of 0.7 at t_r + 0.05
    v_m -= 0.7 * np.exp(-(((t - (t_r + 0.05)) / 0.01) ** 2))
    # a leading excursion of 0.3 at t_r + 0.3 (overcompensation sign)
    v_m += 0.3 * np.exp(-(((t - (t_r + 0.3)) / 0.01) ** 2))
    # a larger error outside the window [t_r - 0.1, t_r + 0.5]: not counted
    v_m += 2.0 * np.exp(-(((t - (t_r + 0.62)) / 0.01) ** 2))
    v_m -= 2.0 * np.exp(-(((t - (t_r - 0.2)) / 0.01) ** 2))
    opts = MetricOptions(pre=0.1, post=0.5, stuck_threshold=0.1)
    (r,) = reversal_metrics(t, v_ref, v_m, opts)
    assert r.t == pytest.approx(t_r, abs=1e-12)
    assert r.direction == "+"
    e = v_ref - v_m
    win = (t >= t_r - 0.1 - 1e-12) & (t <= t_r + 0.5 + 1e-12)
    assert r.bump == pytest.approx(np.max(np.abs(e[win])), rel=1e-12)
    assert r.bump == pytest.approx(0.7, abs=2e-3)
    assert r.bump_signed == pytest.approx(r.bump, rel=1e-12)  # lagging: positive
    assert r.overshoot == pytest.approx(0.3, abs=2e-3)
    assert r.rms == pytest.approx(np.sqrt(np.mean(e[win] ** 2)), rel=1e-12)
    # the same signal mirrored: a "-" reversal, still lagging, still positive
    (m,) = reversal_metrics(t, -v_ref, -v_m, opts)
    assert m.direction == "-" and m.bump_signed == pytest.approx(r.bump, rel=1e-12)
    # overcompensation: the bump's sign flipped relative to the reversal is negative
    v_over = v_ref + 0.7 * np.exp(-(((t - (t_r + 0.05)) / 0.01) ** 2))
    (o,) = reversal_metrics(t, v_ref, v_over, opts)
    assert o.bump_signed == pytest.approx(-0.7, abs=2e-3)
    assert o.overshoot == pytest.approx(0.7, abs=2e-3)
    # a narrower window sees less: post 0.2 s leaves the 0.3 rad/s excursion out
    (n,) = reversal_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.2))
    assert n.overshoot < 1e-6


def test_stuck_time_counts_samples():
    dt = 1e-3
    t = np.arange(0, 1.0, dt)
    v_ref = triangle_ref(t, 0.5, 10.0)
    v_m = v_ref.copy()
    stuck = (t > 0.45) & (t < 0.58)  # the stick held 130 ms around the reversal
    v_m[stuck] = 0.0
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(pre=0.1, post=0.3,
                                                         stuck_threshold=0.1))
    # |v_ref| > 0.1 outside 0.49 < t < 0.51: 130 samples held less the 21 samples near t_r
    expected = np.count_nonzero(stuck & (np.abs(v_ref) > 0.1)) * dt
    assert expected == pytest.approx(0.109, abs=1.5e-3)
    assert r.stuck_time == pytest.approx(expected, abs=1e-12)


def test_warmup_rule_and_reduction_factor():
    dt = 1e-3
    t = np.arange(0, 8.0, dt)
    v_ref = np.sin(2 * np.pi * t / 2.0 + 0.1)  # reversals every second
    amp = 0.05 + 0.01 * np.arange(8)  # a different bump per reversal
    tr = [(k * np.pi - 0.1) / np.pi for k in range(1, 9)]
    v_m = v_ref.copy()
    for a, r in zip(amp, tr, strict=True):
        v_m -= a * np.exp(-(((t - r - 0.05) / 0.01) ** 2))
    rm = run_metrics(t, v_ref, v_m, MetricOptions(warmup=0.5))
    times = [r.t for r in rm.reversals]
    np.testing.assert_allclose(times, [r for r in tr if r - 0.1 >= 0 and r + 0.5 <= t[-1]],
                               atol=1e-6)
    warm = [r.warmup for r in rm.reversals]
    assert warm == [r < 4.0 for r in times]
    bumps = [r.bump for r in rm.reversals if not r.warmup]
    assert rm.summary["bump"]["median"] == pytest.approx(float(np.median(bumps)), rel=1e-12)
    assert rm.summary["bump"]["n"] == len(bumps) == 3  # 4.97, 5.97, 6.97 s (7.97: no room)
    base = 0.8
    assert reduction_factor(base, rm.summary["bump"]["median"]) == pytest.approx(
        base / float(np.median(bumps)), rel=1e-12)
    assert reduction_factor(base, 0.0) is None and reduction_factor(None, 1.0) is None


@pytest.mark.parametrize("model", ["coulomb", "coulomb_viscous", "static", "stribeck", "lugre"])
def test_logged_friction_torque_is_the_model(model):
    # The loop logs the friction torque (friction_now) at every sample: from the logged v
    # (and z for LuGre) by the spec's formulas; at rest the static models balance the
    # applied torque Km u up to their breakaway level (Fs with stiction, Fc without).
    from fcls_cli.loop import simulate
    from tests.conftest import make_config

    sets = [f"plant.{k}={v}" for k, v in SIDES.items()]
    r = simulate(make_config("run.duration=4", f"plant.model={model}", *sets))
    s = r.signals
    pl = {**plant(), **SIDES}
    v, F, u = s["v"], s["friction"], s["u"]
    moving = v != 0
    if model == "lugre":
        ref = np.empty_like(v)
        for i, (w, z) in enumerate(zip(v, s["z"], strict=True)):
            T = pl["Km"] * u[i]
            fc, fs, vs, s2 = (side(pl, k, w if w != 0 else T) for k in ("Fc", "Fs", "vs",
                                                                        "sigma2"))
            zdot = w - pl["sigma0"] * abs(w) * z / g_ref(w, fc, fs, vs)
            ref[i] = pl["sigma0"] * z + pl["sigma1"] * zdot + s2 * w
        np.testing.assert_allclose(F, ref, rtol=1e-9, atol=1e-15)
        return
    ref = fss_ref(v[moving], pl, model)
    np.testing.assert_allclose(F[moving], ref, rtol=1e-12, atol=0)
    assert np.count_nonzero(~moving) > 10  # the stick rests at the start and the reversals
    rest = np.flatnonzero(~moving)
    for i in rest:
        T = pl["Km"] * u[i]
        lim = side(pl, "Fs" if model in ("static", "stribeck") else "Fc", T)
        assert F[i] == pytest.approx(min(max(T, -lim), lim), rel=1e-12, abs=1e-18)


@pytest.mark.parametrize("drift, tau", [("ramp", 2.0), ("heating", 1.5)])
def test_friction_drift_and_load_torque(drift, tau):
    # model.md: Fc(t) = Fc (1 + drift(t)) (and Fs), drift a ramp (amount min(t/tau, 1)) or a
    # first-order heating curve (amount (1 - exp(-t/tau))); the load
    # tau_d = c + k (x - x0 - rate t) + A sin(2 pi f x + phi) enters the torque balance, so
    # at rest the friction balances Km u - tau_d.
    from fcls_cli.loop import simulate
    from tests.conftest import make_config

    c, k, x0, rate, amp, freq, phase = 1e-4, 2e-4, 0.3, 0.05, 6e-5, 0.7, 0.4
    r = simulate(make_config(
        "run.duration=4", "plant.model=coulomb_viscous", f"disturbances.drift={drift}",
        "disturbances.drift_amount=0.3", f"disturbances.drift_tau={tau}",
        f"disturbances.load_torque={c}", f"disturbances.spring_k={k}",
        f"disturbances.spring_x0={x0}", f"disturbances.spring_rate={rate}",
        f"disturbances.ripple_amplitude={amp}", f"disturbances.ripple_frequency={freq}",
        f"disturbances.ripple_phase={phase}"))
    s = r.signals
    t, v, x, F, u = s["t"], s["v"], s["x"], s["friction"], s["u"]
    pl = plant()
    grow = np.minimum(t / tau, 1.0) if drift == "ramp" else 1.0 - np.exp(-t / tau)
    scale = 1.0 + 0.3 * grow
    moving = v != 0
    np.testing.assert_allclose(F[moving], pl["Fc"] * scale[moving] * np.sign(v[moving])
                               + pl["sigma2"] * v[moving], rtol=1e-12)
    rest = ~moving
    assert np.count_nonzero(rest) > 10
    load = c + k * (x - x0 - rate * t) + amp * np.sin(2 * np.pi * freq * x + phase)
    T = pl["Km"] * u - load
    lim = pl["Fc"] * scale
    np.testing.assert_allclose(F[rest], np.clip(T, -lim, lim)[rest], rtol=1e-12, atol=1e-18)


def test_run_errors_per_direction_per_period_and_bootstrap():
    # metrics.md: whole-run RMS error, the error at high velocity (|v_ref| > 0.5 max|v_ref|),
    # per-direction summaries, the bump per period; the median's percentile-bootstrap
    # interval (resamples drawn with numpy.random.default_rng(seed), metrics module doc).
    from fcls_cli.metrics import bootstrap_median_ci

    dt = 1e-3
    t = np.arange(0, 8.0, dt)
    v_ref = np.sin(2 * np.pi * t / 2.0 + 0.1)
    tr = [(k * np.pi - 0.1) / np.pi for k in range(1, 9)]
    amp = [0.05, 0.09, 0.06, 0.12, 0.07, 0.15, 0.08, 0.2]
    v_m = v_ref + 0.01 * np.cos(40 * t)  # an error everywhere, also at high velocity
    for a, r in zip(amp, tr, strict=True):
        v_m -= a * np.exp(-(((t - r - 0.05) / 0.01) ** 2))
    rm = run_metrics(t, v_ref, v_m, MetricOptions(warmup=0.0))
    e = v_ref - v_m
    assert rm.rms_error == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    high = np.abs(v_ref) > 0.5 * np.max(np.abs(v_ref))
    assert rm.high_velocity_rms == pytest.approx(np.sqrt(np.mean(e[high] ** 2)), rel=1e-12)
    revs = rm.reversals
    assert [r.direction for r in revs] == ["-", "+"] * (len(revs) // 2) + ["-"] * (len(revs) % 2)
    for d in "+-":
        b = [r.bump for r in revs if r.direction == d]
        s = rm.by_direction[d]["bump"]
        assert s["median"] == pytest.approx(np.median(b), rel=1e-12)
        assert (s["min"], s["max"], s["n"]) == (min(b), max(b), len(b))
    # the bump per period (2 s): the largest bump of the reversals in each period
    per = {}
    for r in revs:
        per.setdefault(int(r.t // 2.0), []).append(r.bump)
    assert [p["bump"] for p in rm.per_period] == [max(v) for _, v in sorted(per.items())]
    # the bootstrap interval, written out
    vals = np.array([r.bump for r in revs])
    rng = np.random.default_rng(7)
    meds = np.median(vals[rng.integers(0, len(vals), size=(500, len(vals)))], axis=1)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    assert bootstrap_median_ci(vals, 0.95, 500, 7) == pytest.approx((lo, hi), rel=1e-12)
    s = rm.summary["bump"]
    assert s["q25"] == pytest.approx(np.percentile(vals, 25), rel=1e-12)
    assert s["q75"] == pytest.approx(np.percentile(vals, 75), rel=1e-12)
