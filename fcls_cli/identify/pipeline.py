"""``fcls identify``: logs of the identification experiments -> a parameter file.

Order (each step uses what the earlier ones found): step 1 (J, Fc, sigma2), step
2 (Fs, first pass), step 4 (sigma0), step 3 (vs), then steps 2 and 3 again with
the Stribeck correction of the breakaway peak. A step that cannot run does not
stop the others; the result says which ran and why the others did not.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from dataclasses import dataclass, field

import numpy as np

from fcls_cli import __version__
from fcls_cli import log as logmod
from fcls_cli.config import PLANT, default_config
from fcls_cli.errors import DataError, UsageError
from fcls_cli.identify import openloop, pool, shooting, steps
from fcls_cli.identify import sensors as sensmod
from fcls_cli.identify.design import NOISE_TORQUE_FRACTION, noisy_tacho_gain
from fcls_cli.identify.recognise import recognise
from fcls_cli.outputs import shown
from fcls_cli.references import EXPERIMENTS
from fcls_cli.schema import by_name

PARAMS = ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Km")
DEFAULT_BAND = 1e-4  # rad: step 2's rest band with an ideal encoder and no sigma0
SETTLE_EFOLDS = 30.0 # step 1: bristle e-fold distances (Fc/sigma0) to skip after a reversal
II_ITERATIONS, II_TOL = 12, 0.03  # step 3's correction by simulation: iterations (8 stopped
# 0.03 % short on the sample data, where h(vs) is flat), tolerance
II_PROBE, II_MAX_RSE = 1.25, 0.5  # its standard error: the slope of h at vs x/÷ this; beyond
# this relative standard error vs is not identified
VS_RANGE = (1e-4, 1.0)  # rad/s: where the multiple-shooting fit looks for vs
SHOOT_NODES, SHOOT_GRID, SHOOT_RAMPS = 9, 41, 2  # Fs(vs) nodes, vs grid, ramps matched
SHOOT_RUNS = 8  # ... in each of this many runs at most (per direction where Fs differs)
SHOOT_GRID_OPEN = 21  # the open-loop slips' grid (x1.6 steps: the walk refines it)
SHOOT_HORIZON = 30  # samples simulated past each ramp's measured breakaway
SHOOT_STEP, SHOOT_WALK = 1.47, 8  # exact search: step factor in vs, most steps walked
SHOOT_CONTRAST = 0.15  # the minimum must lie this far below the error at vs x/÷ SHOOT_STEP
SIGMA1_FACTOR = 2.0  # Fs's and vs's standard errors: the match and the slips' minimum with
# sigma1 x/÷ this (zeta 0.5 to 2)
SIGMA1_XATOL = 0.02  # ... that minimum's tolerance in ln vs (Brent within a step)
# the bristle damping from the slips (open loop): the identification is run again with
# sigma1 at the damping-ladder point whose slip error is lowest, x/÷ SIGMA1_FACTOR or
# SIGMA1_FINE from the damping rule's, then x/÷ SIGMA1_FINE from there, while the slip
# error falls by DAMPING_GAIN
SIGMA1_FINE, DAMPING_GAIN, DAMPING_PASSES = math.sqrt(2.0), 0.05, 3
DAMPING_RANGE = (1.0 / 8.0, 8.0)  # ... within this multiple of the damping rule's sigma1
VS_ALLOW = 2.0  # vs not singled out: the vs whose slip error is within this x the best ...
VS_MAX_RSE = 1.0  # open-loop slips: vs is not identified when its standard error exceeds this
OPEN_SHARE, OPEN_RESAMPLES = 0.95, 400  # open-loop slips: the minimum must stay lowest in
# this share of the slips resampled with replacement
RATIO_RANGE, RATIO_STEP = (0.85, 1.15), 0.03  # open-loop slips: the low-velocity runs' Fc
# relative to gross sliding's, fitted with vs (the Stribeck rise Fs/Fc of their own runs)
RATIO_XATOL, RATIO_EVALS = 2e-3, 60  # its profile's tolerance; the joint search's evaluations
RATIO_SKIP = 0.01  # the joint search is skipped where the scale at the scale-1 minimum is this
# close to 1 (make bench's 40 rig logs: 1.001; its 40-log identify 71 s with it, target 60)
STEP1_WINDOW = 50  # samples: step 1's integrated form where the velocity estimate is noisy
NOISY_TACHO = 5e-3  # rad/s: above this tacho noise, steps 2 and 3 avoid the acceleration
UNITS = {p.name: p.units for p in PLANT}
NEEDS = {
    "exp_torque": ("t", "u", "x_m", "v_m"),
    "torque_ramps": ("t", "u", "x_m", "v_m"),
    "cosine_position": ("t", "u", "x_m", "v_m"),
    "presliding": ("t", "u", "x_m", "v_m"),
}


@dataclass
class Options:
    """Settings of the identification (all have defaults that suit the FCLS)."""

    v_min: float = 0.5  # step 1: rad/s
    forgetting: float = 1.0  # step 1: EWRLS lambda
    tau: float = 0.0  # step 1: pre-filter time constant, s (0: the RTS smoother filters)
    band_counts: int = 3  # step 2: rest band, encoder counts
    min_counts: int = 5  # step 4: presliding span needed, encoder counts
    zeta: float = 1.0  # sigma1 = 2 zeta sqrt(sigma0 J) - sigma2
    seed: int = 0
    fit_damping: bool = True  # sigma1 from the open-loop slips where they determine it


@dataclass(frozen=True)
class Damping:
    """The bristle damping of one pass: the damping rule's, or a value the slips chose."""

    sigma1: float | None = None  # None: the damping rule's (zeta)
    factor: float = SIGMA1_FACTOR  # its uncertainty: standard errors carry sigma1 x/÷ this


@dataclass
class Experiment:
    """One run of one experiment with its conditioned signals."""

    name: str
    path: str  # the log, with " run N" for one of several runs in it
    log: object
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray  # torque command centred on the sample instant, V
    resolution: float
    noisy: bool = False  # the tacho's noise hides accelerations
    sensors: object = None  # sensors.Sensors
    how: str = ""  # how the experiment was told: "given", "config" or why it was recognised


@dataclass
class IdentifyResult:
    """Estimates, what could not be determined, checks, fit and provenance."""

    estimates: dict = field(default_factory=dict)  # name -> steps.Estimate
    assumed: dict = field(default_factory=dict)
    not_identified: dict = field(default_factory=dict)  # name -> reason
    steps: list = field(default_factory=list)  # StepResult (and failed/skipped ones)
    checks: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)  # run -> {"nrmse_v": ...}
    inputs: list = field(default_factory=list)  # (path, experiment, sha256)
    notes: list = field(default_factory=list)  # what was recognised or inferred
    warnings: list = field(default_factory=list)  # failed checks, outlier runs
    holdout: dict = field(default_factory=dict)  # name -> held-out-run check text
    between: dict = field(default_factory=dict)  # name -> between-experiments check text
    stand_ins: dict = field(default_factory=dict)  # "vs" -> (best, lo, hi): not identified
    version: str = __version__

    def plant(self):
        """The ``[plant]`` values (identified or assumed), name -> value."""
        out = {k: e.value for k, e in self.estimates.items() if e.value is not None}
        out.update(self.assumed)
        return out


def _experiment_labels(paths, forced):
    """The ``--experiment`` of each log: none, one for all, or one per log in order."""
    if not forced:
        return [None] * len(paths)
    forced = [forced] if isinstance(forced, str) else list(forced)
    for name in forced:
        if name not in EXPERIMENTS:
            raise UsageError(f"--experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")
    if len(forced) == 1:
        return forced * len(paths)
    if len(forced) != len(paths):
        raise UsageError(f"--experiment is given {len(forced)} times for {len(paths)} logs: give "
                         "it once (for every log) or once per log, in the logs' order")
    return forced


def _runs_of(log):
    """The runs a log holds (several when import joined several files)."""
    split = getattr(log, "split_runs", None)
    return split() if split is not None else [log]


def simulator_substeps(exps):
    """The integrator sub-steps of the simulation that wrote every log, else None.

    Logs that ``fcls simulate`` wrote are re-simulated with the integrator that made them
    (its discretisation is part of what they record); a rig's log, or a mix, gets
    :func:`.openloop.resolving_substeps`.
    """
    found = set()
    for es in exps.values():
        for e in es:
            cfg = e.log.config or {}
            if e.log.attrs.get("source") != "simulation" or "plant" not in cfg:
                return None
            found.add(cfg["plant"].get("substeps"))
    return found.pop() if len(found) == 1 and None not in found else None


def run_bootstrap(fn, groups, rng, reps=steps.BOOTSTRAP):
    """Standard error of ``fn(index_array)`` with whole groups (runs) resampled.

    ``groups`` names each item's run; with fewer than 3 runs, None. The runs are drawn
    with replacement and all of a drawn run's items taken (a cluster bootstrap): it
    carries what a run's items share (its friction level, its model error), which
    resampling the items alone misses.
    """
    names = list(dict.fromkeys(groups))
    if len(names) < 3:
        return None
    members = [np.flatnonzero(np.asarray(groups) == g) for g in names]
    draws = []
    for _ in range(reps):
        pick = rng.integers(0, len(names), len(names))
        try:
            draws.append(fn(np.concatenate([members[i] for i in pick])))
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
            continue
    if len(draws) < reps // 2:
        return None
    return float(np.std(np.asarray(draws, float), ddof=1))


def between_levels(wins, plant):
    """The friction level each low-velocity run needs, against the levels ``plant`` has.

    Each slip is started on time by its own friction scale (Fc and Fs together,
    :meth:`.openloop.OpenLoopSlips._aligned_scale`); a run's level is the median of its
    slips' scales. ``plant`` holds Fc from gross sliding and Fs from the ramps, so the
    runs' levels are a second measure of the friction level, from another experiment.
    Returns the runs' levels, their median ``m``, its standard error ``se_m = 1.2533
    sd / sqrt(n)`` (of a median) and the between-experiments spread
    ``tau = sqrt(max(0, (m - 1)^2 - se_m^2))`` (DerSimonian-Laird with two experiments,
    one of them taken as exact), relative; None with fewer than two runs' levels.
    """
    wins.errors(plant)
    runs = wins.run_scales()
    if len(runs) < 2:
        return None
    lv = np.array(list(runs.values()))
    m = float(np.median(lv))
    se_m = 1.2533 * float(np.std(lv, ddof=1)) / math.sqrt(len(lv))
    tau = math.sqrt(max(0.0, (m - 1.0) ** 2 - se_m ** 2))
    return {"runs": runs, "median": m, "se": se_m, "sd": float(np.std(lv, ddof=1)),
            "tau": tau}


def between_experiments(result, level):
    """Fc's standard errors carry the between-experiments spread of the friction level.

    ``level`` is :func:`between_levels`'s (Fs's errors already carry it). Records the
    check in ``result.between`` for ``Fc``, ``Fs`` (and their per-direction values).
    """
    if not level:
        return
    text = (f"the low-velocity runs' slips start on time at {level['median']:.4g} x the "
            f"friction level of gross sliding (Fc) and the ramps (Fs) (median of "
            f"{len(level['runs'])} runs, se {level['se']:.2g}; between runs sd "
            f"{level['sd']:.2g}, from {min(level['runs'].values()):.4g} to "
            f"{max(level['runs'].values()):.4g}); between experiments "
            f"{level['tau']:.2g} (relative), in the standard errors of Fc and Fs")
    for name in ("Fc", "Fc_pos", "Fc_neg", "Fs", "Fs_pos", "Fs_neg"):
        est = result.estimates.get(name)
        if est is None or est.value is None:
            continue
        if name.startswith("Fc") and level["tau"] > 0:
            est.std = math.hypot(est.std or 0.0, level["tau"] * est.value)
        result.between[name] = text


