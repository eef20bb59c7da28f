"""The contract every solver backend honours, run on every backend that is installed.

For each backend in :data:`cdpr_damping.solvers.known_solvers` (skipped cleanly when its
package is missing): a feasible binary plan always; the objective recomputed from the plan;
``bound <= objective``; "optimal" only within the tolerance of the enumerated optimum;
the time limit honoured (generous bounds: the machine is shared); a warm start accepted and
never made worse; bad inputs and unknown options refused with a clear ``ValueError``;
deterministic work limits where supported. Independent checks: enumeration of all plans.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from cdpr_damping import solvers
from cdpr_damping.solvers import (
    STATUSES,
    SolverNotInstalledError,
    known_solvers,
    make_solver,
    optimality_tolerance,
    solve_miqp,
)

from .test_solvers import mpc_instance, mpc_states, random_qp


def _J(H, f, x):
    return float(0.5 * x @ H @ x + f @ x)


def _enumerated(H, f):
    n = H.shape[0]
    codes = np.arange(1 << n)
    X = ((codes[:, None] >> np.arange(n)) & 1).astype(float)
    vals = 0.5 * np.einsum("ij,ij->i", X @ H, X) + X @ f
    return float(vals.min())


@pytest.fixture(params=known_solvers)
def backend(request):
    name = request.param
    try:
        make_solver(name, np.eye(2))
    except SolverNotInstalledError as exc:
        pytest.skip(f"{name} not installed: {exc}")
    return name


def _solver(name, H, **opts):
    if name == "bnb":
        opts.setdefault("block_size", 4 if H.shape[0] % 4 == 0 and H.shape[0] >= 16 else 1)
    return make_solver(name, H, **opts)


def _contract(sol, H, f, name):
    n = H.shape[0]
    assert sol.x.shape == (n,) and sol.x.dtype == np.float64
    assert set(np.unique(sol.x)) <= {0.0, 1.0}, "plan not binary"
    assert sol.objective == pytest.approx(_J(H, f, sol.x), rel=1e-9, abs=1e-9)
    assert sol.bound <= sol.objective + optimality_tolerance(sol.objective)
    assert sol.status in STATUSES
    assert sol.solver == name
    assert sol.solve_time >= 0.0 and sol.nodes >= 0


SMALL = [(kind, seed) for kind in ("pd", "lowrank", "negf", "indef") for seed in range(3)]


@pytest.mark.parametrize("kind,seed", SMALL)
def test_optimal_means_enumerated_optimum(backend, kind, seed) -> None:
    n = 6 + 2 * seed
    H, f = random_qp(n, 77 + seed, kind)
    sol = _solver(backend, H).solve(f)
    _contract(sol, H, f, backend)
    best = _enumerated(H, f)
    assert sol.objective >= best - optimality_tolerance(best)
    if sol.certified:
        assert sol.objective <= best + optimality_tolerance(best)
        assert sol.bound >= best - 2 * optimality_tolerance(best)
    assert sol.status == "optimal"  # small problems, no limit: every backend finishes


def test_small_mpc_sequence(backend) -> None:
    H, F, Ad, Bd = mpc_instance(N=4)  # n = 16
    s = _solver(backend, H)
    for x0 in mpc_states(Ad, Bd, 5):
        f = F @ x0
        sol = s.solve(f)
        _contract(sol, H, f, backend)
        best = _enumerated(H, f)
        assert sol.certified
        assert sol.objective == pytest.approx(best, rel=1e-6, abs=1e-6)
    s.reset()


def test_time_limit_honoured_and_plan_feasible(backend) -> None:
    if backend == "enumerate":
        pytest.skip("enumerate ignores time limits (documented; bounded by 2^20 plans)")
    H, F, _, _ = mpc_instance()  # n = 160, near equilibrium: hard
    f = F @ np.array([4e-4, -3e-4, 8e-4, 1e-3, 0.0, -2e-3])
    s = _solver(backend, H)
    s.solve(f, time_limit=0.01)  # first call may load things
    for tl in (2e-3, 1e-2):
        t0 = time.perf_counter()
        sol = s.solve(f, time_limit=tl)
        wall = time.perf_counter() - t0
        _contract(sol, H, f, backend)
        assert sol.status in ("optimal", "time_limit")
        assert sol.objective <= 0.0 + 1e-9  # never worse than all-off
        assert wall < tl + 0.25  # generous: a shared machine deschedules processes


def test_warm_start_accepted_and_not_made_worse(backend) -> None:
    H, F, Ad, Bd = mpc_instance(N=4)  # n = 16
    f = F @ (3.0 * mpc_states(Ad, Bd, 4)[3])
    rng = np.random.default_rng(5)
    for _ in range(3):
        warm = (rng.random(16) < 0.3).astype(float)
        s = _solver(backend, H)
        kw = {} if backend == "enumerate" else {"time_limit": 2e-3}
        sol = s.solve(f, warm_start=warm, **kw)
        _contract(sol, H, f, backend)
        assert sol.objective <= _J(H, f, warm) + 1e-9
        sol = s.solve(f, warm_start=list(warm))  # any array-like
        _contract(sol, H, f, backend)


def test_one_shot_api(backend) -> None:
    H, f = random_qp(8, 3, "pd")
    solvers.clear_cache()
    sol = solve_miqp(H, f, solver=backend)
    _contract(sol, H, f, backend)
    assert sol.objective == pytest.approx(_enumerated(H, f), rel=1e-6, abs=1e-6)
    again = solve_miqp(H, f, solver=backend)
    assert again.info["setup_time"] == 0.0  # the per-H setup was kept
    np.testing.assert_array_equal(sol.x, again.x)


BAD_H = [
    (np.ones((2, 3)), "square"),
    (np.array([[1.0, 2.0], [0.0, 1.0]]), "symmetric"),
    (np.array([[np.nan, 0.0], [0.0, 1.0]]), "non-finite"),
    (np.zeros((0, 0)), "at least one"),
]


@pytest.mark.parametrize("H,msg", BAD_H)
def test_bad_hessian_refused(backend, H, msg) -> None:
    with pytest.raises(ValueError, match=msg):
        make_solver(backend, H)


@pytest.mark.parametrize("kw,msg", [
    ({"f": np.zeros(3)}, "f must have shape"),
    ({"f": np.array([np.inf, 0.0])}, "non-finite"),
    ({"warm_start": np.zeros(3)}, "warm_start"),
    ({"warm_start": np.array([np.nan, 0.0])}, "warm_start"),
    ({"time_limit": -1.0}, "time_limit"),
    ({"time_limit": float("nan")}, "time_limit"),
    ({"time_limit": "1 s"}, "time_limit"),
    ({"work_limit": -1.0}, "work_limit"),
])
def test_bad_inputs_refused(backend, kw, msg) -> None:
    H = np.array([[2.0, 1.0], [1.0, 2.0]])
    args = {"f": np.array([-1.5, -1.0]), **kw}
    s = make_solver(backend, H)
    with pytest.raises(ValueError, match=msg):
        s.solve(args.pop("f"), **args)


def test_unknown_option_refused(backend) -> None:
    with pytest.raises(ValueError, match=rf"solver '{backend}': unknown option\(s\) "
                                         r"bogus_option.*accepted: .*block_size"):
        make_solver(backend, np.eye(3), bogus_option=1)
    make_solver(backend, np.eye(3), block_size=1, threads=1)  # hints: accepted everywhere


def test_work_limit_deterministic_or_refused(backend) -> None:
    H, F, _, _ = mpc_instance(N=4)
    f = F @ np.array([4e-4, -3e-4, 8e-4, 1e-3, 0.0, -2e-3])
    try:
        a = _solver(backend, H).solve(f, work_limit=2e-3)
    except ValueError as exc:  # a backend without a deterministic limit says so
        assert "work limit" in str(exc)
        return
    b = _solver(backend, H).solve(f, work_limit=2e-3)
    _contract(a, H, f, backend)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.status == b.status and a.status in ("optimal", "work_limit")


def test_pure_python_path_gives_the_same_results() -> None:
    """bnb under NUMBA_DISABLE_JIT=1 (plain Python) certifies the same optima as compiled."""
    code = (
        "import numpy as np, json\n"
        "from tests.test_solvers import mpc_instance, mpc_states, random_qp\n"
        "from cdpr_damping.solvers import make_solver\n"
        "H, F, Ad, Bd = mpc_instance(N=4)\n"
        "s = make_solver('bnb', H, block_size=4, warmup=False)\n"
        "out = [s.solve(F @ x).objective for x in mpc_states(Ad, Bd, 4)]\n"
        "Hr, fr = random_qp(12, 4, 'indef')\n"
        "out.append(make_solver('bnb', Hr, block_size=1, warmup=False).solve(fr).objective)\n"
        "print(json.dumps(out))\n")
    import json

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    res = {}
    for jit in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": jit}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env, cwd=root, check=True, timeout=600).stdout
        res[jit] = json.loads(out.strip().splitlines()[-1])
    np.testing.assert_allclose(res["1"], res["0"], rtol=1e-9, atol=1e-9)
