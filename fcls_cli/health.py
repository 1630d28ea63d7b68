"""Run health (spec ``metrics.md``): checks that decide whether a run is a result.

A run that fails a check is *flagged*: the report still shows it, marked, with
the reason, but keeps it out of shared figure axes and out of every "best
compensator" statement. The checks and their thresholds (``HealthThresholds``):

- **saturation**: over the evaluated part of the run (after the warm-up), the
  fraction of samples at which the applied control ``u`` sits at an actuator limit
  (within 0.1 % of the range) exceeds ``saturation`` (5 %); the whole run's fraction,
  warm-up included, is given as well.
- **compensator beyond the actuator**: over the evaluated part of the run, the
  fraction of samples at which ``u_comp`` lies outside ``[u_min, u_max]`` exceeds
  ``beyond_range`` (1 %); the whole run's fraction is given as well.
- **estimate unbounded or not converged**: over the evaluated part of the run
  (after the warm-up), an adaptive estimate is not finite, or it changes by more than
  ``trend`` (10 %) of its final value (:func:`estimate_change`: its mean over the
  first against its mean over the last of the whole reference periods that end with
  the run, so a periodic steady state does not change), the limit widened by the
  friction's own relative change over the same periods where the plant has a stated
  drift (:func:`drift_allowance`); or its largest magnitude is more than ``growth``
  (100) times its initial one (where that is not 0).
- **learning curve turns upward**: the training curve (largest bump per
  training period, smoothed by a running median of 5 periods) ends more than
  ``upturn`` (1.5) times above its minimum, reached before its last tenth.
- **bump trend over the evaluation**: the robust (Theil-Sen) line through the
  evaluated reversals' bumps against time rises, from the first to the last evaluated
  reversal, by more than ``bump_trend`` (40 %) of their median (at least
  ``TREND_MIN_REVERSALS`` evaluated reversals), for a compensator that adapts or learns
  (it has estimates or a training curve): the run is not in a steady state, for example
  a learning compensator that goes on learning during the evaluation and diverges there;
  its median bump is no result. A fixed compensator's bump (and no compensator's)
  follows the plant and the reference, so it is not judged.
- **training stopped**: a learning compensator's training run stopped early (the
  velocity safeguard): the period and the reason are given.
- **stick never moved**: ``max |v|`` (the true velocity where logged, else ``v_m``)
  stays below ``still`` (5 %) of ``max |v_ref|``
  (for example a PI whose integrator clip is below ``Fs/Km``).
- **stopped**: the run stopped early (safeguard or divergence).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# traces that are internal states, not adaptive estimates
NOT_ESTIMATES = {"d", "u_net", "z_hat", "F_hat", "periods_learned"}
SMOOTH_PERIODS = 5
FALLBACK_BLOCK = 0.1  # of the evaluated part: the blocks where no period is known
TREND_MIN_REVERSALS = 6  # evaluated reversals the bump-trend check needs


@dataclass(frozen=True)
class HealthThresholds:
    """The thresholds of the run-health checks (see the module docstring)."""

    saturation: float = 0.05
    beyond_range: float = 0.01
    trend: float = 0.10
    growth: float = 100.0
    upturn: float = 1.5
    still: float = 0.05
    bump_trend: float = 0.40


@dataclass
class Check:
    """One health check of one run."""

    name: str
    value: float | None
    threshold: float
    failed: bool
    text: str  # what the check found, in words


def saturation_fraction(u, u_min, u_max):
    """Fraction of samples with ``u`` at an actuator limit (within 0.1 % of the range)."""
    u = np.asarray(u, float)
    if not len(u):
        return 0.0
    tol = 1e-3 * (u_max - u_min)
    return float(np.mean((u >= u_max - tol) | (u <= u_min + tol)))


def beyond_range_fraction(u_comp, u_min, u_max):
    """Fraction of samples with the compensator output outside ``[u_min, u_max]``."""
    u = np.asarray(u_comp, float)
    if not len(u):
        return 0.0
    return float(np.mean(~((u >= u_min) & (u <= u_max))))


@dataclass
class Change:
    """How much an estimate changed over the evaluated part of a run."""

    relative: float  # |last - first| / |last|: inf where not finite or last is 0
    first: float  # mean over the first block (a whole reference period)
    last: float  # mean over the last block (the final value)
    blocks: str  # what the blocks are, in words
    t_first: float  # the blocks' centres, s
    t_last: float


def estimate_change(t, y, t_from, period=None):
    """The change of an estimate over the evaluated part ``t >= t_from``, relative to
    its final value.

    The evaluated part is cut to the largest whole number of reference periods
    ``period`` that ends with the run; the estimate's mean over the first of those
    periods is compared with its mean over the last one (its final value):
    ``|last - first| / |last|``. Means over whole periods, so an estimate that
    oscillates with the reference (a periodic steady state) does not change; one
    that drifts, or still rises, does. Where the evaluated part holds one whole
    period but not two, the two periods are its first and its last (they overlap).
    Without a period, or shorter than one, the blocks are the first and the last
    ``FALLBACK_BLOCK`` of the evaluated part. None where too short; ``relative`` is
    ``inf`` for a non-finite estimate.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    keep = t >= t_from
    t, y = t[keep], y[keep]
    if len(y) < 8:
        return None
    span = float(t[-1] - t[0]) + (float(t[1] - t[0]) if len(t) > 1 else 0.0)
    known = bool(period and period > 0.0)
    if known and span >= 2.0 * period * (1 - 1e-9):
        k = int(np.floor(span / period + 1e-9))
        t_end = t[-1] + (t[1] - t[0])
        first = (t >= t_end - k * period - 1e-9) & (t < t_end - (k - 1) * period - 1e-9)
        last = t >= t_end - period - 1e-9
        blocks = f"the first and the last of {k} whole reference periods of {period:.4g} s"
    elif known and span >= period * (1 - 1e-9):
        t_end = t[-1] + (t[1] - t[0])
        first = t < t[0] + period - 1e-9
        last = t >= t_end - period - 1e-9
        blocks = (f"the first and the last whole reference period of {period:.4g} s, "
                  f"{span - period:.3g} s apart (the evaluated part holds {span / period:.2g})")
    else:
        n = max(1, int(round(FALLBACK_BLOCK * len(t))))
        first = np.zeros(len(t), bool)
        first[:n] = True
        last = np.zeros(len(t), bool)
        last[-n:] = True
        why = (f"shorter than one reference period of {period:.4g} s" if known
               else "no reference period known")
        blocks = (f"the first and the last {100 * FALLBACK_BLOCK:g} % of the evaluated "
                  f"part, {why}")
    if np.count_nonzero(first) < 2 or np.count_nonzero(last) < 2:
        return None
    tf, tl = float(np.mean(t[first])), float(np.mean(t[last]))
    if not np.all(np.isfinite(y)):
        return Change(float("inf"), float("nan"), float("nan"), blocks, tf, tl)
    a, b = float(np.mean(y[first])), float(np.mean(y[last]))
    if b == 0.0:
        rel = 0.0 if a == 0.0 else float("inf")
    else:
        rel = abs(b - a) / abs(b)
    return Change(rel, a, b, blocks, tf, tl)


