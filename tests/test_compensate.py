"""``fcls compensate``: replays, training, open loop, and bad input (CliRunner)."""

import json
import re

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.log import read_log, sha256
from fcls_cli.loop import simulate
from tests.conftest import make_config


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def sine_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "sine.h5"
    simulate(make_config("run.duration=40")).to_hdf5(path)
    return path


@pytest.fixture(scope="module")
def rig_like_log(tmp_path_factory):
    # quantisation, tacho noise, per-direction Fc 10 % apart, friction drifting up 30 %
    path = tmp_path_factory.mktemp("logs") / "rig.h5"
    cfg = make_config("run.duration=60", "sensors.encoder_resolution=1.32e-5",
                      "sensors.tacho_noise=0.05", "plant.Fc_pos=2.0388e-3",
                      "plant.Fc_neg=2.2427e-3", "plant.Fs_neg=2.816e-3",
                      "disturbances.drift=ramp", "disturbances.drift_amount=0.3",
                      reference="turnaround")
    simulate(cfg).to_hdf5(path)
    return path


def factors(out_dir):
    bumps = {p.stem: read_log(p).analysis for p in out_dir.glob("*.h5")}
    from fcls_cli.metrics import signals_median_bump

    med = {p.stem: signals_median_bump(read_log(p).signals) for p in out_dir.glob("*.h5")}
    return bumps, {k: med["none"] / v for k, v in med.items() if v}


def test_learning_compensators_after_training(sine_log, tmp_path):
    out = tmp_path / "rep"
    r = cli("compensate", sine_log, "-o", out, "--compensator", "lfffc", "--compensator",
            "lfffc2")
    assert r.exit_code == 0, r.output
    assert "trained 150 periods" in r.output
    _, fac = factors(out)
    # measured 5.65 and 5.44; bounds measured -+ 5 % (was >= 4.0)
    assert fac["lfffc"] == pytest.approx(5.65, rel=0.05)
    assert fac["lfffc2"] == pytest.approx(5.44, rel=0.05)
    log = read_log(out / "lfffc.h5")
    assert json.loads(log.attrs["training"])["train_periods"] == 150
    curve = log.analysis["train_period_bump"]  # the learning curve: bump per period
    # measured: 150 periods, the last bump 0.179 of the first (was >= 140 and < 0.5)
    assert len(curve) == 150 and curve[-1] < 0.2 * curve[0]
    parent = json.loads(log.attrs["parent"])
    assert parent["sha256"] == sha256(sine_log) and log.attrs["source"] == "replay"
    np.testing.assert_array_equal(log.signals["v_ref"], read_log(sine_log).signals["v_ref"])


def test_weights_from_a_log(sine_log, tmp_path):
    a = tmp_path / "a"
    assert cli("compensate", sine_log, "-o", a, "--compensator", "lfffc",
               "--train-periods", "30").exit_code == 0
    b = tmp_path / "b"
    r = cli("compensate", sine_log, "-o", b, "--compensator", "lfffc", "--train-periods", "0",
            "--weights", a / "lfffc.h5")
    assert r.exit_code == 0, r.output
    w_a = read_log(a / "lfffc.h5").state["weights"]
    first = read_log(b / "lfffc.h5").traces["w_rms"][0]
    assert first == pytest.approx(np.sqrt(np.mean(w_a ** 2)))
    assert json.loads(read_log(b / "lfffc.h5").attrs["training"])["weights_from"].endswith(
        "lfffc.h5")
    # weights that do not fit: a data error naming the file (exit 1), before anything runs
    c = tmp_path / "c"
    assert cli("compensate", sine_log, "-o", c, "--compensator", "lugre1").exit_code == 0
    for src, comp, why in ((c / "lugre1.h5", "lfffc", "holds no B-spline weights"),
                           (a / "lfffc.h5", "lfffc2", "network with other spline centres")):
        r = cli("compensate", sine_log, "-o", tmp_path / "d", "--compensator", comp,
                "--weights", src)
        assert r.exit_code == 1, r.output
        assert r.output.startswith(f"fcls: error: {src}: ") and why in r.output
        assert r.output.count("\n") == 1 and not (tmp_path / "d").exists()


def test_every_compensator_on_a_rig_like_run(rig_like_log, tmp_path):
    out = tmp_path / "rig"
    r = cli("compensate", rig_like_log, "-o", out)
    assert r.exit_code == 0, r.output
    assert not re.search(r"(?i)\bnan\b", r.output)
    files = {p.stem for p in out.glob("*.h5")}
    assert files == set(COMPENSATORS)
    stopped = {}
    for name in COMPENSATORS:
        log = read_log(out / f"{name}.h5")
        if log.events:
            stopped[name] = log.events[0]
        else:
            # the bump per reference period over the run shows how each copes with drift
            assert len(log.analysis["period_bump"]) == 23  # measured: 60 s / 2.6 s
            assert np.all(np.isfinite(log.analysis["period_bump"]))
        assert log.config["disturbances"]["drift_amount"] == 0.3
    # which runs stop, and when (measured): only lugre4 as published, on the velocity
    # safeguard at t = 48.481 s; bound +-1 s (a chaotic divergence: the instant is seeded and
    # reproducible, the margin covers another platform's rounding)
    assert set(stopped) == {"lugre4"}, stopped
    assert stopped["lugre4"]["reason"] == "safeguard: velocity limit"
    assert stopped["lugre4"]["t"] == pytest.approx(48.481, abs=1.0)
    _, fac = factors(out)
    # measured factors (seeded run): fixed 3.03, coulomb 1.70, lugre1 8.65, lugre4_robust 3.02,
    # lfffc 4.03 (early-stopped at period 102, not learning in the evaluation: 4.93 when it
    # learned on), lfffc2 5.31; bounds: measured -+ 5 % (was: coulomb and lfffc > 1.0)
    measured = {"fixed": 3.03, "coulomb": 1.70, "lugre1": 8.65, "lugre4_robust": 3.02,
                "lfffc": 4.03, "lfffc2": 5.31}
    for name, value in measured.items():
        assert fac[name] == pytest.approx(value, rel=0.05), (name, fac[name])


