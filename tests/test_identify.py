"""``fcls identify`` round trips and ``fcls import`` (seeded simulations of the experiments)."""

import math
import re
import tomllib

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.io import savemat

from fcls_cli.cli import main
from fcls_cli.identify import steps
from fcls_cli.identify.pipeline import identify
from fcls_cli.log import read_log
from fcls_cli.loop import simulate
from tests.conftest import make_config

EXPERIMENTS = {"exp_torque": 20.0, "torque_ramps": 12.0, "cosine_position": 25.0,
               "presliding": 10.0}
TRUE = make_config()["plant"]


RIG_SENSORS = ("sensors.encoder_resolution=1.32e-5", "sensors.tacho_noise=0.05")
# the rig's own PI gain (thesis App. B) for step 3's experiment: the default K = 0.05 feeds
# the rig's tacho noise back as torque jitter of 0.8 (Fs - Fc)
RIG_GAIN = {"cosine_position": ("controller.K=0.005",)}


def experiment_logs(directory, *sets, seed=1, per=None):
    """The four experiments' logs; ``per`` adds ``--set`` items to single experiments."""
    paths = []
    for name, duration in EXPERIMENTS.items():
        path = directory / f"{name}.h5"
        cfg = make_config(f"run.duration={duration}", *sets, *(per or {}).get(name, ()),
                          reference=name)
        cfg["seed"] = seed
        simulate(cfg).to_hdf5(path)
        paths.append(path)
    return paths


def rel(result, name):
    return result.plant()[name] / TRUE[name] - 1.0


@pytest.fixture(scope="module")
def ideal(tmp_path_factory):
    d = tmp_path_factory.mktemp("ideal")
    return d, experiment_logs(d)


def test_ideal_round_trip(ideal):
    _, paths = ideal
    r = identify(paths)
    for name, tol in (("J", 0.02), ("Fc", 0.02), ("sigma2", 0.02), ("Fs", 0.03),
                      ("vs", 0.10), ("sigma0", 0.10)):
        assert abs(rel(r, name)) <= tol, (name, rel(r, name))
    p = r.plant()
    assert p["sigma1"] == pytest.approx(2 * math.sqrt(p["sigma0"] * p["J"]) - p["sigma2"])
    assert all(e.std is not None and e.std >= 0 for k, e in r.estimates.items()
               if k not in ("sigma1",))
    assert r.checks["Fs_ge_Fc_gt_0"] and r.checks["J_positive"] and "passivity" in r.checks
    assert all(f["nrmse_v"] < 0.5 for f in r.fit.values())  # validation ran on every log


def test_cli_writes_a_params_file_that_simulate_uses(ideal, tmp_path):
    _, paths = ideal
    out = tmp_path / "p.toml"
    r = CliRunner().invoke(main, ["identify", *map(str, paths), "-o", str(out), "--report",
                                  str(tmp_path / "id.html")])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads(out.read_text())
    assert set(doc["plant"]) >= {"J", "Fc", "Fs", "vs", "sigma0", "sigma1", "sigma2", "Km"}
    assert "J" in doc["uncertainty"] and "step 1" in doc["source"]["J"]
    assert "Km" not in doc.get("assumed", {})  # the logs' own motor constant
    assert "<script" not in (tmp_path / "id.html").read_text().lower()
    r = CliRunner().invoke(main, ["simulate", "--params", str(out), "--duration", "2", "-o",
                                  str(tmp_path / "s.h5")])
    assert r.exit_code == 0, r.output


def test_sample_data_fs_and_vs_uncertainties_cover_their_errors():
    """On the shipped sample data (``make demo``'s identification) the cosine experiment
    hardly determines vs: step 3 on it repeated at vs x/÷ 1.25 moves by 0.21 x as much
    (measured). vs's standard error comes from that slope (measured 18 %, error +9.9 %),
    not from the logged value's own 3.5 % as if h were proportional to vs; Fs's carries
    vs's and a floor from the breakaway's timing (7 identical ramps: it was 1.6e-11 N m,
    error -0.11 %, measured 0.46 %)."""
    from pathlib import Path

    from fcls_cli.sampledata import LAB

    root = Path(__file__).resolve().parents[1] / "sample_data"
    res = identify(sorted(root.glob("ident_*.h5")))
    for name, low, high in (("vs", 0.10, 0.30), ("Fs", 0.002, 0.02)):
        est = res.estimates[name]
        err = est.value / LAB[name] - 1.0
        assert low <= est.std / est.value <= high, (name, est.std / est.value)
        assert abs(err) <= 2.0 * est.std / est.value, (name, err, est.std / est.value)
    assert "d ln h / d ln vs = 0.21" in res.estimates["vs"].source


