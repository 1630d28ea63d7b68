"""The ``fcls`` command line: parse options, call the library, map errors to exit codes.

Exit status: 0 success, 1 bad data (an input file), 2 usage (options,
parameters, outputs). Every error is one line on stderr, without traceback.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import shlex
import sys
import warnings

import click

from fcls_cli import __version__, outputs, validate
from fcls_cli.errors import FclsError
from fcls_cli.outputs import shown

EPILOG_SIMULATE = """\b
Examples:
  fcls simulate -o run.h5
  fcls simulate --reference turnaround --duration 30 --set sensors.tacho_noise=0.02 -o rig.h5
  fcls simulate --preset spreeuwers1999 --set plant.integrator=euler -o euler.h5
"""


# Paths are checked by the command (an unreadable input is a data error, exit 1, in the
# reader's words), not by click's readable check (a usage error, exit 2).
OUT_FILE = click.Path(dir_okay=False, readable=False)
OUT_DIR = click.Path(file_okay=False, readable=False)


class CommandError(click.ClickException):
    """A one-line error with its own exit status (1 data, 2 usage)."""

    def __init__(self, message, exit_code):
        super().__init__(message)
        self.exit_code = exit_code

    def show(self, file=None):
        _echo(f"fcls: error: {outputs.oneline(self.format_message(), 1000)}", err=True)


class FclsGroup(click.Group):
    """Turns library errors into one-line messages; SIGTERM behaves like Ctrl-C."""

    def main(self, *args, **kwargs):
        """click's main, with what it leaves to Python's exit handled here.

        A full standard output during click's own printing (``--version``, ``--help``
        > /dev/full) is one line, exit 1. And once the command has ended (its outputs in
        place, or nothing written), :func:`entry` holds the interrupting signals.
        """
        try:
            return super().main(*args, **kwargs)
        except OSError as exc:
            if exc.filename or exc.errno not in (errno.ENOSPC, errno.EIO, errno.EDQUOT,
                                                 errno.EPIPE):
                raise
            _silence_stdout()
            if exc.errno == errno.EPIPE:  # `fcls --help | head`
                raise SystemExit(0) from None
            _echo(f"fcls: error: standard output: {exc.strerror}", err=True)
            raise SystemExit(1) from None

    def invoke(self, ctx):
        if not _stdout_open():
            # nothing could be reported (and fd 1 would be reused by the first file
            # opened): refused before any work, nothing written
            raise CommandError("standard output is closed; nothing done (redirect it to "
                               "/dev/null to discard it)", 1)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                return self._invoke(ctx)
            finally:
                _show_library_warnings(ctx, caught)

    def _invoke(self, ctx):
        from fcls_cli import interrupt

        try:
            return self._invoke_checked(ctx)
        except Exception:
            # after a signal, whatever it broke on the way out (h5py reports a
            # KeyboardInterrupt raised inside its file callbacks as SystemError or
            # TypeError) is the interruption: "Aborted!", exit 1
            if interrupt.requested():
                raise KeyboardInterrupt from None
            raise

    def _invoke_checked(self, ctx):
        try:
            # the outputs are put in place only once the summary is out: a standard
            # output that cannot be written (> /dev/full) is exit 1 with no output
            with outputs.defer_commits() as deferred:
                try:
                    result = super().invoke(ctx)
                    if sys.stdout is not None:
                        sys.stdout.flush()  # a full stdout device is an error here
                except BrokenPipeError:  # `fcls ... | head`: the reader left; stop quietly
                    _silence_stdout()
                    deferred.commit()  # (the outputs are complete: they are made)
                    raise SystemExit(0) from None
                deferred.commit()
            return result
        except FclsError as exc:
            raise CommandError(outputs.oneline(str(exc), 400), exc.exit_code) from None
        except click.UsageError as exc:
            # click's own usage errors: keep them to one line as well
            raise CommandError(outputs.oneline(exc.format_message(), 400), 2) from None
        except (click.ClickException, click.exceptions.Exit, click.Abort, KeyboardInterrupt,
                SystemExit):
            raise
        except BrokenPipeError:  # `fcls ... | head`: the reader left; stop quietly
            _silence_stdout()
            raise SystemExit(0) from None
        except MemoryError:
            raise CommandError("out of memory", 1) from None
        except RecursionError:
            raise CommandError("an input is nested too deeply to read", 1) from None
        except OSError as exc:  # stdout or a file the library did not name (full disk, EIO)
            stdout = not exc.filename and exc.errno in (errno.ENOSPC, errno.EIO, errno.EDQUOT)
            if stdout:
                _silence_stdout()  # its buffer could not be written: not again at exit
            where = f"{shown(exc.filename)}: " if exc.filename else \
                "standard output: " if stdout else ""
            raise CommandError(f"{where}{exc.strerror or type(exc).__name__}", 1) from None
        except Exception as exc:  # a bug: still one line, the traceback with -vv
            if ctx.obj is not None and getattr(ctx.obj, "level", 0) >= 2:
                raise
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise CommandError(f"internal error: {type(exc).__name__}: {first} "
                               "(rerun with -vv for the traceback)", 1) from None


def _echo(message, err=False):
    """``click.echo`` of text that may hold undecodable file names (shown as U+FFFD)."""
    text = str(message).encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    click.echo(text, err=err)


def _stdout_open():
    """Whether standard output can be written (not closed, as by ``>&-``)."""
    if sys.stdout is None:  # Python's stdout when descriptor 1 was closed at start
        return False
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError, AttributeError):  # a stream without a descriptor
        return not getattr(sys.stdout, "closed", False)
    try:
        os.fstat(fd)
    except OSError:
        return False
    return True


def _silence_stdout():
    """Point stdout at /dev/null, so that the flush at exit cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _show_library_warnings(ctx, caught):
    """Library warnings (numpy, matplotlib): once each, in one line, with -v only."""
    level = getattr(ctx.obj, "level", 0) if ctx.obj is not None else 0
    if level < 1:
        return
    seen = set()
    for w in caught:
        text = f"{w.category.__name__}: {str(w.message).splitlines()[0] if str(w.message) else ''}"
        if text not in seen:
            seen.add(text)
            _echo(f"warning: a library reported {shown(text)}", err=True)


