"""A tank that runs dry (issue 22): gas accounting against the closed-form blow-down."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping.controllers.base import ValveCommand
from cdpr_damping.errors import SettingsError
from cdpr_damping.robotfile import load_robot
from cdpr_damping.simulate import SimulationSettings, Simulator
from cdpr_damping.valves import TankSettings


def _run_open(tank: TankSettings, t_end: float, Ts: float = 0.01):
    robot = load_robot("planar-3c4t")
    sim = Simulator(robot, SimulationSettings(), tank=tank)
    sim.reset(np.zeros(robot.n), None, t_end)
    u = np.zeros(robot.n_a)
    u[0] = 1.0  # valve T1 open throughout
    for _ in range(round(t_end / Ts)):
        sim.make_step(ValveCommand.from_states(u, Ts), Ts)
    return robot, sim


def test_a_tank_blowing_down_follows_the_closed_form_and_never_gives_more_than_it_holds():
    # no regulator, isothermal: thrust = T_max m / m0, so m(t) = m0 exp(-T_max t / (v_e m0))
    tank = TankSettings(volume=2e-4, pressure=2e5, regulator=None, empty_pressure=2e4)
    robot, sim = _run_open(tank, 0.5)
    m0, ve, T = tank.initial_mass, tank.exhaust_velocity, float(robot.T_max[0])
    tau = ve * m0 / T
    assert tau < 0.12  # several time constants within the run: the tank runs dry
    t = sim.t
    exact = m0 * np.exp(-t / tau)
    bank = sim.bank.tank
    assert bank.mass >= 0.0 and bank.used <= m0 * (1 + 1e-12)
    assert bank.mass == pytest.approx(exact, rel=0.05, abs=1e-3 * m0)
    assert bank.impulse == pytest.approx(ve * (m0 - exact), rel=0.01)
    # the empty pressure was crossed where the closed form says
    t_empty = tau * np.log(tank.pressure / tank.empty_pressure)
    assert bank.empty_at == pytest.approx(t_empty, abs=0.011)
    log = sim.log("T1 open", 0.01)
    assert log.tank.remaining_kg >= 0.0 and log.tank.empty_at == bank.empty_at
    assert log.tank.impulse_Ns == pytest.approx(bank.impulse)


def test_the_regulated_thrust_falls_only_after_the_regulator_pressure():
    tank = TankSettings(volume=2e-4, pressure=4e5, regulator=2e5)
    robot, sim = _run_open(tank, 0.3)
    m0, ve, T = tank.initial_mass, tank.exhaust_velocity, float(robot.T_max[0])
    m_reg = tank.mass_at(2e5)
    t_reg = (m0 - m_reg) * ve / T  # full thrust until then
    tau = ve * m_reg / T  # then p / p_reg = m / m_reg
    exact = m_reg * np.exp(-(sim.t - t_reg) / tau)
    assert sim.bank.tank.mass == pytest.approx(exact, rel=0.05, abs=1e-3 * m0)


def test_the_clock_never_moves_back():
    robot = load_robot("planar-3c4t")
    sim = Simulator(robot, SimulationSettings())
    sim.reset(np.zeros(robot.n), None, 1.0)
    cmd = ValveCommand.from_states(np.zeros(robot.n_a), 0.01)
    with pytest.raises(SettingsError) as info:
        sim.make_step(cmd, -0.01)
    assert info.value.field == "Ts"
    sim.make_step(cmd, 0.01)
    with pytest.raises(SettingsError) as info:
        sim.advance(0.005)
    assert info.value.field == "t1"


def test_a_run_that_empties_its_tank_says_so():
    from cdpr_damping.experiment import run_controller
    from cdpr_damping.scenario import load_scenario

    sc = load_scenario("paper-table3").replace(
        t_end=2.0, tank=TankSettings(volume=2e-5, pressure=2.2e5, regulator=2e5))
    log = run_controller(sc, sc.controller("PWM"))
    assert log.tank.empty_at is not None and log.tank.remaining_kg >= 0.0
    assert any("the tank emptied" in w for w in log.meta["warnings"])
    from cdpr_damping.experiment import run_open_loop, score

    m = score(sc, [log], run_open_loop(sc))[0]
    assert m.gas_Ns == pytest.approx(log.tank.impulse_Ns)  # the real impulse, tail included


def _dry_run():
    from cdpr_damping.experiment import run_controller, run_open_loop, score
    from cdpr_damping.scenario import load_scenario

    # a tank of 0.05 g: empty within 0.01 s, while PWM keeps opening valves for 2 s
    sc = load_scenario("paper-table3").replace(
        t_end=2.0, tank=TankSettings(volume=2e-5, pressure=2.2e5, regulator=2e5))
    log = run_controller(sc, sc.controller("PWM"))
    return sc, log, score(sc, [log], run_open_loop(sc))[0]


def test_gas_stops_counting_when_the_tank_empties():
    from cdpr_damping.metrics import gas

    sc, log, m = _dry_run()
    t_empty = log.tank.empty_at
    assert t_empty is not None and t_empty < 0.05
    open_s, open_per = gas(log.valve_times, log.valve_states)  # every open second
    fed_s, fed_per = gas(log.valve_times, log.valve_states, until=t_empty)
    assert 0 < fed_s < 0.01 * open_s  # nearly all the open time came after the tank emptied
    assert m.gas_s == fed_s and np.array_equal(m.gas_per_thruster, fed_per)
    assert m.tank["dry_open_s"] == pytest.approx(open_s - fed_s, rel=1e-12)
    # the damping window counts the same gas (never settled: all of it is damping)
    assert m.effort.damping_gas_s == pytest.approx(fed_s)
    assert m.effort.disturbances_per_tank < 1.0  # the tank did not suffice for one
    # regulated until it emptied: the gas counted is the usable gas, at T_max
    assert float(sc.robot.T_max[0]) * fed_s / sc.tank.exhaust_velocity == pytest.approx(
        log.tank.usable_kg, rel=1e-6)


def test_a_tank_that_does_not_empty_counts_every_open_second():
    from cdpr_damping.experiment import run_controller, run_open_loop, score
    from cdpr_damping.metrics import gas
    from cdpr_damping.scenario import load_scenario

    sc = load_scenario("paper-table3").replace(
        t_end=0.5, tank=TankSettings(volume=1e-3, pressure=200e5))
    log = run_controller(sc, sc.controller("PWM"))
    m = score(sc, [log], run_open_loop(sc))[0]
    assert log.tank.empty_at is None and m.tank["dry_open_s"] == 0.0
    assert m.gas_s == gas(log.valve_times, log.valve_states)[0] > 0


def test_the_dry_tank_warning_says_when_it_emptied_and_what_it_held():
    sc, log, _ = _dry_run()
    (warning,) = [w for w in log.meta["warnings"] if "the tank emptied" in w]
    content = sc.tank.initial_mass
    assert f"at t = {log.tank.empty_at:.3f} s" in warning
    assert f"{content * 1e3:.3g} g of gas" in warning  # its content
    assert f"usable {sc.tank.usable_mass * 1e3:.3g} g" in warning
    assert "g of gas left" not in warning  # not the 1e-167 g left at the end


def test_the_gas_used_never_exceeds_the_content():
    sc, log, _ = _dry_run()
    assert log.tank.used_kg <= sc.tank.initial_mass  # exactly, not within rounding
    assert log.tank.used_kg == pytest.approx(sc.tank.initial_mass, rel=1e-12)  # all of it


def test_holding_gas_is_counted_while_the_tank_gave_gas():
    """Valve 2 pulses at 20 % duty while holding (settled at 2 s), the tank empties at 6 s:
    the holding gas rate is the rate while fed, the switch rates are over the whole hold."""
    from cdpr_damping.metrics import effort
    from cdpr_damping.runlog import RunLog, TankReport

    T, t_s, period, duty, t_empty = 10.0, 2.0, 0.05, 0.2, 6.0
    t = np.linspace(0.0, T, 10001)
    dx = np.zeros((len(t), 3))
    dx[:, 0] = np.where(t < t_s / 0.9, 0.01 * (1 - t * 0.9 / t_s), 0.0)  # 1 mm at t_s
    times, states, k = [0.0, t_s], [[1, 0, 0, 0]], t_s
    while k < T - 1e-12:
        times += [k + duty * period, min(k + period, T)]
        states += [[0, 1, 0, 0], [0, 0, 0, 0]]
        k += period
    used, usable = 0.02, 0.02  # all the usable gas, spent by 6 s
    log = RunLog(t=t, x=dx, xdot=np.zeros_like(dx), tension=np.zeros((len(t), 3)),
                 x_e=np.zeros(3), valve_times=np.array(times),
                 valve_states=np.array(states, dtype=np.int8), Ts=0.01, controller="c",
                 robot="r", tank=TankReport(used_kg=used, remaining_kg=0.001, pressure_Pa=1e5,
                                            usable_kg=usable, empty_at=t_empty))
    e = effort(log, (1e-3, 1e-3, 5e-3), 0.0, T_max=2.0)
    assert e.t_settled == pytest.approx(t_s, abs=1e-9)
    assert e.damping_gas_s == pytest.approx(t_s)
    assert e.hold_gas_rate == pytest.approx(duty, rel=1e-6)  # over 2..6 s, not 2..10 s
    assert e.hold_switch_rate == pytest.approx((2 * (T - t_s) / period + 1) / (T - t_s),
                                               rel=1e-9)  # the valves switch to the end
    kg_per_s = usable / (t_s + duty * (t_empty - t_s))  # the gas counted: until 6 s
    assert e.hold_minutes == pytest.approx(usable / (duty * kg_per_s) / 60.0, rel=1e-6)


def test_the_default_empty_pressure_follows_a_replaced_regulator():
    """A campaign samples a tank's fields by ``replace``: the empty pressure left at its
    default must be the new regulator's (it was the old one's, fixed at construction), while
    one the file gave stays."""
    tank = TankSettings(volume=1e-3, pressure=8e5, regulator=6e5)
    assert tank.empty_below == 6e5
    assert tank.replace(regulator=3e5).empty_below == 3e5
    assert tank.replace(regulator=None).empty_below == pytest.approx(0.1 * 8e5)
    given = TankSettings(volume=1e-3, pressure=8e5, regulator=6e5, empty_pressure=2e5)
    assert given.replace(regulator=3e5).empty_below == 2e5
    # the usable gas is the gas above it: more of it with a lower regulator
    assert tank.replace(regulator=3e5).usable_mass > tank.usable_mass
    # a regulator at the tank's pressure starts empty by default: still refused after replace
    with pytest.raises(SettingsError, match="regulator"):
        tank.replace(regulator=8e5)
