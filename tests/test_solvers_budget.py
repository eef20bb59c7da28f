"""Budgets of the binary-QP solvers: the deterministic work limit and the wall-clock deadline.

The work limit must give the same plan on every run and whatever the load of the machine;
the tests compare runs with and without a CPU-burning neighbour process. No test asserts a
timing except the deadline tests, whose bounds are generous (the machine is shared).
"""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
import pytest

from cdpr_damping.solvers import make_solver, solve_miqp

from .conftest import DX0_PLANAR
from .test_solvers import check_solution, mpc_instance, mpc_states


def _spin() -> None:  # pragma: no cover - runs in the neighbour process
    x = 0
    while True:
        x += 1


@pytest.fixture
def cpu_burner():
    """A neighbour process keeping one core busy for the duration of the test (a test may
    kill it sooner). It shares nothing with this process: stopping it is a kill, so no lock
    can be left held (an Event it polled hung the teardown once, when a test killed it while
    it held the Event's lock)."""
    ctx = mp.get_context("fork")
    proc = ctx.Process(target=_spin, daemon=True)
    proc.start()
    time.sleep(0.05)
    yield proc
    if proc.is_alive():
        proc.kill()
    proc.join(5.0)


@pytest.fixture(scope="module")
def mpc():
    return mpc_instance()


def _run_sequence(H, F, states, work_limit, **opts):
    s = make_solver("bnb", H, block_size=4, **opts)
    out = []
    for x0 in states:
        sol = s.solve(F @ x0, work_limit=work_limit)
        out.append(sol)
    return out


def test_work_limit_same_result_on_every_run(mpc) -> None:
    H, F, Ad, Bd = mpc
    states = [3.0 * x for x in mpc_states(Ad, Bd, 6)] + [
        np.array([4e-4, -3e-4, 8e-4, 1e-3, 0.0, -2e-3])]
    runs = [_run_sequence(H, F, states, 2e-3) for _ in range(3)]
    assert any(s.status == "work_limit" for s in runs[0])
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            np.testing.assert_array_equal(a.x, b.x)
            assert (a.objective, a.bound, a.status, a.nodes) == (b.objective, b.bound,
                                                                  b.status, b.nodes)
            assert a.info["work"] == b.info["work"]
    for sol, x0 in zip(runs[0], states, strict=True):
        check_solution(sol, H, F @ x0)


def test_work_limit_is_respected(mpc) -> None:
    H, F, Ad, Bd = mpc
    for wl in (5e-4, 2e-3, 5e-3):
        for sol in _run_sequence(H, F, [3.0 * x for x in mpc_states(Ad, Bd, 4)], wl):
            # the budget is checked before every step, so it is overrun by at most one
            # step's work; the wrapper keeps a margin of min(0.4 ms, 10 %)
            assert sol.info["work"] <= wl
            if sol.status == "work_limit":
                assert sol.info["work"] >= 0.5 * wl


def test_work_limit_as_solver_option(mpc) -> None:
    H, F, Ad, Bd = mpc
    f = F @ (3.0 * mpc_states(Ad, Bd, 3)[2])
    a = make_solver("bnb", H, block_size=4, work_limit=1e-3).solve(f)
    b = make_solver("bnb", H, block_size=4).solve(f, work_limit=1e-3)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.info["work"] == b.info["work"]
    c = make_solver("bnb", H, block_size=4, work_limit=1e-3).solve(f, work_limit=3e-3)
    assert c.info["work"] > a.info["work"]  # the call's limit overrides the default


@pytest.mark.parametrize("bad", [-1.0, 0.0, float("nan"), "5ms"])
def test_work_limit_validated(bad) -> None:
    s = make_solver("bnb", np.eye(3), warmup=False)
    with pytest.raises(ValueError, match="work_limit"):
        s.solve(np.zeros(3), work_limit=bad)
    with pytest.raises(ValueError, match="work_limit"):
        make_solver("bnb", np.eye(3), work_limit=-1.0)


def test_mpc_plan_under_work_limit_independent_of_load(planar, cpu_burner) -> None:
    """The same closed-loop MPC run (every valve edge) with and without a busy neighbour."""
    from cdpr_damping.controllers.mpc import MPCController
    from cdpr_damping.simulate import simulate

    def run():
        ctrl = MPCController(N=40, time_limit=None, solver_options={"work_limit": 2e-3})
        log = simulate(planar, ctrl, DX0_PLANAR, t_end=0.2)
        return log

    loaded = run()
    cpu_burner.kill()
    cpu_burner.join()
    idle = run()
    np.testing.assert_array_equal(loaded.valve_times, idle.valve_times)
    np.testing.assert_array_equal(loaded.valve_states, idle.valve_states)
    np.testing.assert_array_equal(loaded.diagnostics["objective"], idle.diagnostics["objective"])
    assert np.any(loaded.diagnostics["status"] == 4)  # some steps stopped by the budget


@pytest.mark.gurobi
def test_gurobi_work_limit_deterministic(mpc) -> None:
    pytest.importorskip("gurobipy")
    H, F, Ad, Bd = mpc
    f = F @ np.array([4e-4, -3e-4, 8e-4, 1e-3, 0.0, -2e-3])
    a = make_solver("gurobi", H).solve(f, work_limit=0.02)
    b = make_solver("gurobi", H).solve(f, work_limit=0.02)
    check_solution(a, H, f)
    assert a.status in ("work_limit", "optimal")
    np.testing.assert_array_equal(a.x, b.x)
    assert a.status == b.status and a.nodes == b.nodes


@pytest.mark.daqp
def test_daqp_refuses_work_limit() -> None:
    pytest.importorskip("daqp")
    with pytest.raises(ValueError, match="work limit"):
        make_solver("daqp", np.eye(3)).solve(np.zeros(3), work_limit=1e-3)


def test_enumerate_accepts_work_limit() -> None:
    H = np.array([[2.0, 1.0], [1.0, 2.0]])
    sol = solve_miqp(H, [-1.5, -1.0], solver="enumerate", work_limit=1e-3)
    assert sol.status == "optimal" and sol.x.tolist() == [1.0, 0.0]
