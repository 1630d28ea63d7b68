"""Report figures (matplotlib, Agg backend), returned as PNG data URIs.

Only draws what :mod:`fcls_cli.report.data` prepared; computes no physics.
"""

from __future__ import annotations

import base64
import io
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fcls_cli import interrupt  # noqa: E402
from fcls_cli.report.data import NEAR_ZERO as NEAR  # noqa: E402

DPI = 96
SKIP_TRACES = {"d", "u_net", "z_hat", "F_hat", "periods_learned"}


SHARED, FLAGGED, OWN = "shared", "flagged", "own"


def _layout(fig):
    """Which runs each kind of axes shows: ``{"shared": labels, "flagged": labels,
    "own": labels}``, from the artists' gid (a run's label) and the axes' gid
    (``SHARED``: healthy runs compared on one scale; ``FLAGGED``: a flagged run's own
    panel; ``OWN``: one run per panel)."""
    out = {SHARED: set(), FLAGGED: set(), OWN: set()}
    for ax in fig.axes:
        kind = ax.get_gid()
        if kind not in out:
            continue
        for a in [*ax.lines, *ax.collections, *ax.patches]:
            if a.get_gid():
                out[kind].add(a.get_gid())
    return {k: sorted(v) for k, v in out.items()}


def _split(entries):
    """``(healthy, flagged)`` runs: flagged runs never share the healthy runs' axes."""
    return [e for e in entries if not e.flagged], [e for e in entries if e.flagged]


def _note(fig, flagged, what="drawn in their own panels"):
    """A line under the figure naming the flagged runs and where they are."""
    if flagged:
        fig.text(0.01, 0.005, "flagged, " + what + ": " + ", ".join(e.label for e in flagged),
                 fontsize=7, color="#c00", va="bottom")


def _uri(fig):
    """``(data URI, layout)`` of a figure (closed)."""
    layout = _layout(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii"), layout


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
    """Bar chart of reduction factors (``bump(baseline) / bump``), healthy runs only:
    a flagged run's factor is no result, named under the chart instead."""
    rows = [e for e in sc.entries if e.factor is not None]
    if not rows:
        return None
    healthy, flagged = _split(rows)
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * max(1, len(healthy)) + 1.5))
    ax.set_gid(SHARED)
    shown = healthy[::-1]
    if shown:
        hi = max(max(e.factor, e.factor_ci[1] if e.factor_ci and np.isfinite(e.factor_ci[1])
                     else e.factor) for e in shown)
        lo = min(min(e.factor, e.factor_ci[0] if e.factor_ci and e.factor_ci[0] > 0
                     else e.factor) for e in shown)
        left, right = min(lo, 1.0) / 2.0, max(hi, 1.0) * 2.5
        for y, e in enumerate(shown):
            against = e.factor_marks and not e.flagged  # the baseline is flagged
            ax.barh(y, e.factor, color=e.color, hatch="//" if against else None,
                    edgecolor="#c00" if against else e.color, gid=e.label)
            if e.factor_ci:
                ci_lo, ci_hi = (min(max(c, left), right) for c in e.factor_ci)
                ax.plot([ci_lo, ci_hi], [y, y], color="k", lw=1.2, gid=e.label)
            ax.text(e.factor, y, f" {e.factor:.3g}", va="center", fontsize=9)
        ax.set_xscale("log")
        ax.set_xlim(left, right)
    ax.set_yticks(range(len(shown)), [e.label for e in shown])
    ax.axvline(1.0, color="k", lw=0.8)
    base_marks = next((e.factor_marks for e in rows if e.factor_marks and not e.flagged), None)
    ax.set_xlabel(f"reversal-bump reduction factor against '{sc.baseline}' "
                  "(bars: interval of the factor)"
                  + ("\nthe baseline is flagged: these factors are no result" if base_marks
                     else ""), color="#c00" if base_marks else "k")
    named = flagged + [e for e in sc.entries if e.factor is None and e.diverged]
    _note(fig, named, "no factor drawn")
    fig.tight_layout(rect=(0, 0.04 if named else 0, 1, 1))
    return _uri(fig)


def _panel_grid(n_flagged, base_rows=1, base_cols=1, width=8.0, height=3.0, flag_h=2.0):
    """A figure with ``base_rows x base_cols`` shared axes on top and one row of own
    axes per flagged run below (``base_cols`` per row)."""
    rows = base_rows + n_flagged
    fig = plt.figure(figsize=(width, height * base_rows + flag_h * n_flagged + 0.4))
    gs = fig.add_gridspec(rows, base_cols,
                          height_ratios=[height] * base_rows + [flag_h] * n_flagged)
    shared = [[fig.add_subplot(gs[r, c]) for c in range(base_cols)] for r in range(base_rows)]
    own = [[fig.add_subplot(gs[base_rows + r, c]) for c in range(base_cols)]
           for r in range(n_flagged)]
    for row in shared:
        for ax in row:
            ax.set_gid(SHARED)
    for row in own:
        for ax in row:
            ax.set_gid(FLAGGED)
    return fig, shared, own


