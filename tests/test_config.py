"""fcls_cli.config: layers, validation and messages, exactly (`make mutation`)."""

import json
import math

import pytest

from fcls_cli import config
from fcls_cli.config import (
    PLANT,
    PRESETS,
    SECTIONS,
    ConfigBuilder,
    build_section_named,
    check_controller,
    check_plant,
    default_config,
    describe_keys,
    fmt_default,
    from_json,
    read_toml,
    reference_params,
    to_json,
)
from fcls_cli.errors import UsageError
from fcls_cli.references import REFERENCES
from fcls_cli.schema import Param


def _err(fn, *a):
    with pytest.raises(UsageError) as e:
        fn(*a)
    return str(e.value)


def _plant(**kw):
    p = dict(default_config()["plant"])
    p.update(kw)
    return p


def test_default_config_and_presets():
    c = default_config()
    assert set(c) == {*SECTIONS, "reference", "compensator", "preset", "seed"}
    assert c["preset"] == "fcls2001" and c["seed"] == 0
    assert c["reference"] == {"name": "sine", **{p.name: p.default
                                                 for p in REFERENCES["sine"].params}}
    assert c["compensator"] == {"name": "none"}
    assert c["plant"]["J"] == 7.8911e-06 and c["plant"]["Fc_pos"] is None
    b = ConfigBuilder("spreeuwers1999")
    got = b.build()
    assert got["preset"] == "spreeuwers1999"
    for k, v in PRESETS["spreeuwers1999"]["plant"].items():
        assert got["plant"][k] == v
    assert got["controller"]["K"] == 0.15 and got["controller"]["anti_windup"] == 4.8
    assert got["controller"]["u_max"] == 4.8  # not in the preset: the default
    assert ConfigBuilder().build()["controller"]["K"] == 0.005
    assert _err(ConfigBuilder, "nope") == (
        "unknown preset 'nope'; valid presets: fcls2001, spreeuwers1999")


def test_reference_params_union_with_the_first_declaration():
    ps = reference_params()
    names = [p.name for p in ps]
    assert names[0] == "name" and len(names) == len(set(names))
    assert ps[0].choices == tuple(REFERENCES) and ps[0].default == "sine"
    every = {p.name for r in REFERENCES.values() for p in r.params}
    assert set(names) == every | {"name"}
    for p in ps[1:]:
        first = next(q for r in REFERENCES.values() for q in r.params if q.name == p.name)
        assert p is first


def test_set_and_messages():
    b = ConfigBuilder()
    b.set(" plant.Fc = 2.1e-3")
    assert b.build()["plant"]["Fc"] == 2.1e-3
    assert _err(b.set, "plantFc=1") == "--set 'plantFc=1': expected SECTION.KEY=VALUE"
    assert _err(b.set, "plant.Fc") == "--set 'plant.Fc': expected SECTION.KEY=VALUE"
    assert _err(b.set, "plant=a.b") == "--set 'plant=a.b': expected SECTION.KEY=VALUE"
    assert _err(b.set, "seed.x=1") == "use --seed N for the seed"
    assert _err(b.set, "bogus.x=1") == (
        "unknown section [bogus]; valid sections: run, plant, controller, sensors, "
        "disturbances, safeguard, reference, compensator")
    # the value keeps its '=' and '.'; the key its later dots
    b.set("reference.name=sine")
    b.set("compensator.name=a=b")
    assert _err(b.build) == (
        "unknown compensator 'a=b'; valid: none, fixed, coulomb, lugre1, lugre4, "
        "lugre4_robust, lfffc, lfffc2")
    b2 = ConfigBuilder()
    assert _err(b2.set, "plant.a.b=1").startswith("unknown key plant.a.b; valid keys")
    assert _err(b2.set, "plant.Fc=x") == "plant.Fc: 'x' is not a valid float"


