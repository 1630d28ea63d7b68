"""An independent "foreign lab" log generator for testing ``fcls import`` + ``fcls identify``.

Everything here is written from the plant equations alone and imports nothing from
``fcls_cli``: its own stiff integrator, its own identification experiments (other
profiles and other controllers than fcls's), its own sensors, and CSV exports in raw
units with a TOML mapping file, the way another lab's software would hand its data
over.

Plant at the motor shaft (SI)::

    J dv/dt = Km u_act - F                     dx/dt = v
    g(v)    = Fc_d + (Fs_d - Fc_d) exp(-(v/vs)^2)        d = sign(v)
    dz/dt   = v - sigma0 |v| z / g(v)
    F       = sigma0 z + sigma1 dz/dt + sigma2 v

``u`` (V; ``Km`` in N m/V) is held over each sample (zero-order hold) and acts
``act_delay`` samples after it was computed, clipped to ``+-u_max``.

Integrator (sub-steps ``h = dt / nsub``, ``nsub >= 100`` and ``h sqrt(sigma0/J) <= 0.05``):
over a sub-step ``v`` is taken linear in time, ``v0 -> v1`` (``v1`` unknown: implicit),
and the bristle rate frozen at the mid-step velocity, ``a = sigma0 |vm| / g(vm)``; the
``z`` equation ``dz/dt = v(t) - a z`` is then linear and solved exactly (exponential
kernels ``phi, psi, chi, omega`` of ``a h``, no stiffness limit however large ``a h``)::

    z1    = z0 + h (v0 - a z0) phi + (v1 - v0) h (phi - chi)
    int z = h z0 phi + h^2 v0 psi + h^2 (v1 - v0) omega

and the momentum balance over the sub-step, with ``int sigma1 dz/dt = sigma1 (z1 - z0)``
exact, is one scalar equation in ``v1``::

    J (v1 - v0) = h Km u - sigma0 int z - sigma1 (z1 - z0) - sigma2 h (v0 + v1) / 2

solved by a secant iteration (a bracketed Illinois iteration as fallback). ``z1`` is a
convex combination of ``z0`` and ``v(t)/a``; when ``v`` changes by a large fraction of
itself within one sub-step (a violent torque reversal at few sub-steps) ``v(t)/a`` can
exceed ``max(Fs)/sigma0``, and ``z1`` is clipped there (the clip never acts in the
experiments at the default sub-steps);
``x1 = x0 + h (v0 + v1) / 2``. Second order; checked against Radau in
``tests/test_foreign.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

DT = 1e-3  # s: the sample time (1 kHz)
EXPERIMENTS = ("gross_sliding", "breakaway", "low_velocity", "presliding")
# fcls's identification experiment labels, by role
LABELS = {"gross_sliding": "exp_torque", "breakaway": "torque_ramps",
          "low_velocity": "cosine_position", "presliding": "presliding"}

# controller modes of the simulation kernel
_OPEN, _VEL_PI, _RAMPS, _POS_PID = 0, 1, 2, 3


# ---------------------------------------------------------------------------- truth
@dataclass(frozen=True)
class Truth:
    """The true plant: inertia, motor constant and LuGre friction per direction.

    Attributes
    ----------
    J : float
        Inertia, kg m^2.
    Km : float
        Motor constant, N m/V.
    Fc_pos, Fc_neg, Fs_pos, Fs_neg : float
        Coulomb and static friction levels for v > 0 and v < 0, N m (magnitudes).
    vs : float
        Stribeck velocity, rad/s.
    sigma0, sigma1, sigma2 : float
        Bristle stiffness (N m/rad), bristle damping and viscous friction (N m s/rad).
    u_max : float
        Actuator saturation, V.
    act_delay : int
        Actuation delay, samples.
    """

    J: float
    Km: float
    Fc_pos: float
    Fc_neg: float
    Fs_pos: float
    Fs_neg: float
    vs: float
    sigma0: float
    sigma1: float
    sigma2: float
    u_max: float = 4.8
    act_delay: int = 0

    @property
    def Fs_max(self):
        """The larger static friction level, N m."""
        return max(self.Fs_pos, self.Fs_neg)

    @property
    def Fs_min(self):
        """The smaller static friction level, N m."""
        return min(self.Fs_pos, self.Fs_neg)

    def scaled(self, factor):
        """The same plant with every friction level (Fc, Fs) multiplied by ``factor``."""
        return replace(self, Fc_pos=self.Fc_pos * factor, Fc_neg=self.Fc_neg * factor,
                       Fs_pos=self.Fs_pos * factor, Fs_neg=self.Fs_neg * factor)

    def g(self, v):
        """Stribeck level ``g(v) = Fc_d + (Fs_d - Fc_d) exp(-(v/vs)^2)`` (d = sign v, pos at 0)."""
        v = np.asarray(v, float)
        fc = np.where(v < 0, self.Fc_neg, self.Fc_pos)
        fs = np.where(v < 0, self.Fs_neg, self.Fs_pos)
        return fc + (fs - fc) * np.exp(-(v / self.vs) ** 2)

    def stribeck(self, v):
        """Steady-state friction ``F_ss(v) = g(v) sgn(v) + sigma2 v``, N m."""
        v = np.asarray(v, float)
        return self.g(v) * np.sign(v) + self.sigma2 * v

    def array(self):
        """Parameters in the kernel's order."""
        return np.array([self.J, self.Km, self.Fc_pos, self.Fc_neg, self.Fs_pos, self.Fs_neg,
                         self.vs, self.sigma0, self.sigma1, self.sigma2, self.u_max], float)


def critical_sigma1(J, sigma0, sigma2, zeta=1.0):
    """``sigma1 = 2 zeta sqrt(sigma0 J) - sigma2`` (the thesis's damping rule)."""
    return 2.0 * zeta * math.sqrt(sigma0 * J) - sigma2


# -------------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class Sensors:
    """The rig's sensors.

    Attributes
    ----------
    encoder_resolution : float
        q, rad/count (> 0).
    velocity_source : str
        ``"tacho"`` or ``"encoder_difference"``.
    tacho_gain_error : float
        Relative gain error of the tacho (measured = (1 + e) v + ...).
    tacho_offset : float
        Tacho bias, rad/s.
    tacho_noise : float
        White-noise std, rad/s.
    tacho_filter_tau : float
        First-order filter time constant, s (0: none).
    tacho_quantisation : float
        Quantisation step of the tacho reading, rad/s (0: none).
    difference_samples : int
        N of the encoder-difference velocity ``(c[k] - c[k-N]) q / (N dt)``.
    velocity_delay : int
        Samples by which the velocity reading lags.
    u_log : str
        What the log's ``u`` is: ``"applied"`` (what acted on the plant over the
        sample: saturated and delayed), ``"saturated"`` (the controller's output after
        the clip, before the actuation delay) or ``"commanded"`` (before the clip).
    """

    encoder_resolution: float = 1.32e-5
    velocity_source: str = "tacho"
    tacho_gain_error: float = 0.0
    tacho_offset: float = 0.0
    tacho_noise: float = 0.0
    tacho_filter_tau: float = 0.0
    tacho_quantisation: float = 0.0
    difference_samples: int = 1
    velocity_delay: int = 0
    u_log: str = "applied"

    def __post_init__(self):
        if self.velocity_source not in ("tacho", "encoder_difference"):
            raise ValueError(f"velocity_source {self.velocity_source!r}")
        if self.u_log not in ("applied", "saturated", "commanded"):
            raise ValueError(f"u_log {self.u_log!r}")
        if not self.encoder_resolution > 0 or self.difference_samples < 1:
            raise ValueError("encoder_resolution must be > 0 and difference_samples >= 1")

    def array(self):
        """Float parameters in the kernel's order."""
        alpha = 1.0 if self.tacho_filter_tau <= 0 else -math.expm1(-DT / self.tacho_filter_tau)
        return np.array([self.encoder_resolution, self.tacho_gain_error, self.tacho_offset,
                         self.tacho_noise, alpha, self.tacho_quantisation], float)

    def int_array(self):
        """Integer parameters in the kernel's order."""
        return np.array([1 if self.velocity_source == "encoder_difference" else 0,
                         self.difference_samples, self.velocity_delay], np.int64)