def test_coarse_encoder_sigma0_not_identifiable(tmp_path):
    path = tmp_path / "pre.h5"
    simulate(make_config("run.duration=10", "sensors.encoder_resolution=1.32e-5",
                         reference="presliding")).to_hdf5(path)
    exp = tmp_path / "exp.h5"
    simulate(make_config("run.duration=20", reference="exp_torque")).to_hdf5(exp)
    r = identify([exp, path])
    assert "sigma0" in r.not_identified and "encoder counts" in r.not_identified["sigma0"]
    assert "sigma0" not in r.plant() and "sigma1" in r.not_identified
    # the bound the data do give, for --assume (a replay needs a value): below the truth
    bound = float(re.search(r"sigma0 >= ([0-9.e+-]+) N m/rad", r.not_identified["sigma0"])[1])
    assert 0.2 * TRUE["sigma0"] < bound <= TRUE["sigma0"], bound
    out = tmp_path / "p.toml"
    res = CliRunner().invoke(main, ["identify", str(exp), str(path), "-o", str(out)])
    assert res.exit_code == 0 and "not identified" in res.output
    doc = tomllib.loads(out.read_text())
    assert "sigma0" in doc["not_identified"] and "sigma0" not in doc["plant"]
    res = CliRunner().invoke(main, ["simulate", "--params", str(out), "-o",
                                    str(tmp_path / "x.h5")])
    assert res.exit_code == 2 and "--assume sigma0=VALUE" in res.output  # the remedy first
    assert "see [not_identified]" in res.output and len(res.output.splitlines()) == 1
    r2 = identify([exp, path], assume={"sigma0": 100.0})
    assert r2.assumed["sigma0"] == 100.0 and "assumed sigma0" in r2.estimates["sigma1"].source


@pytest.mark.slow
def test_rig_like_round_trip(tmp_path):
    paths = experiment_logs(tmp_path, *RIG_SENSORS, seed=7)
    r = identify(paths)
    for name in ("J", "Fc", "sigma2", "Fs"):
        assert abs(rel(r, name)) <= 0.05, (name, rel(r, name))
    assert "sigma0" in r.not_identified  # the thesis's finding on the rig's encoder
    # at the default cosine gain (K = 0.05) the tacho noise of 5 vs, fed back, makes the stick
    # jitter: neither steady sliding nor clean slips near vs, reported, not guessed
    assert "vs" in r.not_identified and "steady sliding" in r.not_identified["vs"]
    # what to do about it (K = 0.005: the gain rule on the Fs matched below; 0.004 on the
    # ramps' peak bound before session 7)
    # the gain named: 0.0042 (session 3), 0.0048 with the adaptive sub-steps (session 8)
    assert re.search(r"--set controller\.K=0\.00[45]\d? or less", r.not_identified["vs"])
    # without vs, Fs is matched at the slips' best vs, said so, its standard error over the
    # vs the slips allow (measured: +0.55 %, se 85 %: here they allow 3e-4 to 0.0145 rad/s)
    assert "do not single out" in r.estimates["Fs"].caveat
    assert r.estimates["Fs"].std >= abs(rel(r, "Fs")) * r.plant()["Fs"]
    out = tmp_path / "p.toml"
    res = CliRunner().invoke(main, ["identify", *map(str, paths), "-o", str(out)])
    assert res.exit_code == 0 and "do not single out" in res.output
    assert "Fs" in tomllib.loads(out.read_text())["caveats"]
    # given vs, Fs is matched to the breakaway moments by simulation: no caveat
    r2 = identify(paths, assume={"vs": TRUE["vs"]})
    assert not r2.estimates["Fs"].caveat and abs(rel(r2, "Fs")) <= 0.02, rel(r2, "Fs")


@pytest.mark.slow
def test_rig_like_vs(tmp_path):
    """With the rig's own gain in the cosine experiment the stick slips cleanly: vs from
    the slips (encoder position error), Fs matched to the breakaways."""
    paths = experiment_logs(tmp_path, *RIG_SENSORS, seed=7, per=RIG_GAIN)
    r = identify(paths)
    for name, tol in (("J", 0.05), ("Fc", 0.05), ("sigma2", 0.05), ("Fs", 0.05),
                      ("vs", 0.20)):
        assert name in r.plant() and abs(rel(r, name)) <= tol, (name, r.not_identified)
    assert not r.estimates["Fs"].caveat
    assert "encoder position error" in r.estimates["vs"].source