def test_update_from_a_document():
    b = ConfigBuilder()
    b.update({"seed": 7, "plant": {"Fc": 2.2e-3}, "reference": {"name": "triangle"},
              "compensator": {"name": "coulomb"}}, "f.toml")
    c = b.build()
    assert c["seed"] == 7 and c["plant"]["Fc"] == 2.2e-3
    assert c["reference"]["name"] == "triangle" and c["compensator"]["name"] == "coulomb"
    assert _err(b.update, {"plant": 3}, "f.toml") == "f.toml: [plant] must be a table"
    assert _err(b.update, {"zz": {}}, "f.toml") == (
        "f.toml: unknown section [zz]; valid sections: run, plant, controller, sensors, "
        "disturbances, safeguard, reference, compensator")
    assert _err(b.update, {"plant": {"Fc": "x"}}, "f.toml") == (
        "f.toml: plant.Fc: must be a number, not the string 'x'")  # a TOML value is typed
    # a later layer's reference/compensator keys are merged, not replacing the table
    b.update({"compensator": {"tanh_gain": 5.0}}, "g.toml")
    c = b.build()
    assert c["compensator"]["name"] == "coulomb" and c["compensator"]["tanh_gain"] == 5.0


def test_seed():
    b = ConfigBuilder()
    for good, want in ((0, 0), (5.0, 5), ("12", 12), (2**63 - 1, 2**63 - 1)):
        b.seed(good)
        assert b.cfg["seed"] == want and type(b.cfg["seed"]) is int
    assert _err(b.seed, True) == "seed True is not an integer"
    assert _err(b.seed, 1.5) == "seed 1.5 is not an integer"
    assert _err(b.seed, "x") == "seed 'x' is not an integer"
    assert _err(b.seed, None) == "seed None is not an integer"
    assert _err(b.seed, math.inf) == "seed inf is not an integer"
    assert _err(b.seed, -1) == "seed must be an integer in [0, 2**63), got -1"
    assert _err(b.seed, 2**63) == f"seed must be an integer in [0, 2**63), got {2**63}"


def test_explicit_controller_keys_beat_the_references_defaults():
    b = ConfigBuilder()
    b.reference("cosine_position")
    c = b.build()
    assert {k: c["controller"][k] for k in ("K", "tau_I", "anti_windup")} == {
        "K": 0.05, "tau_I": 0.02, "anti_windup": 0.1}
    b.set("controller.K=0.07")
    c = b.build()
    assert c["controller"]["K"] == 0.07 and c["controller"]["tau_I"] == 0.02
    b2 = ConfigBuilder()
    b2.update({"controller": {"tau_I": 0.03}}, "f.toml")
    b2.reference("cosine_position")
    c = b2.build()
    assert c["controller"]["tau_I"] == 0.03 and c["controller"]["K"] == 0.05


def test_build_does_not_change_the_builder_and_heating_drift_tau():
    b = ConfigBuilder()
    b.set("disturbances.drift=heating")
    b.set("run.duration=9")
    c = b.build()
    assert c["disturbances"]["drift_tau"] == 3.0
    assert b.cfg["disturbances"]["drift_tau"] == 0.0
    b.set("disturbances.drift_tau=2")
    assert b.build()["disturbances"]["drift_tau"] == 2.0
    b3 = ConfigBuilder()
    b3.set("disturbances.drift=ramp")
    assert b3.build()["disturbances"]["drift_tau"] == 0.0
    c["plant"]["Fc"] = 1.0
    assert b.build()["plant"]["Fc"] == default_config()["plant"]["Fc"]
    b4 = ConfigBuilder()
    b4.set("plant.Fs=1e-3")
    assert _err(b4.build) == "plant.Fs = 0.001 is below plant.Fc = 0.0020388: need Fs >= Fc"
    b5 = ConfigBuilder()
    b5.set("controller.u_min=5")
    assert _err(b5.build) == "controller.u_min (5) must be below controller.u_max (4.8)"


