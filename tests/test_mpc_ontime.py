"""The on-time MPC input (issue 20): exact pulse responses, the command's placement and
merging, the bounds, the prediction error against the exact discretisation, the loop."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cdpr_damping.controllers.mpc import (
    MPCController,
    MPCSettings,
    delayed_input_matrices,
    ontime_bounds,
    ontime_command,
    ontime_model_error,
    ontime_response,
    ontime_round,
)
from cdpr_damping.errors import SettingsError
from cdpr_damping.linear import linearize
from cdpr_damping.metrics import switch_count
from cdpr_damping.simulate import simulate
from cdpr_damping.valves import ValveDriver, ValveSettings, command_edges

from .conftest import DX0_PLANAR

Ts = 0.01


def _ode_response(A, B, a, b, t_end, col):
    """x(t_end) from x(0) = 0 with input column ``col`` on over [a, b): an ODE solver."""
    def rhs(t, x):
        return A @ x + (B[:, col] if a <= t < b else 0.0)

    sol = solve_ivp(rhs, (0.0, t_end), np.zeros(A.shape[0]), method="DOP853", rtol=1e-11,
                    atol=1e-14, max_step=2e-4)
    return sol.y[:, -1]


@pytest.mark.parametrize("a,b", [(0.0, 0.004), (0.0063, 0.01), (0.002, 0.017)])
def test_pulse_response_equals_an_ode_solution(planar, a, b):
    lm = linearize(planar)
    A, B = lm.A, lm.B
    Bs = ontime_response(A, B, Ts, a, b)
    Ad, _ = delayed_input_matrices(A, B, Ts)
    x = np.zeros(A.shape[0])
    for Bj in Bs:
        x = Ad @ x + Bj[:, 1]
    ref = _ode_response(A, B, a, b, len(Bs) * Ts, 1)
    np.testing.assert_allclose(x, ref, rtol=1e-6, atol=1e-12 * np.abs(ref).max())


def test_full_pulse_is_the_binary_model(planar):
    lm = linearize(planar)
    Ad, Bs = delayed_input_matrices(lm.A, lm.B, Ts)
    np.testing.assert_allclose(ontime_response(lm.A, lm.B, Ts, 0.0, Ts)[0], Bs[0],
                               rtol=1e-12, atol=1e-15)
    err = ontime_model_error(lm.A, lm.B, Ts, 40, fractions=np.array([1.0]))
    assert err["vs_full"] < 1e-10


def test_model_error_is_a_placement_error(planar):
    """The chord's error is bounded by the half-period timing error of the pulse: small
    against the full pulse, larger against the pulse itself."""
    lm = linearize(planar)
    err = ontime_model_error(lm.A, lm.B, Ts, 40, Q=np.diag([1e7, 4e7, 1e7]))
    assert 0.0 < err["vs_full"] < 0.5
    assert err["vs_own"] >= err["vs_full"]


def test_command_places_and_merges_pulses():
    v = np.array([0.3, 1.0, 0.0, 0.5])
    even, odd = ontime_command(v, Ts, 0), ontime_command(v, Ts, 1)
    np.testing.assert_allclose(even.close_at[[0, 1, 3]], Ts)
    np.testing.assert_allclose(even.close_at - even.open_at, v * Ts)
    np.testing.assert_allclose(odd.open_at, 0.0)
    np.testing.assert_allclose(odd.close_at, v * Ts)
    # an end-aligned pulse then a start-aligned one: no edge at the boundary
    edges = command_edges(odd, Ts, before=np.array([1, 1, 0, 1]))
    assert edges[0] == [(pytest.approx(0.3 * Ts), 0)]
    assert edges[3] == [(pytest.approx(0.5 * Ts), 0)]
    # the metric counts the merged pulse once: open at 7 ms, close at 13 ms = 2 switches
    times = np.array([0.0, 0.007, 0.013, 0.02])
    states = np.array([[0], [1], [0]])
    assert switch_count(times, states) == 2


def test_bounds_from_the_valves():
    lo, part = ontime_bounds(Ts, 1e-3)
    assert (lo, part) == (pytest.approx(0.1), 1.0)  # ideal valves: any pulse up to the period
    lo, part = ontime_bounds(Ts, 1e-3, min_on=2e-3, min_off=2e-3, delay_open=1e-3,
                             delay_close=1.5e-3)
    assert lo == pytest.approx(0.2) and part == pytest.approx(0.8)  # min_off before a full one
    lo, _ = ontime_bounds(Ts, 1e-3, min_on=1e-3, delay_open=1e-3, delay_close=2.5e-3)
    assert lo == pytest.approx(0.25)  # the command (tau - 1.5 ms) lasts min_pulse
    lo, part = ontime_bounds(Ts, 1e-3, delay_open=2e-3, delay_close=1e-3)
    assert part == pytest.approx(0.9)  # the command (tau + 1 ms) fits in the period
    # the command makes the physical pulse v Ts long through the delays
    cmd = ontime_command(np.array([0.4]), Ts, 1, delta=5e-4)
    assert cmd.close_at[0] == pytest.approx(0.4 * Ts - 5e-4)
    # ... once per opening: a start-aligned pulse that continues one is not trimmed again
    cmd = ontime_command(np.array([0.4]), Ts, 1, delta=5e-4, open_at_start=np.array([True]))
    assert cmd.close_at[0] == pytest.approx(0.4 * Ts)
    # a full period: from delta when it opens the valve, from 0 when it continues
    cmd = ontime_command(np.array([1.0, 1.0]), Ts, 0, delta=5e-4,
                         open_at_start=np.array([False, True]))
    np.testing.assert_allclose(cmd.open_at, [5e-4, 0.0])
    np.testing.assert_allclose(cmd.close_at, Ts)
    with pytest.raises(SettingsError, match="min_pulse"):
        ontime_bounds(Ts, 8.5e-3, min_off=2e-3)
    # between the longest partial pulse and the full period: the nearer of the two
    np.testing.assert_allclose(ontime_round(np.array([0.0, 0.5, 0.8, 0.85, 0.9, 0.95, 1.0]),
                                            0.8), [0.0, 0.5, 0.8, 0.8, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(ontime_round(np.array([0.93]), 1.0), [0.93])


@pytest.mark.parametrize("delay_open,delay_close", [(0.0, 0.0), (1e-3, 1.5e-3), (2e-3, 1e-3)])
def test_commanded_plans_never_need_the_valve_driver(delay_open, delay_close):
    """Any plan in the box, rounded (:func:`ontime_round`) and commanded period by period as
    the controller does, gives physical pulses and gaps no shorter than the valves'
    ``min_on`` and ``min_off``, so the driver never stretches one; consecutive periods merge
    exactly when the valve is open across their boundary, and each opening lasts the sum of
    its periods' physical on-times ``v Ts`` (exact for ``delay_close >= delay_open``; with a
    longer opening delay, an opening that starts with a full period is that much shorter).
    Checked on :class:`~cdpr_damping.valves.ValveDriver`, the plant's own valves."""
    m = 2e-3
    settings = ValveSettings(delay_open=delay_open, delay_close=delay_close, min_on=m,
                             min_off=m)
    delta = delay_close - delay_open
    lo, part = ontime_bounds(Ts, 1e-3, m, m, delay_open, delay_close)
    rng = np.random.default_rng(20261224)
    n_a, K = 4, 400
    kind = rng.integers(0, 4, size=(K, n_a))  # off, partial, between, full
    v = np.where(kind == 0, 0.0, np.where(kind == 1, rng.uniform(lo, part, (K, n_a)),
                                          np.where(kind == 2, rng.uniform(part, 1.0, (K, n_a)),
                                                   1.0)))
    v = ontime_round(v, part)
    v[-1] = 0.0  # every valve closed at the end
    drv = ValveDriver(n_a, settings)
    free = ValveDriver(n_a, settings.replace(min_on=0.0, min_off=0.0))  # enforces nothing
    open_end = np.zeros(n_a, dtype=bool)
    for k in range(K):
        cmd = ontime_command(v[k], Ts, k, None, delta, open_end)
        drv.command(k * Ts, k * Ts, Ts, cmd)
        free.command(k * Ts, k * Ts, Ts, cmd)
        open_end = (cmd.close_at >= Ts) & (cmd.close_at > cmd.open_at)
    t_end = (K + 1) * Ts
    for i in range(n_a):
        # the driver that enforces min_on / min_off changed no edge
        assert drv.times[i] == free.times[i] and drv.states[i] == free.states[i]
        ivs = drv.intervals(i, 0.0, t_end)
        lengths = np.array([b - a for a, b in ivs])
        gaps = np.array([b[0] - a[1] for a, b in zip(ivs[:-1], ivs[1:], strict=True)])
        assert lengths.min() >= m - 1e-12 and gaps.min() >= m - 1e-12
        # the openings the plan makes: periods merge when the valve is open across the
        # boundary (an end-aligned or full pulse, then a start-aligned or full one)
        on = v[:, i] > 0
        ends_open = on & ((np.arange(K) % 2 == 0) | (v[:, i] >= 1.0))
        starts_open = on & ((np.arange(K) % 2 == 1) | (v[:, i] >= 1.0))
        merge = ends_open[:-1] & starts_open[1:]
        first = on & ~np.r_[False, merge]
        groups = np.cumsum(first) - 1
        want = np.bincount(groups[on], weights=v[on, i] * Ts)
        assert len(ivs) == first.sum()
        if delta >= 0.0:
            np.testing.assert_allclose(lengths, want, rtol=0, atol=1e-12)
        else:  # an opening that starts with a full period cannot be commanded before it
            full_first = (v[first, i] >= 1.0)
            np.testing.assert_allclose(lengths, want + np.where(full_first, delta, 0.0),
                                       rtol=0, atol=1e-12)


