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
import shutil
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
from tests.observe import Observer, assert_clean, tally

FCLS = [sys.executable, "-m", "fcls_cli"]
REPO = Path(__file__).resolve().parents[1]
CASES = []  # every case's observation (tests.observe.Case), in the order run
ROOT = os.geteuid() == 0


def fcls_env():
    """The environment of an ``fcls`` process: this checkout's package first on the path
    (not an installed one, such as another checkout's editable install)."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path}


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


def record(case):
    """Keep a case's observation for the tally, then fail its test if it is unclean."""
    CASES.append(case)
    assert_clean(case)
    return case


def run_case(kind, work, args, inputs=(), outs=(), codes=(0, 1, 2), expect=None, env=None,
             keep=()):
    """Run ``fcls ARGS`` in-process, observe what it did (:mod:`tests.observe`), record it
    under ``kind`` and check the promise on the observation."""
    obs = Observer(work, inputs, outs, keep)
    r = CliRunner(env=env).invoke(main, [str(a) for a in args])
    record(obs.finish(kind, args, r.exit_code, r.stderr, r.output, codes, expect))
    return r


def run_process(kind, work, argv, inputs=(), outs=(), codes=(0, 1, 2), expect=None,
                stdout=subprocess.PIPE, keep=(), **kwargs):
    """:func:`run_case` for a real ``fcls`` process (``argv`` after ``fcls``)."""
    obs = Observer(work, inputs, outs, keep)
    kwargs.setdefault("env", fcls_env())
    r = subprocess.run(FCLS + [str(a) for a in argv], cwd=work, stdout=stdout,
                       stderr=subprocess.PIPE, timeout=300, **kwargs)
    err = r.stderr.decode("utf-8", "replace")
    out = r.stdout.decode("utf-8", "replace") if isinstance(r.stdout, bytes) else ""
    record(obs.finish(kind, argv, r.returncode, err, out, codes, expect))
    return r, err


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
             (), ("link.h5",), (0,))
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
             [src], (out,), (0,))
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
        r = run_case("disk_full_real", work, args, ["a.h5", "a.csv"], (small_tmpfs / "i.h5",),
                     codes)
        assert "Exception ignored" not in r.output
        if r.exit_code:
            assert "No space left on device" in r.stderr
    assert (small_tmpfs / "keep.h5").read_bytes() == b"x" * 100
    assert {p.name for p in small_tmpfs.iterdir()} <= {"keep.h5", "i.h5"}


def test_stdout_on_a_full_device(work):
    with open("/dev/full", "w") as full:
        run_process("stdout_full", work, ["info", "a.h5"], ["a.h5"], (), (1,),
                    "standard output", stdout=full)


STDOUT_FULL_WRITERS = [
    (["report", "a.h5", "-o", "r.html", "--json", "r.json", "--figures", "figs"],
     ["a.h5"], "r.html"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", "i.h5"], ["a.csv"], "i.h5"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", "logs/"], ["a.csv"], "logs"),
    (["compensate", "a.h5", "--compensator", "coulomb", "-o", "rep"], ["a.h5"], "rep"),
    (["simulate", "--duration", "1", "-o", "s.h5"], [], "s.h5"),
    (["identify", "a.h5", "--experiment", "cosine_position", "-o", "p.toml", "--report",
      "p.html"], ["a.h5"], "p.toml"),
]


@pytest.mark.parametrize("args, inputs, out", STDOUT_FULL_WRITERS,
                         ids=[f"{a[0]}-{o}" for a, _, o in STDOUT_FULL_WRITERS])
def test_stdout_full_leaves_no_output(work, args, inputs, out):
    """``fcls report a.h5 -o r.html > /dev/full`` exited 1 ("standard output: No space
    left on device") with r.html written and complete (issue #13): the summary is printed
    and flushed before the outputs are put in place, so the failure leaves none (no
    temporary file, no directory made for them)."""
    with open("/dev/full", "w") as full:
        run_process("stdout_full", work, args, inputs, (), (1,),
                    "standard output: No space left on device", stdout=full)
    assert not os.path.lexists(work / out)
    assert not stray(work)


def test_stdout_full_keeps_a_replaced_output(work):
    """With --force over existing outputs, a full standard output leaves their bytes."""
    for name in ("r.html", "r.json", "i.h5"):
        (work / name).write_bytes(b"old " + name.encode())
    before = {n: sha(work / n) for n in ("r.html", "r.json", "i.h5", "replay/none.h5")}
    for args, inputs in (
            (["report", "a.h5", "-o", "r.html", "--json", "r.json", "--force"], ["a.h5"]),
            (["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", "i.h5", "--force"],
             ["a.csv"]),
            (["compensate", "a.h5", "--compensator", "coulomb", "-o", "replay", "--force"],
             ["a.h5"])):
        with open("/dev/full", "w") as full:
            run_process("stdout_full", work, args, inputs, (), (1,), "standard output",
                        stdout=full)
    assert {n: sha(work / n) for n in before} == before
    assert not (work / "replay" / "coulomb.h5").exists()
    assert not stray(work)


def test_interrupted_while_the_summary_is_printed(work, monkeypatch):
    """A signal while the summary is printed (before the deferred commit): Aborted!,
    exit 1, nothing under the output names, the staged files removed."""
    from fcls_cli import cli

    def interrupted(self, message):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.Verbosity, "result", interrupted)
    (work / "r.html").write_bytes(b"old")
    args = ["report", "a.h5", "-o", "r.html", "--json", "r.json", "--force"]
    obs = Observer(work, ["a.h5"], ())
    r = CliRunner().invoke(main, args)
    record(obs.finish("signals", args, r.exit_code, r.stderr, r.output, (1,),
                      one_line=False))  # click's empty line, then Aborted!
    assert r.stderr.strip() == "Aborted!"
    assert (work / "r.html").read_bytes() == b"old" and not (work / "r.json").exists()
    assert not stray(work)