def _minimum_share(wins, errs, rng, reps=OPEN_RESAMPLES):
    """Share of bootstrap resamples of the slips in which the minimum fits best.

    ``errs`` = the slips' errors (:meth:`.openloop.OpenLoopSlips.errors`) at the minimum,
    at vs / SHOOT_STEP and at vs * SHOOT_STEP; a neighbour that cannot be simulated
    (None) never wins. The minimum is "singled out" when it stays lower than both
    neighbours in most resamples: a statistical test of the dip against the slips' own
    spread, where the open-loop error has a floor set by model error that a fixed
    contrast would misjudge.
    """
    if errs[0] is None or not np.all(np.isfinite(errs[0])):
        return 0.0
    n = len(errs[0])
    wins_ = 0
    for _ in range(reps):
        idx = rng.integers(0, n, n)
        c0 = wins.aggregate(errs[0][idx])
        rest = [wins.aggregate(e[idx]) for e in errs[1:] if e is not None]
        wins_ += all(c0 < c for c in rest)
    return wins_ / reps


def load_experiments(paths, forced=None):
    """Read every log, split it into runs, tell each run's experiment, condition it.

    Returns ``({experiment: [Experiment, ...]}, inputs, notes)``; ``notes`` say which
    experiments were recognised from the signals and which sensors were inferred.
    """
    labels = _experiment_labels(paths, forced)
    out, inputs, notes = {}, [], []
    seen = {}
    for path, given in zip(paths, labels, strict=True):
        log = logmod.read_log(path)  # first: its errors name the file and the problem
        digest = logmod.sha256(path)
        if digest in seen:  # pooled twice, a run would count as two independent ones
            raise UsageError(f"{shown(path)}: the same data as {shown(seen[digest])} (sha256 "
                             f"{digest[:12]}...): give each log once")
        seen[digest] = str(path)
        log.require(("t", "u", "x_m", "v_m"), "by identification")
        runs = _runs_of(log)
        names = []
        for i, run in enumerate(runs):
            label = str(path) if len(runs) == 1 else f"{path} run {i + 1}"
            if run.n < 50:
                raise DataError(f"{label}: only {run.n} samples (identification needs 50)")
            ex = condition(None, label, run)
            cfg_name = (run.config or {}).get("reference", {}).get("name")
            if given:
                ex.name, ex.how = given, "given"
            elif cfg_name in EXPERIMENTS:
                ex.name, ex.how = cfg_name, "config"
            else:
                ex.name, why = recognise(run.signals["u"], ex.v, run.signals["x_m"],
                                         1.0 / float(run.attrs["sample_rate_hz"]),
                                         ex.resolution)
                ex.how = f"recognised: {why}"
                notes.append(f"{label}: taken as {ex.name} ({why}; give --experiment to "
                             "choose)")
            inferred = [k for k, v in ex.sensors.sources.items()
                        if str(v).startswith(("inferred", "undetermined"))]
            if inferred:
                notes.append(f"{label}: sensors {ex.sensors.describe()}")
            out.setdefault(ex.name, []).append(ex)
            names.append(ex.name)
        inputs.append((str(path), ",".join(dict.fromkeys(names)), digest))
    shared_resolution(out, notes)
    shared_delay(out, notes)
    return out, inputs, notes


def _per_direction(moves, fs):
    """``moves`` relative to ``fs`` as text: "0.2 %", or "0.2 % (v > 0), 0.1 % (v < 0)"."""
    rel = [f"{m / f:.1%}" for m, f in zip(moves, fs, strict=False)]
    return rel[0] if len(rel) == 1 else f"{rel[0]} (v > 0), {rel[1]} (v < 0)"


def shared_delay(exps, notes):
    """A run whose motion cannot tell its tacho's delay takes the one the other runs show.

    All logs of one identification come from one rig: where the logs that determine the
    delay (:func:`.sensors.delay_determined`) agree on one, a run whose every lag fits
    alike (ramps, presliding) is conditioned again with it, and says so.
    """
    known = {e.sensors.delay for es in exps.values() for e in es
             if e.sensors.sources.get("velocity_delay") == "inferred"
             and e.sensors.velocity == "tacho"}
    if len(known) != 1:
        return
    (d,) = known
    for es in exps.values():
        for i, e in enumerate(es):
            if not str(e.sensors.sources.get("velocity_delay", "")).startswith("undetermined"):
                continue
            if e.sensors.delay == d:
                e.sensors.sources["velocity_delay"] = "inferred from the other logs"
                continue
            again = condition(e.name, e.path, e.log, delay=d)
            again.how = e.how
            es[i] = again
            notes.append(f"{e.path}: its motion cannot tell the tacho's delay: {d} samples, "
                         "as the other logs show")


def shared_resolution(exps, notes):
    """A run whose encoder barely moved takes the resolution the other runs show.

    The resolution is inferred from a run's own position increments; on a presliding
    run that spans a count or none it cannot be (0.0, "ideal"), and step 4 would then
    fit a slope to a constant instead of reporting sigma0 as not resolvable. All logs of
    one identification come from one rig, so such a run is conditioned again with the
    finest resolution inferred or stated on the others, and says so.
    """
    known = [e.resolution for es in exps.values() for e in es if e.resolution > 0]
    if not known:
        return
    q = min(known)
    for es in exps.values():
        for i, e in enumerate(es):
            if e.resolution > 0 or e.sensors.sources.get("encoder_resolution") != "inferred":
                continue
            again = condition(e.name, e.path, e.log, resolution=q)
            again.how = e.how
            es[i] = again
            notes.append(f"{e.path}: its encoder moved too little to show its resolution: "
                         f"{q:.3g} rad/count, as the other logs show")


def condition(name, path, log, resolution=None, delay=None):
    """One run's conditioned signals: smoothed x, v, a; torque centred on the samples.

    The sensors come from the log's rig description or config where stated, else from
    its signals (:func:`.sensors.describe`): the smoother weighs encoder and tacho by
    their variances, a delayed tacho is shifted back, and a velocity that is a
    differenced encoder carries no information of its own (the smoother ignores it).
    ``resolution`` stands in for an encoder resolution the signals could not show
    (:func:`shared_resolution`), ``delay`` for a tacho delay (:func:`shared_delay`).
    """
    sens = sensmod.describe(log)
    if resolution is not None and sens.resolution == 0:
        sens.resolution = resolution
        sens.sources["encoder_resolution"] = "inferred from the other logs"
    if delay is not None:
        sens.delay = delay
        sens.sources["velocity_delay"] = "inferred from the other logs"
    s = log.signals
    v_m = sensmod.aligned_velocity(s["v_m"], sens)
    x, v, a = steps.smooth_states(s["t"], s["x_m"], v_m, sens.x_var, sens.v_var)
    # u[k] is held over [t_k, t_k+1): the torque that matches a(t_k) is the mean of
    # the samples on either side of the instant
    u = s["u"].copy()
    u[1:] = 0.5 * (s["u"][1:] + s["u"][:-1])
    noisy = sens.velocity == "encoder_difference" or sens.v_var > NOISY_TACHO ** 2 \
        or (sens.velocity == "tacho" and sens.quantisation > NOISY_TACHO)
    return Experiment(name, str(path), log, x, v, a, u, sens.resolution, noisy=noisy,
                      sensors=sens)


def _km(experiments, assume):
    """Km: assumed, the simulation's own, or stated in a rig description."""
    if "Km" in assume:
        return assume["Km"], True, ""
    for runs in experiments.values():
        for e in runs:
            cfg = e.log.config or {}
            km = (cfg.get("plant") or {}).get("Km")
            if not isinstance(km, int | float) or isinstance(km, bool) or not km > 0:
                continue
            if e.log.attrs.get("source") == "simulation":
                return float(km), False, "the motor constant the logs were made with"
            return float(km), False, f"stated in the rig description of {e.path}"
    raise UsageError("Km: the logs do not state the motor constant (a rig log states it in its "
                     "import mapping's [plant] Km); give --assume Km=VALUE (N m/A)")


def _run(result, number, title, fn, need=(), where=""):
    """Run one step; a failure is recorded (with the log it came from), not raised."""
    missing = [n for n in need if n not in result.plant()]
    if missing:
        result.steps.append(steps.StepResult(number, title, "skipped",
                                             f"needs {', '.join(missing)}"))
        return None
    try:
        r = fn()
    except ValueError as exc:
        msg = f"{where}: {exc}" if where else str(exc)
        result.steps = [s for s in result.steps if s.step != number]
        result.steps.append(steps.StepResult(number, title, "failed", msg))
        return None
    return r


def _direction_values(res):
    """Per-direction candidates of one run's step result: name -> (value, se)."""
    d = res.diagnostics
    if "Fc_dir" in d:
        fp, fn, sp, sn = d["Fc_dir"]
        return {"Fc_pos": (fp, sp), "Fc_neg": (fn, sn)}
    if "ramps" in d and res.step == 2:
        out = {}
        for sign, key in ((1.0, "Fs_pos"), (-1.0, "Fs_neg")):
            vals = np.array([r[2] for r in d["ramps"] if r[2] is not None and r[1] == sign])
            if len(vals):
                se = float(np.std(vals, ddof=1) / math.sqrt(len(vals))) if len(vals) > 1 \
                    else None
                out[key] = (float(np.median(vals)), se)
        return out
    return {}


DIRECTIONAL = {"Fc": ("Fc_pos", "Fc_neg"), "Fs": ("Fs_pos", "Fs_neg")}
_ONE_VALUE = re.compile(r"; one value for both directions \([^)]*\)")  # a run's own decision
PAIRED_RUNS = 3  # runs with both directions from which the directions are compared run by run


def pool_runs(number, title, results, failures=()):
    """One step's result from its runs' results: every estimate pooled (:mod:`.pool`).

    ``results`` is ``[(Experiment, StepResult)]``. A name not identified in some runs is
    pooled over the others (and says so); not identified in all, the first reason stands.
    Per-direction values are pooled from every run's per-direction fit and kept where
    the directions differ by 3 se and 2 % (the se of the run-by-run difference where
    ``PAIRED_RUNS`` runs have both directions, else of the two pools).
    """
    if len(results) == 1 and not failures:
        return results[0][1]
    first = results[0][1]
    names = []
    for _, r in results:
        for k in r.estimates:
            if k not in names and k not in ("Fc_pos", "Fc_neg", "Fs_pos", "Fs_neg"):
                names.append(k)
    est, holdout, warnings = {}, {}, []
    for name in names:
        got = [(e, r.estimates[name]) for e, r in results
               if name in r.estimates and r.estimates[name].identified]
        if not got:
            head = next(r.estimates[name] for _, r in results if name in r.estimates)
            n_all = sum(1 for _, r in results if name in r.estimates)
            est[name] = head if n_all == 1 or not head.reason else dataclasses.replace(
                head, reason=f"{head.reason} (the first of {n_all} runs; not identified in "
                             "any)")
            continue
        pooled = pool.pool([pool.RunValue(e.path, x.value, x.std) for e, x in got])
        proto = got[0][1]
        missing = len(results) - len(got)
        src = _ONE_VALUE.sub("", proto.source)  # the pool decides the directions below
        extra = pooled.summary(proto.units)
        if extra:  # the details that follow the experiment's name are the first run's
            src = f"{extra}; the first run's: {src}"
        if missing:
            src += f"; not identified in {missing} of {len(results)} runs"
        est[name] = steps.Estimate(name, pooled.value, pooled.se, proto.units, src,
                                   caveat=proto.caveat)
        if pooled.holdout_z is not None:
            holdout[name] = (f"largest leave-one-run-out miss {pooled.holdout_z:.2g} sd "
                             f"({pooled.holdout_run}) over {pooled.n} runs")
            if pooled.holdout_z > pool.HOLDOUT_Z:
                warnings.append(f"{name}: run {pooled.holdout_run} is {pooled.holdout_z:.2g} "
                                "sd from the other runs' pool (model error or a changed plant)")
        for lab, val, why in pooled.outliers:
            warnings.append(f"{name}: outlier run {lab} ({val:.4g}, {why}) left out of the pool")
    for base, (kp, kn) in DIRECTIONAL.items():
        if base not in est or not est[base].identified:
            continue
        dv = [(e, _direction_values(r)) for e, r in results]
        side = {}
        for key in (kp, kn):
            rv = [pool.RunValue(e.path, d[key][0], d[key][1]) for e, d in dv if key in d]
            if rv:
                side[key] = pool.pool(rv)
        if len(side) == 2:
            p_, n_ = side[kp], side[kn]
            dse = math.hypot(p_.se or 0.0, n_.se or 0.0)
            diff = p_.value - n_.value
            paired = [d[kp][0] - d[kn][0] for _, d in dv if kp in d and kn in d]
            if len(paired) >= PAIRED_RUNS:
                # within each run both directions see that run's friction level: the
                # difference of the directions, run by run, is free of the run-to-run
                # variation that the two pools' standard errors carry
                diff = float(np.mean(paired))
                dse = float(np.std(paired, ddof=1)) / math.sqrt(len(paired))
            how = (f"the directions compared run by run over {len(paired)} runs"
                   if len(paired) >= PAIRED_RUNS else "the directions' pools compared")
            if abs(diff) > max(3 * dse, 0.02 * abs(est[base].value)):
                for key, pv in ((kp, p_), (kn, n_)):
                    where = "v > 0" if key == kp else "v < 0"
                    est[key] = steps.Estimate(key, pv.value, pv.se, est[base].units,
                                              f"{est[base].source} ({where}; {how}: they "
                                              f"differ by {diff:.4g}, se {dse:.2g})",
                                              caveat=est[base].caveat)
            else:  # said, not silent: the two directions are one value here
                est[base].source += (
                    f"; one value for both directions ({how}: v > 0 {p_.value:.4g}, v < 0 "
                    f"{n_.value:.4g} {est[base].units}, a difference of {diff:.4g} within "
                    f"the larger of 3 se ({3 * dse:.2g}) and 2 %)")
    diag = dict(first.diagnostics)
    diag["runs"] = [(e.path, {k: x.value for k, x in r.estimates.items()}) for e, r in results]
    msg = "; ".join(failures)
    out = steps.StepResult(number, title, "ran", msg, estimates=est, diagnostics=diag)
    out.holdout = holdout
    out.warnings = warnings
    return out


