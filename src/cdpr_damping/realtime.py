"""Software-in-the-loop run: the controller against the simulated plant, paced to wall time.

Every ``Ts`` of wall-clock time the loop reads the plant's state, calls the controller and
applies its command for the next period, exactly as a real-time target would. A step misses its
deadline when the controller's computation took longer than ``deadline`` (default Ts), or when
the step started so late that its command would come after the next sample. The plant itself is
simulated faster than real time (:mod:`cdpr_damping.simulate`), so the pacing is set by the
wall clock, not by the simulation.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass

import numpy as np

from . import settings as chk
from .controllers.base import Controller
from .linear import linearize
from .robot import Robot
from .runlog import RunLog
from .simulate import SimulationSettings, Simulator

__all__ = ["RealtimeResult", "run_realtime"]


@dataclass
class RealtimeResult:
    """Timing of a paced run: per step, its lateness and compute time, and the misses.

    Attributes
    ----------
    log : RunLog
        The run (its diagnostics include ``compute_time`` and ``lateness``).
    Ts : float
        Sampling period, s.
    deadline : float
        Compute budget per step, s.
    compute : ndarray, shape (n_steps,)
        Wall-clock time of each controller step, s.
    lateness : ndarray, shape (n_steps,)
        How late each step started after its tick ``k Ts``, s.
    missed : list of tuple of (int, float, float)
        The steps that missed their deadline (compute time above ``deadline``, or lateness
        plus compute time above ``Ts``): ``(k, t, used)``, with the step's index ``k``
        (0-based), its simulated time ``t`` (s) and ``used``, its lateness plus compute
        time (s).
    """

    log: RunLog
    Ts: float
    deadline: float
    compute: np.ndarray
    lateness: np.ndarray
    missed: list[tuple[int, float, float]]  # (step, t, compute + lateness)

    def summary(self) -> str:
        """Human-readable report of the timing.

        Returns
        -------
        str
            Several lines: the compute time (median, 99th percentile, maximum) and the start
            lateness (median, maximum) in ms, the number of missed deadlines, then the first
            50 misses (step, time in s, time used in ms).
        """
        c = self.compute * 1e3
        lines = [
            f"real-time run of {self.log.controller} on {self.log.robot}: "
            f"{len(c)} steps of Ts = {self.Ts * 1e3:g} ms, deadline {self.deadline * 1e3:g} ms",
            f"  controller compute time: median {np.median(c):.3f} ms, p99 "
            f"{np.percentile(c, 99):.3f} ms, max {c.max():.3f} ms",
            f"  start lateness: median {np.median(self.lateness) * 1e3:.3f} ms, max "
            f"{self.lateness.max() * 1e3:.3f} ms",
            f"  missed deadlines: {len(self.missed)}",
        ]
        for k, t, used in self.missed[:50]:
            lines.append(f"    step {k:5d}  t = {t:7.3f} s  used {used * 1e3:7.3f} ms")
        if len(self.missed) > 50:
            lines.append(f"    ... and {len(self.missed) - 50} more")
        return "\n".join(lines)


def run_realtime(robot: Robot, controller: Controller, dx0: np.ndarray, t_end: float = 10.0,
                 Ts: float = 0.01, deadline: float | None = None,
                 xdot0: np.ndarray | None = None,
                 simulation: SimulationSettings | None = None,
                 clock=time.perf_counter, sleep=time.sleep, pause_gc: bool = True
                 ) -> RealtimeResult:
    """Run ``controller`` on the plant with one step every ``Ts`` s of wall-clock time.

    Parameters
    ----------
    robot : Robot
        The plant.
    controller : Controller
    dx0 : ndarray, shape (n,)
        Initial deviation, m and rad.
    t_end, Ts : float
        Duration and period, s.
    deadline : float, optional
        Compute budget per step, s (default Ts).
    xdot0 : ndarray, optional
        Initial rates.
    simulation : SimulationSettings, optional
        Integration settings of the plant.
    clock, sleep : callable
        Wall clock and sleep (replaceable in tests).
    pause_gc : bool
        Keep Python's cyclic garbage collector off during the loop (default), as a real-time
        target would, so that a collection cannot land inside a step.

    Returns
    -------
    RealtimeResult
    """
    deadline = Ts if deadline is None else float(deadline)
    chk.number(deadline, "deadline", low=0.0, low_open=True)
    model = linearize(robot)
    warm_up(robot, controller, model, Ts, simulation)
    sim = Simulator(robot, simulation)
    sim.reset(dx0, xdot0, t_end=t_end)
    controller.reset(robot, model, Ts)
    n_steps = int(round(t_end / Ts))
    compute = np.zeros(n_steps)
    lateness = np.zeros(n_steps)
    missed = []
    gc_was_enabled = gc.isenabled()
    if pause_gc:
        gc.collect()
        gc.disable()
    try:
        _loop(sim, controller, n_steps, Ts, deadline, compute, lateness, missed, clock, sleep)
    finally:
        if pause_gc and gc_was_enabled:
            gc.enable()
    log = sim.log(controller.name, Ts, {"realtime": True, "deadline": deadline})
    log.diagnostics["compute_time"] = compute
    log.diagnostics["lateness"] = lateness
    return RealtimeResult(log, Ts, deadline, compute, lateness, missed)


def warm_up(robot: Robot, controller: Controller, model, Ts: float,
            simulation: SimulationSettings | None = None) -> None:
    """Load every compiled kernel before a clock starts: one plant period and one
    controller step on a throw-away run (the controller is reset afterwards by the caller).

    Parameters
    ----------
    robot : Robot
    controller : Controller
    model : LinearModel
        The controller's model.
    Ts : float
        Period, s.
    simulation : SimulationSettings, optional
    """
    sim = Simulator(robot, simulation)
    sim.reset(np.zeros(robot.n), t_end=2 * Ts)
    controller.reset(robot, model, Ts)
    for _ in range(2):
        sim.make_step(controller.step(sim.t, sim.state), Ts)
    sim.log(controller.name, Ts)


def _loop(sim, controller, n_steps, Ts, deadline, compute, lateness, missed, clock, sleep):
    """The paced loop itself: wait for the tick, step the controller, advance the plant."""
    start = clock()
    for k in range(n_steps):
        due = start + k * Ts
        now = clock()
        if now < due:
            sleep(due - now)
            now = clock()
        lateness[k] = now - due
        cmd = controller.step(sim.t, sim.state)
        compute[k] = clock() - now
        if compute[k] > deadline or lateness[k] + compute[k] > Ts:
            missed.append((k, sim.t, lateness[k] + compute[k]))
        sim.make_step(cmd, Ts)
