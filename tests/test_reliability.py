"""Parallel batches, long logs, results that are not crashes (interruptions: test_interrupt.py)."""

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.log import read_log

FCLS = [sys.executable, "-m", "fcls_cli"]


@pytest.mark.slow
def test_make_j2_equals_serial(tmp_path):
    makefile = tmp_path / "Makefile"
    runs = {"a.h5": "--seed 1 --set sensors.tacho_noise=0.05",
            "b.h5": "--seed 2 --reference turnaround --compensator coulomb",
            "c.h5": "--seed 3 --compensator lfffc", "d.h5": "--seed 4 --preset spreeuwers1999"}
    exe = " ".join(FCLS)
    lines = ["all: " + " ".join(runs)]
    for name, opts in runs.items():
        lines += [f"{name}:", f"\t{exe} -q simulate --duration 6 {opts} -o $@"]
    makefile.write_text("\n".join(lines) + "\n")
    env = {**os.environ, "SOURCE_DATE_EPOCH": "1700000000"}
    for d, jobs in (("serial", "-j1"), ("parallel", "-j2")):
        (tmp_path / d).mkdir()
        subprocess.run(["make", "-s", jobs, "-f", str(makefile)], cwd=tmp_path / d, env=env,
                       check=True)
    for name in runs:
        assert (tmp_path / "serial" / name).read_bytes() == \
            (tmp_path / "parallel" / name).read_bytes(), name


def test_unstable_loop_and_divergence_are_results(tmp_path):
    # a PI gain far above the 1 kHz stability limit: the loop goes unstable, safeguard trips
    r = CliRunner().invoke(main, ["simulate", "--set", "controller.K=1", "--duration", "5",
                                  "-o", str(tmp_path / "u.h5")])
    assert r.exit_code == 0 and "run stopped" in r.output
    log = read_log(tmp_path / "u.h5")
    assert log.events and log.events[0]["reason"].startswith("safeguard")
    r = CliRunner().invoke(main, ["report", str(tmp_path / "u.h5"), "-o",
                                  str(tmp_path / "u.html")])
    assert r.exit_code == 0 and "stopped at t =" in (tmp_path / "u.html").read_text()


@pytest.mark.slow
def test_one_hour_log_memory(tmp_path):
    """info, compensate and report on a 3.6-million-sample log, each under 2 GB."""
    hour = tmp_path / "hour.h5"
    subprocess.run(FCLS + ["-q", "simulate", "--duration", "3600", "-o", str(hour)], check=True)
    peaks = {}
    for name, args in (("info", ["info", str(hour)]),
                       ("compensate", ["-q", "compensate", str(hour), "-o", str(tmp_path / "r")]),
                       ("report", ["-q", "report", str(tmp_path / "r"), "-o",
                                   str(tmp_path / "r.html")])):
        code = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
                "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); "
                "sys.exit(r.returncode)")
        out = subprocess.run([sys.executable, "-c", code, *FCLS, *args], capture_output=True,
                             text=True, check=True)
        peaks[name] = int(out.stdout.strip().splitlines()[-1]) / 1024.0  # MB
    summary = Path(os.environ.get("FCLS_RELIABILITY_JSON", tmp_path / "reliability.json"))
    data = json.loads(summary.read_text()) if summary.exists() else {}
    data["one_hour_peak_rss_mb"] = peaks
    summary.write_text(json.dumps(data, indent=1, sort_keys=True))
    assert all(mb < 2048 for mb in peaks.values()), peaks
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 < 2048
