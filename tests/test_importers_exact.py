"""fcls_cli.importers, function by function: exact values and messages (`make mutation`).

tests/test_import.py runs ``fcls import`` end to end and checks exit codes and a word of
each message; here every parser, reader and check is called directly and its result or
its one-line message compared whole.
"""


import numpy as np
import pytest
from scipy.io import savemat

from fcls_cli import importers as imp
from fcls_cli.config import SECTIONS
from fcls_cli.errors import DataError, UsageError
from fcls_cli.importers import (
    _check_rig,
    _check_t,
    _column,
    _column_ref,
    _read_mat,
    _read_text,
    _rig_record,
    _uniform_t,
    load_mapping,
    parse_calibration,
    parse_columns,
    parse_sets,
    rig_values,
)


def _err(exc, fn, *a):
    with pytest.raises(exc) as e:
        fn(*a)
    return str(e.value)


def test_column_ref():
    assert _column_ref(3, "w") == 3 and _column_ref(0, "w") == 0
    assert _column_ref(" 12 ", "w") == 12 and _column_ref("pos", "w") == "pos"
    assert _column_ref(" pos ", "w") == "pos"
    assert _err(UsageError, _column_ref, True, "w") == (
        "w: True is not a column name or 0-based index")
    assert _err(UsageError, _column_ref, -1, "w") == "w: column index -1 is negative"
    assert _err(UsageError, _column_ref, "  ", "w") == (
        "w: '  ' is not a column name or 0-based index")
    assert _err(UsageError, _column_ref, 1.5, "w") == (
        "w: 1.5 is not a column name or 0-based index")


def test_parse_columns():
    assert parse_columns("t,x_m,v_m,u") == {"t": 0, "x_m": 1, "v_m": 2, "u": 3}
    assert parse_columns("t, ,x_m") == {"t": 0, "x_m": 2}
    assert parse_columns("x_m=pos, u = 3,t") == {"x_m": "pos", "u": 3, "t": 2}
    assert _err(UsageError, parse_columns, "t,t") == "--columns: signal t given twice"
    assert parse_columns("u=-1") == {"u": "-1"}  # not digits: a column name
    assert _err(UsageError, parse_columns, "u=") == (
        "--columns u: '' is not a column name or 0-based index")


def test_parse_calibration():
    assert parse_calibration([]) == {}
    assert parse_calibration(["x_m=0.5,2", " v_m =-4.2,-0.0022"]) == {
        "x_m": (0.5, 2.0), "v_m": (-4.2, -0.0022)}
    for bad in ("x_m", "x_m=1", "x_m=1,2,3"):
        assert _err(UsageError, parse_calibration, [bad]) == (
            f"--calibration {bad!r}: expected SIGNAL=GAIN,OFFSET")
    assert _err(UsageError, parse_calibration, ["x_m=a,2"]) == (
        "--calibration 'x_m=a,2': GAIN and OFFSET must be numbers")
    assert _err(UsageError, parse_calibration, ["x_m=1,2=3"]) == (
        "--calibration 'x_m=1,2=3': GAIN and OFFSET must be numbers")
    assert _err(UsageError, parse_calibration, ["x_m=inf,2"]) == (
        "--calibration 'x_m=inf,2': GAIN and OFFSET must be finite")
    assert _err(UsageError, parse_calibration, ["x_m=1,nan"]) == (
        "--calibration 'x_m=1,nan': GAIN and OFFSET must be finite")
    assert _err(UsageError, parse_calibration, ["x_m=1,2", "x_m =3,4"]) == (
        "--calibration: signal x_m given twice")


def test_parse_sets():
    assert parse_sets([]) == {}
    assert parse_sets(["plant.Fc=1e-3", " run.duration = 5", "plant.J=2=3"]) == {
        "plant": {"Fc": "1e-3", "J": "2=3"}, "run": {"duration": " 5"}}
    for bad in ("plant.Fc", "plantFc=1", "plant.=1", "plant. =1"):
        assert _err(UsageError, parse_sets, [bad]) == (
            f"--set {bad!r}: expected SECTION.KEY=VALUE")
    assert _err(UsageError, parse_sets, ["safeguard.enabled=1"]) == (
        "--set 'safeguard.enabled=1': unknown section [safeguard]; fcls import states the "
        "rig's sensors, plant, controller, run")


