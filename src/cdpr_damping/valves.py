"""Real valves and the cold-gas tank: the stage between a valve command and the thrust.

A controller's :class:`~cdpr_damping.controllers.base.ValveCommand` says when, in a period,
each valve should be open. What the platform feels goes through three steps, in the manner of
spacecraft thruster models (Basilisk's ``thrusterDynamicEffector``: minimum on-time, thrust
dispersion, on/off ramps; its fuel tanks: blow-down):

1. **The driver** (:class:`ValveDriver`) turns commanded edges into *physical* edges of the
   valve: an opening edge commanded at ``t`` opens the valve at ``t + delay_open``, a closing
   edge closes it at ``t + delay_close``; a physical pulse shorter than ``min_on`` or a gap
   shorter than ``min_off`` is either **stretched** to the minimum (the closing, or the
   re-opening, is postponed) or **dropped** (the pulse is not fired, the gap is not closed).
   Dropping needs to know the pulse before it starts: a pulse or gap whose first edge has
   already happened when the command arrives is always stretched. A commanded pulse that
   the delays turn into nothing (closing before opening) vanishes, and so does a gap.
2. **The valve physics** (:class:`ValveBank`): the opening fraction ``a`` follows the
   physical state with a linear ramp (``rise = "linear"``: ``rise_time`` from 0 to 1,
   ``fall_time`` back) or a first-order lag (``rise = "lag"``: time constants ``rise_time``
   and ``fall_time``); each valve's thrust is ``T_max_i s_i f(t) a_i(t)`` with ``s_i`` its
   thrust scatter (``1 + thrust_scatter * N(0, 1)``, drawn once per run), ``f(t)`` the tank's
   blow-down factor, and faults (stuck closed or open, degraded, intermittent) on top.
3. **The tank** (:class:`Tank`): the gas mass drops by ``impulse / exhaust_velocity``; the
   tank pressure follows ``p = p0 (m / m0)^n`` (``n = 1`` isothermal, 1.4 adiabatic); with a
   pressure regulator the thrusters see the regulated pressure until the tank falls below it,
   without one they see the tank pressure, and thrust is proportional to it.

The physical open/closed state (after the driver and the faults) is what the run log's
``valve_times`` / ``valve_states`` hold; the commands are logged beside them.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import settings as chk
from .controllers.base import ValveCommand
from .errors import SettingsError
from .settings import Settings

__all__ = ["FAULT_KINDS", "FaultSettings", "Tank", "TankSettings", "ValveBank", "ValveDriver",
           "ValveSettings", "command_edges"]

#: Edges closer than this (s) are simultaneous (a valve held open across periods has none).
EDGE_TOL = 1e-12
RISE_MODELS: tuple[str, ...] = ("linear", "lag")
SHORT_PULSE: tuple[str, ...] = ("stretch", "drop")
#: Kinds of valve fault: stuck closed, stuck open, degraded thrust, intermittent openings.
FAULT_KINDS: tuple[str, ...] = ("stuck_closed", "stuck_open", "degraded", "intermittent")


def _seed(value: Any, field: str) -> int | None:
    return None if value is None else chk.integer(value, field, low=0)


@dataclass(frozen=True, eq=False)
class ValveSettings(Settings):
    """The valves as built (all defaults: ideal valves).

    Parameters
    ----------
    delay_open, delay_close : float
        Time from a commanded opening (closing) edge to the valve starting to open (close), s.
    rise_time : float
        ``rise = "linear"``: time of the thrust ramp from 0 to T_max, s; ``"lag"``: time
        constant of the first-order rise. 0: instantaneous.
    fall_time : float or None
        The same for the closing (default: ``rise_time``).
    rise : {"linear", "lag"}
        Shape of the thrust transient.
    min_on, min_off : float
        Shortest physical pulse and gap, s.
    short_pulse : {"stretch", "drop"}
        What happens to a shorter pulse or gap (see the module docstring).
    thrust_scatter : float
        Relative standard deviation of each valve's thrust, drawn once per run (0.03: 3 %).
    seed : int or None
        Seed of the scatter draw (``None``: a fresh draw every run).
    known : bool
        The controllers and the estimator are told the delays, transients and minimum pulses
        (the datasheet); the scatter is never known. Default true.
    """

    delay_open: float = 0.0
    delay_close: float = 0.0
    rise_time: float = 0.0
    fall_time: float | None = None
    rise: str = "linear"
    min_on: float = 0.0
    min_off: float = 0.0
    short_pulse: str = "stretch"
    thrust_scatter: float = 0.0
    seed: int | None = None
    known: bool = True

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("delay_open", "delay_close", "rise_time", "min_on", "min_off"):
            set_(self, name, chk.number(getattr(self, name), name, low=0.0, high=1.0))
        fall = self.rise_time if self.fall_time is None else chk.number(
            self.fall_time, "fall_time", low=0.0, high=1.0)
        set_(self, "fall_time", fall)
        set_(self, "rise", chk.choice(self.rise, "rise", RISE_MODELS))
        set_(self, "short_pulse", chk.choice(self.short_pulse, "short_pulse", SHORT_PULSE))
        set_(self, "thrust_scatter", chk.number(self.thrust_scatter, "thrust_scatter", low=0.0,
                                                high=0.5))
        set_(self, "seed", _seed(self.seed, "seed"))
        set_(self, "known", chk.boolean(self.known, "known"))

    @property
    def ideal(self) -> bool:
        """No delay, no transient, no minimum pulse, no scatter."""
        return not any((self.delay_open, self.delay_close, self.rise_time, self.fall_time,
                        self.min_on, self.min_off, self.thrust_scatter))

    @property
    def random(self) -> bool:
        """Whether the valves draw from their seed (the thrust scatter)."""
        return bool(self.thrust_scatter)

    def effective_delays(self) -> tuple[float, float]:
        """Delays (s) of the ideal valve that delivers the same impulse at the same mean time.

        A linear ramp of duration ``T`` acts like a switch at its middle (``T / 2`` later); a
        first-order lag of time constant ``tau`` like a switch ``tau`` later (exact for the
        impulse and its first moment).

        Returns
        -------
        tuple of float
            ``(opening, closing)``, s.
        """
        shift = 0.5 if self.rise == "linear" else 1.0
        return (self.delay_open + shift * self.rise_time,
                self.delay_close + shift * float(self.fall_time or 0.0))

    def told(self) -> ValveSettings:
        """What the controllers are told: these settings if ``known``, else ideal valves.

        Returns
        -------
        ValveSettings
        """
        return self.replace(thrust_scatter=0.0) if self.known else ValveSettings()

    def check_timing(self, Ts: float) -> None:
        """Refuse delays and minimum pulses that do not fit the controller period.

        Parameters
        ----------
        Ts : float
            Controller period, s.

        Raises
        ------
        SettingsError
        """
        for name in ("min_on", "min_off", "rise_time", "fall_time"):
            if getattr(self, name) > Ts:
                raise SettingsError(name, f"must not exceed the controller period Ts = "
                                    f"{Ts:g} s", getattr(self, name))


#: Regulated feed pressure of a tank that does not give one, Pa (6 bar).
REGULATOR_DEFAULT = 6e5


@dataclass(frozen=True, eq=False)
class TankSettings(Settings):
    """An on-board cold-gas tank feeding every thruster (optional scenario section).

    Parameters
    ----------
    volume : float
        Tank volume, m^3 (0.5e-3: half a litre).
    pressure : float
        Initial tank pressure, Pa.
    regulator : float or None
        Regulated feed pressure, Pa, at which the thrusters give their T_max (``None``: no
        regulator; T_max is then the thrust at the initial tank pressure).
    empty_pressure : float or None
        Tank pressure below which the tank counts as empty, Pa (default: the regulator
        pressure, or 10 % of the initial pressure).
    temperature : float
        Gas temperature at the start, K.
    gas_constant : float
        Specific gas constant, J/(kg K) (air: 287.05; nitrogen: 296.8).
    exhaust_velocity : float
        Thrust per mass flow of a thruster, m/s (``Isp g0``).
    polytropic : float
        Exponent ``n`` of ``p V^n`` = const: 1 isothermal (slow use), 1.4 adiabatic (fast).
    inform : bool
        The controllers are told the current thrust of each valve (default true).
    """

    volume: float = 0.5e-3
    pressure: float = 200e5
    regulator: float | None = REGULATOR_DEFAULT
    empty_pressure: float | None = None
    temperature: float = 293.15
    gas_constant: float = 287.05
    exhaust_velocity: float = 450.0
    polytropic: float = 1.0
    inform: bool = True

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "volume", chk.number(self.volume, "volume", low=0.0, low_open=True))
        set_(self, "pressure", chk.number(self.pressure, "pressure", low=0.0, low_open=True))
        if self.regulator is not None:
            set_(self, "regulator", self._checked_regulator())
        if self.empty_pressure is not None:  # kept as given: the default follows a replace()
            set_(self, "empty_pressure", chk.number(self.empty_pressure, "empty_pressure",
                                                    low=0.0, high=self.pressure,
                                                    high_open=True))
        for name in ("temperature", "gas_constant", "exhaust_velocity"):
            set_(self, name, chk.number(getattr(self, name), name, low=0.0, low_open=True))
        set_(self, "polytropic", chk.number(self.polytropic, "polytropic", low=1.0, high=1.7))
        set_(self, "inform", chk.boolean(self.inform, "inform"))

    def _checked_regulator(self) -> float:
        """The regulator pressure, below the initial pressure (or at it, with an
        ``empty_pressure`` of its own: the default empty pressure is the regulator's, which
        a tank must start above). A default regulator above a low ``pressure`` is the
        pressure's fault: the message names the field the table gave."""
        reg = chk.number(self.regulator, "regulator", low=0.0, low_open=True)
        strict = self.empty_pressure is None
        if reg < self.pressure or (reg == self.pressure and not strict):
            return reg
        if reg == REGULATOR_DEFAULT:  # given or not: name both fields
            raise SettingsError("pressure", f"must be above the regulator pressure "
                                f"'regulator' = {reg:g} Pa (also its default when not "
                                "given): give a lower regulator, or regulator = \"none\" "
                                "for a tank without one", self.pressure)
        why = ("a regulator cannot feed more than the tank holds" if reg > self.pressure
               else "the tank counts as empty below the regulator's pressure, the default "
               "empty_pressure: it would start empty")
        raise SettingsError("regulator", f"must be {'below' if strict else 'at most'} the "
                            f"initial tank pressure 'pressure' = {self.pressure:g} Pa ({why})",
                            reg)

    @property
    def empty_below(self) -> float:
        """Tank pressure below which it counts as empty, Pa: ``empty_pressure``, or by
        default the regulator pressure, or 10 % of the initial pressure without one."""
        if self.empty_pressure is not None:
            return float(self.empty_pressure)
        return float(self.regulator) if self.regulator is not None else 0.1 * self.pressure

    @property
    def initial_mass(self) -> float:
        """Gas mass at the start, kg (ideal gas)."""
        return self.pressure * self.volume / (self.gas_constant * self.temperature)

    def mass_at(self, pressure: float) -> float:
        """Gas mass left at tank pressure ``pressure`` (Pa), kg.

        Parameters
        ----------
        pressure : float

        Returns
        -------
        float
        """
        return self.initial_mass * (pressure / self.pressure) ** (1.0 / self.polytropic)

    @property
    def usable_mass(self) -> float:
        """Gas mass between the initial and the empty pressure, kg."""
        return self.initial_mass - self.mass_at(self.empty_below)


