"""The adaptive sub-step's exponential Rosenbrock step is second order in the Stribeck region.

A planted fault (the derivative of g(v) without its factor 2: a wrong Jacobian) passed
the whole fast suite, because step doubling hid it behind more sub-steps. One step is
checked here against scipy's Radau at a tight tolerance on the LuGre equations written
in the test: the error of the velocity increment, relative to the increment, falls 4 x
per halving of the step for a second-order step (measured 3.37 and 3.70) and 2 x for a
first-order one (the planted fault: 2.22 and 2.16).
"""

import math

from scipy.integrate import solve_ivp

from fcls_cli.model import friction
from fcls_cli.model.plant import _lugre_rosenbrock

J, S0, S1, S2, FC, FS, VS = 9.5e-6, 120.0, 0.0674, 1e-4, 2.3e-3, 2.9e-3, 0.011


def _rhs(torque):
    def f(t, y):  # thesis eq. 2.x: dz = v - sigma0 |v| z / g(v); J dv = T - F
        v, z = y
        g = FC + (FS - FC) * math.exp(-((v / VS) ** 2))
        dz = v - S0 * abs(v) * z / g
        return [(torque - S0 * z - S1 * dz - S2 * v) / J, dz]
    return f


def test_rosenbrock_step_is_second_order_near_vs():
    p = friction.pack({"model": "lugre", "integrator": "exact", "J": J, "Km": 1.0,
                       "sigma0": S0, "sigma1": S1, "sigma2": S2, "Fc": FC, "Fs": FS,
                       "vs": VS, "substeps": 20})
    v0 = VS  # the Stribeck region, where d g / d|v| matters
    g0 = FC + (FS - FC) * math.exp(-1.0)
    z0, torque = 0.7 * g0 / S0, 1.2 * g0
    errs = []
    for h in (4e-5, 2e-5, 1e-5):
        ref = solve_ivp(_rhs(torque), (0.0, h), [v0, z0], method="Radau", rtol=1e-12,
                        atol=[1e-14, 1e-16]).y[:, -1]
        _x, v1, _z, ok = _lugre_rosenbrock(p, 0.0, v0, z0, torque, h, 1.0)
        assert ok
        errs.append(abs(v1 - ref[0]) / abs(ref[0] - v0))
    for a, b in zip(errs, errs[1:], strict=False):
        assert a / b > 3.0, errs  # second order: about 4 (measured 3.37, 3.70)
