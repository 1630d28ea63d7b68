"""Library entry point of ``fcls identify``: identify, then write the outputs atomically."""

from __future__ import annotations

from pathlib import Path

import tomli_w

from fcls_cli import log as logmod
from fcls_cli.errors import DataError, UsageError
from fcls_cli.identify.pipeline import Options, identify, to_toml_doc


def parse_assumptions(items):
    """``KEY=VALUE`` strings -> dict of floats."""
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq:
            raise UsageError(f"--assume {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--assume {item!r}: {value!r} is not a number") from None
    return out


def run_identify(logs, out, report_path=None, experiment=None, assumptions=(), v_min=0.5,
                 forgetting=1.0, zeta=None, force=False, command=""):
    """Identify from ``logs``; write the parameter file (and the report); return the result."""
    for p in (out, report_path):
        if p:
            logmod.check_output(p, force)
    if not 0.0 < forgetting <= 1.0:
        raise UsageError("--forgetting must be in (0, 1]")
    if v_min <= 0 or (zeta is not None and zeta <= 0):
        raise UsageError("--v-min and --zeta must be > 0")
    # a stated zeta is the damping; without one, zeta 1 where the slips cannot tell
    result = identify([Path(p) for p in logs], experiment, parse_assumptions(assumptions),
                      Options(v_min=v_min, forgetting=forgetting,
                              zeta=1.0 if zeta is None else zeta, fit_damping=zeta is None))
    failed = [s for s in result.steps if s.status == "failed"]
    if failed:  # a given log that a step cannot use is bad input; skipped steps are not
        raise DataError(f"step {failed[0].step}: {failed[0].message}")
    doc = to_toml_doc(result, command)
    texts = {Path(out): "# LuGre parameters identified by fcls (SI at the motor shaft).\n"
             "# [plant] is usable as `--params` by simulate and compensate.\n"
             + tomli_w.dumps(doc)}
    if report_path:
        from fcls_cli.identify.report import render

        texts[Path(report_path)] = render(result, doc, logmod.utc_now())
    logmod.write_files_atomically(texts)
    return result
