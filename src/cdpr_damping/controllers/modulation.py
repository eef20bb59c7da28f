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
* :class:`PWPF`: pulse-width pulse-frequency modulation (Wie, *Space Vehicle Dynamics and
  Control*, Sec. 7.3; Krøvel 2005): per valve a first-order filter ``K_m / (T_m s + 1)`` of the
  normalised demand minus the valve's own output drives a Schmitt trigger (``U_on``,
  ``U_off``). The filter is integrated exactly and the switching instants are solved inside
  the period (not rounded to it).
* :class:`RemainderPWM`: PWM whose on-times shorter than the valves' minimum pulse are carried
  forward (summed into the next periods) instead of rounded, as in Basilisk's
  ``thrFiringRemainder``: the commanded impulse is conserved.
* :class:`SigmaDelta`: first-order sigma-delta modulation, full-period pulses whose running
  sum follows the running sum of the duty cycles within half a pulse.
"""

from __future__ import annotations

import math
import warnings
from typing import Protocol, runtime_checkable

import numpy as np

from .. import settings as chk
from ..errors import SettingsError
from .base import ValveCommand

__all__ = ["MODULATORS", "Modulator", "PWM", "PWPF", "RemainderPWM", "SchmittTrigger",
           "SigmaDelta", "build_modulator", "check_pwpf", "check_thresholds", "pwpf_min_pulse"]

#: Reference PWPF parameters (inside Krøvel's ranges: K_m 2-7, T_m 0.1-1 s, U_on > 0.3,
#: U_off < 0.8 U_on); minimum pulse 6.9 ms, above the real valves' 2 ms.
PWPF_REF: dict[str, float] = {"K_m": 4.5, "T_m": 0.1, "U_on": 0.45, "U_off": 0.15}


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
        """Set the sizes: all three when a controller is reset, ``T_max`` alone when the
        valves' thrusts change during a run (which state each modulator then clears, its
        own ``reset`` says).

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

    def clear(self) -> None:
        """Forget the per-valve memory, if any (none here): what a modulator holds for
        valves closed and left alone."""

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


