"""The 1 kHz closed loop: reference -> PI -> compensator -> plant -> sensors.

This is the only module that wires a run together. The loop itself is one
compiled kernel (:func:`run_loop`); the compensator and the load torque are
passed to it as function pointers of a fixed signature, so the same compiled
loop runs every compensator. :func:`simulate` builds a run from a validated
configuration and returns a :class:`SimulationResult`.

At sample k (spec model.md, the rig's "Original Controller"):

    e_k     = v_ref_k - v_m_k
    u_fb_k  = K e_k + I_k
    I_{k+1} = clip(tame_I I_k + (K T / tau_I) e_k, -anti_windup, +anti_windup)
    u_k     = clip(u_fb_k + u_comp_k, u_min, u_max)

then the plant is advanced over one sample with ``u_k`` held (or ``u_{k-1}``
with the one-sample actuation delay).

The velocity measurement ``v_m_k`` (fed back and logged) is, in this order:
the tacho (gain, offset, noise, first-order filter) or, with
``sensors.velocity_source = encoder_difference``, the encoder difference
``(x_m_k - x_m_{k-N}) / (N T)`` (``N = difference_samples``; over the ``k``
samples that exist while ``k < N``, and 0 at the first sample); then rounded to
a multiple of ``tacho_quantisation``; then delayed by ``velocity_delay``
samples (the first measurement until the delay has filled). The differencing
and the delay keep ring buffers in the loop state (:func:`new_loop_state`), so
a run split into chunks is the same run. With ``controller.comp_rate > 1`` the
encoder is re-read at each sub-evaluation and the undelayed tacho too, but a
differenced or delayed velocity is a loop-rate signal: it is held over the
sample's sub-evaluations, and the buffers advance once per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numba import types

from fcls_cli import __version__, interrupt
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.compensators.base import (
    COMP_FT,
    IN_AREF,
    IN_DT,
    IN_OPEN,
    IN_T,
    IN_UFB,
    IN_VM,
    IN_VREF,
    IN_XM,
    IN_XREF,
    N_IN,
)
from fcls_cli.config import SENSORS, to_json
from fcls_cli.errors import UsageError
from fcls_cli.log import Log
from fcls_cli.metrics import run_metrics
from fcls_cli.model import friction
from fcls_cli.model.plant import (
    L_CONST,
    L_RIPPLE_AMP,
    L_RIPPLE_FREQ,
    L_RIPPLE_PHASE,
    L_SPRING_K,
    L_SPRING_RATE,
    L_SPRING_X0,
    LOAD_FT,
    N_LOAD,
    builtin_load,
    drift_scale,
    friction_now,
    plant_step,
)
from fcls_cli.references import REFERENCES
from fcls_cli.schema import by_name

SIGNALS = (
    ("t", "s"), ("v_ref", "rad/s"), ("x_ref", "rad"), ("a_ref", "rad/s^2"), ("x_m", "rad"),
    ("v_m", "rad/s"), ("u", "V"), ("u_fb", "V"), ("u_comp", "V"), ("x", "rad"),
    ("v", "rad/s"), ("z", "rad"), ("friction", "N m"),
)
(S_T, S_VREF, S_XREF, S_AREF, S_XM, S_VM, S_U, S_UFB, S_UCOMP, S_X, S_V, S_Z,
 S_F) = range(len(SIGNALS))

# Controller vector
C_DT, C_K, C_TAUI, C_AW, C_TAME, C_UMIN, C_UMAX, C_DELAY, C_MODE, C_KX, C_MULT = range(11)
MODES = {"velocity": 0, "position": 1, "open_loop": 2}
# Sensor vector
E_RES, E_GAIN, E_OFFSET, E_FTAU, E_VQUANT, E_VSOURCE, E_NDIFF, E_VDELAY = range(8)
N_SENS = 8
VELOCITY_SOURCES = {"tacho": 0, "encoder_difference": 1}
# Safeguard vector
G_ENABLED, G_XLIM, G_VLIM = range(3)
# Loop state vector: PI integrator, tacho filter, previous u, plant x v z, samples measured,
# then the ring buffers: the last N encoder readings (encoder_difference) at B_XM and the
# last d velocity measurements (velocity_delay) at B_VM, each sized for its largest setting
# so that a plain ``np.zeros(N_LOOPSTATE)`` fits every sensor configuration
L_I, L_VF, L_UPREV, L_X, L_V, L_Z, L_COUNT = range(7)
MAX_DIFF = int(by_name(SENSORS)["difference_samples"].high)
MAX_VDELAY = int(by_name(SENSORS)["velocity_delay"].high)
B_XM = 7
B_VM = B_XM + MAX_DIFF
N_LOOPSTATE = B_VM + MAX_VDELAY

EVENTS = {
    1: "safeguard: position limit",
    2: "safeguard: velocity limit",
    3: "diverged: plant state not finite",
    4: "diverged: compensator output not finite",
    5: "diverged: a logged signal not finite",  # found after the kernel: first_nonfinite
}

F8 = types.float64
A1 = types.float64[:]
A2 = types.float64[:, :]
LOOP_SIG = types.void(types.int64, types.int64, A1, A1, A1, A1, A2, A1, A1, LOAD_FT, A1,
                      COMP_FT, A1, A1, A2, A2, A1, A1)


@nb.njit(cache=True)
def _measure(sens_p, x, v, noise, vf, first, hstep):
    """Encoder and tacho: returns ``(x_m, tacho reading, filter state)``."""
    res = sens_p[E_RES]
    xm = res * math.floor(x / res + 0.5) if res > 0.0 else x
    vraw = sens_p[E_GAIN] * v + sens_p[E_OFFSET] + noise
    ftau = sens_p[E_FTAU]
    if ftau > 0.0:
        if first:
            vf = vraw
        else:
            vf += (1.0 - math.exp(-hstep / ftau)) * (vraw - vf)  # exact for a held input
        return xm, vf, vf
    return xm, vraw, vf


@nb.njit(cache=True)
def _quantise(v, q):
    """``v`` rounded to the nearest multiple of ``q`` (unchanged for ``q = 0``)."""
    return q * math.floor(v / q + 0.5) if q > 0.0 else v


@nb.njit(cache=True)
def _velocity_sample(sens_p, ls, xm, vt, dt):
    """The sample's velocity measurement ``v_m`` from the encoder reading ``xm`` and the
    tacho reading ``vt``: source, quantisation, delay. Advances the ring buffers in
    ``ls`` by one sample; call once per sample."""
    c = int(ls[L_COUNT])
    if sens_p[E_VSOURCE] != 0.0:  # encoder difference over the last N (or c) samples
        nd = int(sens_p[E_NDIFF])
        j = min(c, nd)
        v = (xm - ls[B_XM + (c - j) % nd]) / (j * dt) if j > 0 else 0.0
        ls[B_XM + c % nd] = xm
    else:
        v = vt
    v = _quantise(v, sens_p[E_VQUANT])
    d = int(sens_p[E_VDELAY])
    if d > 0:
        if c == 0:
            for i in range(d):
                ls[B_VM + i] = v  # until the delay has filled: the first measurement
        i = B_VM + c % d
        vin = v
        v = ls[i]  # the measurement of d samples ago
        ls[i] = vin
    ls[L_COUNT] = c + 1
    return v


LOOP_AT_SIG = types.void(types.int64, types.int64, types.int64, types.int64, A1, A1, A1, A1,
                         A2, A1, A1, LOAD_FT, A1, COMP_FT, A1, A1, A2, A2, A1, A1)


@nb.njit(LOOP_AT_SIG, cache=True)
def run_loop_at(k0, k1, base, n, plant_p, ctrl_p, sens_p, safe_p, refs, u_ff, noise, load_fn,
                load_p, comp_fn, comp_p, comp_s, comp_tr, out, ls, ev):
    """Run samples ``k0 <= k < k1`` of an ``n``-sample run, the arrays holding ``base..``.

    Sample ``k`` is column ``k - base`` of ``refs``, ``u_ff``, ``noise``, ``comp_tr``
    and ``out``; ``refs`` also holds sample ``k1`` unless ``k1 == n`` (the sub-steps
    interpolate towards it). With ``base = 0`` and whole-run arrays this is
    :func:`run_loop`; a streamed run passes one chunk's arrays at a time.
    """
    dt = ctrl_p[C_DT]
    mult = int(ctrl_p[C_MULT])
    h = dt / mult
    K, tau_i, aw, tame = ctrl_p[C_K], ctrl_p[C_TAUI], ctrl_p[C_AW], ctrl_p[C_TAME]
    umin, umax = ctrl_p[C_UMIN], ctrl_p[C_UMAX]
    delay = ctrl_p[C_DELAY] != 0.0
    mode = int(ctrl_p[C_MODE])
    kx = ctrl_p[C_KX]
    have_noise = noise.shape[0] > 0
    if ls.shape[0] < N_LOOPSTATE or sens_p.shape[0] < N_SENS:
        raise ValueError("run_loop: loop state or sensor vector too short")
    nd, vdelay = int(sens_p[E_NDIFF]), int(sens_p[E_VDELAY])
    if nd < 1 or nd > MAX_DIFF or vdelay < 0 or vdelay > MAX_VDELAY:
        raise ValueError("run_loop: difference_samples or velocity_delay out of range")
    held_vm = sens_p[E_VSOURCE] != 0.0 or vdelay > 0  # a loop-rate v_m, held over sub-steps
    vquant = sens_p[E_VQUANT]
    ntr = comp_tr.shape[0]
    tr = np.zeros(max(ntr, 1))
    inp = np.zeros(N_IN)
    inp[IN_DT] = h
    st = np.zeros(4)
    st[0], st[1], st[2] = ls[L_X], ls[L_V], ls[L_Z]
    integ, vf, uprev = ls[L_I], ls[L_VF], ls[L_UPREV]
    km = plant_p[friction.P_KM]
    ev[0] = k0
    for k in range(k0, k1):
        t = k * dt
        scale = drift_scale(plant_p, t)
        i0 = k - base
        nz = noise[i0] if have_noise else 0.0
        xm, vt, vf = _measure(sens_p, st[0], st[1], nz, vf, k == 0, h)
        vm = _velocity_sample(sens_p, ls, xm, vt, dt)
        vr, xr, ar = refs[0, i0], refs[1, i0], refs[2, i0]
        # PI velocity loop (position mode: a P position loop sets the velocity command)
        if mode == 2:
            ufb = 0.0
        else:
            vcmd = vr + kx * (xr - xm) if mode == 1 else vr
            e = vcmd - vm
            ufb = K * e + integ
            integ = min(max(tame * integ + K * dt / tau_i * e, -aw), aw)
        code = 0
        for j in range(mult):
            tj = t + j * h
            if j > 0:
                xm, vt, vf = _measure(sens_p, st[0], st[1], nz, vf, False, h)
                if not held_vm:
                    vm = _quantise(vt, vquant)
                if k + 1 < n:
                    f = j / mult
                    vr = refs[0, i0] + f * (refs[0, i0 + 1] - refs[0, i0])
                    xr = refs[1, i0] + f * (refs[1, i0 + 1] - refs[1, i0])
                    ar = refs[2, i0] + f * (refs[2, i0 + 1] - refs[2, i0])
            inp[IN_T], inp[IN_VREF], inp[IN_XREF], inp[IN_AREF] = tj, vr, xr, ar
            inp[IN_XM], inp[IN_VM], inp[IN_UFB] = xm, vm, ufb
            uc = comp_fn(comp_p, comp_s, inp, tr)
            if not math.isfinite(uc):
                code = 4
                uc = 0.0
            u = min(max(ufb + uc + u_ff[i0], umin), umax)
            ua = uprev if delay else u
            uprev = u
            if j == 0:
                for i in range(ntr):
                    comp_tr[i, i0] = tr[i]
                out[S_T, i0], out[S_VREF, i0], out[S_XREF, i0], out[S_AREF, i0] = t, vr, xr, ar
                out[S_XM, i0], out[S_VM, i0], out[S_U, i0] = xm, vm, u
                out[S_UFB, i0], out[S_UCOMP, i0] = ufb, uc
                out[S_X, i0], out[S_V, i0], out[S_Z, i0] = st[0], st[1], st[2]
                T = km * ua - load_fn(load_p, t, st[0], st[1])
                out[S_F, i0] = friction_now(plant_p, st, T, scale)
                if safe_p[G_ENABLED] != 0.0:
                    if abs(xm) > safe_p[G_XLIM]:
                        code = 1
                    elif abs(vm) > safe_p[G_VLIM]:
                        code = 2
            if code != 0:
                break
            plant_step(plant_p, st, ua, tj, h, scale, load_fn, load_p)
        if code == 0 and not (math.isfinite(st[0]) and math.isfinite(st[1])
                              and math.isfinite(st[2])):
            code = 3
        ev[0] = k + 1
        if code != 0:
            ev[1] = code
            ev[2] = t
            break
    ls[L_I], ls[L_VF], ls[L_UPREV] = integ, vf, uprev
    ls[L_X], ls[L_V], ls[L_Z] = st[0], st[1], st[2]

@nb.njit(LOOP_SIG, cache=True)
def run_loop(k0, k1, plant_p, ctrl_p, sens_p, safe_p, refs, u_ff, noise, load_fn, load_p,
             comp_fn, comp_p, comp_s, comp_tr, out, ls, ev):
    """Run samples ``k0 <= k < k1`` of the closed loop, resumable from ``ls``.

    ``ev`` returns ``[samples done, event code, event time]``; a non-zero
    event stops the run after recording its sample. The arrays hold the whole run.
    """
    run_loop_at(k0, k1, 0, out.shape[1], plant_p, ctrl_p, sens_p, safe_p, refs, u_ff, noise,
                load_fn, load_p, comp_fn, comp_p, comp_s, comp_tr, out, ls, ev)


class SimulationResult(Log):
    """One run: signals, compensator traces, events and the configuration.

    A :class:`fcls_cli.log.Log` built by :func:`simulate`; ``to_hdf5(path)``
    writes it. Signals are in ``signals`` (name -> array) with ``units``;
    estimates in ``traces``; the compensator's final state in ``state``.
    """

    @property
    def diverged(self):
        """The first divergence or safeguard event, or None."""
        return self.events[0] if self.events else None

    def metrics(self):
        """Reversal metrics of the run (default options), computed once."""
        if getattr(self, "_metrics", None) is None:
            s = self.signals
            self._metrics = run_metrics(s["t"], s["v_ref"], s["v_m"], a_ref=s.get("a_ref"))
        return self._metrics


def pack_controller(ctrl, dt, mode):
    """Controller vector for the kernel."""
    c = np.zeros(11)
    c[C_DT], c[C_K], c[C_TAUI], c[C_AW] = dt, ctrl["K"], ctrl["tau_I"], ctrl["anti_windup"]
    c[C_TAME], c[C_UMIN], c[C_UMAX] = ctrl["tame_I"], ctrl["u_min"], ctrl["u_max"]
    c[C_DELAY] = 1.0 if ctrl["delay"] else 0.0
    c[C_MODE] = MODES[mode]
    c[C_KX] = ctrl["Kx"]
    c[C_MULT] = ctrl["comp_rate"]
    return c


def pack_sensors(sens, dt):
    """Sensor vector for the kernel (keys missing from an older configuration: defaults)."""
    sens = {**{p.name: p.default for p in SENSORS}, **sens}
    s = np.zeros(N_SENS)
    s[E_RES], s[E_GAIN], s[E_OFFSET] = (sens["encoder_resolution"], sens["tacho_gain"],
                                        sens["tacho_offset"])
    s[E_FTAU], s[E_VQUANT] = sens["tacho_filter_tau"], sens["tacho_quantisation"]
    s[E_VSOURCE] = VELOCITY_SOURCES[sens["velocity_source"]]
    s[E_NDIFF], s[E_VDELAY] = sens["difference_samples"], sens["velocity_delay"]
    return s


def new_loop_state(sens=None):
    """A fresh loop-state vector for :func:`run_loop` (zero integrator, plant at rest, empty
    sensor buffers); carried from chunk to chunk of one run. Its size fits every sensor
    configuration, so ``sens`` (a sensors section or packed vector) is not needed."""
    return np.zeros(N_LOOPSTATE)


def pack_load(dist):
    """Built-in load parameters."""
    lp = np.zeros(N_LOAD)
    lp[L_CONST] = dist["load_torque"]
    lp[L_SPRING_K], lp[L_SPRING_X0], lp[L_SPRING_RATE] = (
        dist["spring_k"], dist["spring_x0"], dist["spring_rate"])
    lp[L_RIPPLE_AMP], lp[L_RIPPLE_FREQ], lp[L_RIPPLE_PHASE] = (
        dist["ripple_amplitude"], dist["ripple_frequency"], dist["ripple_phase"])
    return lp


def pack_plant(cfg):
    """Plant vector including drift."""
    p = friction.pack(cfg["plant"])
    dist = cfg["disturbances"]
    p[friction.P_DRIFT_KIND] = friction.DRIFTS[dist["drift"]]
    p[friction.P_DRIFT_AMT] = dist["drift_amount"]
    tau = dist["drift_tau"]
    p[friction.P_DRIFT_TAU] = tau if tau > 0.0 else cfg["run"]["duration"]
    return p


def sample_times(cfg):
    """Sample times of a run: ``k / sample_rate_hz`` for ``k < N``."""
    fs = cfg["run"]["sample_rate_hz"]
    n = int(round(cfg["run"]["duration"] * fs))
    return np.arange(max(n, 1)) / fs


def build_reference(cfg, t, reference_signals=None):
    """The run's reference (a given one, e.g. a replayed log, or the configured generator)."""
    if reference_signals is not None:
        return reference_signals
    ref = REFERENCES[cfg["reference"]["name"]]
    with np.errstate(all="ignore"):
        signals = ref.build(cfg["reference"], t)
    check_reference(cfg, signals, t)
    return signals


