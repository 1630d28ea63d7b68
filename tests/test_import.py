"""``fcls import``: rig description, several files (runs), validation before writing."""

import json

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from scipy.io import savemat

from fcls_cli.cli import main
from fcls_cli.errors import DataError
from fcls_cli.log import read_log
from fcls_cli.references import EXPERIMENTS

HEADER = "time,position,tacho,current"
GAIN_X, OFF_X = 0.000757545, 22610.0
GAIN_V, OFF_V = -4.226288, -0.0022
MAPPING = f"""
[columns]
t = "time"
x_m = "position"
v_m = "tacho"
u = "current"

[calibration.x_m]
gain = {GAIN_X}
offset = {OFF_X}

[calibration.v_m]
gain = {GAIN_V}
offset = {OFF_V}
"""


def invoke(*args):
    try:
        runner = CliRunner(mix_stderr=False)
    except TypeError:  # click >= 8.2: stderr is always kept apart
        runner = CliRunner()
    return runner.invoke(main, [str(a) for a in args])


def fails(r, code, *needles):
    """Exit ``code`` with one line on stderr holding every needle, no traceback."""
    assert r.exit_code == code, (r.exit_code, r.output)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fcls: error: "), r.stderr
    assert "Traceback" not in r.output and "internal error" not in r.stderr
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])


def raw_rows(n, seed=0, t0=0.0, rate=1000.0):
    rng = np.random.default_rng(seed)
    return np.column_stack([t0 + np.arange(n) / rate, rng.integers(22000, 23000, n) * 1.0,
                            rng.normal(0, 0.1, n), rng.normal(0, 0.01, n)])


def write_csv(path, rows, header=HEADER, bom=False):
    text = "\n".join(",".join(f"{x:.17g}" for x in row) for row in rows) + "\n"
    if header:
        text = header + "\n" + text
    path.write_bytes(("\ufeff" if bom else "").encode() + text.encode())
    return path


@pytest.fixture
def mapping(tmp_path):
    m = tmp_path / "map.toml"
    m.write_text(MAPPING)
    return m


def test_round_trip_calibration(tmp_path, mapping):
    rows = raw_rows(400, seed=1)
    src = write_csv(tmp_path / "rig.csv", rows)
    out = tmp_path / "rig.h5"
    r = invoke("import", src, "--mapping", mapping, "-o", out)
    assert r.exit_code == 0, r.output
    log = read_log(out)
    np.testing.assert_array_equal(log.signals["t"], rows[:, 0])
    np.testing.assert_array_equal(log.signals["x_m"], GAIN_X * (rows[:, 1] - OFF_X))
    np.testing.assert_array_equal(log.signals["v_m"], GAIN_V * (rows[:, 2] - OFF_V))
    np.testing.assert_array_equal(log.signals["u"], rows[:, 3])
    assert log.attrs["source"] == "rig" and log.runs is None
    assert [s.indices(log.n) for s in log.run_slices()] == [(0, 400, 1)]
    assert log.config["reference"] == {"name": "log"}
    assert log.config["import"]["calibration"]["x_m"] == {"gain": GAIN_X, "offset": OFF_X}
    assert log.config["import"]["files"][0]["t0"] == 0.0
    assert "preset" not in log.config
    for section in ("plant", "sensors", "controller"):  # nothing stated: nothing claimed
        assert log.config[section] == {}


def test_rig_description(tmp_path, mapping):
    mapping.write_text(MAPPING + """
[sensors]
encoder_resolution = 1.32e-5
tacho_noise = 0.05

[plant]
Km = 0.16

[controller]
K = 0.005
tau_I = 0.01
""")
    src = write_csv(tmp_path / "rig.csv", raw_rows(300))
    out = tmp_path / "rig.h5"
    r = invoke("import", src, "--mapping", mapping, "--set", "controller.K=0.004",
               "--set", "sensors.velocity_source=tacho", "--experiment", "torque_ramps",
               "-o", out)
    assert r.exit_code == 0, r.output
    cfg = read_log(out).config
    assert cfg["controller"] == {"K": 0.004, "tau_I": 0.01}  # --set overrides the mapping
    assert cfg["plant"] == {"Km": 0.16}
    assert cfg["sensors"] == {"encoder_resolution": 1.32e-5, "tacho_noise": 0.05,
                              "velocity_source": "tacho"}
    assert cfg["reference"] == {"name": "torque_ramps"}
    stated = cfg["rig"]["stated"]
    assert stated == sorted(stated) and {"controller.K", "controller.tau_I", "plant.Km",
                                         "sensors.tacho_noise"} <= set(stated)
    unknown = cfg["rig"]["unknown"]
    assert unknown == sorted(unknown)
    assert {"plant.J", "plant.Fc", "plant.sigma0", "controller.u_max",
            "sensors.tacho_gain"} <= set(unknown)
    assert not set(unknown) & set(stated)
    assert "plant.substeps" not in unknown and "plant.Fc_pos" not in unknown
    assert "controller.anti_windup" not in cfg["controller"]  # no preset default
    # nor the simulator's defaults: a rig's seed, safeguard and disturbances are unknown
    assert not {"seed", "safeguard", "disturbances", "preset", "compensator"} & set(cfg)


