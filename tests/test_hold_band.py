"""The MPCs' hold band (``hold_band``): fire nothing, solve nothing, while the robot left
alone (its linear model with cable damping) stays inside a band on the pose.

The coasting is checked against a second method (the fine exact simulation of the continuous
damped linear model with the moves already sent, its valve delay and a stuck-open valve); the
gate against the band test of that simulation; and the closed loop for what a hold step
commands.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from cdpr_damping.controllers.base import ActuatorInfo
from cdpr_damping.controllers.mpc import (
    Coasting,
    MPCController,
    MPCSettings,
    delayed_input_matrices,
    hold_coasting,
    in_hold_band,
)
from cdpr_damping.errors import SettingsError
from cdpr_damping.linear import linearize
from cdpr_damping.scenario import load_scenario

Q = np.diag([1e7, 4e7, 1e7])


def _fine_free_response(lm, x0, past, stuck, Ts, N, delay, p, dt=1e-4):
    """The states at ``k Ts`` (k = 0..N) of the continuous model with no new move: the
    moves ``past`` (``[u_{-p} .. u_{-1}]``) still acting, delayed by ``delay``, and the
    constant input ``stuck``."""
    n_a = lm.B.shape[1]
    nx = lm.A.shape[0]
    w = np.asarray(past, float).reshape(-1, n_a)
    E = scipy.linalg.expm(np.block([[lm.A, lm.B], [np.zeros((n_a, nx + n_a))]]) * dt)
    x, out = np.array(x0, float), [np.array(x0, float)]
    steps = int(round(Ts / dt))
    for k in range(N):
        for j in range(steps):
            t = k * Ts + (j + 0.5) * dt - delay
            idx = int(np.floor(t / Ts)) + p
            u = (w[idx] if 0 <= idx < p else np.zeros(n_a)) + stuck
            x = E[:nx, :nx] @ x + E[:nx, nx:] @ u
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("delay", [0.0, 0.004, 0.013])
def test_the_coasting_is_the_damped_models_response_with_no_new_move(planar, delay):
    lm = linearize(planar, cable_damping=True)
    assert np.any(lm.D_x)  # the cables damp
    Ts, N, n_a = 0.01, 12, planar.n_a
    Ad, Bs = delayed_input_matrices(lm.A, lm.B, Ts, delay)
    stuck = np.array([0.0, 1.0, 0.0, 0.0])  # valve 2 stuck open: a constant input
    coast = Coasting(Ad, Bs, N, B_const=sum(Bj @ stuck for Bj in Bs))
    p = len(Bs) - 1
    info = ActuatorInfo(T_max=planar.T_max, delay_open=delay, delay_close=delay,
                        stuck_open=stuck.astype(bool))
    held = hold_coasting(planar, lm.B, Ts, info, N)  # the controllers' own (valve 2 left out)
    rng = np.random.default_rng(7)
    for _ in range(3):
        x0 = np.concatenate([rng.normal(0, 0.002, 3), rng.normal(0, 0.02, 3)])
        past = rng.integers(0, 2, p * n_a).astype(float)
        ref = _fine_free_response(lm, x0, past, stuck, Ts, N, delay, p)
        tol = {"rtol": 1e-6, "atol": 1e-9 * np.abs(ref).max()}
        np.testing.assert_allclose(coast.states(x0, past), ref, **tol)
        past[1::n_a] = 0.0  # the stuck valve is not planned: its past moves are not kept
        ref = _fine_free_response(lm, x0, past, stuck, Ts, N, delay, p)
        free = np.delete(past.reshape(-1, n_a), 1, axis=1).ravel()
        np.testing.assert_allclose(held.states(x0, free), ref, **tol)


def _mpc(planar, band, delay=0.0):
    mpc = MPCController(N=10, time_limit=None, hold_band=band)
    mpc.reset(planar, linearize(planar), 0.01)
    if delay:
        mpc.set_actuators(ActuatorInfo(T_max=planar.T_max, delay_open=delay,
                                       delay_close=delay))
    calls = []
    solve = mpc.solver.solve

    def counted(*a, **k):
        calls.append(1)
        return solve(*a, **k)

    mpc.solver.solve = counted
    return mpc, calls


def test_a_state_whose_free_response_stays_in_the_band_fires_nothing_and_solves_nothing(
        planar):
    band = np.array([1e-3, 1e-3, 5e-3])
    mpc, calls = _mpc(planar, band)
    lmd = linearize(planar, cable_damping=True)  # what the gate predicts with
    rng = np.random.default_rng(3)
    held = solved = 0
    for _ in range(40):
        x0 = np.concatenate([rng.normal(0, 6e-4, 3), rng.normal(0, 6e-3, 3)])
        ref = _fine_free_response(lmd, x0, [], np.zeros(planar.n_a), 0.01, 10, 0.0, 0)
        inside = bool(np.all(np.abs(ref[:, :3]) <= band))
        before = len(calls)
        cmd = mpc.step(0.0, x0)
        assert (len(calls) == before) == inside  # solved exactly when outside
        assert cmd.info["hold"] == float(inside)
        if inside:
            held += 1
            assert not np.any(cmd.close_at > cmd.open_at)  # every valve closed
            assert "status" not in cmd.info  # no solve, no solver status
        else:
            solved += 1
    assert held and solved  # both branches were exercised


def test_a_hold_lets_the_moves_already_sent_act(planar):
    """With a valve delay, a move sent last period still acts: the gate predicts with it."""
    mpc, _ = _mpc(planar, 1e-3, delay=0.013)
    x0 = np.zeros(6)
    mpc._past[::planar.n_a] = 1.0  # valve 1 fired in the periods still acting: leaves it
    assert mpc.problem.n_past == 2
    assert not mpc.holds(x0)
    mpc._past[:] = 0.0
    assert mpc.holds(x0)


def test_a_valve_known_stuck_open_pushes_the_free_response_out_of_the_band(planar):
    mpc, _ = _mpc(planar, 1e-3)
    assert mpc.holds(np.zeros(6))
    mpc.set_actuators(ActuatorInfo(T_max=planar.T_max, stuck_open=[False, True, False, False]))
    assert mpc._coast.X_const is not None and not mpc.holds(np.zeros(6))


def test_a_zero_band_on_one_axis_never_holds(planar):
    mpc, calls = _mpc(planar, [1e-3, 1e-3, 0.0])
    assert not mpc.holds(np.zeros(6))
    mpc.step(0.0, np.zeros(6))
    assert calls and "hold" not in mpc.step(0.0, np.zeros(6)).info  # the band is off
    assert not in_hold_band(None, np.zeros(6), np.zeros(0), np.full(3, 1.0))


def test_without_a_band_the_command_has_no_hold_key(planar):
    mpc, _ = _mpc(planar, 0.0)
    assert "hold" not in mpc.step(0.0, np.zeros(6)).info


def test_the_on_time_mpc_holds_too(planar):
    mpc = MPCController(N=10, time_limit=None, input="on-time", hold_band=1e-3)
    mpc.reset(planar, linearize(planar), 0.01)
    cmd = mpc.step(0.0, np.zeros(6))
    assert cmd.info["hold"] == 1.0 and not np.any(cmd.close_at > cmd.open_at)
    assert mpc.step(0.01, np.array([5e-3, 0, 0, 0, 0, 0])).info["hold"] == 0.0


def test_the_continuous_mpc_holds_without_solving(planar):
    from cdpr_damping.controllers.continuous_mpc import ContinuousMPCController

    c = ContinuousMPCController(N=10, qp_solver="scipy", hold_band=1e-3)
    c.reset(planar, linearize(planar), 0.01)
    calls = []
    solve = c.qp.solve
    c.qp.solve = lambda f: calls.append(1) or solve(f)
    cmd = c.step(0.0, np.zeros(6))
    assert cmd.info["hold"] == 1.0 and not calls and not np.any(cmd.close_at > cmd.open_at)
    cmd = c.step(0.01, np.array([5e-3, 0, 0, 0, 0, 0]))
    assert cmd.info["hold"] == 0.0 and calls and cmd.info["status"] == 0.0


@pytest.mark.parametrize("modulation", ["pwm", "pwpf", "sigma-delta"])
def test_the_continuous_mpc_closes_every_valve_when_it_holds_whatever_its_modulator(
        planar, modulation):
    """A modulator with memory (PWPF's filter) would keep a valve open into the held period
    (found in review): holding closes every valve and clears that memory."""
    from cdpr_damping.controllers.continuous_mpc import ContinuousMPCController

    c = ContinuousMPCController(N=10, qp_solver="scipy", hold_band=1e-3, modulation=modulation)
    c.reset(planar, linearize(planar), 0.01)
    fired = False
    for k in range(3):  # fire into a deviation first
        cmd = c.step(0.01 * k, np.array([8e-3, -6e-3, 1e-2, 0.05, 0.0, 0.0]))
        fired |= bool(np.any(cmd.close_at > cmd.open_at))
    assert fired
    cmd = c.step(0.03, np.zeros(6))
    assert cmd.info["hold"] == 1.0 and not np.any(cmd.close_at > cmd.open_at)
    assert not np.any(c._u_prev) and not np.any(c._past)


@pytest.mark.parametrize("cls", ["mpc", "continuous-mpc"])
def test_a_bad_band_is_refused_naming_the_field(planar, cls):
    from cdpr_damping.controllers.continuous_mpc import ContinuousMPCSettings

    make = MPCSettings if cls == "mpc" else ContinuousMPCSettings
    with pytest.raises(SettingsError, match="hold_band"):
        make(hold_band=-1e-3)
    with pytest.raises(SettingsError, match="hold_band"):
        make(hold_band=[1e-3, "a", 1e-3])
    with pytest.raises(SettingsError, match="hold_band"):
        make(hold_band=[1e-3, 1e-3]).check_robot(planar)  # the planar robot has 3 axes


def test_a_closed_loop_with_a_band_fires_nothing_on_its_hold_steps(planar):
    """The paper's run (ideal world, 1.5 s): every step that held commanded every valve
    closed, the run's diagnostics say which steps held, and it switched no more than the
    same MPC without the band."""
    from cdpr_damping.simulate import simulate

    from .conftest import DX0_PLANAR

    runs, commands = {}, []
    for band in (0.0, 1e-3):
        mpc = MPCController(N=20, time_limit=None, work_limit=2e-3, switch_penalty=1.0,
                            hold_band=band)
        step = mpc.step
        if band:
            def recorded(t, x, step=step):
                cmd = step(t, x)
                commands.append(cmd)
                return cmd

            mpc.step = recorded
        runs[band] = simulate(planar, mpc, DX0_PLANAR, t_end=1.5, Ts=0.01)
    hold = runs[1e-3].diagnostics["hold"]
    assert len(hold) == len(commands) and np.nansum(hold) > 50
    for h, cmd in zip(hold, commands, strict=True):
        assert h == cmd.info["hold"]
        if h == 1.0:
            assert not np.any(cmd.close_at > cmd.open_at)

    def switches(lg):
        return int(np.abs(np.diff(np.asarray(lg.valve_states, int), axis=0)).sum())

    assert switches(runs[1e-3]) <= switches(runs[0.0])


def test_the_hold_band_on_the_real_robot_with_a_fault_and_a_kick():
    """Features together: motion capture and a Kalman filter, real valves (delays, minimum
    pulse), a tank, a stuck-open valve found and reconfigured by the detector, and a kick.
    The run ends with finite states; the steps that held have no solver status, the others
    one; it held before the fault, and the detector found the stuck valve."""
    from cdpr_damping.disturbances import Kick
    from cdpr_damping.experiment import run_controller, with_budget
    from cdpr_damping.valves import FaultSettings

    sc = load_scenario("real-robot").replace(
        t_end=3.5, faults=(FaultSettings(valve=2, kind="stuck_open", t=1.2),),
        kicks=(Kick(t=2.2, duration=0.02, wrench=(10.0, -10.0, 0.5)),))
    spec = with_budget(sc.controller("MPC-ws").with_params(hold_band=1e-3), "work")
    log = run_controller(sc, spec)
    d = log.diagnostics
    hold = d["hold"]
    assert np.all(np.isfinite(log.dx)) and np.isin(hold, (0.0, 1.0)).all()
    # no solver status on the steps that held, one on every other step
    assert np.all(np.isnan(d["status"][hold == 1.0]))
    assert np.all(np.isfinite(d["status"][hold == 0.0]))
    found = [x for x in log.fdi.detections if x.valve == 2 and x.kind == "stuck_open"]
    assert found, log.fdi.detections
    before = np.arange(len(hold)) * sc.Ts < 1.2
    assert np.sum(hold[before] == 1.0) > 10