FLAG_TITLE_LINES = 3


def _flag_title(ax, e):
    """A flagged panel's title, wrapped to the figure's width (the health table has
    every reason in full)."""
    width = max(40, int(ax.figure.get_figwidth() * 72 / (7 * 0.6)) - 6)
    lines = textwrap.wrap(f"{e.shown_label} (own axes): {'; '.join(e.flags)}", width)
    if len(lines) > FLAG_TITLE_LINES:
        lines = lines[:FLAG_TITLE_LINES]
        lines[-1] = lines[-1][:width - 24].rstrip() + " … (see the health table)"
    ax.set_title("\n".join(lines), fontsize=7, color="#c00", loc="left")


def reversal_zoom(sc):
    """One reversal, every healthy compensator overlaid: reference, measured velocity,
    error; each flagged run in its own panel below."""
    entries = [e for e in sc.entries if e.plot.zoom_t is not None]
    if not entries:
        return None
    healthy, flagged = _split(entries)
    fig, shared, own = _panel_grid(len(flagged), base_rows=2, height=2.9, flag_h=1.9)
    a1, a2 = shared[0][0], shared[1][0]
    ref = entries[0].plot
    a1.plot(ref.zoom_t, ref.zoom_v_ref, "k--", lw=1.2, label="v_ref")
    for e in healthy:
        p = e.plot
        a1.plot(p.zoom_t, p.zoom_v_m, ls=e.linestyle, color=e.color, label=e.label, lw=1.0,
                gid=e.label)
        a2.plot(p.zoom_t, p.zoom_v_ref - p.zoom_v_m, ls=e.linestyle, color=e.color, lw=1.0,
                gid=e.label)
    a1.set_ylabel("velocity (rad/s)")
    lim = np.max(np.abs(ref.zoom_v_ref)) * 1.1
    if lim > 0:
        a1.set_ylim(-lim, lim)
    elim = _limit([e.plot.zoom_v_ref - e.plot.zoom_v_m for e in healthy], margin=1.15)
    if elim:
        a2.set_ylim(-elim, elim)
    a1.legend(fontsize=8, ncol=3, loc="upper left")
    a2.axhline(0, color="k", lw=0.6)
    a2.set_ylabel("error v_ref - v_m (rad/s)")
    a2.set_xlabel(f"time from the reversal (s); the reversal at t = {sc.zoom_reversal:.3f} s")
    for (ax,), e in zip(own, flagged, strict=True):
        p = e.plot
        ax.plot(p.zoom_t, p.zoom_v_ref - p.zoom_v_m, ":", color=e.color, lw=1.0, gid=e.label)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylabel("error (rad/s)", fontsize=8)
        _flag_title(ax, e)
    for ax in [a1, a2, *(r[0] for r in own)]:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _uri(fig)


def error_over_run(sc):
    """Velocity error over the whole run (min/max envelope where decimated), one panel
    per run with its own axes."""
    n = len(sc.entries)
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.1 * n + 1.0), sharex=True, squeeze=False)
    for ax, e in zip(axes[:, 0], sc.entries, strict=True):
        ax.set_gid(OWN)
        p = e.plot
        ax.fill_between(p.env_t, p.env_lo, p.env_hi, color=e.color, lw=0.4, gid=e.label)
        ax.set_ylabel(e.shown_label, rotation=0, ha="right", fontsize=8,
                      color="#c00" if e.flagged else "k")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("velocity error v_ref - v_m (rad/s), each run on its own axes", fontsize=10)
    fig.tight_layout()
    return _uri(fig)