def test_rig_description_errors(tmp_path, mapping):
    src = write_csv(tmp_path / "rig.csv", raw_rows(50))
    out = tmp_path / "o.h5"
    r = invoke("import", src, "--mapping", mapping, "--set", "plant.Jay=1", "-o", out)
    fails(r, 2, "plant.Jay", "sigma0", "Km")
    r = invoke("import", src, "--mapping", mapping, "--set", "disturbances.load_torque=1",
               "-o", out)
    fails(r, 2, "disturbances")
    r = invoke("import", src, "--mapping", mapping, "--set", "plant.J=-1", "-o", out)
    fails(r, 2, "plant.J")
    bad = tmp_path / "bad.toml"
    bad.write_text(MAPPING + "\n[sensors]\ntacho_nosie = 0.05\n")
    fails(invoke("import", src, "--mapping", bad, "-o", out), 2, bad, "tacho_nosie",
          "tacho_noise")
    bad.write_text(MAPPING + "\n[controller]\nK = \"abc\"\n")
    fails(invoke("import", src, "--mapping", bad, "-o", out), 2, bad, "controller.K")
    assert not out.exists()


def test_experiment_validated(tmp_path, mapping):
    src = write_csv(tmp_path / "rig.csv", raw_rows(50))
    r = invoke("import", src, "--mapping", mapping, "--experiment", "torque_ramp",
               "-o", tmp_path / "o.h5")
    fails(r, 2, "torque_ramp", *EXPERIMENTS)
    assert not (tmp_path / "o.h5").exists()


def test_several_files_one_log(tmp_path, mapping):
    sizes = (300, 250, 420)
    srcs, rows = [], []
    for i, n in enumerate(sizes):
        rows.append(raw_rows(n, seed=i, t0=10.0 * i + 0.5))
        srcs.append(write_csv(tmp_path / f"run{i}.csv", rows[-1]))
    out = tmp_path / "runs.h5"
    r = invoke("import", *srcs, "--mapping", mapping, "--experiment", "exp_torque", "-o", out)
    assert r.exit_code == 0, r.output
    assert "3 runs" in r.stdout
    log = read_log(out)
    assert log.n == sum(sizes)
    assert log.runs == [(0, 300), (300, 550), (550, 970)]
    assert [(s.start, s.stop) for s in log.run_slices()] == log.runs
    t = log.signals["t"]
    np.testing.assert_allclose(np.diff(t), 1e-3, rtol=1e-9)  # continuous and uniform
    assert t[0] == 0.5
    assert [f["t0"] for f in log.run_files] == [0.5, 10.5, 20.5]
    assert [f["file"] for f in log.run_files] == [str(s) for s in srcs]
    parts = log.split_runs()
    assert [p.run_index for p in parts] == [0, 1, 2] and all(p.runs is None for p in parts)
    for part, raw in zip(parts, rows, strict=True):
        assert part.n == len(raw) and part.path == out
        np.testing.assert_array_equal(part.signals["x_m"], GAIN_X * (raw[:, 1] - OFF_X))
        np.testing.assert_array_equal(part.signals["u"], raw[:, 3])
        assert part.config == log.config
    with h5py.File(out) as f:
        assert f["runs/start"].dtype == np.int64 and list(f["runs/stop"][()]) == [300, 550, 970]
        assert len(json.loads(f["runs"].attrs["files"])) == 3
    r = invoke("info", out)
    assert r.exit_code == 0 and "runs:         3" in r.stdout
    r = invoke("info", "--json", out)
    assert json.loads(r.stdout)["runs"] == 3


