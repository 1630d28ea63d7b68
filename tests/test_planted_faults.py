"""Planted faults in the compiled core must each fail a fast test (issue #15, item 7).

The list, with the file, the one-line patch and the test each runs, is
``tests.planted_faults.CORE`` (plant, friction and compensator kernels); this test runs
``SLOW``, 12 of them, one or more in every kernel (all of ``CORE`` and the rest:
``PYTHONPATH=. python -m tests.planted_faults -j 2``). Each fault runs in its own copy of
the package with its own numba cache (a shared cache could hold a kernel compiled before
the patch), two at a time.
"""

from concurrent.futures import ThreadPoolExecutor

import pytest

from tests.planted_faults import SLOW, run_fault


@pytest.mark.slow
def test_every_planted_core_fault_fails_a_fast_test():
    with ThreadPoolExecutor(2) as ex:
        results = list(ex.map(run_fault, SLOW))
    missed = [(f.id, f.path, f.new, rc, tail) for f, (rc, _, tail) in zip(SLOW, results,
                                                                          strict=True)
              if rc != 1]
    assert not missed, missed