#: Shortest span the tank's thrust factor cuts, s (a tank that empties within milliseconds is
#: then followed at this resolution; its gas is still never overdrawn).
TANK_SPAN_MIN = 1e-4


class Tank:
    """The state of a tank during a run: gas mass, pressure and the thrust factor.

    Parameters
    ----------
    settings : TankSettings
    """

    def __init__(self, settings: TankSettings):
        self.settings = settings
        self.mass = settings.initial_mass
        self.used = 0.0
        #: thrust impulse the gas taken gave, N s (the real thrust, not open time x T_max)
        self.impulse = 0.0
        #: time the pressure first fell below the empty pressure, s (``None``: not yet)
        self.empty_at: float | None = None
        self._empty_mass = settings.mass_at(settings.empty_below)

    @property
    def pressure(self) -> float:
        """Tank pressure, Pa."""
        s = self.settings
        return s.pressure * (max(self.mass, 0.0) / s.initial_mass) ** s.polytropic

    @property
    def factor(self) -> float:
        """Thrust relative to T_max: 1 while the regulator holds, then ``p / p_reg``; without a
        regulator ``p / p0``."""
        s = self.settings
        ref = s.regulator if s.regulator is not None else s.pressure
        return min(1.0, self.pressure / ref)

    def consume(self, impulse: float, t: float = 0.0) -> float:
        """Take the gas of a thrust impulse ``impulse`` (N s) out of the tank; never more than
        it holds.

        Parameters
        ----------
        impulse : float
            The impulse the valves asked for, N s.
        t : float
            Time at the end of the span, s (recorded when the tank empties).

        Returns
        -------
        float
            The impulse given, N s (less than asked when the tank ran out).
        """
        ve = self.settings.exhaust_velocity
        dm = min(max(impulse, 0.0) / ve, max(self.mass, 0.0))
        self.mass -= dm
        # the sum of the draws may round above the content (by 1e-20 kg): never report more
        self.used = min(self.used + dm, self.settings.initial_mass)
        self.impulse += dm * ve
        if self.empty_at is None and self.mass <= self._empty_mass * (1 + 1e-12):
            self.empty_at = float(t)
        return dm * ve

    def span_limit(self, flow_thrust: float) -> float:
        """Longest span over which the thrust factor may be held (it changes by at most 1 %,
        and a regulator's pressure is not crossed inside it), s.

        Parameters
        ----------
        flow_thrust : float
            Thrust of the valves open now, N (their gas flow is this over the exhaust
            velocity).

        Returns
        -------
        float
            ``inf`` when nothing flows.
        """
        if flow_thrust <= 0.0 or self.mass <= 0.0:
            return math.inf
        s = self.settings
        mdot = flow_thrust / s.exhaust_velocity
        if s.regulator is not None and self.pressure > s.regulator:
            to_regulator = self.mass - s.mass_at(s.regulator)  # the factor starts to fall there
            return max(to_regulator / mdot, TANK_SPAN_MIN)
        return max(0.01 * self.mass / (s.polytropic * mdot), TANK_SPAN_MIN)


