"""The open-loop slips of step 3 on a rig's logs (``fcls_cli.identify.openloop``).

Checked against ``tests.foreign`` (its own integrator, checked against Radau in
``test_foreign.py``; its own position loop acting on u; run-to-run friction variation):

- the sub-step rule resolves a stiff, light stick's slips, where fcls's 20 did not;
- each slip's aligned friction scale recovers its run's friction level;
- Fs(vs) comes from every run's ramps, not the first run's (whose level may be off).
"""

import math
import tomllib

import numpy as np
import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.identify import openloop, pipeline
from fcls_cli.identify.openloop import resolving_substeps
from fcls_cli.model.plant import N_LOAD, builtin_load, open_loop
from tests import foreign as F

# a stiff, light stick: 8.9 rad of the presliding mode per 1-ms sample (the FCLS: 3.6)
_J, _S0, _S2 = 5e-6, 400.0, 6e-5
STIFF = F.Truth(J=_J, Km=0.25, Fc_pos=1.5e-3, Fc_neg=1.7e-3, Fs_pos=2.1e-3, Fs_neg=2.3e-3,
                vs=0.01, sigma0=_S0, sigma1=F.critical_sigma1(_J, _S0, _S2), sigma2=_S2)


def _plant(t, **over):
    p = {"model": "lugre", "integrator": "exact", "J": t.J, "Km": t.Km, "sigma0": t.sigma0,
         "sigma1": t.sigma1, "sigma2": t.sigma2, "vs": t.vs, "Fc": 0.5 * (t.Fc_pos + t.Fc_neg),
         "Fs": 0.5 * (t.Fs_pos + t.Fs_neg), "Fc_pos": t.Fc_pos, "Fc_neg": t.Fc_neg,
         "Fs_pos": t.Fs_pos, "Fs_neg": t.Fs_neg}
    p.update(over)
    return p


def test_resolving_substeps_rule():
    """``max(20, ceil(dt sqrt(sigma0/J) / 0.1))``, capped at 400."""
    assert resolving_substeps(_J, _S0, 1e-3) == math.ceil(1e-3 * math.sqrt(_S0 / _J) / 0.1) == 90
    assert resolving_substeps(9.5e-6, 40.0, 1e-3) == 21  # tests.foreign.RIG_LIKE
    assert resolving_substeps(1e-3, 1.0, 1e-3) == 20  # a soft, heavy stick: the floor
    assert resolving_substeps(1e-9, 1e6, 1e-3) == 400  # the cap
    assert resolving_substeps(None, 100.0, 1e-3) == 20  # J not known: the floor


def _slip_input(t, n=400):
    """A torque ramp through breakaway, then held: one slip from rest."""
    k = np.arange(n)
    T = np.minimum(1.15 * t.Fs_pos * k / 200.0, 1.15 * t.Fs_pos)
    return T / t.Km


def test_stiff_slip_against_an_independent_integrator():
    """On the stiff stick, fcls's open loop with the rule's sub-steps follows the foreign
    integrator's slip (1000 sub-steps per sample) to 0.4 % of the travel 50 ms into the
    slip; with the simulator's 20 it does not (measured: 0.16 % with 90, 0.7 % with 40,
    2.3 % with 20)."""
    u = _slip_input(STIFF)
    x_ref, *_ = F.simulate_open_loop(STIFF, u, nsub=1000)
    k_move = int(np.flatnonzero(x_ref > 20 * STIFF.Fs_pos / STIFF.sigma0)[0])
    k_end = k_move + 50

    def err(nsub):
        p = openloop._pack(_plant(STIFF, substeps=nsub) if nsub else _plant(STIFF))
        sim = np.zeros((len(u), 3))
        open_loop(p, np.ascontiguousarray(u), 1e-3, builtin_load, np.zeros(N_LOAD),
                  np.zeros(4), sim)
        return abs(sim[k_end, 0] - x_ref[k_end]) / abs(x_ref[k_end])

    assert err(None) < 0.004, err(None)  # the rule: 90 sub-steps
    assert err(20) > 0.01, err(20)  # the simulator's default is not enough here


