"""Reference generators: ``v_ref`` with its integral ``x_ref`` and derivative ``a_ref``.

Each reference declares its keys (``--set reference.KEY=VALUE``) and the
control mode it needs (``velocity`` for the PI velocity loop). All values are
SI at the motor shaft (rad, rad/s, rad/s^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcls_cli.errors import UsageError
from fcls_cli.schema import Param


@dataclass
class ReferenceSignals:
    """Sampled reference of one run.

    Attributes
    ----------
    v_ref, x_ref, a_ref : ndarray
        Velocity (rad/s), position (rad) and acceleration (rad/s^2) at each sample.
    u_ff : ndarray
        Open-loop control signal in V (identification experiments; zeros otherwise).
    mode : str
        ``velocity`` (PI velocity loop), ``position`` (P position loop around
        the PI velocity loop) or ``open_loop`` (``u = u_ff``).
    period : float or None
        Motion period in s, where the reference is periodic.
    """

    v_ref: np.ndarray
    x_ref: np.ndarray
    a_ref: np.ndarray
    u_ff: np.ndarray
    mode: str = "velocity"
    period: float | None = None


def integrate(v, dt):
    """Cumulative trapezoidal integral starting at 0 (exact for piecewise-linear ``v``)."""
    x = np.empty_like(v)
    x[0] = 0.0
    np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, out=x[1:])
    return x


class Reference:
    """Base class: a named reference with its own keys."""

    name = ""
    doc = ""
    params: tuple[Param, ...] = ()
    # controller settings the experiment needs, applied where the user sets none
    controller_defaults: dict = {}

    def build(self, values, t):
        """Return :class:`ReferenceSignals` for sample times ``t``."""
        raise NotImplementedError


class Sine(Reference):
    """``v_ref = A sin(w t)`` (the thesis's simulations, Chapter 3)."""

    name = "sine"
    doc = "v_ref = amplitude sin(omega t); the thesis's simulations"
    params = (
        Param("amplitude", float, 20.0, "rad/s", "velocity amplitude", low=0.0, strict_low=True),
        Param("omega", float, 1.0, "rad/s", "angular frequency", low=0.0, strict_low=True),
    )

    def build(self, values, t):
        A, w = values["amplitude"], values["omega"]
        v = A * np.sin(w * t)
        x = A / w * (1.0 - np.cos(w * t))  # x_ref(0) = 0, the stick's rest position
        a = A * w * np.cos(w * t)
        return ReferenceSignals(v, x, a, np.zeros_like(t), "velocity", 2.0 * math.pi / w)


def _piecewise_linear(t, knots_t, knots_v, period):
    """Periodic piecewise-linear signal and its slope."""
    tau = np.mod(t, period)
    v = np.interp(tau, knots_t, knots_v)
    slopes = np.diff(knots_v) / np.diff(knots_t)
    idx = np.clip(np.searchsorted(knots_t, tau, side="right") - 1, 0, len(slopes) - 1)
    return v, slopes[idx]


class Turnaround(Reference):
    """The rig's "Constant Velocity" generator: plateaus joined by constant-acceleration reversals.

    ``a = v_max^2 / (2 margin)`` (spec model.md). The run starts at rest and
    accelerates towards ``+v_max``; each plateau lasts ``plateau`` seconds.
    """

    name = "turnaround"
    doc = "plateaus at +-v_max joined by constant-acceleration reversals (all rig experiments)"
    params = (
        Param("v_max", float, 20.0, "rad/s", "plateau velocity", low=0.0, strict_low=True),
        Param("margin", float, 4.0, "rad", "turn margin: a = v_max^2/(2 margin)", low=0.0,
              strict_low=True),
        Param("plateau", float, 0.5, "s", "duration of each constant-velocity plateau", low=0.0),
    )

    def build(self, values, t):
        vm, margin, plateau = values["v_max"], values["margin"], values["plateau"]
        acc = vm * vm / (2.0 * margin)
        tr = 2.0 * vm / acc  # duration of one reversal
        period = 2.0 * (tr + plateau)
        kt = np.array([0, tr / 2, tr / 2 + plateau, 1.5 * tr + plateau, 1.5 * tr + 2 * plateau,
                       period])
        kv = np.array([0.0, vm, vm, -vm, -vm, 0.0])
        v, a = _piecewise_linear(t, kt, kv, period)
        dt = t[1] - t[0] if len(t) > 1 else 1.0
        return ReferenceSignals(v, integrate(v, dt), a, np.zeros_like(t), "velocity", period)


class Triangle(Reference):
    """Constant ``|a_ref|`` between ``+-v_max`` (velocity is a triangle wave)."""

    name = "triangle"
    doc = "triangle wave in velocity: constant |acceleration| between +-v_max"
    params = (
        Param("v_max", float, 20.0, "rad/s", "peak velocity", low=0.0, strict_low=True),
        Param("accel", float, 50.0, "rad/s^2", "|acceleration|", low=0.0, strict_low=True),
    )

    def build(self, values, t):
        vm, acc = values["v_max"], values["accel"]
        period = 4.0 * vm / acc
        kt = np.array([0.0, period / 4, 3 * period / 4, period])
        kv = np.array([0.0, vm, -vm, 0.0])
        v, a = _piecewise_linear(t, kt, kv, period)
        dt = t[1] - t[0] if len(t) > 1 else 1.0
        return ReferenceSignals(v, integrate(v, dt), a, np.zeros_like(t), "velocity", period)


class FromLog(Reference):
    """The ``v_ref`` samples of a log (a rig run replayed); ``x_ref``/``a_ref`` if logged."""

    name = "log"
    doc = "v_ref read from a log file (reference.file)"
    params = (Param("file", str, "", "", "path of the log whose v_ref is replayed"),)

    def build(self, values, t, signals=None):
        """The first ``len(t)`` samples of the log's signals (``x_ref``, ``a_ref`` derived
        from ``v_ref`` where the log has none).

        ``signals`` is the dict of arrays read by the caller (log.py is above this layer).
        """
        n = len(t)
        if signals is None:
            raise UsageError("reference 'log' needs the log's samples "
                             "(fcls simulate --reference log --set reference.file=LOG)")
        if len(signals["v_ref"]) < n:
            raise UsageError(f"the reference log has {len(signals['v_ref'])} samples, the run "
                             f"needs {n}")
        v = np.asarray(signals["v_ref"][:n], dtype=float)
        dt = t[1] - t[0] if n > 1 else 1.0
        x = integrate(v, dt) if "x_ref" not in signals else np.asarray(signals["x_ref"][:n], float)
        a = np.gradient(v, dt) if "a_ref" not in signals else np.asarray(signals["a_ref"][:n],
                                                                         float)
        return ReferenceSignals(v, x, a, np.zeros_like(v), "velocity", estimate_period(v, dt))


class ExpTorque(Reference):
    """Open-loop torque ``u = u_start exp(growth t) sin(2 pi f t)``, clipped at ``u_max``.

    Step 1 of the identification (thesis §3.1): gross sliding in both directions with
    growing velocity, so inertia, viscous and Coulomb friction separate.
    """

    name = "exp_torque"
    doc = "identification step 1: open-loop exponentially growing torque, both directions"
    params = (
        Param("u_start", float, 0.02, "V", "initial torque amplitude", low=0.0, strict_low=True),
        Param("growth", float, 0.05, "1/s", "exponential growth rate of the amplitude", low=0.0),
        Param("frequency", float, 2.0, "Hz", "direction changes per second / 2", low=0.0,
              strict_low=True),
        Param("u_max", float, 0.04, "V", "amplitude limit", low=0.0, strict_low=True),
    )

    def build(self, values, t):
        amp = np.minimum(values["u_start"] * np.exp(values["growth"] * t), values["u_max"])
        u = amp * np.sin(2.0 * math.pi * values["frequency"] * t)
        z = np.zeros_like(t)
        return ReferenceSignals(z, z.copy(), z.copy(), u, "open_loop", None)


class TorqueRamps(Reference):
    """Open-loop staircase of linear torque ramps with growing peaks (thesis Figure 3-2).

    Ramp i goes from 0 to ``±(u_first + i u_step)`` and back at ``rate``, alternating
    direction, with ``rest`` seconds at zero torque before each ramp.
    """

    name = "torque_ramps"
    doc = "identification step 2: open-loop torque ramps with growing peaks (breakaway)"
    params = (
        Param("u_first", float, 0.012, "V", "peak of the first ramp", low=0.0, strict_low=True),
        Param("u_step", float, 0.002, "V", "peak increase per ramp", low=0.0),
        Param("rate", float, 0.05, "V/s", "ramp rate", low=0.0, strict_low=True),
        Param("ramps", int, 10, "", "number of ramps", low=1, high=10000),
        Param("rest", float, 0.3, "s", "zero torque before each ramp", low=0.0),
        Param("alternate", bool, True, "", "alternate the direction of the ramps"),
    )

    def segments(self, values):
        """``(start, peak time, end, peak)`` of each ramp, s and V."""
        out, t0 = [], 0.0
        for i in range(values["ramps"]):
            peak = values["u_first"] + i * values["u_step"]
            sign = -1.0 if values["alternate"] and i % 2 else 1.0
            start = t0 + values["rest"]
            half = peak / values["rate"]
            out.append((start, start + half, start + 2 * half, sign * peak))
            t0 = start + 2 * half
        return out

    def build(self, values, t):
        u = np.zeros_like(t)
        for start, top, end, peak in self.segments(values):
            up = (t >= start) & (t < top)
            down = (t >= top) & (t < end)
            u[up] = peak * (t[up] - start) / (top - start)
            u[down] = peak * (end - t[down]) / (end - top)
        z = np.zeros_like(t)
        return ReferenceSignals(z, z.copy(), z.copy(), u, "open_loop", None)


class CosinePosition(Reference):
    """PI position tracking of ``x_d = A (cos(w t) - 1)`` with small ``A`` (step 3).

    The thesis's ``x_d = A cos(w t)``, shifted so that it starts where the stick rests.
    A P position loop (``controller.Kx``) sets the velocity command of the PI loop.
    """

    name = "cosine_position"
    doc = "identification step 3: low-amplitude cosine position tracking (Stribeck velocity)"
    # Below about 1.6 vs the Stribeck curve's negative slope exceeds the damping K Km of
    # the rig's PI (K = 0.005) and the stick hunts; K = 0.05 is half the largest gain
    # stable at 1 kHz on fcls2001 (2 J / (Km dt) = 0.099) and holds steady sliding above it.
    controller_defaults = {"K": 0.05, "tau_I": 0.02, "anti_windup": 0.1}
    params = (
        Param("x_amplitude", float, 0.1, "rad", "position amplitude A", low=0.0,
              strict_low=True),
        Param("omega", float, 0.5, "rad/s", "angular frequency", low=0.0, strict_low=True),
    )

    def build(self, values, t):
        A, w = values["x_amplitude"], values["omega"]
        x = A * (np.cos(w * t) - 1.0)
        v = -A * w * np.sin(w * t)
        a = -A * w * w * np.cos(w * t)
        return ReferenceSignals(v, x, a, np.zeros_like(t), "position", 2.0 * math.pi / w)


class Presliding(Reference):
    """Open-loop torque oscillation below breakaway, ``u = u_amplitude sin(2 pi f t)`` (step 4)."""

    name = "presliding"
    doc = "identification step 4: sub-breakaway torque oscillation (bristle stiffness)"
    params = (
        Param("u_amplitude", float, 0.005, "V", "torque amplitude (keep Km u well below Fs)",
              low=0.0, strict_low=True),
        Param("frequency", float, 0.5, "Hz", "oscillation frequency", low=0.0, strict_low=True),
    )

    def build(self, values, t):
        u = values["u_amplitude"] * np.sin(2.0 * math.pi * values["frequency"] * t)
        z = np.zeros_like(t)
        return ReferenceSignals(z, z.copy(), z.copy(), u, "open_loop", None)


EXPERIMENTS = ("exp_torque", "torque_ramps", "cosine_position", "presliding")


MIN_PERIOD_SAMPLES = 20  # a shorter "period" is noise, not motion
MIN_PERIODS = 2  # whole periods a log must hold for its period to count
MIN_CORRELATION = 0.5  # normalised autocorrelation at the period
REPEAT_RATIO = 1.25  # every whole period's RMS within this factor of every other's


def detect_period(v, dt, min_samples=MIN_PERIOD_SAMPLES, min_periods=MIN_PERIODS,
                  min_correlation=MIN_CORRELATION):
    """Motion period of ``v`` from its autocorrelation: ``(period in s, None)`` or
    ``(None, reason)``.

    The signal is detrended (a tilted reference) and correlated with itself
    shifted by each lag (Pearson, over the overlap); the period is the first lag
    after that correlation has gone negative at which it comes back to within 10 %
    of its highest value, refined on the furthest multiple of it the log holds and
    by a parabola through the peak. White noise only touches lag 0, so it cannot
    make a short period. The log must hold ``min_periods`` whole periods of at
    least ``min_samples`` samples each, and the correlation at the period must
    reach ``min_correlation``.
    """
    v = np.asarray(v, dtype=float)
    n = len(v)
    if n < min_periods * min_samples:
        return None, f"{n} samples are too few for {min_periods} periods of " \
                     f"{min_samples} samples"
    k = np.arange(n, dtype=float)
    x = v - np.polyval(np.polyfit(k, v, 1), k)
    scale = max(float(np.max(np.abs(v))), 1e-300)
    if not np.any(np.abs(x) > 1e-9 * scale) or float(np.max(np.abs(v))) == 0.0:
        return None, "v_ref is constant (or a ramp): it has no period"
    ac = _lag_correlation(x)
    max_lag = n // min_periods
    neg = np.flatnonzero(ac[1:max_lag + 1] < 0.0)
    if not len(neg):
        return None, (f"v_ref does not repeat within {max_lag * dt:g} s (half the log): "
                      f"the log holds fewer than {min_periods} periods")
    start = int(neg[0]) + 1
    seg = ac[start:max_lag + 1]
    top = float(np.max(seg))
    if top < min_correlation:
        return None, (f"v_ref is not periodic with a period of at most {max_lag * dt:g} s "
                      f"({min_periods} in the log): its autocorrelation reaches only "
                      f"{round(top, 2) + 0.0:.2f} there, needs {min_correlation:g}")
    i = start + int(np.flatnonzero(seg >= 0.9 * top)[0])
    below = np.flatnonzero(ac[i:max_lag + 1] < 0.5 * top)
    j = i + (int(below[0]) if len(below) else max_lag + 1 - i)
    lag = _peak(ac, i + int(np.argmax(ac[i:j])))
    # the furthest multiple of the period the log holds gives the finest estimate
    m = int(max_lag // lag)
    if m >= 2:
        lo, hi = int(m * lag - lag / 4), min(int(m * lag + lag / 4) + 1, n - 1)
        if hi > lo and float(np.max(ac[lo:hi])) >= min_correlation:
            lag = _peak(ac, lo + int(np.argmax(ac[lo:hi]))) / m
    if lag < min_samples:
        return None, (f"v_ref repeats every {lag:.3g} samples, below the {min_samples} a motion "
                      "period needs (noise?)")
    if n < min_periods * lag:
        return None, (f"the log holds fewer than {min_periods} whole periods of v_ref "
                      f"({lag * dt:.4g} s)")
    # a shape that recurs at other amplitudes (plateaus at 3, 6 and 12 rad/s) correlates
    # with itself but does not repeat: a learning compensator would learn one period's
    # friction and meet another's. So every whole period's RMS must be within
    # REPEAT_RATIO of every other's (noise adds alike to each: it cannot fail this)
    edges = np.round(np.arange(int(n // lag) + 1) * lag).astype(int)
    rms = [float(np.sqrt(np.mean(x[a:b] ** 2)))
           for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
    if len(rms) >= 2 and max(rms) > REPEAT_RATIO * min(rms):
        return None, (f"v_ref does not repeat: its shape recurs every {lag * dt:.4g} s, but "
                      f"the periods' RMS runs from {min(rms):.3g} to {max(rms):.3g} (at most "
                      f"x{REPEAT_RATIO:g})")
    return float(lag * dt), None


def _lag_correlation(x):
    """Pearson correlation of ``x[:n-L]`` with ``x[L:]`` for every lag ``L`` (by FFT)."""
    n = len(x)
    k = np.arange(n)
    nfft = 1 << int(2 * n - 1).bit_length()
    f = np.fft.rfft(x, nfft)
    sab = np.fft.irfft(f * np.conj(f), nfft)[:n]
    c1 = np.concatenate([[0.0], np.cumsum(x)])
    c2 = np.concatenate([[0.0], np.cumsum(x * x)])
    m = (n - k).astype(float)
    sa, saa = c1[n - k], c2[n - k]  # the head x[:n-L]
    sb, sbb = c1[n] - c1[k], c2[n] - c2[k]  # the tail x[L:]
    cov = sab / m - sa * sb / m ** 2
    var = np.maximum(saa / m - (sa / m) ** 2, 0.0) * np.maximum(sbb / m - (sb / m) ** 2, 0.0)
    out = np.zeros(n)
    ok = var > 1e-24 * max(float(c2[n]) / n, 1e-300) ** 2
    out[ok] = cov[ok] / np.sqrt(var[ok])
    return out


def _peak(y, i):
    """Sub-sample position of the maximum at ``i`` (parabola through three samples)."""
    if 0 < i < len(y) - 1:
        a, b, c = y[i - 1], y[i], y[i + 1]
        den = a - 2.0 * b + c
        if den < 0.0:
            return i + 0.5 * (a - c) / den
    return float(i)


def estimate_period(v, dt):
    """Motion period of ``v`` in s, or None (see :func:`detect_period`)."""
    return detect_period(v, dt)[0]


REFERENCES: dict[str, Reference] = {r.name: r for r in (
    Sine(), Turnaround(), Triangle(), FromLog(), ExpTorque(), TorqueRamps(), CosinePosition(),
    Presliding())}
