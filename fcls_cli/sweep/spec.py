"""A study's specification: TOML file and command-line options, validated before work.

A spec (``fcls sweep SPEC.toml``; every table optional)::

    seed = 1                       # the study's seed: every point's seed derives from it
    compensators = ["coulomb", "lim=coulomb:margin=4"]   # `fcls compensate` variants
    quantile = 0.0                 # robust rule: 0 = best worst case, else best q-quantile
    heatmap = ["compensator.tanh_gain", "compensator.margin"]

    [base]                         # every point's run, as `fcls simulate` builds it
    preset = "fcls2001"
    reference = "sine"
    duration = 20.0
    params = "params.toml"         # optional [plant] file (relative to the spec)
    set = ["sensors.tacho_noise=0.02"]

    [[scenario]]                   # optional; default one scenario, the base
    name = "rig"
    reference = "turnaround"
    set = ["sensors.encoder_resolution=1.32e-5"]

    [grid]                         # SECTION.KEY = [values]: every combination
    "compensator.tanh_gain" = [10, 100, 1000]
    [range]                        # SECTION.KEY = "LO:HI:N[:log]": N values
    "controller.K" = "0.05:0.2:4:log"
    [random]                       # n > 0: n random settings instead of the grid
    n = 20
    [plants]                       # Monte Carlo over the identified plant
    n = 200
    params = "params.toml"         # its [uncertainty] (and an optional [correlation])
    scale = 1.0                    # multiplies every standard error

Keys are ``SECTION.KEY`` of ``fcls keys``; a ``compensator.KEY`` applies to each
compensator that has the key (a compensator without it runs once per setting of the
others). The spec names no files but ``params``; they are read relative to the spec.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fcls_cli.compensators import COMPENSATORS
from fcls_cli.config import PRESETS, SECTIONS, read_toml, reference_params
from fcls_cli.errors import UsageError
from fcls_cli.references import REFERENCES
from fcls_cli.replay import parse_variant
from fcls_cli.schema import by_name, shown
from fcls_cli.validate import POINTS_ENV, check_memory, max_points

TOP_KEYS = {"seed", "compensators", "quantile", "heatmap", "base", "scenario", "grid", "range",
            "random", "plants"}
BASE_KEYS = {"preset", "reference", "duration", "params", "set"}
SCENARIO_KEYS = {"name", "preset", "reference", "duration", "set"}
PLANT_KEYS = {"n", "params", "scale"}
MAX_POINTS = 10_000_000


@dataclass
class Scenario:
    """One scenario: what differs from the base run (reference, preset, sensors, ...)."""

    name: str
    preset: str
    reference: str | None
    duration: float | None
    sets: list


@dataclass
class Spec:
    """A validated study specification (plain data: it is stored with the study)."""

    seed: int = 0
    compensators: list = field(default_factory=lambda: ["coulomb"])
    quantile: float = 0.0
    heatmap: list = field(default_factory=list)
    preset: str = "fcls2001"
    reference: str | None = None
    duration: float | None = None
    params: str | None = None
    sets: list = field(default_factory=list)
    scenarios: list = field(default_factory=list)
    grid: dict = field(default_factory=dict)  # key -> list of values (text or numbers)
    ranges: dict = field(default_factory=dict)  # key -> "LO:HI:N[:log]"
    random: int = 0
    plants: int = 0
    plant_params: str | None = None
    plant_scale: float = 1.0

    def to_json(self):
        """Canonical JSON (the study's identity: a resumed sweep must match it)."""
        return json.dumps(asdict(self), sort_keys=True, separators=(",", ":"))

    def swept_keys(self):
        """The swept keys, grid first, in the spec's order."""
        return [*self.grid, *[k for k in self.ranges if k not in self.grid]]


def _num(where, value, low=None, integer=False):
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"{where}: expected a number, got {shown(value)}")
    if not math.isfinite(value) or (integer and not float(value).is_integer()):
        raise UsageError(f"{where}: expected {'an integer' if integer else 'a finite number'}, "
                         f"got {shown(value)}")
    if low is not None and value < low:
        raise UsageError(f"{where}: must be >= {low}, got {shown(value)}")
    return int(value) if integer else float(value)


def _text_list(where, value):
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise UsageError(f"{where}: expected a list of strings, got {shown(value)}")
    return list(value)