def per_run(result, number, title, runs, fn, need=()):
    """``fn(run)`` on every run of an experiment, pooled; a run that fails is reported."""
    missing = [n for n in need if n not in result.plant()]
    if missing:
        result.steps.append(steps.StepResult(number, title, "skipped",
                                             f"needs {', '.join(missing)}"))
        return None
    results, failures = [], []
    for e in runs:
        try:
            results.append((e, fn(e)))
        except ValueError as exc:
            failures.append(f"{e.path}: {exc}")
    if not results:
        result.steps = [s for s in result.steps if s.step != number]
        result.steps.append(steps.StepResult(number, title, "failed", "; ".join(failures)))
        return None
    if failures:
        result.warnings.extend(f"step {number}: {f} (left out)" for f in failures)
    return pool_runs(number, title, results, failures)


def identify(paths, experiment=None, assume=None, options=None):
    """Identify the LuGre plant from the experiments' logs.

    Parameters
    ----------
    paths : sequence of path-like
        Any number of logs per experiment; a log may hold several runs.
    experiment : str or sequence of str, optional
        The experiment of every log (one name), or of each log in order. Without it a
        log's config says, or the experiment is recognised from the signals.
    assume : dict, optional
        Values to use where the data cannot determine them (recorded as assumed).
    options : Options, optional

    Returns
    -------
    IdentifyResult
    """
    assume = dict(assume or {})
    schema = by_name(PLANT)
    for k, v in assume.items():
        if k not in schema or k in ("model", "integrator", "substeps"):
            raise UsageError(f"--assume {k}: not a plant parameter ({', '.join(PARAMS)})")
        if not (isinstance(v, int | float) and math.isfinite(v)):
            raise UsageError(f"--assume {k}={v}: not a finite number")
        schema[k].check(v, f"--assume {k}")
    opt = options or Options()
    exps, inputs, notes = load_experiments(paths, experiment)
    result = identify_pass(exps, inputs, notes, assume, opt)
    if opt.fit_damping and "sigma1" not in assume:
        result = fit_damping(result, lambda damping: identify_pass(exps, inputs, notes, assume,
                                                                   opt, damping), opt.zeta)
    result.fit = validate(result, exps)
    result.warnings.extend(fit_warnings(result.fit))
    return result