def test_rig_values():
    assert rig_values("plant", {"Fc": "2e-3", "J": 1e-5}, "w") == {"Fc": 2e-3, "J": 1e-5}
    assert rig_values("plant", {}, "w") == {}
    assert _err(UsageError, rig_values, "plant", {"zz": 1}, "w") == (
        "w: unknown key plant.zz; valid keys of [plant]: "
        + ", ".join(sorted(p.name for p in SECTIONS["plant"])))
    assert _err(UsageError, rig_values, "plant", {"Fc": "x"}, "w") == (
        "w: plant.Fc: 'x' is not a valid float")
    # no rig key's schema allows inf, so the schema refuses it first
    assert _err(UsageError, rig_values, "plant", {"Fc": "inf"}, "w") == (
        "w: plant.Fc: must be a finite number, got inf")
    assert rig_values("sensors", {"velocity_source": "tacho"}, "w") == {
        "velocity_source": "tacho"}


def test_check_rig():
    _check_rig({})
    _check_rig({"plant": {"Fc": 2.0, "Fs": 2.0}, "controller": {"u_min": -1.0}})
    _check_rig({"plant": {"Fc": 2.0}})  # half a pair: nothing to compare
    assert _err(UsageError, _check_rig, {"plant": {"Fc": 2.0, "Fs": 1.5}}) == (
        "plant.Fs = 1.5 is below plant.Fc = 2: need Fs >= Fc")
    assert _err(UsageError, _check_rig, {"plant": {"Fc_pos": 2.0, "Fs_pos": 1.5}}) == (
        "plant.Fs_pos = 1.5 is below plant.Fc_pos = 2: need Fs >= Fc")
    assert _err(UsageError, _check_rig, {"plant": {"Fc_neg": 3.0, "Fs_neg": 1.0}}) == (
        "plant.Fs_neg = 1 is below plant.Fc_neg = 3: need Fs >= Fc")
    assert _err(UsageError, _check_rig, {"controller": {"u_min": 1.0, "u_max": 1.0}}) == (
        "controller.u_min (1) must be below controller.u_max (1)")
    _check_rig({"controller": {"u_max": -5.0}})


def test_rig_record():
    r = _rig_record({"plant": {"Fc": 1.0, "Fc_pos": 1.0}, "run": {"duration": 2.0}})
    assert r["stated"] == ["plant.Fc", "plant.Fc_pos", "run.duration"]
    assert "plant.Fc" not in r["unknown"] and "plant.Fs" in r["unknown"]
    assert [u for u in r["unknown"] if u.startswith("plant.")] == [
        "plant.Fs", "plant.J", "plant.Km", "plant.sigma0", "plant.sigma1", "plant.sigma2",
        "plant.vs"]
    every = _rig_record({})["unknown"]
    assert every == sorted(every)
    assert [u for u in every if u.startswith("sensors.")] == sorted(
        f"sensors.{p.name}" for p in SECTIONS["sensors"])
    assert [u for u in every if u.startswith("controller.")] == sorted(
        f"controller.{p.name}" for p in SECTIONS["controller"])
    assert not any(u.startswith("run.") for u in every)


def test_load_mapping(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[columns]\nt = "time"\nx_m = 1\nv_m = "2"\n'
                 '[calibration.x_m]\ngain = 2\noffset = -1.5\n[calibration.u]\ngain = 0.5\n'
                 '[import]\nrate_hz = 500\ndelimiter = ";"\n[plant]\nJ = 1e-5\n')
    got = load_mapping(m)
    assert got.path == m
    assert got.columns == {"t": "time", "x_m": 1, "v_m": 2}
    assert got.calibration == {"x_m": (2.0, -1.5), "u": (0.5, 0.0)}
    assert got.options == {"rate_hz": 500.0, "delimiter": ";"}
    assert got.rig == {"plant": {"J": 1e-5}, "run": {"sample_rate_hz": 500.0}}
    m.write_text("[run]\nsample_rate_hz = 250.0\n[import]\nrate_hz = 250\n")
    assert load_mapping(m).rig == {"run": {"sample_rate_hz": 250.0}}
    m.write_text("[import]\nrate_hz = 0.5\n")  # any rate above 0, below 1 Hz too
    assert load_mapping(m).options == {"rate_hz": 0.5}
    m.write_text("[calibration.v_m]\noffset = 3\n")
    assert load_mapping(m).calibration == {"v_m": (1.0, 3.0)}
    assert load_mapping(m).rig == {} and load_mapping(m).options == {}