def test_settings_checked():
    with pytest.raises(SettingsError, match="input"):
        MPCSettings(input="pwm")
    with pytest.raises(SettingsError, match="semi-continuous"):
        MPCSettings(input="on-time", solver="enumerate")
    with pytest.raises(SettingsError, match="min_pulse"):
        MPCSettings(input="on-time", min_pulse=0.0)


def test_ontime_loop_plans_pulses_in_the_box_and_damps(planar):
    ctrl = MPCController(input="on-time", switch_penalty=0.5, time_limit=None,
                         work_limit=2e-3, N=20)
    log = simulate(planar, ctrl, DX0_PLANAR, t_end=1.0)
    ol = simulate(planar, None, DX0_PLANAR, t_end=1.0)
    rms = lambda lg: np.sqrt(np.mean(lg.dx**2, axis=0))  # noqa: E731
    assert np.all(rms(log) < 0.9 * rms(ol))
    lo, hi = ctrl.on_box
    # every physical pulse (valve open intervals) lasts at least tau_min, and some are
    # shorter than a period (the input is used)
    lengths = []
    t = log.valve_times  # state j holds on [t[j], t[j+1])
    for i in range(planar.n_a):
        s = np.concatenate([[0], log.valve_states[:, i].astype(int), [0]])
        edges = np.concatenate([[t[0]], t[1:-1], [t[-1]], [t[-1]]])
        ups = edges[np.flatnonzero(np.diff(s) == 1)]
        downs = edges[np.flatnonzero(np.diff(s) == -1)]
        lengths += list((downs - ups)[downs < t[-1]])
    lengths = np.array(lengths)
    assert lengths.size > 0
    assert lengths.min() >= lo * Ts - 1e-9
    assert np.any(np.abs(lengths / Ts - np.round(lengths / Ts)) > 0.05)