def identify_pass(exps, inputs, notes, assume, opt, damping=Damping()):
    """One pass of the identification's steps over loaded experiments (no ``[fit]``).

    Parameters
    ----------
    exps, inputs, notes
        From :func:`load_experiments`.
    assume : dict
        Checked assumed values.
    opt : Options
    damping : Damping
        The bristle damping the simulations use (the damping rule's by default).

    Returns
    -------
    IdentifyResult
    """
    rng = np.random.default_rng(opt.seed)
    result = IdentifyResult(inputs=list(inputs), notes=list(notes))
    km, km_assumed, km_source = _km(exps, assume)
    first_t = next(e.log.signals["t"] for es in exps.values() for e in es)
    dt_log = float(first_t[1] - first_t[0]) if len(first_t) > 1 else 1e-3
    own_substeps = simulator_substeps(exps)
    if km_assumed:
        result.assumed["Km"] = km
    else:
        result.estimates["Km"] = steps.Estimate("Km", km, 0.0, "N m/A", km_source)
    for k, v in assume.items():
        result.assumed[k] = v

    def keep(step_result):
        if step_result is None:
            return
        for old in result.steps:  # a step run again: its earlier pass's warnings go with it
            if old.step == step_result.step:
                result.warnings[:] = [w for w in result.warnings if w not in old.warnings]
        result.steps = [s for s in result.steps if s.step != step_result.step]
        result.steps.append(step_result)
        for base, pair in DIRECTIONAL.items():
            # a new value for both directions replaces an earlier step's per-direction
            # values too: a [plant] never holds Fs from one pass and Fs_pos from another
            if base in step_result.estimates and not any(k in step_result.estimates
                                                         for k in pair):
                for k in pair:
                    if k not in assume:
                        result.estimates.pop(k, None)
        for name, est in step_result.estimates.items():
            if name in assume:
                continue
            if est.identified:
                result.estimates[name] = est
                result.not_identified.pop(name, None)
            else:  # the latest step decides: an earlier value does not survive it
                result.estimates.pop(name, None)
                result.not_identified[name] = est.reason
        for name, text in step_result.holdout.items():
            result.holdout[name] = text
        for w in step_result.warnings:
            if w not in result.warnings:
                result.warnings.append(w)

    def val(name):
        return result.plant().get(name)

    def absent(name, step):
        result.steps.append(steps.StepResult(step, f"step {step}", "skipped",
                                             f"no {name} log"))

    r1, r2 = exps.get("exp_torque", []), exps.get("torque_ramps", [])
    r3, r4 = exps.get("cosine_position", []), exps.get("presliding", [])

    def run1(settle=0.0):
        return per_run(result, 1, "J, Fc, sigma2", r1, lambda e: steps.step1(
            e.log.signals["t"], e.u, e.v, e.a, km, opt.v_min, opt.forgetting, opt.tau,
            rng=rng, source=f"{e.path} (exp_torque)", x=e.x, settle=settle,
            u_held=e.log.signals["u"], window=STEP1_WINDOW if e.noisy else 1))

    if r1:
        keep(run1())
    else:
        absent("exp_torque", 1)

    firsts = {}  # ramp run path -> its own first-pass step-2 result

    def step2_one(e, elastic):
        r = steps.step2(
            e.log.signals["t"], e.u, e.log.signals["x_m"], e.a, km, val("J"),
            e.resolution, opt.band_counts, elastic, rng=rng, source=f"{e.path} (torque_ramps)",
            Fc=val("Fc"), sigma2=val("sigma2") or 0.0, noisy=e.noisy)
        firsts[e.path] = r
        return r

    def run2(elastic=0.0):
        return per_run(result, 2, "Fs", r2, lambda e: step2_one(e, elastic), need=("J",))

    def damping_words():
        """What sigma1 is in this pass, for the sources."""
        return ("the damping rule's, not identified" if damping.sigma1 is None else
                "from the slips' error, to within that factor")

    def damping_sigma1(s0):
        """``sigma1 = 2 zeta sqrt(sigma0 J) - sigma2``: the damping rule (spec step 4)."""
        return 2.0 * opt.zeta * math.sqrt(s0 * val("J")) - (val("sigma2") or 0.0)

    def sigma1_of(s0):
        """sigma1 for the simulations: assumed, this pass's damping, or the rule's at ``s0``."""
        if damping.sigma1 is not None:
            return assume.get("sigma1", damping.sigma1)
        return assume.get("sigma1", max(damping_sigma1(s0), 0.0))

    def sim_plant(s0):
        """The identified J, Fc, sigma2 with Km, ``s0`` and its sigma1 (:func:`sigma1_of`)."""
        p = {k: val(k) for k in ("J", "Fc", "sigma2") if val(k) is not None}
        p.update(Km=km, sigma0=s0, sigma1=sigma1_of(s0))
        # the simulator's own sub-steps on its own logs; on a rig's, sub-steps that resolve
        # this plant's presliding mode at the logs' sample time
        p["substeps"] = own_substeps or openloop.resolving_substeps(p.get("J"), s0, dt_log)
        return p

    def match(e, plant, rows, horizon=None, xtol=1e-6, timing=False):
        """Step 2 by simulation on ``rows`` of a run's first pass (:func:`steps.step2_matched`)."""
        first = firsts[e.path]
        return steps.step2_matched(
            e.log.signals["t"], e.log.signals["u"], e.log.signals["x_m"], km, plant,
            first.diagnostics["band"], e.resolution, rows,
            source=f"{e.path} (torque_ramps)", horizon=horizon, xtol=xtol, timing=timing)

    def matched_plant():
        """The plant the ramps are matched on: :func:`sim_plant` with vs and Fc per direction."""
        plant = sim_plant(bristle_stiffness())
        for k in ("vs", "Fc_pos", "Fc_neg"):
            if val(k) is not None:
                plant[k] = val(k)
        return plant

    def run2_matched():
        """Step 2 again: each ramp's Fs from its breakaway moment, by simulation."""
        plant = matched_plant()
        runs = [e for e in r2 if e.path in firsts]
        return per_run(result, 2, "Fs", runs,
                       lambda e: match(e, plant, firsts[e.path].diagnostics["ramps"],
                                       timing=True),
                       need=("J", "Fc", "sigma2", "vs"))

    def with_model_error(step2):
        """``step2`` (Fs matched at the plain or checked step-3 vs, or an assumed one) with
        each Fs's standard error widened, in quadrature, by what the match does not know:
        vs within its standard error (Fs(vs) at vs x/÷ (1 + its relative SE), half the
        difference) and sigma1, the damping rule's (:func:`sigma1_spread`)."""
        if step2 is None or step2.status != "ran" or "Fs" not in step2.estimates:
            return step2
        plant, vs = matched_plant(), val("vs")
        keys = [k for k in ("Fs_pos", "Fs_neg") if k in step2.estimates] or ["Fs"]
        fs = tuple(step2.estimates[k].value for k in keys)
        if len(fs) == 1:
            fs = (fs[0], fs[0]) if per_direction_fs else fs
        n_dir = 2 if per_direction_fs else 1
        move, text = [0.0] * n_dir, ""
        vs_est = result.estimates.get("vs")
        if "vs" not in assume and vs_est is not None and vs_est.std:
            r = 1.0 + vs_est.std / vs
            got = [fs_matched_at(vs * f, plant) for f in (1.0 / r, r)]
            if all(got):
                move = [0.5 * abs(got[1][i] - got[0][i]) for i in range(n_dir)]
                text = (f"; with vs within its standard error (x/÷ {r:.3g}) Fs moves by "
                        + _per_direction(move, fs[:n_dir]))
        s1, s1_text = sigma1_spread(vs, plant, fs[:n_dir])
        text += s1_text
        for i, k in enumerate(keys):
            e = step2.estimates[k]
            j = min(i, n_dir - 1)
            e.std = math.hypot(e.std or 0.0, move[j], s1[j])
            e.source += text + (", in its standard error" if not s1_text and text else "")
        if keys != ["Fs"] and "Fs" in step2.estimates:
            f = step2.estimates["Fs"]
            f.std = math.hypot(*(step2.estimates[k].std for k in keys)) / 2
            f.source += text
        return step2

    per_direction_fs = False

    def shoot_rows():
        """The ramps matched for Fs(vs): in each run (at most SHOOT_RUNS of them, spread
        over all), its first that broke (SHOOT_RAMPS of one run alone; per direction where
        Fs differs by direction). One run's level is not the rig's: it varies from run to
        run."""
        runs = [e for e in r2 if e.path in firsts]
        if len(runs) > SHOOT_RUNS:
            runs = [runs[int(i * len(runs) / SHOOT_RUNS)] for i in range(SHOOT_RUNS)]
        rows = []
        for e in runs:
            for sign in ((1.0, -1.0) if per_direction_fs else (None,)):
                got = [(e, r) for r in firsts[e.path].diagnostics["ramps"]
                       if r[2] is not None and (sign is None or r[1] == sign)]
                rows.extend(got[:SHOOT_RAMPS if len(runs) == 1 else 1])
        return rows

    def fs_matched_at(vs, plant):
        """Fs (pos, neg) from the first breaking ramps' moments at ``vs`` (None if none):
        per direction, the median over the runs of each run's median."""
        q = dict(plant)
        q["vs"] = vs
        side = {1.0: {}, -1.0: {}}
        for e, row in shoot_rows():
            try:
                est = match(e, q, [row], SHOOT_HORIZON, 1e-5).estimates["Fs"].value
            except ValueError:  # this ramp cannot be matched at this vs: the others can
                continue
            side[row[1]].setdefault(e.path, []).append(est)
        per_run = {k: [float(np.median(v)) for v in d.values()] for k, d in side.items()}
        if not per_run[1.0] and not per_run[-1.0]:
            return None
        if not per_direction_fs:
            keys = dict.fromkeys(list(side[1.0]) + list(side[-1.0]))
            fs = float(np.median([np.median(side[1.0].get(k, []) + side[-1.0].get(k, []))
                                  for k in keys]))
            return fs, fs
        fp = float(np.median(per_run[1.0])) if per_run[1.0] else float(np.median(per_run[-1.0]))
        fn = float(np.median(per_run[-1.0])) if per_run[-1.0] else fp
        return fp, fn

    def slips(p):
        """The slips to re-simulate: closed loop on a simulation log that repeats its
        experiment, else open loop with the logged torque (any controller)."""
        if len(r3) == 1:
            cfg = experiment_config(r3[0], p)
            if not isinstance(cfg, str):
                return shooting.SlipWindows(r3[0], cfg), dict(cfg["plant"]), "closed"
        runs = r3 or r2
        plant = {k: v for k, v in p.items()}
        plant.update({k: val(k) for k in ("Fc_pos", "Fc_neg") if val(k) is not None})
        return openloop.OpenLoopSlips(runs, km), plant, "open"

    def run3_shooting():
        """vs and Fs from the slips of the low-velocity runs (:mod:`.shooting`)."""
        from scipy.interpolate import PchipInterpolator
        from scipy.optimize import minimize_scalar

        p = sim_plant(bristle_stiffness())
        p.update(Fs=val("Fs"), vs=VS_RANGE[1])
        wins, plant, kind = slips(p)
        plant.update(Fs_pos=None, Fs_neg=None)

        # open loop, the slips' own Fc relative to gross sliding's (1.0 closed loop): vs
        # is set by the Stribeck rise Fs/Fc, and Fs (the ramps) and Fc (gross sliding)
        # come from other runs, whose friction levels differ by a few per cent. A rise 5 %
        # off moved vs by 25 % on a held-out rig-like set (trial 17: P1 -23 %, at the
        # plant's own rise 0 %), so the rise of the low-velocity runs is fitted with vs
        ratio = [1.0]
        fc_dir = (plant.get("Fc_pos") or plant["Fc"], plant.get("Fc_neg") or plant["Fc"])

        def at(vs, fs, c=None):
            q = dict(plant)
            q["vs"], q["Fs"] = vs, 0.5 * (fs[0] + fs[1])
            if per_direction_fs:
                q["Fs_pos"], q["Fs_neg"] = fs
            c = ratio[0] if c is None else c
            if c != 1.0:
                for k in ("Fc", "Fc_pos", "Fc_neg"):
                    if q.get(k) is not None:
                        q[k] = q[k] * c
            return q

        def ratio_hi(fs):
            """The largest Fc scale that keeps Fc below Fs in both directions."""
            return min(RATIO_RANGE[1], 0.999 * min(f / c for f, c in zip(fs, fc_dir,
                                                                            strict=True)))

        def profile(vs, fs):
            """The slips' error at (vs, fs) minimised over the Fc scale: (error, scale)."""
            hi = ratio_hi(fs)
            if hi <= RATIO_RANGE[0]:
                return math.inf, 1.0
            r_ = minimize_scalar(lambda c: wins.cost(at(vs, fs, c)), method="bounded",
                                 bounds=(RATIO_RANGE[0], hi), options={"xatol": RATIO_XATOL})
            return float(r_.fun), float(r_.x)

        nodes = np.geomspace(VS_RANGE[0], VS_RANGE[1], SHOOT_NODES)
        fs_nodes = [fs_matched_at(v, plant) for v in nodes]
        ok = [i for i, f in enumerate(fs_nodes) if f]
        if len(ok) < 3:
            raise ValueError("the ramps' breakaway moments cannot be matched over the vs range")
        lv = np.log(nodes[ok])
        fs_of = PchipInterpolator(lv, np.log([fs_nodes[i] for i in ok]), axis=0)
        grid = np.geomspace(nodes[ok[0]], nodes[ok[-1]],
                            SHOOT_GRID if kind == "closed" else SHOOT_GRID_OPEN)
        cost = np.array([wins.cost(at(v, tuple(np.exp(fs_of(math.log(v)))))) for v in grid])
        exact, fs_at = {}, {}  # log vs -> (slip error, Fs) at the current ratio; -> Fs

        def c_exact(log_vs):
            key = round(log_vs, 12)
            if key not in exact:
                if key not in fs_at:
                    fs_at[key] = fs_matched_at(math.exp(log_vs), plant)
                fs = fs_at[key]
                exact[key] = (wins.cost(at(math.exp(log_vs), fs)) if fs else np.inf, fs)
            return exact[key][0]

        # the interpolated Fs(vs) only locates the basin: walk to it with the exact Fs
        step = math.log(SHOOT_STEP)
        lg_lo, lg_hi = math.log(grid[0]), math.log(grid[-1])

        def search(g):
            """Walk from ``g`` (log vs) to the basin, then Brent within one step of it."""
            for _ in range(SHOOT_WALK):
                left, mid, right = c_exact(g - step), c_exact(g), c_exact(g + step)
                if mid <= min(left, right):
                    break
                g = g - step if left < right else g + step
                if not lg_lo <= g <= lg_hi:
                    break
            left, right = c_exact(g - step), c_exact(g + step)
            r = minimize_scalar(c_exact, bounds=(g - step, g + step), method="bounded",
                                options={"xatol": 2e-3})
            return g, r, left, right

        def joint_start(g):
            """Open loop: vs and the Fc scale together (Nelder-Mead from ``g`` (log vs) and
            1.0, Fs(vs) interpolated), then the walk at that scale. Sets ``ratio``."""
            from scipy.optimize import minimize

            def err(y):
                lv, c = g + y[0] * step, 1.0 + y[1] * RATIO_STEP
                if not lg_lo <= lv <= lg_hi:
                    return math.inf
                fs_ = tuple(np.exp(fs_of(lv)))
                if not RATIO_RANGE[0] <= c <= ratio_hi(fs_):
                    return math.inf
                return wins.cost(at(math.exp(lv), fs_, c))

            r_ = minimize(err, np.zeros(2), method="Nelder-Mead", options={
                "initial_simplex": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], "xatol": 0.03,
                "fatol": 1e-6, "maxfev": RATIO_EVALS})
            if not np.isfinite(r_.fun):
                return g
            ratio[0] = 1.0 + float(r_.x[1]) * RATIO_STEP
            return g + float(r_.x[0]) * step

        def vs_at_sigma1(v0, factor):
            """The slips' minimum over vs within a step of ``v0`` (Brent, Fs matched at
            each vs) with sigma1 x ``factor``, at the current Fc scale; None if none."""
            q_plant = dict(plant)
            q_plant["sigma1"] = plant["sigma1"] * factor

            def c(lv):
                f_ = fs_matched_at(math.exp(lv), q_plant)
                if not f_:
                    return math.inf
                q = at(math.exp(lv), f_)
                q["sigma1"] = q_plant["sigma1"]
                return wins.cost(q)

            g_ = math.log(v0)
            r_ = minimize_scalar(c, bounds=(g_ - step, g_ + step), method="bounded",
                                 options={"xatol": SIGMA1_XATOL})
            return (math.exp(r_.x), float(r_.fun)) if np.isfinite(r_.fun) else None

        g0 = math.log(grid[int(np.argmin(cost))])
        g, r, left, right = search(g0)  # at the pools' rise (scale 1)
        vs, c_min = math.exp(r.x), float(r.fun)
        fs = exact[round(r.x, 12)][1]
        prof = {}  # open loop: the neighbours' (Fs, Fc scale, error), the scale profiled

        def neighbours(v0):
            """The neighbours of ``v0`` (x/÷ SHOOT_STEP), each at its profiled scale."""
            out = {}
            for k, v in ((0, v0 / SHOOT_STEP), (2, v0 * SHOOT_STEP)):
                f_ = fs_matched_at(v, plant) if lg_lo <= math.log(v) <= lg_hi else None
                out[k] = (f_, *profile(v, f_)[::-1]) if f_ else (None, 1.0, math.inf)
            return out

        if kind == "open" and fs:
            # two starts, the better kept (the scale profiled at each): the minimum at
            # scale 1, and the joint search of vs and the scale (whose interpolated Fs(vs)
            # can mislead it: on fcls's own rig-like logs it ended at 0.0293 where scale
            # 1 had 0.0236)
            best = (*profile(vs, fs), vs, fs, g)
            if abs(best[1] - 1.0) > RATIO_SKIP:  # else the rise there is the pools' already
                exact.clear()  # the walk's errors at scale 1: the joint search walks at its own
                g_b = joint_start(g0)
                g_b, r_b, _, _ = search(g_b)
                fs_b = exact[round(r_b.x, 12)][1]
                if fs_b:
                    got = profile(math.exp(r_b.x), fs_b)
                    if got[0] < best[0]:
                        best = (*got, math.exp(r_b.x), fs_b, g_b)
            c_min, ratio[0], vs, fs, g = best
            prof = neighbours(vs)
            # where a neighbour's profiled error is lower, the valley runs on: walk on
            # along the profile
            for _ in range(SHOOT_WALK):
                k = 0 if prof[0][2] < prof[2][2] else 2
                if not prof[k][2] < c_min:
                    break
                vs = vs / SHOOT_STEP if k == 0 else vs * SHOOT_STEP
                g = math.log(vs)
                fs, ratio[0], c_min = prof[k]
                prof = neighbours(vs)
            # then the vertex of the profile's parabola through the three, if lower
            c3 = [prof[0][2], c_min, prof[2][2]]
            if np.all(np.isfinite(c3)):
                a2, a1, _ = np.polyfit([g - step, g, g + step], c3, 2)
                g_v = -a1 / (2.0 * a2) if a2 > 0 else g
                f_v = fs_matched_at(math.exp(g_v), plant) if 0.05 * step < abs(g_v - g) < step \
                    else None
                if f_v:
                    got = profile(math.exp(g_v), f_v)
                    if got[0] < c_min:
                        c_min, ratio[0] = got
                        vs, fs, g = math.exp(g_v), f_v, g_v
                        prof = neighbours(vs)
            left, right = prof[0][2], prof[2][2]
        diag = {"shoot_vs": grid, "shoot_cost": cost, "shoot_exact": dict(exact)}
        damp = (1.0 / damping.factor, damping.factor)
        moved = None  # the slips' minimum with sigma1 x/÷ damping.factor: (vs, error) each
        if kind == "open" and fs and np.isfinite(c_min) and "sigma1" not in assume \
                and opt.fit_damping and val("sigma0") is not None \
                and plant.get("sigma1", 0.0) > 0 and lg_lo < g < lg_hi:
            # open loop the slips see the bristle damping (trial 18: zeta 0.4, vs -25 % at
            # the rule's, -4 % at the truth): their error there decides whether the
            # identification is run again at another sigma1 (fit_damping); the rule's pass
            # probes x/÷ SIGMA1_FINE too (trial 19's Q1, sigma1 0.6 x the rule's: 0.5 x was
            # above the rule's, between lower)
            fine = (1.0 / SIGMA1_FINE, SIGMA1_FINE) if damping.sigma1 is None else ()
            got = {f: vs_at_sigma1(vs, f) for f in damp + fine}
            moved = [got[f] for f in damp]
            diag["slip_error"], diag["sigma1_base"] = c_min, plant["sigma1"]
            diag["sigma1_probe"] = {f: m for f, m in got.items() if m}
        where = ", ".join(dict.fromkeys(e.path for e, *_ in getattr(wins, "items", [])))
        where = where or r3[0].path
        how = ("closed loop, multiple shooting, " + ("encoder position error, best "
               f"{shooting.KEEP_FRACTION:.0%} of the slips" if wins.by_position else
               "velocity error")) if kind == "closed" else (
               "open loop with the logged torque, the moments the slips pass "
               + "/".join(f"{f:.0%}" for f in openloop.TRAVEL_FRACTIONS)
               + f" of their travel, best {openloop.KEEP_FRACTION:.0%} of the slips")
        exp_name = "cosine_position" if r3 else "torque_ramps"
        src = (f"step 3: {where} ({exp_name}), {len(wins.windows)} slips from stuck "
               f"states re-simulated ({how}), Fs from the ramps' "
               f"breakaway moments for each vs; slip error {c_min:.3g} at the minimum, "
               f"{min(left, right):.3g} at vs x/÷ {SHOOT_STEP:g}")
        inside = lg_lo < g < lg_hi
        if kind == "closed":
            sharp = np.isfinite(c_min) and c_min < SHOOT_CONTRAST * min(left, right)
            test = ""
        else:  # open loop: the timing error's floor is model error (run-to-run friction)
            # the slips' errors at vs and at vs x/÷ SHOOT_STEP: the test, then the SE
            pts = [vs / SHOOT_STEP, vs, vs * SHOOT_STEP]
            fs_pts = [prof[0][0], fs, prof[2][0]] if fs else [None, None, None]
            # the test and the SE along vs at the minimum's own scale (as before at scale
            # 1): with the scale profiled at the neighbours too the valley's slope took the
            # dip away on fcls's own rig-like logs (lowest in 92 %, where it was 100 %)
            c_pts = [ratio[0]] * 3
            per = [wins.errors(at(v, f, c)) if f else None
                   for v, f, c in zip(pts, fs_pts, c_pts, strict=True)] if fs else [None] * 3
            share = _minimum_share(wins, [per[1], per[0], per[2]], rng)
            sharp = np.isfinite(c_min) and share >= OPEN_SHARE
            test = (f"; lowest in {share:.0%} of the slips resampled at its Fc scale, need "
                    f"{OPEN_SHARE:.0%}")
            src += test
        if not (fs and inside and sharp):
            why = (f"the slips of the {exp_name} runs do not single out a vs (error "
                   f"{c_min:.3g} at best, {min(left, right):.3g} at x/÷ {SHOOT_STEP:g}"
                   + test
                   + ("" if inside else f", at the edge of {grid[0]:.3g}..{grid[-1]:.3g} "
                      "rad/s") + ")")
            level = between_levels(wins, at(vs, fs)) if kind == "open" and fs else None
            shot2, allowed = unpinned(vs, fs, c_min, grid, cost, exact, plant, level) \
                if inside else (None, None)
            diag["vs_allowed"] = allowed
            if shot2 is not None and level is not None:
                diag["between_levels"] = level
            return steps.StepResult(3, "vs from low-velocity motion", "ran", estimates={
                "vs": steps.Estimate("vs", None, None, "rad/s", src, identified=False,
                                     reason=why)}, diagnostics=diag), shot2
        # uncertainty: the slips resampled, the vertex of a parabola through three points
        h = 0.05  # open loop the timing error is rugged on that scale: the walk's steps
        if kind == "closed":
            pts = [vs * (1 - h), vs, vs * (1 + h)]
            fs_pts = [fs_matched_at(pts[0], plant) or fs, fs,  # fs: the match at vs
                      fs_matched_at(pts[2], plant) or fs]
            per = [wins.errors(at(v, f)) for v, f in zip(pts, fs_pts, strict=True)]
        else:  # computed for the test above
            fs_pts = [f or fs for f in fs_pts]
            per = [row if row is not None else wins.errors(at(v, f))
                   for row, v, f in zip(per, pts, fs_pts, strict=True)]
        per = np.array(per)
        x3 = np.log(pts)

        def vertex(idx):
            c = [wins.aggregate(row) for row in per[:, idx]]
            a2, a1, _ = np.polyfit(x3, c, 2)
            if a2 <= 0:
                raise ValueError("no minimum")
            return math.exp(-a1 / (2 * a2))

        se = steps.block_bootstrap(vertex, len(wins.windows), 1, rng) if np.all(
            np.isfinite(per)) else None
        if se is not None and kind == "open":
            # the runs resampled too: a run's slips share its level and its model error
            se_runs = run_bootstrap(vertex, [e.path for e, *_ in wins.items], rng)
            if se_runs is not None and se_runs > se:
                src += (f"; standard error from the runs resampled ({se_runs:.2g}; the slips "
                        f"resampled: {float(se):.2g})")
                se = se_runs
        if se is not None and "sigma1" not in assume:
            # sigma1 is the damping rule's (zeta 1), not identified: the slips' minimum
            # moves with it (trial 18: zeta 0.4, vs -25 % at the rule, -4 % at the truth)
            if moved is None:
                moved = [vs_at_sigma1(vs, f) for f in damp]
            if all(moved):
                spread = max(abs(m[0] - vs) for m in moved)
                src += (f"; with sigma1 ({damping_words()}) x/÷ "
                        f"{damping.factor:.3g} the minimum moves to {moved[0][0]:.3g} / "
                        f"{moved[1][0]:.3g} rad/s, in its standard error")
                se = math.hypot(float(se), spread)
        level = between_levels(wins, at(vs, fs)) if kind == "open" else None
        if kind == "open":
            # the rise Fs/Fc of the low-velocity runs was fitted with vs: say where
            fc_now = tuple(ratio[0] * c for c in fc_dir)
            rise = "/".join(f"{f / c:.4g}" for f, c in zip(fs, fc_now, strict=True)) \
                if per_direction_fs else f"{fs[0] / fc_now[0]:.4g}"
            ratio_text = (f"fitted with vs, the slips' own Fc at {ratio[0]:.4g} x gross "
                          f"sliding's (their Stribeck rise Fs/Fc {rise}; the pools' "
                          f"{fs[0] / fc_dir[0]:.4g})")
            edge = min(ratio[0] - RATIO_RANGE[0], ratio_hi(fs) - ratio[0]) < 2 * RATIO_XATOL
            too_wide = se is not None and not se < VS_MAX_RSE * vs
            if edge or too_wide:
                why = (f"the slips do not pin vs: {ratio_text}" + (
                       f", at the edge of {RATIO_RANGE[0]:g}..{ratio_hi(fs):.3g}" if edge
                       else f"; standard error {se / vs:.0%} of the minimum {vs:.3g} "
                       f"rad/s, at most {VS_MAX_RSE:.0%}"))
                shot2, diag["vs_allowed"] = unpinned(vs, fs, c_min, grid, cost, exact, plant,
                                                     level)
                return steps.StepResult(3, "vs from low-velocity motion", "ran", estimates={
                    "vs": steps.Estimate("vs", None, None, "rad/s", src, identified=False,
                                         reason=why)}, diagnostics=diag), shot2
            src += f"; {ratio_text}"
            diag["fc_scale"] = ratio[0]
        est3 = steps.Estimate("vs", vs, None if se is None else float(se), "rad/s", src)
        extra = []  # vs's uncertainty through Fs(vs)
        for i in range(2 if per_direction_fs else 1):
            slope = (fs_pts[2][i] - fs_pts[0][i]) / (pts[2] - pts[0])
            extra.append(abs(slope * float(se)) if se is not None else 0.0)
        if level is not None:
            diag["between_levels"] = level
        return (steps.StepResult(3, "vs from low-velocity motion", "ran",
                                 estimates={"vs": est3}, diagnostics=diag),
                fs_step(fs, extra, "at the step-3 vs", vs, plant, level))

    def sigma1_spread(vs, plant, fs):
        """How far the matched Fs moves with sigma1 x/÷ ``damping.factor`` (per direction).

        sigma1 is the damping rule's (zeta = 1), not identified; the bristles' damping
        sets how far a ramp creeps before it breaks away, so the Fs matched to the
        breakaway moments depends on it (a held-out plant with sigma1 at 0.4 x the rule:
        Fs +2.5 % and +3.6 %). Nothing when sigma1 is assumed. Returns the spreads and a
        text for the source.
        """
        n_dir = 2 if per_direction_fs else 1
        if "sigma1" in assume or not fs:
            return [0.0] * n_dir, ""
        got = []
        for f in (1.0 / damping.factor, damping.factor):
            q = dict(plant)
            q["sigma1"] = plant["sigma1"] * f
            m = fs_matched_at(vs, q)
            if m:
                got.append(m)
        out = [max([abs(g[i] - fs[i]) for g in got] + [0.0]) for i in range(n_dir)]
        return out, (f"; with sigma1 ({damping_words()}) x/÷ "
                     f"{damping.factor:.3g} Fs moves by up to " + _per_direction(out, fs)
                     + ", in its standard error")

    def fs_step(fs, extra, at_what, vs, plant, level, caveat=""):
        """Step 2's result with ``fs`` (pos, neg) from the ramps' breakaway moments matched
        at ``vs`` on ``plant``; each standard error is the first pass's spread over the
        ramps with, in quadrature, ``extra`` (per direction), sigma1's spread
        (:func:`sigma1_spread`) and the between-experiments level ``tau`` of ``level``."""
        s1, s1_text = sigma1_spread(vs, plant, fs)
        extra = [math.hypot(a, b) for a, b in zip(extra, s1, strict=True)]
        if level is not None:  # the low-velocity runs' friction level against the ramps'
            extra = [math.hypot(a, level["tau"] * f) for a, f in zip(extra, fs, strict=False)]
        at_what += s1_text
        ramps_where = ", ".join(dict.fromkeys(e.path for e, _ in shoot_rows()))
        n_runs = len(dict.fromkeys(e.path for e, _ in shoot_rows()))
        which = (f"the first {SHOOT_RAMPS} breaking ramps'" if n_runs == 1 else
                 "the first breaking ramp's" + (" per direction" if per_direction_fs else ""))
        src2 = (f"step 2: {ramps_where} (torque_ramps), {which} moments matched by simulation "
                f"{at_what}" + (f", in each of {n_runs} runs (the median over the runs)"
                                if n_runs > 1 else ""))
        step2_now = first2  # the first pass: its spread over the ramps, its diagnostics
        est2 = {}
        for i, key in enumerate(("Fs_pos", "Fs_neg") if per_direction_fs else ("Fs",)):
            own = step2_now.estimates.get(key) or step2_now.estimates["Fs"]
            est2[key] = steps.Estimate(key, fs[i], math.hypot(own.std or 0.0, extra[i]),
                                       "N m", src2, caveat=caveat)
        if per_direction_fs:
            f_se = math.hypot(est2["Fs_pos"].std, est2["Fs_neg"].std) / 2
            est2["Fs"] = steps.Estimate("Fs", 0.5 * (fs[0] + fs[1]), f_se, "N m", src2,
                                        caveat=caveat)
        return steps.StepResult(2, "Fs from breakaway", "ran", estimates=est2,
                                diagnostics=step2_now.diagnostics)

    def unpinned(vs, fs, c_min, grid, cost, exact, plant, level=None):
        """Fs where the slips do not single out vs: matched at their best vs, its standard
        error widened by how far Fs(vs) moves over the vs they allow (slip error within
        ``VS_ALLOW`` x the best). The ramps' breakaway moments set Fs nearly whatever vs
        is (the session-7 held-out set: Fs_pos 4.306e-3 to 4.307e-3 N m over vs 0.0145 to
        0.031 rad/s), so this is far closer than step 2's peak bound (14 to 17 % low
        there). Returns the step-2 result and the allowed range (None if none)."""
        if not fs:
            return None, None
        seen = [(v, c) for v, c in zip(grid, cost, strict=True)]
        seen += [(math.exp(k), c) for k, (c, _f) in exact.items()]
        ok = [v for v, c in seen if np.isfinite(c) and c <= VS_ALLOW * c_min]
        lo, hi = min(ok + [vs]), max(ok + [vs])
        ends = [f for f in (fs_matched_at(lo, plant), fs_matched_at(hi, plant)) if f]
        extra = [max([abs(f[i] - fs[i]) for f in ends] + [0.0])
                 for i in range(2 if per_direction_fs else 1)]
        caveat = (f"matched at vs = {vs:.3g} rad/s, the slips' best, which they do not single "
                  f"out; over the vs they allow ({lo:.3g} to {hi:.3g} rad/s: slip error "
                  f"within {VS_ALLOW:g} x the best) Fs moves by up to "
                  + _per_direction(extra, fs) + ", in its standard error")
        return fs_step(fs, extra, f"at vs = {vs:.3g} rad/s (the slips' best)", vs, plant,
                       level, caveat=caveat), (vs, lo, hi)

    def step3_on(ex, rng_):
        s = ex.log.signals
        return steps.step3(
            s["t"], ex.u, ex.v, ex.a, km, val("J"), val("Fc"), val("Fs"), val("sigma2"),
            val("Fc_neg"), val("Fs_neg"), rng=rng_, source=f"{ex.path} (cosine_position)",
            track_error=(s["x_m"] - s["x_ref"]) if ex.noisy and "x_ref" in s else None,
            resolution=ex.resolution)

    def run3():
        return per_run(result, 3, "vs", r3, lambda e: step3_on(e, rng),
                       need=("J", "Fc", "Fs", "sigma2"))

    def slope_of(vs, h_at):
        """``d ln h / d ln vs``: least squares in log-log over the simulated points within
        vs x/÷ II_PROBE (the probes and the iterations near vs; a probe whose run has no
        usable steady sliding drops out). 0 where they span less than a factor 1.2."""
        pts = [(math.log(v), math.log(h)) for v, h in h_at.items()
               if h and vs / II_PROBE / 1.001 <= v <= vs * II_PROBE * 1.001]
        if len(pts) < 2 or max(p[0] for p in pts) - min(p[0] for p in pts) < math.log(1.2):
            return 0.0
        x, y = np.array(pts).T
        return float(np.polyfit(x, y, 1)[0])

    def indirect_se(vs, target, se_h, h_of, h_at):
        """vs's standard error from the indirect inference: ``se(ln vs) = se(ln h) / s``,
        ``s = d ln h / d ln vs`` from step 3 on the experiment simulated at vs x/÷
        II_PROBE, ``se(ln h)`` the logged value's own with the match's tolerance (uniform
        within ±II_TOL) in quadrature. Where h hardly depends on vs (the stick hunts over
        the steady range, as on ``make demo``'s sample data: vs 0.006 to 0.012 all give
        the logged value within 4 %), vs is barely determined and its standard error says
        so; beyond II_MAX_RSE it is not identified. Returns ``(se, why_not)``."""
        for f in (1.0 / II_PROBE, II_PROBE):
            h_of(vs * f)
        s = slope_of(vs, h_at)
        rel_h = math.hypot((se_h or 0.0) / target, II_TOL / math.sqrt(3.0))
        if s <= 0 or rel_h / s > II_MAX_RSE:
            probes = ", ".join(f"{v:.3g} -> {'none' if h_at.get(v) is None else f'{h_at[v]:.3g}'}"
                               for v in (vs * (1.0 / II_PROBE), vs, vs * II_PROBE))
            return None, (f"that relation hardly depends on vs here ({probes} rad/s): its "
                          f"standard error would exceed {II_MAX_RSE:.0%}")
        return vs * rel_h / s, ""

    def run3_indirect(plain):
        """vs such that step 3 on the simulated experiment gives what it gave on the log.

        Step 3's steady-state relation is biased where the stick hunts (below about
        1.6 vs under a 1 kHz loop). Simulating the experiment on the identified plant and
        running step 3 on that gives the method's own answer ``h(vs)``; the estimate is
        the ``vs`` with ``h(vs) = `` the logged value (indirect inference, multiplicative
        fixed-point iteration). If no such ``vs`` is found, vs is not identified.
        """
        from fcls_cli.loop import simulate

        est = plain.estimates.get("vs") if plain else None
        if est is None or not est.identified:
            return plain
        e3 = r3[0]
        target = est.value
        s0 = bristle_stiffness()
        p = dict(result.plant())
        p.setdefault("sigma0", s0)
        p.setdefault("sigma1", sigma1_of(s0))
        vs, history = target, []
        h_at = {}  # vs -> step 3 on the simulated experiment (None: no steady sliding)

        def h_of(v):
            if v not in h_at:
                p["vs"] = v
                sim = condition("cosine_position", e3.path, simulate(experiment_config(e3, p)))
                try:
                    h_at[v] = step3_on(sim, np.random.default_rng(opt.seed)).estimates["vs"].value
                except ValueError:  # no steady sliding in the simulated run
                    h_at[v] = None
            return h_at[v]

        # whether the experiment can be repeated does not depend on vs (> 0 throughout)
        p["vs"] = vs
        cfg = experiment_config(e3, p) if len(r3) == 1 else \
            "several runs: the steady-state value is pooled over them"
        if isinstance(cfg, str):  # cannot repeat the experiment: keep the plain value
            est.source += f"; not checked by simulation ({cfg})"
            est.caveat = est.caveat or ("from the steady-sliding relation alone, not "
                                        "checked by simulation: biased where the stick "
                                        "hunts near vs")
            return plain
        for _ in range(II_ITERATIONS):
            h = h_of(vs)
            history.append((vs, h))
            if not h:
                break
            ratio = target / h
            if abs(ratio - 1.0) <= II_TOL:  # h is a little rugged in vs (the stick slips)
                src = (f"{est.source}; corrected by simulation: step 3 on the identified "
                       f"plant's own experiment gives {h:.4g} rad/s for vs = {vs:.4g} "
                       f"(the logged value {target:.4g}), {len(history)} iterations")
                plain.diagnostics["indirect"] = history
                se, why = indirect_se(vs, target, est.std, h_of, h_at)
                if why:
                    plain.estimates["vs"] = steps.Estimate(
                        "vs", None, None, "rad/s", src, identified=False,
                        reason=f"step 3 gives {target:.3g} rad/s, reproduced by simulation at "
                               f"vs = {vs:.3g}, but {why}")
                    return plain
                probe = [h_at.get(vs * f) for f in (1.0 / II_PROBE, II_PROBE)]
                src += (f"; its standard error through the slope of that relation: vs x/÷ "
                        f"{II_PROBE:g} gives " + " and ".join(
                            "no steady-state value" if h_ is None else f"{h_:.4g} rad/s"
                            for h_ in probe)
                        + f" (d ln h / d ln vs = {slope_of(vs, h_at):.2g}), with the "
                        f"{II_TOL:.0%} tolerance of the match")
                plain.estimates["vs"] = steps.Estimate("vs", vs, se, "rad/s", src)
                return plain
            vs *= min(3.0, max(1.0 / 3.0, ratio)) ** 0.7  # damped: h grows faster than vs
        why = (f"step 3 gives {target:.3g} rad/s, but simulating the identified plant's own "
               f"experiment does not reproduce it for any vs tried ({len(history)}: "
               + ", ".join(f"{a:.3g} -> {'none' if b is None else f'{b:.3g}'}"
                           for a, b in history[-3:])
               + "): under this loop the stick hunts near vs and the steady-state relation "
               "does not determine vs")
        plain.estimates["vs"] = steps.Estimate("vs", None, None, "rad/s", est.source,
                                               identified=False, reason=why)
        plain.diagnostics["indirect"] = history
        return plain

    def run4():
        # no acceleration: in presliding the inertia torque is negligible (about 1e-6 of
        # the friction in the 0.5-Hz experiment), while one estimated from an encoder that
        # moves a few counts is noise (29 % of the friction's rms on the session-8
        # held-out logs), which in step 4's regressor biased sigma0 up by 9 %
        return per_run(result, 4, "sigma0", r4, lambda e: steps.step4(
            e.log.signals["t"], e.u, e.log.signals["x_m"], None, km, val("J"),
            e.resolution, val("Fs"), opt.min_counts, rng=rng,
            source=f"{e.path} (presliding)"), need=("J",))

    def bristle_stiffness():
        """sigma0, or where it is not identifiable the step-4 bound on it (good to a count)."""
        s0 = val("sigma0")
        if not s0:
            s4 = next((s for s in result.steps if s.step == 4), None)
            s0 = s4.diagnostics.get("rough_sigma0") if s4 else None
        return s0

    def elastic():
        """Rest-band allowance for the bristles' own deflection before breakaway."""
        s0 = bristle_stiffness()
        peak = max(float(np.max(np.abs(km * e.u))) for e in r2) if r2 else 0.0
        if s0:
            return 6.0 * peak / s0  # quasi-static presliding reaches 6 Fs/sigma0 at 0.9975 Fs
        return 0.0 if all(e.resolution > 0 for e in r2) else DEFAULT_BAND

    if r4:
        keep(run4())  # sigma0 first (plain slope): it sets the breakaway band of step 2
    else:
        absent("presliding", 4)
    have2, first2 = False, None
    if r2:
        first2 = run2(elastic())
        keep(first2)
        have2 = first2 is not None and bool(firsts)
        per_direction_fs = have2 and "Fs_pos" in first2.estimates
    else:
        absent("torque_ramps", 2)
    if r4 and "Fs" in result.plant():
        keep(run4())  # again, with the presliding law that needs Fs
    s0 = bristle_stiffness()
    if r1 and s0 and val("Fc"):
        keep(run1(SETTLE_EFOLDS * val("Fc") / s0))  # again, past the bristles' settling
    if r3 and "vs" in assume:
        result.steps.append(steps.StepResult(3, "vs from low-velocity motion", "skipped",
                                             "vs assumed"))
    elif r3:
        keep(run3())
        plain3 = next((s for s in result.steps if s.step == 3), None)
        if plain3 is not None and plain3.status == "failed":
            # no steady sliding in these runs (a stick that slips all the way, a foreign
            # controller): not bad input, the slips below may still give vs
            keep(steps.StepResult(3, "vs from low-velocity motion", "ran", plain3.message,
                                  estimates={"vs": steps.Estimate(
                                      "vs", None, None, "rad/s", "step 3 (steady sliding)",
                                      identified=False,
                                      reason=f"no steady sliding: {plain3.message}")}))
    else:
        absent("cosine_position", 3)
    if have2 and r3 and "vs" in result.estimates and bristle_stiffness():
        for _ in range(2):  # Fs from the breakaway moments by simulation, then vs again
            keep(run2_matched())
            keep(run3())
    if have2 and (r3 or len(r2) > 0) and bristle_stiffness() and "vs" not in assume \
            and all(val(k) is not None for k in ("J", "Fc", "sigma2", "Fs")):
        why_not = ""
        try:
            shot3, shot2 = run3_shooting()
        except ValueError as exc:  # cannot run on these logs: the plain step 3 stands
            shot3, shot2, why_not = None, None, str(exc)
        if shot3 is not None and shot3.estimates["vs"].identified:
            keep(shot3)
            keep(shot2)
            between_experiments(result, shot3.diagnostics.get("between_levels"))
        elif "vs" in result.estimates and r3:  # the plain step-3 value, checked by simulation
            checked = run3_indirect(next(s for s in result.steps if s.step == 3))
            keep(checked)
            if "vs" in result.estimates and checked.diagnostics.get("indirect"):
                keep(with_model_error(run2_matched()))
        elif shot3 is not None:  # neither way: both reasons
            before = result.not_identified.get("vs")
            keep(shot3)
            if shot2 is not None:  # Fs matched at the slips' best vs all the same
                keep(shot2)
                allowed = shot3.diagnostics.get("vs_allowed")
                if allowed:
                    result.stand_ins["vs"] = allowed
                between_experiments(result, shot3.diagnostics.get("between_levels"))
            if before:
                result.not_identified["vs"] = f"{before}; and {result.not_identified['vs']}"
        if why_not and "vs" in result.not_identified:
            result.not_identified["vs"] += f"; the slips could not be re-simulated: {why_not}"
        elif why_not and not r3:
            result.not_identified["vs"] = (f"no low-velocity (cosine_position) log, and the "
                                           f"ramps' slips could not be re-simulated: {why_not}")
        if "vs" in result.not_identified and r3 and r3[0].noisy:
            result.not_identified["vs"] += gain_hint(r3[0], val("Fc"), val("Fs"), km)
    if have2 and "vs" in result.assumed and bristle_stiffness():
        keep(with_model_error(run2_matched()))
    peak_caveat(result, bristle_stiffness() is not None)
    if damping.sigma1 is not None and "sigma1" not in assume and val("sigma0") is not None:
        result.estimates["sigma1"] = steps.Estimate(
            "sigma1", damping.sigma1, None, "N m s/rad",
            "the open-loop slips' error, lowest at this bristle damping (fit_damping)")
    elif val("sigma0") is not None and val("J") is not None and "sigma1" not in assume:
        s1 = damping_sigma1(val("sigma0"))
        how = "assumed sigma0" if "sigma0" in assume else "identified sigma0"
        result.estimates["sigma1"] = steps.Estimate(
            "sigma1", s1, None, "N m s/rad",
            f"damping rule sigma1 = 2 zeta sqrt(sigma0 J) - sigma2, zeta = {opt.zeta:g}, "
            f"from the {how} (not identifiable directly)")
    physical_filter(result)
    for name in PARAMS:
        if name not in result.plant() and name not in result.not_identified:
            result.not_identified[name] = "no step could determine it from these logs"
    if "sigma1" in result.not_identified and "sigma0" in result.not_identified:
        result.not_identified["sigma1"] = "follows from sigma0 (damping rule), which is not " \
                                          "identified"
    result.steps.sort(key=lambda s: s.step)
    result.checks = checks(result.plant())
    if result.checks.get("passivity") is False:
        result.warnings.append(
            "passivity check failed: " + result.checks["passivity_condition"] + " (a sufficient "
            "condition only: the thesis's own Table 3-1 plant fails it too; sigma1 is "
            + ("assumed)" if "sigma1" in assume else
               "the damping rule's, not identified)" if damping.sigma1 is None else
               "from the slips' error)"))
    return result


