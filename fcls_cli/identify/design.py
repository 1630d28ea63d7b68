"""Identification experiments sized to a rough guess of the plant.

The defaults of the four experiments suit the FCLS (fcls2001); another stick needs
torques, speeds and a loop gain of its own scale. :func:`design` returns, for each
experiment, the ``--set`` keys and duration that follow from a guess of J, Fc, Fs,
vs and sigma2 (a data sheet, or a first identification) and of the tacho's noise, and
the ``identify`` option ``v_min`` that goes with them.
"""

from __future__ import annotations

import math

NOISE_TORQUE_FRACTION = 0.075  # step 3 with a noisy tacho: K Km sigma_v <= this (Fs - Fc)


def noisy_tacho_gain(Fc, Fs, Km, tacho_noise):
    """The largest ``cosine_position`` gain K for a tacho with noise ``tacho_noise`` (rad/s).

    The torque noise fed back, ``K Km sigma_v``, is at most NOISE_TORQUE_FRACTION of
    ``Fs - Fc``: the stick then sticks and slips cleanly for step 3's slips (on the FCLS
    with the rig's tacho, 0.05 rad/s, K = 0.0049, the rig's own 0.005; the README has
    what was measured).
    """
    return NOISE_TORQUE_FRACTION * (Fs - Fc) / (Km * tacho_noise)


def design(J, Fc, Fs, vs, sigma2, sigma0=None, Km=0.16, dt=1e-3, tacho_noise=0.0):
    """``{experiment: (sets, duration)}`` and the step-1 ``v_min`` for a plant guess.

    ``tacho_noise`` (rad/s, standard deviation) lowers the gain of ``cosine_position``
    so that the noise fed back stays well below the friction's breakaway step.
    """
    v_hi = min(30.0, max(2.0, 100.0 * vs))  # gross sliding: well above the Stribeck region
    # near the mechanical pole sigma2/J inertia and viscous friction weigh alike
    f = min(2.0, max(0.2, 3.0 * sigma2 / (2.0 * math.pi * J)))
    w = 2.0 * math.pi * f
    dT = v_hi * math.hypot(sigma2, J * w)  # torque above friction for that speed
    u_max = min(4.0, (Fs + dT) / Km)
    u_first, u_step = 0.8 * Fs / Km, 0.05 * Fs / Km  # peaks 0.8..1.15 Fs: no runaway
    K = J / (Km * dt)  # half the largest velocity gain stable at the sample rate
    if tacho_noise > 0.0 and Fs > Fc:
        K = min(K, noisy_tacho_gain(Fc, Fs, Km, tacho_noise))
    # slow bristles (Fs / (sigma0 vs), the creep's time scale) break away below Fs under a
    # quick ramp; a ramp several times slower than that breaks away near Fs
    rise = 0.3 if not sigma0 else min(5.0, max(0.3, 3.0 * Fs / (sigma0 * vs)))
    ramps = {"reference.u_first": u_first, "reference.u_step": u_step,
             "reference.rate": u_first / rise, "reference.ramps": 8}
    ramp_time = sum(0.3 + 2 * (u_first + i * u_step) / (u_first / rise) for i in range(8))
    exp_time = max(20.0, 8.0 / f)
    out = {
        "exp_torque": ({"reference.u_start": 0.5 * u_max, "reference.u_max": u_max,
                        "reference.growth": math.log(2.0) / (exp_time / 2),
                        "reference.frequency": f}, exp_time),
        "torque_ramps": (ramps, ramp_time + 0.5),
        "cosine_position": ({"reference.x_amplitude": 10.0 * vs, "reference.omega": 0.5,
                             "controller.K": K, "controller.tau_I": 0.02,
                             "controller.anti_windup": 2.0 * Fs / Km}, 25.0),
        "presliding": ({"reference.u_amplitude": 0.3 * Fs / Km, "reference.frequency": 0.5},
                       10.0),
    }
    sets = {name: ([f"{k}={v!r}" for k, v in s.items()], d) for name, (s, d) in out.items()}
    return sets, min(0.5, 60.0 * vs)