def test_build_section_named():
    reg = {"a": type("A", (), {"params": (Param("x", float, 1.0),)})(),
           "b": type("B", (), {"params": ()})()}
    f = lambda item: item.params  # noqa: E731
    assert build_section_named("s", {}, "a", reg, f) == {"name": "a", "x": 1.0}
    assert build_section_named("s", {"x": "2"}, "a", reg, f) == {"name": "a", "x": 2.0}
    assert build_section_named("s", {"name": "b"}, "a", reg, f) == {"name": "b"}
    assert _err(build_section_named, "s", {"name": 3}, "a", reg, f) == (
        "s.name must be text, got 3; valid: a, b")
    assert _err(build_section_named, "s", {"name": "c"}, "a", reg, f) == (
        "unknown s 'c'; valid: a, b")
    assert _err(build_section_named, "s", {"name": "b", "x": 1}, "a", reg, f) == (
        "unknown key s.x: s 'b' has no keys")
    assert _err(build_section_named, "s", {"y": 1}, "a", reg, f) == (
        "unknown key s.y; valid keys of [s]: x")
    assert _err(build_section_named, "s", {"x": "q"}, "a", reg, f) == (
        "s.x: 'q' is not a valid float")


def test_check_plant():
    check_plant(_plant())
    check_plant(_plant(Fs=_plant()["Fc"]))  # equal is allowed
    assert _err(check_plant, _plant(Fc_pos=3e-3)) == (
        "plant.Fs_pos = 0.00256 is below plant.Fc_pos = 0.003: need Fs >= Fc")
    assert _err(check_plant, _plant(Fs_neg=1e-3)) == (
        "plant.Fs_neg = 0.001 is below plant.Fc_neg = 0.0020388: need Fs >= Fc")
    check_plant(_plant(Fc_neg=1e-3, Fs_neg=1.5e-3, Fs=1e-2))
    check_plant(_plant(Fc_pos=2.5e-3, Fs_pos=2.6e-3))
    for key in ("J", "Km", "sigma0", "vs"):
        assert _err(check_plant, _plant(**{key: 0.0})) == f"plant.{key} must be > 0, got 0"
        assert _err(check_plant, _plant(**{key: math.nan})) == (
            f"plant.{key} must be > 0, got nan")
    for key in ("sigma1", "sigma2"):
        assert _err(check_plant, _plant(**{key: -1.0})) == (
            f"plant.{key} must be a finite value >= 0, got -1")
        assert _err(check_plant, _plant(**{key: math.inf})) == (
            f"plant.{key} must be a finite value >= 0, got inf")
        check_plant(_plant(**{key: 0.0}))
    assert _err(check_plant, _plant(Fc=-1.0, Fs=-1.0)) == (
        "plant.Fc must be a finite value >= 0, got -1")
    assert _err(check_plant, _plant(Fs=math.inf)) == (
        "plant.Fs must be a finite value >= 0, got inf")


def test_check_controller():
    check_controller({"u_min": -1.0, "u_max": 1.0})
    assert _err(check_controller, {"u_min": 1.0, "u_max": 1.0}) == (
        "controller.u_min (1) must be below controller.u_max (1)")
    assert _err(check_controller, {"u_min": 2.0, "u_max": 1.5}) == (
        "controller.u_min (2) must be below controller.u_max (1.5)")


def test_fmt_default():
    assert fmt_default(Param("k", float, None)) == "-"
    assert fmt_default(Param("k", float, 2.5e-3)) == "0.0025"
    assert fmt_default(Param("k", float, 1e-7)) == "1e-07"
    assert fmt_default(Param("k", int, 3)) == "3"
    assert fmt_default(Param("k", bool, False)) == "False"
    assert fmt_default(Param("k", str, "sine")) == "sine"