@pytest.mark.parametrize("text,msg", [
    ("[zz]\n", "unknown table [zz]; valid tables: columns, calibration, import, sensors, "
               "plant, controller, run"),
    ("columns = 3\n", "columns must be a table ([columns])"),
    ("[columns]\nq = 1\n", "columns.q: unknown signal 'q'; importable: t, x_m, v_m, u, v_ref, "
                           "u_fb, u_comp, x_ref, a_ref, force"),
    ("[columns]\nu = -2\n", "columns.u: column index -2 is negative"),
    ("[calibration]\nq = 1\n", "calibration.q: unknown signal 'q'; importable: t, x_m, v_m, u, "
                               "v_ref, u_fb, u_comp, x_ref, a_ref, force"),
    ("[calibration]\nu = 1\n", "calibration.u: must be a table with gain and offset "
                               "([calibration.u])"),
    ("[calibration.u]\ngain = 1\nzz = 2\naa = 3\n",
     "calibration.u.aa: unknown key; valid keys: gain, offset"),
    ("[calibration.u]\ngain = true\n", "calibration.u.gain: must be a number, got True"),
    ("[calibration.u]\ngain = 'a'\n", "calibration.u.gain: must be a number, got 'a'"),
    ("[calibration.u]\noffset = inf\n", "calibration.u.offset: must be finite, got inf"),
    ("[import]\nzz = 1\n", "import.zz: unknown key; valid keys of [import]: rate_hz, delimiter"),
    ("[import]\nrate_hz = 0\n", "import.rate_hz: must be > 0, got 0"),
    ("[import]\nrate_hz = -5.5\n", "import.rate_hz: must be > 0, got -5.5"),
    ("[import]\nrate_hz = nan\n", "import.rate_hz: must be finite, got nan"),
    ("[import]\ndelimiter = ''\n", "import.delimiter: must be a non-empty string, got ''"),
    ("[import]\ndelimiter = 3\n", "import.delimiter: must be a non-empty string, got 3"),
    ("[plant]\nFc = 'x'\n", "plant.Fc: must be a number, not the string 'x'"),
    ("[import]\nrate_hz = 500\n[run]\nsample_rate_hz = 1000\n",
     "import.rate_hz = 500 and run.sample_rate_hz = 1000 disagree"),
    ("x = \n", "not valid TOML (Invalid value (at line 1, column 5))"),
])
def test_load_mapping_messages(tmp_path, text, msg):
    m = tmp_path / "m.toml"
    m.write_text(text)
    assert _err(UsageError, load_mapping, m) == f"{m}: {msg}"


def test_load_mapping_file_errors(tmp_path, monkeypatch):
    m = tmp_path / "m.toml"
    assert _err(UsageError, load_mapping, m) == f"{m}: no such file"
    m.write_bytes(b"a = 1\n\xff")
    assert _err(UsageError, load_mapping, m) == (
        f"{m}: not UTF-8 text (byte 6); a mapping is a TOML file")
    with open(m, "wb") as f:
        f.truncate((16 << 20) + 1)
    assert _err(UsageError, load_mapping, m) == (
        f"{m}: larger than 16 MB; too large for a mapping")
    m.write_text("a = 1\n")

    def empty(text):
        raise imp.tomllib.TOMLDecodeError()

    monkeypatch.setattr(imp.tomllib, "loads", empty)
    assert _err(UsageError, load_mapping, m) == f"{m}: not valid TOML (syntax error)"

    def deep(text):
        raise RecursionError

    monkeypatch.setattr(imp.tomllib, "loads", deep)
    assert _err(UsageError, load_mapping, m) == f"{m}: nested too deeply to read as TOML"