@pytest.mark.parametrize("name", ["paper-table3", "paper-table3-extended", "paper-table3-tuned",
                                  "real-robot", "real-robot-tuned", "faults", "spatial-demo"])
def test_both_input_types_run_in_every_shipped_scenario(name):
    """Issue 20: the binary and the on-time MPC run in every shipped scenario (its robot, its
    sensing, valves and tank): a few periods each, finite states and every commanded edge
    inside its period."""
    from cdpr_damping.scenario import load_scenario, shipped_scenarios

    assert name in shipped_scenarios()
    sc = load_scenario(name)
    sc = sc.replace(t_end=8 * sc.Ts, faults=(), kicks=())
    spec = next((s for s in sc.controllers if s.type == "mpc"), None)
    assert spec is not None, f"{name} has no MPC"
    for kind in ("binary", "on-time"):
        s = spec.with_params(input=kind, N=min(spec.settings.N, 10))
        log = sc.simulate(s.build())
        width = log.cmd_close - log.cmd_open
        assert np.all(np.isfinite(log.x)) and log.cmd_open.shape[0] == 8, (name, kind)
        assert np.all((width <= 0) | (log.cmd_open >= -1e-12)), (name, kind)
        assert np.all((width <= 0) | (log.cmd_open <= sc.Ts + 1e-12)), (name, kind)


