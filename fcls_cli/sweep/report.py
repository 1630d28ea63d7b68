"""``STUDY/report.html``: a study's results as plain data, figures, one HTML file.

Python computes every number (here) and draws the figures (matplotlib, PNG data URIs);
the Jinja2 template (``templates/sweep.html.j2``, autoescaping on) only loops and formats.

Robust choice: a *candidate* is a compensator label with one setting of the swept keys;
its uncertain dimensions are the scenarios and the plant draws. The rule: the candidate
whose ``quantile``-quantile of the factor over those (``quantile = 0``: the worst case) is
highest; a candidate with a failed or flagged point (a run that is not a result:
``fcls_cli.health``), or with no factor at some point, is not eligible.
"""

from __future__ import annotations

import base64
import io
import math
import platform

import numpy as np

from fcls_cli import __version__
from fcls_cli.report.render import environment

MAX_ERRORS_SHOWN = 50


def _f(x):
    return x is not None and isinstance(x, int | float) and not isinstance(x, bool) \
        and math.isfinite(x)


def _key_text(v):
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def candidates(spec, rows):
    """``[{label, settings, factors, ...}]`` over the compensated rows."""
    keys = spec.swept_keys()
    cands = {}
    for r in rows:
        if r["compensator"] == "none":
            continue
        setting = tuple((k, r[k]) for k in keys if r[k] is not None)
        c = cands.setdefault((r["label"], setting), {
            "label": r["label"], "settings": ", ".join(f"{k} = {_key_text(v)}"
                                                       for k, v in setting),
            "factors": [], "n": 0, "failed": 0, "flagged": 0, "missing": 0})
        c["n"] += 1
        if r["error"]:
            c["failed"] += 1
        elif r["flagged"]:
            c["flagged"] += 1
        if _f(r["factor"]):
            c["factors"].append(float(r["factor"]))
        elif not r["error"]:
            c["missing"] += 1
    return list(cands.values())


def robust_choice(spec, rows):
    """The ranked candidates and the rule (module docstring)."""
    q = spec.quantile
    stat_name = "worst case" if q == 0 else f"{100 * q:g} % quantile"
    n_unc = max(1, len(spec.scenarios) or 1) * max(1, spec.plants)
    table = []
    for c in candidates(spec, rows):
        f = np.asarray(c["factors"], float)
        eligible = len(f) == c["n"] and not c["failed"] and not c["flagged"]
        stat = (float(np.min(f)) if q == 0 else float(np.quantile(f, q))) if len(f) else None
        table.append({**{k: c[k] for k in ("label", "settings", "n", "failed", "flagged",
                                           "missing")},
                      "stat": stat, "eligible": eligible,
                      "min": float(f.min()) if len(f) else None,
                      "median": float(np.median(f)) if len(f) else None,
                      "max": float(f.max()) if len(f) else None})
    table.sort(key=lambda c: (not c["eligible"], -(c["stat"] if _f(c["stat"]) else -math.inf),
                              c["label"], c["settings"]))
    best = table[0] if table and table[0]["eligible"] else None
    over = []
    if len(spec.scenarios) > 1:
        over.append(f"{len(spec.scenarios)} scenarios")
    if spec.plants:
        over.append(f"{spec.plants} plant draws")
    where = " x ".join(over) if over else "the single scenario and plant (no uncertainty swept)"
    rule = (f"the candidate (compensator and setting of the swept keys) with the highest "
            f"{stat_name} of the factor over {where}; a candidate with a failed or flagged "
            f"point (run health) is not eligible")
    return {"rule": rule, "stat_name": stat_name, "table": table, "best": best,
            "n_uncertain": n_unc}


def _uri(fig):
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=96, metadata={"Software": None})
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _numeric(values):
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def key_curves(spec, rows, key):
    """Factor against ``key`` per label: ``{label: [(x, median, lo, hi, n)]}`` with the
    interval the point's bootstrap interval where one row has the value, else the
    10-90 % range over the rows that share it."""
    out = {}
    for label in dict.fromkeys(r["label"] for r in rows if r["compensator"] != "none"):
        sub = [r for r in rows if r["label"] == label and r[key] is not None]
        xs = list(dict.fromkeys(r[key] for r in sub))
        if _numeric(xs):
            xs.sort()
        pts = []
        for x in xs:
            at = [r for r in sub if r[key] == x and _f(r["factor"]) and not r["error"]]
            if not at:
                continue
            f = np.array([r["factor"] for r in at])
            if len(at) == 1:
                lo, hi = at[0]["factor_lo"], at[0]["factor_hi"]
            else:
                lo, hi = float(np.percentile(f, 10)), float(np.percentile(f, 90))
            pts.append((x, float(np.median(f)), lo, hi, len(at)))
        if pts:
            out[label] = pts
    return out