def test_directory_form(tmp_path, mapping):
    srcs = [write_csv(tmp_path / f"{name}.csv", raw_rows(100 + i, seed=i))
            for i, name in enumerate("abc")]
    existing = tmp_path / "existing"
    existing.mkdir()
    r = invoke("import", *srcs, "--mapping", mapping, "-o", existing)
    assert r.exit_code == 0, r.output
    for i, name in enumerate("abc"):
        log = read_log(existing / f"{name}.h5")
        assert log.n == 100 + i and log.runs is None
    new = tmp_path / "new"
    r = invoke("import", *srcs, "--mapping", mapping, "-o", f"{new}/")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in new.iterdir()) == ["a.h5", "b.h5", "c.h5"]
    fails(invoke("import", *srcs, "--mapping", mapping, "-o", existing), 2, "exists")
    # an invalid file among them: nothing written, the new directory not left behind
    bad = write_csv(tmp_path / "d.csv", raw_rows(100)[[0, 1, 2, 5, 6]])
    fails(invoke("import", *srcs, bad, "--mapping", mapping, "-o", f"{tmp_path / 'x'}/"), 1,
          bad, "gap")
    assert not (tmp_path / "x").exists()


def test_runs_must_agree(tmp_path, mapping):
    a = write_csv(tmp_path / "a.csv", raw_rows(100))
    b = write_csv(tmp_path / "b.csv", raw_rows(100, rate=500.0))
    out = tmp_path / "o.h5"
    fails(invoke("import", a, b, "--mapping", mapping, "-o", out), 1, b, "Hz")
    c = write_csv(tmp_path / "c.csv", np.column_stack([raw_rows(100), np.zeros(100)]),
                  header=HEADER + ",force")
    fails(invoke("import", a, c, "--mapping", mapping, "-o", out), 1, c, "columns")
    fails(invoke("import", a, tmp_path / "missing.csv", "--mapping", mapping, "-o", out), 1,
          "missing.csv")
    assert not out.exists()


def test_digit_string_columns(tmp_path):
    rows = raw_rows(60)
    src = write_csv(tmp_path / "plain.csv", rows, header=None)
    m = tmp_path / "m.toml"
    m.write_text('[columns]\nt = "0"\nx_m = "1"\nv_m = 2\nu = "3"\n')
    r = invoke("import", src, "--mapping", m, "-o", tmp_path / "a.h5")
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(read_log(tmp_path / "a.h5").signals["x_m"], rows[:, 1])
    r = invoke("import", src, "--columns", "t=0,x_m=1,v_m=2,u=3", "-o", tmp_path / "b.h5")
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(read_log(tmp_path / "b.h5").signals["v_m"], rows[:, 2])


@pytest.mark.parametrize("header", [HEADER, None])
def test_bom_keeps_first_row(tmp_path, header):
    rows = raw_rows(30)
    src = write_csv(tmp_path / "bom.csv", rows, header=header, bom=True)
    cols = "t=time,x_m=position,v_m=tacho,u=current" if header else "t,x_m,v_m,u"
    r = invoke("import", src, "--columns", cols, "-o", tmp_path / "o.h5")
    assert r.exit_code == 0, r.output
    log = read_log(tmp_path / "o.h5")
    assert log.n == 30
    np.testing.assert_array_equal(log.signals["x_m"], rows[:, 1])


@pytest.mark.parametrize("rate", ["0", "-1000", "nan", "inf"])
def test_bad_rate(tmp_path, rate):
    src = write_csv(tmp_path / "r.csv", raw_rows(20)[:, 1:], header=None)
    r = invoke("import", src, "--columns", "x_m,v_m,u", "--rate", rate, "-o", tmp_path / "o.h5")
    fails(r, 2, "--rate")
    assert not (tmp_path / "o.h5").exists()