def test_stdout_quiet_or_a_reader_that_left_still_writes(work):
    """-q prints nothing, so /dev/full is no error; a reader that has left (`| head`) is
    not one either: exit 0 and the outputs in place, as before."""
    with open("/dev/full", "w") as full:
        run_process("stdout_full", work, ["report", "-q", "a.h5", "-o", "r.html"], ["a.h5"],
                    ["r.html"], (0,), stdout=full)
    assert "<html" in (work / "r.html").read_text()
    read, write = os.pipe()
    os.close(read)  # the reader has left: every write to the pipe is EPIPE
    try:
        run_process("stdout_full", work, ["import", "a.csv", "--columns", "t,x_m,v_m,u",
                                          "-o", "i.h5"], ["a.csv"], ["i.h5"], (0,),
                    stdout=write)
    finally:
        os.close(write)
    assert read_log(work / "i.h5").n == 2000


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
    target = tmp_path / "new.txt"
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_exclusive_writer, args=(target, s, barrier, queue))
             for s in ("first", "second")]
    for p in procs:
        p.start()
    obs = Observer(tmp_path, outs=["new.txt"])
    results = [queue.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    case = obs.finish("concurrency", ["two exclusive Transaction commits"], 0, "")
    if sorted(r[0] for r in results) != ["lost", "ok"]:
        case.problems["exit_code"] = f"not one winner and one loser: {results}"
    else:
        winner = next(r[1] for r in results if r[0] == "ok")
        loser = next(r[1] for r in results if r[0] == "lost")
        if target.read_text() != winner or "created meanwhile" not in loser:
            case.problems["message"] = f"{target.read_text()!r}, {loser!r}"
    record(case)


def test_two_concurrent_simulations(tmp_path):
    won = Observer(tmp_path, outs=["new.h5"])
    lost = Observer(tmp_path, keep=[tmp_path / "new.h5"])  # what the winner wrote
    procs = [subprocess.Popen(FCLS + ["simulate", "--duration", "2", "--seed", str(i), "-o",
                                      "new.h5"], cwd=tmp_path, env=fcls_env(),
                              stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (1, 2)]
    out = [p.communicate(timeout=300) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], (codes, out)
    for p, (o, e) in zip(procs, out, strict=True):
        obs = lost if p.returncode else won
        record(obs.finish("concurrency", p.args[3:], p.returncode, e, o,
                          (2,) if p.returncode else (0,)))
    assert read_log(tmp_path / "new.h5").n == 2000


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
                     ("n.h5",), (0,), keep=[alive])
        assert not stale.exists() and alive.exists()
        assert f"removed the stale temporary file {stale.name}" in r.stderr
    finally:
        live.kill()
        live.wait()
        alive.unlink()


def test_sigkill_leaves_a_temp_that_the_next_run_removes(tmp_path):
    proc = subprocess.Popen(FCLS + ["-q", "simulate", "--duration", "300", "-o", "big.h5"],
                            cwd=tmp_path, env=fcls_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not stray(tmp_path) and proc.poll() is None:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    left = stray(tmp_path)
    if not left:
        pytest.skip("the run finished writing before SIGKILL")
    assert not (tmp_path / "big.h5").exists()
    _, err = run_process("sigkill_stale_temp", tmp_path, ["simulate", "--duration", "1", "-o",
                                                          "small.h5"], (), ["small.h5"], (0,))
    assert "removed the stale temporary file" in err, err
    assert stray(tmp_path) == [] and not (tmp_path / "big.h5").exists()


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


# -- issue #13's open cases (hostile trial II) ----------------------------------------------

def test_figures_never_replace_an_input(work):
    """A figure's name that is an input, or a symlink to one, with --force: refused before
    work (the trial's c08/c09: the input log was replaced by a PNG, exit 0)."""
    (work / "figs").mkdir()
    (work / "figs" / "scenario1-error.png").write_bytes((work / "a.h5").read_bytes())
    run_case("figures", work, ["report", "figs/scenario1-error.png", "-o", "r.html",
                               "--figures", "figs", "--force"],
             ["figs/scenario1-error.png"], ["r.html", "figs"], (2,), "also an input")
    (work / "figs2").mkdir()
    os.symlink("../a.h5", work / "figs2" / "scenario1-bump.png")
    run_case("figures", work, ["report", "a.h5", "-o", "r.html", "--figures", "figs2",
                               "--force"], ["a.h5"], ["r.html", "figs2"], (2,),
             "also an input")
    assert os.path.islink(work / "figs2" / "scenario1-bump.png")


def test_outputs_checked_before_any_is_committed(work):
    """-o written before a figure failed its check (the trial's c10/c11): now every output
    is checked first, and the -o report (replaced with --force) keeps its old bytes."""
    (work / "r.html").write_text("old report\n")
    (work / "figs").mkdir()
    os.mknod(work / "figs" / "scenario1-error.png", 0o600 | stat.S_IFIFO)
    run_case("figures", work, ["report", "a.h5", "-o", "r.html", "--figures", "figs",
                               "--force"], ["a.h5"], ["r.html", "figs"], (2,), "named pipe")
    assert (work / "r.html").read_text() == "old report\n"
    # -o named like a figure of --figures: the figure would have replaced the report
    (work / "figs2").mkdir()
    fig = "figs2/scenario1-error.png"
    for extra in (["-o", fig], ["-o", "r2.html", "--json", fig],
                  ["-o", "r2.html", "--csv", fig]):
        run_case("figures", work, ["report", "a.h5", "--figures", "figs2", *extra], ["a.h5"],
                 [], (2,), "named like a figure")


def test_commit_puts_back_what_it_replaced(tmp_path, monkeypatch):
    """The second of three renames fails (an I/O error): the first output, replaced, has
    its old bytes back; the third is untouched; no temporary or backup file is left."""
    for name in ("a.txt", "b.txt", "c.txt"):
        (tmp_path / name).write_text(f"old {name}")
    real = outputs._commit_one
    calls = []

    def failing(tmp, path, exclusive):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(tmp, path, exclusive)

    monkeypatch.setattr(outputs, "_commit_one", failing)
    obs = Observer(tmp_path)
    with pytest.raises(outputs.OutputError, match="b.txt: cannot write"):
        outputs.write_files({tmp_path / n: f"new {n}" for n in ("a.txt", "b.txt", "c.txt")},
                            force=True)
    record(obs.finish("commit_rollback", ["write_files a b c --force, b fails"], 1,
                      "fcls: error: b.txt\n"))
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {
        n: f"old {n}" for n in ("a.txt", "b.txt", "c.txt")}


def test_commit_refuses_an_input_named_only_after_the_work(tmp_path):
    """An output staged under an input's name (a figure named once drawn) is refused at
    commit, before anything is put in place."""
    src = tmp_path / "in.h5"
    src.write_bytes(b"input")
    other = tmp_path / "out.txt"
    obs = Observer(tmp_path, inputs=["in.h5"])
    with outputs.session(force=True):
        outputs.plan([other], [src], force=True)
        with pytest.raises(FclsError, match="also an input"), outputs.Transaction() as tx:
            tx.stage_bytes(other, "new")
            tx.stage_bytes(tmp_path / "." / "in.h5", "replaced")
            tx.commit()
    record(obs.finish("commit_checks", ["stage an input's name"], 2,
                      "fcls: error: in.h5: is also an input\n"))


@pytest.mark.parametrize("what", ["file", "directory"])
def test_an_interruption_just_after_the_temp_appears_removes_it(tmp_path, monkeypatch, what):
    """The moment a watcher sees the temporary file (or planned directory) appear, the
    signal can land before the transaction has noted it: an interrupted ``fcls import``
    left ``.imp.h5.PID.tmp`` behind (slow suite, test_signal_into_a_real_long_write). The
    interruption is planted right after the file system call returns."""
    real = os.open if what == "file" else os.mkdir

    def then_interrupted(*args, **kwargs):
        out = real(*args, **kwargs)
        if what == "file":
            os.close(out)
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs.os, "open" if what == "file" else "mkdir", then_interrupted)
    with pytest.raises(KeyboardInterrupt), outputs.Transaction(force=False) as tx:
        if what == "file":
            tx.stage_bytes(tmp_path / "out.txt", "data")
        else:
            tx.make_dir(tmp_path / "rep")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


EXTREME_VALUES = ["reference.omega=1e308", "reference.omega=1e300", "reference.amplitude=1e308",
                  "controller.K=1e308", "controller.K=1e300", "controller.tau_I=1e-308",
                  "plant.J=1e-308", "plant.Km=1e300", "plant.sigma0=1e300",
                  "disturbances.load_torque=1e308", "reference.omega=1e-300"]


@pytest.mark.parametrize("value", EXTREME_VALUES)
def test_every_log_written_passes_info(work, value):
    """Finite but extreme values (the trial's c38, c125: logs that `fcls info` rejected):
    refused, or a run that stops before its first non-finite sample; whatever is written
    is a log `fcls info` reads (exit 0)."""
    r = run_case("extreme_values", work, ["simulate", "--duration", "2", "--set", value, "-o",
                                          "s.h5"], (), ["s.h5"])
    if r.exit_code == 0:
        run_case("extreme_values", work, ["info", "s.h5"], ["s.h5"], (), (0,))


def test_a_streamed_run_stops_before_a_non_finite_sample(work):
    run_case("extreme_values", work, ["simulate", "--duration", "2500", "--set",
                                      "controller.K=1e308", "-o", "s.h5"], (), ["s.h5"], (0,))
    log = read_log(work / "s.h5")
    assert log.n == 2 and "u_fb not finite" in log.events[0]["reason"]


def test_cache_directory_falls_back_when_unwritable(tmp_path):
    """An unwritable cache directory (under a file: unwritable even for root) is replaced by
    a private one in the temporary directory, with a note; never numba's "no locator"."""
    import fcls_cli

    (tmp_path / "file").write_text("")
    before = fcls_cli.CACHE_NOTE
    try:
        got = fcls_cli.choose_cache_dir(str(tmp_path / "file" / "numba-x"))
        assert got != str(tmp_path / "file" / "numba-x") and os.path.isdir(got)
        assert os.access(got, os.W_OK) and not os.stat(got).st_mode & 0o022
        assert "not writable" in fcls_cli.CACHE_NOTE
        fcls_cli.CACHE_NOTE = None
        ok = tmp_path / "ok"
        assert fcls_cli.choose_cache_dir(str(ok)) == str(ok) and fcls_cli.CACHE_NOTE is None
    finally:
        fcls_cli.CACHE_NOTE = before


def _unprivileged():
    """A command prefix that takes away root's permission overrides (so a mode 000 file
    or an unwritable directory holds for it too), or [] for a non-root user."""
    if not ROOT:
        return []
    if subprocess.run(["setpriv", "--bounding-set=-dac_override", "--inh-caps=-all", "true"],
                      capture_output=True).returncode:
        pytest.skip("root, and setpriv cannot drop CAP_DAC_OVERRIDE here")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner",
            "--inh-caps=-all"]


