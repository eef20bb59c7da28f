"""The one small interface every controller implements.

A controller is sampled every ``Ts``: at each sample it receives the time and the measured
state and returns a :class:`ValveCommand`, which says when, inside the coming period, each
valve opens and closes. The simulator knows nothing else about how the controller decides.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ..linear import LinearModel
    from ..robot import Robot

__all__ = ["Controller", "OpenLoop", "ValveCommand"]


@dataclass(frozen=True)
class ValveCommand:
    """Valve commands for one sampling period of length ``Ts``.

    Valve i is open on ``[open_at[i], close_at[i])`` (s, relative to the start of the period,
    ``0 <= open_at <= close_at``) and closed for the rest of the period; an empty interval
    (``open_at == close_at``) keeps it closed, and ``close_at >= Ts`` keeps it open to the end
    of the period (no edge there). A plain on/off vector is the special case
    ``open_at = 0``, ``close_at = Ts * u`` (see :meth:`from_states`); PWM with duty ``d`` is
    ``[0, d Ts)``.

    ``info`` carries per-step diagnostics (numbers only) that the simulator logs, such as
    solver statistics.
    """

    open_at: np.ndarray
    close_at: np.ndarray
    info: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_states(cls, u: np.ndarray, Ts: float, info: dict[str, float] | None = None
                    ) -> ValveCommand:
        """Valves held at ``u`` (0/1 per thruster) for the whole period."""
        u = np.asarray(u)
        return cls(np.zeros(u.shape[0]), np.where(u > 0.5, Ts, 0.0), info or {})

    @classmethod
    def from_duty(cls, duty: np.ndarray, Ts: float, info: dict[str, float] | None = None
                  ) -> ValveCommand:
        """PWM: each valve open for the first ``duty * Ts`` of the period (duty in [0, 1])."""
        duty = np.clip(np.asarray(duty, dtype=float), 0.0, 1.0)
        return cls(np.zeros(duty.shape[0]), duty * Ts, info or {})

    def states_at(self, tau: float) -> np.ndarray:
        """Valve states (0/1, int8) at time ``tau`` s after the start of the period."""
        return ((self.open_at <= tau) & (tau < self.close_at)).astype(np.int8)


@runtime_checkable
class Controller(Protocol):
    """What the simulator needs of a controller.

    ``reset`` is called once before a run; ``step`` at every sample ``t = k Ts`` with the
    measured state ``[dx, xdot]`` (deviation of the pose from the equilibrium, m and rad, and
    the pose rates, m/s and rad/s, shape (2 n,)).
    """

    name: str

    def reset(self, robot: Robot, model: LinearModel, Ts: float) -> None: ...

    def step(self, t: float, state: np.ndarray) -> ValveCommand: ...


class OpenLoop:
    """No control: every valve stays closed."""

    name = "open-loop"

    def __init__(self) -> None:
        self._n_a = 0
        self._Ts = 0.0

    def reset(self, robot: Robot, model: LinearModel, Ts: float) -> None:
        self._n_a = robot.n_a
        self._Ts = Ts

    def step(self, t: float, state: np.ndarray) -> ValveCommand:
        return ValveCommand.from_states(np.zeros(self._n_a), self._Ts)
