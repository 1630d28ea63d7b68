"""Hostile use (issue: Reliability II): paths, values, options, the disk, sizes.

Every case must end cleanly: exit 0 with a correct output, or exit 1/2 with exactly
one line on stderr; never a traceback or an internal error; nothing left under an
output name (nor a temporary file) on error; every input's SHA-256 unchanged; a
device node still a device node. The cases are counted per class in
``FCLS_RELIABILITY_JSON`` (key ``hostile``), as the fuzz suite counts its own.
"""

import errno
import hashlib
import json
import multiprocessing
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli import outputs
from fcls_cli.cli import main
from fcls_cli.errors import FclsError
from fcls_cli.log import read_log
from fcls_cli.loop import simulate
from tests.conftest import make_config

FCLS = [sys.executable, "-m", "fcls_cli"]
TALLY = {}
ROOT = os.geteuid() == 0


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def stray(directory):
    """Temporary files the tool would have left."""
    return [p for p in Path(directory).rglob(".*") if p.is_file() and outputs.TMP_RE.match(
        p.name)]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A small simulation log and a small rig CSV, written once."""
    d = tmp_path_factory.mktemp("hostile_base")
    log = d / "a.h5"
    simulate(make_config("run.duration=3")).to_hdf5(log)
    t = np.arange(2000) / 1000.0
    rows = np.column_stack([t, np.sin(t), np.cos(t), 0.1 * np.sin(2 * t)])
    csv = d / "a.csv"
    csv.write_text("\n".join(",".join(f"{x:.6g}" for x in r) for r in rows) + "\n")
    return {"log": log.read_bytes(), "csv": csv.read_text()}


@pytest.fixture
def work(tmp_path, base, monkeypatch):
    """A directory holding a.h5, a.csv and replay/none.h5; the cwd of the case."""
    (tmp_path / "a.h5").write_bytes(base["log"])
    (tmp_path / "a.csv").write_text(base["csv"])
    (tmp_path / "replay").mkdir()
    (tmp_path / "replay" / "none.h5").write_bytes(base["log"])
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run_case(kind, work, args, inputs=(), outs=(), codes=(0, 1, 2), expect=None, env=None,
             keep=()):
    """Run ``fcls ARGS`` in-process and check the promise; count the case under ``kind``."""
    inputs = [work / p for p in inputs]
    before = {p: sha(p) for p in inputs}
    present = {o for o in outs if os.path.lexists(work / o)}
    existing = {work / o: sha(work / o) for o in present
                if (work / o).is_file() and not (work / o).is_symlink()}
    r = CliRunner(env=env).invoke(main, [str(a) for a in args])
    err, out = r.stderr, r.output
    tally = TALLY.setdefault(kind, {"cases": 0, "clean": 0, "errors": 0, "ok": 0})
    tally["cases"] += 1
    assert "Traceback" not in out and "internal error" not in out, out
    assert r.exit_code in codes, (r.exit_code, out)
    if r.exit_code:
        assert err.count("\n") == 1 and err.startswith("fcls: error: "), err
        assert len(err) < 700, err
        for o in outs:
            p = work / o
            if p in existing:
                assert p.is_file() and sha(p) == existing[p], f"{o} changed on error"
            elif o not in present:
                assert not os.path.lexists(p), f"{o} written on error"
    if expect is not None:
        assert expect in err, (expect, err)
    assert [p for p in stray(work) if p not in keep] == [], stray(work)
    for p, h in before.items():
        assert sha(p) == h, f"input {p.name} changed"
    tally["clean"] += 1
    tally["errors" if r.exit_code else "ok"] += 1
    return r


# -- outputs that are inputs ------------------------------------------------------------

OUTPUT_IS_INPUT = [
    (["report", "a.h5", "-o", "a.h5", "--force"], "also an input"),
    (["report", "a.h5", "-o", "r.html", "--json", "a.h5", "--force"], "also an input"),
    (["report", "replay", "-o", "r.html", "--csv", "replay/none.h5", "--force"],
     "also an input"),
    (["identify", "a.h5", "-o", "a.h5", "--force"], "also an input"),
    (["identify", "a.h5", "-o", "p.toml", "--report", "./a.h5", "--force"], "also an input"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", "a.csv", "--force"],
     "also an input"),
    (["compensate", "replay/none.h5", "-o", "replay", "--force", "--compensator", "coulomb"],
     "also an input"),
    (["simulate", "--reference", "log", "--set", "reference.file=a.h5", "-o", "a.h5",
      "--force"], "also an input"),
    (["simulate", "--reference", "log", "--set", "reference.file=a.h5", "-o",
      "../{dir}/a.h5", "--force"], "also an input"),
]


@pytest.mark.parametrize("args, expect", OUTPUT_IS_INPUT)
def test_output_is_an_input(work, args, expect):
    args = [a.replace("{dir}", work.name) for a in args]
    run_case("output_is_input", work, args, ["a.h5", "a.csv", "replay/none.h5"], (),
             (2,), expect)


def test_output_linked_to_an_input(work):
    os.link(work / "a.h5", work / "hard.h5")
    os.symlink("a.h5", work / "soft.h5")
    for out in ("hard.h5", "soft.h5"):
        run_case("output_is_input", work, ["report", "a.h5", "-o", out, "--force"],
                 ["a.h5"], (), (2,), "also an input")
    (work / "c.toml").write_text("[run]\nduration = 1\n")
    (work / "p.toml").write_text("[plant]\nJ = 7.9e-6\n")
    run_case("output_is_input", work, ["simulate", "--config", "c.toml", "-o", "c.toml",
                                       "--force"], ["c.toml"], (), (2,), "also an input")
    run_case("output_is_input", work, ["compensate", "a.h5", "--weights", "replay/none.h5",
                                       "-o", "replay", "--force", "--train-periods", "0",
                                       "--compensator", "lfffc"], ["replay/none.h5"], (),
             (2,), "also an input")


# -- two outputs on one path ---------------------------------------------------------------

@pytest.mark.parametrize("args", [
    ["identify", "a.h5", "-o", "p.toml", "--report", "p.toml"],
    ["report", "a.h5", "-o", "r.html", "--json", "r.html"],
    ["report", "a.h5", "-o", "r.html", "--json", "m", "--csv", "m"],
    ["report", "a.h5", "-o", "r.html", "--json", "./r.html", "--force"],
])
def test_two_outputs_on_one_path(work, args):
    run_case("two_outputs_one_path", work, args, ["a.h5"], ["p.toml", "r.html", "m"], (2,),
             "two outputs")


# -- special files and odd names -----------------------------------------------------------

@pytest.mark.parametrize("args", [
    ["simulate", "--duration", "1", "-o", "/dev/null", "--force"],
    ["report", "a.h5", "-o", "/dev/null", "--force"],
    ["report", "a.h5", "-o", "r.html", "--json", "/dev/null", "--force"],
    ["identify", "a.h5", "-o", "/dev/null", "--force"],
    ["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", "/dev/null", "--force"],
])
def test_device_node_stays_a_device(work, args):
    run_case("special_file", work, args, ["a.h5", "a.csv"], (), (2,), "not a regular file")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_fifo_directory_and_symlinks(work):
    os.mkfifo(work / "fifo")
    run_case("special_file", work, ["simulate", "--duration", "1", "-o", "fifo", "--force"],
             (), (), (2,), "named pipe")
    assert stat.S_ISFIFO(os.lstat(work / "fifo").st_mode)
    (work / "d").mkdir()
    run_case("special_file", work, ["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o",
                                    "replay/none.h5/", "--force"], ["a.csv"], (), (2,))
    os.symlink("nowhere/x.h5", work / "dangling.h5")
    run_case("special_file", work, ["simulate", "--duration", "1", "-o", "dangling.h5"], (),
             ("dangling.h5",), (2,), "exists")
    assert os.path.islink(work / "dangling.h5")
    run_case("special_file", work, ["simulate", "--duration", "1", "-o", "newdir/"], (),
             ("newdir",), (2,), "names a directory")
    assert not os.path.lexists(work / "newdir")
    (work / "real").mkdir()
    (work / "real" / "old.h5").write_bytes(b"old")
    os.symlink("real/old.h5", work / "link.h5")
    run_case("special_file", work, ["simulate", "--duration", "1", "-o", "link.h5", "--force"],
             (), (), (0,))
    assert os.path.islink(work / "link.h5") and read_log(work / "real" / "old.h5").n == 1000
    os.symlink("/dev/null", work / "devlink.h5")
    run_case("special_file", work, ["simulate", "--duration", "1", "-o", "devlink.h5",
                                    "--force"], (), (), (2,), "character device")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


@pytest.mark.parametrize("length", [200, 245, 250, 255, 300])
def test_long_output_names(work, length):
    name = "x" * (length - 3) + ".h5"
    r = run_case("long_name", work, ["simulate", "--duration", "1", "-o", name], (), (name,),
                 (0, 2))
    if r.exit_code == 0:
        assert read_log(work / name).n == 1000


def test_non_utf8_names(work):
    src = os.fsdecode(b"b\xff.csv")
    out = os.fsdecode(b"o\xff.h5")
    (work / src).write_text((work / "a.csv").read_text())
    run_case("odd_name", work, ["import", src, "--columns", "t,x_m,v_m,u", "-o", out],
             [src], (), (0,))
    run_case("odd_name", work, ["info", out], [out], (), (0,))


# -- the disk: full, I/O errors, read-only, unwritable -------------------------------------

class FaultyFile:
    """A file object whose writes fail with ``err`` after ``budget`` bytes."""

    def __init__(self, fh, budget, err):
        self._fh, self._budget, self._err = fh, budget, err

    def write(self, data):
        n = len(memoryview(data).cast("B"))
        self._budget -= n
        if self._budget < 0:
            raise OSError(self._err, os.strerror(self._err))
        return self._fh.write(data)

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


def _inject(monkeypatch, budget, err):
    real = os.fdopen

    def fdopen(fd, *args, **kwargs):
        return FaultyFile(real(fd, *args, **kwargs), budget, err)

    monkeypatch.setattr(outputs.os, "fdopen", fdopen)


DISK_CASES = [
    ["simulate", "--duration", "2", "-o", "new.h5"],
    ["simulate", "--duration", "2", "-o", "a.h5", "--force"],
    ["compensate", "a.h5", "-o", "rep", "--compensator", "coulomb"],
    ["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", "imp.h5"],
    ["report", "a.h5", "-o", "r.html", "--json", "m.json"],
]


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EIO])
@pytest.mark.parametrize("budget", [0, 3000, 40000])
@pytest.mark.parametrize("args", DISK_CASES, ids=[a[0] + str(i) for i, a in
                                                  enumerate(DISK_CASES)])
def test_disk_full_or_io_error(work, monkeypatch, args, budget, err):
    _inject(monkeypatch, budget, err)
    outs = ["new.h5", "a.h5", "rep/none.h5", "rep/coulomb.h5", "imp.h5", "r.html", "m.json"]
    r = run_case("disk_full_io_error", work, args, ["a.csv", "replay/none.h5"], outs, (0, 1))
    if r.exit_code:
        assert os.strerror(err) in r.stderr
    assert not (work / "rep").exists() or r.exit_code == 0


def test_disk_full_in_identify(work, monkeypatch):
    _inject(monkeypatch, 100, errno.ENOSPC)
    r = run_case("disk_full_io_error", work, ["identify", "a.h5", "-o", "p.toml", "--report",
                                              "p.html"], ["a.h5"], ["p.toml", "p.html"], (1,))
    assert "No space left on device" in r.stderr


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 64 kB tmpfs (root only), else skip."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if not ROOT or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs",
                                   str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_real_full_disk(work, small_tmpfs):
    (small_tmpfs / "keep.h5").write_bytes(b"x" * 100)
    for args, codes in (
            (["simulate", "--duration", "20", "-o", small_tmpfs / "s.h5"], (1,)),
            (["simulate", "--duration", "20", "-o", small_tmpfs / "keep.h5", "--force"], (1,)),
            (["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", small_tmpfs / "i.h5"],
             (0, 1)),
            (["compensate", "a.h5", "-o", small_tmpfs / "rep", "--compensator", "coulomb"],
             (1,))):
        r = run_case("disk_full_real", work, args, ["a.h5", "a.csv"], (), codes)
        assert "Exception ignored" not in r.output
        if r.exit_code:
            assert "No space left on device" in r.stderr
    assert (small_tmpfs / "keep.h5").read_bytes() == b"x" * 100
    assert {p.name for p in small_tmpfs.iterdir()} <= {"keep.h5", "i.h5"}


def test_stdout_on_a_full_device(work):
    with open("/dev/full", "w") as full:
        r = subprocess.run(FCLS + ["info", "a.h5"], stdout=full, stderr=subprocess.PIPE,
                           cwd=work, text=True, timeout=120)
    tally = TALLY.setdefault("stdout_full", {"cases": 0, "clean": 0, "errors": 0, "ok": 0})
    tally["cases"] += 1
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, \
        r.stderr
    tally["clean"] += 1
    tally["errors"] += 1


def test_unwritable_directory(work, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    if ROOT:
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)],
                          capture_output=True).returncode:
            pytest.skip("running as root, and no read-only mount available")
    else:
        ro.chmod(0o555)
    try:
        for args in (["identify", "a.h5", "-o", ro / "p.toml"],
                     ["simulate", "--duration", "1", "-o", ro / "s.h5"],
                     ["compensate", "a.h5", "-o", ro / "rep"],
                     ["report", "a.h5", "-o", ro / "r.html"]):
            run_case("unwritable_directory", work, args, ["a.h5"], (), (2,), "not writable")
    finally:
        if ROOT:
            subprocess.run(["umount", str(ro)], check=False)
        else:
            ro.chmod(0o755)


# -- concurrency and stale temporary files ---------------------------------------------------

def _exclusive_writer(target, text, barrier, queue):
    with outputs.Transaction(force=False) as tx:
        tx.stage_bytes(target, text)
        barrier.wait()
        try:
            tx.commit()
            queue.put(("ok", text))
        except FclsError as exc:
            queue.put(("lost", str(exc)))


def test_two_exclusive_creates(tmp_path):
    """Two processes stage the same new output and commit at once: one wins, cleanly."""
    ctx = multiprocessing.get_context("fork")
    target = tmp_path / "new.h5"
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_exclusive_writer, args=(target, s, barrier, queue))
             for s in ("first", "second")]
    for p in procs:
        p.start()
    results = [queue.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    tally = TALLY.setdefault("concurrency", {"cases": 0, "clean": 0, "errors": 0, "ok": 0})
    tally["cases"] += 1
    assert sorted(r[0] for r in results) == ["lost", "ok"], results
    winner = next(r[1] for r in results if r[0] == "ok")
    loser = next(r[1] for r in results if r[0] == "lost")
    assert target.read_text() == winner and "created meanwhile" in loser
    assert stray(tmp_path) == []
    tally["clean"] += 1


def test_two_concurrent_simulations(tmp_path):
    procs = [subprocess.Popen(FCLS + ["simulate", "--duration", "2", "--seed", str(i), "-o",
                                      "new.h5"], cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (1, 2)]
    out = [p.communicate(timeout=300) for p in procs]
    codes = sorted(p.returncode for p in procs)
    tally = TALLY.setdefault("concurrency", {"cases": 0, "clean": 0, "errors": 0, "ok": 0})
    tally["cases"] += 1
    assert codes == [0, 2], (codes, out)
    loser = next(o[1] for p, o in zip(procs, out, strict=True) if p.returncode)
    assert loser.count("\n") == 1 and "Traceback" not in loser
    assert read_log(tmp_path / "new.h5").n == 2000 and stray(tmp_path) == []
    tally["clean"] += 1


def _dead_pid():
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_stale_temporary_files_removed(work):
    dead = _dead_pid()
    stale = work / f".old.h5.{dead}.tmp"
    stale.write_bytes(b"x" * 1000)
    live = subprocess.Popen(["sleep", "60"])
    alive = work / f".busy.h5.{live.pid}.tmp"
    alive.write_bytes(b"y")
    try:
        r = run_case("stale_temp", work, ["simulate", "--duration", "1", "-o", "n.h5"], (),
                     (), (0,), keep=[alive])
        assert not stale.exists() and alive.exists()
        assert f"removed the stale temporary file {stale.name}" in r.stderr
    finally:
        live.kill()
        live.wait()
        alive.unlink()


def test_sigkill_leaves_a_temp_that_the_next_run_removes(tmp_path):
    proc = subprocess.Popen(FCLS + ["-q", "simulate", "--duration", "300", "-o", "big.h5"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not stray(tmp_path) and proc.poll() is None:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    left = stray(tmp_path)
    if not left:
        pytest.skip("the run finished writing before SIGKILL")
    tally = TALLY.setdefault("sigkill_stale_temp", {"cases": 0, "clean": 0, "errors": 0,
                                                    "ok": 0})
    tally["cases"] += 1
    assert not (tmp_path / "big.h5").exists()
    r = subprocess.run(FCLS + ["simulate", "--duration", "1", "-o", "small.h5"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "removed the stale temporary file" in r.stderr, r.stderr
    assert stray(tmp_path) == [] and not (tmp_path / "big.h5").exists()
    tally["clean"] += 1


# -- values: options, --set, TOML -----------------------------------------------------------

VALUES = [
    (["identify", "a.h5", "-o", "p.toml", "--v-min", "nan"], "--v-min"),
    (["identify", "a.h5", "-o", "p.toml", "--zeta", "nan"], "--zeta"),
    (["identify", "a.h5", "-o", "p.toml", "--zeta", "inf"], "--zeta"),
    (["identify", "a.h5", "-o", "p.toml", "--forgetting", "nan"], "--forgetting"),
    (["identify", "a.h5", "-o", "p.toml", "--assume", "vs=inf"], "--assume vs"),
    (["identify", "a.h5", "-o", "p.toml", "--assume", "J=nan"], "--assume J"),
    (["identify", "a.h5", "-o", "p.toml", "--assume", "J=-1"], "--assume J"),
    (["identify", "a.h5", "-o", "p.toml", "--assume", "=3"], "--assume"),
    (["simulate", "--duration", "inf", "-o", "s.h5"], "run.duration"),
    (["simulate", "--duration", "nan", "-o", "s.h5"], "run.duration"),
    (["simulate", "--duration", "1e300", "-o", "s.h5"], "run-length limit"),
    (["simulate", "--duration", "5e5", "--reference", "exp_torque", "-o", "s.h5"], "memory"),
    (["simulate", "--duration", "1e-9", "-o", "s.h5"], "sample"),
    (["simulate", "--duration", "-1", "-o", "s.h5"], "run.duration"),
    (["simulate", "--set", "plant.J=inf", "-o", "s.h5"], "plant.J"),
    (["simulate", "--set", "plant.Km=inf", "-o", "s.h5"], "plant.Km"),
    (["simulate", "--set", "plant.sigma0=inf", "-o", "s.h5"], "plant.sigma0"),
    (["simulate", "--set", "controller.K=inf", "-o", "s.h5"], "controller.K"),
    (["simulate", "--set", "controller.u_max=-inf", "-o", "s.h5"], "controller.u_max"),
    (["simulate", "--set", "disturbances.load_torque=inf", "-o", "s.h5"], "load_torque"),
    (["simulate", "--set", "disturbances.ripple_amplitude=-inf", "-o", "s.h5"], "ripple"),
    (["simulate", "--set", "sensors.tacho_noise=nan", "-o", "s.h5"], "tacho_noise"),
    (["simulate", "--set", "reference.amplitude=inf", "-o", "s.h5"], "amplitude"),
    (["simulate", "--set", "run.sample_rate_hz=1e9", "-o", "s.h5"], "run-length limit"),
    (["simulate", "--set", "run.sample_rate_hz=1e7", "--reference", "presliding", "-o",
      "s.h5"], "memory"),
    (["simulate", "--set", "run.sample_rate_hz=inf", "-o", "s.h5"], "sample_rate_hz"),
    (["simulate", "--set", "plant.substeps=1.5", "-o", "s.h5"], "plant.substeps"),
    (["simulate", "--set", "plant.model=" + "x" * 100_000, "-o", "s.h5"], "plant.model"),
    (["simulate", "--compensator", "coulomb", "--set", "compensator.margin=inf", "-o",
      "s.h5"], "compensator.margin"),
    (["compensate", "a.h5", "-o", "rep", "--compensator", "lfffc", "--train-periods",
      "100000"], "memory"),
    (["compensate", "a.h5", "-o", "rep", "--compensator", "=coulomb"], "label"),
    (["compensate", "a.h5", "-o", "rep", "--period", "nan"], "--period"),
    (["compensate", "a.h5", "-o", "rep", "--period", "inf"], "--period"),
    (["compensate", "a.h5", "-o", "rep", "--train-periods", "-1"], "--train-periods"),
    (["compensate", "a.h5", "-o", "rep", "--run", "0"], "--run"),
    (["report", "a.h5", "-o", "r.html", "--pre", "nan"], "--pre"),
    (["report", "a.h5", "-o", "r.html", "--post", "inf"], "--post"),
    (["report", "a.h5", "-o", "r.html", "--warmup", "nan"], "--warmup"),
    (["report", "a.h5", "-o", "r.html", "--stuck-threshold", "-inf"], "--stuck-threshold"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "--rate", "0", "-o", "i.h5"], "--rate"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "--rate", "inf", "-o", "i.h5"],
     "--rate"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "--rate", "nan", "-o", "i.h5"],
     "--rate"),
    (["import", "a.csv", "--columns", "t=0,x_m=1,v_m=2,u=3,x_m=2", "-o", "i.h5"], "x_m"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "--calibration", "x_m=inf,0", "-o",
      "i.h5"], "finite"),
]


@pytest.mark.parametrize("args, expect", VALUES)
def test_values_refused_before_work(work, args, expect):
    r = run_case("values", work, args, ["a.h5", "a.csv"],
                 ["p.toml", "s.h5", "rep", "r.html", "i.h5"], (2,), expect)
    assert not (work / "rep").exists()
    assert len(r.stderr) < 600


TOML_CASES = {
    "seed_fraction": (b"seed = 1.5\n", "seed"),
    "seed_inf": (b"seed = inf\n", "seed"),
    "seed_negative": (b"seed = -3\n", "seed"),
    "seed_bool": (b"seed = true\n", "seed"),
    "seed_huge": (b"seed = 99999999999999999999\n", "seed"),
    "duration_inf": (b"[run]\nduration = inf\n", "run.duration"),
    "J_inf": (b"[plant]\nJ = inf\n", "plant.J"),
    "K_inf": (b"[controller]\nK = inf\n", "controller.K"),
    "name_list": (b'[compensator]\nname = ["coulomb"]\n', "compensator.name"),
    "reference_table": (b"[reference]\nname = {a = 1}\n", "reference.name"),
    "value_table": (b"[plant]\nFc = {a = 1}\n", "plant.Fc"),
    "value_string": (b'[plant]\nFc = "abc"\n', "plant.Fc"),
    "section_value": (b"plant = 3\n", "[plant]"),
    "duplicate_key": (b"[plant]\nFc = 1e-3\nFc = 2e-3\n", "TOML"),
    "duplicate_table": (b"[plant]\nFc = 1e-3\n[plant]\nFs = 2e-3\n", "TOML"),
    "binary": (b"\x89HDF\r\n\x1a\n\xff\xfe\x00binary", "UTF-8"),
    "latin1": ("title = 'caf\xe9'\n".encode("latin-1"), "UTF-8"),
    "nul": (b"[plant]\x00\n", "TOML"),
    "nested": (b"a = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", "nested"),
    "nested_tables": (b"a = " + b"{b = " * 5000 + b"1" + b"}" * 5000 + b"\n", "TOML"),
    "empty_name": (b'[compensator]\nname = ""\n', "compensator"),
}


@pytest.mark.parametrize("option", ["--config", "--params"])
@pytest.mark.parametrize("case", sorted(TOML_CASES))
def test_toml_files(work, case, option):
    text, expect = TOML_CASES[case]
    (work / "c.toml").write_bytes(text)
    if option == "--params" and not text.startswith((b"\x89", b"a =", b"title")) \
            and b"[plant]" not in text:
        expect = None  # --params reads only [plant]
    if option == "--params" and b"[plant]" in text and expect not in ("TOML", "UTF-8"):
        expect = None
    run_case("toml_values", work, ["simulate", "--duration", "1", option, "c.toml", "-o",
                                   "s.h5"], ["c.toml"], ["s.h5"], (2,), expect)


@pytest.mark.parametrize("text, expect", [
    (b"\x89PNG\r\n\x1a\n\x00\x00binary", "UTF-8"),
    (b"[columns]\nt = 0\nx_m = 1\nv_m = 2\nu = [3]\n", "columns.u"),
    (b"[columns]\nt = 0\nx_m = 1\nv_m = 2\nu = 3\n[import]\nrate_hz = inf\n", "rate_hz"),
    (b"[columns]\nt = 0\nx_m = 1\nv_m = 2\nu = 3\n[calibration.x_m]\ngain = nan\n", "gain"),
    (b"[columns]\nt = 0\nx_m = 1\nv_m = 2\nu = 3\n[plant]\nJ = inf\n", "plant.J"),
    (b"[columns]\nt = 0\nx_m = 1\nv_m = 2\nu = true\n", "columns.u"),
    (b"columns = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", "nested"),
])
def test_mapping_files(work, text, expect):
    (work / "m.toml").write_bytes(text)
    run_case("mapping_values", work, ["import", "a.csv", "--mapping", "m.toml", "-o", "i.h5"],
             ["a.csv", "m.toml"], ["i.h5"], (2,), expect)


def test_memory_limit_is_configurable(work):
    run_case("memory_limit", work, ["simulate", "--duration", "10", "-o", "s.h5"], (),
             ["s.h5"], (2,), "FCLS_MEMORY_LIMIT", env={"FCLS_MEMORY_LIMIT": "1M"})
    run_case("memory_limit", work, ["simulate", "--duration", "1", "-o", "s.h5"], (),
             ["s.h5"], (2,), "FCLS_MEMORY_LIMIT", env={"FCLS_MEMORY_LIMIT": "lots"})
    run_case("memory_limit", work, ["simulate", "--duration", "1", "-o", "s.h5"], (),
             ["s.h5"], (0,), env={"FCLS_MEMORY_LIMIT": "100M"})
    run_case("memory_limit", work, ["compensate", "a.h5", "-o", "rep"], ["a.h5"], ["rep"],
             (2,), "FCLS_MEMORY_LIMIT", env={"FCLS_MEMORY_LIMIT": "1M"})
    run_case("memory_limit", work, ["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o",
                                    "i.h5"], ["a.csv"], ["i.h5"], (2,), "FCLS_MEMORY_LIMIT",
             env={"FCLS_MEMORY_LIMIT": "100K"})
    run_case("memory_limit", work, ["simulate", "--duration", "3", "-o", "s.h5"], (),
             ["s.h5"], (2,), "FCLS_MAX_SAMPLES", env={"FCLS_MAX_SAMPLES": "1000"})
    run_case("memory_limit", work, ["simulate", "--duration", "3", "-o", "s.h5"], (),
             ["s.h5"], (2,), "FCLS_MAX_SAMPLES", env={"FCLS_MAX_SAMPLES": "nan"})


# -- inputs ---------------------------------------------------------------------------------

def test_unreadable_inputs_are_data_errors(work):
    (work / "d.h5").mkdir()
    for args in (["info", "d.h5"], ["compensate", "d.h5", "-o", "rep"],
                 ["identify", "missing.h5", "-o", "p.toml"],
                 ["import", "replay", "--columns", "t,x_m,v_m,u", "-o", "i.h5"],
                 ["import", "missing.csv", "--columns", "t,x_m,v_m,u", "-o", "i.h5"],
                 ["simulate", "--reference", "log", "--set", "reference.file=d.h5", "-o",
                  "s.h5"]):
        run_case("unreadable_input", work, args, ["a.h5"], ["rep", "p.toml", "i.h5", "s.h5"],
                 (1,))
    if not ROOT:
        (work / "secret.h5").write_bytes((work / "a.h5").read_bytes())
        (work / "secret.h5").chmod(0)
        run_case("unreadable_input", work, ["info", "secret.h5"], (), (), (1,))


def test_diverged_first_sample_writes_nothing(work):
    for sets in (["plant.J=1e-308"], ["plant.Km=1e300"]):
        args = ["simulate"] + [x for s in sets for x in ("--set", s)] + ["-o", "s.h5"]
        r = run_case("diverged_run", work, args, (), ["s.h5"], (0, 1))
        if r.exit_code == 0:
            assert read_log(work / "s.h5").n >= 2


def test_import_inputs(work):
    t = np.arange(2000) / 1000.0
    rows = [f"{a:.6g},{np.sin(a):.6g},{np.cos(a):.6g},0.1" for a in t]
    (work / "bom.csv").write_text("\n".join(rows) + "\n", encoding="utf-8-sig")
    r = run_case("import_input", work, ["import", "bom.csv", "--columns", "t,x_m,v_m,u", "-o",
                                        "bom.h5"], ["bom.csv"], ["bom.h5"], (0,))
    assert read_log(work / "bom.h5").n == 2000, r.output
    gap = rows[:1000] + [f"{a + 5:.6g},1,1,1" for a in t[1000:]]
    (work / "gap.csv").write_text("\n".join(gap) + "\n")
    r = run_case("import_input", work, ["import", "gap.csv", "--columns", "t,x_m,v_m,u", "-o",
                                        "gap.h5"], ["gap.csv"], ["gap.h5"], (1,), "gap.csv")
    (work / "empty.csv").write_text("")
    run_case("import_input", work, ["import", "empty.csv", "--columns", "t,x_m,v_m,u", "-o",
                                    "e.h5"], ["empty.csv"], ["e.h5"], (1,))
    (work / "e.mat").write_bytes(b"")
    (work / "img.mat").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8)
    for f in ("e.mat", "img.mat"):
        run_case("import_input", work, ["import", f, "--columns", "t,x_m,v_m,u", "-o",
                                        "m.h5"], [f], ["m.h5"], (1,))
    (work / "dup.csv").write_text("t,x,x,u\n" + "\n".join(rows) + "\n")
    run_case("import_input", work, ["import", "dup.csv", "--columns", "t=t,x_m=x,v_m=x,u=u",
                                    "-o", "d.h5"], ["dup.csv"], ["d.h5"], (1,))


def test_hostile_tally(tmp_path):
    """Write the per-class counts (run last in this module)."""
    summary = Path(os.environ.get("FCLS_RELIABILITY_JSON", tmp_path / "reliability.json"))
    data = json.loads(summary.read_text()) if summary.exists() else {}
    total = {"cases": sum(v["cases"] for v in TALLY.values()),
             "clean": sum(v["clean"] for v in TALLY.values())}
    data["hostile"] = {"classes": TALLY, **total}
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(data, indent=1, sort_keys=True))
    assert total["cases"] == total["clean"] and total["cases"] >= 100, total


def test_an_input_named_like_a_stale_temporary_file_is_not_removed(tmp_path):
    """The stale-temporary cleanup never removes what the command reads (held-out case:
    `report .a.h5.999999.tmp -o rep.html` once deleted its own input)."""
    import hashlib

    from fcls_cli.cli import main as cli_main
    from fcls_cli.loop import simulate as sim
    from tests.conftest import make_config

    src = tmp_path / ".a.h5.999999.tmp"
    sim(make_config("run.duration=2")).to_hdf5(tmp_path / "a.h5")
    (tmp_path / "a.h5").rename(src)
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    r = CliRunner().invoke(cli_main, ["report", str(src), "-o", str(tmp_path / "rep.html")])
    assert r.exit_code == 0, r.output
    assert src.exists() and hashlib.sha256(src.read_bytes()).hexdigest() == before


def test_text_with_undecodable_bytes_is_written_not_an_internal_error(tmp_path):
    """A damaged log's text (a config value read with an undecodable byte, a lone
    surrogate in Python) in a report: written as "?" (found by the slow fuzz suite: a
    bit flipped in the config attribute ended in UnicodeEncodeError)."""
    from fcls_cli import outputs

    target = tmp_path / "r.html"
    outputs.write_files({target: "preset: fcls\udc992001"}, force=False)
    assert target.read_bytes() == b"preset: fcls?2001"
