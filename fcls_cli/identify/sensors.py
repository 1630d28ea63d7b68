"""Describe a log's sensors: from its rig description where stated, else from its signals.

A simulation log's config states every sensor. A rig log states what its import
mapping gave (``[sensors]``); everything else is inferred from the signals and
said so:

- encoder resolution: the position increments are integer multiples of one count;
- velocity from encoder differences: ``v_m[k] = (x_m[k-d] - x_m[k-d-N]) / (N dt)``
  matched exactly for some ``N`` and delay ``d``;
- tacho quantisation: the velocity values lie on a grid;
- tacho delay: the lag that best aligns ``v_m`` with the encoder's own velocity (the
  central difference ``(x_m[k+1] - x_m[k-1]) / (2 dt)``), where it beats no lag clearly;
- tacho noise: the robust spread (1.4826 MAD) of ``v_m`` about a line through that
  velocity (the tacho's gain error and offset fitted, they are not noise), less the
  central difference's own quantisation variance ``q^2 / (24 dt^2)`` — not the spread
  of sample-to-sample differences, which include the true acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MAX_DIFF_SAMPLES = 10
MAX_DELAY = 10
DELAY_GAIN = 0.8  # a lag is taken only if its error is below this fraction of no lag's
NOISE_FLOOR = 1e-5  # rad/s: the smallest tacho noise assumed (keeps the smoother honest)


@dataclass
class Sensors:
    """What the identification assumes about one log's sensors.

    Attributes
    ----------
    resolution : float
        Encoder resolution, rad/count (0: not quantised).
    velocity : str
        ``"tacho"`` or ``"encoder_difference"``.
    difference_samples : int
        N of an encoder-difference velocity.
    delay : int
        Samples by which ``v_m`` lags the motion.
    tacho_noise, quantisation, filter_tau : float
        Tacho white-noise std (rad/s), quantisation step (rad/s), first-order filter (s).
    sources : dict
        Key -> ``"stated"`` (rig description or simulation config) or ``"inferred"``.
    """

    resolution: float = 0.0
    velocity: str = "tacho"
    difference_samples: int = 1
    delay: int = 0
    tacho_noise: float = 0.0
    quantisation: float = 0.0
    filter_tau: float = 0.0
    sources: dict = field(default_factory=dict)

    @property
    def v_var(self):
        """Variance the smoother gives ``v_m`` (huge for a differenced encoder: ignore it)."""
        if self.velocity == "encoder_difference":
            return 1e6
        return max(self.tacho_noise ** 2 + self.quantisation ** 2 / 12.0, NOISE_FLOOR ** 2)

    @property
    def x_var(self):
        """Encoder variance, ``res^2 / 12``."""
        return max(self.resolution ** 2 / 12.0, 1e-16)

    def describe(self):
        """One line for the user: each value and whether it was stated or inferred."""
        def tag(key):
            return self.sources.get(key, "default")

        parts = [f"encoder {self.resolution:.4g} rad/count ({tag('encoder_resolution')})"
                 if self.resolution > 0 else f"encoder not quantised ({tag('encoder_resolution')})"]
        if self.velocity == "encoder_difference":
            parts.append(f"velocity from encoder differences over {self.difference_samples} "
                         f"samples ({tag('velocity_source')})")
        else:
            parts.append(f"tacho noise {self.tacho_noise:.3g} rad/s ({tag('tacho_noise')})")
            if self.quantisation > 0:
                parts.append(f"quantised to {self.quantisation:.3g} rad/s "
                             f"({tag('tacho_quantisation')})")
            if self.filter_tau > 0:
                parts.append(f"filter {self.filter_tau:.3g} s ({tag('tacho_filter_tau')})")
        parts.append(f"delay {self.delay} samples ({tag('velocity_delay')})")
        return ", ".join(parts)


# ------------------------------------------------------------------ inference
def infer_resolution(x_m):
    """Encoder resolution from the position increments (0.0 if not quantised)."""
    x = np.asarray(x_m, float)
    d = np.abs(np.diff(x))
    scale = max(float(np.max(np.abs(x))), 1e-30)
    d = d[d > 1e-9 * scale]
    if len(d) < 5:
        return 0.0
    q0 = float(np.min(d))
    r = d / q0
    if np.median(np.abs(r - np.round(r))) > 0.02:
        return 0.0
    one = d[np.round(r) == 1]
    q = float(np.median(one)) if len(one) else q0
    # every reading on one grid (an offset allowed)
    frac = (x - x[0]) / q
    if np.quantile(np.abs(frac - np.round(frac)), 0.99) > 0.05:
        return 0.0
    return q


def infer_difference(x_m, v_m, dt, resolution):
    """``(N, d)`` if ``v_m`` is the encoder difference over N samples delayed by d, else None."""
    x, v = np.asarray(x_m, float), np.asarray(v_m, float)
    n = len(x)
    if n < 4 * (MAX_DIFF_SAMPLES + MAX_DELAY) or not np.any(v):
        return None
    tol_scale = max(float(np.max(np.abs(v))), 1e-30)
    for N in range(1, MAX_DIFF_SAMPLES + 1):
        for d in range(MAX_DELAY + 1):
            k0 = N + d
            pred = (x[k0 - d:n - d] - x[k0 - d - N:n - d - N]) / (N * dt)
            err = np.abs(v[k0:] - pred)
            tol = max(1e-3 * resolution / (N * dt), 1e-9 * tol_scale)
            if np.quantile(err, 0.99) <= tol:
                return N, d
    return None


def infer_quantisation(v_m):
    """The velocity grid step if the values lie on one (0.0 otherwise)."""
    v = np.asarray(v_m, float)
    u = np.unique(v)
    if len(u) < 3 or len(u) > 0.3 * len(v):
        return 0.0
    return infer_resolution(u)


def encoder_velocity(x_m, dt):
    """The encoder's own velocity: the central difference (one-sided at the ends).

    Its truncation error is ``jerk dt^2 / 6`` (negligible at 1 kHz); its quantisation
    noise has variance ``q^2 / (24 dt^2)`` for a resolution ``q``.
    """
    return np.gradient(np.asarray(x_m, float), dt)


def _lag_errors(v_m, v_enc, max_delay):
    """Mean squared misfit of ``v_m`` against ``v_enc`` at each lag 0 to ``max_delay``
    samples; None where the log is too short (under 10 samples a lag) to tell them."""
    v, ve = np.asarray(v_m, float), np.asarray(v_enc, float)
    n = len(v)
    if n < 10 * (max_delay + 1):
        return None
    m = n - max_delay
    return [float(np.mean((v[d:d + m] - ve[:m]) ** 2)) for d in range(max_delay + 1)]


def infer_delay(v_m, v_enc, max_delay=MAX_DELAY):
    """Samples by which ``v_m`` lags ``v_enc`` (least squares over integer lags).

    A lag counts only where it lowers the mean squared misfit below ``DELAY_GAIN``
    times that of no lag (on a log without motion every lag fits alike).
    """
    errs = _lag_errors(v_m, v_enc, max_delay)
    if errs is None:
        return 0
    best = int(np.argmin(errs))
    return best if errs[best] < DELAY_GAIN * errs[0] else 0


def delay_determined(v_m, v_enc, delay, max_delay=MAX_DELAY):
    """Whether the log tells its tacho's ``delay`` (from :func:`infer_delay`) from the
    other lags: every other lag fits worse by more than ``DELAY_GAIN``. On a log that
    hardly moves (torque ramps, presliding) every lag fits alike: a held-out rig's ramp
    logs showed "delay 0", its gross-sliding logs, rightly, 1."""
    errs = _lag_errors(v_m, v_enc, max_delay)
    if errs is None:
        return False
    others = [e for d, e in enumerate(errs) if d != delay]
    return bool(others) and errs[delay] < DELAY_GAIN * min(others)


def infer_noise(v_m, v_enc, delay, resolution=0.0, dt=1e-3):
    """Robust std of the tacho about the encoder velocity, after the delay.

    The central difference's own quantisation variance ``q^2 / (24 dt^2)`` is taken
    off (what is left is at least zero).
    """
    v, ve = np.asarray(v_m, float), np.asarray(v_enc, float)
    m = len(v) - delay
    y, x = v[delay:delay + m], ve[:m]
    # a tacho's gain error and offset are not noise: on fast sliding a gain 1.5 % off is
    # 0.3 rad/s at 20 rad/s (a tacho noise of 0.03 came out 4.4 times too large). So the
    # spread is about v_m = a v_enc + b, fitted by least squares and refitted without
    # the samples beyond 5 robust sd (the encoder's own velocity jumps a count at a time)
    keep = np.ones(m, bool)
    r = y - x
    for _ in range(2):
        if keep.sum() < 3 or np.ptp(x[keep]) == 0:
            break
        a, b = np.polyfit(x[keep], y[keep], 1)
        r = y - (a * x + b)
        mad = float(np.median(np.abs(r - np.median(r))))
        keep = np.abs(r - np.median(r)) <= 5.0 * 1.4826 * mad if mad > 0 else keep
    r = r - np.median(r)
    robust = float(1.4826 * np.median(np.abs(r)))
    own = resolution * resolution / (24.0 * dt * dt)
    return math.sqrt(max(robust * robust - own, 0.0))


# ------------------------------------------------------------------ the description
def describe(log):
    """The :class:`Sensors` of ``log``: stated values, the rest inferred (and said so)."""
    cfg = (log.config or {}).get("sensors") or {}
    simulated = log.attrs.get("source") == "simulation"
    s = log.signals
    dt = 1.0 / float(log.attrs["sample_rate_hz"])
    out = Sensors()

    def stated(key):
        value = cfg.get(key)
        return value is not None and not (isinstance(value, float) and math.isnan(value))

    def take(key, attr, kind=float):
        setattr(out, attr, kind(cfg[key]))
        out.sources[key] = "stated"

    if stated("encoder_resolution"):
        take("encoder_resolution", "resolution")
    else:
        out.resolution = infer_resolution(s["x_m"])
        out.sources["encoder_resolution"] = "inferred"
    if stated("velocity_source"):
        take("velocity_source", "velocity", str)
        if stated("difference_samples"):
            take("difference_samples", "difference_samples", int)
    elif simulated:
        out.sources["velocity_source"] = "stated"
    else:
        found = infer_difference(s["x_m"], s["v_m"], dt, out.resolution)
        out.sources["velocity_source"] = "inferred"
        if found:
            out.velocity = "encoder_difference"
            out.difference_samples, out.delay = found
            out.sources["velocity_delay"] = "inferred"
    if out.velocity == "encoder_difference":
        if stated("velocity_delay"):
            take("velocity_delay", "delay", int)
        return out
    if stated("tacho_filter_tau"):
        take("tacho_filter_tau", "filter_tau")
    if stated("tacho_quantisation"):
        take("tacho_quantisation", "quantisation")
    elif not simulated:
        out.quantisation = infer_quantisation(s["v_m"])
        out.sources["tacho_quantisation"] = "inferred"
    v_enc = None
    if stated("velocity_delay"):
        take("velocity_delay", "delay", int)
    elif simulated:
        out.sources["velocity_delay"] = "stated"
    else:
        v_enc = encoder_velocity(s["x_m"], dt)
        out.delay = infer_delay(s["v_m"], v_enc)
        out.sources["velocity_delay"] = ("inferred" if delay_determined(s["v_m"], v_enc, out.delay)
                                         else "undetermined: every lag fits this log alike")
    if stated("tacho_noise"):
        take("tacho_noise", "tacho_noise")
    else:
        if v_enc is None:
            v_enc = encoder_velocity(s["x_m"], dt)
        noise = infer_noise(s["v_m"], v_enc, out.delay, out.resolution, dt)
        # what a quantiser alone explains is not noise
        out.tacho_noise = math.sqrt(max(noise ** 2 - out.quantisation ** 2 / 12.0, 0.0))
        out.sources["tacho_noise"] = "inferred"
    return out


def aligned_velocity(v_m, sensors):
    """``v_m`` shifted back by the sensor's delay (the last values held)."""
    d = sensors.delay
    v = np.asarray(v_m, float)
    if d <= 0:
        return v
    return np.concatenate([v[d:], np.full(d, v[-1])])