def test_describe_keys_lines():
    d = describe_keys().splitlines()
    assert d[0] == "[run]"
    assert d[1] == "  duration             20             s           length of the run"
    assert d[2] == "  sample_rate_hz       1000           Hz          loop rate (the FCLS runs at 1 kHz)"  # noqa: E501
    assert d[3] == "[plant]"
    assert "[reference]  (name = sine | turnaround | triangle | log | exp_torque | " \
           "torque_ramps | cosine_position | presliding)" in d
    assert "[compensator]  (name = none | fixed | coulomb | lugre1 | lugre4 | " \
           "lugre4_robust | lfffc | lfffc2)" in d
    i = d.index("  sine: v_ref = amplitude sin(omega t); the thesis's simulations")
    assert d[i + 1] == "    amplitude          20             rad/s       velocity amplitude"
    i = [j for j, x in enumerate(d) if x.startswith("  lugre1: ")][0]
    assert d[i + 1] == ("    k                  0.2            V/(N m)/(rad/s)^mu observer gain"
                        " (see docs); 0 = adaptation off")
    n_keys = sum(len(p) for p in SECTIONS.values())
    n_ref = sum(len(r.params) + 1 for r in REFERENCES.values())
    from fcls_cli.compensators import COMPENSATORS
    n_comp = sum(len(c.params) + 1 for c in COMPENSATORS.values())
    assert len(d) == len(SECTIONS) + n_keys + 1 + n_ref + 1 + n_comp
    assert "\n".join(d) == describe_keys()


