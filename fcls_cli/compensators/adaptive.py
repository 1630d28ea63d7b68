"""Adaptive compensators: Coulomb (Friedland & Park 1992), LuGre(1), LuGre(4) (Panteley 1998).

Thesis §3.2-3.4 and §4.4-4.6; spec compensators.md. The observers see the
measured velocity ``v_m``; the friction model they drive is evaluated at
``v_src`` (``v_ref`` in feed-forward mode, the thesis's choice, or ``v_m``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fcls_cli.compensators.base import (
    COMP_SIG,
    IN_AREF,
    IN_DT,
    IN_VM,
    IN_VREF,
    IN_XM,
    IN_XREF,
    Compensator,
    feedback_part,
)
from fcls_cli.compensators.common import MODE, NOMINAL, fp_increment, nominal_plant, relay, sgn
from fcls_cli.model import friction
from fcls_cli.model.friction import N_PLANT, direction_params, stribeck_g
from fcls_cli.schema import Param

# ---------------------------------------------------------------- coulomb
# p: observer and options
C_K, C_MU, C_B, C_TANH, C_MARGIN, C_TWO, C_VISC, C_KV, C_MODE, C_VEPS = range(10)
# s: estimates and the previous observer velocity
CS_APOS, CS_ANEG, CS_C, CS_VPREV = range(4)


@njit(COMP_SIG, cache=True)
def coulomb_kernel(p, s, inp, tr):
    """Adaptive Coulomb ``u = a_hat s(v_src) (+ c_hat v_src)``, thesis eq. 3.14-3.17."""
    vsrc = inp[IN_VREF] if p[C_MODE] == 0.0 else inp[IN_VM]
    two = p[C_TWO] != 0.0
    a_use = s[CS_ANEG] if (two and vsrc < 0.0) else s[CS_APOS]
    u = a_use * relay(vsrc, p[C_TANH])  # f(v, a_hat) = a_hat s(v)
    if p[C_VISC] != 0.0:
        u += s[CS_C] * vsrc  # adjustment 4: f += c_hat v
    tr[0], tr[1], tr[2], tr[3] = a_use, s[CS_APOS], s[CS_ANEG] if two else s[CS_APOS], s[CS_C]
    # observer update, on the measured velocity (limited update: only |v_ref| < margin)
    v = inp[IN_VM]
    vp = s[CS_VPREV]
    s[CS_VPREV] = v
    margin = p[C_MARGIN]
    if margin > 0.0 and abs(inp[IN_VREF]) >= margin:
        return u  # hold a_hat outside the margin (adjustment 2)
    k, mu, b, dt, veps = p[C_K], p[C_MU], p[C_B], inp[IN_DT], p[C_VEPS]
    ufb = feedback_part(inp, u)
    if two and v * vp < 0.0:
        # the direction changed: each direction's k|v|^mu term returns to zero separately
        new, old = (CS_APOS, CS_ANEG) if v > 0.0 else (CS_ANEG, CS_APOS)
        s[new] += fp_increment(k, mu, b, v, 0.0, ufb, dt, veps)
        s[old] += k * abs(vp) ** mu
    else:
        idx = CS_ANEG if (two and (v < 0.0 or (v == 0.0 and vp < 0.0))) else CS_APOS
        s[idx] += fp_increment(k, mu, b, v, vp, ufb, dt, veps)
    if p[C_VISC] != 0.0:
        # the same observer form for c in f = a sgn(v) + c v: g'(v) phi(v) = mu |v|^mu >= 0
        s[CS_C] += fp_increment(p[C_KV], mu, b, v, vp, ufb, dt, veps)
    return u


class CoulombCompensator(Compensator):
    """Adaptive Coulomb compensator with the thesis's four adjustments as options."""

    name = "coulomb"
    family = "adaptive"
    doc = "adaptive Coulomb friction (Friedland & Park 1992), thesis §3.2, §4.4"
    params = (
        Param("k", float, 2e-4, "V/(rad/s)^mu", "observer gain (thesis 1e-6, sped up; see docs)",
              low=0.0, strict_low=True),
        Param("mu", float, 0.5, "", "observer exponent", low=0.0, strict_low=True),
        Param("a_init", float, 0.0, "V", "initial a_hat (both directions)"),
        Param("tanh_gain", float, 0.0, "s/rad", "tanh(k v) instead of sgn(v); 0 = relay",
              low=0.0),
        Param("margin", float, 0.0, "rad/s", "adapt only while |v_ref| < margin; 0 = always",
              low=0.0),
        Param("two_directions", bool, False, "", "separate estimates for v > 0 and v < 0"),
        Param("viscous", bool, False, "", "extra observer for viscous friction c_hat v"),
        Param("k_viscous", float, 2e-5, "V s/rad/(rad/s)^mu", "viscous observer gain", low=0.0),
        Param("c_init", float, 0.0, "V s/rad", "initial c_hat"),
        Param("v_eps", float, 0.05, "rad/s", "guard of |v|^(mu-1) near v = 0", low=0.0,
              strict_low=True),
        MODE,
    )
    trace = (("a_hat", "V"), ("a_hat_pos", "V"), ("a_hat_neg", "V"), ("c_hat", "V s/rad"))
    kernel = staticmethod(coulomb_kernel)

    def pack(self):
        v = self.values
        p = np.zeros(10)
        p[C_K], p[C_MU], p[C_B] = v["k"], v["mu"], self.plant["Km"] / self.plant["J"]
        p[C_TANH], p[C_MARGIN] = v["tanh_gain"], v["margin"]
        p[C_TWO], p[C_VISC], p[C_KV] = float(v["two_directions"]), float(v["viscous"]), \
            v["k_viscous"]
        p[C_MODE] = 0.0 if v["mode"] == "feedforward" else 1.0
        p[C_VEPS] = v["v_eps"]
        s = np.array([v["a_init"], v["a_init"], v["c_init"], 0.0])
        return p, s

    def final_state(self, s):
        return {"a_hat_pos": s[CS_APOS:CS_APOS + 1], "a_hat_neg": s[CS_ANEG:CS_ANEG + 1],
                "c_hat": s[CS_C:CS_C + 1]}


