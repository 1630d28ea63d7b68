"""One point of a study, simulated and reduced in the worker to a row of numbers.

A point's run is built exactly as ``fcls simulate`` builds it (``runner.build_config``
with the point's preset, reference, duration, params, seed, compensator and ``--set``
strings), so the row's ``command`` re-makes its log alone. The reduction reuses the
report's metrics (:mod:`fcls_cli.metrics`) and health checks (:mod:`fcls_cli.health`);
only a few numbers per point leave the worker (and, for a PI-only baseline, its
reversal bumps, for the factor's interval), so memory stays flat.
"""

from __future__ import annotations

import shlex

import numpy as np

from fcls_cli import runner
from fcls_cli.health import failures, run_health
from fcls_cli.loop import simulate
from fcls_cli.metrics import (
    DEFAULT_WARMUP,
    bootstrap_ratio_ci,
    evaluated_values,
    median_bump,
    reduction_factor,
)
from fcls_cli.references import REFERENCES

ROW_METRICS = ("median_bump", "signed_bump", "factor", "factor_lo", "factor_hi",
               "baseline_bump", "n_reversals", "stopped", "flagged", "health", "error")


def build(args):
    """The point's validated run configuration."""
    return runner.build_config(args["preset"], args["reference"], args["duration"],
                               args["sets"], None, args["params"], args["seed"],
                               args["compensator"])


def command(args, out="point.h5"):
    """The ``fcls simulate`` command that re-makes the point's log alone."""
    words = ["fcls", "simulate", "--preset", args["preset"]]
    if args["reference"]:
        words += ["--reference", args["reference"]]
    if args["duration"] is not None:
        words += ["--duration", repr(float(args["duration"]))]
    if args["params"]:
        words += ["--params", str(args["params"])]
    words += ["--seed", str(args["seed"])]
    if args["compensator"] != "none":
        words += ["--compensator", args["compensator"]]
    for s in args["sets"]:
        words += ["--set", s]
    return shlex.join([*words, "-o", out])


def _period(cfg):
    """The reference generator's period, s, or None (the health check's whole periods)."""
    gen = REFERENCES.get(cfg["reference"]["name"])
    if gen is None or gen.name == "log":
        return None
    return gen.build(cfg["reference"], np.array([0.0, 1.0 / cfg["run"]["sample_rate_hz"]])).period


def reduce_run(cfg, result, baseline=None):
    """The row's metrics of one simulated run (``baseline``: its PI-only run's
    ``{"median_bump", "bumps", "flagged", "health"}``; None for the baseline itself).

    A point whose baseline is flagged is flagged too (its health says why): its factor
    divides by a bump that is not a result, so it is never a candidate's.
    """
    rm = result.metrics()
    bump = median_bump(rm) if rm is not None else None
    bumps = evaluated_values(rm.to_dict()) if rm is not None else []
    signed = rm.summary.get("bump_signed") if rm is not None else None
    s = result.signals
    t0 = float(s["t"][0]) if len(s["t"]) else 0.0
    checks = run_health(s, result.traces, cfg["controller"],
                        t0 + DEFAULT_WARMUP * cfg["run"]["duration"], None, result.events,
                        period=_period(cfg), disturbances=cfg.get("disturbances"),
                        duration=cfg["run"]["duration"])
    failed = [c.name for c in checks if c.failed]
    row = {"median_bump": bump, "signed_bump": None if signed is None else signed["median"],
           "n_reversals": len(bumps), "stopped": bool(result.events),
           "flagged": bool(failed), "health": "; ".join(failures(checks)), "error": ""}
    if baseline is None:
        row.update(factor=1.0 if bump else None, factor_lo=None, factor_hi=None,
                   baseline_bump=bump)
        return row, bumps
    base_bump = baseline["median_bump"]
    if baseline.get("flagged"):  # a factor against a run that is not a result is none
        row["flagged"] = True
        row["health"] = "; ".join(x for x in (
            f"baseline (PI-only run) flagged: {baseline.get('health') or 'see its row'}",
            row["health"]) if x)
    ci = bootstrap_ratio_ci(baseline["bumps"], bumps) if bumps and baseline["bumps"] else None
    row.update(factor=reduction_factor(base_bump, bump), baseline_bump=base_bump,
               factor_lo=None if ci is None else ci[0], factor_hi=None if ci is None else ci[1])
    return row, bumps


def empty_row(error):
    """The metrics of a point that failed: its error, no numbers."""
    row = dict.fromkeys(ROW_METRICS)
    row.update(n_reversals=0, stopped=False, flagged=True, health="", error=error)
    return row


def run_point(task):
    """Simulate one point and reduce it: ``(index, metrics row, baseline bumps or None)``.

    ``task``: ``{"index", "args", "baseline"}`` with ``baseline`` None for a PI-only
    run, else its PI-only run's ``{"median_bump", "bumps", "error"}``. A point that
    raises (a non-physical combination, a numerical failure) returns its error; only
    an interruption propagates.
    """
    index, args, baseline = task["index"], task["args"], task["baseline"]
    if baseline is not None and baseline.get("error"):
        return index, empty_row(f"baseline (PI-only run) failed: {baseline['error']}"), None
    try:
        cfg = build(args)
        result = simulate(cfg)
        row, bumps = reduce_run(cfg, result, baseline)
        del result
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # recorded with the point; the sweep goes on
        text = str(exc).splitlines()[0] if str(exc) else ""
        return index, empty_row(f"{type(exc).__name__}: {text}"[:400]), None
    return index, row, bumps if baseline is None else None
