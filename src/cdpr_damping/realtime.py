"""Software-in-the-loop run of the full stack, paced to wall time.

Every ``Ts`` of wall-clock time the loop does what :func:`cdpr_damping.simulate.simulate` does
at each sample, with the same driver (:class:`cdpr_damping.simulate.Loop`): the robot side's
sensor frames go to the controller side (estimator, fault detector, controller, see
:class:`cdpr_damping.controller_side.ControllerSide`), whose command goes to the valves, and the
plant moves on to the next sample. The plant is simulated faster than real time, so the pacing
is set by the wall clock, not by the simulation.

Each stage of the controller side (estimator, detector, controller, and the whole step) is
timed on the wall clock and in CPU time. A step misses its deadline when its command is ready
later than ``deadline`` after its tick ``k Ts``: by default the scenario's compute delay (the
command of a sample takes effect ``compute_delay`` after it), or ``Ts`` when there is none. The
simulated plant does not see a miss (the command still takes effect at the scheduled time):
the misses are reported, so that the compute delay can be chosen to cover the controller side
on the target computer.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _blas
from . import settings as chk
from .controller_side import STAGES, StageTimer
from .controllers.base import Controller
from .robot import Robot
from .runlog import RunLog
from .simulate import Loop, SimulationSettings, check_run

__all__ = ["RealtimeResult", "run_realtime"]


@dataclass
class RealtimeResult:
    """Timing of a paced run: per step and stage, its wall and CPU time, and the misses.

    Attributes
    ----------
    log : RunLog
        The run (its diagnostics include ``compute_time``, ``lateness`` and, per stage,
        ``wall_<stage>`` and ``cpu_<stage>``, s).
    Ts : float
        Sampling period, s.
    deadline : float
        Time from a tick to its command being ready, s.
    compute : ndarray, shape (n_steps,)
        Wall-clock time of each whole controller-side step, s.
    lateness : ndarray, shape (n_steps,)
        How late each step started after its tick ``k Ts``, s.
    missed : list of tuple of (int, float, float)
        The steps whose command was ready later than ``deadline`` after their tick:
        ``(k, t, used)``, with the step's index ``k`` (0-based), its simulated time ``t``
        (s) and ``used``, the time from its tick to its command (s).
    timer : StageTimer
        Wall and CPU time of each stage of each step.
    stack : str
        What ran on the controller side (estimator and fault detector).
    """

    log: RunLog
    Ts: float
    deadline: float
    compute: np.ndarray
    lateness: np.ndarray
    missed: list[tuple[int, float, float]]  # (step, t, used)
    timer: StageTimer
    stack: str = ""

    def budget(self) -> dict[str, dict[str, float]]:
        """Median and 99th percentile of each stage's wall and CPU time.

        Returns
        -------
        dict
            Per stage of :data:`~cdpr_damping.controller_side.STAGES`: ``wall_median``,
            ``wall_p99``, ``cpu_median``, ``cpu_p99`` (s).
        """
        med, p99 = self.timer.percentiles(50), self.timer.percentiles(99)
        return {name: {"wall_median": med[name][0], "wall_p99": p99[name][0],
                       "cpu_median": med[name][1], "cpu_p99": p99[name][1]}
                for name in STAGES}

    def summary(self) -> str:
        """Human-readable report of the timing.

        Returns
        -------
        str
            The per-stage budget (median and 99th percentile of wall and CPU time, ms), the
            start lateness, the number of missed deadlines, then the first 50 misses (step,
            time in s, time used in ms).
        """
        lines = [
            f"real-time run of {self.log.controller} on {self.log.robot}"
            + (f" ({self.stack})" if self.stack else "") + ":",
            f"  {len(self.compute)} steps of Ts = {self.Ts * 1e3:g} ms, deadline "
            f"{self.deadline * 1e3:g} ms after each tick",
            f"  {'stage':<12s} {'wall median':>12s} {'wall p99':>10s} {'cpu median':>11s} "
            f"{'cpu p99':>9s}   (ms)",
        ]
        for name, row in self.budget().items():
            label = "whole step" if name == "step" else name
            lines.append(f"  {label:<12s} {row['wall_median'] * 1e3:12.3f} "
                         f"{row['wall_p99'] * 1e3:10.3f} {row['cpu_median'] * 1e3:11.3f} "
                         f"{row['cpu_p99'] * 1e3:9.3f}")
        lines += [
            f"  whole step max {self.compute.max() * 1e3:.3f} ms; start lateness: median "
            f"{np.median(self.lateness) * 1e3:.3f} ms, max {self.lateness.max() * 1e3:.3f} ms",
            f"  missed deadlines: {len(self.missed)}",
        ]
        for k, t, used in self.missed[:50]:
            lines.append(f"    step {k:5d}  t = {t:7.3f} s  used {used * 1e3:7.3f} ms")
        if len(self.missed) > 50:
            lines.append(f"    ... and {len(self.missed) - 50} more")
        return "\n".join(lines)


@_blas.single_threaded_call
def run_realtime(robot: Robot, controller: Controller | None, dx0: np.ndarray,
                 t_end: float = 10.0, Ts: float = 0.01, deadline: float | None = None,
                 xdot0: np.ndarray | None = None,
                 simulation: SimulationSettings | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], Any] = time.sleep,
                 cpu_clock: Callable[[], float] = time.process_time,
                 pause_gc: bool = True, **options: Any) -> RealtimeResult:
    """Run the full stack on the plant with one step every ``Ts`` s of wall-clock time.

    Parameters
    ----------
    robot : Robot
        The nominal robot.
    controller : Controller or None
        ``None``: the open loop.
    dx0 : ndarray, shape (n,)
        Initial deviation, m and rad.
    t_end, Ts : float
        Duration and period, s.
    deadline : float, optional
        Time from a tick to its command being ready, s (default: the compute delay of
        ``simulation``, or ``Ts`` when it is zero).
    xdot0 : ndarray, optional
        Initial rates, m/s and rad/s.
    simulation : SimulationSettings, optional
        Integration settings of the plant and the compute delay.
    clock, sleep : callable
        Wall clock (s) and sleep (replaceable in tests).
    cpu_clock : callable
        CPU clock of the process, s (replaceable in tests).
    pause_gc : bool
        Keep Python's cyclic garbage collector off during the loop (default), as a real-time
        target would, so that a collection cannot land inside a step.
    **options
        The rest of :func:`cdpr_damping.simulate.simulate`'s keywords: ``model``, ``plant``,
        ``sensor``, ``estimator``, ``valves``, ``tank``, ``faults``, ``kicks``, ``fdi``.

    Returns
    -------
    RealtimeResult
    """
    settings = SimulationSettings() if simulation is None else simulation
    if deadline is None:
        deadline = settings.compute_delay or Ts
    deadline = chk.number(deadline, "deadline", low=0.0, low_open=True)
    check_run(t_end, Ts, controller, simulation=settings,
              **{k: options[k] for k in ("sensor", "estimator", "valves", "faults", "kicks")
                 if k in options})  # the scenario's rules, as simulate() applies them
    warm_up(robot, controller, dx0, Ts, xdot0=xdot0, simulation=settings, **options)
    loop = Loop(robot, controller, dx0, t_end, Ts, xdot0=xdot0, simulation=settings, **options)
    n_steps = loop.n_steps
    timer = StageTimer(n_steps, wall=clock, cpu=cpu_clock)
    loop.side.timer = timer
    lateness = np.zeros(n_steps)
    used = np.zeros(n_steps)
    gc_was_enabled = gc.isenabled()
    if pause_gc:
        gc.collect()
        gc.disable()
    try:
        start = clock()
        for k in range(n_steps):
            due = start + k * Ts
            now = clock()
            if now < due:
                sleep(due - now)
                now = clock()
            lateness[k] = now - due
            loop.exchange()
            used[k] = clock() - due
            loop.advance()
    finally:
        if pause_gc and gc_was_enabled:
            gc.enable()
    loop.side.timer = None
    compute = timer.wall_time[:, -1].copy()
    step_t = np.arange(n_steps) * Ts
    missed = [(k, float(step_t[k]), float(used[k])) for k in range(n_steps)
              if used[k] > deadline]
    log = loop.log({"realtime": True, "deadline": deadline})
    log.diagnostics["compute_time"] = compute
    log.diagnostics["lateness"] = lateness
    for i, name in enumerate(STAGES):
        log.diagnostics[f"wall_{name}"] = timer.wall_time[:, i].copy()
        log.diagnostics[f"cpu_{name}"] = timer.cpu_time[:, i].copy()
    side = loop.side
    monitor = "no fault detector" if side.monitor is None else type(side.monitor).__name__
    stack = f"estimator {side.estimator.name}, {monitor}"
    return RealtimeResult(log, Ts, deadline, compute, lateness, missed, timer, stack)


def warm_up(robot: Robot, controller: Controller | None, dx0: np.ndarray, Ts: float,
            **options: Any) -> None:
    """Load every compiled kernel before a clock starts: three samples of the same stack on
    a throw-away run (the controller is reset again by the real run).

    Parameters
    ----------
    robot : Robot
    controller : Controller or None
    dx0 : ndarray, shape (n,)
        Initial deviation, m and rad.
    Ts : float
        Period, s.
    **options
        Keywords of :class:`~cdpr_damping.simulate.Loop`.
    """
    settings = options.get("simulation") or SimulationSettings()
    dt = settings.dt_out
    t_end = math.ceil(3 * Ts / dt - 1e-9) * dt
    loop = Loop(robot, controller, dx0, t_end, Ts, **options)
    for _ in range(loop.n_steps):
        loop.step()
    loop.log()
