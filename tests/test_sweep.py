"""`fcls sweep`: spec and points, plant draws, executors (local and a real Dask cluster),
resume after an interruption, failing points, the table and the report."""

import csv
import json
import math
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.errors import UsageError
from fcls_cli.log import read_log
from fcls_cli.sweep import plants as plantmod
from fcls_cli.sweep import store
from fcls_cli.sweep.run import run_sweep
from fcls_cli.sweep.spec import generate_points, load_spec, parse_range, point_seed

ROOT = Path(__file__).resolve().parents[1]
# 4 groups (Fc x Fs); one (Fc 0.0024 > Fs 0.0022) is not physical: its points fail
SPEC = """
seed = 7
compensators = ["coulomb", "lugre1"]
[base]
duration = 4.0
set = ["reference.omega=4"]
[grid]
"compensator.tanh_gain" = [10.0, 1000.0]
"compensator.margin" = [0.0, 4.0]
"plant.Fc" = [0.0015, 0.0024]
"plant.Fs" = [0.0022, 0.003]
"""
N_POINTS = 4 * (1 + 4 + 2)  # per group: PI-only, coulomb 2 x 2, lugre1 by margin only


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cli(*args):
    return [sys.executable, "-m", "fcls_cli", *args]


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "study.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def reference(spec_file, tmp_path_factory):
    """The uninterrupted study on 2 local workers: its table as text."""
    study = tmp_path_factory.mktemp("ref") / "study"
    out = run_sweep(load_spec(spec_file), study, workers=2, quiet=True, spec_path=spec_file)
    assert out.total == N_POINTS and out.ran == N_POINTS
    return study


def _table(study):
    return (Path(study) / "results.csv").read_text()


def _rows(study):
    return list(csv.DictReader(_table(study).splitlines()))


def test_spec_parsing_and_points(tmp_path, spec_file):
    spec = load_spec(spec_file)
    assert spec.swept_keys() == ["compensator.tanh_gain", "compensator.margin", "plant.Fc",
                                 "plant.Fs"]
    points, groups = generate_points(spec)
    assert len(points) == N_POINTS and len(groups) == 4
    for members in groups.values():
        base = points[members[0]]
        assert base.compensator == "none"
        # a point and its PI-only run share the group's seed (the same noise)
        assert {points[i].seed for i in members} == {point_seed(7, base.group)}
    lugre = [p for p in points if p.label == "lugre1"]
    assert all("compensator.tanh_gain" not in p.settings for p in lugre)  # not its key
    assert len({p.seed for p in points}) == 4
    again, _ = generate_points(load_spec(spec_file))
    assert [p.args for p in again] == [p.args for p in points]
    # command-line options overlay the file; ranges
    s2 = load_spec(spec_file, grid=["controller.K=0.1,0.2"], ranges=["plant.J=1e-6:1e-5:3:log"],
                   seed=3)
    assert s2.grid["controller.K"] == [0.1, 0.2] and s2.seed == 3
    vals, log = parse_range("plant.J", "1e-6:1e-5:3:log")
    assert log and np.allclose(vals, [1e-6, math.sqrt(1e-11), 1e-5])
    rnd = load_spec(None, ranges=["compensator.tanh_gain=1:1000:5:log"], random=6,
                    compensators=["coulomb"])
    pts, _ = generate_points(rnd)
    gains = [p.settings["compensator.tanh_gain"] for p in pts if p.label == "coulomb"]
    assert len(gains) == 6 and all(1 <= g <= 1000 for g in gains)
    for bad, msg in [(dict(grid=["plant.nope=1"]), "unknown key"),
                     (dict(grid=["compensator.nope=1"]), "no compensator has"),
                     (dict(ranges=["plant.J=1:2"]), "LO:HI:N"),
                     (dict(compensators=["none"]), "PI-only"),
                     (dict(plants=5), "needs --params"),
                     (dict(quantile=1.5), "quantile")]:
        with pytest.raises(UsageError, match=msg):
            load_spec(None, **bad)
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\n'plant.J' = [-1.0]\n")
    with pytest.raises(UsageError, match="plant.J"):
        run_sweep(load_spec(bad), tmp_path / "s", workers=1, quiet=True)
    assert not (tmp_path / "s").exists()  # refused before any work
    with pytest.raises(UsageError, match="tcp://HOST:PORT"):
        run_sweep(load_spec(spec_file), tmp_path / "s", scheduler="foo", quiet=True)
    assert not (tmp_path / "s").exists()


