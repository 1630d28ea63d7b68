"""fcls_cli.schema: parsing, bounds and messages of one ``Param``, exactly (`make mutation`)."""

import math

import pytest

from fcls_cli.errors import UsageError
from fcls_cli.schema import Param, apply_values, by_name, defaults, shown, unknown_key_error


def _msg(p, raw, where="s.k"):
    with pytest.raises(UsageError) as e:
        p.parse(raw, where)
    return str(e.value)


def test_strings_parse_to_the_kind():
    assert Param("k", float, 0.0).parse(" 2.5 ", "w") == 2.5
    assert type(Param("k", float, 0.0).parse("2", "w")) is float
    assert Param("k", int, 0).parse(" 7 ", "w") == 7
    assert type(Param("k", int, 0).parse("7", "w")) is int
    b = Param("k", bool, False)
    for t in ("1", "true", "Yes", " ON "):
        assert b.parse(t, "w") is True
    for f in ("0", "False", "no", "off"):
        assert b.parse(f, "w") is False
    assert Param("k", str, "").parse(" a ", "w") == " a "


def test_bad_strings_name_the_kind_and_the_value():
    assert _msg(Param("k", bool, False), "maybe") == "s.k: 'maybe' is not a valid bool"
    assert _msg(Param("k", int, 0), "2.5") == "s.k: '2.5' is not a valid int"
    assert _msg(Param("k", float, 0.0), "x") == "s.k: 'x' is not a valid float"
    long = "y" * 300
    assert _msg(Param("k", float, 0.0), long) == f"s.k: {shown(long)} is not a valid float"


def test_none_only_when_optional():
    p = Param("k", float, None, optional=True)
    assert p.parse("none", "w") is None
    assert p.parse(" NONE ", "w") is None
    assert p.parse("", "w") is None
    assert p.parse(None, "w") is None
    assert p.check(None, "w") is None
    q = Param("k", float, 0.0)
    assert _msg(q, None) == "s.k: a value is required"
    assert _msg(q, "none") == "s.k: 'none' is not a valid float"
    with pytest.raises(UsageError, match=r"^w: a value is required$"):
        q.check(None, "w")
    # an optional string: "none" is a string like any other
    assert Param("k", str, None, optional=True).parse("none", "w") == "none"
    # optional bool: "" is None, not False
    assert Param("k", bool, None, optional=True).parse("", "w") is None


def test_toml_values():
    f = Param("k", float, 0.0)
    v = f.parse(3, "w")
    assert v == 3.0 and type(v) is float
    assert _msg(f, True) == "s.k: must be a number, not the boolean true"
    i = Param("k", int, 0)
    assert i.parse(4, "w") == 4 and type(i.parse(4, "w")) is int
    v = i.parse(4.0, "w")
    assert v == 4 and type(v) is int
    assert _msg(i, 4.5) == "s.k: 4.5 is not a valid int"
    assert _msg(i, "4.0") == "s.k: '4.0' is not a valid int"
    b = Param("k", bool, False)
    assert b.parse(True, "w") is True
    assert _msg(b, 1) == "s.k: 1 is not a valid bool"
    s = Param("k", str, "")
    assert _msg(s, 1.5) == "s.k: 1.5 is not a valid str"


def test_nan_inf_and_bounds():
    f = Param("k", float, 0.0, low=1.0, high=2.0)
    assert _msg(f, "nan") == "s.k: NaN is not allowed"
    assert _msg(Param("k", float, 0.0, finite=False), "nan") == "s.k: NaN is not allowed"
    assert _msg(f, "inf") == "s.k: must be a finite number, got inf"
    assert _msg(f, "-inf") == "s.k: must be a finite number, got -inf"
    assert Param("k", float, 0.0, finite=False).parse("inf", "w") == math.inf
    assert Param("k", float, 0.0, low=0.0, finite=False).parse("inf", "w") == math.inf
    assert f.parse("1", "w") == 1.0
    assert f.parse("2", "w") == 2.0
    assert _msg(f, "0.5") == "s.k: must be >= 1, got 0.5"
    assert _msg(f, "2.5") == "s.k: must be <= 2, got 2.5"
    s = Param("k", float, 0.0, low=1.0, strict_low=True)
    assert _msg(s, "1") == "s.k: must be > 1, got 1"
    assert _msg(s, "0.5") == "s.k: must be > 1, got 0.5"
    assert s.parse("1.0001", "w") == 1.0001
    assert Param("k", float, 0.0, high=2.0).parse("-1e9", "w") == -1e9
    assert Param("k", float, 0.0, low=-2.0).parse("1e9", "w") == 1e9
    i = Param("k", int, 0, low=0, high=3)
    assert _msg(i, "-1") == "s.k: must be >= 0, got -1"
    assert _msg(i, "4") == "s.k: must be <= 3, got 4"
    assert i.parse("3", "w") == 3
    # bounds only concern numbers
    assert Param("k", str, "", low=5.0).parse("abc", "w") == "abc"


def test_choices():
    p = Param("k", str, "a", choices=("a", "b"))
    assert p.parse("b", "w") == "b"
    assert _msg(p, "c") == "s.k: 'c' is not one of a, b"
    assert Param("k", str, "a").parse("anything", "w") == "anything"


def test_shown_cuts_long_values():
    assert shown("abc") == "'abc'"
    t = "x" * 198
    assert shown(t) == repr(t)  # exactly 200 characters: not cut
    u = "x" * 199
    assert shown(u) == f"{repr(u)[:200]}... (201 characters)"
    assert shown("abcdef", limit=4) == "'abc... (8 characters)"
    assert shown(12345, limit=5) == "12345"


def test_helpers_and_apply_values():
    ps = (Param("b", float, 1.0), Param("a", int, 2, low=0))
    assert by_name(ps) == {"b": ps[0], "a": ps[1]}
    assert defaults(ps) == {"b": 1.0, "a": 2}
    assert str(unknown_key_error("sec", "zz", ps)) == (
        "unknown key sec.zz; valid keys of [sec]: a, b")
    cur = {"b": 1.0, "a": 2}
    out = apply_values("sec", cur, {"a": "5"}, ps)
    assert out is cur and cur == {"b": 1.0, "a": 5}
    with pytest.raises(UsageError) as e:
        apply_values("sec", cur, {"zz": 1}, ps)
    assert str(e.value) == "unknown key sec.zz; valid keys of [sec]: a, b"
    with pytest.raises(UsageError) as e:
        apply_values("sec", cur, {"zz": 1}, ps, where="f.toml")
    assert str(e.value) == "f.toml: unknown key sec.zz; valid keys of [sec]: a, b"
    with pytest.raises(UsageError) as e:
        apply_values("sec", cur, {"a": "-1"}, ps)
    assert str(e.value) == "sec.a: must be >= 0, got -1"
    with pytest.raises(UsageError) as e:
        apply_values("sec", cur, {"a": "-1"}, ps, where="f.toml")
    assert str(e.value) == "f.toml: sec.a: must be >= 0, got -1"
    assert cur == {"b": 1.0, "a": 5}
    # every key is parsed, in order; a later bad one leaves the earlier ones set
    cur2 = {}
    with pytest.raises(UsageError):
        apply_values("sec", cur2, {"b": "3", "a": "x"}, ps)
    assert cur2 == {"b": 3.0}
