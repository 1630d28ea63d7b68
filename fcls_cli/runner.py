"""Library entry points behind the subcommands (parse nothing, print nothing).

Each function takes plain values, calls the library, and returns a result
object or raises :class:`fcls_cli.errors.FclsError`.
"""

from __future__ import annotations

from pathlib import Path

from fcls_cli import log as logmod
from fcls_cli import outputs, validate
from fcls_cli.config import ConfigBuilder
from fcls_cli.errors import DataError
from fcls_cli.loop import can_stream, sample_times, simulate, simulate_stream, stream_layout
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
    if can_stream(cfg, reference) and validate.streams(cfg):
        return _simulate_streamed(cfg, out, force, title, progress)
    result = simulate(cfg, reference=reference, progress=progress, title=title)
    logmod.write_logs({Path(out): result}, verify=False, force=force)
    return result


def _simulate_streamed(cfg, out, force, title, progress):
    """A long run written chunk by chunk as it is simulated (memory flat in run length)."""
    attrs, units, trace_units = stream_layout(cfg, title)
    done = []

    def write(fh):
        with logmod.LogStream(fh, out, attrs, units, trace_units) as sink:
            done.append(simulate_stream(cfg, sink, progress=progress, title=title))

    with outputs.Transaction(force) as tx:
        tx.stage(out, write)
        run = done[0]
        if run.n < 2:
            why = f" ({run.events[0]['reason']} at t = {run.events[0]['t']:g} s)" \
                if run.events else ""
            raise DataError(f"{outputs.shown(out)}: the run holds {run.n} sample(s){why}; a "
                            "log needs at least 2; nothing written")
        tx.commit()
    return run


def quick_metrics(result):
    """Median reversal bump of a result (rad/s), or None if it has no reversal (or, for a
    streamed run, no metrics in memory)."""
    metrics = result.metrics()
    return None if metrics is None else median_bump(metrics)