def check_reference(cfg, ref, t):
    """Refuse (exit 2, before the run) a generator's keys whose reference is not finite,
    such as ``reference.omega=1e308`` (``a_ref = amplitude omega`` overflows): a log
    holds finite samples only, so no run of them could be written."""
    for name in ("v_ref", "x_ref", "a_ref", "u_ff"):
        values = np.asarray(getattr(ref, name), float)
        bad = np.flatnonzero(~np.isfinite(values))
        if len(bad):
            r = cfg["reference"]
            keys = ", ".join(f"reference.{k} = {v:g}" for k, v in sorted(r.items())
                             if isinstance(v, float))
            raise UsageError(f"the {r['name']} reference is not finite ({name} at t = "
                             f"{float(t[bad[0]]):g} s) with {keys}; choose smaller values")


def first_nonfinite(out, comp_tr, start, stop):
    """``(column, signal name)`` of the first of columns ``start..stop`` of ``out`` or
    ``comp_tr`` holding a non-finite value, or None.

    An overflow the kernel does not stop on (``u_fb`` with ``controller.K=1e308``: the
    actuator's limits keep the plant finite) would reach the log, which holds finite
    samples only; the run stops before that sample instead, as after a divergence.
    """
    if stop <= start:
        return None
    ok = np.isfinite(out[:, start:stop]).all(axis=0)
    if comp_tr.shape[0]:
        ok &= np.isfinite(comp_tr[:, start:stop]).all(axis=0)
    if ok.all():
        return None
    k = start + int(np.argmin(ok))
    rows = np.flatnonzero(~np.isfinite(out[:, k]))
    name = SIGNALS[int(rows[0])][0] if len(rows) else "a compensator trace"
    return k, name


