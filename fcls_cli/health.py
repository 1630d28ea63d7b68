"""Run health (spec ``metrics.md``): checks that decide whether a run is a result.

A run that fails a check is *flagged*: the report still shows it, marked, with
the reason, but keeps it out of shared figure axes and out of every "best
compensator" statement. The checks and their thresholds (``HealthThresholds``):

- **saturation**: the fraction of samples at which the applied control ``u`` sits
  at an actuator limit (within 0.1 % of the range) exceeds ``saturation`` (5 %).
- **compensator beyond the actuator**: the fraction of samples at which
  ``u_comp`` lies outside ``[u_min, u_max]`` exceeds ``beyond_range`` (1 %).
- **estimate unbounded or not converged**: over the evaluated part of the run
  (after the warm-up), an adaptive estimate is not finite, or its last quarter
  changes by more than ``trend`` (25 %) of its final magnitude (the trend over the
  last periods, a straight-line fit over that quarter times its length), or its
  largest magnitude is more than ``growth`` (100) times its initial one (where
  that is not 0).
- **learning curve turns upward**: the training curve (largest bump per
  training period, smoothed by a running median of 5 periods) ends more than
  ``upturn`` (1.5) times above its minimum, reached before its last tenth.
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


@dataclass(frozen=True)
class HealthThresholds:
    """The thresholds of the run-health checks (see the module docstring)."""

    saturation: float = 0.05
    beyond_range: float = 0.01
    trend: float = 0.25
    growth: float = 100.0
    upturn: float = 1.5
    still: float = 0.05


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


def estimate_trend(t, y, t_from):
    """Relative change of an estimate over the last quarter of ``t >= t_from``.

    A straight line fitted over that quarter, its slope times the quarter's length,
    divided by the larger of the estimate's final magnitude and its median
    magnitude over the evaluated part. ``inf`` for a non-finite estimate; None
    where too short.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    keep = t >= t_from
    t, y = t[keep], y[keep]
    if len(y) < 8:
        return None
    if not np.all(np.isfinite(y)):
        return float("inf")
    q = t >= t[0] + 0.75 * (t[-1] - t[0])
    if np.count_nonzero(q) < 4:
        return None
    tq, yq = t[q], y[q]
    slope = np.polyfit(tq - tq[0], yq, 1)[0]
    scale = max(abs(float(y[-1])), float(np.median(np.abs(y))))
    if scale == 0.0:
        return 0.0 if slope == 0.0 else float("inf")
    return float(abs(slope) * (tq[-1] - tq[0]) / scale)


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
               thresholds=HealthThresholds()):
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
    if "u" in signals:
        f = saturation_fraction(signals["u"], u_min, u_max)
        out.append(Check("saturation", f, th.saturation, f > th.saturation,
                         f"actuator saturated {100 * f:.1f} % of the time "
                         f"(limit {100 * th.saturation:g} %)"))
    if "u_comp" in signals:
        f = beyond_range_fraction(signals["u_comp"], u_min, u_max)
        peak = float(np.max(np.abs(signals["u_comp"]))) if len(signals["u_comp"]) else 0.0
        out.append(Check("beyond_range", f, th.beyond_range, f > th.beyond_range,
                         f"u_comp outside [{u_min:g}, {u_max:g}] V {100 * f:.1f} % of the "
                         f"time, peak {peak:.3g} V (limit {100 * th.beyond_range:g} %)"))
    t = np.asarray(signals["t"], float)
    for name, y in traces.items():
        if name in NOT_ESTIMATES or not np.any(y):
            continue
        tr = estimate_trend(t[:len(y)], y, t_eval)
        if tr is None:
            continue
        what = ("not finite" if not np.isfinite(tr) else
                f"changes {100 * tr:.0f} % over the last quarter of the evaluation")
        out.append(Check(f"estimate {name}", tr, th.trend, tr > th.trend,
                         f"estimate {name} {what} (limit {100 * th.trend:g} %)"))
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
