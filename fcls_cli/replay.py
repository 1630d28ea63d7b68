"""``fcls compensate``: replay a log offline at 1 kHz through each compensator.

Every replay runs the same PI settings and the log's own reference samples
through one plant: the identified one (``--params``) or, for a simulation log,
the plant the log was run with. So the compensators are compared fairly: only
the compensator differs between the replay logs.

A rig log states only what the rig's description says: its PI settings come from
the log's ``[controller]`` or ``--set controller.KEY=VALUE`` (never a preset's),
its stated sensors are used and the others are ideal, and every value assumed is
recorded in the replay log's ``config["replay"]``. Learning compensators train on
the log's own ``v_ref`` (whole periods, tiled), with the period detected from it or
given (``--period``); a learning compensator that cannot run or learns nothing is
reported "not run" (an error if it was asked for by name), never a silent zero.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcls_cli import interrupt, outputs, validate
from fcls_cli import log as logmod
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import (
    CONTROLLER,
    DISTURBANCES,
    SECTIONS,
    SENSORS,
    ConfigBuilder,
    build_section_named,
    check_plant,
    default_config,
)
from fcls_cli.errors import DataError, UsageError
from fcls_cli.health import learning_upturn, training_stop
from fcls_cli.loop import estimate_open_loop, simulate
from fcls_cli.metrics import median_bump
from fcls_cli.references import (
    MIN_PERIOD_SAMPLES,
    REFERENCES,
    ReferenceSignals,
    detect_period,
    integrate,
)
from fcls_cli.schema import apply_values, shown

DEFAULT_TRAIN_PERIODS = 150
# how friction drift (disturbances.drift) acts while a learning compensator trains:
# "start": not at all, the plant as it is at the start of the evaluation (the drift
# restarts there at +0 %); "same": the evaluation's drift law (its time constant, so a
# ramp reaches its end value after the evaluation's duration and stays there)
TRAIN_DRIFT = ("start", "same")
# early stopping of learning compensators: where the training's learning curve (the
# largest bump per period, running median of 5 periods: health.learning_upturn) ends
# more than STOP_TOLERANCE times above its minimum, the weights of the minimum's period
# are kept (the training is rerun to that period: the runs are deterministic) and the
# network does not learn in the evaluation (its learning rate 0 there): learning on from
# the kept weights repeats the training's divergence (a held-out lfffc on a triangle: the
# curve 25.5 x its minimum, the evaluation's bump per period +54 % from the kept weights)
STOP_TOLERANCE = 1.1
# controller keys a rig log (or --set) must state: they define the loop being replayed
PI_REQUIRED = ("K", "tau_I", "anti_windup", "u_min", "u_max")
# controller keys that may default (with a printed note): the plain PI, no delay
PI_ASSUMABLE = ("tame_I", "delay")


@dataclass
class Variant:
    """One compensator to replay: a label (file name) and its settings."""

    label: str
    name: str
    overrides: dict


def parse_variant(spec):
    """Parse ``NAME``, ``NAME:KEY=VALUE,...`` or ``LABEL=NAME:KEY=VALUE,...``.

    A ``KEY`` is a key of the compensator, or ``SECTION.KEY`` of a run section for
    this variant only (for example ``controller.comp_rate=20``).

    Examples
    --------
    >>> parse_variant("coulomb-all=coulomb:tanh_gain=4,margin=4").label
    'coulomb-all'
    """
    text = spec.strip()
    label = None
    head, _, opts = text.partition(":")
    if "=" in head:
        label, head = head.split("=", 1)
        if not label.strip():
            raise UsageError(f"--compensator {shown(spec)}: empty label before '='")
    name = head.strip()
    if name not in COMPENSATORS:
        raise UsageError(f"unknown compensator {shown(name)}; valid: {', '.join(COMPENSATORS)}")
    overrides = {}
    if opts:
        for item in opts.split(","):
            if "=" not in item:
                raise UsageError(f"--compensator {spec!r}: expected KEY=VALUE after ':'")
            k, v = item.split("=", 1)
            overrides[k.strip()] = v.strip()
    label = (label or name).strip()
    if not label or any(c in label for c in "/\\\0") or label.startswith(".") \
            or any(not c.isprintable() for c in label):  # a file name and a table cell
        raise UsageError(f"--compensator {shown(spec)}: invalid label {shown(label)} (a "
                         "label names the replay's file: printable, no '/', not starting "
                         "with '.')")
    return Variant(label, name, overrides)


def default_variants():
    """Every compensator with its defaults (``none`` first)."""
    return [Variant(name, name, {}) for name in COMPENSATORS]


def is_rig(log):
    """Whether ``log`` is a rig import (its config states only what the rig said)."""
    return log.attrs.get("source") == "rig"


def _set_keys(sets, section):
    """The keys of ``section`` given by ``--set SECTION.KEY=VALUE``."""
    out = set()
    for s in sets:
        lhs = s.partition("=")[0].strip()
        sec, _, key = lhs.partition(".")
        if sec == section:
            out.add(key.strip())
    return out


def base_config(log, params_file=None, sets=(), require_pi=True):
    """The replay configuration: the log's PI and sensors, the given or logged plant.

    A simulation log's sections overlay the defaults (``fcls2001``). A rig log must
    state its PI settings (``PI_REQUIRED``, from its ``[controller]`` or ``--set``;
    ``require_pi=False`` for open-loop estimation, which runs no PI): the rest of
    ``[controller]``, its unstated sensors (ideal) and disturbances (none) are
    assumed and listed in ``cfg["replay"]["assumed"]``.
    """
    where = str(log.path)
    cfg = default_config()
    logged = log.config or {}
    rig = is_rig(log)
    stated = {}
    for section, params in SECTIONS.items():
        values = logged.get(section)
        if isinstance(values, dict):
            known = {k: v for k, v in values.items() if k in {p.name for p in params}}
            stated[section] = set(known)
            try:
                apply_values(section, cfg[section], known, params, where)
            except UsageError as exc:
                raise DataError(f"{where}: config [{section}] is invalid: {exc}") from None
    if "seed" in logged and isinstance(logged["seed"], int):
        cfg["seed"] = logged["seed"]
    if isinstance(logged.get("preset"), str):
        cfg["preset"] = logged["preset"]  # the replayed log's preset, not the default's
    if params_file is not None:
        b = ConfigBuilder()
        b.load_params(params_file)
        for key in ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Km"):
            cfg["plant"][key] = b.cfg["plant"][key]
        for key in ("Fc_pos", "Fc_neg", "Fs_pos", "Fs_neg", "vs_pos", "vs_neg", "sigma2_pos",
                    "sigma2_neg"):
            cfg["plant"][key] = b.cfg["plant"].get(key)
    elif rig or "plant" not in logged:
        raise UsageError(f"{where}: a rig log has no plant; run `fcls identify` and pass "
                         "--params PARAMS.toml")
    assumed = {}
    if rig:
        given = {sec: stated.get(sec, set()) | _set_keys(sets, sec)
                 for sec in ("controller", "sensors", "disturbances")}
        missing = [k for k in PI_REQUIRED if k not in given["controller"]]
        if missing and require_pi:
            keys = ", ".join(f"controller.{k}" for k in missing)
            raise UsageError(f"{where}: the log does not state the rig's PI settings {keys}: "
                             f"give them with --set controller.{missing[0]}=... or in the "
                             "import mapping's [controller]")
        for sec, params in (("controller", CONTROLLER), ("sensors", SENSORS),
                            ("disturbances", DISTURBANCES)):
            if sec == "controller" and not require_pi:
                continue  # open-loop estimation runs no PI
            for p in params:
                if p.name not in given[sec]:
                    assumed[f"{sec}.{p.name}"] = cfg[sec][p.name]
    try:
        check_plant(cfg["plant"])
    except UsageError as exc:
        raise DataError(f"{where}: {exc}") from None
    cfg["run"]["sample_rate_hz"] = float(log.attrs["sample_rate_hz"])
    cfg["run"]["duration"] = log.n / cfg["run"]["sample_rate_hz"]
    parent_ref = dict((log.config or {}).get("reference") or {})  # before it is replaced
    cfg["reference"] = {"name": "log", "file": str(log.path)}
    b = ConfigBuilder()
    b.cfg = cfg
    for s in sets:
        section = s.split(".", 1)[0]
        if section in SECTIONS:
            b.set(s)
    replay = {"parent": {"path": str(log.path), "source": log.attrs.get("source", "")}}
    if parent_ref.get("name") not in (None, "log"):  # the generator the log was made with
        replay["parent"]["reference"] = parent_ref
    if params_file is not None:
        replay["params"] = {"path": str(params_file), "sha256": logmod.sha256(params_file)}
    if rig:
        replay["assumed"] = assumed
    b.cfg["replay"] = replay
    return b.cfg


def assumed_notes(cfg, where):
    """Printed notes on what a rig log's replay assumed (``cfg["replay"]["assumed"]``)."""
    assumed = (cfg.get("replay") or {}).get("assumed") or {}
    notes = []
    pi = [f"controller.{k} = {_show(assumed[f'controller.{k}'])}" for k in PI_ASSUMABLE
          if f"controller.{k}" in assumed]
    if pi:
        notes.append(f"{where}: the log does not state {', '.join(pi)}: assumed (plain PI, no "
                     "delay); give them with --set controller.KEY=VALUE")
    ideal = [k.split(".", 1)[1] for k in assumed if k.startswith("sensors.")]
    if ideal and len(ideal) == len(SENSORS):
        notes.append(f"{where}: the log states no sensors: all ideal")
    elif ideal:
        notes.append(f"{where}: sensors not stated by the log are ideal: {', '.join(ideal)}")
    if "signals.u_fb" in assumed:
        notes.append(f"{where}: the log has no u_fb: the compensators learn from "
                     f"{assumed['signals.u_fb']}")
    return notes