def test_rate_without_and_with_t(tmp_path, mapping):
    src = write_csv(tmp_path / "r.csv", raw_rows(20)[:, 1:], header=None)
    r = invoke("import", src, "--columns", "x_m,v_m,u", "--set", "run.sample_rate_hz=250",
               "-o", tmp_path / "a.h5")
    assert r.exit_code == 0, r.output
    log = read_log(tmp_path / "a.h5")
    assert log.attrs["sample_rate_hz"] == 250.0 and log.signals["t"][1] == 1 / 250
    assert "run.sample_rate_hz" in log.config["rig"]["stated"]
    with_t = write_csv(tmp_path / "t.csv", raw_rows(50))
    out = tmp_path / "b.h5"
    fails(invoke("import", with_t, "--mapping", mapping, "--set", "run.sample_rate_hz=500",
                 "-o", out), 1, with_t, "500")
    fails(invoke("import", with_t, "--mapping", mapping, "--set", "run.duration=3", "-o", out),
          1, with_t, "run.duration")
    r = invoke("import", with_t, "--mapping", mapping, "--set", "run.duration=0.05", "-o", out)
    assert r.exit_code == 0, r.output
    # within 0.1 % of t's rate, but a grid at that rate would leave the logged times
    long = write_csv(tmp_path / "long.csv", raw_rows(2000))
    fails(invoke("import", long, "--mapping", mapping, "--rate", "1000.5", "-o",
                 tmp_path / "c.h5"), 1, long, "drifts")


def test_time_in_ms_is_not_taken_for_seconds(tmp_path, mapping):
    """A time column in ms (a held-out trial's export) read as seconds gave a "1 Hz" log
    with exit 0; it is a data error naming the file and the fix, and the fix works."""
    rows = raw_rows(200)
    rows[:, 0] *= 1000.0  # ms
    src = write_csv(tmp_path / "ms.csv", rows)
    out = tmp_path / "ms.h5"
    fails(invoke("import", src, "--mapping", mapping, "-o", out), 1, src, "t gives 1 Hz",
          "[calibration.t] gain = 0.001")
    assert not out.exists()
    m = tmp_path / "ms.toml"
    m.write_text(mapping.read_text() + "\n[calibration.t]\ngain = 0.001\n")
    r = invoke("import", src, "--mapping", m, "-o", out)
    assert r.exit_code == 0, r.output
    assert read_log(out).attrs["sample_rate_hz"] == pytest.approx(1000.0)
    # a log really sampled that slowly, with its rate stated, is taken as it is
    r = invoke("import", src, "--mapping", mapping, "--set", "run.sample_rate_hz=1",
               "-o", tmp_path / "slow.h5")
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("case, needle", [
    ("gap", "gap"), ("duplicate", "repeats"), ("decreasing", "decreases"),
    ("jitter", "not uniform")])
def test_bad_t_writes_nothing(tmp_path, mapping, case, needle):
    rows = raw_rows(200)
    if case == "gap":
        rows = np.delete(rows, [100, 101, 102], axis=0)
    elif case == "duplicate":
        rows[100, 0] = rows[99, 0]
    elif case == "decreasing":
        rows[100, 0] = rows[98, 0]
    else:
        rows[100, 0] += 0.0002  # 20 % of the interval
    src = write_csv(tmp_path / "rig.csv", rows)
    out = tmp_path / "o.h5"
    fails(invoke("import", src, "--mapping", mapping, "-o", out), 1, src, "sample 100")
    assert needle in invoke("import", src, "--mapping", mapping, "-o", out).stderr
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))


def test_small_jitter_accepted(tmp_path, mapping):
    rows = raw_rows(500)
    rows[:, 0] += np.random.default_rng(3).uniform(-4e-6, 4e-6, 500)  # 0.4 % of 1 ms
    src = write_csv(tmp_path / "rig.csv", rows)
    r = invoke("import", src, "--mapping", mapping, "-o", tmp_path / "o.h5")
    assert r.exit_code == 0, r.output
    t = read_log(tmp_path / "o.h5").signals["t"]
    np.testing.assert_allclose(np.diff(t), np.diff(t).mean(), rtol=1e-9)


