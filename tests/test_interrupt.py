"""Ctrl-C and SIGTERM that land while an output is being written, or while it is renamed.

Each test starts a real ``fcls`` process, polls (every 2 ms) until the output's temporary
file exists (``.NAME.PID.tmp`` beside the target, log.py's ``atomic_output``; compensate's
``.NAME.PID.part`` stages are written through it too), and only then sends the signal,
so there is a partial file on disk when it lands. Then: the exit status the README gives
for an interruption (1), one line on stderr (``Aborted!``; click writes an empty line
before it, which is not counted), nothing under the target name, no temporary file left,
and a rerun succeeds.

How long a temporary file lives (measured on the loaded 2-core machine): ``simulate
--duration 600`` 0.95 s (after 4.7 s), ``compensate`` of a 600-s log 1.4 s per replay
(after 3.7 s); the report's HTML and identify's TOML are written in milliseconds, too
short to signal into reliably. So the fast tests run ``tests/slow_io.py``, which is
``fcls`` with each temporary write paused half-way (text: half the bytes on disk; HDF5:
the file still open) for ``WRITE_DELAY`` s, on small inputs, and signal once the temporary
file exists and the pause has begun: every command and signal, deterministically. The
slow tests signal into the real, unpaused writes of long runs (simulate, compensate,
import), at whatever point of the write the poll finds the file.

Seen once (fast suite, compensate, SIGINT while a small replay log was being written by
h5py, before the pause existed): exit 1 with ``fcls: error: internal error: TypeError:
Operation not defined for data type class`` instead of ``Aborted!`` (not reproduced in 12
further tries): the KeyboardInterrupt apparently raised inside an h5py call came out as
h5py's TypeError. The one-line rule and "nothing written" held.

The final rename: ``slow_io.py`` pauses in ``os.replace`` onto a final name and creates a
mark file first; the test polls for the mark and signals while the process is between
the last interruption check and the rename (or, ``after``, just after the first rename of
several: the commit puts back what it had done, so nothing is left either). The command's
summary is printed before its commit, so there it is on stdout: the exit status (1) and
the files are what count.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.log import read_log
from fcls_cli.loop import simulate
from tests.conftest import make_config

ROOT = Path(__file__).resolve().parents[1]
FCLS = [sys.executable, "-m", "fcls_cli"]
SLOW_IO = [sys.executable, str(ROOT / "tests" / "slow_io.py")]
WRITE_DELAY = 1.0  # s that a temporary write stays half-done (or a rename waits) under slow_io.py
SIGNALS = [signal.SIGINT, signal.SIGTERM]
MAPPING = ('[import]\nrate_hz = 1000.0\n[columns]\nt = "time"\nx_m = "position"\n'
           'v_m = "tacho"\nu = "current"\n[plant]\nKm = 0.16\n')


def temps(directory):
    """Temporary files the tool would leave (``.NAME.PID.tmp``, ``.NAME.PID.part``)."""
    return sorted(p for p in Path(directory).rglob(".*") if p.is_file())


def env(**extra):
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, **{k: str(v) for k, v in extra.items()}}


def signal_when(argv, cwd, sig, ready, environ=None, timeout=600, **popen):
    """Run ``argv``; poll until ``ready()``, send ``sig``; return rc, stdout, stderr, seconds.

    Fails if the process ends before ``ready()`` (the signal would land on nothing).
    ``popen``: more arguments of :class:`subprocess.Popen` (``preexec_fn``).
    """
    out, err = cwd.parent / f"{cwd.name}.out", cwd.parent / f"{cwd.name}.err"
    with out.open("wb") as fo, err.open("wb") as fe:
        proc = subprocess.Popen(argv, cwd=cwd, stdout=fo, stderr=fe, env=environ or env(),
                                **popen)
        t0 = time.perf_counter()
        while not ready():
            if proc.poll() is not None:
                pytest.fail(f"{argv[2:]} ended (exit {proc.returncode}) before the moment to "
                            f"signal: {err.read_text()}")
            if time.perf_counter() - t0 > timeout:
                proc.kill()
                pytest.fail(f"{argv[2:]}: nothing to signal after {timeout} s")
            time.sleep(0.002)
        seen = time.perf_counter() - t0
        proc.send_signal(sig)
        print(f"{' '.join(map(str, argv[2:4]))}: signalled {sig!r} at {seen:.2f} s")
        rc = proc.wait(timeout=120)
    return rc, out.read_text(), err.read_text(), seen


def assert_interrupted(rc, stdout, stderr, in_commit=False):
    """Exit 1, ``Aborted!`` alone; no summary on stdout, but for a signal in the commit
    (``in_commit``): the summary is printed before the outputs are put in place."""
    assert rc == 1, (rc, stdout, stderr)
    assert [line for line in stderr.splitlines() if line.strip()] == ["Aborted!"], stderr
    if not in_commit:
        assert "wrote" not in stdout, stdout


def cli(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Small inputs: a 3-s run, a 5-s exp_torque log, a rig export and its mapping."""
    d = tmp_path_factory.mktemp("inputs")
    run = simulate(make_config("run.duration=3"))
    run.to_hdf5(d / "run.h5")
    simulate(make_config("run.duration=5", reference="exp_torque")).to_hdf5(d / "exp.h5")
    s = run.signals
    rows = np.column_stack([s["t"], s["x_m"], s["v_m"], s["u"]])
    np.savetxt(d / "rig.csv", rows, delimiter=",", header="time,position,tacho,current",
               comments="")
    (d / "rig.toml").write_text(MAPPING)
    return d


