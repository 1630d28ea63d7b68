"""Pool one parameter's per-run estimates: random effects, outliers reported, held-out runs.

Labs repeat every experiment; each run is estimated on its own and the runs are
pooled here. The pooled value is the DerSimonian-Laird random-effects mean: each run
weighted by ``1 / (se_i^2 + tau^2)``, where ``tau^2`` is the between-run variance
beyond what the runs' own standard errors explain. Its standard error
``1 / sqrt(sum w_i)`` therefore carries the between-run spread (run-to-run changes of
the plant, model error that differs between runs), not only the noise within a run.

A run whose value lies more than ``OUTLIER_Z`` robust standard deviations from the
others' median (and more than ``OUTLIER_REL`` of it) is an outlier: it is left out of
the pool and reported by name, never silently averaged. With three or more runs a
leave-one-run-out check predicts each run from the others and reports the largest
standardised miss (the held-out-run check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

OUTLIER_Z = 5.0  # robust sds from the others' median
OUTLIER_REL = 0.02  # ... and at least this relative distance
HOLDOUT_Z = 3.0  # a held-out run further than this from the others' pool is reported


@dataclass
class RunValue:
    """One run's estimate of one parameter."""

    label: str
    value: float
    se: float | None


@dataclass
class Pooled:
    """A pooled estimate and how it came about."""

    value: float
    se: float | None
    n: int
    between_sd: float  # sd of the run values (0 for one run)
    tau: float  # random-effects between-run sd beyond the runs' own se
    outliers: list = field(default_factory=list)  # (label, value, why)
    holdout_z: float | None = None  # largest |z| of a run predicted from the others
    holdout_run: str = ""

    def summary(self, units=""):
        """A short text for the estimate's source."""
        if self.n <= 1 and not self.outliers:
            return ""
        txt = (f"pooled over {self.n} runs (random effects; between-run sd "
               f"{self.between_sd:.3g} {units}".rstrip() + ")")
        if self.holdout_z is not None:
            txt += (f"; held-out runs: largest miss {self.holdout_z:.2g} sd "
                    f"({self.holdout_run})")
        if self.outliers:
            txt += "; outlier runs left out: " + ", ".join(
                f"{lab} ({val:.4g}: {why})" for lab, val, why in self.outliers)
        return txt


def _valid_se(se):
    return se is not None and math.isfinite(se) and se > 0


def random_effects(values, ses):
    """DerSimonian-Laird pooled mean, its se and the between-run sd ``tau``."""
    v = np.asarray(values, float)
    k = len(v)
    if k == 1:
        return float(v[0]), (float(ses[0]) if _valid_se(ses[0]) else None), 0.0
    sd = float(np.std(v, ddof=1))
    if not all(_valid_se(s) for s in ses):  # no per-run se: the plain mean
        return float(np.mean(v)), sd / math.sqrt(k), sd
    # a per-run se far below the run's rounding would give it all the weight
    floor = 1e-9 * max(float(np.max(np.abs(v))), 1e-300)
    s2 = np.maximum(np.asarray(ses, float), floor) ** 2
    w = 1.0 / s2
    mean_w = float(np.sum(w * v) / np.sum(w))
    q = float(np.sum(w * (v - mean_w) ** 2))
    c = float(np.sum(w) - np.sum(w * w) / np.sum(w))
    tau2 = max(0.0, (q - (k - 1)) / c) if c > 0 else sd * sd
    ws = 1.0 / (s2 + tau2)
    mean = float(np.sum(ws * v) / np.sum(ws))
    se = 1.0 / math.sqrt(float(np.sum(ws)))
    return mean, se, math.sqrt(tau2)


def find_outliers(runs):
    """Runs far from the others (robust), as ``[(index, why)]``."""
    if len(runs) < 3:
        return []
    v = np.array([r.value for r in runs], float)
    out = []
    for i, r in enumerate(runs):
        others = np.delete(v, i)
        med = float(np.median(others))
        mad = 1.4826 * float(np.median(np.abs(others - med)))
        own = r.se if _valid_se(r.se) else 0.0
        scale = math.hypot(mad, own)
        dist = abs(r.value - med)
        if dist > OUTLIER_Z * scale and dist > OUTLIER_REL * abs(med):
            out.append((i, f"{dist / scale:.1f} robust sd from the others' median {med:.4g}"))
    if len(out) > len(runs) // 2:  # no majority to call them outliers against
        return []
    return out


def pool(runs):
    """Pool :class:`RunValue` s into a :class:`Pooled` (outliers out, held-out check)."""
    if not runs:
        raise ValueError("no run to pool")
    bad = find_outliers(runs)
    bad_idx = {i for i, _ in bad}
    kept = [r for i, r in enumerate(runs) if i not in bad_idx]
    mean, se, tau = random_effects([r.value for r in kept], [r.se for r in kept])
    sd = float(np.std([r.value for r in kept], ddof=1)) if len(kept) > 1 else 0.0
    out = Pooled(mean, se, len(kept), sd, tau,
                 outliers=[(runs[i].label, runs[i].value, why) for i, why in bad])
    if len(kept) >= 3:
        worst, who = 0.0, ""
        for i, r in enumerate(kept):
            rest = kept[:i] + kept[i + 1:]
            m, s, t = random_effects([q.value for q in rest], [q.se for q in rest])
            own = r.se if _valid_se(r.se) else 0.0
            scale = math.sqrt((s or 0.0) ** 2 + t * t + own * own)
            if scale <= 0:
                continue
            z = abs(r.value - m) / scale
            if z > worst:
                worst, who = z, r.label
        out.holdout_z, out.holdout_run = worst, who
    return out
