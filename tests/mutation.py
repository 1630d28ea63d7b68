"""Mutation testing of the pure-Python modules (issue #15, item 7): ``make mutation``.

Runs mutmut 3 (the ``mutation`` extra) over the files in ``[tool.mutmut] only_mutate``
of pyproject.toml, then reads mutmut's result files (``mutants/**/*.py.meta``) and prints,
per module, the mutants killed, survived, without a covering test and not yet run, and
the score: killed / (run - equivalent). The surviving mutants are listed by name, and
their diffs written to ``mutants/survivors.diff``. Mutants listed in
``docs/mutation-equivalent.toml`` (name and reason: the mutation cannot change any
behaviour) are not counted as survivors; a listed name that is no longer a survivor is
reported as stale.

Exit status: 0 when the score is at least ``--min-score`` (85 %) and every mutant of the
selected modules was run, 1 when the score is lower, 2 when mutants were left unrun
(``--report-only`` on a partial run, or an interrupted one).

Usage (from the repository root)::

    PYTHONPATH=. python -m tests.mutation [--report-only] [MODULE ...]

``MODULE`` is a dotted module name (``fcls_cli.metrics``); without one, every module in
``only_mutate``. mutmut keeps its results in ``mutants/`` and reruns only mutants whose
function or covering tests changed; ``rm -rf mutants`` starts over.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTANTS = ROOT / "mutants"
EQUIVALENT = ROOT / "docs" / "mutation-equivalent.toml"
MIN_SCORE = 85.0

# mutmut's exit-code classes (mutmut/stats.py); a timeout is a kill: the mutant made the
# tests hang, which a run under a time limit reports as a failure.
KILLED = {1: "killed", 3: "killed", 36: "timeout", 24: "timeout", -24: "timeout",
          152: "timeout", 255: "timeout", 37: "killed"}
SURVIVED = {0: "survived", 5: "no tests", 33: "no tests"}
UNRUN = {None: "not checked", 2: "interrupted", 34: "skipped"}


def in_scope():
    """The files mutmut mutates: ``[tool.mutmut] only_mutate`` of pyproject.toml.

    Returns
    -------
    list of str
        Paths relative to the repository root.
    """
    with open(ROOT / "pyproject.toml", "rb") as f:
        return list(tomllib.load(f)["tool"]["mutmut"]["only_mutate"])


def module_of(path):
    """The dotted module name of a source path (``fcls_cli/report/data.py``)."""
    return path.removesuffix(".py").replace("/", ".")


def equivalents(path=EQUIVALENT):
    """The documented equivalent mutants.

    Parameters
    ----------
    path : pathlib.Path
        A TOML file of ``[[equivalent]]`` tables, each with ``mutant`` (one name) or
        ``mutants`` (a list sharing the reason) and ``reason``.

    Returns
    -------
    dict
        Mutant name -> reason.
    """
    if not path.exists():
        return {}
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    out = {}
    for e in doc.get("equivalent", []):
        names = [e["mutant"]] if "mutant" in e else list(e.get("mutants", []))
        if not names or not str(e.get("reason", "")).strip():
            raise SystemExit(f"{path}: an [[equivalent]] entry needs mutant(s) and a reason: {e}")
        for name in names:
            if name in out:
                raise SystemExit(f"{path}: {name} is listed twice")
            out[name] = e["reason"]
    return out


def load_results(path):
    """A file's mutant name -> mutmut exit code (None: not run), from its ``.meta``."""
    meta = MUTANTS / (path + ".meta")
    if not meta.exists():
        return {}
    for attempt in range(20):  # a running mutmut rewrites the file: read it again
        try:
            with open(meta) as f:
                return json.load(f)["exit_code_by_key"]
        except json.JSONDecodeError:
            if attempt == 19:
                raise
            time.sleep(0.5)


def tally(results, equiv):
    """Count one module's mutants by outcome.

    Parameters
    ----------
    results : dict
        Mutant name -> mutmut exit code.
    equiv : dict
        The documented equivalent mutants.

    Returns
    -------
    dict
        ``total``, ``killed``, ``survived``, ``no_tests``, ``equivalent``, ``unrun``,
        ``score`` (percent of the run, non-equivalent mutants killed; None if none ran)
        and ``survivors`` (names of the survivors not listed as equivalent).
    """
    t = dict(total=len(results), killed=0, survived=0, no_tests=0, equivalent=0, unrun=0,
             survivors=[])
    for name, code in sorted(results.items(), key=lambda kv: _order(kv[0])):
        if code in KILLED:
            t["killed"] += 1
        elif code in UNRUN:
            t["unrun"] += 1
        elif name in equiv:
            t["equivalent"] += 1
        else:
            t["survived" if code == 0 else "no_tests"] += 1
            t["survivors"].append((name, SURVIVED.get(code, f"suspicious ({code})")))
    counted = t["total"] - t["unrun"] - t["equivalent"]
    t["score"] = 100.0 * t["killed"] / counted if counted else None
    return t


def _order(name):
    head, _, num = name.rpartition("__mutmut_")
    return head, int(num) if num.isdigit() else 0


