"""Paced software-in-the-loop runs: pacing and missed-deadline detection with a fake clock."""

from __future__ import annotations

import numpy as np

from cdpr_damping.controllers.base import ValveCommand
from cdpr_damping.realtime import run_realtime

from .conftest import DX0_PLANAR


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now

    def sleep(self, dt):
        self.now += dt


class SlowAt:
    """Takes ``cost`` s of (fake) time on the listed steps, nothing otherwise."""

    name = "slow"

    def __init__(self, clock, slow_steps, cost):
        self.clock, self.slow, self.cost = clock, set(slow_steps), cost
        self.k = 0

    def reset(self, robot, model, Ts):  # (the paced run warms the controller up first)
        self.Ts, self.n_a, self.k = Ts, robot.n_a, 0

    def step(self, t, state):
        if self.k in self.slow:
            self.clock.now += self.cost
        self.k += 1
        return ValveCommand.from_states(np.zeros(self.n_a), self.Ts)


def test_missed_deadlines_are_reported(planar):
    clock = FakeClock()
    ctrl = SlowAt(clock, slow_steps={3, 7}, cost=0.015)
    res = run_realtime(planar, ctrl, DX0_PLANAR, t_end=0.2, Ts=0.01, clock=clock,
                       sleep=clock.sleep)
    missed_steps = [k for k, _, _ in res.missed]
    # step 3 and 7 overrun; the step after each starts 5 ms late but finishes in time
    assert missed_steps == [3, 7]
    np.testing.assert_allclose(res.lateness[[4, 8]], 0.005, atol=1e-12)
    assert "missed deadlines: 2" in res.summary()
    assert res.log.t[-1] == 0.2


def test_paced_run_takes_wall_time(planar):
    import time

    t0 = time.perf_counter()
    res = run_realtime(planar, SlowAt(None, set(), 0.0), DX0_PLANAR, t_end=0.1, Ts=0.01)
    assert time.perf_counter() - t0 >= 0.09
    assert len(res.compute) == 10