class _Memory(_Base):
    """A modulator with a memory per valve (named in ``_memory`` with its dtype), kept by a
    reset that leaves the number of valves alone (a new thrust of a valve, told while a run
    goes on) and cleared, to zeros, by one that changes it."""

    _memory: tuple[tuple[str, type], ...] = ()

    def __init__(self) -> None:
        super().__init__()
        for name, dtype in self._memory:
            setattr(self, name, np.zeros(0, dtype=dtype))

    def reset(self, n_a: int | None = None, T_max: np.ndarray | float | None = None,
              Ts: float | None = None) -> None:
        """Set the sizes (``None`` keeps them); clear the per-valve memory when the number
        of valves changes.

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
        if any(len(getattr(self, name)) != self.n_a for name, _ in self._memory):
            self.clear()

    def clear(self) -> None:
        """Forget the per-valve memory (filter and trigger states, carried remainders): what
        a modulator holds for valves closed and left alone."""
        for name, dtype in self._memory:
            setattr(self, name, np.zeros(self.n_a, dtype=dtype))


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
        self.clear()

    def clear(self) -> None:
        """Close every valve (clear the hysteresis state), the sizes kept."""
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


def pwpf_min_pulse(K_m: float, T_m: float, U_on: float, U_off: float) -> float:
    """Shortest pulse of a PWPF modulator with a unit output, s.

    The demand that just opens the valve is ``r = U_on / K_m``; with the valve open the
    filter falls from ``U_on`` towards ``K_m (r - 1) = U_on - K_m`` and closes at ``U_off``:
    ``Delta = -T_m ln(1 - (U_on - U_off) / K_m)``, about ``(U_on - U_off) T_m / K_m``.

    Parameters
    ----------
    K_m : float
        Filter gain (per unit demand).
    T_m : float
        Filter time constant, s.
    U_on, U_off : float
        Trigger thresholds (per unit output), ``0 <= U_off < U_on < K_m``.

    Returns
    -------
    float
        Minimum on-time, s.
    """
    return -T_m * math.log(1.0 - (U_on - U_off) / K_m)


def check_pwpf(K_m: float, T_m: float, U_on: float, U_off: float
               ) -> tuple[float, float, float, float]:
    """The one rule for PWPF parameters: ``K_m > 0``, ``T_m > 0``, ``0 <= U_off < U_on < K_m``.

    ``U_on < K_m`` because the filter output under a full demand tends to ``K_m``: a higher
    threshold never opens the valve.

    Parameters
    ----------
    K_m : float
        Filter gain.
    T_m : float
        Filter time constant, s.
    U_on, U_off : float
        Trigger thresholds (per unit output).

    Returns
    -------
    tuple of float
        ``(K_m, T_m, U_on, U_off)``.

    Raises
    ------
    SettingsError
        Naming the field.
    """
    K_m = chk.number(K_m, "K_m", low=0.0, low_open=True)
    T_m = chk.number(T_m, "T_m", low=0.0, low_open=True)
    U_off = chk.number(U_off, "U_off", low=0.0)
    U_on = chk.number(U_on, "U_on", low=0.0)
    if not U_on > U_off:
        raise SettingsError("U_on", f"must be above U_off = {U_off:g} (a hysteresis band)",
                            U_on)
    if not U_on < K_m:
        raise SettingsError("U_on", f"must be below K_m = {K_m:g} (the filter never reaches "
                            "a higher threshold: the valve would never open)", U_on)
    return K_m, T_m, U_on, U_off


class PWPF(_Memory):
    """Pulse-width pulse-frequency modulator, one per valve (Wie, Sec. 7.3; Krøvel 2005).

    For valve i with the normalised demand ``r_i = clip(t_i / T_max_i, 0, 1)`` and the
    trigger's output ``s_i`` (0 or 1), the filter ``T_m y' = K_m (r_i - s_i) - y`` drives a
    Schmitt trigger: the valve opens when ``y >= U_on`` and closes when ``y <= U_off``. The
    demand is held over the period, so the filter is integrated exactly and each crossing
    instant is solved in closed form inside the period. One pulse per period can be sent
    (:class:`~cdpr_damping.controllers.base.ValveCommand`): an opening due after a closing in
    the same period waits for the next period (the filter sees the valve's real output, so
    the modulator stays consistent).

    Under a constant demand ``r`` the steady cycle has the on-time
    ``T_on = -T_m ln(1 - h / (U_on + K_m (1 - r)))`` and the off-time
    ``T_off = -T_m ln(1 - h / (K_m r - U_off))``, ``h = U_on - U_off``: its duty cycle
    ``T_on / (T_on + T_off)`` follows ``r`` and its minimum pulse is :func:`pwpf_min_pulse`.

    Parameters
    ----------
    K_m, T_m, U_on, U_off : float
        Filter gain, time constant (s) and thresholds, see :func:`check_pwpf`.
    """

    _memory = (("y", float), ("state", np.int8))  # the filters, the triggers' outputs

    def __init__(self, K_m: float = PWPF_REF["K_m"], T_m: float = PWPF_REF["T_m"],
                 U_on: float = PWPF_REF["U_on"], U_off: float = PWPF_REF["U_off"]):
        super().__init__()
        self.K_m, self.T_m, self.U_on, self.U_off = check_pwpf(K_m, T_m, U_on, U_off)
        self._warned = False

    @property
    def min_pulse(self) -> float:
        """Shortest pulse (s), :func:`pwpf_min_pulse`."""
        return pwpf_min_pulse(self.K_m, self.T_m, self.U_on, self.U_off)

    def set_valves(self, min_on: float = 0.0, min_off: float = 0.0,
                   width_offset: float = 0.0) -> None:
        """Check the modulator's minimum pulse against the valves' (warn once if shorter).

        Parameters
        ----------
        min_on, min_off : float
            Shortest physical pulse and gap, s.
        width_offset : float
            Physical minus commanded width, s (not compensated: the PWPF is a feedback loop
            on its own output).
        """
        if self.min_pulse < min_on and not self._warned:
            self._warned = True
            warnings.warn(f"PWPF minimum pulse -T_m ln(1 - (U_on - U_off)/K_m) = "
                          f"{1e3 * self.min_pulse:.3g} ms is shorter than the valves' "
                          f"min_on = {1e3 * min_on:.3g} ms: the shortest pulses will be "
                          "stretched or dropped by the valves; raise T_m or U_on - U_off, "
                          "or lower K_m", UserWarning, stacklevel=2)

    def _period(self, i: int, r: float) -> tuple[float, float]:
        """Advance valve i over one period; its open interval ``(open_at, close_at)``."""
        Ts, T_m, K_m = self.Ts, self.T_m, self.K_m
        y, s = float(self.y[i]), int(self.state[i])
        opened: float | None = 0.0 if s else None
        closed: float | None = None
        tau = 0.0
        while True:
            y_inf = K_m * (r - s)
            dt = math.inf
            if s and closed is None:
                if y <= self.U_off:
                    dt = 0.0
                elif y_inf < self.U_off:
                    dt = T_m * math.log((y - y_inf) / (self.U_off - y_inf))
            elif not s and opened is None:
                if y >= self.U_on:
                    dt = 0.0
                elif y_inf > self.U_on:
                    dt = T_m * math.log((y_inf - y) / (y_inf - self.U_on))
            if tau + dt >= Ts:
                y = y_inf + (y - y_inf) * math.exp(-(Ts - tau) / T_m)
                break
            y = y_inf + (y - y_inf) * math.exp(-dt / T_m)
            tau += dt
            if s:
                s, closed = 0, tau
            else:
                s, opened = 1, tau
        self.y[i], self.state[i] = y, s
        if opened is None:
            return 0.0, 0.0
        return opened, Ts if closed is None else closed

    def __call__(self, t_thrust: np.ndarray) -> ValveCommand:
        r = np.clip(self._check(t_thrust) / self.T_max, 0.0, 1.0)
        edges = np.array([self._period(i, float(r[i])) for i in range(self.n_a)]
                         ).reshape(self.n_a, 2)
        return ValveCommand(edges[:, 0].copy(), edges[:, 1].copy(), {})


class RemainderPWM(_Memory, PWM):
    """PWM that carries sub-minimum on-times forward (Basilisk's ``thrFiringRemainder``).

    Each period valve i wants the on-time ``w_i = d_i Ts + c_i`` (``d_i`` the duty cycle of
    :class:`PWM`, ``c_i`` the carried remainder). It fires ``0`` if ``w_i`` is shorter than
    the valves' minimum pulse, the whole period if the gap left would be shorter than the
    minimum gap, else ``min(w_i, Ts)``; what it did not fire is carried: ``c_i <- w_i - fired``.
    So the fired on-time plus the remainder equals the commanded on-time at every period
    (conservation of the commanded impulse), and ``-min_off <= c_i < max(min_on, w_i - Ts)``.
    Without minimum pulses it is :class:`PWM`.
    """

    _memory = (("carry", float),)  # the remainders, s

    def on_times(self, t_thrust: np.ndarray) -> np.ndarray:
        """Physical on-times of the period (s), shape (n_a,), updating the remainders.

        Parameters
        ----------
        t_thrust : ndarray, shape (n_a,)
            Thrusts, N.

        Returns
        -------
        ndarray
        """
        d = np.clip(self._check(t_thrust) / self.T_max, 0.0, 1.0)
        w = d * self.Ts + self.carry
        fire = np.where(w < max(self.min_on, 1e-12), 0.0, np.minimum(w, self.Ts))
        if self.min_off > 0:
            fire = np.where((fire > 0) & (self.Ts - fire < self.min_off), self.Ts, fire)
        self.carry = w - fire
        return fire

    def __call__(self, t_thrust: np.ndarray) -> ValveCommand:
        width = self.on_times(t_thrust)
        cmd = np.where((width > 0) & (width < self.Ts),
                       np.clip(width - self.width_offset, 0.0, self.Ts), width)
        return ValveCommand(np.zeros(len(width)), cmd, {})


class SigmaDelta(_Memory):
    """First-order sigma-delta modulation: whole-period pulses that track the duty cycles.

    Valve i is open for the whole period when ``a_i + d_i >= 1/2`` (``d_i`` the duty cycle,
    ``a_i`` the accumulated error), then ``a_i <- a_i + d_i - u_i``: the accumulated error
    stays in ``[-1/2, 1/2)``, so the delivered impulse tracks the commanded one within half
    a pulse at all times.
    """

    _memory = (("acc", float),)  # the accumulated errors (per unit duty cycle)

    def __call__(self, t_thrust: np.ndarray) -> ValveCommand:
        d = np.clip(self._check(t_thrust) / self.T_max, 0.0, 1.0)
        u = (self.acc + d >= 0.5).astype(float)
        self.acc = self.acc + d - u
        return ValveCommand.from_states(u, self.Ts)


#: Modulator names a settings table may give.
MODULATORS: tuple[str, ...] = ("pwm", "schmitt", "pwpf", "remainder", "sigma-delta")


def build_modulator(kind: str, *, on: float = 0.3, off: float = 0.1,
                    K_m: float = PWPF_REF["K_m"], T_m: float = PWPF_REF["T_m"],
                    U_on: float = PWPF_REF["U_on"], U_off: float = PWPF_REF["U_off"]
                    ) -> Modulator:
    """The modulator a settings table names.

    Parameters
    ----------
    kind : str
        One of :data:`MODULATORS`.
    on, off : float
        Schmitt-trigger thresholds, N.
    K_m, T_m, U_on, U_off : float
        PWPF parameters (T_m in s).

    Returns
    -------
    Modulator
    """
    if kind == "pwm":
        return PWM()
    if kind == "schmitt":
        return SchmittTrigger(on, off)
    if kind == "pwpf":
        return PWPF(K_m, T_m, U_on, U_off)
    if kind == "remainder":
        return RemainderPWM()
    if kind == "sigma-delta":
        return SigmaDelta()
    raise ValueError(f"unknown modulation {kind!r}; known: {', '.join(MODULATORS)}")
