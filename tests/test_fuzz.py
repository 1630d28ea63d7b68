"""Damaged logs through every subcommand that reads logs (issue: reliability).

Each case is a valid small log damaged one way (not HDF5, empty, truncated, missing
items, wrong dtypes and shapes, mismatched lengths, NaN/inf, bad time, unknown
version or units, absurd attributes, very long and non-ASCII titles). Every command
must end either cleanly (exit 0, only its own outputs written, every ``.h5`` of them a
log the reader accepts) or with one line on stderr naming the file and exit 1 (damage
no reader may accept, ``MUST_FAIL``: exit 1 only): no traceback, no internal error, no
hang, nothing written on error, and the input's SHA-256 unchanged. What each case did
is observed and recorded (:mod:`tests.observe`); the tallies are counted from those
records, so an unclean case shows in them.

``FCLS_FUZZ_EXAMPLES`` sets the cases per subcommand (the slow run: 1,000).
"""

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcls_cli.cli import main
from fcls_cli.loop import simulate
from tests.conftest import make_config
from tests.observe import Observer, assert_clean, tally

FAST = 25
SLOW = int(os.environ.get("FCLS_FUZZ_EXAMPLES", "1000"))


def _base(path, reference, duration):
    simulate(make_config(f"run.duration={duration}", reference=reference),
             title="base").to_hdf5(path, created_utc="2000-01-01T00:00:00+00:00")
    return path.read_bytes()


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    d = tmp_path_factory.mktemp("bases")
    return {"sine": _base(d / "sine.h5", "sine", 4.0),
            "exp": _base(d / "exp.h5", "exp_torque", 1.0)}


DATASETS = ["signals/t", "signals/v_ref", "signals/x_m", "signals/v_m", "signals/u",
            "signals/u_fb", "signals/u_comp", "signals/x", "signals/friction"]


def damage(draw_ops, data, path):
    """Apply one drawn damage to the log bytes in ``data``, writing ``path``."""
    kind = draw_ops["kind"]
    if kind == "random":
        path.write_bytes(draw_ops["blob"])
        return
    if kind == "empty":
        path.write_bytes(b"")
        return
    if kind == "truncate":
        path.write_bytes(data[: int(draw_ops["frac"] * len(data))])
        return
    if kind == "flip":
        b = bytearray(data)
        i = int(draw_ops["frac"] * (len(b) - 1))
        b[i] ^= 0xFF
        path.write_bytes(bytes(b))
        return
    path.write_bytes(data)
    name = DATASETS[draw_ops["which"] % len(DATASETS)]
    with h5py.File(path, "r+") as f:
        if kind == "delete":
            target = [name, "signals", "compensator", "events"][draw_ops["which"] % 4]
            if target in f:
                del f[target]
        elif kind == "dtype":
            n = f[name].shape[0]
            del f[name]
            f.create_dataset(name, data=np.array(["x"] * n, dtype="S1"))
        elif kind == "shape":
            arr = f[name][()]
            del f[name]
            f.create_dataset(name, data=np.stack([arr, arr], axis=1)).attrs["units"] = "rad"
        elif kind == "length":
            arr = f[name][()]
            units = f[name].attrs.get("units", "")
            del f[name]
            f.create_dataset(name, data=arr[: max(1, len(arr) - 1 - draw_ops["which"])])
            f[name].attrs["units"] = units
        elif kind == "nonfinite":
            arr = f[name][()]
            arr[draw_ops["which"] % len(arr)] = [np.nan, np.inf, -np.inf][draw_ops["which"] % 3]
            f[name][...] = arr
        elif kind == "time":
            t = f["signals/t"][()]
            i = 1 + draw_ops["which"] % (len(t) - 2)
            t[i] = t[i - 1] - 1e-3 if draw_ops["which"] % 2 else t[i] + 3e-4
            f["signals/t"][...] = t
        elif kind == "attr":
            key, value = draw_ops["attr"]
            if value is None:
                del f.attrs[key]
            else:
                f.attrs[key] = value
        elif kind == "units":
            f[name].attrs["units"] = draw_ops["text"]
        elif kind == "title":
            f.attrs["title"] = draw_ops["text"] * draw_ops["repeat"]


ATTRS = st.sampled_from([
    ("fcls_format_version", 2), ("fcls_format_version", "one"), ("fcls_format_version", None),
    ("sample_rate_hz", -1000.0), ("sample_rate_hz", 0.0), ("sample_rate_hz", float("nan")),
    ("sample_rate_hz", "fast"), ("config", "{not json"), ("config", "[1, 2]"),
    ("config", None), ("source", "telepathy"), ("fcls_format", "csv"), ("source", None),
    ("sample_rate_hz", 500.0),
])
TEXT = st.text(alphabet=st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)),
               max_size=40)