@pytest.mark.slow
def test_rig_like_vs_over_seeds(tmp_path):
    """Other noise seeds: vs within 20 % wherever it is identified, and reported otherwise
    (measured on seeds 1 to 15: 13 identified, all within 12 %; seed 2 is reported)."""
    identified = 0
    for seed in (1, 2, 3, 4):
        (tmp_path / str(seed)).mkdir()
        paths = experiment_logs(tmp_path / str(seed), *RIG_SENSORS, seed=seed, per=RIG_GAIN)
        r = identify(paths)
        if "vs" in r.plant():
            identified += 1
            assert abs(rel(r, "vs")) <= 0.20, (seed, rel(r, "vs"))
        else:
            assert "do not single out a vs" in r.not_identified["vs"], r.not_identified
            # Fs: matched at the slips' best vs, its standard error over the vs they allow
            # (session 7), or the ramps' peak, a lower bound, where no vs is allowed
            caveat = r.estimates["Fs"].caveat
            assert "the slips' best" in caveat or "lower bound" in caveat, caveat
    assert identified >= 3


def test_design_lowers_the_gain_for_a_noisy_tacho():
    from fcls_cli.identify.design import design

    args = [TRUE[k] for k in ("J", "Fc", "Fs", "vs", "sigma2", "sigma0")]

    def gain(**kw):
        sets, _ = design(*args, **kw)
        return float(next(s for s in sets["cosine_position"][0]
                          if s.startswith("controller.K=")).split("=")[1])

    assert gain() == pytest.approx(TRUE["J"] / (TRUE["Km"] * 1e-3))  # a clean tacho
    assert gain(tacho_noise=0.05) == pytest.approx(0.005, rel=0.05)  # the rig's own gain


def test_smoother_matches_filterpy():
    rng = np.random.default_rng(3)
    t = np.arange(3000) * 1e-3
    x = np.sin(3 * t) + rng.normal(0, 1e-5, len(t))
    v = 3 * np.cos(3 * t) + rng.normal(0, 0.01, len(t))
    a = steps.smooth_states(t, x, v, 1e-10, 1e-4)
    b = steps.smooth_states_filterpy(t, x, v, 1e-10, 1e-4)
    for p, q in zip(a, b, strict=True):
        np.testing.assert_allclose(p, q, rtol=0, atol=1e-6 * np.max(np.abs(q)))


def test_bad_experiments_are_errors(ideal, tmp_path):
    _, paths = ideal
    weak = tmp_path / "weak.h5"
    simulate(make_config("run.duration=3", "reference.u_first=0.005", "reference.u_step=0",
                         "reference.ramps=3", reference="torque_ramps")).to_hdf5(weak)
    out = tmp_path / "p.toml"
    r = CliRunner().invoke(main, ["identify", str(paths[0]), str(weak), "-o", str(out)])
    assert r.exit_code == 1 and "never reaches breakaway" in r.output and str(weak) in r.output
    assert not out.exists()
    slow = tmp_path / "slow.h5"
    simulate(make_config("run.duration=2", "reference.u_start=0.005", "reference.u_max=0.005",
                         reference="exp_torque")).to_hdf5(slow)
    r = CliRunner().invoke(main, ["identify", str(slow), "-o", str(out)])
    assert r.exit_code == 1 and "samples with |v| >" in r.output


def test_import_text_and_mat_equal_direct(tmp_path):
    rng = np.random.default_rng(5)
    n = 500
    raw = {"time": np.arange(n) / 1000.0, "position": rng.integers(22000, 23000, n) * 1.0,
           "tacho": rng.normal(0, 0.1, n), "current": rng.normal(0, 0.01, n)}
    header = ",".join(raw)
    rows = np.column_stack(list(raw.values()))
    csv = tmp_path / "rig.csv"
    np.savetxt(csv, rows, delimiter=",", header=header, comments="", fmt="%.17g")
    mat = tmp_path / "rig.mat"
    savemat(mat, raw)
    args = ["--columns", "t=time,x_m=position,v_m=tacho,u=current", "--calibration",
            "x_m=1.32e-5,22610", "--calibration", "v_m=-4.226288,-0.0022"]
    for src in (csv, mat):
        r = CliRunner().invoke(main, ["import", str(src), "-o", str(tmp_path / f"{src.stem}"
                                      f"{src.suffix[1:]}.h5"), *args])
        assert r.exit_code == 0, r.output
    a = read_log(tmp_path / "rigcsv.h5")
    b = read_log(tmp_path / "rigmat.h5")
    direct = {"t": raw["time"], "x_m": 1.32e-5 * (raw["position"] - 22610),
              "v_m": -4.226288 * (raw["tacho"] + 0.0022), "u": raw["current"]}
    for name, values in direct.items():
        np.testing.assert_array_equal(a.signals[name], values)
        np.testing.assert_array_equal(b.signals[name], values)
    assert a.attrs["source"] == "rig"
    assert a.config["import"]["calibration"]["x_m"]["offset"] == 22610


