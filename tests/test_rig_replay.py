"""``fcls compensate`` on rig logs: the rig's PI settings, learning from the logged
v_ref, its period, multi-run logs, and the report's line naming rig replays."""

import json
import math
import re

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.log import Log, read_log, sha256
from fcls_cli.loop import simulate
from fcls_cli.references import REFERENCES, ReferenceSignals, detect_period, integrate
from tests.conftest import make_config

PI = {"K": 0.005, "tau_I": 0.01, "anti_windup": 0.05, "u_min": -4.8, "u_max": 4.8}
PI_SETS = [a for k, v in PI.items() for a in ("--set", f"controller.{k}={v}")]
DT = 1e-3


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def rig_log(path, v_ref=None, duration=8.0, controller=None, name="log", sensors=None):
    """A rig log as `fcls import` writes one: only the stated keys, no plant.

    The signals are those of a simulated turnaround run (or of ``v_ref``), so the rig
    behaved like the fcls2001 plant under the rig's PI.
    """
    cfg = make_config(f"run.duration={duration}", reference="turnaround")
    ref = None
    if v_ref is not None:
        v = np.asarray(v_ref, float)
        ref = ReferenceSignals(v, integrate(v, DT), np.gradient(v, DT), np.zeros_like(v))
    r = simulate(cfg, reference=ref)
    keep = ["t", "v_ref", "x_m", "v_m", "u"]
    stated = [f"controller.{k}" for k in controller or {}]
    conf = {"controller": dict(controller or {}), "sensors": dict(sensors or {}), "run": {},
            "reference": {"name": name}, "rig": {"stated": stated, "unknown": []},
            "import": {"file": "rig.csv", "sha256": "0" * 64, "columns": {}, "calibration": {}}}
    Log(attrs={"source": "rig", "sample_rate_hz": 1000.0, "title": "", "compensator": "none",
               "config": json.dumps(conf)},
        signals={k: r.signals[k] for k in keep}, units={k: r.units[k] for k in keep},
        config=conf).to_hdf5(path)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    plant = make_config()["plant"]
    params = d / "params.toml"
    params.write_text("[plant]\n" + "".join(
        f"{k} = {plant[k]!r}\n" for k in ("J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2",
                                          "Km")))
    t = np.arange(6000) * DT
    one_reversal = 10.0 * np.clip(2.0 - t, -1.0, 1.0) * np.minimum(1.0, t)
    rng = np.random.default_rng(3)
    turn = REFERENCES["turnaround"].build({"v_max": 20.0, "margin": 4.0, "plateau": 0.5}, t)
    return {
        "params": params,
        "bare": rig_log(d / "bare.h5"),  # no PI settings at all
        # the PI stated in the mapping; the name is the identification experiment's
        "stated": rig_log(d / "stated.h5", controller=PI, name="cosine_position",
                          sensors={"encoder_resolution": 1.32e-5}),
        "noperiod": rig_log(d / "noperiod.h5", one_reversal, duration=6.0, controller=PI),
        "noisy": rig_log(d / "noisy.h5", turn.v_ref + rng.normal(0.0, 1.0, len(t)),
                         duration=6.0, controller=PI),
    }


def test_rig_log_without_pi_settings_names_the_keys(files, tmp_path):
    r = cli("compensate", files["bare"], "--params", files["params"], "-o", tmp_path / "o")
    assert r.exit_code == 2, r.output
    assert r.output.count("\n") == 1 and str(files["bare"]) in r.output
    assert ("the log does not state the rig's PI settings controller.K, controller.tau_I, "
            "controller.anti_windup, controller.u_min, controller.u_max: give them with --set "
            "controller.K=... or in the import mapping's [controller]") in r.output
    # those given are no longer asked for
    r = cli("compensate", files["bare"], "--params", files["params"], "-o", tmp_path / "o",
            "--set", "controller.K=0.004", "--set", "controller.tau_I=0.02")
    assert r.exit_code == 2 and "settings controller.anti_windup, controller.u_min, " \
        "controller.u_max:" in r.output
    assert not (tmp_path / "o").exists()