def test_plant_draws(tmp_path):
    params = tmp_path / "params.toml"
    params.write_text("[plant]\nJ = 7.9e-6\nFc = 2.0e-3\nFs = 2.1e-3\nvs = 0.01\n"
                      "sigma0 = 100.0\nsigma1 = 0.05\nsigma2 = 1e-4\nKm = 0.16\n"
                      "[uncertainty]\nJ = 1e-7\nFc = 1e-4\nFs = 1e-4\nKm = 0.0\n"
                      "[correlation]\n\"Fc,Fs\" = 0.9\n")
    a = plantmod.draw_plants(params, 400, seed=1)
    assert a == plantmod.draw_plants(params, 400, seed=1)
    assert set(a[0]) == {"J", "Fc", "Fs"}  # Km has no standard error: not drawn
    fc = np.array([d["Fc"] for d in a])
    fs = np.array([d["Fs"] for d in a])
    assert np.all(fs >= fc)  # truncated to physical plants (Fs >= Fc)
    assert np.corrcoef(fc, fs)[0, 1] > 0.6
    assert abs(np.std([d["J"] for d in a]) / 1e-7 - 1) < 0.15
    params.write_text(params.read_text().replace('"Fc,Fs" = 0.9', '"Fc,J" = 2.0'))
    with pytest.raises(UsageError, match="correlation"):
        plantmod.draw_plants(params, 3, seed=1)


def test_local_one_and_two_workers_identical_and_failures_recorded(tmp_path, spec_file,
                                                                    reference):
    one = tmp_path / "one"
    run_sweep(load_spec(spec_file), one, workers=1, quiet=True, spec_path=spec_file)
    assert _table(one) == _table(reference)
    h1, h2 = store.read_hdf5(one / "results.h5"), store.read_hdf5(reference / "results.h5")
    for c in h1:
        assert np.array_equal(h1[c], h2[c], equal_nan=h1[c].dtype.kind == "f"), c
    rows = _rows(reference)
    assert [int(r["point"]) for r in rows] == list(range(N_POINTS))
    bad = [r for r in rows if r["plant.Fc"] == "0.0024" and r["plant.Fs"] == "0.0022"]
    assert len(bad) == 7 and all("Fs = 0.0022 is below" in r["error"] for r in bad[:1])
    assert all("baseline" in r["error"] for r in bad[1:])
    good = [r for r in rows if not r["error"]]
    assert len(good) == N_POINTS - 7
    assert all(float(r["factor"]) > 0 for r in good)
    assert all(float(r["factor_lo"]) <= float(r["factor"]) <= float(r["factor_hi"])
               for r in good if r["compensator"] != "none")
    html = (reference / "report.html").read_text()
    assert "Robust choice" in html and "worst case" in html and html.count("<img") >= 4
    assert "Failed points" in html
    stored = json.loads((reference / "spec.json").read_text())
    assert stored["spec"]["seed"] == 7 and stored["points"] == N_POINTS


def test_row_remakes_its_point(tmp_path, reference):
    rows = _rows(reference)
    row = next(r for r in rows if r["label"] == "coulomb" and not r["error"])
    words = shlex.split(row["command"])
    assert words[:2] == ["fcls", "simulate"]
    out = tmp_path / "point.h5"
    words[-1] = str(out)
    res = CliRunner().invoke(main, ["-q", *words[1:]])
    assert res.exit_code == 0, res.output
    from fcls_cli.metrics import median_bump, run_metrics

    log = read_log(out)
    s = log.signals
    rm = run_metrics(s["t"], s["v_ref"], s["v_m"], a_ref=s["a_ref"],
                     duration=log.config["run"]["duration"])
    assert median_bump(rm) == float(row["median_bump"])


def test_resume_refuses_another_spec(tmp_path, spec_file, reference):
    res = CliRunner().invoke(main, ["sweep", "-q", "-o", str(reference), "--compensator",
                                    "coulomb", "--set", "run.duration=2"])
    assert res.exit_code == 2 and "another spec" in res.output


