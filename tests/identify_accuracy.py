"""Print the identification accuracy quoted in the README (``python -m tests.identify_accuracy``).

Seeded: the fcls2001 experiments with ideal and rig-like sensors (as in
``tests/test_identify.py``), the shipped sample data, and the 20 wide random draws.
"""

import glob
import tempfile
import time
from pathlib import Path

from fcls_cli.identify.pipeline import identify
from fcls_cli.log import read_log
from tests.test_identify import TRUE, experiment_logs, random_plant_outcomes

KEYS = ("J", "Fc", "sigma2", "Fs", "vs", "sigma0")


def row(label, result, true):
    p = result.plant()
    cells = [f"{100 * (p[k] / true[k] - 1):+.2f} %" if k in p else "not identified"
             for k in KEYS]
    print(f"{label}: " + ", ".join(f"{k} {c}" for k, c in zip(KEYS, cells, strict=True)))


def main():
    with tempfile.TemporaryDirectory() as d:
        row("fcls2001 ideal", identify(experiment_logs(Path(d))), TRUE)
    with tempfile.TemporaryDirectory() as d:
        paths = experiment_logs(Path(d), "sensors.encoder_resolution=1.32e-5",
                                "sensors.tacho_noise=0.05", seed=7)
        row("fcls2001 rig-like", identify(paths), TRUE)
        row("fcls2001 rig-like, --assume vs=true", identify(paths, assume={"vs": TRUE["vs"]}),
            TRUE)
    paths = sorted(glob.glob("sample_data/ident_*.h5"))
    identify(paths)  # warm
    t0 = time.perf_counter()
    r = identify(paths)
    row(f"sample data (warm {time.perf_counter() - t0:.2f} s)", r,
        read_log(paths[0]).config["plant"])
    good, outcomes = random_plant_outcomes()
    reported = sum(o["vs"] is None for o in outcomes)
    print(f"random draws: {good} of {len(outcomes)} within every bound; vs reported as not "
          f"identified in {reported}")
    for i, o in enumerate(outcomes):
        print(f"  draw {i}: " + ", ".join(
            f"{k} {'NI' if v is None else f'{100 * v:+.1f} %'}" for k, v in o.items()
            if k != "caveats") + (f"; caveats: {', '.join(o['caveats'])}" if o["caveats"] else ""))


if __name__ == "__main__":
    main()
