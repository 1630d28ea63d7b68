"""Reversal-bump metrics on constructed signals whose answers are known."""

import numpy as np
import pytest

from fcls_cli.metrics import (
    MetricOptions,
    find_reversals,
    reduction_factor,
    reversal_metrics,
    reversal_windows,
    run_metrics,
)

DT = 1e-3


def ramp_reversal(stuck=0.05, overshoot=0.0, slope=20.0, t0=1.0, duration=2.0):
    """v_ref crosses zero upwards at t0; v_m is stuck at 0 for ``stuck`` s, then follows.

    With ``overshoot`` the measured velocity leads by that much for 0.1 s afterwards.
    """
    t = np.arange(0, duration, DT)
    v_ref = slope * (t - t0)
    v_m = v_ref.copy()
    held = (t >= t0) & (t < t0 + stuck)
    v_m[held] = 0.0
    after = (t >= t0 + stuck) & (t < t0 + stuck + 0.1)
    v_m[after] += overshoot
    return t, v_ref, v_m


def test_reversal_instant_is_interpolated():
    t = np.arange(0, 1, DT)
    v = np.sin(2 * np.pi * (t - 0.3337))  # zero at 0.3337 and 0.8337, between samples
    revs = find_reversals(t, v)
    assert [d for _, d in revs] == ["+", "-"]
    assert revs[0][0] == pytest.approx(0.3337, abs=1e-6)
    assert revs[1][0] == pytest.approx(0.8337, abs=1e-6)


def test_runs_of_exact_zeros_and_merging():
    t = np.arange(0, 1, DT)
    v = np.where(t < 0.4, -1.0, np.where(t < 0.5, 0.0, 1.0))
    revs = find_reversals(t, v)
    assert len(revs) == 1 and revs[0][0] == pytest.approx(0.4495, abs=1e-9)
    # reversals at 1.0 and 1.2 s: their 0.6-s windows overlap, the first is kept
    t = np.arange(0, 3, DT)
    v = np.where(t < 1.0, -1.0, np.where(t < 1.2, 1.0, np.where(t < 2.0, -1.0, 1.0)))
    revs, merged = reversal_windows(t, v, v)
    assert [(round(r.t, 3), r.direction) for r in revs] == [(1.0, "+"), (2.0, "+")]
    assert merged == 1


def test_known_stuck_interval():
    t, v_ref, v_m = ramp_reversal(stuck=0.05)
    (r,) = reversal_metrics(t, v_ref, v_m, MetricOptions(stuck_threshold=0.1))
    # stuck while 20 (t - 1) > 0.1: from t = 1.005 to 1.05
    assert r.stuck_time == pytest.approx(0.045, abs=1.5 * DT)
    assert r.bump == pytest.approx(20 * 0.049, abs=20 * DT)  # v_ref just before release
    assert r.bump_signed > 0  # lagging: sticking
    assert r.overshoot == 0.0 and r.direction == "+"


def test_known_overshoot_and_sign_for_a_downward_reversal():
    t, v_ref, v_m = ramp_reversal(stuck=0.0, overshoot=0.3)
    t, v_ref, v_m = t, -v_ref, -v_m  # downward: the stick leads by 0.3 rad/s
    (r,) = reversal_metrics(t, v_ref, v_m)
    assert r.direction == "-"
    assert r.overshoot == pytest.approx(0.3)
    assert r.bump == pytest.approx(0.3) and r.bump_signed == pytest.approx(-0.3)
    assert r.stuck_time == 0.0
    # RMS over the 0.6 s window of a 0.3 error lasting 0.1 s
    assert r.rms == pytest.approx(0.3 * np.sqrt(0.1 / 0.6), rel=0.02)


def test_incomplete_windows_are_left_out():
    t, v_ref, v_m = ramp_reversal(t0=0.05)
    assert reversal_metrics(t, v_ref, v_m) == []


def test_warmup_rule_and_summary():
    t = np.arange(0, 40, DT)
    v_ref = 20 * np.sin(t)
    v_m = v_ref.copy()
    rm = run_metrics(t, v_ref, v_m)
    warm = [r for r in rm.reversals if r.warmup]
    assert [round(r.t, 3) for r in warm] == [round(k * np.pi, 3) for k in range(1, 7)]
    assert rm.summary["bump"]["n"] == len(rm.reversals) - len(warm)
    assert rm.summary["bump"]["median"] == 0.0
    assert set(rm.by_direction) == {"+", "-"}
    assert rm.rms_error == 0.0 and len(rm.per_period) >= 5


def test_high_velocity_error():
    t = np.arange(0, 10, DT)
    v_ref = 20 * np.sin(t)
    v_m = v_ref - np.where(np.abs(v_ref) > 10, 0.5, 0.0)
    rm = run_metrics(t, v_ref, v_m)
    assert rm.high_velocity_rms == pytest.approx(0.5)


def test_reduction_factor():
    assert reduction_factor(1.0, 0.25) == 4.0
    assert reduction_factor(None, 0.2) is None and reduction_factor(1.0, 0.0) is None