@contextlib.contextmanager
def _outputs(v, force):
    """The output session of one writing command (stale temporary files reported)."""
    note = (lambda m: _echo(f"note: {m}", err=True)) if v.level >= 0 else None
    with outputs.session(force, note):
        yield


def flag_text(flags, level):
    """A run's health flags for its summary line: the first, and how many more (all of
    them with -v; the report and its JSON list every one with its limit)."""
    if level >= 1 or len(flags) == 1:
        return "; ".join(flags)
    return f"{flags[0]}; and {len(flags) - 1} more (-v, or the report, lists them)"


class Verbosity:
    """-q/-v setting shared by the subcommands."""

    def __init__(self, level):
        self.level = level

    def info(self, message):
        if self.level >= 1:
            _echo(message, err=True)

    def result(self, message):
        if self.level >= 0:
            _echo(message)

    def note(self, message):
        if self.level >= 0:
            _echo(message, err=True)

    def warn(self, message):
        if self.level >= 0:
            _echo(f"warning: {message}", err=True)

    def debug(self, message):
        if self.level >= 2:
            _echo(message, err=True)


@click.group(cls=FclsGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="fcls")
@click.option("-v", "--verbose", count=True, help="More messages (repeatable).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
@click.pass_context
def main(ctx, verbose, quiet):
    """Friction compensation analysis for the Fokker Control Loading System stick.

    SI units at the motor shaft everywhere. Shell completion:
    eval "$(_FCLS_COMPLETE=bash_source fcls)"
    """
    from fcls_cli import interrupt

    interrupt.install()
    validate.source_date_epoch()  # a SOURCE_DATE_EPOCH that is no time: exit 2 now
    logging.getLogger("matplotlib").setLevel(logging.ERROR)
    ctx.obj = Verbosity(-1 if quiet else verbose)
    import fcls_cli

    if fcls_cli.CACHE_NOTE:  # an unwritable cache directory is not an error
        ctx.obj.info(f"note: {fcls_cli.CACHE_NOTE}")


def _set_verbosity(ctx, param, value):
    """-q/-v given after the subcommand name act like the global ones."""
    if ctx.obj is None:
        ctx.obj = Verbosity(0)
    if param.name == "quiet" and value:
        ctx.obj.level = -1
    elif param.name == "verbose" and value:
        ctx.obj.level = max(ctx.obj.level, 0) + value
    return value


def verbosity_options(f):
    """Add -q/-v to a subcommand."""
    f = click.option("-v", "--verbose", count=True, expose_value=False, callback=_set_verbosity,
                     help="More messages (repeatable).")(f)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False,
                        callback=_set_verbosity, help="Only errors.")(f)