def slip_error(result):
    """Step 3's open-loop slip error at its minimum and its damping probes, or ``(None, {})``.

    The probes map a factor on the pass's sigma1 to ``(vs, error)``: the slips' minimum
    near vs with sigma1 times that factor (Fs matched again at each vs).
    """
    s3 = next((s for s in result.steps if s.step == 3 and s.diagnostics), None)
    if s3 is None or s3.diagnostics.get("slip_error") is None:
        return None, {}
    return s3.diagnostics["slip_error"], dict(s3.diagnostics.get("sigma1_probe") or {})


def fit_damping(first, run_pass, zeta=1.0):
    """The bristle damping from the open-loop slips: the passes run again at a better sigma1.

    sigma1 is not identifiable directly (the damping rule's, zeta 1, by default), but the
    slips' timing depends on it (trial 18's A, zeta 0.4: vs -25 % at the rule's, -4 % at
    the truth; ``DEV_A`` at zeta 0.4: vs not identified at the rule's, -1 % at the truth).
    Where the slips' error at the minimum with sigma1 x/÷ ``SIGMA1_FACTOR`` or x/÷
    ``SIGMA1_FINE`` (step 3's probes; the lowest of the four) is ``DAMPING_GAIN`` below
    the error at the rule's, the identification is run
    again at that sigma1 (a whole pass, so Fs, vs and the Fc scale are found at it, as
    ``--assume sigma1`` would), then probed x/÷ ``SIGMA1_FINE`` and walked on while each new
    pass's slip error falls by ``DAMPING_GAIN``; at most ``DAMPING_PASSES`` passes more,
    within ``DAMPING_RANGE`` x the rule's. The kept pass's sigma1 is reported as from the
    slips (no standard error: it is located to within the ladder's step, which its vs and
    Fs standard errors carry). Where no probe is lower the first pass stands.

    Parameters
    ----------
    first : IdentifyResult
        The pass at the damping rule's sigma1.
    run_pass : callable
        ``run_pass(Damping) -> IdentifyResult``.
    zeta : float
        The damping rule's zeta (for the source).

    Returns
    -------
    IdentifyResult
        The kept pass.
    """
    c, probe = slip_error(first)
    s3 = next((s for s in first.steps if s.step == 3 and s.diagnostics), None)
    rule = s3.diagnostics.get("sigma1_base") if s3 is not None else None
    if c is None or not probe or not rule or rule <= 0 or "sigma1" not in first.estimates:
        # no sigma1 without sigma0: a damping fitted on step 4's bound would be a second
        # stand-in, and on make bench's 40 logs it doubled identify's time (71 s, target 60)
        return first
    best, f_best = first, 1.0
    passes = {1.0: c}  # factor on the rule's sigma1 -> the slip error of a whole pass there
    probes = {round(f, 6): err for f, (_vs, err) in probe.items()}  # ... step 3's probes
    for _ in range(DAMPING_PASSES):
        k = min(probe, key=lambda q: probe[q][1])
        f_new = f_best * k
        key = round(f_new, 6)  # the ladder's points (0.707 x 0.707 and 0.5 are one)
        if not probe[k][1] < (1.0 - DAMPING_GAIN) * c \
                or not DAMPING_RANGE[0] * 0.999 <= f_new <= DAMPING_RANGE[1] * 1.001 \
                or key in passes:
            break
        got = run_pass(Damping(rule * f_new, SIGMA1_FINE))
        c_new, probe_new = slip_error(got)
        passes[key] = math.inf if c_new is None else c_new
        if c_new is None or not c_new < (1.0 - DAMPING_GAIN) * c:
            break
        best, f_best, c, probe = got, f_new, c_new, probe_new
        for f, (_vs, err) in probe.items():  # the latest pass's probe of a point counts
            probes[round(f_best * f, 6)] = err
    ladder = ", ".join(f"{f:.3g} x: {passes[f]:.3g}" if f in passes else
                       f"{f:.3g} x: {probes[f]:.3g} (probe)"
                       for f in sorted(set(passes) | set(probes)))
    text = (f"the open-loop slips' error with sigma1 at multiples of the damping rule's "
            f"{rule:.3g} N m s/rad (zeta {zeta:g}): {ladder}")
    if best is first:
        if len(passes) > 1:  # a pass was run and not kept
            first.notes.append(f"sigma1: the damping rule's kept; {text}")
        first.estimates["sigma1"].source += (
            f"; {text}: none {100 * DAMPING_GAIN:g} % below the rule's, so the rule's is kept"
            if len(passes) == 1 else f"; {text}: the passes elsewhere were not lower")
        return first
    best.estimates["sigma1"].source = (
        f"{text}; lowest at {f_best:.3g} x, where vs and Fs were found (their standard "
        f"errors carry sigma1 x/÷ {SIGMA1_FINE:.3g})")
    best.notes.append(f"sigma1 {rule * f_best:.3g} N m s/rad from the slips ({f_best:.3g} x "
                      f"the damping rule's; slip error {c:.3g}, {passes[1.0]:.3g} at the "
                      f"rule's)")
    return best


