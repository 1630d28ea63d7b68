"""``fcls compensate``: replay a log offline at 1 kHz through each compensator.

Every replay runs the same PI settings and the log's own reference samples
through one plant: the identified one (``--params``) or, for a simulation log,
the plant the log was run with. So the compensators are compared fairly: only
the compensator differs between the replay logs.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcls_cli import interrupt
from fcls_cli import log as logmod
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import (
    SECTIONS,
    ConfigBuilder,
    build_section_named,
    check_plant,
    default_config,
)
from fcls_cli.errors import DataError, UsageError
from fcls_cli.loop import estimate_open_loop, simulate
from fcls_cli.metrics import median_bump
from fcls_cli.references import REFERENCES, ReferenceSignals, integrate
from fcls_cli.schema import apply_values

DEFAULT_TRAIN_PERIODS = 150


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
    name = head.strip()
    if name not in COMPENSATORS:
        raise UsageError(f"unknown compensator {name!r}; valid: {', '.join(COMPENSATORS)}")
    overrides = {}
    if opts:
        for item in opts.split(","):
            if "=" not in item:
                raise UsageError(f"--compensator {spec!r}: expected KEY=VALUE after ':'")
            k, v = item.split("=", 1)
            overrides[k.strip()] = v.strip()
    label = (label or name).strip()
    if not label or any(c in label for c in "/\\\0") or label.startswith("."):
        raise UsageError(f"--compensator {spec!r}: invalid label {label!r}")
    return Variant(label, name, overrides)


def default_variants():
    """Every compensator with its defaults (``none`` first)."""
    return [Variant(name, name, {}) for name in COMPENSATORS]


def base_config(log, params_file=None, sets=()):
    """The replay configuration: the log's PI and sensors, the given or logged plant."""
    where = str(log.path)
    cfg = default_config()
    logged = log.config or {}
    for section, params in SECTIONS.items():
        values = logged.get(section)
        if isinstance(values, dict):
            known = {k: v for k, v in values.items() if k in {p.name for p in params}}
            try:
                apply_values(section, cfg[section], known, params, where)
            except UsageError as exc:
                raise DataError(f"{where}: config [{section}] is invalid: {exc}") from None
    if "seed" in logged and isinstance(logged["seed"], int):
        cfg["seed"] = logged["seed"]
    if params_file is not None:
        b = ConfigBuilder()
        b.load_params(params_file)
        for key in ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Km"):
            cfg["plant"][key] = b.cfg["plant"][key]
        for key in ("Fc_pos", "Fc_neg", "Fs_pos", "Fs_neg", "vs_pos", "vs_neg", "sigma2_pos",
                    "sigma2_neg"):
            cfg["plant"][key] = b.cfg["plant"].get(key)
    elif log.attrs.get("source") == "rig" or "plant" not in logged:
        raise UsageError(f"{where}: a rig log has no plant; run `fcls identify` and pass "
                         "--params PARAMS.toml")
    try:
        check_plant(cfg["plant"])
    except UsageError as exc:
        raise DataError(f"{where}: {exc}") from None
    cfg["run"]["sample_rate_hz"] = float(log.attrs["sample_rate_hz"])
    cfg["run"]["duration"] = log.n / cfg["run"]["sample_rate_hz"]
    cfg["reference"] = {"name": "log", "file": str(log.path)}
    b = ConfigBuilder()
    b.cfg = cfg
    for s in sets:
        section = s.split(".", 1)[0]
        if section in SECTIONS:
            b.set(s)
    return b.cfg


def log_reference(log):
    """The log's reference samples as ReferenceSignals (x_ref, a_ref derived if absent)."""
    log.require(["v_ref"], "to replay the reference")
    return REFERENCES["log"].build({}, log.signals["t"], log.signals)


def training_reference(log, ref, periods):
    """``periods`` motion periods of the log's reference (generator if known, else tiled)."""
    if not ref.period:
        raise DataError(f"{log.path}: v_ref is not periodic; cannot train for whole periods "
                        "(use --weights or --train-periods 0)")
    dt = 1.0 / float(log.attrs["sample_rate_hz"])
    logged_ref = (log.config or {}).get("reference", {})
    gen = REFERENCES.get(logged_ref.get("name", ""))
    if gen is not None and gen.name != "log":
        values = {p.name: logged_ref.get(p.name, p.default) for p in gen.params}
        t = np.arange(int(round(periods * ref.period / dt))) * dt
        return gen.build(values, t)
    n_period = int(round(ref.period / dt))
    if n_period > len(ref.v_ref):
        raise DataError(f"{log.path}: shorter than one reference period")
    v = np.tile(ref.v_ref[:n_period], periods)
    a = np.tile(ref.a_ref[:n_period], periods)
    return ReferenceSignals(v, integrate(v, dt), a, np.zeros_like(v), ref.mode, ref.period)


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