# ---------------------------------------------------------------- lugre1
# p: [nominal plant vector ..., observer and options]
L_K, L_MU, L_B, L_MARGIN, L_MODE, L_NAIVE, L_VEPS, L_SUB = (N_PLANT + i for i in range(8))
LS_A, LS_Z, LS_VPREV = range(3)


@njit(cache=True)
def lugre_model_step(p, z, v, dt, naive, nsub):
    """Friction torque of the compensator's own LuGre model, and its next bristle state.

    ``F = sigma0 z + sigma1 dz/dt + sigma2 v`` at this sample (thesis eq. 3.22); then
    ``z`` is advanced over ``dt`` with ``v`` held: forward Euler (``naive``, the rig's
    failing integration, thesis §4.5) or the exact update
    ``z(t+h) = z_ss + (z - z_ss) exp(-sigma0 |v| h / g(v))`` (spec model.md).
    """
    s0, s1 = p[friction.P_S0], p[friction.P_S1]
    fc, fs, vs, s2 = direction_params(p, v, 1.0)
    g = stribeck_g(abs(v), fc, fs, vs)
    zdot = v - s0 * abs(v) * z / g
    F = s0 * z + s1 * zdot + s2 * v
    if naive:
        h = dt / nsub
        for _ in range(nsub):
            z += h * (v - s0 * abs(v) * z / g)
        return F, z
    if v == 0.0:
        return F, z
    zss = g * sgn(v) / s0
    return F, zss + (z - zss) * math.exp(-s0 * abs(v) * dt / g)


