"""The HDF5 log: round trip (property test), validation messages, atomic writes."""

import json

import h5py
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fcls_cli.errors import DataError
from fcls_cli.log import Log, read_log, write_log
from fcls_cli.loop import simulate
from tests.conftest import make_config

REQ = ("v_ref", "x_m", "v_m", "u", "u_fb", "u_comp")


def make_log(n, values, title="t", source="simulation"):
    t = np.arange(n) / 1000.0
    signals = {"t": t}
    for i, name in enumerate(REQ):
        signals[name] = values[i % len(values)] * np.ones(n) + i
    return Log(attrs={"source": source, "sample_rate_hz": 1000.0, "producer": "test",
                      "title": title, "compensator": "none",
                      "config": json.dumps({"seed": 1})},
               signals=signals, units={"t": "s", "v_ref": "rad/s", "x_m": "rad",
                                       "v_m": "rad/s", "u": "V", "u_fb": "V", "u_comp": "V"},
               traces={"a_hat": np.linspace(0, 1, n)}, trace_units={"a_hat": "V"},
               state={"w": np.arange(5.0)}, events=[{"t": 0.5, "reason": "x"}])


@given(st.integers(2, 3000),
       st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=6),
       st.text(st.characters(blacklist_characters="\x00"), max_size=200))
def test_round_trip(tmp_path_factory, n, values, title):
    path = tmp_path_factory.mktemp("rt") / "log.h5"
    log = make_log(n, values, title)
    write_log(log, path, created_utc="2000-01-01T00:00:00+00:00")
    back = read_log(path)
    assert back.attrs["title"] == title
    for name, data in log.signals.items():
        np.testing.assert_array_equal(back.signals[name], data)
        assert back.units[name] == log.units[name]
    np.testing.assert_array_equal(back.traces["a_hat"], log.traces["a_hat"])
    np.testing.assert_array_equal(back.state["w"], log.state["w"])
    assert back.events == log.events


def test_simulation_round_trip_and_determinism(tmp_path):
    cfg = make_config("run.duration=2")
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    simulate(cfg).to_hdf5(a, created_utc="2000-01-01T00:00:00+00:00")
    simulate(cfg).to_hdf5(b, created_utc="2000-01-01T00:00:00+00:00")
    assert a.read_bytes() == b.read_bytes()  # same command and seed: the same bytes
    log = read_log(a)
    assert log.config["plant"]["J"] == cfg["plant"]["J"]
    assert {"x", "v", "z", "friction"} <= set(log.signals)
    assert log.units["friction"] == "N m"


def _damage(tmp_path, fn):
    path = tmp_path / "bad.h5"
    write_log(make_log(100, [1.0]), path)
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


@pytest.mark.parametrize("damage, message", [
    (lambda f: f.attrs.__setitem__("fcls_format_version", 99), "fcls_format_version 99"),
    (lambda f: f.attrs.__setitem__("sample_rate_hz", -5.0), "sample_rate_hz"),
    (lambda f: f.attrs.__setitem__("config", "{not json"), "config attribute is not JSON"),
    (lambda f: f.__delitem__("signals/v_m"), "/signals/v_m missing"),
    (lambda f: f["signals/u"].attrs.__setitem__("units", "furlongs"), "units 'furlongs'"),
    (lambda f: f["signals/t"].__setitem__(slice(50, 51), 7.0), "not increasing"),
    (lambda f: f["signals/v_ref"].__setitem__(slice(3, 4), np.nan), "non-finite"),
    (lambda f: f.attrs.__setitem__("fcls_format", "other"), "fcls_format"),
])
def test_validation_messages(tmp_path, damage, message):
    path = _damage(tmp_path, damage)
    with pytest.raises(DataError) as exc:
        read_log(path)
    text = str(exc.value)
    assert str(path) in text and message in text and "\n" not in text


def test_not_hdf5_and_mismatched_lengths(tmp_path):
    p = tmp_path / "x.h5"
    p.write_text("hello")
    with pytest.raises(DataError, match="not an HDF5 file"):
        read_log(p)
    path = _damage(tmp_path, lambda f: (f.__delitem__("signals/u"),
                                        f.create_dataset("signals/u", data=np.zeros(7))))
    with h5py.File(path, "r+") as f:
        f["signals/u"].attrs["units"] = "V"
    with pytest.raises(DataError, match="has 7 samples, t has 100"):
        read_log(path)


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    path = tmp_path / "out.h5"
    log = make_log(100, [1.0])
    import fcls_cli.log as logmod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(logmod, "_dataset", boom)
    with pytest.raises(KeyboardInterrupt):
        write_log(log, path)
    assert list(tmp_path.iterdir()) == []
