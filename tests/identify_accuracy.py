"""Print the identification accuracy quoted in the README (``python -m tests.identify_accuracy``).

Seeded: the fcls2001 experiments with ideal and rig-like sensors (as in
``tests/test_identify.py``), the shipped sample data, and the 20 wide random draws.
"""

import argparse
import glob
import tempfile
import time
from pathlib import Path

from fcls_cli.identify.pipeline import identify
from fcls_cli.log import read_log
from tests.test_identify import (
    RIG_GAIN,
    RIG_SENSORS,
    TRUE,
    experiment_logs,
    random_plant_outcomes,
)

KEYS = ("J", "Fc", "sigma2", "Fs", "vs", "sigma0")


def row(label, result, true):
    p = result.plant()
    cells = [f"{100 * (p[k] / true[k] - 1):+.2f} %" if k in p else "not identified"
             for k in KEYS]
    print(f"{label}: " + ", ".join(f"{k} {c}" for k, c in zip(KEYS, cells, strict=True)))


def warm_identify(paths):
    """(result, seconds) of identifying ``paths`` once the kernels are compiled."""
    identify(paths)  # warm
    t0 = time.perf_counter()
    r = identify(paths)
    return r, time.perf_counter() - t0


def rig_seeds(seeds, gain):
    """vs on the rig-like logs over noise seeds, ``cosine_position`` at gain ``gain``."""
    found = []
    for seed in seeds:
        with tempfile.TemporaryDirectory() as d:
            r = identify(experiment_logs(Path(d), *RIG_SENSORS, seed=seed,
                                         per={"cosine_position": (f"controller.K={gain!r}",)}))
        p = r.plant()
        if "vs" in p:
            found.append(p["vs"] / TRUE["vs"] - 1)
            print(f"seed {seed}: vs {100 * found[-1]:+.1f} %, Fs "
                  f"{100 * (p['Fs'] / TRUE['Fs'] - 1):+.2f} %", flush=True)
        else:
            print(f"seed {seed}: vs not identified ({r.not_identified['vs']})", flush=True)
    if found:
        print(f"K = {gain:g}: vs identified for {len(found)} of {len(seeds)} seeds, "
              f"{100 * min(found):+.1f} % to {100 * max(found):+.1f} %")
    else:
        print(f"K = {gain:g}: vs identified for none of {len(seeds)} seeds")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig-seeds", type=int, metavar="N",
                    help="instead: vs on the rig-like logs for noise seeds 1..N")
    ap.add_argument("--gain", type=float, default=0.005,
                    help="cosine_position's PI gain K for --rig-seeds (default 0.005)")
    args = ap.parse_args()
    if args.rig_seeds:
        rig_seeds(range(1, args.rig_seeds + 1), args.gain)
        return
    with tempfile.TemporaryDirectory() as d:
        row("fcls2001 ideal", identify(experiment_logs(Path(d))), TRUE)
    with tempfile.TemporaryDirectory() as d:
        paths = experiment_logs(Path(d), *RIG_SENSORS, seed=7)
        row("fcls2001 rig-like", identify(paths), TRUE)
        row("fcls2001 rig-like, --assume vs=true", identify(paths, assume={"vs": TRUE["vs"]}),
            TRUE)
    with tempfile.TemporaryDirectory() as d:
        r, secs = warm_identify(experiment_logs(Path(d), *RIG_SENSORS, seed=7, per=RIG_GAIN))
        row(f"fcls2001 rig-like, cosine at the rig's K = 0.005 (warm {secs:.2f} s)", r, TRUE)
    paths = sorted(glob.glob("sample_data/ident_*.h5"))
    r, secs = warm_identify(paths)
    row(f"sample data (warm {secs:.2f} s)", r, read_log(paths[0]).config["plant"])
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