def simulate(cfg, reference=None, comp_state=None, load=None, progress=None, chunk=200_000,
             title="", label=None):
    """Run one closed-loop simulation.

    Parameters
    ----------
    cfg : dict
        Validated configuration (:class:`fcls_cli.config.ConfigBuilder`).
    reference : ReferenceSignals, optional
        Use these reference samples instead of the configured generator.
    comp_state : dict, optional
        Saved compensator state to continue from (learned weights).
    load : tuple (kernel, params), optional
        A numba function ``load(params, t, x, v) -> N m`` with signature
        :data:`fcls_cli.model.plant.LOAD_SIG`, replacing the built-in load.
    progress : callable, optional
        Called with the number of samples done after each chunk.
    chunk : int
        Samples per kernel call (a chunk boundary is where Ctrl-C is seen).
    title : str
        Free text stored with the log.
    label : str, optional
        Name of this compensator variant (for example ``coulomb-all``), stored
        with the log for reports.

    Returns
    -------
    SimulationResult
    """
    t = sample_times(cfg)
    dt = 1.0 / cfg["run"]["sample_rate_hz"]
    n = len(t)
    ref = build_reference(cfg, t, reference)
    comp_cls = COMPENSATORS[cfg["compensator"]["name"]]
    comp = comp_cls(cfg["compensator"], cfg["plant"], dt, ref.period)
    if comp_state:
        comp.load_state(comp_state)
    comp_p, comp_s = comp.pack()
    plant_p = pack_plant(cfg)
    ctrl_p = pack_controller(cfg["controller"], dt, ref.mode)
    sens_p = pack_sensors(cfg["sensors"], dt)
    safe = cfg["safeguard"]
    safe_p = np.array([1.0 if safe["enabled"] else 0.0, safe["x_limit"], safe["v_limit"]])
    refs = np.ascontiguousarray(np.vstack([ref.v_ref, ref.x_ref, ref.a_ref]), dtype=float)
    noise = tacho_noise(cfg, n)
    load_fn, load_p = (builtin_load, pack_load(cfg["disturbances"])) if load is None else load
    out = np.zeros((len(SIGNALS), n))  # signal-major: each signal is a contiguous row
    comp_tr = np.zeros((len(comp.trace), n))
    ls = new_loop_state(sens_p)
    ev = np.zeros(3)
    done = 0
    overflow = None
    while done < n:
        k1 = min(done + chunk, n)
        run_loop(done, k1, plant_p, ctrl_p, sens_p, safe_p, refs, np.asarray(ref.u_ff, float),
                 noise, load_fn, load_p, comp.kernel, comp_p, comp_s, comp_tr, out, ls, ev)
        overflow = first_nonfinite(out, comp_tr, done, int(ev[0]))
        done = int(ev[0]) if overflow is None else overflow[0]
        interrupt.check()
        if progress is not None:
            progress(done)
        if ev[1] != 0 or overflow is not None:
            break
    events = []
    if overflow is not None:
        events.append({"t": float(overflow[0] * dt), "reason": f"diverged: {overflow[1]} not "
                       "finite"})
    elif ev[1] != 0:
        events.append({"t": float(ev[2]), "reason": EVENTS[int(ev[1])]})
    signals = {name: out[i, :done] for i, (name, _) in enumerate(SIGNALS)}
    units = dict(SIGNALS)
    traces = {name: comp_tr[i, :done] for i, (name, _) in enumerate(comp.trace)}
    trace_units = dict(comp.trace)
    attrs = {
        "source": "simulation",
        "sample_rate_hz": float(cfg["run"]["sample_rate_hz"]),
        "producer": f"fcls {__version__}",
        "title": title,
        "compensator": comp.name,
        "config": to_json(cfg),
    }
    if label:
        attrs["label"] = label
    analysis, analysis_units = {}, {}
    rm = None
    if done > 1:
        rm = run_metrics(signals["t"], signals["v_ref"], signals["v_m"], period=ref.period,
                         a_ref=signals["a_ref"], duration=cfg["run"]["duration"])
        if rm.per_period:
            analysis["period_t"] = np.array([r["t"] for r in rm.per_period])
            analysis["period_bump"] = np.array([r["bump"] for r in rm.per_period])
            analysis_units = {"period_t": "s", "period_bump": "rad/s"}
    result = SimulationResult(attrs=attrs, signals=signals, units=units, traces=traces,
                              trace_units=trace_units, state=comp.final_state(comp_s),
                              events=events, config=cfg, analysis=analysis,
                              analysis_units=analysis_units)
    result._metrics = rm  # the summaries do not depend on the period; reuse them
    return result