def drift_allowance(disturbances, duration, t_first, t_last):
    """The relative change of the plant's friction level between ``t_first`` and
    ``t_last`` under its stated drift law (model.md: ``1 + drift(t)`` on Fc and Fs),
    relative to the level at ``t_last``: what an estimate that follows the friction
    changes by. 0 without drift."""
    d = disturbances or {}
    kind = d.get("drift", "none")
    amount = float(d.get("drift_amount", 0.0) or 0.0)
    if kind not in ("ramp", "heating") or amount == 0.0:
        return 0.0
    tau = float(d.get("drift_tau", 0.0) or 0.0)
    if tau <= 0.0:
        tau = float(duration or 0.0)
    if tau <= 0.0:
        return 0.0

    def level(t):
        if kind == "ramp":
            return 1.0 + amount * min(max(t, 0.0) / tau, 1.0)
        return 1.0 + amount * (1.0 - np.exp(-max(t, 0.0) / tau))

    return float(abs(level(t_last) - level(t_first)) / abs(level(t_last)))


def bump_trend(times, bumps):
    """``(rise / median, rise, median)`` of the evaluated reversals' bumps, or None.

    ``rise`` is the Theil-Sen slope (the median of the slopes between every pair of
    reversals) times the time from the first to the last reversal: how much the bump
    grows over the evaluation, robust to single outliers and to the alternation of
    the two directions. None with fewer than ``TREND_MIN_REVERSALS`` finite bumps or a
    median of 0.
    """
    t = np.asarray(times, float)
    b = np.asarray(bumps, float)
    ok = np.isfinite(t) & np.isfinite(b)
    t, b = t[ok], b[ok]
    if len(b) < TREND_MIN_REVERSALS:
        return None
    i, j = np.triu_indices(len(t), 1)
    dt = t[j] - t[i]
    keep = dt > 0.0
    if not np.any(keep):
        return None
    slope = float(np.median((b[j] - b[i])[keep] / dt[keep]))
    rise = slope * float(t[-1] - t[0])
    med = float(np.median(b))
    if med <= 0.0:
        return None
    return rise / med, rise, med


