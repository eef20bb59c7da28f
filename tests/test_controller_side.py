"""The controller side as one object: features used together (tank, faults, kicks, sensing).

The controllers and the estimator learn what their valves give from one actuator belief
(:mod:`cdpr_damping.actuators`), so a tank update cannot undo a declared fault.
"""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import load_scenario
from cdpr_damping.valves import FaultSettings, TankSettings


def _commanded(log, valve: int) -> np.ndarray:
    """Whether ``valve`` (0-based) was commanded open in each period."""
    return log.cmd_close[:, valve] > log.cmd_open[:, valve] + 1e-12


def test_tank_update_does_not_undo_a_declared_fault(tmp_path):
    """Issue 18: the tank's blow-down told the MPC a fresh all-healthy valve set, and it
    commanded the dead T2 again from 0.43 s on."""
    from cdpr_damping.experiment import run_controller

    sc = load_scenario("paper-table3").replace(
        t_end=1.5,
        tank=TankSettings(volume=1e-3, pressure=20e5, regulator=19.5e5),
        faults=(FaultSettings(valve=2, kind="stuck_closed", t=0.2),))
    log = run_controller(sc, "MPC", switch_penalty=0.5, time_limit=None, work_limit=0.005)
    det = log.fdi.detections
    assert det and det[0].valve == 2 and det[0].kind == "stuck_closed"
    t_d = det[0].t
    assert 0.2 < t_d < 0.6
    # the tank's pressure fell below the regulator: its thrust was told again after t_d
    assert log.tank.pressure_Pa < 19.5e5
    after = log.step_t >= t_d - 1e-12
    assert not np.any(_commanded(log, 1)[after])
    assert np.any(_commanded(log, 1)[~after])  # the MPC did use T2 before
    assert np.any(_commanded(log, 0)[after])  # and keeps using the others
    # the typed reports are saved and loaded with the log
    back = type(log).load(log.save(tmp_path / "run.npz"))
    for name in ("estimator", "fdi", "tank"):
        assert getattr(back, name).to_dict() == getattr(log, name).to_dict(), name
    assert back.fdi.detections == log.fdi.detections


