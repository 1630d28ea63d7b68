"""``make sample-data``: the logs shipped in ``sample_data/``, from fixed seeds.

A plant that is not a preset ("lab"), the four identification experiments with a
fine encoder and a quiet tacho (as an identification set-up would have), and a
rig-like turnaround run of the PI loop: rig encoder, tacho noise, Coulomb friction
10 % higher for v < 0, friction drifting up 20 % over the run.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from fcls_cli.config import ConfigBuilder
from fcls_cli.loop import simulate

J, FC, FS, VS, S0, S2 = 9.5e-6, 2.3e-3, 2.9e-3, 1.1e-2, 120.0, 1.0e-4
LAB = {"J": J, "Fc": FC, "Fs": FS, "vs": VS, "sigma0": S0, "sigma2": S2,
       "sigma1": 2.0 * math.sqrt(S0 * J) - S2}
IDENT_SENSORS = ("sensors.encoder_resolution=1e-7", "sensors.tacho_noise=0.002")
RIG_SENSORS = ("sensors.encoder_resolution=1.32e-5", "sensors.tacho_noise=0.05")

RUNS = {
    "ident_exp_torque.h5": ("exp_torque", 20.0, IDENT_SENSORS, 11),
    "ident_torque_ramps.h5": ("torque_ramps", 12.0, IDENT_SENSORS, 12),
    "ident_cosine_position.h5": ("cosine_position", 25.0, IDENT_SENSORS, 13),
    "ident_presliding.h5": ("presliding", 10.0, IDENT_SENSORS, 14),
    "rig_turnaround.h5": ("turnaround", 60.0, RIG_SENSORS + (
        f"plant.Fc_neg={1.1 * FC}", f"plant.Fs_neg={1.1 * FS}", "disturbances.drift=ramp",
        "disturbances.drift_amount=0.2"), 15),
}


def make(out_dir):
    """Write every sample log into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(exist_ok=True)
    for name, (ref, duration, sets, seed) in RUNS.items():
        b = ConfigBuilder()
        for k, v in LAB.items():
            b.set(f"plant.{k}={v!r}")
        for s in sets:
            b.set(s)
        b.reference(ref)
        b.set(f"run.duration={duration}")
        b.seed(seed)
        title = f"sample data: {ref} on the 'lab' plant (not a preset), seed {seed}"
        simulate(b.build(), title=title).to_hdf5(out_dir / name,
                                                  created_utc="2026-01-01T00:00:00+00:00")
        print(out_dir / name)


if __name__ == "__main__":
    make(sys.argv[1] if len(sys.argv) > 1 else "sample_data")
