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
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from fcls_cli.model import friction
from fcls_cli.model.plant import N_LOAD, open_loop_builtin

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
MIN_SUBSTEPS, MAX_SUBSTEPS, PRESLIDE_STEP = 20, 400, 0.1  # rad of the presliding mode per
# sub-step at most (:func:`resolving_substeps`)
LEVELS = ("Fc", "Fc_pos", "Fc_neg", "Fs", "Fs_pos", "Fs_neg")  # scaled together per slip
ALIGN_RANGE = (0.8, 1.25)  # a slip's friction scale (its run's level) is looked for here
ALIGN_STEP, ALIGN_XTOL = 0.02, 2e-4  # the bracket about 1.0, brentq's tolerance
ALIGN_TRAVEL, ALIGN_SECANT = 2e-4, 8  # onset matched to this share of the travel; steps
MAX_THREADS = 4  # threads simulating the slips (:func:`_map_slips`)


def resolving_substeps(J, sigma0, dt):
    """Integrator sub-steps per sample that resolve the plant's presliding mode.

    ``n = max(MIN_SUBSTEPS, ceil(dt sqrt(sigma0 / J) / PRESLIDE_STEP))``, for a rig's
    logs (a simulation's are re-simulated with its own sub-steps,
    :func:`.pipeline.simulator_substeps`): a stiff, light stick (sigma0 = 500 N m/rad,
    J = 6e-6 kg m^2: 9.1 rad of the mode per 1-ms sample) gets 92, the FCLS (3.6 rad per
    sample) 36. With 20 sub-steps on that stiff stick the slips' course came out wrong
    enough to put vs 37 % low; with 80 it was at the truth (``test_openloop_slips.py``).
    """
    if not (J and sigma0 and J > 0 and sigma0 > 0):
        return MIN_SUBSTEPS
    n = math.ceil(dt * math.sqrt(sigma0 / J) / PRESLIDE_STEP)
    return int(min(max(MIN_SUBSTEPS, n), MAX_SUBSTEPS))


