"""An independent stiff reference solution of the closed loop (scipy Radau).

Used by the tests and ``make bench`` to check the fast integrator. It shares
no numerical code with :mod:`fcls_cli.model.plant` or :mod:`fcls_cli.loop`:
the PI loop is re-implemented here in plain Python and the plant is the LuGre
ODE itself, integrated by ``solve_ivp(method="Radau")`` restarted at every
sample with ``u`` held (ideal sensors, no delay, LuGre plant).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


def _side(plant, key, v):
    value = plant.get(f"{key}_{'pos' if v >= 0 else 'neg'}")
    return plant[key] if value is None else value


def lugre_rhs(plant, torque):
    """Right-hand side and Jacobian of ``[x, v, z]`` under a constant applied torque.

    ``torque(t, x, v)`` is the applied torque ``Km u - tau_d`` in N m.
    """
    J, s0, s1 = plant["J"], plant["sigma0"], plant["sigma1"]

    def parts(v):
        fc, fs, vs, s2 = (_side(plant, k, v) for k in ("Fc", "Fs", "vs", "sigma2"))
        ex = math.exp(-(v / vs) ** 2)
        g = fc + (fs - fc) * ex
        dg = (fs - fc) * ex * (-2.0 * v / vs**2)
        return g, dg, s2

    def rhs(t, y):
        x, v, z = y
        g, _, s2 = parts(v)
        zdot = v - s0 * abs(v) * z / g
        F = s0 * z + s1 * zdot + s2 * v
        return [v, (torque(t, x, v) - F) / J, zdot]

    def jac(t, y):
        x, v, z = y
        g, dg, s2 = parts(v)
        sg = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
        d_absv_g = sg / g - abs(v) * dg / g**2
        dzdv = 1.0 - s0 * z * d_absv_g
        dzdz = -s0 * abs(v) / g
        dFdv = s1 * dzdv + s2
        dFdz = s0 + s1 * dzdz
        return [[0.0, 1.0, 0.0], [0.0, -dFdv / J, -dFdz / J], [0.0, dzdv, dzdz]]

    return rhs, jac


def closed_loop_radau(cfg, v_ref, rtol=1e-10, atol=None, load=None):
    """Simulate the PI velocity loop with the LuGre plant by Radau, sample by sample.

    Parameters
    ----------
    cfg : dict
        Run configuration (plant, controller, run sections are used).
    v_ref : ndarray
        Reference velocity at each sample, rad/s.
    rtol : float
        Relative tolerance of Radau.
    atol : sequence of 3 floats, optional
        Absolute tolerances for ``x, v, z`` (default scaled to the state sizes).
    load : callable, optional
        ``tau_d(t, x, v)`` in N m.

    Returns
    -------
    dict
        ``t, x, v, z, u`` at each sample (state at the sample instant).
    """
    plant, ctrl = cfg["plant"], cfg["controller"]
    dt = 1.0 / cfg["run"]["sample_rate_hz"]
    n = len(v_ref)
    if atol is None:
        atol = [1e-12, 1e-10, 1e-16]
    K, tau_i, aw, tame = ctrl["K"], ctrl["tau_I"], ctrl["anti_windup"], ctrl["tame_I"]
    out = {k: np.zeros(n) for k in ("t", "x", "v", "z", "u")}
    y = np.zeros(3)
    integ = 0.0
    for k in range(n):
        t = k * dt
        out["t"][k], out["x"][k], out["v"][k], out["z"][k] = t, y[0], y[1], y[2]
        e = v_ref[k] - y[1]
        ufb = K * e + integ
        integ = min(max(tame * integ + K * dt / tau_i * e, -aw), aw)
        u = min(max(ufb, ctrl["u_min"]), ctrl["u_max"])
        out["u"][k] = u
        km_u = plant["Km"] * u

        def torque(tt, x, v, km_u=km_u):
            return km_u - (load(tt, x, v) if load else 0.0)

        rhs, jac = lugre_rhs(plant, torque)
        sol = solve_ivp(rhs, (t, t + dt), y, method="Radau", rtol=rtol, atol=atol, jac=jac)
        if not sol.success:
            raise RuntimeError(f"Radau failed at t = {t}: {sol.message}")
        y = sol.y[:, -1]
    return out