def test_non_finite_and_duplicate_columns(tmp_path, mapping):
    rows = raw_rows(50).astype(object)
    rows[7, 2] = "nan"
    src = tmp_path / "nan.csv"
    src.write_text(HEADER + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    fails(invoke("import", src, "--mapping", mapping, "-o", tmp_path / "o.h5"), 1, src, "v_m",
          "sample 7")
    dup = write_csv(tmp_path / "dup.csv", np.column_stack([raw_rows(20), np.zeros(20)]),
                    header=HEADER + ",position")
    fails(invoke("import", dup, "--mapping", mapping, "-o", tmp_path / "o.h5"), 1, dup,
          "position")
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.parametrize("text, needles", [
    (MAPPING.replace(f"gain = {GAIN_X}", 'gain = "abc"'), ["calibration.x_m.gain"]),
    (MAPPING.replace('x_m = "position"', "x_m = 1.5"), ["columns.x_m"]),
    (MAPPING.replace('x_m = "position"', 'x_m = "position"\nx_m = "pos"'), ["TOML"]),
    (MAPPING + "\n[calibration.u]\ngain = 1\nscale = 2\n", ["calibration.u.scale"]),
    (MAPPING + "\n[bogus]\na = 1\n", ["[bogus]"]),
    (MAPPING.replace('x_m = "position"', 'x_q = "position"'), ["x_q"]),
])
def test_mapping_errors(tmp_path, text, needles):
    src = write_csv(tmp_path / "rig.csv", raw_rows(20))
    m = tmp_path / "m.toml"
    m.write_text(text)
    fails(invoke("import", src, "--mapping", m, "-o", tmp_path / "o.h5"), 2, m, *needles)


def test_binary_mapping(tmp_path):
    src = write_csv(tmp_path / "rig.csv", raw_rows(20))
    m = tmp_path / "m.toml"
    m.write_bytes(b"\x89HDF\r\n\x1a\n\xff\xfe\x00\x00binary")
    fails(invoke("import", src, "--mapping", m, "-o", tmp_path / "o.h5"), 2, m, "UTF-8")


@pytest.mark.parametrize("kind", ["empty", "not_matlab", "strings", "complex", "matrix"])
def test_bad_mat(tmp_path, kind):
    path = tmp_path / "rig.mat"
    n = 20
    good = {"time": np.arange(n) / 1e3, "pos": np.ones(n), "tacho": np.zeros(n),
            "cur": np.zeros(n)}
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "not_matlab":
        path.write_text("time,pos\n1,2\n")
    elif kind == "strings":
        savemat(path, {**good, "tacho": np.array(["abc"] * n)})
    elif kind == "complex":
        savemat(path, {**good, "tacho": np.ones(n) * (1 + 2j)})
    else:
        savemat(path, {**good, "tacho": np.ones((n, 3))})
    r = invoke("import", path, "--columns", "t=time,x_m=pos,v_m=tacho,u=cur",
               "-o", tmp_path / "o.h5")
    fails(r, 1, path)
    assert not (tmp_path / "o.h5").exists()


def test_read_log_validates_runs(tmp_path, mapping):
    srcs = [write_csv(tmp_path / f"{i}.csv", raw_rows(50, seed=i)) for i in range(2)]
    good = tmp_path / "runs.h5"
    assert invoke("import", *srcs, "--mapping", mapping, "-o", good).exit_code == 0
    damages = {
        "stop": lambda f: f["runs/stop"].__setitem__(1, 99),
        "gap": lambda f: f["runs/start"].__setitem__(1, 49),
        "float": lambda f: (f["runs"].__delitem__("start"),
                            f["runs"].create_dataset("start", data=[0.0, 50.0])),
        "files": lambda f: f["runs"].attrs.__setitem__("files", "[1]"),
        "group": lambda f: (f.__delitem__("runs"), f.create_dataset("runs", data=[1])),
    }
    for name, damage in damages.items():
        bad = tmp_path / f"bad_{name}.h5"
        bad.write_bytes(good.read_bytes())
        with h5py.File(bad, "r+") as f:
            damage(f)
        with pytest.raises(DataError) as exc:
            read_log(bad)
        msg = str(exc.value)
        assert str(bad) in msg and "/runs" in msg and "\n" not in msg, (name, msg)
        fails(invoke("info", bad), 1, bad)


def test_explicit_columns_override_the_mappings(tmp_path, mapping):
    """``--columns`` given with a ``--mapping`` wins for the signals it names (the mapping
    is a default: README), in the data and in the recorded config; the mapping's other
    columns stay. Here u comes from column 2 (the tacho) instead of "current"."""
    rows = raw_rows(300, seed=4)
    src = write_csv(tmp_path / "rig.csv", rows)
    out = tmp_path / "rig.h5"
    r = invoke("import", src, "--mapping", mapping, "--columns", "t=0,x_m=1,v_m=2,u=2",
               "-o", out)
    assert r.exit_code == 0, r.output
    log = read_log(out)
    np.testing.assert_array_equal(log.signals["u"], rows[:, 2])  # not rows[:, 3]
    np.testing.assert_array_equal(log.signals["x_m"], GAIN_X * (rows[:, 1] - OFF_X))
    assert log.config["import"]["columns"]["u"] in (2, "2")
