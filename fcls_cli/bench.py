"""``make bench``: speed and memory, as ratios against references run in the same process.

Measures (issue targets in brackets):

1. the default 20-s scenario against the Radau reference of the same closed
   loop [>= 100x faster] and against real time [>= 200x], with its accuracy;
2. a batch of 1,000 runs with perturbed plant parameters [< 60 s, < 2 GB];
3. each compensator's cost relative to the PI-only run [<= 1.5x];
4. identify on the sample data [< 10 s] and on 40 rig-like logs of 3-12 s [< 60 s].

Usage: ``python -m fcls_cli.bench [--runs N] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np

from fcls_cli.batch import perturbed_configs, run_batch
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import ConfigBuilder
from fcls_cli.loop import simulate
from fcls_cli.metrics import reversal_metrics
from fcls_cli.model.reference import closed_loop_radau


def _best(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _maxrss_mb(who):
    return resource.getrusage(who).ru_maxrss / 1024.0


def bench_single():
    """Default scenario: fast loop vs Radau and vs real time."""
    cfg = ConfigBuilder().build()
    simulate(cfg)  # warm (load the compiled kernels)
    t_fast = _best(lambda: simulate(cfg), 7)
    fast = simulate(cfg).signals
    t0 = time.perf_counter()
    ref = closed_loop_radau(cfg, fast["v_ref"], rtol=1e-10)
    t_ref = time.perf_counter() - t0
    bumps = [r.bump for r in reversal_metrics(fast["t"], fast["v_ref"], ref["v"])]
    bumps_fast = [r.bump for r in reversal_metrics(fast["t"], fast["v_ref"], fast["v_m"])]
    bump = float(np.median(bumps))
    worst = float(np.max(np.abs(fast["v_m"] - ref["v"])))
    return {
        "fast_s": t_fast, "radau_s": t_ref, "speedup_vs_radau": t_ref / t_fast,
        "realtime_factor": cfg["run"]["duration"] / t_fast,
        "worst_error_over_bump": worst / bump,
        "median_bump_rel_error": abs(float(np.median(bumps_fast)) - bump) / bump,
    }


def bench_batch(runs, workers):
    """Monte Carlo batch of perturbed plants."""
    cfg = ConfigBuilder().build()
    cfgs = perturbed_configs(cfg, runs, rel_std=0.1, seed=1)
    t0 = time.perf_counter()
    out = run_batch(cfgs, workers=workers)
    elapsed = time.perf_counter() - t0
    bumps = [o.median_bump for o in out if o.median_bump is not None]
    return {"runs": runs, "workers": workers, "elapsed_s": elapsed,
            "per_run_ms": 1000 * elapsed / runs,
            "peak_rss_main_mb": _maxrss_mb(resource.RUSAGE_SELF),
            "peak_rss_worker_mb": _maxrss_mb(resource.RUSAGE_CHILDREN),
            "median_bump_range": [float(min(bumps)), float(max(bumps))] if bumps else None}


def bench_compensators():
    """Cost of each compensator relative to the PI loop alone, default scenario."""
    base_cfg = ConfigBuilder().build()
    simulate(base_cfg)
    t_none = _best(lambda: simulate(base_cfg), 7)
    rows = {}
    for name in COMPENSATORS:
        b = ConfigBuilder()
        b.compensator(name)
        cfg = b.build()
        simulate(cfg)
        rows[name] = _best(lambda cfg=cfg: simulate(cfg), 5) / t_none
    return {"none_s": t_none, "ratio_to_none": rows}


def bench_pipeline():
    """identify on the sample data, and report on its replays (the `make demo` job)."""
    import glob
    import tempfile
    from pathlib import Path

    from fcls_cli.identify.pipeline import identify
    from fcls_cli.identify.run import run_identify
    from fcls_cli.replay import compensate
    from fcls_cli.report import make_report

    logs = sorted(glob.glob("sample_data/ident_*.h5"))
    if not logs:
        return None
    identify([Path(p) for p in logs])  # warm the compiled kernels
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_identify(logs, f"{tmp}/p.toml")
        t_id = time.perf_counter() - t0
        compensate("sample_data/rig_turnaround.h5", f"{tmp}/replay", params_file=f"{tmp}/p.toml")
        t0 = time.perf_counter()
        make_report([f"{tmp}/replay"], f"{tmp}/r.html")
        t_rep = time.perf_counter() - t0
    return {"identify_s": t_id, "report_s": t_rep}


RIG_SENSORS = {"encoder_resolution": 1.32e-5, "tacho_noise": 0.05}
MANY_LOGS, MANY_SPAN = 40, (3.0, 12.0)  # identify target: 40 rig logs of 3-12 s in < 60 s


def rig_logs(directory, n=MANY_LOGS, span=MANY_SPAN):
    """``n`` rig-like logs (the four experiments in turn, durations spread over ``span``).

    Simulated, then written as a rig's import would be (``source = "rig"``, only Km and
    the sensors stated), so identification takes the path of a lab's logs: sensors and
    experiments from the signals, open-loop slips and fits with the logged torque.
    """
    from dataclasses import replace

    from fcls_cli import config as cfgmod
    from fcls_cli.identify.pipeline import EXPERIMENTS

    paths = []
    for i in range(n):
        name = EXPERIMENTS[i % len(EXPERIMENTS)]
        b = ConfigBuilder()
        b.set(f"reference.name={name}")
        for k, v in RIG_SENSORS.items():
            b.set(f"sensors.{k}={v}")
        if name == "cosine_position":
            b.set("controller.K=0.005")  # the rig's own gain (see README, step 3)
        b.set(f"run.duration={span[0] + (span[1] - span[0]) * i / max(n - 1, 1):.3f}")
        b.seed(i)
        cfg = b.build()
        log = simulate(cfg)
        rig_cfg = {"plant": {"Km": cfg["plant"]["Km"]}, "sensors": dict(RIG_SENSORS)}
        log = replace(log, attrs={**log.attrs, "source": "rig",
                                  "config": cfgmod.to_json(rig_cfg)}, config=rig_cfg)
        path = f"{directory}/rig_{i:02d}.h5"
        log.to_hdf5(path)
        paths.append(path)
    return paths


def bench_identify_many():
    """identify on 40 rig-like logs of 3-12 s (issue #11's speed target)."""
    import tempfile

    from fcls_cli.identify.run import run_identify

    with tempfile.TemporaryDirectory() as tmp:
        logs = rig_logs(tmp)
        run_identify(logs[:4], f"{tmp}/warm.toml")  # warm the compiled kernels
        t0 = time.perf_counter()
        result = run_identify(logs, f"{tmp}/p.toml")
        elapsed = time.perf_counter() - t0
    return {"logs": len(logs), "identify_s": elapsed,
            "identified": sorted(result.plant()), "not_identified": sorted(result.not_identified)}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="fcls-bench", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs in the batch benchmark")
    ap.add_argument("--workers", type=int, default=2, help="processes for the batch")
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args(argv)
    res = {"single": bench_single()}
    s = res["single"]
    print(f"default 20-s scenario: {s['fast_s'] * 1000:.1f} ms; Radau reference "
          f"{s['radau_s']:.1f} s -> {s['speedup_vs_radau']:.0f}x faster than Radau "
          f"(target >= 100x), {s['realtime_factor']:.0f}x real time (target >= 200x); "
          f"worst |v_m - v_Radau| = {100 * s['worst_error_over_bump']:.2f} % of the bump "
          f"(<= 1 %), median bump off by {100 * s['median_bump_rel_error']:.3f} % (<= 0.5 %)")
    res["compensators"] = bench_compensators()
    c = res["compensators"]
    print(f"compensator cost, ratio to PI alone ({c['none_s'] * 1000:.1f} ms; target <= 1.5):")
    for name, ratio in c["ratio_to_none"].items():
        print(f"  {name:<12} {ratio:.2f}")
    res["batch"] = bench_batch(args.runs, args.workers)
    b = res["batch"]
    print(f"batch: {b['runs']} perturbed runs on {b['workers']} processes in "
          f"{b['elapsed_s']:.1f} s (target < 60 s), {b['per_run_ms']:.1f} ms per run; peak RSS "
          f"main {b['peak_rss_main_mb']:.0f} MB, largest worker {b['peak_rss_worker_mb']:.0f} MB "
          f"(target < 2048 MB)")
    res["pipeline"] = bench_pipeline()
    if res["pipeline"]:
        p = res["pipeline"]
        print(f"identify on sample_data/ident_*.h5: {p['identify_s']:.1f} s (target < 10 s); "
              f"report on the demo replays: {p['report_s']:.1f} s (target < 15 s)")
    res["identify_many"] = m = bench_identify_many()
    print(f"identify on {m['logs']} rig-like logs of {MANY_SPAN[0]:g}-{MANY_SPAN[1]:g} s: "
          f"{m['identify_s']:.1f} s (target < 60 s); not identified: "
          f"{', '.join(m['not_identified']) or 'none'}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