STREAMED_REFERENCES = ("sine", "turnaround", "triangle", "cosine_position")


def can_stream(cfg, reference=None):
    """Whether :func:`simulate_stream` can run ``cfg``: a generator that is a function of
    ``t`` alone (the velocity and position references), not a given reference."""
    return reference is None and cfg["reference"]["name"] in STREAMED_REFERENCES


def _chunk_reference(cfg, gen, k0, k1, n, x_start):
    """Reference samples ``k0..k1`` (``k1`` included unless it is ``n``), ``x_ref``
    continued from ``x_start`` (the previous chunk's value at ``k0``)."""
    fs = cfg["run"]["sample_rate_hz"]
    stop = min(k1 + 1, n)
    t = np.arange(k0, max(stop, k0 + 2)) / fs  # as sample_times: k / fs
    ref = gen.build(cfg["reference"], t)
    x = np.asarray(ref.x_ref, float)
    if x_start is not None:
        x = x + (x_start - x[0])
    m = stop - k0
    refs = np.ascontiguousarray(np.vstack([ref.v_ref[:m], x[:m], ref.a_ref[:m]]), dtype=float)
    return refs, np.ascontiguousarray(ref.u_ff[:m], dtype=float), ref


def simulate_stream(cfg, sink, comp_state=None, progress=None, chunk=200_000, title="",
                    label=None):
    """:func:`simulate`, chunk by chunk into ``sink`` (a :class:`fcls_cli.log.LogStream`).

    Memory is flat in run length: the reference, the tacho noise and the signals exist
    one chunk at a time. ``sink`` is made with ``stream_layout(cfg)``; returns a
    :class:`StreamedRun` (no signals, no metrics). Only for ``can_stream(cfg)``.
    """
    fs = cfg["run"]["sample_rate_hz"]
    n = int(round(cfg["run"]["duration"] * fs))
    dt = 1.0 / fs
    gen = REFERENCES[cfg["reference"]["name"]]
    period = gen.build(cfg["reference"], np.array([0.0, dt])).period
    comp = COMPENSATORS[cfg["compensator"]["name"]](cfg["compensator"], cfg["plant"], dt,
                                                    period)
    if comp_state:
        comp.load_state(comp_state)
    comp_p, comp_s = comp.pack()
    plant_p = pack_plant(cfg)
    sens_p = pack_sensors(cfg["sensors"], dt)
    safe = cfg["safeguard"]
    safe_p = np.array([1.0 if safe["enabled"] else 0.0, safe["x_limit"], safe["v_limit"]])
    std = cfg["sensors"]["tacho_noise"]
    rng = np.random.default_rng(cfg["seed"]) if std > 0.0 else None
    load_fn, load_p = builtin_load, pack_load(cfg["disturbances"])
    ls = new_loop_state(sens_p)
    ev = np.zeros(3)
    done, x_start, ctrl_p = 0, None, None
    overflow = None
    while done < n:
        k1 = min(done + chunk, n)
        refs, u_ff, ref = _chunk_reference(cfg, gen, done, k1, n, x_start)
        if not (np.isfinite(refs).all() and np.isfinite(u_ff).all()):
            check_reference(cfg, ref, np.arange(done, done + len(ref.v_ref)) / fs)
        if ctrl_p is None:
            ctrl_p = pack_controller(cfg["controller"], dt, ref.mode)
        x_start = refs[1, -1]
        noise = rng.normal(0.0, std, k1 - done) if rng is not None else np.zeros(0)
        out = np.zeros((len(SIGNALS), k1 - done))
        comp_tr = np.zeros((len(comp.trace), k1 - done))
        run_loop_at(done, k1, done, n, plant_p, ctrl_p, sens_p, safe_p, refs, u_ff, noise,
                    load_fn, load_p, comp.kernel, comp_p, comp_s, comp_tr, out, ls, ev)
        got = int(ev[0]) - done
        overflow = first_nonfinite(out, comp_tr, 0, got)
        if overflow is not None:
            got = overflow[0]
            overflow = (done + got, overflow[1])
        sink.append({name: out[i, :got] for i, (name, _) in enumerate(SIGNALS)},
                    {name: comp_tr[i, :got] for i, (name, _) in enumerate(comp.trace)})
        done += got
        interrupt.check()
        if progress is not None:
            progress(done)
        if ev[1] != 0 or overflow is not None:
            break
    events = []
    if overflow is not None:
        events.append({"t": float(overflow[0] * dt), "reason": f"diverged: {overflow[1]} not "
                       "finite"})
    elif ev[1] != 0:
        events.append({"t": float(ev[2]), "reason": EVENTS[int(ev[1])]})
    sink.finish(events, comp.final_state(comp_s))
    return StreamedRun(attrs=stream_layout(cfg, title, label)[0], events=events, n=done,
                       sample_rate_hz=fs)


