"""Report figures (matplotlib, Agg backend), returned as PNG data URIs.

Only draws what :mod:`fcls_cli.report.data` prepared; computes no physics.
"""

from __future__ import annotations

import base64
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fcls_cli import interrupt  # noqa: E402

DPI = 96
SKIP_TRACES = {"d", "u_net", "z_hat", "F_hat", "periods_learned"}


def _uri(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _colors(entries):
    """Each run's fixed colour (chosen by the report data, the same in every report)."""
    return {e.label: e.color for e in entries}


def _style(e):
    """Line style: flagged runs dotted."""
    return ":" if e.flagged else "-"


def _faint(e):
    """Extra line keywords: flagged runs drawn faint and underneath."""
    return {"alpha": 0.45, "zorder": 1, "lw": 0.7} if e.flagged else {"lw": 1.0, "zorder": 2}


def _limit(arrays, quantile=100.0, margin=1.1):
    """A symmetric axis limit over ``arrays`` (None where there is nothing)."""
    arrays = [np.asarray(a, float) for a in arrays if a is not None and len(a)]
    arrays = [a[np.isfinite(a)] for a in arrays]
    arrays = [a for a in arrays if len(a)]
    if not arrays:
        return None
    lim = max(float(np.percentile(np.abs(a), quantile)) for a in arrays) * margin
    return lim if lim > 0.0 else None


def factor_bars(sc):
    """Bar chart of reduction factors (``bump(baseline) / bump``)."""
    rows = [e for e in sc.entries if e.factor is not None]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(rows) + 1.2))
    rows = rows[::-1]
    labels = [e.shown_label for e in rows]
    healthy = [e for e in rows if not e.flagged] or rows
    hi = max(max(e.factor, e.factor_ci[1] if e.factor_ci and np.isfinite(e.factor_ci[1])
                 else e.factor) for e in healthy)
    lo = min(min(e.factor, e.factor_ci[0] if e.factor_ci and e.factor_ci[0] > 0
                 else e.factor) for e in healthy)
    left, right = min(lo, 1.0) / 2.0, max(hi, 1.0) * 2.5
    for y, e in enumerate(rows):
        shown = min(max(e.factor, left), right)
        ax.barh(y, shown, color=e.color, hatch="//" if e.flagged else None,
                edgecolor="#c00" if e.flagged else e.color, alpha=0.5 if e.flagged else 1.0)
        if e.factor_ci and not e.flagged:
            ci_lo, ci_hi = (min(max(c, left), right) for c in e.factor_ci)
            ax.plot([ci_lo, ci_hi], [y, y], color="k", lw=1.2)
        ax.text(shown, y, f" {e.factor:.3g}" + (" (flagged)" if e.flagged else ""),
                va="center", fontsize=9, color="#c00" if e.flagged else "k")
    ax.set_yticks(range(len(rows)), labels)
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xlabel(f"reversal-bump reduction factor against '{sc.baseline}' "
                  "(bars: interval of the factor)")
    ax.set_xscale("log")
    ax.set_xlim(left, right)
    fig.tight_layout()
    return _uri(fig)


def reversal_zoom(sc):
    """One reversal, every compensator overlaid: reference, measured velocity, error."""
    entries = [e for e in sc.entries if e.plot.zoom_t is not None]
    if not entries:
        return None
    col = _colors(sc.entries)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.2), sharex=True)
    ref = entries[0].plot
    a1.plot(ref.zoom_t, ref.zoom_v_ref, "k--", lw=1.2, label="v_ref")
    for e in entries:
        p = e.plot
        a1.plot(p.zoom_t, p.zoom_v_m, _style(e), color=col[e.label], label=e.shown_label,
                **_faint(e))
        a2.plot(p.zoom_t, p.zoom_v_ref - p.zoom_v_m, _style(e), color=col[e.label],
                **_faint(e))
    a1.set_ylabel("velocity (rad/s)")
    lim = np.max(np.abs(ref.zoom_v_ref)) * 1.1
    a1.set_ylim(-lim, lim)
    healthy = [e.plot for e in entries if not e.flagged] or [e.plot for e in entries]
    elim = _limit([p.zoom_v_ref - p.zoom_v_m for p in healthy], margin=1.15)
    if elim:
        a2.set_ylim(-elim, elim)
    a1.legend(fontsize=8, ncol=3, loc="upper left")
    a2.axhline(0, color="k", lw=0.6)
    a2.set_ylabel("error v_ref - v_m (rad/s)")
    a2.set_xlabel(f"time from the reversal at t = {sc.zoom_reversal:.3f} s (s)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    return _uri(fig)


def error_over_run(sc):
    """Velocity error over the whole run (min/max envelope where decimated)."""
    col = _colors(sc.entries)
    n = len(sc.entries)
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.1 * n + 1.0), sharex=True, squeeze=False)
    for ax, e in zip(axes[:, 0], sc.entries, strict=True):
        p = e.plot
        ax.fill_between(p.env_t, p.env_lo, p.env_hi, color=col[e.label], lw=0.4)
        ax.set_ylabel(e.shown_label, rotation=0, ha="right", fontsize=8,
                      color="#c00" if e.flagged else "k")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("velocity error v_ref - v_m (rad/s)", fontsize=10)
    fig.tight_layout()
    return _uri(fig)


