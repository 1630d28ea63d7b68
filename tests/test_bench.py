"""`make bench`'s verdict: a row per target, PASS/FAIL, a summary line, exit 1 on a miss.

The measurements are replaced by fixed figures (the real ones take minutes: `make
bench-short` in CI); what is tested is that each row meets its own target, the short
form's proportional targets and noise margin, and the exit status.
"""

import json

import pytest

from fcls_cli import bench

GOOD = {
    "single": {"fast_s": 0.055, "radau_s": 17.6, "radau_samples": 20000,
               "speedup_vs_radau": 1422.0, "realtime_factor": 362.0,
               "with_log_s": 0.08, "realtime_factor_with_log": 250.0,
               "worst_error_over_bump": 0.003, "median_bump_rel_error": 0.0008},
    "compensators": {"none_s": 0.055, "ratio_to_none": {"none": 1.0, "fixed": 1.01,
                                                        "lugre4": 1.17}},
    "batch": {"runs": 1000, "workers": 2, "elapsed_s": 32.1, "per_run_ms": 32.1,
              "peak_rss_main_mb": 202.0, "peak_rss_worker_mb": 160.0},
    "pipeline": {"identify_s": 5.9, "report_s": 2.5},
    "identify_many": {"logs": 40, "identify_s": 40.0, "identified": [], "not_identified": []},
}


def patched(monkeypatch, **changes):
    res = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        section, key = path.split("__")
        res[section][key] = value
    calls = {}

    def record(name):
        def fn(*args):
            calls[name] = args
            return res[name]
        return fn

    for name in ("single", "compensators", "pipeline", "identify_many"):
        monkeypatch.setattr(bench, f"bench_{name}", record(name))
    monkeypatch.setattr(bench, "bench_batch", lambda runs, workers: {
        **res["batch"], "runs": runs, "elapsed_s": res["batch"]["elapsed_s"] * runs / 1000})
    return calls


def test_all_rows_pass(monkeypatch, capsys, tmp_path):
    patched(monkeypatch)
    assert bench.main(["--json", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if line.startswith(("PASS", "FAIL"))]
    assert len(rows) == 15 and all(r.startswith("PASS") for r in rows)
    assert out[-1] == "bench: 15 of 15 rows pass"
    saved = json.loads((tmp_path / "b.json").read_text())
    assert all(r["passed"] for r in saved["rows"]) and saved["noise_margin"] == 0.0


@pytest.mark.parametrize("change, row", [
    ({"single__speedup_vs_radau": 999.0}, "speed-up vs Radau"),
    ({"single__realtime_factor": 150.0}, "real-time factor  "),
    ({"single__realtime_factor_with_log": 150.0}, "including writing the log"),
    ({"single__fast_s": 0.12}, "default 20-s scenario"),
    ({"single__worst_error_over_bump": 0.011}, "worst |v_m - v_Radau|"),
    ({"compensators__ratio_to_none": {"lugre4": 1.6}}, "compensator cost lugre4"),
    ({"batch__elapsed_s": 61.0}, "batch: 1000 perturbed runs"),
    ({"batch__peak_rss_worker_mb": 2100.0}, "largest worker"),
    ({"pipeline__identify_s": 10.5}, "identify on sample_data"),
    ({"identify_many__identify_s": 61.0}, "identify on 40 rig-like logs"),
])
def test_a_missed_target_fails_the_bench(monkeypatch, capsys, change, row):
    patched(monkeypatch, **change)
    assert bench.main([]) == 1
    out = capsys.readouterr().out
    failed = [line for line in out.splitlines() if line.startswith("FAIL")]
    assert len(failed) == 1 and row in failed[0], failed
    assert "rows pass; FAILED: " in out.splitlines()[-1]


def test_short_form_margin_and_proportional_targets(monkeypatch, capsys):
    calls = patched(monkeypatch, single__realtime_factor=170.0,  # within 200 / 1.2
                    identify_many__identify_s=70.0)  # 60 s x 1.2
    assert bench.main(["--short"]) == 0
    out = capsys.readouterr().out
    assert "identify on 40 rig-like logs" in out and "batch: 300 perturbed runs" in out
    assert calls["single"] == (5, 7.0) and calls["identify_many"] == (40,)
    patched(monkeypatch, single__realtime_factor=160.0)  # below 200 / 1.2
    assert bench.main(["--short"]) == 1
    # an accuracy target gets no margin
    patched(monkeypatch, single__worst_error_over_bump=0.0105)
    assert bench.main(["--short"]) == 1
