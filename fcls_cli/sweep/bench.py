"""Sweep throughput: points per minute on local workers, and Dask's rate relative to it.

``python -m fcls_cli.sweep.bench [--points N] [--duration S] [--workers W]`` runs one
study of N points (20-s thesis runs by default: coulomb over a tanh-gain range, so
about one point in N/10 is a PI-only baseline) into temporary directories twice: on W
local worker processes and on a Dask LocalCluster of W single-threaded worker
processes (``--scheduler local:W``). Each executor is started once (its start time is
printed apart) and gets a warm-up sweep (the workers load the compiled kernels), then
``--repeat`` timed sweeps on the same workers (the best counts: the machine may be
shared). It prints both rates, their ratio and whether the
two tables are identical.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fcls_cli.sweep.executors import make_executor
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


def timed(spec, study, ex):
    t0 = time.perf_counter()
    out = run_sweep(spec, study, quiet=True, executor=ex)
    return out.total, time.perf_counter() - t0


def measure(ex, spec, warm, tmp, name, repeat):
    """``(points, best seconds)`` of ``repeat`` timed sweeps on ``ex``, after a warm-up."""
    try:
        timed(warm, tmp / f"warm-{name}", ex)
        runs = [timed(spec, tmp / f"{name}{k}", ex) for k in range(repeat)]
        return runs[0][0], min(t for _, t in runs)
    finally:
        ex.close()


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m fcls_cli.sweep.bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2, help="timed sweeps per executor (best)")
    a = ap.parse_args(argv)
    spec = study_spec(a.points, a.duration)
    warm = study_spec(min(a.points, 20), a.duration)
    with tempfile.TemporaryDirectory(prefix="fcls-sweep-bench-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        ex = make_executor(a.workers)
        t_start_local = time.perf_counter() - t0
        n, t_local = measure(ex, spec, warm, tmp, "local", a.repeat)
        t0 = time.perf_counter()
        ex = make_executor(scheduler=f"local:{a.workers}")
        t_start_dask = time.perf_counter() - t0
        _, t_dask = measure(ex, spec, warm, tmp, "dask", a.repeat)
        same = (tmp / "local0" / "results.csv").read_bytes() == \
            (tmp / "dask0" / "results.csv").read_bytes()
    local, dask = n / t_local * 60.0, n / t_dask * 60.0
    print(f"sweep of {n} points of {a.duration:g} s ({a.workers} workers; started and warmed "
          f"up first; best of {a.repeat})")
    print(f"  local processes:   {local:6.0f} points/min ({t_local:.1f} s; start "
          f"{t_start_local:.1f} s)")
    print(f"  Dask LocalCluster: {dask:6.0f} points/min ({t_dask:.1f} s; start "
          f"{t_start_dask:.1f} s), {dask / local:.2f} x the local pool's rate")
    print(f"  tables identical: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