@njit(COMP_SIG, cache=True)
def lugre1_kernel(p, s, inp, tr):
    """One-parameter adaptive LuGre ``u = a_hat F_LuGre(v_src)`` (thesis eq. 3.21)."""
    vsrc = inp[IN_VREF] if p[L_MODE] == 0.0 else inp[IN_VM]
    F, znext = lugre_model_step(p, s[LS_Z], vsrc, inp[IN_DT], p[L_NAIVE] != 0.0,
                                int(p[L_SUB]))
    u = s[LS_A] * F
    tr[0], tr[1], tr[2] = s[LS_A], s[LS_Z], F
    s[LS_Z] = znext
    v = inp[IN_VM]
    vp = s[LS_VPREV]
    s[LS_VPREV] = v
    if p[L_MARGIN] > 0.0 and abs(inp[IN_VREF]) >= p[L_MARGIN]:
        return u
    s[LS_A] += fp_increment(p[L_K], p[L_MU], p[L_B], v, vp, feedback_part(inp, u),
                            inp[IN_DT], p[L_VEPS])
    return u


class LuGre1Compensator(Compensator):
    """Coulomb observer with the relay replaced by a nominal LuGre model."""

    name = "lugre1"
    family = "adaptive"
    doc = "one-parameter adaptive LuGre, thesis §3.3, §4.5 (naive or exact internal model)"
    params = (
        Param("k", float, 0.2, "V/(N m)/(rad/s)^mu", "observer gain (see docs); 0 = adaptation "
              "off", low=0.0),
        Param("mu", float, 0.5, "", "observer exponent", low=0.0, strict_low=True),
        Param("a_init", float, None, "V/(N m)", "initial a_hat (default 1/Km: 6.25)",
              optional=True),
        Param("margin", float, 0.0, "rad/s", "adapt only while |v_ref| < margin; 0 = always",
              low=0.0),
        Param("integration", str, "exact", "", "internal LuGre: exact, or naive forward Euler",
              choices=("exact", "naive")),
        Param("naive_substeps", int, 1, "", "forward-Euler sub-steps of the naive model",
              low=1, high=10000),
        Param("v_eps", float, 0.05, "rad/s", "guard of |v|^(mu-1) near v = 0", low=0.0,
              strict_low=True),
        MODE,
        *NOMINAL,
    )
    trace = (("a_hat", "V/(N m)"), ("z_hat", "rad"), ("F_hat", "N m"))
    kernel = staticmethod(lugre1_kernel)

    def pack(self):
        v = self.values
        base = friction.pack(nominal_plant(v, self.plant))
        p = np.zeros(N_PLANT + 8)
        p[:N_PLANT] = base
        p[L_K], p[L_MU], p[L_B] = v["k"], v["mu"], self.plant["Km"] / self.plant["J"]
        p[L_MARGIN] = v["margin"]
        p[L_MODE] = 0.0 if v["mode"] == "feedforward" else 1.0
        p[L_NAIVE] = 1.0 if v["integration"] == "naive" else 0.0
        p[L_VEPS], p[L_SUB] = v["v_eps"], v["naive_substeps"]
        a0 = 1.0 / self.plant["Km"] if v["a_init"] is None else v["a_init"]
        return p, np.array([a0, 0.0, 0.0])

    def final_state(self, s):
        return {"a_hat": s[LS_A:LS_A + 1], "z_hat": s[LS_Z:LS_Z + 1]}


# ---------------------------------------------------------------- lugre4
G_LAMBDA, G_KD, G_KM, G_RELAY, G_BL, G_DEAD, G_LEAK, G_REFV = range(8)
G_GAMMA, G_TH0, G_THMIN, G_THMAX = 8, 12, 16, 20
N_G = 24