@pytest.mark.slow
def test_unwritable_home_and_source_still_compile(tmp_path):
    """The trial's c26-c29: a user who can write neither $HOME nor the installed package
    (numba's two cache locations) got "cannot cache function ...: no locator available"
    from every simulate. Here the package is a read-only copy owned by another user, HOME
    unwritable: the run succeeds, silently (a cold compile: about 10 s, hence slow)."""
    prefix = _unprivileged()
    pkg = tmp_path / "pkg"
    shutil.copytree(Path(__file__).resolve().parents[1] / "fcls_cli", pkg / "fcls_cli",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "home").mkdir()
    (tmp_path / "work").mkdir()
    for p in [pkg, *pkg.rglob("*"), tmp_path / "home"]:
        os.chown(p, 65534, 65534) if ROOT else None
    for p in [*pkg.rglob("*"), pkg]:
        p.chmod(p.stat().st_mode & ~0o222)
    (tmp_path / "home").chmod(0o555)
    env = {k: v for k, v in os.environ.items()
           if k not in ("XDG_CACHE_HOME", "FCLS_NUMBA_CACHE_DIR", "NUMBA_CACHE_DIR")}
    env.update(HOME=str(tmp_path / "home"), PYTHONPATH=str(pkg),
               TMPDIR=str(tmp_path / "work"))
    obs = Observer(tmp_path / "work", outs=["s.h5"], keep=[tmp_path / "work" / "fcls-0"])
    r = subprocess.run(prefix + [sys.executable, "-m", "fcls_cli", "simulate", "--duration",
                                 "0.5", "-o", "s.h5"], cwd=tmp_path / "work", env=env,
                       capture_output=True, text=True, timeout=600)
    case = obs.finish("unwritable_cache", ["simulate (read-only HOME and package)"],
                      r.returncode, r.stderr, r.stdout, (0,))
    if r.stderr:
        case.problems["stderr_lines"] = r.stderr[:300]
    for p in (tmp_path / "work").iterdir():  # the private cache directory, not an output
        if p.name.startswith("fcls-"):
            shutil.rmtree(p)
    record(case)
    for p in [pkg, *pkg.rglob("*")]:
        p.chmod(p.stat().st_mode | 0o200)


def test_stdout_closed(work):
    """`fcls simulate ... >&-` (the trial's c85: an internal error, and the log written):
    refused before any work, exit 1, one line on stderr, nothing written."""
    for argv in (["simulate", "--duration", "1", "-o", "s.h5"], ["info", "a.h5"]):
        run_process("stdout_closed", work, argv, ["a.h5"], ["s.h5"], (1,),
                    "standard output is closed", stdout=None,
                    preexec_fn=lambda: os.close(1))