def compensation_vs_velocity(sc):
    """Compensation u_comp (V) against v_ref, whole range and near zero (Figures 4-14,
    4-23); each flagged run in its own row of panels."""
    entries = [e for e in sc.entries if e.plot.comp_v is not None and e.compensator != "none"]
    if not entries:
        return None
    healthy, flagged = _split(entries)
    fig, shared, own = _panel_grid(len(flagged), base_cols=2, width=9, height=3.6,
                                   flag_h=2.2)
    a1, a2 = shared[0]
    for e in healthy:
        p = e.plot
        a1.plot(p.comp_v, p.comp_u, ".", ms=1.5, color=e.color, label=e.label, gid=e.label)
        a2.plot(p.near_v, p.near_u, ".", ms=2, color=e.color, gid=e.label)
    for ax, arrays in ((a1, [e.plot.comp_u for e in healthy]),
                       (a2, [e.plot.near_u for e in healthy])):
        arrays = [a for a in arrays if a is not None and len(a)]
        if arrays:
            lim = max(float(np.percentile(np.abs(a), 99.5)) for a in arrays) * 1.4 or 1.0
            ax.set_ylim(-lim, lim)
    a1.set_title("whole range", fontsize=9)
    a2.set_title(f"|v_ref| < {NEAR:g} rad/s", fontsize=9)
    for (b1, b2), e in zip(own, flagged, strict=True):
        p = e.plot
        b1.plot(p.comp_v, p.comp_u, ".", ms=1.5, color=e.color, gid=e.label)
        b2.plot(p.near_v, p.near_u, ".", ms=2, color=e.color, gid=e.label)
        _flag_title(b1, e)
        b1.set_ylabel("u_comp (V)", fontsize=8)
    for ax in [a1, a2, *(a for r in own for a in r)]:
        ax.set_xlabel("v_ref (rad/s)", fontsize=8)
        ax.grid(alpha=0.3)
    a1.set_ylabel("u_comp (V)")
    if healthy:
        a1.legend(fontsize=7, markerscale=5)
    fig.tight_layout()
    return _uri(fig)


def estimator_traces(sc):
    """Every compensator's estimates over the run, one panel (own axes) each."""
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
    ncol = 3
    nrow = (len(panels) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(10, 2.1 * nrow + 0.4), squeeze=False)
    for ax, (e, k, (t, y, units)) in zip(axes.flat, panels, strict=False):
        ax.set_gid(OWN)
        ax.plot(t, y, color=e.color, lw=1.0, gid=e.label)
        ax.set_title(f"{e.shown_label}: {k}" + (f" ({units})" if units else ""), fontsize=8,
                     color="#c00" if e.flagged else "k")
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    return _uri(fig)


def _log_y(ax):
    """A log y axis whose tick labels read as plain numbers (``63.5``, not
    ``6.346x10^1``: a panel spanning less than a decade labels its minor ticks)."""
    from matplotlib.ticker import FuncFormatter

    ax.set_yscale("log")
    plain = FuncFormatter(lambda y, _pos: f"{y:.3g}")
    ax.yaxis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(FuncFormatter(
        lambda y, _pos: f"{y:.3g}" if f"{y:.3g}"[0] in "125" else ""))


def bump_per_period(sc):
    """Reversal bump per reference period, and learning curves of training; flagged
    runs in their own row of panels."""
    runs = [e for e in sc.entries if e.plot.period_bump is not None]
    trains = [e for e in sc.entries if e.plot.train_bump is not None]
    if not runs and not trains:
        return None
    flagged = [e for e in sc.entries if e.flagged and e in runs + trains]
    ncol = 2 if trains else 1
    fig, shared, own = _panel_grid(len(flagged), base_cols=ncol, width=9 if trains else 7,
                                   height=3.4, flag_h=2.0)

    def periods(ax, e, style=None):
        ax.plot(e.plot.period_t, e.plot.period_bump, marker="o", ls=style or e.linestyle,
                ms=3, color=e.color, label=e.label, gid=e.label)
        _log_y(ax)

    def training(ax, e, style=None):
        ax.plot(np.arange(1, len(e.plot.train_bump) + 1), e.plot.train_bump,
                ls=style or e.linestyle, lw=1.2, color=e.color, label=e.label, gid=e.label)
        _log_y(ax)

    a1 = shared[0][0]
    for e in runs:
        if not e.flagged:
            periods(a1, e)
    a1.set_xlabel("time (s)")
    a1.set_ylabel("largest bump in the period (rad/s)")
    if a1.lines:
        a1.legend(fontsize=7)
    if trains:
        a2 = shared[0][1]
        for e in trains:
            if not e.flagged:
                training(a2, e)
        a2.set_xlabel("training period")
        a2.set_title("learning curves (training)", fontsize=9)
        if a2.lines:
            a2.legend(fontsize=7)
    for row, e in zip(own, flagged, strict=True):
        if e in runs:
            periods(row[0], e, ":")
        if trains and e in trains:
            training(row[1], e, ":")
        _flag_title(row[0], e)
        for ax in row:
            if not ax.lines:
                ax.axis("off")
    for ax in [a for r in shared + own for a in r]:
        ax.grid(alpha=0.3)
        _linear_if_narrow(ax)
    fig.tight_layout()
    return _uri(fig)


LOG_MIN_SPAN = 3.0  # a log y axis needs its data to span at least this factor