def _progress(n_total, verbosity):
    """Progress of a long run: a bar on a terminal, a line per tenth otherwise, none with -q."""
    if verbosity.level < 0 or n_total < 500_000:
        return None, None
    if not sys.stderr.isatty():
        if n_total < validate.STREAM_SAMPLES:
            return None, None
        shown_tenths = {"last": 0}

        def lines(done):
            tenth = done * 10 // n_total
            if tenth > shown_tenths["last"] and done < n_total:
                shown_tenths["last"] = tenth
                _echo(f"simulating: {tenth * 10} % ({done:,} of {n_total:,} samples)", err=True)

        return None, lines
    bar = click.progressbar(length=n_total, label="simulating", file=sys.stderr)
    state = {"done": 0}

    def update(done):
        bar.update(done - state["done"])
        state["done"] = done

    return bar, update


def run_options(f):
    """Options shared by simulate and compensate for building a run configuration."""
    opts = [
        click.option("--preset", default="fcls2001", show_default=True,
                     help="Parameter preset: fcls2001 or spreeuwers1999."),
        click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE",
                     help="Set one configuration key (repeatable; see `fcls keys`)."),
        click.option("--config", "config_file", type=click.Path(readable=False),
                     help="TOML file with the same sections and keys as --set."),
        click.option("--params", "params_file", type=click.Path(readable=False),
                     help="Plant parameters: a [plant] table (as `fcls identify` writes)."),
        click.option("--seed", type=int, default=None, help="Random seed (default 0)."),
    ]
    for opt in reversed(opts):
        f = opt(f)
    return f


@main.command(epilog=EPILOG_SIMULATE)
@verbosity_options
@run_options
@click.option("--reference", default=None, help="Reference: sine, turnaround, triangle, log.")
@click.option("--duration", type=float, default=None, help="Run length in s (default 20).")
@click.option("--compensator", default=None, help="Compensator name (default none).")
@click.option("--title", default="", help="Free text stored in the log.")
@click.option("-o", "--output", "out", required=True, type=OUT_FILE,
              help="Output log (HDF5).")
@click.option("--force", is_flag=True, help="Overwrite an existing output.")
@click.pass_obj
def simulate(v, preset, sets, config_file, params_file, seed, reference, duration, compensator,
             title, out, force):
    """Simulate the stick under the 1 kHz PI loop and write a log."""
    from fcls_cli import runner

    validate.nonempty(("--preset", preset, "name"), ("--reference", reference, "name"),
                      ("--compensator", compensator, "name"), ("--config", config_file, "file"),
                      ("--params", params_file, "file"), ("--set", sets, "value"))
    cfg = runner.build_config(preset, reference, duration, sets, config_file, params_file, seed,
                              compensator)
    n = int(round(cfg["run"]["duration"] * cfg["run"]["sample_rate_hz"]))
    bar, update = _progress(n, v)
    try:
        with _outputs(v, force):
            result = runner.run_simulation(cfg, out, force=force, title=title,
                                           progress=update, inputs=[config_file, params_file])
    finally:
        if bar is not None:
            bar.render_finish()
    bump = runner.quick_metrics(result)
    line = f"wrote {out}: {result.duration:.3f} s, compensator {result.attrs['compensator']}"
    if bump is not None:
        line += f", median reversal bump {bump:.4g} rad/s"
    v.result(line)
    for ev in result.events:
        v.result(f"run stopped at t = {ev['t']:.4f} s: {ev['reason']}")


EPILOG_COMPENSATE = """\b
Examples:
  fcls compensate run.h5 -o replay/
  fcls compensate rig.h5 --params params.toml -o replay/ --compensator coulomb \\
      --compensator "coulomb-all=coulomb:tanh_gain=4,margin=4,two_directions=true"
  fcls compensate rig.h5 --params params.toml --open-loop --compensator coulomb -o est/
  fcls compensate runs.h5 --params params.toml --run 2 --set controller.K=0.005 \\
      --set controller.tau_I=0.01 --period 2.6 -o replay2/
"""