def test_sweep_on_a_full_disk_names_the_journal(tmp_path, monkeypatch):
    """The journal's write failing (the trial's c82 blamed "standard output"): the message
    names the journal, and the study directory this run made is removed."""
    from concurrent.futures import Future

    from fcls_cli.sweep import store
    from fcls_cli.sweep.run import run_sweep
    from fcls_cli.sweep.spec import load_spec

    class InProcess:
        """Points run at once in this process (no pool to start)."""

        workers, kind, lost_errors, point_errors = 1, "inline", (), ()

        def submit(self, fn, arg):
            f = Future()
            f.set_result(fn(arg))
            return f

        def describe(self):
            return "in-process"

        def close(self, wait=True):
            pass

        def restart(self):
            pass

    spec_file = tmp_path / "s.toml"
    spec_file.write_text('compensators = ["coulomb"]\n[base]\nduration = 1.0\n[grid]\n'
                         '"compensator.tanh_gain" = [10.0]\n')
    real = os.write

    def full(fd, data):
        if os.readlink(f"/proc/self/fd/{fd}").endswith(store.JOURNAL):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    monkeypatch.setattr(store.os, "write", full)
    obs = Observer(tmp_path, inputs=["s.toml"])
    with pytest.raises(outputs.OutputError) as err:
        run_sweep(load_spec(spec_file), tmp_path / "st", quiet=True, spec_path=spec_file,
                  executor=InProcess())
    message = f"fcls: error: {err.value}\n"
    record(obs.finish("sweep_full_disk", ["sweep (journal write fails)"], 1, message,
                      expect="st/journal.jsonl: cannot write (No space left on device)"))


def test_sweep_on_a_real_full_disk(work, small_tmpfs):
    (work / "s.toml").write_text('compensators = ["coulomb"]\n[base]\nduration = 1.0\n'
                                 '[grid]\n"compensator.tanh_gain" = [10.0]\n')
    (small_tmpfs / "filler").write_bytes(b"x" * (64 << 10))
    run_case("sweep_full_disk", work, ["sweep", "s.toml", "-o", small_tmpfs / "st",
                                       "--workers", "1"], ["s.toml"], (), (1,),
             "No space left on device")
    assert sorted(p.name for p in small_tmpfs.iterdir()) == ["filler"]


@pytest.mark.parametrize("option", ["--config", "--params"])
def test_special_and_huge_toml_files(work, option):
    """`--config /dev/zero` read without end, a FIFO hung (the trial's c124): refused
    (a TOML file counts as an option: exit 2), as is a TOML file over 16 MB."""
    os.mkfifo(work / "fifo")
    (work / "huge.toml").write_bytes(b"# " + b"x" * (17 << 20) + b"\n")
    for path, expect in (("/dev/zero", "character device"), ("fifo", "named pipe"),
                         ("huge.toml", "larger than 16 MB"), (".", "directory")):
        run_process("special_input", work, ["simulate", "--duration", "1", option, path,
                                            "-o", "s.h5"], (), ["s.h5"], (2,), expect)


def test_special_input_files(work):
    """Logs, exports and mappings that are devices or FIFOs: the right reason, at once
    (the trial's c10: `import /dev/zero` said "no such file")."""
    os.mkfifo(work / "fifo")
    for argv, code, expect in (
            (["import", "/dev/zero", "--columns", "t,x_m,v_m,u", "-o", "i.h5"], 1,
             "/dev/zero: is a character device, not a regular file"),
            (["import", "fifo", "--columns", "t,x_m,v_m,u", "-o", "i.h5"], 1, "named pipe"),
            (["import", "a.csv", "--mapping", "fifo", "-o", "i.h5"], 2, "named pipe"),
            (["info", "/dev/zero"], 1, "character device"),
            (["info", "fifo"], 1, "named pipe"),
            (["report", "fifo", "-o", "r.html"], 1, "named pipe"),
            (["sweep", "fifo", "-o", "st"], 2, "named pipe"),
            (["compensate", "a.h5", "--weights", "fifo", "-o", "rep"], 1, "named pipe")):
        run_process("special_input", work, argv, ["a.h5", "a.csv"], ["i.h5", "r.html", "st",
                                                                      "rep"], (code,), expect)


@pytest.mark.parametrize("name", ["nothere\nfcls: error: fake.h5", "g\nb.h5", "e\x1b[2Jx.h5",
                                  "cr\rx.h5", "ls\u2028x.h5"])
def test_control_characters_in_names_stay_escaped(work, name):
    """A newline (or an escape, a carriage return, a line separator) in a file name was
    echoed raw: a multi-line error that could forge another (the trial's c66, c68, c69).
    Every error stays one line, the name quoted with the character escaped."""
    r = run_case("control_characters", work, ["info", name], (), (), (1,), "no such file")
    assert "\\" in r.stderr and name not in r.stderr
    (work / name).write_bytes(b"garbage")
    r = run_case("control_characters", work, ["info", name], [name], (), (1,),
                 "not an HDF5 file")
    run_case("control_characters", work, ["simulate", "--duration", "1", "-o",
                                          f"no{name}dir/a.h5"], (), (), (2,), "does not exist")
    run_case("control_characters", work, ["report", name, "-o", "r.html"], [name],
             ["r.html"], (1,))


def test_unreadable_inputs_exit_1(work):
    """A file that cannot be read is bad data (exit 1, the reader's one line), not click's
    usage error (exit 2; the trial's c27b); a TOML file counts as an option (exit 2).
    As root, run with the permission overrides dropped (setpriv)."""
    prefix = _unprivileged()
    for name in ("secret.h5", "secret.csv", "secret.toml"):
        (work / name).write_bytes((work / ("a.h5" if name.endswith("h5") else "a.csv"))
                                  .read_bytes() if not name.endswith("toml") else b"")
        (work / name).chmod(0)
    cases = [(["info", "secret.h5"], 1), (["report", "secret.h5", "-o", "r.html"], 1),
             (["compensate", "secret.h5", "-o", "rep"], 1),
             (["identify", "secret.h5", "-o", "p.toml"], 1),
             (["import", "secret.csv", "--columns", "t,x_m,v_m,u", "-o", "i.h5"], 1),
             (["simulate", "--reference", "log", "--set", "reference.file=secret.h5", "-o",
               "s.h5"], 1),
             (["simulate", "--config", "secret.toml", "-o", "s.h5"], 2)]
    for argv, code in cases:
        obs = Observer(work, outs=[])
        r = subprocess.run(prefix + FCLS + argv, cwd=work, env=fcls_env(), capture_output=True,
                           text=True, timeout=300)
        record(obs.finish("unreadable_input", argv, r.returncode, r.stderr, r.stdout, (code,),
                          "cannot read (Permission denied)"))


def test_guarded_file_closed_under_hdf5_never_raises(tmp_path):
    """A file closed under HDF5 (an interruption closed it; HDF5's clean-up then calls
    truncate) raises nothing into HDF5: the closed file's ValueError is remembered as an
    OSError. Before, it escaped as "Exception ignored in h5py ... truncate of closed
    file" on stderr (the slow SIGTERM test of a long simulate)."""
    import errno

    from fcls_cli.outputs import _GuardedFile

    fh = open(tmp_path / "x.h5", "w+b")  # noqa: SIM115 (closed by hand below)
    g = _GuardedFile(fh)
    assert g.write(b"abc") == 3
    fh.close()
    g.truncate(2)
    g.flush()
    assert g.write(b"d") == 1
    assert isinstance(g.error, OSError) and g.error.errno == errno.EBADF
    assert g.error.strerror and "closed" in g.error.strerror


