"""``fcls identify``: logs of the identification experiments -> a parameter file.

Order (each step uses what the earlier ones found): step 1 (J, Fc, sigma2), step
2 (Fs, first pass), step 4 (sigma0), step 3 (vs), then steps 2 and 3 again with
the Stribeck correction of the breakaway peak. A step that cannot run does not
stop the others; the result says which ran and why the others did not.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from fcls_cli import __version__
from fcls_cli import log as logmod
from fcls_cli.config import PLANT, default_config
from fcls_cli.errors import DataError, UsageError
from fcls_cli.identify import shooting, steps
from fcls_cli.identify.design import NOISE_TORQUE_FRACTION, noisy_tacho_gain
from fcls_cli.references import EXPERIMENTS
from fcls_cli.schema import by_name

PARAMS = ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Km")
DEFAULT_BAND = 1e-4  # rad: step 2's rest band with an ideal encoder and no sigma0
SETTLE_EFOLDS = 30.0 # step 1: bristle e-fold distances (Fc/sigma0) to skip after a reversal
II_ITERATIONS, II_TOL = 8, 0.03  # step 3's correction by simulation: iterations, tolerance
VS_RANGE = (1e-4, 1.0)  # rad/s: where the multiple-shooting fit looks for vs
SHOOT_NODES, SHOOT_GRID, SHOOT_RAMPS = 9, 41, 2  # Fs(vs) nodes, vs grid, ramps matched
SHOOT_HORIZON = 30  # samples simulated past each ramp's measured breakaway
SHOOT_STEP, SHOOT_WALK = 1.47, 8  # exact search: step factor in vs, most steps walked
SHOOT_CONTRAST = 0.1  # the minimum must lie this far below the error at vs x/÷ SHOOT_STEP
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


@dataclass
class Experiment:
    """One log with its conditioned signals."""

    name: str
    path: str
    log: object
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray  # torque command centred on the sample instant, V
    resolution: float
    noisy: bool = False  # the tacho's noise hides accelerations


@dataclass
class IdentifyResult:
    """Estimates, what could not be determined, checks, fit and provenance."""

    estimates: dict = field(default_factory=dict)  # name -> steps.Estimate
    assumed: dict = field(default_factory=dict)
    not_identified: dict = field(default_factory=dict)  # name -> reason
    steps: list = field(default_factory=list)  # StepResult (and failed/skipped ones)
    checks: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)  # path -> {"nrmse_v": ...}
    inputs: list = field(default_factory=list)  # (path, experiment, sha256)
    version: str = __version__

    def plant(self):
        """The ``[plant]`` values (identified or assumed), name -> value."""
        out = {k: e.value for k, e in self.estimates.items() if e.value is not None}
        out.update(self.assumed)
        return out


def _experiment_of(log, path, forced):
    if forced:
        return forced
    name = (log.config or {}).get("reference", {}).get("name")
    if name in EXPERIMENTS:
        return name
    raise DataError(f"{path}: the log's config does not say which experiment it is; "
                    f"give --experiment ({', '.join(EXPERIMENTS)})")


def _resolution(log):
    cfg = (log.config or {}).get("sensors", {})
    res = cfg.get("encoder_resolution")
    if isinstance(res, int | float) and res > 0:
        return float(res)
    if res == 0.0 and log.attrs.get("source") == "simulation":
        return 0.0
    x = np.unique(log.signals["x_m"])
    if len(x) < 0.5 * len(log.signals["x_m"]) and len(x) > 1:
        return float(np.min(np.diff(x)))  # quantised: the smallest step
    return 0.0


def _tacho_var(log):
    noise = (log.config or {}).get("sensors", {}).get("tacho_noise")
    if isinstance(noise, int | float):
        return max(float(noise) ** 2, 1e-10)
    dv = np.diff(log.signals["v_m"])
    return max(float(np.median(np.abs(dv - np.median(dv)))) ** 2, 1e-10)


def load_experiments(paths, forced=None):
    """Read and condition every log (smoothed x, v, a; torque centred on the samples)."""
    if forced and forced not in EXPERIMENTS:
        raise UsageError(f"--experiment {forced!r}: choose one of {', '.join(EXPERIMENTS)}")
    if forced and len(paths) > 1:
        raise UsageError("--experiment applies to one log at a time")
    out = {}
    inputs = []
    for path in paths:
        log = logmod.read_log(path)
        name = _experiment_of(log, path, forced)
        log.require(NEEDS[name], f"by identification step {EXPERIMENTS.index(name) + 1}")
        if name in out:
            raise UsageError(f"{path}: a second {name} log ({out[name].path}); give one per "
                             "experiment")
        out[name] = condition(name, path, log)
        inputs.append((str(path), name, logmod.sha256(path)))
    return out, inputs


def condition(name, path, log):
    """One log's conditioned signals: smoothed x, v, a; torque centred on the samples."""
    res = _resolution(log)
    v_var = _tacho_var(log)
    s = log.signals
    x, v, a = steps.smooth_states(s["t"], s["x_m"], s["v_m"], max(res * res / 12, 1e-16),
                                  v_var)
    # u[k] is held over [t_k, t_k+1): the torque that matches a(t_k) is the mean of
    # the samples on either side of the instant
    u = s["u"].copy()
    u[1:] = 0.5 * (s["u"][1:] + s["u"][:-1])
    return Experiment(name, str(path), log, x, v, a, u, res, noisy=v_var > NOISY_TACHO ** 2)


