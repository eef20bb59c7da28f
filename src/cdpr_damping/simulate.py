"""Closed-loop simulation of the nonlinear plant with exact valve switching instants.

The plant (paper eq. 5-13, the robot *as built*, :mod:`cdpr_damping.plant`) is integrated with
classical RK4 (compiled kernels, steps of at most ``h``). Between the controller and the
thrust sit the valves (:mod:`cdpr_damping.valves`: delays, minimum pulses, transients,
scatter, tank, faults); between the plant and the controller the sensor
(:mod:`cdpr_damping.sensing`) and the estimator (:mod:`cdpr_damping.estimation`). Every
span of integration ends at a physical valve edge, the end of a linear ramp, a kick's start or
end, or a grid point, so that each RK4 step sees a smooth right-hand side and the switching
instants are resolved exactly instead of being rounded to the step.

Time line of one sample ``t_k = k Ts``: the sensor frames that have arrived by ``t_k`` go to
the estimator, which predicts the state at ``t_k + compute_delay``; the controller's command
for the period ``[t_k + compute_delay, t_k + compute_delay + Ts)`` goes to the valves; the
plant moves on to ``t_{k+1}``.

Two ways to use it, in the manner of do-mpc::

    sim = Simulator(robot)                 # the plant
    sim.reset(dx0, t_end=10.0)
    while not sim.done:
        cmd = controller.step(sim.t, sim.state)
        sim.make_step(cmd, Ts)
    log = sim.log()

or ``log = simulate(robot, controller, dx0, t_end=10.0, Ts=0.01, sensor=..., ...)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _blas, _kernels
from . import settings as chk
from .controllers.base import Controller, ValveCommand
from .controllers.mpc import ontime_bounds
from .disturbances import Kick, external_wrench, next_kick_event
from .errors import ModelError, SettingsError
from .linear import LinearModel
from .robot import Robot
from .runlog import EstimatorReport, FaultReport, RunLog, SolverReport, TankReport
from .sensing import SensorSettings
from .settings import Settings
from .valves import FaultSettings, TankSettings, ValveBank, ValveSettings

__all__ = ["Loop", "RobotSide", "SimulationSettings", "Simulator", "check_in_run",
           "check_run", "check_run_combinations", "check_run_timing", "simulate"]


#: Smallest RK4 step a scenario accepts, s: far below the fastest mode of a cable robot (the
#: valve edges are integrated exactly whatever the step), and a run of 10 s at it is 1e7
#: steps (a step of 1e-12 s, found by a random fuzz run, made a 50 ms run last for hours).
MIN_STEP = 1e-6


@dataclass(frozen=True, eq=False)
class SimulationSettings(Settings):
    """How the nonlinear plant is integrated and logged, and the loop's timing.

    Parameters
    ----------
    h : float
        Largest RK4 step, s (default 1 ms; steps are also cut at valve edges and grid points),
        in ``[MIN_STEP, 0.1]``.
    dt_out : float
        Output grid of the log, s (default 1 ms).
    compute_delay : float
        Time from a sample to its command taking effect, s (the controller's computation
        budget on the real target; default 0: at once). Must be below Ts.
    """

    h: float = 1e-3
    dt_out: float = 1e-3
    compute_delay: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "h", chk.number(self.h, "h", low=MIN_STEP, high=0.1))
        object.__setattr__(self, "dt_out", chk.number(self.dt_out, "dt_out", low=0.0,
                                                      low_open=True, high=1.0))
        object.__setattr__(self, "compute_delay", chk.number(self.compute_delay,
                                                             "compute_delay", low=0.0))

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
        if self.compute_delay >= Ts:
            raise SettingsError("compute_delay", f"must be below the period Ts = {Ts:g} s",
                                self.compute_delay)
        if t_end / Ts + 1 > MAX_OUTPUT_SAMPLES:
            raise SettingsError("Ts", f"makes {t_end / Ts:.3g} controller steps (limit "
                                f"{MAX_OUTPUT_SAMPLES}, the log's: a shorter run or a longer "
                                "period)", Ts)
        if round(steps) + 1 > MAX_OUTPUT_SAMPLES:
            raise SettingsError("t_end", f"makes {round(steps) + 1} log samples (limit "
                                f"{MAX_OUTPUT_SAMPLES}: a shorter run or a coarser dt_out)",
                                t_end)


def check_run_timing(t_end: float, Ts: float, simulation: SimulationSettings,
                     valves: ValveSettings, sensor: SensorSettings) -> None:
    """The timing rules of a run, the one definition for :func:`simulate` and the scenario:
    the duration and period on the output grid, the valves' pulses within a period, the
    sensor's rate on the output grid.

    Parameters
    ----------
    t_end, Ts : float
        Duration and controller period, s.
    simulation : SimulationSettings
    valves : ValveSettings
    sensor : SensorSettings

    Raises
    ------
    SettingsError
        Naming the section's field (``valves.min_on``), or ``t_end`` / ``Ts``.
    """
    checks = (("simulation", lambda: simulation.check_timing(t_end, Ts)),
              ("valves", lambda: valves.check_timing(Ts)),
              ("sensor", lambda: sensor.check_timing(Ts, simulation.dt_out)))
    for prefix, check in checks:
        try:
            check()
        except SettingsError as err:  # a rule may blame the run's own t_end or Ts
            raise err.within("" if err.field in ("t_end", "Ts") else prefix) from err


def check_in_run(t: float, t_end: float, field_name: str) -> float:
    """The one rule for the time of an event (a fault, a kick, a sampled kick): within the
    run, ``0 <= t < t_end``.

    Parameters
    ----------
    t : float
        The event's time, s.
    t_end : float
        Duration of the run, s.
    field_name : str
        For the error.

    Returns
    -------
    float

    Raises
    ------
    SettingsError
    """
    if not t < t_end:
        raise SettingsError(field_name, f"must be before the end of the run t_end = {t_end:g} "
                            "s (an event after it has no effect)", t)
    return t


def check_run_combinations(t_end: float, Ts: float, valves: ValveSettings,
                           sensor: SensorSettings, estimator_type: str,
                           faults: Sequence[FaultSettings] = (), kicks: Sequence[Kick] = (),
                           horizons: Sequence[tuple[str, int | None]] = (),
                           ontime: Sequence[tuple[str, float]] = ()) -> None:
    """Refuse settings of a run that contradict each other or cannot have an effect (each
    valid alone), the one definition for :func:`simulate` and the scenario: two faults on
    one valve, an event after the run, a sensor nobody reads, a predictive controller whose
    horizon ends before its valves act, an on-time MPC whose shortest pulse does not fit the
    valves' minimum gap in a period.

    Parameters
    ----------
    t_end, Ts : float
        Duration and controller period, s.
    valves : ValveSettings
        The valves (the controllers plan with what they are told, :meth:`~ValveSettings.told`).
    sensor : SensorSettings
    estimator_type : str
        ``"exact"`` or ``"kalman"``.
    faults : sequence of FaultSettings
    kicks : sequence of Kick
    horizons : sequence of (str, int or None)
        ``(field name, N)`` of each controller with a prediction horizon of ``N`` periods
        (``None``: the controller has none), e.g. ``("controllers[2].N", 40)``.
    ontime : sequence of (str, float)
        ``(field name, min_pulse)`` of each on-time MPC (``input = "on-time"``), e.g.
        ``("controllers[4].input", 0.001)``: its pulses
        (:func:`~cdpr_damping.controllers.mpc.ontime_bounds`) must fit the valves.

    Raises
    ------
    SettingsError
        Naming the field (``faults[1].valve``, ``kicks[0].t``, ``sensor``, the horizon's).
    """
    first: dict[int, int] = {}
    for i, fault in enumerate(faults):
        if fault.valve in first:
            raise SettingsError(f"faults[{i}].valve", f"valve T{fault.valve} already has "
                                f"a fault (faults[{first[fault.valve]}]); give one fault "
                                "per valve", fault.valve)
        first[fault.valve] = i
    for key, entries in (("faults", faults), ("kicks", kicks)):
        for i, entry in enumerate(entries):
            check_in_run(entry.t, t_end, f"{key}[{i}].t")
    if estimator_type == "exact" and sensor.to_dict() != SensorSettings().to_dict():
        raise SettingsError("sensor", "has no effect with the exact estimator (the "
                            "controllers see the true state): add [estimator] "
                            "type = \"kalman\", or remove [sensor]")
    # every controller with a horizon (the MPC, the continuous MPC) plans its thrust with
    # the mean of the valves' effective delays: a horizon shorter than it sees no thrust
    told = valves.told()
    d_on, d_off = told.effective_delays()
    delay = 0.5 * (d_on + d_off)
    for name, N in horizons:
        if N is not None and delay >= N * Ts - 1e-12:
            raise SettingsError(name, f"a horizon of {N} x Ts = {N * Ts:g} s ends before the "
                                f"valves act (mean delay {delay:g} s): the controller would "
                                f"never fire; use N > {delay / Ts:g}", N)
    for name, min_pulse in ontime:
        try:
            ontime_bounds(Ts, min_pulse, told.min_on, told.min_off, d_on, d_off)
        except SettingsError as err:
            raise SettingsError(name, f"{err.problem}: the valves' min_on = {told.min_on:g} s, "
                                f"min_off = {told.min_off:g} s and delays leave no on-time "
                                "pulse in a period; lower valves.min_on or valves.min_off "
                                "(or the controller's min_pulse), or use input = \"binary\"",
                                "on-time") from err


#: Largest number of samples on a run's output grid (memory of the log: about 1 GiB).
MAX_OUTPUT_SAMPLES = 10_000_000


class Simulator:
    """The nonlinear plant of one robot and its valves, stepped by commands.

    Parameters
    ----------
    robot : Robot
        The plant (the robot as built).
    settings : SimulationSettings, optional
        Integration and logging; built from ``**fields`` when not given.
    valves : ValveSettings or ValveBank, optional
        The valves (default: ideal).
    tank : TankSettings, optional
        The tank feeding them (default: unlimited supply).
    faults : sequence of FaultSettings
        Valve faults.
    kicks : sequence of Kick
        Impulsive disturbances.
    **fields
        Fields of :class:`SimulationSettings`.
    """

    def __init__(self, robot: Robot, settings: SimulationSettings | None = None,
                 valves: ValveSettings | ValveBank | None = None,
                 tank: TankSettings | None = None, faults: Sequence[FaultSettings] = (),
                 kicks: Sequence[Kick] = (), **fields: Any):
        settings = SimulationSettings(**fields) if settings is None else settings.replace(
            **fields)
        self.settings = settings
        self.robot = robot
        self.h = settings.h
        self.dt_out = settings.dt_out
        if isinstance(valves, ValveBank):
            self.bank = valves
        else:
            self.bank = ValveBank(valves or ValveSettings(), robot.T_max, tank, tuple(faults))
        for k in kicks:
            k.check_robot(robot)
        self.kicks = tuple(kicks)
        self.P = _kernels.pack_params(
            robot.kind, robot.mass, robot.inertia_body, robot.gravity, robot.anchors,
            robot.attachments, robot.k_s, robot.l2, robot.f_c, robot.thruster_positions,
            robot.thruster_directions)
        self._reset_called = False
        #: The platform carries its tank: the plant's mass falls by the gas used (set by
        #: :class:`RobotSide` from ``PlantSettings.mass_follows_tank``).
        self.mass_follows_tank = False
        self._mass0 = float(robot.mass)

    # -- state ------------------------------------------------------------------------------
    def reset(self, dx0: np.ndarray, xdot0: np.ndarray | None = None, t_end: float = 10.0
              ) -> None:
        """Start a run at pose ``x_e + dx0`` and rates ``xdot0`` (the plant's rest pose).

        Parameters
        ----------
        dx0 : ndarray, shape (n,)
            Initial deviation from the rest pose, m and rad.
        xdot0 : ndarray, shape (n,), optional
            Initial rates, m/s and rad/s (default zero).
        t_end : float
            End of the run, s (a multiple of ``dt_out``).
        """
        n = self.robot.n
        dx0 = chk.vector(dx0, "dx0", n)
        xdot0 = np.zeros(n) if xdot0 is None else chk.vector(xdot0, "xdot0", n)
        self.settings.check_timing(t_end, min(t_end, 1.0))
        self.t_end = float(t_end)
        self._n_out = int(round(self.t_end / self.dt_out)) + 1
        self._s = np.concatenate([self.robot.x_e + dx0, xdot0])
        self._out = np.empty((self._n_out, 2 * n))
        self._acc = np.zeros((self._n_out, n))
        self._out[0] = self._s
        self._k_next = 1
        self.t = 0.0
        self.bank.reset()
        self.P[3] = self._mass0
        self._cmd: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        self._info: list[dict[str, float]] = []
        self._reset_called = True

    @property
    def done(self) -> bool:
        """True once the run has reached ``t_end``."""
        return self.t >= self.t_end - 1e-12

    @property
    def state(self) -> np.ndarray:
        """Current state ``[dx, xdot]`` (deviation from the plant's rest pose, rates)."""
        n = self.robot.n
        out = self._s.copy()
        out[:n] -= self.robot.x_e
        return out

    @property
    def absolute_state(self) -> np.ndarray:
        """Current absolute state ``[x, xdot]``."""
        return self._s.copy()

    def history(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Absolute state and pose accelerations at a past time ``t``.

        On the output grid (a multiple of ``dt_out``) the logged values; between two grid
        points the cubic Hermite interpolation of :func:`~cdpr_damping.sensing.hermite_state`
        (a sensor frame at its exact instant, whatever the sensor's rate).

        Parameters
        ----------
        t : float
            Time not after the last logged grid point, s.

        Returns
        -------
        tuple of ndarray
        """
        k = int(round(t / self.dt_out))
        if abs(k * self.dt_out - t) <= 1e-9:
            if k >= self._k_next or k < 0:
                raise ValueError(f"no logged state at t = {t!r} s (grid {self.dt_out} s, "
                                 f"now {self.t} s)")
            return self._out[k], self._acc[k]
        k0 = int(math.floor(t / self.dt_out))
        if k0 < 0 or k0 + 1 >= self._k_next:
            raise ValueError(f"no logged state around t = {t!r} s (grid {self.dt_out} s, "
                             f"now {self.t} s)")
        from .sensing import hermite_state

        return hermite_state(t, k0 * self.dt_out, (k0 + 1) * self.dt_out, self._out[k0],
                             self._out[k0 + 1], self._acc[k0], self._acc[k0 + 1])

    # -- stepping ---------------------------------------------------------------------------
    def command(self, command: ValveCommand, Ts: float, t_start: float | None = None) -> None:
        """Give the valves the command of the period ``[t_start, t_start + Ts)``.

        Parameters
        ----------
        command : ValveCommand
            When each valve opens and closes in the period.
        Ts : float
            Length of the period, s.
        t_start : float, optional
            Start of the period, s (default now).
        """
        if not self._reset_called:
            raise RuntimeError("call reset() before command()")
        n_a = self.robot.n_a
        open_at = np.asarray(command.open_at, dtype=float)
        close_at = np.asarray(command.close_at, dtype=float)
        if open_at.shape != (n_a,) or close_at.shape != (n_a,):
            raise ValueError(f"valve command must have {n_a} entries per field")
        t_start = self.t if t_start is None else float(t_start)
        self._cmd.append((self.t, t_start, open_at.copy(), close_at.copy()))
        self._info.append(command.info)
        self.bank.command(self.t, t_start, Ts, command)

    def advance(self, t1: float) -> None:
        """Integrate the plant up to ``t1`` (cut at ``t_end``), s.

        Parameters
        ----------
        t1 : float
        """
        if not t1 >= self.t - 1e-12:
            raise SettingsError("t1", f"must not be before the simulator's clock t = "
                                f"{self.t:g} s (time only moves forward)", t1)
        t1 = min(t1, self.t_end)
        k1 = round(t1 / self.dt_out)
        if abs(t1 - k1 * self.dt_out) < 1e-9:  # snap to the grid: no drift over long runs
            t1 = min(k1 * self.dt_out, self.t_end)
        n = self.robot.n
        bank = self.bank
        while self.t < t1 - 1e-13:
            form = bank.span(self.t)
            t_next = min(t1, bank.next_event(self.t), next_kick_event(self.kicks, self.t))
            t_next = max(t_next, self.t + 1e-12)
            ext = external_wrench(self.kicks, self.t, n)
            if self.mass_follows_tank and bank.tank is not None:
                # the gas used so far has left the platform (constant over the span: a span
                # ends at every valve edge and command, and the mass moves by grams)
                self.P[3] = self._mass0 - float(bank.tank.used)
            a0, rate, target, k, T = form
            self._k_next = _kernels.rk4_span(
                self.P, self._s, self.t, t_next, self.h, a0, rate, target, k,
                np.ascontiguousarray(T), ext, self.dt_out, self._k_next, self._out, self._acc)
            bank.finish(self.t, t_next, form)
            self.t = t_next
            if not np.all(np.isfinite(self._s)):
                raise ModelError(f"the simulation of {self.robot.name} diverged at t = "
                                 f"{self.t:.4f} s (state {self._s.tolist()})")
        self.t = t1

    def make_step(self, command: ValveCommand, Ts: float) -> None:
        """Command the period starting now and integrate it (cut at ``t_end``).

        Parameters
        ----------
        command : ValveCommand
        Ts : float
            Length of the period, s (> 0).

        Raises
        ------
        SettingsError
            A period that is not a positive finite number (the clock would not move forward).
        """
        chk.number(Ts, "Ts", low=0.0, low_open=True)
        self.command(command, Ts)
        self.advance(self.t + Ts)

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
        n, n_a = self.robot.n, self.robot.n_a
        states = self._out[: self._k_next]
        tension = np.empty((len(states), self.robot.n_c))
        _kernels.tensions(self.P, np.ascontiguousarray(states), tension)
        keys = sorted({k for info in self._info for k in info})
        diagnostics = {k: np.array([info.get(k, np.nan) for info in self._info], dtype=float)
                       for k in keys}
        bank = self.bank
        vt = np.array(bank.history_t)
        vu = (np.array(bank.history_p, dtype=np.int8).reshape(-1, n_a)
              if bank.history_p else np.zeros((0, n_a), np.int8))
        cmd = self._cmd
        extra = {"thrust_scatter": bank.scatter.tolist()}
        tank = (None if bank.tank is None else TankReport(
            used_kg=float(bank.tank.used), remaining_kg=float(bank.tank.mass),
            pressure_Pa=float(bank.tank.pressure),
            usable_kg=float(bank.tank.settings.usable_mass),
            impulse_Ns=float(bank.tank.impulse), empty_at=bank.tank.empty_at))
        return RunLog(
            t=np.arange(len(states)) * self.dt_out, x=states[:, :n].copy(),
            xdot=states[:, n:].copy(), tension=tension, x_e=self.robot.x_e.copy(),
            valve_times=vt, valve_states=vu, Ts=float(Ts), controller=controller,
            robot=self.robot.name, step_t=np.array([c[0] for c in cmd]),
            diagnostics=diagnostics, labels=self.robot.pose_labels,
            acc=self._acc[: self._k_next].copy(),
            cmd_start=np.array([c[1] for c in cmd]),
            cmd_open=np.array([c[2] for c in cmd]).reshape(-1, n_a),
            cmd_close=np.array([c[3] for c in cmd]).reshape(-1, n_a),
            meta={**self.settings.to_dict(), "valves": bank.settings.to_dict(), **extra,
                  **(meta or {})}, tank=tank,
            solver=SolverReport.from_diagnostics(diagnostics))


class RobotSide:
    """The robot side of the loop: the plant, its valves, tank, faults, kicks and sensor.

    What a real robot would be: it takes valve commands and gives sensor frames (and, in the
    ideal world, its exact state; with an informing tank model, the tank's thrust factor).

    Parameters
    ----------
    robot : Robot
        The nominal robot.
    plant : PlantSettings or Robot, optional
        The robot as built (default: ``robot`` itself).
    settings : SimulationSettings
        Integration and logging.
    valves : ValveSettings
        The valves as built.
    tank : TankSettings, optional
        The tank feeding them.
    faults : sequence of FaultSettings
        Valve faults.
    kicks : sequence of Kick
        Impulsive disturbances.
    sensor : SensorSettings, optional
        The sensor (``None``: no frames are made, the controller side reads the exact state).
    Ts : float
        Controller period, s (the sensor's default period).
    """

    def __init__(self, robot: Robot, plant: Any, settings: SimulationSettings,
                 valves: ValveSettings, tank: TankSettings | None = None,
                 faults: Sequence[FaultSettings] = (), kicks: Sequence[Kick] = (),
                 sensor: Any = None, Ts: float = 0.01):
        from .plant import build_plant
        from .sensing import Sensor

        self.built = plant if isinstance(plant, Robot) else build_plant(robot, plant)
        self.sim = Simulator(self.built, settings, valves, tank, faults, kicks)
        self.sim.mass_follows_tank = bool(getattr(plant, "mass_follows_tank", False))
        self.sensor = Sensor(sensor, self.built, Ts) if sensor is not None else None
        self.informs_tank = tank is not None and tank.inform
        self.frames_log: list[Any] = []
        self.tank_mass: list[float] = []

    def reset(self, dx0: np.ndarray, xdot0: np.ndarray | None, t_end: float) -> None:
        """Start a run (see :meth:`Simulator.reset`).

        Parameters
        ----------
        dx0 : ndarray, shape (n,)
            Initial deviation from the plant's rest pose, m and rad.
        xdot0 : ndarray, shape (n,) or None
            Initial rates, m/s and rad/s.
        t_end : float
            End of the run, s.
        """
        self.sim.reset(dx0, xdot0, t_end)

    @property
    def t(self) -> float:
        """Current time, s."""
        return self.sim.t

    def frames(self, t: float) -> list[Any]:
        """The sensor frames that have arrived by ``t`` (none without a sensor).

        Parameters
        ----------
        t : float
            Now, s.

        Returns
        -------
        list of Measurement
        """
        if self.sensor is None:
            return []
        out = self.sensor.deliver(t, self.sim.history)
        self.frames_log.extend(out)
        return out

    def tank_factor(self) -> float | None:
        """The tank's thrust factor, when the tank model informs the controller side.

        Returns
        -------
        float or None
        """
        return self.sim.bank.tank.factor if self.informs_tank else None

    def command(self, command: ValveCommand, Ts: float, t_start: float) -> None:
        """Give the valves the command of the period ``[t_start, t_start + Ts)``.

        Parameters
        ----------
        command : ValveCommand
        Ts : float
            Period, s.
        t_start : float
            Start of the period, s.
        """
        self.sim.command(command, Ts, t_start=t_start)
        if self.sim.bank.tank is not None:
            self.tank_mass.append(self.sim.bank.tank.mass)

    def advance(self, t1: float) -> None:
        """Integrate the plant up to ``t1``, s.

        Parameters
        ----------
        t1 : float
        """
        self.sim.advance(t1)


def check_run(t_end: float, Ts: float, controller: Controller | None, *,
              simulation: SimulationSettings | None = None, sensor: Any = None,
              estimator: Any = None, valves: ValveSettings | None = None,
              faults: Sequence[FaultSettings] = (), kicks: Sequence[Kick] = ()) -> None:
    """The scenario's rules on the keywords of :func:`simulate` (defaults filled in): its
    timing (:func:`check_run_timing`) and its combinations (:func:`check_run_combinations`).

    Parameters
    ----------
    t_end, Ts : float
        Duration and controller period, s.
    controller : Controller or None
        Its horizon ``settings.N`` is checked when it has one.
    simulation, sensor, estimator, valves, faults, kicks : optional
        As :func:`simulate` takes them (``None``: the default).

    Raises
    ------
    SettingsError
    """
    sensor = SensorSettings() if sensor is None else sensor
    valves = ValveSettings() if valves is None else valves
    check_run_timing(t_end, Ts, SimulationSettings() if simulation is None else simulation,
                     valves, sensor)
    settings = getattr(controller, "settings", None)
    N = getattr(settings, "N", None)
    ontime = ([("controller.input", settings.min_pulse)]
              if getattr(settings, "input", None) == "on-time" else [])
    check_run_combinations(t_end, Ts, valves, sensor, getattr(estimator, "type", "exact"),
                           tuple(faults), tuple(kicks), [("controller.N", N)], ontime)


@_blas.single_threaded_call
def simulate(robot: Robot, controller: Controller | None, dx0: np.ndarray, t_end: float = 10.0,
             Ts: float = 0.01, *, xdot0: np.ndarray | None = None,
             model: LinearModel | None = None,
             simulation: SimulationSettings | None = None,
             plant: Any = None, sensor: Any = None, estimator: Any = None,
             valves: ValveSettings | None = None, tank: TankSettings | None = None,
             faults: Sequence[FaultSettings] = (), kicks: Sequence[Kick] = (),
             fdi: Any = None,
             progress: Callable[[float], None] | None = None,
             meta: dict | None = None) -> RunLog:
    """Run ``controller`` on the plant of ``robot`` from deviation ``dx0`` of its rest pose.

    Parameters
    ----------
    robot : Robot
        The nominal robot: what the controller and the estimator know.
    controller : Controller or None
        ``None`` runs the open loop (valves closed).
    dx0 : ndarray, shape (n,)
        Initial deviation from the plant's rest pose (m, rad).
    t_end : float
        Duration of the run, s (default 10 s).
    Ts : float
        Controller period, s (default 10 ms).
    xdot0 : ndarray, shape (n,), optional
        Initial pose rates (m/s, rad/s); default zero.
    model : LinearModel, optional
        Linear model handed to ``controller.reset`` (default: :func:`linearize` of ``robot``).
    simulation : SimulationSettings, optional
        Integration step, output grid, computation delay.
    plant : PlantSettings or Robot, optional
        The robot as built (changes of :func:`cdpr_damping.plant.build_plant`, or a robot);
        default: ``robot`` itself.
    sensor : SensorSettings, optional
        The sensors (default: a perfect pose sensor at every sample).
    estimator : EstimatorSettings, optional
        How the controller's state is obtained (default: the exact state).
    valves : ValveSettings, optional
        The valves (default: ideal).
    tank : TankSettings, optional
        The gas tank (default: unlimited supply).
    faults : sequence of FaultSettings
        Valve faults.
    kicks : sequence of Kick
        Impulsive disturbances.
    fdi : FaultDetectionSettings, optional
        Valve fault detection and reconfiguration (default: on, see :mod:`cdpr_damping.fdi`).
    progress : callable, optional
        Called with the fraction of the run done, about every 5 %.
    meta : dict, optional
        JSON-serialisable extras stored in the log.

    Returns
    -------
    RunLog
    """
    chk.number(Ts, "Ts", low=0.0, low_open=True)
    check_run(t_end, Ts, controller, simulation=simulation, sensor=sensor,
              estimator=estimator, valves=valves, faults=faults, kicks=kicks)
    loop = Loop(robot, controller, dx0, t_end, Ts, xdot0=xdot0, model=model,
                simulation=simulation, plant=plant, sensor=sensor, estimator=estimator,
                valves=valves, tank=tank, faults=faults, kicks=kicks, fdi=fdi)
    report_every = max(1, loop.n_steps // 20)
    for k in range(loop.n_steps):
        loop.step()
        if progress is not None and (k + 1) % report_every == 0:
            progress((k + 1) / loop.n_steps)
    return loop.log(meta)


class Loop:
    """The driver between one :class:`~cdpr_damping.controller_side.ControllerSide` and one
    :class:`RobotSide`: what :func:`simulate` and the paced :mod:`cdpr_damping.realtime` loop
    both run, one :meth:`step` per sample.

    Parameters
    ----------
    robot : Robot
        The nominal robot.
    controller : Controller or None
        ``None``: the open loop.
    dx0 : ndarray, shape (n,)
        Initial deviation from the plant's rest pose, m and rad.
    t_end : float
        Duration, s.
    Ts : float
        Controller period, s.
    xdot0 : ndarray, shape (n,), optional
        Initial rates, m/s and rad/s.
    model : LinearModel, optional
        The controller's linear model.
    simulation : SimulationSettings, optional
        Integration, output grid, compute delay.
    plant : PlantSettings or Robot, optional
        The robot as built.
    sensor : SensorSettings, optional
        The sensors.
    estimator : EstimatorSettings, optional
        How the state is obtained.
    valves : ValveSettings, optional
        The valves.
    tank : TankSettings, optional
        The gas tank.
    faults : sequence of FaultSettings
        Valve faults.
    kicks : sequence of Kick
        Impulsive disturbances.
    fdi : FaultDetectionSettings, optional
        Fault detection and reconfiguration.

    Attributes
    ----------
    side : ControllerSide
        Estimator, fault monitor, controller and actuator belief.
    rig : RobotSide
        Plant, valves, tank, faults, kicks and sensor.
    n_steps : int
        Samples of the run.
    """

    def __init__(self, robot: Robot, controller: Controller | None, dx0: np.ndarray,
                 t_end: float, Ts: float, *, xdot0: np.ndarray | None = None,
                 model: LinearModel | None = None,
                 simulation: SimulationSettings | None = None, plant: Any = None,
                 sensor: Any = None, estimator: Any = None,
                 valves: ValveSettings | None = None, tank: TankSettings | None = None,
                 faults: Sequence[FaultSettings] = (), kicks: Sequence[Kick] = (),
                 fdi: Any = None):
        from .controller_side import ControllerSide
        from .estimation import EstimatorSettings
        from .fdi import FaultDetectionSettings

        chk.number(Ts, "Ts", low=0.0, low_open=True)
        settings = SimulationSettings() if simulation is None else simulation
        settings.check_timing(t_end, Ts)
        valves = ValveSettings() if valves is None else valves
        self.sensor = SensorSettings() if sensor is None else sensor
        self.estimator = EstimatorSettings() if estimator is None else estimator
        self.fdi = FaultDetectionSettings() if fdi is None else fdi
        self.robot, self.plant, self.faults, self.Ts = robot, plant, tuple(faults), float(Ts)
        self.side = ControllerSide(robot, controller, Ts, model=model,
                                   estimator=self.estimator, sensor=self.sensor,
                                   valves=valves, fdi=self.fdi,
                                   compute_delay=settings.compute_delay, h=settings.h)
        self.rig = RobotSide(robot, plant, settings, valves, tank, faults, kicks,
                             sensor=self.sensor if self.side.needs_frames else None, Ts=Ts)
        self.rig.reset(dx0, xdot0, t_end)
        self.compute_delay = settings.compute_delay
        self.n_steps = math.ceil(t_end / Ts - 1e-9)

    def step(self) -> None:
        """One sample: :meth:`exchange`, then :meth:`advance`."""
        self.exchange()
        self.advance()

    def exchange(self) -> ValveCommand:
        """The robot's frames to the controller side, and its command to the valves.

        Returns
        -------
        ValveCommand
            The command of the period that starts ``compute_delay`` after the sample.
        """
        rig = self.rig
        t = rig.t
        frames = rig.frames(t)
        command = self.side.step(t, frames, rig.sim.absolute_state, rig.tank_factor())
        rig.command(command, self.Ts, t + self.compute_delay)
        return command

    def advance(self) -> None:
        """The plant on to the next sample."""
        self.rig.advance(self.rig.t + self.Ts)

    def log(self, meta: dict | None = None) -> RunLog:
        """The run log of the samples done so far, with both sides' reports.

        Parameters
        ----------
        meta : dict, optional
            JSON-serialisable extras.

        Returns
        -------
        RunLog
        """
        side, rig, robot = self.side, self.rig, self.robot
        est = side.estimator
        rec = side.record
        extra = {"estimator": self.estimator.to_dict(), "sensor": self.sensor.to_dict(),
                 "x_e_nominal": robot.x_e.tolist(), "fdi": self.fdi.to_dict(),
                 "kicks": [k.to_dict() for k in self.rig.sim.kicks]}
        if self.plant is not None and not isinstance(self.plant, Robot):
            extra["plant"] = self.plant.to_dict()
        log = rig.sim.log(side.controller.name, self.Ts, {**extra, **(meta or {})})
        log.estimator = EstimatorReport(type=est.name, frames=int(est.processed),
                                        rejected=int(est.rejected), resyncs=int(est.resyncs))
        log.fdi = FaultReport(detect=side.monitor is not None,
                              detections=tuple(rec.detections), faults=self.faults,
                              kicks=() if side.monitor is None else tuple(
                                  side.monitor.detector.kicks))
        n = robot.n
        log.est_t = np.array(rec.est_t)
        log.est = np.array(rec.est).reshape(-1, 2 * n)
        log.est_offset = np.array(rec.est_offset).reshape(-1, n)
        if rig.frames_log:
            log.meas_t = np.array([f.t for f in rig.frames_log])
            log.meas = np.array([f.vector() for f in rig.frames_log])
        if rig.tank_mass:
            log.diagnostics["tank_mass"] = np.array(rig.tank_mass)
        if rec.health:
            log.health = np.array(rec.health)
        from .validity import run_warnings

        log.meta["warnings"] = run_warnings(log, robot, getattr(side.controller, "time_limit",
                                                                None))
        return log
