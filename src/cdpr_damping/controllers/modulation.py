"""Modulators: continuous thrusts to on-off valve commands (paper eq. 20 and Sec. 4.1).

A modulator turns the allocated thrust vector ``t`` (N, ``0 <= t_i <= T_max_i``) into the
:class:`~cdpr_damping.controllers.base.ValveCommand` of the coming sampling period ``Ts``. It is
called once per period (the controller's sampling period is also the PWM carrier period, as in
docs/reference.md: 100 Hz).

* :class:`PWM`: duty cycle ``d_i = t_i / T_max_i``; valve i is open on ``[0, d_i Ts)``. The
  closing edge is sent to the simulator as an exact instant inside the period, so the mean thrust
  over the period is exactly ``t_i``.
* :class:`SchmittTrigger`: valve i opens when ``t_i`` rises above ``on`` (N), closes when it falls
  below ``off`` (N) and otherwise keeps its state; the output is held for the whole period.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .. import settings as chk
from ..errors import SettingsError
from .base import ValveCommand

__all__ = ["Modulator", "PWM", "SchmittTrigger", "check_thresholds"]


def check_thresholds(on: float, off: float) -> tuple[float, float]:
    """The one rule for Schmitt-trigger thresholds: ``0 <= off < on`` (N), finite.

    Parameters
    ----------
    on, off : float
        Opening and closing thresholds on the thrust, N.

    Returns
    -------
    tuple of float
        ``(on, off)`` as floats.

    Raises
    ------
    SettingsError
        Naming ``on`` or ``off``.
    """
    off = chk.number(off, "off", low=0.0)
    on = chk.number(on, "on", low=0.0)
    if not on > off:
        raise SettingsError("on", f"must be above off = {off:g} N (a hysteresis band)", on)
    return on, off


@runtime_checkable
class Modulator(Protocol):
    """What :class:`~cdpr_damping.controllers.two_stage.TwoStageController` needs of a
    modulator."""

    def reset(self, n_a: int, T_max: np.ndarray | float, Ts: float) -> None:
        """Set the sizes and clear any internal state.

        Parameters
        ----------
        n_a : int
            Number of valves.
        T_max : float or ndarray, shape (n_a,)
            Thrust of each open valve, N.
        Ts : float
            Sampling (carrier) period, s.
        """
        ...

    def __call__(self, t_thrust: np.ndarray) -> ValveCommand:
        """Valve command for one period from the thrusts ``t_thrust`` (N), shape (n_a,)."""
        ...


class _Base:
    """Storage of the sizes common to the modulators."""

    def __init__(self) -> None:
        self.n_a = 0
        self.T_max = np.zeros(0)
        self.Ts = 0.0

    def _configure(self, n_a: int | None, T_max: np.ndarray | float | None,
                   Ts: float | None) -> None:
        if n_a is not None:
            self.n_a = int(n_a)
        if T_max is not None:
            T = np.broadcast_to(np.asarray(T_max, dtype=float), (self.n_a,)).copy()
            if np.any(T <= 0):
                raise ValueError(f"T_max must be positive, got {T_max!r}")
            self.T_max = T
        if Ts is not None:
            if not Ts > 0:
                raise ValueError(f"Ts must be positive, got {Ts!r}")
            self.Ts = float(Ts)

    def _check(self, t_thrust: np.ndarray) -> np.ndarray:
        t = np.asarray(t_thrust, dtype=float)
        if self.Ts <= 0:
            raise RuntimeError(f"call {type(self).__name__}.reset(n_a, T_max, Ts) first")
        if t.shape != (self.n_a,):
            raise ValueError(f"expected {self.n_a} thrusts, got shape {t.shape}")
        return t


class PWM(_Base):
    """Pulse-width modulation with a carrier period equal to the sampling period ``Ts``.

    Valve i is open for the first ``d_i Ts`` seconds of the period, with the duty cycle
    ``d_i = clip(t_i / T_max_i, 0, 1)``; the edge is exact (not rounded to any grid), so the
    impulse of thruster i over the period is ``T_max_i d_i Ts = t_i Ts``.

    Told about real valves (:meth:`set_valves`), it rounds a pulse shorter than the minimum
    on-time to zero or to the minimum, whichever is nearer (and a gap shorter than the
    minimum off-time likewise), and it shortens the commanded pulse by the difference of the
    closing and opening delays, so that the *physical* pulse has the wanted width.
    """

    def __init__(self) -> None:
        super().__init__()
        self.min_on = self.min_off = self.width_offset = 0.0

    def reset(self, n_a: int | None = None, T_max: np.ndarray | float | None = None,
              Ts: float | None = None) -> None:
        """Set the sizes (arguments left ``None`` keep their previous value).

        Parameters
        ----------
        n_a : int, optional
            Number of valves.
        T_max : float or ndarray, optional
            Thrust of each open valve, N.
        Ts : float, optional
            Period, s.
        """
        self._configure(n_a, T_max, Ts)

    def set_valves(self, min_on: float = 0.0, min_off: float = 0.0,
                   width_offset: float = 0.0) -> None:
        """What the PWM is told about the valves.

        Parameters
        ----------
        min_on, min_off : float
            Shortest physical pulse and gap, s.
        width_offset : float
            Physical minus commanded pulse width (closing delay minus opening delay), s.
        """
        self.min_on, self.min_off, self.width_offset = min_on, min_off, width_offset

    def duty(self, t_thrust: np.ndarray) -> np.ndarray:
        """Duty cycles of the physical pulses, shape (n_a,): ``clip(t / T_max, 0, 1)``,
        rounded to the valves' minimum pulse and gap.

        Parameters
        ----------
        t_thrust : ndarray, shape (n_a,)
            Thrusts, N.

        Returns
        -------
        ndarray
        """
        d = np.clip(self._check(t_thrust) / self.T_max, 0.0, 1.0)
        if self.min_on > 0:
            lo = self.min_on / self.Ts
            short = (d > 0) & (d < lo)
            d[short] = np.where(d[short] >= 0.5 * lo, lo, 0.0)
        if self.min_off > 0:
            hi = 1.0 - self.min_off / self.Ts
            gap = (d < 1.0) & (d > hi)
            d[gap] = np.where(d[gap] >= 0.5 * (1.0 + hi), 1.0, hi)
        return d

    def __call__(self, t_thrust: np.ndarray) -> ValveCommand:
        d = self.duty(t_thrust)
        width = d * self.Ts
        cmd = np.where((d > 0) & (d < 1), np.clip(width - self.width_offset, 0.0, self.Ts),
                       width)
        return ValveCommand(np.zeros(len(d)), cmd, {})


class SchmittTrigger(_Base):
    """Hysteresis on each thrust: open above ``on``, closed below ``off``, else unchanged.

    Parameters
    ----------
    on, off : float
        Upper and lower thresholds on the thrust t_i in N (paper Sec. 4.1: 0.3 N and 0.1 N),
        ``0 <= off < on`` (:func:`check_thresholds`). The comparisons are strict (``t_i > on``
        opens, ``t_i < off`` closes), as in the paper. The valves start closed.
    """

    def __init__(self, on: float = 0.3, off: float = 0.1):
        super().__init__()
        self.on, self.off = check_thresholds(on, off)
        self.state = np.zeros(0, dtype=np.int8)

    def reset(self, n_a: int | None = None, T_max: np.ndarray | float | None = None,
              Ts: float | None = None) -> None:
        """Close every valve (clear the hysteresis state) and set the sizes.

        Arguments left ``None`` keep their previous value.

        Parameters
        ----------
        n_a : int, optional
            Number of valves.
        T_max : float or ndarray, optional
            Thrust of each open valve, N.
        Ts : float, optional
            Period, s.
        """
        self._configure(n_a, T_max, Ts)
        self.state = np.zeros(self.n_a, dtype=np.int8)

    def update(self, t_thrust: np.ndarray) -> np.ndarray:
        """Advance the trigger by one sample.

        Parameters
        ----------
        t_thrust : ndarray, shape (n_a,)
            Thrusts, N.

        Returns
        -------
        ndarray of int8, shape (n_a,)
            The valve states after the sample, 1 open, 0 closed (a copy).
        """
        t = self._check(t_thrust)
        self.state = np.where(t > self.on, 1, np.where(t < self.off, 0, self.state)
                              ).astype(np.int8)
        return self.state.copy()

    def __call__(self, t_thrust: np.ndarray) -> ValveCommand:
        return ValveCommand.from_states(self.update(t_thrust), self.Ts)