@pytest.mark.parametrize("args", [
    ["simulate", "--duration", "0.5", "-o", ""],
    ["identify", "LOG", "-o", ""],
    ["report", "LOG", "-o", ""],
])
def test_an_empty_output_name_is_a_usage_error(tmp_path, monkeypatch, args):
    """``-o ''`` (held-out trial): exit 2 with one line, before any work; it was an
    internal error after the run (``PosixPath('.') has an empty name``)."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(Path(__file__).parent.parent / "sample_data" / "ident_exp_torque.h5", "a.h5")
    r = CliRunner().invoke(main, [a.replace("LOG", "a.h5") for a in args])
    assert r.exit_code == 2, r.output
    assert r.output.strip() == "fcls: error: an output name is empty", r.output
    assert sorted(os.listdir(tmp_path)) == ["a.h5"]


def test_the_baseline_label_cannot_be_taken(tmp_path):
    """``--compensator none=coulomb`` (held-out trial): exit 2; it replaced the PI-only
    baseline with the coulomb replay (``rep/none.h5`` was coulomb's), exit 0."""
    log = tmp_path / "a.h5"
    shutil.copy(Path(__file__).parent.parent / "sample_data" / "ident_exp_torque.h5", log)
    r = CliRunner().invoke(main, ["compensate", str(log), "--compensator", "none=coulomb", "-o",
                                  str(tmp_path / "rep")])
    assert r.exit_code == 2, r.output
    assert "the label 'none' is the PI-only baseline's" in r.output
    assert not (tmp_path / "rep").exists()


# -- issue #13, held-out trial III: the remaining failures and the reviewer's own cases ----

MAPPING_COLUMNS = "[columns]\nt = 0\nx_m = 1\nv_m = 2\nu = 3\n"


def test_a_multi_character_delimiter_is_refused(work):
    """``[import] delimiter = ";;"`` (held-out trial III): an internal error (numpy's
    TypeError: one character only). Refused naming the key, exit 2, nothing written."""
    (work / "m.toml").write_text('[import]\ndelimiter = ";;"\n' + MAPPING_COLUMNS)
    run_process("mapping_values", work, ["import", "a.csv", "--mapping", "m.toml", "-o",
                                         "i.h5"], ["a.csv", "m.toml"], ["i.h5"], (2,),
                "import.delimiter: must be one character")


@pytest.mark.parametrize("delimiter", ["\\n", "\\r", "#", "1", ".", "-", ""])
def test_delimiters_that_cannot_split_a_row(work, delimiter):
    """A line end (numpy's TypeError, an internal error), the comment mark, a character
    of a number, an empty string: refused before anything is read."""
    (work / "m.toml").write_text(f'[import]\ndelimiter = "{delimiter}"\n' + MAPPING_COLUMNS)
    run_case("mapping_values", work, ["import", "a.csv", "--mapping", "m.toml", "-o", "i.h5"],
             ["a.csv", "m.toml"], ["i.h5"], (2,), "import.delimiter")


@pytest.mark.parametrize("delimiter", ["|", ":"])
def test_a_headerless_file_keeps_its_first_row(work, delimiter):
    """With a delimiter other than a comma or a semicolon, the first line "1|2|3|4" was
    split on spaces, read as one field that is not a number, taken as a header, and the
    first data row silently dropped (found by the mutation round)."""
    (work / "p.csv").write_text((work / "a.csv").read_text().replace(",", delimiter))
    (work / "m.toml").write_text(f'[import]\ndelimiter = "{delimiter}"\n' + MAPPING_COLUMNS)
    run_case("mapping_values", work, ["import", "p.csv", "--mapping", "m.toml", "-o",
                                      "i.h5"], ["p.csv", "m.toml"], ["i.h5"], (0,))
    assert read_log(work / "i.h5").n == 2000


def test_a_tab_delimiter_imports(work):
    (work / "tab.csv").write_text((work / "a.csv").read_text().replace(",", "\t"))
    (work / "m.toml").write_text('[import]\ndelimiter = "\\t"\n' + MAPPING_COLUMNS)
    run_case("mapping_values", work, ["import", "tab.csv", "--mapping", "m.toml", "-o",
                                      "i.h5"], ["tab.csv", "m.toml"], ["i.h5"], (0,))
    assert read_log(work / "i.h5").n == 2000


def test_a_toml_string_is_not_a_number(work):
    """``[run] duration = "2"`` (held-out trial III) ran a 2-s simulation: a TOML value
    is typed, so a string where a number is needed is refused, naming key and type."""
    (work / "c.toml").write_text('[run]\nduration = "2"\n')
    run_process("toml_types", work, ["simulate", "--config", "c.toml", "-o", "s.h5"],
                ["c.toml"], ["s.h5"], (2,),
                "c.toml: run.duration: must be a number, not the string '2'")


TYPED_TOML = [
    ("--config", "seed = true\n", "seed"),
    ("--config", "[run]\nsample_rate_hz = \"1000\"\n", "run.sample_rate_hz: must be a number"),
    ("--config", "[plant]\nsubsteps = true\n", "plant.substeps: must be an integer, not the "
     "boolean true"),
    ("--config", "[plant]\nJ = \"7.9e-6\"\n", "plant.J: must be a number"),
    ("--config", "[controller]\ndelay = \"true\"\n", "controller.delay: must be a boolean"),
    ("--config", "[sensors]\nvelocity_delay = \"2\"\n", "sensors.velocity_delay"),
    ("--config", "[disturbances]\nload_torque = \"0\"\n", "disturbances.load_torque"),
    ("--config", "[safeguard]\nenabled = \"yes\"\n", "safeguard.enabled: must be a boolean"),
    ("--config", "[reference]\nomega = \"3\"\n", "c.toml: reference.omega: must be a number"),
    ("--config", "[compensator]\nname = \"coulomb\"\ntanh_gain = \"4\"\n",
     "c.toml: compensator.tanh_gain: must be a number"),
    ("--config", "[compensator]\nname = \"coulomb\"\ntanh_gain = true\n",
     "compensator.tanh_gain: must be a number, not the boolean true"),
    ("--mapping", "[sensors]\ntacho_noise = \"0.05\"\n", "m.toml: sensors.tacho_noise"),
    ("--mapping", "[run]\nduration = \"2\"\n", "m.toml: run.duration"),
    ("--mapping", "[sensors]\ndifference_samples = true\n", "sensors.difference_samples"),
    ("--mapping", "[plant]\nKm = \"0.16\"\n", "m.toml: plant.Km"),
    ("--mapping", "[controller]\nK = \"0.005\"\n", "m.toml: controller.K"),
]


@pytest.mark.parametrize("option, text, expect", TYPED_TOML)
def test_typed_toml_values_every_section(work, option, text, expect):
    """Strings and booleans where a number is needed, in every section of a --config and
    of an import mapping (the string was converted; ``substeps = true`` became 1)."""
    if option == "--config":
        (work / "c.toml").write_text(text)
        args, ins, outs = ["simulate", "--duration", "1", "--config", "c.toml", "-o",
                           "s.h5"], ["c.toml"], ["s.h5"]
    else:
        (work / "m.toml").write_text(MAPPING_COLUMNS + text)
        args, ins, outs = ["import", "a.csv", "--mapping", "m.toml", "-o", "i.h5"], \
            ["a.csv", "m.toml"], ["i.h5"]
    run_case("toml_types", work, args, ins, outs, (2,), expect)


def test_a_set_overrides_a_typed_toml_value(work):
    """``--set`` text still converts, also over a key a --config file set."""
    (work / "c.toml").write_text('[reference]\nomega = 2.0\n')
    run_case("toml_types", work, ["simulate", "--duration", "1", "--config", "c.toml",
                                  "--set", "reference.omega=3", "-o", "s.h5"], ["c.toml"],
             ["s.h5"], (0,))
    assert read_log(work / "s.h5").config["reference"]["omega"] == 3.0


def test_an_empty_reference_is_refused(work):
    """``--reference ''`` (held-out trial III) ran the default sine: refused, naming it."""
    run_process("empty_option", work, ["simulate", "--duration", "1", "--reference", "",
                                       "-o", "s.h5"], (), ["s.h5"], (2,),
                "--reference: the name is empty")


EMPTY_OPTIONS = [
    (["simulate", "--compensator", "", "-o", "s.h5"], "--compensator"),
    (["simulate", "--preset", "", "-o", "s.h5"], "--preset"),
    (["simulate", "--params", "", "-o", "s.h5"], "--params"),
    (["simulate", "--config", "", "-o", "s.h5"], "--config"),
    (["simulate", "--set", "", "-o", "s.h5"], "--set"),
    (["simulate", "--set", " ", "-o", "s.h5"], "--set"),
    (["compensate", "a.h5", "--params", "", "-o", "rep"], "--params"),
    (["compensate", "a.h5", "--weights", "", "-o", "rep"], "--weights"),
    (["compensate", "a.h5", "--compensator", "", "-o", "rep"], "--compensator"),
    (["compensate", "", "-o", "rep"], "an input file name is empty"),
    (["report", "", "-o", "r.html"], "an input file name is empty"),
    (["report", "a.h5", "--baseline", "", "-o", "r.html"], "--baseline"),
    (["identify", "a.h5", "--experiment", "", "-o", "p.toml"], "--experiment"),
    (["import", "a.csv", "--mapping", "", "-o", "i.h5"], "--mapping"),
    (["import", "a.csv", "--columns", "", "-o", "i.h5"], "--columns"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "--experiment", "", "-o", "i.h5"],
     "--experiment"),
    (["import", "a.csv", "--columns", "t,x_m,v_m,u", "-o", ""], "-o"),
    (["info", ""], "an input file name is empty"),
    (["sweep", "", "-o", "st"], "an input file name is empty"),
    (["sweep", "-o", "st", "--compensator", "coulomb", "--grid", "compensator.tanh_gain=10",
      "--scheduler", ""], "--scheduler"),
    (["sweep", "-o", "", "--compensator", "coulomb", "--grid", "compensator.tanh_gain=10"],
     "-o"),
]