@dataclass(frozen=True)
class RawFormat:
    """How the foreign software writes its CSV: column names, raw units, delimiter.

    ``SI = gain * (raw - offset)`` for every column. ``vel_gain = None`` picks the
    natural raw unit: tacho volts with ``tacho_volts_gain``, or for an encoder
    difference the integer count difference over N samples (gain ``q / (N dt)``).

    Attributes
    ----------
    time_column, enc_column, vel_column, u_column, vref_column, xref_column : str
    time_gain : float
        s per raw time unit (the time column holds integers ``k dt / time_gain``).
    tacho_volts_gain, tacho_volts_offset : float
        rad/s per V and the raw offset in V (tacho case).
    u_gain, u_offset : float or None
        V per raw unit and raw offset; ``u_gain=None`` means torque in mN m
        (``gain = 1e-3 / Km``).
    ref_gain : float
        rad (or rad/s) per raw unit of the reference columns (pi/180: degrees).
    delimiter : str
    by_index : bool
        Name the columns in the mapping by 0-based index instead of header name.
    """

    time_column: str = "time_ms"
    time_gain: float = 1e-3
    enc_column: str = "enc_counts"
    vel_column: str = "tacho_V"
    tacho_volts_gain: float = -4.226288
    tacho_volts_offset: float = -0.0022
    u_column: str = "cmd_mA"
    u_gain: float | None = 1e-3
    u_offset: float = 0.25
    vref_column: str = "vref_raw"
    xref_column: str = "xref_raw"
    ref_gain: float = math.pi / 180.0
    delimiter: str = ","
    by_index: bool = False


# ------------------------------------------------------------------ numba kernel
@njit(cache=True, inline="always")
def _g(v, p):
    """Stribeck level g(v), per direction (pos at v = 0)."""
    if v < 0.0:
        fc, fs = p[3], p[5]
    else:
        fc, fs = p[2], p[4]
    r = v / p[6]
    return fc + (fs - fc) * math.exp(-r * r)


@njit(cache=True, inline="always")
def _kernels(s):
    """phi, psi, chi, omega of s = a h (series below 0.05, closed forms above).

    phi = (1 - e^-s)/s, psi = (s - 1 + e^-s)/s^2, chi = (1 - e^-s - s e^-s)/s^2,
    omega = (s^2/2 - s + 1 - e^-s)/s^3.
    """
    if s < 0.05:
        s2 = s * s
        s3 = s2 * s
        s4 = s3 * s
        return (1.0 - s / 2.0 + s2 / 6.0 - s3 / 24.0 + s4 / 120.0,
                0.5 - s / 6.0 + s2 / 24.0 - s3 / 120.0 + s4 / 720.0,
                0.5 - s / 3.0 + s2 / 8.0 - s3 / 30.0 + s4 / 144.0,
                1.0 / 6.0 - s / 24.0 + s2 / 120.0 - s3 / 720.0 + s4 / 5040.0)
    om = -math.expm1(-s)                       # 1 - e^-s
    e = 1.0 - om
    s2 = s * s
    return om / s, (s - om) / s2, (om - s * e) / s2, (0.5 * s2 - s + om) / (s2 * s)


@njit(cache=True, inline="always")
def _residual(v1, v0, z0, h, tq, p):
    """Momentum residual of a sub-step for the trial new velocity v1; also z1.

    v is linear in time over the sub-step (v0 -> v1) and the bristle rate is frozen at
    the mid-step velocity, a = sigma0 |vm| / g(vm); the z equation is then linear and
    solved exactly (and z1 clipped to +-max(Fs)/sigma0, see below):
    z1    = z0 + h (v0 - a z0) phi + (v1 - v0) h (phi - chi)
    int z = h z0 phi + h^2 v0 psi + h^2 (v1 - v0) omega
    """
    J, sigma0, sigma1, sigma2 = p[0], p[7], p[8], p[9]
    vm = 0.5 * (v0 + v1)
    a = sigma0 * abs(vm) / _g(vm, p)
    phi, psi, chi, om = _kernels(a * h)
    dv = v1 - v0
    z1 = z0 + h * (v0 - a * z0) * phi + dv * h * (phi - chi)
    # z1 is a convex combination of z0 and v(t)/a; with a from the mid-step velocity
    # v(t)/a can exceed max(Fs)/sigma0 when v changes by a large fraction of itself
    # within one sub-step (a violent reversal): keep the invariant |z| <= max(Fs)/sigma0
    zmax = max(p[4], p[5]) / sigma0
    z1 = min(max(z1, -zmax), zmax)
    iz = h * z0 * phi + h * h * (v0 * psi + dv * om)
    # J (v1 - v0) = h Km u - sigma0 int z - sigma1 (z1 - z0) - sigma2 h vm
    r = J * dv - h * tq + sigma0 * iz + sigma1 * (z1 - z0) + sigma2 * h * vm
    return r, z1