def fig_key(spec, key, curves):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    xs_all = [p[0] for c in curves.values() for p in c]
    numeric = _numeric(xs_all)
    cats = list(dict.fromkeys(xs_all)) if not numeric else None
    for label, pts in curves.items():
        x = np.array([p[0] if numeric else cats.index(p[0]) for p in pts], float)
        y = np.array([p[1] for p in pts])
        lo = np.array([p[2] if _f(p[2]) else p[1] for p in pts])
        hi = np.array([p[3] if _f(p[3]) else p[1] for p in pts])
        ax.errorbar(x, y, yerr=[np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)],
                    marker="o", capsize=3, label=label)
    if numeric and xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) > 30:
        ax.set_xscale("log")
    if cats:
        ax.set_xticks(range(len(cats)), [str(c) for c in cats])
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel(key)
    ax.set_ylabel("factor (bump PI / bump)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _uri(fig)


def heatmaps(spec, rows):
    """``[(label, kx, ky, xs, ys, matrix of median factors)]`` for two swept keys."""
    keys = spec.heatmap or spec.swept_keys()[:2]
    if len(keys) != 2:
        return []
    kx, ky = keys
    out = []
    for label in dict.fromkeys(r["label"] for r in rows if r["compensator"] != "none"):
        sub = [r for r in rows if r["label"] == label and r[kx] is not None and
               r[ky] is not None]
        if not sub:
            continue
        xs = sorted(set(r[kx] for r in sub), key=lambda v: (str(type(v)), v))
        ys = sorted(set(r[ky] for r in sub), key=lambda v: (str(type(v)), v))
        m = np.full((len(ys), len(xs)), np.nan)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                f = [r["factor"] for r in sub if r[kx] == x and r[ky] == y and
                     _f(r["factor"]) and not r["error"] and not r["flagged"]]
                if f:
                    m[i, j] = float(np.median(f))
        out.append((label, kx, ky, xs, ys, m))
    return out


def fig_heatmap(label, kx, ky, xs, ys, m):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    im = ax.imshow(m, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(xs)), [_key_text(x) for x in xs], rotation=45, fontsize=8)
    ax.set_yticks(range(len(ys)), [_key_text(y) for y in ys], fontsize=8)
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, "—" if not np.isfinite(m[i, j]) else f"{m[i, j]:.3g}",
                    ha="center", va="center", fontsize=7, color="w")
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.set_title(f"{label}: median factor (flagged and failed points left out)", fontsize=9)
    fig.colorbar(im, ax=ax, label="factor")
    fig.tight_layout()
    return _uri(fig)


def fig_distribution(table, rows, keys):
    """Factor over the plant draws per candidate (box plot with every draw)."""
    plt = _plt()
    shown = table[:12]
    data = []
    for c in shown:
        f = [r["factor"] for r in rows if r["label"] == c["label"] and _f(r["factor"]) and
             not r["error"] and _settings_text(r, keys) == c["settings"]]
        data.append(f)
    fig, ax = plt.subplots(figsize=(6.4, 0.5 + 0.45 * max(2, len(shown))))
    ax.boxplot(data, orientation="horizontal", whis=(0, 100))
    rng = np.random.default_rng(0)
    for i, f in enumerate(data):
        ax.plot(f, i + 1 + rng.uniform(-0.15, 0.15, len(f)), ".", ms=2, alpha=0.5)
    ax.set_yticks(range(1, len(shown) + 1),
                  [f"{c['label']} {c['settings']}"[:50] for c in shown], fontsize=7)
    ax.axvline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("factor over the plant draws (box: quartiles, whiskers: min and max)")
    ax.invert_yaxis()
    fig.tight_layout()
    return _uri(fig)


def _settings_text(r, keys):
    return ", ".join(f"{k} = {_key_text(r[k])}" for k in keys if r[k] is not None)


def build_study(spec, rows, draws=None):
    """The report's plain data: summary, robust choice, figures, failures."""
    robust = robust_choice(spec, rows)
    keys = spec.swept_keys()
    figures = []
    for k in keys:
        curves = key_curves(spec, rows, k)
        if curves:
            single = all(p[4] == 1 for c in curves.values() for p in c)
            figures.append({"title": f"Factor against {k}",
                            "note": "bars: the point's 95 % bootstrap interval of the factor"
                            if single else "median over the rows sharing the value; bars: "
                            "their 10-90 % range", "uri": fig_key(spec, k, curves)})
    heat = [{"title": f"{h[0]}: {h[1]} x {h[2]}", "uri": fig_heatmap(*h)}
            for h in heatmaps(spec, rows)]
    dist = None
    if spec.plants and robust["table"]:
        dist = fig_distribution(robust["table"], rows, keys)
    errors = [{"point": r["point"], "label": r["label"], "error": r["error"]}
              for r in rows if r["error"]][:MAX_ERRORS_SHOWN]
    n_err = sum(1 for r in rows if r["error"])
    n_flag = sum(1 for r in rows if r["flagged"] and not r["error"])
    return {
        "title": "fcls study",
        "spec": {"seed": spec.seed, "compensators": spec.compensators,
                 "preset": spec.preset, "reference": spec.reference or "sine (default)",
                 "duration": spec.duration, "params": spec.params, "sets": spec.sets,
                 "scenarios": [s["name"] for s in spec.scenarios] or ["base"],
                 "grid": {k: [_key_text(v) for v in vals] for k, vals in spec.grid.items()},
                 "ranges": spec.ranges, "random": spec.random, "plants": spec.plants,
                 "plant_params": spec.plant_params, "plant_scale": spec.plant_scale,
                 "drawn": sorted(draws[0]) if draws else []},
        "n_points": len(rows), "n_errors": n_err, "n_flagged": n_flag,
        "n_baselines": sum(1 for r in rows if r["compensator"] == "none"),
        "robust": robust, "figures": figures, "heatmaps": heat, "distribution": dist,
        "errors": errors, "errors_more": max(0, n_err - len(errors)),
        "producer": f"fcls {__version__}", "python": platform.python_version(),
    }


def render_study(rep):
    """The study report as HTML text."""
    return environment().get_template("sweep.html.j2").render(study=rep)