@main.command(epilog=EPILOG_COMPENSATE)
@verbosity_options
@click.argument("log", type=click.Path(readable=False))
@click.option("-o", "--output", "out_dir", required=True, type=OUT_DIR,
              help="Output directory: one replay log per compensator, <label>.h5.")
@click.option("--compensator", "specs", multiple=True, metavar="[LABEL=]NAME[:KEY=VALUE,...]",
              help="Compensator to replay (repeatable; default: all). `none` is always added.")
@click.option("--params", "params_file", type=click.Path(readable=False),
              help="Identified plant ([plant] table); required for a rig log.")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE",
              help="Run keys (sensors, controller, ...), or compensator.KEY / NAME.KEY.")
@click.option("--train-periods", type=int, default=None,
              help="Reference periods a learning compensator trains for first (default 150).")
@click.option("--weights", type=click.Path(readable=False),
              help="Start learning compensators from the weights saved in this log.")
@click.option("--open-loop", is_flag=True,
              help="Run each compensator on the logged signals, with no plant.")
@click.option("--period", type=float, default=None, metavar="S",
              help="Reference period in s (default: detected from v_ref, or a simulation "
                   "log's generator).")
@click.option("--run", "run", type=int, default=None, metavar="N",
              help="Which run of a log holding several (1-based).")
@click.option("--train-drift", type=click.Choice(["start", "same"]), default="start",
              show_default=True,
              help="Friction drift while learning compensators train: start = none, the plant "
                   "as at the start of the evaluation; same = the evaluation's drift law.")
@click.option("--early-stop/--no-early-stop", default=True, show_default=True,
              help="Keep a learning compensator's weights of its best training period where "
                   "its learning curve ends more than 1.1 x above its minimum.")
@click.option("--force", is_flag=True, help="Overwrite existing replay logs.")
@click.pass_obj
def compensate(v, log, out_dir, specs, params_file, sets, train_periods, weights, open_loop,
               period, run, train_drift, early_stop, force):
    """Replay a log offline at 1 kHz through each compensator (same PI, reference, plant).

    A rig log must state its PI settings (controller.K, tau_I, anti_windup, u_min,
    u_max) or get them with --set controller.KEY=VALUE.
    """
    from fcls_cli import replay

    validate.nonempty(("LOG", log, "input"), ("-o", out_dir, "dir"),
                      ("--compensator", specs, "name"), ("--params", params_file, "file"),
                      ("--set", sets, "value"), ("--weights", weights, "file"))
    validate.compensate_options(train_periods, period, run)
    variants = [replay.parse_variant(s) for s in specs] or None
    periods = replay.DEFAULT_TRAIN_PERIODS if train_periods is None else train_periods
    with _outputs(v, force):
        outcomes = replay.compensate(log, out_dir, variants, params_file, sets, periods,
                                     weights, open_loop, force, period=period, run=run,
                                     train_drift=train_drift, early_stop=early_stop)
    if v.level >= 0:
        for note in getattr(outcomes, "notes", []):
            _echo(f"note: {note}", err=True)
    for o in outcomes:
        line = f"{o.label:<16} {o.path}"
        if o.median_bump is not None and not o.events:
            line += f"  median bump {o.median_bump:.4g} rad/s"
            if o.factor is not None:
                line += f"  factor {o.factor:.3g}" + "".join(f" [{m}]" for m in o.marks)
        if o.training.get("train_periods"):
            line += f"  ({replay.training_summary(o.training)})"
        for ev in o.events:
            line += f"  [{ev['reason']} at t = {ev['t']:.3f} s]"
        if o.flags and not o.events:
            line += f"  flagged: {flag_text(o.flags, v.level)}"
        v.result(line)
    for label, reason in getattr(outcomes, "not_run", {}).items():
        v.result(f"{label:<16} not run: {reason}")


EPILOG_REPORT = """\b
Examples:
  fcls report replay/ -o report.html
  fcls report replay/*.h5 -o report.html --json metrics.json --csv metrics.csv
"""


@main.command(epilog=EPILOG_REPORT)
@verbosity_options
@click.argument("logs", nargs=-1, required=True, type=click.Path(readable=False))
@click.option("-o", "--output", "out", required=True, type=OUT_FILE,
              help="The HTML report (one self-contained file).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, readable=False),
              help="Also write the metrics as JSON.")
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False, readable=False),
              help="Also write one CSV row per run.")