def run_mutmut(modules):
    """Run ``mutmut run`` over the given modules' mutants, one child at a time.

    The mutated package is put first on ``PYTHONPATH``, so a test's subprocess (``fcls``
    started by a test) imports the mutant as well, not an installed copy.
    """
    env = dict(os.environ, PYTHONPATH=str(MUTANTS))
    cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", "1",
           *[m + ".*" for m in modules]]
    fresh = not (MUTANTS / "tests").is_dir()
    print("+", " ".join(cmd), flush=True)
    rc = subprocess.call(cmd, cwd=ROOT, env=env)
    if rc and fresh and (MUTANTS / "tests").is_dir():
        # measured with mutmut 3.10: the run that creates mutants/ fails its stats run
        # ("No module named 'tests'" collecting the selection from mutants/tests/, which
        # did not exist when the process started); the next run, on the same mutants,
        # collects them
        print("+ again (the first run created mutants/)", flush=True)
        rc = subprocess.call(cmd, cwd=ROOT, env=env)
    return rc


def write_diffs(names, out):
    """Write ``mutmut show``'s diff of each named mutant to ``out``."""
    old = os.getcwd()
    os.chdir(ROOT)
    try:
        from mutmut.mutation.diff_apply import get_diff_for_mutant
        with open(out, "w") as f:
            for name, path, status in names:
                try:
                    diff = get_diff_for_mutant(name, path=Path(path))
                except Exception as exc:  # a diff is a convenience; the list is the result
                    diff = f"(no diff: {exc})\n"
                f.write(f"# {name}: {status}\n{diff}\n")
    finally:
        os.chdir(old)


def report(paths, equiv, min_score=MIN_SCORE, diffs=True):
    """Print the per-module table and the survivors; return the exit status."""
    rows, survivors, codes = [], [], {}
    for path in paths:
        res = load_results(path)
        codes.update(res)
        t = tally(res, equiv)
        rows.append((module_of(path), t))
        survivors += [(n, path, s) for n, s in t["survivors"]]
    print(f"\n{'module':28} {'mutants':>7} {'killed':>7} {'survived':>8} {'no test':>7} "
          f"{'equiv':>5} {'not run':>7} {'score':>7}")
    tot = dict(total=0, killed=0, survived=0, no_tests=0, equivalent=0, unrun=0)
    for mod, t in rows:
        for k in tot:
            tot[k] += t[k]
        print(_row(mod, t))
    counted = tot["total"] - tot["unrun"] - tot["equivalent"]
    score = 100.0 * tot["killed"] / counted if counted else None
    print(_row("all", dict(tot, score=score)))
    if survivors:
        print(f"\nsurvivors ({len(survivors)}; `mutmut show NAME` for one):")
        for name, _, status in survivors:
            print(f"  {name}: {status}")
        if diffs:
            out = MUTANTS / "survivors.diff"
            write_diffs(survivors, out)
            print(f"diffs: {out}")
    mods = {module_of(p) for p in paths}
    stale = [n for n in equiv if _module_of_mutant(n) in mods
             and (n not in codes or codes[n] in KILLED)]
    if stale:
        print("\nlisted as equivalent but not a survivor now (remove or renumber):")
        for n in stale:
            print(f"  {n}")
    if tot["unrun"]:
        print(f"\n{tot['unrun']} mutants not run: the score is of the others only")
    if score is None:
        return 2
    if score < min_score:
        print(f"\nFAIL: score {score:.1f} % < {min_score:.0f} %")
        return 1
    print(f"\nscore {score:.1f} % >= {min_score:.0f} %")
    return 2 if tot["unrun"] else 0


def _module_of_mutant(name):
    """``fcls_cli.schema.x_shown__mutmut_3`` -> ``fcls_cli.schema``."""
    return name.split(".x")[0] if ".x" in name else name.rpartition(".")[0]


def _row(mod, t):
    sc = "-" if t["score"] is None else f"{t['score']:.1f} %"
    return (f"{mod:28} {t['total']:7d} {t['killed']:7d} {t['survived']:8d} {t['no_tests']:7d} "
            f"{t['equivalent']:5d} {t['unrun']:7d} {sc:>7}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help="dotted module names (default: all in scope)")
    ap.add_argument("--report-only", action="store_true", help="do not run mutmut")
    ap.add_argument("--no-diffs", action="store_true", help="do not write survivors.diff")
    ap.add_argument("--min-score", type=float, default=MIN_SCORE)
    a = ap.parse_args(argv)
    paths = in_scope()
    if a.modules:
        unknown = set(a.modules) - {module_of(p) for p in paths}
        if unknown:
            ap.error(f"not in [tool.mutmut] only_mutate: {', '.join(sorted(unknown))}")
        paths = [p for p in paths if module_of(p) in a.modules]
    if not a.report_only:
        rc = run_mutmut([module_of(p) for p in paths])
        if rc not in (0, 1):
            print(f"mutmut run exited {rc}")
    return report(paths, equivalents(), a.min_score, diffs=not a.no_diffs)


if __name__ == "__main__":
    sys.exit(main())