def _show(value):
    if isinstance(value, bool):
        return str(value).lower()
    return f"{value:g}" if isinstance(value, int | float) else str(value)


def select_run(log, run=None):
    """``(log of the chosen run, run number or None, number of runs)``.

    A log holding several runs (``Log.runs``) needs ``run`` (1-based); a log of one
    run takes ``run`` None or 1.
    """
    runs = getattr(log, "runs", None)
    n_runs = len(runs) if runs else 1
    where = log.path
    if run is not None and run < 1:
        raise UsageError(f"--run {run}: runs are numbered from 1")
    if n_runs > 1 and run is None:
        raise UsageError(f"{where}: the log holds {n_runs} runs; choose one with --run N "
                         f"(1 to {n_runs})")
    if run is not None and run > n_runs:
        raise UsageError(f"{where}: --run {run}: the log holds {n_runs} "
                         f"run{'s' if n_runs != 1 else ''}")
    if n_runs == 1:
        return log, run, n_runs
    split = getattr(log, "split_runs", None)
    sub = split()[run - 1] if callable(split) else _slice_run(log, runs[run - 1])
    sub.path = log.path
    return sub, run, n_runs


def _slice_run(log, spec):
    """One run of ``log`` given as ``(start, stop)``, a slice, or a mapping/object with
    ``start`` and ``stop`` sample indices."""
    if isinstance(spec, slice):
        sl = spec
    elif isinstance(spec, dict):
        sl = slice(int(spec["start"]), int(spec["stop"]))
    elif hasattr(spec, "start") and hasattr(spec, "stop"):
        sl = slice(int(spec.start), int(spec.stop))
    else:
        a, b = spec
        sl = slice(int(a), int(b))
    sig = {k: np.asarray(v)[sl] for k, v in log.signals.items()}
    return logmod.Log(attrs=dict(log.attrs), signals=sig, units=dict(log.units),
                      config=log.config, path=log.path)


