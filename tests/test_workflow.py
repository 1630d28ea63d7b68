"""The lab workflow end to end: `make demo` on sample_data/, and every README command.

- ``test_make_demo`` (slow, ~2 min): the Makefile's own ``demo`` target (identify
  sample_data/ident_*.h5 -> compensate sample_data/rig_turnaround.h5 --params -> report)
  into a temporary OUT. The identified values are checked against the sample plant's
  truth (``fcls_cli.sampledata.LAB``) at the README's measured accuracy (its "sample data"
  row) within ``ACCURACY_MARGIN`` percentage points; the report's factors against the
  README's "What `make demo` finds" table within ``FACTOR_MARGIN``.
- ``test_readme_commands_parse`` (fast): every ``fcls ...`` line of the README's ```sh
  blocks is a known subcommand whose options click accepts; every other line is in
  ``NOT_RUN`` with the reason.
- ``test_readme_commands_run`` (slow, ~4 min): the same lines run in order, through
  bash (globs and quotes as a user's shell has them) with ``fcls`` on PATH, in one
  temporary directory: the files they need come from earlier README lines or from
  ``lab_exports`` (CSV exports of simulated runs standing in for the lab's); each must
  exit 0.
"""

import json
import os
import re
import shlex
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.config import ConfigBuilder
from fcls_cli.loop import simulate
from fcls_cli.sampledata import LAB
from tests.conftest import make_config

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")

# The demo is seeded, so on one machine it gives the same numbers every time; the margins
# cover another platform's floating point (another numba/LLVM, BLAS) moving a value by a
# few digits in its last places (and an early-stopping period by one).
ACCURACY_MARGIN = {"J": 0.1, "Fc": 0.1, "sigma2": 0.1, "Fs": 0.1, "sigma0": 0.1,
                   "vs": 1.0}  # percentage points; vs: its standard error is 18 %
FACTOR_MARGIN = 0.03  # relative

# Lines of the README's ```sh blocks that are not `fcls ...` commands, and why they are
# not run here.
NOT_RUN = {
    "make demo": "test_make_demo runs it",
    "make test": "this suite is what it runs",
    "make thesis": "tests/test_readme_numbers.py runs it and checks its tables",
    "make study": "its two studies take about 3 minutes; tests/test_sweep.py runs sweeps of "
                  "the same kinds (grid, plant draws, report in a browser)",
    "python -m fcls_cli.sweep.bench": "a benchmark (points per minute), not a check",
}
# `fcls ...` lines that are parsed (test_readme_commands_parse) but not run here: the
# studies (a 200-plant Monte Carlo, a remote Dask scheduler at HOST) are what
# tests/test_sweep.py runs, on small specs and a real local scheduler.
SKIP_SUBCOMMANDS = {"sweep"}
SKIP = {}


def sh_commands(text=README):
    """The lines of the README's ```sh blocks (continuations joined), as written."""
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            if shlex.split(line, comments=True):
                commands.append(re.sub(r"\s+", " ", line.strip()))
    return commands


def words(command):
    """The command's words, comments off (globs unexpanded)."""
    return shlex.split(command, comments=True)


def key(command):
    return " ".join(words(command))


def percent(text):
    return float(text.replace("−", "-").replace("+", "").rstrip(" %"))


def readme_accuracy_row():
    """The README's measured accuracy on the sample data, % per parameter."""
    header = next(line for line in README.splitlines()
                  if line.startswith("| case | J | Fc | sigma2 |"))
    row = next(line for line in README.splitlines() if line.startswith('| sample data "lab"'))
    names = [c.strip() for c in header.strip("|").split("|")][1:]
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    return {n: percent(c) for n, c in zip(names, cells, strict=True)}


def readme_demo_factors():
    """The README's "What `make demo` finds" table: label -> (factor or "flagged", true)."""
    part = README.split("What `make demo` finds", 1)[1].split("\n\n", 2)[1]
    rows = {}
    for line in part.splitlines()[2:]:
        label, factor, true = (c.strip().strip("`") for c in line.strip("|").split("|"))
        rows[label] = (factor.split()[0], true)
    return rows


def fcls_env(bin_dir):
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path,
            "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}


def fcls_on_path(directory):
    """A ``fcls`` script (what the entry point does) running this checkout's package."""
    script = Path(directory) / "fcls"
    script.write_text(f"#!{sys.executable}\nimport sys\nfrom fcls_cli.launch import entry\n"
                      "sys.exit(entry())\n")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return Path(directory)