@click.option("--baseline", default="none", show_default=True,
              help="Label or compensator of the baseline run.")
@click.option("--title", default="", help="Report title.")
@click.option("--thesis", type=click.Choice(["simulation", "rig"]), default=None,
              help="Show the thesis's results next to the tool's (labels as `make thesis`).")
@click.option("--pre", type=float, default=0.1, show_default=True,
              help="Reversal window before the reversal, s.")
@click.option("--post", type=float, default=0.5, show_default=True,
              help="Reversal window after the reversal, s.")
@click.option("--stuck-threshold", type=float, default=0.1, show_default=True,
              help="|v_m| below this while |v_ref| is above it counts as stuck, rad/s.")
@click.option("--warmup", type=float, default=0.5, show_default=True,
              help="Fraction of each run whose reversals are warm-up (excluded).")
@click.option("--corner", type=click.Choice(["clip", "keep"]), default="clip",
              show_default=True,
              help="clip: end each window before the reference's next corner (a jump of "
                   "a_ref); keep: the full window, and say where a corner falls inside it.")
@click.option("--ci-level", type=float, default=0.95, show_default=True,
              help="Confidence level of the bootstrap intervals.")
@click.option("--resamples", type=int, default=0, show_default=True,
              help="0: the exact bootstrap distribution (every resample; no seed). N from 100 "
                   "to 10^6: N seeded resamples of the reversals instead.")
@click.option("--seed", type=int, default=1, show_default=True,
              help="Seed of the bootstrap with --resamples N.")
@click.option("--figures", "figures_dir", type=click.Path(file_okay=False, readable=False),
              help="Also write every figure as PNG into this directory.")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@click.pass_obj
def report(v, logs, out, json_path, csv_path, baseline, title, thesis, pre, post,
           stuck_threshold, warmup, corner, ci_level, resamples, seed, figures_dir, force):
    """Compare the reversal bump across compensators in a self-contained HTML report.

    LOGS are log files or directories (every *.h5 in them). Logs are grouped by
    scenario (reference, plant, PI settings); different scenarios are never compared.
    """
    from fcls_cli.metrics import MetricOptions
    from fcls_cli.report import make_report

    validate.nonempty(("LOGS", logs, "input"), ("--baseline", baseline, "name"))
    validate.report_options(pre, post, stuck_threshold, warmup, ci_level,
                            **({"resamples": resamples} if resamples else {}))
    options = MetricOptions(pre=pre, post=post, stuck_threshold=stuck_threshold, warmup=warmup,
                            corner=corner, level=ci_level, resamples=resamples, seed=seed)
    command = shlex.join(["fcls", *sys.argv[1:]]) if sys.argv else "fcls report"
    with _outputs(v, force):
        outputs.plan([out, json_path, csv_path], logs, force, [figures_dir])
        outputs.check_pattern_free(figures_dir, "scenario*-*.png", force, "a figure", logs)
        outputs.check_not_in_pattern([out, json_path, csv_path], figures_dir,
                                     "scenario*-*.png", "a figure of --figures")
        given = click.get_current_context().get_parameter_source("baseline") \
            != click.core.ParameterSource.DEFAULT
        rep = make_report(logs, out, json_path, csv_path, baseline, options, title, command,
                          thesis, force, figures_dir=figures_dir, baseline_given=given)
    v.result(f"wrote {out}: {len(rep.inputs)} logs in {len(rep.scenarios)} scenario(s)")
    for sc in rep.scenarios:
        for e in sc.entries:
            line = f"  [{sc.index}] {e.label:<16}"
            b = e.stat("bump")
            line += f" median bump {b:.4g} rad/s" if b is not None else " no complete reversal"
            if e.factor is not None:
                line += f"  factor {e.factor:.3g}" + "".join(f" [{m}]" for m in e.factor_marks)
            if e.diverged:
                line += f"  {e.diverged}"
            rest = [f for f in e.flags if f != e.diverged]
            if rest:
                line += f"  flagged: {flag_text(rest, v.level)}"
            v.result(line)
        for label, reason in getattr(sc, "not_run", {}).items():
            v.result(f"  [{sc.index}] {label:<16} not run: {reason}")


