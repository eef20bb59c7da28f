"""Shared fixtures: the shipped robots, loaded once per session."""

from __future__ import annotations

import os

import numpy as np
import pytest

from cdpr_damping import _blas, load_robot

# One BLAS thread in each test process, as in the package's own worker processes: the
# suite's two workers on two cores would otherwise each run two spinning OpenBLAS threads
# (the suite took 207 s with them, 172 s without, on 2026-12-24).
_blas.limit_this_process()

try:  # the fuzz tests' profiles (Hypothesis is in the test extra; absent, they skip)
    from hypothesis import settings as _hypothesis_settings
except ImportError:  # pragma: no cover
    pass
else:
    # "ci" (the default): the same examples on every run, so that the suite cannot flake on a
    # newly drawn input; "explore" (``pytest --hypothesis-profile explore tests/test_fuzz.py``):
    # fresh random examples each run, to look for new failures (add each one found as an
    # ``@example``, then fix it).
    _hypothesis_settings.register_profile("ci", derandomize=True, database=None)
    _hypothesis_settings.register_profile("explore", derandomize=False)
    _hypothesis_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

#: Reference initial deviation of the paper-table3 scenario (docs/reference.md): m, m, rad.
DX0_PLANAR = np.array([0.030, -0.020, 0.050])


@pytest.fixture(scope="session")
def planar():
    return load_robot("planar-3c4t")


@pytest.fixture(scope="session")
def spatial():
    return load_robot("spatial-8c8t")


def pytest_collection_modifyitems(config, items):
    """Order the tests for two ``pytest-xdist`` workers: slow ones first, one compilation.

    * Slow tests first: with work stealing the last tests decide when the suite ends (a long
      test started last keeps one worker busy while the other has nothing left to do); slow
      tests first leave short ones at the end, and the workers finish together.
    * The MPC's numba kernels compiled once: the first compilation costs 35-55 s of one core
      and is then read from the on-disk cache by every process. Work stealing hands each
      worker a contiguous share of this order at the start, so worker 0's share begins with
      the slow tests that use the kernels (it compiles them) and the other workers' shares
      with the slow tests marked ``nokernels`` (work that never compiles them); when those
      are done, the cache is there, so that no two workers compile the same kernels at once.
      Measured on fresh clones (2026-12-16, before the compile cuts of 2026-12-22), the gain
      was within the host's noise: 346 against 343 s of CPU in one pair of runs, 361
      against 383 and 399 s in another."""
    slow = [i for i in items if i.get_closest_marker("slow") is not None]
    fast = [i for i in items if i.get_closest_marker("slow") is None]
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers < 2:
        items[:] = slow + fast
        return
    free = [i for i in slow if i.get_closest_marker("nokernels") is not None]
    heads = [[i for i in slow if i.get_closest_marker("nokernels") is None]]
    heads += [free[k::workers - 1] for k in range(workers - 1)]
    share = len(items) // workers  # worksteal's first hand-out: len(pending) // idle workers
    order: list = []
    for k, head in enumerate(heads):
        order += head
        pad = max(0, (k + 1) * share - len(order)) if k < workers - 1 else len(fast)
        order += fast[:pad]
        fast = fast[pad:]
    items[:] = order + fast