@njit(cache=True)
def _substep(x0, v0, z0, h, tq, p):
    """One implicit sub-step of length h under torque tq: new (x, v, z).

    The residual R(v1) increases with v1 (slope about J: the J/h term dominates every
    friction slope at these step sizes), so the secant iteration from the explicit
    guess converges in a few steps; a bracketed Illinois iteration is the fallback.
    """
    J = p[0]
    tol = 1e-14 * (1.0 + abs(v0))
    # explicit (forward) guess from the friction at the start of the sub-step
    f0 = _friction(v0, z0, p)
    va, vb = v0, v0 + h * (tq - f0) / J
    ra, _ = _residual(va, v0, z0, h, tq, p)
    if vb == va:
        vb = va + 1e-9 * (1.0 + abs(v0))
    rb, z1 = _residual(vb, v0, z0, h, tq, p)
    for _ in range(12):                       # secant
        if rb == ra:
            break
        vc = vb - rb * (vb - va) / (rb - ra)
        va, ra = vb, rb
        vb = vc
        rb, z1 = _residual(vb, v0, z0, h, tq, p)
        if abs(vb - va) <= tol or rb == 0.0:
            return x0 + 0.5 * h * (v0 + vb), vb, z1
    # fallback: bracket the root and use Illinois regula falsi
    fmax = max(p[4], p[5]) + abs(p[9] * v0) + abs(tq)
    width = 2.0 * h * fmax / J + 1e-12 * (1.0 + abs(v0))
    lo, hi = v0 - width, v0 + width
    rlo, _ = _residual(lo, v0, z0, h, tq, p)
    while rlo > 0.0:
        lo -= width
        width *= 2.0
        rlo, _ = _residual(lo, v0, z0, h, tq, p)
    rhi, _ = _residual(hi, v0, z0, h, tq, p)
    while rhi < 0.0:
        hi += width
        width *= 2.0
        rhi, _ = _residual(hi, v0, z0, h, tq, p)
    side = 0
    v1 = v0
    for _ in range(200):
        v1 = (lo * rhi - hi * rlo) / (rhi - rlo)
        r, z1 = _residual(v1, v0, z0, h, tq, p)
        if r == 0.0:
            break
        if r < 0.0:
            lo, rlo = v1, r
            if side == -1:
                rhi *= 0.5
            side = -1
        else:
            hi, rhi = v1, r
            if side == 1:
                rlo *= 0.5
            side = 1
        if hi - lo < tol:
            break
    _, z1 = _residual(v1, v0, z0, h, tq, p)
    return x0 + 0.5 * h * (v0 + v1), v1, z1


@njit(cache=True)
def _sample(x, v, z, tq, nsub, p):
    """Advance the plant over one sample DT with the torque held."""
    h = DT / nsub
    for _ in range(nsub):
        x, v, z = _substep(x, v, z, h, tq, p)
    return x, v, z


@njit(cache=True)
def _friction(v, z, p):
    """F = sigma0 z + sigma1 dz/dt + sigma2 v at an instant."""
    sigma0 = p[7]
    dz = v - sigma0 * abs(v) * z / _g(v, p)
    return sigma0 * z + p[8] * dz + p[9] * v


@njit(cache=True)
def _sense(k, x, v, counts, pre, vm, filt, sp, si, noise, phase, c0):
    """Sensor readings at sample k (fills counts[k], pre[k], vm[k]); returns the filter state.

    counts[k] = c0 + floor(x / q + phase); tacho: pre = quant((1 + e) lowpass(v) + b + n);
    encoder difference: pre = (counts[k] - counts[k-N]) q / (N dt); vm[k] = pre[k - d].
    """
    q = sp[0]
    counts[k] = c0 + math.floor(x / q + phase)
    if si[0] == 1:
        nd = si[1]
        kk = k - nd if k >= nd else 0
        pre[k] = (counts[k] - counts[kk]) * q / (nd * DT)
    else:
        filt = v if k == 0 else filt + sp[4] * (v - filt)   # y_k = y_{k-1} + alpha (v_k - y_{k-1})
        s = (1.0 + sp[1]) * filt + sp[2] + sp[3] * noise[k]
        if sp[5] > 0.0:
            s = sp[5] * math.floor(s / sp[5] + 0.5)
        pre[k] = s
    d = si[2]
    vm[k] = pre[k - d] if k >= d else pre[0]
    return filt


@njit(cache=True)
def _sense_trace(x, v, sp, si, noise, phase, c0):
    """The sensor readings of a whole trajectory (the same code as inside the loop)."""
    n = len(x)
    counts = np.zeros(n, np.int64)
    pre = np.zeros(n)
    vm = np.zeros(n)
    filt = 0.0
    for k in range(n):
        filt = _sense(k, x[k], v[k], counts, pre, vm, filt, sp, si, noise, phase, c0)
    return counts, vm


@njit(cache=True)
def _simulate(mode, n, nsub, p, act_delay, sp, si, noise, phase, c0, x0,
              u_open, x_ref, v_ref, ctrl, segs):
    """Simulate n samples with the controller ``mode``; sensors are read in the loop.

    Modes: 0 open loop (u = u_open); 1 PI on velocity (ctrl = K, Ki, I_max);
    2 torque ramps released when the encoder leaves a band (ctrl = band counts, lead-in
    samples; segs rows = direction, slope V/s, peak V, wait s); 3 PID on position acting
    directly on u (ctrl = Kp, Ki, Kd, I_max).
    """
    x = np.zeros(n)
    v = np.zeros(n)
    z = np.zeros(n)
    F = np.zeros(n)
    u_cmd = np.zeros(n)
    u_sat = np.zeros(n)
    u_act = np.zeros(n)
    counts = np.zeros(n, np.int64)
    pre = np.zeros(n)
    vm = np.zeros(n)
    m = segs.shape[0]
    brk_k = np.full(max(m, 1), -1, np.int64)
    start_k = np.full(max(m, 1), -1, np.int64)
    brk_u = np.zeros(max(m, 1))
    q = sp[0]
    umax = p[10]
    xk, vk, zk = x0, 0.0, 0.0
    filt = 0.0
    integ = 0.0
    # ramp state machine
    seg, phase_r, level, wait_end, cref = 0, 2, 0.0, int(ctrl[1]), np.int64(0)
    for k in range(n):
        x[k], v[k], z[k] = xk, vk, zk
        F[k] = _friction(vk, zk, p)
        filt = _sense(k, xk, vk, counts, pre, vm, filt, sp, si, noise, phase, c0)
        xm = (counts[k] - c0) * q
        if mode == _OPEN:
            u = u_open[k]
        elif mode == _VEL_PI:
            e = v_ref[k] - vm[k]
            u = ctrl[0] * e + integ                    # u = K e + I
            integ = min(max(integ + ctrl[1] * DT * e, -ctrl[2]), ctrl[2])
        elif mode == _POS_PID:
            e = x_ref[k] - xm
            integ = min(max(integ + ctrl[1] * DT * e, -ctrl[3]), ctrl[3])
            u = ctrl[0] * e + integ + ctrl[2] * (v_ref[k] - vm[k])
        else:  # torque ramps
            if phase_r == 2:                           # waiting at zero torque
                if k >= wait_end and seg < m:
                    phase_r, level, cref = 0, 0.0, counts[k]
                    start_k[seg] = k
            if phase_r == 0 or phase_r == 1:
                if abs(counts[k] - cref) > ctrl[0]:    # left the rest band: release
                    brk_k[seg] = k
                    brk_u[seg] = segs[seg, 0] * level
                    phase_r, level = 2, 0.0
                    wait_end = k + int(segs[seg, 3] / DT)
                    seg += 1
                elif phase_r == 0:
                    level += segs[seg, 1] * DT
                    if level >= segs[seg, 2]:
                        level, phase_r = segs[seg, 2], 1
                else:
                    level -= segs[seg, 1] * DT
                    if level <= 0.0:                   # peak passed without breakaway
                        phase_r, level = 2, 0.0
                        wait_end = k + int(segs[seg, 3] / DT)
                        seg += 1
            u = segs[seg - 1 if seg >= m else seg, 0] * level if m > 0 else 0.0
        u_cmd[k] = u
        u_sat[k] = min(max(u, -umax), umax)
        u_act[k] = u_sat[k - act_delay] if k >= act_delay else 0.0
        xk, vk, zk = _sample(xk, vk, zk, p[1] * u_act[k], nsub, p)
    return x, v, z, F, u_cmd, u_sat, u_act, counts, vm, start_k, brk_k, brk_u