EPILOG_IDENTIFY = """\b
Examples:
  fcls identify exp.h5 ramps.h5 cosine.h5 presliding.h5 -o params.toml --report identify.html
  fcls identify rig_ramps.h5 --experiment torque_ramps --assume J=7.9e-6 -o fs.toml
"""


@main.command(epilog=EPILOG_IDENTIFY)
@verbosity_options
@click.argument("logs", nargs=-1, required=True, type=click.Path(readable=False))
@click.option("-o", "--output", "out", required=True, type=OUT_FILE,
              help="The parameter file (TOML; its [plant] table is --params for other commands).")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, readable=False),
              help="Also write an HTML report of the fits.")
@click.option("--experiment", "experiments", multiple=True, metavar="NAME",
              help="The experiment of the logs (once: every log; repeated: each log in order): "
                   "exp_torque, torque_ramps, cosine_position, presliding. Without it the "
                   "log's config says, or it is recognised from the signals (and printed).")
@click.option("--assume", "assumptions", multiple=True, metavar="KEY=VALUE",
              help="A value the data cannot determine (recorded as assumed).")
@click.option("--v-min", type=float, default=0.5, show_default=True,
              help="Step 1: use samples with |v| above this, rad/s.")
@click.option("--forgetting", type=float, default=1.0, show_default=True,
              help="Step 1: EWRLS forgetting factor (0 < lambda <= 1).")
@click.option("--zeta", type=float, default=None,
              help="State the bristle damping: sigma1 = 2 zeta sqrt(sigma0 J) - sigma2. "
                   "Without it zeta is 1 and, on a rig's low-velocity logs, sigma1 is "
                   "fitted to the open-loop slips where they favour another value.")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@click.pass_obj
def identify(v, logs, out, report_path, experiments, assumptions, v_min, forgetting, zeta,
             force):
    """Identify the stick's LuGre friction from identification experiments (thesis §3.1)."""
    from fcls_cli.identify import run as idrun

    command = " ".join(["fcls", *sys.argv[1:]]) if sys.argv else "fcls identify"
    validate.nonempty(("LOGS", logs, "input"), ("--experiment", experiments, "name"))
    validate.identify_options(v_min, forgetting, zeta, assumptions)
    with _outputs(v, force):
        outputs.plan([out, report_path], logs, force)
        result = idrun.run_identify(logs, out, report_path, list(experiments) or None,
                                    assumptions, v_min, forgetting, zeta, force, command)
    for note in result.notes:
        v.note(note)
    for warning in result.warnings:
        v.warn(warning)
    for name, e in result.estimates.items():
        std = f" ± {e.std:.2g}" if e.std is not None else ""
        caveat = f" ({e.caveat})" if e.caveat else ""
        v.result(f"{name:<8} = {e.value:.6g}{std} {e.units}{caveat}")
    for name, value in result.assumed.items():
        v.result(f"{name:<8} = {value:.6g} (assumed)")
    for name, reason in result.not_identified.items():
        v.result(f"{name:<8} not identified: {reason}")
    for s in result.steps:
        if s.status != "ran":
            v.result(f"step {s.step} {s.status}: {s.message}")
    v.result(f"wrote {out}")


EPILOG_IMPORT = """\b
Examples:
  fcls import rig.csv --columns t,x_m,v_m,u -o rig.h5
  fcls import run.mat --columns t=time,x_m=pos,v_m=tacho,u=current \\
      --calibration x_m=1.32e-5,22610 --calibration v_m=-4.226288,-0.0022 -o run.h5
  fcls import export.txt --mapping rig_mapping.toml --experiment torque_ramps -o ramps.h5
  fcls import a.csv b.csv c.csv --mapping rig_mapping.toml --set sensors.tacho_noise=0.05 \\
      -o runs.h5                                  # one log, three runs
  fcls import a.csv b.csv c.csv --mapping rig_mapping.toml -o logs/   # logs/a.h5, ...
"""


@main.command("import", epilog=EPILOG_IMPORT)
@verbosity_options
@click.argument("files", nargs=-1, required=True, type=click.Path(readable=False))
@click.option("-o", "--output", "out", required=True, type=click.Path(readable=False),
              help="The log to write (several files: one log, one run per file); or a "
                   "directory (existing, or ending in /): one log per file, STEM.h5.")