def _unknown(where, keys, valid):
    bad = sorted(set(keys) - set(valid))
    if bad:
        raise UsageError(f"{where}: unknown key {bad[0]!r}; valid: {', '.join(sorted(valid))}")


def check_key(key, where="sweep key"):
    """A swept ``SECTION.KEY``: known section and key (``fcls keys``)."""
    if not isinstance(key, str) or "." not in key:
        raise UsageError(f"{where} {shown(key)}: expected SECTION.KEY (see `fcls keys`)")
    section, name = key.split(".", 1)
    if section == "compensator":
        if not any(name in by_name(c.params) for c in COMPENSATORS.values()):
            raise UsageError(f"{where} {shown(key)}: no compensator has the key {name!r}")
        return section, name
    if section == "reference":
        if name not in by_name(reference_params()):
            raise UsageError(f"{where} {shown(key)}: unknown reference key {name!r}")
        return section, name
    if section not in SECTIONS:
        raise UsageError(f"{where} {shown(key)}: unknown section {section!r}; valid: "
                         f"{', '.join([*SECTIONS, 'reference', 'compensator'])}")
    if name not in by_name(SECTIONS[section]):
        raise UsageError(f"{where} {shown(key)}: unknown key {name!r} of [{section}]; valid: "
                         f"{', '.join(p.name for p in SECTIONS[section])}")
    return section, name


def parse_range(key, text):
    """``LO:HI:N[:log]`` -> list of N floats (log-spaced with ``log``)."""
    where = f"--range {key}={text}"
    if not isinstance(text, str):
        raise UsageError(f"{where}: expected \"LO:HI:N[:log]\"")
    parts = text.split(":")
    if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] not in ("log", "lin")):
        raise UsageError(f"{where}: expected LO:HI:N[:log]")
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise UsageError(f"{where}: LO and HI must be numbers, N an integer") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or n < 1:
        raise UsageError(f"{where}: LO and HI must be finite, N >= 1")
    log = len(parts) == 4 and parts[3] == "log"
    if log:
        if lo <= 0.0 or hi <= 0.0:
            raise UsageError(f"{where}: a log range needs LO, HI > 0")
        return [float(x) for x in np.geomspace(lo, hi, n)], True
    return [float(x) for x in np.linspace(lo, hi, n)], False


def _values(key, values):
    if not isinstance(values, list) or not values:
        raise UsageError(f"grid {key}: expected a non-empty list of values")
    for v in values:
        if not isinstance(v, str | int | float) or (isinstance(v, float) and not math.isfinite(v)):
            raise UsageError(f"grid {key}: value {shown(v)} is not a finite number or text")
    return list(values)


def parse_grid_option(text):
    """``KEY=V1,V2,...`` of ``--grid``."""
    key, sep, rest = text.partition("=")
    if not sep or not rest.strip():
        raise UsageError(f"--grid {shown(text)}: expected KEY=V1,V2,...")
    vals = []
    for v in rest.split(","):
        v = v.strip()
        try:
            vals.append(int(v) if v.lstrip("-").isdigit() else float(v))
        except ValueError:
            vals.append(v)
    return key.strip(), vals


def parse_range_option(text):
    key, sep, rest = text.partition("=")
    if not sep:
        raise UsageError(f"--range {shown(text)}: expected KEY=LO:HI:N[:log]")
    return key.strip(), rest.strip()