def stream_layout(cfg, title="", label=None):
    """``(attrs, signal units, trace units)`` of a streamed run's log."""
    comp_cls = COMPENSATORS[cfg["compensator"]["name"]]
    dt = 1.0 / cfg["run"]["sample_rate_hz"]
    comp = comp_cls(cfg["compensator"], cfg["plant"], dt,
                    REFERENCES[cfg["reference"]["name"]].build(
                        cfg["reference"], np.array([0.0, dt])).period)
    attrs = {"source": "simulation", "sample_rate_hz": float(cfg["run"]["sample_rate_hz"]),
             "producer": f"fcls {__version__}", "title": title, "compensator": comp.name,
             "config": to_json(cfg)}
    if label:
        attrs["label"] = label
    return attrs, dict(SIGNALS), dict(comp.trace)


@dataclass
class StreamedRun:
    """What a streamed simulation returns: its log is on disk, not in memory."""

    attrs: dict
    events: list
    n: int
    sample_rate_hz: float

    @property
    def duration(self):
        """Run length in s."""
        return self.n / self.sample_rate_hz

    def metrics(self):
        """None: a streamed run's metrics are computed by ``fcls report`` from its log."""
        return None


def tacho_noise(cfg, n):
    """Seeded tacho noise samples (empty when off)."""
    std = cfg["sensors"]["tacho_noise"]
    if std <= 0.0:
        return np.zeros(0)
    rng = np.random.default_rng(cfg["seed"])
    return rng.normal(0.0, std, n)