def _km(experiments, assume):
    if "Km" in assume:
        return assume["Km"], True
    for e in experiments.values():
        km = (e.log.config or {}).get("plant", {}).get("Km")
        if isinstance(km, int | float) and e.log.attrs.get("source") == "simulation":
            return float(km), False
    return default_config()["plant"]["Km"], True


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


def identify(paths, experiment=None, assume=None, options=None):
    """Identify the LuGre plant from the experiments' logs.

    Parameters
    ----------
    paths : sequence of path-like
    experiment : str, optional
        The experiment of a single log whose config does not say.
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
        schema[k].check(v, f"--assume {k}")
    opt = options or Options()
    rng = np.random.default_rng(opt.seed)
    exps, inputs = load_experiments(paths, experiment)
    result = IdentifyResult(inputs=inputs)
    km, km_assumed = _km(exps, assume)
    if km_assumed:
        result.assumed["Km"] = km
    else:
        result.estimates["Km"] = steps.Estimate("Km", km, 0.0, "N m/A",
                                                "the motor constant the logs were made with")
    for k, v in assume.items():
        result.assumed[k] = v

    def keep(step_result):
        if step_result is None:
            return
        result.steps = [s for s in result.steps if s.step != step_result.step]
        result.steps.append(step_result)
        for name, est in step_result.estimates.items():
            if name in assume:
                continue
            if est.identified:
                result.estimates[name] = est
                result.not_identified.pop(name, None)
            else:  # the latest step decides: an earlier value does not survive it
                result.estimates.pop(name, None)
                result.not_identified[name] = est.reason

    def val(name):
        return result.plant().get(name)

    def absent(name, step):
        result.steps.append(steps.StepResult(step, f"step {step}", "skipped",
                                             f"no {name} log"))

    e1 = exps.get("exp_torque")
    e2, e3, e4 = exps.get("torque_ramps"), exps.get("cosine_position"), exps.get("presliding")

    def run1(settle=0.0):
        return _run(result, 1, "J, Fc, sigma2", lambda: steps.step1(
            e1.log.signals["t"], e1.u, e1.v, e1.a, km, opt.v_min, opt.forgetting, opt.tau,
            rng=rng, source=f"{e1.path} (exp_torque)", x=e1.x, settle=settle,
            u_held=e1.log.signals["u"]), where=e1.path)

    if e1:
        keep(run1())
    else:
        absent("exp_torque", 1)

    def run2(elastic=0.0):
        return _run(result, 2, "Fs", lambda: steps.step2(
            e2.log.signals["t"], e2.u, e2.log.signals["x_m"], e2.a, km, val("J"),
            e2.resolution, opt.band_counts, elastic, rng=rng, source=f"{e2.path} (torque_ramps)",
            Fc=val("Fc"), sigma2=val("sigma2") or 0.0, noisy=e2.noisy), need=("J",),
            where=e2.path)

    def damping_sigma1(s0):
        """``sigma1 = 2 zeta sqrt(sigma0 J) - sigma2``: the damping rule (spec step 4)."""
        return 2.0 * opt.zeta * math.sqrt(s0 * val("J")) - (val("sigma2") or 0.0)

    def sim_plant(s0):
        """The identified J, Fc, sigma2 with Km, ``s0`` and its damping-rule sigma1."""
        p = {k: val(k) for k in ("J", "Fc", "sigma2") if val(k) is not None}
        p.update(Km=km, sigma0=s0, sigma1=max(damping_sigma1(s0), 0.0))
        return p

    def match(first, plant, rows, horizon=None, xtol=1e-6):
        """Step 2 by simulation on ``rows`` of the first pass (:func:`steps.step2_matched`)."""
        return steps.step2_matched(
            e2.log.signals["t"], e2.log.signals["u"], e2.log.signals["x_m"], km, plant,
            first.diagnostics["band"], e2.resolution, rows,
            source=f"{e2.path} (torque_ramps)", horizon=horizon, xtol=xtol)

    def run2_matched(first):
        """Step 2 again: each ramp's Fs from its breakaway moment, by simulation."""
        plant = sim_plant(bristle_stiffness())
        for k in ("vs", "Fc_pos", "Fc_neg"):
            if val(k) is not None:
                plant[k] = val(k)
        return _run(result, 2, "Fs", lambda: match(first, plant, first.diagnostics["ramps"]),
                    need=("J", "Fc", "sigma2", "vs"), where=e2.path)

    def fs_matched_at(first, vs, plant):
        """Fs from the first breaking ramps' moments, for a given vs (None if none match)."""
        rows = [r for r in first.diagnostics["ramps"] if r[2] is not None][:SHOOT_RAMPS]
        q = dict(plant)
        q["vs"] = vs
        try:
            return match(first, q, rows, SHOOT_HORIZON, 1e-5).estimates["Fs"].value
        except ValueError:
            return None

    def run3_shooting(first):
        """vs and Fs from the slips of the cosine experiment (:mod:`.shooting`)."""
        from scipy.interpolate import PchipInterpolator
        from scipy.optimize import minimize_scalar

        p = sim_plant(bristle_stiffness())
        p.update(Fs=first.estimates["Fs"].value, vs=VS_RANGE[1])
        cfg = experiment_config(e3, p)
        if isinstance(cfg, str):
            raise ValueError(cfg)
        wins = shooting.SlipWindows(e3, cfg)
        plant = dict(cfg["plant"])
        plant.update(Fs_pos=None, Fs_neg=None)

        def at(vs, fs):
            q = dict(plant)
            q["vs"], q["Fs"] = vs, fs
            return q

        nodes = np.geomspace(VS_RANGE[0], VS_RANGE[1], SHOOT_NODES)
        fs_nodes = [fs_matched_at(first, v, plant) for v in nodes]
        ok = [i for i, f in enumerate(fs_nodes) if f]
        if len(ok) < 3:
            raise ValueError("the ramps' breakaway moments cannot be matched over the vs range")
        lv = np.log(nodes[ok])
        fs_of = PchipInterpolator(lv, np.log([fs_nodes[i] for i in ok]))
        grid = np.geomspace(nodes[ok[0]], nodes[ok[-1]], SHOOT_GRID)
        cost = np.array([wins.cost(at(v, math.exp(fs_of(math.log(v))))) for v in grid])
        exact = {}

        def c_exact(log_vs):
            key = round(log_vs, 12)
            if key not in exact:
                fs = fs_matched_at(first, math.exp(log_vs), plant)
                exact[key] = (wins.cost(at(math.exp(log_vs), fs)) if fs else np.inf, fs)
            return exact[key][0]

        # the interpolated Fs(vs) only locates the basin: walk to it with the exact Fs
        step = math.log(SHOOT_STEP)
        lg_lo, lg_hi = math.log(grid[0]), math.log(grid[-1])
        g = math.log(grid[int(np.argmin(cost))])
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
        vs, c_min = math.exp(r.x), float(r.fun)
        fs = exact[round(r.x, 12)][1]
        src = (f"step 3: {e3.path} (cosine_position), {len(wins.windows)} slips from stuck "
               f"states re-simulated (closed loop, multiple shooting, "
               + ("encoder position error, best "
                  f"{shooting.KEEP_FRACTION:.0%} of the slips" if wins.by_position else
                  "velocity error") + "), Fs from the ramps' "
               f"breakaway moments for each vs; slip error {c_min:.3g} at the minimum, "
               f"{min(left, right):.3g} at vs x/÷ {SHOOT_STEP:g}")
        diag = {"shoot_vs": grid, "shoot_cost": cost, "shoot_exact": dict(exact)}
        inside = lg_lo < g < lg_hi
        sharp = np.isfinite(c_min) and c_min < SHOOT_CONTRAST * min(left, right)
        if not (fs and inside and sharp):
            why = (f"the slips of the cosine experiment do not single out a vs (error "
                   f"{c_min:.3g} at best, {min(left, right):.3g} at x/÷ {SHOOT_STEP:g}"
                   + ("" if inside else f", at the edge of {grid[0]:.3g}..{grid[-1]:.3g} "
                      "rad/s") + ")")
            return steps.StepResult(3, "vs from low-velocity motion", "ran", estimates={
                "vs": steps.Estimate("vs", None, None, "rad/s", src, identified=False,
                                     reason=why)}, diagnostics=diag), None
        # uncertainty: the slips resampled, the vertex of a parabola through three points
        h = 0.05
        pts = [vs * (1 - h), vs, vs * (1 + h)]
        fs_pts = [fs_matched_at(first, pts[0], plant) or fs, fs,  # fs: the match at vs
                  fs_matched_at(first, pts[2], plant) or fs]
        per = np.array([wins.errors(at(v, f)) for v, f in zip(pts, fs_pts, strict=True)])
        x3 = np.log(pts)

        def vertex(idx):
            c = [wins.aggregate(row) for row in per[:, idx]]
            a2, a1, _ = np.polyfit(x3, c, 2)
            if a2 <= 0:
                raise ValueError("no minimum")
            return math.exp(-a1 / (2 * a2))

        se = steps.block_bootstrap(vertex, len(wins.windows), 1, rng) if np.all(
            np.isfinite(per)) else None
        est3 = steps.Estimate("vs", vs, None if se is None else float(se), "rad/s", src)
        src2 = (f"step 2: {e2.path} (torque_ramps), the first {SHOOT_RAMPS} breaking ramps' "
                "moments matched by simulation at the step-3 vs")
        # Fs's own spread over the ramps, and vs's carried through Fs(vs) (slope at vs)
        fs_se = first.estimates["Fs"].std or 0.0
        if se is not None:
            fs_se = math.hypot(fs_se, (fs_pts[2] - fs_pts[0]) / (pts[2] - pts[0]) * float(se))
        est2 = steps.Estimate("Fs", fs, fs_se, "N m", src2)
        return (steps.StepResult(3, "vs from low-velocity motion", "ran",
                                 estimates={"vs": est3}, diagnostics=diag),
                steps.StepResult(2, "Fs from breakaway", "ran", estimates={"Fs": est2},
                                 diagnostics=first.diagnostics))

    def step3_on(ex, rng_):
        s = ex.log.signals
        return steps.step3(
            s["t"], ex.u, ex.v, ex.a, km, val("J"), val("Fc"), val("Fs"), val("sigma2"),
            val("Fc_neg"), val("Fs_neg"), rng=rng_, source=f"{e3.path} (cosine_position)",
            track_error=(s["x_m"] - s["x_ref"]) if ex.noisy and "x_ref" in s else None,
            resolution=ex.resolution)

    def run3():
        return _run(result, 3, "vs", lambda: step3_on(e3, rng),
                    need=("J", "Fc", "Fs", "sigma2"), where=e3.path)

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
        target = est.value
        s0 = bristle_stiffness()
        p = dict(result.plant())
        p.setdefault("sigma0", s0)
        p.setdefault("sigma1", max(damping_sigma1(s0), 0.0))
        vs, history = target, []
        for _ in range(II_ITERATIONS):
            p["vs"] = vs
            cfg = experiment_config(e3, p)
            if isinstance(cfg, str):  # cannot repeat the experiment: keep the plain value
                est.source += f"; not checked by simulation ({cfg})"
                return plain
            sim = condition("cosine_position", e3.path, simulate(cfg))
            h = step3_on(sim, np.random.default_rng(opt.seed)).estimates["vs"].value
            history.append((vs, h))
            if not h:
                break
            ratio = target / h
            if abs(ratio - 1.0) <= II_TOL:  # h is a little rugged in vs (the stick slips)
                se = None if est.std is None else est.std * vs / target
                src = (f"{est.source}; corrected by simulation: step 3 on the identified "
                       f"plant's own experiment gives {h:.4g} rad/s for vs = {vs:.4g} "
                       f"(the logged value {target:.4g}), {len(history)} iterations")
                plain.estimates["vs"] = steps.Estimate("vs", vs, se, "rad/s", src)
                plain.diagnostics["indirect"] = history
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
        return _run(result, 4, "sigma0", lambda: steps.step4(
            e4.log.signals["t"], e4.u, e4.log.signals["x_m"], e4.a, km, val("J"),
            e4.resolution, val("Fs"), opt.min_counts, rng=rng,
            source=f"{e4.path} (presliding)"), need=("J",), where=e4.path)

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
        peak = float(np.max(np.abs(km * e2.u))) if e2 else 0.0
        if s0:
            return 6.0 * peak / s0  # quasi-static presliding reaches 6 Fs/sigma0 at 0.9975 Fs
        return 0.0 if e2.resolution > 0 else DEFAULT_BAND

    if e4:
        keep(run4())  # sigma0 first (plain slope): it sets the breakaway band of step 2
    else:
        absent("presliding", 4)
    first2 = None
    if e2:
        first2 = run2(elastic())
        keep(first2)
    else:
        absent("torque_ramps", 2)
    if e4 and "Fs" in result.plant():
        keep(run4())  # again, with the presliding law that needs Fs
    s0 = bristle_stiffness()
    if e1 and s0 and val("Fc"):
        keep(run1(SETTLE_EFOLDS * val("Fc") / s0))  # again, past the bristles' settling
    if e3:
        keep(run3())
    else:
        absent("cosine_position", 3)
    if first2 is not None and e3 and "vs" in result.estimates and bristle_stiffness():
        for _ in range(2):  # Fs from the breakaway moments by simulation, then vs again
            keep(run2_matched(first2))
            keep(run3())
    if first2 is not None and e3 and bristle_stiffness() and "vs" not in assume \
            and all(val(k) is not None for k in ("J", "Fc", "sigma2")):
        why_not = ""
        try:
            shot3, shot2 = run3_shooting(first2)
        except ValueError as exc:  # cannot run on these logs: the plain step 3 stands
            shot3, shot2, why_not = None, None, str(exc)
        if shot3 is not None and shot3.estimates["vs"].identified:
            keep(shot3)
            keep(shot2)
        elif "vs" in result.estimates:  # the plain step-3 value, checked by simulation
            checked = run3_indirect(next(s for s in result.steps if s.step == 3))
            keep(checked)
            if "vs" in result.estimates and checked.diagnostics.get("indirect"):
                keep(run2_matched(first2))
        elif shot3 is not None:  # neither way: both reasons
            before = result.not_identified.get("vs")
            keep(shot3)
            if before:
                result.not_identified["vs"] = f"{before}; and {result.not_identified['vs']}"
        if why_not and "vs" in result.not_identified:
            result.not_identified["vs"] += f"; the slips could not be re-simulated: {why_not}"
        if "vs" in result.not_identified and e3.noisy:
            result.not_identified["vs"] += gain_hint(e3, val("Fc"), val("Fs"), km)
    if first2 is not None and "vs" in result.assumed and bristle_stiffness():
        keep(run2_matched(first2))
    if val("sigma0") is not None and val("J") is not None and "sigma1" not in assume:
        s1 = damping_sigma1(val("sigma0"))
        how = "assumed sigma0" if "sigma0" in assume else "identified sigma0"
        result.estimates["sigma1"] = steps.Estimate(
            "sigma1", s1, None, "N m s/rad",
            f"damping rule sigma1 = 2 zeta sqrt(sigma0 J) - sigma2, zeta = {opt.zeta:g}, "
            f"from the {how} (not identifiable directly)")
    for name in PARAMS:
        if name not in result.plant() and name not in result.not_identified:
            result.not_identified[name] = "no step could determine it from these logs"
    if "sigma1" in result.not_identified and "sigma0" in result.not_identified:
        result.not_identified["sigma1"] = "follows from sigma0 (damping rule), which is not " \
                                          "identified"
    result.steps.sort(key=lambda s: s.step)
    result.checks = checks(result.plant())
    result.fit = validate(result, exps)
    return result