@dataclass(frozen=True, eq=False)
class FaultSettings(Settings):
    """One valve fault (a ``[[faults]]`` entry of a scenario).

    Parameters
    ----------
    valve : int
        Valve number, 1-based (T1..Tn as in the figures).
    kind : {"stuck_closed", "stuck_open", "degraded", "intermittent"}
        Stuck closed (clogged, coil failure), stuck open (the worst case), thrust reduced to
        ``factor`` of T_max, or openings missed at random with probability ``factor``.
    t : float
        Time the fault starts, s.
    factor : float
        ``degraded``: remaining thrust fraction in (0, 1); ``intermittent``: probability that
        an opening is missed (default 0.5). Unused by the stuck kinds.
    seed : int or None
        Seed of the intermittent misses.
    """

    valve: int = 1
    kind: str = "stuck_closed"
    t: float = 0.0
    factor: float = 0.5
    seed: int | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "valve", chk.integer(self.valve, "valve", low=1))
        set_(self, "kind", chk.choice(self.kind, "kind", FAULT_KINDS))
        set_(self, "t", chk.number(self.t, "t", low=0.0))
        set_(self, "factor", chk.number(self.factor, "factor", low=0.0, low_open=True,
                                        high=1.0, high_open=self.kind == "degraded"))
        set_(self, "seed", _seed(self.seed, "seed"))

    @property
    def index(self) -> int:
        """0-based valve index."""
        return self.valve - 1