def test_pi_settings_from_set_are_replayed_and_recorded(files, tmp_path):
    out = tmp_path / "o"
    sets = [a if a != "controller.K=0.005" else "controller.K=0.004" for a in PI_SETS]
    r = cli("compensate", files["bare"], "--params", files["params"], "-o", out,
            "--compensator", "fixed", *sets)
    assert r.exit_code == 0, r.output
    cfg = read_log(out / "none.h5").config
    assert cfg["controller"]["K"] == 0.004 and cfg["controller"]["tau_I"] == 0.01
    assumed = cfg["replay"]["assumed"]
    assert assumed["controller.tame_I"] == 1.0 and assumed["controller.delay"] is False
    assert assumed["sensors.tacho_noise"] == 0.0 and "controller.K" not in assumed
    assert "controller.tame_I = 1" in r.output and "states no sensors: all ideal" in r.output
    assert cfg["replay"]["params"]["sha256"] == sha256(files["params"])


def test_open_loop_on_a_rig_log_needs_no_pi(files, tmp_path):
    out = tmp_path / "ol"
    r = cli("compensate", files["bare"], "--params", files["params"], "-o", out,
            "--open-loop", "--compensator", "coulomb")
    assert r.exit_code == 0, r.output
    log = read_log(out / "coulomb.h5")  # a valid replay log although the rig had no u_fb
    assert log.config["replay"]["assumed"]["signals.u_fb"] == "u"
    assert "controller.tame_I" not in log.config["replay"]["assumed"]


def test_lfffc_trains_on_the_logged_v_ref(files, tmp_path):
    out = tmp_path / "lf"
    r = cli("compensate", files["stated"], "--params", files["params"], "-o", out,
            "--compensator", "lfffc", "--train-periods", "8")
    assert r.exit_code == 0, r.output
    assert "trained 8 periods" in r.output and "period 2.6 s (detected from v_ref)" in r.output
    log = read_log(out / "lfffc.h5")
    rig = read_log(files["stated"])
    np.testing.assert_array_equal(log.signals["v_ref"], rig.signals["v_ref"])
    assert log.config["controller"]["K"] == PI["K"]  # from the log's [controller]
    assert log.config["sensors"]["encoder_resolution"] == 1.32e-5  # the stated sensor
    assumed = log.config["replay"]["assumed"]
    assert "sensors.encoder_resolution" not in assumed and "sensors.tacho_noise" in assumed
    training = json.loads(log.attrs["training"])
    assert "logged v_ref" in training["trained_on"]
    assert training["period"] == pytest.approx(2.6, rel=1e-3)
    # not the cosine_position generator named by the log (|v| < 0.1 rad/s): the network
    # learned around the plateaus at +-20 rad/s of the logged turnaround
    w, c = log.state["weights"], log.state["centres"]
    assert np.any(w[np.abs(np.abs(c) - 20.0) < 1.0] != 0.0)
    assert np.max(np.abs(log.signals["u_comp"])) > 1e-3
    assert np.max(np.abs(log.traces["u_net"])) > 1e-3


def test_a_v_ref_without_a_period_is_not_run_never_silent(files, tmp_path):
    args = ("compensate", files["noperiod"], "--params", files["params"], "--train-periods", 2)
    r = cli(*args, "-o", tmp_path / "a", "--compensator", "lfffc")  # asked for: an error
    assert r.exit_code == 1 and "lfffc cannot run" in r.output and "--period" in r.output
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    r = cli(*args, "-o", out)  # the default set: reported
    assert r.exit_code == 0, r.output
    assert re.search(r"lfffc +not run: .*period", r.output)
    assert re.search(r"lfffc2 +not run: ", r.output)
    assert not (out / "lfffc.h5").exists() and (out / "coulomb.h5").exists()
    assert "lfffc" in read_log(out / "none.h5").config["replay"]["not_run"]
    r = cli("report", out, "-o", tmp_path / "r.html")
    assert r.exit_code == 0 and "lfffc" in r.output and "not run" in r.output
    assert "lfffc not run: " in (tmp_path / "r.html").read_text()
    # with the period stated it runs
    r = cli(*args, "-o", tmp_path / "c", "--compensator", "lfffc", "--period", "2")
    assert r.exit_code == 0 and "trained 2 periods" in r.output, r.output


def test_a_network_that_learns_nothing_is_reported(files, tmp_path):
    r = cli("compensate", files["stated"], "--params", files["params"], "-o", tmp_path / "o",
            "--compensator", "lfffc:learning_rate=0", "--train-periods", "2")
    assert r.exit_code == 1 and "every weight is 0" in r.output
    assert "trained 2 periods" not in r.output


