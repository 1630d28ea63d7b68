"""Library entry points behind the subcommands (parse nothing, print nothing).

Each function takes plain values, calls the library, and returns a result
object or raises :class:`fcls_cli.errors.FclsError`.
"""

from __future__ import annotations

from pathlib import Path

from fcls_cli import log as logmod
from fcls_cli import outputs, validate
from fcls_cli.config import ConfigBuilder
from fcls_cli.loop import sample_times, simulate
from fcls_cli.metrics import median_bump
from fcls_cli.references import REFERENCES


def build_config(preset="fcls2001", reference=None, duration=None, sets=(), config_file=None,
                 params_file=None, seed=None, compensator=None):
    """Assemble and validate a run configuration from the command-line layers."""
    b = ConfigBuilder(preset)
    if config_file:
        b.load_toml(config_file)
    if params_file:
        b.load_params(params_file)
    for s in sets:
        b.set(s)
    if reference:
        b.reference(reference)
    if duration is not None:
        b.set(f"run.duration={duration!r}")
    if seed is not None:
        b.seed(seed)
    if compensator:
        b.compensator(compensator)
    cfg = b.build()
    validate.simulation_estimate(cfg)
    return cfg


def run_simulation(cfg, out, force=False, title="", progress=None, inputs=()):
    """Simulate ``cfg`` and write the log to ``out`` atomically; return the result.

    ``inputs``: the files the configuration came from (``--config``, ``--params``);
    with ``reference.file`` they are never overwritten.
    """
    outputs.plan([out], [*inputs, cfg["reference"].get("file")], force)
    reference = None
    if cfg["reference"]["name"] == "log":
        from fcls_cli.errors import UsageError

        src = cfg["reference"].get("file")
        if not src:
            raise UsageError("--reference log needs --set reference.file=LOG")
        log = logmod.read_log(src)
        log.require(["v_ref"], "by --reference log")
        n_log = log.n
        if int(round(cfg["run"]["duration"] * cfg["run"]["sample_rate_hz"])) > n_log:
            cfg["run"]["duration"] = n_log / cfg["run"]["sample_rate_hz"]  # ends with its log
        reference = REFERENCES["log"].build(cfg["reference"], sample_times(cfg), log.signals)
    result = simulate(cfg, reference=reference, progress=progress, title=title)
    logmod.write_logs({Path(out): result}, verify=False, force=force)
    return result


def quick_metrics(result):
    """Median reversal bump of a result (rad/s), or None if it has no reversal."""
    return median_bump(result.metrics())
