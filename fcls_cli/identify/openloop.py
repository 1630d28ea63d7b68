"""The plant driven by the logged torque: slips for vs, and the fit of every log.

A rig's log records the torque it applied (``u``), whatever controller computed it.
So the plant can be re-simulated open loop with the logged ``u`` held per sample,
without knowing the controller:

- :class:`OpenLoopSlips`: every slip that starts from a stuck state (position
  constant, the bristles holding the torque, ``z = Km u / sigma0``) is simulated over
  the slip and compared with the logged encoder position. The slips' error has its
  minimum at the plant's (Fs, vs); with Fs(vs) from the ramps' breakaway moments it is
  minimised over vs alone (same interface as :class:`.shooting.SlipWindows`).
- :func:`fit_windows`: the identified plant over windows of ``FIT_WINDOW_S`` that each
  restart from the logged state (the first from the run's start), NRMSE of velocity
  against the smoothed log: the ``[fit]`` of logs whose experiment cannot be repeated.
"""

from __future__ import annotations

import math

import numpy as np

from fcls_cli.model import friction
from fcls_cli.model.plant import N_LOAD, builtin_load, open_loop

STUCK_SAMPLES = 10  # a stuck state lasts this many samples ...
STUCK_COUNTS = 1  # ... within this many encoder counts
MAX_SLIP_S = 0.2  # a slip window ends when the stick is stuck again, or after this long
END_PAD = 5  # samples kept after the slip re-sticks
KEEP_FRACTION = 0.8  # the error is the mean over the best-fitting slips
MIN_SLIPS = 3
FIT_WINDOW_S = 0.5


def _pack(plant):
    """The compiled parameter vector of ``plant`` (model, integrator, sub-steps defaulted)."""
    full = {"model": "lugre", "integrator": "exact", "substeps": 20, "vs_pos": None,
            "vs_neg": None, "sigma2_pos": None, "sigma2_neg": None}
    full.update(plant)
    return friction.pack(full)


def _z_at_rest(plant, T):
    """The bristle deflection that holds torque ``T`` at rest (within the LuGre bound)."""
    s0 = plant["sigma0"]
    lim = max(plant.get("Fs_pos") or plant["Fs"], plant.get("Fs_neg") or plant["Fs"]) / s0
    return min(max(T / s0, -lim), lim)


def stuck_mask(x_m, v, resolution, dt):
    """Samples that end a stuck run of ``STUCK_SAMPLES``: velocity small, encoder still.

    Small: below 2 % of the run's speed (its 99th percentile) or two counts over the
    run; still: the encoder spans at most ``STUCK_COUNTS`` counts plus what that speed
    would travel.
    """
    from numpy.lib.stride_tricks import sliding_window_view

    n = len(x_m)
    w = STUCK_SAMPLES
    if n <= w:
        return np.zeros(n, bool)
    vmax = float(np.quantile(np.abs(v), 0.99)) or 1.0
    vthr = max(0.02 * vmax, 2.0 * resolution / (w * dt))
    slow = np.abs(v) < vthr
    slow_run = np.convolve(slow.astype(float), np.ones(w), mode="full")[:n] >= w - 0.5
    win = sliding_window_view(np.asarray(x_m, float), w)
    span = win.max(axis=1) - win.min(axis=1)
    still = np.zeros(n, bool)
    still[w - 1:] = span <= STUCK_COUNTS * resolution + vthr * w * dt
    return slow_run & still


