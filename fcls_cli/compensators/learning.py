"""Learning feed-forward friction compensation (Spreeuwers 1999; thesis §4.3).

A network of second-order (triangular) B-splines on the reference velocity
learns the control the PI loop keeps having to supply:

    u_comp = sum_i w_i mu_i(v_ref)

Offline, normalised (the rig's setting): at the end of each motion period
``w_i += gamma sum_k mu_i(r_k) u_fb_k / sum_k mu_i(r_k)``; online: every sample
``w_i += gamma mu_i(r_k) u_fb_k``. The input is clipped to the network's range.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fcls_cli.compensators.base import COMP_SIG, IN_VREF, Compensator, feedback_part
from fcls_cli.errors import UsageError
from fcls_cli.schema import Param

# p = [gamma, online, n, period_samples, dt, centres...]
P_GAMMA, P_ONLINE, P_N, P_PERIOD, P_DT = range(5)
P_C = 5
# s = [weights (n), numerator (n), denominator (n), samples in this period, periods done,
#      sum of w^2]


def centres(distribution, n_std=501, lo=-30.0, hi=30.0, n_mid=51, mid=2.5, n_side=10):
    """Spline centres: ``standard`` (uniform) or ``two-distribution`` (Appendix B)."""
    if distribution == "standard":
        return np.linspace(lo, hi, n_std)
    side = np.linspace(mid, hi, n_side + 1)[1:]
    return np.concatenate([-side[::-1], np.linspace(-mid, mid, n_mid), side])


@njit(cache=True)
def bspline2(c, x):
    """Index ``i`` and weight ``f`` such that ``mu_i = 1 - f``, ``mu_{i+1} = f`` at ``x``.

    Second-order B-splines on centres ``c`` are the hat functions of linear
    interpolation; they sum to one on ``[c[0], c[-1]]`` (``x`` is clipped to it).
    """
    n = c.shape[0]
    x = min(max(x, c[0]), c[n - 1])
    i = np.searchsorted(c, x, side="right") - 1
    if i >= n - 1:
        i = n - 2
    if i < 0:
        i = 0
    f = (x - c[i]) / (c[i + 1] - c[i])
    return i, f


@njit(COMP_SIG, cache=True)
def lfffc_kernel(p, s, inp, tr):
    """Network output at ``v_ref``, then the learning update from ``u_fb``."""
    n = int(p[P_N])
    c = p[P_C:P_C + n]
    w = s[:n]
    i, f = bspline2(c, inp[IN_VREF])
    u = (1.0 - f) * w[i] + f * w[i + 1]
    gamma = p[P_GAMMA]
    ufb = feedback_part(inp, u)
    if p[P_ONLINE] != 0.0:
        d0 = gamma * (1.0 - f) * ufb
        d1 = gamma * f * ufb
        # keep sum w^2 (state slot 3n+2) current without a pass over the weights
        s[3 * n + 2] += (2.0 * w[i] + d0) * d0 + (2.0 * w[i + 1] + d1) * d1
        w[i] += d0
        w[i + 1] += d1
    else:
        num = s[n:2 * n]
        den = s[2 * n:3 * n]
        num[i] += (1.0 - f) * ufb
        num[i + 1] += f * ufb
        den[i] += 1.0 - f
        den[i + 1] += f
        s[3 * n] += 1.0
        if s[3 * n] >= p[P_PERIOD]:
            acc = 0.0
            for j in range(n):
                if den[j] > 0.0:
                    w[j] += gamma * num[j] / den[j]
                num[j] = 0.0
                den[j] = 0.0
                acc += w[j] * w[j]
            s[3 * n + 2] = acc
            s[3 * n] = 0.0
            s[3 * n + 1] += 1.0
    tr[0] = np.sqrt(max(s[3 * n + 2], 0.0) / n)
    tr[1] = s[3 * n + 1]
    tr[2] = u
    return u


class LfffcCompensator(Compensator):
    """The LFFFC in its ``standard`` form (501 splines on [-30, 30], rate 0.1)."""

    name = "lfffc"
    family = "learning"
    doc = "learning feed-forward (B-spline network on v_ref), standard: 501 splines, 0.1"
    distribution = "standard"
    params = (
        Param("learning_rate", float, 0.1, "", "gamma", low=0.0),
        Param("learning", str, "offline", "", "offline (per period, normalised) or online",
              choices=("offline", "online")),
        Param("period", float, 0.0, "s", "learning period (0 = the reference's period)",
              low=0.0),
        Param("v_min", float, -30.0, "rad/s", "network input range, lower end"),
        Param("v_max", float, 30.0, "rad/s", "network input range, upper end"),
        Param("splines", int, 501, "", "number of splines (standard distribution)", low=2,
              high=100000),
    )
    trace = (("w_rms", "V"), ("periods_learned", "1"), ("u_net", "V"))
    kernel = staticmethod(lfffc_kernel)

    def __init__(self, values, plant, dt, period=None):
        super().__init__(values, plant, dt, period)
        self._weights = None

    def centres(self):
        v = self.values
        if v["v_max"] <= v["v_min"]:
            raise UsageError("compensator.v_max must be above compensator.v_min")
        if self.distribution == "standard":
            return centres("standard", v["splines"], v["v_min"], v["v_max"])
        return centres("two-distribution", lo=v["v_min"], hi=v["v_max"], n_mid=v["mid_splines"],
                       mid=v["mid_range"], n_side=v["side_splines"])

    def pack(self):
        v = self.values
        c = self.centres()
        n = len(c)
        period = v["period"] or self.period
        if v["learning"] == "offline" and not period:
            raise UsageError("compensator lfffc: offline learning needs a periodic reference "
                             "or compensator.period")
        p = np.zeros(P_C + n)
        p[P_GAMMA], p[P_ONLINE], p[P_N] = v["learning_rate"], float(v["learning"] == "online"), n
        p[P_PERIOD] = max(1.0, round((period or 0.0) / self.dt))
        p[P_DT] = self.dt
        p[P_C:] = c
        s = np.zeros(3 * n + 3)
        if self._weights is not None:
            if len(self._weights) != n:
                raise UsageError(f"saved weights have {len(self._weights)} splines, the network "
                                 f"has {n}")
            s[:n] = self._weights
            s[3 * n + 2] = float(np.sum(self._weights ** 2))
        return p, s

    def final_state(self, s):
        n = len(self.centres())
        return {"weights": s[:n].copy(), "centres": self.centres(),
                "periods_learned": s[3 * n + 1:3 * n + 2].copy()}

    def load_state(self, state):
        if "weights" not in state:
            raise UsageError("the log holds no B-spline weights (/compensator/state/weights)")
        if "centres" in state and not np.array_equal(np.asarray(state["centres"]),
                                                     self.centres()):
            raise UsageError("the saved weights belong to a network with other spline centres")
        self._weights = np.asarray(state["weights"], dtype=float)


class LfffcTwoCompensator(LfffcCompensator):
    """The LFFFC ``two-distribution`` form: 51 splines on [-2.5, 2.5], 10 per side region."""

    name = "lfffc2"
    doc = "learning feed-forward, two-distribution: 51 splines on [-2.5, 2.5] + 10 per side, 0.08"
    distribution = "two-distribution"
    params = (
        Param("learning_rate", float, 0.08, "", "gamma", low=0.0),
        *(p for p in LfffcCompensator.params if p.name not in ("learning_rate", "splines")),
        Param("mid_range", float, 2.5, "rad/s", "half-width of the dense middle region",
              low=0.0, strict_low=True),
        Param("mid_splines", int, 51, "", "splines in the middle region", low=2, high=100000),
        Param("side_splines", int, 10, "", "splines in each side region", low=1, high=100000),
    )