def _wait_lines(journal, n, proc, timeout=120):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if journal.exists() and journal.read_bytes().count(b"\n") >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended early: {proc.stderr.read()}")
        time.sleep(0.02)
    raise AssertionError("no progress")


def test_interrupted_and_resumed_sweep_gives_the_same_table(tmp_path, spec_file, reference):
    study = tmp_path / "study"
    proc = subprocess.Popen(_cli("sweep", str(spec_file), "-o", str(study), "--workers", "1"),
                            env=_env(), stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    journal = study / store.JOURNAL
    _wait_lines(journal, 6, proc)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0
    assert "sweep interrupted" in err and "run the same command again to resume" in err
    n_done = journal.read_bytes().count(b"\n")
    assert 6 <= n_done < N_POINTS
    assert not (study / "results.csv").exists()
    with open(journal, "ab") as fh:  # a line cut by a kill: dropped, its point run again
        fh.write(b'{"point": 999, "row": {"med')
    res = subprocess.run(_cli("sweep", str(spec_file), "-o", str(study), "--workers", "2"),
                         env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{N_POINTS - n_done} run, {n_done} already done" in res.stdout
    assert _table(study) == _table(reference)
    lines = journal.read_text().splitlines()
    assert len(lines) == N_POINTS  # never lost nor duplicated
    assert sorted(json.loads(x)["point"] for x in lines) == list(range(N_POINTS))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_dask_cluster_with_a_worker_killed_gives_the_local_table(tmp_path, spec_file,
                                                                  reference):
    pytest.importorskip("distributed")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(_env(), DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")
    procs = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", str(port), "--dashboard-address", ":0"], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        workers = [subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
             "--no-nanny", "--host", "127.0.0.1", "--dashboard-address", ":0",
             "--local-directory", str(tmp_path / f"w{i}")], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(2)]
        procs += workers
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        study = tmp_path / "dask"
        sweep = subprocess.Popen(_cli("sweep", str(spec_file), "-o", str(study), "--scheduler",
                                      address), env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        procs.append(sweep)
        _wait_lines(study / store.JOURNAL, 4, sweep, timeout=300)
        workers[0].kill()  # a worker lost mid-sweep
        assert (study / store.JOURNAL).read_bytes().count(b"\n") < N_POINTS
        out, err = sweep.communicate(timeout=600)
        assert sweep.returncode == 0, err
        assert "Dask on tcp://127.0.0.1" in out
        assert _table(study) == _table(reference)
        lines = (study / store.JOURNAL).read_text().splitlines()
        assert sorted(json.loads(x)["point"] for x in lines) == list(range(N_POINTS))
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=30)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_local_table(tmp_path, spec_file, reference):
    pytest.importorskip("distributed")
    study = tmp_path / "local2"
    run_sweep(load_spec(spec_file), study, scheduler="local:2", quiet=True, spec_path=spec_file)
    assert _table(study) == _table(reference)


def test_plants_study_and_robust_choice(tmp_path):
    params = tmp_path / "params.toml"
    params.write_text("[plant]\nJ = 7.8911e-6\nFc = 2.0388e-3\nFs = 2.56e-3\nvs = 0.01\n"
                      "sigma0 = 100.0\nsigma1 = 0.0281\nsigma2 = 1.4e-5\nKm = 0.16\n"
                      "[uncertainty]\nFc = 2e-4\nFs = 2e-4\nsigma0 = 10.0\n")
    spec = load_spec(None, plants=4, params=params, compensators=["lugre1", "coulomb"],
                     base_sets=["run.duration=4", "reference.omega=4"])
    out = run_sweep(spec, tmp_path / "mc", workers=2, quiet=True)
    assert out.total == 4 * 3 and out.failed == 0
    rows = _rows(tmp_path / "mc")
    assert len({r["plant.Fc"] for r in rows}) == 4
    lugre = [r for r in rows if r["label"] == "lugre1"]
    # a model-based compensator keeps the identified model, the plant is the draw
    assert all("--set compensator.Fc=0.0020388" in r["command"] for r in lugre)
    html = (tmp_path / "mc" / "report.html").read_text()
    assert "Distribution over the plant draws" in html and "4 plant draws" in html


def _chromium():
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path and shutil.which("chromedriver"):
            return path
    return None


@pytest.mark.skipif(_chromium() is None and not os.environ.get("FCLS_REQUIRE_BROWSER"),
                    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)")
def test_study_report_in_a_real_browser(reference, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run", "--disable-quic"):
        opts.add_argument(arg)
    opts.binary_location = _chromium()
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
    try:
        driver.set_window_size(900, 1000)
        driver.get((reference / "report.html").resolve().as_uri())
        driver.save_screenshot(str(tmp_path / "study.png"))
        widths = driver.execute_script(
            "return Array.from(document.images).map(i => i.complete ? i.naturalWidth : 0)")
        page = driver.execute_script("return document.documentElement.clientWidth")
        scroll = driver.execute_script("return document.documentElement.scrollWidth")
        chosen = driver.execute_script(
            "const c = document.querySelector('.choice'); return c ? c.innerText : ''")
        errors = [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    finally:
        driver.quit()
    assert not errors, errors
    assert len(widths) >= 4 and all(w > 0 for w in widths)  # 4 keys' figures, 2 heatmaps
    assert scroll <= page + 0.5
    assert chosen.startswith("Chosen: ")


def test_scenarios_and_the_robust_rule(tmp_path):
    spec_path = tmp_path / "sc.toml"
    spec_path.write_text(
        'compensators = ["coulomb"]\nquantile = 0.25\n[grid]\n"compensator.margin" = [0.0, 4.0]\n'
        '[[scenario]]\nname = "sim"\n[[scenario]]\nname = "rig"\nreference = "turnaround"\n'
        'set = ["sensors.tacho_noise=0.05"]\n')
    spec = load_spec(spec_path)
    points, groups = generate_points(spec)
    assert len(groups) == 2 and len(points) == 2 * 3
    rig = [p for p in points if p.scenario == "rig"]
    assert all(p.args["reference"] == "turnaround" and "sensors.tacho_noise=0.05"
               in p.args["sets"] for p in rig)
    from fcls_cli.sweep.report import robust_choice

    def row(label, margin, factor, flagged=False, error=""):
        return {"label": label, "compensator": "coulomb", "compensator.margin": margin,
                "factor": factor, "flagged": flagged, "error": error}

    rows = [row("a", 0.0, f) for f in (1.0, 5.0, 5.0, 5.0)] + \
        [row("a", 4.0, f) for f in (3.0, 3.0, 3.0, 3.0)] + \
        [row("b", 0.0, f, flagged=(f == 9.0)) for f in (9.0, 9.0, 9.0, 9.0)]
    rc = robust_choice(spec, rows)
    # 25 % quantile: a/0 -> 4.0, a/4 -> 3.0; b is flagged: not eligible
    assert rc["best"]["label"] == "a" and rc["best"]["settings"] == "compensator.margin = 0"
    assert rc["best"]["stat"] == pytest.approx(4.0)
    assert "25 % quantile" in rc["rule"] and "2 scenarios" in rc["rule"]
    assert [c["eligible"] for c in rc["table"]] == [True, True, False]
    spec.quantile = 0.0
    assert robust_choice(spec, rows)["best"]["settings"] == "compensator.margin = 4"


def test_a_point_against_a_flagged_baseline_is_flagged():
    """A factor that divides by a PI-only run the health checks flagged is not a result:
    the point is flagged too, its health naming the baseline (issue #12: the sweep report
    had such factors unmarked)."""
    from fcls_cli.loop import simulate
    from fcls_cli.sweep.worker import reduce_run
    from tests.conftest import make_config

    cfg = make_config("run.duration=4", compensator="coulomb")
    result = simulate(cfg)
    base = {"median_bump": 1e-3, "bumps": [1e-3] * 5}
    row, _ = reduce_run(cfg, result, dict(base, flagged=False, health=""))
    assert not row["flagged"] and "baseline" not in row["health"], row
    row, _ = reduce_run(cfg, result, dict(base, flagged=True, health="saturated 40 %"))
    assert row["flagged"] and row["health"].startswith(
        "baseline (PI-only run) flagged: saturated 40 %"), row
    assert row["factor"] is not None  # the number is kept, marked
