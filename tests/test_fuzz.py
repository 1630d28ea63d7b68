"""Damaged logs through every subcommand that reads logs (issue: reliability).

Each case is a valid small log damaged one way (not HDF5, empty, truncated, missing
items, wrong dtypes and shapes, mismatched lengths, NaN/inf, bad time, unknown
version or units, absurd attributes, very long and non-ASCII titles). Every command
must end either cleanly (exit 0) or with one line naming the file and exit 1: no
traceback, no internal error, no hang, and the input unchanged.

``FCLS_FUZZ_EXAMPLES`` sets the cases per subcommand (the slow run: 1,000).
"""

import hashlib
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

FAST = 25
SLOW = int(os.environ.get("FCLS_FUZZ_EXAMPLES", "1000"))
TALLY = {}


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


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_case(command, ops, bases, workdir):
    base = bases["exp" if command == "identify" else "sine"]
    workdir.mkdir(parents=True, exist_ok=True)
    for p in workdir.iterdir():
        if p.is_dir():
            for q in p.iterdir():
                q.unlink()
            p.rmdir()
        else:
            p.unlink()
    log = workdir / "damaged.h5"
    damage(ops, base, log)
    before = _sha(log)
    args = {
        "info": ["info", str(log)],
        "compensate": ["compensate", str(log), "-o", str(workdir / "rep"), "--compensator",
                       "coulomb", "--train-periods", "0"],
        "report": ["report", str(log), "-o", str(workdir / "r.html")],
        "identify": ["identify", str(log), "-o", str(workdir / "p.toml")],
        "simulate": ["simulate", "--reference", "log", "--set", f"reference.file={log}",
                     "--duration", "2", "-o", str(workdir / "s.h5")],
    }[command]
    result = CliRunner().invoke(main, args)
    out = result.output
    assert _sha(log) == before, "the input was modified"
    assert "Traceback" not in out and "internal error" not in out, out
    assert result.exit_code in (0, 1), (result.exit_code, out)
    if result.exit_code == 1:
        assert out.count("\n") == 1 and str(log) in out, out
        leftovers = [p.name for p in workdir.rglob("*") if p.is_file() and p != log]
        assert leftovers == [], leftovers  # nothing written on error
    tally = TALLY.setdefault(command, {"cases": 0, "clean": 0, "errors": 0, "ok": 0,
                                       "inputs_changed": 0})
    tally["cases"] += 1
    tally["clean"] += 1
    tally["errors" if result.exit_code else "ok"] += 1


COMMANDS = ["info", "simulate", "compensate", "report", "identify"]


def fuzz(command, examples, bases, workdir):
    """Run ``examples`` seeded damage cases through ``command``."""
    @settings(max_examples=examples, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(DAMAGE)
    def check(ops):
        run_case(command, ops, bases, workdir)

    check()


@pytest.mark.parametrize("command", COMMANDS)
def test_damaged_logs_fast(command, bases, tmp_path):
    fuzz(command, FAST, bases, tmp_path / "w")


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_damaged_logs_slow(command, bases, tmp_path):
    TALLY.pop(command, None)
    fuzz(command, SLOW, bases, tmp_path / "w")
    summary = Path(os.environ.get("FCLS_RELIABILITY_JSON", tmp_path / "reliability.json"))
    data = json.loads(summary.read_text()) if summary.exists() else {}
    data[command] = TALLY[command]
    summary.write_text(json.dumps(data, indent=1, sort_keys=True))
    assert TALLY[command]["cases"] >= min(SLOW, 1000)