def command_edges(cmd: ValveCommand, Ts: float, before: np.ndarray
                  ) -> list[list[tuple[float, int]]]:
    """The commanded transitions of each valve in one period, relative to its start.

    Parameters
    ----------
    cmd : ValveCommand
        The period's command (``close_at >= Ts``: open to the end of the period).
    Ts : float
        Period, s.
    before : ndarray of int, shape (n_a,)
        Commanded state of each valve at the end of the previous period.

    Returns
    -------
    list of list of (float, int)
        Per valve, ``(time, new state)`` in increasing time, only where the state changes
        (a valve held open across periods has no edge at their boundary).
    """
    out = []
    for i in range(len(before)):
        o = max(0.0, float(cmd.open_at[i]))
        c = float(cmd.close_at[i])
        o = 0.0 if o <= EDGE_TOL else o
        c = math.inf if c >= Ts - EDGE_TOL else c
        pulse = c > o + EDGE_TOL and o < Ts - EDGE_TOL
        edges: list[tuple[float, int]] = []
        first = 1 if pulse and o == 0.0 else 0
        if first != int(before[i]):
            edges.append((0.0, first))
        if pulse and o > 0.0:
            edges.append((o, 1))
        if pulse and c < math.inf:
            edges.append((c, 0))
        out.append(edges)
    return out