@pytest.mark.slow
def test_make_demo(tmp_path):
    bin_dir = fcls_on_path(tmp_path)
    out = tmp_path / "out"
    r = subprocess.run(["make", "-s", "demo", f"OUT={out}", f"FCLS={bin_dir / 'fcls'}",
                        "STAMP="], cwd=ROOT, capture_output=True, text=True,
                       env=fcls_env(bin_dir))
    assert r.returncode == 0, r.stderr
    demo = out / "demo"
    assert f"identification: {demo / 'identify.html'}" in r.stdout
    assert f"report: {demo / 'report.html'}" in r.stdout
    # identified values against the sample plant's truth, at the README's accuracy
    plant = tomllib.loads((demo / "params.toml").read_text())["plant"]
    for name, documented in readme_accuracy_row().items():
        err = 100 * (plant[name] / LAB[name] - 1)
        assert abs(err - documented) <= ACCURACY_MARGIN[name], (name, err, documented)
    assert plant["Km"] == 0.16
    # the report's factors against the README's
    runs = {r["label"]: r for s in json.loads((demo / "metrics.json").read_text())["scenarios"]
            for r in s["runs"]}
    documented = readme_demo_factors()
    assert set(runs) == set(documented)
    for label, (factor, true) in documented.items():
        run = runs[label]
        if factor == "flagged":
            assert run["flagged"], label
            continue
        assert not run["flagged"] and not run["stopped"], (label, run["flagged"])
        assert run["factor"] == pytest.approx(float(factor), rel=FACTOR_MARGIN), label
        assert run["factor_true"] == pytest.approx(float(true), rel=FACTOR_MARGIN), label


def test_readme_parsers():
    """The README tables the slow tests read are there and parse."""
    assert set(readme_accuracy_row()) == {"J", "Fc", "sigma2", "Fs", "vs", "sigma0"}
    factors = readme_demo_factors()
    assert "none" in factors and all(f == "flagged" or float(f) > 0
                                     for f, _ in factors.values())


def test_readme_commands_parse(tmp_path, monkeypatch):
    """Every README command is a known subcommand with options click accepts (no run)."""
    monkeypatch.chdir(tmp_path)
    commands = sh_commands()
    assert len(commands) >= 25
    others = {key(c) for c in commands if words(c)[0] not in ("fcls", "eval")}
    assert others <= set(NOT_RUN), others - set(NOT_RUN)
    for c in commands:
        w = words(c)
        if w[0] != "fcls":
            continue
        assert w[1] in main.commands, c
        # with main's settings: a context without them (help names "--help" only) makes
        # click cache each command's help option without "-h", for every later test
        ctx = click.Context(main, info_name="fcls", **main.context_settings)
        main.commands[w[1]].make_context(w[1], w[2:], parent=ctx)  # raises on a bad option


MAPPING = """[import]
rate_hz = 1000.0
[columns]
t = "time"
x_m = "position"
v_m = "tacho"
u = "current"
[calibration.x_m]
gain = 1e-7
[plant]
Km = 0.16
[sensors]
encoder_resolution = 1e-7
tacho_noise = 0.002
"""
IDENT = ("sensors.encoder_resolution=1e-7", "sensors.tacho_noise=0.002")


def ident_run(reference, duration, seed=1):
    """A simulated identification experiment with the sample data's sensors."""
    b = ConfigBuilder()
    for a in (f"run.duration={duration}", *IDENT):
        b.set(a)
    b.reference(reference)
    b.seed(seed)
    return simulate(b.build())


def csv_export(path, log, x_gain=1e-7):
    s = log.signals
    np.savetxt(path, np.column_stack([s["t"], s["x_m"] / x_gain, s["v_m"], s["u"]]),
               delimiter=",", header="time,position,tacho,current", comments="",
               fmt="%.10g")


def rig_mapping_export(path, log):
    """A CSV in the raw units of sample_data/rig_mapping.toml (SI = gain (raw - offset))."""
    s = log.signals
    raw_x = s["x_m"] / 0.000757545 + 22610.0
    raw_v = s["v_m"] / -4.226288 - 0.0022
    np.savetxt(path, np.column_stack([s["t"], raw_x, raw_v, s["u"], np.zeros_like(s["t"])]),
               delimiter=",", header="time,position,tacho,current,force", comments="",
               fmt="%.12g")


