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

import numpy as np

from . import _kernels
from .controllers.base import Controller, ValveCommand
from .linear import LinearModel, linearize
from .robot import Robot
from .runlog import RunLog

__all__ = ["Simulator", "simulate", "stuck_valves"]

#: Valve edges closer than this (s) to the start or the end of a period are at the boundary.
_EDGE_TOL = 1e-12


class Simulator:
    """The nonlinear plant of one robot, stepped one controller period at a time.

    Parameters
    ----------
    robot : Robot
    h : float
        Largest RK4 step in s (default 1 ms; steps are also cut at valve edges and grid points).
    dt_out : float
        Output grid of the log in s (default 1 ms).
    valve_time : float
        Opening and closing time of the valves in s (thrust ramps linearly from 0 to T_max over
        this time after the valve is commanded open, and back after it is commanded closed);
        0 for ideal valves (default).
    """

    def __init__(self, robot: Robot, h: float = 1e-3, dt_out: float = 1e-3,
                 valve_time: float = 0.0):
        if not h > 0 or not dt_out > 0:
            raise ValueError(f"h and dt_out must be positive, got h={h!r}, dt_out={dt_out!r}")
        if valve_time < 0:
            raise ValueError(f"valve_time must be non-negative, got {valve_time!r}")
        self.robot = robot
        self.h = float(h)
        self.dt_out = float(dt_out)
        self.valve_time = float(valve_time)
        self.P = _kernels.pack_params(
            robot.kind, robot.mass, robot.inertia_body, robot.gravity, robot.anchors,
            robot.attachments, robot.k_s, robot.l2, robot.f_c, robot.thruster_positions,
            robot.thruster_directions)
        self._T_max = np.ascontiguousarray(robot.T_max, dtype=float)
        self._reset_called = False

    # -- state ------------------------------------------------------------------------------
    def reset(self, dx0: np.ndarray, xdot0: np.ndarray | None = None, t_end: float = 10.0
              ) -> None:
        """Start a run at pose ``x_e + dx0`` (m, rad) and rates ``xdot0`` (default 0), to end at
        ``t_end`` s."""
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
        if not 0 < t_end < math.inf:
            raise ValueError(f"t_end must be positive and finite, got {t_end!r}")
        self.t_end = float(t_end)
        self._n_out = int(round(self.t_end / self.dt_out)) + 1
        if abs((self._n_out - 1) * self.dt_out - self.t_end) > 1e-9:
            raise ValueError(f"t_end={t_end} must be a multiple of dt_out={self.dt_out}")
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
        """Integrate one period of ``Ts`` s (cut at ``t_end``) under ``command``."""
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
        """The :class:`RunLog` of the run so far (up to the last completed grid point)."""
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
            meta={"h": self.h, "dt_out": self.dt_out, "valve_time": self.valve_time,
                  **(meta or {})})


def simulate(robot: Robot, controller: Controller | None, dx0: np.ndarray, t_end: float = 10.0,
             Ts: float = 0.01, *, xdot0: np.ndarray | None = None,
             model: LinearModel | None = None, h: float = 1e-3, dt_out: float = 1e-3,
             valve_time: float = 0.0,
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
    sensor : callable, optional
        ``sensor(t, state) -> measured state``: what the controller sees (default: the exact
        state). Hook for noise and state estimation.
    progress : callable, optional
        Called with the fraction of the run done, about every 5 %.
    """
    from .controllers.base import OpenLoop

    if not Ts > 0:
        raise ValueError(f"controller period Ts must be positive, got {Ts!r}")
    ctrl = OpenLoop() if controller is None else controller
    sim = Simulator(robot, h=h, dt_out=dt_out, valve_time=valve_time)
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
    """An ``actuator`` hook for :func:`simulate`: from ``t_fault`` s on, the valves listed in
    ``closed`` stay closed and those in ``opened`` stay open, whatever the controller says."""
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
