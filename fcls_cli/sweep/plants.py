"""Plant draws for a Monte Carlo study, from an identified ``PARAMS.toml``.

Each drawn key is ``value + scale * stderr * N(0, 1)`` with ``value`` from ``[plant]``
and ``stderr`` from ``[uncertainty]`` (keys with no or a zero standard error are not
drawn). The draws are independent unless the file has a ``[correlation]`` table
(``"Fc,Fs" = 0.6``: the correlation of two keys' errors; ``fcls identify`` writes none
today, so its draws are independent). A draw that is not physical (a value <= 0 where
the plant needs > 0, ``Fs < Fc``, ...: :func:`fcls_cli.config.check_plant`) is drawn
again: the normal distribution truncated to physical plants. The draws come from one
generator seeded by the study's seed, so draw ``i`` is the same in every run.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from fcls_cli.config import ConfigBuilder, check_plant, read_toml
from fcls_cli.errors import UsageError

MAX_TRIES = 1000  # redraws per plant before the truncation is called impossible


def plant_model(params_path, scale=1.0):
    """``(keys, means, covariance, base plant)`` of the draws from ``params_path``."""
    doc = read_toml(params_path)
    b = ConfigBuilder()
    b.load_params(params_path)  # validates [plant] (numbers, physical)
    base = dict(b.cfg["plant"])
    unc = doc.get("uncertainty", {})
    if not isinstance(unc, dict):
        raise UsageError(f"{params_path}: [uncertainty] must be a table")
    keys, means, sds = [], [], []
    for k, sd in unc.items():
        if k not in base or base[k] is None:
            continue
        if isinstance(sd, bool) or not isinstance(sd, int | float) or not math.isfinite(sd) \
                or sd < 0:
            raise UsageError(f"{params_path}: uncertainty.{k} = {sd!r}: expected a finite "
                             "standard error >= 0")
        if sd > 0:
            keys.append(k)
            means.append(float(base[k]))
            sds.append(float(sd) * scale)
    if not keys:
        raise UsageError(f"{params_path}: no [uncertainty] with a standard error > 0 to draw "
                         "plants from")
    corr = np.eye(len(keys))
    table = doc.get("correlation", {})
    if not isinstance(table, dict):
        raise UsageError(f"{params_path}: [correlation] must be a table")
    for pair, r in table.items():
        a, _, c = pair.partition(",")
        a, c = a.strip(), c.strip()
        if a not in keys or c not in keys or a == c:
            raise UsageError(f"{params_path}: correlation {pair!r}: expected \"KEY1,KEY2\" of "
                             f"drawn keys ({', '.join(keys)})")
        if isinstance(r, bool) or not isinstance(r, int | float) or not -1 <= r <= 1:
            raise UsageError(f"{params_path}: correlation {pair!r} = {r!r}: must be in [-1, 1]")
        i, j = keys.index(a), keys.index(c)
        corr[i, j] = corr[j, i] = float(r)
    sd = np.array(sds)
    cov = corr * np.outer(sd, sd)
    if np.min(np.linalg.eigvalsh(corr)) < -1e-12:
        raise UsageError(f"{params_path}: [correlation] is not a valid correlation matrix")
    return keys, np.array(means), cov, base, bool(table)


def draw_plants(params_path, n, seed, scale=1.0):
    """``n`` physical plant draws: a list of ``{key: value}`` of the drawn keys."""
    keys, mean, cov, base, _ = plant_model(params_path, scale)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    # a factor L with L L^T = cov (eigen-decomposition: also for a singular matrix)
    w, v = np.linalg.eigh(cov)
    factor = v * np.sqrt(np.clip(w, 0.0, None))
    out = []
    for i in range(n):
        for _ in range(MAX_TRIES):
            x = mean + factor @ rng.standard_normal(len(keys))
            plant = copy.deepcopy(base)
            plant.update({k: float(val) for k, val in zip(keys, x, strict=True)})
            try:
                check_plant(plant)
            except UsageError:
                continue
            out.append({k: float(val) for k, val in zip(keys, x, strict=True)})
            break
        else:
            raise UsageError(f"{params_path}: plant draw {i}: no physical plant in {MAX_TRIES} "
                             "draws (the uncertainties are too wide)")
    return out