def _linear_if_narrow(ax):
    """A log axis whose data span less than ``LOG_MIN_SPAN`` (a diverged run at 60.4 to
    60.5 rad/s) has no labelled tick in view: such an axis is linear, plain numbers."""
    if ax.get_yscale() != "log" or not ax.lines:
        return
    y = np.concatenate([np.asarray(ln.get_ydata(), float) for ln in ax.lines])
    y = y[np.isfinite(y) & (y > 0)]
    if len(y) and y.max() < LOG_MIN_SPAN * y.min():
        from matplotlib.ticker import ScalarFormatter

        ax.set_yscale("linear")
        fmt = ScalarFormatter(useOffset=False)
        fmt.set_scientific(False)
        ax.yaxis.set_major_formatter(fmt)


def signed_bumps(sc):
    """Signed bump of every evaluated reversal, per compensator and direction:
    above 0 the stick lags (sticks), below 0 it leads (overcompensation). Healthy runs
    on one axis; each flagged run below on its own (one flagged run's scale must not
    flatten another's: a held-out reviewer saw them share one axis)."""
    entries = [e for e in sc.entries
               if any(not r["warmup"] for r in e.metrics["reversals"])]
    if not entries:
        return None
    healthy, flagged = _split(entries)
    rows = [len(healthy), len(flagged)]
    groups = ([(healthy, SHARED)] if healthy else []) + [([e], FLAGGED) for e in flagged]
    fig, axes = plt.subplots(len(groups), 1, figsize=(8, 0.5 * sum(rows) + 1.2 * len(groups)
                                                      + 0.6), squeeze=False,
                             height_ratios=[len(g) + 1.2 for g, _ in groups])
    rng = np.random.default_rng(0)  # fixed jitter, so that a report is reproducible
    for ax, (group, kind) in zip(axes[:, 0], groups, strict=True):
        ax.set_gid(kind)
        values = []
        for y, e in enumerate(group[::-1]):
            for d, off, marker in (("+", 0.15, "^"), ("-", -0.15, "v")):
                v = np.array([r["bump_signed"] for r in e.metrics["reversals"]
                              if not r["warmup"] and r["direction"] == d], float)
                if not len(v):
                    continue
                values.append(v)
                ax.plot(v, y + off + rng.uniform(-0.06, 0.06, len(v)), marker, ms=4,
                        color=e.color, alpha=0.8, ls="none", gid=e.label)
        ax.set_yticks(range(len(group)), [e.shown_label for e in group[::-1]])
        ax.axvline(0.0, color="k", lw=0.8)
        lim = _limit(values, margin=1.15)
        if lim:
            ax.set_xlim(-lim, lim)
        ax.grid(alpha=0.3, axis="x")
        if kind == FLAGGED:
            ax.set_title(f"flagged: {group[0].label}, on its own axis", fontsize=8,
                         color="#c00", loc="left")
    axes[-1, 0].set_xlabel("signed bump (rad/s): > 0 sticking (lags), < 0 overcompensation "
                           "(leads); ^ reversals to +, v to −", fontsize=8)
    fig.tight_layout()
    return _uri(fig)


def reversal_envelopes(sc):
    """Per compensator the median and quartiles of the error over all evaluated
    reversals, one panel per direction; each flagged run in its own row of panels."""
    entries = [e for e in sc.entries if e.plot.rev_env]
    if not entries:
        return None
    healthy, flagged = _split(entries)
    fig, shared, own = _panel_grid(len(flagged), base_cols=2, width=9.5, height=3.6,
                                   flag_h=2.0)

    def draw(ax, e, d, style="-"):
        env = e.plot.rev_env.get(d)
        if env is None:
            return None
        tau, med, q25, q75 = env
        ax.fill_between(tau, q25, q75, color=e.color, alpha=0.25, lw=0, gid=e.label)
        ax.plot(tau, med, style, color=e.color, label=e.label, lw=1.0, gid=e.label)
        return np.r_[q25, q75]

    lims = []
    for ax, d, name in ((shared[0][0], "+", "reversals to +"),
                        (shared[0][1], "-", "reversals to −")):
        for e in healthy:
            band = draw(ax, e, d)
            if band is not None:
                lims.append(band)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("time from the reversal (s)")
    shared[0][0].set_ylabel("signed error (rad/s), > 0 lagging")
    lim = _limit(lims, margin=1.15)
    if lim:
        for ax in shared[0]:
            ax.set_ylim(-lim, lim)
    for ax in (shared[0][1], shared[0][0]):  # the legend where there are lines
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
            break
    for row, e in zip(own, flagged, strict=True):
        for ax, d in zip(row, ("+", "-"), strict=True):
            draw(ax, e, d, ":")
        _flag_title(row[0], e)
    for ax in [a for r in shared + own for a in r]:
        ax.axhline(0, color="k", lw=0.6)
        ax.grid(alpha=0.3)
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
            out = fn(sc)
            if out is not None:
                sc.figures[name], sc.figure_runs[name] = out
    return report