def training_stop(training, period=None):
    """``(t, period number, reason)`` of a learning compensator's training run that
    stopped early (``training["training_events"]``), or None."""
    events = (training or {}).get("training_events") or []
    if not events or not isinstance(events[0], dict):
        return None
    ev = events[0]
    t = float(ev.get("t", float("nan")))
    p = (training or {}).get("period") or period
    k = int(np.floor(t / p)) + 1 if p and np.isfinite(t) else None
    return t, k, str(ev.get("reason", "stopped"))


def learning_upturn(curve):
    """``(end / minimum, period of the minimum)`` of a smoothed learning curve, or None.

    The curve is smoothed by a running median of ``SMOOTH_PERIODS`` periods; the
    ratio is 1 where the minimum lies in the curve's last tenth (still learning).
    """
    c = np.asarray(curve, float)
    c = c[np.isfinite(c)]
    if len(c) < 2 * SMOOTH_PERIODS:
        return None
    h = SMOOTH_PERIODS // 2
    s = np.array([np.median(c[max(0, i - h):i + h + 1]) for i in range(len(c))])
    k = int(np.argmin(s))
    if k >= len(s) - max(1, len(s) // 10) or s[k] <= 0.0:
        return 1.0, k + 1
    return float(s[-1] / s[k]), k + 1


def run_health(signals, traces, controller, t_eval, train_curve=None, events=(),
               thresholds=HealthThresholds(), period=None, disturbances=None,
               duration=None, reversals=None, training=None):
    """Every health check of one run.

    Parameters
    ----------
    signals : dict
        ``t``, ``v_ref``, ``v_m`` and, where logged, ``u`` and ``u_comp``.
    traces : dict
        Estimate name -> samples (same time base as ``t``).
    controller : dict
        The run's ``[controller]`` (``u_min``, ``u_max``; defaults ±4.8 V).
    t_eval : float
        Start of the evaluated part (the warm-up's end), s.
    train_curve : array, optional
        The largest bump per training period of a learning compensator.
    events : sequence of dict
        The run's stop events.
    thresholds : HealthThresholds
    period : float, optional
        The reference's period, s: the convergence check compares whole periods.
    disturbances : dict, optional
        The run's ``[disturbances]``: a stated friction drift widens the
        convergence limit by the friction's own relative change.
    duration : float, optional
        The run's planned duration, s (a drift's default time scale).
    reversals : tuple of arrays, optional
        ``(times, bumps)`` of the evaluated reversals: the bump-trend check.
    training : dict, optional
        A learning compensator's training record (``training_events``: a stopped
        training; ``train_periods``).

    Returns
    -------
    list of Check
    """
    th = thresholds
    u_min = float(controller.get("u_min", -4.8))
    u_max = float(controller.get("u_max", 4.8))
    out = []
    for ev in events:
        out.append(Check("stopped", ev.get("t"), 0.0, True,
                         f"stopped at t = {ev['t']:.3f} s ({ev['reason']})"))
    stop = training_stop(training, period)
    if stop is not None:
        ts, k, reason = stop
        of = (training or {}).get("train_periods")
        where = f" (period {k}" + (f" of {of}" if of else "") + ")" if k else ""
        out.append(Check("training stopped", ts, 0.0, True,
                         f"training stopped at t = {ts:.3f} s{where}: {reason}"))
    if "u" in signals:
        tt = np.asarray(signals["t"], float)
        u = np.asarray(signals["u"], float)
        whole = saturation_fraction(u, u_min, u_max)
        ev = tt[:len(u)] >= t_eval
        f = saturation_fraction(u[ev], u_min, u_max) if np.any(ev) else whole
        # a run that stopped in its warm-up has no evaluated part: the whole run is judged
        part = "evaluated part" if np.any(ev) else "run (it has no evaluated part)"
        out.append(Check("saturation", f, th.saturation, f > th.saturation,
                         f"actuator saturated {100 * f:.1f} % of the {part} "
                         f"({100 * whole:.1f} % of the whole run, warm-up included) "
                         f"(limit {100 * th.saturation:g} % of the evaluated part)"))
    if "u_comp" in signals:
        uc = np.asarray(signals["u_comp"], float)
        tt = np.asarray(signals["t"], float)[:len(uc)]
        whole = beyond_range_fraction(uc, u_min, u_max)
        ev = tt >= t_eval  # as saturation: a compensator still adapting in the warm-up
        f = beyond_range_fraction(uc[ev], u_min, u_max) if np.any(ev) else whole
        peak = float(np.max(np.abs(uc[ev] if np.any(ev) else uc))) if len(uc) else 0.0
        part = "evaluated part" if np.any(ev) else "run (it has no evaluated part)"
        out.append(Check("beyond_range", f, th.beyond_range, f > th.beyond_range,
                         f"u_comp outside [{u_min:g}, {u_max:g}] V {100 * f:.1f} % of the "
                         f"{part} ({100 * whole:.1f} % of the whole run), peak "
                         f"{peak:.3g} V (limit {100 * th.beyond_range:g} % of the "
                         "evaluated part)"))
    t = np.asarray(signals["t"], float)
    for name, y in traces.items():
        if name in NOT_ESTIMATES or not np.any(y):
            continue
        ch = estimate_change(t[:len(y)], y, t_eval, period)
        if ch is None:
            continue
        allow = 0.0 if not np.isfinite(ch.relative) else drift_allowance(
            disturbances, duration, ch.t_first, ch.t_last)
        limit = th.trend + allow
        if not np.isfinite(ch.relative):
            what = "not finite"
        else:
            what = (f"changes {100 * ch.relative:.3g} % of its final value over the "
                    f"evaluation ({ch.first:.4g} to {ch.last:.4g}: means over {ch.blocks})")
        lim = f"limit {100 * th.trend:g} %" + (
            f" + {100 * allow:.3g} % for the plant's drift" if allow else "")
        out.append(Check(f"estimate {name}", float(ch.relative), float(limit),
                         bool(ch.relative > limit),
                         f"estimate {name} {what} ({lim})"))
        y = np.asarray(y, float)
        if y[0] != 0.0 and np.all(np.isfinite(y)):
            g = float(np.max(np.abs(y)) / abs(y[0]))
            out.append(Check(f"growth {name}", g, th.growth, g > th.growth,
                             f"estimate {name} grows to {g:.3g} x its initial value "
                             f"(limit {th.growth:g} x)"))
    if train_curve is not None:
        up = learning_upturn(train_curve)
        if up is not None:
            ratio, k = up
            out.append(Check("learning curve", ratio, th.upturn, ratio > th.upturn,
                             f"learning curve ends {ratio:.2f} x its minimum (period {k}) "
                             f"(limit {th.upturn:g} x)"))
    # only a compensator that adapts or learns during the evaluation can drift away
    # there; a fixed one's (and no compensator's) bump follows the plant and reference
    adapts = train_curve is not None or any(
        name not in NOT_ESTIMATES and np.any(y) for name, y in traces.items())
    if reversals is not None and adapts:
        tr = bump_trend(*reversals)
        if tr is not None:
            rel, rise, med = tr
            times = np.asarray(reversals[0], float)
            # a compensator that follows a drifting plant lags it: its bump grows with the
            # friction's own change over the same reversals, which is allowed for
            allow = drift_allowance(disturbances, duration, float(times.min()),
                                    float(times.max()))
            limit = th.bump_trend + allow
            lim = f"limit +{100 * th.bump_trend:g} %" + (
                f" + {100 * allow:.3g} % for the plant's drift" if allow else "")
            out.append(Check("bump trend", rel, float(limit), rel > limit,
                             f"the bump {'rises' if rise >= 0 else 'falls'} by "
                             f"{abs(rise):.3g} rad/s over the evaluated reversals, "
                             f"{100 * rel:+.3g} % of their median {med:.3g} rad/s (robust "
                             f"line; {lim})"))
    v_ref = np.asarray(signals["v_ref"], float)
    # the true velocity where the log has it: a tacho's noise or offset is not motion
    name = "v" if "v" in signals else "v_m"
    v = np.asarray(signals[name], float)
    if len(v_ref) and np.max(np.abs(v_ref)) > 0.0:
        r = float(np.max(np.abs(v)) / np.max(np.abs(v_ref)))
        moved = r >= th.still
        out.append(Check("moved", r, th.still, not moved,
                         (f"the stick never moved: max |{name}| is {100 * r:.2g} % of max "
                          f"|v_ref| (limit {100 * th.still:g} %)") if not moved else
                         f"the stick moved: max |{name}| is {100 * r:.2g} % of max |v_ref|"))
    return out


def failures(checks):
    """The texts of the failed checks."""
    return [c.text for c in checks if c.failed]
