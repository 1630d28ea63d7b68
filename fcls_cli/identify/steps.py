"""The four identification steps, on arrays (no files).

Plant for every step: ``J dv/dt = Km u - F`` with LuGre friction. Every estimate
carries a standard error from a moving-block bootstrap (blocks of
``BLOCK_S`` seconds, ``BOOTSTRAP`` resamples, seeded), which respects the
correlation that filtering puts into the residuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.signal import lfilter

BLOCK_S = 0.5
BOOTSTRAP = 100
FS_PEAK_BOUND = ("not refined: the peak friction before the detected breakaway, under a ramp "
                 "a lower bound (LuGre creeps; measured down to 0.54 Fs) unless the "
                 "breakaway is detected late (a coarse encoder, a wide rest band), which "
                 "moves it up; it is refined by simulation only when vs and sigma0 (or its "
                 "step-4 bound) are known")
FS_PEAK_CAVEAT = FS_PEAK_BOUND + " (give --assume vs=VALUE)"


@dataclass
class Estimate:
    """One identified (or not identifiable) value."""

    name: str
    value: float | None
    std: float | None
    units: str
    source: str
    identified: bool = True
    reason: str = ""
    caveat: str = ""  # identified, but with a known bias the data could not remove


@dataclass
class StepResult:
    """What one step produced."""

    step: int
    title: str
    status: str  # "ran", "skipped" or "failed"
    message: str = ""
    estimates: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)  # arrays for the identify report
    holdout: dict = field(default_factory=dict)  # name -> held-out-run check (pooled runs)
    warnings: list = field(default_factory=list)  # outlier runs, runs that failed


# ------------------------------------------------------------------ signal conditioning
def _kf_matrices(dt, x_var, v_var, jerk_psd):
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = Q_discrete_white_noise(dim=3, dt=dt, var=jerk_psd * dt)
    R = np.diag([max(x_var, 1e-20), max(v_var, 1e-14)])
    return F, Q, R


def smooth_states_filterpy(t, x_m, v_m, x_var, v_var, jerk_psd=1e9):
    """Reference implementation of :func:`smooth_states` with filterpy (slow, for tests)."""
    dt = float(t[1] - t[0])
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.F, kf.Q, kf.R = _kf_matrices(dt, x_var, v_var, jerk_psd)
    kf.H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    kf.x = np.array([x_m[0], v_m[0], 0.0])
    kf.P = np.diag([max(x_var, 1e-12), max(v_var, 1e-6), 1e4])
    mu, cov, _, _ = kf.batch_filter(np.column_stack([x_m, v_m]))
    xs, _, _, _ = kf.rts_smoother(mu, cov)
    return xs[:, 0], xs[:, 1], xs[:, 2]


@nb.njit(cache=True)
def _kalman_rts(z, F, Q, R, x0, P0):
    """Kalman filter (measuring the first two states) and Rauch-Tung-Striebel smoother."""
    n = z.shape[0]
    xs = np.empty((n, 3))
    Ps = np.empty((n, 3, 3))
    xp_all = np.empty((n, 3))
    Pp_all = np.empty((n, 3, 3))
    x = x0.copy()
    P = P0.copy()
    for k in range(n):
        x = F @ x  # filterpy's batch_filter predicts before every update, the first too
        P = F @ P @ F.T + Q
        xp_all[k] = x
        Pp_all[k] = P
        # update with H = [[1, 0, 0], [0, 1, 0]]
        S = P[:2, :2] + R
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        Si = np.empty((2, 2))
        Si[0, 0], Si[0, 1], Si[1, 0], Si[1, 1] = S[1, 1] / det, -S[0, 1] / det, \
            -S[1, 0] / det, S[0, 0] / det
        K = np.ascontiguousarray(P[:, :2]) @ Si
        y0 = z[k, 0] - x[0]
        y1 = z[k, 1] - x[1]
        x = x + K[:, 0] * y0 + K[:, 1] * y1
        IKH = np.eye(3)
        IKH[:, :2] -= K
        P = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form, as filterpy
        xs[k] = x
        Ps[k] = P
    for k in range(n - 2, -1, -1):
        Pp = F @ Ps[k] @ F.T + Q
        C = Ps[k] @ F.T @ np.linalg.inv(Pp)
        xs[k] = xs[k] + C @ (xs[k + 1] - F @ xs[k])
        Ps[k] = Ps[k] + C @ (Ps[k + 1] - Pp) @ C.T
    return xs


def smooth_states(t, x_m, v_m, x_var, v_var, jerk_psd=1e9):
    """Position, velocity and acceleration by a Kalman filter and RTS smoother.

    State ``[x, v, a]`` with white-jerk process noise (filterpy's
    ``Q_discrete_white_noise``); measurements ``x_m`` (encoder, variance ``x_var``,
    e.g. res^2/12) and ``v_m`` (tacho, variance ``v_var``). Compiled; the tests
    check it against filterpy's ``KalmanFilter.batch_filter`` and ``rts_smoother``
    (:func:`smooth_states_filterpy`).
    """
    dt = float(t[1] - t[0])
    F, Q, R = _kf_matrices(dt, x_var, v_var, jerk_psd)
    x0 = np.array([x_m[0], v_m[0], 0.0])
    P0 = np.diag([max(x_var, 1e-12), max(v_var, 1e-6), 1e4])
    xs = _kalman_rts(np.column_stack([x_m, v_m]).astype(np.float64), F, Q, R, x0, P0)
    return xs[:, 0], xs[:, 1], xs[:, 2]


def lowpass(y, tau, dt):
    """``H(s) = 1/(tau s + 1)``, exact for a held input (applied alike to every signal)."""
    if tau <= 0:
        return np.asarray(y, float)
    a = math.exp(-dt / tau)
    return lfilter([1.0 - a], [1.0, -a], y, axis=0)


@nb.njit(cache=True)
def ewrls(phi, y, lam, p0):
    """Exponentially weighted recursive least squares (thesis eq. 3.6).

    Returns the estimate after every sample (rows) and the final ``P``.
    """
    n, m = phi.shape
    theta = np.zeros(m)
    P = np.eye(m) * p0
    out = np.empty((n, m))
    for k in range(n):
        f = phi[k]
        Pf = P @ f
        gain = Pf / (lam + f @ Pf)
        theta = theta + gain * (y[k] - f @ theta)
        P = (P - np.outer(gain, Pf)) / lam
        out[k] = theta
    return out, P


def weighted_lstsq(phi, y, w):
    """Weighted least squares (the batch form of EWRLS: ``w = lambda^(N-1-k)``)."""
    sw = np.sqrt(w)
    theta, *_ = np.linalg.lstsq(phi * sw[:, None], y * sw, rcond=None)
    return theta


def block_bootstrap(fn, n, block, rng, reps=BOOTSTRAP):
    """Standard errors of ``fn(index_array)`` by a moving-block bootstrap."""
    block = max(1, min(block, n))
    starts_max = n - block + 1
    nblocks = int(math.ceil(n / block))
    draws = []
    for _ in range(reps):
        starts = rng.integers(0, starts_max, nblocks)
        idx = (starts[:, None] + np.arange(block)[None, :]).reshape(-1)[:n]
        try:
            draws.append(fn(idx))
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
            continue
    if len(draws) < reps // 2:
        return None
    return np.std(np.asarray(draws, float), axis=0, ddof=1)


# ------------------------------------------------------------------ step 1
def step1(t, u, v, a, km, v_min=0.5, lam=1.0, tau=0.005, per_direction=True, rng=None,
          source="", x=None, settle=0.0, u_held=None, window=1):
    """J, sigma2, Fc from gross sliding: ``Km u = J a + sigma2 v + Fc sgn(v)``.

    Signals low-pass filtered by the same ``H(s)``; only samples with
    ``|v| > v_min`` that lie more than ``5 tau`` after the last sample with
    ``|v| <= v_min`` (the filter's memory of the reversal, where this model does
    not hold); estimated by EWRLS with forgetting factor ``lam``. With
    ``per_direction`` the Coulomb level is fitted per sign of ``v`` as well.

    Given the position ``x`` and a ``settle`` distance (rad), samples are also kept
    only once the stick has travelled ``settle`` since that slow sample: after a
    reversal the LuGre bristles relax over distance, ``dz/ds = 1 - sigma0 z / g``
    (e-fold ``g/sigma0``), and until they have the friction is not yet
    ``Fc sgn(v) + sigma2 v`` (it biases sigma2 low and Fc high).

    Given ``x`` and the torque as held over each sample (``u_held``), the fit uses
    the sample-interval form, exact for a held torque and no reversal inside the
    interval: ``J (v[k+1] - v[k]) / dt + sigma2 (x[k+1] - x[k]) / dt + Fc sgn =
    Km u[k]``, since ``int v dt = x[k+1] - x[k]``. (An acceleration estimate at the
    sample instants leads or lags a little, and on a sinusoidal motion that leaks
    into sigma2, in quadrature: ``J w^2`` times the timing error.)

    With ``window > 1`` the rows are summed over windows of that many consecutive kept
    samples (the integrated form: ``J (v[k1] - v[k0]) + sigma2 (x[k1] - x[k0]) + Fc sgn
    (t1 - t0) = Km sum u dt``). A noisy velocity estimate makes ``dv/dt`` a regressor
    with errors, which biases J towards zero (attenuation, errors in variables); over a
    window the velocity change grows with the motion while its error does not.
    """
    rng = rng or np.random.default_rng(0)
    dt = float(t[1] - t[0])
    if x is not None and u_held is not None:
        x = np.asarray(x, float)
        a = np.diff(v) / dt  # mean acceleration over [t_k, t_k+1)
        v = np.diff(x) / dt  # mean velocity over it
        u, t, x = np.asarray(u_held, float)[:-1], t[:-1], x[:-1]
    y = lowpass(km * u, tau, dt)
    phi_full = lowpass(np.column_stack([a, v, np.sign(v)]), tau, dt)
    slow = np.abs(v) <= v_min
    last_slow = np.maximum.accumulate(np.where(slow, np.arange(len(v)), -10**9))
    keep = ~slow & (np.arange(len(v)) - last_slow > 5 * tau / dt)
    if x is not None and settle > 0:
        x = np.asarray(x, float)
        keep &= np.abs(x - x[np.maximum(last_slow, 0)]) > settle
    n = int(np.count_nonzero(keep))
    if n < 200:
        raise ValueError(f"only {n} samples with |v| > {v_min:g} rad/s (need 200)")
    phi, yy = phi_full[keep], y[keep]
    if window > 1:  # sum the rows over windows of consecutive kept samples
        idx = np.flatnonzero(keep)
        brk = np.flatnonzero(np.diff(idx) != 1) + 1
        starts = []
        for seg_start, seg_end in zip(np.r_[0, brk], np.r_[brk, len(idx)], strict=True):
            starts.extend(range(seg_start, seg_end - window + 1, window))
        if len(starts) < 10:
            raise ValueError(f"only {len(starts)} windows of {window} samples with |v| > "
                             f"{v_min:g} rad/s (need 10)")
        starts = np.asarray(starts)
        phi = np.add.reduceat(phi, starts, axis=0)[:len(starts)] / window
        yy = np.add.reduceat(yy, starts, axis=0)[:len(starts)] / window
        # (a segment's last window takes its leftover samples: still one stretch of time)
        keep_idx = idx[starts]
        keep = np.zeros_like(keep)
        keep[keep_idx] = True
        n = len(starts)
    traj, _ = ewrls(phi, yy, lam, 1e6)
    theta = traj[-1]
    w = lam ** np.arange(n - 1, -1, -1, dtype=float)
    block = max(1, int(BLOCK_S / dt) // max(window, 1))
    se = block_bootstrap(lambda i: weighted_lstsq(phi[i], yy[i], w[i]), n, block, rng)
    se = se if se is not None else np.full(3, np.nan)
    tk = t[keep]
    src = (f"step 1: {source}, {n} samples with |v| > {v_min:g} rad/s, "
           f"t = {tk[0]:.3f}..{tk[-1]:.3f} s") if window <= 1 else (
        f"step 1: {source}, {n} windows of {window} samples with |v| > {v_min:g} rad/s "
        f"(integrated form: the velocity estimate is noisy), t = {tk[0]:.3f}..{tk[-1]:.3f} s")
    est = {
        "J": Estimate("J", float(theta[0]), float(se[0]), "kg m^2", src),
        "sigma2": Estimate("sigma2", float(theta[1]), float(se[1]), "N m s/rad", src),
        "Fc": Estimate("Fc", float(theta[2]), float(se[2]), "N m", src),
    }
    diag = {"t": tk, "y": yy, "fit": phi @ theta, "traj_t": tk, "traj": traj}
    if per_direction:
        pos = (v > 0)[keep]
        phi2 = np.column_stack([phi[:, 0], phi[:, 1], np.where(pos, phi[:, 2], 0.0),
                                np.where(~pos, phi[:, 2], 0.0)])
        th2 = weighted_lstsq(phi2, yy, w)
        se2 = block_bootstrap(lambda i: weighted_lstsq(phi2[i], yy[i], w[i]), n, block, rng)
        se2 = se2 if se2 is not None else np.full(4, np.nan)
        # the sign column is -1 for v < 0: the fitted coefficient is Fc_neg itself
        diff, dse = th2[2] - th2[3], math.hypot(se2[2], se2[3])
        diag["Fc_dir"] = (float(th2[2]), float(th2[3]), float(se2[2]), float(se2[3]))
        if abs(diff) > 3 * dse and abs(diff) > 0.02 * abs(theta[2]):
            est["Fc_pos"] = Estimate("Fc_pos", float(th2[2]), float(se2[2]), "N m", src)
            est["Fc_neg"] = Estimate("Fc_neg", float(th2[3]), float(se2[3]), "N m", src)
    return StepResult(1, "J, Fc, sigma2 from gross sliding", "ran", estimates=est,
                      diagnostics=diag)


# ------------------------------------------------------------------ step 2
def ramp_segments(u, min_len=20):
    """Index ranges ``[i0, i1)`` where the torque is on (``|u|`` above 1 % of its peak)."""
    on = np.abs(u) > 0.01 * np.max(np.abs(u))
    edges = np.flatnonzero(np.diff(on.astype(np.int8)))
    starts = list(edges[~on[edges]] + 1)
    ends = list(edges[on[edges]] + 1)
    if on[0]:
        starts.insert(0, 0)
    if on[-1]:
        ends.append(len(u))
    return [(s, e) for s, e in zip(starts, ends, strict=False) if e - s >= min_len]


def step2(t, u, x_m, a, km, J, resolution, band_counts=3, elastic=0.0, rng=None, source="",
          Fc=None, sigma2=0.0, noisy=False):
    """Fs from breakaway in torque ramps, per ramp and per direction.

    A ramp breaks away when the position leaves its rest band
    (``band_counts`` encoder counts, plus ``elastic``: the bristles' own
    deflection allowance in rad); its Fs is the peak of the friction estimate
    ``Km u - J a`` up to that moment, which is where sliding starts (with LuGre the
    friction falls from Fs towards Fc as the stick speeds up). A LuGre stick creeps
    before it breaks away, so that peak lies below Fs: once vs is known (step 3),
    :func:`step2_matched` refines each ramp's value by simulation.

    With a ``noisy`` tacho the acceleration estimate is too noisy for a peak (its
    maximum is biased up), so the ramp's Fs is the torque at the moment the stick
    left its band, less the ramp's rise during the slide to the band's edge:
    ``t_b = t_detect - sqrt(2 band / a_slide)``, ``a_slide = (Km u - Fc) / J``.
    """
    rng = rng or np.random.default_rng(0)
    band = band_counts * resolution + elastic
    band = max(band, 1e-9)
    segs = ramp_segments(u)
    # a lab's ramp may be released once the stick has moved a set distance: the band
    # must lie inside the farthest travel of any ramp (half of it), or nothing breaks
    travel = [float(np.max(np.abs(x_m[i0:min(len(x_m), i1 + RELEASE_LOOKAHEAD)]
                                  - np.median(x_m[max(0, i0 - 50):i0 + 1]))))
              for i0, i1 in segs]
    if travel and band > 0.5 * max(travel) and resolution > 0 \
            and max(travel) > 5 * band_counts * resolution:
        band = max(band_counts * resolution, 0.5 * max(travel), 1e-9)
    elif travel and resolution > 0 and band >= max(travel) > band_counts * resolution:
        # released on a few counts (a stiff servo): the lab's own band is the evidence,
        # the bristles' allowance (from a rough sigma0 bound) cannot exceed it
        band = band_counts * resolution
    F = km * u - J * a
    per_dir = {1.0: [], -1.0: []}
    rows = []
    for i0, i1 in segs:
        sign = float(np.sign(np.mean(u[i0:i1])))
        x0 = float(np.median(x_m[max(0, i0 - 50):i0 + 1]))
        # a lab that releases the ramp once the stick has moved sees the motion one
        # sample late: the crossing may be on the first samples after the ramp
        moved = np.flatnonzero(np.abs(x_m[i0:min(len(x_m), i1 + RELEASE_LOOKAHEAD)] - x0)
                               > band)
        if len(moved) == 0:
            rows.append((t[i0], sign, None, float(np.max(np.abs(F[i0:i1])))))
            continue
        k = i0 + int(moved[0])
        # the torque that broke it: the ramp's highest up to the detection, not the
        # release's (a sample-averaged u is half-way down on the ramp's last sample)
        kk = i0 + int(np.argmax(sign * u[i0:min(k, i1 - 1) + 1]))
        if noisy and Fc is not None:
            a_slide = max((sign * km * u[kk] - Fc) / J, 1e-12)
            back = int(round(math.sqrt(2.0 * band / a_slide) / (t[1] - t[0])))
            fs = float(sign * km * u[max(i0, kk - back)])
            per_dir[sign].append(fs)
            rows.append((t[i0], sign, fs, float(t[k])))
            continue
        j = i0 + int(np.argmax(sign * F[i0:min(k, i1 - 1) + 1]))
        fs = float(sign * F[j])
        per_dir[sign].append(fs)
        rows.append((t[i0], sign, fs, float(t[k])))
    broke = [r for r in rows if r[2] is not None]
    if not broke:
        peak = max((r[3] for r in rows), default=0.0)
        raise ValueError(f"the experiment never reaches breakaway (largest torque "
                         f"{peak:.4g} N m; raise the ramps' peaks)")
    all_fs = np.array([r[2] for r in broke])
    src = f"step 2: {source}, {len(broke)} of {len(rows)} ramps broke away"
    out = _fs_estimates(all_fs, per_dir, src, rows, band)
    out.estimates["Fs"].caveat = FS_PEAK_CAVEAT  # step2_matched's value replaces it
    return out


RELEASE_LOOKAHEAD = 3  # samples after a ramp's end searched for its breakaway


def _crossing(x, x0, level):
    """Fractional sample index where ``|x - x0|`` first exceeds ``level`` (``len(x)``: never)."""
    d = np.abs(x - x0) - level
    over = np.flatnonzero(d > 0)
    if len(over) == 0:
        return float(len(x))
    j = int(over[0])
    return j - d[j] / (d[j] - d[j - 1]) if j > 0 else 0.0


def step2_matched(t, u_held, x_m, km, plant, band, resolution, rows, source="",
                  horizon=None, xtol=1e-6, timing=False):
    """Fs per ramp by matching the simulated breakaway moment to the measured one.

    Under a ramp a LuGre stick leaves its rest band *before* the friction reaches
    Fs: the bristles creep, and how much depends on the ramp rate, ``sigma0``,
    ``sigma1`` and ``vs`` (measured: 17 to 46 % below Fs for slow bristles). So the
    peak of ``Km u - J a`` is only a lower bound. Here each ramp is simulated open
    loop from rest (the identified plant, the logged torque held per sample, the
    exact integrator) and its Fs is the value whose simulated band crossing falls
    at the measured one (Brent's method on the crossing time, which grows with Fs).

    Parameters
    ----------
    u_held : ndarray
        The torque command as held over each sample, V.
    plant : dict
        ``J Fc sigma2 sigma0 sigma1 vs Km`` (per-direction values allowed).
    band, resolution : float
        Step 2's rest band and the encoder resolution, rad.
    rows : list
        Step 2's ramps ``(t_start, sign, Fs or None, t_detect)``.
    timing : bool
        Also each ramp's timing resolution: the measured crossing is known to a
        sample (uniform over it: sd ``1/sqrt(12)`` sample), carried to Fs through the
        crossing time's slope in Fs. Fs's standard error is then at least the median
        ramp's (identical ramps share that error: their spread does not show it).
    """
    from scipy.optimize import brentq

    from fcls_cli.config import default_config
    from fcls_cli.model import friction
    from fcls_cli.model.plant import N_LOAD, open_loop_builtin

    dt = float(t[1] - t[0])
    base = dict(default_config()["plant"])
    base.update(plant)
    lp = np.zeros(N_LOAD)  # no load torque
    # the measured crossing lies in the sample before detection: compare at half a count
    level = band - 0.5 * resolution if resolution > 0 else band
    per_dir = {1.0: [], -1.0: []}
    out_rows, timing_sd = [], []
    for t0, sign, fs_peak, t_detect in rows:
        if fs_peak is None:
            out_rows.append((t0, sign, None, t_detect))
            continue
        # sample indexes from the run's own start: a run of a joined log starts at t > 0
        i0 = int(round((t0 - t[0]) / dt))
        k = int(round((t_detect - t[0]) / dt))
        a = max(0, i0 - 5)
        b = min(len(u_held), k + (max(k - a, 20) if horizon is None else horizon))
        x0 = float(np.median(x_m[max(0, i0 - 50):i0 + 1]))
        t_meas = (k - a) - 0.5 if resolution > 0 else _crossing(x_m[a:b], x0, band)
        seg = np.ascontiguousarray(u_held[a:b], dtype=float)

        def lag(log_fs, seg=seg, x0=x0, t_meas=t_meas, sign=sign):
            pl = dict(base)  # the ramp's direction decides; presliding wobbles both ways
            pl["Fs"], pl["Fs_pos"], pl["Fs_neg"] = math.exp(log_fs), None, None
            p = friction.pack(pl)
            st = np.array([x0, 0.0, 0.0, 0.0])
            sim = np.zeros((len(seg), 3))
            open_loop_builtin(p, seg, dt, lp, st, sim)
            return _crossing(sim[:, 0], x0, level) - t_meas

        # Fs >= Fc (below it the model is another one, and may cross at the same moment)
        fc = base.get("Fc_pos" if sign > 0 else "Fc_neg") or base["Fc"]
        lo, hi = math.log(max(0.5 * fs_peak, fc * (1.0 + 1e-6))), math.log(5.0 * fs_peak)
        try:
            f_lo, f_hi = lag(lo), lag(hi)
            if f_lo > 0 or f_hi < 0:
                out_rows.append((t0, sign, None, t_detect))
                continue
            fs = math.exp(brentq(lag, lo, hi, xtol=xtol))
        except (ValueError, FloatingPointError):
            out_rows.append((t0, sign, None, t_detect))
            continue
        if timing:  # sd(Fs) = fs sd(t) / |d lag / d ln Fs|, sd(t) = 1/sqrt(12) sample
            h = 0.01
            slope = (lag(math.log(fs) + h) - lag(math.log(fs) - h)) / (2 * h)
            if slope > 0:
                timing_sd.append(fs / (math.sqrt(12.0) * slope))
        per_dir[sign].append(fs)
        out_rows.append((t0, sign, fs, t_detect))
    broke = [r[2] for r in out_rows if r[2] is not None]
    if not broke:
        raise ValueError("no ramp's breakaway could be matched by simulation")
    src = (f"step 2: {source}, {len(broke)} ramps, breakaway moment matched by simulating the "
           "identified plant")
    floor = float(np.median(timing_sd)) if timing_sd else 0.0
    if floor:
        src += (f"; standard error at least the breakaway's timing resolution ({floor:.2g} N m: "
                "a sample, 1/sqrt(12) sd, through the crossing time's slope in Fs)")
    return _fs_estimates(np.array(broke), per_dir, src, out_rows, band, floor)


def _fs_estimates(all_fs, per_dir, src, rows, band, floor=0.0):
    """Fs (median of the ramps, SE of the mean, at least ``floor``), per direction where
    they differ."""
    def combine(values):
        values = np.asarray(values)
        se = float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else None
        if floor:
            se = max(se or 0.0, floor)
        return float(np.median(values)), se

    est = {}
    fs, se = combine(all_fs)
    est["Fs"] = Estimate("Fs", fs, se, "N m", src)
    if per_dir[1.0] and per_dir[-1.0]:
        fp, sp = combine(per_dir[1.0])
        fn, sn = combine(per_dir[-1.0])
        dse = math.hypot(sp or 0.0, sn or 0.0)
        if abs(fp - fn) > max(3 * dse, 0.02 * fs):
            est["Fs_pos"] = Estimate("Fs_pos", fp, sp, "N m", src + " (v > 0)")
            est["Fs_neg"] = Estimate("Fs_neg", fn, sn, "N m", src + " (v < 0)")
        else:  # said, not silent: the two directions are one value here
            est["Fs"].source += (f"; one value for both directions (v > 0: {fp:.4g}, v < 0: "
                                 f"{fn:.4g} N m: a difference within the larger of 3 "
                                 "standard errors and 2 %)")
    return StepResult(2, "Fs from breakaway", "ran", estimates=est,
                      diagnostics={"ramps": rows, "band": band})


# ------------------------------------------------------------------ step 3
def _rolling_std(x, w):
    """Standard deviation over a centred window of ``w`` samples."""
    k = np.ones(w) / w
    m = np.convolve(x, k, mode="same")
    m2 = np.convolve(x * x, k, mode="same")
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def step3(t, u, v, a, km, J, Fc, Fs, sigma2, Fc_neg=None, Fs_neg=None, rng=None, source="",
          steady=0.1, bins=40, gamma_range=(1.05, 1000.0), track_error=None, resolution=0.0):
    """vs from steady low-velocity sliding: ``v^2 = vs^2 ln(gamma)`` (thesis eq. 3.9-3.11).

    ``gamma = (Fs - Fc) / (F sgn(v) - sigma2 |v| - Fc)``, ``F = Km u - J a``. Only
    *steady* samples are used (the velocity's spread over 50 ms below ``steady`` times
    its mean): below about 1.6 vs the Stribeck curve's negative slope exceeds what a
    1 kHz PI loop can damp and the stick hunts, where the steady-state relation does
    not hold. The friction is averaged in logarithmic velocity bins per direction
    before ``ln gamma`` is taken (so noise does not bias the logarithm); bins with
    ``gamma`` in ``gamma_range`` are fitted through the origin, weighted by their size.
    With a noisy tacho (``track_error`` given: ``x_m - x_ref``), steadiness is judged
    from the position tracking error instead (its spread over 200 ms within three
    encoder counts): a stick that tracks the slow reference steadily moves at it.
    """
    rng = rng or np.random.default_rng(0)
    dt = float(t[1] - t[0])
    F = km * u - J * a
    if track_error is None:
        spread = _rolling_std(v, max(3, int(0.05 / dt)))
        ok = (np.abs(v) > 0) & (spread < steady * np.abs(v))
    else:
        spread = _rolling_std(track_error, max(3, int(0.2 / dt)))
        ok = (np.abs(v) > 0) & (spread < max(3.0 * resolution, 1e-7))
    av = np.abs(v)
    if np.count_nonzero(ok) < 100:
        raise ValueError(f"only {int(np.count_nonzero(ok))} samples of steady sliding (need 100)")
    edges = np.geomspace(max(av[ok].min(), 1e-6), av[ok].max() * 1.0001, bins + 1)
    rows = []
    for sign, fc, fs in ((1.0, Fc, Fs), (-1.0, Fc if Fc_neg is None else Fc_neg,
                                         Fs if Fs_neg is None else Fs_neg)):
        sel = ok & (np.sign(v) == sign)
        idx = np.digitize(av[sel], edges) - 1
        fv, vv = (F * sign)[sel], av[sel]
        for b in range(bins):
            inb = idx == b
            cnt = int(np.count_nonzero(inb))
            if cnt < 20:
                continue
            den = fv[inb].mean() - sigma2 * vv[inb].mean() - fc
            if den <= 0 or fs <= fc:
                continue
            gam = (fs - fc) / den
            if gamma_range[0] <= gam <= gamma_range[1]:
                # the square of the bin's mean speed: noise would inflate mean(v^2)
                rows.append((math.log(gam), float(np.mean(vv[inb])) ** 2, cnt))
    if len(rows) < 3:
        why = (f"only {len(rows)} velocity bins of steady sliding in the Stribeck region "
               "(need 3): the stick does not slide steadily near vs in this log (a noisy "
               "tacho through the PI makes it jitter; below about 1.6 vs it hunts)")
        return StepResult(3, "vs from low-velocity motion", "ran", estimates={
            "vs": Estimate("vs", None, None, "rad/s", f"step 3: {source}", identified=False,
                           reason=why)})
    lg, y, w = (np.array(c, float) for c in zip(*rows, strict=True))
    theta = float(np.sum(w * lg * y) / np.sum(w * lg * lg))

    def refit(i):
        return float(np.sum(w[i] * lg[i] * y[i]) / np.sum(w[i] * lg[i] * lg[i]))

    se = block_bootstrap(refit, len(rows), 1, rng)
    vs = math.sqrt(max(theta, 0.0))
    vs_se = None if se is None or vs == 0 else float(se) / (2 * vs)
    src = (f"step 3: {source}, {int(np.count_nonzero(ok))} steady samples in {len(rows)} "
           "velocity bins")
    return StepResult(3, "vs from low-velocity motion", "ran",
                      estimates={"vs": Estimate("vs", vs, vs_se, "rad/s", src)},
                      diagnostics={"lng": lg, "v2": y, "theta": theta})


# ------------------------------------------------------------------ step 4
def step4(t, u, x_m, a, km, J, resolution, Fs=None, min_counts=5, rng=None, source=""):
    """sigma0 from presliding, where ``Km u ~ sigma0 z`` and ``z ~ x``.

    ``a`` (the acceleration, for the inertia torque ``J a``) may be None: left out.

    The bristle deflection is reconstructed from the measured friction
    ``F = Km u - J a`` along the path, ``dz = (1 - F sgn(dx)/Fs) dx`` (the
    quasi-static LuGre presliding law; ``z = x`` if Fs is unknown), and
    ``sigma0`` is the inverse of the least-squares slope of that deflection against F
    (``z = F / sigma0 + c``). The deflection, built from an encoder, carries the error:
    its quantisation, and its lag of up to a count at every reversal of the motion
    (a count changes only once the stick has crossed it). Regressed the other way (F on
    z) those errors in the regressor attenuate the slope: on a held-out rig's presliding
    of 7 to 8 counts sigma0 came out 9 % low that way, within 1 % this way. If the presliding
    displacement spans fewer than ``min_counts`` encoder counts, sigma0 is not
    identifiable from the data and is reported as such.
    """
    rng = rng or np.random.default_rng(0)
    span = float(np.ptp(x_m))
    F = km * u - (J * a if a is not None else 0.0)  # a None: the inertia torque left out
    if span == 0:  # whatever the encoder's resolution: nothing to fit a slope to
        # the bristles held the whole torque within a count: sigma0 >= ptp(F) / count
        rough = float(np.ptp(F)) / resolution if resolution > 0 and J else None
        bound = (f"; the torque held within it bounds sigma0 >= {rough:.3g} N m/rad"
                 if rough else "")
        return StepResult(4, "sigma0 from presliding", "ran", estimates={
            "sigma0": Estimate("sigma0", None, None, "N m/rad", f"step 4: {source}",
                               identified=False, reason=f"the encoder did not move in "
                               f"{source or 'the presliding run'} (span 0 counts): the "
                               f"bristles' deflection is below one count{bound}")},
            diagnostics={"span": span, "resolution": resolution, "rough_sigma0": rough})
    # counts on the encoder's grid: 5 counts of 2e-5 rad may come out as 9.99999e-5 rad
    if resolution > 0 and round(span / resolution, 6) < min_counts:
        counts = span / resolution
        rough = float(np.ptp(F)) / max(span, resolution)  # good to a count: for bands only
        reason = (f"presliding displacement spans {counts:.1f} encoder counts "
                  f"({span:.3g} rad at {resolution:.3g} rad/count), fewer than {min_counts}: "
                  "the encoder cannot resolve it; the torque's range over that "
                  f"displacement bounds it: sigma0 >= {float(np.ptp(F)) / (span + resolution):.3g}"
                  " N m/rad (the displacement a count more), "
                  + (f"roughly {rough:.3g} (as measured), " if counts >= 2 else "")
                  + "a value for --assume sigma0= to replay with")
        return StepResult(4, "sigma0 from presliding", "ran", estimates={
            "sigma0": Estimate("sigma0", None, None, "N m/rad", f"step 4: {source}",
                               identified=False, reason=reason)},
            diagnostics={"span": span, "resolution": resolution, "rough_sigma0": rough})
    dx = np.diff(x_m, prepend=x_m[0])
    corr = 1.0 - (F * np.sign(dx) / Fs if Fs else 0.0)
    z = np.cumsum(np.clip(corr, 0.0, None) * dx)
    # z = F / sigma0 + c: the error is in z (the encoder's), so z is the regressand
    A = np.column_stack([F, np.ones_like(F)])
    (b, c), *_ = np.linalg.lstsq(A, z, rcond=None)
    if not b > 0:
        raise ValueError("the torque does not rise with the displacement (no presliding)")
    sigma0 = 1.0 / float(b)
    dt = float(t[1] - t[0])

    def inverse_slope(i):
        bb = np.linalg.lstsq(A[i], z[i], rcond=None)[0][0]
        if not bb > 0:
            raise ValueError("no presliding in this resample")
        return 1.0 / bb

    se = block_bootstrap(inverse_slope, len(F), int(BLOCK_S / dt), rng)
    src = (f"step 4: {source}, {len(F)} samples, displacement {span:.3g} rad (the deflection "
           "regressed on the friction)")
    return StepResult(4, "sigma0 from presliding", "ran", estimates={
        "sigma0": Estimate("sigma0", sigma0, None if se is None else float(se), "N m/rad",
                           src)},
        diagnostics={"z": z, "F": F, "slope": sigma0, "offset": float(-c * sigma0)})