def compensation_vs_velocity(sc):
    """Compensation u_comp (V) against v_ref, whole range and near zero (Figures 4-14, 4-23)."""
    entries = [e for e in sc.entries if e.plot.comp_v is not None and e.compensator != "none"]
    if not entries:
        return None
    col = _colors(sc.entries)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.8))
    for e in entries:
        p = e.plot
        a1.plot(p.comp_v, p.comp_u, ".", ms=1.5, color=col[e.label], label=e.shown_label)
        a2.plot(p.near_v, p.near_u, ".", ms=2, color=col[e.label])
    # scale to the runs that passed the health checks: a diverged or saturated law's
    # output would flatten the rest
    ok = [e.plot for e in entries if not e.flagged] or [e.plot for e in entries]
    for ax, arrays in ((a1, [p.comp_u for p in ok]), (a2, [p.near_u for p in ok])):
        arrays = [a for a in arrays if a is not None and len(a)]
        if arrays:
            lim = max(float(np.percentile(np.abs(a), 99.5)) for a in arrays) * 1.4 or 1.0
            ax.set_ylim(-lim, lim)
    a1.set_title("whole range", fontsize=9)
    a2.set_title("|v_ref| < 4 rad/s" + (" (flagged runs may leave the axes)"
                                         if any(e.flagged for e in entries) else ""),
                 fontsize=9)
    for a in (a1, a2):
        a.set_xlabel("v_ref (rad/s)")
        a.grid(alpha=0.3)
    a1.set_ylabel("u_comp (V)")
    a1.legend(fontsize=7, markerscale=5)
    fig.tight_layout()
    return _uri(fig)


def estimator_traces(sc):
    """Every compensator's estimates over the run."""
    panels = []
    for e in sc.entries:
        shown = []
        for k, v in e.plot.traces.items():
            y = v[1]
            if k in SKIP_TRACES or not np.any(y):  # an estimate that is off (all zero)
                continue
            if any(np.array_equal(y, other) for other in shown):  # e.g. one direction only
                continue
            shown.append(y)
            panels.append((e, k, v))
    if not panels:
        return None
    col = _colors(sc.entries)
    ncol = 3
    nrow = (len(panels) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(10, 2.1 * nrow + 0.4), squeeze=False)
    for ax, (e, k, (t, y, units)) in zip(axes.flat, panels, strict=False):
        ax.plot(t, y, color=col[e.label], lw=1.0)
        ax.set_title(f"{e.shown_label}: {k}" + (f" ({units})" if units else ""), fontsize=8,
                     color="#c00" if e.flagged else "k")
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    return _uri(fig)


