"""Shared pieces of the compensator kernels: parameter keys and numerics.

Normalisation (spec compensators.md): the observers are derived for unit
inertia, ``dv/dt = -f + w``; at the motor shaft ``dv/dt = b (u - F/Km)`` with
``b = Km / J`` (rad/s^2 per V), so every update law below carries ``b``
explicitly and a gain means the same on every plant.
"""

from __future__ import annotations

import math

import numba as nb

from fcls_cli.schema import Param

MODE = Param("mode", str, "feedforward", "",
             "evaluate the friction model at v_ref (feedforward) or v_m (feedback)",
             choices=("feedforward", "feedback"))

NOMINAL = tuple(
    Param(name, float, None, units, f"nominal {name} of the compensator's model "
          "(default: the run's plant)", low=0.0, strict_low=name in ("vs", "sigma0"),
          optional=True)
    for name, units in (("Fc", "N m"), ("Fs", "N m"), ("vs", "rad/s"), ("sigma0", "N m/rad"),
                        ("sigma1", "N m s/rad"), ("sigma2", "N m s/rad"))
)


def nominal_plant(values, plant):
    """The plant dict with the compensator's nominal values substituted.

    Per-direction plant values are used only where the compensator does not
    override the symmetric one.
    """
    out = dict(plant)
    for p in NOMINAL:
        v = values.get(p.name)
        if v is not None:
            out[p.name] = v
            for side in ("pos", "neg"):
                if f"{p.name}_{side}" in out:
                    out[f"{p.name}_{side}"] = None
    return out


@nb.njit(cache=True)
def sgn(x):
    """Sign with ``sgn(0) = 0``."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@nb.njit(cache=True)
def relay(x, gain):
    """``tanh(gain x)``, or ``sgn(x)`` for ``gain <= 0`` (thesis §3.2 adjustment 1)."""
    if gain > 0.0:
        return math.tanh(gain * x)
    return sgn(x)


@nb.njit(cache=True)
def fp_increment(k, mu, b, v, vprev, ufb, dt, v_eps):
    """One sample of the Friedland-Park observer ``a_hat = z - k |v|^mu`` (thesis eq. 3.16-3.17).

    ``dz/dt = k mu |v|^(mu-1) b u_fb sgn(v)`` integrated over ``dt`` (forward
    Euler at the loop rate; the singular ``|v|^(mu-1)`` is evaluated at
    ``max(|v|, v_eps)``), minus the change of ``k |v|^mu`` since the previous
    sample. Returns the change of ``a_hat``.
    """
    av = max(abs(v), v_eps)
    dz = k * mu * av ** (mu - 1.0) * b * ufb * sgn(v) * dt
    return dz - k * (abs(v) ** mu - abs(vprev) ** mu)
