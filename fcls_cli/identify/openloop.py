"""The plant driven by the logged torque: slips for vs, and the fit of every log.

A rig's log records the torque it applied (``u``), whatever controller computed it.
So the plant can be re-simulated open loop with the logged ``u`` held per sample,
without knowing the controller:

- :class:`OpenLoopSlips`: every slip that starts from a stuck state (position
  constant, the bristles holding the torque, ``z = Km u / sigma0``) is simulated over
  the slip, and the moments at which it passes a quarter, half and three quarters of
  the logged travel are compared with the logged ones. The slips' error has its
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
MAX_SLIP_S = 0.8  # a slip is followed until the next stuck state (plus a margin) or this long
SLIP_MARGIN_S = 0.2  # s followed past the next stuck state
MIN_TRAVEL_COUNTS = 20  # a creep that travels less than this is not a slip
TRAVEL_FRACTIONS = (0.25, 0.5, 0.75)  # the slip's travel is timed at these fractions
KEEP_FRACTION = 0.8  # the error is the mean over the best-fitting slips
MIN_SLIPS = 3
MAX_SLIPS = 120  # slips simulated at most (every k-th of them: spread over all the runs)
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


def stuck_mask(x_m, v, resolution, dt, trust_velocity=True):
    """Samples that end a stuck run of ``STUCK_SAMPLES``: velocity small, encoder still.

    Small: below 2 % of the run's speed (its 99th percentile) or two counts over the
    run; still: the encoder spans at most ``STUCK_COUNTS`` counts plus what that speed
    would travel. With ``trust_velocity=False`` (a noisy velocity sensor, whose estimate
    is never small) the encoder alone decides.
    """
    from numpy.lib.stride_tricks import sliding_window_view

    n = len(x_m)
    w = STUCK_SAMPLES
    if n <= w:
        return np.zeros(n, bool)
    vmax = float(np.quantile(np.abs(v), 0.99)) or 1.0
    vthr = max(0.02 * vmax, 2.0 * resolution / (w * dt))
    if trust_velocity:
        slow = np.abs(v) < vthr
        slow_run = np.convolve(slow.astype(float), np.ones(w), mode="full")[:n] >= w - 0.5
        allow = STUCK_COUNTS * resolution + vthr * w * dt
    else:
        slow_run = np.ones(n, bool)
        allow = STUCK_COUNTS * resolution
    win = sliding_window_view(np.asarray(x_m, float), w)
    span = win.max(axis=1) - win.min(axis=1)
    still = np.zeros(n, bool)
    still[w - 1:] = span <= allow
    return slow_run & still


def _crossing(x, level):
    """The fractional sample index where ``x`` first exceeds ``level`` (None if never)."""
    i = np.flatnonzero(x > level)
    if not len(i):
        return None
    i = int(i[0])
    if i == 0:
        return 0.0
    return i - 1 + (level - x[i - 1]) / (x[i] - x[i - 1])  # linear between the samples


class OpenLoopSlips:
    """The slips from stuck states in some runs, re-simulated open loop with the logged u.

    Each slip starts at the last sample of a stuck state (encoder still; the bristles
    holding the logged torque, ``z = Km u / sigma0``) and is followed until the next
    stuck state plus ``SLIP_MARGIN_S`` (at most ``MAX_SLIP_S``). Its error is *when* the
    stick travels: the times at which the simulated position passes
    ``TRAVEL_FRACTIONS`` of the logged slip's travel, against the logged times, relative
    to the slip's length. Open loop, a position error is a poor measure: the logged
    torque came from a controller that reacted to the real motion, so a slip simulated a
    few samples early or late drifts away, and its position error no longer depends on
    the friction. The moments of travel do: the stick lingers near ``vs`` before it
    accelerates (slower for a larger vs), and the breakaway moment is set by Fs.

    Parameters
    ----------
    runs : list of pipeline.Experiment
        Conditioned runs (any controller; ``u`` is the applied torque, held per sample).
    km : float
    """

    def __init__(self, runs, km):
        self.km = km
        self.items = []  # (run, k0, k1, direction, travel, logged crossing times)
        for e in runs:
            s = e.log.signals
            dt = float(s["t"][1] - s["t"][0])
            n = len(s["t"])
            x_m = np.asarray(s["x_m"], float)
            held = stuck_mask(x_m, e.v, e.resolution, dt, trust_velocity=not e.noisy)
            starts = np.flatnonzero(held[:-1] & ~held[1:])
            starts = starts[starts >= 1]
            max_n, pad = int(MAX_SLIP_S / dt), int(SLIP_MARGIN_S / dt)
            res = e.resolution if e.resolution > 0 else 1e-6
            for j, k0 in enumerate(starts):
                nxt = int(starts[j + 1]) if j + 1 < len(starts) else n
                k1 = int(min(n, k0 + max_n, nxt + pad))
                if k1 - k0 < 10:
                    continue
                rel = x_m[k0:k1] - x_m[k0]
                d = float(np.sign(rel[int(np.argmax(np.abs(rel)))]))
                travel = float(np.max(d * rel))
                if travel < MIN_TRAVEL_COUNTS * res:
                    continue
                logged = [_crossing(d * rel, f * travel) for f in TRAVEL_FRACTIONS]
                # simulated no further than twice the logged moments (later is "late")
                k1 = min(k1, k0 + int(math.ceil(2.0 * max(logged))) + 10)
                self.items.append((e, int(k0), int(k1), d, travel, logged))
        if len(self.items) > MAX_SLIPS:
            step = len(self.items) / MAX_SLIPS
            self.items = [self.items[int(i * step)] for i in range(MAX_SLIPS)]
        if len(self.items) < MIN_SLIPS:
            raise ValueError(f"only {len(self.items)} slips from a stuck state (need "
                             f"{MIN_SLIPS})")
        self.windows = [(k0, k1) for _, k0, k1, *_ in self.items]
        self.by_position = True
        self._lp = np.zeros(N_LOAD)

    def errors(self, plant):
        """Per slip: mean squared timing error of its travel, relative to its length."""
        p = _pack(plant)
        out = np.empty(len(self.items))
        for i, (e, k0, k1, d, travel, logged) in enumerate(self.items):
            s = e.log.signals
            dt = float(s["t"][1] - s["t"][0])
            u = np.ascontiguousarray(s["u"][k0:k1], dtype=float)
            st = np.array([s["x_m"][k0], 0.0, _z_at_rest(plant, self.km * s["u"][k0 - 1]), 0.0])
            sim = np.zeros((k1 - k0, 3))
            open_loop(p, u, dt, builtin_load, self._lp, st, sim)
            xs = d * (sim[:, 0] - s["x_m"][k0])
            if not np.all(np.isfinite(xs)):
                out[i] = np.inf
                continue
            n = k1 - k0
            err = 0.0
            for f, t_log in zip(TRAVEL_FRACTIONS, logged, strict=True):
                t_sim = _crossing(xs, f * travel)
                t_sim = n if t_sim is None else t_sim  # never got there: the whole slip late
                err += ((t_sim - t_log) / n) ** 2
            out[i] = err / len(TRAVEL_FRACTIONS)
        return out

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
    """NRMSE of the plant driven by the logged u, restarted every window and stuck state.

    A window starts every ``window_s`` and at the end of every stuck state (encoder
    still; the logged torque came from a controller that reacted to the real motion,
    so an open-loop slip is only comparable from the moment the real one started). A
    window that starts stuck starts at rest with the bristles holding the logged torque;
    any other from the smoothed logged state with the bristles at their steady state
    for that velocity (``g(v) sgn(v) / sigma0``). Returns ``(nrmse_v, nrmse_x,
    windows)``: velocity error over the logged velocity's RMS, and encoder-position
    error over the logged position's range (the measure that means something on a log
    that hardly moves: ramps, presliding).
    """
    s = e.log.signals
    dt = float(s["t"][1] - s["t"][0])
    n = len(s["t"])
    p = _pack(plant)
    lp = np.zeros(N_LOAD)
    w = max(10, int(round(window_s / dt)))
    x_m = np.asarray(s["x_m"], float)
    held = stuck_mask(x_m, e.v, e.resolution, dt, trust_velocity=not e.noisy)
    starts = sorted(set(range(0, n, w)) | {int(k) for k in np.flatnonzero(held[:-1] & ~held[1:])})
    sim_v, sim_x = np.empty(n), np.empty(n)
    s0 = plant["sigma0"]
    for i, k0 in enumerate(starts):
        k1 = starts[i + 1] if i + 1 < len(starts) else n
        if held[k0]:
            v0, z0 = 0.0, _z_at_rest(plant, km * s["u"][max(k0 - 1, 0)])
            x0 = float(x_m[k0])
        else:
            v0, x0 = float(e.v[k0]), float(e.x[k0])
            d = "pos" if v0 > 0 else "neg"
            fc = plant.get(f"Fc_{d}") or plant["Fc"]
            fs = plant.get(f"Fs_{d}") or plant["Fs"]
            g = fc + (fs - fc) * math.exp(-(v0 / plant["vs"]) ** 2)
            z0 = math.copysign(g / s0, v0) if v0 != 0 else 0.0
        st = np.array([x0, v0, z0, 0.0])
        sim = np.zeros((k1 - k0, 3))
        open_loop(p, np.ascontiguousarray(s["u"][k0:k1], dtype=float), dt, builtin_load, lp,
                  st, sim)
        sim_x[k0:k1], sim_v[k0:k1] = sim[:, 0], sim[:, 1]
    err_v, err_x = sim_v - e.v, sim_x - x_m
    if not (np.all(np.isfinite(err_v)) and np.all(np.isfinite(err_x))):
        return math.inf, math.inf, len(starts)
    denom_v = float(np.sqrt(np.mean(e.v ** 2))) or 1.0
    denom_x = float(np.ptp(x_m)) or max(e.resolution, 1e-9)
    return (float(np.sqrt(np.mean(err_v ** 2)) / denom_v),
            float(np.sqrt(np.mean(err_x ** 2)) / denom_x), len(starts))