@pytest.mark.parametrize("args, expect", EMPTY_OPTIONS)
def test_empty_names_and_paths_are_refused(work, args, expect):
    """Every option taking a name or a path: an empty value read as the option not given
    (``--params ''``, ``--baseline ''``), as the current directory (``report ''`` read
    every log there, ``import -o ''`` and ``sweep -o ''`` wrote into it), or was refused
    naming ``.``: now exit 2, naming the option, nothing written."""
    run_case("empty_option", work, args, ["a.h5", "a.csv"], ["s.h5", "rep", "r.html",
                                                             "p.toml", "i.h5", "st"],
             (2,), expect)


def test_compensate_refuses_an_empty_output_directory(work):
    """``compensate -o ''`` (held-out trial III) wrote none.h5 and coulomb.h5 into the
    current directory."""
    run_process("empty_option", work, ["compensate", "a.h5", "--compensator", "coulomb",
                                       "-o", ""], ["a.h5"], [], (2,),
                "-o: the directory name is empty")
    with pytest.raises(FclsError, match="an output directory name is empty"):
        from fcls_cli.replay import compensate
        compensate(work / "a.h5", "")


def _default_disposition(sig):
    """A preexec_fn: ``sig`` at its default in the child, whatever the test runner's
    (under ``nohup`` SIGHUP is ignored, and the tool keeps it so)."""
    return lambda: signal.signal(sig, signal.SIG_DFL)


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGQUIT], ids=["SIGHUP", "SIGQUIT"])
def test_hangup_or_quit_while_the_output_is_written(tmp_path, sig):
    """SIGHUP (held-out trial III: the terminal closed) or SIGQUIT while the temporary
    file is being written left ``.s.h5.PID.tmp`` behind: now as SIGINT and SIGTERM,
    exit 1, ``Aborted!``, nothing under the output name, no temporary file."""
    from tests.test_interrupt import (
        SLOW_IO,
        WRITE_DELAY,
        assert_interrupted,
        assert_nothing_written,
        env,
        signal_when,
        temps,
    )

    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    args = ["simulate", "--duration", "3", "-o", "s.h5"]
    obs = Observer(work, outs=[])
    rc, out, err, _ = signal_when(
        SLOW_IO + args, work, sig, lambda: temps(work) != [] and (mark / "writing").exists(),
        env(FCLS_TEST_WRITE_DELAY=WRITE_DELAY, FCLS_TEST_WRITE_MARK=mark),
        preexec_fn=_default_disposition(sig))
    case = obs.finish("signals", [signal.Signals(sig).name, *args], rc, err, out, (1,),
                      "Aborted!", one_line=False)
    if [ln for ln in err.splitlines() if ln.strip()] != ["Aborted!"]:
        case.problems["stderr_lines"] = err[:300]
    record(case)
    assert_interrupted(rc, out, err)
    assert_nothing_written(work, ["s.h5"])


