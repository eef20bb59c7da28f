"""The one small interface every controller implements.

A controller is sampled every ``Ts``: at each sample it receives the time and the measured
state and returns a :class:`ValveCommand`, which says when, inside the coming period, each
valve opens and closes. The simulator knows nothing else about how the controller decides.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ..linear import LinearModel
    from ..robot import Robot

__all__ = ["ActuatorInfo", "Controller", "OpenLoop", "ValveCommand", "check_plan_robot",
           "require_thrusters"]


def require_thrusters(robot: Robot) -> None:
    """Refuse a robot whose thrusters cannot push in every direction of its pose space.

    Parameters
    ----------
    robot : Robot

    Raises
    ------
    SettingsError
        Naming the missing direction (a robot without thrusters can be simulated, not
        controlled).
    """
    from ..controllability import wrench_cone
    from ..errors import SettingsError
    from ..kinematics import W_ax

    if robot.n_a == 0:
        raise SettingsError("", f"robot {robot.name!r} has no thrusters: it can be simulated "
                            "(open loop) but not controlled")
    cone = wrench_cone(W_ax(robot, robot.x_e))
    if not cone.spans:
        raise SettingsError("", f"robot {robot.name!r}: {cone.describe(robot.pose_labels)}; "
                            "a damping controller needs thrusters that can push every way "
                            "(rank n and a strictly positive null-space vector of W_ax)")


def check_plan_robot(Q: Any, robot: Robot, *, warn: str | None = None) -> None:
    """Refuse a state weight ``Q`` of the wrong size for ``robot``, and a robot whose
    thrusters cannot push every way (:func:`require_thrusters`): the checks the planning
    controllers (MPC, continuous MPC) share.

    Parameters
    ----------
    Q : array_like
        State weight, (n, n).
    robot : Robot
    warn : str, optional
        If given, a robot that has thrusters which cannot push every way gets a
        ``UserWarning`` prefixed ``warn + ": "`` instead of an error (a planner plans with
        whatever the valves can do); a robot without thrusters is refused all the same.

    Raises
    ------
    SettingsError
        Naming ``Q``, or the missing direction.
    """
    from ..errors import SettingsError

    n = robot.n
    if np.shape(Q) != (n, n):
        raise SettingsError("Q", f"must be {n} numbers or a {n}x{n} matrix for this robot",
                            np.asarray(Q).tolist())
    try:
        require_thrusters(robot)
    except SettingsError as err:
        if warn is None or robot.n_a == 0:
            raise
        warnings.warn(f"{warn}: {err.problem}", UserWarning, stacklevel=3)


@dataclass(frozen=True)
class ValveCommand:
    """Valve commands for one sampling period of length ``Ts``.

    Valve i is open on ``[open_at[i], close_at[i])`` (s, relative to the start of the period,
    ``0 <= open_at <= close_at``) and closed for the rest of the period; an empty interval
    (``open_at == close_at``) keeps it closed, and ``close_at >= Ts`` keeps it open to the end
    of the period (no edge there). A plain on/off vector is the special case
    ``open_at = 0``, ``close_at = Ts * u`` (see :meth:`from_states`); PWM with duty ``d`` is
    ``[0, d Ts)``.

    Attributes
    ----------
    open_at : ndarray, shape (n_a,)
        Opening instant of each valve, s after the start of the period.
    close_at : ndarray, shape (n_a,)
        Closing instant of each valve, s after the start of the period.
    info : dict of str to float, optional
        Per-step diagnostics (numbers only) that the simulator logs, such as solver
        statistics; empty by default.
    """

    open_at: np.ndarray
    close_at: np.ndarray
    info: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_states(cls, u: np.ndarray, Ts: float, info: dict[str, float] | None = None
                    ) -> ValveCommand:
        """Valves held at ``u`` (0/1 per thruster) for the whole period.

        Parameters
        ----------
        u : ndarray, shape (n_a,)
            Valve states, 1 open, 0 closed (an entry above 0.5 counts as open).
        Ts : float
            Length of the period, s.
        info : dict of str to float, optional
            Per-step diagnostics logged by the simulator (default none).

        Returns
        -------
        ValveCommand
            ``open_at = 0`` and ``close_at = Ts`` for the open valves, ``0`` for the closed.
        """
        u = np.asarray(u)
        return cls(np.zeros(u.shape[0]), np.where(u > 0.5, Ts, 0.0), info or {})

    @classmethod
    def from_duty(cls, duty: np.ndarray, Ts: float, info: dict[str, float] | None = None
                  ) -> ValveCommand:
        """PWM: each valve open for the first ``duty * Ts`` of the period.

        Parameters
        ----------
        duty : ndarray, shape (n_a,)
            Duty cycle of each valve, clipped to [0, 1].
        Ts : float
            Length of the period, s.
        info : dict of str to float, optional
            Per-step diagnostics logged by the simulator (default none).

        Returns
        -------
        ValveCommand
            ``open_at = 0`` and ``close_at = duty * Ts``.
        """
        duty = np.clip(np.asarray(duty, dtype=float), 0.0, 1.0)
        return cls(np.zeros(duty.shape[0]), duty * Ts, info or {})

    def states_at(self, tau: float) -> np.ndarray:
        """Valve states at time ``tau`` after the start of the period.

        Parameters
        ----------
        tau : float
            Time since the start of the period, s.

        Returns
        -------
        ndarray of int8, shape (n_a,)
            1 where ``open_at <= tau < close_at`` (valve open), else 0.
        """
        return ((self.open_at <= tau) & (tau < self.close_at)).astype(np.int8)


@dataclass(frozen=True, eq=False)
class ActuatorInfo:
    """What a controller is told about its valves (from the datasheet, a tank model, a fault
    detector); passed to a controller's optional ``set_actuators`` method.

    Attributes
    ----------
    T_max : ndarray, shape (n_a,)
        Thrust of each valve when open now, N.
    delay_open, delay_close : float
        Effective delays from a commanded edge to the thrust (the valve's delays plus the
        mean delay of its transient), s.
    min_on, min_off : float
        Shortest physical pulse and gap of the valves, s.
    healthy : ndarray of bool, shape (n_a,)
        Valves the controller may use.
    stuck_open : ndarray of bool, shape (n_a,)
        Valves known to be stuck open (a constant thrust the controller cannot stop).
    """

    T_max: np.ndarray
    delay_open: float = 0.0
    delay_close: float = 0.0
    min_on: float = 0.0
    min_off: float = 0.0
    healthy: np.ndarray | None = None
    stuck_open: np.ndarray | None = None

    def __post_init__(self) -> None:
        n_a = len(self.T_max)
        object.__setattr__(self, "T_max", np.asarray(self.T_max, dtype=float))
        for name, default in (("healthy", True), ("stuck_open", False)):
            value = getattr(self, name)
            object.__setattr__(self, name, np.full(n_a, default) if value is None
                               else np.asarray(value, dtype=bool))

    @property
    def delay(self) -> float:
        """Mean effective delay of the thrust after a command, s."""
        return 0.5 * (self.delay_open + self.delay_close)


def check_state(state: Any, n: int, t: Any = 0.0) -> np.ndarray:
    """The state a controller's ``step`` is given, checked: ``2 n`` finite numbers.

    Parameters
    ----------
    state : array_like
        ``[dx, xdot]``, m and rad, m/s and rad/s.
    n : int
        Pose dimension of the robot.
    t : float
        Sample time, s (must be finite).

    Returns
    -------
    ndarray, shape (2 n,)

    Raises
    ------
    SettingsError
        Naming ``state`` (or ``t``), its expected shape and what was given.
    """
    if (type(state) is np.ndarray and state.dtype == np.float64 and state.shape == (2 * n,)
            and isinstance(t, float) and math.isfinite(t) and np.isfinite(state).all()):
        return state  # the common case, checked at the cost of one ufunc
    from ..errors import SettingsError

    try:
        x = np.asarray(state, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SettingsError("state", f"must be {2 * n} numbers [dx, xdot]", state) from exc
    if x.shape != (2 * n,):
        raise SettingsError("state", f"must have shape ({2 * n},): [dx, xdot] of a robot of "
                            f"{n} pose coordinates; got shape {x.shape}")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise SettingsError(f"state[{int(bad[0])}]", "must be finite (a NaN or inf state "
                            "has no command)", float(x[bad[0]]))
    if not np.isfinite(t):
        raise SettingsError("t", "must be a finite time, s", t)
    return x


@runtime_checkable
class Controller(Protocol):
    """What the simulator needs of a controller.

    ``reset`` is called once before a run; ``step`` at every sample ``t = k Ts`` with the
    estimated state ``[dx, xdot]`` (deviation of the pose from the rest pose, m and rad, and
    the pose rates, m/s and rad/s, shape (2 n,)) at the instant the command takes effect.
    A controller may also have ``set_actuators(info: ActuatorInfo)``: it is then called after
    ``reset`` with what it is told about its valves, and again when that changes (tank
    blow-down, a detected fault).
    """

    name: str

    def reset(self, robot: Robot, model: LinearModel, Ts: float) -> None:
        """Prepare for a run: called once before the first ``step``.

        Parameters
        ----------
        robot : Robot
            The robot the controller is told about (nominal).
        model : LinearModel
            Its continuous linear model about the rest pose.
        Ts : float
            Sampling period, s.
        """
        ...

    def step(self, t: float, state: np.ndarray) -> ValveCommand:
        """Valve command for the period that starts at ``t``.

        Parameters
        ----------
        t : float
            Sample time ``k Ts``, s.
        state : ndarray, shape (2 n,)
            Estimated ``[dx, xdot]`` (m and rad, m/s and rad/s) at the instant the command
            takes effect.

        Returns
        -------
        ValveCommand
            When each valve opens and closes inside the coming period.
        """
        ...


class OpenLoop:
    """No control: every valve stays closed."""

    name = "open-loop"

    def __init__(self) -> None:
        self._n_a = 0
        self._Ts = 0.0

    def reset(self, robot: Robot, model: LinearModel, Ts: float) -> None:
        """Store the number of valves and the sampling period.

        Parameters
        ----------
        robot : Robot
            The robot (only its number of thrusters ``n_a`` is used).
        model : LinearModel
            Its linearization (unused).
        Ts : float
            Sampling period, s.
        """
        self._n_a = robot.n_a
        self._Ts = Ts

    def step(self, t: float, state: np.ndarray) -> ValveCommand:
        """Every valve closed for the whole period.

        Parameters
        ----------
        t : float
            Sample time, s (unused).
        state : ndarray, shape (2 n,)
            ``[dx, xdot]``, SI (unused).

        Returns
        -------
        ValveCommand
            All valves closed.
        """
        return ValveCommand.from_states(np.zeros(self._n_a), self._Ts)