@click.option("--columns", default=None, metavar="SIG,SIG,... | SIG=COL,...",
              help="Column map: signals in column order, or SIGNAL=NAME/INDEX pairs.")
@click.option("--mapping", type=click.Path(readable=False),
              help="TOML with [columns], [calibration.SIGNAL] gain/offset, [import] rate_hz, "
                   "and the rig's [sensors], [plant], [controller], [run] keys.")
@click.option("--calibration", multiple=True, metavar="SIGNAL=GAIN,OFFSET",
              help="SI = GAIN * (raw - OFFSET) for one signal (repeatable).")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE",
              help="State one rig key: sensors, plant, controller or run (repeatable; "
                   "overrides the mapping; see `fcls keys`).")
@click.option("--rate", type=float, default=None,
              help="Sample rate (Hz): used if there is no t, checked against t if there is.")
@click.option("--experiment", default=None,
              help="The identification experiment the files hold: exp_torque, torque_ramps, "
                   "cosine_position, presliding.")
@click.option("--title", default="", help="Free text stored in the log.")
@click.option("--force", is_flag=True, help="Overwrite an existing output.")
@click.pass_obj
def import_(v, files, out, columns, mapping, calibration, sets, rate, experiment, title, force):
    """Import rig exports (CSV/whitespace text or MATLAB .mat) as logs, SI at the shaft.

    Several FILES make one log with one run per file, or with a directory as -o one
    log per file. Nothing is written unless every file is valid.
    """
    from fcls_cli import importers

    validate.nonempty(("FILES", files, "input"), ("-o", out, "file"),
                      ("--columns", columns, "value"), ("--mapping", mapping, "file"),
                      ("--calibration", calibration, "value"), ("--set", sets, "value"),
                      ("--experiment", experiment, "name"))
    with _outputs(v, force):
        written = importers.import_files(
            files, out, importers.parse_columns(columns) if columns else None,
            importers.parse_calibration(calibration), rate, mapping, experiment, title, force,
            sets)
    for path, log in written:
        runs = len(log.run_slices())
        v.result(f"wrote {path}: {log.n} samples at {log.attrs['sample_rate_hz']:g} Hz"
                 f"{f' in {runs} runs' if runs > 1 else ''}, signals {', '.join(log.signals)}")


EPILOG_SWEEP = """\b
Examples:
  fcls sweep study.toml -o study/
  fcls sweep -o tanh/ --compensator coulomb --grid compensator.tanh_gain=10,100,1000 \\
      --grid compensator.margin=0,2,4
  fcls sweep -o robust/ --compensator lugre1 --compensator coulomb --plants 200 \\
      --params params.toml --scheduler tcp://127.0.0.1:8786
Run again with the same spec and -o to resume: finished points are skipped.
"""


@main.command(epilog=EPILOG_SWEEP)
@verbosity_options
@click.argument("spec_file", required=False, type=click.Path(dir_okay=False, readable=False))
@click.option("-o", "--output", "study", required=True, type=OUT_DIR,
              help="Study directory: results.csv, results.h5, report.html, spec.json, journal.")
@click.option("--compensator", "compensators", multiple=True,
              metavar="[LABEL=]NAME[:KEY=VALUE,...]", help="Compensator (repeatable).")
@click.option("--grid", "grid", multiple=True, metavar="KEY=V1,V2,...",
              help="Swept key and its values (repeatable; SECTION.KEY of `fcls keys`).")
@click.option("--range", "ranges", multiple=True, metavar="KEY=LO:HI:N[:log]",
              help="Swept key over N values from LO to HI (repeatable).")
@click.option("--random", "random_n", type=int, default=None, metavar="N",
              help="N random settings of the swept keys instead of the grid.")
@click.option("--plants", type=int, default=None, metavar="N",
              help="Monte Carlo over N plants drawn from --params' uncertainties.")
@click.option("--params", "params_file", type=click.Path(dir_okay=False, readable=False),
              help="Identified PARAMS.toml (fcls identify): the plant and its uncertainties.")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE",
              help="A run key of every point (repeatable).")
@click.option("--seed", type=int, default=None, help="The study's seed (default 0).")
@click.option("--quantile", type=float, default=None, metavar="Q",
              help="Robust rule: best Q-quantile of the factor (default 0: worst case).")
