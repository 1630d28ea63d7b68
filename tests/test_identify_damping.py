"""The bristle damping from the open-loop slips (``pipeline.fit_damping``).

The passes are stand-ins here: each returns the slip error of a known landscape over
sigma1 (as a multiple of the damping rule's), so the walk's decisions are checked exactly;
the slow tests in ``test_openloop_slips.py`` run it on foreign logs.
"""

from __future__ import annotations

import math

import pytest

from fcls_cli.identify import pipeline as P
from fcls_cli.identify import steps

RULE = 0.05  # N m s/rad: the damping rule's sigma1 in these results


def landscape(best):
    """A slip error over the factor f on the rule's sigma1, lowest at ``best``."""
    return lambda f: 0.01 + 0.02 * math.log(f / best) ** 2


def result_at(f, err, factor, sigma1_source="damping rule sigma1 = ..., zeta = 1",
              stand_in=False):
    """A pass's result at ``f`` x the rule: step 3's slip error and its probes (with
    ``stand_in`` sigma0 and so sigma1 are not identified)."""
    r = P.IdentifyResult()
    if stand_in:
        r.not_identified["sigma1"] = "follows from sigma0 (damping rule), which is not ..."
    else:
        r.estimates["sigma1"] = steps.Estimate("sigma1", RULE * f, None, "N m s/rad",
                                               sigma1_source)
    r.steps.append(steps.StepResult(3, "vs", "ran", diagnostics={
        "slip_error": err(f), "sigma1_base": RULE * f,
        "sigma1_probe": {1.0 / factor: (0.02, err(f / factor)),
                         factor: (0.02, err(f * factor))}}))
    return r


def walk(best, pass_error=None, stand_in=False, fine_first=False):
    """Run fit_damping on the landscape; returns (first, kept result, factors run).
    ``fine_first``: the rule's pass probes x/÷ SIGMA1_FINE as well (as step 3 does)."""
    err = landscape(best)
    calls = []

    def run_pass(damping):
        f = damping.sigma1 / RULE
        calls.append(round(f, 6))
        assert damping.factor == P.SIGMA1_FINE
        return result_at(f, pass_error or err, damping.factor, "from the slips", stand_in)

    first = result_at(1.0, err, P.SIGMA1_FACTOR, stand_in=stand_in)
    if fine_first:
        first.steps[0].diagnostics["sigma1_probe"].update(
            {f: (0.02, err(f)) for f in (1.0 / P.SIGMA1_FINE, P.SIGMA1_FINE)})
    return first, P.fit_damping(first, run_pass), calls


def test_the_rule_stands_where_no_probe_is_lower():
    first, kept, calls = walk(best=1.0)
    assert kept is first and calls == []
    assert kept.estimates["sigma1"].value == RULE
    assert kept.notes == []  # no pass was run: nothing to print, but the source says why
    assert kept.estimates["sigma1"].source.endswith(
        "(zeta 1): 0.5 x: 0.0196 (probe), 1 x: 0.01, 2 x: 0.0196 (probe): none 5 % below the "
        "rule's, so the rule's is kept")


def test_one_pass_at_the_lower_probe_then_the_finer_probes_stop_it():
    # lowest at 0.45 x: the x 0.5 probe (0.01022) is below 0.95 x the rule's (0.02275);
    # at 0.5 x the finer probes (0.354 x: 0.01116, 0.707 x: 0.01408) are not 5 % lower
    first, kept, calls = walk(best=0.45)
    assert calls == [0.5]
    assert kept is not first
    est = kept.estimates["sigma1"]
    assert est.value == pytest.approx(0.5 * RULE, rel=1e-12)
    assert "lowest at 0.5 x" in est.source
    assert "0.354 x: 0.0112 (probe)" in est.source and "1 x: 0.0228" in est.source
    assert "0.5 x: 0.0102" in est.source and "2 x: 0.0545 (probe)" in est.source
    assert "zeta 1)" in est.source
    assert kept.notes[-1].startswith("sigma1 0.025 N m s/rad from the slips (0.5 x")