def test_import_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,v,u\n0,1,2,oops\n")
    r = CliRunner().invoke(main, ["import", str(bad), "--columns", "t,x_m,v_m,u", "-o",
                                  str(tmp_path / "o.h5")])
    assert r.exit_code == 1 and "do not parse" in r.output and str(bad) in r.output
    ok = tmp_path / "ok.csv"
    ok.write_text("t,x,v,u\n0,1,2,3\n0.001,1,2,3\n")
    r = CliRunner().invoke(main, ["import", str(ok), "--columns", "t=t,x_m=x,v_m=speed,u=u",
                                  "-o", str(tmp_path / "o.h5")])
    assert r.exit_code == 1 and "no column 'speed'" in r.output
    assert not (tmp_path / "o.h5").exists()


def random_plant_round_trips(n=20, seed=2026):
    """Identify n plants drawn over the issue's wide ranges; return the count within bounds."""
    return random_plant_outcomes(n, seed)[0]


def random_plant_outcomes(n=20, seed=2026):
    """(count within all bounds, the draws' per-parameter outcomes) over the wide ranges.

    An outcome is the relative error, or None where the parameter was reported as not
    identified.
    """
    import tempfile
    from pathlib import Path

    from fcls_cli.identify.design import design
    from fcls_cli.identify.pipeline import Options

    rng = np.random.default_rng(seed)
    good, outcomes = 0, []
    for _ in range(n):
        J, Fc = 10 ** rng.uniform(-6, -3), 10 ** rng.uniform(-3, -1)
        Fs, vs, s0 = Fc * rng.uniform(1.05, 2), 10 ** rng.uniform(-3, -1), 10 ** rng.uniform(1, 5)
        s2 = Fc / rng.uniform(10, 100)
        true = {"J": J, "Fc": Fc, "Fs": Fs, "vs": vs, "sigma0": s0, "sigma2": s2}
        plant = [f"plant.{k}={v!r}" for k, v in true.items()]
        plant.append(f"plant.sigma1={max(2 * math.sqrt(s0 * J) - s2, 0.0)!r}")
        sets, v_min = design(J, Fc, Fs, vs, s2, s0)
        d = Path(tempfile.mkdtemp())
        paths = []
        for name, (ss, duration) in sets.items():
            simulate(make_config(f"run.duration={duration}", *plant, *ss,
                                 reference=name)).to_hdf5(d / f"{name}.h5")
            paths.append(d / f"{name}.h5")
        r = identify(paths, options=Options(v_min=v_min))
        p = r.plant()
        good += all(k in p and abs(p[k] / true[k] - 1) <= t for k, t in RANDOM_TOL.items())
        outcomes.append({k: (p[k] / true[k] - 1 if k in p else None) for k in RANDOM_TOL})
        outcomes[-1]["caveats"] = sorted(k for k, e in r.estimates.items() if e.caveat)
        assert all(k in p or k in r.not_identified for k in RANDOM_TOL)
    return good, outcomes


RANDOM_TOL = {"J": 0.02, "Fc": 0.02, "sigma2": 0.02, "Fs": 0.03, "vs": 0.10, "sigma0": 0.10}


@pytest.fixture(scope="module")
def random_outcomes():
    return random_plant_outcomes()


@pytest.mark.slow
def test_random_plants(random_outcomes):
    good, outcomes = random_outcomes
    assert good >= 19, outcomes  # measured: 19 of 20
    for o in outcomes:  # these hold on every draw
        for k in ("J", "Fc", "sigma2", "sigma0"):
            assert o[k] is not None and abs(o[k]) <= RANDOM_TOL[k], (k, o)


@pytest.mark.slow
def test_random_plants_failures_are_reported(random_outcomes):
    """Every value outside its bound is reported: vs as not identified, Fs with a caveat."""
    _, outcomes = random_outcomes
    for o in outcomes:
        assert o["vs"] is None or abs(o["vs"]) <= RANDOM_TOL["vs"], o
        assert abs(o["Fs"]) <= RANDOM_TOL["Fs"] or "Fs" in o["caveats"], o