def compensate(log_path, out_dir, variants=None, params_file=None, sets=(),
               train_periods=DEFAULT_TRAIN_PERIODS, weights=None, open_loop=False, force=False,
               progress=None):
    """Replay ``log_path`` through each compensator; write ``out_dir/<label>.h5``.

    Parameters
    ----------
    log_path : path-like
        The log to replay (needs ``v_ref``; ``u_fb`` too with ``open_loop``).
    out_dir : path-like
        Output directory (created if its parent exists).
    variants : list of Variant, optional
        Default: every compensator; ``none`` is always included (closed loop).
    params_file : path-like, optional
        Identified plant (``[plant]`` table); required for rig logs.
    sets : sequence of str
        ``SECTION.KEY=VALUE``: run sections (sensors, controller, ...), or
        ``compensator.KEY`` / ``NAME.KEY`` / ``LABEL.KEY`` for compensators.
    train_periods : int
        Reference periods a learning compensator trains for before the replay.
    weights : path-like, optional
        A log whose ``/compensator/state`` holds learned weights to start from.
    open_loop : bool
        Run each compensator on the logged signals with no plant instead.

    Returns
    -------
    list of ReplayOutcome
    """
    log_path = Path(log_path)
    log = logmod.read_log(log_path)
    variants = list(variants) if variants else default_variants()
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
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{out_dir}: exists and is not a directory")
    if not out_dir.parent.is_dir():
        raise UsageError(f"{out_dir}: parent directory {out_dir.parent} does not exist")
    targets = [out_dir / f"{v.label}.h5" for v in variants]
    for t in targets:
        if t.exists() and not force:
            raise UsageError(f"{t}: exists; use --force to overwrite")
    if open_loop:
        log.require(["v_ref", "x_m", "v_m", "u"], "by --open-loop")
    base = base_config(log, params_file, sets)
    ref = log_reference(log)
    saved = None
    if weights is not None:
        wlog = logmod.read_log(weights)
        if not wlog.state:
            raise DataError(f"{weights}: holds no compensator state (/compensator/state)")
        saved = (wlog.state, {"weights_from": str(weights), "sha256": logmod.sha256(weights)})
    cfgs = [variant_config(base, v, sets) for v in variants]
    for v, cfg in zip(variants, cfgs, strict=True):
        COMPENSATORS[v.name](cfg["compensator"], cfg["plant"], 1.0 / cfg["run"][
            "sample_rate_hz"], ref.period).pack()  # validate before anything runs
    parent = json.dumps({"path": str(log_path), "sha256": logmod.sha256(log_path)},
                        sort_keys=True)
    created = not out_dir.exists()
    out_dir.mkdir(exist_ok=True)
    outcomes, pending = [], []
    try:
        for v, cfg, target in zip(variants, cfgs, targets, strict=True):
            interrupt.check()
            result, training = _replay_one(log, ref, v, cfg, saved, train_periods, open_loop,
                                           progress)
            result.attrs["parent"] = parent
            if training:
                result.attrs["training"] = json.dumps(training, sort_keys=True,
                                                      default=_json_safe)
            tmp = target.with_name(f".{target.name}.{os.getpid()}.part")
            pending.append(tmp)
            result.to_hdf5(tmp)
            outcomes.append(ReplayOutcome(v.label, v.name, target, training, result.events,
                                          median_bump(result.metrics())))
            del result
        interrupt.check()
        for tmp, outcome in zip(pending, outcomes, strict=True):
            os.replace(tmp, outcome.path)  # all or nothing under the final names
        pending = []
    finally:
        for tmp in pending:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        if created and not any(out_dir.iterdir()):
            out_dir.rmdir()
    return outcomes


def _replay_one(log, ref, variant, cfg, saved, train_periods, open_loop, progress):
    """Train (learning compensators) and replay one variant; return (result, training)."""
    comp_cls = COMPENSATORS[variant.name]
    training = {}
    state = None
    learning_curve = {}
    if comp_cls.family == "learning":
        if saved is not None:
            state = saved[0]
            training.update(saved[1])
        if train_periods > 0 and not open_loop:
            train_ref = training_reference(log, ref, train_periods)
            train_cfg = copy.deepcopy(cfg)
            train_cfg["run"]["duration"] = len(train_ref.v_ref) / cfg["run"]["sample_rate_hz"]
            trained = simulate(train_cfg, reference=train_ref, comp_state=state)
            state = trained.state
            training["train_periods"] = train_periods
            training["training_events"] = trained.events
            learning_curve = {f"train_{k}": v for k, v in trained.analysis.items()}
            del trained
        training.setdefault("train_periods", 0)
    if open_loop:
        result = estimate_open_loop(cfg, log.signals, ref, label=variant.label,
                                    title=log.attrs.get("title") or "")
    else:
        result = simulate(cfg, reference=ref, comp_state=state, label=variant.label,
                          title=log.attrs.get("title") or "", progress=progress)
        result.attrs["source"] = "replay"
    for key, data in learning_curve.items():  # the learning curve: bump per training period
        result.analysis[key] = data
        result.analysis_units[key] = "s" if key.endswith("_t") else "rad/s"
    return result, training


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    return str(obj)
