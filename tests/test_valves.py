"""Real valves: delay semantics, minimum pulses, transients, scatter, tank, faults."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping.controllers.base import ValveCommand
from cdpr_damping.metrics import gas
from cdpr_damping.simulate import simulate
from cdpr_damping.valves import (
    FaultSettings,
    TankSettings,
    ValveBank,
    ValveDriver,
    ValveSettings,
    command_edges,
)

TS = 0.01


class Script:
    """Replays a list of (open_at, close_at) per period for valve 0, others closed."""

    name = "script"

    def __init__(self, periods):
        self.periods = periods

    def reset(self, robot, model, Ts):
        self.k, self.n_a = 0, robot.n_a

    def step(self, t, state):
        o, c = self.periods[self.k] if self.k < len(self.periods) else (0.0, 0.0)
        self.k += 1
        open_at, close_at = np.zeros(self.n_a), np.zeros(self.n_a)
        open_at[0], close_at[0] = o, c
        return ValveCommand(open_at, close_at)


def physical_pulses(log, i=0):
    """(start, end) of each physical open interval of valve i."""
    t, u = log.valve_times, log.valve_states[:, i]
    out, start = [], None
    for k, v in enumerate(u):
        if v and start is None:
            start = t[k]
        if not v and start is not None:
            out.append((start, t[k]))
            start = None
    if start is not None:
        out.append((start, t[-1]))
    return out


def test_command_edges_continuity():
    before = np.array([1, 0, 1, 0])
    cmd = ValveCommand(np.array([0.0, 0.002, 0.0, 0.0]), np.array([TS, 0.005, 0.004, 0.0]))
    edges = command_edges(cmd, TS, before)
    assert edges[0] == []                      # held open across the boundary: no edge
    assert edges[1] == [(0.002, 1), (0.005, 0)]
    assert edges[2] == [(0.004, 0)]            # was open, closes inside
    assert edges[3] == []                      # closed and stays closed


def test_delay_moves_the_edge_exactly(planar):
    valves = ValveSettings(delay_open=1.3e-3, delay_close=2.7e-3)
    log = simulate(planar, Script([(0.002, 0.007)]), np.zeros(3), t_end=0.05, valves=valves)
    (start, end), = physical_pulses(log)
    assert start == pytest.approx(0.002 + 1.3e-3, abs=1e-15)
    assert end == pytest.approx(0.007 + 2.7e-3, abs=1e-15)
    # the plant sees exactly an ideal valve commanded at the shifted times
    ideal = simulate(planar, Script([(0.0033, 0.0097)]), np.zeros(3), t_end=0.05)
    np.testing.assert_allclose(log.x, ideal.x, atol=1e-13)


def test_no_physical_pulse_shorter_than_the_minimum(planar):
    rng = np.random.default_rng(4)
    periods = []
    for _ in range(200):
        o = rng.uniform(0, TS)
        periods.append((o, o + rng.choice([rng.uniform(0, 1e-3), rng.uniform(0, TS)])))
    for policy in ("stretch", "drop"):
        valves = ValveSettings(delay_open=2e-3, delay_close=1e-3, min_on=3e-3, min_off=2e-3,
                               short_pulse=policy)
        log = simulate(planar, Script(periods), np.zeros(3), t_end=2.0, valves=valves)
        pulses = physical_pulses(log)
        assert len(pulses) > 20
        widths = np.array([e - s for s, e in pulses])
        gaps = np.array([pulses[k + 1][0] - pulses[k][1] for k in range(len(pulses) - 1)])
        ended = np.array([e < log.t_end - 1e-9 for _, e in pulses])
        assert widths[ended].min() >= 3e-3 - 1e-12, policy
        assert gaps.min() >= 2e-3 - 1e-12, policy


def test_drop_and_stretch_of_a_short_pulse():
    cmd = ValveCommand(np.array([0.002]), np.array([0.003]))  # a 1 ms pulse, min_on 3 ms
    for policy, expect in (("stretch", [0.002, 0.005]), ("drop", [])):
        driver = ValveDriver(1, ValveSettings(min_on=3e-3, short_pulse=policy))
        driver.command(0.0, 0.0, TS, cmd)
        assert driver.times[0] == pytest.approx(expect), policy


def test_delays_that_swallow_a_pulse():
    # closing delay 1 ms shorter than the opening one: a 0.5 ms command makes no pulse
    driver = ValveDriver(1, ValveSettings(delay_open=2e-3, delay_close=1e-3))
    driver.command(0.0, 0.0, TS, ValveCommand(np.array([0.002]), np.array([0.0025])))
    assert driver.times[0] == []


def _fraction(valves, t_end=0.02):
    bank = ValveBank(valves, np.array([2.0]))
    bank.reset()
    bank.command(0.0, 0.0, TS, ValveCommand(np.array([0.0]), np.array([0.005])))
    out, t = [], 0.0
    while t < t_end - 1e-12:
        form = bank.span(t)
        t1 = min(t_end, bank.next_event(t), t + 1e-4)
        out.append((t, form[0][0]))
        bank.finish(t, t1, form)
        t = t1
    return np.array(out)


def test_linear_ramp_and_first_order_lag():
    ramp = _fraction(ValveSettings(rise_time=2e-3, fall_time=1e-3))
    a = np.interp([1e-3, 2e-3, 5.5e-3, 6e-3], ramp[:, 0], ramp[:, 1])
    np.testing.assert_allclose(a, [0.5, 1.0, 0.5, 0.0], atol=1e-9)
    lag = _fraction(ValveSettings(rise="lag", rise_time=1e-3))
    t = lag[:, 0]
    on = (t > 0) & (t <= 0.005)
    np.testing.assert_allclose(lag[on, 1], 1 - np.exp(-t[on] / 1e-3), atol=1e-9)


def test_effective_delays_give_the_same_impulse(planar):
    """An ideal valve switched at the effective delays moves the plant like the real one, up
    to second order in the transient (ramp: its middle; lag: its time constant)."""
    cmd = Script([(0.0, TS)] * 5)
    for valves in (ValveSettings(delay_open=1e-3, delay_close=1e-3, rise_time=2e-3),
                   ValveSettings(rise="lag", rise_time=1e-3)):
        real = simulate(planar, cmd, np.zeros(3), t_end=0.3, valves=valves)
        d_on, d_off = valves.effective_delays()
        ideal = simulate(planar, Script([(d_on, TS)] + [(0.0, TS)] * 4 + [(0.0, d_off)]),
                         np.zeros(3), t_end=0.3)
        none = simulate(planar, cmd, np.zeros(3), t_end=0.3)
        assert np.abs(real.x - ideal.x).max() < 0.05 * np.abs(real.x - none.x).max()


def test_thrust_scatter_drawn_once_and_seeded():
    a = ValveBank(ValveSettings(thrust_scatter=0.05, seed=3), np.full(4000, 2.0))
    b = ValveBank(ValveSettings(thrust_scatter=0.05, seed=3), np.full(4000, 2.0))
    np.testing.assert_array_equal(a.scatter, b.scatter)
    a.reset()
    np.testing.assert_array_equal(a.scatter, b.scatter)  # once per run, not per reset
    assert np.std(a.scatter) == pytest.approx(0.05, rel=0.05)  # 4000 draws: 5 % is ~4 sigma
    assert np.mean(a.scatter) == pytest.approx(1.0, abs=0.005)


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_tank_blow_down_matches_the_closed_form(planar):
    """One valve open for 10 s, no regulator, isothermal: dm/dt = -T0 (m/m0) / c, so
    m(t) = m0 exp(-T0 t / (c m0)); the thrust falls with the pressure."""
    tank = TankSettings(volume=2e-5, pressure=5e5, regulator=None, exhaust_velocity=450.0)
    log = simulate(planar, Script([(0.0, TS)] * 1000), np.zeros(3), t_end=10.0, tank=tank)
    m0 = tank.initial_mass
    expect = m0 * np.exp(-2.0 * 10.0 / (450.0 * m0))
    assert log.tank.remaining_kg == pytest.approx(expect, rel=2e-3)
    assert expect < 0.5 * m0  # the test is sensitive: half the gas is gone
    # with a regulator the thrust holds while the tank is above it: gas = T_max t / c
    tank = TankSettings(volume=1e-3, pressure=200e5, regulator=6e5)
    log = simulate(planar, Script([(0.0, TS)] * 100), np.zeros(3), t_end=1.0, tank=tank)
    open_s = gas(log.valve_times, log.valve_states)[0]
    assert log.tank.used_kg == pytest.approx(2.0 * open_s / 450.0, rel=1e-9)


@pytest.mark.parametrize("kind", ["stuck_closed", "stuck_open", "degraded", "intermittent"])
def test_faults_act_on_the_physical_valve(planar, kind):
    fault = FaultSettings(valve=1, kind=kind, t=0.1, factor=0.5, seed=1)
    cmd = Script([(0.0, 0.005)] * 100)
    log = simulate(planar, cmd, np.zeros(3), t_end=1.0, faults=(fault,))
    healthy = simulate(planar, cmd, np.zeros(3), t_end=1.0)
    after = log.valve_times[:-1] >= 0.1
    if kind == "stuck_closed":
        assert not log.valve_states[after, 0].any()
    elif kind == "stuck_open":
        assert log.valve_states[after, 0].all()
    elif kind == "degraded":
        np.testing.assert_array_equal(log.valve_states, healthy.valve_states)
        assert not np.allclose(log.x, healthy.x)
    else:
        n_pulses = sum(1 for s, _ in physical_pulses(log) if s >= 0.1)
        assert 20 < n_pulses < 70  # about half of the 90 openings missed