@njit(COMP_SIG, cache=True)
def lugre4_kernel(p, s, inp, tr):
    """Adaptive LuGre after Panteley, Ortega & Gafvert (1998), thesis eq. 3.37-3.39.

    ``d = dx_err/dt + lambda x_err``, ``Phi = [a_ref - lambda dx_err/dt, v, -sgn(d),
    -|v| sgn(d)]``, ``u = (-K_d d + Phi theta) / Km``, ``dtheta/dt = -Gamma Phi^T d``.
    Robust options: boundary layer on ``sgn(d)``, dead zone and leakage in the update,
    projection onto ``[theta_min, theta_max]``, ``v_ref`` in the regressor.
    """
    lam = p[G_LAMBDA]
    xe = inp[IN_XM] - inp[IN_XREF]
    dxe = inp[IN_VM] - inp[IN_VREF]
    d = dxe + lam * xe
    v = inp[IN_VREF] if p[G_REFV] != 0.0 else inp[IN_VM]
    if p[G_BL] > 0.0:
        sd = min(max(d / p[G_BL], -1.0), 1.0)  # boundary layer: saturation instead of relay
    else:
        sd = relay(d, p[G_RELAY])
    phi0 = inp[IN_AREF] - lam * dxe
    phi1 = v
    phi2 = -sd
    phi3 = -abs(v) * sd
    torque = -p[G_KD] * d + phi0 * s[0] + phi1 * s[1] + phi2 * s[2] + phi3 * s[3]
    tr[0], tr[1], tr[2], tr[3], tr[4] = s[0], s[1], s[2], s[3], d
    if abs(d) > p[G_DEAD]:
        dt = inp[IN_DT]
        phis = (phi0, phi1, phi2, phi3)
        for i in range(4):
            th = s[i] - dt * p[G_GAMMA + i] * phis[i] * d
            th -= dt * p[G_LEAK] * (s[i] - p[G_TH0 + i])  # leakage towards theta_init
            s[i] = min(max(th, p[G_THMIN + i]), p[G_THMAX + i])  # projection
    return torque / p[G_KM]


class LuGre4Compensator(Compensator):
    """Panteley, Ortega & Gafvert (1998) as published (sampled at the loop rate)."""

    name = "lugre4"
    family = "adaptive"
    doc = "adaptive LuGre (Panteley, Ortega & Gafvert 1998) as published, thesis §3.4, §4.6"
    robust_defaults = False
    params = (
        Param("lambda", float, 1.0, "1/s", "sliding-variable pole", low=0.0),
        Param("Kd", float, 0.0, "N m s/rad", "feedback gain on d (the PI loop runs too)",
              low=0.0),
        Param("gamma", float, 1e-4, "", "adaptation gain Gamma = gamma I", low=0.0),
        *(Param(f"gamma{i}", float, None, "", f"adaptation gain of theta{i} (default gamma)",
                low=0.0, optional=True) for i in range(1, 5)),
        Param("relay_gain", float, 1000.0, "s/rad", "tanh(gain d) for sgn(d); 0 = relay",
              low=0.0),
        Param("boundary", float, 0.0, "rad/s", "boundary layer on sgn(d): sat(d/boundary); "
              "none = 2 dt Fs / J (a per-sample loop gain of 1/2)", low=0.0, optional=True),
        Param("dead_zone", float, 0.0, "rad/s", "no adaptation while |d| <= dead_zone",
              low=0.0),
        Param("leakage", float, 0.0, "1/s", "leakage of theta towards theta_init", low=0.0),
        Param("theta_bound", float, 0.0, "",
              "project theta onto [0, theta_bound * |theta_init|]; 0 = no projection",
              low=0.0),
        Param("reference_velocity", bool, False, "", "use v_ref instead of v_m in Phi"),
        *(Param(f"theta{i}_init", float, None, u, f"initial theta{i} (default from the plant)",
                optional=True)
          for i, u in ((1, "kg m^2"), (2, "N m s/rad"), (3, "N m"), (4, "N m s/rad"))),
    )
    trace = (("theta1", "kg m^2"), ("theta2", "N m s/rad"), ("theta3", "N m"),
             ("theta4", "N m s/rad"), ("d", "rad/s"))
    kernel = staticmethod(lugre4_kernel)

    def default_theta(self):
        """``[J, sigma1 + sigma2, Fs, sigma1 Fs / Fc]`` of the plant (spec compensators.md)."""
        pl = self.plant
        fc = pl["Fc"] if pl["Fc"] > 0 else 1e-300
        return [pl["J"], pl["sigma1"] + pl["sigma2"], pl["Fs"], pl["sigma1"] * pl["Fs"] / fc]

    def theta_init(self):
        """The default initial parameters, or the given values."""
        default = self.default_theta()
        return np.array([default[i] if self.values[f"theta{i + 1}_init"] is None
                         else self.values[f"theta{i + 1}_init"] for i in range(4)])

    def pack(self):
        v = self.values
        p = np.zeros(N_G)
        p[G_LAMBDA], p[G_KD], p[G_KM] = v["lambda"], v["Kd"], self.plant["Km"]
        boundary = v["boundary"]
        if boundary is None:
            # the saturated relay theta3 sat(d/phi) has gain theta3/phi on d; sampled at dt its
            # per-sample loop gain dt theta3 / (phi J) must stay well below 2: choose 1/2
            boundary = 2.0 * self.dt * self.plant["Fs"] / self.plant["J"]
        p[G_RELAY], p[G_BL], p[G_DEAD], p[G_LEAK] = (v["relay_gain"], boundary,
                                                     v["dead_zone"], v["leakage"])
        p[G_REFV] = float(v["reference_velocity"])
        for i in range(4):
            g = v[f"gamma{i + 1}"]
            p[G_GAMMA + i] = v["gamma"] if g is None else g
        th0 = self.theta_init()
        p[G_TH0:G_TH0 + 4] = th0
        if v["theta_bound"] > 0.0:
            p[G_THMIN:G_THMIN + 4] = 0.0
            p[G_THMAX:G_THMAX + 4] = v["theta_bound"] * np.abs(th0)
        else:
            p[G_THMIN:G_THMIN + 4] = -np.inf
            p[G_THMAX:G_THMAX + 4] = np.inf
        return p, th0.copy()

    def final_state(self, s):
        return {"theta": s[:4].copy()}


