"""Typed run configuration: sections, presets, TOML and ``--set`` parsing, validation.

A run configuration is a plain dict of sections (``run``, ``plant``,
``controller``, ``reference``, ``sensors``, ``disturbances``, ``safeguard``,
``compensator``), each a dict of key -> value, plus ``seed``. It is what the
log stores as JSON in its ``config`` attribute. Precedence, lowest first:
defaults, preset, ``--config`` file, ``--params`` file (``[plant]`` only),
``--set``, then the explicit options (``--reference``, ``--duration``, ...).
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

from fcls_cli.compensators import COMPENSATORS
from fcls_cli.errors import UsageError
from fcls_cli.log import decode_config, encode_config
from fcls_cli.model.friction import SUBSTEP_TOL
from fcls_cli.references import REFERENCES
from fcls_cli.schema import Param, apply_values, by_name, defaults, shown, unknown_key_error

INF = math.inf

RUN = (
    Param("duration", float, 20.0, "s", "length of the run", low=0.0, strict_low=True),
    Param("sample_rate_hz", float, 1000.0, "Hz", "loop rate (the FCLS runs at 1 kHz)", low=0.0,
          strict_low=True),
)

PLANT = (
    Param("J", float, 7.8911e-6, "kg m^2", "inertia at the motor shaft", low=0.0, strict_low=True),
    Param("Km", float, 0.16, "N m/A", "motor constant (1 V -> 1 A)", low=0.0, strict_low=True),
    Param("Fc", float, 2.0388e-3, "N m", "Coulomb friction level", low=0.0),
    Param("Fs", float, 2.56e-3, "N m", "static friction level", low=0.0),
    Param("vs", float, 9.5633e-3, "rad/s", "Stribeck velocity", low=0.0, strict_low=True),
    Param("sigma0", float, 100.0, "N m/rad", "bristle stiffness", low=0.0, strict_low=True),
    Param("sigma1", float, 6e-2, "N m s/rad", "bristle damping", low=0.0),
    Param("sigma2", float, 8.9044e-5, "N m s/rad", "viscous friction", low=0.0),
    *(
        Param(f"{k}_{d}", float, None, u, f"{k} for {'v > 0' if d == 'pos' else 'v < 0'}",
              low=0.0, strict_low=(k == "vs"), optional=True)
        for k, u in (("Fc", "N m"), ("Fs", "N m"), ("vs", "rad/s"), ("sigma2", "N m s/rad"))
        for d in ("pos", "neg")
    ),
    Param("model", str, "lugre", "", "friction model",
          choices=("lugre", "coulomb", "coulomb_viscous", "static", "stribeck")),
    Param("integrator", str, "exact", "", "plant integrator: exact (stable) or euler (naive)",
          choices=("exact", "euler")),
    Param("substeps", int, 20, "", "integrator sub-steps per sample (the most, with "
          "substep_tol > 0)", low=1, high=10000),
    Param("substep_tol", float, SUBSTEP_TOL, "", "LuGre sub-step error tolerance per sample, as a "
          "torque relative to Fs (0: always `substeps` equal sub-steps)", low=0.0, high=1.0),
)

CONTROLLER = (
    Param("K", float, 0.005, "V s/rad", "PI proportional gain", low=0.0),
    Param("tau_I", float, 0.01, "s", "PI integral time", low=0.0, strict_low=True),
    Param("anti_windup", float, 0.05, "V", "PI integrator clip", low=0.0),
    Param("tame_I", float, 1.0, "", "integrator taming factor (1 = plain PI)", low=0.0, high=1.0),
    Param("u_min", float, -4.8, "V", "actuator lower limit"),
    Param("u_max", float, 4.8, "V", "actuator upper limit"),
    Param("delay", bool, False, "", "one-sample actuation delay (the rig's delayed actuation)"),
    Param("Kx", float, 20.0, "1/s", "position gain of the position loop (position references)",
          low=0.0),
    Param("comp_rate", int, 1, "", "compensator evaluations per sample (internal rate multiple)",
          low=1, high=1000),
)

SENSORS = (
    Param("encoder_resolution", float, 0.0, "rad/count", "encoder quantisation (0 = ideal)",
          low=0.0),
    Param("tacho_gain", float, 1.0, "", "tacho gain error (1 = ideal)"),
    Param("tacho_offset", float, 0.0, "rad/s", "tacho offset"),
    Param("tacho_noise", float, 0.0, "rad/s", "tacho white-noise standard deviation", low=0.0),
    Param("tacho_filter_tau", float, 0.0, "s", "first-order tacho filter (0 = none)", low=0.0),
    Param("tacho_quantisation", float, 0.0, "rad/s",
          "velocity measurement rounded to a multiple of this (0 = none)", low=0.0),
    Param("velocity_source", str, "tacho", "",
          "v_m from the tacho, or encoder_difference: (x_m[k] - x_m[k-N]) / (N dt), "
          "N = difference_samples; tacho gain/offset/noise/filter then do not apply",
          choices=("tacho", "encoder_difference")),
    Param("difference_samples", int, 1, "", "N of encoder_difference (fewer at the start)",
          low=1, high=1000),
    Param("velocity_delay", int, 0, "samples",
          "v_m (fed back and logged) is the measurement this many samples earlier", low=0,
          high=1000),
)

DISTURBANCES = (
    Param("load_torque", float, 0.0, "N m", "constant load (gravity at the shaft)"),
    Param("spring_k", float, 0.0, "N m/rad", "spring load stiffness"),
    Param("spring_x0", float, 0.0, "rad", "spring rest position"),
    Param("spring_rate", float, 0.0, "rad/s", "velocity of the spring's far end"),
    Param("ripple_amplitude", float, 0.0, "N m", "motor torque ripple amplitude"),
    Param("ripple_frequency", float, 0.0, "1/rad", "ripple cycles per rad of shaft angle",
          low=0.0),
    Param("ripple_phase", float, 0.0, "rad", "ripple phase"),
    Param("drift", str, "none", "", "friction drift of Fc and Fs over the run",
          choices=("none", "ramp", "heating")),
    Param("drift_amount", float, 0.0, "", "relative change at the end (0.3 = +30 %)", low=-0.99),
    Param("drift_tau", float, 0.0, "s",
          "ramp duration or heating time constant (0 = the run's duration)", low=0.0),
)

SAFEGUARD = (
    Param("enabled", bool, True, "", "stop the run when a limit is left"),
    Param("x_limit", float, INF, "rad", "position limit (inf = off in simulation)", low=0.0,
          strict_low=True, finite=False),
    Param("v_limit", float, 60.0, "rad/s", "velocity limit (the rig's 60; inf = off)", low=0.0,
          strict_low=True, finite=False),
)

SECTIONS: dict[str, tuple[Param, ...]] = {
    "run": RUN,
    "plant": PLANT,
    "controller": CONTROLLER,
    "sensors": SENSORS,
    "disturbances": DISTURBANCES,
    "safeguard": SAFEGUARD,
}

PRESETS = {
    "fcls2001": {
        "doc": "the FCLS stick, thesis Table 3-1, PI of Appendix A/B",
        "plant": {},
        "controller": {},
    },
    "spreeuwers1999": {
        "doc": "Spreeuwers (1999) plant of the thesis's LuGre(4) run (Appendix A); Km = 0.16 "
               "assumed (same motor); no integrator clip (anti_windup = u_max, as 20-sim)",
        "plant": {"J": 2.4e-4, "Fc": 0.1132, "Fs": 0.175, "vs": 0.01, "sigma0": 100.0,
                  "sigma1": 0.309839, "sigma2": 0.0026, "Km": 0.16},
        "controller": {"K": 0.15, "tau_I": 0.005, "anti_windup": 4.8},
    },
}


def reference_params():
    """All reference keys (union over references, plus ``name``)."""
    seen = {"name": Param("name", str, "sine", "", "reference generator",
                          choices=tuple(REFERENCES))}
    for ref in REFERENCES.values():
        for p in ref.params:
            seen.setdefault(p.name, p)
    return tuple(seen.values())


def default_config():
    """The default configuration (``fcls2001``, sine, PI alone, ideal sensors)."""
    cfg = {name: defaults(params) for name, params in SECTIONS.items()}
    cfg["reference"] = {"name": "sine", **defaults(REFERENCES["sine"].params)}
    cfg["compensator"] = {"name": "none", **COMPENSATORS["none"].defaults()}
    cfg["preset"] = "fcls2001"
    cfg["seed"] = 0
    return cfg


class ConfigBuilder:
    """Accumulates configuration layers and validates the result.

    Examples
    --------
    >>> b = ConfigBuilder(preset="fcls2001")
    >>> b.set("plant.Fc=2.1e-3")
    >>> cfg = b.build()
    """

    def __init__(self, preset="fcls2001"):
        if preset not in PRESETS:
            raise UsageError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
        self.cfg = default_config()
        self.cfg["preset"] = preset
        self._ref_values = {}
        self._comp_values = {}
        self._explicit = set()  # (section, key) set by a file or --set
        # reference / compensator keys whose value came from a TOML file (typed: never
        # converted from a string), as against --set text
        self._typed = {"reference": {}, "compensator": {}}  # key -> the file
        for section in ("plant", "controller"):
            self.cfg[section].update(PRESETS[preset][section])

    def update(self, mapping, where):
        """Merge a nested mapping (a TOML document) of sections; its values are typed
        (a string is refused where a number or boolean is needed)."""
        for section, values in mapping.items():
            if section == "seed":
                self.seed(values)
                continue
            if not isinstance(values, dict):
                raise UsageError(f"{where}: [{section}] must be a table")
            self._merge(section, values, where, typed=True)

    def _merge(self, section, values, where=None, typed=False):
        if section in self._typed:
            for key in values:
                if typed:
                    self._typed[section][key] = where
                else:
                    self._typed[section].pop(key, None)
        if section == "reference":
            self._ref_values.update(values)
        elif section == "compensator":
            self._comp_values.update(values)
        elif section in SECTIONS:
            apply_values(section, self.cfg[section], values, SECTIONS[section], where,
                         typed=typed)
            self._explicit.update((section, k) for k in values)
        else:
            msg = f"unknown section [{section}]; valid sections: " + ", ".join(
                [*SECTIONS, "reference", "compensator"])
            raise UsageError(f"{where}: {msg}" if where else msg)

    def set(self, assignment):
        """Apply one ``SECTION.KEY=VALUE`` string."""
        if "=" not in assignment or "." not in assignment.split("=", 1)[0]:
            raise UsageError(f"--set {assignment!r}: expected SECTION.KEY=VALUE")
        lhs, value = assignment.split("=", 1)
        section, key = lhs.strip().split(".", 1)
        if section == "seed":
            raise UsageError("use --seed N for the seed")
        self._merge(section, {key: value})

    def seed(self, value):
        """Set the random seed (an integer >= 0)."""
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise UsageError(f"seed {shown(value)} is not an integer")
        try:
            seed = int(value)
        except (TypeError, ValueError, OverflowError):
            raise UsageError(f"seed {shown(value)} is not an integer") from None
        if not 0 <= seed < 2**63:
            raise UsageError(f"seed must be an integer in [0, 2**63), got {shown(seed)}")
        self.cfg["seed"] = seed

    def load_toml(self, path):
        """Merge a ``--config`` TOML file (same sections and keys as ``--set``)."""
        self.update(read_toml(path), str(path))

    def load_params(self, path):
        """Merge the ``[plant]`` table of a ``--params`` file (as ``identify`` writes it)."""
        doc = read_toml(path)
        plant = doc.get("plant")
        if not isinstance(plant, dict):
            raise UsageError(f"{path}: no [plant] table")
        values = {k: v for k, v in plant.items()
                  if isinstance(v, int | float) and not isinstance(v, bool)}
        extra = {k: v for k, v in plant.items() if k not in values}
        if extra:
            bad = ", ".join(f"{k} = {shown(v)}" for k, v in extra.items())
            raise UsageError(f"{path}: [plant] values must be numbers: {bad}")
        missing = [k for k in ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Km")
                   if k not in values]
        if missing:
            why = doc.get("not_identified", {})
            hint = ""
            if isinstance(why, dict) and any(k in why for k in missing):
                keys = [k for k in missing if k in why]
                # the remedy first: the reasons are long, and a message is cut at 400
                hint = (": rerun fcls identify with " + " ".join(
                    f"--assume {k}=VALUE" for k in keys if k != "sigma1")
                    + " (see [not_identified] in the file for why)")
            raise UsageError(f"{path}: [plant] is missing {', '.join(missing)}{hint}")
        apply_values("plant", self.cfg["plant"], values, PLANT, str(path))
        try:
            check_plant(self.cfg["plant"])
        except UsageError as exc:
            raise UsageError(f"{path}: {exc}") from None

    def reference(self, name):
        """Choose the reference generator."""
        self._ref_values["name"] = name

    def compensator(self, name):
        """Choose the compensator."""
        self._comp_values["name"] = name

    def build(self):
        """Validate everything and return the configuration dict."""
        cfg = copy.deepcopy(self.cfg)
        cfg["reference"] = build_section_named(
            "reference", self._ref_values, cfg["reference"]["name"], REFERENCES,
            lambda r: r.params, typed=self._typed["reference"])
        cfg["compensator"] = build_section_named(
            "compensator", self._comp_values, cfg["compensator"]["name"], COMPENSATORS,
            lambda c: c.params, typed=self._typed["compensator"])
        for key, value in REFERENCES[cfg["reference"]["name"]].controller_defaults.items():
            if ("controller", key) not in self._explicit:
                cfg["controller"][key] = value
        check_plant(cfg["plant"])
        check_controller(cfg["controller"])
        if cfg["disturbances"]["drift"] == "heating" and cfg["disturbances"]["drift_tau"] <= 0.0:
            cfg["disturbances"]["drift_tau"] = cfg["run"]["duration"] / 3.0
        return cfg


def build_section_named(section, values, default_name, registry, params_of, typed=None):
    """Validate a section whose keys depend on its ``name`` (reference, compensator).

    ``typed``: ``{key: file}`` of the values that came from a TOML file (see
    :func:`fcls_cli.schema.apply_values`).
    """
    name = values.get("name", default_name)
    if not isinstance(name, str):
        raise UsageError(f"{section}.name must be text, got {shown(name)}; valid: "
                         f"{', '.join(registry)}")
    if name not in registry:
        raise UsageError(f"unknown {section} {shown(name)}; valid: {', '.join(registry)}")
    item = registry[name]
    params = params_of(item)
    out = {"name": name, **defaults(params)}
    rest = {k: v for k, v in values.items() if k != "name"}
    schema = by_name(params)
    for key in rest:
        if key not in schema:
            if not params:
                raise UsageError(f"unknown key {section}.{key}: {section} {name!r} has no keys")
            raise unknown_key_error(section, key, params)
    apply_values(section, out, rest, params, typed=typed or False)
    return out


def check_plant(plant):
    """Reject non-physical plants: ``Fs < Fc`` (per direction), and the usual signs."""
    for suffix in ("", "_pos", "_neg"):
        fc = plant.get(f"Fc{suffix}") if suffix else plant["Fc"]
        fs = plant.get(f"Fs{suffix}") if suffix else plant["Fs"]
        fc = plant["Fc"] if fc is None else fc
        fs = plant["Fs"] if fs is None else fs
        if fs < fc:
            raise UsageError(
                f"plant.Fs{suffix} = {fs:g} is below plant.Fc{suffix} = {fc:g}: need Fs >= Fc")
    for key in ("J", "Km", "sigma0", "vs"):
        if not plant[key] > 0.0:
            raise UsageError(f"plant.{key} must be > 0, got {plant[key]:g}")
    for key in ("Fc", "Fs", "sigma1", "sigma2"):
        if plant[key] < 0.0 or not math.isfinite(plant[key]):
            raise UsageError(f"plant.{key} must be a finite value >= 0, got {plant[key]:g}")


def check_controller(ctrl):
    """Reject an empty actuator range."""
    if not ctrl["u_min"] < ctrl["u_max"]:
        raise UsageError(f"controller.u_min ({ctrl['u_min']:g}) must be below "
                         f"controller.u_max ({ctrl['u_max']:g})")


def read_toml(path):
    """Read a TOML file, with one-line errors naming the file."""
    from fcls_cli.inputs import read_bytes

    path = Path(path)
    data = read_bytes(path, UsageError, what="TOML file")
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start}); expected a TOML "
                         "file") from None
    except RecursionError:
        raise UsageError(f"{path}: nested too deeply to read as TOML") from None
    except tomllib.TOMLDecodeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise UsageError(f"{path}: not valid TOML ({shown(first)})") from None


def to_json(cfg):
    """The configuration as canonical JSON (the log format's encoding, :mod:`fcls_cli.log`)."""
    return encode_config(cfg)


def from_json(text):
    """Parse a configuration written by :func:`to_json`."""
    return decode_config(text)


def describe_keys():
    """Text listing of every section and key with units and defaults (for ``fcls keys``)."""
    lines = []
    for name, params in SECTIONS.items():
        lines.append(f"[{name}]")
        lines += [f"  {p.name:<20} {fmt_default(p):<14} {p.units:<11} {p.doc}" for p in params]
    lines.append("[reference]  (name = " + " | ".join(REFERENCES) + ")")
    for ref in REFERENCES.values():
        lines.append(f"  {ref.name}: {ref.doc}")
        lines += [f"    {p.name:<18} {fmt_default(p):<14} {p.units:<11} {p.doc}"
                  for p in ref.params]
    lines.append("[compensator]  (name = " + " | ".join(COMPENSATORS) + ")")
    for comp in COMPENSATORS.values():
        lines.append(f"  {comp.name}: {comp.doc}")
        lines += [f"    {p.name:<18} {fmt_default(p):<14} {p.units:<11} {p.doc}"
                  for p in comp.params]
    return "\n".join(lines)


def fmt_default(p):
    """Format a default value for listings."""
    return "-" if p.default is None else (f"{p.default:g}" if isinstance(p.default, float)
                                          else str(p.default))