class _Spy:
    """A controller that records what it had been told of its valves (``set_actuators``) at
    each of its samples."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.info = None
        self.in_effect: list[tuple[float, object]] = []

    def reset(self, robot, model, Ts):
        self.inner.reset(robot, model, Ts)

    def set_actuators(self, info):
        self.info = info
        self.inner.set_actuators(info)

    def step(self, t, state):
        self.in_effect.append((t, self.info))
        return self.inner.step(t, state)


hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies


@st.composite
def _scenarios(draw):
    """Paper-table3 (1 s) with a tank or not, one or two faults, kicks, noisy sensing (with the
    detector's start-error nuisance or not), the detector learning the damping error or
    not."""
    from cdpr_damping.disturbances import Kick
    from cdpr_damping.estimation import EstimatorSettings
    from cdpr_damping.fdi import FaultDetectionSettings
    from cdpr_damping.sensing import SensorSettings

    changes: dict = {"t_end": 1.0}
    fdi: dict = {}
    if draw(st.booleans()):
        changes["tank"] = TankSettings(volume=draw(st.sampled_from([0.5e-3, 1e-3])),
                                       pressure=20e5,
                                       regulator=draw(st.sampled_from([None, 19.5e5])))
    valves = draw(st.lists(st.integers(1, 4), min_size=1, max_size=2, unique=True))
    changes["faults"] = tuple(
        FaultSettings(valve=v, kind=draw(st.sampled_from(["stuck_closed", "stuck_open",
                                                          "degraded"])),
                      t=draw(st.sampled_from([0.0, 0.2, 0.4])), factor=0.2)
        for v in valves)
    if draw(st.booleans()):
        changes["kicks"] = (Kick(t=draw(st.sampled_from([0.3, 0.6])), duration=0.02,
                                 wrench=(draw(st.sampled_from([-20.0, 20.0])), 0.0, 0.0)),)
    if draw(st.booleans()):
        changes["sensor"] = SensorSettings(pose_noise=[1e-4, 1e-4, 5e-4], rate=200.0,
                                           latency=0.004, dropout=0.01, outlier_rate=0.002,
                                           seed=draw(st.integers(0, 1000)))
        changes["estimator"] = EstimatorSettings(type="kalman",
                                                 process_noise=[0.005, 0.005, 0.0005])
        if draw(st.booleans()):  # the filter's start error as a nuisance of the tests
            fdi.update(start_error=True, window=0.3)
    if draw(st.booleans()):  # the damping error learnt (either residual)
        fdi["damping_error"] = 1.0
    if fdi:
        changes["fdi"] = FaultDetectionSettings(**fdi)
    controller = draw(st.sampled_from(["PWM", "MPC"]))
    return changes, controller


@hypothesis.settings(max_examples=8, deadline=None, derandomize=True,
                     suppress_health_check=list(hypothesis.HealthCheck))
@hypothesis.given(_scenarios())
def test_declared_valves_are_never_commanded_nor_planned(case):
    """Whatever is combined: a valve declared failed is never commanded again, and a valve
    declared stuck open is never planned as controllable (nor commanded)."""
    changes, name = case
    sc = load_scenario("paper-table3").replace(**changes)
    spec = sc.controller(name)
    if name == "MPC":
        spec = spec.with_params(time_limit=None, work_limit=0.002, N=20)
    spy = _Spy(spec.build())
    log = sc.simulate(spy)
    for d in log.fdi.detections:
        i = d.valve - 1
        if d.kind == "degraded":
            continue
        # the sample at which the declaration was made (a filter's declaration carries the
        # time of the frame, which arrives a latency later)
        found = np.flatnonzero(log.health[:, i] == (-1.0 if d.kind == "stuck_open"
                                                    else 0.0))
        assert len(found), d
        t_declared = log.step_t[found[0]]
        assert t_declared >= d.t - 1e-12
        after = log.step_t >= t_declared - 1e-12
        assert not np.any(_commanded(log, i)[after]), d
        for t, info in spy.in_effect:
            if t < t_declared - 1e-12:
                continue
            assert not (info.healthy[i] and not info.stuck_open[i]), d
            if d.kind == "stuck_open":
                assert info.stuck_open[i]


def test_actuator_belief_composes_tank_and_health_in_one_place():
    """The told thrust is rated x tank x health; a tank update keeps the health and a health
    update keeps the tank (the bug of issue 18 was the first one failing)."""
    from cdpr_damping.actuators import TANK_TOLERANCE, ActuatorBelief, ValveHealth

    T = np.array([2.0, 2.0, 3.0, 3.0])
    b = ActuatorBelief(T)
    assert not b.set_tank(1.0 - 0.5 * TANK_TOLERANCE)  # below the tolerance: not told again
    health = ValveHealth(np.array([1.0, 0.0, 0.4, 1.0]), np.array([False, False, False, True]))
    b.set_health(health)
    health.factor[0] = 0.0  # the belief holds a copy
    assert b.set_tank(0.9)
    info = b.info()
    np.testing.assert_allclose(info.T_max, T * 0.9 * np.array([1.0, 1.0, 0.4, 1.0]))
    np.testing.assert_array_equal(info.healthy, [True, False, True, True])
    np.testing.assert_array_equal(info.stuck_open, [False, False, False, True])
    np.testing.assert_array_equal(b.health.usable, [True, False, True, False])
    np.testing.assert_allclose(b.thrust(), T * 0.9 * np.array([1.0, 0.0, 0.4, 1.0]))
    # a stuck-open valve gives the tank's thrust whatever the command; the others when open
    np.testing.assert_allclose(b.input_levels(np.array([True, True, True, False])),
                               [0.9, 0.0, 0.36, 0.9])
    np.testing.assert_allclose(b.input_levels(np.zeros(4, bool)), [0.0, 0.0, 0.0, 0.9])