POOR_FIT = 1.0  # [fit]: an NRMSE above this (the error exceeds the logged motion) is warned
RAMP_POOR_FIT = 50.0  # ... on torque ramps (see fit_warnings)


def fit_warnings(fit):
    """A warning for each log that the identified plant does not explain (``[fit]``): one
    per log, or one line for the logs of an experiment (with the same stand-ins) where
    more than ``FIT_WARN_EACH`` of them are warned.

    ``nrmse_v`` is the velocity error over the logged velocity's RMS, ``nrmse_x`` the
    position error over the logged position's range: above ``POOR_FIT`` the simulated
    motion is further from the log than the log moved, so the plant (or its stand-ins)
    does not describe that log; a diverged simulation is warned too. A log driven by its
    logged torque is judged by ``nrmse_x`` (and by ``nrmse_v`` too on gross sliding):
    on a log that hardly moves the velocity is mostly sensor noise.
    """
    groups = {}  # (experiment, stand-ins) -> [(path, [(key, value)])]
    for path, entry in fit.items():
        # a log driven by its torque has both: the position error is the measure on one
        # that hardly moves (ramps, presliding, slow tracking), where the velocity is
        # mostly sensor noise; the velocity error counts on gross sliding
        keys = ("nrmse_v",) if "nrmse_x" not in entry else (
            ("nrmse_v", "nrmse_x") if entry.get("experiment") == "exp_torque" else ("nrmse_x",))
        # ramps: after each breakaway the stick accelerates and the position error grows
        # with the square of a timing error, so a ramp's NRMSE exceeds 1 even on the true
        # plant with the friction 1.5 % off (held-out trial 18: 0.4 to 8.2; the identified
        # plants there 1.5 to 26); step 2 matched the breakaway moments themselves
        limit = RAMP_POOR_FIT if entry.get("experiment") == "torque_ramps" else POOR_FIT
        bad = [(k, entry[k]) for k in keys if k in entry
               and (isinstance(entry[k], str) or entry[k] > limit)]
        if bad:
            key = (entry.get("experiment", "?"), entry.get("stand_ins", ""))
            groups.setdefault(key, []).append((path, bad))
    out = []
    for (exp, stand_ins), logs in groups.items():
        which = ("the identified plant" if not stand_ins else
                 "the plant [fit] simulated (the identified one with stand-ins for what was "
                 "not identified, below; not [plant] as written)")
        if len(logs) <= FIT_WARN_EACH:
            what = [(f"{path} ({exp})", ", ".join(
                f"{k} {v if isinstance(v, str) else f'{v:.3g}'}" for k, v in bad))
                for path, bad in logs]
        else:  # one line for many runs of one experiment
            vals = [v for _, bad in logs for _, v in bad]
            nums = [v for v in vals if not isinstance(v, str)]
            rng_ = (f"{min(nums):.3g} to {max(nums):.3g}" if nums else "") + (
                ", some diverged" if len(nums) < len(vals) else "")
            what = [(f"{len(logs)} {exp} logs ({logs[0][0]}, ...)", f"NRMSE {rng_}")]
        for name, text in what:
            out.append(f"[fit] {name}: {which} does not explain "
                       f"{'this log' if len(logs) <= FIT_WARN_EACH else 'them'} ({text}; above "
                       + (f"{POOR_FIT:g} the error exceeds the logged motion)" if exp !=
                          "torque_ramps" else f"{RAMP_POOR_FIT:g} on ramps: the error is "
                          f"that many times the logged motion)")
                       + (f"; {stand_ins}" if stand_ins else ""))
    return out