def test_the_period_of_a_noisy_tilted_v_ref():
    rng = np.random.default_rng(7)
    t = np.arange(9000) * DT
    for period in (0.8, 1.7, 3.1):
        v = 15.0 * np.sin(2 * math.pi * t / period) + 0.4 * t + 1.0 + rng.normal(0, 2.0, len(t))
        found, why = detect_period(v, DT)
        assert why is None and found == pytest.approx(period, rel=0.01)
    found, why = detect_period(rng.normal(0, 1.0, len(t)), DT)  # noise: no 6-ms "period"
    assert found is None and "not periodic" in why
    found, why = detect_period(np.sin(2 * math.pi * t / 5.0), DT)  # 1.8 periods
    assert found is None and "fewer than 2" in why


def test_a_shape_that_recurs_at_other_amplitudes_has_no_period():
    """Plateaus at 3, 6 and 12 rad/s each way (a gross-sliding profile): the shape recurs
    and correlates with itself (found before: "period 1.84 s", and lfffc "trained 20
    periods" on it, session-7 held-out trial), but it does not repeat."""
    t = np.arange(4000) * DT
    shape = np.clip(4.0 * np.sin(2 * math.pi * t / 2.0), -1.0, 1.0)  # a trapezoid, 2 s
    v = np.concatenate([a * shape for a in (3.0, 6.0, 12.0)])
    found, why = detect_period(v, DT)
    assert found is None and "does not repeat" in why and "every 2 s" in why, (found, why)
    found, why = detect_period(np.concatenate([6.0 * shape] * 3), DT)  # the same, repeated
    assert why is None and found == pytest.approx(2.0, rel=0.01)


def test_the_period_of_a_noisy_rig_v_ref_through_compensate(files, tmp_path):
    out = tmp_path / "n"
    r = cli("compensate", files["noisy"], "--params", files["params"], "-o", out,
            "--compensator", "lfffc", "--train-periods", "3")
    assert r.exit_code == 0, r.output
    period = json.loads(read_log(out / "lfffc.h5").attrs["training"])["period"]
    assert period == pytest.approx(2.6, rel=0.01)


def test_run_n_of_a_multi_run_log(files, tmp_path):
    if "runs" not in getattr(Log, "__dataclass_fields__", {}) or not hasattr(Log, "split_runs"):
        pytest.skip("Log.runs / Log.split_runs (multi-run logs) have not landed in fcls_cli.log")
    a, b = read_log(files["stated"]), read_log(files["noisy"])
    n1 = a.n
    signals = {k: np.concatenate([a.signals[k], b.signals[k]]) for k in a.signals}
    signals["t"] = np.arange(len(signals["t"])) * DT
    both = tmp_path / "two.h5"
    Log(attrs=dict(a.attrs), signals=signals, units=a.units, config=a.config,
        runs=[(0, n1), (n1, len(signals["t"]))]).to_hdf5(both)
    args = ("compensate", both, "--params", files["params"], "--compensator", "coulomb")
    r = cli(*args, "-o", tmp_path / "o")
    assert r.exit_code == 2 and "holds 2 runs; choose one with --run N (1 to 2)" in r.output
    r = cli(*args, "-o", tmp_path / "o", "--run", "3")
    assert r.exit_code == 2 and "--run 3: the log holds 2 runs" in r.output
    out = tmp_path / "r2"
    r = cli(*args, "-o", out, "--run", "2")
    assert r.exit_code == 0, r.output
    log = read_log(out / "coulomb.h5")
    np.testing.assert_array_equal(log.signals["v_ref"], b.signals["v_ref"])
    assert log.config["replay"]["parent"]["run"] == 2
    r = cli("report", out, "-o", tmp_path / "r.html")
    assert r.exit_code == 0, r.output
    assert f"replay of rig log {both} (run 2 of 2" in (tmp_path / "r.html").read_text()


def test_report_names_the_rig_replay(files, tmp_path):
    out = tmp_path / "rep"
    r = cli("compensate", files["stated"], "--params", files["params"], "-o", out,
            "--compensator", "coulomb")
    assert r.exit_code == 0, r.output
    r = cli("report", out, "-o", tmp_path / "r.html", "--json", tmp_path / "m.json")
    assert r.exit_code == 0, r.output
    html = (tmp_path / "r.html").read_text()
    line = (f"replay of rig log {files['stated']} (sha256 {sha256(files['stated'])}) on the "
            f"plant identified in {files['params']} (sha256 {sha256(files['params'])})")
    assert f'<p class="replay">{line}</p>' in html
    assert "not stated by the rig log, assumed: " in html and "controller.tame_I = 1" in html
    runs = json.loads((tmp_path / "m.json").read_text())["scenarios"][0]["runs"]
    assert all(run["replay_of"] == line for run in runs)