class ValveDriver:
    """Commanded edges to physical edges: delays and minimum pulses (see the module docstring).

    Parameters
    ----------
    n_a : int
        Number of valves.
    settings : ValveSettings
        Delays, minimum pulses and the short-pulse policy are read from it.

    Notes
    -----
    Per valve it keeps every physical edge scheduled so far (``times[i]``, ``states[i]``,
    alternating, increasing); a new command may cancel the last edge when it lies in the
    future (a pulse or gap that vanishes or is dropped), never one that has happened.
    """

    def __init__(self, n_a: int, settings: ValveSettings):
        self.n_a = n_a
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        """Every valve closed since forever, nothing scheduled."""
        self.times: list[list[float]] = [[] for _ in range(self.n_a)]
        self.states: list[list[int]] = [[] for _ in range(self.n_a)]
        self.commanded = np.zeros(self.n_a, dtype=np.int8)

    def _last(self, i: int) -> tuple[float, int]:
        if self.times[i]:
            return self.times[i][-1], self.states[i][-1]
        return -math.inf, 0

    def _schedule(self, i: int, t_now: float, t_new: float, v: int) -> None:
        s = self.settings
        t_last, v_last = self._last(i)
        if v == v_last:
            return
        if t_new <= t_last + EDGE_TOL:  # the delays make the pulse (gap) vanish
            self.times[i].pop()  # t_last >= t_new >= t_now: it has not happened yet
            self.states[i].pop()
            return
        minimum = s.min_on if v_last == 1 else s.min_off
        if minimum > 0 and t_new - t_last < minimum - EDGE_TOL:
            if s.short_pulse == "drop" and t_last > t_now + EDGE_TOL:
                self.times[i].pop()  # not fired (a pulse) / not closed (a gap)
                self.states[i].pop()
                return
            t_new = t_last + minimum  # stretched
        self.times[i].append(t_new)
        self.states[i].append(v)

    def command(self, t_now: float, t_start: float, Ts: float, cmd: ValveCommand) -> None:
        """Schedule the physical edges of the command of the period starting at ``t_start``.

        Parameters
        ----------
        t_now : float
            Time the command is given, s (edges before it cannot be cancelled).
        t_start : float
            Start of the commanded period, s (``>= t_now``).
        Ts : float
            Period, s.
        cmd : ValveCommand
        """
        s = self.settings
        for i, edges in enumerate(command_edges(cmd, Ts, self.commanded)):
            for tau, v in edges:
                delay = s.delay_open if v == 1 else s.delay_close
                self._schedule(i, t_now, t_start + tau + delay, v)
                self.commanded[i] = v

    def state_at(self, i: int, t: float) -> int:
        """Physical state (after the driver) of valve ``i`` at time ``t`` (right-continuous).

        Parameters
        ----------
        i : int
        t : float

        Returns
        -------
        int
        """
        times = self.times[i]
        k = bisect.bisect_right(times, t + EDGE_TOL) - 1  # O(log n): no array of the list
        return self.states[i][k] if k >= 0 else 0

    def intervals(self, i: int, t_a: float, t_b: float, shift_on: float = 0.0,
                  shift_off: float = 0.0) -> list[tuple[float, float]]:
        """Open intervals of valve ``i`` within ``[t_a, t_b)``, edges shifted by the given
        amounts (e.g. the effective delays of a transient, see :meth:`effective_intervals`).

        Parameters
        ----------
        i : int
        t_a, t_b : float
            Window, s.
        shift_on, shift_off : float
            Added to every opening / closing edge, s (>= 0).

        Returns
        -------
        list of (float, float)
        """
        times, states = self.times[i], self.states[i]
        # the last edge at or before t_a - max shift decides the state at the window start
        k = max(0, bisect.bisect_right(times, t_a - max(shift_on, shift_off)) - 1)
        out = []
        start = None
        for t, v in zip(times[k:], states[k:], strict=True):
            t = t + (shift_on if v == 1 else shift_off)
            if t >= t_b and v == 1:
                break
            if v == 1:
                start = t
            elif start is not None:
                lo, hi = max(start, t_a), min(t, t_b)
                if hi > lo:
                    out.append((lo, hi))
                start = None
                if t >= t_b:
                    break
        if start is not None and start < t_b:
            out.append((max(start, t_a), t_b))
        return out

    def effective_intervals(self, i: int, t_a: float, t_b: float) -> list[tuple[float, float]]:
        """Open intervals of valve ``i`` in ``[t_a, t_b)`` as an ideal valve with the
        effective delays of the settings' transient (what a model of the valves predicts).

        Parameters
        ----------
        i : int
        t_a, t_b : float
            Window, s.

        Returns
        -------
        list of (float, float)
        """
        if not self.times[i]:  # no edge yet: never opened (the filter asks every frame)
            return []
        s = self.settings
        d_on, d_off = s.effective_delays()
        return self.intervals(i, t_a, t_b, d_on - s.delay_open, d_off - s.delay_close)


