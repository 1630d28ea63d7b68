"""Identification errors on a foreign-log set: export, ``fcls import``, ``fcls identify``.

Usage (from the repository root)::

    .venv/bin/python -m tests.foreign_accuracy RIG_LIKE            # sensors stated
    .venv/bin/python -m tests.foreign_accuracy RIG_LIKE --unstated # sensors inferred
    .venv/bin/python -m tests.foreign_accuracy SERVO --seed 0
    .venv/bin/python -m tests.foreign_accuracy DEV_A --seed 11   # also DEV_D 5, DEV_E 23
    .venv/bin/python -m tests.foreign_accuracy DEV_A --seed 11 --zeta 0.4 \
        --assume sigma1=0.0231                                    # the true bristle damping

Prints each parameter's error against the set's truth, its standard error, what was
not identified and the identify time. The README's foreign-log numbers come from here.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
import tomllib
from pathlib import Path

from click.testing import CliRunner

from fcls_cli.cli import main as fcls
from tests import foreign as F


def run(rig_name, stated=True, seed=0, directory=None, zeta=None, assume=()):
    """Identify a whole foreign set; returns ``(doc, seconds, truth dict)``.

    ``zeta`` replaces the set's true sigma1 by the damping rule's at that zeta
    (:func:`tests.foreign.critical_sigma1`); ``assume`` are ``KEY=VALUE`` strings
    passed to ``identify --assume``.
    """
    rig = getattr(F, rig_name)
    if zeta is not None:
        t = rig.truth
        rig = rig._replace(truth=dataclasses.replace(
            t, sigma1=F.critical_sigma1(t.J, t.sigma0, t.sigma2, zeta)))
    out = Path(directory or tempfile.mkdtemp(prefix="fcls-foreign-"))
    recs = F.rig_set_for(out / "csv", rig, seed=seed, stated=stated)
    logs = []
    for csv, mp, _, _ in recs:
        o = out / f"{csv.stem}.h5"
        r = CliRunner().invoke(fcls, ["import", str(csv), "--mapping", str(mp), "-o", str(o),
                                      "--force"])
        if r.exit_code:
            raise SystemExit(f"import {csv}: {r.output}")
        logs.append(str(o))
    t0 = time.perf_counter()
    opts = [a for kv in assume for a in ("--assume", kv)]
    r = CliRunner().invoke(fcls, ["identify", *logs, "-o", str(out / "p.toml"), "--force",
                                  *opts])
    elapsed = time.perf_counter() - t0
    if r.exit_code:
        raise SystemExit(f"identify: {r.output}")
    t = rig.truth
    truth = {"J": t.J, "Fc_pos": t.Fc_pos, "Fc_neg": t.Fc_neg, "sigma2": t.sigma2,
             "sigma0": t.sigma0, "sigma1": t.sigma1, "Fs_pos": t.Fs_pos, "Fs_neg": t.Fs_neg,
             "vs": t.vs}
    return tomllib.loads((out / "p.toml").read_text()), elapsed, truth


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rig", choices=["RIG_LIKE", "SERVO", "DEV_A", "DEV_D", "DEV_E"])
    ap.add_argument("--unstated", action="store_true", help="no [sensors] in the mappings")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zeta", type=float, help="the true sigma1 at this damping ratio")
    ap.add_argument("--assume", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to identify --assume (repeatable)")
    ap.add_argument("--dir", help="write the CSVs, logs and p.toml here (kept)")
    args = ap.parse_args(argv)
    doc, elapsed, truth = run(args.rig, not args.unstated, args.seed, directory=args.dir,
                              zeta=args.zeta, assume=args.assume)
    for k, v in truth.items():
        got = doc["plant"].get(k)
        se = doc.get("uncertainty", {}).get(k)
        if got is None:
            print(f"{k:8} not identified: {doc['not_identified'].get(k, '')[:100]}")
        else:
            print(f"{k:8} {100 * (got / v - 1):+.1f} %  (se {100 * (se or 0) / v:.1f} %)"
                  + ("  [caveat]" if k.split("_")[0] in doc.get("caveats", {}) else ""))
    print(f"identify {elapsed:.1f} s, {len(doc['fit'])} logs in [fit]")


if __name__ == "__main__":
    main()