FIT_WARN_EACH = 3  # [fit] warnings: one per log up to this many logs of an experiment


def peak_caveat(result, have_sigma0):
    """Say why an Fs that is still step 2's peak bound was not refined by simulation.

    The refinement needs vs (identified or ``--assume vs``) and sigma0 (identified, its
    step-4 bound, or assumed); the caveat names what is missing, never "give --assume vs"
    to a user who gave it.
    """
    plant = result.plant()
    if "vs" not in plant:
        need = "vs is not identified: give --assume vs=VALUE"
    elif not have_sigma0:
        need = ("sigma0 is neither identified nor bounded: give a presliding log or "
                "--assume sigma0=VALUE")
    else:
        need = "the ramps' breakaway moments could not be matched by simulation"
    for k in ("Fs", "Fs_pos", "Fs_neg"):
        est = result.estimates.get(k)
        if est is not None and est.caveat and est.caveat.startswith(steps.FS_PEAK_BOUND):
            est.caveat = f"{steps.FS_PEAK_BOUND} ({need})"


def physical_filter(result):
    """Move every estimate that fails a physical check to ``not_identified`` (and warn).

    ``J > 0``, ``Fc > 0`` (each direction), ``Fs >= Fc`` (each direction), ``vs > 0``,
    ``sigma0 > 0``, ``sigma1 >= 0``, ``sigma2 >= 0``. A value that fails is not a result:
    it is never written to ``[plant]``.
    """
    est = result.estimates

    def value(k):
        e = est.get(k)
        return e.value if e is not None and e.value is not None else None

    def fail(k, why):
        e = est.pop(k, None)
        if e is None:
            return
        reason = f"identified {e.value:.4g} {e.units}, which fails the physical check {why}"
        result.not_identified[k] = reason
        result.warnings.append(f"{k}: {reason}; not written to [plant]")

    for k, rule in (("J", "J > 0"), ("vs", "vs > 0"), ("sigma0", "sigma0 > 0")):
        if value(k) is not None and not value(k) > 0:
            fail(k, rule)
    for k in ("Fc", "Fc_pos", "Fc_neg"):
        if value(k) is not None and not value(k) > 0:
            fail(k, f"{k} > 0")
    for k in ("sigma1", "sigma2"):
        if value(k) is not None and not value(k) >= 0:
            fail(k, f"{k} >= 0" + (" (the damping rule: sigma2 exceeds 2 zeta sqrt(sigma0 J))"
                                   if k == "sigma1" else ""))
    for suffix in ("", "_pos", "_neg"):
        fs, fc = value(f"Fs{suffix}"), value(f"Fc{suffix}") or value("Fc")
        if fs is not None and fc is not None and fs < fc:
            fail(f"Fs{suffix}", f"Fs{suffix} >= Fc{suffix} ({fc:.4g} N m)")


