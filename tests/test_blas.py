"""One BLAS thread for the package's numerical work (:mod:`cdpr_damping._blas`)."""

from __future__ import annotations

import pytest

threadpoolctl = pytest.importorskip("threadpoolctl")

from cdpr_damping import load_scenario, tasks  # noqa: E402
from cdpr_damping.controllers.base import OpenLoop  # noqa: E402


def _blas_threads() -> set[int]:
    return {i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"}


class _Spy(OpenLoop):
    """Valves closed; records the BLAS threads seen at every step."""

    def __init__(self):
        super().__init__()
        self.seen: set[int] = set()

    def step(self, t, state):
        self.seen |= _blas_threads()
        return super().step(t, state)


def test_a_run_has_one_blas_thread_and_leaves_the_callers_limits():
    """A closed loop runs on one BLAS thread whatever the caller's limit, and the caller's
    limit is the same afterwards (two threads here: the suite's processes have one)."""
    sc = load_scenario("paper-table3").replace(t_end=0.05)
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        before = threadpoolctl.threadpool_info()
        if _blas_threads() != {2}:
            pytest.skip("this BLAS cannot be set to two threads")
        spy = _Spy()
        sc.simulate(spy)
        assert spy.seen == {1}
        assert threadpoolctl.threadpool_info() == before


def test_a_pool_worker_has_one_blas_thread():
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        with tasks.make_process_pool(1) as pool:
            assert pool.submit(_blas_threads).result(timeout=120) == {1}
