"""The one-shot API ``solve_miqp``: the time limit covers the whole call, per-H setup cache,
cheap plans when the setup cannot fit, block-size inference."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

from cdpr_damping import solvers
from cdpr_damping.solvers import bnb, solve_miqp
from cdpr_damping.solvers._common import cheap_plan, objective

from .test_solvers import check_solution, mpc_instance, random_qp
from .test_solvers_budget import cpu_burner  # noqa: F401  (fixture)


@pytest.fixture(scope="module")
def mpc():
    solvers.warmup()
    return mpc_instance()


@pytest.fixture
def fresh_cache():
    solvers.clear_cache()
    yield
    solvers.clear_cache()


NEAR = np.array([4e-4, -3e-4, 8e-4, 1e-3, 0.0, -2e-3])


def test_setup_cached_on_contents(mpc, fresh_cache) -> None:
    H, F, _, _ = mpc
    f = F @ NEAR
    a = solve_miqp(H, f, block_size=4, max_nodes=50)
    assert a.info["setup_time"] > 0.0
    b = solve_miqp(H.copy(), f, block_size=4, max_nodes=50)  # same contents, new array
    assert b.info["setup_time"] == 0.0
    np.testing.assert_array_equal(a.x, b.x)  # each call starts from a reset solver
    assert a.objective == b.objective and a.nodes == b.nodes
    H2 = H.copy()
    H2[0, 0] *= 1.0 + 1e-12  # other contents, same shape: a new setup
    assert solve_miqp(H2, f, block_size=4, max_nodes=50).info["setup_time"] > 0.0
    assert solve_miqp(H, f, block_size=4, max_nodes=10).info["setup_time"] > 0.0  # options
    for k in range(solvers.ONE_SHOT_CACHE_SIZE + 2):  # the cache is bounded
        solve_miqp(np.eye(3) * (k + 1), np.ones(3) * -1.0, solver="enumerate")
    assert len(solvers._ONE_SHOT) == solvers.ONE_SHOT_CACHE_SIZE


def test_setup_that_cannot_fit_returns_cheap_plan(mpc, fresh_cache, monkeypatch) -> None:
    H, F, _, _ = mpc
    f = F @ NEAR
    warm = np.zeros(H.shape[0])
    warm[:4] = 1.0
    # a setup predicted at 1 s cannot fit in 5 ms
    monkeypatch.setattr(bnb.BnBSolver, "_setup_rates", [1.0 / 160**3], raising=False)
    t0 = time.perf_counter()
    sol = solve_miqp(H, f, time_limit=5e-3, warm_start=warm, block_size=4)
    wall = time.perf_counter() - t0
    check_solution(sol, H, f)
    assert sol.status == "time_limit" and sol.bound == -np.inf
    assert "prepare" in sol.info["reason"] and sol.solver == "bnb"
    assert sol.objective <= min(0.0, objective(H, f, warm))
    assert wall < 0.5  # no 1 s setup was attempted
    assert not solvers._ONE_SHOT
    solvers.prepare(H, block_size=4)  # untimed: then the limit only covers the search
    sol = solve_miqp(H, f, time_limit=5e-3, block_size=4)
    assert sol.info["setup_time"] == 0.0 and "reason" not in sol.info
    check_solution(sol, H, f)


def test_cold_kernels_do_not_break_the_limit(mpc, fresh_cache, monkeypatch) -> None:
    H, F, _, _ = mpc
    monkeypatch.setattr(bnb, "_kernels_ready", lambda: False)
    sol = solve_miqp(H, F @ NEAR, time_limit=5e-3, block_size=4)
    assert sol.status == "time_limit" and "warmup()" in sol.info["reason"]
    sol = solve_miqp(H, F @ NEAR, block_size=4, max_nodes=5)  # no limit: the setup runs
    assert "reason" not in sol.info


def test_cheap_plan_is_a_one_flip_local_optimum() -> None:
    for seed in range(5):
        H, f = random_qp(15, seed, "pd")
        sol = cheap_plan(H, f, None, np.inf, "test")
        v = objective(H, f, sol.x)
        assert sol.objective == pytest.approx(v)
        for i in range(15):  # independent check: no single flip improves
            y = sol.x.copy()
            y[i] = 1.0 - y[i]
            assert objective(H, f, y) >= v - 1e-9 * max(1.0, abs(v))


def test_time_limit_covers_the_whole_call(mpc, fresh_cache) -> None:
    """Setup included: first call for an H (setup inside the limit) and repeated calls."""
    H, F, _, _ = mpc
    rng = np.random.default_rng(0)
    walls, cpus = [], []
    for k in range(10):
        if k % 2 == 0:
            solvers.clear_cache()
        x0 = np.r_[rng.uniform(-1e-3, 1e-3, 3), rng.uniform(-0.01, 0.01, 3)]
        c0, t0 = time.thread_time(), time.perf_counter()
        sol = solve_miqp(H, F @ x0, time_limit=5e-3, block_size=4)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.thread_time() - c0)
        check_solution(sol, H, F @ x0)
        assert sol.status in ("time_limit", "optimal")
        assert sol.solve_time <= walls[-1]
    _check_deadline(walls, cpus, 5e-3)


def _check_deadline(walls, cpus, limit) -> None:
    """The call's own computation (CPU time of the thread) stays within the limit; the wall
    time, which another process on a shared machine inflates at will, within generous
    bounds that still catch a blocking setup (e.g. a multi-threaded BLAS waiting for a busy
    core: tens to hundreds of ms per call)."""
    assert np.percentile(cpus, 80) <= limit + 2e-3
    assert np.median(walls) < 0.05 and max(walls) < 0.5


def test_time_limit_with_a_busy_neighbour(mpc, fresh_cache, cpu_burner) -> None:  # noqa: F811
    H, F, _, _ = mpc
    rng = np.random.default_rng(1)
    walls, cpus = [], []
    for k in range(20):
        if k % 4 == 0:  # first calls for this H too: the setup runs inside the limit
            solvers.clear_cache()
        x0 = np.r_[rng.uniform(-1e-3, 1e-3, 3), rng.uniform(-0.01, 0.01, 3)]
        c0, t0 = time.thread_time(), time.perf_counter()
        solve_miqp(H, F @ x0, time_limit=5e-3, block_size=4)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.thread_time() - c0)
    _check_deadline(walls, cpus, 5e-3)


def test_block_size_inferred(mpc) -> None:
    H, _, _, _ = mpc
    assert bnb.infer_block_size(H) == 4
    assert bnb.infer_block_size(mpc_instance(N=4)[0]) == 1  # 4 steps: too short to tell
    for kind in ("pd", "lowrank", "indef"):
        assert bnb.infer_block_size(random_qp(24, 2, kind)[0]) == 1
    assert bnb.infer_block_size(np.eye(12)) == 1
    s = solvers.make_solver("bnb", H)
    assert s.block_size == 4 and s.block_size_inferred
    assert not solvers.make_solver("bnb", H, block_size=2).block_size_inferred


def test_block_size_inferred_spatial() -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from miqp import mpc_controller

    ctrl, _ = mpc_controller("spatial-demo", N=10)
    assert bnb.infer_block_size(ctrl.problem.H) == 8


def test_missing_block_size_warned_when_not_inferable() -> None:
    H, _ = random_qp(64, 0, "pd")
    with pytest.warns(RuntimeWarning, match="block_size"):
        solvers.make_solver("bnb", H)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solvers.make_solver("bnb", H, block_size=1)
        solvers.make_solver("bnb", random_qp(16, 0, "pd")[0])  # small: no warning


def test_setup_leaves_blas_threads_as_they_were(monkeypatch) -> None:
    """The setup runs with single-threaded BLAS and restores the process's thread limits (a
    leaked limit changes the rounding of every later matrix product, e.g. the MPC's H)."""
    threadpoolctl = pytest.importorskip("threadpoolctl")

    def limits():
        return [(i["filepath"], i["num_threads"]) for i in threadpoolctl.threadpool_info()]

    from cdpr_damping import _blas

    monkeypatch.setattr(bnb, "_WARM", False)  # warm up (and create the controller) again
    monkeypatch.setattr(_blas, "_CONTROLLER", None)
    # two threads here (the suite's processes run with one: conftest.py), so that a limit
    # of one left behind shows
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        before = limits()
        solvers.warmup()
        H, _ = random_qp(30, 1, "pd")
        solvers.make_solver("bnb", H, block_size=1)
        solvers.prepare(H * 2.0, block_size=1)
        assert limits() == before
