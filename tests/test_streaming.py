"""Long simulations stream to their log in chunks: memory flat in run length."""

import errno
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli import log as logmod
from fcls_cli import outputs, validate
from fcls_cli.cli import main
from fcls_cli.loop import simulate, simulate_stream, stream_layout
from tests.conftest import make_config
from tests.test_hostile import _inject, stray

FCLS = [sys.executable, "-m", "fcls_cli"]


@pytest.mark.parametrize("reference, sets", [
    ("sine", ["sensors.tacho_noise=0.05"]),
    ("turnaround", ["controller.comp_rate=3", "sensors.velocity_delay=2"]),
    ("triangle", ["sensors.encoder_resolution=1e-4"]),
    ("cosine_position", []),
])
def test_streamed_equals_in_memory(tmp_path, reference, sets):
    cfg = make_config("run.duration=4", *sets, reference=reference, compensator="lugre1")
    whole = simulate(cfg)
    attrs, units, trace_units = stream_layout(cfg)
    out = tmp_path / "s.h5"

    def write(fh):
        with logmod.LogStream(fh, out, attrs, units, trace_units) as sink:
            simulate_stream(cfg, sink, chunk=777)

    with outputs.Transaction(False) as tx:
        tx.stage(out, write)
        tx.commit()
    got = logmod.read_log(out)
    assert got.n == whole.n and sorted(got.traces) == sorted(whole.traces)
    for name, data in whole.signals.items():
        scale = max(float(np.max(np.abs(data))), 1e-12)
        assert np.max(np.abs(got.signals[name] - data)) <= 1e-9 * scale, name
    assert got.config == whole.config and got.events == whole.events


def test_streamed_run_through_the_cli(tmp_path, monkeypatch):
    monkeypatch.setattr(validate, "STREAM_SAMPLES", 1000)
    out = tmp_path / "long.h5"
    r = CliRunner().invoke(main, ["simulate", "--duration", "3", "--reference", "turnaround",
                                  "-o", str(out)])
    assert r.exit_code == 0, r.output
    log = logmod.read_log(out)
    assert log.n == 3000 and log.attrs["source"] == "simulation" and not log.analysis
    r = CliRunner().invoke(main, ["report", str(out), "-o", str(tmp_path / "r.html")])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("budget", [0, 20000, 200000])
def test_streamed_run_on_a_full_disk(tmp_path, monkeypatch, budget):
    monkeypatch.setattr(validate, "STREAM_SAMPLES", 1000)
    _inject(monkeypatch, budget, errno.ENOSPC)
    out = tmp_path / "long.h5"
    r = CliRunner().invoke(main, ["simulate", "--duration", "30", "-o", str(out)])
    assert r.exit_code == 1 and r.stderr.count("\n") == 1, r.output
    assert "No space left on device" in r.stderr and "Traceback" not in r.output
    assert not out.exists() and stray(tmp_path) == []


@pytest.mark.slow
def test_ten_hour_simulation_memory(tmp_path):
    """A 10-hour run (36 million samples) streams: peak memory under 1 GB."""
    code = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); "
            "sys.exit(r.returncode)")
    out = subprocess.run([sys.executable, "-c", code, *FCLS, "-q", "simulate", "--duration",
                          "36000", "-o", str(tmp_path / "ten.h5")], capture_output=True,
                         text=True, check=True)
    peak_mb = int(out.stdout.strip().splitlines()[-1]) / 1024.0
    summary = Path(os.environ.get("FCLS_RELIABILITY_JSON", tmp_path / "reliability.json"))
    data = json.loads(summary.read_text()) if summary.exists() else {}
    data["ten_hour_simulate_peak_rss_mb"] = peak_mb
    summary.write_text(json.dumps(data, indent=1, sort_keys=True))
    assert peak_mb < 1024, peak_mb
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 < 1024
    assert logmod.read_log(tmp_path / "ten.h5", signals=["t"]).n == 36_000_000