def test_read_text(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("time,'pos'\n0,1\n1,3\n", encoding="utf-8-sig")
    header, data = _read_text(p, None)
    assert header == ["time", "pos"] and data.tolist() == [[0.0, 1.0], [1.0, 3.0]]
    p.write_text("a;b\n0;1\n2;3\n")
    header, data = _read_text(p, None)
    assert header == ["a", "b"] and data.tolist() == [[0.0, 1.0], [2.0, 3.0]]
    p.write_text("a b\n0 1\n2 3\n")
    header, data = _read_text(p, None)
    assert header == ["a", "b"] and data.tolist() == [[0.0, 1.0], [2.0, 3.0]]
    p.write_text("0 1\n2 3\n")
    header, data = _read_text(p, None)
    assert header is None and data.tolist() == [[0.0, 1.0], [2.0, 3.0]]
    p.write_text("0,1\n2,3\n")
    assert _read_text(p, None)[1].tolist() == [[0.0, 1.0], [2.0, 3.0]]
    p.write_text("a|b\n0|1\n")
    header, data = _read_text(p, "|")
    assert header == ["a", "b"] and data.tolist() == [[0.0, 1.0]]
    p.write_text("\n1,2\n")
    assert _err(DataError, _read_text, p, None) == f"{p}: empty file, or its first line is blank"
    p.write_text("a,b\n")
    assert _err(DataError, _read_text, p, None) == f"{p}: no data rows"
    p.write_text("a,b,c\n1,2\n")
    assert _err(DataError, _read_text, p, None) == (
        f"{p}: the header names 3 columns, the data has 2")
    p.write_text("a,b\n1,x\n")
    msg = _err(DataError, _read_text, p, None)
    assert msg.startswith(f"{p}: columns do not parse as numbers (") and "\n" not in msg
    p.write_bytes(b"a,b\n1,\xff\n")
    assert _err(DataError, _read_text, p, None) == f"{p}: not UTF-8 text (byte 6)"
    p.write_bytes(b"\xff,b\n1,2\n")
    assert _err(DataError, _read_text, p, None) == f"{p}: not UTF-8 text (byte 0)"
    assert _err(DataError, _read_text, tmp_path / "none.csv", None).startswith(
        f"{tmp_path / 'none.csv'}: cannot read (")


def test_column():
    data = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]])
    h = ["t", "pos", "u"]
    assert _column("p", h, data, "x_m", 1).tolist() == [1.0, 4.0]
    assert _column("p", h, data, "x_m", 0).tolist() == [0.0, 3.0]
    assert _column("p", h, data, "x_m", "u").tolist() == [2.0, 5.0]
    assert _err(DataError, _column, "p", h, data, "x_m", 3) == (
        "p: column 3 for x_m does not exist (3 columns)")
    assert _err(DataError, _column, "p", h, data, "x_m", -1) == (
        "p: column -1 for x_m does not exist (3 columns)")
    assert _err(DataError, _column, "p", None, data, "x_m", "pos") == (
        "p: no header, so no column 'pos' for x_m; give a 0-based index (3 columns)")
    assert _err(DataError, _column, "p", h, data, "x_m", "zz") == (
        "p: no column 'zz' for x_m (columns: t, pos, u)")
    assert _err(DataError, _column, "p", ["t", "u", "u"], data, "v_m", "u") == (
        "p: the header names column 'u' (for v_m) 2 times")


def _mat(tmp_path, **vars):
    p = tmp_path / "r.mat"
    savemat(p, vars)
    return p


