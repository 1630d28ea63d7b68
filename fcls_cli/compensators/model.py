"""``fixed``: a static Stribeck model with given (identified) parameters, not adaptive.

``u_comp = F_ss(v_src) / Km``, ``F_ss(v) = g(v) sgn(v) + sigma2 v``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fcls_cli.compensators.base import COMP_SIG, IN_VM, IN_VREF, Compensator
from fcls_cli.compensators.common import MODE, NOMINAL, nominal_plant
from fcls_cli.model import friction
from fcls_cli.model.friction import N_PLANT, direction_params, stribeck_g

# p = [plant vector (friction.P_*)..., mode]
F_MODE = N_PLANT


@njit(COMP_SIG, cache=True)
def fixed_kernel(p, s, inp, tr):
    """Stribeck feed-forward ``F_ss(v_src) / Km``."""
    v = inp[IN_VREF] if p[F_MODE] == 0.0 else inp[IN_VM]
    if v == 0.0:
        return 0.0
    fc, fs, vs, s2 = direction_params(p, v, 1.0)
    g = stribeck_g(abs(v), fc, fs, vs)
    return ((g if v > 0.0 else -g) + s2 * v) / p[friction.P_KM]


class FixedCompensator(Compensator):
    """Static Stribeck model with given parameters (the obvious non-adaptive baseline)."""

    name = "fixed"
    family = "model"
    doc = "static Stribeck model F_ss(v_src)/Km with given (identified) parameters"
    params = (MODE, *NOMINAL)
    kernel = staticmethod(fixed_kernel)

    def pack(self):
        p = np.append(friction.pack({**nominal_plant(self.values, self.plant),
                                     "model": "stribeck"}),
                      0.0 if self.values["mode"] == "feedforward" else 1.0)
        return p, np.zeros(1)