def bump_per_period(sc):
    """Reversal bump per reference period, and learning curves of training."""
    runs = [e for e in sc.entries if e.plot.period_bump is not None]
    trains = [e for e in sc.entries if e.plot.train_bump is not None]
    if not runs and not trains:
        return None
    col = _colors(sc.entries)
    fig, axes = plt.subplots(1, 2 if trains else 1, figsize=(9 if trains else 7, 3.6),
                             squeeze=False)
    a1 = axes[0, 0]
    for e in runs:
        a1.plot(e.plot.period_t, e.plot.period_bump, "o" + _style(e), ms=3,
                color=col[e.label], label=e.shown_label)
    a1.set_xlabel("time (s)")
    a1.set_ylabel("largest bump in the period (rad/s)")
    a1.set_yscale("log")
    ok = [e.plot.period_bump for e in runs if not e.flagged]
    ok = [a[np.isfinite(a) & (a > 0)] for a in ok if a is not None]
    ok = [a for a in ok if len(a)]
    if ok and len(ok) < len(runs):
        a1.set_ylim(min(float(a.min()) for a in ok) / 1.5, max(float(a.max()) for a in ok) * 1.5)
    a1.grid(alpha=0.3)
    a1.legend(fontsize=7)
    if trains:
        a2 = axes[0, 1]
        for e in trains:
            a2.plot(np.arange(1, len(e.plot.train_bump) + 1), e.plot.train_bump, _style(e),
                    lw=1.2, color=col[e.label], label=e.shown_label)
        a2.set_xlabel("training period")
        a2.set_title("learning curves (training)", fontsize=9)
        a2.set_yscale("log")
        a2.grid(alpha=0.3)
        a2.legend(fontsize=7)
    fig.tight_layout()
    return _uri(fig)


def signed_bumps(sc):
    """Signed bump of every evaluated reversal, per compensator and direction:
    above 0 the stick lags (sticks), below 0 it leads (overcompensation)."""
    entries = [e for e in sc.entries
               if any(not r["warmup"] for r in e.metrics["reversals"])]
    if not entries:
        return None
    fig, ax = plt.subplots(figsize=(8, 0.5 * len(entries) + 1.6))
    rng = np.random.default_rng(0)  # fixed jitter, so that a report is reproducible
    values = []
    for y, e in enumerate(entries[::-1]):
        for d, off, marker in (("+", 0.15, "^"), ("-", -0.15, "v")):
            v = np.array([r["bump_signed"] for r in e.metrics["reversals"]
                          if not r["warmup"] and r["direction"] == d], float)
            if not len(v):
                continue
            if not e.flagged:
                values.append(v)
            ax.plot(v, y + off + rng.uniform(-0.06, 0.06, len(v)), marker, ms=4,
                    color=e.color, alpha=0.4 if e.flagged else 0.8, ls="none")
    ax.set_yticks(range(len(entries)), [e.shown_label for e in entries[::-1]])
    ax.axvline(0.0, color="k", lw=0.8)
    lim = _limit(values, margin=1.15)
    if lim:
        ax.set_xlim(-lim, lim)
    ax.set_xlabel("signed bump (rad/s): > 0 sticking (lags), < 0 overcompensation (leads); "
                  "^ reversals to +, v to −", fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return _uri(fig)


def reversal_envelopes(sc):
    """Per compensator the median and quartiles of the error over all evaluated
    reversals, one panel per direction."""
    entries = [e for e in sc.entries if e.plot.rev_env]
    if not entries:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.8), sharey=True)
    lims = []
    for ax, d, name in ((axes[0], "+", "reversals to +"), (axes[1], "-", "reversals to −")):
        for e in entries:
            env = e.plot.rev_env.get(d)
            if env is None:
                continue
            tau, med, q25, q75 = env
            if not e.flagged:  # a flagged run's band would cover the others
                ax.fill_between(tau, q25, q75, color=e.color, alpha=0.25, lw=0)
            ax.plot(tau, med, _style(e), color=e.color, label=e.shown_label, **_faint(e))
            if not e.flagged:
                lims.append(np.r_[q25, q75])
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("time from the reversal (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("signed error (rad/s), > 0 lagging")
    lim = _limit(lims, margin=1.15)
    if lim:
        axes[0].set_ylim(-lim, lim)
    for ax in (axes[1], axes[0]):  # the legend where there are lines
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
            break
    fig.tight_layout()
    return _uri(fig)


FIGURES = (
    ("factors", factor_bars),
    ("signed", signed_bumps),
    ("zoom", reversal_zoom),
    ("envelope", reversal_envelopes),
    ("error", error_over_run),
    ("compensation", compensation_vs_velocity),
    ("estimates", estimator_traces),
    ("periods", bump_per_period),
)


def draw(report):
    """Fill every scenario's ``figures`` (name -> data URI)."""
    for sc in report.scenarios:
        for name, fn in FIGURES:
            interrupt.check()
            uri = fn(sc)
            if uri is not None:
                sc.figures[name] = uri
    return report