def substeps(truth, nsub=None):
    """Sub-steps per sample: ``nsub`` if given, else 100 or more for a fast presliding mode.

    The default resolves the presliding mode, ``h sqrt(sigma0 / J) <= 0.05``.
    """
    if nsub:
        return int(nsub)
    return int(max(100, math.ceil(DT * math.sqrt(truth.sigma0 / truth.J) / 0.05)))


# ---------------------------------------------------------------------------- runs
@dataclass
class Run:
    """One simulated run: true states, what acted, and what the sensors read.

    Attributes
    ----------
    t, x, v, z, F : ndarray
        Time (s), true position (rad), velocity (rad/s), bristle state (rad), friction (N m).
    u : ndarray
        Applied control signal (V): what acted on the plant over each sample.
    u_cmd, u_sat : ndarray
        Controller output before and after the clip (before the actuation delay).
    counts : ndarray of int64
        Encoder counts (with the encoder's offset ``count_offset``).
    x_m, v_m : ndarray
        Measured position and velocity, SI.
    x_ref, v_ref : ndarray or None
        References, where the experiment has one.
    truth : Truth
        The plant of this run (friction levels after the run-to-run variation).
    sensors : Sensors
    experiment : str
    run_index : int
    count_offset : int
    controller : dict or None
        The closed-loop controller (for the mapping's ``[controller]``).
    extra : dict
        ``noise`` (the standard normal draws of the tacho), ``encoder_phase``; for
        breakaway per ramp ``start_k``, ``break_k``, ``break_u``, ``direction``,
        ``slope``, ``peak``; from :func:`make_runs` ``friction_factor``.
    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    z: np.ndarray
    F: np.ndarray
    u: np.ndarray
    u_cmd: np.ndarray
    u_sat: np.ndarray
    counts: np.ndarray
    x_m: np.ndarray
    v_m: np.ndarray
    truth: Truth
    sensors: Sensors
    experiment: str
    x_ref: np.ndarray | None = None
    v_ref: np.ndarray | None = None
    run_index: int = 0
    count_offset: int = 0
    controller: dict | None = None
    extra: dict = field(default_factory=dict)

    @property
    def u_logged(self):
        """The ``u`` the foreign software logs (``sensors.u_log``), V."""
        return {"applied": self.u, "saturated": self.u_sat,
                "commanded": self.u_cmd}[self.sensors.u_log]


class _Env(NamedTuple):
    truth: Truth
    sensors: Sensors
    noise: np.ndarray
    phase: float
    c0: int
    x0: float


def _env(truth, sensors, rng, n, x0):
    """Draw a run's random sensor parts: noise, encoder phase and offset, start position."""
    sensors = sensors or Sensors()
    rng = rng if rng is not None else np.random.default_rng(0)
    noise = rng.standard_normal(n)
    phase = float(rng.uniform(0.0, 1.0))
    c0 = int(rng.integers(1000, 60000))
    if x0 is None:
        x0 = float(rng.uniform(-0.3, 0.3))
    return _Env(truth, sensors, noise, phase, c0, float(x0))


def _run(env, mode, n, experiment, u_open=None, x_ref=None, v_ref=None, ctrl=(0.0,),
         segs=None, controller=None, nsub=None):
    truth, sensors = env.truth, env.sensors
    zeros = np.zeros(n)
    segs = np.zeros((0, 4)) if segs is None else np.asarray(segs, float)
    out = _simulate(mode, n, substeps(truth, nsub), truth.array(), int(truth.act_delay),
                    sensors.array(), sensors.int_array(), env.noise, env.phase, env.c0, env.x0,
                    zeros if u_open is None else np.asarray(u_open, float),
                    zeros if x_ref is None else np.asarray(x_ref, float),
                    zeros if v_ref is None else np.asarray(v_ref, float),
                    np.asarray(ctrl, float), segs)
    x, v, z, F, u_cmd, u_sat, u_act, counts, vm, start_k, brk_k, brk_u = out
    extra = {"noise": env.noise, "encoder_phase": env.phase}
    if mode == _RAMPS:
        extra |= {"start_k": start_k, "break_k": brk_k, "break_u": brk_u,
                 "direction": segs[:, 0].copy(), "slope": segs[:, 1].copy(),
                 "peak": segs[:, 2].copy()}
    return Run(t=np.arange(n) * DT, x=x, v=v, z=z, F=F, u=u_act, u_cmd=u_cmd, u_sat=u_sat,
               counts=counts, x_m=(counts - env.c0) * sensors.encoder_resolution, v_m=vm,
               truth=truth, sensors=sensors, experiment=experiment, x_ref=x_ref, v_ref=v_ref,
               count_offset=env.c0, controller=controller, extra=extra)


def simulate_open_loop(truth, u, x0=0.0, v0=0.0, z0=0.0, nsub=None):
    """Integrate the plant under a sampled, held ``u`` (V): true x, v, z, F at the samples.

    Parameters
    ----------
    truth : Truth
    u : array_like
        Applied control signal per sample (no clip, no delay here).
    x0, v0, z0 : float
        Initial state.
    nsub : int, optional
        Sub-steps per sample (default :func:`substeps`).

    Returns
    -------
    x, v, z, F : ndarray
    """
    u = np.asarray(u, float)
    return _open_loop(u, float(x0), float(v0), float(z0), substeps(truth, nsub), truth.array())


@njit(cache=True)
def _open_loop(u, x0, v0, z0, nsub, p):
    n = len(u)
    x, v, z, F = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    xk, vk, zk = x0, v0, z0
    for k in range(n):
        x[k], v[k], z[k] = xk, vk, zk
        F[k] = _friction(vk, zk, p)
        xk, vk, zk = _sample(xk, vk, zk, p[1] * u[k], nsub, p)
    return x, v, z, F


def sense(x, v, sensors=None, noise=None, phase=0.0, count_offset=0):
    """Sensor readings of a trajectory, computed after the simulation (same code as in-loop).

    Parameters
    ----------
    x, v : array_like
        True positions (rad) and velocities (rad/s) at the samples.
    sensors : Sensors, optional
    noise : array_like, optional
        Standard normal draws, one per sample (scaled by ``tacho_noise``).
    phase : float
        Encoder phase in counts, [0, 1).
    count_offset : int

    Returns
    -------
    counts, v_m : ndarray
    """
    x = np.asarray(x, float)
    v = np.asarray(v, float)
    sensors = sensors or Sensors()
    noise = np.zeros(len(x)) if noise is None else np.asarray(noise, float)
    return _sense_trace(x, v, sensors.array(), sensors.int_array(), noise, float(phase),
                        int(count_offset))