class ValveBank:
    """The physical valves of a run: driver, transients, scatter, tank and faults.

    Parameters
    ----------
    settings : ValveSettings
    T_max : ndarray, shape (n_a,)
        Thrust of each open valve as built, N (the plant robot's).
    tank : TankSettings, optional
        The tank feeding the valves (``None``: an unlimited supply at the rated pressure).
    faults : sequence of FaultSettings
        Valve faults of the run.
    rng : numpy.random.Generator, optional
        Draws the thrust scatter (default: seeded by ``settings.seed``).
    """

    def __init__(self, settings: ValveSettings, T_max: np.ndarray,
                 tank: TankSettings | None = None, faults: tuple[FaultSettings, ...] = (),
                 rng: np.random.Generator | None = None):
        self.settings = settings
        self.T_nominal = np.asarray(T_max, dtype=float)
        self.n_a = n_a = len(self.T_nominal)
        for f in faults:
            if f.index >= n_a:
                raise SettingsError("valve", f"there are {n_a} valves (T1..T{n_a})", f.valve)
        if rng is None:
            rng = np.random.default_rng(settings.seed)
        self.scatter = (np.clip(1.0 + settings.thrust_scatter * rng.standard_normal(n_a), 0.0,
                                None) if settings.thrust_scatter else np.ones(n_a))
        self.driver = ValveDriver(n_a, settings)
        self.tank_settings = tank
        self.faults = tuple(sorted(faults, key=lambda f: f.t))
        self._fault_rngs = [np.random.default_rng(f.seed) for f in self.faults]
        self.reset()

    def reset(self) -> None:
        """Valves closed, tank full, no fault active, time 0."""
        self.driver.reset()
        self.tank = None if self.tank_settings is None else Tank(self.tank_settings)
        self.t = 0.0
        self.a = np.zeros(self.n_a)  # opening fraction
        self.p = np.zeros(self.n_a, dtype=np.int8)  # physical state (after faults)
        self._cursor = [0] * self.n_a
        self._driver_state = np.zeros(self.n_a, dtype=np.int8)
        self._missed = np.zeros(self.n_a, dtype=bool)  # intermittent: this opening missed
        self._active: list[FaultSettings] = []
        self._next_fault = 0
        self.history_t: list[float] = [0.0]
        self.history_p: list[np.ndarray] = []

    # -- commands ---------------------------------------------------------------------------
    def command(self, t_now: float, t_start: float, Ts: float, cmd: ValveCommand) -> None:
        """Pass a period's command to the driver (see :meth:`ValveDriver.command`).

        Parameters
        ----------
        t_now, t_start, Ts : float
            Time of the command, start of its period, period (s).
        cmd : ValveCommand
        """
        self.driver.command(t_now, t_start, Ts, cmd)

    # -- physics ----------------------------------------------------------------------------
    def _fault_factor(self) -> np.ndarray:
        out = np.ones(self.n_a)
        for f in self._active:
            if f.kind == "degraded":
                out[f.index] *= f.factor
        return out

    @property
    def thrust(self) -> np.ndarray:
        """Thrust of each valve when fully open now, N (as built, scatter, tank, faults)."""
        tank = 1.0 if self.tank is None else self.tank.factor
        return self.T_nominal * self.scatter * tank * self._fault_factor()

    def _apply_events(self, t: float) -> None:
        """Apply the driver edges and the faults that start at or before ``t``."""
        while self._next_fault < len(self.faults) and self.faults[self._next_fault].t <= \
                t + EDGE_TOL:
            self._active.append(self.faults[self._next_fault])
            self._next_fault += 1
        for i in range(self.n_a):
            times, states = self.driver.times[i], self.driver.states[i]
            while self._cursor[i] < len(times) and times[self._cursor[i]] <= t + EDGE_TOL:
                v = states[self._cursor[i]]
                if v == 1:
                    self._missed[i] = False
                    for k, f in enumerate(self.faults):
                        if f in self._active and f.kind == "intermittent" and f.index == i:
                            self._missed[i] = bool(self._fault_rngs[k].random() < f.factor)
                self._driver_state[i] = v
                self._cursor[i] += 1
        p = self._driver_state.copy()
        p[self._missed] = 0
        for f in self._active:
            if f.kind == "stuck_closed":
                p[f.index] = 0
            elif f.kind == "stuck_open":
                p[f.index] = 1
        self.p = p.astype(np.int8)

    def _form(self) -> tuple[np.ndarray, ...]:
        """``(a0, rate, target, k)`` of :func:`cdpr_damping._kernels.valve_fraction` now."""
        s = self.settings
        n = self.n_a
        target = self.p.astype(float)
        rate, k = np.zeros(n), np.zeros(n)
        if s.rise_time == 0.0 and s.fall_time == 0.0:
            self.a = target.copy()
        elif s.rise == "linear":
            up = (self.p == 1) & (self.a < 1.0)
            down = (self.p == 0) & (self.a > 0.0)
            rate[up] = math.inf if s.rise_time == 0 else 1.0 / s.rise_time
            rate[down] = -math.inf if s.fall_time == 0 else -1.0 / float(s.fall_time)
            jump = np.isinf(rate)
            self.a[jump] = target[jump]
            rate[jump] = 0.0
        else:
            tau = np.where(self.p == 1, s.rise_time, float(s.fall_time))
            k = np.where(tau > 0, 1.0 / np.where(tau > 0, tau, 1.0), 0.0)
            instant = tau == 0
            self.a[instant] = target[instant]
        return self.a.copy(), rate, target, k

    def next_event(self, t: float) -> float:
        """Time of the next change of the thrust law after ``t`` (an edge, a fault, the end
        of a linear ramp), s; ``inf`` if none is scheduled.

        Parameters
        ----------
        t : float

        Returns
        -------
        float
        """
        nxt = math.inf
        for i in range(self.n_a):
            times = self.driver.times[i]
            if self._cursor[i] < len(times):
                nxt = min(nxt, times[self._cursor[i]])
        if self._next_fault < len(self.faults):
            nxt = min(nxt, self.faults[self._next_fault].t)
        s = self.settings
        if s.rise == "linear" and (s.rise_time or s.fall_time):
            for i in range(self.n_a):
                if self.p[i] == 1 and self.a[i] < 1.0 and s.rise_time:
                    nxt = min(nxt, t + (1.0 - self.a[i]) * s.rise_time)
                elif self.p[i] == 0 and self.a[i] > 0.0 and s.fall_time:
                    nxt = min(nxt, t + self.a[i] * float(s.fall_time))
        if self.tank is not None:  # the thrust factor is held over a span: keep spans short
            flowing = float(self.thrust @ np.maximum(self.a, self.p.astype(float)))
            nxt = min(nxt, t + self.tank.span_limit(flowing))
        return nxt

    def span(self, t: float) -> tuple[np.ndarray, ...]:
        """Start a span at ``t``: apply due events, return the thrust law on it.

        Parameters
        ----------
        t : float

        Returns
        -------
        tuple of ndarray
            ``(a0, rate, target, k, T)`` with ``T`` the thrust of each valve fully open (N).
        """
        self._apply_events(t)
        self.t = t
        a0, rate, target, k = self._form()
        return a0, rate, target, k, self.thrust

    def finish(self, t0: float, t1: float, form: tuple[np.ndarray, ...]) -> None:
        """End the span ``[t0, t1)`` of law ``form``: opening fractions, tank, history.

        Parameters
        ----------
        t0, t1 : float
            The span, s.
        form : tuple
            As returned by :meth:`span`.
        """
        a0, rate, target, k, T = form
        h = t1 - t0
        decay = np.exp(-k * h)
        a1 = np.clip(target + (a0 - target) * decay + rate * h, 0.0, 1.0)
        a1[np.abs(a1 - 1.0) < 1e-12] = 1.0
        a1[np.abs(a1) < 1e-12] = 0.0
        if self.tank is not None:
            lag = np.where(k > 0, (a0 - target) * (1.0 - decay) / np.where(k > 0, k, 1.0),
                           0.0)
            mean_a = np.where(k > 0, target * h + lag, (a0 + 0.5 * rate * h) * h)
            self.tank.consume(float(T @ np.clip(mean_a, 0.0, h)), t1)
        self.a = a1
        self.t = t1
        self.history_t.append(t1)
        self.history_p.append(self.p.copy())
