"""Sweep throughput: points per minute on local workers, and Dask's rate relative to it.

``python -m fcls_cli.sweep.bench [--points N] [--duration S] [--workers W]`` runs one
study of N points (20-s thesis runs by default: coulomb over a tanh-gain range, so
about one point in N/10 is a PI-only baseline) into temporary directories twice: on W
local worker processes and on a Dask LocalCluster of W single-threaded worker
processes (``--scheduler local:W``). Each executor gets a warm-up sweep first (worker
start and the compiled kernels' cache load are not counted), then the timed sweep. It
prints both rates, their ratio and whether the two tables are identical.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fcls_cli.sweep.run import run_sweep
from fcls_cli.sweep.spec import load_spec


def study_spec(points, duration):
    """A spec of about ``points`` points: coulomb over ``points - points // 10`` tanh gains
    on ``points // 10`` controller gains (one PI-only baseline each)."""
    groups = max(1, points // 10)
    per = max(1, points // groups - 1)
    return load_spec(None, ranges=[f"compensator.tanh_gain=1:1000:{per}:log",
                                   f"controller.K=0.1:0.2:{groups}"],
                     compensators=["coulomb"], base_sets=[f"run.duration={duration!r}"])


def timed(spec, study, **executor):
    t0 = time.perf_counter()
    out = run_sweep(spec, study, quiet=True, **executor)
    return out.total, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m fcls_cli.sweep.bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    spec = study_spec(a.points, a.duration)
    warm = study_spec(min(a.points, 20), a.duration)
    with tempfile.TemporaryDirectory(prefix="fcls-sweep-bench-") as tmp:
        tmp = Path(tmp)
        timed(warm, tmp / "warm-local", workers=a.workers)
        n, t_local = timed(spec, tmp / "local", workers=a.workers)
        timed(warm, tmp / "warm-dask", scheduler=f"local:{a.workers}")
        _, t_dask = timed(spec, tmp / "dask", scheduler=f"local:{a.workers}")
        same = (tmp / "local" / "results.csv").read_bytes() == \
            (tmp / "dask" / "results.csv").read_bytes()
    local, dask = n / t_local * 60.0, n / t_dask * 60.0
    print(f"sweep of {n} points of {a.duration:g} s ({a.workers} workers)")
    print(f"  local processes: {local:8.0f} points/min ({t_local:.1f} s)")
    print(f"  Dask LocalCluster: {dask:6.0f} points/min ({t_dask:.1f} s), "
          f"{dask / local:.2f} x the local pool's rate")
    print(f"  tables identical: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