@pytest.fixture
def lab_exports(tmp_path):
    """The lab's files the README's examples name, made from simulated runs."""
    work = tmp_path / "work"
    (work / "sample_data").mkdir(parents=True)
    (work / "sample_data" / "rig_mapping.toml").write_bytes(
        (ROOT / "sample_data" / "rig_mapping.toml").read_bytes())
    (work / "rig.toml").write_text(MAPPING)
    rig_mapping_export(work / "rig.csv",
                       simulate(make_config("run.duration=12", reference="torque_ramps")))
    for i in (1, 2, 3):
        csv_export(work / f"gross_{i}.csv", ident_run("exp_torque", 8, seed=i))
        csv_export(work / f"ramps_{i}.csv", ident_run("torque_ramps", 12, seed=i))
    for name, ref, duration in (("slow.h5", "cosine_position", 25), ("a.h5", "exp_torque", 20),
                                ("b.h5", "presliding", 10)):
        ident_run(ref, duration).to_hdf5(work / name)
    return work


@pytest.mark.slow
def test_readme_commands_run(lab_exports, tmp_path):
    work = lab_exports
    bin_dir = fcls_on_path(tmp_path)
    ran = []
    skipped = [c for c in sh_commands() if key(c) in SKIP
               or (words(c)[0] == "fcls" and words(c)[1] in SKIP_SUBCOMMANDS)]
    for c in sh_commands():
        if key(c) in NOT_RUN or c in skipped:
            continue
        r = subprocess.run(["bash", "-c", f"set -eo pipefail; {c}"], cwd=work,
                           capture_output=True, text=True, env=fcls_env(bin_dir))
        assert r.returncode == 0, f"README command failed ({r.returncode}): {c}\n{r.stderr}"
        ran.append(c)
    assert len(ran) == len([c for c in sh_commands() if key(c) not in NOT_RUN]) - len(skipped)
    assert all(words(c)[1] == "sweep" for c in skipped)  # nothing else is left out
    for name in ("run.h5", "rig.h5", "params.toml", "identify.html", "gross.h5",
                 "report.html", "metrics.json", "metrics.csv"):
        assert (work / name).exists(), name
    assert len(list((work / "ramps").glob("*.h5"))) == 3
    r = CliRunner().invoke(main, ["info", str(work / "gross.h5")])
    assert r.exit_code == 0 and "3" in r.output


def test_identify_assume_compensate_params_report(tmp_path):
    """The chain on short logs (fast): identify with --assume, compensate --params, report.

    One 5-s exp_torque log gives J, Fc, sigma2 (measured: +0.006 %, +0.009 %, -0.020 % of
    fcls2001's; bounds: those plus 0.03 percentage points); Fs, vs, sigma0 are assumed.
    """
    truth = make_config()["plant"]
    simulate(make_config("run.duration=5", reference="exp_torque")).to_hdf5(tmp_path / "e.h5")
    simulate(make_config("run.duration=8", reference="turnaround")).to_hdf5(tmp_path / "t.h5")
    assumed = {"Fs": 0.00256, "vs": 0.0095633, "sigma0": 100.0}
    cli_ok("identify", tmp_path / "e.h5", "-o", tmp_path / "p.toml",
           *[a for k, v in assumed.items() for a in ("--assume", f"{k}={v}")])
    params = tomllib.loads((tmp_path / "p.toml").read_text())
    plant = params["plant"]
    for name, measured in (("J", 0.006), ("Fc", 0.009), ("sigma2", -0.020)):
        err = 100 * (plant[name] / truth[name] - 1)
        assert abs(err - measured) <= 0.03, (name, err)
    assert params["assumed"] == assumed and all(plant[k] == v for k, v in assumed.items())
    # sigma1 by the damping rule, zeta = 1: 2 sqrt(sigma0 J) - sigma2
    assert plant["sigma1"] == pytest.approx(2 * (100.0 * plant["J"]) ** 0.5 - plant["sigma2"],
                                            rel=1e-12)
    cli_ok("compensate", tmp_path / "t.h5", "--params", tmp_path / "p.toml", "--compensator",
           "coulomb", "-o", tmp_path / "rep")
    from fcls_cli.log import read_log

    replay = read_log(tmp_path / "rep" / "coulomb.h5")
    assert all(replay.config["plant"][k] == v for k, v in plant.items() if k != "Km")
    cli_ok("report", tmp_path / "rep", "-o", tmp_path / "r.html", "--json", tmp_path / "m.json")
    runs = {r["label"]: r for s in json.loads((tmp_path / "m.json").read_text())["scenarios"]
            for r in s["runs"]}
    assert set(runs) == {"none", "coulomb"}
    assert runs["coulomb"]["factor"] == pytest.approx(1.59, rel=FACTOR_MARGIN)  # measured 1.59


def cli_ok(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r