DAMAGE = st.one_of(
    st.fixed_dictionaries({"kind": st.just("random"), "blob": st.binary(max_size=2048)}),
    st.fixed_dictionaries({"kind": st.just("empty")}),
    st.fixed_dictionaries({"kind": st.sampled_from(["truncate", "flip"]),
                           "frac": st.floats(0.0, 0.999)}),
    st.fixed_dictionaries({"kind": st.sampled_from(["delete", "dtype", "shape", "length",
                                                    "nonfinite", "time"]),
                           "which": st.integers(0, 10_000)}),
    st.fixed_dictionaries({"kind": st.just("attr"), "attr": ATTRS,
                           "which": st.just(0)}),
    st.fixed_dictionaries({"kind": st.just("units"), "text": TEXT, "which": st.integers(0, 50)}),
    st.fixed_dictionaries({"kind": st.just("title"), "text": TEXT.filter(bool),
                           "repeat": st.integers(1, 3000), "which": st.just(0)}),
)


# what each command may write on exit 0 (relative to the case's directory, its cwd)
OUTS = {"info": [], "compensate": ["rep"], "report": ["r.html"], "identify": ["p.toml"],
        "simulate": ["s.h5"]}
# damage no reader may accept: not HDF5, a non-finite sample, a signal of the wrong dtype,
# shape or length (every signal is validated, loaded or not)
MUST_FAIL = {"random", "empty", "nonfinite", "dtype", "shape", "length"}
CASES = []  # every case's observation (tests.observe.Case)


def run_case(command, ops, bases, workdir):
    """One damaged log through ``command`` in ``workdir`` (the cwd: every path relative,
    so a case's arguments and outputs do not depend on where the suite runs), observed
    and recorded (:mod:`tests.observe`), then checked."""
    base = bases["exp" if command == "identify" else "sine"]
    for p in workdir.iterdir():
        if p.is_dir():
            for q in p.iterdir():
                q.unlink()
            p.rmdir()
        else:
            p.unlink()
    damage(ops, base, workdir / "damaged.h5")
    args = {
        "info": ["info", "damaged.h5"],
        "compensate": ["compensate", "damaged.h5", "-o", "rep", "--compensator", "coulomb",
                       "--train-periods", "0"],
        "report": ["report", "damaged.h5", "-o", "r.html"],
        "identify": ["identify", "damaged.h5", "-o", "p.toml"],
        "simulate": ["simulate", "--reference", "log", "--set", "reference.file=damaged.h5",
                     "--duration", "2", "-o", "s.h5"],
    }[command]
    obs = Observer(workdir, inputs=["damaged.h5"], outs=OUTS[command])
    result = CliRunner().invoke(main, args)
    codes = (1,) if ops["kind"] in MUST_FAIL else (0, 1)
    case = obs.finish(command, args, result.exit_code, result.stderr, result.output, codes,
                      expect="damaged.h5" if result.exit_code else None)
    case.detail = {"damage": ops["kind"], "sha256": obs.input_sha[workdir / "damaged.h5"]}
    CASES.append(case)
    assert_clean(case)


def fuzz_tally(command):
    """The counts of ``command``'s recorded cases, and per damage kind."""
    cases = [c for c in CASES if c.kind == command]
    counts = tally(cases)["classes"].get(command, tally([]))
    counts.pop("classes", None)
    by = {}
    for c in cases:
        d = by.setdefault(c.detail["damage"], {"cases": 0, "exit_ok": 0, "exit_data": 0,
                                               "unclean": 0})
        d["cases"] += 1
        d["exit_ok"] += c.exit_code == 0
        d["exit_data"] += c.exit_code == 1
        d["unclean"] += not c.clean
    counts["by_damage"] = dict(sorted(by.items()))
    return counts


COMMANDS = ["info", "simulate", "compensate", "report", "identify"]


def fuzz(command, examples, bases, workdir):
    """Run ``examples`` seeded damage cases through ``command``; return its tally."""
    CASES[:] = [c for c in CASES if c.kind != command]

    @settings(max_examples=examples, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(DAMAGE)
    def check(ops):
        run_case(command, ops, bases, workdir)

    check()
    return fuzz_tally(command)


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    d = tmp_path / "w"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


@pytest.mark.parametrize("command", COMMANDS)
def test_damaged_logs_fast(command, bases, workdir):
    counts = fuzz(command, FAST, bases, workdir)
    assert counts["cases"] >= FAST and counts["unclean"] == 0, counts
    assert counts["clean"] == counts["cases"] == counts["exit_ok"] + counts["exit_data"]


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_damaged_logs_slow(command, bases, workdir, tmp_path):
    counts = fuzz(command, SLOW, bases, workdir)
    summary = Path(os.environ.get("FCLS_RELIABILITY_JSON", tmp_path / "reliability.json"))
    data = json.loads(summary.read_text()) if summary.exists() else {}
    data[command] = {**counts, "cases_observed": [c.record() for c in CASES
                                                  if c.kind == command]}
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(data, indent=1, sort_keys=True))
    assert counts["cases"] >= min(SLOW, 1000) and counts["unclean"] == 0, counts
    assert counts["clean"] == counts["cases"]


def test_bases_do_not_depend_on_the_directory(tmp_path, bases):
    """The damaged cases are byte-identical from run to run: the base logs are seeded,
    timestamped with a fixed date and hold no path (written again elsewhere: the same
    bytes)."""
    other = tmp_path / "elsewhere" / "deeper"
    other.mkdir(parents=True)
    assert _base(other / "x.h5", "sine", 4.0) == bases["sine"]
    assert _base(other / "y.h5", "exp_torque", 1.0) == bases["exp"]