def checks(p):
    """Physical checks and the passivity condition (Olsson et al. 1998)."""
    out = {}
    if all(k in p for k in ("sigma1", "sigma2", "Fs", "Fc")) and p["Fc"] > 0:
        rhs = p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"]
        out["passivity"] = bool(p["sigma2"] > rhs)
        out["passivity_condition"] = (f"sigma2 > sigma1 (Fs - Fc) / Fc: {p['sigma2']:.4g} > "
                                      f"{rhs:.4g}")
    if "Fs" in p and "Fc" in p:
        out["Fs_ge_Fc_gt_0"] = bool(p["Fs"] >= p["Fc"] > 0)
    if "J" in p:
        out["J_positive"] = bool(p["J"] > 0)
    if "vs" in p:
        out["vs_positive"] = bool(p["vs"] > 0)
    return out


def gain_hint(e, Fc, Fs, km):
    """What to change in a noisy-tacho ``cosine_position`` run whose gain is too high."""
    K = ((e.log.config or {}).get("controller") or {}).get("K")
    if not (isinstance(K, int | float) and Fs and Fc and Fs > Fc):
        return ""
    k_max = noisy_tacho_gain(Fc, Fs, km, math.sqrt(_tacho_var(e.log)))
    if K <= k_max:
        return ""
    return (f"; the log's gain K = {K:g} feeds the tacho noise back as torque jitter of "
            f"{K / k_max * NOISE_TORQUE_FRACTION:.2g} (Fs - Fc): repeat {e.name} with "
            f"--set controller.K={k_max:.2g} or less")