def test_the_rules_fine_probes_catch_a_minimum_between():
    # lowest at 0.6 x (trial 19's Q1): 0.5 x (0.01067) and 0.707 x (0.01054) both lower
    # than the rule's (0.01522); the lowest, 0.707 x, is run; its probes (0.5 x, 1 x) are
    # not 5 % lower
    _, kept, calls = walk(best=0.6, fine_first=True)
    assert calls == [round(1 / math.sqrt(2), 6)]
    assert kept.estimates["sigma1"].value == pytest.approx(RULE / math.sqrt(2))
    assert "1.41 x: 0.0247 (probe)" in kept.estimates["sigma1"].source


def test_the_walk_goes_on_in_finer_steps_while_the_error_falls():
    # lowest at 0.3 x: 0.5 x (0.01522), then 0.354 x (0.01054); the 0.25 x probe (0.01066)
    # is not 5 % lower
    _, kept, calls = walk(best=0.3)
    assert calls == [0.5, round(0.5 / math.sqrt(2), 6)]
    assert kept.estimates["sigma1"].value == pytest.approx(RULE * 0.5 / math.sqrt(2))


def test_a_pass_that_is_not_lower_keeps_the_rule_and_says_so():
    err = landscape(0.45)
    _, kept, calls = walk(best=0.45, pass_error=lambda f: err(f) + 0.05)
    assert calls == [0.5]
    assert kept.estimates["sigma1"].value == RULE
    assert kept.notes[-1].startswith("sigma1: the damping rule's kept;")
    assert kept.estimates["sigma1"].source.endswith("the passes elsewhere were not lower")
    assert "0.5 x: 0.0602" in kept.notes[-1]  # the pass's own error, not its probe's


def test_the_walk_is_bounded_by_its_passes_and_its_range(monkeypatch):
    _, _, calls = walk(best=0.001)
    assert calls == [0.5, 0.353553, 0.25]  # DAMPING_PASSES = 3
    monkeypatch.setattr(P, "DAMPING_PASSES", 10)
    _, kept, calls = walk(best=1000.0)
    assert calls == [2.0, 2.828427, 4.0, 5.656854, 8.0]  # 11.3 x is beyond DAMPING_RANGE
    assert kept.estimates["sigma1"].value == pytest.approx(8.0 * RULE)


def test_with_sigma0_a_stand_in_the_damping_is_not_fitted():
    # sigma0 not resolvable: the slips ran on step 4's bound and its rule's sigma1; a
    # damping fitted there would be a stand-in on a stand-in (make bench's 40 logs: a
    # second pass at 1.41 x, identify 71 s against the 60 s target), so none is run
    first, kept, calls = walk(best=0.45, stand_in=True)
    assert calls == [] and kept is first
    assert kept.not_identified["sigma1"].startswith("follows from sigma0")


@pytest.mark.parametrize("damage", ["no step 3", "no slip error", "no probes", "no base",
                                    "base zero"])
def test_nothing_to_walk_on_returns_the_first_pass(damage):
    first = result_at(1.0, landscape(0.3), P.SIGMA1_FACTOR)
    if damage == "no step 3":
        first.steps = []
    elif damage == "no slip error":
        first.steps[0].diagnostics.pop("slip_error")
    elif damage == "no probes":
        first.steps[0].diagnostics["sigma1_probe"] = {}
    elif damage == "no base":
        first.steps[0].diagnostics.pop("sigma1_base")
    else:
        first.steps[0].diagnostics["sigma1_base"] = 0.0

    def run_pass(damping):
        raise AssertionError("no pass may run")

    assert P.fit_damping(first, run_pass) is first


def test_slip_error_reads_step_3():
    r = result_at(1.0, landscape(0.5), 2.0)
    c, probe = P.slip_error(r)
    assert c == pytest.approx(0.01 + 0.02 * math.log(2.0) ** 2)
    assert set(probe) == {0.5, 2.0} and probe[0.5][1] == pytest.approx(0.01)
    assert P.slip_error(P.IdentifyResult()) == (None, {})