def log_reference(log, period=None):
    """The log's reference samples as ReferenceSignals (x_ref, a_ref derived if absent),
    with ``period`` as its period."""
    log.require(["v_ref"], "to replay the reference")
    s = log.signals
    dt = 1.0 / float(log.attrs["sample_rate_hz"])
    v = np.asarray(s["v_ref"], dtype=float)
    x = np.asarray(s["x_ref"], float) if "x_ref" in s else integrate(v, dt)
    a = np.asarray(s["a_ref"], float) if "a_ref" in s else np.gradient(v, dt)
    return ReferenceSignals(v, x, a, np.zeros_like(v), "velocity", period)


def replay_period(log, stated=None):
    """``(period in s or None, where it came from, why there is none)``.

    ``stated`` (``--period``) wins; a simulation log whose reference is a periodic
    generator has that generator's exact period; otherwise the period is detected
    from ``v_ref`` (:func:`fcls_cli.references.detect_period`).
    """
    dt = 1.0 / float(log.attrs["sample_rate_hz"])
    if stated is not None:
        if not (math.isfinite(stated) and stated > 0.0):
            raise UsageError(f"--period {stated!r}: must be a positive number of seconds")
        if stated / dt < MIN_PERIOD_SAMPLES:
            raise UsageError(f"--period {stated:g}: shorter than {MIN_PERIOD_SAMPLES} samples "
                             f"at {1.0 / dt:g} Hz")
        if stated > log.duration:
            raise UsageError(f"--period {stated:g}: longer than the log ({log.duration:g} s)")
        return float(stated), "--period", None
    gen = _generator(log)
    if gen is not None:
        gen_ref, values = gen
        p = gen_ref.build(values, np.arange(2) * dt).period
        if p:
            return float(p), f"the log's {gen_ref.name} generator", None
    if "v_ref" not in log.signals:
        return None, "", "the log has no v_ref"
    p, reason = detect_period(log.signals["v_ref"], dt)
    return p, "detected from v_ref", reason


