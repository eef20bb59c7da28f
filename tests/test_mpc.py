"""MPC allocation: condensation against simulated trajectories, warm start, deadlines."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping.controllers.mpc import MPCController, condense, prediction_matrices
from cdpr_damping.linear import linearize
from cdpr_damping.simulate import simulate
from cdpr_damping.solvers import STATUS_CODES, Solution

from .conftest import DX0_PLANAR

Q = np.diag([1e7, 4e7, 1e7])


def trajectory_cost(Ad, Bd, Qx, r, P, x0, U, n_a, w_s=0.0, u_prev=None):
    """Cost of eq. 32 by simulating the linear model step by step (the independent check)."""
    N = len(U) // n_a
    x = x0.copy()
    J = 0.0
    prev = np.zeros(n_a) if u_prev is None else u_prev
    for k in range(N):
        u = U[k * n_a:(k + 1) * n_a]
        J += x @ Qx @ x + r * u @ u + w_s * np.sum((u - prev) ** 2)
        prev = u
        x = Ad @ x + Bd @ u
    return J + x @ P @ x


@pytest.fixture(scope="module")
def discrete(planar):
    return linearize(planar).c2d(0.01)


@pytest.mark.parametrize("w_s", [0.0, 3.0])
def test_condensed_cost_equals_trajectory_cost(discrete, w_s):
    N, n_a = 40, 4
    prob = condense(discrete.Ad, discrete.Bd, Q, 0.1, N, w_s=w_s)
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    Qx = C.T @ Q @ C
    rng = np.random.default_rng(0)
    for _ in range(10):
        x0 = np.r_[rng.normal(0, 0.02, 3), rng.normal(0, 0.1, 3)]
        U = rng.integers(0, 2, N * n_a).astype(float)
        u_prev = rng.integers(0, 2, n_a).astype(float)
        ref = trajectory_cost(discrete.Ad, discrete.Bd, Qx, 0.1, Qx, x0, U, n_a, w_s, u_prev)
        assert prob.cost(U, x0, u_prev) == pytest.approx(ref, rel=1e-10)


def test_hessian_structure(discrete):
    prob = condense(discrete.Ad, discrete.Bd, Q, 0.1, 40)
    H = prob.H
    np.testing.assert_allclose(H, H.T)
    ev = np.linalg.eigvalsh(H)
    assert ev.min() == pytest.approx(0.2, rel=1e-6)  # 2 r: H = 2 (Gamma'QGamma + r I)
    assert (ev > 1.0).sum() < 60  # nearly low rank (few slow modes)


def test_prediction_matrices(discrete):
    Phi, Gamma = prediction_matrices(discrete.Ad, discrete.Bd, 5)
    x0 = np.ones(6)
    U = np.arange(20.0) % 2
    x = x0.copy()
    for k in range(5):
        np.testing.assert_allclose((Phi @ x0 + Gamma @ U)[6 * k:6 * k + 6], x, atol=1e-12)
        x = discrete.Ad @ x + discrete.Bd @ U[4 * k:4 * k + 4]


def test_first_move_is_optimal_on_small_horizon(planar):
    # N = 4: 16 binaries, small enough for the brute-force oracle
    exact = MPCController(N=4, solver="enumerate", time_limit=None)
    bnb = MPCController(N=4, solver="bnb", time_limit=None)
    model = linearize(planar)
    for c in (exact, bnb):
        c.reset(planar, model, 0.01)
    rng = np.random.default_rng(5)
    for _ in range(5):
        state = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)]
        a, b = exact.solve(state), bnb.solve(state)
        assert b.objective == pytest.approx(a.objective, rel=1e-9, abs=1e-9)


class RecordingSolver:
    """Stands in for a backend: records the warm starts, returns a fixed plan."""

    def __init__(self, n, status="optimal", fail=False):
        self.n, self.status, self.fail = n, status, fail
        self.warm = []

    def solve(self, f, time_limit=None, warm_start=None, work_limit=None):
        self.warm.append(np.array(warm_start))
        if self.fail:
            raise RuntimeError("backend crashed")
        x = np.zeros(self.n)
        x[len(self.warm) % self.n] = 1.0
        return Solution(x=x, objective=float(f @ x), bound=float(f @ x) - 1.0,
                        status=self.status, solve_time=1e-4, nodes=3, solver="rec")


def test_shifted_plan_is_the_warm_start(planar):
    ctrl = MPCController(N=10)
    ctrl.reset(planar, linearize(planar), 0.01)
    ctrl.solver = RecordingSolver(40)
    plans = []
    for k in range(3):
        cmd = ctrl.step(0.01 * k, np.r_[DX0_PLANAR, np.zeros(3)])
        plans.append(ctrl.last_solution.x.copy())
        np.testing.assert_array_equal(cmd.states_at(0.005), plans[-1][:4])
    np.testing.assert_array_equal(ctrl.solver.warm[0], np.zeros(40))
    for k in (1, 2):
        np.testing.assert_array_equal(ctrl.solver.warm[k], np.r_[plans[k - 1][4:], np.zeros(4)])


def test_solver_failure_never_crashes_the_loop(planar):
    ctrl = MPCController(N=10)
    ctrl.reset(planar, linearize(planar), 0.01)
    ctrl.solver = RecordingSolver(40, fail=True)
    with pytest.warns(RuntimeWarning, match="backend crashed"):
        cmd = ctrl.step(0.0, np.r_[DX0_PLANAR, np.zeros(3)])
    assert cmd.info["status"] == STATUS_CODES["error"]
    ctrl.step(0.01, np.r_[DX0_PLANAR, np.zeros(3)])  # counted, not warned again
    assert ctrl.n_errors == 2
    np.testing.assert_array_equal(cmd.states_at(0.0), 0)


def test_tiny_deadline_in_closed_loop(planar):
    """A 1 ms limit in the loop: every step returns a binary plan, flagged, and no crash."""
    ctrl = MPCController(time_limit=1e-3)
    log = simulate(planar, ctrl, DX0_PLANAR, t_end=0.5)
    status = log.diagnostics["status"]
    assert set(np.unique(status)) <= {STATUS_CODES["optimal"], STATUS_CODES["time_limit"]}
    assert np.any(status == STATUS_CODES["time_limit"])
    assert set(np.unique(log.valve_states)) <= {0, 1}
    for key in ("objective", "solve_time", "nodes", "step_time"):
        assert np.all(np.isfinite(log.diagnostics[key]))
    # the bound is -inf when nothing was proven in time, never above the plan's cost
    assert np.all(log.diagnostics["bound"] <= log.diagnostics["objective"] + 1e-6)
    assert np.all(log.diagnostics["gap"] >= 0)


def test_mpc_damps(planar):
    ol = simulate(planar, None, DX0_PLANAR, t_end=2.0)
    cl = simulate(planar, MPCController(time_limit=5e-3), DX0_PLANAR, t_end=2.0)
    rms = lambda log: np.sqrt(np.mean(log.dx**2, axis=0))  # noqa: E731
    assert np.all(rms(cl) < 0.9 * rms(ol))


def test_bad_parameters(planar):
    with pytest.raises(ValueError, match="known solvers"):
        MPCController(solver="cplex")
    with pytest.raises(ValueError, match="'r': must be > 0"):
        MPCController(r=0.0)
    ctrl = MPCController(Q=[1.0, 2.0])
    with pytest.raises(ValueError, match="3x3 matrix for this robot"):
        ctrl.reset(planar, linearize(planar), 0.01)


def test_planners_check_the_robot_alike(planar, spatial):
    """The MPC and the continuous MPC refuse a Q of the wrong size and a robot without
    thrusters with the same messages; valves that cannot push every way: the MPC warns (it
    plans with what they can do), the continuous MPC refuses."""
    from dataclasses import replace

    from cdpr_damping.controllers.continuous_mpc import ContinuousMPCSettings
    from cdpr_damping.controllers.mpc import MPCSettings
    from cdpr_damping.errors import SettingsError

    def robot_with(keep):
        arr = dict(planar.arrays)
        arr.update(thruster_positions=planar.thruster_positions[keep],
                   thruster_directions=planar.thruster_directions[keep],
                   T_max=planar.T_max[keep])
        return replace(planar, thrusters=tuple(planar.thrusters[i] for i in keep), arrays=arr)

    mpc, cmpc = MPCSettings(), ContinuousMPCSettings()
    for robot, match in ((spatial, "'Q': must be 6 numbers or a 6x6 matrix"),
                         (robot_with([]), "has no thrusters")):
        with pytest.raises(SettingsError, match=match) as a:
            mpc.check_robot(robot)
        with pytest.raises(SettingsError, match=match) as b:
            cmpc.check_robot(robot)
        assert str(a.value) == str(b.value)
    three = robot_with([0, 2, 3])
    with pytest.raises(SettingsError, match="cannot push") as refused:
        cmpc.check_robot(three)
    with pytest.warns(UserWarning, match="^MPC: robot 'planar-3c4t': the valves cannot push"
                      ) as warned:
        mpc.check_robot(three)
    assert str(warned[0].message) == f"MPC: {refused.value.problem}"
    assert warned[0].filename == __file__  # the warning points at the caller
    mpc.check_robot(planar)
    cmpc.check_robot(planar)


def test_free_response_terminal_cost(planar):
    """P is the cost of coasting with the cable-damped model: check it against a long sum."""
    ctrl = MPCController(N=5, terminal="free-response", time_limit=None)
    ctrl.reset(planar, linearize(planar), 0.01)
    Ac = linearize(planar, cable_damping=True).c2d(0.01).A
    Qx = ctrl.problem.Qx
    P_sum, Ak = np.zeros((6, 6)), np.eye(6)
    for _ in range(20000):  # the slowest mode decays in a few hundred steps
        P_sum += Ak.T @ Qx @ Ak
        Ak = Ac @ Ak
    np.testing.assert_allclose(ctrl.problem.P, P_sum, rtol=1e-8)
    with pytest.raises(ValueError, match="terminal"):
        MPCController(terminal="lqr")


def test_delayed_condensation_equals_a_fine_simulation(planar):
    """With an input delay, the condensed cost equals the cost of the trajectory of the
    continuous linear model driven by the plan delayed by that much (the moves already
    applied act first), computed with fine exact steps. J has no constant term, so plans are
    compared with the zero plan of the same state and past moves."""
    from cdpr_damping.controllers.mpc import delayed_input_matrices

    lm = linearize(planar)
    Ts, N, n_a = 0.01, 6, 4
    rng = np.random.default_rng(2)
    for delay in (0.0, 0.004, 0.013):
        Ad, Bs = delayed_input_matrices(lm.A, lm.B, Ts, delay)
        prob = condense(Ad, Bs, Q, 0.1, N)
        p = prob.n_past
        assert p == int(np.ceil(delay / Ts))
        for _ in range(3):
            U = rng.integers(0, 2, N * n_a).astype(float)
            past = rng.integers(0, 2, p * n_a).astype(float)
            x0 = np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)])
            J = 0.5 * U @ prob.H @ U + prob.linear_term(x0, None, past) @ U
            ref = (_fine_cost(lm, x0, past, U, Ts, N, n_a, delay, p)
                   - _fine_cost(lm, x0, past, np.zeros_like(U), Ts, N, n_a, delay, p))
            assert J == pytest.approx(ref, rel=1e-6, abs=1e-6)


def _fine_cost(lm, x0, past, U, Ts, N, n_a, delay, p):
    import scipy.linalg

    w = np.concatenate([past, U]).reshape(-1, n_a)
    dt = 1e-4
    E = scipy.linalg.expm(np.block([[lm.A, lm.B], [np.zeros((4, 10))]]) * dt)
    x, cost = x0.copy(), 0.0
    steps = int(round(Ts / dt))
    for k in range(N):
        cost += x[:3] @ Q @ x[:3] + 0.1 * U[k * n_a:(k + 1) * n_a].sum()
        for j in range(steps):
            t = k * Ts + (j + 0.5) * dt - delay
            idx = int(np.floor(t / Ts)) + p
            u = w[idx] if idx >= 0 else np.zeros(n_a)
            x = E[:6, :6] @ x + E[:6, 6:] @ u
    return cost + x[:3] @ Q @ x[:3]


def test_reconfigured_mpc_equals_a_fresh_mpc_without_the_valve(planar):
    """Valve 2 marked failed: the MPC plans over the other three exactly as an MPC built for
    a robot without that thruster (and never commands the failed valve)."""
    from dataclasses import replace

    from cdpr_damping.controllers.base import ActuatorInfo

    mpc = MPCController(N=8, time_limit=None)
    mpc.reset(planar, linearize(planar), 0.01)
    mpc.set_actuators(ActuatorInfo(T_max=planar.T_max, healthy=[True, False, True, True]))
    keep = [0, 2, 3]
    arr = dict(planar.arrays)
    arr.update(thruster_positions=planar.thruster_positions[keep],
               thruster_directions=planar.thruster_directions[keep], T_max=planar.T_max[keep])
    three = replace(planar, thrusters=tuple(planar.thrusters[i] for i in keep), arrays=arr)
    fresh = MPCController(N=8, time_limit=None)
    with pytest.warns(UserWarning, match="cannot push"):  # three valves leave a blind way
        fresh.reset(three, linearize(three), 0.01)
    np.testing.assert_allclose(mpc.problem.H, fresh.problem.H, rtol=1e-12)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x0 = np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)])
        a, b = mpc.step(0.0, x0), fresh.step(0.0, x0)
        assert a.close_at[1] == 0.0  # the failed valve is never commanded
        np.testing.assert_array_equal(a.close_at[keep], b.close_at)