def checks(p):
    """Physical checks and the passivity condition (Olsson et al. 1998)."""
    out = {}
    if all(k in p for k in ("sigma1", "sigma2", "Fs", "Fc")) and p["Fc"] > 0:
        rhs = p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"]
        out["passivity"] = bool(p["sigma2"] > rhs)
        # the condition with the numbers and whether they meet it ("<=" where they fail)
        holds = ">" if out["passivity"] else "<="
        out["passivity_condition"] = (f"sigma2 > sigma1 (Fs - Fc) / Fc: {p['sigma2']:.4g} "
                                      f"{holds} {rhs:.4g}")
    if "Fs" in p and "Fc" in p:
        out["Fs_ge_Fc_gt_0"] = bool(p["Fs"] >= p["Fc"] > 0)
    if "J" in p:
        out["J_positive"] = bool(p["J"] > 0)
    if "vs" in p:
        out["vs_positive"] = bool(p["vs"] > 0)
    return out


def gain_hint(e, Fc, Fs, km):
    """What to change in a noisy-tacho ``cosine_position`` run whose gain is too high."""
    if e.log.attrs.get("source") != "simulation":  # a rig's controller is not fcls's PI
        return ""
    K = ((e.log.config or {}).get("controller") or {}).get("K")
    if not (isinstance(K, int | float) and Fs and Fc and Fs > Fc):
        return ""
    k_max = noisy_tacho_gain(Fc, Fs, km, max(e.sensors.tacho_noise, sensmod.NOISE_FLOOR))
    if K <= k_max:
        return ""
    return (f"; the log's gain K = {K:g} feeds the tacho noise back as torque jitter of "
            f"{K / k_max * NOISE_TORQUE_FRACTION:.2g} (Fs - Fc): repeat {e.name} with "
            f"--set controller.K={k_max:.2g} or less")


def experiment_config(e, p):
    """The configuration that repeats experiment ``e`` on plant ``p`` (or why it cannot)."""
    from fcls_cli.config import check_plant

    cfg = copy.deepcopy(e.log.config or {})
    if e.log.attrs.get("source") != "simulation":
        return "a rig log: its controller is not fcls's, so its experiment is not repeated"
    if cfg.get("reference", {}).get("name") not in EXPERIMENTS or "plant" not in cfg:
        return "the log's config does not describe its experiment"
    if getattr(e.log, "runs", None) and len(e.log.runs) > 1:
        return "one of several runs in a log"
    base = default_config()
    for section in ("run", "controller", "reference", "sensors", "disturbances",
                    "safeguard", "compensator"):
        base[section].update(cfg.get(section, {}))
    base["plant"].update({k: float(p[k]) for k in PARAMS})
    for k in ("Fc_pos", "Fc_neg", "Fs_pos", "Fs_neg"):
        base["plant"][k] = float(p[k]) if k in p else None
    base["seed"] = cfg.get("seed", 0)
    base["run"]["duration"] = e.log.duration
    try:
        check_plant(base["plant"])
    except UsageError as exc:
        return f"the identified plant is not physical: {exc}"
    return base


def validate(result, exps):
    """The identified plant against every logged run: ``[fit]``, NRMSE of velocity.

    A simulation log whose experiment can be repeated is simulated again on the
    identified plant (closed loop, its own config). Any other run (a rig's, whatever
    controller drove it) is driven by its logged torque, restarted from the logged state
    every ``openloop.FIT_WINDOW_S`` (:func:`.openloop.fit_windows`).
    """
    from fcls_cli.loop import simulate

    runs = [e for name in EXPERIMENTS for e in exps.get(name, [])]
    p, stand_ins = fit_plant(result)
    if isinstance(p, str):
        return {e.path: {"skipped": p} for e in runs}
    out = {}
    for e in runs:
        base = experiment_config(e, p)
        if isinstance(base, str):
            nrmse, nrmse_x, wins = openloop.fit_windows(e, p, p["Km"])
            out[e.path] = {"nrmse_v": nrmse if math.isfinite(nrmse) else "diverged",
                           "nrmse_x": nrmse_x if math.isfinite(nrmse_x) else "diverged",
                           "experiment": e.name,
                           "how": f"driven by the logged u, restarted from the logged state "
                                  f"every {openloop.FIT_WINDOW_S:g} s and at the end of every "
                                  f"stuck state ({wins} windows); nrmse_x: encoder position "
                                  "error over the logged position's range"}
            continue
        sim = simulate(base)
        n = min(sim.n, e.log.n)
        meas = e.log.signals["v_m"][:n]
        err = sim.signals["v_m"][:n] - meas
        denom = float(np.sqrt(np.mean(meas ** 2))) or 1.0
        out[e.path] = {"nrmse_v": float(np.sqrt(np.mean(err ** 2)) / denom),
                       "experiment": e.name}
    if stand_ins:
        for entry in out.values():
            entry["stand_ins"] = stand_ins
    return out


def fit_plant(result):
    """The plant ``[fit]`` simulates: the identified one, stand-ins for what is not.

    Returns ``(plant, stand_ins)``, ``stand_ins`` a sentence naming every value that was
    not identified and what stood in for it ("" if none), or ``(reason, "")`` if J, Fc,
    sigma2 or Km is missing (nothing can stand in for them). Decision: the fit of a log
    is always reported when the gross-sliding part is known, so a lab sees how well the
    plant it has explains every log; the stand-ins say what the fit could not test.
    - no vs (or no Fs): ``Fs = Fc`` per direction (no Stribeck rise: what the logs
      could not determine is left out, not guessed);
    - no sigma0: the step-4 bound (the stiffest bristles the encoder could not resolve)
      or, without one, bristles that deflect 1e-5 rad at Fc; sigma1 by the damping rule.
    """
    p = dict(result.plant())
    core = [k for k in ("Km", "J", "Fc", "sigma2") if k not in p]
    if core:
        return f"{', '.join(core)} not identified: no plant to simulate", ""
    said = []
    best = result.stand_ins.get("vs")
    if "vs" not in p and "Fs" in p and best:  # Fs was matched at the slips' best vs
        p["vs"] = best[0]
        said.append(f"vs = {best[0]:.3g} rad/s (the slips' best, not singled out; the "
                    "identified Fs was matched at it)")
    if "vs" not in p or "Fs" not in p:
        for d in ("", "_pos", "_neg"):
            if "Fc" + d in p:
                p["Fs" + d] = p["Fc" + d]
        p["vs"] = 1.0  # with Fs = Fc the Stribeck term is zero: vs has no effect
        said.append("Fs = Fc (vs not identified: no Stribeck rise)")
    if "sigma0" not in p:
        s4 = next((st for st in result.steps if st.step == 4), None)
        rough = s4.diagnostics.get("rough_sigma0") if s4 else None
        p["sigma0"] = float(rough) if rough else p["Fc"] / 1e-5
        said.append(f"sigma0 = {p['sigma0']:.3g} N m/rad ("
                    + ("the step-4 bound" if rough else "bristles deflecting 1e-5 rad at Fc")
                    + ")")
    if "sigma1" not in p:
        p["sigma1"] = max(2.0 * math.sqrt(p["sigma0"] * p["J"]) - p["sigma2"], 0.0)
        said.append(f"sigma1 = {p['sigma1']:.3g} N m s/rad (damping rule)")
    return p, ("not identified, stood in: " + "; ".join(said)) if said else ""


def to_toml_doc(result, command=""):
    """The parameter file as a TOML document (dict for tomli_w)."""
    plant = {k: float(v) for k, v in result.plant().items()
             if k in PARAMS or k.endswith(("_pos", "_neg"))}
    doc = {"plant": dict(sorted(plant.items(), key=lambda kv: (
        PARAMS.index(kv[0]) if kv[0] in PARAMS else 99, kv[0])))}
    doc["uncertainty"] = {k: float(e.std) for k, e in result.estimates.items()
                          if e.std is not None and math.isfinite(e.std)}
    doc["units"] = {k: UNITS.get(k, UNITS.get(k.split("_")[0], ""))
                    for k in doc["plant"]}
    doc["source"] = {k: e.source for k, e in result.estimates.items()}
    if result.assumed:
        doc["assumed"] = {k: float(v) for k, v in result.assumed.items()}
    if result.not_identified:
        doc["not_identified"] = dict(result.not_identified)
    caveats = {k: e.caveat for k, e in result.estimates.items() if e.caveat}
    if caveats:
        doc["caveats"] = caveats
    doc["steps"] = {f"step{s.step}": (s.status if not s.message else f"{s.status}: {s.message}")
                    for s in result.steps}
    doc["checks"] = result.checks
    if result.holdout:
        doc["holdout"] = dict(result.holdout)
    if result.between:
        doc["between_experiments"] = dict(result.between)
    doc["fit"] = {k: v for k, v in result.fit.items()}
    if result.notes or result.warnings:
        doc["notes"] = {"inputs": list(result.notes), "warnings": list(result.warnings)}
    doc["provenance"] = {"fcls": result.version, "command": command,
                         "inputs": [{"path": p, "experiment": n, "sha256": h}
                                    for p, n, h in result.inputs]}
    return doc