def test_an_ignored_hangup_stays_ignored(tmp_path):
    """Started with SIGHUP ignored (``nohup``), the tool keeps it ignored: the run ends
    normally and writes its output."""
    from tests.test_interrupt import SLOW_IO, WRITE_DELAY, env, signal_when, temps

    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    rc, out, err, _ = signal_when(
        SLOW_IO + ["simulate", "--duration", "3", "-o", "s.h5"], work, signal.SIGHUP,
        lambda: temps(work) != [] and (mark / "writing").exists(),
        env(FCLS_TEST_WRITE_DELAY=WRITE_DELAY, FCLS_TEST_WRITE_MARK=mark),
        preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    assert rc == 0, err
    assert read_log(work / "s.h5").n == 3000 and temps(work) == []


@pytest.mark.parametrize("extra, expect", [
    (["--workers", "100000000"], "FCLS_MEMORY_LIMIT"),
    (["--workers", "0"], "--workers: must be >= 1"),
    (["--scheduler", "local:100000000"], "FCLS_MEMORY_LIMIT"),
    (["--workers", "2", "--scheduler", "local:2"], "give one"),
])
def test_sweep_workers_are_bounded(work, extra, expect):
    """``sweep --workers 100000000`` (the reviewer's case) started processes until the
    machine stopped (3,340 when it was killed after 300 s), and left the study directory:
    the workers' memory is estimated against the limit first, exit 2, nothing written."""
    run_case("values", work, ["sweep", "-o", "st", "--compensator", "coulomb", "--grid",
                              "compensator.tanh_gain=10", *extra], (), ["st"], (2,), expect)


def test_a_sweep_spec_whose_scenario_is_not_tables(work):
    """``scenario = 5`` (held-out trial IV): "internal error: TypeError: 'int' object is
    not iterable". Refused naming the key, exit 2, nothing written."""
    (work / "s.toml").write_text('compensators = ["coulomb"]\nscenario = 5\n[base]\n'
                                 'duration = 1.0\n')
    run_case("spec_values", work, ["sweep", "s.toml", "-o", "st", "--workers", "1"],
             ["s.toml"], ["st"], (2,), "scenario must be [[scenario]] tables")


@pytest.mark.parametrize("command", [["info"], ["report", "-o", "r.html"],
                                     ["identify", "-o", "p.toml"]])
def test_a_small_log_that_declares_a_huge_length(work, command):
    """A 25-kB log whose signals declare 3e8 samples each (sparse compressed chunks):
    info and report ran out of memory ("fcls: error: out of memory", naming nothing).
    Refused before any of it is read, with the estimate, exit 2 (held-out trial IV)."""
    import h5py

    with h5py.File(work / "a.h5", "r") as src, h5py.File(work / "big.h5", "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        g = dst.create_group("signals")
        for name, ds in src["signals"].items():
            d = g.create_dataset(name, shape=(300_000_000,), dtype="f8", chunks=(65536,),
                                 compression="gzip")
            d.attrs["units"] = ds.attrs["units"]
    outs = [a for a in command[1:] if a.endswith((".html", ".toml"))]
    run_case("memory_limits", work, [command[0], "big.h5", *command[1:]], ["big.h5"], outs,
             (2,), "as declared) would need about")


def test_a_label_with_a_control_character(work):
    """``--compensator $'a\\nb=coulomb'`` wrote ``out/a<newline>b.h5`` and split the
    summary line (held-out trial IV): a label names a file and a table cell."""
    run_case("option_values", work, ["compensate", "a.h5", "--compensator", "a\nb=coulomb",
                                     "-o", "out"], ["a.h5"], ["out"], (2,), "invalid label")


# -- held-out trial V (session 8) -------------------------------------------------------

def _sweep_spec(work, body):
    (work / "s.toml").write_text('compensators = ["coulomb"]\n[base]\nduration = 2.0\n' + body)
    return "s.toml"


@pytest.mark.parametrize("args, body", [
    (["--random", "1000000000000"], ""),
    (["--range", "compensator.margin=0:4:5", "--random", "1000000"], ""),
    (["--plants", "10000000000", "--params", "p.toml"], ""),
    ([], "[plants]\nn = 1000000000000\nparams = \"p.toml\"\n"),
    ([], '[range]\n"compensator.margin" = "0:4:1000000000"\n'),
    ([], '[grid]\n"compensator.tanh_gain" = [' + ", ".join(str(i + 1) for i in range(3000))
     + ']\n"compensator.margin" = [' + ", ".join(str(i % 8) for i in range(3000)) + "]\n"),
])
def test_a_sweep_too_large_for_memory_is_refused_with_its_estimate(work, args, body):
    """Trial V: a sweep of 10^12 random settings, 10^10 plant draws, a range of 10^9
    values or a 3000 x 3000 grid ran silently until killed: its point table is
    estimated from the spec's sizes alone, before any point is made."""
    (work / "p.toml").write_text("[plant]\nJ = 7.9e-6\n[uncertainty]\nJ = 1e-7\n")
    spec = _sweep_spec(work, body)
    run_case("sweep_size", work, ["sweep", spec, "-o", "st", "--workers", "1", *args],
             [spec, "p.toml"], ["st"], (2,), "(FCLS_MAX_POINTS sets it)")
    # and the memory estimate, where the limit on points is raised
    run_case("sweep_size", work, ["sweep", spec, "-o", "st", "--workers", "1", *args],
             [spec, "p.toml"], ["st"], (2,), "points (4096 bytes each) would need about",
             env={"FCLS_MAX_POINTS": str(10**15), "FCLS_MEMORY_LIMIT": "1G"})


def test_a_swept_key_given_a_non_value_is_refused(work):
    """``--grid run.duration=1,2 --set run.duration=nan`` ran: the grid overrides the
    value, but a value that is none is refused, never ignored (trial V)."""
    run_case("sweep_size", work, ["sweep", "-o", "st", "--compensator", "coulomb",
                                  "--grid", "run.duration=1,2", "--set", "run.duration=nan"],
             [], ["st"], (2,), "run.duration")


@pytest.mark.parametrize("value", ["abc", "1e20", "99999999999999999999", "-5", "１"])
def test_a_source_date_epoch_that_is_no_time(work, value):
    """A ``SOURCE_DATE_EPOCH`` that is not whole seconds ended in an internal error
    after the run (trial V): refused before any work, exit 2, the variable named."""
    run_case("environment", work, ["simulate", "--duration", "1", "-o", "s.h5"], [],
             ["s.h5"], (2,), "SOURCE_DATE_EPOCH", env={"SOURCE_DATE_EPOCH": value})


def test_assumed_levels_that_are_not_physical(work):
    """``--assume Fs=1e-3 --assume Fc=2e-3`` wrote a [plant] with Fs < Fc (trial V)."""
    run_case("values", work, ["identify", "a.h5", "-o", "p.toml", "--assume", "Fs=1e-3",
                              "--assume", "Fc=2e-3"], ["a.h5"], ["p.toml"], (2,),
             "need Fs >= Fc")


def test_report_resamples_bounded_and_a_window_longer_than_the_log(work):
    """``--resamples 10^12`` and ``--post 1e9`` on a 3-s log ran out of memory
    (exit 1, "out of memory"; trial V): the first is refused with its bound, the second
    measures no reversal (none has a whole window in the log) and says so."""
    run_case("values", work, ["report", "a.h5", "-o", "r.html", "--resamples",
                              "1000000000000"], ["a.h5"], ["r.html"], (2,), "<= 1e+06")
    run_case("values", work, ["report", "a.h5", "-o", "r.html", "--post", "1e9"],
             ["a.h5"], ["r.html"], (0,))
    assert "no complete reversal window" in Path("r.html").read_text()


def test_version_and_help_on_a_full_stdout(work):
    """``fcls --version > /dev/full`` printed a 34-line traceback (trial V)."""
    for argv in (["--version"], ["--help"], ["simulate", "--help"]):
        with open("/dev/full", "w") as full:
            r, err = run_process("stdout_full", work, argv, [], [], (1,),
                                 "standard output: No space left on device", stdout=full)


def test_a_signal_after_the_command_ended_changes_nothing(work):
    """A SIGTERM or SIGHUP arriving after the last rename, while Python shuts down, ended
    the process by the signal (status 143, 129) with its outputs whole (trial V): once
    the command has ended, a signal ends the process at once with the command's status
    (here 0, its output complete), also where the exit itself is slow."""
    code = ("import atexit, os, signal, sys, time\n"
            "def late():\n"
            "    os.kill(os.getpid(), signal.SIGTERM); os.kill(os.getpid(), signal.SIGHUP)\n"
            "    time.sleep(120)  # a slow exit (a cluster closing): cut short, not waited\n"
            "atexit.register(late)\n"
            "sys.argv = ['fcls', 'simulate', '--duration', '1', '-o', 's.h5']\n"
            "from fcls_cli.launch import entry\n"
            "entry()\n")
    obs = Observer(work, [], ["s.h5"])
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], cwd=work, env=fcls_env(),
                       capture_output=True, timeout=300)
    assert time.monotonic() - t0 < 100  # the signal ended the 120-s exit at once
    err = r.stderr.decode("utf-8", "replace")
    record(obs.finish("signals", ["simulate (signals at exit)"], r.returncode, err, "",
                      (0,), None))
    assert r.returncode == 0 and err == "", err
    assert read_log(work / "s.h5").n == 1000