class LuGre4RobustCompensator(LuGre4Compensator):
    """LuGre(4) with the fixes for a sampled, noisy loop (spec: a robust variant).

    The published law feeds ``(sigma1 + sigma2) v`` forward and relies on an ideal
    relay ``-theta4 |v| sgn(d)`` to take ``sigma1 v`` back out; sampled at 1 kHz that
    relay chatters, and on a noisy ``d`` the update drives theta3 and theta4 up for
    ever (thesis Figures 4-25..4-28). Defaults here:

    - ``theta2_init = sigma2`` (the steady-sliding viscous slope, as the rig's own
      theta_init did) and no ``|v| sgn(d)`` term (``theta4 = 0``, ``gamma4 = 0``);
    - the regressor uses ``v_ref`` (no relay on tacho noise);
    - a boundary layer on ``sgn(d)`` sized for the sampling rate, ``2 dt Fs / J`` (the
      saturated relay's per-sample loop gain ``dt theta3 / (boundary J)`` is then 1/2,
      where a thinner layer chatters: 0.2 rad/s on ``spreeuwers1999`` gives 3.6);
    - no adaptation inside a dead zone ``|d| <= 0.05`` rad/s, a leakage of
      0.01 1/s towards theta_init, and a projection onto ``[0, 3 |theta_init|]``.
    """

    name = "lugre4_robust"
    doc = "LuGre(4) with boundary layer, dead zone, leakage, projection (robust variant)"
    params = tuple(
        Param(p.name, p.kind, {"boundary": None, "dead_zone": 0.05, "leakage": 0.01,
                               "theta_bound": 3.0, "reference_velocity": True,
                               "relay_gain": 0.0, "gamma4": 0.0}.get(p.name, p.default),
              p.units, p.doc, p.low, p.high, p.strict_low, p.choices, p.optional)
        for p in LuGre4Compensator.params)

    def default_theta(self):
        """``[J, sigma2, Fs, 0]``: the steady-sliding friction, no |v| sgn(d) term."""
        pl = self.plant
        return [pl["J"], pl["sigma2"], pl["Fs"], 0.0]