EST_SIG = types.void(COMP_FT, A1, A1, A2, A2, A1)


@nb.njit(EST_SIG, cache=True)
def run_estimator(comp_fn, comp_p, comp_s, inputs, comp_tr, u_out):
    """Run a compensator open loop on logged inputs (rows of ``IN_*`` values)."""
    ntr = comp_tr.shape[0]
    tr = np.zeros(max(ntr, 1))
    inp = np.zeros(N_IN)
    for k in range(inputs.shape[1]):
        for i in range(N_IN):
            inp[i] = inputs[i, k]
        u_out[k] = comp_fn(comp_p, comp_s, inp, tr)
        for i in range(ntr):
            comp_tr[i, k] = tr[i]


def estimate_open_loop(cfg, signals, reference, label=None, title=""):
    """Run the configured compensator on a log's measured signals, with no plant.

    The compensator sees what the rig's software saw (``t, v_ref, x_ref, a_ref,
    x_m, v_m``) and, as its learning signal, the logged applied control minus its
    own output (``IN_OPEN``: what the PI would have supplied had it been running),
    so an adaptive law shows what its estimates converge to on that run (thesis
    Figures 4-6, 4-7, 4-9). Its output is recorded as ``u_comp``, applied to nothing.
    """
    n = len(signals["t"])
    dt = 1.0 / cfg["run"]["sample_rate_hz"]
    comp = COMPENSATORS[cfg["compensator"]["name"]](cfg["compensator"], cfg["plant"], dt,
                                                    reference.period)
    comp_p, comp_s = comp.pack()
    inputs = np.zeros((N_IN, n))
    inputs[IN_T] = signals["t"]
    inputs[IN_VREF] = reference.v_ref
    inputs[IN_XREF] = reference.x_ref
    inputs[IN_AREF] = reference.a_ref
    inputs[IN_XM] = signals["x_m"]
    inputs[IN_VM] = signals["v_m"]
    inputs[IN_UFB] = signals["u"]  # the applied control; kernels subtract their own output
    inputs[IN_DT] = dt
    inputs[IN_OPEN] = 1.0
    comp_tr = np.zeros((len(comp.trace), n))
    u_out = np.zeros(n)
    run_estimator(comp.kernel, comp_p, comp_s, inputs, comp_tr, u_out)
    events = []
    bad = np.flatnonzero(~np.isfinite(u_out))
    if len(bad):
        events.append({"t": float(signals["t"][bad[0]]), "reason": EVENTS[4]})
        u_out[~np.isfinite(u_out)] = 0.0
        comp_tr[~np.isfinite(comp_tr)] = 0.0
    out = {k: np.asarray(v) for k, v in signals.items()}
    out["u_comp"] = u_out
    attrs = {"source": "replay", "sample_rate_hz": float(cfg["run"]["sample_rate_hz"]),
             "producer": f"fcls {__version__}", "title": title, "compensator": comp.name,
             "config": to_json(cfg)}
    if label:
        attrs["label"] = label
    return SimulationResult(
        attrs=attrs, signals=out, units={k: dict(SIGNALS).get(k, "") for k in out},
        traces={name: comp_tr[i] for i, (name, _) in enumerate(comp.trace)},
        trace_units=dict(comp.trace), state=comp.final_state(comp_s), events=events, config=cfg)