def _imported(tmp_path, recs):
    """``fcls import`` of each exported CSV with its mapping: the logs' paths."""
    logs = []
    for csv, mp, _, _ in recs:
        out = tmp_path / f"{csv.stem}.h5"
        r = CliRunner().invoke(main, ["import", str(csv), "--mapping", str(mp), "-o", str(out)])
        assert r.exit_code == 0, r.output
        logs.append(str(out))
    return logs


def _identified(tmp_path, logs):
    """``fcls identify`` of ``logs``: the params document, vs identified."""
    out = tmp_path / "p.toml"
    r = CliRunner().invoke(main, ["identify", *logs, "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads(out.read_text())
    assert "vs" in doc["plant"], doc["not_identified"].get("vs")
    return doc


def _experiments(tmp_path, truth, experiment, runs, seed, variation, **kw):
    """Foreign runs of one experiment: exported, imported and conditioned."""
    recs = F.rig_set(tmp_path / "csv", truth, F.Sensors(encoder_resolution=5e-6,
                                                        tacho_noise=0.01),
                     runs_per_experiment=runs, seed=seed, experiments=(experiment,),
                     variation=variation, **{experiment: kw})
    logs = _imported(tmp_path, recs)
    exps, _, _ = pipeline.load_experiments(logs)
    return [e for es in exps.values() for e in es]


def _factors(truth, experiment, runs, seed, variation):
    """The run-to-run friction factors :func:`tests.foreign.make_runs` draws."""
    ch = np.random.SeedSequence([seed, F.EXPERIMENTS.index(experiment)]).spawn(runs)
    return [max(1.0 + variation * float(np.random.default_rng(s).standard_normal()), 0.2)
            for s in ch]


def test_aligned_scales_recover_each_runs_friction_level(tmp_path):
    """Each slip started on time by its own friction scale: at the true plant the median
    scale of a run is its drawn friction factor (4 low-velocity runs, 3 % variation).
    Measured: 0.10 % to 0.14 % below each factor."""
    t = F.RIG_LIKE.truth
    runs = _experiments(tmp_path, t, "low_velocity", 4, 3, 0.03, shape="triangle",
                              amplitude=0.05, period=6.0, cycles=1)
    wins = openloop.OpenLoopSlips(runs, t.Km)
    wins.errors(_plant(t))
    got = wins.run_scales()
    want = _factors(t, "low_velocity", 4, 3, 0.03)
    assert len(got) == 4
    for (path, level), factor in zip(sorted(got.items()), want, strict=True):
        assert abs(level / factor - 1.0) < 0.005, (path, level, factor)
    assert np.ptp(want) > 0.03  # the runs do differ: a fixed level would fail


def test_the_slips_error_is_a_function_of_the_plant_alone(tmp_path):
    """The same plant gives the same error whatever plants were tried before it (the
    friction scale of each slip is found from 1.0 each time: from the last plant's scale,
    ``late(scale)``'s other root made the error at one vs run from 0.0228 to 0.0278 on a
    held-out set, and the search's path decided vs)."""
    t = F.RIG_LIKE.truth
    runs = _experiments(tmp_path, t, "low_velocity", 2, 5, 0.03, shape="triangle",
                        amplitude=0.05, period=6.0, cycles=1)
    wins = openloop.OpenLoopSlips(runs, t.Km)
    at = _plant(t)
    first = wins.errors(at)
    for vs in (t.vs * 3.0, t.vs / 3.0, t.vs * 1.2):
        wins.errors(_plant(t, vs=vs))
        again = wins.errors(at)
        assert np.array_equal(again, first), (vs, np.max(np.abs(again - first)))


def test_slips_on_threads_give_what_one_thread_gives(tmp_path, monkeypatch):
    """The slips are simulated on threads (:func:`openloop._map_slips`): errors and
    scales are the same numbers, in the same order, as on one thread; an error in one
    slip is raised, not lost."""
    t = F.RIG_LIKE.truth
    runs = _experiments(tmp_path, t, "low_velocity", 2, 7, 0.03, shape="triangle",
                        amplitude=0.05, period=6.0, cycles=1)
    wins = openloop.OpenLoopSlips(runs, t.Km)
    got = {}
    for threads in (1, 3):
        monkeypatch.setattr(openloop, "MAX_THREADS", threads)
        if threads > 1:
            monkeypatch.setattr(openloop, "_threads", lambda n=threads: n)
        got[threads] = (wins.errors(_plant(t, vs=t.vs * 1.3)), wins.scales.copy())
    assert len(got[1][0]) >= openloop.MIN_SLIPS
    assert np.array_equal(got[1][0], got[3][0]) and np.array_equal(got[1][1], got[3][1])

    def boom(i):
        if i == 5:
            raise ValueError("slip 5")
        return i

    with pytest.raises(ValueError, match="slip 5"):
        openloop._map_slips(boom, 40)
    assert openloop._map_slips(lambda i: i * i, 9) == [i * i for i in range(9)]


@pytest.mark.slow
def test_vs_with_run_to_run_variation_and_an_odd_first_run(tmp_path):
    """RIG_LIKE, 5 runs of each experiment with 3 % run-to-run friction variation, the
    first ramp run's friction 6 % low (seed 29: the ramp runs' factors 0.940, 0.989,
    1.029, 0.987, 0.976), a triangle low-velocity profile. vs within 25 %, Fs per
    direction within 5 %, and the between-experiments check recorded.

    Measured: vs -0.3 % (se 1.2 %), Fs_pos -0.6 %, Fs_neg -0.6 %, Fc_pos / Fc_neg -1.2 %.
    Before each slip was started on time by its run's level and Fs(vs) came from every
    run's ramps: vs +155 % (se 4 %), Fs_pos -9.1 %, Fs_neg -8.6 % (the first run's level).
    """
    rig = F.RIG_LIKE
    t = rig.truth
    recs = F.rig_set(tmp_path / "csv", t, rig.sensors, runs_per_experiment=5, seed=29,
                     variation=0.03, low_velocity={"shape": "triangle", "amplitude": 0.05,
                                                   "period": 6.0, "cycles": 1},
                     **rig.overrides)
    doc = _identified(tmp_path, _imported(tmp_path, recs))
    pl = doc["plant"]
    assert abs(pl["vs"] / t.vs - 1) < 0.10, pl["vs"]  # measured -0.3 %; the 25 %
    for key in ("Fs_pos", "Fs_neg", "Fc_pos", "Fc_neg"):
        assert abs(pl[key] / getattr(t, key) - 1) < 0.03, (key, pl[key])  # measured <= 1.2 %
    assert "in each of 5 runs" in doc["source"]["Fs_pos"]
    levels = doc["between_experiments"]["Fc"]
    assert "median of 5 runs" in levels, levels


@pytest.mark.slow
def test_vs_where_the_experiments_friction_levels_differ(tmp_path):
    """RIG_LIKE with the gross-sliding runs' friction 3 % low and the ramp runs' 2 % high
    (a rig warming up between experiments): the pools' rise Fs/Fc is 5 % above the
    plant's. vs comes from the low-velocity runs' own rise, fitted with it, not from the
    pools' (the scale of Fc against gross sliding's ~1.03, in the source).

    Measured (228b11f): vs -0.5 % (se 3.0 %), the scale 1.057, Fs_pos / Fs_neg +0.2 % /
    +0.1 % of the ramps' level. With the pools' rise the slips put vs at -23 % on the
    held-out trial-17 set P1 (whose experiments' levels differed by 2.4 %).
    """
    t = F.RIG_LIKE.truth
    level = {"gross_sliding": 0.97, "breakaway": 1.02, "low_velocity": 1.0,
             "presliding": 1.0}
    recs = []
    for exp, f in level.items():
        recs += F.rig_set(tmp_path / "csv", t.scaled(f), F.RIG_LIKE.sensors,
                          runs_per_experiment=2, seed=41, experiments=(exp,),
                          raw=F.RIG_LIKE.raw, **F.RIG_LIKE.overrides)
    doc = _identified(tmp_path, _imported(tmp_path, recs))
    pl = doc["plant"]
    assert "fitted with vs, the slips' own Fc at" in doc["source"]["vs"]
    assert abs(pl["vs"] / t.vs - 1) < 0.08, pl["vs"]  # measured -0.5 %
    for key in ("Fs_pos", "Fs_neg"):  # the ramps' level; measured +0.2 %, +0.1 %
        assert abs(pl[key] / (1.02 * getattr(t, key)) - 1) < 0.02, (key, pl[key])


@pytest.mark.slow
def test_vs_uncertainty_carries_the_unknown_bristle_damping(tmp_path):
    """RIG_LIKE with light bristle damping (zeta 0.6; the damping rule assumes 1). At the
    rule's sigma1 the slips' minimum is biased (measured before session 16: vs -13.2 % at
    a 27 % standard error that carried sigma1 x/÷ 2; held-out trial 18, zeta 0.4: vs -25 %).
    The rule's pass probes sigma1 x/÷ 2 and x/÷ √2; the 0.707 x probe is lower, so the
    identification runs again there (``fit_damping``), and vs's standard error carries
    sigma1 x/÷ √2.

    Measured (session 16): slip error 0.00816 at the rule's, 0.00207 at 0.707 x (probes
    0.5 x 0.0111, 1.41 x 0.0216); sigma1 +20.1 %, vs -6.5 % (se 18.2 %), Fs_pos / Fs_neg
    -0.0 % / -0.2 %.
    """
    import dataclasses

    t0 = F.RIG_LIKE.truth
    t = dataclasses.replace(t0, sigma1=F.critical_sigma1(t0.J, t0.sigma0, t0.sigma2, zeta=0.6))
    recs = F.rig_set(tmp_path / "csv", t, F.RIG_LIKE.sensors, runs_per_experiment=2, seed=43,
                     raw=F.RIG_LIKE.raw, **F.RIG_LIKE.overrides)
    out = tmp_path / "p.toml"
    r = CliRunner().invoke(main, ["identify", *_imported(tmp_path, recs), "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads(out.read_text())
    vs, se = doc["plant"].get("vs"), doc["uncertainty"].get("vs")
    assert vs is not None, doc["not_identified"].get("vs")
    assert "lowest at 0.707 x" in doc["source"]["sigma1"], doc["source"]["sigma1"]
    assert abs(doc["plant"]["sigma1"] / t.sigma1 - 1) < 0.3  # measured +20.1 %
    assert "x/÷ 1.41 the minimum moves to" in doc["source"]["vs"]
    assert abs(vs / t.vs - 1) < 0.10, vs  # measured -6.5 % (-13.2 % at the rule's)
    assert abs(vs - t.vs) <= 2.0 * se, (vs, se)  # measured 0.36 se
    assert se / vs < 0.5, se  # measured 0.19 of the value


@pytest.mark.slow
def test_the_bristle_damping_from_the_slips(tmp_path):
    """``DEV_A`` with light bristle damping (zeta 0.4, sigma1 0.0231; the rule's 0.0576 is
    +149 %), seed 11, 5 runs of each experiment, sensors stated. At the rule's sigma1 the
    slips did not single out vs (Fs matched at their best, se 148 %); their error with
    sigma1 x 0.5 (a probe) is lower, so the identification runs again there and keeps it.

    Measured (session 16, ``python -m tests.foreign_accuracy DEV_A --seed 11 --zeta 0.4``):
    slip error 0.0359 at the rule's, 0.0152 at 0.5 x (the 0.354 x probe 0.0158, not 5 %
    lower); sigma1 +24.7 %, vs -2.8 % (se 9.0 %), Fs_pos / Fs_neg -0.2 % / -0.1 % (se 1.7 %).
    """
    from tests import foreign_accuracy

    doc, _, truth = foreign_accuracy.run("DEV_A", seed=11, directory=tmp_path, zeta=0.4)
    src = doc["source"]["sigma1"]
    assert "lowest at 0.5 x" in src, src
    assert abs(doc["plant"]["sigma1"] / truth["sigma1"] - 1) < 0.35  # measured +24.7 %
    vs, se = doc["plant"].get("vs"), doc["uncertainty"].get("vs")
    assert vs is not None, doc["not_identified"].get("vs")
    assert abs(vs / truth["vs"] - 1) < 0.10, vs  # measured -2.8 %; the bound 25 %
    assert abs(vs - truth["vs"]) <= 2.0 * se, (vs, se)  # measured 0.3 se
    assert "x/÷ 1.41 the minimum moves to" in doc["source"]["vs"]
    for key in ("Fs_pos", "Fs_neg"):  # measured -0.2 %, -0.1 %
        assert abs(doc["plant"][key] / truth[key] - 1) < 0.02, (key, doc["plant"][key])
        assert "Fs" not in doc.get("caveats", {})