def command(name, d):
    """(arguments, every path the command writes), run in a fresh working directory."""
    return {
        "simulate": (["simulate", "--duration", "3", "-o", "s.h5"], ["s.h5"]),
        "compensate": (["compensate", d / "run.h5", "--compensator", "coulomb", "-o", "rep"],
                       ["rep"]),
        "report": (["report", d / "run.h5", "-o", "r.html", "--json", "m.json"],
                   ["r.html", "m.json"]),
        "identify": (["identify", d / "exp.h5", "-o", "p.toml", "--report", "id.html"],
                     ["p.toml", "id.html"]),
        "import": (["import", d / "rig.csv", "--mapping", d / "rig.toml", "-o", "imp.h5"],
                   ["imp.h5"]),
    }[name]


def assert_nothing_written(work, targets):
    for t in targets:
        p = work / t
        assert not p.exists() or (p.is_dir() and not any(p.iterdir())), p
    assert temps(work) == []


@pytest.mark.parametrize("sig", SIGNALS, ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("name", ["simulate", "compensate", "report", "import",
                                  pytest.param("identify", marks=pytest.mark.slow)])
def test_signal_while_the_output_is_written(inputs, tmp_path, monkeypatch, name, sig):
    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    args, targets = command(name, inputs)
    argv = SLOW_IO + [str(a) for a in args]
    # the temporary file exists and the write is inside slow_io's pause: the signal lands
    # there, not at a random point of the (short) real write (those: the slow tests below)
    rc, out, err, seen = signal_when(
        argv, work, sig, lambda: temps(work) != [] and (mark / "writing").exists(),
        env(FCLS_TEST_WRITE_DELAY=WRITE_DELAY, FCLS_TEST_WRITE_MARK=mark))
    assert_interrupted(rc, out, err)
    assert_nothing_written(work, targets)
    monkeypatch.chdir(work)  # a rerun, in this process, writes every output
    cli(*args)
    assert all((work / t).exists() for t in targets)


@pytest.mark.parametrize("sig", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_signal_before_the_final_rename(inputs, tmp_path, monkeypatch, sig):
    """Signalled after the last interruption check, in ``os.replace`` before the rename."""
    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    args, targets = command("simulate", inputs)
    rc, out, err, seen = signal_when(
        SLOW_IO + args, work, sig, lambda: (mark / "renaming").exists(),
        env(FCLS_TEST_RENAME_DELAY=WRITE_DELAY, FCLS_TEST_RENAME_MARK=mark))
    assert_interrupted(rc, out, err, in_commit=True)
    assert_nothing_written(work, targets)
    monkeypatch.chdir(work)
    cli(*args)
    assert read_log(work / "s.h5").n == 3000


def test_signal_just_after_the_final_rename(inputs, tmp_path):
    """One output, renamed, then the signal: the output is whole, no temporary file."""
    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    args, _ = command("simulate", inputs)
    rc, out, err, _ = signal_when(
        SLOW_IO + args, work, signal.SIGTERM, lambda: (mark / "renaming").exists(),
        env(FCLS_TEST_RENAME_DELAY=WRITE_DELAY, FCLS_TEST_RENAME_MARK=mark,
            FCLS_TEST_RENAME_AFTER=1))
    assert_interrupted(rc, out, err, in_commit=True)
    assert read_log(work / "s.h5").n == 3000 and temps(work) == []


# Several outputs renamed one by one: all or nothing. A signal before the first final
# rename leaves nothing; one just after the first of several renames is rolled back by
# the output layer's commit (the names it created removed, the files it replaced put
# back from their ``.NAME.PID.old`` hard links), so it leaves nothing either (these were
# strict xfails, PARTIAL_SET, until the rollback).
@pytest.mark.parametrize("name, after", [
    ("compensate", False),
    ("compensate", True),
    ("report", False),
    ("report", True),
    ("identify", False),
    pytest.param("identify", True, marks=pytest.mark.slow),
])
def test_signal_during_the_renames_of_several_outputs(inputs, tmp_path, name, after):
    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    args, targets = command(name, inputs)
    extra = {"FCLS_TEST_RENAME_AFTER": 1} if after else {}
    rc, out, err, _ = signal_when(
        SLOW_IO + [str(a) for a in args], work, signal.SIGINT,
        lambda: (mark / "renaming").exists(),
        env(FCLS_TEST_RENAME_DELAY=WRITE_DELAY, FCLS_TEST_RENAME_MARK=mark, **extra))
    assert_interrupted(rc, out, err, in_commit=True)
    assert temps(work) == []
    assert_nothing_written(work, targets)


@pytest.mark.parametrize("sig", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_signal_after_the_first_forced_rename_puts_the_old_files_back(inputs, tmp_path,
                                                                      sig):
    """``--force`` over existing outputs, the signal just after the first is replaced:
    both keep their old bytes (the replaced one restored from its backup), no backup or
    temporary file is left."""
    work, mark = tmp_path / "work", tmp_path / "mark"
    work.mkdir()
    mark.mkdir()
    args, targets = command("report", inputs)
    for t in targets:
        (work / t).write_text(f"old {t}\n")
    rc, out, err, _ = signal_when(
        SLOW_IO + [str(a) for a in args] + ["--force"], work, sig,
        lambda: (mark / "renaming").exists(),
        env(FCLS_TEST_RENAME_DELAY=WRITE_DELAY, FCLS_TEST_RENAME_MARK=mark,
            FCLS_TEST_RENAME_AFTER=1))
    assert_interrupted(rc, out, err, in_commit=True)
    assert {t: (work / t).read_text() for t in targets} == {t: f"old {t}\n" for t in targets}
    assert sorted(p.name for p in work.iterdir()) == sorted(targets)


# The real writes, unpaused: long runs whose temporary file lives long enough (about 1 s
# for 600,000 samples here) to poll for it and signal into it.
@pytest.fixture(scope="module")
def long_inputs(tmp_path_factory):
    from scipy.io import savemat

    d = tmp_path_factory.mktemp("long")
    run = simulate(make_config("run.duration=600"))
    run.to_hdf5(d / "long.h5")
    s = run.signals
    savemat(d / "rig.mat", {"data": np.column_stack([s["t"], s["x_m"], s["v_m"], s["u"]])})
    (d / "mat.toml").write_text(MAPPING.replace('"time"', '"data:0"').replace(
        '"position"', '"data:1"').replace('"tacho"', '"data:2"').replace('"current"',
                                                                         '"data:3"'))
    return d


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("name", ["simulate", "compensate", "import"])
def test_signal_into_a_real_long_write(long_inputs, tmp_path, monkeypatch, name, sig):
    d = long_inputs
    args, targets = {
        "simulate": (["simulate", "--duration", "600", "-o", "s.h5"], ["s.h5"]),
        "compensate": (["compensate", d / "long.h5", "--compensator", "coulomb", "-o", "rep"],
                       ["rep"]),
        "import": (["import", d / "rig.mat", "--mapping", d / "mat.toml", "-o", "imp.h5"],
                   ["imp.h5"]),
    }[name]
    work = tmp_path / "work"
    work.mkdir()
    rc, out, err, seen = signal_when(FCLS + [str(a) for a in args], work, sig,
                                     lambda: temps(work) != [])
    assert_interrupted(rc, out, err)
    assert_nothing_written(work, targets)
    monkeypatch.chdir(work)
    cli(*args)
    assert all((work / t).exists() for t in targets)


def test_a_signal_inside_an_hdf5_write_is_raised_after_it(monkeypatch):
    """Inside ``interrupt.deferred()`` (every HDF5 write) a signal only sets the flag; the
    KeyboardInterrupt follows when the block ends. Raised inside HDF5's file callbacks it
    crashed the library (a held-out trial: SIGTERM 3.6 s into `simulate --duration 600`,
    while the log was written: exit 139 after 20-90 lines of h5py tracebacks)."""
    import signal as _signal

    from fcls_cli import interrupt

    monkeypatch.setattr(interrupt, "_requested", False)  # restored after the test
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with interrupt.deferred():
            with interrupt.deferred():  # nested: raised only when the outer block ends
                interrupt._handler(_signal.SIGTERM, None)
                reached.append("inner")
            reached.append("outer")
    assert reached == ["inner", "outer"]
    with pytest.raises(KeyboardInterrupt):  # outside a deferred block: at once
        interrupt._handler(_signal.SIGTERM, None)