def test_the_interpreter_teardown_is_skipped_after_the_command(work):
    """After the ``atexit`` work Python 3.11 restores the default signal actions and
    tears the modules down (0.7-0.9 s after a ``report``): a SIGTERM there ended the
    process by the signal, status 143 (24 of 24 tries, a helper's held-out run). The
    program now ends with ``os._exit`` once its ``atexit`` work is done, so a module's
    finaliser that would signal the process in the teardown never runs: status 0."""
    code = ("import os, signal, sys\n"
            "class Late:\n"
            "    def __del__(self):  # runs only in the interpreter's teardown\n"
            "        os.kill(os.getpid(), signal.SIGTERM)\n"
            "late = Late()\n"
            "sys.argv = ['fcls', 'simulate', '--duration', '1', '-o', 's.h5']\n"
            "from fcls_cli.launch import entry\n"
            "entry()\n")
    obs = Observer(work, [], ["s.h5"])
    r = subprocess.run([sys.executable, "-c", code], cwd=work, env=fcls_env(),
                       capture_output=True, timeout=300)
    err = r.stderr.decode("utf-8", "replace")
    record(obs.finish("signals", ["simulate (signal in the teardown)"], r.returncode, err,
                      "", (0,), None))
    assert r.returncode == 0 and err == "", (r.returncode, err)
    assert read_log(work / "s.h5").n == 1000


def test_hostile_tally(tmp_path):
    """The counts, from every case's recorded observation (run last in this module):
    written to ``FCLS_RELIABILITY_JSON`` (key ``hostile``, with each case), and every
    case clean (an unclean one fails its own test and shows here in ``unclean`` and in
    the counter of its problem)."""
    summary = Path(os.environ.get("FCLS_RELIABILITY_JSON", tmp_path / "reliability.json"))
    data = json.loads(summary.read_text()) if summary.exists() else {}
    counts = tally(CASES)
    data["hostile"] = {**counts, "cases_observed": [c.record() for c in CASES]}
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(data, indent=1, sort_keys=True))
    print(json.dumps({k: v for k, v in counts.items() if k != "classes"}, sort_keys=True))
    assert counts["cases"] >= 100, counts
    assert counts["unclean"] == 0 and counts["clean"] == counts["cases"], [
        c.record() for c in CASES if not c.clean]


def test_a_signal_while_the_program_starts_is_an_interruption(work):
    """A Ctrl-C while the command line is still being imported (most of a second: click,
    numpy, h5py, numba) raised KeyboardInterrupt inside an import, a traceback (held-out
    trial V, ``simulate`` signalled at 0.8 s). The entry point routes the signals before
    it imports anything heavy: the signal, sent here before the import starts, ends the
    program as an interruption does (exit 1, "Aborted!", nothing written)."""
    code = ("import os, signal, sys\n"
            "from fcls_cli.launch import route_signals\n"
            "route_signals()\n"
            "os.kill(os.getpid(), signal.SIGINT)\n"
            "sys.argv = ['fcls', 'simulate', '--duration', '1', '-o', 's.h5']\n"
            "from fcls_cli.launch import entry\n"
            "entry()\n")
    for sig in ("SIGINT", "SIGTERM", "SIGHUP"):
        obs = Observer(work, [], ["s.h5"])
        r = subprocess.run([sys.executable, "-c", code.replace("SIGINT", sig)], cwd=work,
                           env=fcls_env(), capture_output=True, timeout=300)
        err = r.stderr.decode("utf-8", "replace")
        record(obs.finish("signals", [f"simulate ({sig} at start-up)"], r.returncode, err,
                          "", (1,), "Aborted!", one_line=False))
        assert (r.returncode, err) == (1, "Aborted!\n"), (sig, r.returncode, err)
        assert not list(work.glob("*s.h5*"))


@pytest.mark.parametrize("delay", [0.3, 0.6, 1.0])
def test_ctrl_c_at_any_moment_of_the_start_ends_cleanly(work, delay):
    """The real program (``python -m fcls_cli``) interrupted early, in its imports or its
    first work: exit 1, one line on stderr, no traceback, nothing under the output's name.
    (Before about 0.1 s the interpreter itself is starting and importing the package's
    ``__init__`` (40 ms measured): a signal there has Python's own default.)"""
    p = subprocess.Popen([sys.executable, "-m", "fcls_cli", "simulate", "--duration", "300",
                          "-o", "s.h5"], cwd=work, env=fcls_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=300)
    err = err.decode("utf-8", "replace")
    assert "Traceback" not in err, err
    if p.returncode == 0:  # a fast machine finished first: the whole log, nothing said
        assert err == "" and read_log(work / "s.h5").n == 300_000
        return
    assert p.returncode == 1 and err.strip() == "Aborted!", (p.returncode, err)
    assert not list(work.glob("*s.h5*"))
