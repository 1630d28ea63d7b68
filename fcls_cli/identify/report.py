"""The identification report: estimates, steps, checks, fit and figures (HTML)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fcls_cli.report.figures import _uri  # noqa: E402
from fcls_cli.report.render import environment  # noqa: E402


def figures(result):
    """PNG data URIs of the fits of the steps that ran."""
    out = {}
    for s in result.steps:
        d = s.diagnostics
        if s.status != "ran" or not d:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 3.4))
        if s.step == 1 and "y" in d:
            sl = slice(None, None, max(1, len(d["y"]) // 4000))
            ax.plot(d["t"][sl], d["y"][sl], ".", ms=1, label="Km u (filtered)")
            ax.plot(d["t"][sl], d["fit"][sl], ".", ms=1, label="J a + sigma2 v + Fc sgn(v)")
            ax.set_xlabel("t (s)")
            ax.set_ylabel("N m")
        elif s.step == 2 and "ramps" in d:
            rows = d["ramps"]
            for r in rows:
                if r[2] is None:
                    ax.plot(r[0], r[3], "v", color="0.6")
                else:
                    ax.plot(r[0], r[2], "o", color="C0" if r[1] > 0 else "C1")
            ax.set_xlabel("ramp start (s)")
            ax.set_ylabel("breakaway torque (N m)")
            ax.set_title("o: broke away (blue v > 0, orange v < 0); v: peak, no breakaway",
                         fontsize=8)
        elif s.step == 3 and "lng" in d:
            ax.plot(d["lng"], d["v2"], "o", label="velocity bins")
            xs = np.linspace(0, max(d["lng"]) * 1.05, 50)
            ax.plot(xs, d["theta"] * xs, "-", label="v^2 = vs^2 ln(gamma)")
            ax.set_xlabel("ln gamma")
            ax.set_ylabel("v^2 (rad^2/s^2)")
        elif s.step == 4 and "z" in d:
            sl = slice(None, None, max(1, len(d["z"]) // 4000))
            ax.plot(d["z"][sl], d["F"][sl], ".", ms=1, label="measured")
            zz = np.linspace(d["z"].min(), d["z"].max(), 20)
            ax.plot(zz, d["slope"] * zz + d["offset"], "-", label="sigma0 fit")
            ax.set_xlabel("bristle deflection (rad)")
            ax.set_ylabel("Km u - J a (N m)")
        else:
            plt.close(fig)
            continue
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, markerscale=6)
        ax.set_title(f"step {s.step}: {s.title}", fontsize=9, loc="left")
        fig.tight_layout()
        out[s.step] = _uri(fig)
    return out


def render(result, doc, generated_utc):
    """The identification report as HTML text."""
    return environment().get_template("identify.html.j2").render(
        result=result, doc=doc, figures=figures(result), generated_utc=generated_utc)