def load_spec(path=None, grid=(), ranges=(), random=None, plants=None, params=None,
              compensators=(), seed=None, base_sets=(), quantile=None):
    """Read ``path`` (optional) and overlay the command-line options; validate."""
    doc = {}
    root = Path(".")
    if path is not None:
        doc = read_toml(path)
        root = Path(path).parent
    where = str(path) if path is not None else "options"
    _unknown(where, doc, TOP_KEYS)
    spec = Spec()

    def rel(p):
        if p is None:
            return None
        if not isinstance(p, str):
            raise UsageError(f"{where}: params must be a path, got {shown(p)}")
        q = Path(p)
        return str((q if q.is_absolute() else root / q).absolute())

    if "seed" in doc:
        spec.seed = _num(f"{where}: seed", doc["seed"], 0, integer=True)
    if "compensators" in doc:
        spec.compensators = _text_list(f"{where}: compensators", doc["compensators"])
    if "quantile" in doc:
        spec.quantile = _num(f"{where}: quantile", doc["quantile"], 0.0)
    if "heatmap" in doc:
        spec.heatmap = _text_list(f"{where}: heatmap", doc["heatmap"])
    base = doc.get("base", {})
    if not isinstance(base, dict):
        raise UsageError(f"{where}: [base] must be a table")
    _unknown(f"{where}: [base]", base, BASE_KEYS)
    spec.preset = base.get("preset", spec.preset)
    spec.reference = base.get("reference")
    if "duration" in base:
        spec.duration = _num(f"{where}: base.duration", base["duration"], 0.0)
    spec.params = rel(base.get("params"))
    spec.sets = _text_list(f"{where}: base.set", base.get("set", [])) + list(base_sets)
    scenarios = doc.get("scenario", [])
    if not isinstance(scenarios, list):  # [[scenario]] tables; `scenario = 5` is not one
        raise UsageError(f"{where}: scenario must be [[scenario]] tables, not "
                         f"{type(scenarios).__name__} {shown(scenarios)}")
    for i, sc in enumerate(scenarios):
        if not isinstance(sc, dict):
            raise UsageError(f"{where}: [[scenario]] {i + 1} must be a table")
        _unknown(f"{where}: [[scenario]] {i + 1}", sc, SCENARIO_KEYS)
        dur = sc.get("duration")
        spec.scenarios.append(asdict(Scenario(
            str(sc.get("name", f"scenario{i + 1}")), sc.get("preset", spec.preset),
            sc.get("reference"), None if dur is None else _num(f"{where}: duration", dur, 0.0),
            _text_list(f"{where}: scenario.set", sc.get("set", [])))))
    for key, values in doc.get("grid", {}).items():
        spec.grid[key] = _values(key, values)
    for key, text in doc.get("range", {}).items():
        spec.ranges[key] = text
    rnd = doc.get("random", {})
    if isinstance(rnd, dict):
        _unknown(f"{where}: [random]", rnd, {"n"})
        spec.random = _num(f"{where}: random.n", rnd.get("n", 0), 0, integer=True)
    else:
        spec.random = _num(f"{where}: random", rnd, 0, integer=True)
    pl = doc.get("plants", {})
    if not isinstance(pl, dict):
        raise UsageError(f"{where}: [plants] must be a table")
    _unknown(f"{where}: [plants]", pl, PLANT_KEYS)
    spec.plants = _num(f"{where}: plants.n", pl.get("n", 0), 0, integer=True)
    spec.plant_params = rel(pl.get("params"))
    spec.plant_scale = _num(f"{where}: plants.scale", pl.get("scale", 1.0), 0.0)
    # command-line options win over the file
    for text in grid:
        k, vals = parse_grid_option(text)
        spec.grid[k] = vals
    for text in ranges:
        k, r = parse_range_option(text)
        spec.ranges[k] = r
    if compensators:
        spec.compensators = list(compensators)
    if random is not None:
        spec.random = _num("--random", random, 0, integer=True)
    if plants is not None:
        spec.plants = _num("--plants", plants, 0, integer=True)
    if params is not None:
        spec.plant_params = str(Path(params).absolute())
    if seed is not None:
        spec.seed = _num("--seed", seed, 0, integer=True)
    if quantile is not None:
        spec.quantile = _num("--quantile", quantile, 0.0)
    return validate_spec(spec)


