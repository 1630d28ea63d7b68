"""Which identification experiment a log holds, from its signals alone.

Used when neither ``--experiment`` nor the log's config says. The features are
dimensionless or in the log's own scale, so any controller and profile qualifies:

- ``presliding``: the stick never slides: the encoder velocity stays below
  ``PRESLIDING_V`` and the position spans less than ``PRESLIDING_SPAN``;
- ``exp_torque`` (gross sliding): at least ``GROSS_FRACTION`` of the samples move
  faster than ``GROSS_V`` and both directions reach it;
- ``torque_ramps`` (breakaway): the torque comes in separate ramps, each starting
  from a stuck stick, with the torque off (``|u|`` below 1 % of its peak) for at least
  ``OFF_S`` between them (a closed loop's torque crosses zero, it does not rest there);
- ``cosine_position`` (low velocity): everything else that moves, slowly.
"""

from __future__ import annotations

import numpy as np

from fcls_cli.identify.steps import ramp_segments

PRESLIDING_V = 0.02  # rad/s
PRESLIDING_SPAN = 2e-3  # rad
GROSS_V = 1.0  # rad/s
GROSS_FRACTION = 0.25
RAMPS_MIN = 3
OFF_S = 0.05  # s


def recognise(u, v, x_m, dt=1e-3, resolution=0.0):
    """``(experiment, reason)`` for one run from its torque, velocity and position.

    Judged on the encoder where the velocity estimate may be noisy: a stuck stick is one
    whose encoder reading stays within two counts over ``OFF_S``.
    """
    av = np.abs(v)
    x = np.asarray(x_m, float)
    span = float(np.ptp(x))
    vmax = float(np.quantile(av, 0.995))
    w = max(2, int(round(OFF_S / dt)))
    band = 2.0 * resolution + 1e-9
    segs = ramp_segments(u)
    if len(segs) >= RAMPS_MIN:
        gaps = [b[0] - a[1] for a, b in zip(segs[:-1], segs[1:], strict=True)]
        off = sum(g * dt >= OFF_S for g in gaps)
        quiet = [s for s in segs if s[0] >= w and np.ptp(x[s[0] - w:s[0] + 1]) <= band]
        if len(quiet) >= RAMPS_MIN and off >= RAMPS_MIN - 1:
            return "torque_ramps", (f"{len(segs)} separate torque ramps, {len(quiet)} "
                                    "starting from rest, the torque off between")
    # encoder speed over OFF_S windows: no tacho noise in it
    enc_v = np.abs(x[w:] - x[:-w]) / (w * dt) if len(x) > w else np.zeros(1)
    if span < PRESLIDING_SPAN and float(np.quantile(enc_v, 0.995)) < PRESLIDING_V:
        return "presliding", (f"the stick never slides (encoder speed below "
                              f"{PRESLIDING_V:g} rad/s, span {span:.3g} rad)")
    fast = av > GROSS_V
    frac = float(np.mean(fast))
    both = np.any(v > GROSS_V) and np.any(v < -GROSS_V)
    if frac >= GROSS_FRACTION and both:
        return "exp_torque", (f"gross sliding: {frac:.0%} of the samples above {GROSS_V:g} "
                              "rad/s, both directions")
    return "cosine_position", (f"slow motion (|v| up to {vmax:.2g} rad/s, "
                               f"{frac:.0%} above {GROSS_V:g} rad/s): low-velocity tracking")
