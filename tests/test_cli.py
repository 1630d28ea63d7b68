"""The command line through click's CliRunner (signals: test_interrupt.py)."""

import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from fcls_cli import __version__
from fcls_cli.cli import main
from fcls_cli.log import read_log


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_version_and_help():
    r = run("--version")
    assert r.exit_code == 0 and __version__ in r.output
    for cmd in ("simulate", "info", "keys"):
        r = run(cmd, "-h")
        assert r.exit_code == 0 and "Usage:" in r.output
    assert "Example" in run("simulate", "--help").output


def test_simulate_writes_a_valid_log(tmp_path):
    out = tmp_path / "run.h5"
    r = run("simulate", "--duration", "4", "--title", "hello", "-o", str(out))
    assert r.exit_code == 0, r.output
    assert "median reversal bump" in r.output
    log = read_log(out)
    assert log.attrs["title"] == "hello" and log.n == 4000
    assert log.config["run"]["duration"] == 4.0
    r = run("info", str(out))
    assert r.exit_code == 0 and "v_m" in r.output and "rad/s" in r.output


def test_quiet_prints_nothing(tmp_path):
    r = run("-q", "simulate", "--duration", "1", "-o", str(tmp_path / "q.h5"))
    assert r.exit_code == 0 and r.output == ""
    r = run("simulate", "-q", "--duration", "1", "-o", str(tmp_path / "q2.h5"))
    assert r.exit_code == 0 and r.output == ""


def test_config_and_params_files(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[run]\nduration = 1.5\n[reference]\nname = "triangle"\naccel = 40.0\n')
    params = tmp_path / "p.toml"
    params.write_text("[plant]\nJ = 1e-5\nFc = 2e-3\nFs = 2.5e-3\nvs = 0.01\nsigma0 = 100.0\n"
                      "sigma1 = 0.06\nsigma2 = 9e-5\nKm = 0.16\n")
    out = tmp_path / "o.h5"
    r = run("simulate", "--config", str(cfg), "--params", str(params), "--seed", "3",
            "-o", str(out))
    assert r.exit_code == 0, r.output
    c = read_log(out).config
    assert c["reference"] == {"name": "triangle", "v_max": 20.0, "accel": 40.0}
    assert c["plant"]["J"] == 1e-5 and c["seed"] == 3 and c["run"]["duration"] == 1.5


@pytest.mark.parametrize("args, message", [
    (["--preset", "nope"], "unknown preset 'nope'"),
    (["--reference", "nope"], "unknown reference 'nope'"),
    (["--compensator", "nope"], "unknown compensator 'nope'"),
    (["--set", "plant.Jx=1"], "valid keys of [plant]: Fc"),
    (["--set", "reference.margin=3"], "valid keys of [reference]: amplitude, omega"),
    (["--set", "plant.J=0"], "plant.J: must be > 0"),
    (["--set", "plant.J=-1"], "plant.J: must be > 0"),
    (["--set", "plant.Fs=1e-3"], "need Fs >= Fc"),
    (["--set", "plant.sigma1=-1"], "plant.sigma1: must be >= 0"),
    (["--duration", "0"], "run.duration: must be > 0"),
    (["--set", "nonsense"], "expected SECTION.KEY=VALUE"),
    (["--set", "plant.J=abc"], "is not a valid float"),
])
def test_bad_input_is_a_one_line_usage_error(tmp_path, args, message):
    out = tmp_path / "x.h5"
    r = CliRunner().invoke(main, ["simulate", *args, "-o", str(out)])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert r.output.count("\n") == 1 and "Traceback" not in r.output
    assert not out.exists()


def test_params_file_errors(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text("[plant]\nJ = 1e-5\n")
    r = CliRunner().invoke(main, ["simulate", "--params", str(p), "-o", str(tmp_path / "o.h5")])
    assert r.exit_code == 2 and str(p) in r.output and "missing Fc" in r.output
    p.write_text("[plant]\nJ = -1e-5\nFc = 2e-3\nFs = 2.5e-3\nvs = 0.01\nsigma0 = 100.0\n"
                 "sigma1 = 0.06\nsigma2 = 9e-5\nKm = 0.16\n")
    r = CliRunner().invoke(main, ["simulate", "--params", str(p), "-o", str(tmp_path / "o.h5")])
    assert r.exit_code == 2 and "plant.J: must be > 0" in r.output


def test_outputs_are_protected(tmp_path):
    out = tmp_path / "a.h5"
    assert run("simulate", "--duration", "1", "-o", str(out)).exit_code == 0
    before = out.read_bytes()
    r = CliRunner().invoke(main, ["simulate", "--duration", "1", "-o", str(out)])
    assert r.exit_code == 2 and "--force" in r.output and out.read_bytes() == before
    r = CliRunner().invoke(main, ["simulate", "-o", str(tmp_path / "missing" / "a.h5")])
    assert r.exit_code == 2 and "does not exist" in r.output
    assert run("simulate", "--duration", "1", "--force", "-o", str(out)).exit_code == 0


def test_info_on_bad_files(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 50)
    r = CliRunner().invoke(main, ["info", str(bad)])
    assert r.exit_code == 1 and str(bad) in r.output and r.output.count("\n") == 1
    r = CliRunner().invoke(main, ["info", str(tmp_path / "none.h5")])
    assert r.exit_code == 1 and "no such file" in r.output


def test_python_dash_m(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fcls_cli", "--version"], capture_output=True,
                       text=True, env={**os.environ})
    assert r.returncode == 0 and __version__ in r.stdout
