"""The fast integrator against an independent stiff reference (scipy Radau, rtol 1e-10).

Spec model.md "The stiffness problem"; issue: the logged v_m within 1 % of the
reversal-bump magnitude at every sample, the median bump within 0.5 %.
"""

import numpy as np
import pytest

from fcls_cli.loop import simulate
from fcls_cli.metrics import reversal_metrics, run_metrics
from fcls_cli.model.reference import closed_loop_radau
from tests.conftest import make_config


def _compare(duration):
    cfg = make_config(f"run.duration={duration}")
    fast = simulate(cfg).signals
    ref = closed_loop_radau(cfg, fast["v_ref"], rtol=1e-10)
    bumps_ref = [r.bump for r in reversal_metrics(fast["t"], fast["v_ref"], ref["v"])]
    bumps = [r.bump for r in reversal_metrics(fast["t"], fast["v_ref"], fast["v_m"])]
    assert len(bumps_ref) >= 1 and len(bumps) == len(bumps_ref)
    bump_ref = float(np.median(bumps_ref))
    worst = float(np.max(np.abs(fast["v_m"] - ref["v"])))
    return worst, bump_ref, float(np.median(bumps))


def test_default_scenario_matches_radau_short():
    # 3.8 s holds the start-up breakaway and the first reversal (t = pi).
    worst, bump_ref, bump = _compare(3.8)
    assert bump_ref > 0.5  # a clear reversal bump (thesis Figure 3-4)
    # the bounds are 1 % and 0.5 %; measured 0.30 % and 0.057 % (bump_ref 1.254
    # rad/s): bounds measured x 1.7
    assert worst <= 0.005 * bump_ref, (worst, bump_ref)
    assert abs(bump - bump_ref) <= 0.001 * bump_ref


@pytest.mark.slow
def test_default_scenario_matches_radau_20s():
    worst, bump_ref, bump = _compare(20.0)
    assert worst <= 0.01 * bump_ref, (worst, bump_ref)
    assert abs(bump - bump_ref) <= 0.005 * bump_ref


def test_naive_euler_diverges_and_exact_does_not():
    # thesis §4.5, Figure 4-19: forward Euler at 1 kHz on Table 3-1 is unstable.
    naive = simulate(make_config("run.duration=5", "plant.integrator=euler", "plant.substeps=1"))
    assert naive.events, "forward Euler at 1 kHz should diverge on fcls2001"
    assert naive.events[0]["reason"].startswith(("diverged", "safeguard"))
    assert naive.duration < 5.0
    # measured: the velocity safeguard at t = 0.007 s; bound 0.02 s
    assert naive.events[0]["reason"] == "safeguard: velocity limit"
    assert naive.events[0]["t"] <= 0.02
    exact = simulate(make_config("run.duration=5", "plant.substeps=1"))
    assert not exact.events  # the exact update is stable even with one sub-step
    assert np.all(np.isfinite(exact.signals["v"]))


def test_converges_with_substeps():
    # The fixed scheme (substep_tol = 0): the error against the finest run shrinks as
    # sub-steps are added (consistency).
    def v(n):
        return simulate(make_config("run.duration=3.6", "plant.substep_tol=0",
                                    f"plant.substeps={n}")).signals["v"]

    fine = v(160)
    errs = [np.max(np.abs(v(n) - fine)) for n in (5, 10, 20)]
    assert errs[0] > errs[1] > errs[2]
    # at least first order, observed about second order: measured errs[0] / errs[2] = 11.1
    # (0.0413, 0.0127, 0.0037 rad/s); bound 8 (was 4)
    assert errs[2] < errs[0] / 8


def test_adaptive_substeps_against_the_fixed_scheme():
    # The default (one Rosenbrock step per sample where step doubling accepts it) against
    # the fixed 20 and 160 sub-steps; bit-identical from run to run.
    def v(*sets):
        return simulate(make_config("run.duration=3.6", *sets)).signals["v"]

    adaptive = v()
    assert np.array_equal(adaptive, v())
    fixed, fine = v("plant.substep_tol=0"), v("plant.substep_tol=0", "plant.substeps=160")
    # measured 0.003724 (adaptive) and 0.003723 (fixed 20) rad/s from the 160-sub-step run
    # (the worst error is at the start-up breakaway, where both take the 20 sub-steps)
    assert np.max(np.abs(adaptive - fine)) <= 1.2 * np.max(np.abs(fixed - fine))
    assert not np.array_equal(adaptive, fixed)  # tolerance 0 is the fixed scheme


def test_metrics_of_default_run_are_deterministic():
    cfg = make_config("run.duration=8")
    a = run_metrics(**_sig(simulate(cfg)))
    b = run_metrics(**_sig(simulate(cfg)))
    assert a.to_dict() == b.to_dict()


def _sig(result):
    s = result.signals
    return {"t": s["t"], "v_ref": s["v_ref"], "v_m": s["v_m"]}