@click.option("--workers", type=int, default=None, metavar="N",
              help="Local worker processes (default: the number of CPUs).")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT|local:N",
              help="Run on a Dask distributed scheduler (local:N starts a LocalCluster).")
@click.option("--force", is_flag=True, help="Start over in a directory holding another study.")
@click.pass_obj
def sweep(v, spec_file, study, compensators, grid, ranges, random_n, plants, params_file, sets,
          seed, quantile, workers, scheduler, force):
    """Run a study: many simulations reduced to a results table and a report.

    Each point is a compensator with a setting of the swept keys, on a scenario and a
    plant (drawn with --plants), against its PI-only run.
    """
    from fcls_cli.sweep import run as sweeprun
    from fcls_cli.sweep.spec import load_spec

    validate.nonempty(("SPEC_FILE", spec_file, "input"), ("-o", study, "dir"),
                      ("--compensator", compensators, "name"), ("--grid", grid, "value"),
                      ("--range", ranges, "value"), ("--params", params_file, "file"),
                      ("--set", sets, "value"), ("--scheduler", scheduler, "name"))
    validate.sweep_workers(workers, scheduler)
    spec = load_spec(spec_file, grid, ranges, random_n, plants, params_file, compensators, seed,
                     sets, quantile)
    with _outputs(v, force):
        outcome = sweeprun.run_sweep(spec, study, workers, scheduler, force, quiet=v.level < 0,
                                     spec_path=spec_file,
                                     fcls_command=shlex.join(["fcls", *sys.argv[1:]]))
    v.result(f"swept {outcome.total} points on {outcome.executor}: {outcome.ran} run, "
             f"{outcome.skipped} already done, {outcome.failed} failed, {outcome.seconds:.1f} s")
    v.result(f"report: {outcome.report}")


@main.command()
@verbosity_options
@click.argument("log", type=click.Path(readable=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_obj
def info(v, log, as_json):
    """Print a summary of a log: source, duration, signals with units and range, config.

    \b
    Example:
      fcls info run.h5
    """
    from fcls_cli import log as logmod

    validate.nonempty(("LOG", log, "input"))
    s = logmod.summary(logmod.read_log(log))
    if as_json:
        _echo(json.dumps(s, indent=2, sort_keys=True, default=str))
        return
    _echo(f"file:         {s['file']}")
    _echo(f"source:       {s['source']}")
    if s["title"]:
        _echo(f"title:        {s['title']}")
    _echo(f"producer:     {s['producer']}  created {s['created_utc']}")
    _echo(f"compensator:  {s['compensator']}")
    _echo(f"samples:      {s['samples']} at {s['sample_rate_hz']:g} Hz "
               f"({s['duration_s']:.3f} s)")
    _echo(f"runs:         {s['runs']}")
    if s["runs"] > 1:
        for r in s["run_table"]:
            src = f"  {r['file']} (t0 = {r['t0']:g} s)" if "file" in r else ""
            _echo(f"  run {r['run']:<3} samples {r['start']}:{r['stop']}{src}")
    if s["parent"]:
        _echo(f"parent:       {s['parent']}")
    _echo("signals:")
    for row in s["signals"]:
        _echo(f"  {row['name']:<24} {row['units']:<8} "
                   f"[{row['min']:.6g}, {row['max']:.6g}]")
    for ev in s["events"]:
        _echo(f"event:        t = {ev['t']:.4f} s: {ev['reason']}")
    _echo("config:")
    _echo(json.dumps(s["config"], indent=2, sort_keys=True))


@main.command()
def keys():
    """List every configuration section and key, with defaults and units.

    \b
    Example:
      fcls keys | grep compensator -A 40
    """
    from fcls_cli.config import PRESETS, describe_keys

    _echo(describe_keys())
    _echo("presets: " + ", ".join(f"{k} ({p['doc']})" for k, p in PRESETS.items()))


def entry():
    """The ``fcls`` program (``python -m fcls_cli`` too): :data:`main`, then, once the
    command has ended (its outputs in place, or nothing written), the process ends at
    once with the command's own status (:func:`interrupt.end`): a signal then ends it
    with that status too, never by the signal (status 143, 129) nor with a traceback
    from Python's shutdown, which is skipped.
    """
    from fcls_cli import interrupt

    try:
        main()
    except SystemExit as exc:
        interrupt.end(exc.code)
    interrupt.end(0)
