"""Closed-loop simulation of the nonlinear plant with exact valve switching instants.

The plant (paper eq. 5-13) is integrated with classical RK4 (compiled kernels, steps of at most
``h``). The controller is sampled every ``Ts`` and returns a :class:`ValveCommand` for the coming
period; the period is split at every valve edge (and, with slow valves, at the end of every
opening or closing ramp), so that each RK4 step sees a smooth right-hand side and the switching
instants are resolved exactly instead of being rounded to the step.

Two ways to use it, in the manner of do-mpc::

    sim = Simulator(robot)                 # the plant
    sim.reset(dx0, t_end=10.0)
    while not sim.done:
        cmd = controller.step(sim.t, sim.state)
        sim.make_step(cmd, Ts)
    log = sim.log()

or simply ``log = simulate(robot, controller, dx0, t_end=10.0, Ts=0.01)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _kernels
from . import settings as chk
from .controllers.base import Controller, ValveCommand
from .errors import SettingsError
from .linear import LinearModel, linearize
from .robot import Robot
from .runlog import RunLog
from .settings import Settings

__all__ = ["SimulationSettings", "Simulator", "simulate", "stuck_valves"]


@dataclass(frozen=True, eq=False)
class SimulationSettings(Settings):
    """How the nonlinear plant is integrated and logged.

    Parameters
    ----------
    h : float
        Largest RK4 step, s (default 1 ms; steps are also cut at valve edges and grid points).
    dt_out : float
        Output grid of the log, s (default 1 ms).
    valve_time : float
        Opening and closing time of the valves, s: the thrust ramps linearly from 0 to T_max
        over this time after the valve is commanded open, and back after it is commanded
        closed; 0 for ideal valves (default).
    """

    h: float = 1e-3
    dt_out: float = 1e-3
    valve_time: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "h", chk.number(self.h, "h", low=0.0, low_open=True,
                                                 high=0.1))
        object.__setattr__(self, "dt_out", chk.number(self.dt_out, "dt_out", low=0.0,
                                                      low_open=True, high=1.0))
        object.__setattr__(self, "valve_time", chk.number(self.valve_time, "valve_time",
                                                          low=0.0, high=1.0))

    def check_timing(self, t_end: float, Ts: float) -> None:
        """Refuse a duration and period that do not fit this output grid.

        Parameters
        ----------
        t_end : float
            Duration, s.
        Ts : float
            Controller period, s.

        Raises
        ------
        SettingsError
        """
        chk.number(t_end, "t_end", low=0.0, low_open=True)
        chk.number(Ts, "Ts", low=0.0, low_open=True)
        steps = t_end / self.dt_out
        if abs(steps - round(steps)) > 1e-6:
            raise SettingsError("t_end", f"must be a multiple of the output step dt_out = "
                                f"{self.dt_out:g} s", t_end)
        if Ts > t_end + 1e-12:
            raise SettingsError("Ts", f"must not exceed the duration t_end = {t_end:g} s", Ts)
        if self.valve_time > Ts:
            raise SettingsError("valve_time", f"must not exceed the period Ts = {Ts:g} s",
                                self.valve_time)
        if round(steps) + 1 > MAX_OUTPUT_SAMPLES:
            raise SettingsError("t_end", f"makes {round(steps) + 1} log samples (limit "
                                f"{MAX_OUTPUT_SAMPLES}: a longer run or a coarser dt_out)",
                                t_end)


#: Largest number of samples on a run's output grid (memory of the log: about 1 GiB).
MAX_OUTPUT_SAMPLES = 10_000_000

#: Valve edges closer than this (s) to the start or the end of a period are at the boundary.
_EDGE_TOL = 1e-12


class Simulator:
    """The nonlinear plant of one robot, stepped one controller period at a time.

    Parameters
    ----------
    robot : Robot
        The plant (the robot as built).
    settings : SimulationSettings, optional
        Integration and logging; built from ``**fields`` when not given.
    **fields
        Fields of :class:`SimulationSettings` (``h``, ``dt_out``, ``valve_time``).
    """

    def __init__(self, robot: Robot, settings: SimulationSettings | None = None,
                 **fields: Any):
        settings = SimulationSettings(**fields) if settings is None else settings.replace(
            **fields)
        self.settings = settings
        self.robot = robot
        self.h = settings.h
        self.dt_out = settings.dt_out
        self.valve_time = settings.valve_time
        self.P = _kernels.pack_params(
            robot.kind, robot.mass, robot.inertia_body, robot.gravity, robot.anchors,
            robot.attachments, robot.k_s, robot.l2, robot.f_c, robot.thruster_positions,
            robot.thruster_directions)
        self._T_max = np.ascontiguousarray(robot.T_max, dtype=float)
        self._reset_called = False

    # -- state ------------------------------------------------------------------------------
    def reset(self, dx0: np.ndarray, xdot0: np.ndarray | None = None, t_end: float = 10.0
              ) -> None:
        """Start a run at pose ``x_e + dx0`` and rates ``xdot0``.

        Parameters
        ----------
        dx0 : ndarray, shape (n,)
            Initial deviation from the equilibrium, m and rad.
        xdot0 : ndarray, shape (n,), optional
            Initial rates, m/s and rad/s (default zero).
        t_end : float
            End of the run, s (a multiple of ``dt_out``).
        """
        n = self.robot.n
        dx0 = np.asarray(dx0, dtype=float)
        if dx0.shape != (n,):
            raise ValueError(f"initial deviation must have shape ({n},) for robot "
                             f"{self.robot.name!r}, got {dx0.shape}")
        xdot0 = np.zeros(n) if xdot0 is None else np.asarray(xdot0, dtype=float)
        if xdot0.shape != (n,):
            raise ValueError(f"initial rates must have shape ({n},) for robot "
                             f"{self.robot.name!r}, got {xdot0.shape}")
        if not (np.all(np.isfinite(dx0)) and np.all(np.isfinite(xdot0))):
            raise ValueError("initial deviation and rates must be finite")
        self.settings.check_timing(t_end, min(t_end, 1.0))
        self.t_end = float(t_end)
        self._n_out = int(round(self.t_end / self.dt_out)) + 1
        self._s = np.concatenate([self.robot.x_e + dx0, xdot0])
        self._out = np.empty((self._n_out, 2 * n))
        self._out[0] = self._s
        self._k_next = 1
        self.t = 0.0
        self._a = np.zeros(self.robot.n_a)  # valve opening fractions
        self._valve_t: list[float] = [0.0]
        self._valve_u: list[np.ndarray] = []
        self._step_t: list[float] = []
        self._info: list[dict[str, float]] = []
        self._reset_called = True

    @property
    def done(self) -> bool:
        """True once the run has reached ``t_end``."""
        return self.t >= self.t_end - 1e-12

    @property
    def state(self) -> np.ndarray:
        """Current state ``[dx, xdot]`` (deviation from x_e, rates), shape (2 n,)."""
        n = self.robot.n
        out = self._s.copy()
        out[:n] -= self.robot.x_e
        return out

    # -- stepping ---------------------------------------------------------------------------
    def make_step(self, command: ValveCommand, Ts: float) -> None:
        """Integrate one period of ``Ts`` s (cut at ``t_end``) under ``command``.

        Parameters
        ----------
        command : ValveCommand
            When each valve opens and closes in the period.
        Ts : float
            Length of the period, s.
        """
        if not self._reset_called:
            raise RuntimeError("call reset() before make_step()")
        t0 = self.t
        t1 = min(t0 + Ts, self.t_end)
        k1 = round(t1 / self.dt_out)
        if abs(t1 - k1 * self.dt_out) < 1e-9:  # snap to the grid: no drift over long runs
            t1 = min(k1 * self.dt_out, self.t_end)
        n_a = self.robot.n_a
        open_at = np.asarray(command.open_at, dtype=float)
        close_at = np.asarray(command.close_at, dtype=float)
        if open_at.shape != (n_a,) or close_at.shape != (n_a,):
            raise ValueError(f"valve command must have {n_a} entries per field")
        self._step_t.append(t0)
        self._info.append(command.info)
        # valve edges strictly inside the period, compared in time relative to its start so
        # that a valve held open to the end (close_at = Ts) adds no spurious edge at t1
        length = t1 - t0
        inner = sorted({float(tt) for tt in np.concatenate([open_at, close_at])
                        if _EDGE_TOL < tt < length - _EDGE_TOL})
        edges = [t0, *(t0 + tt for tt in inner), t1]
        tau_v = self.valve_time
        for ta, tb in zip(edges[:-1], edges[1:], strict=True):
            u = command.states_at(0.5 * (ta + tb) - t0)
            self._valve_t.append(tb)
            self._valve_u.append(u)
            cur = ta
            while cur < tb - 1e-13:
                if tau_v == 0.0:
                    self._a = u.astype(float)
                    rate = np.zeros(n_a)
                    t_next = tb
                else:
                    rate = np.where(u > 0, 1.0, -1.0) / tau_v
                    moving = np.where(u > 0, self._a < 1.0, self._a > 0.0)
                    rate = np.where(moving, rate, 0.0)
                    remaining = np.where(u > 0, 1.0 - self._a, self._a) * tau_v
                    ends = cur + remaining[moving]
                    t_next = min(tb, float(ends.min())) if ends.size else tb
                self._k_next = _kernels.rk4_span(
                    self.P, self._s, cur, t_next, self.h, self._a, rate, self._T_max,
                    self.dt_out, self._k_next, self._out)
                if tau_v > 0.0:
                    self._a = np.clip(self._a + rate * (t_next - cur), 0.0, 1.0)
                    self._a[np.isclose(self._a, 1.0, atol=1e-12)] = 1.0
                    self._a[np.isclose(self._a, 0.0, atol=1e-12)] = 0.0
                cur = t_next
        self.t = t1

    # -- results ----------------------------------------------------------------------------
    def log(self, controller: str = "open-loop", Ts: float = 0.0,
            meta: dict | None = None) -> RunLog:
        """The :class:`RunLog` of the run so far (up to the last completed grid point).

        Parameters
        ----------
        controller : str
            Name of the controller, for the log.
        Ts : float
            Controller period, s.
        meta : dict, optional
            JSON-serialisable extras.

        Returns
        -------
        RunLog
        """
        n = self.robot.n
        states = self._out[: self._k_next]
        tension = np.empty((len(states), self.robot.n_c))
        _kernels.tensions(self.P, np.ascontiguousarray(states), tension)
        keys = sorted({k for info in self._info for k in info})
        diagnostics = {k: np.array([info.get(k, np.nan) for info in self._info], dtype=float)
                       for k in keys}
        vt = np.array(self._valve_t)
        vu = (np.array(self._valve_u, dtype=np.int8).reshape(-1, self.robot.n_a)
              if self._valve_u else np.zeros((0, self.robot.n_a), np.int8))
        return RunLog(
            t=np.arange(len(states)) * self.dt_out, x=states[:, :n].copy(),
            xdot=states[:, n:].copy(), tension=tension, x_e=self.robot.x_e.copy(),
            valve_times=vt, valve_states=vu, Ts=float(Ts), controller=controller,
            robot=self.robot.name, step_t=np.array(self._step_t), diagnostics=diagnostics,
            labels=self.robot.pose_labels,
            meta={**self.settings.to_dict(), **(meta or {})})


def simulate(robot: Robot, controller: Controller | None, dx0: np.ndarray, t_end: float = 10.0,
             Ts: float = 0.01, *, xdot0: np.ndarray | None = None,
             model: LinearModel | None = None,
             simulation: SimulationSettings | None = None,
             sensor: Callable[[float, np.ndarray], np.ndarray] | None = None,
             actuator: Callable[[float, ValveCommand], ValveCommand] | None = None,
             progress: Callable[[float], None] | None = None,
             meta: dict | None = None) -> RunLog:
    """Run ``controller`` on the nonlinear plant of ``robot`` from deviation ``dx0``.

    Parameters
    ----------
    controller : Controller or None
        ``None`` runs the open loop (valves closed).
    dx0, xdot0 : ndarray
        Initial pose deviation from x_e (m, rad) and rates (default zero).
    t_end, Ts : float
        Duration and controller period in s.
    model : LinearModel, optional
        Linear model handed to ``controller.reset`` (default: :func:`linearize` of the robot).
    simulation : SimulationSettings, optional
        Integration step, output grid and valve time (default: :class:`SimulationSettings`).
    sensor : callable, optional
        ``sensor(t, state) -> measured state``: what the controller sees (default: the exact
        state). Hook for noise and state estimation.
    actuator : callable, optional
        ``actuator(t, command) -> command``: what the valves do with a command (e.g.
        :func:`stuck_valves`).
    progress : callable, optional
        Called with the fraction of the run done, about every 5 %.
    meta : dict, optional
        JSON-serialisable extras stored in the log.

    Returns
    -------
    RunLog
    """
    from .controllers.base import OpenLoop

    chk.number(Ts, "Ts", low=0.0, low_open=True)
    settings = SimulationSettings() if simulation is None else simulation
    settings.check_timing(t_end, Ts)
    ctrl = OpenLoop() if controller is None else controller
    sim = Simulator(robot, settings)
    sim.reset(dx0, xdot0, t_end)
    ctrl.reset(robot, model if model is not None else linearize(robot), Ts)
    n_steps = math.ceil(t_end / Ts - 1e-9)
    report_every = max(1, n_steps // 20)
    for k in range(n_steps):
        state = sim.state
        measured = state if sensor is None else sensor(sim.t, state)
        command = ctrl.step(sim.t, measured)
        if actuator is not None:
            command = actuator(sim.t, command)
        sim.make_step(command, Ts)
        if progress is not None and (k + 1) % report_every == 0:
            progress((k + 1) / n_steps)
    return sim.log(ctrl.name, Ts, meta)


def stuck_valves(closed: tuple[int, ...] = (), opened: tuple[int, ...] = (),
                 t_fault: float = 0.0) -> Callable[[float, ValveCommand], ValveCommand]:
    """An ``actuator`` hook for :func:`simulate`: valves stuck closed or open.

    Parameters
    ----------
    closed, opened : tuple of int
        0-based indices of the valves that stay closed / open from ``t_fault`` on, whatever
        the controller says.
    t_fault : float
        Time the fault starts, s.

    Returns
    -------
    callable
    """
    closed_idx, opened_idx = list(closed), list(opened)

    def apply(t: float, command: ValveCommand) -> ValveCommand:
        if t < t_fault - 1e-12:
            return command
        open_at = np.array(command.open_at, dtype=float)
        close_at = np.array(command.close_at, dtype=float)
        close_at[closed_idx] = open_at[closed_idx]
        if opened_idx:
            open_at[opened_idx] = 0.0
            close_at[opened_idx] = np.inf  # open through the whole period
        return ValveCommand(open_at, close_at, {**command.info, "fault": 1.0})

    return apply