def _threads():
    """Threads for the slips' simulations: the CPUs this process may use, at most
    ``MAX_THREADS``."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    return max(1, min(MAX_THREADS, n))


def _map_slips(fn, n):
    """``[fn(i) for i in range(n)]``, on :func:`_threads` threads where there are several.

    The slips are independent and each result goes to its own index, so the result is
    the same in any order; the simulations run in the compiled kernel with the GIL
    released (``open_loop``, ``nogil``), which is most of a slip's time (measured: 55 s
    of 72 s of identify on the benchmark's 40 rig-like logs).
    """
    threads = _threads()
    if threads == 1 or n < 2:
        return [fn(i) for i in range(n)]
    pool = ThreadPoolExecutor(max_workers=threads)
    try:
        return list(pool.map(fn, range(n)))
    finally:  # an interruption (or an error) leaves the queued slips unrun
        pool.shutdown(wait=True, cancel_futures=True)


def _pack(plant, dt=1e-3):
    """The compiled parameter vector of ``plant`` (model, integrator, sub-steps defaulted;
    the sub-steps by :func:`resolving_substeps` unless the plant gives them)."""
    full = {"model": "lugre", "integrator": "exact", "vs_pos": None, "vs_neg": None,
            "sigma2_pos": None, "sigma2_neg": None}
    full.update(plant)
    if not full.get("substeps"):
        full["substeps"] = resolving_substeps(full.get("J"), full.get("sigma0"), dt)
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
        short = 0  # stuck states whose slip travels too little to time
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
                    short += 1
                    continue
                logged = [_crossing(d * rel, f * travel) for f in TRAVEL_FRACTIONS]
                # simulated no further than twice the logged moments (later is "late")
                k1 = min(k1, k0 + int(math.ceil(2.0 * max(logged))) + 10)
                self.items.append((e, int(k0), int(k1), d, travel, logged))
        if len(self.items) > MAX_SLIPS:
            step = len(self.items) / MAX_SLIPS
            self.items = [self.items[int(i * step)] for i in range(MAX_SLIPS)]
        if len(self.items) < MIN_SLIPS:
            why = (f"; {short} more moved from a stuck state but travelled less than "
                   f"{MIN_TRAVEL_COUNTS} encoder counts, too little to time" if short else "")
            raise ValueError(f"only {len(self.items)} slips from a stuck state (need "
                             f"{MIN_SLIPS}){why}")
        self.windows = [(k0, k1) for _, k0, k1, *_ in self.items]
        self.by_position = True
        self._lp = np.zeros(N_LOAD)
        self.scales = np.full(len(self.items), math.nan)

    def _travel(self, i, plant, scale, length=None):
        """Slip ``i``'s simulated travel (in its direction, rad) at ``plant`` with its
        friction levels times ``scale``, over ``length`` samples (default the whole
        slip); None if it diverged."""
        e, k0, k1, d, travel, logged = self.items[i]
        if length is not None:
            k1 = min(k1, k0 + length)
        q = dict(plant)
        for k in LEVELS:
            if q.get(k) is not None:
                q[k] = q[k] * scale
        s = e.log.signals
        dt = float(s["t"][1] - s["t"][0])
        u = np.ascontiguousarray(s["u"][k0:k1], dtype=float)
        # at rest, the bristles hold the logged torque: z = Km u / sigma0 (within the bound)
        st = np.array([s["x_m"][k0], 0.0, _z_at_rest(q, self.km * s["u"][k0 - 1]), 0.0])
        sim = np.zeros((k1 - k0, 3))
        open_loop_builtin(_pack(q, dt), u, dt, self._lp, st, sim)
        xs = d * (sim[:, 0] - s["x_m"][k0])
        return xs if np.all(np.isfinite(xs)) else None

    def _simulate(self, i, plant, scale, length=None):
        """The moments (fractional samples from the slip's start) at which slip ``i``,
        simulated as in :meth:`_travel`, passes ``TRAVEL_FRACTIONS`` of the logged
        travel (None: never, within ``length``), or None if it diverged."""
        xs = self._travel(i, plant, scale, length)
        if xs is None:
            return None
        travel = self.items[i][4]
        return [_crossing(xs, f * travel) for f in TRAVEL_FRACTIONS]

    def _aligned_scale(self, i, plant):
        """The friction scale at which slip ``i`` starts (passes the first fraction) on time.

        The onset of a slip is set by the friction level *of that run* (the breakaway
        torque), which varies from run to run by a few per cent (temperature, wear,
        position): a level 2 % off moves the simulated onset by as much as vs does. So
        each slip's levels (Fc and Fs together) are scaled to start it on time: the root
        of ``late(scale)``, the simulated slip's shortfall of the first fraction's travel at
        the logged moment it passed it (larger for a larger scale), within
        ``ALIGN_RANGE``, to ``ALIGN_TRAVEL`` of the travel, by secant steps from 1.0 (else
        a bracket and brentq): the root nearest the nominal level, whatever plant was
        tried before; what is left for vs is the slip's course after its onset.
        """
        travel, t_log = self.items[i][4], self.items[i][5][0]
        target = TRAVEL_FRACTIONS[0] * travel
        length = int(math.ceil(t_log)) + 2

        def late(scale):
            """How far the simulated slip is behind the logged one at the logged onset
            moment, relative to the travel (0 when it passes the first fraction then):
            continuous and increasing in the scale, so secant steps converge."""
            xs = self._travel(i, plant, scale, length)
            if xs is None:
                return math.nan
            x_at = float(np.interp(t_log, np.arange(len(xs)), xs))
            return (target - x_at) / travel

        lo, hi = ALIGN_RANGE
        # always from 1.0, never from the last plant's scale: late(scale) can have more
        # than one root, and a warm start made the slips' error depend on the order in
        # which plants were tried (the same vs gave 0.0228 to 0.0278 on a held-out set)
        c0 = 1.0
        # secant steps from 1.0 (a few simulations); a bracket if they fail
        x0, f0 = c0, late(c0)
        if not math.isfinite(f0):
            return None
        if abs(f0) <= ALIGN_TRAVEL:
            return c0
        x1 = min(hi, max(lo, c0 - math.copysign(ALIGN_STEP / 4, f0)))
        f1 = late(x1)
        scale = None
        for _ in range(ALIGN_SECANT):
            if not math.isfinite(f1):
                break
            if abs(f1) <= ALIGN_TRAVEL:
                scale = x1
                break
            if f1 == f0:
                break
            x2 = min(hi, max(lo, x1 - f1 * (x1 - x0) / (f1 - f0)))
            x0, f0, x1, f1 = x1, f1, x2, late(x2)
        if scale is None:
            scale = self._bracketed(late, c0)
            if scale is None:
                return None
        return scale

    @staticmethod
    def _bracketed(late, c0):
        """The root of ``late`` by a bracket about ``c0`` and brentq (a bound if none)."""
        from scipy.optimize import brentq

        lo, hi = ALIGN_RANGE
        a, b = max(lo, c0 - ALIGN_STEP), min(hi, c0 + ALIGN_STEP)
        fa, fb = late(a), late(b)
        while fa > 0 and a > lo:  # starts late even at the smaller scale: widen downwards
            a, b, fb = max(lo, a - 4 * ALIGN_STEP), a, fa
            fa = late(a)
        while fb < 0 and b < hi:
            a, b, fa = b, min(hi, b + 4 * ALIGN_STEP), fb
            fb = late(b)
        if not (math.isfinite(fa) and math.isfinite(fb)):
            return None
        if fa >= 0:
            return a
        if fb <= 0:
            return b
        return brentq(late, a, b, xtol=ALIGN_XTOL)

    def errors(self, plant):
        """Per slip: mean squared timing error of its course, relative to its length.

        Each slip is first started on time by its own friction scale
        (:meth:`_aligned_scale`); the error is that of the later fractions of its
        travel, ``mean(((t_sim - t_log) / n)^2)``. The scales are kept in
        ``self.scales`` (per slip, for the last plant).
        """
        results = _map_slips(lambda i: self._slip_error(i, plant), len(self.items))
        self.scales = np.array([sc for _, sc in results], float)
        return np.array([err for err, _ in results], float)

    def _slip_error(self, i, plant):
        """Slip ``i``'s timing error at ``plant`` and its friction scale (inf, nan if it
        cannot be started on time or diverged)."""
        _e, k0, k1, _d, _travel, logged = self.items[i]
        scale = self._aligned_scale(i, plant)
        c = None if scale is None else self._simulate(i, plant, scale)
        if c is None:
            return math.inf, math.nan
        n = k1 - k0
        err = 0.0
        for t_sim, t_log in zip(c[1:], logged[1:], strict=True):
            t_sim = n if t_sim is None else t_sim  # never got there: the whole slip late
            err += ((t_sim - t_log) / n) ** 2
        return err / (len(TRAVEL_FRACTIONS) - 1), scale

    def run_scales(self):
        """Median friction scale per run (path, run) for the last plant: the run-to-run
        variation of the friction level that the slips' onsets show."""
        out = {}
        for (e, *_), sc in zip(self.items, self.scales, strict=True):
            if math.isfinite(sc):
                out.setdefault(e.path, []).append(sc)
        return {k: float(np.median(v)) for k, v in out.items()}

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
    p = _pack(plant, dt)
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
        open_loop_builtin(p, np.ascontiguousarray(s["u"][k0:k1], dtype=float), dt, lp, st,
                          sim)
        sim_x[k0:k1], sim_v[k0:k1] = sim[:, 0], sim[:, 1]
    err_v, err_x = sim_v - e.v, sim_x - x_m
    if not (np.all(np.isfinite(err_v)) and np.all(np.isfinite(err_x))):
        return math.inf, math.inf, len(starts)
    denom_v = float(np.sqrt(np.mean(e.v ** 2))) or 1.0
    denom_x = float(np.ptp(x_m)) or max(e.resolution, 1e-9)
    return (float(np.sqrt(np.mean(err_v ** 2)) / denom_v),
            float(np.sqrt(np.mean(err_x ** 2)) / denom_x), len(starts))
