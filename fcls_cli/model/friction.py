"""Friction models and their steady-state (Stribeck) curves.

Parameter vector layout shared by the compiled plant and compensators
(``P_*`` indices). Per-direction values: ``_P`` for ``v > 0``, ``_N`` for
``v < 0`` (thesis §2.1, §4.4: the rig's friction differs per direction).

Models (``MODEL_*`` codes), thesis §2.2 and spec ``model.md``:

- Coulomb: ``F = Fc sgn(v)``
- Coulomb + viscous: ``F = Fc sgn(v) + sigma2 v``
- static + Coulomb + viscous: stiction up to ``Fs``, sliding ``Fc sgn(v) + sigma2 v``
- Stribeck: ``F_ss(v) = g(v) sgn(v) + sigma2 v``,
  ``g(v) = Fc + (Fs - Fc) exp(-(|v|/vs)^2)``
- LuGre (Canudas de Wit et al., 1995): ``dz/dt = v - sigma0 |v| z / g(v)``,
  ``F = sigma0 z + sigma1 dz/dt + sigma2 v``
"""

from __future__ import annotations

import numba as nb
import numpy as np

# Parameter vector indices (plant and model-based compensators).
P_J, P_KM, P_S0, P_S1 = 0, 1, 2, 3
P_FC_P, P_FC_N, P_FS_P, P_FS_N = 4, 5, 6, 7
P_VS_P, P_VS_N, P_S2_P, P_S2_N = 8, 9, 10, 11
P_MODEL, P_INTEG, P_NSUB = 12, 13, 14
P_DRIFT_KIND, P_DRIFT_AMT, P_DRIFT_TAU = 15, 16, 17
P_TOL = 18  # adaptive sub-step tolerance (``plant.substep_tol``; 0: fixed sub-steps)
N_PLANT = 19
# ``plant.substep_tol`` when a plant dict does not give it (an older configuration, an
# identified plant); the schema's default (``config.PLANT``)
SUBSTEP_TOL = 1e-4

MODEL_LUGRE, MODEL_COULOMB, MODEL_COULOMB_VISCOUS, MODEL_STATIC, MODEL_STRIBECK = 0, 1, 2, 3, 4
MODELS = {
    "lugre": MODEL_LUGRE,
    "coulomb": MODEL_COULOMB,
    "coulomb_viscous": MODEL_COULOMB_VISCOUS,
    "static": MODEL_STATIC,
    "stribeck": MODEL_STRIBECK,
}
INTEG_EXACT, INTEG_EULER = 0, 1
INTEGRATORS = {"exact": INTEG_EXACT, "euler": INTEG_EULER}
DRIFT_NONE, DRIFT_RAMP, DRIFT_HEATING = 0, 1, 2
DRIFTS = {"none": DRIFT_NONE, "ramp": DRIFT_RAMP, "heating": DRIFT_HEATING}


@nb.njit(cache=True)
def direction_params(p, v, scale):
    """Return ``(Fc, Fs, vs, sigma2)`` for the direction of ``v`` (``v >= 0``: positive).

    ``scale`` multiplies ``Fc`` and ``Fs`` (friction drift, model.md).
    """
    if v >= 0.0:
        return p[P_FC_P] * scale, p[P_FS_P] * scale, p[P_VS_P], p[P_S2_P]
    return p[P_FC_N] * scale, p[P_FS_N] * scale, p[P_VS_N], p[P_S2_N]


@nb.njit(cache=True)
def stribeck_g(absv, fc, fs, vs):
    """``g(v) = Fc + (Fs - Fc) exp(-(|v|/vs)^2)`` (thesis eq. 2.x / 3.22)."""
    r = absv / vs
    return fc + (fs - fc) * np.exp(-r * r)


@nb.njit(cache=True)
def sliding_level(model, absv, fc, fs, vs):
    """Level of the sign-dependent friction while sliding at speed ``absv``."""
    if model == MODEL_STRIBECK or model == MODEL_LUGRE:
        return stribeck_g(absv, fc, fs, vs)
    return fc


@nb.njit(cache=True)
def breakaway_level(model, fc, fs):
    """Largest friction torque available at rest (stiction)."""
    if model == MODEL_STATIC or model == MODEL_STRIBECK:
        return fs
    return fc


def pack(plant):
    """Pack a plant config dict (``config.plant``) into the compiled parameter vector.

    Parameters
    ----------
    plant : dict
        Validated ``[plant]`` section; per-direction keys that are ``None``
        fall back to the symmetric value.
    """
    p = np.zeros(N_PLANT)

    def side(key, suffix):
        value = plant.get(f"{key}_{suffix}")
        return plant[key] if value is None else value

    p[P_J] = plant["J"]
    p[P_KM] = plant["Km"]
    p[P_S0] = plant["sigma0"]
    p[P_S1] = plant["sigma1"]
    p[P_FC_P], p[P_FC_N] = side("Fc", "pos"), side("Fc", "neg")
    p[P_FS_P], p[P_FS_N] = side("Fs", "pos"), side("Fs", "neg")
    p[P_VS_P], p[P_VS_N] = side("vs", "pos"), side("vs", "neg")
    p[P_S2_P], p[P_S2_N] = side("sigma2", "pos"), side("sigma2", "neg")
    p[P_MODEL] = MODELS[plant["model"]]
    p[P_INTEG] = INTEGRATORS[plant["integrator"]]
    p[P_NSUB] = plant["substeps"]
    tol = plant.get("substep_tol")
    p[P_TOL] = SUBSTEP_TOL if tol is None else tol
    return p


def steady_state(v, plant):
    """Steady-state friction torque ``F_ss(v)`` in N m (the Stribeck curve).

    For LuGre this is the closed form its state settles to at constant ``v``:
    ``z_ss = g(v) sgn(v) / sigma0`` so ``F = g(v) sgn(v) + sigma2 v``.

    Parameters
    ----------
    v : array_like
        Velocity in rad/s.
    plant : dict
        ``[plant]`` section (or any mapping with the same keys).
    """
    p = pack(plant) if isinstance(plant, dict) else np.asarray(plant, dtype=float)
    v = np.asarray(v, dtype=float)
    out = np.empty_like(v)
    flat_v, flat_o = v.reshape(-1), out.reshape(-1)
    model = int(p[P_MODEL])
    for i, vi in enumerate(flat_v):
        fc, fs, vs, s2 = direction_params(p, vi, 1.0)
        if vi == 0.0:
            flat_o[i] = 0.0
            continue
        level = sliding_level(model, abs(vi), fc, fs, vs)
        viscous = 0.0 if model == MODEL_COULOMB else s2 * vi
        flat_o[i] = level * np.sign(vi) + viscous
    return out


def bristle_bound(plant):
    """The LuGre bound ``|z| <= Fs / sigma0`` (largest per-direction ``Fs``), rad."""
    fs = max(v for v in (plant["Fs"], plant.get("Fs_pos"), plant.get("Fs_neg")) if v is not None)
    return fs / plant["sigma0"]
