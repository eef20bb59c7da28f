"""Simulator: step convergence, exact valve edges, valve ramps, spatial-vs-planar, the log."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping.controllers.base import ValveCommand
from cdpr_damping.robot import Robot
from cdpr_damping.runlog import RunLog
from cdpr_damping.simulate import SimulationSettings, Simulator, simulate
from cdpr_damping.valves import FaultSettings, ValveSettings

from .conftest import DX0_PLANAR


class DutyController:
    """Test controller: fixed pseudo-random PWM duties, switching inside every period."""

    name = "duty"

    def reset(self, robot, model, Ts):
        self.Ts = Ts
        self.rng = np.random.default_rng(7)
        self.n_a = robot.n_a

    def step(self, t, state):
        return ValveCommand.from_duty(self.rng.uniform(0, 0.6, self.n_a), self.Ts,
                                      {"t_seen": t})


def test_halving_the_step_changes_nothing(planar):
    a = simulate(planar, DutyController(), DX0_PLANAR, t_end=10.0,
                 simulation=SimulationSettings(h=1e-3))
    b = simulate(planar, DutyController(), DX0_PLANAR, t_end=10.0,
                 simulation=SimulationSettings(h=5e-4))
    assert np.abs(a.x[:, :2] - b.x[:, :2]).max() < 1e-8  # far below 0.01 mm
    assert np.abs(a.x[:, 2] - b.x[:, 2]).max() < 1e-7


def test_switching_instants_are_exact(planar):
    # edges rounded to the 1 ms step would move the pose by ~1e-4 m (1e-3 rad) over 1 s
    a = simulate(planar, DutyController(), DX0_PLANAR, t_end=1.0,
                 simulation=SimulationSettings(h=1e-3))
    b = simulate(planar, DutyController(), DX0_PLANAR, t_end=1.0,
                 simulation=SimulationSettings(h=1e-4))
    assert np.abs(a.x - b.x).max() < 1e-9
    rng = np.random.default_rng(7)
    duty0 = rng.uniform(0, 0.6, 4)
    # the first period's closing edges are logged at exactly duty * Ts
    assert np.all(np.isin(np.round(duty0 * 0.01, 15), np.round(a.valve_times[:6], 15)))


def test_log_contents_and_roundtrip(planar, tmp_path):
    log = simulate(planar, DutyController(), DX0_PLANAR, t_end=0.5)
    assert log.t[0] == 0.0 and log.t[-1] == 0.5 and len(log.t) == 501
    assert log.valve_times[0] == 0.0 and log.valve_times[-1] == 0.5
    assert len(log.valve_states) == len(log.valve_times) - 1
    np.testing.assert_allclose(log.step_t, np.arange(50) * 0.01, atol=1e-12)
    np.testing.assert_allclose(log.diagnostics["t_seen"], log.step_t)
    np.testing.assert_allclose(log.dx[0], DX0_PLANAR)
    path = log.save(tmp_path / "run.npz")
    back = RunLog.load(path)
    for field in ("t", "x", "xdot", "tension", "valve_times", "valve_states", "step_t"):
        np.testing.assert_array_equal(getattr(back, field), getattr(log, field))
    assert back.diagnostics.keys() == log.diagnostics.keys()
    assert (back.controller, back.robot, back.Ts) == ("duty", "planar-3c4t", 0.01)


class OpenAt:
    """All valves open from ``t_open`` (s) on."""

    name = "open"

    def __init__(self, t_open: float):
        self.t_open = t_open

    def reset(self, robot, model, Ts):
        self.Ts, self.n_a = Ts, robot.n_a

    def step(self, t, state):
        start = np.clip(self.t_open - t, 0.0, self.Ts)
        u = np.array([1, 0, 0, 0])
        return ValveCommand(np.full(self.n_a, start), np.where(u > 0, self.Ts, start))


def test_valve_ramp_acts_like_half_delay(planar):
    # a 2 ms linear ramp delivers the impulse of an ideal valve opened 1 ms late, to O(tau^2)
    ideal = simulate(planar, OpenAt(0.0), np.zeros(3), t_end=0.2)
    ramp = simulate(planar, OpenAt(0.0), np.zeros(3), t_end=0.2,
                    valves=ValveSettings(rise_time=2e-3))
    late = simulate(planar, OpenAt(1e-3), np.zeros(3), t_end=0.2)
    gap = np.abs(ideal.x - late.x).max()
    assert gap > 1e-7
    assert np.abs(ramp.x - late.x).max() < 0.05 * gap


def test_make_step_loop_equals_simulate(planar):
    from cdpr_damping.linear import linearize

    ctrl = DutyController()
    ref = simulate(planar, ctrl, DX0_PLANAR, t_end=0.3)
    sim = Simulator(planar)
    sim.reset(DX0_PLANAR, t_end=0.3)
    ctrl.reset(planar, linearize(planar), 0.01)
    while not sim.done:
        sim.make_step(ctrl.step(sim.t, sim.state), 0.01)
    np.testing.assert_array_equal(sim.log("duty", 0.01).x, ref.x)


def test_spatial_restricted_to_plane_matches_planar(planar):
    """A spatial robot with every point in the (y, z) plane moves like the planar robot."""
    def to3(a):
        return np.hstack([np.zeros((len(a), 1)), a])

    arrays = {
        "anchors": to3(planar.anchors), "attachments": to3(planar.attachments),
        "k_s": planar.k_s, "f_c": planar.f_c,
        "thruster_positions": to3(planar.thruster_positions),
        "thruster_directions": to3(planar.thruster_directions), "T_max": planar.T_max,
    }
    from dataclasses import replace

    inertia = np.diag([planar.inertia_body[0, 0], 0.05, 0.07])
    spatial = Robot(
        name="plane", kind="spatial", gravity=planar.gravity,
        platform=replace(planar.platform, inertia=inertia), cables=planar.cables,
        thrusters=planar.thrusters, x_e=np.zeros(6), tau_e=planar.tau_e, l2=planar.l2,
        arrays=arrays)
    dx6 = np.array([0.0, *DX0_PLANAR[:2], DX0_PLANAR[2], 0.0, 0.0])
    a = simulate(planar, DutyController(), DX0_PLANAR, t_end=3.0)
    b = simulate(spatial, DutyController(), dx6, t_end=3.0)
    np.testing.assert_allclose(b.x[:, [1, 2, 3]], a.x, atol=1e-12)
    np.testing.assert_allclose(b.x[:, [0, 4, 5]], 0.0, atol=1e-12)
    np.testing.assert_allclose(b.tension, a.tension, atol=1e-9)


def test_stuck_valve_faults(planar):
    faults = (FaultSettings(valve=1, kind="stuck_closed", t=0.2),
              FaultSettings(valve=4, kind="stuck_open", t=0.2))
    log = simulate(planar, DutyController(), DX0_PLANAR, t_end=0.5, faults=faults)
    after = log.valve_times[:-1] >= 0.2 - 1e-12
    assert np.all(log.valve_states[after, 0] == 0)
    assert np.all(log.valve_states[after, 3] == 1)
    before = ~after
    assert np.any(log.valve_states[before, 0] == 1)  # the duty controller did use valve 1
    # the commands are logged beside the physical states: valve 1 was still commanded
    assert np.any(log.cmd_close[log.step_t >= 0.2, 0] > log.cmd_open[log.step_t >= 0.2, 0])


class Hold:
    """Valves 0 and 2 held open for the whole run."""

    name = "hold"

    def reset(self, robot, model, Ts):
        self.Ts = Ts

    def step(self, t, state):
        return ValveCommand.from_states(np.array([1, 0, 1, 0]), self.Ts)


def test_held_valve_has_no_spurious_edges(planar):
    from cdpr_damping.metrics import switch_counts

    log = simulate(planar, Hold(), DX0_PLANAR, t_end=10.0)
    assert np.diff(log.valve_times).min() > 1e-6  # no sliver segments at period ends
    np.testing.assert_array_equal(switch_counts(log.valve_times, log.valve_states), [1, 0, 1, 0])


def test_bad_simulate_inputs(planar):
    import pytest

    with pytest.raises(ValueError, match="'Ts': must be > 0"):
        simulate(planar, None, DX0_PLANAR, t_end=1.0, Ts=0.0)
    with pytest.raises(ValueError, match="xdot0.*3 numbers"):
        simulate(planar, None, DX0_PLANAR, t_end=1.0, xdot0=np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        simulate(planar, None, DX0_PLANAR, t_end=np.inf)


def test_runs_that_could_not_end_are_refused_before_they_start():
    """A random fuzz run set simulation.h = 1e-12 s: a 50 ms run would have taken hours. The
    step has a floor (MIN_STEP) and the controller steps a ceiling (the log's sample limit),
    each refused naming its field; the defaults and the floor itself are fine."""
    from cdpr_damping import load_scenario
    from cdpr_damping.errors import SettingsError
    from cdpr_damping.simulate import MIN_STEP

    with pytest.raises(SettingsError, match="field 'h': must be >= 1e-06"):
        SimulationSettings(h=1e-12)
    SimulationSettings(h=MIN_STEP)
    sc = load_scenario("paper-table3")
    with pytest.raises(SettingsError, match="field 'Ts': makes 1e\\+10 controller steps"):
        sc.replace(Ts=1e-9)
    sc.replace(Ts=1e-4)