def test_read_toml_messages(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text('[plant]\nFc = 2.0e-3\n')
    assert read_toml(p) == {"plant": {"Fc": 2.0e-3}}
    assert read_toml(str(p)) == {"plant": {"Fc": 2.0e-3}}
    p.write_bytes(b"x = 1\n\xff\n")
    assert _err(read_toml, p) == f"{p}: not UTF-8 text (byte 6); expected a TOML file"
    p.write_text("x = \n")
    msg = _err(read_toml, p)
    assert msg.startswith(f"{p}: not valid TOML ('") and msg.endswith("')")
    assert "\n" not in msg
    p.write_text("x = " + "[" * 100000 + "]" * 100000 + "\n")
    m = _err(read_toml, p)
    assert m in (f"{p}: nested too deeply to read as TOML",) or m.startswith(
        f"{p}: not valid TOML")


def test_load_toml_and_params(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("seed = 3\n[plant]\nFc = 2.1e-3\n")
    b = ConfigBuilder()
    b.load_toml(p)
    assert b.build()["seed"] == 3 and b.build()["plant"]["Fc"] == 2.1e-3
    p.write_text("[plant]\nFc = 'x'\n")
    assert _err(b.load_toml, p) == f"{p}: plant.Fc: must be a number, not the string 'x'"
    q = tmp_path / "params.toml"
    full = "J = 1e-5\nFc = 2e-3\nFs = 3e-3\nvs = 0.01\nsigma0 = 90.0\nsigma1 = 0.1\n" \
           "sigma2 = 1e-4\nKm = 0.15\n"
    q.write_text("[plant]\n" + full)
    b = ConfigBuilder()
    b.load_params(q)
    c = b.build()
    assert (c["plant"]["J"], c["plant"]["Fs"], c["plant"]["sigma0"], c["plant"]["Km"]) == (
        1e-5, 3e-3, 90.0, 0.15)
    assert type(c["plant"]["sigma0"]) is float
    q.write_text("x = 1\n")
    assert _err(b.load_params, q) == f"{q}: no [plant] table"
    q.write_text("plant = 3\n")
    assert _err(b.load_params, q) == f"{q}: no [plant] table"
    q.write_text("[plant]\n" + full + "model = 'lugre'\nflag = true\n")
    assert _err(b.load_params, q) == (
        f"{q}: [plant] values must be numbers: model = 'lugre', flag = True")
    q.write_text("[plant]\nJ = 1e-5\nFc = 2e-3\nFs = 3e-3\nsigma0 = 90.0\nsigma1 = 0.1\n"
                 "sigma2 = 1e-4\n")
    assert _err(b.load_params, q) == f"{q}: [plant] is missing vs, Km"
    q.write_text("[plant]\nJ = 1e-5\nFc = 2e-3\nFs = 3e-3\nsigma0 = 90.0\nsigma2 = 1e-4\n"
                 "Km = 0.1\n[not_identified]\nvs = 'no slips'\nsigma1 = 'no data'\nJ = 'x'\n")
    assert _err(b.load_params, q) == (
        f"{q}: [plant] is missing vs, sigma1: rerun fcls identify with --assume vs=VALUE "
        "(see [not_identified] in the file for why)")
    q.write_text("[plant]\nJ = 1e-5\nFc = 2e-3\nFs = 3e-3\nsigma0 = 90.0\nsigma1 = 0.1\n"
                 "sigma2 = 1e-4\nKm = 0.1\n[not_identified]\nvs = 'no slips'\n")
    assert _err(b.load_params, q) == (
        f"{q}: [plant] is missing vs: rerun fcls identify with --assume vs=VALUE (see "
        "[not_identified] in the file for why)")
    q.write_text("not_identified = 'x'\n[plant]\nJ = 1e-5\nFc = 2e-3\nFs = 3e-3\n"
                 "sigma0 = 90.0\nsigma1 = 0.1\nsigma2 = 1e-4\nKm = 0.1\n")
    assert _err(b.load_params, q) == f"{q}: [plant] is missing vs"
    q.write_text("[plant]\n" + full.replace("Fs = 3e-3", "Fs = 1e-3"))
    assert _err(b.load_params, q) == (
        f"{q}: plant.Fs = 0.001 is below plant.Fc = 0.002: need Fs >= Fc")
    q.write_text("[plant]\n" + full.replace("J = 1e-5", "J = -1.0"))
    assert _err(b.load_params, q).startswith(f"{q}: plant.J: must be")


def test_json_round_trip():
    c = ConfigBuilder().build()
    text = to_json(c)
    assert json.loads(text)["plant"]["Fc"] == c["plant"]["Fc"]
    assert from_json(text) == c
    assert config.PLANT is PLANT


def test_read_toml_file_errors(tmp_path, monkeypatch):
    assert _err(read_toml, tmp_path / "none.toml") == f"{tmp_path / 'none.toml'}: no such file"
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:
        f.truncate((16 << 20) + 1)
    assert _err(read_toml, big) == f"{big}: larger than 16 MB; too large for a TOML file"
    p = tmp_path / "a.toml"
    p.write_text("x = \n")
    assert _err(read_toml, p) == f"{p}: not valid TOML ('Invalid value (at line 1, column 5)')"

    def empty(text):
        raise config.tomllib.TOMLDecodeError()

    monkeypatch.setattr(config.tomllib, "loads", empty)
    assert _err(read_toml, p) == f"{p}: not valid TOML ('syntax error')"


def test_more_builder_edges(tmp_path):
    b = ConfigBuilder()
    assert _err(b.set, "plant=a.b=1") == "--set 'plant=a.b=1': expected SECTION.KEY=VALUE"
    b.set("disturbances.drift=heating")
    b.set("disturbances.drift_tau=0.5")
    assert b.build()["disturbances"]["drift_tau"] == 0.5
    q = tmp_path / "params.toml"
    q.write_text("[plant]\nJ = 1e-5\nFc = 2e-3\nsigma0 = 90.0\nsigma1 = 0.1\nsigma2 = 1e-4\n"
                 "Km = 0.1\n[not_identified]\nvs = 'no slips'\nFs = 'no ramp'\n")
    assert _err(b.load_params, q) == (
        f"{q}: [plant] is missing Fs, vs: rerun fcls identify with --assume Fs=VALUE "
        "--assume vs=VALUE (see [not_identified] in the file for why)")


def test_reference_name_param():
    assert reference_params()[0] == Param("name", str, "sine", "", "reference generator",
                                          choices=tuple(REFERENCES))