def experiment_config(e, p):
    """The configuration that repeats experiment ``e`` on plant ``p`` (or why it cannot)."""
    from fcls_cli.config import check_plant

    cfg = copy.deepcopy(e.log.config or {})
    if cfg.get("reference", {}).get("name") not in EXPERIMENTS or "plant" not in cfg:
        return "the log's config does not describe its experiment"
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
    """Simulate the identified plant on each logged experiment; NRMSE of v against the log."""
    from fcls_cli.loop import simulate

    p = result.plant()
    if any(k not in p for k in PARAMS):
        return {e.path: {"skipped": "the plant is not complete (see not_identified)"}
                for e in exps.values()}
    out = {}
    for e in exps.values():
        base = experiment_config(e, p)
        if isinstance(base, str):
            out[e.path] = {"skipped": base}
            continue
        sim = simulate(base)
        n = min(sim.n, e.log.n)
        meas = e.log.signals["v_m"][:n]
        err = sim.signals["v_m"][:n] - meas
        denom = float(np.sqrt(np.mean(meas ** 2))) or 1.0
        out[e.path] = {"nrmse_v": float(np.sqrt(np.mean(err ** 2)) / denom),
                       "experiment": e.name}
    return out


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
    doc["fit"] = {k: v for k, v in result.fit.items()}
    doc["provenance"] = {"fcls": result.version, "command": command,
                         "inputs": [{"path": p, "experiment": n, "sha256": h}
                                    for p, n, h in result.inputs]}
    return doc