# --------------------------------------------------------------------- experiments
def gross_sliding(truth, sensors=None, rng=None, x0=None, levels=(0.5, 1.5, 4.0, 10.0, 20.0),
                  accel=60.0, hold=0.25, K=None, Ki=None, nsub=None, design=None):
    """Gross sliding: a PI velocity loop tracking a trapezoidal velocity wave of growing size.

    For each level V: ramp 0 -> +V at ``accel``, hold, ramp +V -> -V, hold, ramp -V -> 0
    (zero net displacement per level). The controller acts on the measured velocity:
    ``u = K e + I``, ``I += Ki dt e`` (clipped to +-0.5 V), ``e = v_ref - v_m``.

    Parameters
    ----------
    truth : Truth
    sensors : Sensors, optional
    rng : numpy.random.Generator, optional
    x0 : float, optional
        Start position (drawn when None).
    levels : sequence of float
        Plateau velocities, rad/s.
    accel : float
        |dv_ref/dt| on the ramps, rad/s^2.
    hold : float
        Plateau duration, s.
    K, Ki : float, optional
        Gains (V/(rad/s), V/rad); default a loop gain ``K Km dt / J = 0.3`` and an
        integral zero at 100 rad/s.

    nsub : int, optional
        Integrator sub-steps per sample (default :func:`substeps`).
    design : Truth, optional
        The plant the lab designs the input and gains for (default ``truth``;
        :func:`make_runs` passes the nominal plant, so a run's friction variation does
        not leak into its input).

    Returns
    -------
    Run
    """
    pieces = []
    for lv in levels:
        up = np.arange(0.0, lv, accel * DT)
        hd = np.full(int(round(hold / DT)), lv)
        dn = np.arange(lv, -lv, -accel * DT)
        pieces += [up, hd, dn, -hd, -up[::-1]]
    pieces.append(np.zeros(int(0.2 / DT)))
    v_ref = np.concatenate([np.zeros(int(0.1 / DT))] + pieces)
    n = len(v_ref)
    d = design or truth
    K = 0.3 * d.J / (d.Km * DT) if K is None else K
    Ki = 100.0 * K if Ki is None else Ki
    env = _env(truth, sensors, rng, n, x0)
    x_ref = env.x0 + np.concatenate([[0.0], np.cumsum(v_ref[:-1]) * DT])
    run = _run(env, _VEL_PI, n, "gross_sliding", x_ref=None, v_ref=v_ref,
               ctrl=(K, Ki, 0.5), controller={"type": "velocity_pi", "K": K, "Ki": Ki,
                                              "integrator_limit": 0.5}, nsub=nsub)
    run.extra["x_ref"] = x_ref
    return run


def breakaway(truth, sensors=None, rng=None, x0=None, peaks=(1.3, 1.3, 1.6, 1.6, 2.0, 2.0),
              slopes=(2.0, 2.0, 5.0, 5.0, 10.0, 10.0), band=3, wait=0.4, lead_in=0.2,
              torque_scale=None, nsub=None, design=None):
    """Breakaway: triangular torque ramps released when the encoder leaves a rest band.

    Ramp ``i`` (direction alternating +, -) rises at ``slopes[i] * torque_scale`` N m/s
    towards ``peaks[i] * torque_scale`` N m and back down; as soon as the encoder count
    differs from its value at the ramp start by more than ``band`` counts the torque is
    set to 0, and the stick is left ``wait`` s to come to rest.

    Parameters
    ----------
    truth : Truth
    sensors : Sensors, optional
    rng : numpy.random.Generator, optional
    x0 : float, optional
    peaks, slopes : sequence of float
        Ramp peaks and slopes in units of ``torque_scale`` (N m) and ``torque_scale``/s.
    band : int
        Rest band, counts.
    wait, lead_in : float
        Rest after each ramp and before the first, s.
    torque_scale : float, optional
        The lab's rough breakaway torque (default the truth's larger Fs).

    nsub : int, optional
        Integrator sub-steps per sample (default :func:`substeps`).
    design : Truth, optional
        The plant the lab designs the input and gains for (default ``truth``;
        :func:`make_runs` passes the nominal plant, so a run's friction variation does
        not leak into its input).

    Returns
    -------
    Run
        ``extra`` holds per ramp ``start_k``, ``break_k`` (-1: no breakaway) and
        ``break_u`` (V at the release).
    """
    ts = (design or truth).Fs_max if torque_scale is None else torque_scale
    m = len(peaks)
    segs = np.array([[1.0 if i % 2 == 0 else -1.0, slopes[i] * ts / truth.Km,
                      peaks[i] * ts / truth.Km, wait] for i in range(m)])
    n = int(lead_in / DT) + sum(int(2 * s[2] / s[1] / DT) + int(wait / DT) + 2 for s in segs)
    env = _env(truth, sensors, rng, n, x0)
    return _run(env, _RAMPS, n, "breakaway", ctrl=(float(band), lead_in / DT), segs=segs,
                controller={"type": "torque_ramp_release", "band_counts": int(band)},
                nsub=nsub)


def low_velocity(truth, sensors=None, rng=None, x0=None, amplitude=0.1, period=8.0, cycles=1,
                 shape="sine", Kp=None, Ki=None, Kd=None, nsub=None, design=None):
    """Low velocity: a PID position loop acting directly on u, tracking a slow wave.

    ``x_ref = x_start + A w(t)`` with ``w`` a unit triangle (or sine) of ``period``;
    ``u = Kp e + I + Kd (v_ref - v_m)``, ``I += Ki dt e`` (clipped to +-0.2 V),
    ``e = x_ref - x_m``. The stick sticks at each reversal and, at these speeds and
    this stiffness, stick-slips along the way.

    Parameters
    ----------
    truth : Truth
    sensors : Sensors, optional
    rng : numpy.random.Generator, optional
    x0 : float, optional
    amplitude : float
        A, rad.
    period : float
        s.
    cycles : int
    shape : str
        ``"triangle"`` or ``"sine"``.
    Kp, Ki, Kd : float, optional
        Gains (V/rad, V/(rad s), V s/rad); default a soft position loop, stiffness
        ``Km Kp = Fs_max / 0.01 rad`` (it breaks the stick loose at 0.01 rad of error),
        damping ratio 0.3 with J, ``Ki = 0.5 Kp``.

    nsub : int, optional
        Integrator sub-steps per sample (default :func:`substeps`).
    design : Truth, optional
        The plant the lab designs the input and gains for (default ``truth``;
        :func:`make_runs` passes the nominal plant, so a run's friction variation does
        not leak into its input).

    Returns
    -------
    Run
        With ``x_ref`` and ``v_ref``.
    """
    n = int(round(cycles * period / DT)) + int(0.3 / DT)
    t = np.arange(n) * DT
    ph = 2 * np.pi * t / period
    if shape == "sine":
        w, dw = np.sin(ph), np.cos(ph) * 2 * np.pi / period
    elif shape == "triangle":
        w = (2 / np.pi) * np.arcsin(np.sin(ph))                # unit triangle, starts rising
        dw = np.sign(np.cos(ph)) * 4.0 / period
    else:
        raise ValueError(f"shape {shape!r}")
    end = t >= cycles * period
    w[end], dw[end] = 0.0, 0.0
    d = design or truth
    Kp = d.Fs_max / 0.01 / d.Km if Kp is None else Kp
    wn = math.sqrt(Kp * d.Km / d.J)                            # rad/s of the stuck-free loop
    Kd = 2 * 0.3 * wn * d.J / d.Km if Kd is None else Kd
    Ki = 0.5 * Kp if Ki is None else Ki
    env = _env(truth, sensors, rng, n, x0)
    # the reference starts at the measured start position
    x_start = (math.floor(env.x0 / env.sensors.encoder_resolution + env.phase)
               * env.sensors.encoder_resolution)
    x_ref = x_start + amplitude * w
    v_ref = amplitude * dw
    return _run(env, _POS_PID, n, "low_velocity", x_ref=x_ref, v_ref=v_ref,
                ctrl=(Kp, Ki, Kd, 0.2), controller={"type": "position_pid", "Kp": Kp, "Ki": Ki,
                                                    "Kd": Kd, "integrator_limit": 0.2},
                nsub=nsub)