def validate_spec(spec):
    """Check every key and value of ``spec`` before any work; return it."""
    if spec.preset not in PRESETS:
        raise UsageError(f"unknown preset {shown(spec.preset)}; valid: {', '.join(PRESETS)}")
    for sc in spec.scenarios:
        if sc["preset"] not in PRESETS:
            raise UsageError(f"scenario {sc['name']}: unknown preset {shown(sc['preset'])}")
        if sc["reference"] is not None and sc["reference"] not in REFERENCES:
            raise UsageError(f"scenario {sc['name']}: unknown reference "
                             f"{shown(sc['reference'])}; valid: {', '.join(REFERENCES)}")
    if spec.reference is not None and spec.reference not in REFERENCES:
        raise UsageError(f"unknown reference {shown(spec.reference)}; valid: "
                         f"{', '.join(REFERENCES)}")
    names = [sc["name"] for sc in spec.scenarios]
    if len(set(names)) != len(names):
        raise UsageError("two scenarios share a name")
    if not spec.compensators:
        raise UsageError("no compensator to sweep")
    labels = []
    for text in spec.compensators:
        v = parse_variant(text)
        if v.name == "none":
            raise UsageError("compensator none: the PI-only run of every point is made anyway "
                             "(its baseline); list only compensators")
        for k in v.overrides:
            if "." in k:
                raise UsageError(f"--compensator {shown(text)}: a run key ({k}) belongs in "
                                 "[base] set or a scenario")
        labels.append(v.label)
    if len(set(labels)) != len(labels):
        raise UsageError("two compensators share a label; name them LABEL=NAME:KEY=VALUE")
    for key in spec.grid:
        check_key(key, "--grid")
    for key in spec.ranges:
        check_key(key, "--range")
        if key in spec.grid:
            raise UsageError(f"{key}: given both as a grid and a range")
    check_size(spec)  # before a range's values are made: N may be huge
    for key, text in spec.ranges.items():
        parse_range(key, text)
    if not 0.0 <= spec.quantile < 1.0:
        raise UsageError(f"quantile {spec.quantile!r}: must be in [0, 1) (0: worst case)")
    keys = spec.swept_keys()
    for k in spec.heatmap:
        if k not in keys:
            raise UsageError(f"heatmap key {k!r} is not swept")
    if spec.heatmap and len(spec.heatmap) != 2:
        raise UsageError("heatmap: name two swept keys")
    if spec.plants and not spec.plant_params:
        raise UsageError("--plants N needs --params PARAMS.toml (the identified uncertainties)")
    if spec.plants and spec.params is None:
        spec.params = spec.plant_params  # the draws' other keys: the identified plant
    return spec


POINT_BYTES = 4096  # memory per point: the Point, its result row and its journal line


def range_count(key, text):
    """N of a ``LO:HI:N[:log]`` range (checked as :func:`parse_range` does), without
    making its values."""
    parts = text.split(":") if isinstance(text, str) else []
    try:
        return max(int(parts[2]), 1)
    except (IndexError, ValueError):
        parse_range(key, text)  # raises the format's own error
        raise  # not reached: parse_range refuses what int() cannot read


def point_count(spec):
    """How many points ``spec`` makes (baselines included), from its sizes alone:
    ``(settings) x (scenarios) x (plant draws) x (compensators + the baseline)``."""
    if spec.random:
        settings = spec.random
    else:
        settings = 1
        for values in spec.grid.values():
            settings *= len(values)
        for key, text in spec.ranges.items():
            settings *= range_count(key, text)
    return (settings * max(1, len(spec.scenarios)) * max(1, spec.plants)
            * (len(spec.compensators) + 1))


def check_size(spec):
    """Refuse (exit 2, with the estimate) a study of more points than ``FCLS_MAX_POINTS``
    or whose point table would not fit the memory limit (``FCLS_MEMORY_LIMIT``;
    ``POINT_BYTES`` per point), from the spec's sizes alone, before a point is made."""
    n = point_count(spec)
    limit = max_points()
    if n > limit:
        raise UsageError(f"the sweep has {n:,} points (baselines included), above the limit of "
                         f"{limit:,} ({POINTS_ENV} sets it)")
    check_memory(n * POINT_BYTES, f"the sweep's {n:,} points ({POINT_BYTES} bytes each)")
    return n


@dataclass
class Point:
    """One simulation of the study (the baseline, ``compensator == "none"``, included).

    ``group``: the index of the (scenario, plant draw, run-key setting) it belongs to;
    the group's PI-only run is its baseline and its seed is the group's.
    """

    index: int
    group: int
    scenario: str
    plant_draw: int  # -1: the base plant
    label: str
    compensator: str
    settings: dict  # swept key -> value (as given), of this point
    plant: dict  # drawn plant values (key -> float), empty without --plants
    seed: int
    args: dict  # what runner.build_config takes: preset, reference, duration, sets, ...


def point_seed(spec_seed, group):
    """The seed of a group's runs: from the study's seed and the group index alone."""
    ss = np.random.SeedSequence([int(spec_seed), 0, int(group)])
    return int(ss.generate_state(1, np.uint64)[0] % np.uint64(2**63))


