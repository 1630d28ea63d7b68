"""Batches of runs: parameter sweeps and Monte Carlo studies across processes.

A batch maps a list of configurations to a list of *reduced* results (by
default :class:`RunSummary`, a few numbers per run), so memory stays small
however many runs there are; pass ``reduce=None`` to keep whole results.
Runs are independent and seeded by their own configuration, so the results
do not depend on the number of workers.
"""

from __future__ import annotations

import copy
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from fcls_cli.config import check_plant
from fcls_cli.errors import UsageError
from fcls_cli.loop import simulate
from fcls_cli.metrics import median_bump


@dataclass
class RunSummary:
    """The numbers a sweep usually wants from one run."""

    median_bump: float | None
    rms_error: float
    high_velocity_rms: float
    events: list
    plant: dict


def summarise_run(cfg, result):
    """Default reducer: reversal bump, errors and events of one run."""
    rm = result.metrics()
    return RunSummary(median_bump(rm), rm.rms_error, rm.high_velocity_rms, result.events,
                      dict(cfg["plant"]))


def _one(args):
    cfg, reduce = args
    result = simulate(cfg)
    return result if reduce is None else reduce(cfg, result)


def run_batch(configs, reduce=summarise_run, workers=None, chunksize=8):
    """Simulate many configurations.

    Parameters
    ----------
    configs : sequence of dict
        Validated configurations.
    reduce : callable or None
        ``reduce(cfg, result) -> object`` applied in the worker (must be
        picklable, i.e. a module-level function); ``None`` returns results.
    workers : int, optional
        Processes (default: the number of CPUs; 1 runs in this process).

    Returns
    -------
    list
        One entry per configuration, in order.
    """
    workers = workers or os.cpu_count() or 1
    jobs = [(cfg, reduce) for cfg in configs]
    if workers == 1 or len(jobs) <= 1:
        return [_one(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_one, jobs, chunksize=chunksize))


PERTURBABLE = ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2")


def perturbed_configs(cfg, n, rel_std=0.1, seed=0, keys=PERTURBABLE):
    """``n`` copies of ``cfg`` with plant parameters scaled by ``exp(N(0, rel_std))``.

    Draws that violate ``Fs >= Fc`` are redrawn, so every configuration is physical.
    The generator is seeded, so the same call gives the same set.
    """
    for k in keys:
        if k not in cfg["plant"]:
            raise UsageError(f"cannot perturb unknown plant key {k!r}")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        c = copy.deepcopy(cfg)
        for k in keys:
            c["plant"][k] = float(cfg["plant"][k] * np.exp(rng.normal(0.0, rel_std)))
        try:
            check_plant(c["plant"])
        except UsageError:
            continue
        c["seed"] = int(cfg["seed"]) + len(out)
        out.append(c)
    return out