def test_variants_and_compensator_keys(sine_log, tmp_path):
    out = tmp_path / "v"
    r = cli("compensate", sine_log, "-o", out, "--compensator",
            "lim=coulomb:margin=4,tanh_gain=1000", "--compensator", "coulomb",
            "--set", "coulomb.k=1e-4")
    assert r.exit_code == 0, r.output
    assert read_log(out / "lim.h5").config["compensator"]["margin"] == 4.0
    assert read_log(out / "coulomb.h5").config["compensator"]["k"] == 1e-4
    assert read_log(out / "lim.h5").attrs["label"] == "lim"
    # the command's order is recorded, and a report of the directory keeps it
    assert [read_log(out / f"{n}.h5").config["replay"]["order"]
            for n in ("none", "lim", "coulomb")] == [0, 1, 2]
    from fcls_cli.report.data import expand_inputs
    assert [p.stem for p in expand_inputs([out])] == ["none", "lim", "coulomb"]


def test_open_loop_estimation(sine_log, tmp_path):
    out = tmp_path / "ol"
    r = cli("compensate", sine_log, "-o", out, "--open-loop", "--compensator", "coulomb")
    assert r.exit_code == 0, r.output
    log = read_log(out / "coulomb.h5")
    parent = read_log(sine_log)
    np.testing.assert_array_equal(log.signals["v_m"], parent.signals["v_m"])  # no plant
    assert log.traces["a_hat"][-1] == pytest.approx(0.018, rel=0.15)


def _edit(src, dst, fn):
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        fn(f)
    return dst


@pytest.mark.parametrize("args, code, message", [
    (["--compensator", "nope"], 2, "unknown compensator 'nope'"),
    (["--compensator", "coulomb:bogus=1"], 2, "unknown key compensator.bogus"),
    (["--set", "coulomb.bogus=1", "--compensator", "coulomb"], 2, "unknown key coulomb.bogus"),
    (["--set", "plant.J=-1"], 2, "plant.J: must be > 0"),
    (["--compensator", "coulomb:k=abc"], 2, "is not a valid float"),
])
def test_bad_options(sine_log, tmp_path, args, code, message):
    out = tmp_path / "o"
    r = cli("compensate", sine_log, "-o", out, *args)
    assert r.exit_code == code, r.output
    assert message in r.output and r.output.count("\n") == 1
    assert not out.exists()


def test_bad_logs_and_params(sine_log, tmp_path):
    no_vref = _edit(sine_log, tmp_path / "novref.h5", lambda f: f.__delitem__("signals/v_ref"))
    r = cli("compensate", no_vref, "-o", tmp_path / "o1")
    assert r.exit_code == 1 and "v_ref" in r.output and str(no_vref) in r.output

    def jitter(f):
        t = f["signals/t"][()]
        t[10] += 3e-4
        f["signals/t"][...] = t
    bad_t = _edit(sine_log, tmp_path / "badt.h5", jitter)
    r = cli("compensate", bad_t, "-o", tmp_path / "o2")
    assert r.exit_code == 1 and "not uniform" in r.output

    rig = _edit(sine_log, tmp_path / "rig.h5", lambda f: f.attrs.__setitem__("source", "rig"))
    r = cli("compensate", rig, "-o", tmp_path / "o3")
    assert r.exit_code == 2 and "fcls identify" in r.output

    params = tmp_path / "p.toml"
    params.write_text("[plant]\nJ = 1e-5\nFc = 2e-3\n")
    r = cli("compensate", rig, "--params", params, "-o", tmp_path / "o4")
    assert r.exit_code == 2 and str(params) in r.output and "missing Fs" in r.output
    params.write_text("[plant]\nJ = 1e-5\nFc = 3e-3\nFs = 2e-3\nvs = 0.01\nsigma0 = 100.0\n"
                      "sigma1 = 0.06\nsigma2 = 9e-5\nKm = 0.16\n")
    r = cli("compensate", rig, "--params", params, "-o", tmp_path / "o5")
    assert r.exit_code == 2 and "need Fs >= Fc" in r.output
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 6))


def test_existing_outputs_are_refused(sine_log, tmp_path):
    out = tmp_path / "e"
    assert cli("compensate", sine_log, "-o", out, "--compensator", "fixed").exit_code == 0
    before = (out / "fixed.h5").read_bytes()
    r = cli("compensate", sine_log, "-o", out, "--compensator", "fixed")
    assert r.exit_code == 2 and "--force" in r.output
    assert (out / "fixed.h5").read_bytes() == before
