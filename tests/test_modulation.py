"""Tests of the modulators (PWM, Schmitt trigger), alone and through the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import load_robot
from cdpr_damping.controllers.base import ValveCommand
from cdpr_damping.controllers.modulation import PWM, Modulator, SchmittTrigger
from cdpr_damping.simulate import simulate

TS = 0.01


def open_time_per_period(log, Ts, n_periods):
    """Integral of each valve state over each period, from the RunLog, shape (periods, n_a)."""
    vt, vs = log.valve_times, log.valve_states.astype(float)
    out = np.zeros((n_periods, vs.shape[1]))
    for k in range(n_periods):
        a, b = k * Ts, (k + 1) * Ts
        lo = np.clip(vt[:-1], a, b)
        hi = np.clip(vt[1:], a, b)
        out[k] = (hi - lo) @ vs
    return out


def test_protocol():
    assert isinstance(PWM(), Modulator)
    assert isinstance(SchmittTrigger(), Modulator)


def test_pwm_duty_and_exact_edges():
    T_max = np.array([2.0, 2.0, 1.5, 2.0])
    pwm = PWM()
    pwm.reset(4, T_max, TS)
    rng = np.random.default_rng(0)
    for _ in range(100):
        t = rng.uniform(0, 1, 4) * T_max
        cmd = pwm(t)
        assert np.all(cmd.open_at == 0.0)
        np.testing.assert_array_equal(cmd.close_at - cmd.open_at, t / T_max * TS)
        # half way through the open interval the valve is open, just after it closed
        for i in range(4):
            assert cmd.states_at(0.5 * cmd.close_at[i])[i] == (1 if t[i] > 0 else 0)
            assert cmd.states_at(cmd.close_at[i])[i] == 0


def test_pwm_clips_and_checks():
    pwm = PWM()
    with pytest.raises(RuntimeError):
        pwm(np.zeros(2))
    pwm.reset(2, 2.0, TS)
    cmd = pwm(np.array([-1.0, 5.0]))
    np.testing.assert_array_equal(cmd.close_at, [0.0, TS])
    with pytest.raises(ValueError):
        pwm(np.zeros(3))
    with pytest.raises(ValueError):
        pwm.reset(2, 0.0, TS)


class FixedDuty:
    """Controller replaying thrusts through a PWM, for the simulator test."""

    name = "fixed-duty"

    def __init__(self, thrusts):
        self.thrusts = thrusts
        self.pwm = PWM()
        self.k = 0

    def reset(self, robot, model, Ts):
        self.pwm.reset(robot.n_a, robot.T_max, Ts)
        self.k = 0

    def step(self, t, state):
        cmd = self.pwm(self.thrusts[self.k])
        self.k += 1
        return cmd


def test_pwm_open_time_in_simulation():
    robot = load_robot("planar-3c4t")
    n_periods = 20
    rng = np.random.default_rng(1)
    thrusts = rng.uniform(0, 1, (n_periods, robot.n_a)) * robot.T_max
    thrusts[3] = 0.0
    thrusts[4] = robot.T_max
    log = simulate(robot, FixedDuty(thrusts), np.zeros(3), t_end=n_periods * TS, Ts=TS)
    got = open_time_per_period(log, TS, n_periods)
    np.testing.assert_allclose(got, thrusts / robot.T_max * TS, rtol=0, atol=1e-12)


def test_schmitt_hysteresis_sequence():
    st = SchmittTrigger(on=0.3, off=0.1)
    st.reset(1, 2.0, TS)
    seq = [0.0, 0.2, 0.3, 0.31, 0.2, 0.1, 0.15, 0.09, 0.2, 0.3, 0.5, 0.05]
    expected = [0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 1, 0]
    got = [int(st.update(np.array([v]))[0]) for v in seq]
    assert got == expected


def test_schmitt_per_thruster_and_reset():
    st = SchmittTrigger()
    st.reset(3, 2.0, TS)
    np.testing.assert_array_equal(st.update(np.array([0.5, 0.2, 0.0])), [1, 0, 0])
    np.testing.assert_array_equal(st.update(np.array([0.2, 0.2, 0.4])), [1, 0, 1])
    cmd = st(np.array([0.05, 0.2, 0.2]))
    assert isinstance(cmd, ValveCommand)
    np.testing.assert_array_equal(cmd.open_at, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(cmd.close_at, [0.0, 0.0, TS])  # held for the whole period
    st.reset()  # keeps the sizes, closes every valve
    np.testing.assert_array_equal(st.update(np.array([0.2, 0.2, 0.2])), [0, 0, 0])


def test_schmitt_thresholds_validated():
    with pytest.raises(ValueError):
        SchmittTrigger(on=0.1, off=0.3)
    with pytest.raises(ValueError):
        SchmittTrigger(on=0.3, off=-0.1)


def test_pwm_told_about_real_valves():
    pwm = PWM()
    pwm.reset(4, 2.0, 0.01)
    pwm.set_valves(min_on=0.002, min_off=0.003, width_offset=0.001)
    t = np.array([0.1, 0.3, 1.9, 1.6])  # duties 0.05 (0.5 ms), 0.15, 0.95, 0.8 (2 ms gap)
    d = pwm.duty(t)
    np.testing.assert_allclose(d, [0.0, 0.2, 1.0, 0.7])  # to 0, min_on, full, min_off gap
    cmd = pwm(t)
    # the commanded width is shortened by the closing minus opening delay
    np.testing.assert_allclose(cmd.close_at, [0.0, 0.001, 0.01, 0.006])