def presliding(truth, sensors=None, rng=None, x0=None, level=0.6, freq=1.0, duration=6.0,
               torque_scale=None, nsub=None, design=None):
    """Presliding: a torque sine about 0 whose amplitude grows linearly to ``level * Fs``.

    ``Km u = level Fs_min (t / duration) sin(2 pi f t)`` (open loop).

    Parameters
    ----------
    truth : Truth
    sensors : Sensors, optional
    rng : numpy.random.Generator, optional
    x0 : float, optional
    level : float
        Final amplitude as a fraction of ``torque_scale``.
    freq : float
        Hz.
    duration : float
        s.
    torque_scale : float, optional
        Default the truth's smaller Fs.

    nsub : int, optional
        Integrator sub-steps per sample (default :func:`substeps`).
    design : Truth, optional
        The plant the lab designs the input and gains for (default ``truth``;
        :func:`make_runs` passes the nominal plant, so a run's friction variation does
        not leak into its input).

    Returns
    -------
    Run
    """
    ts = (design or truth).Fs_min if torque_scale is None else torque_scale
    n = int(round(duration / DT))
    t = np.arange(n) * DT
    u = level * ts / truth.Km * (t / duration) * np.sin(2 * np.pi * freq * t)
    env = _env(truth, sensors, rng, n, x0)
    return _run(env, _OPEN, n, "presliding", u_open=u, nsub=nsub)


def constant_velocity(truth, v_ref, duration=1.5, sensors=None, rng=None, K=None, Ki=None,
                      nsub=None):
    """Hold a constant velocity with the PI velocity loop (for steady-state checks).

    Parameters
    ----------
    truth : Truth
    v_ref : float
        rad/s.
    duration : float
        s.
    sensors : Sensors, optional
        Default: ideal (a 1e-12 rad encoder, a noise-free tacho).
    K, Ki : float, optional
        As in :func:`gross_sliding`.

    Returns
    -------
    Run
    """
    n = int(round(duration / DT))
    K = 0.3 * truth.J / (truth.Km * DT) if K is None else K
    Ki = 100.0 * K if Ki is None else Ki
    env = _env(truth, sensors or Sensors(encoder_resolution=1e-12), rng, n, 0.0)
    return _run(env, _VEL_PI, n, "constant_velocity", v_ref=np.full(n, float(v_ref)),
                ctrl=(K, Ki, 0.5), controller={"type": "velocity_pi", "K": K, "Ki": Ki,
                                               "integrator_limit": 0.5}, nsub=nsub)


_FUNCS = {"gross_sliding": gross_sliding, "breakaway": breakaway,
          "low_velocity": low_velocity, "presliding": presliding}


def make_runs(truth, experiment, n_runs, seed, variation=0.0, sensors=None, **kwargs):
    """Repeated runs of one experiment with run-to-run variation; seeded.

    Run ``i`` draws from ``SeedSequence([seed, experiment index]).spawn(n_runs)[i]``: its
    friction levels (Fc and Fs together) scaled by ``1 + N(0, variation)``, its start
    position, encoder phase and offset, and its noise. Same arguments -> identical runs
    (and run ``i`` does not depend on ``n_runs``).

    Parameters
    ----------
    truth : Truth
        The nominal plant.
    experiment : str
        One of :data:`EXPERIMENTS`.
    n_runs : int
    seed : int
    variation : float
        Relative std of the friction levels between runs.
    sensors : Sensors, optional
    **kwargs
        Passed to the experiment function.

    Returns
    -------
    list of Run
    """
    if experiment not in _FUNCS:
        raise ValueError(f"unknown experiment {experiment!r}; known: {', '.join(EXPERIMENTS)}")
    children = np.random.SeedSequence([int(seed), EXPERIMENTS.index(experiment)]).spawn(n_runs)
    runs = []
    for i, ss in enumerate(children):
        rng = np.random.default_rng(ss)
        factor = 1.0 + variation * float(rng.standard_normal())
        factor = max(factor, 0.2)
        run = _FUNCS[experiment](truth.scaled(factor), sensors=sensors, rng=rng, design=truth,
                                 **kwargs)
        run.run_index = i
        run.extra["friction_factor"] = factor
        runs.append(run)
    return runs


# -------------------------------------------------------------------------- export
def _raw_columns(run, raw):
    """(name, raw values, fmt, signal, gain, offset) per CSV column."""
    s = run.sensors
    q = s.encoder_resolution
    cols = [(raw.time_column, np.rint(run.t / raw.time_gain).astype(np.int64), "%d", "t",
             raw.time_gain, 0.0),
            (raw.enc_column, run.counts, "%d", "x_m", q, float(run.count_offset))]
    if s.velocity_source == "encoder_difference":
        nd = s.difference_samples
        gain = q / (nd * DT)
        cols.append((raw.vel_column, np.rint(run.v_m / gain).astype(np.int64), "%d", "v_m",
                     gain, 0.0))
    else:
        g, o = raw.tacho_volts_gain, raw.tacho_volts_offset
        cols.append((raw.vel_column, run.v_m / g + o, "%.17g", "v_m", g, o))
    ug = 1e-3 / run.truth.Km if raw.u_gain is None else raw.u_gain
    cols.append((raw.u_column, run.u_logged / ug + raw.u_offset, "%.17g", "u", ug, raw.u_offset))
    if run.v_ref is not None:
        cols.append((raw.vref_column, run.v_ref / raw.ref_gain, "%.17g", "v_ref", raw.ref_gain,
                     0.0))
    if run.x_ref is not None:
        cols.append((raw.xref_column, run.x_ref / raw.ref_gain, "%.17g", "x_ref", raw.ref_gain,
                     0.0))
    return cols


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return repr(float(v))
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def controller_table(run):
    """The mapping's ``[controller]``, in fcls's names (its run-configuration schema).

    Always the actuator limits ``u_min``/``u_max`` and ``delay`` (one-sample actuation
    delay, a bool: written only for a delay of 0 or 1 samples). A PI velocity loop
    ``u = K e + I, I += Ki dt e`` is fcls's PI with ``tau_I = K / Ki`` and
    ``anti_windup`` the integrator clip; the other controllers have no fcls names and are
    described by :attr:`Run.controller` only.
    """
    t = run.truth
    out = {"u_min": -float(t.u_max), "u_max": float(t.u_max)}
    if t.act_delay in (0, 1):
        out["delay"] = bool(t.act_delay)
    c = run.controller or {}
    if c.get("type") == "velocity_pi":
        out |= {"K": float(c["K"]), "tau_I": float(c["K"] / c["Ki"]),
                "anti_windup": float(c["integrator_limit"])}
    return out