class OpenLoopSlips:
    """The slips from stuck states in some runs, re-simulated open loop with the logged u.

    Parameters
    ----------
    runs : list of pipeline.Experiment
        Conditioned runs (any controller; ``u`` is the applied torque, held per sample).
    km : float
    """

    def __init__(self, runs, km):
        self.km = km
        self.items = []  # (run, k0, k1)
        for e in runs:
            s = e.log.signals
            dt = float(s["t"][1] - s["t"][0])
            n = len(s["t"])
            held = stuck_mask(s["x_m"], e.v, e.resolution, dt)
            max_n = int(MAX_SLIP_S / dt)
            k = 1
            while k < n - 2:
                if held[k] and not held[k + 1]:
                    j = k + 1
                    while j < n - 1 and j - k < max_n and not held[j]:
                        j += 1
                    # the re-stick shows only STUCK_SAMPLES later: end there, plus a few
                    j = min(n, j - STUCK_SAMPLES + END_PAD + 1) if held[j] else j + 1
                    if j - k > 5:
                        self.items.append((e, k, j))
                    k = j
                k += 1
        if len(self.items) < MIN_SLIPS:
            raise ValueError(f"only {len(self.items)} slips from a stuck state (need "
                             f"{MIN_SLIPS})")
        self.windows = [(k0, k1) for _, k0, k1 in self.items]
        # a clean velocity sensor: compare velocity (sharper); else the encoder position
        self.by_position = any(e.noisy for e, _, _ in self.items)
        if self.by_position:
            ref = [e.log.signals["x_m"][a:b] - e.log.signals["x_m"][a] for e, a, b in self.items]
        else:
            ref = [e.v[a:b] for e, a, b in self.items]
        self.scale = max(float(np.mean(np.concatenate(ref) ** 2)), 1e-30)
        self._lp = np.zeros(N_LOAD)

    def errors(self, plant):
        """Mean squared error per slip, relative to the slips' mean square.

        In velocity (the smoothed estimate) where every run's velocity sensor is clean,
        else in encoder position (relative to the slips' mean square travel).
        """
        p = _pack(plant)
        out = np.empty(len(self.items))
        for i, (e, k0, k1) in enumerate(self.items):
            s = e.log.signals
            dt = float(s["t"][1] - s["t"][0])
            u = np.ascontiguousarray(s["u"][k0:k1], dtype=float)
            st = np.array([s["x_m"][k0], 0.0, _z_at_rest(plant, self.km * s["u"][k0 - 1]), 0.0])
            sim = np.zeros((k1 - k0, 3))
            open_loop(p, u, dt, builtin_load, self._lp, st, sim)
            err = (sim[:, 0] - s["x_m"][k0:k1]) if self.by_position else (sim[:, 1] - e.v[k0:k1])
            out[i] = float(np.mean(err * err)) if np.all(np.isfinite(err)) else np.inf
        return out / self.scale

    def aggregate(self, errors):
        """Mean of the best-fitting KEEP_FRACTION of the slips (inf if any diverged)."""
        e = np.asarray(errors, float)
        if not np.all(np.isfinite(e)):
            return math.inf
        keep = max(1, int(round(KEEP_FRACTION * len(e))))
        return float(np.mean(np.sort(e)[:keep]))

    def cost(self, plant):
        """The slips' error at ``plant``."""
        return self.aggregate(self.errors(plant))


def fit_windows(e, plant, km, window_s=FIT_WINDOW_S):
    """NRMSE of velocity of the plant driven by the logged u, restarted every window.

    Each window starts from the smoothed logged state (position, velocity) with the
    bristles at their steady state for that velocity (``g(v) sgn(v) / sigma0``), or
    holding the torque if the stick is at rest. Returns ``(nrmse_v, windows)``.
    """
    s = e.log.signals
    dt = float(s["t"][1] - s["t"][0])
    n = len(s["t"])
    p = _pack(plant)
    lp = np.zeros(N_LOAD)
    w = max(10, int(round(window_s / dt)))
    sim_v = np.empty(n)
    s0 = plant["sigma0"]
    for k0 in range(0, n, w):
        k1 = min(n, k0 + w)
        v0 = float(e.v[k0])
        if abs(v0) < 1e-9:
            z0 = _z_at_rest(plant, km * s["u"][max(k0 - 1, 0)])
        else:
            d = "pos" if v0 > 0 else "neg"
            fc = plant.get(f"Fc_{d}") or plant["Fc"]
            fs = plant.get(f"Fs_{d}") or plant["Fs"]
            g = fc + (fs - fc) * math.exp(-(v0 / plant["vs"]) ** 2)
            z0 = math.copysign(g / s0, v0)
        st = np.array([float(e.x[k0]), v0, z0, 0.0])
        sim = np.zeros((k1 - k0, 3))
        open_loop(p, np.ascontiguousarray(s["u"][k0:k1], dtype=float), dt, builtin_load, lp,
                  st, sim)
        sim_v[k0:k1] = sim[:, 1]
    ref = e.v
    err = sim_v - ref
    if not np.all(np.isfinite(err)):
        return math.inf, int(math.ceil(n / w))
    denom = float(np.sqrt(np.mean(ref ** 2))) or 1.0
    return float(np.sqrt(np.mean(err ** 2)) / denom), int(math.ceil(n / w))