def settings_table(spec):
    """The swept settings: a list of ``{key: value}`` (grid x ranges, or random draws)."""
    axes = {k: list(v) for k, v in spec.grid.items()}
    logs = {}
    for k, text in spec.ranges.items():
        axes[k], logs[k] = parse_range(k, text)
    if not axes:
        return [{}]
    keys = list(axes)
    if spec.random:
        rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed), 2]))
        out = []
        for _ in range(spec.random):
            row = {}
            for k in keys:
                if k in spec.ranges:
                    vals = axes[k]
                    lo, hi = vals[0], vals[-1]
                    if logs[k]:
                        row[k] = float(np.exp(rng.uniform(math.log(lo), math.log(hi))))
                    else:
                        row[k] = float(rng.uniform(lo, hi))
                else:
                    row[k] = axes[k][int(rng.integers(len(axes[k])))]
            out.append(row)
        return out
    n = math.prod(len(v) for v in axes.values())
    if n > MAX_POINTS:
        raise UsageError(f"the grid has {n:,} settings (limit {MAX_POINTS:,}); use --random N")
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*axes.values())]


def _value_text(v):
    return repr(float(v)) if isinstance(v, float) else str(v)


def nominal_sets(name, nominal):
    """``compensator.KEY=VALUE`` of a model-based compensator's nominal model (the
    identified plant) where the simulated plant is a draw."""
    own = by_name(COMPENSATORS[name].params)
    return [f"compensator.{k}={v!r}" for k, v in nominal.items()
            if k in own and k in NOMINAL_KEYS and v is not None]


NOMINAL_KEYS = ("Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2")


def generate_points(spec, plant_draws=None, nominal=None):
    """Every point of the study, in a fixed order (groups, then compensators).

    ``plant_draws``: a list of ``{key: value}`` (see :mod:`fcls_cli.sweep.plants`), or
    None for the base plant; ``nominal``: the identified plant, which a model-based
    compensator (``lugre1``, ``fixed``, ...) keeps as its model when the plant is drawn.
    Returns ``(points, groups)``: ``groups`` maps each group
    index to the indices of its points, the baseline first.
    """
    scenarios = spec.scenarios or [asdict(Scenario("base", spec.preset, spec.reference,
                                                   spec.duration, []))]
    settings = settings_table(spec)
    variants = [parse_variant(t) for t in spec.compensators]
    run_keys = [k for k in spec.swept_keys() if not k.startswith("compensator.")]
    comp_keys = [k for k in spec.swept_keys() if k.startswith("compensator.")]
    # the distinct run-key settings, in order of first appearance
    run_settings = []
    for s in settings:
        r = {k: s[k] for k in run_keys}
        if r not in run_settings:
            run_settings.append(r)
    draws = plant_draws if plant_draws else [None]
    points, groups = [], {}
    group = 0
    for sc in scenarios:
        for d_index, draw in enumerate(draws):
            for rs in run_settings:
                seed = point_seed(spec.seed, group)
                plant_sets = [] if draw is None else [f"plant.{k}={v!r}"
                                                      for k, v in draw.items()]
                run_sets = [f"{k}={_value_text(v)}" for k, v in rs.items()]
                sets = [*spec.sets, *sc["sets"], *plant_sets, *run_sets]
                args = {"preset": sc["preset"], "reference": sc["reference"] or spec.reference,
                        "duration": sc["duration"] if sc["duration"] is not None
                        else spec.duration, "params": spec.params, "seed": seed}
                common = {"group": group, "scenario": sc["name"],
                          "plant_draw": d_index if draw is not None else -1,
                          "plant": dict(draw or {}), "seed": seed}
                members = []

                def add(label, name, settings, comp_sets, common=common, args=args, sets=sets,
                        members=members):
                    a = dict(args, sets=[*sets, *comp_sets], compensator=name)
                    members.append(len(points))
                    points.append(Point(index=len(points), label=label, compensator=name,
                                        settings=settings, args=a, **common))

                add("none", "none", dict(rs), [])
                for v in variants:
                    own = by_name(COMPENSATORS[v.name].params)
                    seen = []
                    for s in settings:
                        if any(s[k] != rs[k] for k in run_keys):
                            continue
                        cs = {k: s[k] for k in comp_keys if k.split(".", 1)[1] in own}
                        if cs in seen:
                            continue
                        seen.append(cs)
                        comp_sets = [] if draw is None else nominal_sets(v.name, nominal or {})
                        comp_sets += [f"compensator.{k}={val}" for k, val in v.overrides.items()]
                        comp_sets += [f"{k}={_value_text(val)}" for k, val in cs.items()]
                        add(v.label, v.name, {**rs, **cs}, comp_sets)
                groups[group] = members
                group += 1
    return points, groups

