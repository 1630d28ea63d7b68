"""The batch API: determinism and independence from the number of workers."""

import numpy as np

from fcls_cli.batch import perturbed_configs, run_batch
from fcls_cli.config import check_plant
from tests.conftest import make_config


def test_perturbed_configs_are_physical_and_seeded():
    cfg = make_config("run.duration=4")
    a = perturbed_configs(cfg, 20, rel_std=0.3, seed=5)
    b = perturbed_configs(cfg, 20, rel_std=0.3, seed=5)
    assert [c["plant"] for c in a] == [c["plant"] for c in b]
    for c in a:
        check_plant(c["plant"])
    assert len({c["plant"]["J"] for c in a}) == 20


def test_batch_same_with_one_or_two_workers():
    cfgs = perturbed_configs(make_config("run.duration=4"), 6, seed=2)
    serial = run_batch(cfgs, workers=1)
    parallel = run_batch(cfgs, workers=2, chunksize=1)
    assert [s.median_bump for s in serial] == [p.median_bump for p in parallel]
    assert all(s.median_bump is not None and np.isfinite(s.median_bump) for s in serial)
    # different plants give different bumps
    assert len({s.median_bump for s in serial}) == len(serial)