def test_loading_a_scenario_compiles_no_kernels():
    """Checking an MPC's settings (binary and on-time: ``real-robot`` has both) probes its
    solver's options without its one-off kernel warm-up: loading a scenario costs no
    compilation (a fresh process, so that no earlier test has warmed the kernels)."""
    import subprocess
    import sys

    code = ("from cdpr_damping import load_scenario\n"
            "from cdpr_damping.solvers import bnb\n"
            "sc = load_scenario('real-robot')\n"
            "assert {c.settings.input for c in sc.controllers if c.type == 'mpc'} == "
            "{'binary', 'on-time'}\n"
            "print(bnb._WARM)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"


def test_the_on_time_mpc_on_the_real_robot_with_a_fault_a_kick_and_a_tank():
    """Features together: motion capture and a Kalman filter, the real valves (delays, 2 ms
    minimum pulse and gap), a tank, a valve stuck open found by the detector (the MPC is
    rebuilt for it), and a kick. The run ends with finite states, the fault is found, and
    the commands the on-time MPC sent, replayed through the plant's valve driver, needed no
    minimum pulse or gap enforced (the same edges as a driver that enforces none), across
    the reconfiguration too."""
    from cdpr_damping.controllers.base import ValveCommand
    from cdpr_damping.disturbances import Kick
    from cdpr_damping.experiment import run_controller, with_budget
    from cdpr_damping.scenario import load_scenario
    from cdpr_damping.valves import FaultSettings

    sc = load_scenario("real-robot").replace(
        t_end=2.5, faults=(FaultSettings(valve=2, kind="stuck_open", t=0.9),),
        kicks=(Kick(t=1.6, duration=0.02, wrench=(10.0, -10.0, 0.5)),))
    assert sc.tank is not None and sc.valves.min_off > 0
    log = run_controller(sc, with_budget(sc.controller("MPC-ot"), "work"))
    assert np.all(np.isfinite(log.x))
    assert any(x.valve == 2 for x in log.fdi.detections), log.fdi.detections
    told = sc.valves.told()
    drv = ValveDriver(sc.robot.n_a, told)
    free = ValveDriver(sc.robot.n_a, told.replace(min_on=0.0, min_off=0.0))
    for k in range(log.cmd_open.shape[0]):
        cmd = ValveCommand(log.cmd_open[k], log.cmd_close[k], {})
        for d in (drv, free):
            d.command(k * sc.Ts, k * sc.Ts, sc.Ts, cmd)
    fired = 0
    for i in range(sc.robot.n_a):
        assert drv.times[i] == free.times[i] and drv.states[i] == free.states[i], i
        fired += len(drv.times[i])
    assert fired > 20  # the MPC fired (a test of nothing would pass too)