def test_read_mat(tmp_path):
    n = 5
    p = _mat(tmp_path, time=np.arange(n) / 1e3, pos=np.arange(n) * 2.0,
             m=np.c_[np.ones(n), np.arange(n)], row=np.arange(n, dtype=np.int32)[None, :])
    got = _read_mat(p, {"t": "time", "x_m": "pos", "v_m": "m:1", "u": "row"})
    assert set(got) == {"t", "x_m", "v_m", "u"}
    assert got["x_m"].tolist() == [0.0, 2.0, 4.0, 6.0, 8.0]
    assert got["v_m"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert got["u"].dtype == np.float64 and got["u"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert got["x_m"].shape == (5,)
    assert _err(DataError, _read_mat, p, {"x_m": "zz"}) == (
        f"{p}: no variable 'zz' for x_m (variables: m, pos, row, time)")
    assert _err(DataError, _read_mat, p, {"x_m": "__header__"}) == (
        f"{p}: no variable '__header__' for x_m (variables: m, pos, row, time)")
    assert _err(DataError, _read_mat, p, {"x_m": "m"}) == (
        f"{p}: variable 'm' for x_m is a 5 x 2 matrix; name a column as m:INDEX")
    assert _err(DataError, _read_mat, p, {"x_m": "m:2"}) == (
        f"{p}: variable 'm' for x_m: has shape (5, 2), no column 2")
    assert _read_mat(p, {"x_m": "pos:4"})["x_m"].tolist() == [8.0]  # savemat: a 1 x 5 row
    assert _err(UsageError, _read_mat, p, {"x_m": "m:x"}) == (
        f"{p}: column 'm:x' for x_m: expected VAR:INDEX with a 0-based INDEX")
    assert _err(UsageError, _read_mat, p, {"x_m": "m: "}) == (
        f"{p}: column 'm: ' for x_m: expected VAR:INDEX with a 0-based INDEX")


def test_read_mat_bad_files(tmp_path):
    n = 4
    good = {"time": np.arange(n) / 1e3}
    p = tmp_path / "e.mat"
    p.write_bytes(b"")
    assert _err(DataError, _read_mat, p, {"t": "time"}) == f"{p}: empty file, not a MATLAB file"
    p.write_bytes(b"x")
    msg = _err(DataError, _read_mat, p, {"t": "time"})
    assert msg.startswith(f"{p}: not a readable MATLAB file (") and "\n" not in msg
    p = _mat(tmp_path, **good, s=np.array(["abc"] * n))
    assert _err(DataError, _read_mat, p, {"u": "s"}) == (
        f"{p}: variable 's' for u holds text, not numbers")
    p = _mat(tmp_path, **good, c=np.ones(n) * (1 + 2j))
    assert _err(DataError, _read_mat, p, {"u": "c"}) == (
        f"{p}: variable 'c' for u holds complex values")
    p = _mat(tmp_path, **good, b=np.array([True, False, True, True]))
    assert _read_mat(p, {"u": "b"})["u"].tolist() == [1.0, 0.0, 1.0, 1.0]
    p = _mat(tmp_path, **good, st={"a": 1.0})
    assert _err(DataError, _read_mat, p, {"u": "st"}) == (
        f"{p}: variable 'st' for u is not a numeric array (a cell array or struct?)")
    p = _mat(tmp_path, **good, cube=np.ones((2, 2, 2)))
    assert _err(DataError, _read_mat, p, {"u": "cube"}) == (
        f"{p}: variable 'cube' for u is a 2 x 2 x 2 matrix; name a column as cube:INDEX")
    p = tmp_path / "none.mat"
    savemat(p, {})
    assert _err(DataError, _read_mat, p, {"u": "x"}) == (
        f"{p}: no variable 'x' for u (variables: none)")


def test_read_mat_exception_without_message(tmp_path, monkeypatch):
    import scipy.io

    p = tmp_path / "r.mat"
    p.write_bytes(b"x")

    def boom(path):
        assert path == p
        raise KeyError()

    monkeypatch.setattr(scipy.io, "loadmat", boom)
    assert _err(DataError, _read_mat, p, {"t": "time"}) == (
        f"{p}: not a readable MATLAB file (KeyError)")

    def boom2(path):
        raise ValueError("first line\nsecond")

    monkeypatch.setattr(scipy.io, "loadmat", boom2)
    assert _err(DataError, _read_mat, p, {"t": "time"}) == (
        f"{p}: not a readable MATLAB file (first line)")


def test_check_t():
    t = np.arange(6) * 0.01
    assert _check_t("p", t) == pytest.approx(100.0, rel=1e-12)
    assert _check_t("p", np.array([2.0, 2.5])) == 2.0
    assert _err(DataError, _check_t, "p", np.array([0.0, 0.1, 0.1, 0.3])) == (
        "p: t repeats at sample 2 (t = 0.1 s after 0.1 s)")
    assert _err(DataError, _check_t, "p", np.array([0.0, 0.1, 0.05, 0.3])) == (
        "p: t decreases at sample 2 (t = 0.05 s after 0.1 s)")
    assert _err(DataError, _check_t, "p", np.array([0.0, 0.1, 0.2, 0.4, 0.5, 0.6])) == (
        "p: t has a gap of 0.2 s before sample 3 (t = 0.4 s; the sample interval is 0.1 s)")
    assert _err(DataError, _check_t, "p", np.array([0.0, 1.0, 2.0, 3.12, 4.12, 5.12])) == (
        "p: t is not uniform at sample 3: interval 1.12 s, the median is 1 s (more than 1% "
        "jitter)")
    # exactly 1.5 intervals is a gap; 1 % jitter is tolerated
    assert _err(DataError, _check_t, "p", np.array([0.0, 1.0, 2.0, 3.5, 4.5, 5.5])).startswith(
        "p: t has a gap of 1.5 s")
    assert _check_t("p", np.array([0.0, 1.0, 2.0, 3.0078125, 4.0078125, 5.0078125])) > 0
    assert _check_t("p", np.array([0.0, 1.0, 2.0, 3.0, 3.9921875, 4.9921875])) > 0


def test_uniform_t():
    t = np.arange(5) * 0.001
    assert _uniform_t("p", t, 1000.0) is t
    jit = t + np.array([0.0, 1e-5, -1e-5, 2e-5, 0.0])
    g = _uniform_t("p", jit, 1000.0)
    assert g.tolist() == (jit[0] + np.arange(5) * 0.001).tolist()
    t0 = 3.0 + np.arange(5) * 0.001
    t0[2] += 4e-4
    assert _uniform_t("p", t0, 1000.0).tolist() == (3.0 + np.arange(5) * 0.001).tolist()
    bad = np.arange(5) * 0.001
    bad[3] += 0.0006
    assert _err(DataError, _uniform_t, "p", bad, 1000.0) == (
        "p: t drifts from a 1000 Hz grid by 0.0006 s at sample 3 (more than half a sample "
        "interval)")
    edge = np.arange(5) * 0.25
    edge[2] += 0.125  # exactly half an interval: kept on the grid
    assert _uniform_t("p", edge, 4.0).tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    tiny = np.arange(5) * 0.001
    tiny[1] += 0.5e-10  # below 1e-7 of an interval: t is kept as logged
    assert _uniform_t("p", tiny, 1000.0) is tiny


def _csv(path, n=20, rate=1000.0, t0=0.0, cols="t,x,v,u"):
    t = t0 + np.arange(n) / rate
    rows = np.c_[t, np.sin(t), np.cos(t), 0.1 * t]
    path.write_text(cols + "\n" + "\n".join(",".join(f"{x:.9g}" for x in r) for r in rows)
                    + "\n")
    return path


COLS = {"t": "t", "x_m": "x", "v_m": "v", "u": "u"}


def test_read_run(tmp_path):
    p = _csv(tmp_path / "a.csv", t0=2.0)
    r = imp._read_run(p, COLS, {"x_m": (2.0, 0.5)}, None)
    assert r.n == 20 and r.t0 == 2.0 and r.rate_t == pytest.approx(1000.0, rel=1e-6)
    assert r.layout == ("columns t, x, v, u",)
    t = 2.0 + np.arange(20) / 1000.0
    assert r.signals["x_m"] == pytest.approx(2.0 * (np.sin(t) - 0.5), rel=1e-8)
    assert list(r.signals) == ["t", "x_m", "v_m", "u"]
    q = tmp_path / "b.txt"
    q.write_text("1 2 3\n4 5 6\n")
    r = imp._read_run(q, {"x_m": 0, "v_m": 1, "u": 2}, {}, None)
    assert r.layout == ("3 unnamed columns",) and r.rate_t is None and r.t0 == 0.0
    assert r.signals["u"].tolist() == [3.0, 6.0]
    q.write_text("1 2 3\n")
    assert _err(DataError, imp._read_run, q, {"x_m": 0, "v_m": 1, "u": 2}, {}, None) == (
        f"{q}: 1 sample(s); need at least 2")
    q.write_text("1 2 3\n4 5 6\n")
    assert _err(DataError, imp._read_run, q, {"x_m": 0, "v_m": 1, "u": 2},
                {"u": (1e308, -1e308)}, None) == f"{q}: u has a non-finite value at sample 0"
    m = _mat(tmp_path, a=np.arange(3.0), b=np.arange(4.0))
    assert _err(DataError, imp._read_run, m, {"x_m": "a", "v_m": "b"}, {}, None) == (
        f"{m}: the columns have different lengths (x_m 3, v_m 4)")
    m = _mat(tmp_path, a=np.arange(3.0), b=np.arange(3.0))
    r = imp._read_run(m, {"x_m": "a", "v_m": "b"}, {}, None)
    assert r.layout == ("MATLAB file",)
    mu = tmp_path / "R.MAT"
    savemat(mu, {"a": np.arange(3.0)})
    assert imp._read_run(mu, {"x_m": "a"}, {}, None).layout == ("MATLAB file",)
    assert _err(DataError, imp._read_run, tmp_path / "none.csv", COLS, {}, None) == (
        f"{tmp_path / 'none.csv'}: no such file")


def _run(tmp_path, name, **kw):
    return imp._read_run(_csv(tmp_path / name, **kw), COLS, {}, None)


def test_assemble(tmp_path):
    a = _run(tmp_path, "a.csv", n=10)
    b = _run(tmp_path, "b.csv", n=6, t0=5.0)
    log = imp._assemble([a, b], {}, None, COLS, {"x_m": (2.0, 1.0)}, "exp_torque", "T", None)
    assert log.attrs["sample_rate_hz"] == pytest.approx(1000.0, rel=1e-6)
    assert log.attrs["source"] == "rig" and log.attrs["title"] == "T"
    assert log.attrs["compensator"] == "none"
    t = log.signals["t"]
    assert len(t) == 16 and t[0] == 0.0
    assert t[10] == pytest.approx(t[9] + 0.001, rel=1e-9)  # b follows a, one interval on
    assert np.diff(t) == pytest.approx(np.full(15, 0.001), rel=1e-6)
    assert log.runs == [(0, 10), (10, 16)] or list(map(tuple, log.runs)) == [(0, 10), (10, 16)]
    cfg = log.config
    assert cfg["reference"] == {"name": "exp_torque"}
    assert cfg["run"]["duration"] == pytest.approx(16 / 1000.0, rel=1e-6)
    assert cfg["plant"] == {} and cfg["sensors"] == {} and cfg["controller"] == {}
    assert "preset" not in cfg and "compensator" not in cfg
    assert cfg["import"]["columns"] == {"t": "t", "x_m": "x", "v_m": "v", "u": "u"}
    assert cfg["import"]["calibration"] == {"x_m": {"gain": 2.0, "offset": 1.0}}
    assert cfg["import"]["formula"] == "SI = gain * (raw - offset)"
    assert [f["t0"] for f in cfg["import"]["files"]] == [0.0, 5.0]
    assert "file" not in cfg["import"] and "mapping" not in cfg["import"]
    one = imp._assemble([a], {"plant": {"J": 1e-5}}, None, COLS, {}, None, "", None)
    assert one.runs is None and one.config["reference"] == {"name": "log"}
    assert one.config["import"]["file"] == str(a.path)
    assert one.config["import"]["sha256"] == a.sha256
    assert one.config["plant"] == {"J": 1e-5}
    assert one.config["rig"]["stated"] == ["plant.J"]
    mp = tmp_path / "m.toml"
    mp.write_text("")
    m = imp._assemble([a], {}, None, COLS, {}, None, "", mp)
    assert m.config["import"]["mapping"]["file"] == str(mp)
    assert len(m.config["import"]["mapping"]["sha256"]) == 64


def test_assemble_rates_and_durations(tmp_path):
    a = _run(tmp_path, "a.csv", n=10)
    b = _run(tmp_path, "b.csv", n=10, rate=500.0)
    assert _err(DataError, imp._assemble, [a, b], {}, None, COLS, {}, None, "", None) == (
        f"{b.path}: sample rate 500 Hz differs from {a.path}'s 1000 Hz; the runs of one "
        "log need one rate")
    rig = {"run": {"sample_rate_hz": 500.0}}
    assert _err(DataError, imp._assemble, [a], rig, "--rate", COLS, {}, None, "", None) == (
        f"{a.path}: t gives 1000 Hz, the stated sample rate (--rate) is 500 Hz")
    # within RATE_TOL (1e-3) of the stated rate: the stated one is used
    log = imp._assemble([a], {"run": {"sample_rate_hz": 1000.5}}, "--set", COLS, {}, None,
                        "", None)
    assert log.attrs["sample_rate_hz"] == 1000.5
    c = tmp_path / "c.txt"
    c.write_text("1 2 3\n4 5 6\n7 8 9\n")
    rc = imp._read_run(c, {"x_m": 0, "v_m": 1, "u": 2}, {}, None)
    log = imp._assemble([rc], {}, None, {"x_m": 0, "v_m": 1, "u": 2}, {}, None, "", None)
    assert log.attrs["sample_rate_hz"] == 1000.0 and log.signals["t"].tolist() == [
        0.0, 0.001, 0.002]
    log = imp._assemble([rc], {"run": {"sample_rate_hz": 4.0}}, "--rate",
                        {"x_m": 0, "v_m": 1, "u": 2}, {}, None, "", None)
    assert log.signals["t"].tolist() == [0.0, 0.25, 0.5]
    assert log.config["run"] == {"sample_rate_hz": 4.0, "duration": 0.75}
    d = tmp_path / "d.txt"
    d.write_text("1 2 3 4\n4 5 6 7\n")
    rd = imp._read_run(d, {"x_m": 0, "v_m": 1, "u": 2}, {}, None)
    assert _err(DataError, imp._assemble, [rc, rd], {}, None, {}, {}, None, "", None) == (
        f"{d}: its 4 unnamed columns differ from {c}'s (3 unnamed columns); the runs of one "
        "log need the same columns")
    # run.duration: of the whole log, or of each run; within 1.5 samples
    r2 = imp._read_run(c, {"x_m": 0, "v_m": 1, "u": 2}, {}, None)
    cols = {"x_m": 0, "v_m": 1, "u": 2}
    for said in (0.006, 0.003, 0.0045, 0.0075):
        imp._assemble([rc, r2], {"run": {"duration": said}}, None, cols, {}, None, "", None)
    for said in (0.0079, 0.0014):
        assert _err(DataError, imp._assemble, [rc, r2], {"run": {"duration": said}}, None,
                    cols, {}, None, "", None) == (
            f"{c}, {c}: the stated run.duration = {said:g} s contradicts the data (0.006 s at "
            "1000 Hz)")


def test_assemble_duration_at_one_and_a_half_samples(tmp_path):
    c = tmp_path / "c.txt"
    c.write_text("1 2 3\n4 5 6\n7 8 9\n")
    cols = {"x_m": 0, "v_m": 1, "u": 2}
    r = imp._read_run(c, cols, {}, None)
    rig = {"run": {"sample_rate_hz": 4.0}}  # dt 0.25 s: each run 0.75 s, the log 1.5 s
    for said in (0.375, 1.875):  # exactly 1.5 samples from a run's / the log's duration
        imp._assemble([r, r], {"run": {**rig["run"], "duration": said}}, None, cols, {}, None,
                      "", None)
    assert _err(DataError, imp._assemble, [r, r], {"run": {**rig["run"], "duration": 1.876}},
                None, cols, {}, None, "", None).endswith(
        "the stated run.duration = 1.876 s contradicts the data (1.5 s at 4 Hz)")


def test_import_file_passes_every_argument(tmp_path):
    src = tmp_path / "r.txt"
    src.write_text("1 2 3\n4 5 6\n7 8 9\n")
    out = tmp_path / "o.h5"
    cols = {"x_m": 0, "v_m": 1, "u": 2}
    log = imp.import_file(src, out, cols, {"u": (2.0, 1.0)}, 4.0, None, "exp_torque", "T",
                          False, ["plant.J=1e-5"])
    assert log.attrs["title"] == "T" and log.attrs["sample_rate_hz"] == 4.0
    assert log.signals["t"].tolist() == [0.0, 0.25, 0.5]
    assert log.signals["u"].tolist() == [4.0, 10.0, 16.0]
    assert log.config["reference"] == {"name": "exp_torque"}
    assert log.config["plant"] == {"J": 1e-5}
    with pytest.raises(UsageError):
        imp.import_file(src, out, cols)  # exists, no force
    log = imp.import_file(src, out, cols, force=True)
    assert log.attrs["title"] == "" and log.attrs["sample_rate_hz"] == 1000.0
    assert log.config["reference"] == {"name": "log"} and log.config["plant"] == {}


def test_import_files_messages_and_layout(tmp_path):
    src = tmp_path / "r.txt"
    src.write_text("1 2 3\n4 5 6\n7 8 9\n")
    cols = {"x_m": 0, "v_m": 1, "u": 2}
    out = tmp_path / "o.h5"
    assert _err(UsageError, imp.import_files, [], out, cols) == "no input file"
    assert _err(UsageError, imp.import_files, [src], out, cols, None, None, None, "x") == (
        "--experiment 'x': choose one of exp_torque, torque_ramps, cosine_position, presliding")
    assert _err(UsageError, imp.import_files, [src], out, {}) == (
        "no column map: give --columns or --mapping")
    assert _err(UsageError, imp.import_files, [src], out, {**cols, "q": 3}) == (
        "--columns: unknown signal 'q'; importable: t, x_m, v_m, u, v_ref, u_fb, u_comp, "
        "x_ref, a_ref, force")
    assert _err(UsageError, imp.import_files, [src], out, cols, {"q": (1.0, 0.0)}) == (
        "--calibration: unknown signal 'q'; importable: t, x_m, v_m, u, v_ref, u_fb, u_comp, "
        "x_ref, a_ref, force")
    assert _err(UsageError, imp.import_files, [src], out, cols, None, None, None, None, "",
                False, ["plant.a.b=1"]).startswith("--set: unknown key plant.a.b; valid keys")
    ((path, log),) = imp.import_files([src], out, cols, rate=0.5)
    assert path == out and log.attrs["sample_rate_hz"] == 0.5
    assert log.attrs["producer"] == "fcls 0.1.0" and log.run_files is None
    with pytest.raises(UsageError):
        imp.import_files([src], out, cols)  # exists; force defaults to False
    both = imp.import_files([src, src], tmp_path / "b.h5", cols)
    assert [f["file"] for f in both[0][1].run_files] == [str(src), str(src)]
    d = tmp_path / "logs"
    d.mkdir()
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    a_dir.mkdir(), b_dir.mkdir()
    (a_dir / "r.txt").write_text(src.read_text())
    (b_dir / "r.txt").write_text(src.read_text())
    assert _err(UsageError, imp.import_files, [a_dir / "r.txt", b_dir / "r.txt"], d, cols) == (
        f"{a_dir / 'r.txt'} and {b_dir / 'r.txt'} would both be written to {d / 'r.h5'}")
    new = tmp_path / "new"
    got = imp.import_files([a_dir / "r.txt"], str(new) + "/", cols)
    assert [p for p, _ in got] == [new / "r.h5"] and (new / "r.h5").exists()


def test_read_run_passes_the_delimiter_and_the_signal(tmp_path):
    p = tmp_path / "d.txt"
    p.write_text("a|b|c\n1|2|3\n4|5|6\n")
    r = imp._read_run(p, {"x_m": "a", "v_m": "b", "u": "c"}, {}, "|")
    assert r.signals["u"].tolist() == [3.0, 6.0] and r.layout == ("columns a, b, c",)
    assert _err(DataError, imp._read_run, p, {"x_m": "zz"}, {}, "|") == (
        f"{p}: no column 'zz' for x_m (columns: a, b, c)")