def export(run, csv_path, mapping_path, raw=None, stated_sensors=True, nominal_km=None):
    """Write a run as the foreign software would: a raw-unit CSV and a TOML mapping.

    Parameters
    ----------
    run : Run
    csv_path, mapping_path : path-like
    raw : RawFormat, optional
        Column names, raw units and delimiter (default :class:`RawFormat`).
    stated_sensors : bool
        Write the ``[sensors]`` rig description (else only ``[plant]`` Km).
    nominal_km : float, optional
        The Km the lab states (default the run's true Km).

    Returns
    -------
    dict
        ``signal -> (column name, gain, offset)`` as written.
    """
    raw = raw or RawFormat()
    cols = _raw_columns(run, raw)
    csv_path, mapping_path = Path(csv_path), Path(mapping_path)
    data = np.column_stack([c[1].astype(float) if c[2] != "%d" else c[1] for c in cols])
    with open(csv_path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(raw.delimiter.join(c[0] for c in cols) + "\n")
        np.savetxt(fh, data, fmt=[c[2] for c in cols], delimiter=raw.delimiter)
    s = run.sensors
    lines = ["# written by tests/foreign.py (a foreign lab's export)", "[import]",
             "rate_hz = 1000.0"]
    if raw.delimiter != ",":
        lines.append(f"delimiter = {_toml_value(raw.delimiter)}")
    lines += ["", "[columns]"]
    for i, c in enumerate(cols):
        lines.append(f"{c[3]} = {_toml_value(i if raw.by_index else c[0])}")
    for c in cols:
        lines += ["", f"[calibration.{c[3]}]", f"gain = {_toml_value(float(c[4]))}",
                  f"offset = {_toml_value(float(c[5]))}"]
    if stated_sensors:
        sens = {"encoder_resolution": s.encoder_resolution,
                "velocity_source": s.velocity_source}
        if s.velocity_source == "tacho":
            sens.update(tacho_noise=s.tacho_noise, tacho_filter_tau=s.tacho_filter_tau,
                        tacho_quantisation=s.tacho_quantisation)
        else:
            sens["difference_samples"] = int(s.difference_samples)
        sens["velocity_delay"] = int(s.velocity_delay)
        lines += ["", "[sensors]"] + [f"{k} = {_toml_value(v)}" for k, v in sens.items()]
    lines += ["", "[plant]", f"Km = {_toml_value(float(nominal_km or run.truth.Km))}"]
    if run.controller:
        desc = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                         for k, v in run.controller.items())
        lines += ["", f"# the lab's controller: {desc}", "[controller]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in controller_table(run).items()]
    mapping_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {c[3]: (c[0], float(c[4]), float(c[5])) for c in cols}


def read_back(csv_path, mapping_path):
    """Read an export back to SI by ``SI = gain * (raw - offset)`` (independent of fcls).

    Returns
    -------
    dict
        signal -> ndarray.
    """
    import tomllib

    doc = tomllib.loads(Path(mapping_path).read_text(encoding="utf-8"))
    delim = doc.get("import", {}).get("delimiter", ",")
    with open(csv_path, encoding="utf-8") as fh:
        header = fh.readline().strip().split(delim)
    data = np.loadtxt(csv_path, delimiter=delim, skiprows=1, ndmin=2)
    out = {}
    for sig, col in doc["columns"].items():
        idx = col if isinstance(col, int) else header.index(col)
        cal = doc.get("calibration", {}).get(sig, {})
        out[sig] = float(cal.get("gain", 1.0)) * (data[:, idx] - float(cal.get("offset", 0.0)))
    return out


# ------------------------------------------------------------------------ rig sets
class Rig(NamedTuple):
    """A ready truth + sensor set: what :func:`rig_set` needs."""

    truth: Truth
    sensors: Sensors
    raw: RawFormat
    runs_per_experiment: int
    experiments: tuple
    variation: float
    overrides: dict = {}


_RIG_J, _RIG_S0, _RIG_S2 = 9.5e-6, 40.0, 1.1e-4
RIG_LIKE = Rig(
    truth=Truth(J=_RIG_J, Km=0.18, Fc_pos=2.5e-3, Fc_neg=2.75e-3, Fs_pos=3.3e-3,
                Fs_neg=3.6e-3, vs=0.015, sigma0=_RIG_S0,
                sigma1=critical_sigma1(_RIG_J, _RIG_S0, _RIG_S2), sigma2=_RIG_S2),
    sensors=Sensors(encoder_resolution=1.32e-5, velocity_source="tacho", tacho_gain_error=0.01,
                    tacho_offset=0.01, tacho_noise=0.05, tacho_filter_tau=0.0,
                    tacho_quantisation=0.0, velocity_delay=0),
    raw=RawFormat(),
    runs_per_experiment=3,
    experiments=EXPERIMENTS,
    variation=0.02,
    # soft bristles: Fs/sigma0 is 6.3-6.8 counts, and LuGre's virgin presliding curve,
    # x = -(Fs/sigma0) ln(1 - F/Fs), reaches 0.98 Fs only at 4 Fs/sigma0: the lab's rest
    # band is 30 counts (4e-4 rad)
    overrides={"breakaway": {"band": 30}},
)

_SRV_J, _SRV_S0, _SRV_S2 = 1.2e-5, 300.0, 1.5e-4
SERVO = Rig(
    truth=Truth(J=_SRV_J, Km=0.2, Fc_pos=3.1e-3, Fc_neg=3.4e-3, Fs_pos=4.0e-3, Fs_neg=4.3e-3,
                vs=0.02, sigma0=_SRV_S0, sigma1=critical_sigma1(_SRV_J, _SRV_S0, _SRV_S2),
                sigma2=_SRV_S2),
    sensors=Sensors(encoder_resolution=6.3e-5, velocity_source="encoder_difference",
                    difference_samples=1, velocity_delay=1),
    raw=RawFormat(time_column="t_us", time_gain=1e-6, enc_column="pos_cnt",
                  vel_column="dpos_cnt", u_column="torque_mNm", u_gain=None, u_offset=0.0,
                  vref_column="vref_dps", xref_column="xref_deg", delimiter=";",
                  by_index=True),
    runs_per_experiment=10,
    experiments=("gross_sliding", "breakaway", "presliding"),
    variation=0.02,
)


def rig_set(out_dir, truth, sensors, runs_per_experiment=3, seed=0, stated=True,
            experiments=EXPERIMENTS, raw=None, variation=0.0, **kwargs):
    """Write a whole identification set: every experiment, several runs each.

    Parameters
    ----------
    out_dir : path-like
        Created if missing; files ``<experiment>_<run>.csv`` / ``.toml``.
    truth : Truth
    sensors : Sensors
    runs_per_experiment : int
    seed : int
    stated : bool
        Write the ``[sensors]`` rig description.
    experiments : sequence of str
    raw : RawFormat, optional
    variation : float
        Run-to-run relative std of the friction levels.
    **kwargs
        ``{experiment: {kwarg: value}}`` overrides per experiment.

    Returns
    -------
    list of (Path, Path, str, int)
        ``(csv_path, mapping_path, fcls experiment label, run index)``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records = []
    for exp in experiments:
        for run in make_runs(truth, exp, runs_per_experiment, seed, variation, sensors,
                             **kwargs.get(exp, {})):
            stem = f"{exp}_{run.run_index:02d}"
            csv_path, map_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.toml"
            export(run, csv_path, map_path, raw=raw, stated_sensors=stated,
                   nominal_km=truth.Km)
            records.append((csv_path, map_path, LABELS[exp], run.run_index))
    return records


def rig_set_for(out_dir, rig, seed=0, stated=True, runs_per_experiment=None):
    """:func:`rig_set` for a ready :class:`Rig` (``RIG_LIKE``, ``SERVO``)."""
    return rig_set(out_dir, rig.truth, rig.sensors,
                   runs_per_experiment=runs_per_experiment or rig.runs_per_experiment,
                   seed=seed, stated=stated, experiments=rig.experiments, raw=rig.raw,
                   variation=rig.variation, **rig.overrides)


# ------------------------------------------------------------------- motion facts
def stuck_intervals(v, threshold, min_samples=5):
    """(start, end) sample intervals where ``|v| < threshold`` for at least ``min_samples``."""
    stuck = np.abs(np.asarray(v)) < threshold
    edges = np.diff(np.concatenate([[0], stuck.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    keep = ends - starts >= min_samples
    return list(zip(starts[keep].tolist(), ends[keep].tolist(), strict=True))


def rig_runs(rig, experiment, n_runs=None, seed=0, **kwargs):
    """:func:`make_runs` for a ready :class:`Rig`, with its per-experiment overrides."""
    opts = {**rig.overrides.get(experiment, {}), **kwargs}
    return make_runs(rig.truth, experiment, n_runs or rig.runs_per_experiment, seed,
                     rig.variation, rig.sensors, **opts)


def stick_slip_events(v, low, high):
    """Number of slips: times ``|v|`` rises above ``high`` after having been below ``low``."""
    n, armed = 0, False
    for a in np.abs(np.asarray(v, float)):
        if a < low:
            armed = True
        elif a > high and armed:
            n, armed = n + 1, False
    return n


# ------------------------------------------------ session-6 development sets (issue #11)
# Three rig-like sets written for a held-out trial of identify (other plants, profiles and
# sensors than RIG_LIKE and SERVO; 2-3 % run-to-run friction variation; 5 runs of each
# experiment; sensors stated). The vs method of step 3 was then developed on them (the
# per-slip friction level, the sub-step rule, Fs(vs) from every run's ramps), so they are
# development data now, not held-out: ``python -m tests.foreign_accuracy DEV_A --seed 11``.
def _dev_truth(J, Km, fcp, fcn, fsp, fsn, vs, s0, s2):
    return Truth(J=J, Km=Km, Fc_pos=fcp, Fc_neg=fcn, Fs_pos=fsp, Fs_neg=fsn, vs=vs,
                 sigma0=s0, sigma1=critical_sigma1(J, s0, s2), sigma2=s2)


DEV_A = Rig(  # seed 11: Fc, Fs larger for v > 0; a soft position loop on a triangle
    truth=_dev_truth(1.4e-5, 0.15, 3.0e-3, 2.6e-3, 4.2e-3, 3.5e-3, 0.03, 60.0, 7e-5),
    sensors=Sensors(encoder_resolution=2.0e-5, velocity_source="tacho",
                    tacho_gain_error=-0.015, tacho_offset=-0.02, tacho_noise=0.03),
    raw=RawFormat(), runs_per_experiment=5, experiments=EXPERIMENTS, variation=0.03,
    overrides={"gross_sliding": {"levels": (1.0, 3.0, 8.0, 15.0), "accel": 80.0, "hold": 0.3},
               "breakaway": {"peaks": (1.2, 1.2, 1.5, 1.5, 1.8, 1.8, 2.2, 2.2),
                             "slopes": (1.5, 1.5, 3.0, 3.0, 6.0, 6.0, 8.0, 8.0), "band": 20,
                             "wait": 0.5},
               "low_velocity": {"shape": "triangle", "amplitude": 0.05, "period": 6.0,
                                "cycles": 2},
               "presliding": {"level": 0.8, "freq": 0.7, "duration": 5.0}},
)

DEV_D = Rig(  # seed 5: a stiff, light stick; tacho quantised, delayed; odd raw units
    truth=_dev_truth(6e-6, 0.22, 1.8e-3, 2.0e-3, 2.5e-3, 2.6e-3, 0.008, 500.0, 5e-5),
    sensors=Sensors(encoder_resolution=5e-6, velocity_source="tacho", tacho_gain_error=0.02,
                    tacho_offset=0.005, tacho_noise=0.01, tacho_quantisation=0.02,
                    velocity_delay=3),
    raw=RawFormat(time_column="tick", time_gain=1e-4, enc_column="quad", vel_column="tach_mV",
                  tacho_volts_gain=2.5e-3, tacho_volts_offset=12.0, u_column="iq_raw",
                  u_gain=2.0 / 4096, u_offset=2048.0, vref_column="w_ref",
                  xref_column="th_ref", ref_gain=1.0, delimiter="\t"),
    runs_per_experiment=5, experiments=EXPERIMENTS, variation=0.02,
    overrides={"gross_sliding": {"levels": (0.8, 2.5, 6.0, 12.0, 25.0), "accel": 120.0,
                                 "hold": 0.2},
               "breakaway": {"peaks": (1.25, 1.25, 1.5, 1.5, 2.0, 2.0),
                             "slopes": (1.0, 1.0, 4.0, 4.0, 12.0, 12.0), "band": 6,
                             "wait": 0.4},
               "low_velocity": {"shape": "sine", "amplitude": 0.15, "period": 10.0,
                                "cycles": 1},
               "presliding": {"level": 0.5, "freq": 0.4, "duration": 7.5}},
)

DEV_E = Rig(  # seed 23: a fine encoder (sigma0 resolvable), a smaller vs, a sine
    truth=_dev_truth(1.1e-5, 0.2, 2.0e-3, 2.3e-3, 2.8e-3, 3.1e-3, 0.012, 150.0, 1.3e-4),
    sensors=Sensors(encoder_resolution=2.5e-6, velocity_source="tacho", tacho_gain_error=0.02,
                    tacho_offset=0.015, tacho_noise=0.04),
    raw=RawFormat(), runs_per_experiment=5, experiments=EXPERIMENTS, variation=0.02,
    overrides={"gross_sliding": {"levels": (0.7, 2.0, 5.0, 12.0, 25.0), "accel": 70.0,
                                 "hold": 0.25},
               "breakaway": {"peaks": (1.3, 1.3, 1.7, 1.7, 2.1, 2.1),
                             "slopes": (2.5, 2.5, 4.0, 4.0, 7.0, 7.0), "band": 40, "wait": 0.5},
               "low_velocity": {"shape": "sine", "amplitude": 0.08, "period": 7.0, "cycles": 2},
               "presliding": {"level": 0.75, "freq": 0.8, "duration": 6.0}},
)