def _generator(log):
    """``(reference generator, its values)`` of a simulation log, or None.

    A rig log's ``reference.name`` is an identification experiment or ``log``, never
    a generator with the logged settings, so it has none.
    """
    if is_rig(log):
        return None
    logged_ref = (log.config or {}).get("reference", {})
    gen = REFERENCES.get(logged_ref.get("name", ""))
    if gen is None or gen.name == "log":
        return None
    return gen, {p.name: logged_ref.get(p.name, p.default) for p in gen.params}


def training_reference(log, ref, periods):
    """``periods`` motion periods of the log's reference.

    A simulation log's own generator where it names one; otherwise (a rig log) the
    log's ``v_ref`` itself: its whole periods, tiled.
    """
    if not ref.period:
        raise DataError(f"{log.path}: v_ref is not periodic; cannot train for whole periods "
                        "(use --period, --weights or --train-periods 0)")
    dt = 1.0 / float(log.attrs["sample_rate_hz"])
    n_train = int(round(periods * ref.period / dt))
    gen = _generator(log)
    if gen is not None:
        return gen[0].build(gen[1], np.arange(n_train) * dt)
    whole = int(len(ref.v_ref) * dt // ref.period)
    if whole < 1:
        raise DataError(f"{log.path}: shorter than one reference period ({ref.period:g} s)")
    n_base = min(int(round(whole * ref.period / dt)), len(ref.v_ref))
    v = np.resize(ref.v_ref[:n_base], n_train)
    a = np.resize(ref.a_ref[:n_base], n_train)
    return ReferenceSignals(v, integrate(v, dt), a, np.zeros_like(v), ref.mode, ref.period)


def training_source(log, ref):
    """What a learning compensator trains on, in words (recorded with the training)."""
    gen = _generator(log)
    if gen is not None:
        return f"the log's {gen[0].name} generator"
    whole = int(log.duration // ref.period) if ref.period else 0
    return f"the logged v_ref ({whole} whole periods of {ref.period:.6g} s, tiled)"


def variant_config(base, variant, sets):
    """``base`` with the variant's compensator and its ``--set`` keys applied."""
    cfg = copy.deepcopy(base)
    run_keys = {k: v for k, v in variant.overrides.items() if "." in k}
    values = {"name": variant.name,
              **{k: v for k, v in variant.overrides.items() if "." not in k}}
    if run_keys:  # SECTION.KEY=VALUE in a variant: run settings of this variant only
        b = ConfigBuilder()
        b.cfg = cfg
        for k, v in run_keys.items():
            if k.split(".", 1)[0] not in SECTIONS:
                raise UsageError(f"--compensator {variant.label}: {k}: only run sections "
                                 f"({', '.join(SECTIONS)}) take SECTION.KEY")
            b.set(f"{k}={v}")
    params = {p.name for p in COMPENSATORS[variant.name].params}
    for s in sets:
        lhs, _, value = s.partition("=")
        section, _, key = lhs.partition(".")
        if section in ("compensator", variant.label, variant.name) and key in params:
            values.setdefault(key, value)
    cfg["compensator"] = build_section_named("compensator", values, variant.name, COMPENSATORS,
                                             lambda c: c.params)
    return cfg


def check_sets(sets, variants):
    """Every ``--set`` must name a run section or a key of some selected compensator."""
    for s in sets:
        lhs, eq, _ = s.partition("=")
        section, dot, key = lhs.partition(".")
        if not eq or not dot:
            raise UsageError(f"--set {s!r}: expected SECTION.KEY=VALUE")
        if section in SECTIONS:
            continue
        targets = [v for v in variants if section in ("compensator", v.label, v.name)]
        if not targets:
            raise UsageError(f"--set {s!r}: no selected compensator is called {section!r}")
        if not any(key in {p.name for p in COMPENSATORS[v.name].params} for v in targets):
            valid = sorted({p.name for v in targets for p in COMPENSATORS[v.name].params})
            raise UsageError(f"unknown key {lhs}; valid keys: {', '.join(valid) or '(none)'}")


@dataclass
class ReplayOutcome:
    """What one replay produced (the log itself is on disk, not kept in memory)."""

    label: str
    name: str
    path: Path
    training: dict
    events: list
    median_bump: float | None
    flags: list = None  # failed health checks (as ``fcls report`` judges the run)
    factor: float | None = None  # the baseline's (``none``'s) median bump / this run's
    marks: list = None  # "flagged", "baseline flagged": why the factor is no result

    def __post_init__(self):
        self.flags = list(self.flags or [])
        self.marks = list(self.marks or [])


class ReplayOutcomes(list):
    """The :class:`ReplayOutcome` of each replay written, plus what did not run.

    Attributes
    ----------
    not_run : dict
        Label -> reason, for each compensator that was not run (or learned nothing).
    notes : list of str
        What was assumed or detected (the period of ``v_ref``, a rig's unstated keys).
    period : float or None
        The reference period used, s.
    """

    def __init__(self, items=(), not_run=None, notes=None, period=None, factors=False):
        super().__init__(items)
        self.not_run = dict(not_run or {})
        self.notes = list(notes or [])
        self.period = period
        if factors:
            self._factors()

    def _factors(self):
        """Each run's factor against ``none``, marked as ``fcls report`` marks it."""
        base = next((o for o in self if o.label == "none"), None)
        if base is None or not base.median_bump:
            return
        for o in self:
            if o.median_bump and not o.events:
                o.factor = base.median_bump / o.median_bump
                o.marks = (["flagged"] if o.flags else []) + (
                    ["baseline flagged"] if base.flags and o is not base else [])


def compensate(log_path, out_dir, variants=None, params_file=None, sets=(),
               train_periods=DEFAULT_TRAIN_PERIODS, weights=None, open_loop=False, force=False,
               progress=None, period=None, run=None, train_drift="start", early_stop=True):
    """Replay ``log_path`` through each compensator; write ``out_dir/<label>.h5``.

    Parameters
    ----------
    log_path : path-like
        The log to replay (needs ``v_ref``; ``u_fb`` too with ``open_loop``).
    out_dir : path-like
        Output directory (created if its parent exists).
    variants : list of Variant, optional
        Default: every compensator; ``none`` is always included (closed loop). A
        learning compensator asked for here that cannot run is an error; one of the
        default set is reported "not run".
    params_file : path-like, optional
        Identified plant (``[plant]`` table); required for rig logs.
    sets : sequence of str
        ``SECTION.KEY=VALUE``: run sections (sensors, controller, ...), or
        ``compensator.KEY`` / ``NAME.KEY`` / ``LABEL.KEY`` for compensators. A rig
        log's PI settings that the log does not state must be given here.
    train_periods : int
        Reference periods a learning compensator trains for before the replay.
    weights : path-like, optional
        A log whose ``/compensator/state`` holds learned weights to start from.
    open_loop : bool
        Run each compensator on the logged signals with no plant instead.
    period : float, optional
        The reference period in s (default: the generator's, or detected from v_ref).
    run : int, optional
        Which run (1-based) of a log that holds several.
    train_drift : str
        ``"start"``: learning compensators train without the friction drift, on the
        plant as it is when the evaluation starts; ``"same"``: under the evaluation's
        drift law (``TRAIN_DRIFT``).
    early_stop : bool
        Keep a learning compensator's weights of its best training period where the
        training ends more than ``STOP_TOLERANCE`` times worse.

    Returns
    -------
    ReplayOutcomes
    """
    log_path = Path(log_path)
    n_logged = logmod.sample_count(log_path) if log_path.is_file() else None
    if n_logged is not None:  # before the log is read: its size alone may be too much
        validate.compensate_estimate(n_logged, 0)
    full = logmod.read_log(log_path)
    log, run_no, n_runs = select_run(full, run)
    explicit = bool(variants)
    variants = list(variants) if variants else default_variants()
    taken = [v for v in variants if v.label == "none" and (v.name != "none" or v.overrides)]
    if taken:  # the baseline's label: the PI-only replay would silently be this one
        raise UsageError(f"--compensator {taken[0].label}={taken[0].name}: the label 'none' is "
                         "the PI-only baseline's; choose another label")
    if not open_loop and "none" not in [v.label for v in variants]:
        variants.insert(0, Variant("none", "none", {}))
    labels = [v.label for v in variants]
    dup = {x for x in labels if labels.count(x) > 1}
    if dup:
        raise UsageError(f"--compensator: label {sorted(dup)[0]!r} given twice; name variants "
                         "LABEL=NAME:KEY=VALUE")
    check_sets(sets, variants)
    if train_periods < 0:
        raise UsageError("--train-periods must be >= 0")
    if train_drift not in TRAIN_DRIFT:
        raise UsageError(f"--train-drift {train_drift!r}: choose one of {', '.join(TRAIN_DRIFT)}")
    outputs.check_output_dir(out_dir)  # before Path(): an empty name is not "."
    out_dir = Path(out_dir)
    targets = {v.label: out_dir / f"{v.label}.h5" for v in variants}
    if out_dir.is_dir():
        outputs.plan(targets.values(), [log_path, params_file, weights], force, [out_dir])
    else:  # created below: only the names can be checked now
        for t in targets.values():
            outputs.check_name_length(t, out_dir.parent)
    if open_loop:
        log.require(["v_ref", "x_m", "v_m", "u"], "by --open-loop")
    base = base_config(log, params_file, sets, require_pi=not open_loop)
    if open_loop and "u_fb" not in log.signals:
        base.setdefault("replay", {}).setdefault("assumed", {})["signals.u_fb"] = (
            "u - u_comp" if "u_comp" in log.signals else "u")
    log.require(["v_ref"], "to replay the reference")
    ref_period, period_from, no_period = replay_period(log, period)
    ref = log_reference(log, ref_period)
    sha = logmod.sha256(log_path)
    base["replay"]["parent"].update({"sha256": sha, "run": run_no, "runs": n_runs})
    run_files = getattr(full, "run_files", None)
    if run_no is not None and n_runs > 1 and run_files and len(run_files) >= run_no:
        base["replay"]["parent"]["run_file"] = run_files[run_no - 1]
    base["replay"]["period"] = {"s": ref_period, "from": period_from, "reason": no_period}
    base["replay"]["open_loop"] = bool(open_loop)
    not_run = {}
    base["replay"]["not_run"] = not_run
    notes = assumed_notes(base, log_path)
    learning = [v for v in variants if COMPENSATORS[v.name].family == "learning"]
    n_train = (train_periods * ref_period * float(log.attrs["sample_rate_hz"])
               if learning and ref_period and train_periods > 0 and not open_loop else 0)
    validate.compensate_estimate(log.n, n_train)
    if learning:
        notes.append(f"reference period {ref_period:.6g} s ({period_from})" if ref_period
                     else f"no reference period: {no_period}")
    saved = None
    if weights is not None:
        wlog = logmod.read_log(weights)
        if not wlog.state:
            raise DataError(f"{weights}: holds no compensator state (/compensator/state)")
        saved = (wlog.state, {"weights_from": str(weights), "sha256": logmod.sha256(weights)})
    cfgs = {v.label: variant_config(base, v, sets) for v in variants}
    for i, cfg in enumerate(cfgs.values()):
        cfg["replay"]["not_run"] = not_run  # one record, complete in the logs written last
        cfg["replay"]["order"] = i  # the command's order: a report of the directory keeps it

    def refuse(v, reason):
        if explicit:
            raise DataError(f"{log_path}: {v.label} cannot run: {reason}")
        not_run[v.label] = reason

    for v in variants:
        cfg = cfgs[v.label]
        if v in learning:
            reason = learning_obstacle(cfg, ref, train_periods, open_loop, saved, no_period)
            if reason:
                refuse(v, reason)
                continue
        comp = COMPENSATORS[v.name](cfg["compensator"], cfg["plant"], 1.0 / cfg["run"][
            "sample_rate_hz"], ref.period)
        if v in learning and saved is not None:  # the saved weights fit this network
            try:
                comp.load_state(saved[0])
            except UsageError as exc:
                raise DataError(f"{weights}: {exc} (--weights for {v.label})") from None
        comp.pack()  # validate before anything runs
    # training first: a learning compensator that learns nothing is known before any
    # replay is written, so every replay log records what did not run
    trained = {}
    for v in learning:
        if v.label in not_run:
            continue
        interrupt.check()
        state, training, curve = _train(log, ref, v, cfgs[v.label], saved, train_periods,
                                        open_loop, train_drift, early_stop)
        reason = _learned_nothing(state, training)
        if reason:
            refuse(v, reason)
            continue
        trained[v.label] = (state, training, curve)
    parent = json.dumps({"path": str(log_path), "sha256": sha}, sort_keys=True)
    created = not out_dir.exists()
    try:
        out_dir.mkdir(exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out_dir}: cannot create the directory ({exc.strerror})") from None
    done = {}
    tx = outputs.Transaction(force)
    if created:
        tx.made_dir(out_dir)  # removed again unless the replays are put in place
    # learning compensators first, so that the rest record any whose replay output is 0
    order = [v for v in learning if v.label in trained] + [v for v in variants
                                                            if v not in learning]
    try:
        for v in order:
            interrupt.check()
            cfg, target = cfgs[v.label], targets[v.label]
            state, training, curve = trained.get(v.label, (None, {}, {}))
            if isinstance(training.get("early_stop"), dict):
                # the rate it trained with, for the record (the replay's config has 0)
                training["early_stop"]["learning_rate"] = cfg["compensator"].get(
                    "learning_rate")
                cfg = frozen(cfg)
            result = _replay_one(log, ref, v, cfg, state, curve, open_loop, progress)
            if v in learning and not np.any(result.signals["u_comp"] != 0.0):
                del result
                refuse(v, "its output u_comp is identically 0 over the replay")
                continue
            result.attrs["parent"] = parent
            if training:
                result.attrs["training"] = json.dumps(training, sort_keys=True,
                                                      default=_json_safe)
            flags = [] if open_loop else _health_flags(result, target)
            logmod.write_log_staged(tx, result, target)
            done[v.label] = ReplayOutcome(v.label, v.name, target, training, result.events,
                                          median_bump(result.metrics()), flags)
            del result
        interrupt.check()
        outcomes = ReplayOutcomes([done[v.label] for v in variants if v.label in done],
                                  not_run, notes, ref.period, factors=not open_loop)
        tx.commit()  # all or nothing under the final names
    finally:
        tx.discard()
        if created and out_dir.is_dir() and not any(out_dir.iterdir()):
            out_dir.rmdir()
    return outcomes


def _health_flags(result, target):
    """The failed health checks of a replay (``fcls report``'s, default options)."""
    from fcls_cli.health import failures
    from fcls_cli.report.data import log_health

    try:
        return failures(log_health(result, path=target)[0])
    except DataError:
        return []


def learning_obstacle(cfg, ref, train_periods, open_loop, saved, no_period):
    """Why a learning compensator cannot run on this reference, or None."""
    comp = cfg["compensator"]
    trains = train_periods > 0 and not open_loop
    if ref.period:
        return None
    why = no_period or "v_ref has no period"
    if trains:
        return (f"it trains for whole periods of v_ref and {why}; give the period with "
                "--period S, or start from --weights with --train-periods 0")
    if comp.get("learning") == "offline" and not comp.get("period"):
        return (f"offline learning needs the reference period and {why}; give it with "
                "--period S")
    return None


def training_drift(train_cfg, eval_duration, train_drift):
    """Set the training run's drift (``TRAIN_DRIFT``); the words for the record, or None
    where the plant does not drift."""
    dist = train_cfg["disturbances"]
    if dist.get("drift", "none") == "none" or not dist.get("drift_amount"):
        return None
    if train_drift == "start":
        dist["drift"] = "none"
        return ("without the drift: the plant as at the start of the evaluation, where the "
                "drift restarts at +0 %")
    if dist.get("drift_tau", 0.0) <= 0.0:
        dist["drift_tau"] = eval_duration  # a ramp's default: the evaluation's duration
    return (f"under the evaluation's drift ({dist['drift']}, {dist['drift_amount']:+g} with "
            f"time constant {dist['drift_tau']:g} s from the start of training)")


def _train(log, ref, variant, cfg, saved, train_periods, open_loop, train_drift="start",
           early_stop=True):
    """Train one learning compensator: ``(state, training record, learning curve)``."""
    training, curve = {}, {}
    state = None
    if saved is not None:
        state = saved[0]
        training.update(saved[1])
    if train_periods > 0 and not open_loop:
        train_ref = training_reference(log, ref, train_periods)
        train_cfg = copy.deepcopy(cfg)
        drift = training_drift(train_cfg, cfg["run"]["duration"], train_drift)
        if drift:
            training["drift"] = drift
        train_cfg["run"]["duration"] = len(train_ref.v_ref) / cfg["run"]["sample_rate_hz"]
        trained = simulate(train_cfg, reference=train_ref, comp_state=state)
        state = trained.state
        training["train_periods"] = train_periods
        training["trained_on"] = training_source(log, ref)
        training["period"] = ref.period
        training["training_events"] = trained.events
        curve = {f"train_{k}": v for k, v in trained.analysis.items()}
        del trained
        halted = training_stop(training, ref.period)
        if halted is not None:
            training["stopped"] = {"t": halted[0], "period": halted[1], "reason": halted[2]}
        stop = (_early_stop(curve, ref.period, train_periods, halted is not None)
                if early_stop else None)
        if stop is not None:
            best, index, ratio = stop
            start = saved[0] if saved else None
            if best > 0:
                best_ref = training_reference(log, ref, best)
                train_cfg["run"]["duration"] = (len(best_ref.v_ref)
                                                / cfg["run"]["sample_rate_hz"])
                state = simulate(train_cfg, reference=best_ref, comp_state=start).state
            else:
                state = start  # the untrained network (or the loaded weights)
            kept = (f"the weights after {best} of {train_periods} periods are kept" if best
                    else "the untrained network (period 0) is kept" + (
                        ", the loaded weights" if saved else ""))
            if halted is not None:
                why = (f"the training stopped at t = {halted[0]:.3f} s (period "
                       f"{halted[1]}: {halted[2]}); its best period came before")
            else:
                why = (f"the learning curve ended {ratio:.3g} x above its minimum (more "
                       f"than {STOP_TOLERANCE:g} x)")
            training["early_stop"] = {
                "periods": best, "curve_index": index, "end_ratio": ratio,
                "rule": f"{why}: {kept}, not learning in the evaluation"}
    training.setdefault("train_periods", 0)
    return state, training, curve


def frozen(cfg):
    """``cfg`` with the learning compensator's learning off (``learning_rate = 0``): an
    early-stopped network is evaluated with the weights kept, not learning on from them."""
    out = copy.deepcopy(cfg)
    out["compensator"]["learning_rate"] = 0.0
    return out


def _early_stop(curve, period, train_periods, stopped=False):
    """``(periods, curve index, end / minimum)`` where early stopping applies, or None.

    ``periods`` may be 0: the untrained network was best (the first period's bump,
    made before any learning, is the curve's minimum). A training that ``stopped``
    early (the safeguard) always falls back to its best period: to the curve's
    minimum (smoothed where the curve is long enough, else raw), or to period 0
    where no period was completed.
    """
    if not period:
        return None
    bumps, times = curve.get("train_period_bump"), curve.get("train_period_t")
    if bumps is None or times is None or not len(bumps):
        return (0, None, float("inf")) if stopped else None
    up = learning_upturn(bumps)
    if up is None or up[0] <= STOP_TOLERANCE:
        if not stopped:
            return None
        c = np.asarray(bumps, float)
        if up is None:
            if not np.any(np.isfinite(c)):
                return 0, None, float("inf")
            index = int(np.nanargmin(c))
            ratio = float(c[-1] / c[index]) if c[index] > 0 else float("inf")
            up = (ratio, index + 1)
    index = up[1] - 1
    # the bump of period k is made by the weights learned in the k periods before it
    best = max(0, int(round(float(times[index]) / period - 0.5)))
    if best >= train_periods:
        return None
    return best, index, up[0]


def training_summary(training):
    """What a learning compensator's training did, in words (console and report):
    ``trained 150 periods``, the early stop, a training stopped by the safeguard."""
    if not training or not training.get("train_periods"):
        return ""
    n = training["train_periods"]
    halted = training.get("stopped")
    if isinstance(halted, dict):
        text = (f"training of {n} periods stopped at t = {halted['t']:.3f} s (period "
                f"{halted.get('period')}: {halted.get('reason')})")
    else:
        text = f"trained {n} periods"
    stop = training.get("early_stop")
    if isinstance(stop, dict):
        text += (f", early stopping: the weights after {stop['periods']} kept" if
                 stop.get("periods") else ", early stopping: the untrained network kept")
        text += ", not learning in the evaluation"
    return text


def _learned_nothing(state, training):
    """Why a trained (or loaded) network is no compensator: its weights are all 0, or
    early stopping kept the untrained network (which does not learn in the evaluation)."""
    stop = training.get("early_stop")
    if isinstance(stop, dict) and not stop.get("periods") and not training.get("weights_from"):
        return (f"early stopping kept the untrained network ({stop.get('rule', '')}), and an "
                "early-stopped network does not learn in the evaluation: nothing to evaluate "
                "(--no-early-stop trains to the end and learns on)")
    if not state or "weights" not in state:
        return None
    if np.any(np.asarray(state["weights"]) != 0.0):
        return None
    if training.get("train_periods"):
        return (f"after training for {training['train_periods']} periods every weight is 0 "
                "(the network learned nothing)")
    return f"every weight loaded from {training.get('weights_from', '--weights')} is 0"


def _replay_one(log, ref, variant, cfg, state, learning_curve, open_loop, progress):
    """Replay one variant (from a trained ``state`` for learning compensators)."""
    if open_loop:
        signals = log.signals
        if "u_fb" not in signals:  # a rig log without it: the applied u less the rig's u_comp
            signals = dict(signals)
            signals["u_fb"] = signals["u"] - signals.get("u_comp", 0.0)
        result = estimate_open_loop(cfg, signals, ref, label=variant.label,
                                    title=log.attrs.get("title") or "")
    else:
        result = simulate(cfg, reference=ref, comp_state=state, label=variant.label,
                          title=log.attrs.get("title") or "", progress=progress)
        result.attrs["source"] = "replay"
    for key, data in learning_curve.items():  # the learning curve: bump per training period
        result.analysis[key] = data
        result.analysis_units[key] = "s" if key.endswith("_t") else "rad/s"
    return result


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    return str(obj)
